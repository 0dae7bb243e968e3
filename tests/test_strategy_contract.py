"""The contract every registered strategy must meet (Gymnasium-style checker).

For every strategy, on random snapshots: the plan is a permutation of the zone CAVs,
same-lane order is kept, every headway holds (also against reservations of CAVs that
already left), committed CAVs keep their times, the output is identical for the same
seed, and the plan is feasible whenever the current plan with new CAVs appended is.
"""

import random

import pytest

from cavsumo.scheduling.schedule import arrival_times, feasible, violations
from cavsumo.strategies import STRATEGIES
from cavsumo.strategies.base import reference_order
from tests.helpers import contract_snapshot

NAMES = STRATEGIES.names()
# every strategy, and the python reference kernel of those that have a compiled one
VARIANTS = [(n, None) for n in NAMES] + [(n, "python") for n in NAMES if "kernel" in [p.name for p in STRATEGIES.parameters(n)]]


def make(name: str, seed: int = 7, kernel: str | None = None):
    params = {} if kernel is None else {"kernel": kernel}
    names = [p.name for p in STRATEGIES.parameters(name)]
    if "iterations" in names:
        params["iterations"] = 40  # a fixed count: reproducible
    return STRATEGIES.create(name, params, seed=seed)


def same_lane_order_kept(snap, order):
    by_lane = {}
    for i in order:
        by_lane.setdefault(snap.problem.lane[i], []).append(i)
    return all(
        [snap.vehicles[i].distance_m for i in members] == sorted(snap.vehicles[i].distance_m for i in members)
        for members in by_lane.values()
    )


@pytest.mark.parametrize("name, kernel", VARIANTS)
@pytest.mark.parametrize("case", range(25))
def test_contract(name, kernel, case):
    rng = random.Random(1000 + case)
    reason = "period" if case % 3 else "arrival"
    snap = contract_snapshot(rng, rng.randrange(1, 16), reason=reason, tight=case % 2 == 1)
    plan = make(name, kernel=kernel).plan(snap)
    p = snap.problem
    assert sorted(plan.order) == list(range(p.size)), "not a permutation"
    assert same_lane_order_kept(snap, plan.order)
    # times are never earlier than the order's earliest schedule (FIFO may keep later promised times)
    assert all(a >= b - 1e-9 for a, b in zip(plan.arrivals, arrival_times(p, plan.order)))
    problems = violations(p, plan.order, plan.arrivals)
    assert problems == [], problems
    for i, a in zip(plan.order, plan.arrivals):
        if p.fixed[i] is not None:
            assert a == p.fixed[i]
    ref = reference_order(snap)
    if feasible(p, ref, arrival_times(p, ref)):
        assert feasible(p, plan.order, plan.arrivals), "a feasible plan existed (the current one) but was not returned"
    assert plan.sequences_evaluated >= 1
    again = make(name, kernel=kernel).plan(snap)
    assert again == plan, "not deterministic for a fixed seed"


@pytest.mark.parametrize("name", NAMES)
def test_rejects_unknown_parameter(name):
    from cavsumo.errors import ConfigError

    with pytest.raises(ConfigError, match="has no parameter 'nonsense'"):
        STRATEGIES.create(name, {"nonsense": 1})


def test_unknown_strategy_lists_known():
    from cavsumo.errors import ConfigError

    with pytest.raises(ConfigError) as err:
        STRATEGIES.create("magic", {})
    for name in NAMES:
        assert name in str(err.value)
