"""The safety monitor: the last line of defence on every speed the loop sets, and the rear-end
gaps it watches (docs/controllers.md "The last line of defence").

Every speed goes through `safe_speed`: a CAV may never go faster than lets it stop behind
whatever is ahead on its route if that one brakes fully, and it does not enter the junction
while the vehicle ahead past it stands, or is slowed and braking fully could stop, leaving no room
behind it (a network run's spillback from a downstream junction: "don't block the box"). With a
sound plan it never cuts; each cut is counted (`interventions`). The rear-end gaps of same-lane CAVs are compared with
a time-gap barrier (the CBF-QP's, or 1.8 s for other controllers) and their minimum kept.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from cavsumo.demand.poisson import emergency_brake
from cavsumo.network.zones import LaneSplit
from cavsumo.sim import sumo
from cavsumo.sim.background import BackgroundWatch
from cavsumo.sim.context import LoopSetup
from cavsumo.sim.records import APPROACH, SLOWED_MPS, SafetyCut, Tracked, hold_distance
from cavsumo.sim.tracker import ZoneTracker

BARRIER_TOL_M = 0.05
# bumper gap the last line of defence keeps beyond SUMO's min gap (below which SUMO counts a collision)
SAFETY_MARGIN_M = 0.05
SAFETY_LOOKAHEAD_M = 200.0
SAFETY_LOG_MAX = 1000  # cuts kept in the record (all are counted)
STANDING_MPS = 0.5  # a vehicle ahead slower than this past the junction stands (whatever the crossing speed)
STOP_SLACK_M = 0.5  # a stop target this much inside the braking distance is still taken (SUMO brakes harder)


class SafetyMonitor:
    """Speed cuts behind any vehicle ahead, and the rear-end gap and barrier minima."""

    def __init__(self, setup: LoopSetup, tracker: ZoneTracker, *, background: BackgroundWatch | None = None) -> None:
        self.setup = setup
        self.tracker = tracker
        self.background = background  # the junction's uncontrolled vehicles (None: the demand has none)
        self.min_rear_gap = math.inf  # bumper to bumper, same lane (m)
        self.min_barrier = math.inf  # gap - min gap - phi * speed (m)
        self.barrier_violations = 0  # steps a follower was below the barrier by more than 5 cm
        self.interventions = 0
        self.log: list[SafetyCut] = []
        self.blocked: set[str] = set()  # CAVs held this step because they could not clear the junction
        self.cut: set[str] = set()  # CAVs a limit cut this step (an intervention: not a CAV `following`)
        self.cut_before: set[str] = set()  # and the step before
        # uncontrolled vehicles in the run: a leader's speed counts as what its emergency braking leaves
        veh = setup.sc.vehicle
        self.mixed = setup.sc.demand.background_share > 0
        self.lead_scale = math.sqrt(-veh.a_min / emergency_brake(veh))
        self._brake = -veh.a_min  # full braking (m/s^2)
        self._room = veh.length_m + veh.min_gap_m  # a body and its gap behind a queue past the junction
        # lanes from which a CAV reaches a lane split inside its zone: (split, distance to it, sure)
        self.split_lanes: dict[str, list[tuple[LaneSplit, float, bool]]] = {}
        for zone in setup.zones.values():
            for split in zone.splits:
                for lane, ahead, sure in split.lead_in:
                    self.split_lanes.setdefault(lane, []).append((split, ahead, sure))
        self._length: dict[str, float] = {}
        # movements whose paths end on the same outgoing lane: they merge inside the junction
        exit_lane = {m.index: m.to_lane for m in setup.model.movements}
        self._merges_with = {
            i: frozenset(j for j, lane in exit_lane.items() if lane == exit_lane[i] and j != i) for i in exit_lane
        }
        # each movement's outgoing lane, and the internal lanes of every path into that lane
        self._exit_lane = exit_lane
        self._into: dict[str, tuple[str, ...]] = {}
        for m in setup.model.movements:
            self._into[m.to_lane] = tuple(dict.fromkeys(self._into.get(m.to_lane, ()) + m.via))
        self._exits: dict[str, tuple[float, float, int] | None] = {}  # this step's `_exit_tail`s, by lane
        self._booked: dict[str, list[str]] = {}  # this step's CAVs before their line into each lane, in plan order
        # a last vehicle on the outgoing lane slower than this is slowed by traffic further on
        self._slow_below = {
            m.index: max(setup.speeds[m.approach][1] - SLOWED_MPS, STANDING_MPS) for m in setup.model.movements
        }

    def new_step(self) -> None:
        """Start a step's bookkeeping of holds and cuts."""
        self.blocked.clear()
        self._exits.clear()
        if self._booked:
            self._booked.clear()
        if self.cut or self.cut_before:  # (most steps neither: no new set)
            self.cut_before, self.cut = self.cut, set()

    def was_cut(self, vid: str) -> bool:
        """Whether a limit of the last line of defence cut this CAV's speed in this step or the one before
        (as an intervention): a CAV held back so, not a controller trailing its plan."""
        return vid in self.cut or vid in self.cut_before

    def observe(self, gap: float, speed: float) -> None:
        """A follower at `speed` is `gap` metres (bumper to bumper) behind its same-lane leader."""
        if gap < self.min_rear_gap:
            self.min_rear_gap = gap
        barrier = gap - self.setup.sc.vehicle.min_gap_m - self.setup.monitor_phi * speed
        if barrier < self.min_barrier:
            self.min_barrier = barrier
        if barrier < -BARRIER_TOL_M:
            self.barrier_violations += 1

    def merging(self, r: Tracked, candidates: Iterable[Tracked]) -> list[tuple[float, float, str]]:
        """(bumper gap, speed, id) of each CAV slowed down in the junction (`Tracked.slowed`) ahead
        of r on a path that ends on r's outgoing lane, projected onto r's path by the distance each
        has left to that lane: SUMO shows no leader across the two paths before they have merged,
        and one stopped on its path (traffic past the junction backs up into it) stands in r's way
        where they merge. One at its crossing speed keeps its slot there, which the schedule
        separates from r's. (Of two exactly as far from it, the one with the smaller id is ahead.)
        `candidates`: the CAVs to look at (the planner's list of those slowed down this step)."""
        partners = self._merges_with.get(r.movement)
        if not partners:
            return []
        vlen = self.setup.sc.vehicle.length_m
        left = r.zone_length + r.path_length - r.travelled
        found = []
        for f in candidates:
            if f.phase != APPROACH and f.movement in partners and f.slowed:
                f_left = f.zone_length + f.path_length - f.travelled
                # ahead where they merge, its body not yet out of the junction
                if -vlen < f_left and (f_left < left or (f_left == left and f.vid < r.vid)):
                    found.append((left - f_left - vlen, f.speed, f.vid))
        return found

    def safe_speed(
        self,
        vid: str,
        speed: float,
        wanted: float,
        dt: float,
        t: float,
        *,
        to_line: float | None = None,
        path_length: float = 0.0,
        crossing_speed: float = 0.0,
        hold: bool = False,
        urgent: bool = False,
        lane_leader: tuple[float, float] | None = None,
        lane_ahead: tuple[float, float, str] | None = None,
        following: bool = False,
        merging: list[tuple[float, float, str]] | tuple = (),
        movement: int | None = None,
    ) -> float:
        """`wanted`, or less so that the CAV can still stop behind whatever vehicle is ahead on its
        route (controlled or not) if that one brakes fully; before the junction that includes one
        ahead on another branch of a lane split in the zone, where the branches still overlap.

        Before the junction (`to_line`: its distance to the stop line, `path_length`: its path
        through the junction, `crossing_speed`: its speed there, `lane_leader`: bumper gap and
        speed of the CAV ahead from its lane, now in the junction) a CAV does not enter when it
        could not clear the junction (the vehicle ahead past it stands, or is slowed and braking
        fully would stop, leaving no room) or the planner holds it (`hold`: a foe of its path slowed
        down in the junction, or it or a CAV ahead on its lane lost its slot and waits to be
        sequenced again). It
        stops at its hold point, where it can still reach the crossing speed by the line, or else
        at the line; the planner then sequences it again. A CAV `following` (no plan to keep: it
        waits behind one that lost its slot) just drives up to what is ahead: not an intervention.
        In the junction, `merging` (`merging()`) are the CAVs ahead on paths that merge into its own.
        `lane_ahead`: bumper gap, speed and id of the CAV ahead of it before the line on its own
        stop-line lane, a limit too when SUMO shows another vehicle as its leader (a nearer one
        that takes another branch at a lane split hides it until it turns off).
        `urgent`: the hold is for a foe slowed down in the junction on the CAV's path, which it
        would run into: past the point where it can stop comfortably, it still stops at the line if
        braking at the monitor's emergency rate (3 a_min) gets it there.
        `movement`: its path through the junction, whose outgoing lane it also watches while SUMO's
        leader is not yet a body and its gap past the junction for it and for each CAV planned to
        enter that lane before it (`_booked_ahead`) and each uncontrolled vehicle that may
        (`_background_ahead`, `_exit_full`); with none within the lookahead the lane has room."""
        found = sumo.vehicle.getLeader(vid, SAFETY_LOOKAHEAD_M)
        leader, gap = found if found and found[0] else ("", math.inf)
        if (
            movement is not None
            and to_line is not None
            # (else SUMO's leader is on its way out, a body and its gap past the junction or more
            # for this CAV and every CAV planned before it into the same lane: the last vehicle on
            # that lane, and it leaves room; the bound first, the count only when it may matter)
            and gap - to_line - path_length < self._room * (1 + len(self.tracker.active) + self._near_background())
            and not self._same_way(leader, movement)
        ):
            ahead = self._booked_ahead(vid, movement) + self._background_ahead(vid, movement, to_line)
            if gap - to_line - path_length < self._room * (1 + ahead) and self._exit_full(movement, ahead):
                self.blocked.add(vid)  # the planner waits for the exit to clear before it plans it again
                hold = True
        beside = self._beside(vid) if to_line is not None and self.split_lanes else ()
        if lane_ahead is not None and lane_ahead[2] == leader:
            lane_ahead = None  # SUMO's leader: the limit below
        alone = not hold and lane_leader is None and lane_ahead is None and not beside and not merging
        if alone and not leader:
            return wanted
        gap -= SAFETY_MARGIN_M  # getLeader's gap is net of the min gap, below which SUMO counts a collision
        b = self._brake
        if alone and (to_line is None or not (gap > to_line and gap - to_line - path_length < self._room)):
            # the common case, without reading the leader's speed: `wanted` is safe even behind a
            # standing leader (no faster one lowers the bound below), and the leader cannot be a
            # queue past the junction that holds it (`_hold`'s test with the leader standing: the bound)
            c = gap - speed * dt / 2
            if c > 0.0 and wanted <= -b * dt / 2 + math.sqrt((b * dt / 2) ** 2 + 2 * b * c) + 1e-9:
                return wanted
        a_min = -b
        v_lead = self._as_braking(sumo.vehicle.getSpeed(leader)) if leader else 0.0
        limits = []  # (gap, speed of what is ahead, cause, always on its path)
        if leader:
            limits.append((gap, v_lead, leader, False))
        for g, v_ahead, other in beside:
            limits.append((g, v_ahead, other, True))
            if g < gap:
                gap, v_lead = g, v_ahead
        # the CAVs the loop tracks ahead on its path (bumper gaps): on its path whatever SUMO says
        tracked = []
        if lane_leader is not None:
            tracked.append((*lane_leader, "lane leader"))
        if lane_ahead is not None:
            tracked.append((lane_ahead[0], lane_ahead[1], f"lane ahead ({lane_ahead[2]})"))
        tracked += [(g, v_ahead, f"merging ({other})") for g, v_ahead, other in merging]
        for g, v_ahead, cause in tracked:
            t_gap = g - self.setup.sc.vehicle.min_gap_m - SAFETY_MARGIN_M
            t_v = self._as_braking(v_ahead)
            limits.append((t_gap, t_v, cause, True))
            if t_gap < gap:
                gap, v_lead = t_gap, t_v
        if to_line is not None:
            stop = self._hold(vid, speed, gap, v_lead, b, to_line, path_length, crossing_speed, hold, urgent)
            if stop is not None:
                limits.append((stop - SAFETY_MARGIN_M, 0.0, f"hold ({leader or 'junction'})", True))
        # each limit on its own (a closer but faster vehicle ahead does not lift a stop further on)
        binding = []
        for g, v_ahead, cause, mine in limits:
            if not math.isfinite(g):
                continue
            # largest v' with g - (v + v')/2 dt + v_ahead^2 / 2b >= v'^2 / 2b (ballistic step, then full
            # braking: cavsumo.kinematics.stopping_speed, inlined here and above in the per-CAV step)
            c = g - speed * dt / 2 + v_ahead * v_ahead / (2 * b)
            v_safe = max(0.0, -b * dt / 2 + math.sqrt((b * dt / 2) ** 2 + 2 * b * max(c, 0.0)))
            if wanted > v_safe + 1e-9 and (mine or self.tracker.on_my_path(vid, cause)):
                binding.append((v_safe, cause, g))  # else safe, or a foe on another lane: the schedule's business
        if not binding:
            return wanted
        v_safe, cause, g = min(binding)
        if following:
            return max(v_safe, speed + a_min * dt * 3)
        self.cut.add(vid)
        self.interventions += 1
        if len(self.log) < SAFETY_LOG_MAX:
            self.log.append(SafetyCut(t, vid, cause, g, wanted - v_safe))
        return max(v_safe, speed + a_min * dt * 3)  # never brake harder than SUMO's emergency rate

    def _same_way(self, leader: str, movement: int) -> bool:
        """Whether SUMO's leader is a CAV before its stop line on a path into the same outgoing
        lane: it faces the same exit and is held by it, and this one behind it then too."""
        lead = self.tracker.active.get(leader)
        if lead is None or lead.phase != APPROACH:
            return False
        return self._exit_lane[lead.movement] == self._exit_lane[movement]

    def _booked_ahead(self, vid: str, movement: int) -> int:
        """How many CAVs of this junction planned to cross before `vid` (all planned ones, for one
        not yet planned) are still before their stop line on paths into the outgoing lane of
        `movement`: each takes a body's room there before `vid` does. Counted once per step and
        lane (`_exit_full` then leaves room for them too: a CAV from another approach into the
        same lane, planned first, took the last room of a queue's tail on the DRT town while the
        CAV behind could no longer stop, which then stood in the junction in a foe's way)."""
        lane = self._exit_lane[movement]
        queue = self._booked.get(lane)
        if queue is None:
            active, exit_lane = self.tracker.active, self._exit_lane
            queue = self._booked[lane] = [
                v
                for v in self.tracker.order
                if (r := active.get(v)) is not None and r.phase == APPROACH and exit_lane[r.movement] == lane
            ]
        return queue.index(vid) if vid in queue else len(queue)

    def _near_background(self) -> int:
        """How many uncontrolled vehicles are near the junction this step."""
        return len(self.background.near) if self.background is not None else 0

    def _background_ahead(self, vid: str, movement: int, to_line: float) -> int:
        """How many uncontrolled vehicles in their zone, still before their stop line, may take a path
        into the outgoing lane of `movement`, except those behind `vid` on its own lane: SUMO drives
        them, and the CAVs are scheduled after them (cavsumo.sim.background), so each may take a
        body's room on that lane before `vid` (as a CAV planned first does: `_booked_ahead`). One in
        the junction already is counted with the bodies there (`_exit_full`)."""
        if self.background is None or not self.background.near:
            return 0
        lane, exit_lane = self._exit_lane[movement], self._exit_lane
        r = self.tracker.active.get(vid)
        approach = self.setup.model.movements[movement].approach
        count = 0
        for w in self.background.near:
            if not w.entered or w.distance <= 0.0 or not any(exit_lane[m] == lane for m in w.moves):
                continue
            if w.approach == approach and r is not None and w.lane == r.lane and w.distance > to_line:
                continue  # behind it on its lane: it comes after
            count += 1
        return count

    def _exit_full(self, movement: int, ahead: int = 0) -> bool:
        """Whether the outgoing lane of `movement` has no room for one more body: its last vehicle
        stands, or is slowed below the movement's crossing speed (by traffic further on; the
        approach's, also for a CAV restarted slower near its line) and braking fully would stop,
        too close to the junction for the bodies already in it on paths into that lane, the
        `ahead` vehicles that may enter that lane first (CAVs planned first, `_booked_ahead`, and
        uncontrolled ones, `_background_ahead`) and one more. SUMO's leader
        of a CAV before the junction is only the nearest vehicle ahead: one ahead on its lane that
        turns elsewhere hides the queue on its own way out until it is too close to stop."""
        lane = self._exit_lane[movement]
        tail = self._exits.get(lane, False)
        if tail is False:
            tail = self._exits[lane] = self._exit_tail(lane)
        if tail is None:
            return False
        rear_gap, v_tail, n_in = tail
        if v_tail >= self._slow_below[movement]:
            return False
        if n_in < 0:  # (counted only for a lane whose last vehicle is slow: rarely needed)
            n_in = sum(sumo.lane.getLastStepVehicleNumber(via) for via in self._into[lane])
            self._exits[lane] = (rear_gap, v_tail, n_in)
        return rear_gap + v_tail * v_tail / (2 * self._brake) - (n_in + ahead) * self._room < self._room

    def _exit_tail(self, lane: str) -> tuple[float, float, int] | None:
        """(gap past the junction net of the min gap, speed, -1: the vehicles in the junction on
        paths into `lane` not yet counted) of the last vehicle on `lane`, or None when it is empty."""
        ids = sumo.lane.getLastStepVehicleIDs(lane)  # (upstream first)
        if not ids:
            return None
        V = sumo.vehicle
        last = ids[0]
        rear_gap = V.getLanePosition(last) - self._body(last) - self.setup.sc.vehicle.min_gap_m - SAFETY_MARGIN_M
        return rear_gap, self._as_braking(V.getSpeed(last)), -1

    def _body(self, vid: str) -> float:
        """A vehicle's length (read from SUMO once)."""
        length = self._length.get(vid)
        if length is None:
            length = self._length[vid] = sumo.vehicle.getLength(vid)
        return length

    def _as_braking(self, v: float) -> float:
        """The speed a leader at `v` counts with: with uncontrolled vehicles any leader may brake at the
        emergency rate (SUMO's driver for a junction foe, a CAV for one of those), so the gap is kept
        to stop behind that."""
        return v * self.lead_scale if self.mixed else v

    def _beside(self, vid: str) -> list[tuple[float, float, str]]:
        """(gap, speed, id) of each vehicle ahead on another branch of a lane split in the zone whose
        body is still where the branches overlap: SUMO shows no leader across the branches
        (cavsumo.network.zones.LaneSplit)."""
        V = sumo.vehicle
        my_lane = V.getLaneID(vid)
        ahead = self.split_lanes.get(my_lane)
        if not ahead:
            return []
        pos = V.getLanePosition(vid)
        min_gap = self.setup.sc.vehicle.min_gap_m + SAFETY_MARGIN_M
        found = []
        way_on: list[str] | None = None
        for split, to_split, sure in ahead:
            s_own = pos - to_split  # the CAV's front from the split start (negative: before it)
            own = next((reach for lane, _, reach in split.branches if lane == my_lane), math.inf)
            if s_own >= own:  # past where its branch overlaps another
                continue
            if not sure:  # its lane also leads elsewhere: does its own way on pass the split?
                if way_on is None:
                    way_on = next((list(b[5]) for b in V.getBestLanes(vid) if b[0] == my_lane), [])
                if split.from_lane not in way_on:
                    continue
            for lane, start, reach in split.branches:
                for other in sumo.lane.getLastStepVehicleIDs(lane):
                    if other == vid:
                        continue
                    front = start + V.getLanePosition(other)
                    rear = front - self._body(other)
                    if front > s_own and rear < reach:
                        v = V.getSpeed(other)
                        found.append((rear - s_own - min_gap, self._as_braking(v), other))
        return found

    def _hold(
        self,
        vid: str,
        speed: float,
        gap: float,
        v_lead: float,
        b: float,
        to_line: float,
        path_length: float,
        crossing_speed: float,
        hold: bool,
        urgent: bool = False,
    ) -> float | None:
        """Where a CAV before the junction must stop (distance ahead) because it could not clear the
        junction (the vehicle ahead past it stands, or is slowed and braking fully would stop, leaving
        no room) or the planner holds it, or None. Traffic ahead that is merely slower with room to
        spare does not hold it: a CAV it slows down in the junction is scheduled from where it is,
        and holds the CAVs whose paths it blocks (cavsumo/sim/planning.py)."""
        veh = self.setup.sc.vehicle
        # a vehicle ahead past the stop line, standing or slowed below the CAV's crossing speed (by
        # traffic further on), that braking fully from now on (as a CAV may; SUMO's emergency rate
        # for an uncontrolled one, `_as_braking`) would stop leaving no room for the CAV's body
        # behind it: a CAV that entered could be stopped in the junction, in its foes' way
        blocked = (
            v_lead < max(crossing_speed - SLOWED_MPS, STANDING_MPS)
            and math.isfinite(gap)
            and gap > to_line
            and gap + v_lead * v_lead / (2 * b) - to_line - path_length < self._room
        )
        if blocked:
            self.blocked.add(vid)  # the planner waits for the exit to clear before it plans it again
        elif not hold:
            return None
        braking = speed * speed / (2 * b)
        at_hold = to_line - hold_distance(crossing_speed, veh.a_max)  # to the hold point
        if at_hold >= braking - STOP_SLACK_M:
            return max(at_hold, 0.0)
        if to_line >= braking - STOP_SLACK_M or (urgent and to_line >= braking / 3 - STOP_SLACK_M):
            return max(to_line, 0.0)
        return None
