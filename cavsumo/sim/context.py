"""What every part of the step loop reads and nobody changes during a run.

Derived once from the scenario, the intersection and the controller: per-approach limits and
crossing speeds, the conflict model, lane indices, the spacing and the rear headway the
schedule keeps (docs/model.md "Scheduling" explains the bounds on the rear headway).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cavsumo.config import Scenario
from cavsumo.control.base import Controller
from cavsumo.control.trajectory import Limits
from cavsumo.demand.poisson import Flow, edge_of
from cavsumo.network.clearance import needed_clearance
from cavsumo.network.model import ConflictModel, IntersectionModel, Movement
from cavsumo.network.zones import ControlZone, approach_speeds

MONITOR_PHI_S = 1.8  # reaction time of the rear-end barrier monitored for every controller
SPACING_MARGIN_M = 0.5  # planned standstill gap beyond SUMO's min gap (which SUMO's collision check uses)
FOLLOW_REACTION_S = 0.5  # least delay of a follower's shadow path behind its leader's


@dataclass(frozen=True)
class LoopSetup:
    """The run's fixed data, shared by the tracker, the planner, the safety monitor and admission."""

    sc: Scenario
    model: IntersectionModel
    zones: dict[str, ControlZone]
    routes: dict[str, Flow]
    movement_of: dict[tuple[str, str], Movement]  # (incoming lane, outgoing edge) -> movement
    lanes_of: dict[str, tuple[str, ...]]  # approach edge -> its lanes
    speeds: dict[str, tuple[Limits, float]]  # approach -> planning limits, crossing speed
    spacing: float  # the paper's rear-end distance l (front to front, m)
    body_clearance: dict[int, float]  # movement -> least lateral headway its body needs (s)
    conflicts: ConflictModel
    lane_index: dict[str, int]
    edge_length: dict[str, float]
    junction_lanes: frozenset[str]
    rear_headway: float  # at the stop line (s)
    monitor_phi: float  # reaction time of the monitored rear-end barrier (s)
    insert_tau: float  # the CAV type's tau (cavsumo.demand.poisson.write_routes)

    @classmethod
    def build(
        cls,
        *,
        scenario: Scenario,
        model: IntersectionModel,
        zones: dict[str, ControlZone],
        routes: dict[str, Flow],
        controller: Controller,
    ) -> LoopSetup:
        veh = scenario.vehicle
        # planned speeds per approach: the vehicle's, capped by the road's limit on a custom net
        road = scenario.network.custom and scenario.network.road_speeds
        speeds: dict[str, tuple[Limits, float]] = {}
        for name, zone in zones.items():
            vmax, vc = approach_speeds(zone, v_max=veh.v_max, crossing_speed=veh.crossing_speed, road_speeds=road)
            speeds[name] = (
                Limits(v_min=min(veh.v_min, vmax / 2), v_max=vmax, a_min=veh.a_min, a_max=veh.a_max),
                vc,
            )
        spacing = veh.length_m + veh.min_gap_m + SPACING_MARGIN_M
        # a lateral headway never shorter than the time a body blocks the conflict (docs/model.md)
        body_clearance = needed_clearance(
            model,
            speeds={m.index: speeds[m.approach][1] for m in model.movements},
            length=veh.length_m,
            min_gap=veh.min_gap_m + SPACING_MARGIN_M,
        )
        lanes = [lane for a in model.approaches for lane in a.lane_ids]
        # a controller with a space barrier needs that gap at the stop line too
        phi = controller.time_gap_s
        rear_headway = scenario.headway.rear_s
        slowest = min(vc for _, vc in speeds.values())
        if phi is not None:
            rear_headway = max(rear_headway, phi + (veh.length_m + veh.min_gap_m) / slowest)
        # a follower crossing the stop line the rear headway after its leader must be able to follow
        # it at the planned spacing with some reaction time (cavsumo.control.following)
        # (plus the time a CAV brakes at full rate from v_max to a lower crossing speed: while it
        # does, the point where it could stop stands still, and the CAV behind must not close in)
        braking = max((lim.v_max - vc) / -lim.a_min for lim, vc in speeds.values())
        rear_headway = max(rear_headway, spacing / slowest + FOLLOW_REACTION_S + braking)
        return cls(
            sc=scenario,
            model=model,
            zones=zones,
            routes=routes,
            movement_of={(m.from_lane, edge_of(m.to_lane)): m for m in model.movements},
            lanes_of={a.edge_id: a.lane_ids for a in model.approaches},
            speeds=speeds,
            spacing=spacing,
            body_clearance=body_clearance,
            conflicts=model.conflict_model(scenario.network.conflict_model_name()),
            lane_index={lane: i for i, lane in enumerate(lanes)},
            edge_length={a.edge_id: a.zone_length for a in model.approaches},
            junction_lanes=frozenset(lane for m in model.movements for lane in m.via),
            rear_headway=rear_headway,
            monitor_phi=phi if phi is not None else MONITOR_PHI_S,
            insert_tau=phi if phi is not None else 1.0,
        )

    def floor(self, t: float, distance: float, speed: float) -> float:
        """The earliest arrival a strategy may plan beyond the physical one (vehicle.earliest_arrival)."""
        if self.sc.vehicle.earliest_arrival == "entry_speed" and speed > 0:
            return t + distance / speed
        return -math.inf

    def clearance(self, movement: Movement) -> float:
        """The lateral headway a resource needs after a CAV on `movement` (s)."""
        return max(self.sc.headway.lateral(movement.turn), self.body_clearance[movement.index])
