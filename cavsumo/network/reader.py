"""Read one junction of a SUMO ``net.xml`` into an IntersectionModel (with sumolib).

Nothing here is hard-coded for the generated cross: approaches, movements, path
lengths and conflict resources all come from the network file (lanes, connections,
internal-lane shapes). This module walks the network (the junction, its car
connections, their internal lanes) and hands the movements' centre lines to
``conflicts`` for the conflict models.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import MappingProxyType

from cavsumo.errors import NetworkError
from cavsumo.network.conflicts import build_conflict_models
from cavsumo.network.geometry import EPS, Point, Polyline, heading
from cavsumo.network.model import (
    MIN_GAP,
    SAFE_HEADWAY_M,
    VEHICLE_LENGTH,
    VEHICLE_WIDTH,
    Approach,
    IntersectionModel,
    Movement,
)
from cavsumo.network.sumonet import read_net

__all__ = ["load_intersection"]

_DIRECTION = {"l": "left", "L": "left", "s": "straight", "r": "right", "R": "right"}
_COMPASS = (("E", 0.0), ("N", 90.0), ("W", 180.0), ("S", 270.0))


def _path_of(lanes) -> Polyline:
    """Concatenate internal lane shapes; ``s`` follows each lane's length attribute."""
    pts: list[Point] = []
    s: list[float] = []
    base = 0.0
    for lane in lanes:
        shape = [(float(x), float(y)) for x, y in lane.getShape()]
        geo = [0.0]
        for p, q in zip(shape, shape[1:]):
            geo.append(geo[-1] + math.dist(p, q))
        factor = lane.getLength() / geo[-1] if geo[-1] > EPS else 0.0
        for k, (p, g) in enumerate(zip(shape, geo)):
            if k == 0 and pts and math.dist(pts[-1], p) < EPS:
                continue
            pts.append(p)
            s.append(base + g * factor)
        base += lane.getLength()
    return Polyline(tuple(pts), tuple(s))


def _is_normal(edge) -> bool:
    return edge.getFunction() in ("", "normal")


def _car_connections(node) -> list:
    """Connections through ``node`` from a normal lane to a normal lane that cars may use."""
    conns = []
    for c in node.getConnections():
        if not (_is_normal(c.getFrom()) and _is_normal(c.getTo())):
            continue
        if not (c.getFromLane().allows("passenger") and c.getToLane().allows("passenger")):
            continue
        conns.append(c)
    return conns


def _usable(node) -> int:
    """How many car connections with a left/straight/right direction a junction with at least 3
    incoming edges has (0: it is no candidate)."""
    if node.getType() in ("internal", "dead_end"):
        return 0
    if sum(1 for e in node.getIncoming() if _is_normal(e)) < 3:
        return 0
    return sum(1 for c in _car_connections(node) if c.getDirection() in _DIRECTION)


def _candidates(net) -> list[tuple[int, object]]:
    """(number of car connections, node) of every junction with at least 3 incoming edges."""
    return [(n, node) for node in net.getNodes() if (n := _usable(node))]


def _pick_junction(net, junction_id: str | None, net_path: Path):
    if junction_id is not None:
        # (only that junction looked at: a network run reads each of its junctions so)
        if net.hasNode(junction_id) and _usable(node := net.getNode(junction_id)):
            return node
        found = _candidates(net)
        known = ", ".join(sorted(node.getID() for _n, node in found)) or "none"
        raise NetworkError(
            f"{net_path}: junction {junction_id!r} is missing or has no usable movements "
            f"(needs >= 3 incoming edges and car connections); usable junctions: {known}"
        )
    found = _candidates(net)
    if not found:
        raise NetworkError(f"{net_path} has no usable junction (one with >= 3 incoming edges and car connections)")
    most = max(n for n, _node in found)
    best = sorted(node.getID() for n, node in found if n == most)
    if len(best) > 1:
        raise NetworkError(
            f"{net_path}: several junctions have {most} connections ({', '.join(best)}); pass junction_id"
        )
    return next(node for n, node in found if node.getID() == best[0])


def _via_chain(net, conn, junction_id: str) -> list:
    """Internal lanes of ``conn`` in driving order (several where SUMO built internal junctions)."""
    via_id = conn.getViaLaneID()
    if not via_id:
        raise NetworkError(
            f"junction {junction_id} has no internal lanes; build the network with internal links "
            "(do not pass --no-internal-links)"
        )
    lanes = [net.getLane(via_id)]
    target = conn.getToLane()
    for _ in range(16):
        outs = lanes[-1].getOutgoing()
        if not outs:
            break
        nxt = next((o for o in outs if o.getToLane() == target), outs[0])
        if nxt.getViaLaneID():
            lanes.append(net.getLane(nxt.getViaLaneID()))
            continue
        lane = nxt.getToLane()
        if lane == target or _is_normal(lane.getEdge()):
            break
        lanes.append(lane)
    return lanes


