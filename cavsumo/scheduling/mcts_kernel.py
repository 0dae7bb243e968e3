"""numba-compiled Monte Carlo Tree Search over lane-head sequences (strategy "mcts",
kernel "compiled"); the algorithm is the one of cavsumo/strategies/mcts.py.

The tree lives in preallocated arrays (`Tree`): a node is a partial sequence with the
schedule state after it (resource free times, last arrival per lane, lane pointers),
its cost so far, its count of late CAVs and its visit statistics. One call of
`search_chunk` runs up to `max_iters` iterations (selection by UCB1 with the fairness
penalty, expansion of one untried lane at random, `rollouts` complete sequences from
the new node, backpropagation of the batch's best); the caller looks at the clock
between chunks, so the budget is kept without reading a clock in compiled code.

Randomness: one xorshift64* state (`rng`, seeded from the strategy's numpy Generator
each decision) picks the expanded lane and indexes a pool of Gumbel draws made once by
that Generator, so a seed and an iteration count fix the plan.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cavsumo.scheduling.kernels import earliest_after, reserve

INFEASIBLE_PENALTY = 1e6  # added per late CAV so any feasible sequence wins (as in the python kernel)
LATE_TOL = 1e-9
# slots of the scalar state arrays shared between chunks
I_NODES, I_EVALUATED, I_ITERATIONS = 0, 1, 2
F_LO, F_HI, F_BEST = 0, 1, 2


class Tree:
    """Preallocated node arrays; `grow` doubles the capacity between chunks."""

    FIELDS = (
        "free",
        "lane_last",
        "ptr",
        "cost",
        "bad",
        "diff",
        "depth",
        "parent",
        "vehicle",
        "child",
        "untried",
        "visits",
        "value_sum",
        "exhausted",
    )

    def __init__(self, capacity: int, n_slots: int, n_lanes: int) -> None:
        self.capacity = capacity
        self.free = np.empty((capacity, n_slots))
        self.lane_last = np.empty((capacity, n_lanes))
        self.ptr = np.empty((capacity, n_lanes), dtype=np.int64)
        self.cost = np.empty(capacity)
        self.bad = np.empty(capacity, dtype=np.int64)
        self.diff = np.empty(capacity, dtype=np.int64)
        self.depth = np.empty(capacity, dtype=np.int64)
        self.parent = np.empty(capacity, dtype=np.int64)
        self.vehicle = np.empty(capacity, dtype=np.int64)
        self.child = np.empty((capacity, n_lanes), dtype=np.int64)
        self.untried = np.empty(capacity, dtype=np.int64)
        self.visits = np.empty(capacity, dtype=np.int64)
        self.value_sum = np.empty(capacity)
        self.exhausted = np.empty(capacity, dtype=np.bool_)

    def grow(self, used: int) -> None:
        self.capacity *= 2
        for name in self.FIELDS:
            old = getattr(self, name)
            new = np.empty((self.capacity,) + old.shape[1:], dtype=old.dtype)
            new[:used] = old[:used]
            setattr(self, name, new)

    def arrays(self) -> tuple:
        return tuple(getattr(self, name) for name in self.FIELDS)

    def rollout_arrays(self) -> tuple:
        """The node arrays `rollouts` reads (in its argument order)."""
        return self.free, self.lane_last, self.ptr, self.cost, self.bad, self.depth, self.parent, self.vehicle


@numba.njit(cache=True, nogil=True)
def _next(rng):
    """xorshift64* step on rng[0]; a 64-bit unsigned draw."""
    x = rng[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    rng[0] = x
    return x * np.uint64(2685821657736338717)


@numba.njit(cache=True, nogil=True)
def _head_time(lane, free, lane_last, ptr, lane_mat, lane_len, earliest, res, off, rear):
    """Earliest arrival of `lane`'s head after the state (free, lane_last); inf when the lane is done."""
    k = ptr[lane]
    if k >= lane_len[lane]:
        return np.inf
    return earliest_after(lane_mat[lane, k], lane, free, lane_last, earliest, res, off, rear)


@numba.njit(cache=True, nogil=True)
def _commit(i, lane, a, free, lane_last, ptr, res, off, clearance):
    """Record CAV i of `lane` arriving at a and move the lane's pointer past it."""
    reserve(i, lane, a, free, lane_last, res, off, clearance)
    ptr[lane] += 1


@numba.njit(cache=True, nogil=True)
def _eligible(ptr, lane_len):
    mask = 0
    for lane in range(lane_len.shape[0]):
        if ptr[lane] < lane_len[lane]:
            mask |= 1 << lane
    return mask


