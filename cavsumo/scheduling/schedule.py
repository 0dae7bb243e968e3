"""Arrival times of a given crossing sequence (docs/model.md "Scheduling"), without SUMO.

A sequence fixes, for every conflict resource, the order in which CAVs use it. Walking
the sequence once and keeping, per resource, the time it becomes free (last use plus
the headway after that user) and, per lane, the last arrival gives each CAV's earliest
arrival consistent with every headway: O(n·|Z_i|).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

EPS = 1e-9


@dataclass(frozen=True)
class SchedulingProblem:
    """Per-vehicle data (index i) that fix the arrival times of any sequence.

    Times are absolute simulation seconds. `uses[i]` lists (resource, time offset from
    the stop line) pairs; `clearance[i]` is the lateral headway a resource needs after
    CAV i; `fixed[i]` is a committed arrival time (None where the strategy may move it);
    `counted[i]` says whether CAV i's delay enters the objective (not yet in the junction).
    `resource_free` and `lane_last` carry reservations of CAVs that already left the
    snapshot (a resource stays busy for the headway after its last user passed).
    """

    lane: tuple[int, ...]
    earliest: tuple[float, ...]
    latest: tuple[float, ...]
    reference: tuple[float, ...]
    uses: tuple[tuple[tuple[int, float], ...], ...]
    clearance: tuple[float, ...]
    rear_headway: float
    fixed: tuple[float | None, ...]
    counted: tuple[bool, ...]
    n_resources: int
    resource_free: tuple[float, ...] = ()
    lane_last: tuple[tuple[int, float], ...] = ()

    def __post_init__(self) -> None:
        if self.resource_free and len(self.resource_free) != self.n_resources:
            raise ValueError(
                f"SchedulingProblem.resource_free has {len(self.resource_free)} entries, expected {self.n_resources}"
            )
        n = len(self.lane)
        for name in ("earliest", "latest", "reference", "uses", "clearance", "fixed", "counted"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"SchedulingProblem.{name} has {len(getattr(self, name))} entries, expected {n}")

    @property
    def size(self) -> int:
        return len(self.lane)


@dataclass
class ScheduleState:
    """Resource free times and last arrival per lane after a prefix of a sequence."""

    free: list[float]
    lane_last: dict[int, float]

    @classmethod
    def start(cls, problem: SchedulingProblem) -> ScheduleState:
        """The state before the first CAV of a sequence (earlier reservations included)."""
        free = list(problem.resource_free) if problem.resource_free else [-math.inf] * problem.n_resources
        return cls(free, dict(problem.lane_last))

    def copy(self) -> ScheduleState:
        return ScheduleState(list(self.free), dict(self.lane_last))


def earliest_after(
    state: ScheduleState, *, lane: int, earliest: float, uses: Sequence[tuple[int, float]], rear_headway: float
) -> float:
    """Earliest arrival, no sooner than `earliest`, of a CAV on `lane` using `uses` (resource,
    offset s) after everything already in `state`."""
    a = earliest
    last = state.lane_last.get(lane)
    if last is not None and last + rear_headway > a:
        a = last + rear_headway
    free = state.free
    for z, off in uses:
        t = free[z] - off
        if t > a:
            a = t
    return a


def reserve(
    state: ScheduleState, *, lane: int, arrival: float, uses: Sequence[tuple[int, float]], clearance: float
) -> None:
    """Record a CAV arriving at `arrival`: its resources and its lane are busy after it."""
    free = state.free
    for z, off in uses:
        t = arrival + off + clearance
        if t > free[z]:
            free[z] = t
    last = state.lane_last.get(lane)
    if last is None or arrival > last:
        state.lane_last[lane] = arrival


def earliest_in(problem: SchedulingProblem, state: ScheduleState, i: int) -> float:
    """Earliest arrival of CAV i after everything already in `state`."""
    return earliest_after(
        state,
        lane=problem.lane[i],
        earliest=problem.earliest[i],
        uses=problem.uses[i],
        rear_headway=problem.rear_headway,
    )


def occupy(problem: SchedulingProblem, state: ScheduleState, i: int, a: float) -> None:
    """Record CAV i arriving at time a: its resources and its lane are busy after it."""
    reserve(state, lane=problem.lane[i], arrival=a, uses=problem.uses[i], clearance=problem.clearance[i])


def place(problem: SchedulingProblem, state: ScheduleState, i: int) -> float:
    """Schedule CAV i after everything in `state` (a committed CAV keeps its time)."""
    fixed = problem.fixed[i]
    a = fixed if fixed is not None else earliest_in(problem, state, i)
    occupy(problem, state, i, a)
    return a


def arrival_times(problem: SchedulingProblem, order: Sequence[int], state: ScheduleState | None = None) -> list[float]:
    """Arrival time of each CAV in `order` (same positions as `order`)."""
    st = state if state is not None else ScheduleState.start(problem)
    return [place(problem, st, i) for i in order]


def objective(problem: SchedulingProblem, order: Sequence[int], arrivals: Sequence[float]) -> float:
    """J = sum of (a_i - sigma_i) over counted CAVs (docs/model.md "Scheduling")."""
    return sum(a - problem.reference[i] for i, a in zip(order, arrivals) if problem.counted[i])


def feasible(problem: SchedulingProblem, order: Sequence[int], arrivals: Sequence[float]) -> bool:
    """Every free CAV arrives no later than it still can."""
    return all(problem.fixed[i] is not None or a <= problem.latest[i] + EPS for i, a in zip(order, arrivals))


def violations(
    problem: SchedulingProblem, order: Sequence[int], arrivals: Sequence[float], tol: float = 1e-6
) -> list[str]:
    """Everything wrong with a plan: used by contract tests and as a run-time check."""
    out: list[str] = []
    if sorted(order) != list(range(problem.size)):
        out.append("order is not a permutation of the zone CAVs")
        return out
    by_vehicle = dict(zip(order, arrivals))
    lanes: dict[int, list[int]] = {}
    for i in order:
        lanes.setdefault(problem.lane[i], []).append(i)
        if problem.fixed[i] is None and by_vehicle[i] < problem.earliest[i] - tol:
            out.append(f"CAV {i} arrives at {by_vehicle[i]:.3f} before its earliest {problem.earliest[i]:.3f}")
        if problem.fixed[i] is not None and abs(by_vehicle[i] - problem.fixed[i]) > tol:
            out.append(f"committed CAV {i} moved from {problem.fixed[i]:.3f} to {by_vehicle[i]:.3f}")
    for members in lanes.values():
        for a, b in zip(members, members[1:]):
            if by_vehicle[b] - by_vehicle[a] < problem.rear_headway - tol:
                out.append(f"rear headway between CAVs {a} and {b} is {by_vehicle[b] - by_vehicle[a]:.3f} s")
    start = ScheduleState.start(problem)
    for i in order:
        if problem.fixed[i] is not None:
            continue
        last = start.lane_last.get(problem.lane[i])
        if last is not None and by_vehicle[i] - last < problem.rear_headway - tol:
            out.append(f"CAV {i} arrives {by_vehicle[i] - last:.3f} s after the last CAV that left its lane")
        for z, off in problem.uses[i]:
            if by_vehicle[i] + off < start.free[z] - tol:
                out.append(f"CAV {i} reaches resource {z} before it is free at {start.free[z]:.3f}")
    users: dict[int, list[tuple[float, int]]] = {}
    for i in order:
        for z, off in problem.uses[i]:
            users.setdefault(z, []).append((by_vehicle[i] + off, i))
    for z, members in users.items():
        members.sort()
        for (ta, a), (tb, b) in zip(members, members[1:]):
            if tb - ta < problem.clearance[a] - tol:
                out.append(
                    f"resource {z}: CAV {b} follows CAV {a} after {tb - ta:.3f} s < {problem.clearance[a]:.3f} s"
                )
    return out
