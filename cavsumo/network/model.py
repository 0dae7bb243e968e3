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
    four-arm junction where exactly this holds. On a larger junction a headway at
    a quadrant's entry no longer separates the points inside it (see Safety); there
    the model also gets the geometric points of the pairs it does not keep apart.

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

Safety
    A body is the centre line from ``VEHICLE_LENGTH`` (5 m) behind a CAV's front
    to ``MIN_GAP`` (2.5 m) in front of it, continued straight along the incoming
    and outgoing lanes; two bodies must stay ``VEHICLE_WIDTH`` (1.8 m) apart. When
    both cross at the one crossing speed ``v_c``, CAV j trails CAV i by a fixed lag
    ``λ = v_c (a_j - a_i)`` (m), and the bodies touch exactly when
    ``|s_i - s_j - λ| <= 7.5 m`` for two centre-line points less than 1.8 m apart;
    so i must lead by ``need_ij = max(s_i - s_j) + 7.5 m`` over such points
    (computed exactly, segment pair by segment pair). The scheduler keeps j's use
    of every shared resource ``Δt`` after i's, i.e.
    ``λ >= Δt·v_c + max_z (o_iz - o_jz)`` (on one lane the stop line counts too).
    ``ConflictModel.min_headway_m`` is the smallest ``Δt·v_c`` for which that
    covers every ordered pair. Each model is made safe for ``Δt·v_c >=
    SAFE_HEADWAY_M`` (15 m: 1.5 s at 10 m/s): for a pair still short, ``subzones``
    first gets the pair's geometric points (merge, crossing, near miss, the
    ``geometry`` resources of the same name); an ordered pair still short then gets
    a ``clear:i>j`` resource whose offsets differ by the missing lag (+0.1 m). On
    netconvert's default junction neither model needs anything added. A model whose
    offsets cannot hold the lag on the paths is refused (``refused``;
    ``conflict_model`` raises NetworkError with the reason).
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
    "MIN_GAP",
    "QUADRANTS",
    "SAFE_HEADWAY_M",
    "TURNS",
    "VEHICLE_LENGTH",
    "VEHICLE_WIDTH",
    "load_intersection",
]

VEHICLE_WIDTH = 1.8
"""Vehicle width (m) below which two non-crossing centre lines still conflict."""

VEHICLE_LENGTH = 5.0
"""Vehicle length (m) of the bodies the safety analysis keeps apart."""

MIN_GAP = 2.5
"""Free space (m) every body keeps in front of it (SUMO's minGap)."""

SAFE_HEADWAY_M = 15.0
"""Headway distance ``Δt·v_c`` (m) every conflict model is made safe for: 1.5 s at 10 m/s."""

TURNS: tuple[str, ...] = ("left", "straight", "right")

QUADRANTS: tuple[str, ...] = ("NE", "NW", "SW", "SE")
"""Subzone resources, in the order of the mathematical quadrants I-IV."""

_DIRECTION = {"l": "left", "L": "left", "s": "straight", "r": "right", "R": "right"}
_SUBZONE_COUNT = {"straight": 2, "left": 3, "right": 1}
_COMPASS = (("E", 0.0), ("N", 90.0), ("W", 180.0), ("S", 270.0))
_EPS = 1e-9
_SAME_POINT = 0.05  # m; closer than this counts as the same point
_SAFETY_MARGIN = 0.1  # m; added to every lag a ``clear`` resource keeps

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
    the junction, ``shape_s`` the lane position (m from the stop line, as SUMO counts
    it along each internal lane) of each point of ``shape``, ``headings`` the unit
    directions of the incoming lane at the stop line and of the outgoing lane at
    its start.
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
    shape_s: tuple[float, ...] = ()
    headings: tuple[Point, Point] | None = None

    @property
    def label(self) -> str:
        """Short readable name, e.g. ``N.left``."""
        return f"{self.approach}.{self.turn}"

    def position(self, s: float) -> Point:
        """The centre-line point at lane position ``s`` (m from the stop line).

        Before the stop line (``s < 0``) the line is continued straight back along
        the incoming lane's direction, past the end of the path straight on along the
        outgoing lane's (``headings``; the first/last segment where they are unknown).
        """
        pts, ss = self.shape, self.shape_s or _stations(self.shape)
        if len(pts) < 2:
            raise ValueError(f"movement {self.label} has no centre line")
        if s < ss[0] or s > ss[-1]:
            end = 0 if s < ss[0] else -1
            if self.headings is not None and any(self.headings[0 if end == 0 else 1]):
                hx, hy = self.headings[0 if end == 0 else 1]
            else:
                (ax, ay), (bx, by) = (pts[0], pts[1]) if end == 0 else (pts[-2], pts[-1])
                n = math.hypot(bx - ax, by - ay)
                hx, hy = (bx - ax) / n, (by - ay) / n
            d = s - ss[end]
            return pts[end][0] + d * hx, pts[end][1] + d * hy
        k = max(i for i in range(len(pts) - 1) if ss[i] <= s) if s < ss[-1] else len(pts) - 2
        (x0, y0), (x1, y1), s0, s1 = pts[k], pts[k + 1], ss[k], ss[k + 1]
        f = (s - s0) / (s1 - s0) if s1 - s0 > _EPS else 0.0
        return x0 + f * (x1 - x0), y0 + f * (y1 - y0)


