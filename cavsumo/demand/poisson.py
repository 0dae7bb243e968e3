"""Poisson demand as SUMO flows (DESIGN §5.3).

One `<flow period="exp(λ)">` per movement: splitting each lane's Poisson stream by
turning share keeps every part Poisson. SUMO draws the arrivals from its `--seed`,
and a blocked insertion waits in SUMO's backlog with its intended time kept: the
paper's point queue.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

from cavsumo.config import APPROACHES, DemandConfig, VehicleConfig
from cavsumo.network.model import IntersectionModel

VTYPE_ID = "cav"


def flow_rates(model: IntersectionModel, demand: DemandConfig) -> dict[int, float]:
    """Arrival rate (veh/s) of each movement index; zero-rate movements are left out."""
    rates = dict(zip(APPROACHES, demand.rates_veh_h))
    shares = demand.shares()
    out: dict[int, float] = {}
    for approach in model.approaches:
        moves = [m for m in model.movements if m.approach == approach.name]
        # shares renormalised over the turns this approach offers
        total = sum(shares[m.turn] for m in moves)
        lane_rate = rates.get(approach.name, 0.0) / 3600.0
        for m in moves:
            rate = lane_rate * shares[m.turn] / total if total > 0 else 0.0
            if rate > 0:
                out[m.index] = rate
    return out


def vtype_xml(vehicle: VehicleConfig, *, tau: float = 1.0) -> str:
    """The CAV type; `tau` sets the gap SUMO's insertion (the point queue) admits."""
    return (
        f'    <vType id="{VTYPE_ID}" length="{vehicle.length_m}" minGap="{vehicle.min_gap_m}" tau="{tau:g}" '
        f'maxSpeed="{vehicle.v_max}" accel="{vehicle.a_max}" decel="{-vehicle.a_min}" '
        f'emergencyDecel="{max(9.0, -vehicle.a_min)}" sigma="0" speedDev="0" speedFactor="1"/>\n'
    )


def route_id(model: IntersectionModel, movement: int) -> str:
    m = model.movements[movement]
    return f"{m.approach}_{m.turn}_{m.index}"


def write_routes(*, model: IntersectionModel, demand: DemandConfig, vehicle: VehicleConfig, duration_s: float, path: Path,
                 tau: float = 1.0) -> dict[str, int]:
    """Write the route file; returns route id -> movement index. A CAV is admitted into the
    zone only when SUMO's car following with reaction time `tau` allows it (the point queue
    keeps the rear-end constraint feasible at entry, paper §IV)."""
    rates = flow_rates(model, demand)
    routes: dict[str, int] = {}
    lines = ['<?xml version="1.0" encoding="UTF-8"?>\n', "<routes>\n", vtype_xml(vehicle, tau=tau)]
    for idx in sorted(rates):
        m = model.movements[idx]
        rid = route_id(model, idx)
        routes[rid] = idx
        from_edge = m.from_lane.rsplit("_", 1)[0]
        to_edge = m.to_lane.rsplit("_", 1)[0]
        lines.append(f"    <route id={quoteattr(rid)} edges={quoteattr(from_edge + ' ' + to_edge)}/>\n")
    for idx in sorted(rates):
        m = model.movements[idx]
        rid = route_id(model, idx)
        lane_index = m.from_lane.rsplit("_", 1)[1]
        lines.append(
            f'    <flow id={quoteattr(rid)} type="{VTYPE_ID}" route={quoteattr(rid)} begin="0" end="{duration_s:g}" '
            f'period="exp({rates[idx]:.12g})" departLane="{lane_index}" departPos="0" '
            f'departSpeed="{vehicle.entry_speed:g}"/>\n'
        )
    lines.append("</routes>\n")
    path.write_text("".join(lines), encoding="utf-8")
    return routes
