"""Energy-optimal trajectory to the stop line with a fixed arrival time and speed (docs/model.md "Controller").

Problem: minimise ``1/2 * int u^2 dt`` over ``[0, T]`` for ``x' = v, v' = u`` from
``x = 0, v = v0`` to ``x = L, v = v_c``, subject to ``v_min <= v <= v_max`` and
``a_min <= u <= a_max``.

Structure of the optimum (the problem is a strictly convex QP in ``u``).  Written
for the speed profile, the distance is the single integral constraint
``int v = L``; its multiplier makes ``v'' = u'`` the *same* constant ``q`` on every
arc where no bound is active.  A speed-bound arc carries ``u = 0`` and is joined
with ``u`` continuous (``v`` is C^1 there), and ``u = sat(p + q t)`` elsewhere.
Consequently ``u`` is continuous and monotone:

* ``L >= (v0 + v_c) T / 2`` ("fast", ``q <= 0``): ``u`` non-increasing, so ``v``
  is concave and only ``v_max`` can be active: ``u = sat(k (t_z - t))`` with
  ``k = -q``, or ramp up to ``v_max`` - cruise - ramp down;
* ``L < (v0 + v_c) T / 2`` ("slow", ``q > 0``): the mirror image (``v -> -v``
  swaps ``v_max``/``-v_min`` and ``a_max``/``-a_min``): slow down - dwell at
  ``v_min`` - speed up.

For a given ``k`` the profile meeting ``v(T) = v_c`` is closed form (pieces of
``sat``; with a cruise arc, each ramp from ``v_b`` to the bound has duration
``sqrt(2 |dv| / k)`` unsaturated or ``|dv| / a + a / 2k`` saturated), and the
distance ``D(k)`` it covers increases with ``k`` with ``dD/dk = sum l_i^3 / 12``
over its linear-``u`` pieces.  ``D(k) = L`` is solved by a safeguarded Newton
iteration in ``w = k^-1/2`` on ``log(D(inf) - D)``; ``k = inf`` (``w = 0``) is the
bang-cruise-bang plan of the earliest trackable arrival, and the bracket's other
end is the unconstrained ``k`` (clipping only shortens ``D``).

Without active bounds this is the closed form of Malikopoulos et al.:
``u = A t + B``, ``A = 6((v0 + v_c) T - 2L) / T^3``, ``B = (6L - 2(2 v0 + v_c) T) / T^2``.
"""

from __future__ import annotations

import math

from cavsumo import kinematics
from cavsumo.control import kernels
from cavsumo.control.base import CONTROLLERS, Controller
from cavsumo.control.following import LeaderPath, follow_plan
from cavsumo.control.trajectory import Limits, Piece, Trajectory, from_pieces
from cavsumo.errors import InfeasibleError
from cavsumo.scheduling.bounds import DIST_TOL, SPEED_TOL, earliest_trackable_arrival, latest_arrival

# arrival times this close outside [sigma-hat, latest] are clamped onto the bound
_TIME_ATOL = 1e-6
_TIME_RTOL = 1e-9
# relative slack when checking which saturation case applies (the compiled solve's own)
_EPS = kernels._EPS


def energy_unconstrained(*, distance: float, speed: float, duration: float, final_speed: float) -> float:
    """Closed form ``1/2 int u^2`` of the unconstrained optimum (halved).

    See docs/controllers.md "The unconstrained optimum":
    ``2 [3L^2 - 3LT(v0 + v_c) + T^2 (v0^2 + v0 v_c + v_c^2)] / T^3``.
    """
    L, v0, vc, T = float(distance), float(speed), float(final_speed), float(duration)
    if not T > 0:
        raise ValueError(f"duration must be > 0, got {T}")
    return 0.5 * kinematics.least_energy(L, v0, vc, T)


