"""Random zone snapshots drawn as the simulation produces them, for strategy benchmarks.

Each lane holds Poisson-spaced CAVs (never closer than the rear headway at the entry
speed), the newest at the zone entry; the others were planned by FIFO when they
entered; the committed prefix and the problem come from cavsumo.scheduling.problem, as
in the step loop. Movements follow the turning shares and the
conflict resources come from a real SUMO network's IntersectionModel.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cavsumo.config import APPROACHES, Scenario
from cavsumo.network.model import IntersectionModel
from cavsumo.scheduling.bounds import earliest_arrival, earliest_trackable_arrival, latest_arrival
from cavsumo.scheduling.problem import ZoneCav, build_problem, committed_prefix
from cavsumo.strategies.base import ZoneSnapshot, ZoneVehicle, append_new


def draw_snapshot(
    *, rng: np.random.Generator, n: int, model: IntersectionModel, scenario: Scenario, reason: str = "period"
) -> ZoneSnapshot:
    """n CAVs in the control zones of `model`; the last to enter has no plan yet."""
    veh = scenario.vehicle
    conflicts = model.conflict_model(scenario.network.conflict_model_name())
    shares = scenario.demand.shares()
    rates = np.asarray(scenario.demand.rates_veh_h, dtype=float)
    lanes = [a for a in model.approaches]
    counts = rng.multinomial(n, rates / rates.sum())
    spacing = scenario.headway.rear_s * veh.entry_speed
    t = 100.0
    cavs = []  # (distance, lane index, movement, speed, entry time)
    for k, (approach, count) in enumerate(zip(lanes, counts)):
        if count == 0:
            continue
        zone = approach.zone_length
        gaps = spacing + rng.exponential(spacing, size=count)
        room = zone - 5.0
        if gaps[1:].sum() > room:  # dense lane: squeeze the gaps above the minimum
            extra = gaps[1:] - spacing
            scale = max(room - spacing * (count - 1), 0.0) / max(extra.sum(), 1e-9)
            gaps[1:] = spacing + extra * scale
        dist = zone - np.concatenate([[0.0], np.cumsum(gaps[1:])])  # newest at the entry
        moves = [m for m in model.movements if m.approach == approach.name]
        p = np.array([shares[m.turn] for m in moves])
        for j, d in enumerate(dist):
            # a speed from which the crossing speed is still reachable (as on any plan)
            low = max(0.5 * veh.v_max, math.sqrt(max(veh.crossing_speed**2 - 2 * veh.a_max * max(d, 1.0), 0.0)) + 1e-6)
            speed = veh.entry_speed if j == 0 else float(rng.uniform(min(low, veh.v_max), veh.v_max))
            m = moves[int(rng.choice(len(moves), p=p / p.sum()))]
            cavs.append((max(float(d), 1.0), k, m.index, speed, t - (zone - d) / veh.entry_speed))
    cavs.sort(key=lambda c: (c[4], c[1]))  # entry order: the last one has just entered
    order_new = [len(cavs) - 1]
    vc = veh.crossing_speed
    zone_cavs = []
    for d, k, mi, speed, t_enter in cavs:
        lo = t + earliest_trackable_arrival(
            distance=d, speed=speed, crossing_speed=vc, v_max=veh.v_max, a_max=veh.a_max, a_min=veh.a_min
        )
        hi = t + latest_arrival(
            distance=d, speed=speed, crossing_speed=vc, v_min=veh.v_min, a_max=veh.a_max, a_min=veh.a_min
        )
        reference = t_enter + earliest_arrival(
            distance=lanes[k].zone_length, speed=veh.entry_speed, v_max=veh.v_max, a_max=veh.a_max
        )
        zone_cavs.append(
            ZoneCav(
                lane=k,
                distance_m=d,
                speed=speed,
                earliest=lo,
                latest=hi if math.isfinite(lo) else lo,
                reference=reference,
                uses=tuple((z, s / vc) for z, s in conflicts.uses[mi]),
                clearance=scenario.headway.lateral(model.movements[mi].turn),
            )
        )
    common = dict(rear_headway=scenario.headway.rear_s, n_resources=len(conflicts.resources))
    vehicles = tuple(
        ZoneVehicle(f"{APPROACHES[k] if k < 4 else k}.{i}", k, mi, d, speed, te, False, False, None)
        for i, (d, k, mi, speed, te) in enumerate(cavs)
    )
    # the earlier CAVs were planned FIFO in entry order
    free_problem = build_problem(zone_cavs, committed=frozenset(), **common)
    first = append_new(ZoneSnapshot(t, "arrival", vehicles, free_problem, (), tuple(range(len(cavs) - 1))))
    planned_at = dict(zip(first.order, first.arrivals))
    zone_cavs = [dataclasses.replace(c, planned=planned_at.get(i)) for i, c in enumerate(zone_cavs)]
    committed = committed_prefix(zone_cavs, first.order, brake=-veh.a_min)
    problem = build_problem(zone_cavs, committed=committed, **common)
    vehicles = tuple(
        ZoneVehicle(
            v.vehicle_id, v.lane, v.movement, v.distance_m, v.speed, v.t_enter, False, i in committed, planned_at.get(i)
        )
        for i, v in enumerate(vehicles)
    )
    return ZoneSnapshot(t, reason, vehicles, problem, tuple(first.order), tuple(order_new))
