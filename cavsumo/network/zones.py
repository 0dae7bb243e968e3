"""Control zones: how far upstream of each approach's stop line CAVs are controlled.

On the generated cross the zone is the whole incoming lane. On any other network the
zone of an approach is walked upstream from the stop line, edge by edge, as long as the
road stays the road the planner assumes (docs/osm.md, "The zone rule"):

* it passes a node only where no other road enters (so no vehicle can join the zone
  from a side road, and no upstream junction's right of way lies inside it);
* it never takes in a stretch with a lower speed limit than the road at the stop line
  (internal lanes of curves included), so the planned speeds are legal everywhere;
* it stops at the requested length, or where the network ends.

Where the walk stops short of the requested length the zone is truncated and a warning
says why. The walked edges are also the start of every route through that approach, so
CAVs are inserted upstream and enter the zone in motion.

Where a lane of the zone splits in two at a node it passes, the two branches overlap where
they start and SUMO shows no leader across them: each such `LaneSplit` is kept with the zone,
so that the last line of defence stops a CAV behind a vehicle on the other branch
(docs/controllers.md, "The last line of defence").
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

from cavsumo.network.geometry import Polyline, reach_within, stations
from cavsumo.network.model import VEHICLE_WIDTH, IntersectionModel
from cavsumo.network.sumonet import read_net

SPEED_TOL = 0.01  # m/s: speed limits closer than this count as equal
SPLIT_MARGIN_M = 0.5  # branches of a split closer than a vehicle width plus this still overlap
SPLIT_LOOKAHEAD_M = 200.0  # a CAV this far before a split looks at its branches


@dataclass(frozen=True)
class LaneSplit:
    """One lane of a zone that splits into several at a node the zone passes."""

    node: str
    from_lane: str
    # (lane, where it starts on its branch, how far from the split start the branch still overlaps
    # another): each branch's internal lane and the lane it leads to
    branches: tuple[tuple[str, float, float], ...]
    # (lane, distance from its start to the split start, sure): the lanes a CAV reaches it from, the
    # branches' internal lanes included (distance 0); not sure: that lane also leads elsewhere, so
    # the CAV's own way on (SUMO's best lanes) must pass `from_lane`
    lead_in: tuple[tuple[str, float, bool], ...]


@dataclass(frozen=True)
class ControlZone:
    """The control zone of one approach."""

    approach: str
    edge_id: str  # the incoming edge ending at the junction
    length: float  # zone length used (m)
    requested: float  # zone length asked for (m)
    upstream: tuple[str, ...]  # edges from the route start to `edge_id` (inclusive)
    available: float  # driving distance from the start of upstream[0] to the stop line (m)
    speed_limit: float = float("inf")  # lowest speed limit (m/s) of the lanes in the zone
    stop_reason: str = ""  # why the walk upstream stopped
    splits: tuple[LaneSplit, ...] = ()  # lanes of the zone that split at a node it passes

    @property
    def truncated(self) -> bool:
        return self.length < self.requested - 1e-6


def _is_normal(edge) -> bool:
    return not edge.getID().startswith(":") and edge.getFunction() in ("", "normal")


def _car_incoming(node) -> list:
    return [e for e in node.getIncoming() if _is_normal(e) and e.allows("passenger")]


def _car_link(conn) -> bool:
    """A connection a passenger car may drive (its lanes allow cars)."""
    return conn.getFromLane().allows("passenger") and conn.getToLane().allows("passenger")


def _edge_speed(edge) -> float:
    return min(lane.getSpeed() for lane in edge.getLanes() if lane.allows("passenger"))


def _links(pred, edge) -> list[int]:
    return [c.getJunctionIndex() for c in pred.getOutgoing().get(edge, [])]


def _crossed(node, ours: list[int]) -> bool:
    """Whether any other link of `node` is a foe of the zone's links there (cross or merging traffic)."""
    others = {c.getJunctionIndex() for e in _car_incoming(node) for conns in e.getOutgoing().values() for c in conns}
    others -= set(ours)
    try:
        return any(node.areFoes(a, b) or node.areFoes(b, a) for a in ours for b in others if a >= 0 and b >= 0)
    except (IndexError, KeyError, TypeError, AttributeError):  # no request table: assume the worst
        return bool(others)