def _compass(node, lane) -> str:
    """Compass side (N/E/S/W) the incoming ``lane`` comes from, seen from the junction centre."""
    import sumolib

    shape = lane.getShape()
    total = sumolib.geomhelper.polyLength(shape)
    px, py = sumolib.geomhelper.positionAtShapeOffset(shape, max(0.0, total - 10.0))
    cx, cy = node.getCoord()
    angle = math.degrees(math.atan2(py - cy, px - cx)) % 360.0
    return min(_COMPASS, key=lambda nc: min(abs(angle - nc[1]), 360.0 - abs(angle - nc[1])))[0]


def load_intersection(
    net_path: Path,
    junction_id: str | None = None,
    *,
    vehicle_width: float = VEHICLE_WIDTH,
    vehicle_length: float = VEHICLE_LENGTH,
    min_gap: float = MIN_GAP,
    safe_headway_m: float = SAFE_HEADWAY_M,
) -> IntersectionModel:
    """Read one junction of ``net_path`` into an IntersectionModel.

    With ``junction_id`` None the junction is the single one with at least three
    incoming edges and the most car connections. U-turns and other connections
    without a left/straight/right direction are left out. Every conflict model is
    made safe for bodies of ``vehicle_length`` x ``vehicle_width`` (plus ``min_gap``
    in front) at headway distances ``Δt·v_c >= safe_headway_m`` (``conflicts`` module doc); one
    that cannot be is listed in ``refused``. ``safe_headway_m=math.inf`` gives the
    bare models (the paper's four quadrants, the geometric points) with nothing added. Raises NetworkError when the file
    cannot be read or has no usable junction.
    """
    net_path = Path(net_path)
    if not net_path.is_file():
        raise NetworkError(f"network file {net_path} does not exist")
    for name, value in (("vehicle_width", vehicle_width), ("vehicle_length", vehicle_length)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive, got {value!r}")
    if not safe_headway_m > 0:  # math.inf: the bare models, nothing added
        raise ValueError(f"safe_headway_m must be positive, got {safe_headway_m!r}")
    if not (math.isfinite(min_gap) and min_gap >= 0):
        raise ValueError(f"min_gap must be >= 0, got {min_gap!r}")
    try:
        net = read_net(net_path, internal=True)
    except Exception as exc:  # lxml / sax parse errors, broken attributes
        raise NetworkError(f"cannot read network {net_path}: {exc}".splitlines()[0]) from exc
    node = _pick_junction(net, junction_id, net_path)
    jid = node.getID()
    int_lanes = list(node.getInternal())

    conns = [c for c in _car_connections(node) if c.getDirection() in _DIRECTION]
    records = []
    for c in conns:
        lanes = _via_chain(net, c, jid)
        first = lanes[0].getID()
        link = int_lanes.index(first) if first in int_lanes else c.getJunctionIndex()
        records.append((link, c, lanes))
    records.sort(key=lambda rec: (rec[0], rec[1].getFromLane().getID(), rec[1].getToLane().getID()))

    # approaches in link order (SUMO numbers links clockwise by incoming edge)
    edges: dict[str, list] = {}
    for _link, c, _lanes in records:
        lanes_of_edge = edges.setdefault(c.getFrom().getID(), [])
        if c.getFromLane() not in lanes_of_edge:
            lanes_of_edge.append(c.getFromLane())
    compass = {eid: _compass(node, lanes[0]) for eid, lanes in edges.items()}
    use_compass = len(set(compass.values())) == len(compass)
    approaches = tuple(
        Approach(
            name=compass[eid] if use_compass else eid,
            edge_id=eid,
            lane_ids=tuple(lane.getID() for lane in sorted(lanes, key=lambda ln: ln.getIndex())),
            zone_length=min(lane.getLength() for lane in lanes),
        )
        for eid, lanes in edges.items()
    )
    name_of = {a.edge_id: a.name for a in approaches}

    movements: list[Movement] = []
    paths: list[Polyline] = []
    for link, c, lanes in records:
        path = _path_of(lanes)
        movements.append(
            Movement(
                index=len(movements),
                approach=name_of[c.getFrom().getID()],
                from_lane=c.getFromLane().getID(),
                to_lane=c.getToLane().getID(),
                via=tuple(lane.getID() for lane in lanes),
                turn=_DIRECTION[c.getDirection()],
                path_length=round(sum(lane.getLength() for lane in lanes), 6),
                link_index=link,
                shape=path.pts,
                shape_s=tuple(round(s, 6) for s in path.s),
                headings=(
                    heading(c.getFromLane().getShape(), end=True),
                    heading(c.getToLane().getShape(), end=False),
                ),
            )
        )
        paths.append(path)

    centre = node.getCoord() if len(approaches) == 4 and use_compass else None
    conflicts, refused = build_conflict_models(
        movements,
        paths,
        centre,
        vehicle_width=vehicle_width,
        vehicle_length=vehicle_length,
        min_gap=min_gap,
        safe_headway_m=safe_headway_m,
    )
    return IntersectionModel(
        junction_id=jid,
        approaches=approaches,
        movements=tuple(movements),
        conflicts=MappingProxyType(conflicts),
        refused=MappingProxyType(refused),
    )
