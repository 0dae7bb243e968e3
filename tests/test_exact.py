"""The exact branch and bound ("exact"), both kernels: against brute force, against each
other (the compiled one node for node in mirror mode), against the paper's MILP; its
lower bound, its budget stop, determinism and parameters."""

from __future__ import annotations

import dataclasses
import itertools
import math
import random
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from cavsumo.errors import ConfigError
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
from cavsumo.strategies.exact import INF, Exact, _prepare, _search, prove, search
from tests.helpers import contract_snapshot, random_snapshot

KERNELS = ("compiled", "python")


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
    """Snapshots of every kind: plain, current plans, fixed prefixes (some CAVs not
    counted), tight latest times (some infeasible), reservations, contract snapshots."""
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


def kernel_inputs(snap: ZoneSnapshot):
    """What `search` hands to a kernel: lane data, state after the prefix, reference part."""
    problem = snap.problem
    lanes_map = free_lanes(snap)
    lanes = [lanes_map[k] for k in sorted(lanes_map)]
    g0, free0, ll0, V = _prepare(problem, fixed_prefix(snap), lanes)
    reference_free = [i for i in reference_order(snap) if problem.fixed[i] is None]
    return problem, lanes, V, g0, free0, ll0, reference_free


def same_but_time(a, b) -> bool:
    return dataclasses.replace(a, elapsed_ms=0.0) == dataclasses.replace(b, elapsed_ms=0.0)


def test_both_kernels_equal_brute_force():
    n_feasible = n_infeasible = 0
    for snap in cases(11, 90, 8):
        best = brute_force(snap)
        for kernel in KERNELS:
            result = search(snap, budget_ms=0, kernel=kernel)
            assert result.optimal
            assert result.bound_s == result.objective_s
            plan = Exact(kernel=kernel).plan(snap)
            if best is None:
                assert not result.feasible and result.objective_s == INF
                free_part = tuple(i for i in reference_order(snap) if snap.problem.fixed[i] is None)
                assert result.order == plan.order == fixed_prefix(snap) + free_part
                continue
            assert result.feasible
            assert result.objective_s == pytest.approx(best, abs=1e-9)
            assert plan.objective_s == pytest.approx(best, abs=1e-9)
        if best is None:
            n_infeasible += 1
        else:
            n_feasible += 1
    assert n_feasible >= 50 and n_infeasible >= 1


def test_compiled_mirror_mode_makes_the_references_every_choice():
    """With the reference's child order, bound and seeds, the compiled kernel returns the
    Python kernel's result to the last bit: same sequence, cost, node and leaf counts."""
    from cavsumo.scheduling import exact_kernel

    search(random_snapshot(random.Random(0), 2), budget_ms=0)  # warm
    for snap in cases(17, 100, 11):
        problem, lanes, V, g0, free0, ll0, ref = kernel_inputs(snap)
        expected = _search(problem, lanes, V, g0, free0, ll0, ref, INF)
        got = exact_kernel.search(V, free0, ll0, g0, problem.rear_headway, problem.n_resources, ref, INF, mirror=True)
        assert got == expected


def test_kernels_agree_beyond_brute_force_sizes():
    for snap in cases(29, 40, 16):
        a = search(snap, budget_ms=0, kernel="python")
        b = search(snap, budget_ms=0, kernel="compiled")
        assert a.optimal and b.optimal and a.feasible == b.feasible
        if a.feasible:
            assert b.objective_s == pytest.approx(a.objective_s, abs=1e-9)
            _, j, ok = evaluate(snap.problem, b.order)
            assert ok and j == pytest.approx(b.objective_s, abs=1e-9)


def test_beam_pause_keeps_the_optimum():
    """The beam search that a long search runs once (here: at once) changes its
    incumbent, never the optimum it proves."""
    from cavsumo.scheduling import exact_kernel

    search(random_snapshot(random.Random(0), 2), budget_ms=0)  # warm
    for snap in cases(31, 60, 12):
        problem, lanes, V, g0, free0, ll0, ref = kernel_inputs(snap)
        expected = _search(problem, lanes, V, g0, free0, ll0, ref, INF)
        got = exact_kernel.search(V, free0, ll0, g0, problem.rear_headway, problem.n_resources, ref, INF, beam_after=1)
        assert got[2] and (got[0] is None) == (expected[0] is None)
        assert got[1] == expected[1] or got[1] == pytest.approx(expected[1], abs=1e-9)


def test_compiled_kernel_is_deterministic():
    for snap in cases(5, 30, 14):
        a = search(snap, budget_ms=0)
        b = search(snap, budget_ms=0)
        assert same_but_time(a, b)
        assert Exact().plan(snap) == Exact().plan(snap)
        # a stopped search stops at the same node whatever the chunking
        c = search(snap, budget_ms=0, node_limit=7)
        d = search(snap, budget_ms=0, node_limit=7)
        assert same_but_time(c, d)


@pytest.mark.parametrize("kernel", KERNELS)
def test_bound_is_a_lower_bound_of_the_optimum(kernel):
    stopped = 0
    for snap in cases(41, 60, 8):
        best = brute_force(snap)
        for limit in (1, 3, 12):
            r = search(snap, budget_ms=0, kernel=kernel, node_limit=limit)
            assert r.bound_s <= r.objective_s
            if best is not None:
                assert r.bound_s <= best + 1e-9
                assert r.objective_s >= best - 1e-9
            if r.optimal:
                assert r.bound_s == r.objective_s
            else:
                stopped += 1
    assert stopped >= 20


