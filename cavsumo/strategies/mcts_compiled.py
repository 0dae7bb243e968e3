"""Driver of the compiled MCTS kernel (cavsumo/scheduling/mcts_kernel.py) for `Mcts`.

Packs the snapshot into arrays, seeds the incumbent with the current plan and the
greedy rollout (as the python kernel does), then runs the search in chunks of
iterations sized from the measured iteration time so that the decision ends within
its budget: a chunk is planned to take about CHUNK_S, and never more than what is
left before the deadline.
"""

from __future__ import annotations

import time

import numpy as np

from cavsumo.scheduling import mcts_kernel as mk
from cavsumo.scheduling.compiled import warm_up
from cavsumo.scheduling.kernels import PackedProblem, pack, walk
from cavsumo.scheduling.mcts_kernel import Tree
from cavsumo.scheduling.schedule import SchedulingProblem
from cavsumo.strategies.base import CrossingPlan, ZoneSnapshot, fixed_prefix, free_lanes, plan_of, reference_order

POOL_SIZE = 1 << 12  # Gumbel draws per strategy instance (a power of two, indexed by a mask; 32 KiB stays in L1)
CHUNK_S = 0.001  # planned wall time of one chunk of iterations (the longest a late chunk can overrun)
FIRST_CHUNK = 4  # iterations of the first chunk, before the iteration time is known
INITIAL_CAPACITY = 4096  # tree nodes allocated per decision before growing


class _Lanes:
    """The free CAVs per compact lane, nearest to the stop line first (padded with the dummy n)."""

    def __init__(self, snapshot: ZoneSnapshot, pp: PackedProblem) -> None:
        by_lane = free_lanes(snapshot)
        index = {lane: k for k, lane in enumerate(pp.lane_ids)}
        n = pp.size
        width = max((len(v) for v in by_lane.values()), default=0) + 1
        self.mat = np.full((len(pp.lane_ids), width), n, dtype=np.int64)
        self.len = np.zeros(len(pp.lane_ids), dtype=np.int64)
        for lane, members in by_lane.items():
            k = index[lane]
            self.mat[k, : len(members)] = members
            self.len[k] = len(members)
        self.n_free = int(self.len.sum())


