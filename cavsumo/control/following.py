"""Plans that keep the rear-end constraint of the paper's problem: ``x_p(t) − x_i(t) ≥ l``.

The energy-optimal arrival (`cavsumo.control.analytic`) ignores the CAV ahead on the
same lane. That is harmless in free flow, but in a queue two CAVs with similar delays
get nearly the same plan and stop at the same spot. When the unconstrained plan would
come closer than ``l`` (length + min gap) to the leader's planned path, the follower
is planned on a constrained arc instead:

* the *shadow* of the leader, ``G(t) = X_p(t − τ) − l``, is the leader's own path moved
  back by ``l`` and delayed by ``τ`` so that it reaches the stop line exactly at the
  follower's planned arrival (the leader crosses at the crossing speed, so ``G`` does
  too). ``G`` respects every speed and acceleration bound (the leader's plan does) and
  never comes closer than ``l`` to the leader (``X_p`` never decreases);
* the follower joins the shadow with an energy-optimal arc from its current state to
  ``(G(t1), G'(t1))`` at the join time ``t1`` of least total energy whose arc also
  keeps the constraint, and then follows it to the stop line.

In a queue this is the physical behaviour: stop ``l`` behind the leader, start ``τ``
after it. Nothing here touches SUMO; the simulation layer gives each follower its
leader's planned path (docs/controllers.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cavsumo import kinematics
from cavsumo.control import kernels as _kernels
from cavsumo.control.trajectory import Limits, Piece, Trajectory, from_pieces
from cavsumo.errors import InfeasibleError

# time grid on which a plan is checked against its leader (the 0.5 m standstill margin covers what falls between)
CHECK_STEP_S = 0.2
JOIN_COARSE_S = 1.0  # candidate join times of the constrained arc: every second, then
JOIN_STEP_S = 0.25  # every quarter second around the best one
TOL_M = 0.01  # positions closer than this to the constraint still count as satisfying it (m)
LAG_S = 0.2  # the leader's stopping point is taken this much earlier (covers one step of up to 0.2 s)
JOIN_TOL_M = 0.05  # a follower this little ahead of the shadow (tracking noise) may still join it
GRACE_S = 2.0  # a plan may take this long to remove a violation it starts with
DEAD_END_SLACK_M = 1e-6  # `_Bound.dead_end` is sure only this far beyond rounding
JOIN_ENERGY_RTOL = 1e-4  # a join's energy floor must pass the best by this much (plans clamped onto a bound)


class RearEndInfeasible(InfeasibleError):
    """No plan to the requested arrival keeps the distance to the leader; `free` is the
    unconstrained plan (the simulation layer's safety check then guards the gap)."""

    def __init__(self, message: str, free: Trajectory) -> None:
        super().__init__(message)
        self.free = free


@dataclass(frozen=True)
class LeaderPath:
    """The same-lane CAV ahead in the follower's plan coordinates: ``X_p(t) = offset + path.position(t)``
    (the follower is at 0 at its planning time, the stop line is at its distance to go).
    Valid from ``path.t0`` on; after the leader's own plan ends it moves at its final speed."""

    offset: float
    path: Trajectory

    def position(self, t: np.ndarray) -> np.ndarray:
        return self.offset + positions(self.path, t)


def constant_speed(*, t0: float, speed: float) -> Trajectory:
    """A plan that holds `speed` from t0 on (a leader inside the junction)."""
    return Trajectory(t0=t0, times=(t0, t0), x=(0.0,), v=(speed,), u=(0.0,), jerk=(0.0,))


def _eval(traj: Trajectory, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`traj.position` and `traj.velocity` at many times at once."""
    times, xs, vs, us, js = traj.arrays
    t = np.asarray(t, dtype=float)
    i = np.minimum(np.maximum(np.searchsorted(times, t, side="right") - 1, 0), len(xs) - 1)
    s = np.maximum(t - times[i], 0.0)
    x, v, u, j = xs[i], vs[i], us[i], js[i]
    pos = kinematics.position(x, v, u, j, s)
    vel = kinematics.speed(v, u, j, s)
    end = traj.times[-1]
    xe, ve = traj.final_position, traj.final_speed
    after = t >= end
    pos = np.where(after, xe + ve * (t - end), pos)
    vel = np.where(after, ve, vel)
    before = t <= traj.t0
    return np.where(before, 0.0, pos), np.where(before, traj.v[0], vel)


def positions(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    """`traj.position` at many times at once."""
    return _eval(traj, t)[0]


def _grid_size(t0: float, t1: float) -> int:
    """Points of the check grid from t0 to t1 (CHECK_STEP_S apart at most, both ends included)."""
    return max(int(math.ceil((t1 - t0) / CHECK_STEP_S)), 1) + 1


def _grid(t0: float, t1: float) -> np.ndarray:
    return np.linspace(t0, t1, _grid_size(t0, t1))


def _caps_numpy(leader: LeaderPath, spacing: float, brake: float, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`_Bound`'s position and braking-point caps at the grid times `ts` (the numpy reference of
    cavsumo.control.kernels.caps)."""
    xl, _ = _eval(leader.path, ts)
    pos_cap = xl + leader.offset - spacing
    xl_lag, vl_lag = _eval(leader.path, np.maximum(ts - LAG_S, leader.path.t0))
    return pos_cap, xl_lag + leader.offset + vl_lag * vl_lag / (2 * brake) - spacing


def _first_violation_numpy(
    plan: Trajectory, ts: np.ndarray, pos_cap: np.ndarray, stop_cap: np.ndarray, brake: float
) -> int:
    """-1 when `plan` keeps the caps at the grid times `ts` (`_Bound.holds`), else the grid point
    where it breaks them most (the numpy reference of cavsumo.control.kernels.first_violation)."""
    xf, vf = _eval(plan, ts)
    viol = np.maximum(xf - pos_cap, xf + vf * vf / (2 * brake) - stop_cap)
    v0 = max(float(viol[0]), 0.0)
    kept = min(v0, JOIN_TOL_M)  # what a join of the shadow may leave stays allowed
    allow = TOL_M + kept + (v0 - kept) * np.minimum(np.maximum(1.0 - (ts - ts[0]) / GRACE_S, 0.0), 1.0)
    if (viol <= allow).all():
        return -1
    return int(np.argmax(viol - allow))


def _kernel_args(traj: Trajectory) -> tuple:
    """A plan as the compiled checks take it: its arrays, start, end position and end speed."""
    return (*traj.arrays, traj.t0, traj.final_position, traj.final_speed)


class _Bound:
    """The leader's limits on a follower's plan, on a time grid from `t0` to `t1`: the
    furthest position (``x_p − l``) and the furthest braking point (module doc).

    `compiled`: evaluated by cavsumo.control.kernels (the default), else by its numpy
    reference here; both give the same floats."""

    def __init__(
        self, leader: LeaderPath, spacing: float, brake: float, t0: float, t1: float, *, compiled: bool = True
    ) -> None:
        self.brake = brake
        self.compiled = compiled
        t1 = max(t1, t0)
        if compiled:
            self.ts = _kernels.grid(t0, t1, _grid_size(t0, t1))
            self.pos_cap, self.stop_cap = _kernels.caps(
                *_kernel_args(leader.path), leader.offset, spacing, brake, self.ts, LAG_S
            )
        else:
            self.ts = _grid(t0, t1)
            self.pos_cap, self.stop_cap = _caps_numpy(leader, spacing, brake, self.ts)
        self.hint = 0  # the grid point where the last plan checked failed most (0: none yet)

    def holds(self, plan: Trajectory, *, t_end: float | None = None) -> bool:
        """Whether `plan` keeps both limits from the grid's start to `t_end` (its end).

        A violation the plan starts with (a CAV that entered too close) only has to shrink
        within GRACE_S to the few centimetres a join of the shadow may leave (JOIN_TOL_M).
        The candidate joins of one search mostly fail where the last one failed: that grid point
        is checked first, alone (the same arithmetic as the whole grid's)."""
        end = plan.end if t_end is None else t_end
        n = max(int(np.searchsorted(self.ts, end + 1e-9, side="right")), 1)
        k = self.hint
        if 0 < k < n and self._fails_at(plan, k):
            return False
        if self.compiled:
            worst = _kernels.first_violation(
                *_kernel_args(plan), self.ts, n, self.pos_cap, self.stop_cap, self.brake, TOL_M, JOIN_TOL_M, GRACE_S
            )
        else:
            worst = _first_violation_numpy(plan, self.ts[:n], self.pos_cap[:n], self.stop_cap[:n], self.brake)
        if worst < 0:
            return True
        self.hint = worst
        return False

    def dead_end(self, v0: float) -> float:
        """The first grid time from which no plan starting at the grid's start at position 0 and
        speed v0 keeps both limits, whatever it does (inf: none such): no plan brakes harder than
        the bound's `brake` nor backs up, so it is at least as far as full braking takes it, and
        its stopping point (x + v^2 / 2b) never comes nearer than v0^2 / 2b. A join search skips
        the candidates `holds` would reject there (the same result, without their solves)."""
        ts, b = self.ts, self.brake
        v0 = max(v0, 0.0)  # as the plans start (energy_optimal)
        stop0 = v0 * v0 / (2 * b)
        v_first = max(0.0 - float(self.pos_cap[0]), stop0 - float(self.stop_cap[0]))  # `holds`' viol[0]
        if not v_first == v_first:
            return math.inf
        v_first = max(v_first, 0.0)
        kept = min(v_first, JOIN_TOL_M)
        allow = TOL_M + kept + (v_first - kept) * np.minimum(np.maximum(1.0 - (ts - ts[0]) / GRACE_S, 0.0), 1.0)
        tau = np.minimum(ts - ts[0], v0 / b)
        least = np.maximum(v0 * tau - 0.5 * b * tau * tau - self.pos_cap, stop0 - self.stop_cap)
        dead = np.flatnonzero(least > allow + DEAD_END_SLACK_M)
        return float(ts[dead[0]]) if len(dead) else math.inf

    def _fails_at(self, plan: Trajectory, k: int) -> bool:
        """Whether `plan` breaks a limit at grid point k > 0 (False when unsure: a NaN)."""
        v0 = self._violation(plan, 0)
        if not v0 == v0:
            return False
        v0 = max(v0, 0.0)
        kept = min(v0, JOIN_TOL_M)
        ts = self.ts
        allow = TOL_M + kept + (v0 - kept) * min(max(1.0 - (float(ts[k]) - float(ts[0])) / GRACE_S, 0.0), 1.0)
        return self._violation(plan, k) > allow

    def _violation(self, plan: Trajectory, k: int) -> float:
        """By how much `plan` passes the limits at grid point k (one point of `holds`' arrays)."""
        t = float(self.ts[k])
        if t <= plan.t0:  # as `_eval` reads a plan before its start
            xf, vf = 0.0, plan.v[0]
        else:
            xf, vf = plan.position(t), plan.velocity(t)
        a = xf - float(self.pos_cap[k])
        b = xf + vf * vf / (2 * self.brake) - float(self.stop_cap[k])
        return a if a >= b else b


def keeps_distance(
    plan: Trajectory, leader: LeaderPath, spacing: float, *, brake: float, t_start: float | None = None
) -> bool:
    """Whether `plan` stays `spacing` behind the leader from its start (or `t_start`) to its end,
    and could always stop `spacing` behind the point where the leader would stop braking at
    `brake` (that point as it was LAG_S earlier, so a check one simulation step late still holds)."""
    start = plan.t0 if t_start is None else max(plan.t0, t_start)
    end = max(plan.end, start)
    return _Bound(leader, spacing, brake, start, end).holds(plan, t_end=end)


def _time_at(traj: Trajectory, x: float) -> float:
    """First absolute time at which `traj` reaches position x (inf if never)."""
    if x <= 0.0:
        return traj.t0
    xe, ve = traj.final_position, traj.final_speed
    if x >= xe:
        return traj.end + (x - xe) / ve if ve > 0 else (traj.end if x <= xe + 1e-9 else math.inf)
    lo, hi = traj.t0, traj.end
    for _ in range(80):  # positions never decrease along a plan
        mid = 0.5 * (lo + hi)
        if traj.position(mid) < x:
            lo = mid
        else:
            hi = mid
    return hi


def _cut(traj: Trajectory, ta: float, tb: float) -> list[Piece]:
    """The pieces of `traj` between absolute times ta < tb (constant final speed after its end)."""
    pieces: list[Piece] = []
    for i in range(len(traj.x)):
        a, b = max(traj.times[i], ta), min(traj.times[i + 1], tb)
        if b > a:
            s = a - traj.times[i]
            pieces.append((b - a, traj.u[i] + s * traj.jerk[i], traj.jerk[i]))
    if tb > traj.end:
        pieces.append((tb - max(ta, traj.end), 0.0, 0.0))
    return pieces


def follow_plan(
    plan: Callable[..., Trajectory],
    *,
    t0: float,
    distance: float,
    speed: float,
    arrival_time: float,
    final_speed: float,
    limits: Limits,
    leader: LeaderPath | None,
    spacing: float,
) -> Trajectory:
    """`plan(...)` (an energy-optimal arrival) when it keeps `spacing` behind `leader`, else the
    least-energy join of the leader's shadow (module doc). Raises InfeasibleError when the
    arrival itself is impossible, RearEndInfeasible when only the leader prevents it."""
    free = plan(
        t0=t0, distance=distance, speed=speed, arrival_time=arrival_time, final_speed=final_speed, limits=limits
    )
    brake = -limits.a_min
    if leader is None:
        return free
    # keeps_distance(free, ...), with the bound kept for the search below when it is the same grid
    free_end = max(free.end, free.t0)
    check = _Bound(leader, spacing, brake, free.t0, free_end)
    if check.holds(free, t_end=free_end):
        return free  # the common case: one check
    lead = leader.path
    s_star = _time_at(lead, distance + spacing - leader.offset)  # the shadow reaches the stop line then
    tau = arrival_time - s_star
    if not (math.isfinite(s_star) and tau >= LAG_S - 1e-9) or abs(lead.velocity(s_star) - final_speed) > 1e-3:
        raise RearEndInfeasible(f"arrival at {arrival_time:.3f} s is too close behind the leader", free)
    first = max(t0 + CHECK_STEP_S, lead.t0 + tau)
    same_grid = free.t0 == t0 and free_end == max(arrival_time, t0)
    bound = check if same_grid else _Bound(leader, spacing, brake, t0, arrival_time)

    # each candidate is solved once (the finer searches revisit coarse ones); None: no join there
    # that keeps the distance, or none that could be the least
    tried: dict[float, tuple[float, Trajectory] | None] = {}
    # a join ending past this breaks the limits whatever its arc (a plan may end a hair before its
    # arrival time: its last grid point is then one earlier)
    dead = bound.dead_end(speed) + 1e-5
    least = math.inf  # the least energy of a join found so far

    def target(t1: float) -> tuple[float, float, list[Piece]] | None:
        """Where and how fast the shadow is at t1, and its pieces on to the stop line (None: no join there)."""
        if t1 >= dead:
            return None
        x1 = leader.offset + lead.position(t1 - tau) - spacing
        v1 = lead.velocity(t1 - tau)
        if x1 < -JOIN_TOL_M or not limits.v_min - 1e-6 <= v1 <= limits.v_max + 1e-6:
            return None
        return max(x1, 0.0), min(max(v1, limits.v_min), limits.v_max), _cut(lead, t1 - tau, s_star)

    def floor(t1: float, x1: float, v1: float, shadow: list[Piece]) -> float:
        """No join at t1 takes less energy: no arc takes less than the unconstrained optimum."""
        e = kinematics.least_energy(x1, max(speed, 0.0), v1, t1 - t0)
        return e + sum(kinematics.piece_energy(u, j, h) for h, u, j in shadow)

    def join(t1: float, x1: float, v1: float, shadow: list[Piece]) -> tuple[float, Trajectory] | None:
        """Energy and plan of joining the shadow at t1 (None: no arc there keeps the distance)."""
        try:
            arc = plan(t0=t0, distance=x1, speed=speed, arrival_time=t1, final_speed=v1, limits=limits)
        except InfeasibleError:
            return None
        if not bound.holds(arc):
            return None
        pieces = [(h, u, j) for h, u, j in zip(np.diff(arc.times), arc.u, arc.jerk)] + shadow
        joined = from_pieces(t0, speed, pieces, arrival_time, following=True)
        return joined.energy(), joined

    def found_on(times: np.ndarray) -> list[tuple[float, tuple[float, Trajectory]]]:
        """The joins at `times` that could be the least, in time order (what the search picks from:
        the first of the least). They are solved in the order of their energy floors, and one whose
        floor passes the least energy found is not solved: it would lose."""
        nonlocal least
        todo = []
        for t1 in map(float, times):
            if t1 not in tried:
                aim = target(t1)
                if aim is None:
                    tried[t1] = None
                else:
                    todo.append((floor(t1, *aim), t1, aim))
        for e_floor, t1, aim in sorted(todo, key=lambda c: c[0]):
            joined = join(t1, *aim) if e_floor <= least * (1.0 + JOIN_ENERGY_RTOL) + 1e-9 else None
            tried[t1] = joined
            if joined is not None:
                least = min(least, joined[0])
        return [(t1, tried[t1]) for t1 in map(float, times) if tried[t1] is not None]

    # coarse candidates first, then finer ones around the best
    found = found_on(np.arange(first, arrival_time - 1e-6, JOIN_COARSE_S))
    if not found:  # a join may only exist between the coarse candidates
        found = found_on(np.arange(first, arrival_time - 1e-6, JOIN_STEP_S))
    best = None
    if found:
        t_best, best = min(found, key=lambda tj: tj[1][0])
        for _, j in found_on(
            np.arange(max(first, t_best - JOIN_COARSE_S), min(t_best + JOIN_COARSE_S, arrival_time - 1e-6), JOIN_STEP_S)
        ):
            if j[0] < best[0]:
                best = j
    if best is None:
        raise RearEndInfeasible(
            f"no plan to arrive at {arrival_time:.3f} s keeps {spacing:g} m behind the leader", free
        )
    return best[1]