@dataclass(frozen=True)
class ConflictModel:
    """Conflict resources and where each movement reaches them.

    ``uses[m]`` lists ``(resource index, offset m from the stop line)`` for
    movement ``m``, sorted by offset. Two movements conflict when they share a
    resource; the scheduler keeps their arrivals there ``Δt`` apart.
    ``min_headway_m`` is the smallest headway distance ``Δt·v_c`` (every lateral
    and the rear headway times the crossing speed) at which these resources keep
    any two vehicle bodies apart (None: not analysed).
    """

    name: str
    resources: tuple[str, ...]
    uses: tuple[tuple[tuple[int, float], ...], ...]
    min_headway_m: float | None = None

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
            pairs.update((a, b) for k, a in enumerate(us) for b in us[k + 1 :])
        return frozenset(pairs)


@dataclass(frozen=True)
class IntersectionModel:
    """Approaches, movements and conflict models of one junction."""

    junction_id: str
    approaches: tuple[Approach, ...]
    movements: tuple[Movement, ...]
    conflicts: Mapping[str, ConflictModel] = field(hash=False)
    refused: Mapping[str, str] = field(default_factory=dict, hash=False)
    """Conflict models that cannot be made safe here, with the reason."""

    def __post_init__(self) -> None:
        for name in ("conflicts", "refused"):
            if not isinstance(getattr(self, name), MappingProxyType):
                object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))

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
        """The conflict model called ``name`` ('subzones' or 'geometry').

        Raises NetworkError for a model refused here (see ``refused``), ValueError
        for one that does not exist.
        """
        if name in self.refused:
            raise NetworkError(
                f"conflict model {name!r} is not safe at junction {self.junction_id}: {self.refused[name]}"
            )
        try:
            return self.conflicts[name]
        except KeyError:
            known = ", ".join(sorted(self.conflicts))
            raise ValueError(
                f"unknown conflict model {name!r} for junction {self.junction_id}; known: {known}"
            ) from None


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


def _stations(pts: Sequence[Point]) -> tuple[float, ...]:
    """Cumulative geometric distance along a polyline."""
    out = [0.0]
    for p, q in zip(pts, pts[1:]):
        out.append(out[-1] + math.dist(p, q))
    return tuple(out)


def _heading(shape, *, end: bool) -> Point:
    """Unit direction of a lane shape at its end (``end``) or at its start."""
    (ax, ay), (bx, by) = (shape[-2], shape[-1]) if end else (shape[0], shape[1])
    n = math.hypot(bx - ax, by - ay)
    return (round((bx - ax) / n, 9), round((by - ay) / n, 9)) if n > _EPS else (0.0, 0.0)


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


def _finish(
    name: str, resources: list[str], uses: list[dict[int, float]], min_headway: float | None = None
) -> ConflictModel:
    rows = tuple(
        tuple(sorted(((r, round(s, 6)) for r, s in row.items()), key=lambda rs: (rs[1], rs[0]))) for row in uses
    )
    return ConflictModel(name=name, resources=tuple(resources), uses=rows, min_headway_m=min_headway)


class _Resources:
    """A conflict model being built: resource names in order of first use, offsets per movement."""

    def __init__(self, movements: Sequence[Movement], names: Sequence[str] = ()) -> None:
        self.movements = movements
        self.names: list[str] = list(names)
        self.index = {n: k for k, n in enumerate(self.names)}
        self.uses: list[dict[int, float]] = [{} for _ in movements]

    def use(self, name: str, m: int, s: float) -> None:
        if name not in self.index:
            self.index[name] = len(self.names)
            self.names.append(name)
        self.uses[m][self.index[name]] = min(max(s, 0.0), self.movements[m].path_length)

    def finish(self, name: str, min_headway: float | None = None) -> ConflictModel:
        return _finish(name, self.names, self.uses, min_headway)


# ---------------------------------------------------------------------------
# Conflict models
# ---------------------------------------------------------------------------