def dense_offsets(res: np.ndarray, off: np.ndarray, n_slots: int) -> np.ndarray:
    """(n + 1, Z + 1) offsets: CAV i's least offset at resource z, +inf where i does not use z
    (`n_slots` = Z + 1; the dummy column Z stays +inf)."""
    dense = np.full((res.shape[0], n_slots), np.inf)
    rows = np.repeat(np.arange(res.shape[0]), res.shape[1])
    np.minimum.at(dense, (rows, res.ravel()), off.ravel())
    dense[:, n_slots - 1] = np.inf
    return dense


@numba.njit(cache=True, nogil=True)
def init_root(
    free0,
    lane_last0,
    lane_len,
    t_free,
    t_ll,
    t_ptr,
    t_cost,
    t_bad,
    t_diff,
    t_depth,
    t_parent,
    t_vehicle,
    t_child,
    t_untried,
    t_visits,
    t_vsum,
    t_exh,
):
    """Node 0: the state after the committed prefix, nothing of the free CAVs placed."""
    t_free[0, :] = free0
    t_ll[0, :] = lane_last0
    t_ptr[0, :] = 0
    t_cost[0] = 0.0
    t_bad[0] = 0
    t_diff[0] = 0
    t_depth[0] = 0
    t_parent[0] = -1
    t_vehicle[0] = -1
    t_child[0, :] = -1
    t_untried[0] = _eligible(t_ptr[0], lane_len)
    t_visits[0] = 0
    t_vsum[0] = 0.0
    t_exh[0] = False


@numba.njit(cache=True, nogil=True)
def score_sequence(
    seq, lane_of, free0, lane_last0, lane_mat, lane_len, earliest, latest, reference, weight, res, off, clearance, rear
):
    """Cost plus the late-CAV penalty of a lane-consistent free sequence from the root state."""
    free = free0.copy()
    ll = lane_last0.copy()
    ptr = np.zeros(lane_len.shape[0], dtype=np.int64)
    cost = 0.0
    bad = 0
    for p in range(seq.shape[0]):
        i = seq[p]
        lane = lane_of[i]
        a = _head_time(lane, free, ll, ptr, lane_mat, lane_len, earliest, res, off, rear)
        _commit(i, lane, a, free, ll, ptr, res, off, clearance)
        cost += weight[i] * (a - reference[i])
        if a > latest[i] + LATE_TOL:
            bad += 1
    return cost + INFEASIBLE_PENALTY * bad


@numba.njit(cache=True, nogil=True)
def _prefix_into(node, out, t_depth, t_parent, t_vehicle):
    """Write the partial sequence of `node` into out[:depth]."""
    k = t_depth[node]
    while k > 0:
        k -= 1
        out[k] = t_vehicle[node]
        node = t_parent[node]


@numba.njit(cache=True, nogil=True)
def _child(
    node,
    lane,
    n_nodes,
    ref_pos,
    lane_mat,
    lane_len,
    earliest,
    latest,
    reference,
    weight,
    res,
    off,
    clearance,
    rear,
    t_free,
    t_ll,
    t_ptr,
    t_cost,
    t_bad,
    t_diff,
    t_depth,
    t_parent,
    t_vehicle,
    t_child,
    t_untried,
    t_visits,
    t_vsum,
    t_exh,
):
    """Expand `node` by the head of `lane` into node index n_nodes."""
    c = n_nodes
    t_free[c, :] = t_free[node]
    t_ll[c, :] = t_ll[node]
    t_ptr[c, :] = t_ptr[node]
    i = lane_mat[lane, t_ptr[node, lane]]
    a = _head_time(lane, t_free[c], t_ll[c], t_ptr[c], lane_mat, lane_len, earliest, res, off, rear)
    _commit(i, lane, a, t_free[c], t_ll[c], t_ptr[c], res, off, clearance)
    t_cost[c] = t_cost[node] + weight[i] * (a - reference[i])
    t_bad[c] = t_bad[node] + (1 if a > latest[i] + LATE_TOL else 0)
    t_diff[c] = t_diff[node] + (1 if ref_pos[i] != t_depth[node] else 0)
    t_depth[c] = t_depth[node] + 1
    t_parent[c] = node
    t_vehicle[c] = i
    t_child[c, :] = -1
    t_untried[c] = _eligible(t_ptr[c], lane_len)
    t_visits[c] = 0
    t_vsum[c] = 0.0
    t_exh[c] = False
    t_child[node, lane] = c
    return c


