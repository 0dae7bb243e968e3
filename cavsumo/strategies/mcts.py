"""Monte Carlo Tree Search over crossing sequences (paper Algorithm 2, Xu et al.).

Tree node = a partial sequence of the free CAVs (committed CAVs are a fixed prefix);
a child appends the next CAV of one lane (only lane heads are eligible). Each
iteration: selection by UCB1 with a normalised score `Q ∈ [0, 1]` and the fairness
penalty of paper §V, `Q_i - beta·D_i + c·sqrt(ln n / n_i)` (`D_i` = positions of the
child's partial sequence that differ from the reference, i.e. the current plan);
expansion of one unvisited child at random; simulation of `rollouts` complete
sequences from the new node in one numpy batch; backpropagation of the batch's best
objective. The best complete sequence seen is kept; the search is seeded with the
current plan and with the greedy rollout, so it never returns a worse plan.

Rollout rules (heuristics): at every position each lane head's earliest arrival given
the partial schedule is computed; the head that reaches its resources first is taken,
with Gumbel noise of scale `temperature_s` on those times, so near-ties are explored
and close same-lane followers (which only need the rear headway) tend to go together.

Budget: `budget_ms` of wall time (the paper's 100 ms), or `iterations` when > 0
(reproducible runs: then the result depends only on the seed). All randomness comes
from a numpy Generator seeded with the run seed.

Two kernels (`kernel`): "compiled" runs the whole search in numba
(cavsumo/scheduling/mcts_kernel.py: the tree in arrays, rollouts one sequence at a
time, the clock read between chunks of iterations); "python" is this module's numpy
implementation, the reference. Both follow the same algorithm; their random streams
differ, so a seed and an iteration count fix the plan within a kernel.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field

import numpy as np

from cavsumo.scheduling.compiled import check_kernel
from cavsumo.scheduling.schedule import ScheduleState, place
from cavsumo.strategies.base import (
    STRATEGIES,
    CrossingPlan,
    Strategy,
    ZoneSnapshot,
    append_new,
    fixed_prefix,
    free_lanes,
    plan_of,
    reference_order,
)

INFEASIBLE_PENALTY = 1e6  # added per infeasible CAV so any feasible sequence wins


@dataclass
class _Node:
    """A partial sequence with the schedule state after it (for incremental rollouts)."""

    free: np.ndarray
    lane_last: np.ndarray
    ptr: np.ndarray
    cost: float
    bad: int
    prefix: list[int]
    diff: int
    depth: int
    children: dict[int, _Node] = field(default_factory=dict)
    untried: list[int] = field(default_factory=list)
    visits: int = 0
    value_sum: float = 0.0
    exhausted: bool = False


class _Arrays:
    """The snapshot's free CAVs as padded numpy arrays (dummy vehicle = index n)."""

    def __init__(self, snapshot: ZoneSnapshot) -> None:
        p = snapshot.problem
        lanes = free_lanes(snapshot)
        self.lane_ids = sorted(lanes)
        n = p.size
        self.n_free = sum(len(v) for v in lanes.values())
        nl = len(self.lane_ids)
        width = max((len(v) for v in lanes.values()), default=0) + 1
        self.lane_mat = np.full((max(nl, 1), width), n, dtype=np.int64)
        for k, lane in enumerate(self.lane_ids):
            self.lane_mat[k, : len(lanes[lane])] = lanes[lane]
        kmax = max((len(u) for u in p.uses), default=0) or 1
        z_dummy = p.n_resources
        self.res = np.full((n + 1, kmax), z_dummy, dtype=np.int64)
        self.off = np.zeros((n + 1, kmax))
        for i, uses in enumerate(p.uses):
            for k, (z, o) in enumerate(uses):
                self.res[i, k] = z
                self.off[i, k] = o
        self.earliest = np.append(np.asarray(p.earliest, dtype=float), np.inf)
        self.latest = np.append(np.asarray(p.latest, dtype=float), np.inf)
        self.ref = np.append(np.asarray(p.reference, dtype=float), 0.0)
        self.weight = np.append(np.asarray(p.counted, dtype=float), 0.0)
        self.clear = np.append(np.asarray(p.clearance, dtype=float), 0.0)
        self.rear = p.rear_headway
        self.z_dummy = z_dummy
        self.n_lanes = nl


