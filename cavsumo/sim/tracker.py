"""The zone tracker: which CAVs are where, and what each one measured.

It takes control of a CAV when it reaches its control zone (insertion at the zone start),
reads every controlled CAV's odometer and speed each step, detects stop-line arrival,
resource passages and junction exit by interpolating within the ballistic step, and ends
the tracking of CAVs that crossed or vanished. What a CAV still blocks after it left (each
resource for the headway after its passage) is kept as reservations for the scheduler.
"""

from __future__ import annotations

import heapq
import math
from itertools import count

from cavsumo.demand.poisson import BACKGROUND_PREFIX, Flow
from cavsumo.scheduling.bounds import earliest_arrival, earliest_trackable_arrival
from cavsumo.sim import sumo
from cavsumo.sim.context import LoopSetup
from cavsumo.sim.records import (
    APPROACH,
    DONE,
    JUNCTION,
    SLOWED_MPS,
    Passage,
    Pending,
    Tracked,
    TrajectoryRow,
    hold_distance,
)


def interpolate(t_prev: float, x_prev: float, v_prev: float, v_now: float, dt: float, target: float) -> float:
    """Time within a ballistic step at which position reaches `target`."""
    u = (v_now - v_prev) / dt
    dx = target - x_prev
    if abs(u) < 1e-12:
        tau = dx / v_prev if v_prev > 0 else dt
    else:
        disc = v_prev * v_prev + 2 * u * dx
        tau = (-v_prev + math.sqrt(max(disc, 0.0))) / u
    return t_prev + min(max(tau, 0.0), dt)


def vanished_now() -> set[str]:
    """The vehicles SUMO removed (route end) or started teleporting this step."""
    return set(sumo.simulation.getArrivedIDList()) | set(sumo.simulation.getStartingTeleportIDList())


def incoming_lane(vid: str, edge_id: str) -> str | None:
    """The lane of `edge_id` (a junction's approach) at the stop line that the vehicle will use
    without changing lanes (None: it still must)."""
    V = sumo.vehicle
    lane = V.getLaneID(vid)
    if lane.rsplit("_", 1)[0] == edge_id:
        return lane
    for entry in V.getBestLanes(vid):
        if entry[0] == lane:
            if entry[3] != 0:  # SUMO still wants to change lanes before the junction
                return None
            return next((nl for nl in entry[5] if nl.rsplit("_", 1)[0] == edge_id), None)
    return None


