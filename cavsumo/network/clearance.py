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


def _stretches(close: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, end] of the runs of True in `close`."""
    runs, start = [], None
    for k, c in enumerate(close):
        if c and start is None:
            start = k
        elif not c and start is not None:
            runs.append((start, k - 1))
            start = None
    if start is not None:
        runs.append((start, len(close) - 1))
    return runs


def _conflicts(mi: Movement, mj: Movement, *, length: float, width: float) -> list[tuple[float, float, float, float]]:
    """(a_i, b_i, a_j, b_j) of every conflict stretch of the pair."""
    pi, pj = _extended(mi, length), _extended(mj, length)
    si, _ = _resample(pi)
    sj, _ = _resample(pj)
    di = _distance_to(si, pj)
    dj = _distance_to(sj, pi)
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
    for x, mi in enumerate(moves):
        for mj in moves[x + 1 :]:
            if mi.from_lane == mj.from_lane:
                continue  # one lane: ordered by the rear-end headway
            vi, vj = speeds[mi.index], speeds[mj.index]
            if mi.to_lane == mj.to_lane:
                need[mi.index] = max(need[mi.index], (length + min_gap) / vi)
                need[mj.index] = max(need[mj.index], (length + min_gap) / vj)
                continue
            for ai, bi, aj, bj in _conflicts(mi, mj, length=length, width=width):
                need[mi.index] = max(need[mi.index], (bi + length + min_gap) / vi + aj / vj)
                need[mj.index] = max(need[mj.index], (bj + length + min_gap) / vj + ai / vi)
    return {k: (v if math.isfinite(v) else 0.0) for k, v in need.items()}