def unconstrained_coefficients(
    *, distance: float, speed: float, duration: float, final_speed: float
) -> tuple[float, float]:
    """(A, B) of the unconstrained optimum ``u(t) = A t + B`` (docs/controllers.md "The unconstrained optimum")."""
    L, v0, vc, T = float(distance), float(speed), float(final_speed), float(duration)
    if not T > 0:
        raise ValueError(f"duration must be > 0, got {T}")
    return 6.0 * ((v0 + vc) * T - 2.0 * L) / T**3, (6.0 * L - 2.0 * (2.0 * v0 + vc) * T) / T**2


# --------------------------------------------------------------------------- solver


def _distance(v0: float, pieces: list[Piece]) -> float:
    x, v = 0.0, v0
    for h, u, j in pieces:
        x, v = kinematics.advance(x, v, u, j, h)
    return x


def _fast_profile(z: float, T: float, v0: float, vc: float, vm: float, a: float, d: float) -> tuple[list[Piece], float]:
    """Plan of the fast family for ``z = 1/k`` (``u`` non-increasing, slope ``-k`` where free).

    Returns the pieces meeting ``v(T) = vc`` and ``sum l^3`` over the linear pieces
    (``dD/dk = sum l^3 / 12``).  ``z = 0`` is the bang-(cruise-)bang limit.
    """
    dv = vc - v0
    if z > 0.0:
        k = 1.0 / z
        # u = sat(k (t_z - t)) on [0, T] with int u = dv: which bounds are hit?
        us = dv / T + 0.5 * T * k
        ue = us - T * k
        if us <= a * (1 + _EPS) and ue >= -d * (1 + _EPS):
            ta, ln, tb = 0.0, T, 0.0  # linear throughout
        else:
            l2 = math.sqrt(max(2.0 * (a * T - dv) * z, 0.0))
            if l2 <= T * (1 + _EPS) and a - l2 * k >= -d * (1 + _EPS):
                ln = min(l2, T)  # a, then linear down to a - k l
                ta, tb, us = T - ln, 0.0, a
            else:
                l3 = math.sqrt(max(2.0 * (dv + d * T) * z, 0.0))
                if l3 <= T * (1 + _EPS) and l3 * k - d <= a * (1 + _EPS):
                    ln = min(l3, T)  # linear from k l - d down to -d, then -d
                    ta, tb, us = 0.0, T - ln, ln * k - d
                else:  # a, linear from a to -d in (a + d)/k, then -d
                    ln = min((a + d) * z, T)
                    ta = (dv + d * (T - ln) - 0.5 * ln * (a - d)) / (a + d)
                    ta = min(max(ta, 0.0), T - ln)
                    tb, us = T - ln - ta, a
        ue = us - ln * k
    else:
        k = math.inf
        ln = 0.0
        ta = min(max((dv + d * T) / (a + d), 0.0), T)
        tb, us, ue = T - ta, a, -d
    # peak speed: where u crosses zero
    if us <= 0.0 and ta == 0.0:
        vpeak = v0
    elif ue >= 0.0 and tb == 0.0:
        vpeak = vc
    else:
        vpeak = v0 + a * ta + (0.5 * us * us * z if us > 0.0 else 0.0)
    if vpeak <= vm + SPEED_TOL * 1e-3:
        pieces = [(ta, a, 0.0), (ln, us, -k if ln > 0 else 0.0), (tb, -d, 0.0)]
        return pieces, ln**3
    # ramp up to v_max - cruise - ramp down, both ramps with slope -k
    d1, d3 = max(vm - v0, 0.0), max(vm - vc, 0.0)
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
    cruise = max(T - s1 - r1 - r3 - s3, 0.0)
    jk = -k if z > 0.0 else 0.0
    pieces = [(s1, a, 0.0), (r1, u1, jk), (cruise, 0.0, 0.0), (r3, 0.0, jk), (s3, -d, 0.0)]
    return pieces, r1**3 + r3**3


