"""A strategy defined outside cavsumo's package, named as `tests.plugin_example:LongestQueueFirst`
(tests/test_plugins.py), and classes that must be refused as plug-ins."""

from __future__ import annotations

from cavsumo.scheduling.schedule import arrival_times, feasible
from cavsumo.strategies.base import CrossingPlan, Strategy, ZoneSnapshot, append_new, fixed_prefix, free_lanes, plan_of


class LongestQueueFirst(Strategy):
    """Every period: the lane with the most free CAVs crosses first, then the next; new CAVs
    are appended in between. An infeasible order is not taken (the current plan is kept)."""

    parameter_docs = {"period_s": "replanning period (s)"}

    def __init__(self, *, period_s: float = 2.0) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = float(period_s)

    def plan(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        if snapshot.reason != "period":
            return append_new(snapshot)
        lanes = sorted(free_lanes(snapshot).values(), key=lambda members: (-len(members), members[0]))
        order = fixed_prefix(snapshot) + tuple(i for members in lanes for i in members)
        if not feasible(snapshot.problem, order, arrival_times(snapshot.problem, order)):
            return append_new(snapshot)
        return plan_of(snapshot.problem, order, 1)


class NotAStrategy:
    """Has plan() but does not subclass Strategy."""

    def plan(self, snapshot):  # pragma: no cover - never called
        return append_new(snapshot)


class PositionalStrategy(Strategy):
    """Its constructor takes a positional parameter without a default."""

    def __init__(self, period_s) -> None:  # pragma: no cover - refused before construction
        self.period_s = period_s
