"""numba-compiled inner loops of the controllers: the energy-optimal solve of
cavsumo.control.analytic (`_solve`) and the rear-end checks of a plan on a time grid
(cavsumo.control.following's `_Bound`).

Both were mostly interpreter overhead: the solve iterates a profile family up to a hundred times
per plan, and a check evaluates two plans at a few dozen grid times, where numpy calls on arrays
that small are mostly call overhead (above capacity they were most of a network run's loop). These
loops do the same operations in the same order as the Python and numpy reference beside them
(`analytic._solve`; `following._eval`, `_caps_numpy`, `_first_violation_numpy`), with Python's
`min`, `max` and `**` and numpy's NaN rules, so every result equals the reference to the last bit
(tests/test_control_kernels.py). A plan is passed as its `Trajectory.arrays` and its start, end
position and end speed.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cavsumo.scheduling import bounds
from cavsumo.scheduling.compiled import warm_up

# relative slack when checking which saturation case of the solve applies (also analytic's, which
# takes it from here). numba bakes globals into its cached code and checks only this file for
# changes, so bounds.SPEED_TOL is copied, and the copy checked, instead of read from there
_EPS = 1e-12
SPEED_TOL = 1e-9
if SPEED_TOL != bounds.SPEED_TOL:  # pragma: no cover - a change to bounds.py must be made here too
    raise ImportError(f"cavsumo.control.kernels.SPEED_TOL ({SPEED_TOL}) differs from bounds' ({bounds.SPEED_TOL})")


@numba.njit(cache=True, nogil=True, inline="always")
def _max(a, b):
    return b if b > a else a  # Python's max(a, b)


@numba.njit(cache=True, nogil=True, inline="always")
def _min(a, b):
    return b if b < a else a  # Python's min(a, b)


@numba.njit(cache=True, nogil=True)
def _fast_profile(z, T, v0, vc, vm, a, d, out, p3):
    """`analytic._fast_profile`: the pieces into out's first rows; (their number, sum l^3)."""
    dv = vc - v0
    if z > 0.0:
        k = 1.0 / z
        us = dv / T + 0.5 * T * k
        ue = us - T * k
        if us <= a * (1 + _EPS) and ue >= -d * (1 + _EPS):
            ta, ln, tb = 0.0, T, 0.0
        else:
            l2 = math.sqrt(_max(2.0 * (a * T - dv) * z, 0.0))
            if l2 <= T * (1 + _EPS) and a - l2 * k >= -d * (1 + _EPS):
                ln = _min(l2, T)
                ta, tb, us = T - ln, 0.0, a
            else:
                l3 = math.sqrt(_max(2.0 * (dv + d * T) * z, 0.0))
                if l3 <= T * (1 + _EPS) and l3 * k - d <= a * (1 + _EPS):
                    ln = _min(l3, T)
                    ta, tb, us = 0.0, T - ln, ln * k - d
                else:
                    ln = _min((a + d) * z, T)
                    ta = (dv + d * (T - ln) - 0.5 * ln * (a - d)) / (a + d)
                    ta = _min(_max(ta, 0.0), T - ln)
                    tb, us = T - ln - ta, a
        ue = us - ln * k
    else:
        k = math.inf
        ln = 0.0
        ta = _min(_max((dv + d * T) / (a + d), 0.0), T)
        tb, us, ue = T - ta, a, -d
    if us <= 0.0 and ta == 0.0:
        vpeak = v0
    elif ue >= 0.0 and tb == 0.0:
        vpeak = vc
    else:
        vpeak = v0 + a * ta + (0.5 * us * us * z if us > 0.0 else 0.0)
    if vpeak <= vm + SPEED_TOL * 1e-3:
        out[0, 0], out[0, 1], out[0, 2] = ta, a, 0.0
        out[1, 0], out[1, 1], out[1, 2] = ln, us, (-k if ln > 0 else 0.0)
        out[2, 0], out[2, 1], out[2, 2] = tb, -d, 0.0
        return 3, math.pow(ln, p3)
    d1, d3 = _max(vm - v0, 0.0), _max(vm - vc, 0.0)
    if z == 0.0:
        s1, r1, u1 = d1 / a, 0.0, a
        s3, r3 = d3 / d, 0.0
    else:
        if 2.0 * d1 <= a * a * z:
            s1, r1 = 0.0, math.sqrt(2.0 * d1 * z)
            u1 = r1 * k
        else:
            s1, r1, u1 = d1 / a - 0.5 * a * z, a * z, a
        if 2.0 * d3 <= d * d * z:
            s3, r3 = 0.0, math.sqrt(2.0 * d3 * z)
        else:
            s3, r3 = d3 / d - 0.5 * d * z, d * z
    cruise = _max(T - s1 - r1 - r3 - s3, 0.0)
    jk = -k if z > 0.0 else 0.0
    out[0, 0], out[0, 1], out[0, 2] = s1, a, 0.0
    out[1, 0], out[1, 1], out[1, 2] = r1, u1, jk
    out[2, 0], out[2, 1], out[2, 2] = cruise, 0.0, 0.0
    out[3, 0], out[3, 1], out[3, 2] = r3, 0.0, jk
    out[4, 0], out[4, 1], out[4, 2] = s3, -d, 0.0
    return 5, math.pow(r1, p3) + math.pow(r3, p3)