@numba.njit(cache=True, nogil=True)
def rollouts(
    node,
    count,
    temperature,
    pool,
    rng,
    best_seq,
    fstate,
    n_free,
    dense,
    lane_mat,
    lane_len,
    earliest,
    latest,
    reference,
    weight,
    res,
    off,
    clearance,
    rear,
    t_free,
    t_ll,
    t_ptr,
    t_cost,
    t_bad,
    t_depth,
    t_parent,
    t_vehicle,
):
    """Complete `count` sequences from `node` (each position takes the lane head that can arrive
    first, after Gumbel noise of scale `temperature`; 0 = greedy); the batch's best total is
    returned and, when it beats fstate[F_BEST], written to best_seq.

    The loop body is written out (no helper calls with array arguments): a call per lane
    head costs numba's reference counting of every array passed, more than the work."""
    n_lanes = lane_mat.shape[0]
    n_slots = res.shape[1]
    z_dummy = t_free.shape[1] - 1
    depth = t_depth[node]
    remaining = n_free - depth
    mask = np.uint64(pool.shape[0] - 1)
    free = np.empty(t_free.shape[1])
    ll = np.empty(n_lanes)
    ptr = np.empty(n_lanes, dtype=np.int64)
    cand = np.empty(n_lanes)
    seq = np.empty(max(remaining, 1), dtype=np.int64)
    noisy = temperature > 0.0
    pool_bits = 0
    while (1 << pool_bits) < pool.shape[0]:
        pool_bits += 1
    x = rng[0]
    r = np.uint64(0)
    bits = 0
    batch_best = np.inf
    for _ in range(count):
        for z in range(z_dummy + 1):
            free[z] = t_free[node, z]
        for lane in range(n_lanes):
            ll[lane] = t_ll[node, lane]
            ptr[lane] = t_ptr[node, lane]
        cost = t_cost[node]
        bad = t_bad[node]
        # every lane head's earliest arrival (a finished lane's head is the dummy CAV,
        # earliest +inf: never taken); kept up to date incrementally below
        for lane in range(n_lanes):
            i = lane_mat[lane, ptr[lane]]
            a = max(earliest[i], ll[lane] + rear)
            for j in range(n_slots):
                a = max(a, free[res[i, j]] - off[i, j])
            cand[lane] = a
        for s in range(remaining):
            # the (noisy) first head is placed. Written without data-dependent branches
            # (padded use lists read the dummy resource, whose free time stays -inf; max
            # and selects): random picks would mispredict
            pick = 0
            key_best = np.inf
            for lane in range(n_lanes):
                key = cand[lane]
                if noisy:  # one 64-bit draw gives pool indices for several lanes
                    if bits < pool_bits:
                        x ^= x >> np.uint64(12)
                        x ^= x << np.uint64(25)
                        x ^= x >> np.uint64(27)
                        r = x * np.uint64(2685821657736338717)
                        bits = 64
                    key -= temperature * pool[r & mask]
                    r >>= np.uint64(pool_bits)
                    bits -= pool_bits
                better = key < key_best
                pick = lane if better else pick
                key_best = key if better else key_best
            i = lane_mat[pick, ptr[pick]]
            a = cand[pick]
            busy = a + clearance[i]
            for j in range(n_slots):
                z = res[i, j]
                free[z] = max(free[z], busy + off[i, j])
            free[z_dummy] = -np.inf
            ll[pick] = a
            ptr[pick] += 1
            cost += weight[i] * (a - reference[i])
            bad += 1 if a > latest[i] + LATE_TOL else 0
            seq[s] = i
            # heads' times only grow: the picked lane has a new head; the others can only be
            # held up by the resources CAV i just used (`dense[h, z]`: h's least offset at z,
            # +inf if h does not use z), so the same maximum as a full recomputation
            for lane in range(n_lanes):
                h = lane_mat[lane, ptr[lane]]
                if lane == pick:
                    c = max(earliest[h], a + rear)
                    for j in range(n_slots):
                        c = max(c, free[res[h, j]] - off[h, j])
                else:
                    c = cand[lane]
                    for j in range(n_slots):
                        z = res[i, j]
                        c = max(c, free[z] - dense[h, z])
                cand[lane] = c
        total = cost + INFEASIBLE_PENALTY * bad
        if total < batch_best:
            batch_best = total
        if total < fstate[F_BEST] - 1e-12:
            fstate[F_BEST] = total
            _prefix_into(node, best_seq, t_depth, t_parent, t_vehicle)
            for s in range(remaining):
                best_seq[depth + s] = seq[s]
    rng[0] = x
    return batch_best


