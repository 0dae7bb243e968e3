"""The example's own tests: cavsumo's strategy contract, and what "longest queue first" means.

Run from this directory with `python -m pytest` (no SUMO needed: snapshots are built in memory).
"""

from __future__ import annotations

import dataclasses
import random
from collections import Counter

import pytest
from longest_queue import LongestQueueFirst

from cavsumo.api import append_new
from cavsumo.testing import check_strategy, contract_snapshot, random_snapshot


def test_it_meets_the_strategy_contract():
    check_strategy(LongestQueueFirst)  # raises ContractError naming the first breach
    check_strategy("longest_queue:LongestQueueFirst", cases=5)  # by name, through the registry's checks
    check_strategy(LongestQueueFirst, params={"period_s": 0.5, "queue_m": 60.0}, cases=10)


def test_the_longest_lane_crosses_first_then_the_next():
    # 14 free CAVs on the 4 lanes of a cross, at a replanning instant
    snap = dataclasses.replace(random_snapshot(random.Random(4), 14), reason="period")
    plan = LongestQueueFirst().plan(snap)
    lanes = [snap.problem.lane[i] for i in plan.order]
    counts = Counter(snap.problem.lane)
    longest = max(counts, key=counts.get)
    assert list(counts.values()).count(counts[longest]) == 1, "the snapshot should have one longest lane"
    # the longest lane's CAVs cross first, nearest to the stop line first
    first = plan.order[: counts[longest]]
    assert lanes[: counts[longest]] == [longest] * counts[longest]
    assert [snap.vehicles[i].distance_m for i in first] == sorted(snap.vehicles[i].distance_m for i in first)
    # every lane crosses as one block, longer queues before shorter ones
    blocks = [lane for k, lane in enumerate(lanes) if k == 0 or lanes[k - 1] != lane]
    assert len(blocks) == len(counts)
    assert [counts[lane] for lane in blocks] == sorted(counts.values(), reverse=True)


def test_with_no_queue_in_reach_the_nearest_lane_head_goes_first():
    snap = dataclasses.replace(random_snapshot(random.Random(4), 14), reason="period")
    plan = LongestQueueFirst(queue_m=1.0).plan(snap)  # every CAV is farther than 1 m: all queues are 0
    nearest = min(range(len(snap.vehicles)), key=lambda i: snap.vehicles[i].distance_m)
    assert plan.order[0] == nearest


def test_between_periods_new_cavs_are_appended():
    snap = contract_snapshot(random.Random(5), 10, reason="arrival")
    assert LongestQueueFirst().plan(snap) == append_new(snap)


def test_parameters_are_checked():
    with pytest.raises(ValueError, match="period_s must be > 0"):
        LongestQueueFirst(period_s=0.0)
    with pytest.raises(ValueError, match="queue_m must be >= 0"):
        LongestQueueFirst(queue_m=-1.0)


def test_installed_it_is_found_by_its_short_name():
    from cavsumo.strategies import STRATEGIES

    if "longest-queue" not in STRATEGIES.names():
        pytest.skip("the distribution is not installed (pip install -e .)")
    assert STRATEGIES.get("longest-queue") is LongestQueueFirst
    assert "cavsumo-longest-queue" in STRATEGIES.origin("longest-queue")
    assert STRATEGIES.defaults("longest-queue") == {"period_s": 2.0, "queue_m": 0.0}