def _solve_fast(T: float, L: float, v0: float, vc: float, vm: float, a: float, d: float) -> list[Piece]:
    """Optimum of the fast family: root of D(w) = L for w = k^-1/2 in [0, w_unconstrained]."""
    tol = 1e-12 * (abs(L) + (abs(vm) + abs(v0) + abs(vc)) * T + 1.0)
    p0, _ = _fast_profile(0.0, T, v0, vc, vm, a, d)
    D0 = _distance(v0, p0)
    gap = D0 - L
    if gap <= tol:
        return p0  # at (or, by rounding, below) the earliest trackable arrival
    k_u = max(6.0 * (2.0 * L - (v0 + vc) * T) / T**3, 1e-300)  # > 0 unless T < sigma-hat
    lo, hi = 0.0, 1.0 / math.sqrt(k_u)
    w = hi
    log_gap = math.log(gap)
    best = p0
    for _ in range(100):
        pieces, s3 = _fast_profile(w * w, T, v0, vc, vm, a, d)
        D = _distance(v0, pieces)
        g = D - L
        best = pieces
        if abs(g) <= tol:
            break
        if g > 0.0:
            lo = w
        else:
            hi = w
        if hi - lo <= 1e-15 * hi:
            break
        # Newton on F(s) = log(D0 - D) - log(D0 - L), s = log w: near-linear for the
        # power laws D0 - D ~ w^p of every regime
        r = D0 - D
        w_new = -1.0
        if r > 0.0 and s3 > 0.0:
            dF = s3 / (6.0 * w * w * r)
            step = (math.log(r) - log_gap) / dF
            if abs(step) < 50.0:
                w_new = w * math.exp(-step)
        if not lo < w_new < hi:
            w_new = 0.5 * (lo + hi) if lo > 0.0 and hi < 4.0 * lo else (math.sqrt(lo * hi) if lo > 0.0 else 0.125 * hi)
        w = w_new
    return best


def _solve(T: float, L: float, v0: float, vc: float, vmin: float, vmax: float, a: float, d: float) -> list[Piece]:
    """Pieces of the optimum for ``v0, vc`` in ``[vmin, vmax]`` and a feasible duration ``T > 0``."""
    A = 6.0 * ((v0 + vc) * T - 2.0 * L) / T**3
    B = (6.0 * L - 2.0 * (2.0 * v0 + vc) * T) / T**2
    ue = A * T + B
    ok = -d * (1 + _EPS) <= B <= a * (1 + _EPS) and -d * (1 + _EPS) <= ue <= a * (1 + _EPS)
    if ok and A != 0.0:
        tz = -B / A
        if 0.0 < tz < T:
            vext = v0 - 0.5 * B * B / A
            ok = vmin - SPEED_TOL * 1e-3 <= vext <= vmax + SPEED_TOL * 1e-3
    if ok:
        return [(T, B, A)]
    if L >= 0.5 * (v0 + vc) * T:
        return _solve_fast(T, L, v0, vc, vmax, a, d)
    mirrored = _solve_fast(T, -L, -v0, -vc, -vmin, d, a)
    return [(h, -u, -j) for h, u, j in mirrored]


def _solve_compiled(
    T: float, L: float, v0: float, vc: float, vmin: float, vmax: float, a: float, d: float
) -> list[Piece]:
    """`_solve` compiled (cavsumo.control.kernels.solve): the same pieces to the last bit; `_solve`
    stays as the reference it is tested against (tests/test_control_kernels.py)."""
    out = kernels.solve(
        float(T), float(L), float(v0), float(vc), float(vmin), float(vmax), float(a), float(d), 2.0, 3.0
    )
    return [(h, u, j) for h, u, j in out.tolist()]


