"""The last line of defence for the vehicles SUMO drives: no entering a junction over a body.

In a network run the vehicles cavsumo does not drive at the moment (uncontrolled ones, and
CAVs between zones) cross junctions under SUMO's own right of way. The queues that back up
from the controlled junctions strand some of them inside a junction, and SUMO's junction model
then lets another vehicle drive into one standing there (docs/networks.md, "Vehicles SUMO
drives": 15 collisions in one DRT-town run). The guard watches every junction that SUMO
decides: each step it finds the vehicles standing or creeping there whose body covers
another path through the junction (cavsumo.network.junction_paths), and holds every
vehicle SUMO drives towards that path before its stop line (or, if it can no longer stop
there, before the covered stretch) until the body is gone. It only lowers SUMO's own speed
(setSpeed with SUMO's safe speed still in force; past SUMO's comfortable braking, up to the
emergency rate) and hands the vehicle back to SUMO when the way is free; it never touches a CAV
a junction controls.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from cavsumo.config import VehicleConfig
from cavsumo.demand.poisson import emergency_brake
from cavsumo.kinematics import stopping_speed
from cavsumo.network.junction_paths import Block, Path, blocks, predecessors
from cavsumo.network.model import VEHICLE_WIDTH
from cavsumo.sim import sumo

# a body in a junction slower than this stays in the way of what comes (at 1.0 one creeping at 1.2 m/s
# inside the DRT town's cluster_101333380_... was hit: docs/networks.md "Vehicles SUMO drives")
SLOW_MPS = 2.0
BODY_MARGIN_M = 0.3  # a body this close to the band another path's vehicles sweep is in their way
STOP_MARGIN_M = 0.5  # a held vehicle stops this far before its line (or the covered stretch)
LOG_MAX = 1000
ROUTE_LOOKAHEAD = 4  # route edges looked at for a path's incoming edge (the lanes watched lie within two junctions)
# speed-mode bit: SUMO keeps a set speed above what its comfortable deceleration reaches, even where
# its own car following needs an emergency stop (a follower held that way ran into a vehicle the
# guard stopped at the emergency rate): cleared while the guard holds a vehicle
_DECEL_BOUND = 4


@dataclass(frozen=True)
class GuardHold:
    """One vehicle held for a body in a junction: when, which, for whom, where."""

    t: float
    vid: str
    body: str
    junction: str


class JunctionGuard:
    """Holds vehicles SUMO drives out of the paths that a slow body in a junction blocks.

    `paths`: every junction's paths (cavsumo.network.junction_paths.junction_paths); `watched`:
    the junctions to guard; `claimed`: the CAVs the junctions control (shared with their
    trackers: the guard leaves them alone); `lane_lengths`: every normal lane's length; `centres`:
    each junction's position."""

    def __init__(
        self,
        *,
        paths: dict[str, list[Path]],
        watched: Iterable[str],
        claimed: set[str],
        lane_lengths: dict[str, float],
        centres: dict[str, tuple[float, float]],
        vehicle: VehicleConfig,
        step_s: float,
    ) -> None:
        self.claimed = claimed
        self.length = vehicle.length_m
        self.decel = -vehicle.a_min
        self.emergency = emergency_brake(vehicle)
        self.accel = vehicle.a_max
        # how far before a path a vehicle is looked at: a stop at the comfortable rate from v_max
        # after two more steps
        self.horizon = vehicle.v_max**2 / (2 * self.decel) + 2 * vehicle.v_max * step_s + STOP_MARGIN_M
        self.path: dict[str, Path] = {}
        self.blocks_on: dict[str, list[Block]] = {}
        self.on_path: dict[str, tuple[str, float]] = {}  # internal lane -> (path key, offset)
        self.into: dict[str, list[str]] = {}  # normal lane -> the watched paths ending on it
        for j in watched:
            for b in blocks(paths[j], half_width=VEHICLE_WIDTH / 2, margin=BODY_MARGIN_M):
                self.blocks_on.setdefault(b.on, []).append(b)
            for p in paths[j]:
                if p.key not in self.blocks_on:
                    continue
                self.path[p.key] = p
                for lane, off in zip(p.lanes, p.offsets):
                    self.on_path[lane] = (p.key, off)
                self.into.setdefault(p.to_lane, []).append(p.key)
        self.junctions = len({p.junction for p in self.path.values()})
        # how far from its centre SUMO reports a watched junction's vehicles: its farthest path point
        # and a body beyond (a rear still inside)
        self._reach: dict[str, float] = {}
        for p in self.path.values():
            far = max(math.dist(centres[p.junction], pt) for pt in p.shape) + self.length + 1.0
            self._reach[p.junction] = max(self._reach.get(p.junction, 0.0), far)
        self._subscribed = False
        self.lane_length = dict(lane_lengths)
        for ps in paths.values():
            for p in ps:
                for lane, a, b in zip(p.lanes, p.offsets, (*p.offsets[1:], p.length)):
                    self.lane_length[lane] = b - a
        self._before = predecessors(p for ps in paths.values() for p in ps)
        self._watch: dict[str, list[str]] = {}
        self._backs: dict[str, float] = {}
        self._edges = {k: (p.from_lane.rsplit("_", 1)[0], p.to_lane.rsplit("_", 1)[0]) for k, p in self.path.items()}
        # paths from two lanes of one incoming edge that come within a body of each other (one
        # crosses the other, as a left turn from the lane right of a straight one on the DRT town's
        # cluster_101333380_...: SUMO lets its vehicles on both at once, and they collide): a body on
        # one of them, at any speed, blocks the other until its rear is past the stretch it covers
        self.same_edge: dict[str, list[Block]] = {}
        for key, bs in self.blocks_on.items():
            for b in bs:
                on_lane, way_lane = self.path[key].from_lane, self.path[b.way].from_lane
                if on_lane != way_lane and self._edges[key][0] == self._edges[b.way][0]:
                    self.same_edge.setdefault(key, []).append(b)
        self._routes: dict[str, tuple[str, ...]] = {}
        # per vehicle: (lane it is on, path) -> whether its route goes on through the path from there
        self._takes: dict[str, dict[tuple[str, str], bool]] = {}
        self._entered: dict[str, float] = {}  # vehicle on a `same_edge` path -> when it was first seen there
        self.held: dict[str, int] = {}  # vehicle -> its speed mode before the guard held it
        self.holds = 0  # vehicle-steps held
        self.vehicles: set[str] = set()
        self.log: list[GuardHold] = []

    def _back(self, key: str) -> float:
        """How far before path `key`'s line a held vehicle stops so that its body is out of every
        junction: 0, or, where the incoming lane is too short for a body, before the junction
        upstream (behind that lane and the longest path into it), and so on for up to three
        short lanes. A vehicle stopped on a short lane between two junctions blocks the one behind
        it, and two of them, each held for the other's rear, would wait for ever."""
        back = self._backs.get(key)
        if back is None:
            back, lane = 0.0, self.path[key].from_lane
            for _ in range(3):
                short = self.lane_length.get(lane, math.inf)
                if short >= self.length + 2 * STOP_MARGIN_M:
                    break
                ways = [self._way_in(internal) for internal in self._before.get(lane, ()) if internal.startswith(":")]
                if not ways:
                    break
                longest, lane = max(ways)
                back += short + longest  # to the line of the lane before the junction upstream
            self._backs[key] = back
        return back

    def _way_in(self, internal: str) -> tuple[float, str]:
        """From the internal lane that ends on a lane: the length back to the normal lane it
        starts from (its connection's internal lanes and this lane) and that lane."""
        length, lane = 0.0, internal
        while lane.startswith(":"):
            length += self.lane_length.get(lane, 0.0)
            before = self._before.get(lane, ())
            if not before:
                break
            lane = before[0]
        return length, lane

    def _lanes_before(self, key: str) -> list[str]:
        """The lanes a vehicle reaches path `key` from within the horizon: its incoming lane and
        the lanes before it, as far as a stop from v_max needs."""
        lanes = self._watch.get(key)
        if lanes is None:
            start = self.path[key].from_lane
            lanes, frontier, seen = [start], [(start, self.lane_length.get(start, 0.0))], {start}
            while frontier:
                lane, behind = frontier.pop()
                if behind >= self.horizon + self._back(key):
                    continue
                for prev in self._before.get(lane, ()):
                    if prev not in seen:
                        seen.add(prev)
                        lanes.append(prev)
                        frontier.append((prev, behind + self.lane_length.get(prev, 0.0)))
            self._watch[key] = lanes
        return lanes

    def _blocked(self, t: float) -> dict[str, tuple[float, str]]:
        """The paths a body covers now: path key -> (from where along it, the body). A slow body
        covers the stretches it stands over; any body on a path that meets another from the same
        incoming edge (`same_edge`) the stretches ahead of its rear too, where it is bound to be."""
        out: dict[str, tuple[float, str]] = {}
        slow: dict[str, None] = {}  # in SUMO's order (a set's would change with the hash seed)
        for near in sumo.junction.getAllContextSubscriptionResults().values():
            for vid, vals in near.items():
                if vals[sumo.VAR_SPEED] < SLOW_MPS:
                    slow[vid] = None
        for vid in slow:
            for key, lo, hi in self._spans(vid):
                for b in self.blocks_on[key]:
                    if lo <= b.hi and hi >= b.lo and (b.way not in out or b.way_lo < out[b.way][0]):
                        out[b.way] = (b.way_lo, vid)
        if self.same_edge:
            self._same_edge_blocks(t, out)
        return out

    def _same_edge_blocks(self, t: float, out: dict[str, tuple[float, str]]) -> None:
        """Add to `out` the paths that bodies on `same_edge` paths block: of two such bodies on paths
        that meet, the one that entered first blocks the other's path (which then waits before the
        stretch, so the two never hold each other)."""
        bodies: dict[str, list[tuple[str, float]]] = {}  # path key -> (vehicle, its rear) on it
        for key in self.same_edge:
            for lane in (*self.path[key].lanes, self.path[key].to_lane):
                for vid in sumo.lane.getLastStepVehicleIDs(lane):
                    for on, lo, _hi in self._spans(vid):
                        if on == key:
                            bodies.setdefault(key, []).append((vid, lo))
        self._entered = {vid: self._entered.get(vid, t) for ps in bodies.values() for vid, _ in ps}
        order = self._entered
        for key, ps in bodies.items():
            for vid, lo in ps:
                for b in self.same_edge[key]:
                    if lo > b.hi:
                        continue  # its rear is past the stretch
                    first = any((order[w], w) < (order[vid], vid) for w, _ in bodies.get(b.way, ()))
                    if not first and (b.way not in out or b.way_lo < out[b.way][0]):
                        out[b.way] = (b.way_lo, vid)

    def _spans(self, vid: str) -> list[tuple[str, float, float]]:
        """(path key, rear, front) along each watched path a vehicle's body is on: the one whose
        internal lane it is on, or, with its front past the junction and its rear still inside,
        the paths into that lane from where it came."""
        lane = sumo.vehicle.getLaneID(vid)
        hit = self.on_path.get(lane)
        if hit is not None:
            front = hit[1] + sumo.vehicle.getLanePosition(vid)
            return [(hit[0], front - self.length, front)]
        if lane in self.into:
            pos = sumo.vehicle.getLanePosition(vid)
            if pos < self.length:  # its rear still in the junction, on the path it came by
                came = self._came_by(vid, self.into[lane])
                return [(k, self.path[k].length - (self.length - pos), self.path[k].length) for k in came]
        return []

    def _subscribe(self) -> None:
        """SUMO reports the speed of every vehicle near a watched junction each step."""
        for j, reach in self._reach.items():
            sumo.junction.subscribeContext(j, sumo.CMD_GET_VEHICLE_VARIABLE, reach, [sumo.VAR_SPEED])
        self._subscribed = True

    def step(self, t: float, dt: float, departed: Iterable[str], gone: set[str]) -> None:
        """After the junctions' control: hold (or let go) the vehicles SUMO drives."""
        V = sumo.vehicle
        if not self._subscribed:
            self._subscribe()
        for vid in gone:
            self.held.pop(vid, None)
            self._routes.pop(vid, None)
            self._takes.pop(vid, None)
        holding: set[str] = set()
        if self.path:
            for key, (way_lo, body) in self._blocked(t).items():
                self._hold_for(key, way_lo, body, dt, t, holding)
        for vid in [v for v in self.held if v not in holding]:
            mode = self.held.pop(vid)
            if vid in self.claimed:
                continue  # a junction drives it now
            V.setSpeed(vid, -1)
            V.setSpeedMode(vid, mode)

    def _hold_for(self, key: str, way_lo: float, body: str, dt: float, t: float, holding: set[str]) -> None:
        """Hold every vehicle SUMO drives towards path `key`, covered from `way_lo` on."""
        V, L = sumo.vehicle, sumo.lane
        p = self.path[key]
        line, back = self.lane_length[p.from_lane], self._back(key)
        for lane in self._lanes_before(key):
            for vid in L.getLastStepVehicleIDs(lane):
                if vid == body or vid in self.claimed or vid in holding:
                    continue
                known = self._takes.setdefault(vid, {})
                takes = known.get((lane, key))
                if takes is None:
                    takes = known[(lane, key)] = self._route_takes(vid, p)
                if not takes:
                    continue
                if lane == p.from_lane:
                    to_line = line - V.getLanePosition(vid)
                else:
                    to_line = V.getDrivingDistance(vid, self._edges[key][0], line)
                    if to_line < 0 or to_line > self.horizon + back:
                        continue
                self._hold(vid, V.getSpeed(vid), to_line, to_line + way_lo, dt, t, body, p, holding, back=back)
        for lane, off in zip(p.lanes, p.offsets):  # already past the line, short of the covered stretch
            if off >= way_lo:
                break
            for vid in L.getLastStepVehicleIDs(lane):
                if vid == body or vid in self.claimed or vid in holding:
                    continue
                ahead = way_lo - off - V.getLanePosition(vid)
                if ahead > 0:
                    self._hold(vid, V.getSpeed(vid), -1.0, ahead, dt, t, body, p, holding)

    def _route(self, vid: str) -> tuple[str, ...]:
        """A vehicle's route edges, read once (network runs never reroute)."""
        route = self._routes.get(vid)
        if route is None:
            route = self._routes[vid] = sumo.vehicle.getRoute(vid)
        return route

    def _came_by(self, vid: str, ways: list[str]) -> list[str]:
        """Of the paths `ways` into the lane a vehicle is on, those from the edge its route came
        from (all of them if that is not known)."""
        route = self._route(vid)
        i = sumo.vehicle.getRouteIndex(vid)
        if i <= 0:
            return ways
        came = [k for k in ways if self._edges[k][0] == route[i - 1]]
        return came or ways

    def _route_takes(self, vid: str, p: Path) -> bool:
        """Whether `vid`'s route goes on through path `p` (the next time it reaches p's incoming
        edge, it turns onto p's outgoing edge; on the lane before p that is p itself, or another
        connection between the same two lanes)."""
        route = self._route(vid)
        into, out = self._edges[p.key]
        i = sumo.vehicle.getRouteIndex(vid)
        for k in range(max(i, 0), min(i + ROUTE_LOOKAHEAD, len(route) - 1)):
            if route[k] == into:
                return route[k + 1] == out
        return False

    def _hold(
        self,
        vid: str,
        v: float,
        to_line: float,
        to_block: float,
        dt: float,
        t: float,
        body: str,
        p: Path,
        holding: set[str],
        *,
        back: float = 0.0,
    ) -> None:
        """Stop `vid` before its line (`back` metres before it, where its body would still be in a
        junction there, if it can do that comfortably), comfortably, else at the emergency rate,
        else before the covered stretch; nothing while SUMO's own next speed keeps that possible."""
        reach = v + self.accel * dt
        # before the line (to_line >= 0): its stop point, STOP_MARGIN_M short of the line (or where
        # it stands, if closer); past it (to_line < 0) only the covered stretch is left
        options = []
        if to_line >= 0:
            at_line = max(to_line - STOP_MARGIN_M, 0.0)
            if back > 0 and to_line - back >= STOP_MARGIN_M:
                options.append((to_line - back - STOP_MARGIN_M, self.decel))
            options += [(at_line, self.decel), (at_line, self.emergency)]
        for gap, rate in options:
            cmd = stopping_speed(gap, v, rate, dt)
            if cmd >= v - rate * dt - 1e-9:
                break
        else:  # too late for the line: before the stretch
            cmd = max(stopping_speed(to_block - STOP_MARGIN_M, v, self.emergency, dt), v - self.emergency * dt)
        if cmd >= reach:
            return  # SUMO cannot go faster than that this step anyway
        V = sumo.vehicle
        if vid not in self.held:
            self.held[vid] = V.getSpeedMode(vid)
            self.vehicles.add(vid)
        mode = self.held[vid]
        V.setSpeedMode(vid, mode & ~_DECEL_BOUND)
        V.setSpeed(vid, max(cmd, 0.0))
        holding.add(vid)
        self.holds += 1
        if len(self.log) < LOG_MAX:
            self.log.append(GuardHold(t, vid, body, p.junction))
