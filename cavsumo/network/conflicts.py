"""The conflict models: the resources each movement uses, and where it reaches them.

``build_conflict_models`` builds, from the movements' centre lines (read by ``reader``),
every model that applies to a junction and makes it safe, or refuses it. Two conflict
models share one interface (docs/model.md "Movements and conflict resources"):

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

from cavsumo.network.geometry import (
    EPS,
    SAME_POINT,
    Point,
    Polyline,
    Segment,
    closest_approach,
    crossings,
    delta_range,
    quadrant_entries,
    stations,
)
from cavsumo.network.model import (
    MIN_GAP,
    QUADRANTS,
    SAFE_HEADWAY_M,
    VEHICLE_LENGTH,
    VEHICLE_WIDTH,
    ConflictModel,
    Movement,
)

__all__ = ["build_conflict_models"]

_SUBZONE_COUNT = {"straight": 2, "left": 3, "right": 1}
_SAFETY_MARGIN = 0.1  # m; added to every lag a ``clear`` resource keeps


def build_conflict_models(
    movements: Sequence[Movement],
    paths: Sequence[Polyline],
    centre: Point | None,
    *,
    vehicle_width: float = VEHICLE_WIDTH,
    vehicle_length: float = VEHICLE_LENGTH,
    min_gap: float = MIN_GAP,
    safe_headway_m: float = SAFE_HEADWAY_M,
) -> tuple[dict[str, ConflictModel], dict[str, str]]:
    """Every conflict model that applies to the junction, made safe (module doc), by name; and the refused ones.

    ``paths`` are the movements' centre lines. ``centre`` is the junction centre the
    ``subzones`` quadrants are drawn around; None where they cannot apply (not four
    approaches named by distinct compass sides). Returns ``(conflicts, refused)``:
    the models made safe for bodies of ``vehicle_length`` x ``vehicle_width`` (plus
    ``min_gap`` in front) at headway distances ``Δt·v_c >= safe_headway_m``, and the
    reason for each model that cannot be.
    """
    points = _geometry_points(movements, paths, vehicle_width)
    need = _lag_needs(movements, width=vehicle_width, length=vehicle_length, min_gap=min_gap)
    built: dict[str, tuple[_Resources, Sequence[_GeoPoint]]] = {}
    if centre is not None:
        sub = _subzone_model(movements, paths, centre)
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
    return conflicts, refused


# ---------------------------------------------------------------------------
# A model being built: resource names and offsets
# ---------------------------------------------------------------------------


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
# The two models
# ---------------------------------------------------------------------------

_GeoPoint = tuple[int, int, str, float, float]  # movements i < j, resource name, offset on i, on j


def _geometry_points(movements: Sequence[Movement], paths: Sequence[Polyline], vehicle_width: float) -> list[_GeoPoint]:
    """Every crossing, merge and near-miss point of two movements from different lanes."""
    labels = _unique_labels(movements)
    points: list[_GeoPoint] = []
    for i, a in enumerate(movements):
        for j in range(i + 1, len(movements)):
            b = movements[j]
            if a.from_lane == b.from_lane:
                continue  # diverging: ordered by the same-lane headway
            merge = a.to_lane == b.to_lane
            hits = crossings(paths[i], paths[j])
            if merge:  # the shared end point is the merge point, not a crossing
                hits = [
                    c for c in hits if not (a.path_length - c[0] < SAME_POINT and b.path_length - c[1] < SAME_POINT)
                ]
                points.append((i, j, f"merge:{a.to_lane}", a.path_length, b.path_length))
            for k, (sa, sb, _point) in enumerate(hits):
                name = f"cross:{labels[i]}|{labels[j]}" + (f"#{k + 1}" if len(hits) > 1 else "")
                points.append((i, j, name, sa, sb))
            if not merge and not hits:
                d, sa, sb = closest_approach(paths[i], paths[j])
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


def _subzone_model(movements: Sequence[Movement], paths: Sequence[Polyline], centre: Point) -> _Resources | None:
    """The paper's ``subzones`` quadrants, or None where they do not apply.

    A movement uses the quadrants (QUADRANTS) its centre line passes through; the
    offset is where it enters each (0 for the first). None unless every movement
    passes 2 (straight), 3 (left) or 1 (right) quadrants, i.e. unless the
    junction is a right-hand four-arm cross like the paper's.
    """
    res = _Resources(movements, QUADRANTS)
    for m, (mv, path) in enumerate(zip(movements, paths)):
        entries = quadrant_entries(path, centre)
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


def _reach_segments(m: Movement, reach: float) -> list[Segment]:
    """The centre line from ``reach`` m before the stop line to ``reach`` m past the path."""
    pts, ss = m.shape, m.shape_s or stations(m.shape)
    back = m.position(-reach)
    ahead = m.position(ss[-1] + reach)
    segs: list[Segment] = [(back, pts[0], -reach, ss[0])]
    segs += [(pts[k], pts[k + 1], ss[k], ss[k + 1]) for k in range(len(pts) - 1) if ss[k + 1] - ss[k] > EPS]
    segs.append((pts[-1], ahead, ss[-1], ss[-1] + reach))
    return segs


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
                    r = delta_range(a, b, width)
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
