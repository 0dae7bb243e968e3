"""The safety monitor: the last line of defence on every speed the loop sets, and the rear-end
gaps it watches (docs/controllers.md "The last line of defence").

Every speed goes through `safe_speed`: a CAV may never go faster than lets it stop behind
whatever is ahead on its route if that one brakes fully, and it does not enter the junction
while a standing queue leaves no room behind it past the junction (a network run's spillback
from a downstream junction: "don't block the box"). With a sound plan it never cuts;
each cut is counted (`interventions`). The rear-end gaps of same-lane CAVs are compared with
a time-gap barrier (the CBF-QP's, or 1.8 s for other controllers) and their minimum kept.
"""

from __future__ import annotations

import math

from cavsumo.sim import sumo
from cavsumo.sim.context import LoopSetup
from cavsumo.sim.records import SafetyCut
from cavsumo.sim.tracker import ZoneTracker

BARRIER_TOL_M = 0.05
# bumper gap the last line of defence keeps beyond SUMO's min gap (below which SUMO counts a collision)
SAFETY_MARGIN_M = 0.05
SAFETY_LOOKAHEAD_M = 200.0
SAFETY_LOG_MAX = 1000  # cuts kept in the record (all are counted)
STANDING_MPS = 0.5  # a vehicle ahead slower than this past the junction is a standing queue


class SafetyMonitor:
    """Speed cuts behind any vehicle ahead, and the rear-end gap and barrier minima."""

    def __init__(self, setup: LoopSetup, tracker: ZoneTracker) -> None:
        self.setup = setup
        self.tracker = tracker
        self.min_rear_gap = math.inf  # bumper to bumper, same lane (m)
        self.min_barrier = math.inf  # gap - min gap - phi * speed (m)
        self.barrier_violations = 0  # steps a follower was below the barrier by more than 5 cm
        self.interventions = 0
        self.log: list[SafetyCut] = []

    def observe(self, gap: float, speed: float) -> None:
        """A follower at `speed` is `gap` metres (bumper to bumper) behind its same-lane leader."""
        if gap < self.min_rear_gap:
            self.min_rear_gap = gap
        barrier = gap - self.setup.sc.vehicle.min_gap_m - self.setup.monitor_phi * speed
        if barrier < self.min_barrier:
            self.min_barrier = barrier
        if barrier < -BARRIER_TOL_M:
            self.barrier_violations += 1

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
    ) -> float:
        """`wanted`, or less so that the CAV can still stop behind whatever vehicle is ahead on its
        route (controlled or not) if that one brakes fully. Before the junction (`to_line`: its
        distance to the stop line, `path_length`: its path through the junction) a CAV whose exit
        is blocked by a standing queue stops at the line instead of entering the junction."""
        found = sumo.vehicle.getLeader(vid, SAFETY_LOOKAHEAD_M)
        if not found or not found[0]:
            return wanted
        leader, gap = found
        gap -= SAFETY_MARGIN_M  # getLeader's gap is net of the min gap, below which SUMO counts a collision
        a_min = self.setup.sc.vehicle.a_min
        b = -a_min
        v_lead = sumo.vehicle.getSpeed(leader)
        if to_line is not None and v_lead < STANDING_MPS and gap > to_line:
            veh = self.setup.sc.vehicle
            room = gap - to_line - path_length  # behind the standing vehicle, past the junction
            if room < veh.length_m + veh.min_gap_m and to_line >= speed * speed / (2 * b) - 0.5:
                gap, v_lead = to_line - SAFETY_MARGIN_M, 0.0  # do not block the junction: stop at the line
        # largest v' with gap - (v + v')/2 dt + v_lead^2 / 2b >= v'^2 / 2b (ballistic step, then full braking)
        c = gap - speed * dt / 2 + v_lead * v_lead / (2 * b)
        disc = (b * dt / 2) ** 2 + 2 * b * max(c, 0.0)
        v_safe = max(0.0, -b * dt / 2 + math.sqrt(disc))
        if wanted <= v_safe + 1e-9 or not self.tracker.on_my_path(vid, leader):
            return wanted  # safe, or a foe still on another lane of the junction: the schedule's business
        self.interventions += 1
        if len(self.log) < SAFETY_LOG_MAX:
            self.log.append(SafetyCut(t, vid, leader, gap, wanted - v_safe))
        return max(v_safe, speed + a_min * dt * 3)  # never brake harder than SUMO's emergency rate
