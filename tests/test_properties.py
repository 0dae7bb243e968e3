"""Property tests (hypothesis): scheduler invariants, every strategy's contract, controller bounds."""

import random

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cavsumo.control.analytic import energy_optimal
from cavsumo.control.trajectory import Limits
from cavsumo.scheduling.bounds import earliest_trackable_arrival, latest_arrival
from cavsumo.scheduling.schedule import arrival_times, feasible, objective, violations
from cavsumo.strategies import STRATEGIES
from cavsumo.strategies.base import reference_order
from tests.helpers import contract_snapshot

# derandomized: the same examples every run, so CI's verdict does not depend on the draw (a new
# draw found the DR case below in CI); `cavsumo.testing.check_strategy(name, cases=1500)` searches wider
SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


def lane_order(rng, p):
    heads = {}
    for i in range(p.size):
        heads.setdefault(p.lane[i], []).append(i)
    order = []
    while any(heads.values()):
        lane = rng.choice(sorted(k for k, v in heads.items() if v))
        order.append(heads[lane].pop(0))
    return order


@SETTINGS
@given(seed=st.integers(0, 10**6), n=st.integers(1, 20))
def test_scheduler_invariants(seed, n):
    rng = random.Random(seed)
    snap = contract_snapshot(rng, n)
    p = snap.problem
    fixed = [i for i in reference_order(snap) if p.fixed[i] is not None]
    free = [i for i in lane_order(rng, p) if p.fixed[i] is None]
    order = fixed + free
    a = arrival_times(p, order)
    assert violations(p, order, a) == []  # headways at every resource, lane order, a >= sigma-hat, committed kept
    assert objective(p, order, a) == pytest.approx(sum(x - p.reference[i] for i, x in zip(order, a) if p.counted[i]))


@SETTINGS
@given(
    seed=st.integers(0, 10**6),
    n=st.integers(1, 14),
    name=st.sampled_from(STRATEGIES.names()),
    reason=st.sampled_from(["arrival", "period"]),
)
# DR inserting several new CAVs one at a time left none feasible for a later one, where the
# reference sequence was feasible (found by this test in a clean-clone CI, 2026-12-25)
@example(seed=8460, n=13, name="dr", reason="arrival")
def test_every_strategy_contract(seed, n, name, reason):
    rng = random.Random(seed)
    snap = contract_snapshot(rng, n, reason=reason, tight=seed % 2 == 0)
    params = {"iterations": 10} if name == "mcts" else {}
    plan = STRATEGIES.create(name, params, seed=seed).plan(snap)
    p = snap.problem
    assert sorted(plan.order) == list(range(p.size))
    assert violations(p, plan.order, plan.arrivals) == []
    ref = reference_order(snap)
    if feasible(p, ref, arrival_times(p, ref)):
        assert feasible(p, plan.order, plan.arrivals)
    assert STRATEGIES.create(name, params, seed=seed).plan(snap) == plan


LIMITS = Limits(v_min=0.0, v_max=15.0, a_min=-3.0, a_max=3.0)


@SETTINGS
@given(distance=st.floats(40, 400), speed=st.floats(3, 15), final=st.floats(5, 15), extra=st.floats(0, 1))
def test_controller_within_bounds_and_on_time(distance, speed, final, extra):
    lo = earliest_trackable_arrival(distance=distance, speed=speed, crossing_speed=final, v_max=15, a_max=3, a_min=-3)
    hi = latest_arrival(distance=distance, speed=speed, crossing_speed=final, v_min=0, a_max=3, a_min=-3)
    if not (lo < float("inf") and hi > -float("inf")):
        return
    hi = min(hi, lo + 120.0)
    arrival = lo + extra * (hi - lo)
    traj = energy_optimal(
        t0=0.0, distance=distance, speed=speed, arrival_time=arrival, final_speed=final, limits=LIMITS
    )
    assert traj.end == pytest.approx(arrival, abs=1e-6)
    assert traj.position(traj.end) == pytest.approx(distance, abs=1e-5)
    assert traj.velocity(traj.end) == pytest.approx(final, abs=1e-5)
    for k in range(201):
        t = traj.end * k / 200
        assert -1e-6 <= traj.velocity(t) <= 15 + 1e-6
        assert -3 - 1e-6 <= traj.acceleration(t) <= 3 + 1e-6
