"""numba-compiled rear-end checks of a plan on a time grid (cavsumo.control.following's `_Bound`).

A check evaluates two plans at a few dozen grid times; as numpy calls on arrays that small it is
mostly call overhead (a quarter to half of a congested network run's loop was in them). These
loops do the same operations in the same order as the numpy reference in following.py
(`_eval`, `_caps_numpy`, `_first_violation_numpy`), NaNs included, so every result equals it to
the last bit (tests/test_following_kernels.py). A plan is passed as its `Trajectory.arrays`
and its start, end position and end speed.
"""

from __future__ import annotations

import numba
import numpy as np

from cavsumo.scheduling.compiled import warm_up


@numba.njit(cache=True, nogil=True)
def grid(t0: float, t1: float, num: int) -> np.ndarray:
    """`np.linspace(t0, t1, num)` for num >= 2, with numpy's arithmetic."""
    div = num - 1
    delta = t1 - t0
    step = delta / div
    y = np.empty(num)
    for i in range(num):
        if step == 0.0:  # numpy's handling of denormal steps
            y[i] = (i / div) * delta + t0
        else:
            y[i] = i * step + t0
    y[num - 1] = t1
    return y


@numba.njit(cache=True, nogil=True, inline="always")
def _at(times, xs, vs, us, js, t0, xe, ve, t):
    """Position and speed of the plan at time t (`following._eval` at one time)."""
    if t <= t0:
        return 0.0, vs[0]
    end = times[len(times) - 1]
    if t >= end:
        return xe + ve * (t - end), ve
    i = 0
    while i + 1 < len(times) and times[i + 1] <= t:  # searchsorted(times, t, "right") - 1
        i += 1
    if i > len(xs) - 1:
        i = len(xs) - 1
    s = t - times[i]
    if s < 0.0:
        s = 0.0
    x, v, u, j = xs[i], vs[i], us[i], js[i]
    return x + s * (v + s * (u / 2 + s * j / 6)), v + s * (u + s * j / 2)


@numba.njit(cache=True, nogil=True)
def caps(times, xs, vs, us, js, t0, xe, ve, offset, spacing, brake, ts, lag):
    """The furthest position and the furthest braking point a follower may have at each grid
    time behind the leader's plan (`_caps_numpy`)."""
    n = len(ts)
    pos_cap = np.empty(n)
    stop_cap = np.empty(n)
    b2 = 2 * brake
    for k in range(n):
        x, _ = _at(times, xs, vs, us, js, t0, xe, ve, ts[k])
        pos_cap[k] = x + offset - spacing
        tl = ts[k] - lag
        if tl < t0:  # np.maximum(ts - lag, t0)
            tl = t0
        xl, vl = _at(times, xs, vs, us, js, t0, xe, ve, tl)
        stop_cap[k] = xl + offset + vl * vl / b2 - spacing
    return pos_cap, stop_cap


@numba.njit(cache=True, nogil=True)
def first_violation(times, xs, vs, us, js, t0, xe, ve, ts, n, pos_cap, stop_cap, brake, tol, join_tol, grace):
    """-1 when the plan keeps both caps at the first n grid times (with `_Bound.holds`' allowance
    for a violation it starts with), else the grid point where it breaks them most
    (`_first_violation_numpy`)."""
    b2 = 2 * brake
    viol = np.empty(n)
    for k in range(n):
        xf, vf = _at(times, xs, vs, us, js, t0, xe, ve, ts[k])
        a = xf - pos_cap[k]
        b = xf + vf * vf / b2 - stop_cap[k]
        viol[k] = a if a != a or (a >= b and b == b) else b  # np.maximum: NaN wins
    v0 = viol[0] if not 0.0 > viol[0] else 0.0  # Python's max(viol[0], 0.0)
    kept = join_tol if join_tol < v0 else v0  # Python's min(v0, join_tol)
    best, worst, ok = 0, 0.0, True
    for k in range(n):
        c = 1.0 - (ts[k] - ts[0]) / grace
        c = 0.0 if c < 0.0 else c
        c = 1.0 if c > 1.0 else c
        allow = tol + kept + (v0 - kept) * c
        if not viol[k] <= allow:
            ok = False
        d = viol[k] - allow
        if k == 0 or (worst == worst and (d > worst or d != d)):  # np.argmax: the first NaN, else the first max
            best, worst = k, d
    return -1 if ok else best


def _compile_all() -> None:
    times = np.array([0.0, 1.0, 2.0])
    xs, vs, us, js = np.array([0.0, 1.0]), np.array([1.0, 1.0]), np.zeros(2), np.zeros(2)
    ts = grid(0.0, 2.0, 3)
    pos_cap, stop_cap = caps(times, xs, vs, us, js, 0.0, 2.0, 1.0, 5.0, 1.0, 3.0, ts, 0.2)
    first_violation(times, xs, vs, us, js, 0.0, 2.0, 1.0, ts, 3, pos_cap, stop_cap, 3.0, 0.01, 0.05, 2.0)


def warm() -> float:
    """Compile (or load from numba's cache) the kernels of this module; seconds spent now."""
    return warm_up("following", _compile_all)
