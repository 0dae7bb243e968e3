"""The compiled kernels against the pure-Python reference (cavsumo/scheduling/kernels.py,
mcts_kernel.py): the arrival recursion and DR bit for bit, MCTS by its guarantees."""

from __future__ import annotations

import dataclasses
import os
import random
import subprocess
import sys
import time

import numpy as np
import pytest

from cavsumo.errors import ConfigError
from cavsumo.scheduling import compiled, kernels
from cavsumo.scheduling.schedule import arrival_times, feasible, objective, violations
from cavsumo.strategies import STRATEGIES, mcts_compiled
from cavsumo.strategies.base import append_new, fixed_prefix, free_lanes, reference_order
from tests.helpers import contract_snapshot


def lane_consistent_orders(snap, rng: random.Random, count: int):
    """Random complete orders: the committed prefix, then lane heads drawn at random."""
    for _ in range(count):
        lanes = {k: list(v) for k, v in free_lanes(snap).items()}
        order = list(fixed_prefix(snap))
        while lanes:
            k = rng.choice(sorted(lanes))
            order.append(lanes[k].pop(0))
            if not lanes[k]:
                del lanes[k]
        yield order


@pytest.mark.parametrize("case", range(30))
def test_compiled_walk_equals_the_reference_recursion(case):
    rng = random.Random(case)
    snap = contract_snapshot(rng, rng.randrange(1, 14), tight=case % 2 == 0)
    p = snap.problem
    pp = kernels.pack(p)
    for order in lane_consistent_orders(snap, rng, 5):
        arrivals, cost, ok = kernels.walk_packed(pp, order)
        expected = arrival_times(p, order)
        assert arrivals.tolist() == expected  # same operations in the same order: bit for bit
        assert cost == objective(p, order, expected)
        assert ok == feasible(p, order, expected)


@pytest.mark.parametrize("alpha", [0.0, 0.05])
def test_compiled_dr_gives_the_reference_plans(alpha):
    python = STRATEGIES.create("dr", {"alpha": alpha, "kernel": "python"})
    fast = STRATEGIES.create("dr", {"alpha": alpha, "kernel": "compiled"})
    for case in range(60):
        rng = random.Random(500 + case)
        snap = contract_snapshot(rng, rng.randrange(1, 16), reason="arrival", tight=case % 2 == 1)
        expected = python.plan(snap)
        assert fast.plan(snap) == expected
        assert fast._plan_compiled(snap) == expected  # the kernel itself, also where `plan` takes the python path


def test_compiled_dr_takes_the_python_path_only_below_its_threshold(monkeypatch):
    """Small zones skip the packing (it costs more than the kernel saves there); larger ones use the kernel."""
    from cavsumo.strategies import dynamic_resequencing as drm

    fast = STRATEGIES.create("dr", {"kernel": "compiled"})
    packed = []
    monkeypatch.setattr(kernels, "pack", lambda p, _pack=kernels.pack: packed.append(p.size) or _pack(p))
    rng = random.Random(7)
    for n in (1, drm.PYTHON_BELOW - 1, drm.PYTHON_BELOW, drm.PYTHON_BELOW + 4):
        fast.plan(contract_snapshot(rng, n, reason="arrival"))
    assert packed == [drm.PYTHON_BELOW, drm.PYTHON_BELOW + 4]


def mcts(seed=3, **params):
    return STRATEGIES.create("mcts", {"kernel": "compiled", **params}, seed=seed)


@pytest.mark.parametrize("case", range(20))
def test_compiled_mcts_plans_are_valid_not_worse_than_the_current_plan_and_seeded(case):
    rng = random.Random(900 + case)
    snap = contract_snapshot(rng, rng.randrange(2, 16), tight=case % 2 == 1)
    plan = mcts(iterations=60, rollouts=16).plan(snap)
    assert violations(snap.problem, plan.order, plan.arrivals) == []
    current = append_new(dataclasses.replace(snap, reason="arrival"))
    if feasible(snap.problem, current.order, current.arrivals):
        assert feasible(snap.problem, plan.order, plan.arrivals)
        assert plan.objective_s <= current.objective_s + 1e-9
    assert mcts(iterations=60, rollouts=16).plan(snap) == plan  # same seed and count: same plan
    n_free = sum(len(v) for v in free_lanes(snap).values())
    assert plan.sequences_evaluated >= (2 + 16 if n_free >= 2 else 1)  # the two seeds and at least one batch


def test_compiled_mcts_finds_the_optimum_when_it_exhausts_a_small_tree():
    from cavsumo.strategies.exact import search

    for case in range(12):
        rng = random.Random(40 + case)
        snap = contract_snapshot(rng, rng.randrange(3, 8))
        plan = mcts(iterations=5000, rollouts=4).plan(snap)  # far more than the tree has nodes
        best = search(snap, budget_ms=0)
        if best.feasible:
            assert plan.objective_s == pytest.approx(best.objective_s, abs=1e-9)


def test_compiled_mcts_with_a_wall_budget_grows_its_tree_and_returns_a_valid_plan(monkeypatch):
    monkeypatch.setattr(mcts_compiled, "INITIAL_CAPACITY", 8)
    grown = []
    original = mcts_compiled.Tree.grow

    def grow(self, used):
        grown.append(used)
        original(self, used)

    monkeypatch.setattr(mcts_compiled.Tree, "grow", grow)
    snap = contract_snapshot(random.Random(5), 15)
    plan = mcts(budget_ms=30).plan(snap)
    assert grown, "the tree never needed more than 8 nodes"
    assert violations(snap.problem, plan.order, plan.arrivals) == []


