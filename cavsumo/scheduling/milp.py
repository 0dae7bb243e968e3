"""The paper's scheduling MILP (Xu et al., eq. 1) solved with HiGHS: an exact cross-check.

Formulation (vehicle index i of `SchedulingProblem`; `a_i` = stop-line arrival, and the
arrival at resource z is `a_i + o_iz` since speed in the junction is constant, as in
the paper's `a_{i,z}`):

    min  Σ_{i counted} (a_i − reference_i)
    s.t. a_i = fixed_i                                         committed CAVs
         σ̂_i ≤ a_i ≤ min(latest_i, H)                          free CAVs
         a_q ≥ a_p + Δt_rear                                   p directly ahead of q on a lane
         a_q + o_qz ≥ a_p + o_pz + clear_p                     p ahead of q on a lane, both using z
         a_i + o_iz ≥ a_k + o_kz + clear_k                     k committed, i free, both using z
         a_i ≥ a_k + Δt_rear                                   k committed on i's lane
         a_i + o_iz ≥ resource_free[z],  a_i ≥ lane_last + Δt_rear   earlier reservations
         a_j + o_jz ≥ a_i + o_iz + clear_i − M_ijz (1 − b_ij)   i, j free, other lanes,
         a_i + o_iz ≥ a_j + o_jz + clear_j − M_jiz b_ij         both using z
         b_ij ∈ {0, 1}

One binary per pair of free CAVs on different lanes that share a resource, shared by all
resources they share: `b_ij = 1` means i crosses before j everywhere (paper: b_{i,j}).
Pairs whose order is fixed (same lane: lane order, nearest first; committed before
free) get the plain constraint; two committed CAVs get none (their times are given).
Differences from the paper's eq. (1): per-resource offsets instead of one variable per
subzone, the lateral headway is the leading CAV's clearance, the bounds use σ̂ (the
earliest trackable arrival) and the latest arrival, and earlier reservations enter.

Big-M. Let lo_i be the lower bound of a_i (σ̂_i raised by the committed CAVs and the
reservations) and `Lo = max lo_i`. Walking any sequence (docs/model.md "Scheduling"), placing a CAV
can raise what a later CAV sees by at most
`D = max(Δt_rear, max over z and users i, j of z of (o_iz + clear_i − o_jz))`, so the
k-th free CAV of any sequence arrives by `Lo + (k − 1)·D`: every arrival of every
sequence, in particular of the optimal one, lies below `H = Lo + (n_free − 1)·D`.
With `hi_i = min(latest_i, H)` as upper bound, each disjunct's M is the largest
violation the relaxed row can have inside the box, plus 1 s:
`M_ijz = max(0, hi_i + o_iz + clear_i − lo_j − o_jz) + 1`. A switched-off row is then
never binding inside the box, and the box contains the optimum.

Why this equals the sequence optimum of `cavsumo.strategies.exact` (when the
condition below holds). Every constraint is a difference constraint `a_v ≥ a_u + w_uv`
plus bounds. Fixing the binaries gives a priority relation (a graph with an edge per
ordered pair). (1) Each sequence induces a relation, and the walk of the sequence is
exactly the least solution of that relation's constraints (the longest path in the
acyclic graph, computed in topological order), which is optimal for it because the
objective is increasing in every a_i; so MILP ≤ sequence optimum. (2) Conversely, a
feasible relation is acyclic when every edge weight is positive: summing the rows
around a cycle gives 0 ≥ Σ w > 0. Its topological order (committed CAVs first: they
have no incoming edges; lane order respected: it is an edge) is a sequence of the tree
whose walk is the least solution of exactly these constraints (the walk constrains
precisely the pairs that share a resource or a lane, in sequence order), so its cost is
≤ the MILP value: sequence optimum ≤ MILP. Hence they coincide.

Condition: the lane edges have weight Δt_rear > 0, so what is needed is
`clear_i + o_iz − o_jz > 0` for every free pair (i, j) on different lanes sharing z,
i.e. on every resource the spread of offsets is below the clearance of its users
(sufficient: `max offset − min offset < min clearance`). On the 4-quadrant cross it
holds with room (offsets ≤ 2·3.2 m / 15 m/s ≈ 0.43 s, clearances ≥ 1.5 s). In general
it may fail (a long movement reaching a far resource late after a short one with small
clearance): then a feasible cyclic priority (i before j on z1, j before k on z2, k
before i on z3) can exist that no sequence realises, and the MILP value can be lower
than the sequence optimum. `priorities_acyclic(problem)` checks the condition.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from cavsumo.errors import InfeasibleError
from cavsumo.scheduling.schedule import SchedulingProblem


class MilpError(RuntimeError):
    """HiGHS did not prove optimality (time limit, numerical trouble, ...)."""


def _lanes_of(problem: SchedulingProblem, lanes: Mapping[int, Sequence[int]] | None) -> dict[int, list[int]]:
    free = [i for i in range(problem.size) if problem.fixed[i] is None]
    if lanes is None:
        out: dict[int, list[int]] = {}
        for i in free:
            out.setdefault(problem.lane[i], []).append(i)
        return out
    out = {lane: list(members) for lane, members in lanes.items()}
    listed = [i for members in out.values() for i in members]
    if sorted(listed) != free:
        raise ValueError("lanes must list every free CAV exactly once")
    for lane, members in out.items():
        if any(problem.lane[i] != lane for i in members):
            raise ValueError(f"lanes[{lane}] lists a CAV of another lane")
    return out


def priorities_acyclic(problem: SchedulingProblem) -> bool:
    """Sufficient condition for the MILP to equal the sequence optimum (see module doc).

    True when `clear_i + o_iz − o_jz > 0` for all CAVs i, j of different lanes using z.
    """
    users: dict[int, list[tuple[int, float]]] = {}
    for i, uses in enumerate(problem.uses):
        for z, o in uses:
            users.setdefault(z, []).append((i, o))
    for members in users.values():
        for i, oi in members:
            for j, oj in members:
                if i != j and problem.lane[i] != problem.lane[j] and problem.clearance[i] + oi - oj <= 0:
                    return False
    return True


def solve_milp(
    problem: SchedulingProblem,
    *,
    prefix: tuple[int, ...],
    lanes: Mapping[int, Sequence[int]] | None = None,
    time_limit_s: float = 60.0,
) -> tuple[float, list[float]]:
    """Optimal objective and arrival time per vehicle index (eq. 1, HiGHS).

    `prefix` is the committed CAVs (`fixed_prefix(snapshot)`; their mutual order does not
    matter, every free CAV follows them where it conflicts). `lanes` gives each lane's
    free CAVs nearest first (`free_lanes(snapshot)`); None = vehicle index order.
    Raises InfeasibleError when no schedule meets the latest times and MilpError when
    HiGHS stops without proving optimality.
    """
    import highspy  # optional dependency: only the cross-check needs it

    n = problem.size
    fixed = problem.fixed
    if sorted(prefix) != [i for i in range(n) if fixed[i] is not None]:
        raise ValueError("prefix must list exactly the committed CAVs")
    lane_lists = _lanes_of(problem, lanes)
    rear = problem.rear_headway
    uses = [dict(u) for u in problem.uses]
    clear = problem.clearance
    free = [i for members in lane_lists.values() for i in members]

    # lower bounds: σ̂, committed CAVs ahead (lane and resources), earlier reservations
    lane_last0 = dict(problem.lane_last)
    lo = {}
    for i in free:
        x = problem.earliest[i]
        last = lane_last0.get(problem.lane[i])
        if last is not None:
            x = max(x, last + rear)
        for z, o in uses[i].items():
            if problem.resource_free and problem.resource_free[z] > -math.inf:
                x = max(x, problem.resource_free[z] - o)
        for k in prefix:
            fk = fixed[k]
            assert fk is not None
            if problem.lane[k] == problem.lane[i]:
                x = max(x, fk + rear)
            for z, o in uses[i].items():
                if z in uses[k]:
                    x = max(x, fk + uses[k][z] + clear[k] - o)
        lo[i] = x

    # upper bounds: latest, and the horizon H that every sequence's walk respects
    free_users: dict[int, list[tuple[int, float]]] = {}
    for i in free:
        for z, o in uses[i].items():
            free_users.setdefault(z, []).append((i, o))
    step = rear
    for members in free_users.values():
        step = max(step, max(o + clear[i] for i, o in members) - min(o for _, o in members))
    horizon = (max(lo.values()) + (len(free) - 1) * step) if free else 0.0
    hi = {i: min(problem.latest[i], horizon) for i in free}
    for i in free:
        if hi[i] < lo[i] - 1e-9:
            raise InfeasibleError(f"CAV {i} cannot arrive between {lo[i]:.3f} and {problem.latest[i]:.3f} s")

    arrivals = [0.0] * n
    for k in prefix:
        arrivals[k] = float(fixed[k])  # type: ignore[arg-type]
    if not free:  # nothing to decide (HiGHS reports an empty model as "Empty")
        return sum(arrivals[i] - problem.reference[i] for i in range(n) if problem.counted[i]), arrivals

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("time_limit", float(time_limit_s))
    h.setOptionValue("mip_rel_gap", 0.0)
    h.setOptionValue("mip_abs_gap", 1e-9)
    h.setOptionValue("mip_feasibility_tolerance", 1e-9)
    h.setOptionValue("primal_feasibility_tolerance", 1e-9)
    var = {i: h.addVariable(lb=lo[i], ub=max(hi[i], lo[i]), obj=1.0 if problem.counted[i] else 0.0) for i in free}

    # same lane: rear headway between neighbours, resource headways for every pair
    for members in lane_lists.values():
        for p, q in zip(members, members[1:]):
            h.addConstr(var[q] - var[p] >= rear)
        for a_pos, p in enumerate(members):
            for q in members[a_pos + 1 :]:
                for z, o in uses[q].items():
                    if z in uses[p]:
                        h.addConstr(var[q] - var[p] >= uses[p][z] + clear[p] - o)

    # free pairs on different lanes sharing a resource: one priority binary each
    for x, i in enumerate(free):
        for j in free[x + 1 :]:
            if problem.lane[i] == problem.lane[j]:
                continue
            shared = [z for z in uses[i] if z in uses[j]]
            if not shared:
                continue
            b = h.addBinary()
            for z in shared:
                oi, oj = uses[i][z], uses[j][z]
                m1 = max(0.0, hi[i] + oi + clear[i] - lo[j] - oj) + 1.0  # switches off "i before j"
                m2 = max(0.0, hi[j] + oj + clear[j] - lo[i] - oi) + 1.0  # switches off "j before i"
                h.addConstr(var[j] - var[i] - m1 * b >= oi + clear[i] - oj - m1)
                h.addConstr(var[i] - var[j] + m2 * b >= oj + clear[j] - oi)

    h.setMinimize()
    h.run()
    status = h.getModelStatus()
    if status == highspy.HighsModelStatus.kInfeasible:
        raise InfeasibleError("the MILP has no feasible schedule (latest arrival times too tight)")
    if status != highspy.HighsModelStatus.kOptimal:
        raise MilpError(f"HiGHS did not return an optimal schedule: {h.modelStatusToString(status)}")

    for i in free:
        arrivals[i] = float(h.val(var[i]))
    value = sum(arrivals[i] - problem.reference[i] for i in range(n) if problem.counted[i])
    return value, arrivals
