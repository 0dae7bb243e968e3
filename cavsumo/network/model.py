"""The intersection as the schedulers see it, read from a SUMO ``net.xml``.

Nothing here is hard-coded for the generated cross: approaches, movements,
path lengths and conflict resources all come from the network file (lanes,
connections, internal-lane shapes). Two conflict models share one interface
(DESIGN §3.1):

``subzones``
    The paper's model (§II): the junction is split into four quadrants by the
    lines x = cx and y = cy through the junction centre; a movement uses the
    quadrants its centre line passes through. With right-hand traffic a straight
    movement passes 2, a left turn 3 and a right turn 1. Built only for a
    four-arm junction where exactly this holds.

``geometry``
    One resource per conflict point between two movements that start on
    different lanes, taken from the internal-lane centre lines:

    * crossing point: where the two centre lines intersect;
    * merge point: the start of a shared outgoing lane (offset = each path's
      length); one resource per outgoing lane, shared by all movements into it;
    * near miss: centre lines that neither cross nor merge but come closer than
      a vehicle width (default 1.8 m) get a resource at their point of closest
      approach, because two vehicles there would overlap sideways.

    On the generated single-lane cross (3.2 m lanes) the opposing left turns do
    not cross but pass 1.70 m apart near the centre (at (±0.6, ±0.6)), so they are
    a near miss and do conflict.
    With this rule the geometry model's conflicting pairs are exactly SUMO's foe
    table (``node.areFoes``) on that cross, merges included (SUMO also lists
    movements into the same outgoing lane as foes). Movements from the same lane
    never get a resource: they diverge and the same-lane (rear-end) headway
    already orders them.

Offsets are metres from the stop line along the movement's path in SUMO lane
positions (each internal lane's geometric distance scaled to its ``length``
attribute), so ``offset / v_c`` is the time from entering the junction.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from cavsumo.errors import NetworkError

__all__ = [
    "Approach",
    "ConflictModel",
    "IntersectionModel",
    "Movement",
    "QUADRANTS",
    "TURNS",
    "VEHICLE_WIDTH",
    "load_intersection",
]

VEHICLE_WIDTH = 1.8
"""Vehicle width (m) below which two non-crossing centre lines still conflict."""

TURNS: tuple[str, ...] = ("left", "straight", "right")

QUADRANTS: tuple[str, ...] = ("NE", "NW", "SW", "SE")
"""Subzone resources, in the order of the mathematical quadrants I-IV."""

_DIRECTION = {"l": "left", "L": "left", "s": "straight", "r": "right", "R": "right"}
_SUBZONE_COUNT = {"straight": 2, "left": 3, "right": 1}
_COMPASS = (("E", 0.0), ("N", 90.0), ("W", 180.0), ("S", 270.0))
_EPS = 1e-9
_SAME_POINT = 0.05  # m; closer than this counts as the same point

Point = tuple[float, float]


@dataclass(frozen=True)
class Approach:
    """An incoming edge of the junction and its control zone.

    ``name`` is the compass side the road comes from (N/E/S/W) when every
    approach gets a distinct one from the geometry, else the edge id.
    ``zone_length`` is the length of the incoming lane (the shortest one if the
    edge has several), i.e. the control zone available on this edge.
    """

    name: str
    edge_id: str
    lane_ids: tuple[str, ...]
    zone_length: float


@dataclass(frozen=True)
class Movement:
    """One junction connection (incoming lane -> outgoing lane) usable by cars.

    ``via`` are the internal lanes in driving order, ``path_length`` their total
    length (stop line to the outgoing lane), ``link_index`` the junction link
    index (for ``sumolib`` ``node.areFoes``), ``shape`` the centre line through
    the junction.
    """

    index: int
    approach: str
    from_lane: str
    to_lane: str
    via: tuple[str, ...]
    turn: str
    path_length: float
    link_index: int
    shape: tuple[Point, ...]

    @property
    def label(self) -> str:
        """Short readable name, e.g. ``N.left``."""
        return f"{self.approach}.{self.turn}"


@dataclass(frozen=True)
class ConflictModel:
    """Conflict resources and where each movement reaches them.

    ``uses[m]`` lists ``(resource index, offset m from the stop line)`` for
    movement ``m``, sorted by offset. Two movements conflict when they share a
    resource; the scheduler keeps their arrivals there ``Δt`` apart.
    """

    name: str
    resources: tuple[str, ...]
    uses: tuple[tuple[tuple[int, float], ...], ...]

    def __post_init__(self) -> None:
        for m, row in enumerate(self.uses):
            offsets = [s for _, s in row]
            if offsets != sorted(offsets):
                raise ValueError(f"conflict model {self.name}: offsets of movement {m} are not sorted")
            for r, s in row:
                if not 0 <= r < len(self.resources) or not math.isfinite(s) or s < 0:
                    raise ValueError(f"conflict model {self.name}: bad use ({r}, {s}) of movement {m}")
            if len({r for r, _ in row}) != len(row):
                raise ValueError(f"conflict model {self.name}: movement {m} uses a resource twice")

    def resources_of(self, movement: int) -> tuple[int, ...]:
        """Resource indices used by ``movement``, in the order it reaches them."""
        return tuple(r for r, _ in self.uses[movement])

    def offset(self, movement: int, resource: int) -> float:
        """Distance (m) from the stop line at which ``movement`` reaches ``resource``."""
        for r, s in self.uses[movement]:
            if r == resource:
                return s
        raise ValueError(f"movement {movement} does not use resource {self.resources[resource]!r}")

    def users(self, resource: int) -> tuple[int, ...]:
        """Movements that use ``resource``, by index."""
        return tuple(m for m, row in enumerate(self.uses) if any(r == resource for r, _ in row))

    def conflicting_pairs(self) -> frozenset[tuple[int, int]]:
        """All movement pairs ``(i, j)``, ``i < j``, that share at least one resource."""
        pairs = set()
        for r in range(len(self.resources)):
            us = self.users(r)
            pairs.update((a, b) for k, a in enumerate(us) for b in us[k + 1:])
        return frozenset(pairs)


@dataclass(frozen=True)
class IntersectionModel:
    """Approaches, movements and conflict models of one junction."""

    junction_id: str
    approaches: tuple[Approach, ...]
    movements: tuple[Movement, ...]
    conflicts: Mapping[str, ConflictModel] = field(hash=False)

    def __post_init__(self) -> None:
        if not isinstance(self.conflicts, MappingProxyType):
            object.__setattr__(self, "conflicts", MappingProxyType(dict(self.conflicts)))

    def movement(self, from_lane: str, to_lane: str) -> Movement:
        """The movement from lane ``from_lane`` to lane ``to_lane``."""
        for m in self.movements:
            if m.from_lane == from_lane and m.to_lane == to_lane:
                return m
        known = ", ".join(f"{m.from_lane}->{m.to_lane}" for m in self.movements)
        raise ValueError(f"no movement {from_lane}->{to_lane} at junction {self.junction_id}; known: {known}")

    def movement_for(self, approach: str, turn: str) -> Movement:
        """The single movement of ``approach`` with ``turn`` ('left'/'straight'/'right')."""
        found = [m for m in self.movements if m.approach == approach and m.turn == turn]
        if len(found) == 1:
            return found[0]
        known = ", ".join(m.label for m in self.movements)
        what = "several movements" if found else "no movement"
        raise ValueError(f"{what} {approach}.{turn} at junction {self.junction_id}; known: {known}")

    def approach(self, name: str) -> Approach:
        """The approach called ``name``."""
        for a in self.approaches:
            if a.name == name:
                return a
        known = ", ".join(a.name for a in self.approaches)
        raise ValueError(f"no approach {name!r} at junction {self.junction_id}; known: {known}")

    def conflict_model(self, name: str) -> ConflictModel:
        """The conflict model called ``name`` ('subzones' or 'geometry')."""
        try:
            return self.conflicts[name]
        except KeyError:
            known = ", ".join(sorted(self.conflicts))
            raise ValueError(
                f"unknown conflict model {name!r} for junction {self.junction_id}; known: {known}") from None


# ---------------------------------------------------------------------------
# Polyline helpers (own code: small inputs, exact control over the tolerances)
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class _Path:
    """A centre line with the lane position ``s`` at each of its points."""

    pts: tuple[Point, ...]
    s: tuple[float, ...]

    def segments(self):
        for k in range(len(self.pts) - 1):
            yield self.pts[k], self.pts[k + 1], self.s[k], self.s[k + 1]


def _path_of(lanes) -> _Path:
    """Concatenate internal lane shapes; ``s`` follows each lane's length attribute."""
    pts: list[Point] = []
    s: list[float] = []
    base = 0.0
    for lane in lanes:
        shape = [(float(x), float(y)) for x, y in lane.getShape()]
        geo = [0.0]
        for p, q in zip(shape, shape[1:]):
            geo.append(geo[-1] + math.dist(p, q))
        factor = lane.getLength() / geo[-1] if geo[-1] > _EPS else 0.0
        for k, (p, g) in enumerate(zip(shape, geo)):
            if k == 0 and pts and math.dist(pts[-1], p) < _EPS:
                continue
            pts.append(p)
            s.append(base + g * factor)
        base += lane.getLength()
    return _Path(tuple(pts), tuple(s))


