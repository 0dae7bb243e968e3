"""Modified FIFO (paper §III-A): periodically order CAVs by distance to the stop line.

Time-driven: every `period_s` the free CAVs are sorted by their distance to the stop
line (committed CAVs keep their place and time) and the arrival times recomputed.
Between replanning instants a new CAV is appended, as in FIFO. A distance order
that would be infeasible is not taken: the current plan (new CAVs appended) is kept.
"""

from __future__ import annotations

from cavsumo.strategies.base import (
    STRATEGIES,
    CrossingPlan,
    Strategy,
    ZoneSnapshot,
    append_new,
    evaluate,
    fixed_prefix,
    plan_of,
)


@STRATEGIES.register("modified-fifo")
class ModifiedFifo(Strategy):
    """Time-driven: order by distance to the stop line every period."""

    parameter_docs = {"period_s": "replanning period T (s)"}

    def __init__(self, *, period_s: float = 2.0) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = float(period_s)

    def plan(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        if snapshot.reason != "period":
            return append_new(snapshot)
        problem = snapshot.problem
        prefix = fixed_prefix(snapshot)
        free = [i for i in range(len(snapshot.vehicles)) if problem.fixed[i] is None]
        free.sort(key=lambda i: (snapshot.vehicles[i].distance_m, problem.lane[i], i))
        order = prefix + tuple(free)
        _, _, ok = evaluate(problem, order)
        if not ok:
            fallback = append_new(snapshot)
            return CrossingPlan(fallback.order, fallback.arrivals, fallback.objective_s, 2)
        return plan_of(problem, order, 1)
