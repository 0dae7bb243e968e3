"""How long a CAV blocks a conflict point with its body: the least lateral headway that is safe.

A time headway Δt between two CAVs passing the same conflict point keeps them apart only
if Δt covers the time the leader's body needs to clear the foe's path. That time grows
with the vehicle length and the crossing angle and shrinks with the speed: at 15 m/s the
default 1.5 s is ample, at the 5.6 m/s of an urban junction it is not (two 5 m cars
crossing at a shallow angle touched with a 1.5 s headway).

For two movements i, j from different lanes whose centre lines come closer than a vehicle
width, the *conflict stretch* of i is the part of its path (extended by a car length
before the stop line and after the junction) that is that close to j's centre line; it
runs from ``a_i`` metres before the closest point to ``b_i`` metres after it. With i
first, j may reach the point no sooner than ``(b_i + length + min_gap) / v_i + a_j / v_j``
after i: i's rear has left its stretch by the min gap before j's front enters its own.
Movements into the same outgoing lane merge: there j only has to stay a car length plus
the min gap behind, ``(length + min_gap) / v_i``.

`needed_clearance` gives, per movement, the largest such time over every foe; the
simulation layer keeps each CAV's lateral headway at least that long, under any conflict
model.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from cavsumo.network.model import VEHICLE_WIDTH, IntersectionModel, Movement

SAMPLE_M = 0.1  # spacing of the points a path is checked at


def _extended(movement: Movement, extra: float) -> np.ndarray:
    """The centre line with straight extensions of `extra` metres at both ends, along the
    incoming and outgoing lanes (SUMO's first and last internal-lane segments of a turn
    are not aligned with them)."""
    pts = np.asarray(movement.shape, dtype=float)
    if len(pts) < 2:
        return pts
    if movement.headings is not None:
        d0, d1 = np.asarray(movement.headings[0], dtype=float), np.asarray(movement.headings[1], dtype=float)
    else:
        d0, d1 = pts[1] - pts[0], pts[-1] - pts[-2]
    n0, n1 = np.linalg.norm(d0), np.linalg.norm(d1)
    head = pts[0] - d0 / n0 * extra if n0 > 0 else pts[0]
    tail = pts[-1] + d1 / n1 * extra if n1 > 0 else pts[-1]
    return np.vstack([head, pts, tail])


def _resample(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points every SAMPLE_M metres along a polyline, with their arc length."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    grid = np.arange(0.0, s[-1] + 1e-9, SAMPLE_M)
    return np.column_stack([np.interp(grid, s, pts[:, 0]), np.interp(grid, s, pts[:, 1])]), grid


def _distance_to(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of every point to the polyline."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    n2 = np.maximum((ab * ab).sum(axis=1), 1e-12)
    ap = points[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab[None]).sum(axis=2) / n2[None], 0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - near, axis=2).min(axis=1)


def _distance_within(points: np.ndarray, poly: np.ndarray, width: float) -> np.ndarray:
    """`_distance_to` for the points within `width` of the polyline's bounding box, inf for the
    rest (farther than `width` from it: they cannot be close, and most of a path is not)."""
    lo, hi = poly.min(axis=0) - width, poly.max(axis=0) + width
    inside = np.all((points >= lo) & (points <= hi), axis=1)
    out = np.full(len(points), np.inf)
    if inside.any():
        out[inside] = _distance_to(points[inside], poly)
    return out


def _stretches(close: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, end] of the runs of True in `close`."""
    edges = np.flatnonzero(np.diff(np.concatenate([[False], close, [False]]).astype(np.int8)))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]


def _sampled(movement: Movement, length: float) -> tuple[np.ndarray, np.ndarray]:
    """A movement's centre line extended by `length` at both ends, and its points every SAMPLE_M."""
    poly = _extended(movement, length)
    return poly, _resample(poly)[0]


def _conflicts(
    i: tuple[np.ndarray, np.ndarray], j: tuple[np.ndarray, np.ndarray], *, width: float
) -> list[tuple[float, float, float, float]]:
    """(a_i, b_i, a_j, b_j) of every conflict stretch of two movements, each given as `_sampled`."""
    (pi, si), (pj, sj) = i, j
    di = _distance_within(si, pj, width)
    dj = _distance_within(sj, pi, width)
    out = []
    runs_j = _stretches(dj < width)
    for i0, i1 in _stretches(di < width):
        ki = i0 + int(np.argmin(di[i0 : i1 + 1]))
        point = si[ki]
        # the stretch of j that holds the point closest to i's closest point
        best = None
        for j0, j1 in runs_j:
            kj = j0 + int(np.argmin(np.linalg.norm(sj[j0 : j1 + 1] - point, axis=1)))
            dist = float(np.linalg.norm(sj[kj] - point))
            if best is None or dist < best[0]:
                best = (dist, j0, j1, kj)
        if best is None:
            continue
        _, j0, j1, kj = best
        out.append(((ki - i0) * SAMPLE_M, (i1 - ki) * SAMPLE_M, (kj - j0) * SAMPLE_M, (j1 - kj) * SAMPLE_M))
    return out


def needed_clearance(
    model: IntersectionModel,
    *,
    speeds: Mapping[int, float],
    length: float,
    min_gap: float,
    width: float = VEHICLE_WIDTH,
) -> dict[int, float]:
    """Per movement index: the least time (s) a foe must wait after it at a shared conflict point
    (module doc); 0 for a movement without foes. `speeds` is each movement's crossing speed."""
    need = {m.index: 0.0 for m in model.movements}
    moves = model.movements
    sampled = {m.index: _sampled(m, length) for m in moves}  # once per movement, not per pair
    for x, mi in enumerate(moves):
        for mj in moves[x + 1 :]:
            if mi.from_lane == mj.from_lane:
                continue  # one lane: ordered by the rear-end headway
            vi, vj = speeds[mi.index], speeds[mj.index]
            if mi.to_lane == mj.to_lane:
                need[mi.index] = max(need[mi.index], (length + min_gap) / vi)
                need[mj.index] = max(need[mj.index], (length + min_gap) / vj)
                continue
            for ai, bi, aj, bj in _conflicts(sampled[mi.index], sampled[mj.index], width=width):
                need[mi.index] = max(need[mi.index], (bi + length + min_gap) / vi + aj / vj)
                need[mj.index] = max(need[mj.index], (bj + length + min_gap) / vj + ai / vi)
    return {k: (v if math.isfinite(v) else 0.0) for k, v in need.items()}