def _root_state(pp: PackedProblem, prefix: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Resource free times and lane last arrivals after the committed prefix."""
    free = pp.free0.copy()
    ll = pp.lane_last0.copy()
    order = np.array(prefix, dtype=np.int64)
    walk(
        order,
        free,
        ll,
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
        np.empty(len(order)),
    )
    free[-1] = -np.inf
    return free, ll


def search(strategy, snapshot: ZoneSnapshot) -> CrossingPlan:
    """One decision of `strategy` (an Mcts with kernel "compiled") on a replanning snapshot."""
    t_start = time.perf_counter()
    problem = snapshot.problem
    prefix = fixed_prefix(snapshot)
    reference = [i for i in reference_order(snapshot) if problem.fixed[i] is None]
    pp = pack(problem)
    lanes = _Lanes(snapshot, pp)
    if lanes.n_free <= 1:
        return plan_of(problem, prefix + tuple(reference), 1)
    best_seq, evaluated = _run(strategy, pp, lanes, prefix, reference, t_start)
    return plan_of(problem, prefix + tuple(int(i) for i in best_seq), evaluated)


def _run(strategy, pp: PackedProblem, lanes: _Lanes, prefix, reference, t_start: float) -> tuple[np.ndarray, int]:
    n = pp.size
    free0, ll0 = _root_state(pp, prefix)
    ref_pos = np.full(n + 1, -1, dtype=np.int64)
    ref_pos[np.array(reference, dtype=np.int64)] = np.arange(len(reference))
    common = (
        lanes.mat,
        lanes.len,
        pp.earliest,
        pp.latest,
        pp.reference,
        pp.weight,
        pp.res,
        pp.off,
        pp.clearance,
        pp.rear,
    )
    seed = np.array([strategy.rng.integers(1, 2**63 - 1)], dtype=np.uint64)
    best_seq = np.array(reference, dtype=np.int64)
    ref_cost = mk.score_sequence(best_seq, pp.lane, free0, ll0, *common)
    fstate = np.array([ref_cost, ref_cost, ref_cost])
    capacity = strategy.iterations + 2 if strategy.iterations > 0 else INITIAL_CAPACITY
    tree = Tree(capacity, free0.shape[0], len(pp.lane_ids))
    mk.init_root(free0, ll0, lanes.len, *tree.arrays())
    # the greedy rollout (no noise) from the root
    dense = mk.dense_offsets(pp.res, pp.off, free0.shape[0])
    greedy = mk.rollouts(
        0, 1, 0.0, strategy._pool, seed, best_seq, fstate, lanes.n_free, dense, *common, *tree.rollout_arrays()
    )
    fstate[mk.F_LO] = fstate[mk.F_HI] = min(ref_cost, greedy)
    istate = np.array([1, 2, 0], dtype=np.int64)  # nodes, sequences evaluated, iterations
    deadline = t_start + strategy.budget_ms / 1000.0
    chunk = strategy.iterations if strategy.iterations > 0 else FIRST_CHUNK
    per_iter = 0.0
    while True:
        if strategy.iterations > 0:
            chunk = strategy.iterations - int(istate[mk.I_ITERATIONS])
            if chunk <= 0:
                break
        elif per_iter > 0.0:
            chunk = max(1, int(CHUNK_S / per_iter))
        while int(istate[mk.I_NODES]) + chunk + 1 > tree.capacity:
            tree.grow(int(istate[mk.I_NODES]))
        if strategy.iterations <= 0:  # what is left after growing decides the last chunk's size
            left = deadline - time.perf_counter()
            if per_iter > 0.0:
                if left < 1.5 * per_iter:
                    break
                chunk = max(1, min(chunk, int(0.8 * left / per_iter)))
            elif left <= 0.0:
                break
        t0 = time.perf_counter()
        done = mk.search_chunk(
            chunk,
            strategy.rollouts,
            strategy.c,
            strategy.beta,
            strategy.temperature_s,
            strategy._pool,
            seed,
            best_seq,
            fstate,
            istate,
            ref_pos,
            lanes.n_free,
            dense,
            *common,
            *tree.arrays(),
        )
        if done == 0:  # the tree is exhausted: every sequence was seen
            break
        per_iter = max(per_iter * 0.5, (time.perf_counter() - t0) / done)  # a slow chunk raises the estimate at once
        if done < chunk:
            break
    return best_seq, int(istate[mk.I_EVALUATED])


def _compile_all() -> None:
    from cavsumo.scheduling import kernels
    from cavsumo.strategies.base import ZoneSnapshot, ZoneVehicle

    kernels.warm()
    problem = SchedulingProblem(
        lane=(0, 1, 1),
        earliest=(1.0, 1.0, 2.0),
        latest=(9.0, 9.0, 9.0),
        reference=(0.5, 0.5, 1.0),
        uses=(((0, 0.1),), ((0, 0.2),), ((0, 0.2),)),
        clearance=(1.0, 1.0, 1.0),
        rear_headway=1.0,
        fixed=(None, None, None),
        counted=(True, True, True),
        n_resources=1,
    )
    vehicles = tuple(
        ZoneVehicle(f"v{i}", problem.lane[i], 0, 10.0 + i, 10.0, 0.0, False, False, None) for i in range(3)
    )
    snapshot = ZoneSnapshot(0.0, "period", vehicles, problem, (), (0, 1, 2))

    class _Warm:
        rng = np.random.default_rng(0)
        _pool = rng.gumbel(size=POOL_SIZE)
        iterations, rollouts, c, beta, temperature_s, budget_ms = 4, 2, 0.7, 0.1, 0.5, 1.0

    search(_Warm, snapshot)


def warm() -> float:
    """Compile (or load from numba's cache) the MCTS kernels; seconds spent now."""
    return warm_up("mcts", _compile_all)