@pytest.mark.parametrize("kernel", KERNELS)
def test_a_stopped_search_returns_a_valid_plan_not_worse_than_the_current_one(kernel):
    rng = random.Random(3)
    snap = build(rng, 30, n_fixed=2, n_planned=20)
    r = search(snap, budget_ms=0, kernel=kernel, node_limit=50)
    assert r.optimal is False and r.nodes < 50 + 8
    problem = snap.problem
    arrivals = arrival_times(problem, r.order)
    assert violations(problem, r.order, arrivals) == []
    _, ref_j, ref_ok = evaluate(problem, reference_order(snap))
    assert ref_ok and r.feasible and r.objective_s <= ref_j + 1e-9
    assert r.bound_s <= r.objective_s
    plan = Exact(budget_ms=1.0, kernel=kernel).plan(snap)  # a wall budget: a valid plan whatever the machine
    assert violations(problem, plan.order, plan.arrivals) == []
    assert plan.objective_s <= ref_j + 1e-9


def test_dominance_table_growth_and_cap_do_not_change_the_optimum(monkeypatch):
    from cavsumo.scheduling import exact_kernel

    snaps = cases(7, 10, 16)
    expected = [search(s, budget_ms=0) for s in snaps]
    monkeypatch.setattr(exact_kernel, "MAX_SLOTS", 16)  # the table is cleared again and again
    monkeypatch.setattr(exact_kernel, "MAX_ENTRIES", 8)
    for snap, e in zip(snaps, expected):
        problem, lanes, V, g0, free0, ll0, ref = kernel_inputs(snap)
        got = exact_kernel.search(V, free0, ll0, g0, problem.rear_headway, problem.n_resources, ref, INF, slots_log2=1)
        assert got[2] and got[1] == pytest.approx(e.objective_s, abs=1e-9)


def test_prove_reports_proof_bound_and_time():
    snap = build(random.Random(2), 12, n_fixed=1, n_planned=8)
    for kernel in KERNELS:
        r = prove(snap, budget_s=10.0, kernel=kernel)
        assert r.optimal and r.bound_s == r.objective_s and r.elapsed_ms >= 0.0
        assert r.objective_s == pytest.approx(search(snap, budget_ms=0, kernel="python").objective_s, abs=1e-9)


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


@pytest.mark.parametrize("kernel", KERNELS)
def test_plan_is_valid_permutation_not_worse_and_deterministic(kernel):
    for snap in cases(5, 60, 12):
        problem = snap.problem
        a = Exact(kernel=kernel).plan(snap)
        b = Exact(kernel=kernel).plan(snap)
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


def test_registered_with_parameters():
    assert STRATEGIES.get("exact") is Exact
    params = {p.name: p for p in STRATEGIES.parameters("exact")}
    assert set(params) == {"budget_ms", "period_s", "kernel"}
    assert params["kernel"].default == "compiled"
    assert all(p.doc for p in params.values())
    strategy = STRATEGIES.create("exact", {"budget_ms": 50.0})
    assert strategy.period_s == 2.0 and strategy.budget_ms == 50.0 and strategy.kernel == "compiled"
    assert STRATEGIES.create("exact", {"kernel": "python"}).kernel == "python"
    with pytest.raises(ConfigError, match="period_s must be > 0"):
        STRATEGIES.create("exact", {"period_s": 0.0})


def test_unknown_kernel_is_a_clear_error():
    with pytest.raises(ConfigError, match="kernel must be one of compiled, python, got 'nonsense'"):
        STRATEGIES.create("exact", {"kernel": "nonsense"})
    with pytest.raises(ValueError, match="kernel must be one of"):
        Exact(kernel="nonsense")
    snap = random_snapshot(random.Random(1), 3)
    with pytest.raises(ValueError, match="kernel must be one of"):
        search(snap, kernel="nonsense")
    with pytest.raises(ValueError, match="kernel must be one of"):
        prove(snap, budget_s=1.0, kernel="nonsense")


def test_warm_up_happens_once_at_creation():
    Exact()  # warm (or already warm)
    assert Exact().warmup_s == 0.0
    assert Exact(kernel="python").warmup_s == 0.0


def test_warm_up_compiles_everything_a_search_runs():
    from cavsumo.scheduling import exact_kernel

    Exact()
    kernels = {name: f for name, f in vars(exact_kernel).items() if hasattr(f, "signatures")}
    before = {name: list(f.signatures) for name, f in kernels.items()}
    snap = build(random.Random(3), 24, n_fixed=2, n_planned=12, reservations=True)
    search(snap, budget_ms=0)
    search(snap, budget_ms=0, node_limit=20)
    search(snap, budget_ms=5.0)
    assert {name: list(f.signatures) for name, f in kernels.items()} == before


def test_python_kernel_never_loads_the_compiled_module():
    code = (
        "import sys, random\n"
        "from cavsumo.strategies.exact import Exact\n"
        "from tests.helpers import random_snapshot\n"
        "Exact(kernel='python').plan(random_snapshot(random.Random(0), 6))\n"
        "assert 'cavsumo.scheduling.exact_kernel' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])


def test_arrival_snapshot_is_optimised_too():
    rng = random.Random(8)
    snap = build(rng, 8, n_planned=8)
    assert snap.new == ()
    best = brute_force(snap)
    for kernel in KERNELS:
        plan = Exact(kernel=kernel).plan(replace(snap, reason="arrival"))
        assert plan.objective_s == pytest.approx(best, abs=1e-9)


@pytest.mark.parametrize("kernel", KERNELS)
def test_in_junction_cav_is_not_counted_but_blocks(kernel):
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
    plan = Exact(kernel=kernel).plan(snap)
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
    for kernel in KERNELS:
        assert search(snap, kernel=kernel).objective_s == pytest.approx(2.5) == brute_force(snap)
