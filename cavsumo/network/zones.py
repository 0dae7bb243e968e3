"""Control zones: how far upstream of each approach's stop line CAVs are controlled.

On the generated cross the zone is the whole incoming lane. On any other network the
zone of an approach is walked upstream from the stop line over incoming lanes and the
junctions between them (preferring the straight predecessor, then the longest), up to
the requested length; where the network ends sooner the zone is truncated and a
warning says so. The walked edges are also the start of every route through that
approach, so CAVs are inserted upstream and enter the zone in motion.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import sumolib

from cavsumo.network.model import IntersectionModel


@dataclass(frozen=True)
class ControlZone:
    """The control zone of one approach."""

    approach: str
    edge_id: str  # the incoming edge ending at the junction
    length: float  # zone length used (m)
    requested: float  # zone length asked for (m)
    upstream: tuple[str, ...]  # edges from the route start to `edge_id` (inclusive)
    available: float  # driving distance from the start of upstream[0] to the stop line (m)

    @property
    def truncated(self) -> bool:
        return self.length < self.requested - 1e-6


def _is_normal(edge) -> bool:
    return not edge.getID().startswith(":") and edge.getFunction() in ("", "normal")


def _predecessor(net, edge, seen: set[str]):
    """The upstream edge to extend the zone over, with the length of the link into `edge`."""
    best = None
    for pred, conns in edge.getIncoming().items():
        if not _is_normal(pred) or pred.getID() in seen or not pred.allows("passenger"):
            continue
        straight = any(c.getDirection() == "s" for c in conns)
        via = 0.0
        for c in conns:
            lane_id = c.getViaLaneID()
            if lane_id:
                via = max(via, net.getLane(lane_id).getLength())
        key = (straight, pred.getLength())
        if best is None or key > best[0]:
            best = (key, pred, via)
    return None if best is None else (best[1], best[2])


def control_zones(net_path: Path, model: IntersectionModel, lengths: dict[str, float], *, warn: bool = True) -> dict[str, ControlZone]:
    """Zone of every approach of `model` walked upstream to `lengths[approach]` metres."""
    net = sumolib.net.readNet(str(net_path), withInternal=True)
    zones: dict[str, ControlZone] = {}
    for approach in model.approaches:
        want = lengths[approach.name]
        edge = net.getEdge(approach.edge_id)
        available = approach.zone_length
        path = [edge]
        seen = {edge.getID()} | {e.getID() for e in net.getNode(model.junction_id).getOutgoing()}
        while available < want:
            step = _predecessor(net, path[0], seen)
            if step is None:
                break
            pred, via = step
            path.insert(0, pred)
            seen.add(pred.getID())
            available += via + pred.getLength()
        length = min(want, available)
        zone = ControlZone(approach.name, approach.edge_id, length, want, tuple(e.getID() for e in path), available)
        if zone.truncated and warn:
            warnings.warn(f"approach {approach.name}: the network upstream is only {available:.1f} m long, "
                          f"control zone truncated from {want:g} m", stacklevel=2)
        zones[approach.name] = zone
    return zones