def test_compiled_mcts_differs_with_the_seed_but_explores_the_same_space():
    rng = random.Random(77)
    snap = contract_snapshot(rng, 14)
    plans = [mcts(seed=s, iterations=30, rollouts=8).plan(snap) for s in range(4)]
    for plan in plans:
        assert sorted(plan.order) == list(range(snap.problem.size))
        assert plan.order[: len(fixed_prefix(snap))] == fixed_prefix(snap)


def test_compiled_mcts_at_least_matches_the_python_kernel_on_dense_snapshots():
    """Same iterations and rollouts: the compiled search is the same algorithm, so its plans
    are as good on average (the random streams differ, so single plans may)."""
    from cavsumo.bench import _bench_model
    from cavsumo.config import Scenario
    from cavsumo.experiments.snapshots import draw_snapshot

    sc = Scenario()
    model = _bench_model(sc)
    rng = np.random.default_rng(3)
    gaps = []
    for k in range(6):
        snap = draw_snapshot(rng=rng, n=20, model=model, scenario=sc)
        j = {
            kern: STRATEGIES.create("mcts", {"kernel": kern, "iterations": 150}, seed=k).plan(snap).objective_s
            for kern in ("compiled", "python")
        }
        gaps.append((j["compiled"] - j["python"]) / j["python"])
    assert np.mean(gaps) <= 0.01


def test_a_strategy_reports_its_warm_up_once_per_process():
    mcts()
    assert "mcts" in compiled.warmup_seconds() and "schedule" in compiled.warmup_seconds()
    assert mcts().warmup_s == 0.0  # already warm: nothing compiled inside later creations


@pytest.mark.parametrize("name", ["mcts", "dr"])
def test_an_unknown_kernel_is_a_clear_error(name):
    with pytest.raises((ConfigError, ValueError), match="kernel must be one of compiled, python"):
        STRATEGIES.create(name, {"kernel": "gpu"})


def test_reference_order_is_the_compiled_seed():
    """With zero iterations the search returns the better of the current plan and the greedy rollout."""
    rng = random.Random(8)
    snap = contract_snapshot(rng, 10)
    plan = mcts(iterations=0, budget_ms=1e-6).plan(snap)
    ref = reference_order(snap)
    assert plan.objective_s <= objective(snap.problem, ref, arrival_times(snap.problem, ref)) + 1e-9 or not feasible(
        snap.problem, ref, arrival_times(snap.problem, ref)
    )


@pytest.mark.sumo
def test_a_run_reports_the_warm_up_it_paid_and_a_warm_process_pays_none(tmp_path):
    from cavsumo.config import PluginConfig, RunConfig, Scenario
    from cavsumo.pipeline import run_scenario

    sc = Scenario(run=RunConfig(duration_s=30.0), strategy=PluginConfig("mcts", (("iterations", 5),)))
    first = run_scenario(sc, out_dir=tmp_path / "a").summary
    second = run_scenario(sc, out_dir=tmp_path / "b").summary
    assert first["kernel_warmup_s"] >= 0.0 and first["status"] == "complete"
    assert second["kernel_warmup_s"] == 0.0  # the kernels were warm: nothing compiled or loaded again


def _waiting_on(path, pid: int) -> bool:
    """Whether process `pid` waits for a lock on the file at `path` (Linux's /proc/locks lists a
    waiter after "->")."""
    inode = os.stat(path).st_ino
    for line in open("/proc/locks").read().splitlines():
        fields = line.split()
        if "->" in fields and fields[fields.index("->") + 4] == str(pid) and fields[-3].endswith(f":{inode}"):
            return True
    return False


@pytest.mark.skipif(not os.path.exists("/proc/locks"), reason="needs Linux's /proc/locks")
def test_processes_warming_the_same_kernels_take_turns(tmp_path):
    """A process that warms a kernel family while another compiles it waits for that one (and
    then loads numba's cache) instead of compiling the same code again."""
    import fcntl

    name = f"test-{os.getpid()}"
    done = tmp_path / "done"
    code = (
        "import pathlib, sys\nfrom cavsumo.scheduling.compiled import warm_up\n"
        f"warm_up({name!r}, lambda: pathlib.Path({str(done)!r}).write_text('warm'))\n"
    )
    lock = compiled.lock_path(name)
    with open(lock, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)  # this process is compiling the family
        proc = subprocess.Popen([sys.executable, "-c", code])
        try:
            deadline = time.monotonic() + 120
            while not _waiting_on(lock, proc.pid):  # the event: its wait shows in /proc/locks
                assert proc.poll() is None, "the second process did not wait for the lock"
                assert time.monotonic() < deadline, "the second process never asked for the lock"
                os.sched_yield()  # poll the event, no wall-clock sleep
            assert not done.exists()  # it waits: nothing compiled while the first one holds the lock
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)
        assert proc.wait(timeout=120) == 0
    assert done.read_text() == "warm"
    assert compiled.lock_path(name) == lock and compiled.lock_path("other") != lock
    lock.unlink()