def _step_upstream(net, edge, seen: set[str], limit: float):
    """(predecessor, link length, reason): the edge to extend the zone over, or None and why not."""
    node = edge.getFromNode()
    incoming = _car_incoming(node)
    if not incoming:
        return None, 0.0, "the network ends"
    feeders = [e for e in incoming if any(_car_link(c) for c in e.getOutgoing().get(edge, []))]
    if not feeders:  # e.g. only the opposite direction of the same road ends here
        return None, 0.0, "the network ends"
    if len(feeders) != 1:
        return None, 0.0, f"another road enters at node {node.getID()}"
    pred = feeders[0]
    if pred.getID() in seen:
        return None, 0.0, f"the road loops back at node {node.getID()}"
    if _crossed(node, _links(pred, edge)):
        return None, 0.0, f"other traffic crosses at node {node.getID()}"
    via_len, via_speed = 0.0, float("inf")
    for conn in [c for c in pred.getOutgoing()[edge] if _car_link(c)]:
        lane_id = conn.getViaLaneID()
        if lane_id:
            via = net.getLane(lane_id)
            via_len = max(via_len, via.getLength())
            via_speed = min(via_speed, via.getSpeed())
    speed = min(via_speed, _edge_speed(pred))
    if speed < limit - SPEED_TOL:
        return None, 0.0, f"the speed limit drops to {speed:.2f} m/s upstream of node {node.getID()}"
    return pred, via_len, ""


def _polyline(lane) -> Polyline:
    pts = tuple((float(x), float(y)) for x, y, *_ in lane.getShape())
    return Polyline(pts, stations(pts))


def _lead_in(net, from_lane, path: list, k: int) -> list[tuple[str, float, bool]]:
    """The lanes of `path` up to edge `k` (which holds `from_lane`) from which a CAV reaches the end
    of `from_lane` within the look-ahead: (lane, distance to that end, whether every way on from it
    leads there)."""
    out = [(from_lane.getID(), from_lane.getLength(), True)]
    frontier = [(from_lane, from_lane.getLength(), k, True)]
    while frontier:
        lane, ahead, k, sure = frontier.pop()
        if k == 0 or ahead >= SPLIT_LOOKAHEAD_M:
            continue
        leaving = [c for conns in path[k - 1].getOutgoing().values() for c in conns if _car_link(c)]
        for conn in path[k - 1].getOutgoing().get(path[k], []):
            if conn.getToLane() is not lane or not _car_link(conn):
                continue
            prev = conn.getFromLane()
            dist = ahead
            via = conn.getViaLaneID()
            if via:  # an internal lane leads to one lane only
                dist += net.getLane(via).getLength()
                out.append((via, dist, sure))
            only_here = sure and all(c.getToLane() is lane for c in leaving if c.getFromLane() is prev)
            dist += prev.getLength()
            out.append((prev.getID(), dist, only_here))
            frontier.append((prev, dist, k - 1, only_here))
    return out


def lane_splits(net, path: list) -> tuple[LaneSplit, ...]:
    """The lanes of a zone's edges (`path`, upstream first) that split into several lanes at the node
    after them (along the zone, or one branch turning off it), with how far their branches overlap
    (module doc)."""
    width = VEHICLE_WIDTH + SPLIT_MARGIN_M
    found = []
    for k in range(len(path) - 1):
        by_lane: dict[str, list] = {}
        for conns in path[k].getOutgoing().values():  # a branch may also leave the zone's road
            for conn in conns:
                if _car_link(conn) and conn.getViaLaneID():
                    by_lane.setdefault(conn.getFromLane().getID(), []).append(conn)
        for lane_id, conns in by_lane.items():
            if len(conns) < 2:
                continue
            vias = [net.getLane(c.getViaLaneID()) for c in conns]
            shapes = [_polyline(v) for v in vias]
            branches = []
            for i, (conn, via) in enumerate(zip(conns, vias)):
                reach = max(reach_within(shapes[i], shapes[j], width) for j in range(len(vias)) if j != i)
                reach = min(max(reach, 0.0), via.getLength())
                branches += [(via.getID(), 0.0, reach), (conn.getToLane().getID(), via.getLength(), reach)]
            lead_in = _lead_in(net, net.getLane(lane_id), path, k) + [(v.getID(), 0.0, True) for v in vias]
            found.append(LaneSplit(path[k].getToNode().getID(), lane_id, tuple(branches), tuple(lead_in)))
    return tuple(found)