_GeoPoint = tuple[int, int, str, float, float]  # movements i < j, resource name, offset on i, on j


def _geometry_points(movements: Sequence[Movement], paths: Sequence[_Path], vehicle_width: float) -> list[_GeoPoint]:
    """Every crossing, merge and near-miss point of two movements from different lanes."""
    labels = _unique_labels(movements)
    points: list[_GeoPoint] = []
    for i, a in enumerate(movements):
        for j in range(i + 1, len(movements)):
            b = movements[j]
            if a.from_lane == b.from_lane:
                continue  # diverging: ordered by the same-lane headway
            merge = a.to_lane == b.to_lane
            crossings = _crossings(paths[i], paths[j])
            if merge:  # the shared end point is the merge point, not a crossing
                crossings = [
                    c
                    for c in crossings
                    if not (a.path_length - c[0] < _SAME_POINT and b.path_length - c[1] < _SAME_POINT)
                ]
                points.append((i, j, f"merge:{a.to_lane}", a.path_length, b.path_length))
            for k, (sa, sb, _point) in enumerate(crossings):
                name = f"cross:{labels[i]}|{labels[j]}" + (f"#{k + 1}" if len(crossings) > 1 else "")
                points.append((i, j, name, sa, sb))
            if not merge and not crossings:
                d, sa, sb = _closest_approach(paths[i], paths[j])
                if d < vehicle_width:
                    points.append((i, j, f"near:{labels[i]}|{labels[j]}", sa, sb))
    return points


def _geometry_model(movements: Sequence[Movement], points: Sequence[_GeoPoint]) -> _Resources:
    """The ``geometry`` model's points (crossing, merge and near miss; see module doc)."""
    res = _Resources(movements)
    for i, j, name, sa, sb in points:
        res.use(name, i, sa)
        res.use(name, j, sb)
    return res


def _subzone_model(movements: Sequence[Movement], paths: Sequence[_Path], centre: Point) -> _Resources | None:
    """The paper's ``subzones`` quadrants, or None where they do not apply.

    A movement uses the quadrants (QUADRANTS) its centre line passes through; the
    offset is where it enters each (0 for the first). None unless every movement
    passes 2 (straight), 3 (left) or 1 (right) quadrants, i.e. unless the
    junction is a right-hand four-arm cross like the paper's.
    """
    res = _Resources(movements, QUADRANTS)
    for m, (mv, path) in enumerate(zip(movements, paths)):
        entries = _quadrant_entries(path, centre)
        row: dict[int, float] = {}
        for k, (q, s) in enumerate(entries):
            row.setdefault(q, 0.0 if k == 0 else s)
        if len(entries) != len(row) or len(row) != _SUBZONE_COUNT[mv.turn]:
            return None
        res.uses[m] = row
    return res


def _unique_labels(movements: Sequence[Movement]) -> list[str]:
    labels = [m.label for m in movements]
    return [lab if labels.count(lab) == 1 else f"{m.from_lane}>{m.to_lane}" for lab, m in zip(labels, movements)]


# ---------------------------------------------------------------------------
# Safety: the lag two bodies need, and what a model guarantees
# ---------------------------------------------------------------------------

_Segment = tuple[Point, Point, float, float]  # end points and their lane positions


def _reach_segments(m: Movement, reach: float) -> list[_Segment]:
    """The centre line from ``reach`` m before the stop line to ``reach`` m past the path."""
    pts, ss = m.shape, m.shape_s or _stations(m.shape)
    back = m.position(-reach)
    ahead = m.position(ss[-1] + reach)
    segs: list[_Segment] = [(back, pts[0], -reach, ss[0])]
    segs += [(pts[k], pts[k + 1], ss[k], ss[k + 1]) for k in range(len(pts) - 1) if ss[k + 1] - ss[k] > _EPS]
    segs.append((pts[-1], ahead, ss[-1], ss[-1] + reach))
    return segs


def _roots(u: Point, c: Point, r2: float) -> list[float]:
    """The t where |c - t u|^2 = r2."""
    a = u[0] * u[0] + u[1] * u[1]
    b = -2.0 * (c[0] * u[0] + c[1] * u[1])
    k = c[0] * c[0] + c[1] * c[1] - r2
    disc = b * b - 4 * a * k
    if a < _EPS or disc < 0:
        return []
    q = math.sqrt(disc)
    return [(-b - q) / (2 * a), (-b + q) / (2 * a)]


