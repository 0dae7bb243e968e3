"""Exact crossing sequence by branch and bound (docs/strategies.md "Exact", strategy "exact").

The search space is the one every sequencing strategy works in: committed CAVs form a
fixed prefix (at their fixed times, in `fixed_prefix` order); the free CAVs follow, and
within a lane their order never changes. A tree node is a partial sequence of the free
CAVs, a child appends the next free CAV of one lane (only lane heads are eligible), a
leaf is a complete sequence whose arrival times are the walk of docs/model.md "Scheduling" (`place`).
The objective is J = Σ (a_i − reference_i) over counted CAVs; a sequence is feasible
when every free CAV arrives no later than its latest time.

Depth-first branch and bound, made exact and fast by:

- **Lower bound.** From a node's state (resource free times `free_z`, last arrival per
  lane), every remaining CAV i arrives at least at
  `lb_i = max(σ̂_i, lb_prev_same_lane + rear, max_z (free_z − o_iz))`: free times and lane
  last arrivals only grow along a sequence, and the lane order is fixed. The node is
  pruned when `g + Σ_counted (lb_i − ref_i)` cannot beat the incumbent, and when some
  `lb_i` already exceeds `latest_i` (times only grow, so that CAV is late in every
  completion). The lane heads' `lb` are their exact arrival times as children.
  A second bound (used when every free CAV is counted) relaxes each resource z to a
  single machine: the remaining users reach z at `t_j ≥ lb_j + o_jz`, one after the
  other at least `min clearance` apart; with equal gaps, taking them in release order
  gives the least k-th passage time for every k, so `Σ t_j ≥ Σ` of that schedule. The
  node bound is the lane bound plus the largest such excess over the resources.
- **Incumbent and child order.** The incumbent starts as the best feasible one of the
  reference sequence (the current plan with the new CAVs appended: `fixed_prefix` then
  the free CAVs in `reference_order`) and the greedy sequence (earliest arrival first),
  hence the result is never worse than the current plan. The Python kernel visits
  children earliest arrival first, so its first dive is the greedy sequence. The
  compiled kernel first improves the incumbent with randomised greedy rollouts (fixed
  seed) and a best-reinsertion local search, visits children by increasing lower
  bound (ties: earliest arrival, then vehicle index), and when the search is long
  (2000 nodes) runs a bound-guided beam search once for a better incumbent.
- **Dominance.** Nodes with the same set of placed CAVs (the same per-lane pointer
  vector) have the same remaining CAVs; the future cost and feasibility of a completion
  are monotone in the state. A node whose cost and every state value are ≥ another's is
  dominated; a Pareto list of states is kept per pointer vector. State values are first
  clipped to what can still matter: `free_z` below `min (σ̂_i + o_iz)` over the remaining
  users of z can never bind (nor can a lane's last arrival below `σ̂_head − rear`), so
  it is raised to that threshold, and values nobody remaining reads are dropped. Two
  nodes with equal clipped states have identical futures, so this is exact and makes
  the many interleavings of non-interacting CAVs collapse onto one node. (A stored
  state always belongs to a finished subtree: the only unfinished node at a depth is
  the one being tested, so pruning by it is safe even when the search stops early.)

Two kernels run this search (`kernel`): "python", the recursive pure-Python reference
below, and "compiled", the numba kernel of `cavsumo.scheduling.exact_kernel`: an
explicit-stack search run in chunks of nodes (the clock read between chunks), a hash
table of Pareto states for the dominance test, and three tightenings — the
single-resource excess summed over a partition of the CAVs among the resources,
clipping at each CAV's root lane bound instead of σ̂, and children visited by bound.
Both are exact and give the same optimal objective; among equally good sequences they
may return different ones (the compiled kernel's `mirror` mode reproduces the
reference node for node, for tests). The compiled module, and numba, is imported only
when that kernel is used; `Exact` warms it up when created.

If no feasible complete sequence exists the reference plan is returned (the simulation
then handles the late CAVs as it does for any strategy). With `budget_ms > 0` the search
is anytime: it stops when the budget is spent and returns the best sequence found (at
least as good as the reference and the greedy seeds). `bound_s` is a lower bound on the
optimum J*: the objective itself when optimal; after a stop, the minimum of the
incumbent and the bounds of the unexplored nodes (the compiled kernel: every unvisited
child on its stack; the Python kernel: the interrupted nodes of the current path).
Deterministic: ties are broken by vehicle index. `sequences_evaluated` counts complete
sequences whose objective was computed: the seeds plus the leaves the search reached.

The reference seed is taken as given (free CAVs in reference order after the fixed
prefix); if it ever broke the lane order it would lie outside the tree and could only
be returned as it is, never improved upon by a worse tree sequence.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass

from cavsumo.scheduling.compiled import check_kernel, warm_up
from cavsumo.scheduling.schedule import EPS, ScheduleState, SchedulingProblem, place
from cavsumo.strategies.base import (
    STRATEGIES,
    CrossingPlan,
    Strategy,
    ZoneSnapshot,
    fixed_prefix,
    free_lanes,
    plan_of,
    reference_order,
)

INF = math.inf
NEG_INF = -math.inf
COST_TOL = 1e-10  # costs closer than this count as equal (sums in another order differ by ~1e-14)
CHECK_EVERY = 16  # nodes between two looks at the clock when a budget is set (Python kernel)


@dataclass(frozen=True)
class ExactResult:
    """Outcome of one search: the best complete sequence and how it was found."""

    order: tuple[int, ...]  # fixed prefix + free part
    objective_s: float  # J of `order` (inf when no feasible sequence exists)
    feasible: bool  # whether `order` is feasible (False: no feasible sequence was found)
    optimal: bool  # the search finished: `order` is optimal (or none is feasible)
    sequences_evaluated: int  # seeds + leaves reached
    nodes: int  # tree nodes expanded
    bound_s: float  # lower bound on the optimal J (== objective_s when optimal)
    elapsed_ms: float  # wall time of the search


def _compiled_module():
    """The compiled search, imported and warmed up on first use (numba loads only here)."""
    from cavsumo.scheduling import exact_kernel

    warm_up("exact", exact_kernel.warm)
    return exact_kernel


def search(
    snapshot: ZoneSnapshot, *, budget_ms: float = 1000.0, kernel: str = "compiled", node_limit: int = 0
) -> ExactResult:
    """Branch and bound over the lane-head tree of `snapshot` (see the module docstring).
    `node_limit` > 0 also stops the search after about that many nodes (a budget that
    does not depend on the machine, for tests)."""
    check_kernel(kernel)
    module = _compiled_module() if kernel == "compiled" else None
    t_start = time.perf_counter()
    problem = snapshot.problem
    prefix = fixed_prefix(snapshot)
    lanes_map = free_lanes(snapshot)
    reference_free = [i for i in reference_order(snapshot) if problem.fixed[i] is None]
    lanes = [lanes_map[k] for k in sorted(lanes_map)]
    deadline = t_start + budget_ms / 1000.0 if budget_ms > 0 else INF
    g0, free0, ll0, V = _prepare(problem, prefix, lanes)
    if module is not None:
        out = module.search(
            V,
            free0,
            ll0,
            g0,
            problem.rear_headway,
            problem.n_resources,
            reference_free,
            deadline,
            node_limit=node_limit,
        )
    else:
        out = _search(problem, lanes, V, g0, free0, ll0, reference_free, deadline, node_limit)
    best_seq, best_g, finished, evaluated, nodes, bound = out
    elapsed_ms = (time.perf_counter() - t_start) * 1000.0
    if best_seq is None:
        order = tuple(prefix) + tuple(reference_free)
        return ExactResult(order, INF, False, finished, evaluated, nodes, INF if finished else bound, elapsed_ms)
    order = tuple(prefix) + tuple(best_seq)
    bound = best_g if finished else min(bound, best_g)
    return ExactResult(order, best_g, True, finished, evaluated, nodes, bound, elapsed_ms)


def prove(snapshot: ZoneSnapshot, *, budget_s: float, kernel: str = "compiled") -> ExactResult:
    """Search `snapshot` for at most `budget_s` seconds (0: no limit), the kernel warmed up
    beforehand; `optimal` says whether optimality was proven within the budget."""
    check_kernel(kernel)
    if kernel == "compiled":
        _compiled_module()
    return search(snapshot, budget_ms=budget_s * 1000.0, kernel=kernel)


def _prepare(problem: SchedulingProblem, prefix: tuple[int, ...], lanes: list[list[int]]):
    """Cost g0 and state (resource free times, lane last arrivals) after the fixed prefix,
    and per lane position (vehicle, σ̂, latest + EPS, counted, reference, uses, clearance)."""
    st = ScheduleState.start(problem)
    g0 = 0.0
    for i in prefix:
        a = place(problem, st, i)
        if problem.counted[i]:
            g0 += a - problem.reference[i]
    free0 = [float(x) for x in st.free]
    ll0 = [st.lane_last.get(problem.lane[v[0]], NEG_INF) for v in lanes]
    V = [
        [
            (
                i,
                problem.earliest[i],
                problem.latest[i] + EPS,
                problem.counted[i],
                problem.reference[i],
                problem.uses[i],
                problem.clearance[i],
            )
            for i in lane
        ]
        for lane in lanes
    ]
    return g0, free0, ll0, V


def _search(
    problem: SchedulingProblem,
    lanes: list[list[int]],
    V: list,
    g0: float,
    free0: list[float],
    ll0: list[float],
    reference_free: list[int],
    deadline: float,
    node_limit: int = 0,
):
    """The pure-Python kernel: (free part or None, cost, finished, sequences, nodes, bound)."""
    rear = problem.rear_headway
    earliest, latest, ref = problem.earliest, problem.latest, problem.reference
    counted, uses_of, clearance = problem.counted, problem.uses, problem.clearance
    n_res = problem.n_resources
    n_lanes = len(lanes)
    lane_pos = {lane: k for k, lane in enumerate(problem.lane[v[0]] for v in lanes)}
    sizes = [len(v) for v in V]
    n_free = sum(sizes)
    # suffix minima of σ̂_i + o_iz per lane position and resource (clipping thresholds)
    sufmin: list[list[list[float]]] = []
    for lane in V:
        rows = [[INF] * n_res for _ in range(len(lane) + 1)]
        for k in range(len(lane) - 1, -1, -1):
            row = list(rows[k + 1])
            _, e, _, _, _, uses, _ = lane[k]
            for z, o in uses:
                if e + o < row[z]:
                    row[z] = e + o
            rows[k] = row
        sufmin.append(rows)
    # single-resource relaxation: the remaining users of z pass it one at a time, at
    # least min clearance apart (valid for the objective when every free CAV counts)
    pmin = [INF] * n_res
    for lane in V:
        for _, _, _, _, _, uses, c in lane:
            for z, _ in uses:
                if c < pmin[z]:
                    pmin[z] = c
    resource_bound = all(x[3] for lane in V for x in lane)
    lane_range = range(n_lanes)
    res_range = range(n_res)

    def walk(seq: list[int]) -> tuple[float, bool]:
        """Cost (with g0) and feasibility of a complete free part, same arithmetic as the search."""
        free = list(free0)
        ll = list(ll0)
        g = g0
        ok = True
        for i in seq:
            l = lane_pos[problem.lane[i]]
            a = earliest[i]
            t = ll[l] + rear
            if t > a:
                a = t
            for z, o in uses_of[i]:
                t = free[z] - o
                if t > a:
                    a = t
            if a > latest[i] + EPS:
                ok = False
            c = clearance[i]
            for z, o in uses_of[i]:
                t = a + o + c
                if t > free[z]:
                    free[z] = t
            if a > ll[l]:
                ll[l] = a
            if counted[i]:
                g += a - ref[i]
        return g, ok

    def greedy() -> list[int]:
        free = list(free0)
        ll = list(ll0)
        ptr = [0] * n_lanes
        seq: list[int] = []
        for _ in range(n_free):
            best = None
            for l in lane_range:
                k = ptr[l]
                if k == sizes[l]:
                    continue
                i, e, _, _, _, uses, _ = V[l][k]
                a = e
                t = ll[l] + rear
                if t > a:
                    a = t
                for z, o in uses:
                    t = free[z] - o
                    if t > a:
                        a = t
                if best is None or (a, i) < best[:2]:
                    best = (a, i, l)
            a, i, l = best  # type: ignore[misc]
            _, _, _, _, _, uses, c = V[l][ptr[l]]
            for z, o in uses:
                t = a + o + c
                if t > free[z]:
                    free[z] = t
            if a > ll[l]:
                ll[l] = a
            ptr[l] += 1
            seq.append(i)
        return seq

    # seeds: the reference (current plan + new CAVs) and the greedy sequence
    best_g = INF
    best_seq: list[int] | None = None
    seeds = [reference_free, greedy()]
    for seq in seeds:
        g, ok = walk(seq)
        if ok and g < best_g - COST_TOL:
            best_g, best_seq = g, list(seq)
    evaluated = len(seeds)

    memo: dict[tuple[int, ...], list[tuple[float, tuple[float, ...]]]] = {}
    seq: list[int] = []
    nodes = 0
    leaves = 0
    stopped = False
    open_lb = INF  # when stopped: min of the bounds of the nodes left unfinished

    def dfs(ptr: list[int], free: list[float], ll: list[float], g: float, depth: int) -> None:
        nonlocal best_g, best_seq, nodes, leaves, stopped, open_lb
        if depth == n_free:
            leaves += 1
            if g < best_g - COST_TOL:
                best_g, best_seq = g, list(seq)
            return
        nodes += 1
        if (node_limit and nodes > node_limit) or (
            deadline != INF and nodes % CHECK_EVERY == 0 and time.perf_counter() >= deadline
        ):
            stopped = True
            return
        # lower bound of the remaining CAVs (and the lane heads' exact arrivals)
        h = g
        heads = []
        rel: list[list[float]] = [[] for _ in res_range]
        for l in lane_range:
            k = ptr[l]
            lane = V[l]
            size = sizes[l]
            if k == size:
                continue
            prev = ll[l] + rear
            first = True
            while k < size:
                i, e, lat, cnt, r, uses, _ = lane[k]
                a = e if e > prev else prev
                for z, o in uses:
                    t = free[z] - o
                    if t > a:
                        a = t
                if a > lat:
                    return  # late in every completion
                if cnt:
                    h += a - r
                for z, o in uses:
                    rel[z].append(a + o)
                if first:
                    heads.append((a, i, l))
                    first = False
                prev = a + rear
                k += 1
        if h >= best_g - COST_TOL:
            return
        node_lb = h
        if resource_bound:
            extra = 0.0
            for z in res_range:
                rz = rel[z]
                if len(rz) < 2:
                    continue
                rz.sort()
                p = pmin[z]
                t = rz[0] - p
                x = 0.0
                for rk in rz:
                    t += p
                    if rk > t:
                        t = rk
                    else:
                        x += t - rk
                if x > extra:
                    extra = x
            if h + extra >= best_g - COST_TOL:
                return
            node_lb = h + extra
        # dominance among nodes with the same placed set, on the clipped state
        thr = [INF] * n_res
        for l in lane_range:
            row = sufmin[l][ptr[l]]
            for z in res_range:
                if row[z] < thr[z]:
                    thr[z] = row[z]
        vec = []
        for z in res_range:
            tz = thr[z]
            if tz == INF:
                vec.append(NEG_INF)
            else:
                fz = free[z]
                vec.append(fz if fz > tz else tz)
        for l in lane_range:
            k = ptr[l]
            if k == sizes[l]:
                vec.append(NEG_INF)
            else:
                floor = V[l][k][1] - rear
                x = ll[l]
                vec.append(x if x > floor else floor)
        key = tuple(ptr)
        front = memo.get(key)
        if front is None:
            memo[key] = [(g, tuple(vec))]
        else:
            for g2, v2 in front:
                if g2 <= g + COST_TOL:
                    for x, y in zip(v2, vec):
                        if x > y:
                            break
                    else:
                        return  # dominated
            keep = []
            for g2, v2 in front:
                if g <= g2 + COST_TOL:
                    for x, y in zip(vec, v2):
                        if x > y:
                            keep.append((g2, v2))
                            break
                else:
                    keep.append((g2, v2))
            keep.append((g, tuple(vec)))
            memo[key] = keep
        # children: earliest arrival first
        heads.sort()
        for a, i, l in heads:
            _, _, _, cnt, r, uses, c = V[l][ptr[l]]
            nfree = list(free)
            for z, o in uses:
                t = a + o + c
                if t > nfree[z]:
                    nfree[z] = t
            nll = list(ll)
            if a > nll[l]:
                nll[l] = a
            nptr = list(ptr)
            nptr[l] += 1
            seq.append(i)
            dfs(nptr, nfree, nll, g + (a - r if cnt else 0.0), depth + 1)
            seq.pop()
            if stopped:
                if node_lb < open_lb:
                    open_lb = node_lb  # the rest of this node's subtree is unexplored
                return

    if n_free:
        # the memo holds many tuples: a collection while it lives (even the first one
        # after the search) traverses them all, tens of ms, so the collector waits and
        # the memo is freed (by reference counting) before it runs again
        collecting = gc.isenabled()
        gc.disable()
        try:
            dfs([0] * n_lanes, free0, ll0, g0, 0)
        finally:
            memo.clear()
            if collecting:
                gc.enable()
    bound = best_g if not stopped else min(best_g, open_lb)
    return best_seq, best_g, not stopped, evaluated + leaves, nodes, bound


@STRATEGIES.register("exact")
class Exact(Strategy):
    """Time-driven optimal sequencing by branch and bound (optionally budgeted, anytime)."""

    parameter_docs = {
        "budget_ms": "wall-time budget per decision (ms); 0 = no limit (proven optimum). "
        "When spent, the best sequence found so far is used",
        "period_s": "replanning period T (s); the optimum is also recomputed whenever CAVs arrive",
        "kernel": "search implementation: compiled (numba, warmed up when the strategy is created) "
        "or python (the pure-Python reference); both find the same optimum",
    }

    def __init__(self, *, budget_ms: float = 1000.0, period_s: float = 2.0, kernel: str = "compiled") -> None:
        if not budget_ms >= 0:
            raise ValueError(f"budget_ms must be >= 0, got {budget_ms}")
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.kernel = check_kernel(kernel)
        self.budget_ms = float(budget_ms)
        self.period_s = float(period_s)
        self.last_result: ExactResult | None = None
        self.warmup_s = 0.0  # compile / cache-load seconds spent creating this instance
        if kernel == "compiled":
            from cavsumo.scheduling import exact_kernel

            self.warmup_s = warm_up("exact", exact_kernel.warm)

    def plan(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        result = search(snapshot, budget_ms=self.budget_ms, kernel=self.kernel)
        self.last_result = result
        return plan_of(snapshot.problem, result.order, result.sequences_evaluated)
