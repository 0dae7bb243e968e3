"""The ways through every junction of a network, and where a body on one blocks another.

The junction guard (cavsumo/sim/junction_guard.py) keeps vehicles that SUMO drives out of a
junction while a vehicle standing or creeping inside it covers their way. It needs, for every
junction it watches, SUMO's paths through it (the internal lanes of one connection, from an
incoming lane to an outgoing one), the stretches of each path where a body on it touches
another path, and the lanes from which vehicles reach each path (docs/networks.md, "Vehicles
SUMO drives"). Built once per run from sumolib's reading of the network with its internal
lanes; no SUMO running.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from cavsumo.network.clearance import _stretches

PASSENGER = "passenger"
SAMPLE_M = 0.25  # spacing of the points paths are compared at
PIECE_M = 1.0  # a blocked stretch is cut into pieces this long, each with where it blocks the other path


@dataclass(frozen=True)
class Path:
    """One connection through a junction: its internal lanes in order, each with its offset
    along the path, from `from_lane` (normal) to `to_lane` (normal). `key` is its first
    internal lane (what SUMO's getNextLinks names as a vehicle's next way through)."""

    junction: str
    from_lane: str
    to_lane: str
    lanes: tuple[str, ...]
    offsets: tuple[float, ...]
    length: float
    shape: tuple[tuple[float, float], ...]

    @property
    def key(self) -> str:
        return self.lanes[0]


@dataclass(frozen=True)
class Block:
    """A vehicle whose body covers [lo, hi] along path `on` blocks path `way`, from `way_lo`
    metres along it (the first point of `way` that close to `on`)."""

    on: str
    lo: float
    hi: float
    way: str
    way_lo: float


def _chain(net, lane) -> tuple[list, object | None]:
    """The internal lanes a connection runs on from `lane` (its first internal lane) to the
    normal lane it ends at."""
    lanes = [lane]
    while True:
        outs = lane.getOutgoing()
        if not outs:
            return lanes, None
        nxt = outs[0]
        via = nxt.getViaLaneID()
        if via:
            lane = net.getLane(via)
        elif nxt.getToLane().getEdge().getFunction() == "internal":
            lane = nxt.getToLane()
        else:
            return lanes, nxt.getToLane()
        lanes.append(lane)


def junction_paths(net) -> dict[str, list[Path]]:
    """Per junction id: the paths of its car connections (sumolib Net read with internal lanes)."""
    out: dict[str, list[Path]] = {}
    for node in net.getNodes():
        paths = []
        for edge in node.getIncoming():
            if edge.getFunction() == "internal":
                continue
            for lane in edge.getLanes():
                if not lane.allows(PASSENGER):
                    continue
                for conn in lane.getOutgoing():
                    via = conn.getViaLaneID()
                    if not via or not conn.getToLane().allows(PASSENGER):
                        continue
                    lanes, end = _chain(net, net.getLane(via))
                    if end is None:
                        continue
                    offsets, shape, s = [], [], 0.0
                    for internal in lanes:
                        offsets.append(s)
                        s += internal.getLength()
                        pts = [tuple(p) for p in internal.getShape()]
                        shape += pts if not shape or pts[0] != shape[-1] else pts[1:]
                    paths.append(
                        Path(
                            junction=node.getID(),
                            from_lane=lane.getID(),
                            to_lane=end.getID(),
                            lanes=tuple(internal.getID() for internal in lanes),
                            offsets=tuple(offsets),
                            length=s,
                            shape=tuple(shape),
                        )
                    )
        if paths:
            out[node.getID()] = paths
    return out


def _resampled(pts: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every SAMPLE_M along a polyline, and their stations in SUMO's lane length."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    grid = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / SAMPLE_M)) + 1, 2))
    points = np.column_stack([np.interp(grid, s, pts[:, 0]), np.interp(grid, s, pts[:, 1])])
    return points, grid * (length / s[-1] if s[-1] > 0 else 1.0)


def _sides(points: np.ndarray, half: float) -> tuple[np.ndarray, np.ndarray]:
    """The two sides of a body of half width `half` centred on the sampled line."""
    d = np.gradient(points, axis=0)
    n = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / n
    return points + half * normal, points - half * normal


def _nearest(points: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Each point's distance to the nearest of `other`."""
    return np.sqrt(((points[:, None, :] - other[None, :, :]) ** 2).sum(axis=2)).min(axis=1)


