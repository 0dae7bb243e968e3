"""Poisson demand as SUMO flows (DESIGN §5.3).

One `<flow period="exp(λ)">` per approach and outgoing edge: splitting each approach's
Poisson stream by turning share keeps every part Poisson. SUMO draws the arrivals from its `--seed`,
and a blocked insertion waits in SUMO's backlog with its intended time kept: the
paper's point queue.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from cavsumo.config import APPROACHES, DemandConfig, VehicleConfig
from cavsumo.errors import ConfigError
from cavsumo.network.model import IntersectionModel, check_approach_names

VTYPE_ID = "cav"


@dataclass(frozen=True)
class Flow:
    """One Poisson stream: the CAVs of one approach bound for one outgoing edge."""

    route_id: str
    approach: str
    to_edge: str
    turn: str
    edges: tuple[str, ...]
    rate: float  # veh/s


def edge_of(lane_id: str) -> str:
    return lane_id.rsplit("_", 1)[0]


def approach_rates(model: IntersectionModel, demand: DemandConfig, *, generated: bool) -> dict[str, float]:
    """veh/h per approach: N, E, S, W from `rates_veh_h` on the generated cross; on other
    networks `approach_rates` by name, the rest at the (then uniform) `rates_veh_h`."""
    if generated:
        return dict(zip(APPROACHES, demand.rates_veh_h))
    given = check_approach_names(model, dict(demand.approach_rates), field="demand.approach_rates")
    names = {a.name for a in model.approaches}
    if set(names) - set(given) and len(set(demand.rates_veh_h)) > 1 and not set(names) <= set(APPROACHES):
        raise ConfigError("demand.rates_veh_h differs per N,E,S,W but this junction's approaches are "
                          f"{', '.join(sorted(names))}: give demand.approach_rates by name")
    by_compass = dict(zip(APPROACHES, demand.rates_veh_h))
    return {a.name: given.get(a.name, by_compass.get(a.name, demand.rates_veh_h[0])) for a in model.approaches}


def make_flows(model: IntersectionModel, upstream: dict[str, tuple[str, ...]], rates_veh_h: dict[str, float],
               demand: DemandConfig) -> list[Flow]:
    """Split each approach's rate over its outgoing edges by turning share (renormalised
    over the turns the approach offers; equal parts among edges of the same turn)."""
    shares = demand.shares()
    flows: list[Flow] = []
    for approach in model.approaches:
        targets: dict[str, str] = {}
        for m in model.movements:
            if m.approach == approach.name:
                targets.setdefault(edge_of(m.to_lane), m.turn)
        per_turn: dict[str, int] = {}
        for turn in targets.values():
            per_turn[turn] = per_turn.get(turn, 0) + 1
        total = sum(shares[t] for t in per_turn)
        rate = rates_veh_h.get(approach.name, 0.0) / 3600.0
        for to_edge, turn in sorted(targets.items()):
            r = rate * shares[turn] / total / per_turn[turn] if total > 0 else 0.0
            if r > 0:
                rid = f"{approach.name}_{turn}_{len(flows)}".replace(" ", "_")
                flows.append(Flow(rid, approach.name, to_edge, turn, upstream[approach.name] + (to_edge,), r))
    return flows


def flow_rates(model: IntersectionModel, demand: DemandConfig) -> dict[int, float]:
    """On the generated cross: arrival rate (veh/s) of each movement index."""
    upstream = {a.name: (a.edge_id,) for a in model.approaches}
    out = {}
    for f in make_flows(model, upstream, approach_rates(model, demand, generated=True), demand):
        m = next(m for m in model.movements if m.approach == f.approach and edge_of(m.to_lane) == f.to_edge)
        out[m.index] = f.rate
    return out


def vtype_xml(vehicle: VehicleConfig, *, tau: float = 1.0) -> str:
    """The CAV type; `tau` sets the gap SUMO's insertion (the point queue) admits."""
    return (
        f'    <vType id="{VTYPE_ID}" length="{vehicle.length_m}" minGap="{vehicle.min_gap_m}" tau="{tau:g}" '
        f'maxSpeed="{vehicle.v_max}" accel="{vehicle.a_max}" decel="{-vehicle.a_min}" '
        f'emergencyDecel="{max(9.0, -vehicle.a_min)}" sigma="0" speedDev="0" speedFactor="1"/>\n'
    )


def write_routes(*, flows: list[Flow], vehicle: VehicleConfig, duration_s: float, path: Path, tau: float = 1.0,
                 at_zone_start: bool = True) -> dict[str, Flow]:
    """Write the route file; returns route id -> flow. A CAV is admitted only when SUMO's
    car following with reaction time `tau` allows it (the point queue keeps the rear-end
    constraint feasible at entry, paper §IV). `at_zone_start`: CAVs are inserted at the
    zone start at the entry speed (generated cross); otherwise upstream, SUMO choosing
    the lane and speed, and they enter the zone in motion."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>\n', "<routes>\n", vtype_xml(vehicle, tau=tau)]
    for f in flows:
        lines.append(f"    <route id={quoteattr(f.route_id)} edges={quoteattr(' '.join(f.edges))}/>\n")
    depart = (f'departLane="first" departPos="0" departSpeed="{vehicle.entry_speed:g}"' if at_zone_start
              else 'departLane="best" departPos="base" departSpeed="max"')
    for f in flows:
        lines.append(
            f'    <flow id={quoteattr(f.route_id)} type="{VTYPE_ID}" route={quoteattr(f.route_id)} begin="0" end="{duration_s:g}" '
            f'period="exp({f.rate:.12g})" {depart}/>\n'
        )
    lines.append("</routes>\n")
    path.write_text("".join(lines), encoding="utf-8")
    return {f.route_id: f for f in flows}