@numba.njit(cache=True, nogil=True)
def search_chunk(
    max_iters,
    n_rollouts,
    c,
    beta,
    temperature,
    pool,
    rng,
    best_seq,
    fstate,
    istate,
    ref_pos,
    n_free,
    dense,
    lane_mat,
    lane_len,
    earliest,
    latest,
    reference,
    weight,
    res,
    off,
    clearance,
    rear,
    t_free,
    t_ll,
    t_ptr,
    t_cost,
    t_bad,
    t_diff,
    t_depth,
    t_parent,
    t_vehicle,
    t_child,
    t_untried,
    t_visits,
    t_vsum,
    t_exh,
):
    """Up to `max_iters` MCTS iterations (fewer when the tree is exhausted); returns how many ran.
    The caller guarantees room for max_iters new nodes."""
    n_lanes = lane_mat.shape[0]
    path = np.empty(n_free + 2, dtype=np.int64)
    done = 0
    for _ in range(max_iters):
        if t_exh[0]:
            break
        lo = fstate[F_LO]
        hi = fstate[F_HI]
        span = hi - lo
        # selection (and expansion of one untried lane)
        node = 0
        path[0] = 0
        plen = 1
        while True:
            if t_depth[node] == n_free:
                break
            untried = t_untried[node]
            if untried != 0:
                count = 0
                for lane in range(n_lanes):
                    if untried & (1 << lane):
                        count += 1
                j = np.int64((_next(rng) >> np.uint64(33)) % np.uint64(count))
                lane_pick = -1
                for lane in range(n_lanes):
                    if untried & (1 << lane):
                        if j == 0:
                            lane_pick = lane
                            break
                        j -= 1
                t_untried[node] = untried & ~(1 << lane_pick)
                ch = _child(
                    node,
                    lane_pick,
                    istate[I_NODES],
                    ref_pos,
                    lane_mat,
                    lane_len,
                    earliest,
                    latest,
                    reference,
                    weight,
                    res,
                    off,
                    clearance,
                    rear,
                    t_free,
                    t_ll,
                    t_ptr,
                    t_cost,
                    t_bad,
                    t_diff,
                    t_depth,
                    t_parent,
                    t_vehicle,
                    t_child,
                    t_untried,
                    t_visits,
                    t_vsum,
                    t_exh,
                )
                istate[I_NODES] += 1
                path[plen] = ch
                plen += 1
                break
            log_n = math.log(max(t_visits[node], 1))
            best = -1
            best_score = -np.inf
            for lane in range(n_lanes):
                ch = t_child[node, lane]
                if ch < 0 or t_exh[ch]:
                    continue
                v = t_visits[ch]
                mean = t_vsum[ch] / v if v > 0 else lo
                q = (hi - mean) / span if span > 0 else 0.5
                score = q - beta * t_diff[ch] + c * math.sqrt(log_n / max(v, 1))
                if score > best_score:
                    best = ch
                    best_score = score
            if best < 0:
                break
            node = best
            path[plen] = node
            plen += 1
        leaf = path[plen - 1]
        # simulation
        if t_depth[leaf] == n_free:  # a complete sequence: its value is exact
            value = t_cost[leaf] + INFEASIBLE_PENALTY * t_bad[leaf]
            t_exh[leaf] = True
            istate[I_EVALUATED] += 1
            if value < fstate[F_BEST] - 1e-12:
                fstate[F_BEST] = value
                _prefix_into(leaf, best_seq, t_depth, t_parent, t_vehicle)
        else:
            value = rollouts(
                leaf,
                n_rollouts,
                temperature,
                pool,
                rng,
                best_seq,
                fstate,
                n_free,
                dense,
                lane_mat,
                lane_len,
                earliest,
                latest,
                reference,
                weight,
                res,
                off,
                clearance,
                rear,
                t_free,
                t_ll,
                t_ptr,
                t_cost,
                t_bad,
                t_depth,
                t_parent,
                t_vehicle,
            )
            istate[I_EVALUATED] += n_rollouts
        if value < fstate[F_LO]:
            fstate[F_LO] = value
        if value > fstate[F_HI]:
            fstate[F_HI] = value
        # backpropagation, and exhaustion from the leaf up
        for p in range(plen):
            nd = path[p]
            t_visits[nd] += 1
            t_vsum[nd] += value
        for p in range(plen - 1, -1, -1):
            nd = path[p]
            if t_depth[nd] < n_free and t_untried[nd] == 0:
                all_done = True
                for lane in range(n_lanes):
                    ch = t_child[nd, lane]
                    if ch >= 0 and not t_exh[ch]:
                        all_done = False
                        break
                if all_done:
                    t_exh[nd] = True
        istate[I_ITERATIONS] += 1
        done += 1
    return done
