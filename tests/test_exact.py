"""The exact branch and bound ("exact") against brute force and against the paper's MILP."""

from __future__ import annotations

import itertools
import math
import random
import time
from dataclasses import replace

import pytest

from cavsumo.scheduling.schedule import arrival_times, feasible, objective, violations
from cavsumo.strategies.base import (
    STRATEGIES,
    ZoneSnapshot,
    ZoneVehicle,
    evaluate,
    fixed_prefix,
    free_lanes,
    reference_order,
)
from cavsumo.strategies.exact import Exact, search
from tests.helpers import contract_snapshot, random_snapshot


def build(
    rng: random.Random,
    n: int,
    *,
    n_fixed: int = 0,
    n_planned: int = 0,
    slack: tuple[float, float] | None = None,
    reservations: bool = False,
) -> ZoneSnapshot:
    """A random snapshot with committed CAVs, a current plan, latest times, reservations.

    The `n_fixed` nearest CAVs are committed at their FIFO times (some already in the
    junction, hence not counted); the next `n_planned` free CAVs form the current plan in
    a random lane-consistent order; the rest are new. `slack` draws latest - earliest.
    """
    base = random_snapshot(rng, n)
    p = base.problem
    t = base.t
    if reservations:
        free0 = tuple(t + rng.uniform(-1.0, 3.0) if rng.random() < 0.7 else -math.inf for _ in range(p.n_resources))
        lane_last = tuple((lane, t + rng.uniform(-2.0, 1.0)) for lane in range(4) if rng.random() < 0.5)
        p = replace(p, resource_free=free0, lane_last=lane_last)
    by_distance = sorted(range(n), key=lambda i: (base.vehicles[i].distance_m, i))
    fixed_ids = by_distance[:n_fixed]
    fifo_times = dict(zip(fixed_ids, arrival_times(p, fixed_ids)))
    in_junction = {i for i in fixed_ids if rng.random() < 0.3}
    fixed = tuple(fifo_times.get(i) for i in range(n))
    counted = tuple(i not in in_junction for i in range(n))
    latest = p.latest
    if slack is not None:
        latest = tuple(e + rng.uniform(*slack) for e in p.earliest)
    p = replace(p, fixed=fixed, counted=counted, latest=latest)
    # current plan: committed CAVs, then a random lane-consistent interleaving of planned ones
    planned = by_distance[n_fixed : n_fixed + n_planned]
    queues: dict[int, list[int]] = {}
    for i in planned:
        queues.setdefault(p.lane[i], []).append(i)
    interleaved = []
    while queues:
        lane = rng.choice(sorted(queues))
        interleaved.append(queues[lane].pop(0))
        if not queues[lane]:
            del queues[lane]
    current = tuple(fixed_ids) + tuple(interleaved)
    new = tuple(i for i in range(n) if i not in current)
    planned_times = dict(zip(current, arrival_times(p, current)))
    vehicles = tuple(
        replace(v, committed=i in fifo_times, in_junction=i in in_junction, planned=planned_times.get(i))
        for i, v in enumerate(base.vehicles)
    )
    return ZoneSnapshot(t, "period", vehicles, p, current, new)


def brute_force(snapshot: ZoneSnapshot) -> float | None:
    """Best feasible objective over all lane interleavings (None when none is feasible)."""
    problem = snapshot.problem
    prefix = fixed_prefix(snapshot)
    lanes = free_lanes(snapshot)
    slots = [lane for lane, members in lanes.items() for _ in members]
    best = None
    for pattern in set(itertools.permutations(slots)):
        heads = {lane: iter(members) for lane, members in lanes.items()}
        order = prefix + tuple(next(heads[lane]) for lane in pattern)
        arrivals = arrival_times(problem, order)
        if feasible(problem, order, arrivals):
            j = objective(problem, order, arrivals)
            if best is None or j < best:
                best = j
    return best


def cases(seed: int, count: int, n_max: int):
    rng = random.Random(seed)
    out = []
    for k in range(count):
        n = rng.randint(1, n_max)
        kind = k % 5
        if kind == 4:
            out.append(contract_snapshot(rng, n, tight=k % 2 == 0))
        elif kind == 0:
            out.append(random_snapshot(rng, n))
        elif kind == 1:
            out.append(build(rng, n, n_fixed=rng.randint(0, min(3, n)), n_planned=rng.randint(0, n)))
        elif kind == 2:
            out.append(build(rng, n, n_fixed=rng.randint(0, min(2, n)), slack=(0.0, 8.0)))
        else:
            out.append(build(rng, n, n_fixed=rng.randint(0, min(3, n)), n_planned=rng.randint(0, n), reservations=True))
    return out


def test_exact_equals_brute_force():
    n_feasible = n_infeasible = 0
    for snap in cases(11, 90, 8):
        best = brute_force(snap)
        result = search(snap)
        assert result.optimal
        if best is None:
            n_infeasible += 1
            assert not result.feasible
            plan = Exact().plan(snap)
            free_part = tuple(i for i in reference_order(snap) if snap.problem.fixed[i] is None)
            assert plan.order == fixed_prefix(snap) + free_part
            continue
        n_feasible += 1
        assert result.feasible
        assert result.objective_s == pytest.approx(best, abs=1e-9)
        plan = Exact().plan(snap)
        assert plan.objective_s == pytest.approx(best, abs=1e-9)
    assert n_feasible >= 50 and n_infeasible >= 1