@numba.njit(cache=True, nogil=True, inline="always")
def _distance(v0, pieces, n):
    """`analytic._distance`: where the first n pieces take a plan from 0 at speed v0."""
    x, v = 0.0, v0
    for i in range(n):
        h, u, j = pieces[i, 0], pieces[i, 1], pieces[i, 2]
        x, v = x + h * (v + h * (u / 2 + h * j / 6)), v + h * (u + h * j / 2)
    return x


@numba.njit(cache=True, nogil=True)
def _solve_fast(T, L, v0, vc, vm, a, d, best, p3):
    """`analytic._solve_fast`: the pieces into `best`; their number."""
    tol = 1e-12 * (abs(L) + (abs(vm) + abs(v0) + abs(vc)) * T + 1.0)
    n0, _ = _fast_profile(0.0, T, v0, vc, vm, a, d, best, p3)
    D0 = _distance(v0, best, n0)
    gap = D0 - L
    if gap <= tol:
        return n0
    k_u = _max(6.0 * (2.0 * L - (v0 + vc) * T) / math.pow(T, p3), 1e-300)
    lo, hi = 0.0, 1.0 / math.sqrt(k_u)
    w = hi
    log_gap = math.log(gap)
    n = n0
    for _ in range(100):
        n, s3 = _fast_profile(w * w, T, v0, vc, vm, a, d, best, p3)
        D = _distance(v0, best, n)
        g = D - L
        if abs(g) <= tol:
            break
        if g > 0.0:
            lo = w
        else:
            hi = w
        if hi - lo <= 1e-15 * hi:
            break
        r = D0 - D
        w_new = -1.0
        if r > 0.0 and s3 > 0.0:
            dF = s3 / (6.0 * w * w * r)
            step = (math.log(r) - log_gap) / dF
            if abs(step) < 50.0:
                w_new = w * math.exp(-step)
        if not lo < w_new < hi:
            if lo > 0.0 and hi < 4.0 * lo:
                w_new = 0.5 * (lo + hi)
            else:
                w_new = math.sqrt(lo * hi) if lo > 0.0 else 0.125 * hi
        w = w_new
    return n


@numba.njit(cache=True, nogil=True)
def solve(T, L, v0, vc, vmin, vmax, a, d, p2, p3):
    """`analytic._solve`: the pieces (duration, u, jerk) of the optimum, one per row.

    p2 and p3 are the exponents 2.0 and 3.0, given at run time: CPython's `x**2` is libm's
    `pow`, and LLVM would turn a constant `pow(x, 2.0)` into `x * x`, which rounds differently
    in rare cases (T = 9.649644736269352: 93.11564353621081 against 93.1156435362108)."""
    out = np.empty((5, 3))
    A = 6.0 * ((v0 + vc) * T - 2.0 * L) / math.pow(T, p3)
    B = (6.0 * L - 2.0 * (2.0 * v0 + vc) * T) / math.pow(T, p2)
    ue = A * T + B
    ok = -d * (1 + _EPS) <= B <= a * (1 + _EPS) and -d * (1 + _EPS) <= ue <= a * (1 + _EPS)
    if ok and A != 0.0:
        tz = -B / A
        if 0.0 < tz < T:
            vext = v0 - 0.5 * B * B / A
            ok = vmin - SPEED_TOL * 1e-3 <= vext <= vmax + SPEED_TOL * 1e-3
    if ok:
        out[0, 0], out[0, 1], out[0, 2] = T, B, A
        return out[:1]
    if L >= 0.5 * (v0 + vc) * T:
        return out[: _solve_fast(T, L, v0, vc, vmax, a, d, out, p3)]
    n = _solve_fast(T, -L, -v0, -vc, -vmin, d, a, out, p3)
    for i in range(n):
        out[i, 1], out[i, 2] = -out[i, 1], -out[i, 2]
    return out[:n]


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
    solve(10.0, 100.0, 10.0, 12.0, 0.0, 15.0, 3.0, 3.0, 2.0, 3.0)
    times = np.array([0.0, 1.0, 2.0])
    xs, vs, us, js = np.array([0.0, 1.0]), np.array([1.0, 1.0]), np.zeros(2), np.zeros(2)
    ts = grid(0.0, 2.0, 3)
    pos_cap, stop_cap = caps(times, xs, vs, us, js, 0.0, 2.0, 1.0, 5.0, 1.0, 3.0, ts, 0.2)
    first_violation(times, xs, vs, us, js, 0.0, 2.0, 1.0, ts, 3, pos_cap, stop_cap, 3.0, 0.01, 0.05, 2.0)


def warm() -> float:
    """Compile (or load from numba's cache) the kernels of this module; seconds spent now."""
    return warm_up("control", _compile_all)
