"""Plan application: from the zone to a strategy's plan, from the plan to each CAV's speed.

At a decision the planner builds the `ZoneSnapshot` (cavsumo.scheduling.problem: the
committed prefix and the arrival windows), calls the strategy, keeps the current plan when
the new one is infeasible, and has the controller re-plan every CAV whose arrival changed.
Each step it asks the controller for every CAV's acceleration and sets the speed through the
safety monitor; a CAV drifting off its plan gets the plan re-solved to the same arrival.
"""

from __future__ import annotations

import math
import time

from cavsumo.control.base import Controller
from cavsumo.control.following import LeaderPath, RearEndInfeasible, constant_speed, keeps_distance
from cavsumo.control.trajectory import Trajectory
from cavsumo.errors import InfeasibleError, SimulationError
from cavsumo.scheduling.bounds import earliest_trackable_arrival, latest_arrival
from cavsumo.scheduling.problem import ZoneCav, build_problem, committed_prefix
from cavsumo.scheduling.schedule import feasible
from cavsumo.sim import sumo
from cavsumo.sim.context import LoopSetup
from cavsumo.sim.records import APPROACH, Decision, Tracked
from cavsumo.sim.safety import SafetyMonitor
from cavsumo.sim.tracker import ZoneTracker
from cavsumo.strategies.base import CrossingPlan, Strategy, ZoneSnapshot, ZoneVehicle, append_new

TRACKING_TOL_M = 0.1  # a CAV this far off its planned position gets its plan re-solved
REAR_END_STEP_S, REAR_END_SEARCH_S = 0.5, 10.0  # later arrivals tried when none keeps the distance


