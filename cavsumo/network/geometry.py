"""Plane geometry on points and polylines: the small exact helpers the conflict models are built from.

Pure functions (no SUMO, no cavsumo types): centre lines as ``Polyline`` (points with
their lane positions ``s``), where two of them cross or come closest, the quadrants a
line passes through, and the range of ``s_a - s_b`` over points of two segments closer
than a width. Own code rather than a geometry library: the inputs are small and the
tolerances need exact control.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "EPS",
    "SAME_POINT",
    "Point",
    "Polyline",
    "Segment",
    "closest_approach",
    "crossings",
    "delta_range",
    "heading",
    "quadrant_entries",
    "reach_within",
    "stations",
]

EPS = 1e-9
SAME_POINT = 0.05  # m; closer than this counts as the same point

Point = tuple[float, float]
Segment = tuple[Point, Point, float, float]  # end points and their lane positions


@dataclass(frozen=True)
class Polyline:
    """A centre line with the lane position ``s`` at each of its points."""

    pts: tuple[Point, ...]
    s: tuple[float, ...]

    def segments(self):
        for k in range(len(self.pts) - 1):
            yield self.pts[k], self.pts[k + 1], self.s[k], self.s[k + 1]


def stations(pts: Sequence[Point]) -> tuple[float, ...]:
    """Cumulative geometric distance along a polyline."""
    out = [0.0]
    for p, q in zip(pts, pts[1:]):
        out.append(out[-1] + math.dist(p, q))
    return tuple(out)


def heading(shape, *, end: bool) -> Point:
    """Unit direction of a lane shape at its end (``end``) or at its start."""
    (ax, ay), (bx, by) = (shape[-2], shape[-1]) if end else (shape[0], shape[1])
    n = math.hypot(bx - ax, by - ay)
    return (round((bx - ax) / n, 9), round((by - ay) / n, 9)) if n > EPS else (0.0, 0.0)


def _segment_intersection(p1: Point, p2: Point, q1: Point, q2: Point) -> tuple[float, float] | None:
    """Parameters (t, u) in [0, 1]² where segments p1p2 and q1q2 cross, or None."""
    rx, ry = p2[0] - p1[0], p2[1] - p1[1]
    sx, sy = q2[0] - q1[0], q2[1] - q1[1]
    den = rx * sy - ry * sx
    if abs(den) < EPS:
        return None  # parallel (collinear overlaps are left to the closest-approach rule)
    wx, wy = q1[0] - p1[0], q1[1] - p1[1]
    t = (wx * sy - wy * sx) / den
    u = (wx * ry - wy * rx) / den
    if -EPS <= t <= 1 + EPS and -EPS <= u <= 1 + EPS:
        return min(max(t, 0.0), 1.0), min(max(u, 0.0), 1.0)
    return None


def _project(p: Point, a: Point, b: Point) -> tuple[float, float]:
    """(parameter along ab of the point nearest to p, distance)."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    n2 = dx * dx + dy * dy
    t = 0.0 if n2 < EPS else min(max(((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / n2, 0.0), 1.0)
    return t, math.dist(p, (a[0] + t * dx, a[1] + t * dy))


def crossings(a: Polyline, b: Polyline) -> list[tuple[float, float, Point]]:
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
            if all(math.dist(point, f[2]) > SAME_POINT for f in found):
                found.append((sa, sb, point))
    return sorted(found)


def closest_approach(a: Polyline, b: Polyline) -> tuple[float, float, float]:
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


def reach_within(a: Polyline, b: Polyline, width: float, *, step: float = 0.1) -> float:
    """The largest ``s`` on ``a`` whose point is closer than ``width`` to ``b`` (-inf: none), from
    points of ``a`` at most ``step`` apart: how far two lanes that part still overlap."""
    last = -math.inf
    for p, q, s0, s1 in a.segments():
        n = max(1, math.ceil((s1 - s0) / step))
        for k in range(n + 1):
            f = k / n
            point = (p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1]))
            if any(_project(point, q1, q2)[1] < width for q1, q2, _, _ in b.segments()):
                last = max(last, s0 + f * (s1 - s0))
    return last


def _quadrant(p: Point, centre: Point) -> int:
    east, north = p[0] >= centre[0], p[1] >= centre[1]
    return {(True, True): 0, (False, True): 1, (False, False): 2, (True, False): 3}[(east, north)]


def quadrant_entries(path: Polyline, centre: Point) -> list[tuple[int, float]]:
    """Quadrants the line passes through, in order, with the s where it enters each.

    Each segment is split where it crosses x = cx or y = cy and every piece is
    classified by its midpoint, so a line touching an axis does not count.
    """
    entries: list[tuple[int, float]] = []
    for p1, p2, s1, s2 in path.segments():
        cuts = {0.0, 1.0}
        for axis in (0, 1):
            d = p2[axis] - p1[axis]
            if abs(d) > EPS:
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


def _roots(u: Point, c: Point, r2: float) -> list[float]:
    """The t where |c - t u|^2 = r2."""
    a = u[0] * u[0] + u[1] * u[1]
    b = -2.0 * (c[0] * u[0] + c[1] * u[1])
    k = c[0] * c[0] + c[1] * c[1] - r2
    disc = b * b - 4 * a * k
    if a < EPS or disc < 0:
        return []
    q = math.sqrt(disc)
    return [(-b - q) / (2 * a), (-b + q) / (2 * a)]


def delta_range(a: Segment, b: Segment, width: float) -> tuple[float, float] | None:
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
    if abs(det) > EPS:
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
