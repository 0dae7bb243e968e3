"""The libsumo step loop: zone detection, strategy calls, control, and measurements.

Each step: read every controlled CAV's odometer and speed, detect control-zone entry
(insertion at the zone start), stop-line arrival, resource passages and junction exit;
call the strategy on its trigger; turn each CAV's planned arrival into an acceleration
with the controller and apply it with setSpeed (ballistic stepping, speed mode 32).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

from cavsumo.checkpoints import checkpoint
from cavsumo.config import Scenario
from cavsumo.control.analytic import Limits, Trajectory
from cavsumo.control.base import Controller
from cavsumo.control.following import LeaderPath, RearEndInfeasible, constant_speed, keeps_distance
from cavsumo.demand.poisson import VTYPE_ID, Arrival, Flow, edge_of
from cavsumo.errors import InfeasibleError, SimulationError
from cavsumo.network.clearance import needed_clearance
from cavsumo.network.model import ConflictModel, IntersectionModel
from cavsumo.network.zones import ControlZone, approach_speeds
from cavsumo.scheduling.admission import Candidate, Reservation, admission_time, planned_state, room_to_enter
from cavsumo.scheduling.bounds import earliest_arrival, earliest_trackable_arrival, latest_arrival
from cavsumo.scheduling.schedule import SchedulingProblem, feasible, reserve
from cavsumo.sim import sumo
from cavsumo.strategies.base import CrossingPlan, Strategy, ZoneSnapshot, ZoneVehicle, append_new

APPROACH, JUNCTION, DONE = 0, 1, 2
MONITOR_PHI_S = 1.8  # reaction time of the rear-end barrier monitored for every controller
BARRIER_TOL_M = 0.05
TRACKING_TOL_M = 0.1  # a CAV this far off its planned position gets its plan re-solved
SPACING_MARGIN_M = 0.5  # planned standstill gap beyond SUMO's min gap (which SUMO's collision check uses)
SAFETY_MARGIN_M = (
    0.05  # bumper gap the last line of defence keeps beyond SUMO's min gap (below which SUMO counts a collision)
)
SAFETY_LOOKAHEAD_M = 200.0
FOLLOW_REACTION_S = 0.5  # least delay of a follower's shadow path behind its leader's
ADMISSION_MARGIN_M = 1.0  # room the feasible point queue leaves beyond SUMO's insertion gap
ADMISSION_SLACK_S = 0.2  # ... and the least time an admitted CAV's arrival stays before its latest
REAR_END_STEP_S, REAR_END_SEARCH_S = 0.5, 10.0  # later arrivals tried when none keeps the distance


@dataclass
class Tracked:
    """Mutable per-CAV record kept by the loop (the measurements come from here)."""

    vid: str
    movement: int
    lane: int
    zone_length: float
    path_length: float
    odo0: float
    t_intended: float
    t_enter: float
    sigma: float
    sigma_hat: float
    uses: tuple[tuple[int, float], ...]  # (resource, offset m) sorted by offset
    clearance: float
    limits: Limits
    vc: float  # crossing speed of this CAV's approach
    phase: int = APPROACH
    planned: float | None = None
    trajectory: Trajectory | None = None
    plan_changes: int = 0
    travelled: float = 0.0
    speed: float = 0.0
    t_arrive: float = math.nan
    t_exit: float = math.nan
    energy: float = 0.0
    fuel_mg: float = 0.0
    passed: int = 0  # resources already passed
    fallbacks: int = 0
    traj_x0: float = 0.0  # distance travelled when the current trajectory was planned
    behind: float = -math.inf  # earliest arrival found to keep the distance behind its leader
    floor: float = -math.inf  # vehicle.earliest_arrival = "entry_speed": no sooner than at the entry speed

    def time_uses(self) -> tuple[tuple[int, float], ...]:
        """`uses` as (resource, time offset s from the stop line) at the crossing speed."""
        return tuple((z, s / self.vc) for z, s in self.uses)


@dataclass
class RunRecord:
    """Everything the loop measured; `cavsumo.results` turns it into files."""

    tracked: list[Tracked]
    decisions: list[tuple[float, str, int, float, int, float]]
    passages: list[tuple[int, float, str, float]]  # resource, time, vehicle, clearance after it
    not_inserted: int
    steps: int
    wall_s: float
    infeasible_plans: int
    min_rear_gap_m: float = math.inf
    min_rear_barrier_m: float = math.inf
    barrier_violations: int = 0
    tracking_replans: int = 0
    controller_fallbacks: int = 0
    trajectories: list[tuple[float, str, int, float, float]] | None = None
    uncontrolled: int = 0
    safety_interventions: int = 0
    safety_log: list[tuple[float, str, str, float, float]] | None = None  # t, vehicle, leader, gap m, speed cut m/s
    rear_end_plans: int = 0  # plans that needed the constrained (leader-following) arc
    rear_end_unresolved: int = 0  # plans left unconstrained because no arc behind the leader met the arrival
    lost: int = 0  # CAVs that left SUMO while controlled (teleport, removal)
    admission: str = "insertion"  # the point queue: SUMO's insertion, or the runner's feasible admission
    admission_late: int = 0  # feasible admission: CAVs SUMO inserted later than the step they were admitted for
    plans_rejected: int = 0  # strategy plans with a CAV past its latest arrival (the current plan was kept)
    status: str = "complete"  # or "partial" (interrupted) / "failed" (SUMO error): what was measured until then
    error: str = ""


class Interrupts:
    """SIGINT (Ctrl-C) from SUMO's start until the run directory is committed (docs/reliability.md).

    While installed, a SIGINT sets `hit`. Inside the step loop (`immediate`) it also raises
    KeyboardInterrupt at once, which the loop turns into a "partial" record (results so far);
    anywhere else the code checks `hit` where stopping is safe, so a Ctrl-C never lands between
    the loop and the commit, where it would lose or half-write what was measured.
    Not installed outside the main thread (Python runs signal handlers there only) nor where the
    process ignores SIGINT on purpose (the CLI always handles it: cavsumo.cli.main).
    """

    def __init__(self) -> None:
        self.hit = False
        self.immediate = False
        self._previous = None
        self._installed = False

    def __enter__(self) -> Interrupts:
        import signal
        import threading

        if (
            threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN
        ):
            self._previous = signal.signal(signal.SIGINT, self._on_sigint)
            self._installed = True
        return self

    def __exit__(self, *exc) -> None:
        import signal

        if self._installed:
            self._installed = False
            signal.signal(signal.SIGINT, self._previous if self._previous is not None else signal.default_int_handler)

    def _on_sigint(self, signum, frame) -> None:
        self.hit = True
        if self.immediate:
            self.immediate = False  # once: a second Ctrl-C cannot cut short the saving of the first
            raise KeyboardInterrupt


INTERRUPTED = "interrupted (Ctrl-C)"


def _interp(t_prev: float, x_prev: float, v_prev: float, v_now: float, dt: float, target: float) -> float:
    """Time within a ballistic step at which position reaches `target`."""
    u = (v_now - v_prev) / dt
    dx = target - x_prev
    if abs(u) < 1e-12:
        tau = dx / v_prev if v_prev > 0 else dt
    else:
        disc = v_prev * v_prev + 2 * u * dx
        tau = (-v_prev + math.sqrt(max(disc, 0.0))) / u
    return t_prev + min(max(tau, 0.0), dt)


class Runner:
    """One simulation: owns the strategy, controller and the per-CAV records."""

    def __init__(
        self,
        *,
        scenario: Scenario,
        model: IntersectionModel,
        zones: dict[str, ControlZone],
        routes: dict[str, Flow],
        strategy: Strategy,
        controller: Controller,
        arrivals: dict[str, list[Arrival]] | None = None,
    ) -> None:
        self.sc = scenario
        # feasible admission: the runner's own point queue per approach (None: SUMO inserts the flows)
        self.point_queue = {a: list(reversed(q)) for a, q in arrivals.items()} if arrivals is not None else None
        # approach -> the CAV added to SUMO, not yet in the zone: (id, its reservation, the step it was added for)
        self.admitting: dict[str, tuple[str, Reservation, float]] = {}
        self.intended: dict[str, float] = {}  # point-queue arrival time of the CAVs the runner added
        self.model = model
        self.zones = zones
        self.routes = routes
        self.pending: dict[str, tuple[Flow, float, float, float]] = {}
        self.uncontrolled = 0
        self.movement_of = {(m.from_lane, edge_of(m.to_lane)): m for m in model.movements}
        self.lanes_of = {a.edge_id: a.lane_ids for a in model.approaches}
        self.strategy = strategy
        self.controller = controller
        veh = scenario.vehicle
        # planned speeds per approach: the vehicle's, capped by the road's limit on a custom net
        road = scenario.network.custom and scenario.network.road_speeds
        self.speeds: dict[str, tuple[Limits, float]] = {}
        for name, zone in zones.items():
            vmax, vc = approach_speeds(zone, v_max=veh.v_max, crossing_speed=veh.crossing_speed, road_speeds=road)
            self.speeds[name] = (
                Limits(v_min=min(veh.v_min, vmax / 2), v_max=vmax, a_min=veh.a_min, a_max=veh.a_max),
                vc,
            )
        self.spacing = veh.length_m + veh.min_gap_m + SPACING_MARGIN_M  # the paper's rear-end distance l
        # a lateral headway never shorter than the time a body blocks the conflict (docs/model.md)
        self.body_clearance = needed_clearance(
            model,
            speeds={m.index: self.speeds[m.approach][1] for m in model.movements},
            length=veh.length_m,
            min_gap=veh.min_gap_m + SPACING_MARGIN_M,
        )
        self.conflicts: ConflictModel = model.conflict_model(scenario.network.conflict_model_name())
        lanes = [lane for a in model.approaches for lane in a.lane_ids]
        self.lane_index = {lane: i for i, lane in enumerate(lanes)}
        self.lane_length: dict[str, float] = {}  # filled from SUMO on first use
        self.edge_length = {a.edge_id: a.zone_length for a in model.approaches}
        self.active: dict[str, Tracked] = {}
        # CAVs past the junction hold their crossing speed until their route ends there (the
        # outgoing edge): no SUMO car-following with other time gaps closes in on the junction
        self.exiting: dict[str, Tracked] = {}
        self.junction_lanes = {lane for m in model.movements for lane in m.via}
        self.order: list[str] = []  # current plan order (vehicle ids)
        self.done: list[Tracked] = []
        self.decisions: list[tuple[float, str, int, float, int, float]] = []
        self.trajectory_rows: list[tuple[float, str, int, float, float]] | None = (
            [] if scenario.run.trajectories else None
        )
        self.passages: list[tuple[int, float, str, float]] = []
        self.infeasible_plans = 0
        # reservations left by CAVs that exited: resource free times and last arrival per lane
        self.resource_free = [-math.inf] * len(self.conflicts.resources)
        self.lane_last: dict[int, float] = {}
        self.lane_queue: dict[int, list[str]] = {}  # CAVs per lane in physical order
        # a controller with a space barrier needs that gap at the stop line too
        phi = controller.time_gap_s
        self.rear_headway = scenario.headway.rear_s
        slowest = min(vc for _, vc in self.speeds.values())
        if phi is not None:
            self.rear_headway = max(self.rear_headway, phi + (veh.length_m + veh.min_gap_m) / slowest)
        # a follower crossing the stop line the rear headway after its leader must be able to follow
        # it at the planned spacing with some reaction time (cavsumo.control.following)
        # (plus the time a CAV brakes at full rate from v_max to a lower crossing speed: while it
        # does, the point where it could stop stands still, and the CAV behind must not close in)
        braking = max((lim.v_max - vc) / -lim.a_min for lim, vc in self.speeds.values())
        self.rear_headway = max(self.rear_headway, self.spacing / slowest + FOLLOW_REACTION_S + braking)
        self.monitor_phi = phi if phi is not None else MONITOR_PHI_S
        self.insert_tau = phi if phi is not None else 1.0  # the CAV type's tau (cavsumo.demand.poisson.write_routes)
        self.admission_late = 0  # admitted CAVs SUMO inserted later than the next step
        self.plans_rejected = 0  # strategy plans with a CAV past its latest arrival, replaced by the current plan
        self.min_rear_gap = math.inf
        self.min_barrier = math.inf
        self.barrier_violations = 0
        self.tracking_replans = 0
        self.safety_interventions = 0
        self.safety_log: list[tuple[float, str, str, float, float]] = []
        self.rear_end_plans = 0
        self.rear_end_unresolved = 0
        self.lost = 0

    # ---- entry --------------------------------------------------------------------
    def _depart(self, vid: str) -> None:
        """A CAV was inserted: remember how far it has to its approach's stop line."""
        V = sumo.vehicle
        flow = self.routes[V.getRouteID(vid)]
        zone = self.zones[flow.approach]
        d0 = V.getDrivingDistance(vid, zone.edge_id, self.edge_length[zone.edge_id])
        intended = self.intended.pop(vid, None)
        if intended is None:
            intended = V.getDeparture(vid) - V.getDepartDelay(vid)
        self.pending[vid] = (flow, d0, V.getDistance(vid), intended)

    def _incoming_lane(self, vid: str, edge_id: str) -> str | None:
        """The lane at the stop line the CAV will use without changing lanes (None: it still must)."""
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

    def _enter(self, vid: str, t: float) -> Tracked | None:
        """Take control of a CAV that reached its control zone (None: not yet on a usable lane)."""
        V = sumo.vehicle
        flow, _, _, t_intended = self.pending[vid]
        zone = self.zones[flow.approach]
        lane_id = self._incoming_lane(vid, zone.edge_id)
        mv = self.movement_of.get((lane_id, flow.to_edge)) if lane_id else None
        if mv is None:
            return None
        del self.pending[vid]
        admitted = self.admitting.get(flow.approach)
        if admitted is not None and admitted[0] == vid:
            del self.admitting[flow.approach]
            if t > admitted[2] + 1.5 * self.sc.run.step_s:
                self.admission_late += 1
        V.setSpeedMode(vid, sumo.SPEED_MODE_CONTROLLED)
        if len(self.lanes_of[zone.edge_id]) > 1:
            V.setLaneChangeMode(vid, 0)  # lane-level order: no lane changes inside the zone
        length = self.lane_length.get(lane_id)
        if length is None:
            length = self.lane_length[lane_id] = sumo.lane.getLength(lane_id)
        dist = V.getDrivingDistance(vid, zone.edge_id, length, int(lane_id.rsplit("_", 1)[1]))
        speed = V.getSpeed(vid)
        veh = self.sc.vehicle
        limits, vc = self.speeds[flow.approach]
        sigma = t + earliest_arrival(distance=dist, speed=speed, v_max=limits.v_max, a_max=veh.a_max)
        sigma_hat = t + earliest_trackable_arrival(
            distance=dist, speed=speed, crossing_speed=vc, v_max=limits.v_max, a_max=veh.a_max, a_min=veh.a_min
        )
        rec = Tracked(
            vid=vid,
            movement=mv.index,
            lane=self.lane_index[mv.from_lane],
            zone_length=dist,
            path_length=mv.path_length,
            odo0=V.getDistance(vid),
            t_intended=t_intended,
            t_enter=t,
            sigma=sigma,
            sigma_hat=sigma_hat,
            uses=tuple(sorted(self.conflicts.uses[mv.index], key=lambda p: p[1])),
            clearance=max(self.sc.headway.lateral(mv.turn), self.body_clearance[mv.index]),
            limits=limits,
            vc=vc,
            speed=speed,
            floor=self._floor(t, dist, speed),
        )
        self.active[vid] = rec
        self.lane_queue.setdefault(rec.lane, []).append(vid)
        return rec

    def _floor(self, t: float, distance: float, speed: float) -> float:
        """The earliest arrival a strategy may plan beyond the physical one (vehicle.earliest_arrival)."""
        if self.sc.vehicle.earliest_arrival == "entry_speed" and speed > 0:
            return t + distance / speed
        return -math.inf

    def _arrivals(self, t: float) -> list[str]:
        """Insert new CAVs and take control of those that reached their zone this step."""
        for vid in sumo.simulation.getDepartedIDList():
            self._depart(vid)
        if not self.pending:
            return []
        get_distance = sumo.vehicle.getDistance
        entered = []
        gone = []
        for vid, (flow, d0, odo0, _) in self.pending.items():
            try:
                d = d0 - (get_distance(vid) - odo0)
            except sumo.TraCIException:  # left the network uncontrolled (never found a usable lane)
                gone.append(vid)
                continue
            if d <= self.zones[flow.approach].length + 1e-6:
                entered.append(vid)
        for vid in gone:
            del self.pending[vid]
            self.uncontrolled += 1
        return [vid for vid in entered if self._enter(vid, t) is not None]

    def _candidate(self, flow: Flow, t: float) -> Candidate:
        """The head of an approach's point queue as it would enter the zone at `t`."""
        zone = self.zones[flow.approach]
        mv = self.movement_of[(self.lanes_of[zone.edge_id][0], flow.to_edge)]
        lim, vc = self.speeds[flow.approach]
        v0 = self.sc.vehicle.entry_speed
        lo = t + earliest_trackable_arrival(
            distance=zone.length, speed=v0, crossing_speed=vc, v_max=lim.v_max, a_max=lim.a_max, a_min=lim.a_min
        )
        lo = max(lo, self._floor(t, zone.length, v0))
        hi = t + latest_arrival(
            distance=zone.length, speed=v0, crossing_speed=vc, v_min=lim.v_min, a_max=lim.a_max, a_min=lim.a_min
        )
        uses = tuple((z, s / vc) for z, s in sorted(self.conflicts.uses[mv.index], key=lambda p: p[1]))
        clearance = max(self.sc.headway.lateral(mv.turn), self.body_clearance[mv.index])
        return Candidate(self.lane_index[mv.from_lane], lo, hi, uses, clearance)

    def _admit(self, t: float, dt: float) -> None:
        """Feasible admission: add the head of each approach's point queue to SUMO when, appended
        to the current plan, it can still keep every constraint (cavsumo.scheduling.admission)."""
        state = None
        for approach, queue in self.point_queue.items():  # type: ignore[union-attr]
            if not queue or queue[-1].t > t + dt + 1e-9 or approach in self.admitting:
                continue
            arrival = queue[-1]
            flow = self.routes[arrival.route_id]
            cand = self._candidate(flow, t + dt)
            if not self._room(cand.lane, dt):
                continue
            if state is None:
                planned = [
                    Reservation(
                        r.lane, r.t_arrive if not math.isnan(r.t_arrive) else r.planned, r.time_uses(), r.clearance
                    )
                    for r in self.active.values()
                    if not math.isnan(r.t_arrive) or r.planned is not None
                ]
                planned += [res for _, res, _ in self.admitting.values()]
                state = planned_state(resource_free=self.resource_free, lane_last=self.lane_last, planned=planned)
            a = admission_time(state, cand, rear_headway=self.rear_headway, slack_s=ADMISSION_SLACK_S)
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
                departSpeed=f"{self.sc.vehicle.entry_speed:g}",
            )
            self.intended[arrival.vid] = arrival.t
            res = Reservation(cand.lane, a, cand.uses, cand.clearance)
            self.admitting[approach] = (arrival.vid, res, t + dt)
            reserve(state, lane=res.lane, arrival=a, uses=res.uses, clearance=res.clearance)

    def _can_follow(self, flow: Flow, lane: int, t: float, a: float) -> bool:
        """Whether a CAV entering `lane` at `t` has a plan to arrive at `a` that keeps the rear-end
        distance behind the last CAV on it (and every speed and acceleration bound)."""
        queue = self.lane_queue.get(lane)
        if not queue:
            return True
        length = self.zones[flow.approach].length
        path = self._path_of(self.active[queue[-1]], t, base=length)
        limits, vc = self.speeds[flow.approach]
        try:
            self.controller.plan(
                t0=t,
                distance=length,
                speed=self.sc.vehicle.entry_speed,
                final_speed=vc,
                limits=limits,
                leader=path,
                spacing=self.spacing,
                arrival_time=a,
            )
        except InfeasibleError:  # RearEndInfeasible included
            return False
        return True

    def _room(self, lane: int, dt: float) -> bool:
        """Whether the last CAV on `lane` has left room to insert one at the entry speed now."""
        queue = self.lane_queue.get(lane)
        if not queue:
            return True
        last = self.active[queue[-1]]
        veh = self.sc.vehicle
        gap = last.travelled + last.speed * dt - veh.length_m - veh.min_gap_m - ADMISSION_MARGIN_M
        return room_to_enter(
            gap=gap, leader_speed=last.speed, speed=veh.entry_speed, tau=self.insert_tau, decel=-veh.a_min
        )

    def waiting(self, t: float) -> int:
        """CAVs in the runner's point queue that had arrived by `t`."""
        return sum(1 for q in (self.point_queue or {}).values() for arr in q if arr.t <= t)

    # ---- snapshot and plan --------------------------------------------------------
    def _snapshot(self, t: float, reason: str, new: list[str]) -> tuple[ZoneSnapshot, list[Tracked]]:
        brake = -self.sc.vehicle.a_min
        recs = [self.active[v] for v in self.order if v in self.active] + [self.active[v] for v in new]
        committed = self._committed(recs, brake)
        vehicles, lane, earliest, latest, reference, uses, clearance, fixed, counted = (
            [],
            [],
            [],
            [],
            [],
            [],
            [],
            [],
            [],
        )
        for r in recs:
            dist = r.zone_length - r.travelled
            in_junction = r.phase != APPROACH
            is_fixed = r.vid in committed
            vehicles.append(
                ZoneVehicle(r.vid, r.lane, r.movement, dist, r.speed, r.t_enter, in_junction, is_fixed, r.planned)
            )
            lane.append(r.lane)
            if in_junction:
                earliest.append(r.t_arrive)
                latest.append(r.t_arrive)
            else:
                lo, hi = self._window(r, t)
                if r.planned is not None:  # a CAV on its plan can keep it: rounding must not make it infeasible
                    lo, hi = min(lo, r.planned), max(hi, r.planned)
                if not is_fixed and r.behind > lo:  # the last plan could not stay behind the leader sooner
                    lo, hi = r.behind, max(hi, r.behind)
                if not is_fixed and r.floor > lo:
                    lo, hi = r.floor, max(hi, r.floor)
                earliest.append(lo)
                latest.append(hi)
            reference.append(r.sigma)
            uses.append(r.time_uses())
            clearance.append(r.clearance)
            fixed.append(r.t_arrive if in_junction else (r.planned if is_fixed else None))
            counted.append(not in_junction)
        problem = SchedulingProblem(
            lane=tuple(lane),
            earliest=tuple(earliest),
            latest=tuple(latest),
            reference=tuple(reference),
            uses=tuple(uses),
            clearance=tuple(clearance),
            rear_headway=self.rear_headway,
            fixed=tuple(fixed),
            counted=tuple(counted),
            n_resources=len(self.conflicts.resources),
            resource_free=tuple(self.resource_free),
            lane_last=tuple(sorted(self.lane_last.items())),
        )
        n_planned = len(recs) - len(new)
        snap = ZoneSnapshot(
            t=t,
            reason=reason,
            vehicles=tuple(vehicles),
            problem=problem,
            current_order=tuple(range(n_planned)),
            new=tuple(range(n_planned, len(recs))),
        )
        return snap, recs

    @staticmethod
    def _committed(recs: list[Tracked], brake: float) -> set[str]:
        """CAVs whose plan may no longer change: in the junction, or within braking distance
        of the stop line, and every CAV planned before one of those (`recs` is in plan
        order, new CAVs last). So committed CAVs are a prefix of the plan: keeping their
        times and sequencing everyone else after them keeps the current plan feasible."""
        last = -1
        for k, r in enumerate(recs):
            dist = r.zone_length - r.travelled
            if r.phase != APPROACH or (r.planned is not None and dist <= r.speed * r.speed / (2 * brake)):
                last = k
        return {r.vid for r in recs[: last + 1]}

    def _decide(self, t: float, reason: str, new: list[str]) -> None:
        snap, recs = self._snapshot(t, reason, new)
        t0 = time.perf_counter()
        plan: CrossingPlan = self.strategy.plan(snap)
        wall_ms = (time.perf_counter() - t0) * 1000.0
        if not feasible(snap.problem, plan.order, plan.arrivals):
            # a CAV planned past its latest arrival would be planned to that latest instead, off the
            # schedule the headways rest on: keep the current plan (new CAVs appended) when it is feasible
            kept = append_new(snap)
            if feasible(snap.problem, kept.order, kept.arrivals):
                self.plans_rejected += 1
                plan = CrossingPlan(kept.order, kept.arrivals, kept.objective_s, plan.sequences_evaluated)
        self.decisions.append((t, reason, len(recs), wall_ms, plan.sequences_evaluated, plan.objective_s))
        self.order = [recs[i].vid for i in plan.order]
        changed: set[str] = set()
        for i, a in zip(plan.order, plan.arrivals):  # crossing order keeps lane order: leaders first
            r = recs[i]
            if r.phase != APPROACH:
                continue
            if (
                r.planned is None
                or abs(a - r.planned) > 1e-9
                or (self._leader_changed(r, changed) and not self._keeps_distance(r, t))
            ):
                if r.planned is not None and abs(a - r.planned) > 1e-9:
                    r.plan_changes += 1
                self._retarget(r, t, a)
                changed.add(r.vid)

    def _leader(self, r: Tracked) -> Tracked | None:
        """The controlled CAV physically ahead on r's lane (None: r is first)."""
        queue = self.lane_queue[r.lane]
        k = queue.index(r.vid)
        return self.active[queue[k - 1]] if k > 0 else None

    def _leader_changed(self, r: Tracked, changed: set[str]) -> bool:
        lead = self._leader(r)
        return lead is not None and lead.vid in changed

    def _keeps_distance(self, r: Tracked, t: float) -> bool:
        """Whether r's current plan still keeps its distance behind its leader's (new) plan."""
        if r.trajectory is None:
            return False
        leader = self._leader_path(r, t, base=r.zone_length - r.traj_x0)
        return leader is None or keeps_distance(r.trajectory, leader, self.spacing, brake=-r.limits.a_min, t_start=t)

    def _leader_path(self, r: Tracked, t: float, *, base: float | None = None) -> LeaderPath | None:
        """The planned path of r's leader in the coordinates of r's plan whose stop line is at `base`
        (default: a plan made now)."""
        lead = self._leader(r)
        if lead is None:
            return None
        return self._path_of(lead, t, base=r.zone_length - r.travelled if base is None else base)

    @staticmethod
    def _path_of(lead: Tracked, t: float, *, base: float) -> LeaderPath:
        """`lead`'s planned path in the coordinates of a follower at 0 whose stop line is at `base`."""
        if lead.phase == APPROACH and lead.trajectory is not None:
            return LeaderPath(offset=base - lead.zone_length + lead.traj_x0, path=lead.trajectory)
        # in the junction it holds the crossing speed; not yet planned: it keeps its speed until it is
        speed = lead.vc if lead.phase != APPROACH else lead.speed
        return LeaderPath(offset=base - (lead.zone_length - lead.travelled), path=constant_speed(t0=t, speed=speed))

    def _cascade(self, r: Tracked, t: float) -> None:
        """Re-plan the CAVs behind r on its lane after r's plan changed outside a decision."""
        queue = self.lane_queue[r.lane]
        for vid in queue[queue.index(r.vid) + 1 :]:
            f = self.active[vid]
            if f.phase != APPROACH or f.planned is None or self._keeps_distance(f, t):
                return
            self._retarget(f, t, f.planned)

    def _window(self, r: Tracked, t: float) -> tuple[float, float]:
        """Earliest and latest stop-line arrival at the crossing speed from the current state."""
        lim = r.limits
        dist = r.zone_length - r.travelled
        lo = t + earliest_trackable_arrival(
            distance=dist, speed=r.speed, crossing_speed=r.vc, v_max=lim.v_max, a_max=lim.a_max, a_min=lim.a_min
        )
        hi = t + latest_arrival(
            distance=dist, speed=r.speed, crossing_speed=r.vc, v_min=lim.v_min, a_max=lim.a_max, a_min=lim.a_min
        )
        return lo, hi

    def _earliest_behind(self, r: Tracked, a: float, kw: dict) -> float:
        """The first arrival after `a` (every 0.5 s, up to 10 s later and the latest feasible) with
        a plan that keeps the distance behind the leader; `a` itself when there is none."""
        _, hi = self._window(r, kw["t0"])
        target = a + REAR_END_STEP_S
        while target <= min(hi, a + REAR_END_SEARCH_S):
            try:
                self.controller.plan(arrival_time=target, **kw)
                return target
            except InfeasibleError:
                target += REAR_END_STEP_S
        return a

    def _retarget(self, r: Tracked, t: float, a: float) -> None:
        """Plan CAV r's trajectory to arrive at `a` (or the closest feasible time)."""
        traj = self._trajectory(r, t, a)
        if traj is not r.trajectory:
            r.trajectory = traj
            r.traj_x0 = r.travelled
        r.planned = traj.end  # = a unless the target was impossible (counted)

    def _trajectory(self, r: Tracked, t: float, a: float) -> Trajectory:
        """The controller's plan to arrive at `a` behind r's leader; an impossible target is
        counted and the closest feasible arrival is used instead (or the current plan is kept)."""
        dist = r.zone_length - r.travelled
        leader = self._leader_path(r, t)
        plan = self.controller.plan
        kw = dict(
            t0=t, distance=dist, speed=r.speed, final_speed=r.vc, limits=r.limits, leader=leader, spacing=self.spacing
        )
        same = r.trajectory is not None and abs(r.trajectory.end - a) <= 1e-9  # a re-plan to the time it has
        try:
            traj = plan(arrival_time=a, **kw)
            if traj.following:
                self.rear_end_plans += 1
            return traj
        except RearEndInfeasible as exc:
            # keep the schedule (the lateral headways rest on it); the safety check guards the gap,
            # and the next decision gets the earliest arrival that does keep the distance
            if same:
                return r.trajectory  # already the unconstrained plan to this time
            self.rear_end_unresolved += 1
            r.behind = self._earliest_behind(r, a, kw)
            return exc.free
        except InfeasibleError:
            if same:  # millimetres of tracking error off a plan at its earliest: keep following it
                return r.trajectory
            self.infeasible_plans += 1
            r.fallbacks += 1
        lo, hi = self._window(r, t)
        if math.isfinite(lo) and hi >= lo:
            try:
                return plan(arrival_time=min(max(a, lo), hi), **kw)
            except RearEndInfeasible as exc:
                self.rear_end_unresolved += 1
                return exc.free
            except InfeasibleError:
                pass
        if r.trajectory is not None:
            return r.trajectory
        raise SimulationError(
            f"no feasible trajectory for {r.vid} at t={t:.1f} s ({dist:.2f} m left at {r.speed:.2f} m/s)"
        )

    # ---- the loop -----------------------------------------------------------------
    def run(self, out_dir: Path, *, net: Path, route_file: Path, interrupts: Interrupts | None = None) -> RunRecord:
        """Simulate; a Ctrl-C in the loop gives a "partial" record of what was measured so far, one
        before the first step a KeyboardInterrupt (nothing to keep). `interrupts`: the caller's
        SIGINT handling if it spans more than the simulation (cavsumo.pipeline.run_scenario)."""
        if interrupts is None:
            with Interrupts() as own:
                return self.run(out_dir, net=net, route_file=route_file, interrupts=own)
        sc = self.sc
        dt = sc.run.step_s
        n_steps = int(round(sc.run.duration_s / dt))
        vlen = sc.vehicle.length_m
        period = self.strategy.period_s
        next_period = period if period else math.inf
        sumo.start(
            net=net,
            routes=route_file,
            out_dir=out_dir,
            step_s=dt,
            seed=sc.run.seed,
            duration_s=sc.run.duration_s,
            fcd=sc.run.fcd,
        )
        if interrupts.hit:  # Ctrl-C while SUMO started: nothing measured, nothing to keep
            sumo.close()
            raise KeyboardInterrupt
        V = sumo.vehicle
        get_distance, get_speed, get_fuel = V.getDistance, V.getSpeed, V.getFuelConsumption
        wall0 = time.perf_counter()
        steps = 0
        not_inserted = 0
        crossed = False
        try:
            try:
                interrupts.immediate = True  # from here a Ctrl-C stops the loop at once
                if interrupts.hit:
                    raise KeyboardInterrupt
                for k in range(n_steps):
                    sumo.step()
                    steps += 1
                    t = k * dt  # the state just read is the FCD state of time k*dt (DESIGN §5.4)
                    self._drop_vanished()
                    new = self._arrivals(t)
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
                            rows.append((t, vid, r.lane, r.zone_length - x, v))
                        if r.phase == APPROACH:
                            if vid not in new:
                                u = (v - v_prev) / dt
                                r.energy += u * u * dt
                                r.fuel_mg += get_fuel(vid) * dt
                            if x >= r.zone_length:
                                r.t_arrive = _interp(t - dt, x_prev, v_prev, v, dt, r.zone_length)
                                r.phase = JUNCTION
                        if r.phase == JUNCTION:
                            while r.passed < len(r.uses) and x >= r.zone_length + r.uses[r.passed][1]:
                                z, s = r.uses[r.passed]
                                tz = r.t_arrive if s <= 0 else _interp(t - dt, x_prev, v_prev, v, dt, r.zone_length + s)
                                self.passages.append((z, tz, vid, r.clearance))
                                r.passed += 1
                            end = r.zone_length + r.path_length
                            if math.isnan(r.t_exit) and x >= end:
                                r.t_exit = _interp(t - dt, x_prev, v_prev, v, dt, end)
                            if x >= end + vlen:
                                finished.append(vid)
                    for vid in vanished:
                        self._finish(vid)
                        self.lost += 1
                    for (
                        vid
                    ) in finished:  # out of the junction: measured; it keeps its crossing speed to its route's end
                        self.exiting[vid] = self._finish(vid)
                    if finished and not crossed:
                        crossed = True
                        checkpoint("loop")
                    if self.active and (new or t >= next_period - 1e-9):
                        reason = "arrival" if new and (period is None or t < next_period - 1e-9) else "period"
                        self._decide(t, reason, new)
                    while t >= next_period - 1e-9:
                        next_period += period  # type: ignore[operator]
                    if self.point_queue is not None:
                        self._admit(t, dt)
                    self._control(t, dt)
            finally:  # the loop is over: a Ctrl-C from here only sets interrupts.hit
                interrupts.immediate = False
            not_inserted = len(sumo.simulation.getPendingVehicles()) + self.waiting(sc.run.duration_s)
        except KeyboardInterrupt:
            status, error = "partial", INTERRUPTED
        except sumo.TraCIException as exc:
            status, error = "failed", f"SUMO failed at t={steps * dt - dt:.1f} s: {exc}"
        except sumo.FatalTraCIError as exc:
            status, error = "failed", f"SUMO stopped at t={steps * dt - dt:.1f} s: {exc}"
        else:
            status, error = "complete", ""
        finally:
            wall = time.perf_counter() - wall0
            sumo.close()
        if status == "partial" and steps == 0:
            raise KeyboardInterrupt  # interrupted before the first step: nothing to keep
        if interrupts.hit and status == "complete":  # Ctrl-C after the last step
            status, error = "partial", INTERRUPTED
        tracked = self.done + list(self.active.values())
        return RunRecord(
            tracked,
            self.decisions,
            self.passages,
            not_inserted,
            steps,
            wall,
            self.infeasible_plans,
            min_rear_gap_m=self.min_rear_gap,
            min_rear_barrier_m=self.min_barrier,
            barrier_violations=self.barrier_violations,
            tracking_replans=self.tracking_replans,
            controller_fallbacks=self.controller.fallbacks,
            trajectories=self.trajectory_rows,
            uncontrolled=self.uncontrolled,
            safety_interventions=self.safety_interventions,
            safety_log=self.safety_log,
            rear_end_plans=self.rear_end_plans,
            rear_end_unresolved=self.rear_end_unresolved,
            lost=self.lost,
            status=status,
            error=error,
            admission="feasible" if self.point_queue is not None else "insertion",
            admission_late=self.admission_late,
            plans_rejected=self.plans_rejected,
        )

    def _finish(self, vid: str) -> Tracked:
        """End the tracking of a CAV (crossed, or gone from SUMO)."""
        r = self.active.pop(vid)
        self.lane_queue[r.lane].remove(vid)
        if not math.isnan(r.t_arrive):
            self._release_reservations(r)
        r.phase = DONE
        self.done.append(r)
        self.order = [v for v in self.order if v != vid]
        return r

    def _drop_vanished(self) -> None:
        """CAVs that SUMO removed while controlled (route end, teleport, another client) end their
        tracking here and are counted, instead of failing the run at the next getter."""
        gone = set(sumo.simulation.getArrivedIDList()) | set(sumo.simulation.getStartingTeleportIDList())
        for vid in gone:
            if vid in self.active:
                r = self._finish(vid)
                if r.passed < len(r.uses) or math.isnan(r.t_arrive):
                    self.lost += 1
            self.pending.pop(vid, None)
            self.exiting.pop(vid, None)

    def _release_reservations(self, r: Tracked) -> None:
        """Keep what a leaving CAV still blocks: each resource for the headway after its passage."""
        for z, s in r.uses:
            self.resource_free[z] = max(self.resource_free[z], r.t_arrive + s / r.vc + r.clearance)
        self.lane_last[r.lane] = max(self.lane_last.get(r.lane, -math.inf), r.t_arrive)

    def _on_my_path(self, vid: str, leader: str) -> bool:
        """Whether `leader` is on vid's own lanes (SUMO also reports foes approaching a merge on
        other internal lanes of the junction as leaders; those are kept apart by the schedule)."""
        lane = sumo.vehicle.getLaneID(leader)
        if lane not in self.junction_lanes:
            return True
        r = self.active.get(vid) or self.exiting.get(vid)
        return r is not None and lane in self.model.movements[r.movement].via

    def _safe_speed(self, vid: str, speed: float, wanted: float, dt: float, t: float) -> float:
        """The last line of defence: `wanted`, or less so that the CAV can still stop behind
        whatever vehicle is ahead on its route (controlled or not) if that one brakes fully.
        Every cut is counted (`safety_interventions`): with a sound plan there is none."""
        found = sumo.vehicle.getLeader(vid, SAFETY_LOOKAHEAD_M)
        if not found or not found[0]:
            return wanted
        leader, gap = found
        gap -= SAFETY_MARGIN_M  # getLeader's gap is net of the min gap, below which SUMO counts a collision
        b = -self.sc.vehicle.a_min
        v_lead = sumo.vehicle.getSpeed(leader)
        # largest v' with gap - (v + v')/2 dt + v_lead^2 / 2b >= v'^2 / 2b (ballistic step, then full braking)
        c = gap - speed * dt / 2 + v_lead * v_lead / (2 * b)
        disc = (b * dt / 2) ** 2 + 2 * b * max(c, 0.0)
        v_safe = max(0.0, -b * dt / 2 + math.sqrt(disc))
        if wanted <= v_safe + 1e-9 or not self._on_my_path(vid, leader):
            return wanted  # safe, or a foe still on another lane of the junction: the schedule's business
        self.safety_interventions += 1
        if len(self.safety_log) < 1000:
            self.safety_log.append((t, vid, leader, gap, wanted - v_safe))
        return max(v_safe, speed + self.sc.vehicle.a_min * dt * 3)  # never brake harder than SUMO's emergency rate

    def _control(self, t: float, dt: float) -> None:
        """Set every CAV's speed for the next step (through the safety check); monitor rear-end gaps on the way."""
        set_speed = sumo.vehicle.setSpeed
        command = self.controller.command
        vlen = self.sc.vehicle.length_m
        min_gap = self.sc.vehicle.min_gap_m
        phi = self.monitor_phi
        active = self.active
        get_speed = sumo.vehicle.getSpeed
        gone = []
        for vid, r in self.exiting.items():
            try:
                set_speed(vid, self._safe_speed(vid, get_speed(vid), r.vc, dt, t))
            except sumo.TraCIException:  # removed by someone else: nothing left to control
                gone.append(vid)
        for vid in gone:
            del self.exiting[vid]
        for queue in self.lane_queue.values():
            prev: Tracked | None = None
            for vid in queue:
                r = active[vid]
                if r.phase != APPROACH or r.trajectory is None:
                    set_speed(vid, self._safe_speed(vid, r.speed, r.vc, dt, t))
                    prev = r
                    continue
                dist = r.zone_length - r.travelled
                gap = lead_v = None
                if prev is not None:
                    gap = dist - (prev.zone_length - prev.travelled) - vlen
                    lead_v = prev.speed
                    if gap < self.min_rear_gap:
                        self.min_rear_gap = gap
                    barrier = gap - min_gap - phi * r.speed
                    if barrier < self.min_barrier:
                        self.min_barrier = barrier
                    if barrier < -BARRIER_TOL_M:
                        self.barrier_violations += 1
                traj = r.trajectory
                if abs(r.travelled - r.traj_x0 - traj.position(t)) > TRACKING_TOL_M and r.planned is not None:
                    # the controller deviated (e.g. a barrier held it back): re-solve to the same time
                    self.tracking_replans += 1
                    self._retarget(r, t, r.planned)
                    self._cascade(r, t)
                    traj = r.trajectory
                u = command(
                    t=t,
                    dt=dt,
                    distance=dist,
                    speed=r.speed,
                    trajectory=traj,
                    leader_gap=gap,
                    leader_speed=lead_v,
                    limits=r.limits,
                )
                set_speed(vid, self._safe_speed(vid, r.speed, max(0.0, r.speed + u * dt), dt, t))
                prev = r
