"""Poisson demand as SUMO flows (docs/model.md "Demand").

One `<flow period="exp(λ)">` per approach and outgoing edge: splitting each approach's
Poisson stream by turning share keeps every part Poisson. SUMO draws the arrivals from its `--seed`,
and a blocked insertion waits in SUMO's backlog with its intended time kept: the
paper's point queue.

A flow's route is the approach's control-zone edges plus the outgoing edge. On a user's
network a route may be impossible for a car (e.g. the zone's upstream edge reaches the
approach only through a bus lane); `route_gaps` finds such routes with sumolib before SUMO
would stop on them, and `make_flows` leaves those movements out with a warning.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from cavsumo.config import APPROACHES, DemandConfig, VehicleConfig
from cavsumo.errors import ConfigError, NetworkError
from cavsumo.network.model import IntersectionModel, check_approach_names
from cavsumo.network.sumonet import read_net

VTYPE_ID = "cav"
BACKGROUND_VTYPE = "background"  # uncontrolled vehicles of a network run, driven by SUMO
BACKGROUND_PREFIX = "bg."  # their flow (and so vehicle) ids start with this
BACKGROUND_BRAKE = 9.0  # m/s^2: their emergency deceleration (SUMO's driver may brake so hard)
VCLASS = "passenger"  # the vehicle class of the CAV type (SUMO's default)

RouteGap = Callable[[tuple[str, ...]], "tuple[str, str] | None"]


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
        raise ConfigError(
            "demand.rates_veh_h differs per N,E,S,W but this junction's approaches are "
            f"{', '.join(sorted(names))}: give demand.approach_rates by name"
        )
    by_compass = dict(zip(APPROACHES, demand.rates_veh_h))
    return {a.name: given.get(a.name, by_compass.get(a.name, demand.rates_veh_h[0])) for a in model.approaches}


def route_gaps(net_path: Path, vclass: str = VCLASS) -> RouteGap:
    """A function giving the first consecutive pair of edges of a route that `vclass` cannot
    drive from one to the other (None: the route is drivable). Two edges are joined when a
    connection between them is open to `vclass` on its from-lane, its to-lane, itself and its
    internal lane, which is what SUMO asks of a route ("No connection between edge ...")."""
    net = read_net(net_path, internal=True)

    def usable(conn) -> bool:
        if not (conn.allows(vclass) and conn.getFromLane().allows(vclass) and conn.getToLane().allows(vclass)):
            return False
        via = conn.getViaLaneID()
        if not via:
            return True
        try:
            return net.getLane(via).allows(vclass)
        except (KeyError, AttributeError):
            return True  # no internal lanes in the file: the connection decides

    def first_gap(edges: tuple[str, ...]) -> tuple[str, str] | None:
        for a, b in zip(edges, edges[1:]):
            if not (net.hasEdge(a) and net.hasEdge(b)):
                return a, b
            to = net.getEdge(b)
            if not any(usable(c) for c in net.getEdge(a).getOutgoing().get(to, ())):
                return a, b
        return None

    return first_gap


def make_flows(
    model: IntersectionModel,
    upstream: dict[str, tuple[str, ...]],
    rates_veh_h: dict[str, float],
    demand: DemandConfig,
    *,
    gaps: RouteGap | None = None,
) -> list[Flow]:
    """Split each approach's rate over its outgoing edges by turning share (renormalised
    over the turns the approach offers; equal parts among edges of the same turn).

    With `gaps` (see `route_gaps`) a movement whose route a car cannot drive is left out
    with a warning naming the approach and the outgoing edge (the approach's rate goes to
    its other movements); a junction with no drivable route at all is a NetworkError."""
    shares = demand.shares()
    flows: list[Flow] = []
    skipped: list[tuple[str, str, tuple[str, str]]] = []  # approach, outgoing edge, unjoined edges
    drivable: dict[str, int] = {}  # approach -> movements a car can drive
    for approach in model.approaches:
        targets: dict[str, str] = {}
        for m in model.movements:
            if m.approach == approach.name:
                targets.setdefault(edge_of(m.to_lane), m.turn)
        if gaps is not None:
            for to_edge in sorted(targets):
                gap = gaps(upstream[approach.name] + (to_edge,))
                if gap is not None:
                    skipped.append((approach.name, to_edge, gap))
                    del targets[to_edge]
            drivable[approach.name] = len(targets)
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
    if gaps is not None and skipped and not any(drivable.values()):
        name, to_edge, (a, b) = skipped[0]
        raise NetworkError(
            f"junction {model.junction_id!r}: no drivable route through it for {VCLASS} cars "
            f"(e.g. approach {name} to {to_edge}: edges {a} and {b} are not connected for them); pick another junction"
        )
    for name, to_edge, (a, b) in skipped:
        then = (
            "the approach has no other drivable movement: no CAVs enter from it"
            if not drivable[name]
            else "its share goes to the approach's other movements"
        )
        warnings.warn(
            f"approach {name}: no drivable route to outgoing edge {to_edge} (edges {a} and {b} are not "
            f"connected for {VCLASS} cars): movement skipped, {then}",
            stacklevel=2,
        )
    return flows


def flow_rates(model: IntersectionModel, demand: DemandConfig) -> dict[int, float]:
    """On the generated cross: arrival rate (veh/s) of each movement index."""
    upstream = {a.name: (a.edge_id,) for a in model.approaches}
    out = {}
    for f in make_flows(model, upstream, approach_rates(model, demand, generated=True), demand):
        m = next(m for m in model.movements if m.approach == f.approach and edge_of(m.to_lane) == f.to_edge)
        out[m.index] = f.rate
    return out


@dataclass(frozen=True)
class Arrival:
    """One CAV reaching its zone entry (the point queue) at `t` s."""

    t: float
    vid: str
    route_id: str
    approach: str


def poisson_arrivals(flows: list[Flow], *, duration_s: float, seed: int) -> dict[str, list[Arrival]]:
    """Poisson arrival times per flow (split from each approach's stream by turning share, as
    SUMO's `exp(λ)` flows), merged per approach in time order. Drawn from the root seed
    (one stream per flow), for the point queue the runner keeps itself (demand.admission
    = "feasible"); ids follow SUMO's flow naming, `<flow>.<k>`."""
    out: dict[str, list[Arrival]] = {}
    for k, f in enumerate(flows):
        rng = np.random.default_rng([seed, 0x504F4953, k])  # "POIS": a stream apart from the strategies'
        t, n = 0.0, 0
        while f.rate > 0:
            t += float(rng.exponential(1.0 / f.rate))
            if t >= duration_s:
                break
            out.setdefault(f.approach, []).append(Arrival(t, f"{f.route_id}.{n}", f.route_id, f.approach))
            n += 1
    return {a: sorted(v, key=lambda x: (x.t, x.vid)) for a, v in out.items()}


def vtype_xml(vehicle: VehicleConfig, *, tau: float = 1.0, mixed: bool = False) -> str:
    """The CAV type; `tau` sets the gap SUMO's insertion (the point queue) admits. `mixed`: with
    uncontrolled vehicles, whose drivers are told a CAV may brake at its emergency rate (SUMO's
    apparentDecel), since a CAV braking for one of them may have to."""
    apparent = f' apparentDecel="{emergency_brake(vehicle):g}"' if mixed else ""
    return (
        f'    <vType id="{VTYPE_ID}" length="{vehicle.length_m}" minGap="{vehicle.min_gap_m}" tau="{tau:g}" '
        f'maxSpeed="{vehicle.v_max}" accel="{vehicle.a_max}" decel="{-vehicle.a_min}" '
        f'emergencyDecel="{max(9.0, -vehicle.a_min)}"{apparent} sigma="0" speedDev="0" speedFactor="1"/>\n'
    )


def emergency_brake(vehicle: VehicleConfig) -> float:
    """The hardest any vehicle of a run brakes (m/s², > 0): SUMO's emergency deceleration."""
    return max(BACKGROUND_BRAKE, -vehicle.a_min)


def background_vtype_xml(vehicle: VehicleConfig, *, tau: float = 1.0) -> str:
    """The uncontrolled vehicles: the CAVs' size and limits, SUMO's own Krauss driver with its
    default imperfection (sigma 0.5) and speed spread (speedDev 0.1). They never grow impatient
    (SUMO's impatience would let one push into a CAV's right of way), and their followers are told
    they may brake at the emergency rate (apparentDecel), as they do when a junction foe appears."""
    brake = emergency_brake(vehicle)
    return (
        f'    <vType id="{BACKGROUND_VTYPE}" length="{vehicle.length_m}" minGap="{vehicle.min_gap_m}" tau="{tau:g}" '
        f'maxSpeed="{vehicle.v_max}" accel="{vehicle.a_max}" decel="{-vehicle.a_min}" '
        f'emergencyDecel="{brake:g}" apparentDecel="{brake:g}" impatience="off" color="0.6,0.6,0.6"/>\n'
    )


def write_routes(
    *,
    flows: list[Flow],
    vehicle: VehicleConfig,
    duration_s: float,
    path: Path,
    tau: float = 1.0,
    at_zone_start: bool = True,
    with_flows: bool = True,
    depart_lanes: dict[str, int] | None = None,
    background_share: float = 0.0,
) -> dict[str, Flow]:
    """Write the route file; returns route id -> flow. A CAV is admitted only when SUMO's
    car following with reaction time `tau` allows it (the point queue keeps the rear-end
    constraint feasible at entry, paper §IV). `at_zone_start`: CAVs are inserted at the
    zone start at the entry speed (generated cross); otherwise upstream, SUMO choosing
    the lane and speed, and they enter the zone in motion. `with_flows=False` writes the
    type and routes only: the runner adds the CAVs itself (feasible admission). `depart_lanes`:
    route id -> the lane its CAVs start on (a trip starting on a controlled approach with a lane
    per movement). `background_share`: that share of each flow is uncontrolled vehicles (type
    `background`, ids `bg.<route>.<k>`): each part of a Poisson stream is Poisson."""
    mixed = background_share > 0
    lines = ['<?xml version="1.0" encoding="UTF-8"?>\n', "<routes>\n", vtype_xml(vehicle, tau=tau, mixed=mixed)]
    if mixed:
        lines.append(background_vtype_xml(vehicle, tau=tau))
    for f in flows:
        lines.append(f"    <route id={quoteattr(f.route_id)} edges={quoteattr(' '.join(f.edges))}/>\n")
    depart = (
        f'departLane="first" departPos="0" departSpeed="{vehicle.entry_speed:g}"'
        if at_zone_start
        else 'departLane="best" departPos="base" departSpeed="max"'
    )
    for f in flows if with_flows else ():
        lane = (depart_lanes or {}).get(f.route_id)
        how = depart if lane is None else depart.replace('departLane="best"', f'departLane="{lane}"')
        parts = [(f.route_id, VTYPE_ID, f.rate * (1 - background_share))]
        if background_share > 0:
            parts.append((BACKGROUND_PREFIX + f.route_id, BACKGROUND_VTYPE, f.rate * background_share))
        for fid, vtype, rate in parts:
            lines.append(
                f'    <flow id={quoteattr(fid)} type="{vtype}" route={quoteattr(f.route_id)} '
                f'begin="0" end="{duration_s:g}" '
                f'period="exp({rate:.12g})" {how}/>\n'
            )
    lines.append("</routes>\n")
    path.write_text("".join(lines), encoding="utf-8")
    return {f.route_id: f for f in flows}
