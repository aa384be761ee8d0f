r"""Client histories -> world-frame kinematics on the model's 0.2 s grid.

A client sends each agent's states at 0.2 s or at a finer uniform rate (25 Hz, 10 Hz, ...), optionally
without velocities, accelerations or heading. :func:`resample_history` checks the time stamps, fills in
what is missing, mirrors an image-like (y down) frame into the right-handed world frame of
:mod:`mtpgo.data.features`, and samples the result at the grid of the prediction time :math:`t_0`:

.. math::
    \tau_k = t_0 - (T - 1 - k)\,\Delta t, \qquad k = 0, \dots, T - 1, \quad \Delta t = 0.2\ \mathrm{s}

by linear interpolation between the client's samples (exact where the client's rate divides 0.2 s, as
25 Hz does). Grid points before the first sample are marked absent.

Estimates (used only where the client omitted the quantity, in every state of that agent):

- velocity: :func:`numpy.gradient` of the positions over the client's time stamps (second-order central
  differences inside, one-sided at the ends);
- acceleration: the same gradient of the velocities;
- heading: :math:`\operatorname{atan2}(v_y, v_x)` where the speed is at least
  :data:`MIN_HEADING_SPEED`, held from the nearest moving sample over standstill, and the road's travel
  direction (highway) or 0 (roundabout) for an agent that never moves.

Headings are unwrapped before interpolation and wrapped to (-pi, pi] after it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import numpy as np
from numpy.typing import NDArray

from mtpgo.data.features import wrap_angle
from mtpgo.scene import DT, KINEMATICS
from mtpgo.service.errors import InvalidInput, Loc, detail
from mtpgo.service.schemas import MAX_ACCELERATION, MAX_SPEED, State

__all__ = ["MIN_HEADING_SPEED", "RATE_TOLERANCE", "T0_TOLERANCE", "resample_histories", "resample_history"]

MIN_HEADING_SPEED: Final[float] = 0.5  # m/s below which the velocity direction is not trusted as heading
RATE_TOLERANCE: Final[float] = 0.05  # relative jitter of a uniform sampling interval still accepted
T0_TOLERANCE: Final[float] = 1e-3  # s: last time stamp of every agent must be this close to t0
_K = len(KINEMATICS)


def _fail(loc: Loc, message: str, kind: str) -> InvalidInput:
    return InvalidInput(message, [detail(loc, message, kind)])


def _check_times(t: NDArray[np.float64], t0: float, loc: Loc) -> None:
    """Strictly increasing, uniform at 0.2 s or finer, ending at ``t0``."""
    last = len(t) - 1
    if abs(t[last] - t0) > T0_TOLERANCE:
        raise _fail(
            (*loc, last, "t"),
            f"last state is at t={t[last]:g} s but the scene's prediction time is t0={t0:g} s "
            "(every agent must be observed at t0)",
            "not_at_prediction_time",
        )
    if last == 0:
        return
    d = np.diff(t)
    bad = np.flatnonzero(d <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise _fail(
            (*loc, i, "t"), f"time stamps must increase: t={t[i]:g} after t={t[i - 1]:g}", "time_order"
        )
    step = float(np.median(d))
    if step > DT * (1.0 + RATE_TOLERANCE):
        raise _fail(
            (*loc, 1, "t"),
            f"sampling interval {step:g} s is coarser than the model's {DT:g} s",
            "sampling_rate",
        )
    off = np.flatnonzero(np.abs(d - step) > RATE_TOLERANCE * step)
    if off.size:
        i = int(off[0]) + 1
        raise _fail(
            (*loc, i, "t"),
            f"time stamps are not uniform: step {d[i - 1]:g} s between t={t[i - 1]:g} and t={t[i]:g}, "
            f"the history's interval is {step:g} s (gaps must not be skipped)",
            "time_gap",
        )


def _column(states: Sequence[State], names: tuple[str, ...], loc: Loc) -> NDArray[np.float64] | None:
    """(n, len(names)) values if every state gives every name, ``None`` if none does; else an error."""
    given = np.array([[getattr(s, name) is not None for name in names] for s in states])
    if not given.any():
        return None
    if not given.all():  # point at the odd one out: a state giving it, or one lacking it
        odd = given if given.sum() < given.size / 2 else ~given
        i, j = (int(v) for v in np.argwhere(odd)[0])
        raise _fail(
            (*loc, i, names[j]),
            f"{'/'.join(names)} must be given in every state of a history or in none",
            "partial_field",
        )
    return np.array([[float(getattr(s, name)) for name in names] for s in states])


def _gradient(values: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """``numpy.gradient(values, t, axis=0, edge_order=2)`` (edge order 1 for two samples), written out.

    The same second-order formulas for uneven spacing at about half the general function's cost.
    """
    f = values
    if len(t) < 3:
        slope = (f[1] - f[0]) / (t[1] - t[0])
        return np.stack([slope, slope])
    out = np.empty_like(f)
    hs, hd = (t[1:-1] - t[:-2])[:, None], (t[2:] - t[1:-1])[:, None]
    out[1:-1] = (hs**2 * f[2:] + (hd**2 - hs**2) * f[1:-1] - hd**2 * f[:-2]) / (hs * hd * (hd + hs))
    d1, d2 = t[1] - t[0], t[2] - t[1]
    out[0] = (
        (-(2 * d1 + d2) / (d1 * (d1 + d2))) * f[0]
        + ((d1 + d2) / (d1 * d2)) * f[1]
        - (d1 / (d2 * (d1 + d2))) * f[2]
    )
    d1, d2 = t[-2] - t[-3], t[-1] - t[-2]
    out[-1] = (
        (d2 / (d1 * (d1 + d2))) * f[-3]
        - ((d1 + d2) / (d1 * d2)) * f[-2]
        + ((2 * d2 + d1) / (d2 * (d1 + d2))) * f[-1]
    )
    return out


def _check_bound(
    values: NDArray[np.float64], names: tuple[str, str], bound: float, what: str, loc: Loc
) -> None:
    """An estimated quantity must keep the bound a given one has (``|component| <= bound``)."""
    bad = np.argwhere(~(np.abs(values) <= bound))  # NaN (overflowed estimate) fails too
    if bad.size:
        i, j = (int(v) for v in bad[0])
        raise _fail(
            (*loc, i, names[j]),
            f"{what} {names[j]}={values[i, j]:.6g} estimated from the states is beyond the bound "
            f"{bound:g} a given value must keep (positions jump too far for their time stamps?)",
            "estimate_out_of_range",
        )


def _heading_from_velocity(v: NDArray[np.float64], fallback: float) -> NDArray[np.float64]:
    speed = np.hypot(v[:, 0], v[:, 1])
    moving = np.flatnonzero(speed >= MIN_HEADING_SPEED)
    if not moving.size:
        return np.full(len(v), fallback)
    psi = np.arctan2(v[:, 1], v[:, 0])
    nearest = moving[np.abs(np.arange(len(v))[:, None] - moving[None, :]).argmin(axis=1)]
    return np.asarray(psi[nearest])


def _sample_grid(
    raw: NDArray[np.float64], t: NDArray[np.float64], t0: float, steps: int
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(n, c) samples at times ``t`` -> (T, c) on the model's grid and the (T,) present steps.

    The columns come in groups of the 7 kinematics (one group per agent), heading last in each: it is
    wrapped after the interpolation.
    """
    n = len(t)
    grid = t0 - DT * np.arange(steps - 1, -1, -1, dtype=np.float64)  # (T,), last = t0
    present = grid >= t[0] - T0_TOLERANCE
    present[-1] = True
    out = np.zeros((steps, raw.shape[1]))
    tg = np.clip(grid[present], t[0], t[-1])
    m = len(tg)
    if m <= n and np.abs(tg - t[n - m :]).max() <= 1e-9:  # sampled on the grid: nothing to interpolate
        out[present] = raw[n - m :]
    else:
        for j in range(raw.shape[1]):
            out[present, j] = np.interp(tg, t, raw[:, j])
    out[present, _K - 1 :: _K] = wrap_angle(out[present, _K - 1 :: _K])
    return out, present


