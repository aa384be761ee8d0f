"""highD surrounding-vehicle columns: preceding/following and left/right neighbours per frame.

Conventions (same as highD): lanes are the ``laneId`` regions between lane markings; ``s`` is the
position along the driving direction (``x`` for direction 2, ``-x`` for direction 1); the preceding
vehicle is the next one ahead in the same lane; in an adjacent lane, *alongside* vehicles overlap the
ego's longitudinal extent, *preceding* ones start (rear) ahead of the ego's front and *following* ones
end (front) behind the ego's rear. Left is towards the median. Id 0 means none.
"""

from __future__ import annotations

import numpy as np

__all__ = ["NEIGHBOUR_COLUMNS", "neighbours"]

NEIGHBOUR_COLUMNS: tuple[str, ...] = (
    "precedingId",
    "followingId",
    "leftPrecedingId",
    "leftAlongsideId",
    "leftFollowingId",
    "rightPrecedingId",
    "rightAlongsideId",
    "rightFollowingId",
)
# key = group * _SPAN + (s + _OFFSET): groups are (frame, lane); s stays well inside (-_OFFSET, _OFFSET)
_SPAN = 1.0e5
_OFFSET = 4.0e4
_LANES = 256


def _keys(group: np.ndarray, s: np.ndarray) -> np.ndarray:
    keys: np.ndarray = group.astype(np.float64) * _SPAN + (s + _OFFSET)
    return keys


def neighbours(
    frame: np.ndarray,
    lane: np.ndarray,
    s: np.ndarray,
    length: np.ndarray,
    track: np.ndarray,
    left_lane: np.ndarray,
    right_lane: np.ndarray,
) -> dict[str, np.ndarray]:
    """Neighbour ids of every row (one row = one vehicle in one frame).

    Args:
        frame: (n,) frame of each row.
        lane: (n,) laneId.
        s: (n,) box-centre position along the driving direction [m].
        length: (n,) vehicle length [m].
        track: (n,) track id (> 0).
        left_lane: (n,) laneId of the lane to the left, 0 where there is none.
        right_lane: (n,) laneId of the lane to the right, 0 where there is none.

    Returns:
        :data:`NEIGHBOUR_COLUMNS` -> (n,) int64 track ids (0 = none).
    """
    if lane.max(initial=0) >= _LANES:
        raise ValueError(f"laneId must be < {_LANES}, got {lane.max()}")
    n = frame.shape[0]
    group = frame.astype(np.int64) * _LANES + lane
    front, rear = s + length / 2.0, s - length / 2.0
    out = {c: np.zeros(n, dtype=np.int64) for c in NEIGHBOUR_COLUMNS}

    order = np.lexsort((s, group))  # same lane: next/previous in s within the (frame, lane) group
    g_sorted = group[order]
    same_next = np.zeros(n, dtype=bool)
    same_next[:-1] = g_sorted[1:] == g_sorted[:-1]
    out["precedingId"][order[:-1][same_next[:-1]]] = track[order[1:][same_next[:-1]]]
    out["followingId"][order[1:][same_next[:-1]]] = track[order[:-1][same_next[:-1]]]

    by_rear = np.argsort(_keys(group, rear), kind="stable")
    by_front = np.argsort(_keys(group, front), kind="stable")
    by_centre = np.argsort(_keys(group, s), kind="stable")
    rear_keys = _keys(group, rear)[by_rear]
    front_keys = _keys(group, front)[by_front]
    centre_keys = _keys(group, s)[by_centre]
    for side, target in (("left", left_lane), ("right", right_lane)):
        has = target > 0
        g_t = frame.astype(np.int64) * _LANES + target
        # preceding: first vehicle of the target lane whose rear is ahead of the ego's front
        i = np.searchsorted(rear_keys, _keys(g_t, front), side="right")
        i_c = np.minimum(i, n - 1)
        ok = has & (i < n) & (group[by_rear[i_c]] == g_t)
        out[f"{side}PrecedingId"][ok] = track[by_rear[i_c[ok]]]
        # following: last vehicle of the target lane whose front is behind the ego's rear
        j = np.searchsorted(front_keys, _keys(g_t, rear), side="left") - 1
        j_c = np.maximum(j, 0)
        ok = has & (j >= 0) & (group[by_front[j_c]] == g_t)
        out[f"{side}FollowingId"][ok] = track[by_front[j_c[ok]]]
        # alongside: the target-lane vehicle with the nearest centre, if it overlaps longitudinally
        k = np.searchsorted(centre_keys, _keys(g_t, s))
        best = np.zeros(n, dtype=np.int64)
        best_d = np.full(n, np.inf)
        for cand in (k - 1, k):
            c = by_centre[np.clip(cand, 0, n - 1)]
            d = np.abs(s[c] - s)
            ok = has & (cand >= 0) & (cand < n) & (group[c] == g_t)
            ok &= (d <= (length + length[c]) / 2.0) & (d < best_d)
            best[ok] = track[c[ok]]
            best_d[ok] = d[ok]
        out[f"{side}AlongsideId"] = best
    return out