def _segment_intersection(p1: Point, p2: Point, q1: Point, q2: Point) -> tuple[float, float] | None:
    """Parameters (t, u) in [0, 1]² where segments p1p2 and q1q2 cross, or None."""
    rx, ry = p2[0] - p1[0], p2[1] - p1[1]
    sx, sy = q2[0] - q1[0], q2[1] - q1[1]
    den = rx * sy - ry * sx
    if abs(den) < _EPS:
        return None  # parallel (collinear overlaps are left to the closest-approach rule)
    wx, wy = q1[0] - p1[0], q1[1] - p1[1]
    t = (wx * sy - wy * sx) / den
    u = (wx * ry - wy * rx) / den
    if -_EPS <= t <= 1 + _EPS and -_EPS <= u <= 1 + _EPS:
        return min(max(t, 0.0), 1.0), min(max(u, 0.0), 1.0)
    return None


def _project(p: Point, a: Point, b: Point) -> tuple[float, float]:
    """(parameter along ab of the point nearest to p, distance)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    n2 = dx * dx + dy * dy
    t = 0.0 if n2 < _EPS else min(max(((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / n2, 0.0), 1.0)
    return t, math.dist(p, (a[0] + t * dx, a[1] + t * dy))


def _crossings(a: _Path, b: _Path) -> list[tuple[float, float, Point]]:
    """All points where the two centre lines intersect: (s on a, s on b, point)."""
    found: list[tuple[float, float, Point]] = []
    for p1, p2, sa1, sa2 in a.segments():
        for q1, q2, sb1, sb2 in b.segments():
            hit = _segment_intersection(p1, p2, q1, q2)
            if hit is None:
                continue
            t, u = hit
            sa, sb = sa1 + t * (sa2 - sa1), sb1 + u * (sb2 - sb1)
            point = (p1[0] + t * (p2[0] - p1[0]), p1[1] + t * (p2[1] - p1[1]))
            if all(math.dist(point, f[2]) > _SAME_POINT for f in found):
                found.append((sa, sb, point))
    return sorted(found)


def _closest_approach(a: _Path, b: _Path) -> tuple[float, float, float]:
    """(distance, s on a, s on b) of the closest approach of two non-crossing lines."""
    best = (math.inf, 0.0, 0.0)
    for p1, p2, sa1, sa2 in a.segments():
        for q1, q2, sb1, sb2 in b.segments():
            for t_a, sa_point in ((0.0, p1), (1.0, p2)):
                u, d = _project(sa_point, q1, q2)
                if d < best[0]:
                    best = (d, sa1 + t_a * (sa2 - sa1), sb1 + u * (sb2 - sb1))
            for u_b, sb_point in ((0.0, q1), (1.0, q2)):
                t, d = _project(sb_point, p1, p2)
                if d < best[0]:
                    best = (d, sa1 + t * (sa2 - sa1), sb1 + u_b * (sb2 - sb1))
    return best


def _quadrant(p: Point, centre: Point) -> int:
    east, north = p[0] >= centre[0], p[1] >= centre[1]
    return {(True, True): 0, (False, True): 1, (False, False): 2, (True, False): 3}[(east, north)]


def _quadrant_entries(path: _Path, centre: Point) -> list[tuple[int, float]]:
    """Quadrants the line passes through, in order, with the s where it enters each.

    Each segment is split where it crosses x = cx or y = cy and every piece is
    classified by its midpoint, so a line touching an axis does not count.
    """
    entries: list[tuple[int, float]] = []
    for p1, p2, s1, s2 in path.segments():
        cuts = {0.0, 1.0}
        for axis in (0, 1):
            d = p2[axis] - p1[axis]
            if abs(d) > _EPS:
                t = (centre[axis] - p1[axis]) / d
                if 0.0 < t < 1.0:
                    cuts.add(t)
        ts = sorted(cuts)
        for t0, t1 in zip(ts, ts[1:]):
            if (t1 - t0) * math.dist(p1, p2) < 1e-6:
                continue
            tm = 0.5 * (t0 + t1)
            q = _quadrant((p1[0] + tm * (p2[0] - p1[0]), p1[1] + tm * (p2[1] - p1[1])), centre)
            if not entries or entries[-1][0] != q:
                entries.append((q, s1 + t0 * (s2 - s1)))
    return entries


def _finish(name: str, resources: list[str], uses: list[dict[int, float]]) -> ConflictModel:
    rows = tuple(tuple(sorted(((r, round(s, 6)) for r, s in row.items()), key=lambda rs: (rs[1], rs[0])))
                 for row in uses)
    return ConflictModel(name=name, resources=tuple(resources), uses=rows)


# ---------------------------------------------------------------------------
# Conflict models
# ---------------------------------------------------------------------------

def _geometry_model(movements: Sequence[Movement], paths: Sequence[_Path], vehicle_width: float) -> ConflictModel:
    """Build the ``geometry`` model (crossing, merge and near-miss points; see module doc)."""
    labels = _unique_labels(movements)
    resources: list[str] = []
    index: dict[str, int] = {}
    uses: list[dict[int, float]] = [{} for _ in movements]

    def use(name: str, m: int, s: float) -> None:
        if name not in index:
            index[name] = len(resources)
            resources.append(name)
        r = index[name]
        uses[m][r] = min(max(s, 0.0), movements[m].path_length)

    for i, a in enumerate(movements):
        for j in range(i + 1, len(movements)):
            b = movements[j]
            if a.from_lane == b.from_lane:
                continue  # diverging: ordered by the same-lane headway
            merge = a.to_lane == b.to_lane
            crossings = _crossings(paths[i], paths[j])
            if merge:  # the shared end point is the merge point, not a crossing
                crossings = [c for c in crossings
                             if not (a.path_length - c[0] < _SAME_POINT and b.path_length - c[1] < _SAME_POINT)]
                use(f"merge:{a.to_lane}", i, a.path_length)
                use(f"merge:{a.to_lane}", j, b.path_length)
            for k, (sa, sb, _point) in enumerate(crossings):
                name = f"cross:{labels[i]}|{labels[j]}" + (f"#{k + 1}" if len(crossings) > 1 else "")
                use(name, i, sa)
                use(name, j, sb)
            if not merge and not crossings:
                d, sa, sb = _closest_approach(paths[i], paths[j])
                if d < vehicle_width:
                    name = f"near:{labels[i]}|{labels[j]}"
                    use(name, i, sa)
                    use(name, j, sb)
    return _finish("geometry", resources, uses)


def _subzone_model(movements: Sequence[Movement], paths: Sequence[_Path], centre: Point) -> ConflictModel | None:
    """Build the paper's ``subzones`` model, or None where it does not apply.

    A movement uses the quadrants (QUADRANTS) its centre line passes through; the
    offset is where it enters each (0 for the first). None unless every movement
    passes 2 (straight), 3 (left) or 1 (right) quadrants, i.e. unless the
    junction is a right-hand four-arm cross like the paper's.
    """
    uses: list[dict[int, float]] = []
    for m, path in zip(movements, paths):
        entries = _quadrant_entries(path, centre)
        row: dict[int, float] = {}
        for k, (q, s) in enumerate(entries):
            row.setdefault(q, 0.0 if k == 0 else s)
        if len(entries) != len(row) or len(row) != _SUBZONE_COUNT[m.turn]:
            return None
        uses.append(row)
    return _finish("subzones", list(QUADRANTS), uses)


def _unique_labels(movements: Sequence[Movement]) -> list[str]:
    labels = [m.label for m in movements]
    return [lab if labels.count(lab) == 1 else f"{m.from_lane}>{m.to_lane}" for lab, m in zip(labels, movements)]


# ---------------------------------------------------------------------------
# Reading the network
# ---------------------------------------------------------------------------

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


def _candidates(net) -> list[tuple[int, object]]:
    """(number of car connections, node) of every junction with at least 3 incoming edges."""
    found = []
    for node in net.getNodes():
        if node.getType() in ("internal", "dead_end"):
            continue
        incoming = [e for e in node.getIncoming() if _is_normal(e)]
        if len(incoming) < 3:
            continue
        usable = [c for c in _car_connections(node) if c.getDirection() in _DIRECTION]
        if usable:
            found.append((len(usable), node))
    return found


def _pick_junction(net, junction_id: str | None, net_path: Path):
    found = _candidates(net)
    if junction_id is not None:
        for _n, node in found:
            if node.getID() == junction_id:
                return node
        known = ", ".join(sorted(node.getID() for _n, node in found)) or "none"
        raise NetworkError(
            f"{net_path}: junction {junction_id!r} is missing or has no usable movements "
            f"(needs >= 3 incoming edges and car connections); usable junctions: {known}")
    if not found:
        raise NetworkError(
            f"{net_path} has no usable junction (one with >= 3 incoming edges and car connections)")
    most = max(n for n, _node in found)
    best = sorted(node.getID() for n, node in found if n == most)
    if len(best) > 1:
        raise NetworkError(
            f"{net_path}: several junctions have {most} connections ({', '.join(best)}); pass junction_id")
    return next(node for n, node in found if node.getID() == best[0])


def _via_chain(net, conn, junction_id: str) -> list:
    """Internal lanes of ``conn`` in driving order (several where SUMO built internal junctions)."""
    via_id = conn.getViaLaneID()
    if not via_id:
        raise NetworkError(
            f"junction {junction_id} has no internal lanes; build the network with internal links "
            "(do not pass --no-internal-links)")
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


def load_intersection(net_path: Path, junction_id: str | None = None, *,
                      vehicle_width: float = VEHICLE_WIDTH) -> IntersectionModel:
    """Read one junction of ``net_path`` into an IntersectionModel.

    With ``junction_id`` None the junction is the single one with at least three
    incoming edges and the most car connections. U-turns and other connections
    without a left/straight/right direction are left out. Raises NetworkError
    when the file cannot be read or has no usable junction.
    """
    import sumolib

    net_path = Path(net_path)
    if not net_path.is_file():
        raise NetworkError(f"network file {net_path} does not exist")
    if not (math.isfinite(vehicle_width) and vehicle_width > 0):
        raise ValueError(f"vehicle_width must be positive, got {vehicle_width!r}")
    try:
        net = sumolib.net.readNet(str(net_path), withInternal=True)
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
        Approach(name=compass[eid] if use_compass else eid, edge_id=eid,
                 lane_ids=tuple(lane.getID() for lane in sorted(lanes, key=lambda ln: ln.getIndex())),
                 zone_length=min(lane.getLength() for lane in lanes))
        for eid, lanes in edges.items())
    name_of = {a.edge_id: a.name for a in approaches}

    movements: list[Movement] = []
    paths: list[_Path] = []
    for link, c, lanes in records:
        path = _path_of(lanes)
        movements.append(Movement(
            index=len(movements), approach=name_of[c.getFrom().getID()],
            from_lane=c.getFromLane().getID(), to_lane=c.getToLane().getID(),
            via=tuple(lane.getID() for lane in lanes), turn=_DIRECTION[c.getDirection()],
            path_length=round(sum(lane.getLength() for lane in lanes), 6),
            link_index=link, shape=path.pts))
        paths.append(path)

    conflicts: dict[str, ConflictModel] = {}
    if len(approaches) == 4 and use_compass:
        sub = _subzone_model(movements, paths, node.getCoord())
        if sub is not None:
            conflicts["subzones"] = sub
    conflicts["geometry"] = _geometry_model(movements, paths, vehicle_width)
    return IntersectionModel(junction_id=jid, approaches=approaches, movements=tuple(movements),
                             conflicts=MappingProxyType(conflicts))


def check_approach_names(model: IntersectionModel, given: dict, *, field: str) -> dict:
    """`given` (values by approach name) after checking every name is an approach here."""
    names = {a.name for a in model.approaches}
    unknown = sorted(set(given) - names)
    if unknown:
        from cavsumo.errors import ConfigError

        raise ConfigError(f"{field}: no approach {unknown[0]!r} at this junction (approaches: {', '.join(sorted(names))})")
    return given
