"""The strategy contract: a pure function from a zone snapshot to a crossing plan.

Strategies never touch SUMO. The simulation layer builds a `ZoneSnapshot` (who is in
the control zone, their state, the scheduling data and the current plan) and applies
the returned `CrossingPlan` (order and arrival times at the stop line).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from cavsumo.registry import Registry
from cavsumo.scheduling.schedule import (
    ScheduleState,
    SchedulingProblem,
    arrival_times,
    feasible,
    objective,
    occupy,
    place,
)


@dataclass(frozen=True)
class ZoneVehicle:
    """One CAV inside the control zone or the junction at snapshot time."""

    vehicle_id: str
    lane: int
    movement: int
    distance_m: float
    speed: float
    t_enter: float
    in_junction: bool
    committed: bool
    planned: float | None


@dataclass(frozen=True)
class ZoneSnapshot:
    """What a strategy sees; vehicle i of `vehicles` is index i of `problem`.

    `current_order` lists the already planned CAVs in plan order; `new` the CAVs
    without a plan, in order of control-zone entry. `reason` is "arrival" (CAVs
    entered) or "period" (a time-driven replanning instant).
    """

    t: float
    reason: str
    vehicles: tuple[ZoneVehicle, ...]
    problem: SchedulingProblem
    current_order: tuple[int, ...]
    new: tuple[int, ...]


@dataclass(frozen=True)
class CrossingPlan:
    """A crossing order (vehicle indices) with each CAV's planned stop-line arrival."""

    order: tuple[int, ...]
    arrivals: tuple[float, ...]
    objective_s: float
    sequences_evaluated: int


class Strategy:
    """Base class: subclasses set `period_s` (None = event-driven) and implement plan()."""

    name: ClassVar[str] = ""
    period_s: float | None = None

    def plan(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        raise NotImplementedError


STRATEGIES: Registry[Strategy] = Registry("strategy", context=("seed",), group="cavsumo.strategies", base=Strategy)


def append_new(snapshot: ZoneSnapshot) -> CrossingPlan:
    """Keep every planned CAV's time and append the new CAVs in entry order (FIFO rule)."""
    problem = snapshot.problem
    state = ScheduleState.start(problem)
    arrivals: list[float] = []
    for i in snapshot.current_order:
        a = snapshot.vehicles[i].planned
        assert a is not None, "a planned CAV has no planned time"
        occupy(problem, state, i, a)
        arrivals.append(a)
    for i in snapshot.new:
        arrivals.append(place(problem, state, i))
    order = snapshot.current_order + snapshot.new
    return CrossingPlan(order, tuple(arrivals), objective(problem, order, arrivals), 1)


def reference_order(snapshot: ZoneSnapshot) -> tuple[int, ...]:
    """The current plan with the new CAVs appended: the sequence every strategy must beat."""
    return snapshot.current_order + snapshot.new


def fixed_prefix(snapshot: ZoneSnapshot) -> tuple[int, ...]:
    """Committed CAVs (fixed times) in plan order; every free CAV is sequenced after them."""
    fixed = snapshot.problem.fixed
    return tuple(i for i in reference_order(snapshot) if fixed[i] is not None)


def free_lanes(snapshot: ZoneSnapshot) -> dict[int, list[int]]:
    """Free CAVs per lane, nearest to the stop line first (same-lane order never changes)."""
    fixed = snapshot.problem.fixed
    lanes: dict[int, list[int]] = {}
    free = [i for i in range(len(snapshot.vehicles)) if fixed[i] is None]
    for i in sorted(free, key=lambda i: (snapshot.vehicles[i].distance_m, i)):
        lanes.setdefault(snapshot.problem.lane[i], []).append(i)
    return lanes


def evaluate(problem: SchedulingProblem, order: tuple[int, ...]) -> tuple[list[float], float, bool]:
    """Arrival times, objective and feasibility of one complete sequence."""
    arrivals = arrival_times(problem, order)
    return arrivals, objective(problem, order, arrivals), feasible(problem, order, arrivals)


def plan_of(problem: SchedulingProblem, order: tuple[int, ...], sequences_evaluated: int) -> CrossingPlan:
    arrivals = arrival_times(problem, order)
    return CrossingPlan(tuple(order), tuple(arrivals), objective(problem, order, arrivals), sequences_evaluated)
