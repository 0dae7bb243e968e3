"""Network demand: Poisson trips between the fringe edges of a network (or given origins and
destinations), on routes from SUMO's own router (sumolib's shortest paths for cars).

Each origin gets a Poisson stream of `rate` veh/h, split evenly over the destinations it can
reach; every (origin, destination) pair is one SUMO flow on one route, so the CAVs of a pair
all drive the same drivable route. A junction on the route sees the flow as one of its
movements (approach edge in, outgoing edge out): `junction_flows` maps each route to the
movement it uses at each controlled junction.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

from cavsumo.demand.poisson import VCLASS, Flow
from cavsumo.errors import ConfigError, NetworkError
from cavsumo.network.model import IntersectionModel
from cavsumo.network.sumonet import read_net
from cavsumo.network.zones import ControlZone


def _is_normal(edge) -> bool:
    return not edge.getID().startswith(":") and edge.getFunction() in ("", "normal") and edge.allows(VCLASS)


def fringe_edges(net) -> tuple[list[str], list[str]]:
    """(origins, destinations): the car edges where the network begins (no car edge enters
    their start node but their own reverse) and where it ends."""
    edges = [e for e in net.getEdges() if _is_normal(e)]

    def others(node, edge, incoming: bool) -> list:
        """Car edges other than `edge`'s reverse entering (leaving) `node`."""
        if incoming:
            return [x for x in node.getIncoming() if _is_normal(x) and x.getFromNode() is not edge.getToNode()]
        return [x for x in node.getOutgoing() if _is_normal(x) and x.getToNode() is not edge.getFromNode()]

    origins = sorted(e.getID() for e in edges if not others(e.getFromNode(), e, incoming=True))
    destinations = sorted(e.getID() for e in edges if not others(e.getToNode(), e, incoming=False))
    return origins, destinations


def trip_flows(
    net_path: Path,
    *,
    rates_veh_h: Mapping[str, float],
    destinations: Sequence[str],
) -> list[Flow]:
    """One flow per reachable (origin, destination) pair; `rates_veh_h` per origin edge."""
    net = read_net(net_path, internal=False)
    flows: list[Flow] = []
    stranded: list[str] = []  # origins that reach no destination
    for origin, rate in sorted(rates_veh_h.items()):
        if not net.hasEdge(origin):
            raise ConfigError(f"demand.origins: no edge {origin!r} in {net_path}")
        if rate <= 0:
            continue
        src = net.getEdge(origin)
        routes = []
        for dest in destinations:
            if not net.hasEdge(dest):
                raise ConfigError(f"demand.destinations: no edge {dest!r} in {net_path}")
            dst = net.getEdge(dest)
            if dst is src or dst.getToNode() is src.getFromNode():  # no trip straight back
                continue
            path, _ = net.getShortestPath(src, dst, vClass=VCLASS)
            if path:
                routes.append((dest, tuple(e.getID() for e in path)))
        if not routes:
            stranded.append(origin)
            continue
        for dest, edges in routes:
            flows.append(Flow(f"{origin}__{dest}", "", edges[-1], "", edges, rate / 3600.0 / len(routes)))
    if stranded:
        warnings.warn(
            f"demand: {len(stranded)} origin(s) reach no destination and get no trips: {', '.join(stranded[:5])}"
            + (" ..." if len(stranded) > 5 else ""),
            stacklevel=2,
        )
    if not flows:
        raise NetworkError("the demand has no trip: no origin with a rate > 0 reaches a destination")
    return flows


def junction_passages(
    flows: Sequence[Flow], model: IntersectionModel, zones: Mapping[str, ControlZone]
) -> dict[str, tuple[Flow, ...]]:
    """The flows whose route crosses this junction: route id -> one Flow per passage (a route
    may loop round a block through it again), each with the approach and outgoing edge used
    there. A passage by a movement the junction does not model is returned with an empty turn."""
    by_edge = {z.edge_id: name for name, z in zones.items()}
    turn_of = {(m.approach, m.to_lane.rsplit("_", 1)[0]): m.turn for m in model.movements}
    out = {}
    for f in flows:
        passages = []
        for k, edge in enumerate(f.edges[:-1]):
            approach = by_edge.get(edge)
            if approach is not None:
                turn = turn_of.get((approach, f.edges[k + 1]), "")
                passages.append(Flow(f.route_id, approach, f.edges[k + 1], turn, f.edges, f.rate))
        if passages:
            out[f.route_id] = tuple(passages)
    return out


def junction_flows(
    flows: Sequence[Flow], model: IntersectionModel, zones: Mapping[str, ControlZone]
) -> dict[str, Flow]:
    """Route id -> the first passage through this junction (`junction_passages`)."""
    return {r: p[0] for r, p in junction_passages(flows, model, zones).items()}
