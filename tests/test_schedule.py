"""Arrival times of a given sequence: hand-computed cases and invariants."""

import math
import random

import pytest

from cavsumo.scheduling.schedule import SchedulingProblem, arrival_times, feasible, objective, violations
from tests.helpers import quadrant_uses, random_snapshot


def problem(lanes, earliest, uses, *, clearance=1.5, rear=1.5, fixed=None, latest=None):
    n = len(lanes)
    return SchedulingProblem(
        lane=tuple(lanes),
        earliest=tuple(earliest),
        latest=tuple(latest or [math.inf] * n),
        reference=tuple(earliest),
        uses=tuple(uses),
        clearance=tuple([clearance] * n),
        rear_headway=rear,
        fixed=tuple(fixed or [None] * n),
        counted=tuple([True] * n),
        n_resources=4,
    )


def test_same_lane_rear_headway():
    p = problem([0, 0], [10.0, 10.2], [((0, 0.0),), ((1, 0.0),)])
    assert arrival_times(p, [0, 1]) == pytest.approx([10.0, 11.5])


def test_lateral_headway_uses_offsets():
    # CAV 0 reaches resource 2 at 10 + 0.5; CAV 1 enters resource 2 at offset 0 -> a1 >= 10.5 + 1.5
    p = problem([0, 1], [10.0, 10.0], [((0, 0.0), (2, 0.5)), ((2, 0.0),)])
    assert arrival_times(p, [0, 1]) == pytest.approx([10.0, 12.0])
    # the other order: CAV 1 at 10 holds resource 2 until 11.5; CAV 0 reaches it 0.5 s after its arrival
    assert arrival_times(p, [1, 0]) == pytest.approx([10.0, 11.0])


def test_non_conflicting_pair_crosses_together():
    # opposite straights (paper §V): N straight uses quadrants 0,1; S straight uses 2,3
    p = problem([0, 2], [10.0, 10.0], [quadrant_uses(0, "straight"), quadrant_uses(2, "straight")])
    assert arrival_times(p, [0, 1]) == pytest.approx([10.0, 10.0])


def test_paper_pairing_example_132_beats_123():
    # CAV1 lane 1 straight, CAV2 lane 2 left, CAV3 lane 3 straight at similar distances
    uses = [quadrant_uses(0, "straight"), quadrant_uses(1, "left"), quadrant_uses(2, "straight")]
    p = problem([0, 1, 2], [10.0, 10.1, 10.2], uses)
    j = {}
    for order in ([0, 1, 2], [0, 2, 1]):
        a = arrival_times(p, order)
        j[tuple(order)] = objective(p, order, a)
    assert j[(0, 2, 1)] < j[(0, 1, 2)]


def test_fixed_vehicle_keeps_time_and_blocks_others():
    p = problem([0, 1], [10.0, 9.0], [((0, 0.0),), ((0, 0.0),)], fixed=[12.0, None])
    assert arrival_times(p, [0, 1]) == pytest.approx([12.0, 13.5])


def test_infeasible_when_latest_exceeded():
    p = problem([0, 0], [10.0, 10.0], [((0, 0.0),), ((0, 0.0),)], latest=[math.inf, 11.0])
    order = [0, 1]
    assert not feasible(p, order, arrival_times(p, order))


@pytest.mark.parametrize("seed", range(30))
def test_invariants_on_random_sequences(seed):
    rng = random.Random(seed)
    snap = random_snapshot(rng, rng.randrange(2, 25))
    p = snap.problem
    # a random order that keeps same-lane order (by distance)
    heads = {}
    for i in range(p.size):
        heads.setdefault(p.lane[i], []).append(i)
    order = []
    while any(heads.values()):
        lane = rng.choice([k for k, v in heads.items() if v])
        order.append(heads[lane].pop(0))
    a = arrival_times(p, order)
    assert violations(p, order, a) == []
    assert all(x >= p.earliest[i] - 1e-12 for i, x in zip(order, a))
    assert objective(p, order, a) == pytest.approx(sum(x - p.reference[i] for i, x in zip(order, a)))


def test_violations_detects_broken_plans():
    p = problem([0, 1], [10.0, 10.0], [((0, 0.0),), ((0, 0.0),)])
    assert any("resource 0" in v for v in violations(p, [0, 1], [10.0, 10.5]))
    assert any("permutation" in v for v in violations(p, [0], [10.0]))
    assert any("before its earliest" in v for v in violations(p, [0, 1], [9.0, 12.0]))