def test_exact_agrees_with_milp():
    pytest.importorskip("highspy")
    from cavsumo.errors import InfeasibleError
    from cavsumo.scheduling.milp import priorities_acyclic, solve_milp

    compared = 0
    for snap in cases(23, 80, 8):
        assert priorities_acyclic(snap.problem)
        result = search(snap)
        try:
            value, arrivals = solve_milp(snap.problem, prefix=fixed_prefix(snap), lanes=free_lanes(snap))
        except InfeasibleError:
            assert not result.feasible
            continue
        assert result.feasible
        assert value == pytest.approx(result.objective_s, abs=1e-6)
        # the MILP's own schedule is valid in the sequence model's terms
        order = tuple(sorted(range(snap.problem.size), key=lambda i: (arrivals[i], i)))
        assert violations(snap.problem, order, [arrivals[i] for i in order], tol=1e-6) == []
        compared += 1
    assert compared >= 50


def test_plan_is_valid_permutation_not_worse_and_deterministic():
    for snap in cases(5, 60, 12):
        problem = snap.problem
        a = Exact().plan(snap)
        b = Exact().plan(snap)
        assert a == b
        assert sorted(a.order) == list(range(problem.size))
        assert a.order[: len(fixed_prefix(snap))] == fixed_prefix(snap)
        assert len(a.arrivals) == len(a.order)
        assert list(a.arrivals) == arrival_times(problem, a.order)
        assert a.sequences_evaluated >= 2
        _, ref_j, ref_ok = evaluate(problem, reference_order(snap))
        if ref_ok:
            assert a.objective_s <= ref_j + 1e-9
        if feasible(problem, a.order, a.arrivals):
            assert violations(problem, a.order, a.arrivals) == []


def test_budget_returns_quickly_with_valid_plan():
    rng = random.Random(3)
    snap = build(rng, 30, n_fixed=2, n_planned=20)
    t0 = time.perf_counter()
    plan = Exact(budget_ms=1.0).plan(snap)
    elapsed = time.perf_counter() - t0
    assert elapsed < 1.0
    problem = snap.problem
    assert violations(problem, plan.order, plan.arrivals) == []
    _, ref_j, ref_ok = evaluate(problem, reference_order(snap))
    assert ref_ok and plan.objective_s <= ref_j + 1e-9


def test_registered_with_parameters():
    assert STRATEGIES.get("exact") is Exact
    params = {p.name: p for p in STRATEGIES.parameters("exact")}
    assert set(params) == {"budget_ms", "period_s"}
    assert all(p.doc for p in params.values())
    strategy = STRATEGIES.create("exact", {"budget_ms": 50.0})
    assert strategy.period_s == 2.0 and strategy.budget_ms == 50.0
    with pytest.raises(Exception):
        STRATEGIES.create("exact", {"period_s": 0.0})


def test_arrival_snapshot_is_optimised_too():
    rng = random.Random(8)
    snap = build(rng, 8, n_planned=8)
    assert snap.new == ()
    best = brute_force(snap)
    plan = Exact().plan(replace(snap, reason="arrival"))
    assert plan.objective_s == pytest.approx(best, abs=1e-9)


def test_in_junction_cav_is_not_counted_but_blocks():
    v = [
        ZoneVehicle("a", 0, 0, 0.0, 15.0, 90.0, True, True, 100.0),
        ZoneVehicle("b", 1, 0, 30.0, 15.0, 95.0, False, False, None),
    ]
    base = random_snapshot(random.Random(0), 2)
    p = replace(
        base.problem,
        lane=(0, 1),
        earliest=(100.0, 100.0),
        reference=(99.0, 99.5),
        uses=(((0, 0.0), (1, 0.2)), ((1, 0.0), (2, 0.2))),
        clearance=(1.5, 1.5),
        fixed=(100.0, None),
        counted=(False, True),
    )
    snap = ZoneSnapshot(100.0, "period", tuple(v), p, (0,), (1,))
    plan = Exact().plan(snap)
    assert plan.order == (0, 1)
    assert plan.arrivals[1] == pytest.approx(100.0 + 0.2 + 1.5)
    assert plan.objective_s == pytest.approx(plan.arrivals[1] - 99.5)


def test_milp_can_beat_sequences_when_offsets_exceed_clearance():
    """The documented condition matters: with offset spread > clearance, cyclic priorities pay off."""
    pytest.importorskip("highspy")
    from cavsumo.scheduling.milp import priorities_acyclic, solve_milp

    base = random_snapshot(random.Random(0), 3)
    # CAV k (lane k) reaches resource k at once and resource k+1 two seconds later
    p = replace(
        base.problem,
        lane=(0, 1, 2),
        earliest=(0.0, 0.0, 0.0),
        reference=(0.0, 0.0, 0.0),
        uses=(((0, 0.0), (1, 2.0)), ((1, 0.0), (2, 2.0)), ((2, 0.0), (0, 2.0))),
        clearance=(0.5, 0.5, 0.5),
        n_resources=3,
    )
    vehicles = tuple(replace(v, lane=k) for k, v in enumerate(base.vehicles))
    snap = ZoneSnapshot(0.0, "period", vehicles, p, (), (0, 1, 2))
    assert not priorities_acyclic(p)
    value, _ = solve_milp(p, prefix=(), lanes=free_lanes(snap))
    assert value == pytest.approx(0.0, abs=1e-6)  # every CAV yields to the next: a cycle
    assert search(snap).objective_s == pytest.approx(2.5) == brute_force(snap)
