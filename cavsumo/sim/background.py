"""Uncontrolled (background) vehicles at one controlled junction (docs/networks.md "Background traffic").

SUMO drives them, with its own car following and right of way; the junction only watches them.
Each step it knows how far each one near the junction has to the stop line and how fast it
goes, so it knows the earliest time it could reach each conflict of its path: full acceleration
to the CAVs' v_max, which SUMO's driver cannot beat. Two rules keep the CAVs clear of them:

- **A fixed reservation.** At a decision every CAV whose path shares a conflict with one of them
  is scheduled after that one is expected to have cleared it (`floor`).
- **The last line of defence.** A CAV is held before the junction while one of them could reach
  a conflict the CAV shares before the CAV has cleared it (`blocks`).

Near the junction, one on a lane that takes it through without changing lanes keeps that lane
(`LaneLocks`): it then takes that lane's movement only, and it comes no sooner than what it
follows on that lane.

A CAV past the point where it can still stop crosses. So a junction takes the mix only where
no uncontrolled vehicle can appear (be inserted) so close that it reaches a conflict before such
a CAV has cleared it (`too_close`); cavsumo.network_run leaves the others to SUMO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cavsumo.demand.poisson import BACKGROUND_PREFIX, Flow, edge_of
from cavsumo.network.model import VEHICLE_WIDTH, Movement
from cavsumo.scheduling.bounds import earliest_arrival
from cavsumo.sim import sumo
from cavsumo.sim.context import LoopSetup
from cavsumo.sim.records import Tracked
from cavsumo.sim.tracker import incoming_lane

MARGIN_S = 1.0  # a CAV must have cleared a conflict this long before an uncontrolled vehicle could reach it
CLEAR_M = 2.0  # an uncontrolled vehicle's rear this far past the last point near a CAV's path has cleared it
NEAR_STEP_M = 0.25  # the centre lines are compared at this spacing
EXPECTED_ACCEL_SHARE = 0.5  # of a_max: how fast one is expected to clear its path (its reservation)
DIVERGE_M = 10.0  # paths that leave one lane overlap this far past the stop line
STANDING_MPS = 0.1  # one slower than this within AT_LINE_M of the stop line stands there
AT_LINE_M = 5.0
LEADER_LOOKAHEAD_M = 150.0  # how far ahead of one the vehicle it follows on its lane is looked for
CHAIN_DEPTH = 10  # the queue ahead of an uncontrolled vehicle is followed CHAIN_DEPTH + 1 vehicles deep


def is_background(vid: str) -> bool:
    return vid.startswith(BACKGROUND_PREFIX)


@dataclass
class Watched:
    """One uncontrolled vehicle on a route through the junction, for one of its passages."""

    vid: str
    passage: int  # index into its route's passages of this junction
    approach: str
    moves: tuple[int, ...]  # the movements it may take here (one per lane it may cross from; one once locked)
    to_edge: str  # where it leaves the junction
    path_m: float  # its longest path through the junction
    d0: float  # distance to the stop line when its odometer read odo0
    odo0: float
    distance: float = math.inf  # to the stop line now (negative: in the junction)
    speed: float = 0.0
    lane: int | None = None  # its approach lane, once it is on the approach edge
    read_at: float = -math.inf  # next time it could be near enough to matter
    entered: bool = False  # it has been inside the zone
    locked: bool = False  # it keeps its lane to the stop line (LaneLocks): `lane` and `moves` are sure
    ahead: str = ""  # once locked, the vehicle SUMO sees ahead of it on its lane ("" none)


class LaneLocks:
    """Lane changes turned off for uncontrolled vehicles near a controlled junction, shared by the
    junctions of a run: one watched by two junctions at once keeps its lock until both let go, and
    then gets back the lane-change mode it had."""

    def __init__(self) -> None:
        self.saved: dict[str, int] = {}  # vehicle -> its lane-change mode before the first lock
        self.holders: dict[str, set[str]] = {}  # vehicle -> the junctions that locked it

    def lock(self, vid: str, junction: str) -> None:
        if vid not in self.saved:
            self.saved[vid] = sumo.vehicle.getLaneChangeMode(vid)
            sumo.vehicle.setLaneChangeMode(vid, 0)
        self.holders.setdefault(vid, set()).add(junction)

    def release(self, vid: str, junction: str) -> None:
        held = self.holders.get(vid)
        if held is None:
            return
        held.discard(junction)
        if not held:
            del self.holders[vid]
            sumo.vehicle.setLaneChangeMode(vid, self.saved.pop(vid))

    def forget(self, vid: str) -> None:
        """It left the simulation."""
        self.holders.pop(vid, None)
        self.saved.pop(vid, None)


class BackgroundWatch:
    """The uncontrolled vehicles whose routes cross one controlled junction: where each is and
    when it could reach the junction's conflicts."""

    def __init__(
        self,
        setup: LoopSetup,
        passages: dict[str, tuple[Flow, ...]],
        *,
        yields: frozenset[tuple[int, int]] = frozenset(),
        locks: LaneLocks | None = None,
    ) -> None:
        self.setup = setup
        self.passages = passages
        self.locks = LaneLocks() if locks is None else locks
        self.junction = setup.model.junction_id
        self.yields = yields  # (movement, movement it must yield to) under SUMO's right of way
        veh = setup.sc.vehicle
        self.a_max, self.v_max, self.length, self.min_gap = veh.a_max, veh.v_max, veh.length_m, veh.min_gap_m
        self.watched: dict[str, Watched] = {}
        self.near: list[Watched] = []
        uses = setup.conflicts.uses
        n = len(uses)
        # (CAV movement, its movement) -> shared conflicts: (resource, CAV's offset m, its offset m)
        self.shared: dict[tuple[int, int], tuple[tuple[int, float, float], ...]] = {}
        for a in range(n):
            for b in range(n):
                theirs = dict(uses[b])
                self.shared[a, b] = tuple((z, off, theirs[z]) for z, off in uses[a] if z in theirs)
        movements = setup.model.movements
        paths = [_centre_line(m, 0.0) for m in movements]
        cav_paths = [_centre_line(m, -self.length) for m in movements]
        # (CAV movement, its movement) -> how far along its path it still comes within a body's
        # width of the CAV's path (at least its last shared conflict): its rear past that (plus
        # CLEAR_M) has cleared the CAV's way
        self.clear_at = {
            (a, b): max(_last_near(paths[b], movements[b].path_length, cav_paths[a]), max(o for *_, o in shared))
            for (a, b), shared in self.shared.items()
            if shared
        }
        self.moves_of: dict[tuple[str, str], tuple[int, ...]] = {}
        for m in setup.model.movements:
            key = (m.approach, edge_of(m.to_lane))
            self.moves_of[key] = self.moves_of.get(key, ()) + (m.index,)
        self.path_of = {m.index: m.path_length for m in setup.model.movements}
        self.approach_of = {m.index: m.approach for m in setup.model.movements}
        # no CAV takes longer than this from where it can still stop to clearing its path: an
        # uncontrolled vehicle farther away than v_max times this cannot matter yet
        self.commit_s = self.commit_time() + MARGIN_S
        self.horizon_m = self.v_max * self.commit_s + max(self.path_of.values())

    def committed(self, cav: Movement, offset: float) -> float:
        """How long a CAV on `cav` takes from the last point where it can stop before the line to
        having cleared the conflict `offset` m past it: (braking distance at v_max + offset) at the
        crossing speed, plus the lateral headway."""
        limits, vc = self.setup.speeds[cav.approach]
        stop = limits.v_max**2 / (2 * -self.setup.sc.vehicle.a_min)
        return (stop + offset) / vc + self.setup.clearance(cav)

    def commit_time(self) -> float:
        """The longest a CAV takes from the last point where it can stop to having cleared its path."""
        return max(self.committed(m, m.path_length) for m in self.setup.model.movements)

    def too_close(self, start_m: float, approach: str, to_edge: str) -> bool:
        """Whether an uncontrolled vehicle inserted `start_m` before this approach's stop line (at
        v_max) could reach a conflict before a CAV that could no longer stop has cleared it."""
        return any(
            (start_m + off_them) / self.v_max < self.committed(cav, off_cav) + MARGIN_S
            for m in self.moves_of.get((approach, to_edge), ())
            for cav in self.setup.model.movements
            for _, off_cav, off_them in self.shared[cav.index, m]
        )

    # ---- each step ----------------------------------------------------------------
    def depart(self, vid: str) -> None:
        """An uncontrolled vehicle was inserted: watch it if its route crosses this junction."""
        passages = self.passages.get(sumo.vehicle.getRouteID(vid))
        if passages:
            self._start(vid, passages, 0)

    def _start(self, vid: str, passages: tuple[Flow, ...], k: int) -> None:
        V = sumo.vehicle
        flow = passages[k]
        zone = self.setup.zones[flow.approach]
        d0 = V.getDrivingDistance(vid, zone.edge_id, self.setup.edge_length[zone.edge_id])
        if not 0.0 <= d0 < 1e7:  # SUMO finds no such edge ahead (its INVALID_DOUBLE_VALUE)
            self.watched.pop(vid, None)
            return
        moves = self.moves_of.get((flow.approach, flow.to_edge), ())
        self.watched[vid] = Watched(
            vid=vid,
            passage=k,
            approach=flow.approach,
            moves=moves,
            to_edge=flow.to_edge,
            path_m=max((self.path_of[m] for m in moves), default=0.0),
            d0=d0,
            odo0=V.getDistance(vid),
        )

    def update(self, t: float, departed: tuple[str, ...], gone: set[str]) -> bool:
        """Read where the watched vehicles are; True when one entered the control zone this step
        (the strategy then schedules around it)."""
        for vid in departed:
            if is_background(vid):
                self.depart(vid)
        for vid in gone:
            self.watched.pop(vid, None)
            self.locks.forget(vid)
        self.near = []
        if not self.watched:
            return False
        V = sumo.vehicle
        entered = False
        done = []
        for vid, w in self.watched.items():
            if t < w.read_at:
                continue
            try:
                d = w.d0 - (V.getDistance(vid) - w.odo0)
                v = V.getSpeed(vid)
            except sumo.TraCIException:
                done.append(vid)
                continue
            w.distance, w.speed = d, v
            if d < -(w.path_m + self.length + CLEAR_M):  # past the junction
                done.append(vid)
                continue
            if d > self.horizon_m:  # not yet: read again when it could first be within reach
                w.read_at = t + (d - self.horizon_m) / self.v_max
                continue
            zone = self.setup.zones[w.approach]
            if d > 0 and not w.locked:
                self._lock(w, zone.edge_id)
                if not w.locked and V.getRoadID(vid) == zone.edge_id:
                    w.lane = self.setup.lane_index.get(V.getLaneID(vid), w.lane)
            # what it follows holds it back only where it cannot change lanes to pass it
            found = V.getLeader(vid, LEADER_LOOKAHEAD_M) if d > 0 and w.locked else None
            w.ahead = found[0] if found and found[0] else ""
            if d <= zone.length and not w.entered:
                w.entered = entered = True
            self.near.append(w)
        for vid in done:
            w = self.watched.pop(vid)
            if w.locked and vid not in gone:
                try:
                    self.locks.release(vid, self.junction)
                except sumo.TraCIException:  # it left the simulation
                    self.locks.forget(vid)
            passages = self.passages.get(V.getRouteID(vid)) if vid not in gone else None
            if passages and w.passage + 1 < len(passages):
                try:
                    self._start(vid, passages, w.passage + 1)
                except sumo.TraCIException:
                    pass
        return entered

    def _lock(self, w: Watched, edge_id: str) -> None:
        """Lock w's lane if it takes it through the junction without changing lanes: its movement
        is then that lane's."""
        lane = incoming_lane(w.vid, edge_id)
        mv = self.setup.movement_of.get((lane, w.to_edge)) if lane else None
        if mv is None:
            return
        self.locks.lock(w.vid, self.junction)
        w.locked = True
        w.lane = self.setup.lane_index[mv.from_lane]
        w.moves = (mv.index,)
        w.path_m = mv.path_length

    # ---- what the CAVs keep clear of ------------------------------------------------
    def _foes(self, r: Tracked):
        """The watched vehicles near the junction that r must keep clear of, each with the
        conflicts they share and the distance it has still to go until it has cleared r's path
        (its rear past the last point of its path within a body's width of r's): not one behind r
        on its lane (that one follows r), nor one that has cleared r's path. One ahead of r on its
        own path is one too: r enters once it has cleared it, so that it cannot slow r down
        inside the junction, past r's reservation."""
        to_line = r.zone_length - r.travelled
        approach = self.approach_of[r.movement]
        for w in self.near:
            same_lane = w.approach == approach and (w.lane is None or w.lane == r.lane)
            if same_lane and w.distance > to_line:
                continue
            shared = [s for m in w.moves for s in self.shared[r.movement, m]]
            near = max((self.clear_at[r.movement, m] for m in w.moves if (r.movement, m) in self.clear_at), default=0.0)
            if same_lane and w.distance <= 0 and r.movement not in w.moves:
                shared.append((-1, 0.0, DIVERGE_M))  # ahead of r from its lane, in the junction on another path
                near = max(near, DIVERGE_M)
            left = w.distance + near + self.length + CLEAR_M
            if shared and left >= 0:
                yield w, shared, left

    def reach(self, w: Watched, distance: float, t: float) -> float:
        """The earliest w could be `distance` m past where it is (full acceleration to v_max)."""
        return t + earliest_arrival(distance=distance, speed=w.speed, v_max=self.v_max, a_max=self.a_max)

    def leader_bound(self, w: Watched, t: float, cav_bound, r: Tracked) -> float | None:
        """The earliest stop-line arrival of what w follows on its locked lane: the latest of the
        uncontrolled vehicles queued ahead of it that keep that lane too (or are in the junction)
        and of the CAV at their head, `cav_bound(vid)` (-inf: no CAV on its approach; None: w is
        kept behind it). -inf: nothing holds w back; None: it is kept behind a CAV, or behind one
        that waits at the stop line for r."""
        out = -math.inf
        for depth in range(CHAIN_DEPTH + 2):
            if not w.ahead:
                return out
            ahead = self.watched.get(w.ahead)
            if ahead is None or depth > CHAIN_DEPTH:
                lead = cav_bound(w.ahead) if ahead is None else -math.inf
                return None if lead is None else max(out, lead)
            if not ahead.locked and ahead.distance > 0:
                return out  # it may change lanes: what is ahead of it need not hold w back
            if self.yielding(ahead, r):
                return None
            out = max(out, self.reach(ahead, max(ahead.distance, 0.0), t))
            w = ahead
        return out

    def yielding(self, w: Watched, r: Tracked) -> bool:
        """Whether w waits at the stop line for r: it stands there, and SUMO's right of way makes
        every path it may take yield to r's (it stays until r has passed)."""
        return (
            w.speed < STANDING_MPS
            and 0 < w.distance <= AT_LINE_M
            and all((m, r.movement) in self.yields for m in w.moves)
        )

    def blocks(self, r: Tracked, t: float, arrival: float, cav_bound) -> bool:
        """Whether an uncontrolled vehicle could reach a conflict of r's path before r, arriving at
        the stop line at `arrival`, has cleared it (and has not cleared it itself). `cav_bound`:
        see `leader_bound` (None there: w is kept behind a CAV, r need not wait for it)."""
        for w, shared, _ in self._foes(r):
            if self.yielding(w, r):
                continue
            behind = self.leader_bound(w, t, cav_bound, r)
            if behind is None:
                continue
            for _, off_cav, off_them in shared:
                reach = max(
                    self.reach(w, w.distance + off_them, t),
                    behind + (off_them + self.length + self.min_gap) / self.v_max,
                )
                if arrival + off_cav / r.vc + r.clearance + MARGIN_S > reach:
                    return True
        return False

    def clear_time(self, r: Tracked, arrival: float) -> float:
        """When r, arriving at `arrival`, has cleared every conflict of its path (plus the margin)."""
        last = max((off for _, off in r.uses), default=0.0)
        return arrival + last / r.vc + r.clearance + MARGIN_S

    def floor(self, r: Tracked, t: float, earliest: float) -> float:
        """The earliest stop-line arrival a strategy may plan for r: after every uncontrolled vehicle
        with nothing ahead of it that shares a conflict with r's path is expected to have cleared it
        (its reservation; one following another vehicle comes after that one). Not one that r,
        arriving at its `earliest`, clears the conflict before: r may go first."""
        out = -math.inf
        for w, shared, left in self._foes(r):
            if w.ahead or self.yielding(w, r):
                continue  # it follows another vehicle: it comes after that one
            for _, off_cav, off_them in shared:
                reach = self.reach(w, w.distance + off_them, t)
                if earliest + off_cav / r.vc + r.clearance + MARGIN_S <= reach:
                    continue
                cleared = t + earliest_arrival(
                    distance=left, speed=w.speed, v_max=self.v_max, a_max=EXPECTED_ACCEL_SHARE * self.a_max
                )
                out = max(out, cleared - off_cav / r.vc)
        return out


def _centre_line(m: Movement, start: float) -> np.ndarray:
    """Points of a movement's centre line every NEAR_STEP_M or less, from `start` m past its stop
    line (negative: before it, back along the incoming lane) to its path's end."""
    n = max(math.ceil((m.path_length - start) / NEAR_STEP_M), 1)
    return np.array([m.position(start + k * (m.path_length - start) / n) for k in range(n + 1)])


def _last_near(theirs: np.ndarray, length: float, cav: np.ndarray) -> float:
    """The furthest point (m along a path of `length` m, its centre line `theirs`) within a body's
    width of the centre line `cav` of a CAV's path: a body there still overlaps a CAV on its path
    sideways (a shallow crossing keeps the two close long past the crossing point)."""
    gaps = np.hypot(theirs[:, None, 0] - cav[None, :, 0], theirs[:, None, 1] - cav[None, :, 1]).min(axis=1)
    close = np.flatnonzero(gaps < VEHICLE_WIDTH)
    return float(close[-1] * length / (len(theirs) - 1)) if close.size else 0.0