def _pair_numpy(q_pts, q_left, q_right, p_pts, lo, hi, reach, side_reach, touch) -> tuple[np.ndarray, np.ndarray]:
    """Which points of path q are close to path p: a body centred there (its centre line or a side)
    is nearer than `reach` to p's centre line (a side looked at only where the centre is nearer
    than `side_reach`; q's points outside p's box [lo, hi] are not); and for each close point the
    first point of p whose centre is nearer than `touch` (0 if none). The reference of the
    compiled `cavsumo.network.kernels.pair`."""
    close = np.zeros(len(q_pts), dtype=bool)
    first = np.zeros(len(q_pts), dtype=np.int64)
    inside = np.flatnonzero(np.all((q_pts >= lo) & (q_pts <= hi), axis=1))
    if not len(inside):
        return close, first  # farther apart than two bodies
    near = np.full(len(q_pts), np.inf)
    near[inside] = _nearest(q_pts[inside], p_pts)
    sides = np.flatnonzero(near < side_reach)
    if not len(sides):
        return close, first
    near[sides] = np.minimum.reduce([near[sides], _nearest(q_left[sides], p_pts), _nearest(q_right[sides], p_pts)])
    close = near < reach
    cols = np.flatnonzero(close)
    hit = np.sqrt(((p_pts[:, None, :] - q_pts[cols][None, :, :]) ** 2).sum(axis=2)) < touch
    first[cols] = np.where(hit.any(axis=0), hit.argmax(axis=0), 0)
    return close, first


def _sampled_paths(paths: list[Path], *, half_width: float) -> dict[str, tuple[np.ndarray, ...]]:
    """Per path key: its points every SAMPLE_M, their stations, and its body's two sides."""
    sampled = {}
    for p in paths:
        pts = np.asarray(p.shape, dtype=float)
        if len(pts) < 2:
            continue
        points, stations = _resampled(pts, p.length)
        sampled[p.key] = (points, stations, *_sides(points, half_width))
    return sampled


def blocks(paths: list[Path], *, half_width: float, margin: float, compiled: bool = True) -> list[Block]:
    """Every piece (PIECE_M long) of one path of a junction where a body on it (its centre line
    and both sides) comes closer than `half_width + margin` to another path's centre line: there
    it is in the way of a vehicle on that path, from the first point of that path whose centre
    is within two half widths and the margin of the piece. Points are SAMPLE_M apart, and half
    of that is added to both distances. `compiled`: the pairs compared by
    `cavsumo.network.kernels.pair`, else by its reference `_pair_numpy` (the same blocks)."""
    if compiled:
        from cavsumo.network import kernels

        kernels.warm()
        pair = kernels.pair
    else:
        pair = _pair_numpy
    sampled = _sampled_paths(paths, half_width=half_width)
    reach, touch = half_width + margin + SAMPLE_M / 2, 2 * half_width + margin + SAMPLE_M / 2
    side_reach = reach + half_width  # a side is at most a half width nearer
    per_piece = max(int(round(PIECE_M / SAMPLE_M)), 1)
    box = {k: (v[0].min(axis=0) - touch, v[0].max(axis=0) + touch) for k, v in sampled.items()}
    out = []
    for q in paths:
        if q.key not in sampled:
            continue
        q_pts, q_s, q_left, q_right = sampled[q.key]
        for p in paths:
            if p.key == q.key or p.key not in sampled:
                continue
            lo, hi = box[p.key]
            p_pts, p_s = sampled[p.key][:2]
            close, first = pair(q_pts, q_left, q_right, p_pts, lo, hi, reach, side_reach, touch)
            if not close.any():
                continue
            for i0, i1 in _stretches(close):
                for a in range(i0, i1 + 1, per_piece):
                    b = min(a + per_piece - 1, i1)
                    k = int(first[a : b + 1].min())
                    out.append(
                        Block(on=q.key, lo=float(q_s[a]), hi=float(q_s[b]) + SAMPLE_M, way=p.key, way_lo=float(p_s[k]))
                    )
    return out


def predecessors(all_paths: Iterable[Path]) -> dict[str, list[str]]:
    """Per lane (normal or internal): the lanes vehicles enter it from."""
    before: dict[str, list[str]] = defaultdict(list)
    for p in all_paths:
        seq = (p.from_lane, *p.lanes, p.to_lane)
        for a, b in zip(seq, seq[1:]):
            before[b].append(a)
    return before