def _delta_range(a: _Segment, b: _Segment, width: float) -> tuple[float, float] | None:
    """Smallest and largest ``s_a - s_b`` over points of the two segments less than ``width`` apart.

    The points within reach form a convex set (an ellipse or strip cut by the box of
    the two parameters), so the extremes of the linear ``s_a - s_b`` are among the
    box corners inside it, the box edges' intersections with its boundary and the
    ellipse's own extremes.
    """
    (pa, qa, sa0, sa1), (pb, qb, sb0, sb1) = a, b
    if (
        min(pa[0], qa[0]) - width > max(pb[0], qb[0])
        or min(pb[0], qb[0]) - width > max(pa[0], qa[0])
        or min(pa[1], qa[1]) - width > max(pb[1], qb[1])
        or min(pb[1], qb[1]) - width > max(pa[1], qa[1])
    ):
        return None
    la, lb = sa1 - sa0, sb1 - sb0
    ua = ((qa[0] - pa[0]) / la, (qa[1] - pa[1]) / la)
    ub = ((qb[0] - pb[0]) / lb, (qb[1] - pb[1]) / lb)
    d = (pa[0] - pb[0], pa[1] - pb[1])  # D(x, y) = d + x ua - y ub, x in [0, la], y in [0, lb]
    w2 = width * width
    tol = 1e-9
    found: list[tuple[float, float]] = []
    for x in (0.0, la):
        for y in (0.0, lb):
            dx, dy = d[0] + x * ua[0] - y * ub[0], d[1] + x * ua[1] - y * ub[1]
            if dx * dx + dy * dy <= w2:
                found.append((x, y))
        c = (d[0] + x * ua[0], d[1] + x * ua[1])
        found += [(x, y) for y in _roots(ub, c, w2) if -tol <= y <= lb + tol]
    for y in (0.0, lb):
        c = (d[0] - y * ub[0], d[1] - y * ub[1])
        found += [(x, y) for x in _roots((-ua[0], -ua[1]), c, w2) if -tol <= x <= la + tol]
    det = ub[0] * ua[1] - ua[0] * ub[1]  # of J = [ua, -ub]
    if abs(det) > _EPS:
        g = ((ua[1] - ub[1]) / det, (ub[0] - ua[0]) / det)  # J^-T (1, -1)
        n = math.hypot(*g)
        for sign in (1.0, -1.0):
            yx, yy = sign * width * g[0] / n - d[0], sign * width * g[1] / n - d[1]
            x = (-ub[1] * yx + ub[0] * yy) / det
            y = (-ua[1] * yx + ua[0] * yy) / det
            if -tol <= x <= la + tol and -tol <= y <= lb + tol:
                found.append((x, y))
    if not found:
        return None
    deltas = [(sa0 + x) - (sb0 + y) for x, y in found]
    return min(deltas), max(deltas)


def _lag_needs(
    movements: Sequence[Movement], *, width: float, length: float, min_gap: float
) -> dict[tuple[int, int], float]:
    """``need[i, j]``: how far (m) i must be ahead of j when both cross at the same speed.

    A body covers the centre line from ``length`` behind its front to ``min_gap`` in
    front of it (straight on along the lanes before and after the junction). With
    both at one speed, j trails i by a fixed lag ``λ`` (m); the bodies come within
    ``width`` exactly when ``|s_i - s_j - λ| <= length + min_gap`` for two centre-line
    points ``s_i``, ``s_j`` less than ``width`` apart, so ``λ`` must exceed the largest
    ``s_i - s_j`` of such points plus ``length + min_gap``. Pairs that never come
    close are left out.
    """
    reach = length + min_gap
    segs = [_reach_segments(m, reach) for m in movements]
    need: dict[tuple[int, int], float] = {}
    for i in range(len(movements)):
        for j in range(i + 1, len(movements)):
            lo, hi = math.inf, -math.inf
            for a in segs[i]:
                for b in segs[j]:
                    r = _delta_range(a, b, width)
                    if r is not None:
                        lo, hi = min(lo, r[0]), max(hi, r[1])
            if hi > -math.inf:
                need[i, j] = hi + reach
                need[j, i] = reach - lo
    return need


def _guaranteed(movements: Sequence[Movement], uses: Sequence[Mapping[int, float]], i: int, j: int) -> float:
    """The lag beyond the headway distance ``Δt·v_c`` that the resources keep between i leading and j.

    The scheduler keeps j's use of every shared resource ``Δt`` after i's, so j trails
    i by at least ``Δt·v_c + max(o_i - o_j)``; CAVs on one lane also keep their rear
    headway at the stop line (a shared point at offset 0). ``-inf``: nothing keeps them apart.
    """
    ui, uj = uses[i], uses[j]
    best = 0.0 if movements[i].from_lane == movements[j].from_lane else -math.inf
    for r, s in ui.items():
        if r in uj:
            best = max(best, s - uj[r])
    return best


