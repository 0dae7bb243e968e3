"""numba-compiled inner loop of cavsumo.network.junction_paths.blocks: where a body on one path
of a junction comes close to another path.

The junction guard compares every pair of paths of every junction it watches, at points 0.25 m
apart: on a city's map (the DRT town, 269 junctions) numpy's pairwise distance arrays took
3.7 s of each run's setup. This loop does the same arithmetic in the same order as the numpy
reference beside it (`junction_paths._pair_numpy`), point by point and without the arrays, so
its results are the reference's exactly (tests/test_junction_guard.py).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cavsumo.scheduling.compiled import warm_up


@numba.njit(cache=True, nogil=True)
def _nearest(x, y, other):
    """The distance from (x, y) to the nearest point of `other`."""
    best = math.inf
    for j in range(other.shape[0]):
        dx = x - other[j, 0]
        dy = y - other[j, 1]
        d = dx * dx + dy * dy
        if d < best:
            best = d
    return math.sqrt(best)


@numba.njit(cache=True, nogil=True)
def pair(q_pts, q_left, q_right, p_pts, lo, hi, reach, side_reach, touch):
    """(close, first) for path q against path p (`_pair_numpy`)."""
    n = q_pts.shape[0]
    close = np.zeros(n, np.bool_)
    first = np.zeros(n, np.int64)
    for i in range(n):
        x, y = q_pts[i, 0], q_pts[i, 1]
        if not (x >= lo[0] and y >= lo[1] and x <= hi[0] and y <= hi[1]):
            continue
        near = _nearest(x, y, p_pts)
        if near < side_reach:
            left = _nearest(q_left[i, 0], q_left[i, 1], p_pts)
            right = _nearest(q_right[i, 0], q_right[i, 1], p_pts)
            near = min(near, left, right)
        if near < reach:
            close[i] = True
            for k in range(p_pts.shape[0]):
                dx = p_pts[k, 0] - x
                dy = p_pts[k, 1] - y
                if math.sqrt(dx * dx + dy * dy) < touch:
                    first[i] = k
                    break
    return close, first


def _compile_all() -> None:
    pts = np.array([[0.0, 0.0], [1.0, 0.0]])
    pair(pts, pts, pts, pts, np.array([-1.0, -1.0]), np.array([2.0, 2.0]), 1.0, 2.0, 2.0)


def warm() -> float:
    """Compile (or load from numba's cache) the kernel of this module; seconds spent now."""
    return warm_up("network", _compile_all)