def energy_optimal(
    *, t0: float, distance: float, speed: float, arrival_time: float, final_speed: float, limits: Limits
) -> Trajectory:
    """Minimum-energy plan from (position 0, ``speed``) at ``t0`` to ``distance`` at ``arrival_time``
    with ``final_speed``.

    Raises :class:`InfeasibleError` when the arrival is earlier than the earliest
    trackable arrival or later than the latest (beyond a tolerance of
    ``1e-6 s + 1e-9`` relative; within it the plan is the limiting bang-cruise-bang
    or brake-dwell-accelerate plan, ending at the bound), or when the final speed
    is outside ``[v_min, v_max]`` or cannot be reached at the line.  A vehicle
    above ``v_max`` first brakes at ``a_min`` down to ``v_max``; one below ``v_min``
    may stay at its own speed.
    """
    t0, L, v0, vc = float(t0), float(distance), float(speed), float(final_speed)
    T = float(arrival_time) - t0
    vmin, vmax, a, d = limits.v_min, limits.v_max, limits.a_max, -limits.a_min
    if v0 < -SPEED_TOL:
        raise ValueError(f"speed must be >= 0, got {v0}")
    v0 = max(v0, 0.0)
    if abs(L) <= DIST_TOL and abs(T) <= DIST_TOL:
        return from_pieces(t0, v0, [], t0)
    if vc > vmax + SPEED_TOL or vc < vmin - SPEED_TOL:
        raise InfeasibleError(f"final speed {vc:.6g} m/s is outside [{vmin:.6g}, {vmax:.6g}] m/s")
    vc = min(max(vc, vmin), vmax)
    earliest = earliest_trackable_arrival(distance=L, speed=v0, crossing_speed=vc, v_max=vmax, a_max=a, a_min=-d)
    latest = latest_arrival(distance=L, speed=v0, crossing_speed=vc, v_min=vmin, a_max=a, a_min=-d)
    if not math.isfinite(earliest) or latest == -math.inf:
        raise InfeasibleError(f"final speed {vc:.6g} m/s cannot be reached within {L:.6g} m from {v0:.6g} m/s")
    if T < earliest - (_TIME_ATOL + _TIME_RTOL * earliest):
        raise InfeasibleError(f"arrival in {T:.6g} s is earlier than the earliest trackable {earliest:.6g} s")
    if T > latest + (_TIME_ATOL + _TIME_RTOL * latest):
        raise InfeasibleError(f"arrival in {T:.6g} s is later than the latest feasible {latest:.6g} s")
    if earliest <= T <= latest:
        end = float(arrival_time)
    else:  # within tolerance outside the window: the limiting plan, ending at the bound
        T = min(max(T, earliest), latest)
        end = t0 + T
    L = max(L, 0.0)
    pieces: list[Piece] = []
    if v0 > vmax + SPEED_TOL:
        t_brake, braked = kinematics.braking(v0, vmax, d)
        t_pre = min(t_brake, T)
        pieces.append((t_pre, -d, 0.0))
        T -= t_pre
        L = max(L - braked, 0.0)
        v_start = vmax
    else:
        v_start = min(v0, vmax)
    if T > 1e-12 * (1.0 + end - t0):
        pieces += _solve_compiled(T, L, v_start, vc, min(vmin, v_start, vc), vmax, a, d)
    return from_pieces(t0, v0, pieces, end)


@CONTROLLERS.register("analytic")
class AnalyticController(Controller):
    """Energy-optimal arrival at the planned time (docs/controllers.md), re-solved when the plan changes;
    behind a same-lane CAV it keeps the paper's rear-end constraint with a constrained arc
    (`cavsumo.control.following`).

    Each step the CAV is given the plan's speed one step ahead; with ballistic stepping
    SUMO realises exactly that speed, so the plan is tracked without feedback gains.
    """

    tracks_plan = True  # `command` below: the loop computes it inline

    def __init__(self) -> None:
        kernels.warm()  # its solve and the rear-end checks of its plans, compiled (cavsumo.control.kernels)

    def plan(
        self,
        *,
        t0: float,
        distance: float,
        speed: float,
        arrival_time: float,
        final_speed: float,
        limits: Limits,
        leader: LeaderPath | None = None,
        spacing: float = 0.0,
    ) -> Trajectory:
        return follow_plan(
            energy_optimal,
            t0=t0,
            distance=distance,
            speed=speed,
            arrival_time=arrival_time,
            final_speed=final_speed,
            limits=limits,
            leader=leader,
            spacing=spacing,
        )

    def command(
        self,
        *,
        t: float,
        dt: float,
        distance: float,
        speed: float,
        trajectory: Trajectory,
        leader_gap: float | None,
        leader_speed: float | None,
        limits: Limits,
    ) -> float:
        return (trajectory.velocity(t + dt) - speed) / dt
