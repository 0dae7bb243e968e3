"""FIFO: appends new CAVs in entry order and never moves planned ones."""

import dataclasses
import random

from cavsumo.scheduling.schedule import violations
from cavsumo.strategies import STRATEGIES
from tests.helpers import random_snapshot


def test_fifo_keeps_entry_order_and_is_valid():
    rng = random.Random(4)
    snap = random_snapshot(rng, 12)
    plan = STRATEGIES.create("fifo", {}).plan(snap)
    assert plan.order == tuple(range(12))
    assert violations(snap.problem, plan.order, plan.arrivals) == []
    assert plan.sequences_evaluated == 1


def test_fifo_never_changes_planned_times():
    rng = random.Random(7)
    snap = random_snapshot(rng, 10)
    fifo = STRATEGIES.create("fifo", {})
    first = fifo.plan(snap)
    planned = dict(zip(first.order, first.arrivals))
    # the first 6 are planned; the last 4 arrive now
    vehicles = tuple(dataclasses.replace(v, planned=planned[i]) if i < 6 else v for i, v in enumerate(snap.vehicles))
    snap2 = dataclasses.replace(snap, vehicles=vehicles, current_order=tuple(range(6)), new=(6, 7, 8, 9))
    second = fifo.plan(snap2)
    again = dict(zip(second.order, second.arrivals))
    assert all(again[i] == planned[i] for i in range(6))
    assert second.order == tuple(range(10))
    assert violations(snap2.problem, second.order, second.arrivals) == []