def resample_history(
    states: Sequence[State],
    t0: float,
    steps: int,
    *,
    y_sign: float = 1.0,
    fallback_heading: float = 0.0,
    loc: Loc = ("history",),
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Validate one agent's history and sample it at the model's grid.

    Args:
        states: the client's states, oldest first.
        t0: prediction time [s] of the scene, client's time base.
        steps: history length ``T`` of the model (grid points, the last at ``t0``).
        y_sign: -1 to mirror a y-down client frame into the world frame (y, vy, ay, heading negated).
        fallback_heading: world heading [rad] for an agent that never moves and sends no heading.
        loc: JSON location of ``states`` in the request, for error paths.

    Returns:
        ``(kinematics, present)``: (T, 7) world-frame ``[x, y, vx, vy, ax, ay, psi]`` and (T,) bool.

    Raises:
        InvalidInput: bad time stamps, partially given fields, too few states to estimate what is
            missing, or an estimate beyond the bounds of a given value; the detail's path points at
            the offending state.
    """
    n = len(states)
    t = np.array([s.t for s in states], dtype=np.float64)
    _check_times(t, t0, loc)
    mirror = np.array([1.0, y_sign])
    pos = np.array([[s.x, s.y] for s in states], dtype=np.float64) * mirror

    vel = _column(states, ("vx", "vy"), loc)
    if vel is None:
        if n < 2:
            raise _fail(
                loc, "estimating velocities needs at least 2 states (or send vx, vy)", "too_few_states"
            )
        vel = _gradient(pos, t)
        _check_bound(vel, ("vx", "vy"), MAX_SPEED, "velocity", loc)
        estimated_vel = True
    else:
        vel = vel * mirror
        estimated_vel = False
    acc = _column(states, ("ax", "ay"), loc)
    if acc is None:
        need = 3 if estimated_vel else 2
        if n < need:
            raise _fail(
                loc,
                f"estimating accelerations needs at least {need} states here (or send ax, ay)",
                "too_few_states",
            )
        acc = _gradient(vel, t)
        _check_bound(acc, ("ax", "ay"), MAX_ACCELERATION, "acceleration", loc)
    else:
        acc = acc * mirror
    head = _column(states, ("heading",), loc)
    psi = _heading_from_velocity(vel, fallback_heading) if head is None else head[:, 0] * y_sign
    psi = np.unwrap(psi)

    raw = np.concatenate([pos, vel, acc, psi[:, None]], axis=1)  # (n, 7)
    return _sample_grid(raw, t, t0, steps)


_FIELDS: Final = ("t", "x", "y", "vx", "vy", "ax", "ay", "heading")
_GROUPS: Final = ((3, 5), (5, 7), (7, 8))  # _FIELDS given together: velocity, acceleration, heading


def resample_histories(
    histories: Sequence[Sequence[State]],
    t0: float,
    steps: int,
    *,
    y_sign: float = 1.0,
    fallback_heading: float = 0.0,
) -> list[tuple[NDArray[np.float64], NDArray[np.bool_]]] | None:
    """:func:`resample_history` of every agent of a scene at once, where their histories share time stamps.

    The common case (every agent sent at the same instants, each optional field in every state of
    every agent or in none) is one pass of array operations over all agents instead of one per agent,
    with the same results to the bit: every operation is element-wise per agent or along its own time
    axis. Returns ``None`` where that case does not apply or any check fails; the caller then takes
    :func:`resample_history` per agent, which names each problem.
    """
    a, n = len(histories), len(histories[0]) if histories else 0
    if n < 3 or any(len(h) != n for h in histories):
        return None
    rows = np.array([[getattr(s, f) for f in _FIELDS] for h in histories for s in h], dtype=object)
    missing = np.asarray(rows == None).reshape(a, n, len(_FIELDS))  # noqa: E711 (element-wise)
    if any(missing[..., lo:hi].any() and not missing[..., lo:hi].all() for lo, hi in _GROUPS):
        return None
    given = [not missing[..., lo:hi].any() for lo, hi in _GROUPS]

    def columns(lo: int, hi: int, sign: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n, a * width) values of fields lo:hi (agent-major columns), mirrored by ``sign``."""
        block = rows[:, lo:hi].astype(np.float64).reshape(a, n, hi - lo)
        return block.transpose(1, 0, 2).reshape(n, a * (hi - lo)) * sign

    t_all = columns(0, 1, np.ones(1))  # (n, a)
    t = t_all[:, 0]
    if not (t_all == t[:, None]).all():
        return None
    mirror = np.tile(np.array([1.0, y_sign]), a)
    pos = columns(1, 3, mirror)
    try:  # the checks of resample_history; a failure is named there, agent by agent
        _check_times(t, t0, ())
        vel = columns(3, 5, mirror) if given[0] else _gradient(pos, t)
        if not given[0]:
            _check_bound(vel.reshape(-1, 2), ("vx", "vy"), MAX_SPEED, "velocity", ())
        acc = columns(5, 7, mirror) if given[1] else _gradient(vel, t)
        if not given[1]:
            _check_bound(acc.reshape(-1, 2), ("ax", "ay"), MAX_ACCELERATION, "acceleration", ())
    except InvalidInput:
        return None
    if given[2]:
        psi = columns(7, 8, np.array([y_sign]))
    else:
        v = vel.reshape(n, a, 2)
        psi = np.stack([_heading_from_velocity(v[:, i], fallback_heading) for i in range(a)], axis=1)
    psi = np.unwrap(psi, axis=0)
    raw = np.concatenate([x.reshape(n, a, 2) for x in (pos, vel, acc)] + [psi[..., None]], axis=2)
    out, present = _sample_grid(raw.reshape(n, a * _K), t, t0, steps)
    per_agent = out.reshape(steps, a, _K)
    return [(per_agent[:, i].copy(), present.copy()) for i in range(a)]
