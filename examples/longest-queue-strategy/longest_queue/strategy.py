"""Longest queue first: a crossing-sequence strategy written against `cavsumo.api` only.

Every `period_s` the lanes are ranked by the number of free (not committed) CAVs queued on
them; the longest queue crosses first, then the next, and so on. Committed CAVs keep
their place and time in front. Between replanning instants the CAVs that enter the zone
are appended to the plan, as FIFO does. An order that would make a CAV later than it can
still arrive is not taken: the current plan (new CAVs appended) is kept instead.
"""

from __future__ import annotations

from cavsumo.api import (
    CrossingPlan,
    Strategy,
    ZoneSnapshot,
    append_new,
    feasible,
    fixed_prefix,
    free_lanes,
    plan_of,
)


class LongestQueueFirst(Strategy):
    """Time-driven: the lane with the most free CAVs crosses first, every period."""

    parameter_docs = {
        "period_s": "replanning period (s)",
        "queue_m": "count only the free CAVs this close to the stop line (m); 0 = the whole control zone",
    }

    def __init__(self, *, period_s: float = 2.0, queue_m: float = 0.0) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if not queue_m >= 0:
            raise ValueError(f"queue_m must be >= 0, got {queue_m}")
        self.period_s = float(period_s)
        self.queue_m = float(queue_m)

    def queue_length(self, snapshot: ZoneSnapshot, members: list[int]) -> int:
        """How many of a lane's free CAVs count as its queue."""
        if self.queue_m == 0:
            return len(members)
        return sum(1 for i in members if snapshot.vehicles[i].distance_m <= self.queue_m)

    def plan(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        if snapshot.reason != "period":  # CAVs entered between two periods: append them
            return append_new(snapshot)
        problem = snapshot.problem
        # free CAVs per lane, nearest to the stop line first; a lane always crosses in that order
        lanes = free_lanes(snapshot)
        # longest queue first; on a tie, the lane whose head is nearest the stop line
        ranked = sorted(
            lanes.values(), key=lambda m: (-self.queue_length(snapshot, m), snapshot.vehicles[m[0]].distance_m, m[0])
        )
        # committed CAVs first (they keep their times), then every free CAV lane by lane
        order = fixed_prefix(snapshot) + tuple(i for members in ranked for i in members)
        plan = plan_of(problem, order, 1)  # each CAV as early as the headways allow in this order
        if not feasible(problem, plan.order, plan.arrivals):
            kept = append_new(snapshot)  # keep the current plan, the new CAVs appended
            return CrossingPlan(kept.order, kept.arrivals, kept.objective_s, 2)
        return plan
