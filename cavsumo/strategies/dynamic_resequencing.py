"""Dynamic Resequencing (paper Algorithm 1, Zhang & Cassandras).

Event-driven: when a CAV enters, the order of the others is kept and the new CAV is
tried at every position after its same-lane predecessor (and after every committed
CAV); the position with the lowest objective wins. The balancing factor `alpha`
(paper §V) only lets a position replace the best so far if
`J_new < J_best - alpha * J_new`, starting from the FIFO position (appended last),
so alpha > 0 trades efficiency for fairness. Arrival times of everyone after the
insertion point are recomputed, so earlier CAVs can be delayed.

`kernel = "compiled"` evaluates the insertion positions in numba
(cavsumo/scheduling/kernels.py:best_insertion), with the same arithmetic in the same
order as the "python" reference, so both return the same plan. Below PYTHON_BELOW CAVs the
compiled kernel takes the python path too: packing the snapshot into arrays costs more than
the insertion loop saves there (docs/strategies.md "Kernels").
"""

from __future__ import annotations

from cavsumo.scheduling.compiled import check_kernel
from cavsumo.scheduling.schedule import ScheduleState, feasible, objective, place
from cavsumo.strategies.base import (
    STRATEGIES,
    CrossingPlan,
    Strategy,
    ZoneSnapshot,
    evaluate,
    fixed_prefix,
    reference_order,
)

PYTHON_BELOW = 10  # CAVs in the zone under which the reference is faster than packing for the kernel


@STRATEGIES.register("dr")
class DynamicResequencing(Strategy):
    """Event-driven insertion of each new CAV at its best position."""

    parameter_docs = {
        "alpha": "balancing factor: a position must beat the best by alpha*J_new (paper §V)",
        "kernel": "compiled (numba, default) or python (the reference implementation); same plans",
    }

    def __init__(self, *, alpha: float = 0.0, kernel: str = "compiled") -> None:
        if not alpha >= 0:
            raise ValueError(f"alpha must be >= 0, got {alpha}")
        self.alpha = float(alpha)
        self.period_s = None
        self.kernel = check_kernel(kernel)
        self.warmup_s = 0.0
        if self.kernel == "compiled":
            from cavsumo.scheduling import kernels

            self.warmup_s = kernels.warm()

    def plan(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        problem = snapshot.problem
        if self.kernel == "compiled" and problem.size >= PYTHON_BELOW:
            return self._or_reference(snapshot, self._plan_compiled(snapshot))
        return self._or_reference(snapshot, self._plan_python(snapshot))

    @staticmethod
    def _or_reference(snapshot: ZoneSnapshot, plan: CrossingPlan) -> CrossingPlan:
        """`plan`, or the reference sequence (the current plan with the new CAVs appended) where the
        plan misses a latest arrival and the reference does not: inserting several new CAVs one at
        a time can leave no feasible position for a later one (the contract of docs/strategies.md)."""
        problem = snapshot.problem
        if feasible(problem, plan.order, plan.arrivals):
            return plan
        ref = reference_order(snapshot)
        arrivals, cost, ok = evaluate(problem, ref)
        if not ok:
            return plan
        return CrossingPlan(ref, tuple(arrivals), cost, plan.sequences_evaluated + 1)

    def _plan_python(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        """`plan` with the reference implementation of the insertions."""
        problem = snapshot.problem
        # the kept order, committed CAVs first (their times are fixed, everyone else is
        # scheduled after them), re-timed from the current state
        prefix = fixed_prefix(snapshot)
        order = list(prefix) + [i for i in snapshot.current_order if problem.fixed[i] is None]
        evaluated = 0 if snapshot.new else 1
        for new in snapshot.new:
            order, n = self._insert(snapshot, order, new)
            evaluated += n
        state = ScheduleState.start(problem)
        arrivals = [place(problem, state, i) for i in order]
        return CrossingPlan(tuple(order), tuple(arrivals), objective(problem, order, arrivals), evaluated)

    def _plan_compiled(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        """`plan` with the positions evaluated by the compiled kernel."""
        import numpy as np

        from cavsumo.scheduling import kernels

        problem = snapshot.problem
        pp = kernels.pack(problem)
        order = list(fixed_prefix(snapshot)) + [i for i in snapshot.current_order if problem.fixed[i] is None]
        evaluated = 0 if snapshot.new else 1
        for new in snapshot.new:
            first = self._first_position(problem, order, new)
            arr = np.array(order, dtype=np.int64)
            pos, n = kernels.best_insertion(
                arr,
                first,
                new,
                self.alpha,
                pp.free0,
                pp.lane_last0,
                pp.lane,
                pp.earliest,
                pp.latest,
                pp.reference,
                pp.weight,
                pp.fixed,
                pp.res,
                pp.off,
                pp.clearance,
                pp.rear,
            )
            evaluated += n
            order.insert(pos if pos >= 0 else len(order), new)
        arrivals, cost, _ = kernels.walk_packed(pp, order)
        return CrossingPlan(tuple(order), tuple(arrivals.tolist()), cost, evaluated)

    @staticmethod
    def _first_position(problem, order: list[int], new: int) -> int:
        """The first position `new` may take: after its same-lane predecessors and every committed CAV."""
        lane = problem.lane[new]
        first = 0
        for k, i in enumerate(order):
            if problem.lane[i] == lane or problem.fixed[i] is not None:
                first = k + 1
        return first

    def _insert(self, snapshot: ZoneSnapshot, order: list[int], new: int) -> tuple[list[int], int]:
        """Best insertion of `new` into `order`; returns the new order and sequences evaluated."""
        problem = snapshot.problem
        first = self._first_position(problem, order, new)
        # prefix states: state after order[:k] for k >= first
        state = ScheduleState.start(problem)
        prefix_arrivals: list[float] = []
        for i in order[:first]:
            prefix_arrivals.append(place(problem, state, i))
        prefix_cost = objective(problem, order[:first], prefix_arrivals)
        best_order: list[int] | None = None
        best_j = float("inf")
        evaluated = 0
        suffix = order[first:]
        # positions from the end (FIFO) towards the predecessor, as in Algorithm 1
        for pos in range(len(suffix), -1, -1):
            seq = suffix[:pos] + [new] + suffix[pos:]
            st = state.copy()
            arr = [place(problem, st, i) for i in seq]
            evaluated += 1
            if not feasible(problem, seq, arr):
                continue
            j = prefix_cost + objective(problem, seq, arr)
            if best_order is None or j < best_j - self.alpha * j:
                best_order, best_j = order[:first] + seq, j
        if best_order is None:  # nothing feasible: keep FIFO's position
            best_order = order + [new]
        return best_order, evaluated
