r"""From SUMO floating-car data to box-centre trajectories with consistent derivatives.

SUMO reports the front-bumper centre :math:`p_f` and a compass angle :math:`\alpha` (degrees, 0 = north,
clockwise). The heading counter-clockwise from +x and the box centre are

.. math::

    \psi = \tfrac{\pi}{2} - \operatorname{rad}(\alpha), \qquad
    p_c = p_f - \tfrac{l}{2} (\cos\psi, \sin\psi),

with :math:`l` the vehicle length. Positions, velocities and accelerations are then one local cubic
(Savitzky-Golay) fit per frame over a centred window of ``SMOOTH_WINDOW`` frames: the written velocity
is the derivative of the written position and the acceleration its second derivative, so the three are
consistent by construction; the window removes the kinks of SUMO's piecewise-linear lane geometry at
junctions. The heading is unwrapped and smoothed by the same filter.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.signal import savgol_filter

from mtpgo.data.synth.demand import DrawnType

__all__ = [
    "SMOOTH_ORDER",
    "SMOOTH_WINDOW",
    "TRAJECTORY_COLUMNS",
    "crop_tracks",
    "smooth_derivatives",
    "to_trajectories",
]

# frames in the centred fitting window (0.52 s at 25 Hz) and the polynomial order of the fit
SMOOTH_WINDOW: int = 13
SMOOTH_ORDER: int = 3
TRAJECTORY_COLUMNS: tuple[str, ...] = (
    "vehicle", "vtype", "frame", "x", "y", "psi", "vx", "vy", "ax", "ay", "length", "width",
)  # fmt: skip


def smooth_derivatives(values: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smoothed value, first and second time derivative of an evenly sampled signal.

    Args:
        values: (n,) samples, spacing ``dt`` seconds.
        dt: sample spacing [s].

    Returns:
        ``(value, d/dt, d2/dt2)``, each (n,). Windows shrink for short signals: the cubic fit needs
        5 samples, 3 to 4 samples use a quadratic, 2 a straight line and a single sample gets zero
        derivatives.
    """
    n = values.shape[0]
    if n >= 5:
        w = min(SMOOTH_WINDOW, n if n % 2 == 1 else n - 1)
        order = min(SMOOTH_ORDER, w - 2)
        return (
            savgol_filter(values, w, order, mode="interp"),
            savgol_filter(values, w, order, deriv=1, delta=dt, mode="interp"),
            savgol_filter(values, w, order, deriv=2, delta=dt, mode="interp"),
        )
    if n >= 3:
        w = 3
        return (
            values.astype(float),
            savgol_filter(values, w, 2, deriv=1, delta=dt, mode="interp"),
            savgol_filter(values, w, 2, deriv=2, delta=dt, mode="interp"),
        )
    if n == 2:
        v = np.full(2, (values[1] - values[0]) / dt)
        return values.astype(float), v, np.zeros(2)
    return values.astype(float), np.zeros(n), np.zeros(n)


def to_trajectories(fcd: pd.DataFrame, types: list[DrawnType], dt: float) -> pd.DataFrame:
    """Box-centre trajectories of every vehicle in ``fcd`` (as returned by ``simulate``).

    A vehicle whose frames have a gap is split into separate pieces (``vehicle`` gets a ``#k`` suffix);
    in practice SUMO vehicles are contiguous.

    Returns:
        Table with :data:`TRAJECTORY_COLUMNS`: world frame (x east, y north) [m], ``psi`` [rad, CCW from
        +x, unwrapped along each trajectory], velocities [m/s] and accelerations [m/s^2] in the world
        frame, ``length`` and ``width`` [m]; sorted by vehicle and frame.
    """
    sizes = {d.sumo_id: (d.length, d.width) for d in types}
    length = fcd["vtype"].map(lambda t: sizes[t][0]).to_numpy(dtype=float)
    width = fcd["vtype"].map(lambda t: sizes[t][1]).to_numpy(dtype=float)
    psi_raw = np.pi / 2.0 - np.radians(fcd["angle"].to_numpy(dtype=float))
    xc = fcd["x_front"].to_numpy(dtype=float) - 0.5 * length * np.cos(psi_raw)
    yc = fcd["y_front"].to_numpy(dtype=float) - 0.5 * length * np.sin(psi_raw)
    frame = fcd["frame"].to_numpy(dtype=np.int64)
    vehicle = fcd["vehicle"].to_numpy(dtype=object)
    new = np.ones(len(fcd), dtype=bool)
    new[1:] = (vehicle[1:] != vehicle[:-1]) | (frame[1:] != frame[:-1] + 1)
    starts = np.flatnonzero(new)
    stops = np.append(starts[1:], len(fcd))
    out = {k: np.empty(len(fcd)) for k in ("x", "y", "psi", "vx", "vy", "ax", "ay")}
    names = vehicle.copy()
    piece: dict[str, int] = {}
    for a, b in zip(starts, stops, strict=True):
        for key, src in (("x", xc), ("y", yc)):
            p, v, acc = smooth_derivatives(src[a:b], dt)
            out[key][a:b] = p
            out["v" + key][a:b] = v
            out["a" + key][a:b] = acc
        out["psi"][a:b] = smooth_derivatives(np.unwrap(psi_raw[a:b]), dt)[0]
        k = piece.get(vehicle[a], 0)
        piece[vehicle[a]] = k + 1
        if k:
            names[a:b] = f"{vehicle[a]}#{k}"
    return pd.DataFrame(
        {
            "vehicle": names,
            "vtype": fcd["vtype"].to_numpy(),
            "frame": frame,
            **out,
            "length": length,
            "width": width,
        },
        columns=list(TRAJECTORY_COLUMNS),
    )


def crop_tracks(traj: pd.DataFrame, inside: np.ndarray, first_id: int) -> pd.DataFrame:
    """Keep the rows of ``traj`` where ``inside`` holds and number the resulting tracks.

    A vehicle that leaves the recorded area and comes back gets a new track per visit. Tracks are
    numbered from ``first_id`` in order of their first frame (ties by vehicle name), as in the
    datasets, where ids grow with the time a road user first appears.

    Returns:
        The kept rows with an extra int64 column ``track``, sorted by track then frame.
    """
    kept = traj[inside].reset_index(drop=True)
    vehicle = kept["vehicle"].to_numpy(dtype=object)
    frame = kept["frame"].to_numpy(dtype=np.int64)
    new = np.ones(len(kept), dtype=bool)
    new[1:] = (vehicle[1:] != vehicle[:-1]) | (frame[1:] != frame[:-1] + 1)
    piece = np.cumsum(new) - 1
    starts = np.flatnonzero(new)
    rank = np.lexsort((vehicle[starts].astype(str), frame[starts]))
    ids = np.empty(len(starts), dtype=np.int64)
    ids[rank] = np.arange(first_id, first_id + len(starts))
    kept["track"] = ids[piece]
    return kept.sort_values(["track", "frame"], kind="stable").reset_index(drop=True)