class ZoneTracker:
    """The CAVs of one run: pending (inserted, not in the zone), active (controlled), exiting
    (past the junction, holding the crossing speed) and done (measured)."""

    def __init__(
        self,
        setup: LoopSetup,
        *,
        claimed: set[str] | None = None,
        release: bool = False,
        passages: dict[str, tuple[Flow, ...]] | None = None,
    ) -> None:
        self.setup = setup
        # per movement: the internal lanes of the other movements from its lane (paths that part
        # from it inside the junction)
        ms = setup.model.movements
        self._parting = [
            frozenset(lane for o in ms if o.from_lane == m.from_lane and o is not m for lane in o.via) for m in ms
        ]
        # network runs: the CAVs some junction controls (shared by every junction's tracker, so a
        # CAV is planned by one junction at a time), CAVs go back to SUMO after the junction, and
        # a route may pass the junction again (route id -> one flow per passage)
        self.claimed = claimed
        self.release = release
        self.route_passages = passages
        self.passage_of: dict[str, int] = {}  # CAV -> its passage now pending or controlled
        self.pending: dict[str, Pending] = {}
        # when each pending CAV is looked at again: no sooner than it could reach its zone (in a
        # network run a CAV is pending at every junction of its route, most of them far ahead).
        # A heap of (time, entry number, id); the entry number also keeps the order of arrival
        self.wake: list[tuple[float, int, str]] = []
        self.entry_no: dict[str, int] = {}  # the pending CAV's live heap entry
        self._numbers = count()
        self.v_bound = setup.sc.vehicle.v_max  # the vehicle types' maxSpeed (cavsumo.demand.poisson)
        self.active: dict[str, Tracked] = {}
        # CAVs past the junction hold their crossing speed until their route ends there (the
        # outgoing edge): no SUMO car-following with other time gaps closes in on the junction
        self.exiting: dict[str, Tracked] = {}
        self.in_junction = 0  # active CAVs past their stop line (the planner skips its look for slowed ones without)
        self.done: list[Tracked] = []
        self.lane_queue: dict[int, list[str]] = {}  # CAVs per lane in physical order
        self.order: list[str] = []  # current plan order (vehicle ids)
        self.intended: dict[str, float] = {}  # point-queue arrival time of the CAVs the runner added
        self.lane_length: dict[str, float] = {}  # filled from SUMO on first use
        self.passages: list[Passage] = []
        self.trajectory_rows: list[TrajectoryRow] | None = [] if setup.sc.run.trajectories else None
        # reservations left by CAVs that exited: resource free times and last arrival per lane
        self.resource_free = [-math.inf] * len(setup.conflicts.resources)
        self.lane_last: dict[int, float] = {}
        self.uncontrolled = 0  # CAVs that left the network without ever being controlled
        # pending CAVs in their zone but not yet on a lane of their movement, slowed so that they
        # can still stop at their hold point (taken over later, they are sequenced as any other)
        self.capped: set[str] = set()
        veh = setup.sc.vehicle
        self._stop_decel, self._step_s = -veh.a_min, setup.sc.run.step_s
        self._hold_m = {a: hold_distance(vc, veh.a_max) for a, (_, vc) in setup.speeds.items()}
        self.lost = 0  # CAVs that left SUMO while controlled (teleport, removal)

    # ---- entry --------------------------------------------------------------------
    def _depart(self, vid: str) -> None:
        """A CAV was inserted: remember how far it has to its approach's stop line."""
        if vid.startswith(BACKGROUND_PREFIX):  # uncontrolled: watched (cavsumo.sim.background), never planned
            return
        V = sumo.vehicle
        flow = self.setup.routes.get(V.getRouteID(vid))
        if flow is None:  # a network trip that does not cross this junction
            return
        zone = self.setup.zones[flow.approach]
        d0 = V.getDrivingDistance(vid, zone.edge_id, self.setup.edge_length[zone.edge_id])
        intended = self.intended.pop(vid, None)
        if intended is None:
            intended = V.getDeparture(vid) - V.getDepartDelay(vid)
        self._add_pending(vid, Pending(flow, d0, V.getDistance(vid), intended))

    def _add_pending(self, vid: str, pending: Pending) -> None:
        """A CAV now heads for this junction's zone: looked at from the next arrivals call on."""
        self.pending[vid] = pending
        k = next(self._numbers)
        self.entry_no[vid] = k
        heapq.heappush(self.wake, (-math.inf, k, vid))

    def _enter(self, vid: str, t: float) -> Tracked | None:
        """Take control of a CAV that reached its control zone (None: not yet on a usable lane)."""
        V = sumo.vehicle
        setup = self.setup
        flow, _, _, t_intended = self.pending[vid]
        zone = setup.zones[flow.approach]
        lane_id = incoming_lane(vid, zone.edge_id)
        mv = setup.movement_of.get((lane_id, flow.to_edge)) if lane_id else None
        if mv is None:
            return None
        del self.pending[vid]
        del self.entry_no[vid]
        V.setSpeedMode(vid, sumo.SPEED_MODE_CONTROLLED)
        lane_change_mode = None
        if self.release or len(setup.lanes_of[zone.edge_id]) > 1:
            # lane-level order: no lane changes inside the zone (nor on a network's edges before the
            # zone's own, where traffic queued behind it relies on it: cavsumo.sim.background)
            lane_change_mode = V.getLaneChangeMode(vid)
            V.setLaneChangeMode(vid, 0)
        length = self.lane_length.get(lane_id)
        if length is None:
            length = self.lane_length[lane_id] = sumo.lane.getLength(lane_id)
        dist = V.getDrivingDistance(vid, zone.edge_id, length, int(lane_id.rsplit("_", 1)[1]))
        speed = V.getSpeed(vid)
        veh = setup.sc.vehicle
        limits, vc = setup.speeds[flow.approach]
        sigma = t + earliest_arrival(distance=dist, speed=speed, v_max=limits.v_max, a_max=veh.a_max)
        sigma_hat = t + earliest_trackable_arrival(
            distance=dist, speed=speed, crossing_speed=vc, v_max=limits.v_max, a_max=veh.a_max, a_min=veh.a_min
        )
        rec = Tracked(
            vid=vid,
            movement=mv.index,
            lane=setup.lane_index[mv.from_lane],
            zone_length=dist,
            path_length=mv.path_length,
            odo0=V.getDistance(vid),
            t_intended=t_intended,
            t_enter=t,
            sigma=sigma,
            sigma_hat=sigma_hat,
            uses=tuple(sorted(setup.conflicts.uses[mv.index], key=lambda p: p[1])),
            clearance=setup.clearance(mv),
            limits=limits,
            vc=vc,
            speed=speed,
            floor=setup.floor(t, dist, speed),
            lane_change_mode=lane_change_mode,
        )
        self.active[vid] = rec
        self.lane_queue.setdefault(rec.lane, []).append(vid)
        if self.claimed is not None:
            self.claimed.add(vid)
        return rec

    def arrivals(self, t: float, departed: tuple[str, ...]) -> list[str]:
        """Note new insertions (`departed`: SUMO's list this step, read once for every junction)
        and take control of the CAVs that reached their zone this step."""
        for vid in departed:
            self._depart(vid)
        wake = self.wake
        if not wake or wake[0][0] > t:  # no pending CAV could have reached its zone yet
            return []
        get_distance = sumo.vehicle.getDistance
        claimed = self.claimed
        zones = self.setup.zones
        entry_no, pending = self.entry_no, self.pending
        due = []
        while wake and wake[0][0] <= t:
            _, k, vid = heapq.heappop(wake)
            if entry_no.get(vid) == k:  # else stale: it entered, left or is pending again since
                due.append((k, vid))
        entered = []
        again = []  # looked at again next step
        gone = []
        for k, vid in sorted(due):  # in the order they became pending (the lane queues' order)
            flow, d0, odo0, _ = pending[vid]
            try:
                d = d0 - (get_distance(vid) - odo0)
            except sumo.TraCIException:  # left the network uncontrolled (never found a usable lane)
                gone.append(vid)
                continue
            ahead = d - zones[flow.approach].length - 1e-6
            if ahead > 0.0:
                # no vehicle is faster than its type's maximum speed: not in the zone before then
                heapq.heappush(wake, (t + ahead / self.v_bound - 1e-6, k, vid))
            elif claimed is not None and vid in claimed:  # still under the previous junction's control
                again.append((k, vid))
            elif d < -1.0:
                # past its stop line and never controlled (never on a lane of its movement); or, on
                # an approach whose lanes differ in length, still on it, waiting to change to its
                # movement's lane behind a queue: it is taken over once it is there
                if sumo.vehicle.getRoadID(vid) != zones[flow.approach].edge_id:
                    gone.append(vid)
                else:
                    entered.append((k, vid, d))
            else:
                entered.append((k, vid, d))
        for vid in gone:
            del pending[vid]
            del entry_no[vid]
            self.uncontrolled += 1
            if vid in self.capped:
                self.capped.discard(vid)
                try:
                    sumo.vehicle.setSpeed(vid, -1)  # back to SUMO's own speed
                except sumo.TraCIException:
                    pass
        taken = []
        for k, vid, d in entered:
            if self._enter(vid, t) is not None:
                taken.append(vid)
                self.capped.discard(vid)  # its speed is the controller's from now on
            else:  # not yet on a lane of its movement
                self._cap(vid, d - self._hold_m[pending[vid].flow.approach])
                again.append((k, vid))
        for k, vid in again:
            heapq.heappush(wake, (t + 1e-9, k, vid))
        return taken

    def _cap(self, vid: str, to_hold: float) -> None:
        """Keep a CAV that is in its zone but still has to change lanes slow enough to stop at its
        hold point (`to_hold` m ahead, where it can still reach its crossing speed by the line):
        taken over only once on its movement's lane, it must still be able to wait for its slot
        then (at full speed it could not, and would cross into the conflicts of CAVs already
        planned)."""
        room = to_hold - sumo.vehicle.getSpeed(vid) * self._step_s
        cap = math.sqrt(2.0 * self._stop_decel * max(room, 0.0))
        if cap < self.v_bound:
            sumo.vehicle.setSpeed(vid, cap)
            self.capped.add(vid)
        elif vid in self.capped:
            sumo.vehicle.setSpeed(vid, -1)
            self.capped.discard(vid)

    # ---- each step ----------------------------------------------------------------
    def measure(self, t: float, dt: float, new: list[str]) -> bool:
        """Read every controlled CAV's state at `t` and update its measurements; True when a CAV
        left the junction this step (it keeps its crossing speed to its route's end)."""
        if not self.active:
            return False
        V = sumo.vehicle
        get_distance, get_speed, get_fuel = V.getDistance, V.getSpeed, V.getFuelConsumption
        vlen = self.setup.sc.vehicle.length_m
        finished: list[str] = []
        rows = self.trajectory_rows
        vanished: list[str] = []
        for vid, r in self.active.items():
            x_prev, v_prev = r.travelled, r.speed
            try:
                x = get_distance(vid) - r.odo0
                v = get_speed(vid)
            except sumo.TraCIException:  # removed by someone else since the last step
                vanished.append(vid)
                continue
            r.travelled, r.speed = x, v
            if rows is not None:
                rows.append(TrajectoryRow(t, vid, r.lane, r.zone_length - x, v))
            if r.phase == APPROACH:
                if vid not in new:
                    u = (v - v_prev) / dt
                    r.energy += u * u * dt
                    if u > r.max_accel:
                        r.max_accel = u
                    r.fuel_mg += get_fuel(vid) * dt
                if x >= r.zone_length:
                    r.t_arrive = interpolate(t - dt, x_prev, v_prev, v, dt, r.zone_length)
                    r.phase = JUNCTION
                    self.in_junction += 1
            if r.phase == JUNCTION:
                while r.passed < len(r.uses) and x >= r.zone_length + r.uses[r.passed][1]:
                    z, s = r.uses[r.passed]
                    tz = r.t_arrive if s <= 0 else interpolate(t - dt, x_prev, v_prev, v, dt, r.zone_length + s)
                    self.passages.append(Passage(z, tz, vid, r.clearance))
                    r.passed += 1
                end = r.zone_length + r.path_length
                if math.isnan(r.t_exit) and x >= end:
                    r.t_exit = interpolate(t - dt, x_prev, v_prev, v, dt, end)
                if x >= end + vlen:
                    finished.append(vid)
        for vid in vanished:
            self.finish(vid)
            self.lost += 1
        for vid in finished:
            r = self.finish(vid)
            if self.release:  # between junctions the CAV drives under SUMO's car following
                V.setSpeed(vid, -1)
                V.setSpeedMode(vid, sumo.SPEED_MODE_DEFAULT)
                if r.lane_change_mode is not None:  # free to change lanes again, for its next junction
                    V.setLaneChangeMode(vid, r.lane_change_mode)
                self._next_passage(vid, r.t_intended)
            else:
                self.exiting[vid] = r
        return bool(finished)

    def _next_passage(self, vid: str, t_intended: float) -> None:
        """A route that comes back to this junction: pending again, for its next passage."""
        if self.route_passages is None:
            return
        V = sumo.vehicle
        k = self.passage_of.get(vid, 0) + 1
        route = self.route_passages.get(V.getRouteID(vid), ())
        if k >= len(route):
            return
        flow = route[k]
        zone = self.setup.zones[flow.approach]
        d0 = V.getDrivingDistance(vid, zone.edge_id, self.setup.edge_length[zone.edge_id])
        if not 0.0 <= d0 < 1e7:  # SUMO finds no such edge ahead (its INVALID_DOUBLE_VALUE)
            return
        self.passage_of[vid] = k
        self._add_pending(vid, Pending(flow, d0, V.getDistance(vid), t_intended))

    def finish(self, vid: str) -> Tracked:
        """End the tracking of a CAV (crossed, or gone from SUMO)."""
        r = self.active.pop(vid)
        if r.phase == JUNCTION:
            self.in_junction -= 1
        self.lane_queue[r.lane].remove(vid)
        if not math.isnan(r.t_arrive):
            self._release_reservations(r)
        r.phase = DONE
        self.done.append(r)
        self.order = [v for v in self.order if v != vid]
        if self.claimed is not None:
            self.claimed.discard(vid)
        return r

    def drop_vanished(self, gone: set[str]) -> None:
        """CAVs that SUMO removed while controlled (route end, teleport, another client) end their
        tracking here and are counted, instead of failing the run at the next getter. `gone`:
        SUMO's arrived and teleporting vehicles this step (read once for every junction)."""
        for vid in gone:
            if vid in self.active:
                r = self.finish(vid)
                if r.passed < len(r.uses) or math.isnan(r.t_arrive):
                    self.lost += 1
            self.pending.pop(vid, None)
            self.entry_no.pop(vid, None)
            self.exiting.pop(vid, None)

    def _release_reservations(self, r: Tracked) -> None:
        """Keep what a leaving CAV still blocks: each resource for the headway after its passage."""
        for z, s in r.uses:
            self.resource_free[z] = max(self.resource_free[z], r.t_arrive + s / r.vc + r.clearance)
        self.lane_last[r.lane] = max(self.lane_last.get(r.lane, -math.inf), r.t_arrive)

    # ---- queries ------------------------------------------------------------------
    def leader(self, r: Tracked) -> Tracked | None:
        """The controlled CAV physically ahead on r's lane (None: r is first)."""
        queue = self.lane_queue[r.lane]
        k = queue.index(r.vid)
        return self.active[queue[k - 1]] if k > 0 else None

    def on_my_path(self, vid: str, leader: str) -> bool:
        """Whether `leader` is on vid's own lanes, or one not planned here (an uncontrolled vehicle)
        is on a path that parts from vid's lane (SUMO also reports foes approaching a merge on
        other internal lanes of the junction as leaders; those are kept apart by the schedule,
        unless the foe has been slowed down in the junction)."""
        lane = sumo.vehicle.getLaneID(leader)
        if lane not in self.setup.junction_lanes:
            return True
        r = self.active.get(vid) or self.exiting.get(vid)
        if r is not None:
            if lane in self.setup.model.movements[r.movement].via:
                return True
            if lane in self._parting[r.movement] and leader not in self.active and leader not in self.exiting:
                # ahead of it on its lane, now on a path that parts from its own: their bodies still
                # overlap there (a CAV of this junction is its lane leader: cavsumo.sim.planning)
                return True
        # a foe slowed down inside the junction (by a slow vehicle past it, in a network run) no longer
        # keeps the schedule's headway: it counts as ahead on the path it merges into
        lead = self.active.get(leader)
        return lead is not None and lead.phase == JUNCTION and lead.speed < lead.vc - SLOWED_MPS