class Planner:
    """Runs the strategy at decisions and turns its plans into trajectories and speeds."""

    def __init__(
        self,
        setup: LoopSetup,
        tracker: ZoneTracker,
        safety: SafetyMonitor,
        *,
        strategy: Strategy,
        controller: Controller,
    ) -> None:
        self.setup = setup
        self.tracker = tracker
        self.safety = safety
        self.strategy = strategy
        self.controller = controller
        self.decisions: list[Decision] = []
        self.infeasible_plans = 0  # arrivals the controller could not meet (the closest feasible one was used)
        self.plans_rejected = 0  # strategy plans with a CAV past its latest arrival, replaced by the current plan
        self.tracking_replans = 0
        self.rear_end_plans = 0
        self.rear_end_unresolved = 0

    # ---- snapshot and plan --------------------------------------------------------
    def snapshot(self, t: float, reason: str, new: list[str]) -> tuple[ZoneSnapshot, list[Tracked]]:
        """What the strategy sees: the planned CAVs in plan order, then the new ones."""
        active = self.tracker.active
        recs = [active[v] for v in self.tracker.order if v in active] + [active[v] for v in new]
        cavs = []
        for r in recs:
            in_junction = r.phase != APPROACH
            lo, hi = (r.t_arrive, r.t_arrive) if in_junction else self.window(r, t)
            cavs.append(
                ZoneCav(
                    lane=r.lane,
                    distance_m=r.zone_length - r.travelled,
                    speed=r.speed,
                    earliest=lo,
                    latest=hi,
                    reference=r.sigma,
                    uses=r.time_uses(),
                    clearance=r.clearance,
                    planned=r.planned,
                    arrived=r.t_arrive if in_junction else None,
                    # the last plan could not stay behind the leader sooner; or vehicle.earliest_arrival
                    floor=max(r.behind, r.floor),
                )
            )
        committed = committed_prefix(cavs, range(len(cavs)), brake=-self.setup.sc.vehicle.a_min)
        problem = build_problem(
            cavs,
            committed=committed,
            rear_headway=self.setup.rear_headway,
            n_resources=len(self.setup.conflicts.resources),
            resource_free=tuple(self.tracker.resource_free),
            lane_last=tuple(sorted(self.tracker.lane_last.items())),
        )
        vehicles = tuple(
            ZoneVehicle(
                r.vid, r.lane, r.movement, c.distance_m, r.speed, r.t_enter, c.arrived is not None, i in committed,
                r.planned,
            )
            for i, (r, c) in enumerate(zip(recs, cavs))
        )  # fmt: skip
        n_planned = len(recs) - len(new)
        snap = ZoneSnapshot(
            t=t,
            reason=reason,
            vehicles=vehicles,
            problem=problem,
            current_order=tuple(range(n_planned)),
            new=tuple(range(n_planned, len(recs))),
        )
        return snap, recs

    def decide(self, t: float, reason: str, new: list[str]) -> None:
        """Call the strategy and re-plan every CAV whose arrival (or leader's plan) changed."""
        snap, recs = self.snapshot(t, reason, new)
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
        self.decisions.append(Decision(t, reason, len(recs), wall_ms, plan.sequences_evaluated, plan.objective_s))
        self.tracker.order = [recs[i].vid for i in plan.order]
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

    def _leader_changed(self, r: Tracked, changed: set[str]) -> bool:
        lead = self.tracker.leader(r)
        return lead is not None and lead.vid in changed

    def _keeps_distance(self, r: Tracked, t: float) -> bool:
        """Whether r's current plan still keeps its distance behind its leader's (new) plan."""
        if r.trajectory is None:
            return False
        leader = self._leader_path(r, t, base=r.zone_length - r.traj_x0)
        return leader is None or keeps_distance(
            r.trajectory, leader, self.setup.spacing, brake=-r.limits.a_min, t_start=t
        )

    def _leader_path(self, r: Tracked, t: float, *, base: float | None = None) -> LeaderPath | None:
        """The planned path of r's leader in the coordinates of r's plan whose stop line is at `base`
        (default: a plan made now)."""
        lead = self.tracker.leader(r)
        if lead is None:
            return None
        return path_of(lead, t, base=r.zone_length - r.travelled if base is None else base)

    def _cascade(self, r: Tracked, t: float) -> None:
        """Re-plan the CAVs behind r on its lane after r's plan changed outside a decision."""
        queue = self.tracker.lane_queue[r.lane]
        for vid in queue[queue.index(r.vid) + 1 :]:
            f = self.tracker.active[vid]
            if f.phase != APPROACH or f.planned is None or self._keeps_distance(f, t):
                return
            self._retarget(f, t, f.planned)

    @staticmethod
    def window(r: Tracked, t: float) -> tuple[float, float]:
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
        _, hi = self.window(r, kw["t0"])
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
            t0=t,
            distance=dist,
            speed=r.speed,
            final_speed=r.vc,
            limits=r.limits,
            leader=leader,
            spacing=self.setup.spacing,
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
        lo, hi = self.window(r, t)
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

    # ---- each step ----------------------------------------------------------------
    def control(self, t: float, dt: float) -> None:
        """Set every CAV's speed for the next step (through the safety monitor), watching the
        rear-end gaps on the way."""
        if not self.tracker.active and not self.tracker.exiting:
            return
        set_speed = sumo.vehicle.setSpeed
        get_speed = sumo.vehicle.getSpeed
        safe_speed = self.safety.safe_speed
        command = self.controller.command
        vlen = self.setup.sc.vehicle.length_m
        active = self.tracker.active
        gone = []
        for vid, r in self.tracker.exiting.items():
            try:
                set_speed(vid, safe_speed(vid, get_speed(vid), r.vc, dt, t))
            except sumo.TraCIException:  # removed by someone else: nothing left to control
                gone.append(vid)
        for vid in gone:
            del self.tracker.exiting[vid]
        for queue in self.tracker.lane_queue.values():
            prev: Tracked | None = None
            for vid in queue:
                r = active[vid]
                if r.phase != APPROACH or r.trajectory is None:
                    set_speed(vid, safe_speed(vid, r.speed, r.vc, dt, t))
                    prev = r
                    continue
                dist = r.zone_length - r.travelled
                gap = lead_v = None
                if prev is not None:
                    gap = dist - (prev.zone_length - prev.travelled) - vlen
                    lead_v = prev.speed
                    self.safety.observe(gap, r.speed)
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
                wanted = max(0.0, r.speed + u * dt)
                set_speed(vid, safe_speed(vid, r.speed, wanted, dt, t, to_line=dist, path_length=r.path_length))
                prev = r


def path_of(lead: Tracked, t: float, *, base: float) -> LeaderPath:
    """`lead`'s planned path in the coordinates of a follower at 0 whose stop line is at `base`."""
    if lead.phase == APPROACH and lead.trajectory is not None:
        return LeaderPath(offset=base - lead.zone_length + lead.traj_x0, path=lead.trajectory)
    # in the junction it holds the crossing speed; not yet planned: it keeps its speed until it is
    speed = lead.vc if lead.phase != APPROACH else lead.speed
    return LeaderPath(offset=base - (lead.zone_length - lead.travelled), path=constant_speed(t0=t, speed=speed))
