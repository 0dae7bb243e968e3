"""numba-compiled arrival-time recursion (docs/model.md "Scheduling") on a problem packed into arrays.

`pack` turns a SchedulingProblem into flat numpy arrays once per decision; `walk` is
the same recursion as `schedule.place` over a whole sequence (a committed CAV keeps
its time, a free one takes its earliest time after everything before it), and
`best_insertion` is Dynamic Resequencing's inner loop (every position of a new CAV,
each re-timed from the prefix state). Results equal the pure-Python reference to the
last bit: the same operations in the same order (tests/test_kernels.py).

Resources are indexed 0..Z-1 with a dummy Z that pads the per-CAV use lists; lanes
are renumbered 0..L-1 (`PackedProblem.lane_ids` holds the original ids).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from cavsumo.scheduling.compiled import warm_up
from cavsumo.scheduling.schedule import EPS, SchedulingProblem

NEG_INF = -np.inf


@dataclass(frozen=True)
class PackedProblem:
    """A SchedulingProblem as arrays (vehicle index i as in the problem; row n is a dummy)."""

    lane: np.ndarray  # (n,) int64, compact lane index
    lane_ids: tuple[int, ...]  # original lane id of each compact index
    earliest: np.ndarray  # (n + 1,) float, +inf for the dummy
    latest: np.ndarray  # (n + 1,) latest + EPS (the feasibility test of schedule.feasible)
    reference: np.ndarray  # (n + 1,)
    weight: np.ndarray  # (n + 1,) 1.0 for counted CAVs, else 0.0
    clearance: np.ndarray  # (n + 1,)
    fixed: np.ndarray  # (n,) committed time, NaN for a free CAV
    res: np.ndarray  # (n + 1, K) int64 resource of each use, padded with the dummy Z
    off: np.ndarray  # (n + 1, K) time offset of each use from the stop line
    free0: np.ndarray  # (Z + 1,) resource free times before the first CAV (dummy: -inf)
    lane_last0: np.ndarray  # (L,) last arrival per lane before the first CAV (-inf: none)
    rear: float

    @property
    def size(self) -> int:
        return len(self.lane)


def pack(problem: SchedulingProblem) -> PackedProblem:
    """The arrays of `problem` (built in Python once per decision)."""
    n = problem.size
    lane_ids = tuple(sorted(set(problem.lane) | {lane for lane, _ in problem.lane_last}))
    index = {lane: k for k, lane in enumerate(lane_ids)}
    kmax = max(1, max((len(u) for u in problem.uses), default=1))
    z_dummy = problem.n_resources
    res = np.full((n + 1, kmax), z_dummy, dtype=np.int64)
    off = np.zeros((n + 1, kmax))
    for i, uses in enumerate(problem.uses):
        for k, (z, o) in enumerate(uses):
            res[i, k] = z
            off[i, k] = o
    free0 = np.full(z_dummy + 1, NEG_INF)
    if problem.resource_free:
        free0[:z_dummy] = problem.resource_free
    lane_last0 = np.full(len(lane_ids), NEG_INF)
    for lane, t in problem.lane_last:
        lane_last0[index[lane]] = t
    tail = np.array([np.inf])
    return PackedProblem(
        lane=np.array([index[lane] for lane in problem.lane], dtype=np.int64),
        lane_ids=lane_ids,
        earliest=np.concatenate((np.array(problem.earliest, dtype=float), tail)),
        latest=np.concatenate((np.array(problem.latest, dtype=float) + EPS, tail)),
        reference=np.concatenate((np.array(problem.reference, dtype=float), [0.0])),
        weight=np.array([1.0 if c else 0.0 for c in problem.counted] + [0.0]),
        clearance=np.concatenate((np.array(problem.clearance, dtype=float), [0.0])),
        fixed=np.array([np.nan if f is None else f for f in problem.fixed], dtype=float),
        res=res,
        off=off,
        free0=free0,
        lane_last0=lane_last0,
        rear=float(problem.rear_headway),
    )


@numba.njit(cache=True, nogil=True)
def earliest_after(i, lane_i, free, lane_last, earliest, res, off, rear):
    """schedule.earliest_after for CAV i on compact lane `lane_i` after the state (free, lane_last)."""
    z_dummy = free.shape[0] - 1
    a = earliest[i]
    t = lane_last[lane_i] + rear
    if t > a:
        a = t
    for k in range(res.shape[1]):
        z = res[i, k]
        if z == z_dummy:
            break
        t = free[z] - off[i, k]
        if t > a:
            a = t
    return a


@numba.njit(cache=True, nogil=True)
def reserve(i, lane_i, a, free, lane_last, res, off, clearance):
    """schedule.reserve: CAV i arriving at a makes its resources and lane busy after it."""
    z_dummy = free.shape[0] - 1
    c = clearance[i]
    for k in range(res.shape[1]):
        z = res[i, k]
        if z == z_dummy:
            break
        t = a + off[i, k] + c
        if t > free[z]:
            free[z] = t
    if a > lane_last[lane_i]:
        lane_last[lane_i] = a


@numba.njit(cache=True, nogil=True)
def _place(i, free, lane_last, lane, earliest, fixed, res, off, clearance, rear):
    """schedule.place for CAV i: its arrival, with `free` and `lane_last` updated."""
    a = fixed[i]
    if np.isnan(a):
        a = earliest_after(i, lane[i], free, lane_last, earliest, res, off, rear)
    reserve(i, lane[i], a, free, lane_last, res, off, clearance)
    return a


@numba.njit(cache=True, nogil=True)
def walk(order, free, lane_last, lane, earliest, latest, reference, weight, fixed, res, off, clearance, rear, arrivals):
    """Arrival times of `order` into `arrivals` (state arrays updated in place);
    returns (objective over counted CAVs, feasible)."""
    cost = 0.0
    ok = True
    for p in range(order.shape[0]):
        i = order[p]
        a = _place(i, free, lane_last, lane, earliest, fixed, res, off, clearance, rear)
        arrivals[p] = a
        if weight[i] != 0.0:
            cost += a - reference[i]
        if np.isnan(fixed[i]) and a > latest[i]:
            ok = False
    return cost, ok


@numba.njit(cache=True, nogil=True)
def best_insertion(
    order,
    first,
    new,
    alpha,
    free0,
    lane_last0,
    lane,
    earliest,
    latest,
    reference,
    weight,
    fixed,
    res,
    off,
    clearance,
    rear,
):
    """DR's insertion of CAV `new` into `order` at a position >= `first` (paper Algorithm 1).

    Positions are tried from the end (FIFO) towards `first`; a feasible position replaces
    the best so far when J < J_best - alpha·J. Returns (position or -1, sequences evaluated).
    """
    free = free0.copy()
    lane_last = lane_last0.copy()
    m = order.shape[0]
    scratch = np.empty(m + 1)
    prefix_cost, _ = walk(
        order[:first],
        free,
        lane_last,
        lane,
        earliest,
        latest,
        reference,
        weight,
        fixed,
        res,
        off,
        clearance,
        rear,
        scratch,
    )
    suffix = order[first:]
    seq = np.empty(suffix.shape[0] + 1, dtype=np.int64)
    best_pos = -1
    best_j = np.inf
    evaluated = 0
    for pos in range(suffix.shape[0], -1, -1):
        seq[:pos] = suffix[:pos]
        seq[pos] = new
        seq[pos + 1 :] = suffix[pos:]
        f = free.copy()
        ll = lane_last.copy()
        j, ok = walk(seq, f, ll, lane, earliest, latest, reference, weight, fixed, res, off, clearance, rear, scratch)
        evaluated += 1
        if not ok:
            continue
        j += prefix_cost
        if best_pos < 0 or j < best_j - alpha * j:
            best_pos = first + pos
            best_j = j
    return best_pos, evaluated


def walk_packed(pp: PackedProblem, order) -> tuple[np.ndarray, float, bool]:
    """Arrival times, objective and feasibility of a whole sequence from the problem's start."""
    order = np.asarray(order, dtype=np.int64)
    arrivals = np.empty(order.shape[0])
    cost, ok = walk(
        order,
        pp.free0.copy(),
        pp.lane_last0.copy(),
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
        arrivals,
    )
    return arrivals, cost, ok


def _compile_all() -> None:
    problem = SchedulingProblem(
        lane=(0, 1),
        earliest=(1.0, 1.0),
        latest=(9.0, 9.0),
        reference=(0.5, 0.5),
        uses=(((0, 0.1),), ((0, 0.2),)),
        clearance=(1.0, 1.0),
        rear_headway=1.0,
        fixed=(None, None),
        counted=(True, True),
        n_resources=1,
    )
    pp = pack(problem)
    walk_packed(pp, [0, 1])
    best_insertion(
        np.array([0], dtype=np.int64),
        0,
        1,
        0.0,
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


def warm() -> float:
    """Compile (or load from numba's cache) the kernels of this module; seconds spent now."""
    return warm_up("schedule", _compile_all)