def control_zones(
    net_path: Path,
    model: IntersectionModel,
    lengths: dict[str, float],
    *,
    warn: bool = True,
    stop_at: frozenset[str] = frozenset(),
) -> dict[str, ControlZone]:
    """Zone of every approach of `model` walked upstream to `lengths[approach]` metres (module doc);
    the walk never passes a node of `stop_at` (the other controlled junctions of a network run, so
    zones of consecutive junctions never overlap)."""
    net = read_net(net_path, internal=True)
    zones: dict[str, ControlZone] = {}
    for approach in model.approaches:
        want = lengths[approach.name]
        edge = net.getEdge(approach.edge_id)
        available = approach.zone_length
        limit = min(net.getLane(lane).getSpeed() for lane in approach.lane_ids)
        path = [edge]
        seen = {edge.getID()} | {e.getID() for e in net.getNode(model.junction_id).getOutgoing()}
        reason = "the requested length is reached"
        while available < want:
            if path[0].getFromNode().getID() in stop_at:
                reason = f"another controlled junction, {path[0].getFromNode().getID()}, is there"
                break
            pred, via, why = _step_upstream(net, path[0], seen, limit)
            if pred is None:
                reason = why
                break
            path.insert(0, pred)
            seen.add(pred.getID())
            available += via + pred.getLength()
        length = min(want, available)
        zone = ControlZone(
            approach.name,
            approach.edge_id,
            length,
            want,
            tuple(e.getID() for e in path),
            available,
            speed_limit=limit,
            stop_reason=reason,
            splits=lane_splits(net, path),
        )
        if zone.truncated and warn:
            warnings.warn(
                f"approach {approach.name}: the zone ends {available:.1f} m upstream ({reason}), "
                f"control zone truncated from {want:g} m",
                stacklevel=2,
            )
        zones[approach.name] = zone
    return zones


def approach_speeds(
    zone: ControlZone, *, v_max: float, crossing_speed: float, road_speeds: bool
) -> tuple[float, float]:
    """(v_max, crossing speed) planned on an approach: the vehicle's, capped by the zone's speed
    limit when `road_speeds` (a CAV is never planned faster than the road allows)."""
    vmax = min(v_max, zone.speed_limit) if road_speeds else v_max
    return vmax, min(crossing_speed, vmax)


def required_length(*, v_max: float, crossing_speed: float, a_max: float, a_min: float) -> float:
    """Shortest zone a CAV entering at any speed can be planned in: stop from v_max, then reach the
    crossing speed from standstill."""
    return crossing_speed**2 / (2 * a_max) + v_max**2 / (2 * -a_min)


@dataclass(frozen=True)
class ZoneRow:
    """One approach's zone as `cavsumo osm junctions` and the run's checks see it."""

    approach: str
    edge_id: str
    lanes: int
    walked_m: float  # how far the walk upstream got
    zone_m: float  # zone used (requested length, or less where truncated)
    requested_m: float
    truncated: bool
    stop_reason: str
    v_max: float
    crossing_speed: float
    needed_m: float
    fitting_speed: float  # the highest v_max = crossing speed this zone would accept

    @property
    def ok(self) -> bool:
        return self.zone_m >= self.needed_m - 1e-6


def zone_rows(
    model: IntersectionModel, zones: dict[str, ControlZone], vehicle, *, road_speeds: bool, step_s: float = 0.1
) -> list[ZoneRow]:
    """The `control_zones` of every approach with the speeds planned there and the length they
    need: a CAV is inserted with its rear at the zone start where the network ends there, and
    is seen inside the zone one step later, so a car length and one step at v_max come on top."""
    rows = []
    for a in model.approaches:
        z = zones[a.name]
        vmax, vc = approach_speeds(
            z, v_max=vehicle.v_max, crossing_speed=vehicle.crossing_speed, road_speeds=road_speeds
        )
        slack = vehicle.length_m + vmax * step_s
        need = required_length(v_max=vmax, crossing_speed=vc, a_max=vehicle.a_max, a_min=vehicle.a_min) + slack
        a_max, dec = vehicle.a_max, -vehicle.a_min
        fit = math.sqrt(2 * max(z.length - slack, 0.0) * a_max * dec / (a_max + dec))
        rows.append(
            ZoneRow(
                a.name,
                a.edge_id,
                len(a.lane_ids),
                z.available,
                z.length,
                z.requested,
                z.truncated,
                z.stop_reason,
                vmax,
                vc,
                need,
                fit,
            )
        )
    return rows


def refusal(row: ZoneRow, junction_id: str) -> str:
    """The one-line reason a zone is too short, with what the user can change."""
    return (
        f"approach {row.approach} of junction {junction_id!r}: the control zone can only be {row.zone_m:.1f} m "
        f"({row.stop_reason}), but {row.needed_m:.1f} m are needed to stop from v_max {row.v_max:.2f} m/s and reach "
        f"the crossing speed {row.crossing_speed:.2f} m/s (plus a car length at entry); "
        f"set [vehicle] v_max and crossing_speed to at most "
        f"{math.floor(row.fitting_speed * 10) / 10:.1f} m/s, or pick another junction "
        f"(`cavsumo osm junctions NET` shows every approach's zone)"
    )