@STRATEGIES.register("mcts")
class Mcts(Strategy):
    """Time-driven Monte Carlo Tree Search over lane-head sequences."""

    parameter_docs = {
        "period_s": "replanning period T (s)",
        "budget_ms": "wall-time budget per decision (ms); ignored when iterations > 0",
        "iterations": "tree iterations per decision (0 = use budget_ms); fixed counts are reproducible",
        "rollouts": "complete sequences simulated per iteration (one numpy batch)",
        "c": "UCB1 exploration weight",
        "beta": "fairness penalty per position differing from the current plan (paper §V)",
        "temperature_s": "scale of the Gumbel noise on lane-head arrival times in rollouts (s)",
        "kernel": "compiled (numba, default) or python (the numpy reference implementation)",
    }

    def __init__(
        self,
        *,
        period_s: float = 2.0,
        budget_ms: float = 100.0,
        iterations: int = 0,
        rollouts: int = 128,
        c: float = 0.7,
        beta: float = 0.0,
        temperature_s: float = 0.5,
        kernel: str = "compiled",
        seed: int = 0,
    ) -> None:
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if not budget_ms > 0 and iterations <= 0:
            raise ValueError("give budget_ms > 0 or iterations > 0")
        if iterations < 0 or rollouts < 1:
            raise ValueError("iterations must be >= 0 and rollouts >= 1")
        if c < 0 or beta < 0 or temperature_s < 0:
            raise ValueError("c, beta and temperature_s must be >= 0")
        self.period_s = float(period_s)
        self.budget_ms = float(budget_ms)
        self.iterations = int(iterations)
        self.rollouts = int(rollouts)
        self.c = float(c)
        self.beta = float(beta)
        self.temperature_s = float(temperature_s)
        self.rng = np.random.default_rng(seed)
        self.kernel = check_kernel(kernel)
        self.warmup_s = 0.0
        if self.kernel == "compiled":
            from cavsumo.strategies import mcts_compiled

            self._pool = self.rng.gumbel(size=mcts_compiled.POOL_SIZE)
            self.warmup_s = mcts_compiled.warm()

    # ------------------------------------------------------------------------------
    def plan(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        if snapshot.reason != "period":
            return append_new(snapshot)
        # the tree allocates many small objects: a garbage-collector pass mid-search would
        # overrun the budget, so collection waits until the decision is made
        enabled = gc.isenabled()
        gc.disable()
        try:
            if self.kernel == "compiled":
                from cavsumo.strategies import mcts_compiled

                return mcts_compiled.search(self, snapshot)
            return self._search(snapshot)
        finally:
            if enabled:
                gc.enable()

    def _search(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        t_start = time.perf_counter()
        problem = snapshot.problem
        prefix = fixed_prefix(snapshot)
        ar = _Arrays(snapshot)
        reference = [i for i in reference_order(snapshot) if problem.fixed[i] is None]
        if ar.n_free <= 1:
            return plan_of(problem, prefix + tuple(reference), 1)
        root = self._root(problem, prefix, ar)
        self._ref_pos = {i: k for k, i in enumerate(reference)}
        best_cost, best_seq = self._score_sequence(ar, root, reference)
        evaluated = 1
        cost, seq = self._rollouts(ar, root, 1, greedy=True)
        evaluated += 1
        if cost < best_cost - 1e-12:
            best_cost, best_seq = cost, seq
        self._lo = self._hi = best_cost
        deadline = t_start + self.budget_ms / 1000.0
        it = 0
        last_iter = 0.0
        while not root.exhausted:
            if self.iterations > 0:
                if it >= self.iterations:
                    break
            elif time.perf_counter() + 1.5 * last_iter >= deadline:  # stop before overrunning
                break
            t_it = time.perf_counter()
            path = self._select(root, ar)
            node = path[-1]
            if node.depth == ar.n_free:  # a complete sequence: its value is exact
                value = node.cost + INFEASIBLE_PENALTY * node.bad
                node.exhausted = True
                evaluated += 1
                if value < best_cost - 1e-12:
                    best_cost, best_seq = value, list(node.prefix)
            else:
                value, seq = self._rollouts(ar, node, self.rollouts, greedy=False)
                evaluated += self.rollouts
                if value < best_cost - 1e-12:
                    best_cost, best_seq = value, seq
            self._lo = min(self._lo, value)
            self._hi = max(self._hi, value)
            for n in path:
                n.visits += 1
                n.value_sum += value
            for n in reversed(path):
                if n.depth < ar.n_free and not n.untried and all(ch.exhausted for ch in n.children.values()):
                    n.exhausted = True
            it += 1
            last_iter = time.perf_counter() - t_it
        order = prefix + tuple(best_seq)
        return plan_of(problem, order, evaluated)

    # ---- tree ---------------------------------------------------------------------
    def _root(self, problem, prefix, ar: _Arrays) -> _Node:
        state = ScheduleState.start(problem)
        for i in prefix:
            place(problem, state, i)
        free = np.array(state.free + [-np.inf])
        lane_last = np.array([state.lane_last.get(lane, -np.inf) for lane in ar.lane_ids])
        node = _Node(free, lane_last, np.zeros(ar.n_lanes, dtype=np.int64), 0.0, 0, [], 0, 0)
        node.untried = self._eligible(ar, node)
        return node

    @staticmethod
    def _eligible(ar: _Arrays, node: _Node) -> list[int]:
        return [k for k in range(ar.n_lanes) if ar.lane_mat[k, node.ptr[k]] < len(ar.earliest) - 1]

    def _child(self, ar: _Arrays, node: _Node, lane: int) -> _Node:
        i = int(ar.lane_mat[lane, node.ptr[lane]])
        r, o = ar.res[i], ar.off[i]
        a = max(ar.earliest[i], node.lane_last[lane] + ar.rear, float(np.max(node.free[r] - o)))
        free = node.free.copy()
        np.maximum.at(free, r, a + o + ar.clear[i])
        free[ar.z_dummy] = -np.inf
        lane_last = node.lane_last.copy()
        lane_last[lane] = a
        ptr = node.ptr.copy()
        ptr[lane] += 1
        depth = node.depth + 1
        diff = node.diff + (self._ref_pos.get(i, -1) != node.depth)
        child = _Node(
            free,
            lane_last,
            ptr,
            node.cost + ar.weight[i] * (a - ar.ref[i]),
            node.bad + int(a > ar.latest[i] + 1e-9),
            node.prefix + [i],
            diff,
            depth,
        )
        child.untried = self._eligible(ar, child)
        return child

    def _select(self, root: _Node, ar: _Arrays) -> list[_Node]:
        path = [root]
        node = root
        span = self._hi - self._lo
        while True:
            if node.depth == ar.n_free:
                return path
            if node.untried:
                k = int(self.rng.integers(len(node.untried)))
                lane = node.untried.pop(k)
                child = self._child(ar, node, lane)
                node.children[lane] = child
                path.append(child)
                return path
            options = [ch for ch in node.children.values() if not ch.exhausted]
            if not options:
                return path
            log_n = math.log(max(node.visits, 1))
            best, best_score = None, -math.inf
            for ch in options:
                mean = ch.value_sum / ch.visits if ch.visits else self._lo
                q = (self._hi - mean) / span if span > 0 else 0.5
                score = q - self.beta * ch.diff + self.c * math.sqrt(log_n / max(ch.visits, 1))
                if score > best_score:
                    best, best_score = ch, score
            node = best  # type: ignore[assignment]
            path.append(node)

    # ---- simulation ---------------------------------------------------------------
    def _rollouts(self, ar: _Arrays, node: _Node, count: int, *, greedy: bool) -> tuple[float, list[int]]:
        """Complete `count` sequences from `node` in one batch; return the best (cost, sequence).

        Vectorised over the batch: per position, each lane head's earliest arrival is
        computed for all rollouts at once (flat `take`s into the resource free times).
        """
        remaining = ar.n_free - node.depth
        nz = node.free.shape[0]
        nl = ar.n_lanes
        rows = np.arange(count)
        free = np.tile(node.free, count)  # flat (B * Z)
        base_z = (rows * nz)[:, None]  # (B, 1)
        lane_last = np.tile(node.lane_last, (count, 1))
        ptr = np.tile(node.ptr, (count, 1))
        cost = np.full(count, node.cost)
        bad = np.full(count, node.bad, dtype=np.int64)
        lane_base = (np.arange(nl) * ar.lane_mat.shape[1])[None, :]
        lane_flat = ar.lane_mat.ravel()
        rows_l = rows * nl
        dummy = rows * nz + ar.z_dummy
        chosen = np.empty((count, remaining), dtype=np.int64)
        noise = None
        if not greedy and self.temperature_s > 0:
            noise = self.rng.gumbel(size=(remaining, count, nl)) * self.temperature_s
        earliest, clear, latest = ar.earliest, ar.clear, ar.latest
        # one column per resource slot: small reductions over a last axis are slow in numpy
        res_k = [np.ascontiguousarray(ar.res[:, k]) for k in range(ar.res.shape[1])]
        off_k = [np.ascontiguousarray(ar.off[:, k]) for k in range(ar.off.shape[1])]
        slots = list(zip(res_k, off_k))
        wref = ar.weight * ar.ref
        weight = ar.weight
        rear = ar.rear
        base_z1 = rows * nz
        for step in range(remaining):
            heads = lane_flat[lane_base + ptr]  # (B, L)
            cand = np.maximum(earliest[heads], lane_last + rear)
            for rk, ok in slots:
                np.maximum(cand, free.take(base_z + rk[heads]) - ok[heads], out=cand)
            pick = np.argmin(cand if noise is None else cand - noise[step], axis=1)
            flat_pick = rows_l + pick
            veh = heads.take(flat_pick)
            a = cand.take(flat_pick)
            busy = a + clear[veh]
            for rk, ok in slots:
                idx = base_z1 + rk[veh]
                free[idx] = np.maximum(free.take(idx), busy + ok[veh])
            free[dummy] = -np.inf
            lane_last.put(flat_pick, a)
            ptr.put(flat_pick, ptr.take(flat_pick) + 1)
            cost += weight[veh] * a - wref[veh]
            bad += a > latest[veh] + 1e-9
            chosen[:, step] = veh
        total = cost + INFEASIBLE_PENALTY * bad
        b = int(np.argmin(total))
        return float(total[b]), node.prefix + chosen[b].tolist()

    def _score_sequence(self, ar: _Arrays, root: _Node, seq: list[int]) -> tuple[float, list[int]]:
        """Objective (with the infeasibility penalty) of a given free sequence from the root."""
        lane_of = {int(ar.lane_mat[k, j]): k for k in range(ar.n_lanes) for j in range(ar.lane_mat.shape[1])}
        node = root
        for i in seq:  # a lane-consistent sequence: each CAV is its lane's head when reached
            node = self._child(ar, node, lane_of[i])
        return node.cost + INFEASIBLE_PENALTY * node.bad, node.prefix
