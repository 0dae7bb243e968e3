"""Feasible admission: the runner's own point queue per approach (`[demand] admission`).

The head of an approach's queue is added to SUMO only when, appended to the current plan, it
can still keep every headway and its distance behind the last CAV on its lane
(cavsumo.scheduling.admission; docs/model.md "Feasible admission"). Otherwise it waits, and
its waiting time counts in its delay.
"""

from __future__ import annotations

import math

from cavsumo.control.base import Controller
from cavsumo.demand.poisson import VTYPE_ID, Arrival, Flow
from cavsumo.errors import InfeasibleError
from cavsumo.scheduling.admission import Candidate, Reservation, admission_time, planned_state, room_to_enter
from cavsumo.scheduling.bounds import earliest_trackable_arrival, latest_arrival
from cavsumo.scheduling.schedule import reserve
from cavsumo.sim import sumo
from cavsumo.sim.context import LoopSetup
from cavsumo.sim.planning import path_of
from cavsumo.sim.records import Admitted
from cavsumo.sim.tracker import ZoneTracker

ADMISSION_MARGIN_M = 1.0  # room the feasible point queue leaves beyond SUMO's insertion gap
ADMISSION_SLACK_S = 0.2  # ... and the least time an admitted CAV's arrival stays before its latest


class PointQueue:
    """Per approach, the CAVs that arrived and wait to be admitted into the control zone."""

    def __init__(
        self, setup: LoopSetup, tracker: ZoneTracker, *, controller: Controller, arrivals: dict[str, list[Arrival]]
    ) -> None:
        self.setup = setup
        self.tracker = tracker
        self.controller = controller
        self.queues = {a: list(reversed(q)) for a, q in arrivals.items()}  # next arrival last
        # approach -> the CAV added to SUMO, not yet in the zone
        self.admitting: dict[str, Admitted] = {}
        self.late = 0  # admitted CAVs SUMO inserted later than the next step

    def entered(self, vids: list[str], t: float) -> None:
        """CAVs that reached their zone at `t`: an admitted one frees its approach."""
        for vid in vids:
            for approach, admitted in self.admitting.items():
                if admitted.vid == vid:
                    del self.admitting[approach]
                    if t > admitted.t_step + 1.5 * self.setup.sc.run.step_s:
                        self.late += 1
                    break

    def _candidate(self, flow: Flow, t: float) -> Candidate:
        """The head of an approach's point queue as it would enter the zone at `t`."""
        setup = self.setup
        zone = setup.zones[flow.approach]
        mv = setup.movement_of[(setup.lanes_of[zone.edge_id][0], flow.to_edge)]
        lim, vc = setup.speeds[flow.approach]
        v0 = setup.sc.vehicle.entry_speed
        lo = t + earliest_trackable_arrival(
            distance=zone.length, speed=v0, crossing_speed=vc, v_max=lim.v_max, a_max=lim.a_max, a_min=lim.a_min
        )
        lo = max(lo, setup.floor(t, zone.length, v0))
        hi = t + latest_arrival(
            distance=zone.length, speed=v0, crossing_speed=vc, v_min=lim.v_min, a_max=lim.a_max, a_min=lim.a_min
        )
        uses = tuple((z, s / vc) for z, s in sorted(setup.conflicts.uses[mv.index], key=lambda p: p[1]))
        return Candidate(setup.lane_index[mv.from_lane], lo, hi, uses, setup.clearance(mv))

    def admit(self, t: float, dt: float) -> None:
        """Add the head of each approach's point queue to SUMO when, appended to the current plan,
        it can still keep every constraint."""
        tracker = self.tracker
        state = None
        for approach, queue in self.queues.items():
            if not queue or queue[-1].t > t + dt + 1e-9 or approach in self.admitting:
                continue
            arrival = queue[-1]
            flow = self.setup.routes[arrival.route_id]
            cand = self._candidate(flow, t + dt)
            if not self._room(cand.lane, dt):
                continue
            if state is None:
                planned = [
                    Reservation(
                        r.lane, r.t_arrive if not math.isnan(r.t_arrive) else r.planned, r.time_uses(), r.clearance
                    )
                    for r in tracker.active.values()
                    if not math.isnan(r.t_arrive) or r.planned is not None
                ]
                planned += [adm.reservation for adm in self.admitting.values()]
                state = planned_state(resource_free=tracker.resource_free, lane_last=tracker.lane_last, planned=planned)
            a = admission_time(state, cand, rear_headway=self.setup.rear_headway, slack_s=ADMISSION_SLACK_S)
            if a is None or not self._can_follow(flow, cand.lane, t + dt, a):
                continue  # it waits: nothing it could do in the zone would keep every headway and its distance
            queue.pop()
            sumo.vehicle.add(
                arrival.vid,
                arrival.route_id,
                typeID=VTYPE_ID,
                depart="now",
                departLane="first",
                departPos="0",
                departSpeed=f"{self.setup.sc.vehicle.entry_speed:g}",
            )
            tracker.intended[arrival.vid] = arrival.t
            res = Reservation(cand.lane, a, cand.uses, cand.clearance)
            self.admitting[approach] = Admitted(arrival.vid, res, t + dt)
            reserve(state, lane=res.lane, arrival=a, uses=res.uses, clearance=res.clearance)

    def _can_follow(self, flow: Flow, lane: int, t: float, a: float) -> bool:
        """Whether a CAV entering `lane` at `t` has a plan to arrive at `a` that keeps the rear-end
        distance behind the last CAV on it (and every speed and acceleration bound)."""
        queue = self.tracker.lane_queue.get(lane)
        if not queue:
            return True
        length = self.setup.zones[flow.approach].length
        path = path_of(self.tracker.active[queue[-1]], t, base=length)
        limits, vc = self.setup.speeds[flow.approach]
        try:
            self.controller.plan(
                t0=t,
                distance=length,
                speed=self.setup.sc.vehicle.entry_speed,
                final_speed=vc,
                limits=limits,
                leader=path,
                spacing=self.setup.spacing,
                arrival_time=a,
            )
        except InfeasibleError:  # RearEndInfeasible included
            return False
        return True

    def _room(self, lane: int, dt: float) -> bool:
        """Whether the last CAV on `lane` has left room to insert one at the entry speed now."""
        queue = self.tracker.lane_queue.get(lane)
        if not queue:
            return True
        last = self.tracker.active[queue[-1]]
        veh = self.setup.sc.vehicle
        gap = last.travelled + last.speed * dt - veh.length_m - veh.min_gap_m - ADMISSION_MARGIN_M
        return room_to_enter(
            gap=gap, leader_speed=last.speed, speed=veh.entry_speed, tau=self.setup.insert_tau, decel=-veh.a_min
        )

    def waiting(self, t: float) -> int:
        """CAVs in the point queue that had arrived by `t`."""
        return sum(1 for q in self.queues.values() for arr in q if arr.t <= t)
