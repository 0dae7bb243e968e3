"""Small builders shared by the pure (SUMO-free) tests."""

from __future__ import annotations

import random

from cavsumo.scheduling.schedule import SchedulingProblem
from cavsumo.strategies.base import ZoneSnapshot, ZoneVehicle

# the paper's quadrants for a right-hand 4-arm cross: approach -> entry quadrant;
# straight uses 2 quadrants, left 3, right 1, proceeding counter-clockwise
ENTRY = {0: 0, 1: 1, 2: 2, 3: 3}
TURN_QUADRANTS = {"right": 1, "straight": 2, "left": 3}


def quadrant_uses(lane: int, turn: str, crossing_speed: float = 15.0, width: float = 6.4):
    q0 = ENTRY[lane]
    return tuple(((q0 + k) % 4, k * (width / 2) / crossing_speed) for k in range(TURN_QUADRANTS[turn]))


def random_snapshot(rng: random.Random, n: int, *, t: float = 100.0, n_planned: int = 0) -> ZoneSnapshot:
    """n CAVs on 4 lanes at random distances; the first n_planned already have plans."""
    lanes = [rng.randrange(4) for _ in range(n)]
    turns = [rng.choice(["left", "straight", "straight", "right"]) for _ in range(n)]
    dists = sorted(rng.uniform(5, 250) for _ in range(n))
    vehicles, earliest, reference, uses, clearance = [], [], [], [], []
    for i in range(n):
        e = t + dists[i] / 15.0
        vehicles.append(ZoneVehicle(f"v{i}", lanes[i], 0, dists[i], 15.0, t - 1.0, False, False, None))
        earliest.append(e)
        reference.append(e - rng.uniform(0, 2))
        uses.append(quadrant_uses(lanes[i], turns[i]))
        clearance.append(2.5 if turns[i] == "left" else 1.5)
    problem = SchedulingProblem(
        lane=tuple(lanes), earliest=tuple(earliest), latest=tuple([float("inf")] * n), reference=tuple(reference),
        uses=tuple(uses), clearance=tuple(clearance), rear_headway=1.5, fixed=tuple([None] * n),
        counted=tuple([True] * n), n_resources=4,
    )
    return ZoneSnapshot(t, "arrival", tuple(vehicles), problem, (), tuple(range(n)))