def _min_headway(
    movements: Sequence[Movement], uses: Sequence[Mapping[int, float]], need: Mapping[tuple[int, int], float]
) -> float:
    """The smallest headway distance ``Δt·v_c`` (m) at which the model keeps every pair of bodies apart."""
    worst = 0.0
    for (i, j), n in need.items():
        worst = max(worst, n - _guaranteed(movements, uses, i, j))
    return worst


def _secure(
    res: _Resources, need: Mapping[tuple[int, int], float], target: float, points: Sequence[_GeoPoint] = ()
) -> str | None:
    """Add resources until every pair of bodies stays apart at headway distances >= ``target``.

    First, for every pair that is not safe yet, the pair's own geometric conflict
    points (``points``: merge, crossing, near miss; the subzone model starts with none
    of them). Then, for an ordered pair (i ahead of j) that still needs more, a
    ``clear:i>j`` resource whose offsets differ by exactly the missing lag. Returns
    None, or why the model cannot be made safe.
    """
    movements = res.movements
    labels = _unique_labels(movements)

    def short(i: int, j: int) -> float:
        return need[i, j] - _guaranteed(movements, res.uses, i, j) - target

    for i, j, name, sa, sb in points:
        if (i, j) in need and max(short(i, j), short(j, i)) > 0:
            res.use(name, i, sa)
            res.use(name, j, sb)
    for i, j in sorted(need):
        if short(i, j) <= 0:
            continue
        gap = need[i, j] - target + _SAFETY_MARGIN  # the offsets' difference o_i - o_j
        lo = max(0.0, gap)
        hi = min(movements[i].path_length, movements[j].path_length + gap)
        if hi < lo:
            return (
                f"{labels[i]} must be {need[i, j]:.1f} m ahead of {labels[j]}, which no resource on their "
                f"paths ({movements[i].path_length:.1f} m, {movements[j].path_length:.1f} m) can keep "
                f"at headway distances of {target:g} m"
            )
        name = f"clear:{labels[i]}>{labels[j]}"
        res.use(name, i, hi)
        res.use(name, j, hi - gap)
    return None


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
            f"(needs >= 3 incoming edges and car connections); usable junctions: {known}"
        )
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
    in front) at headway distances ``Δt·v_c >= safe_headway_m`` (module doc); one
    that cannot be is listed in ``refused``. ``safe_headway_m=math.inf`` gives the
    bare models (the paper's four quadrants, the geometric points) with nothing added. Raises NetworkError when the file
    cannot be read or has no usable junction.
    """
    import sumolib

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
    paths: list[_Path] = []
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
                    _heading(c.getFromLane().getShape(), end=True),
                    _heading(c.getToLane().getShape(), end=False),
                ),
            )
        )
        paths.append(path)

    points = _geometry_points(movements, paths, vehicle_width)
    need = _lag_needs(movements, width=vehicle_width, length=vehicle_length, min_gap=min_gap)
    built: dict[str, tuple[_Resources, Sequence[_GeoPoint]]] = {}
    if len(approaches) == 4 and use_compass:
        sub = _subzone_model(movements, paths, node.getCoord())
        if sub is not None:
            built["subzones"] = (sub, points)  # the quadrants, plus the points of pairs they do not keep apart
    built["geometry"] = (_geometry_model(movements, points), ())
    conflicts: dict[str, ConflictModel] = {}
    refused: dict[str, str] = {}
    for name, (res, extra) in built.items():
        reason = _secure(res, need, safe_headway_m, extra)
        if reason is None:
            headway = _min_headway(movements, res.uses, need)
            if headway > safe_headway_m + 1e-6:  # pragma: no cover - _secure guarantees it
                reason = f"needs headway distances of {headway:.1f} m"
        if reason is None:
            conflicts[name] = res.finish(name, round(_min_headway(movements, res.uses, need), 3))
        else:
            refused[name] = reason
    return IntersectionModel(
        junction_id=jid,
        approaches=approaches,
        movements=tuple(movements),
        conflicts=MappingProxyType(conflicts),
        refused=MappingProxyType(refused),
    )


def check_approach_names(model: IntersectionModel, given: dict, *, field: str) -> dict:
    """`given` (values by approach name) after checking every name is an approach here."""
    names = {a.name for a in model.approaches}
    unknown = sorted(set(given) - names)
    if unknown:
        from cavsumo.errors import ConfigError

        raise ConfigError(
            f"{field}: no approach {unknown[0]!r} at this junction (approaches: {', '.join(sorted(names))})"
        )
    return given
