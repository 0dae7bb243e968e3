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

from cavsumo.control import kernels
from cavsumo.control.base import Controller, inline_command
from cavsumo.control.following import LeaderPath, RearEndInfeasible, constant_speed, keeps_distance
from cavsumo.control.trajectory import Trajectory
from cavsumo.errors import InfeasibleError, SimulationError
from cavsumo.scheduling.bounds import earliest_arrival, earliest_trackable_arrival, latest_arrival
from cavsumo.scheduling.problem import ZoneCav, build_problem, committed_prefix
from cavsumo.scheduling.schedule import feasible
from cavsumo.sim import sumo
from cavsumo.sim.background import BackgroundWatch
from cavsumo.sim.context import LoopSetup
from cavsumo.sim.records import APPROACH, SLOWED_MPS, Decision, Tracked
from cavsumo.sim.safety import STOP_SLACK_M, SafetyMonitor
from cavsumo.sim.tracker import ZoneTracker
from cavsumo.strategies.base import CrossingPlan, Strategy, ZoneSnapshot, ZoneVehicle, append_new

TRACKING_TOL_M = 0.1  # a CAV this far off its planned position gets its plan re-solved
LATE_TOL_S = 0.05  # a CAV whose plan slips this far from its slot has lost it: it is sequenced again
RESTART_SHARE = 0.9  # a CAV too slow to reach its crossing speed by the line is planned to this share of what it can
RESTART_ACCEL_SHARE = 0.8  # of a_max, for the time a restarted CAV takes to clear the junction (SUMO's own rate varies)
REAR_END_STEP_S, REAR_END_SEARCH_S = 0.5, 10.0  # later arrivals tried when none keeps the distance
RESTART_MIN_M = 0.5  # a CAV nearer the line than this is not planned any more: it drives on
REQUEUE_RETRY_S = 1.0  # a CAV that lost its slot waits this long (doubled each time it lost it again, up
REQUEUE_RETRY_MAX_S = 8.0  # to this) before it is sequenced again: stop-and-go past the junction costs re-plans
EXIT_CLEAR_S = 1.0  # and its exit has been clear this long
BEHIND_RETRY_S = 1.0  # a CAV's earliest arrival behind its leader is searched again no sooner than this
KEPT_RETRY_S = 0.5  # a plan kept behind an unchanged leader plan is re-solved again no sooner than this
KEPT_TOL_M, KEPT_TOL_MPS = 0.05, 0.05  # unless the CAV moved or changed speed by more than this since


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
        background: BackgroundWatch | None = None,
    ) -> None:
        kernels.warm()  # the controllers' compiled solves and rear-end checks: loaded here, never inside a decision
        self.setup = setup
        self.background = background  # uncontrolled vehicles near the junction (None: there are none)
        self.bg_held: dict[str, float] = {}  # CAVs kept back (until then) so the traffic behind them waits
        self._step_cache: dict[str, int] | None = None
        self.tracker = tracker
        self.safety = safety
        self.strategy = strategy
        self.controller = controller
        self._inline_command = controller is not None and inline_command(controller)  # (Controller.tracks_plan)
        self.decisions: list[Decision] = []
        self.infeasible_plans = 0  # arrivals the controller could not meet (the closest feasible one was used)
        self.plans_rejected = 0  # strategy plans with a CAV past its latest arrival, replaced by the current plan
        self.tracking_replans = 0
        self.rear_end_plans = 0
        self.rear_end_unresolved = 0
        # CAVs that lost their slot since the last decision (the safety monitor cut them, and their plan
        # can no longer meet their arrival): the next decision sequences them (and their lane followers) again
        self.late: set[str] = set()
        self.slots_lost = 0
        self.restarts = 0
        self.resources = [frozenset(z for z, _ in uses) for uses in setup.conflicts.uses]

    # ---- snapshot and plan --------------------------------------------------------
    def snapshot(self, t: float, reason: str, new: list[str]) -> tuple[ZoneSnapshot, list[Tracked]]:
        """What the strategy sees: the planned CAVs in plan order, then the new ones."""
        active = self.tracker.active
        recs = [active[v] for v in self.tracker.order if v in active] + [active[v] for v in new]
        cavs = []
        for r in recs:
            in_junction = r.phase != APPROACH
            arrived = self.arrived(r, t) if in_junction else None
            lo, hi = (arrived, arrived) if in_junction else self.window(r, t)
            if not math.isfinite(lo) and r.planned is not None:
                lo = hi = r.planned  # a hair below its crossing speed near the line: it keeps its arrival
            elif not math.isfinite(lo) and r.zone_length - r.travelled > RESTART_MIN_M and self._restart(r):
                # too slow, too near the line to reach its crossing speed: planned to what it can reach
                self.restarts += 1
                lo, hi = self.window(r, t)
            if not math.isfinite(lo):  # at the line below its crossing speed: it drives on as it is
                lo = hi = t + max(r.zone_length - r.travelled, 0.0) / max(r.speed, 0.1)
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
                    arrived=arrived,
                    # the last plan could not stay behind the leader sooner; or vehicle.earliest_arrival;
                    # or after the uncontrolled vehicles that share a conflict with it (their reservations)
                    floor=max(r.behind, r.floor, self._background_floor(r, t)),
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

    @staticmethod
    def arrived(r: Tracked, t: float) -> float:
        """The stop-line arrival the schedule keeps for a CAV in the junction: its real one, or,
        once it has been slowed down there, the one that fits where it is now at the crossing speed
        (its conflicts are then still ahead of it)."""
        if r.slowed:
            return max(r.t_arrive, t - (r.travelled - r.zone_length) / r.vc)
        return r.t_arrive

    def requeue(self, t: float) -> list[str]:
        """The CAVs that lost their slot, with every planned CAV behind them on their lanes, taken out
        of the plan (in plan order) to be sequenced again as new CAVs. One that can no longer stop
        before the stop line keeps its place (it is crossing)."""
        tracker = self.tracker
        lost: set[str] = set()
        wait: set[str] = set()
        for vid in self.late:
            r = tracker.active.get(vid)
            if r is None or r.phase != APPROACH:
                continue
            if not self._can_stop(r):
                continue  # too close to stop before the line: it crosses now, as near its slot as it can
            queue = tracker.lane_queue[r.lane]
            if not self._requeue_now(r, t, queue):
                wait.add(vid)  # held meanwhile
                continue
            lost.update(v for v in queue[queue.index(vid) :] if tracker.active[v].planned is not None)
        self.late = wait
        again = []
        for vid in [v for v in tracker.order if v in lost]:
            r = tracker.active[vid]
            before = (r.restart_vc, r.uses, r.clearance)
            restarted = self._restart(r)
            if not restarted and math.isfinite(self.window(r, t)[1]):
                # too fast to wait for a slot after the others at its crossing speed: it may stop first
                restarted = self._restart(r, after_stop=True)
            if not math.isfinite(self.window(r, t)[0]):  # no arrival it can be planned to: it is crossing
                r.restart_vc, r.uses, r.clearance = before
                continue
            self.restarts += restarted
            r.planned = None
            r.kept = None
            r.slots_lost += 1
            r.requeued = t
            self.slots_lost += 1
            again.append(vid)
        tracker.order = [v for v in tracker.order if v not in again]
        return again

    def requeue_due(self, t: float) -> bool:
        """Whether a CAV that lost its slot is to be sequenced again now."""
        active = self.tracker.active
        return any(
            self._requeue_now(active[v], t, self.tracker.lane_queue[active[v].lane]) for v in self.late if v in active
        )

    def _requeue_now(self, r: Tracked, t: float, queue: list[str]) -> bool:
        """A CAV that lost its slot is sequenced again once its exit is clear (a new slot while it
        is still held would be lost again), not sooner than a second after the last time, not
        while a CAV ahead on its lane waits for that too (that one's turn takes it along), and not
        while uncontrolled traffic would hold it (docs/networks.md, "When a CAV cannot keep its slot")."""
        if r.phase != APPROACH or r.vid in self.safety.blocked or t < r.blocked_at + EXIT_CLEAR_S:
            return False
        if t < r.requeued + min(REQUEUE_RETRY_S * 2 ** max(r.slots_lost - 1, 0), REQUEUE_RETRY_MAX_S):
            return False
        ahead = queue[: queue.index(r.vid)]
        if any(v in self.late for v in ahead):
            return False
        # nor while uncontrolled traffic would hold it even at its earliest: that slot would be lost too
        return self.background is None or not self._background_waits(r, t)

    def _background_waits(self, r: Tracked, t: float) -> bool:
        """Whether the background rule would hold r before the junction now, if it went at its earliest."""
        if t < self.bg_held.get(r.vid, -math.inf):
            return True
        return self._background_verdict(r, t, self.setup.sc.run.step_s, self._earliest(r, t))[0]

    def _restart(self, r: Tracked, *, after_stop: bool = False) -> bool:
        """A CAV that can no longer reach its crossing speed by the stop line (held close to it)
        crosses slower: planned to what it can reach, it reserves every resource of its path from
        its arrival until its front has passed the end of its path (accelerating back to the crossing
        speed), then for its movement's own clearance (the body and the lateral headway)."""
        lim = r.limits
        dist = max(r.zone_length - r.travelled, 0.0)
        if after_stop:  # what it can reach by the line from a full stop on the way
            room = dist - r.speed * r.speed / (2 * -lim.a_min) - STOP_SLACK_M
            if room <= 0:
                return False
            reach = math.sqrt(2 * lim.a_max * room)
        else:
            reach = math.sqrt(r.speed * r.speed + 2 * lim.a_max * dist)
        if reach >= r.line_speed:
            return False
        v0 = max(RESTART_SHARE * reach, 0.05)
        a = RESTART_ACCEL_SHARE * lim.a_max
        length = r.path_length
        ramp = (r.vc * r.vc - v0 * v0) / (2 * a)
        if ramp >= length:
            front = (math.sqrt(v0 * v0 + 2 * a * length) - v0) / a
        else:
            front = (r.vc - v0) / a + (length - ramp) / r.vc
        r.restart_vc = v0
        r.uses = tuple((z, 0.0) for z, _ in r.uses)
        r.clearance = front + self.setup.clearance(self.setup.model.movements[r.movement])
        return True

    def decide(self, t: float, reason: str, new: list[str]) -> None:
        """Call the strategy and re-plan every CAV whose arrival (or leader's plan) changed; CAVs that
        lost their slot are sequenced again (before the new ones: they are nearer the line)."""
        if self.late:
            new = self.requeue(t) + new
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
        held_lanes = {self.tracker.active[v].lane for v in self.late if v in self.tracker.active}
        for i, a in zip(plan.order, plan.arrivals):  # crossing order keeps lane order: leaders first
            r = recs[i]
            if r.phase != APPROACH:
                continue
            if r.lane in held_lanes and r.planned is not None and self._behind_late(r):
                continue  # it (or a CAV ahead on its lane) waits to be sequenced again: a new plan is in vain
            if (
                r.planned is None
                or abs(a - r.planned) > 1e-9
                or (self._leader_changed(r, changed) and not self._keeps_distance(r, t))
            ):
                if r.planned is not None and abs(a - r.planned) > 1e-9:
                    r.plan_changes += 1
                self._retarget(r, t, a)
                changed.add(r.vid)
                if abs(r.planned - a) > LATE_TOL_S and self._can_stop(r):
                    # the slot is not one it can reach (e.g. a floor past its latest arrival), and the
                    # CAVs planned with it count on it: held, and sequenced again
                    self.late.add(r.vid)

    def _can_stop(self, r: Tracked) -> bool:
        """Whether r can still stop before its stop line (else it crosses as planned: committed)."""
        return r.speed * r.speed / (2 * -self.setup.sc.vehicle.a_min) <= r.zone_length - r.travelled + STOP_SLACK_M

    def _behind_late(self, r: Tracked) -> bool:
        """Whether r or a CAV ahead of it on its lane lost its slot and waits to be sequenced again."""
        queue = self.tracker.lane_queue[r.lane]
        return any(v in self.late for v in queue[: queue.index(r.vid) + 1])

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
        vc = r.line_speed
        lo = t + earliest_trackable_arrival(
            distance=dist, speed=r.speed, crossing_speed=vc, v_max=lim.v_max, a_max=lim.a_max, a_min=lim.a_min
        )
        hi = t + latest_arrival(
            distance=dist, speed=r.speed, crossing_speed=vc, v_min=lim.v_min, a_max=lim.a_max, a_min=lim.a_min
        )
        return lo, hi

    def _reachable(self, r: Tracked, t: float, a: float) -> bool:
        """Whether arrival `a` is in r's window from its current state, within LATE_TOL_S (else a
        plan kept to it has lost its slot)."""
        lo, hi = self.window(r, t)
        return lo - LATE_TOL_S <= a <= hi + LATE_TOL_S

    def _earliest_behind(self, r: Tracked, a: float, kw: dict) -> float:
        """The first arrival after `a` (on a 0.5 s grid, up to 10 s later and the latest feasible)
        with a plan that keeps the distance behind the leader; `a` itself when there is none.
        Later arrivals keep it more easily, so the grid is searched by doubling, then bisection."""
        _, hi = self.window(r, kw["t0"])
        last = int(math.floor((min(hi, a + REAR_END_SEARCH_S) - a) / REAR_END_STEP_S + 1e-9))

        def keeps(k: int) -> bool:
            try:
                self.controller.plan(arrival_time=a + k * REAR_END_STEP_S, **kw)
                return True
            except InfeasibleError:
                return False

        if last < 1 or not keeps(last):  # not even the latest: none (one call instead of a search)
            return a
        lo, k = 0, 1  # lo: the last step known not to keep the distance
        while k < last and not keeps(k):
            lo, k = k, min(2 * k, last)
        while k - lo > 1:
            mid = (lo + k) // 2
            lo, k = (lo, mid) if keeps(mid) else (mid, k)
        return a + k * REAR_END_STEP_S

    def _retarget(self, r: Tracked, t: float, a: float) -> None:
        """Plan CAV r's trajectory to arrive at `a` (or the closest feasible time: then r has lost
        its slot, and the next decision sequences it again)."""
        traj = self._trajectory(r, t, a)
        if traj is not r.trajectory:
            r.trajectory = traj
            r.traj_x0 = r.travelled
        r.planned = traj.end  # = a unless the target was impossible (counted)
        if abs(traj.end - a) > LATE_TOL_S and self.safety.was_cut(r.vid):
            self.late.add(r.vid)  # the last line of defence held it back: not a controller trailing its plan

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
            final_speed=r.line_speed,
            limits=r.limits,
            leader=leader,
            spacing=self.setup.spacing,
        )
        if not math.isfinite(a):  # no arrival to keep (it cannot reach its crossing speed): the earliest it can
            a = self.window(r, t)[0]
            if not math.isfinite(a):
                return constant_speed(t0=t, speed=r.speed)
        same = r.trajectory is not None and abs(r.trajectory.end - a) <= 1e-9  # a re-plan to the time it has
        try:
            traj = plan(arrival_time=a, **kw)
            if traj.following:
                self.rear_end_plans += 1
            return traj
        except RearEndInfeasible as exc:
            # keep the schedule (the lateral headways rest on it); the safety check guards the gap,
            # and the next decision gets the earliest arrival that does keep the distance
            if same and r.travelled - r.traj_x0 - r.trajectory.position(t) <= TRACKING_TOL_M:
                # already the unconstrained plan to this time, and not one it is ahead of (that one
                # would have it stop where it stands: it takes the free plan from here, below)
                lead = self.tracker.leader(r)
                if lead is not None and lead.phase == APPROACH and lead.trajectory is not None:
                    r.kept = (t, r.travelled, r.speed, lead.trajectory, lead.traj_x0, r.trajectory)
                return r.trajectory
            self.rear_end_unresolved += 1
            # the search is costly: not every step of a hold, and not behind a CAV that lost its slot
            # (that one's plan is not what it will do)
            if t >= r.behind_searched + BEHIND_RETRY_S and not self._behind_late(r):
                r.behind = self._earliest_behind(r, a, kw)
                r.behind_searched = t
            return exc.free
        except InfeasibleError:
            if same:  # millimetres of tracking error off a plan at its earliest: keep following it
                if not self._reachable(r, t, a) and self.safety.was_cut(r.vid):
                    self.late.add(r.vid)  # more than that, after a cut: it lost its slot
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
        if r.zone_length - r.travelled > RESTART_MIN_M and self._restart(r):
            # too slow, too near the line to reach its crossing speed: it crosses slower, and is
            # sequenced again with the path it now reserves
            self.restarts += 1
            self.late.add(r.vid)
            return self._trajectory(r, t, a)
        if r.zone_length - r.travelled <= RESTART_MIN_M:  # at the line: it drives on
            return constant_speed(t0=t, speed=r.speed)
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
        tracks_plan = self._inline_command
        vlen = self.setup.sc.vehicle.length_m
        active = self.tracker.active
        gone = []
        for vid, r in self.tracker.exiting.items():
            try:
                v = get_speed(vid)
                v = safe_speed(vid, v, min(r.vc, v + r.limits.a_max * dt), dt, t)
                if v != r.sent:
                    set_speed(vid, v)
                    r.sent = v
            except sumo.TraCIException:  # removed by someone else: nothing left to control
                gone.append(vid)
        for vid in gone:
            del self.tracker.exiting[vid]
        slowed = self._slowed_in_junction(t)
        bg = self.background
        late = self.late
        early = self._early
        safety = self.safety
        observe = safety.observe
        self._step_cache = None
        safety.new_step()
        for queue in self.tracker.lane_queue.values():
            prev: Tracked | None = None
            late_ahead = False  # a CAV ahead on this lane lost its slot and waits to be sequenced again
            for vid in queue:
                r = active[vid]
                speed = r.speed
                if r.phase != APPROACH:
                    # back to the crossing speed no faster than a_max (SUMO's speed mode would let it jump),
                    # behind the CAVs ahead on paths that merge into its own
                    merging = safety.merging(r, slowed) if slowed else ()
                    v = safe_speed(vid, speed, min(r.vc, speed + r.limits.a_max * dt), dt, t, merging=merging)
                    if v != r.sent:
                        set_speed(vid, v)
                        r.sent = v
                    prev = r
                    continue
                dist = r.zone_length - r.travelled
                line_speed = r.line_speed
                # held: a foe slowed down in the junction blocks its path, or it lost its slot and
                # waits to be sequenced again (so does a CAV behind one that lost its slot: it is
                # sequenced again with that one)
                # (a foe slowed down in its way is worth an emergency stop at the line)
                urgent = bool(slowed) and self._foe_slowed(r, slowed)
                hold = (
                    vid in late
                    or late_ahead
                    or early(r, t)
                    or urgent
                    or (bg is not None and self._background_holds(r, t, dt))
                )
                lane_leader = lane_ahead = None
                if prev is not None and prev.phase != APPROACH:
                    # its lane leader in the junction, perhaps on a path that diverges from r's: SUMO
                    # shows no leader there, but their bodies overlap where the paths start
                    lane_leader = (dist - (prev.zone_length - prev.travelled) - vlen, prev.speed)
                elif prev is not None and prev.zone_length - prev.travelled < dist:
                    # the CAV ahead on its way to the same stop line lane: SUMO may show a nearer one
                    # that takes another branch at a lane split in the zone (one that entered the
                    # zone before r but is behind it, after a lane change into r's gap, is not ahead)
                    lane_ahead = (dist - (prev.zone_length - prev.travelled) - vlen, prev.speed, prev.vid)
                traj = r.trajectory
                if traj is None or late_ahead:
                    # no plan yet, or one it cannot keep behind a CAV that waits for a new slot (it is
                    # sequenced again with that one): it drives up to what is ahead
                    wanted = line_speed
                    following = late_ahead
                else:
                    following = False
                    late_ahead = vid in late
                    gap = lead_v = None
                    if prev is not None:
                        gap = dist - (prev.zone_length - prev.travelled) - vlen
                        lead_v = prev.speed
                        observe(gap, speed)
                    if (
                        abs(r.travelled - r.traj_x0 - traj.position(t)) > TRACKING_TOL_M
                        and r.planned is not None
                        and (r.kept is None or not self._still_kept(r, t))
                    ):
                        # the controller deviated (e.g. a barrier held it back): re-solve to the same time
                        self.tracking_replans += 1
                        self._retarget(r, t, r.planned)
                        if vid not in late:  # the CAVs behind one that lost its slot follow it (above)
                            self._cascade(r, t)
                        traj = r.trajectory
                    if tracks_plan:  # the controller's command, without the call (Controller.tracks_plan)
                        u = (traj.velocity(t + dt) - speed) / dt
                    else:
                        u = command(
                            t=t,
                            dt=dt,
                            distance=dist,
                            speed=speed,
                            trajectory=traj,
                            leader_gap=gap,
                            leader_speed=lead_v,
                            limits=r.limits,
                        )
                    wanted = max(0.0, speed + u * dt)
                # never faster than the vehicle can accelerate: SUMO's speed mode for CAVs applies a
                # commanded speed as it is (after a safety cut lifts, the plan may be far ahead); the
                # tolerance leaves a plan at a_max itself alone (not rounded down by an ulp)
                reach = speed + r.limits.a_max * dt
                if wanted > reach + 1e-9:
                    wanted = reach
                # nor slower than it can brake (the safety monitor alone may cut harder): its followers
                # keep their distance for a leader that brakes at a_min, and a plan it drove ahead of
                # (following a CAV that waited for a new slot) may ask it to stand where it already is
                floor = speed + r.limits.a_min * dt
                if wanted < floor - 1e-9:
                    wanted = floor
                v = safe_speed(
                    vid,
                    speed,
                    wanted,
                    dt,
                    t,
                    to_line=dist,
                    path_length=r.path_length,
                    crossing_speed=line_speed,
                    hold=bool(hold),
                    urgent=urgent,
                    lane_leader=lane_leader,
                    lane_ahead=lane_ahead,
                    following=following,
                    movement=r.movement,
                )
                if v != r.sent:  # SUMO keeps the speed set last (Tracked.sent)
                    set_speed(vid, v)
                    r.sent = v
                prev = r
        for vid in self.safety.blocked:
            active[vid].blocked_at = t

    def _still_kept(self, r: Tracked, t: float) -> bool:
        """Whether r's tracking re-plan can wait: its last one kept its plan because no plan to its
        slot keeps the distance behind its leader's plan, less than KEPT_RETRY_S ago, and nothing
        that re-plan rests on has changed (r's plan, the leader's plan, r's position and speed). A CAV held
        behind a queue would otherwise search the leader's shadow for a join every step (above
        capacity most of the loop's time) to the same end. A slot it can no longer reach ends the
        wait at once: the re-plan then finds it lost (`_trajectory`)."""
        at, x, v, path, x0, own = r.kept
        lead = self.tracker.leader(r)
        if (
            t >= at + KEPT_RETRY_S - 1e-9
            or r.trajectory is not own  # a new plan since (a decision, a new slot)
            or lead is None
            or lead.trajectory is not path
            or lead.traj_x0 != x0
            or lead.phase != APPROACH
            or abs(r.travelled - x) > KEPT_TOL_M
            or abs(r.speed - v) > KEPT_TOL_MPS
        ):
            r.kept = None
            return False
        return self._reachable(r, t, r.planned)

    def _background_floor(self, r: Tracked, t: float) -> float:
        bg = self.background
        if bg is None or not bg.near or r.phase != APPROACH:
            return -math.inf
        return bg.floor(r, t, self._earliest(r, t))

    def _background_holds(self, r: Tracked, t: float, dt: float) -> bool:
        """Whether r waits before the junction for uncontrolled vehicles (cavsumo.sim.background):
        one could reach a conflict of its path before r has cleared it, or r is kept back so that
        one queued behind it does not reach a CAV planned before r. One queued behind a CAV
        planned after r, or held anyway (it lost its slot, or its exit is full), when r is about to
        cross, is kept behind that CAV instead (it is held until r has cleared its path), so that
        two CAVs never wait for the traffic queued behind each other (docs/networks.md)."""
        held = self.bg_held.get(r.vid)
        if held is not None:
            if t < held:
                return True
            del self.bg_held[r.vid]
        blocked, keep, until = self._background_verdict(r, t, dt, self._expected(r, t))
        for lead in keep:
            self.bg_held[lead.vid] = max(self.bg_held.get(lead.vid, -math.inf), until)
        return blocked

    def _background_verdict(self, r: Tracked, t: float, dt: float, arrival: float) -> tuple[bool, list[Tracked], float]:
        """`_background_holds`'s rule for r reaching the stop line at `arrival`, without its
        bookkeeping: (whether r waits, the CAVs to keep back for r, until when)."""
        bg = self.background
        keep: list[Tracked] = []
        if not bg.near:
            return False, keep, -math.inf
        tracker = self.tracker
        if self._step_cache is None:  # once per step: the plan positions
            self._step_cache = {v: k for k, v in enumerate(tracker.order)}
        pos = self._step_cache
        mine = pos.get(r.vid, math.inf)
        brake = -self.setup.sc.vehicle.a_min

        def cav_bound(vid: str) -> float | None:
            """The earliest stop-line arrival of the CAV `vid` that an uncontrolled vehicle follows
            (-inf: not one on its approach; None: it stays behind r, or behind a CAV kept back for r)."""
            lead = tracker.active.get(vid)
            if lead is None or lead.phase != APPROACH:
                return -math.inf
            if lead is r:
                return None
            to_line = lead.zone_length - lead.travelled
            if (
                lead.lane != r.lane  # (one ahead of r on its lane crosses before r anyway)
                and arrival - t <= bg.commit_s  # r is about to cross (not one planned far ahead)
                # planned after r, or held anyway: it lost its slot, or its exit is full
                and (pos.get(lead.vid, math.inf) > mine or lead.vid in self.late or lead.vid in self.safety.blocked)
                and lead.speed**2 / (2 * brake) + lead.speed * dt < to_line
            ):
                keep.append(lead)  # and it can still stop: the one behind stays behind it
                return None
            return self._soonest(lead, t)

        if bg.blocks(r, t, arrival, cav_bound):
            return True, [], -math.inf
        return False, keep, bg.clear_time(r, arrival)

    def _earliest(self, r: Tracked, t: float) -> float:
        """The earliest r can reach the stop line (at its speed, if it cannot reach its crossing speed)."""
        lo = self.window(r, t)[0]
        return lo if math.isfinite(lo) else t + max(r.zone_length - r.travelled, 0.0) / max(r.speed, 0.1)

    def _soonest(self, r: Tracked, t: float) -> float:
        """A lower bound on r's stop-line arrival: its earliest at its crossing speed or, when it can
        no longer reach that speed by the line, with full acceleration (it may cross slower)."""
        lo = self.window(r, t)[0]
        if math.isfinite(lo):
            return lo
        lim = r.limits
        dist = max(r.zone_length - r.travelled, 0.0)
        return t + earliest_arrival(distance=dist, speed=r.speed, v_max=lim.v_max, a_max=lim.a_max)

    def _expected(self, r: Tracked, t: float) -> float:
        """When r is to reach the stop line: its plan, unless it can no longer be there that soon."""
        lo = self._earliest(r, t)
        return lo if r.planned is None else max(r.planned, lo)

    @staticmethod
    def _early(r: Tracked, t: float) -> bool:
        """Whether a restarted CAV (crossing slower, near the line) could reach the line before its
        slot: its plan to the slot may be clamped to what it can do over the few metres left, so the
        gate keeps it back until it can no longer be early."""
        if not r.restart_vc or r.planned is None:
            return False
        a, v, d = r.limits.a_max, r.speed, max(r.zone_length - r.travelled, 0.0)
        eta = (math.sqrt(v * v + 2 * a * d) - v) / a  # full acceleration to the line
        return t + eta < r.planned - LATE_TOL_S

    def _slowed_in_junction(self, t: float) -> list[Tracked]:
        """CAVs in the junction slowed down below their crossing speed (by traffic past it), and
        CAVs past the point where they can still stop that the last line of defence cut below
        their plan (traffic ahead on their way out): they block their conflicts for longer, or
        later, than the schedule allowed."""
        b = -self.setup.sc.vehicle.a_min
        cut = self.safety.cut  # the last step's
        if not cut:  # most steps: only CAVs in the junction can count
            if not self.tracker.in_junction:
                return []
            return [r for r in self.tracker.active.values() if r.phase != APPROACH and r.slowed]
        out = []
        for r in self.tracker.active.values():
            if r.phase != APPROACH:
                if r.slowed:
                    out.append(r)
            elif (
                r.vid in cut
                and r.trajectory is not None
                and r.speed * r.speed / (2 * b) > r.zone_length - r.travelled
                and r.speed < r.trajectory.velocity(t) - SLOWED_MPS
            ):
                out.append(r)
        return out

    def _foe_slowed(self, r: Tracked, slowed: list[Tracked]) -> bool:
        """Whether a CAV slowed down in the junction shares a conflict resource with r's path, or
        came from r's lane (paths that diverge from one lane overlap where they start, and SUMO
        shows no leader on the other path)."""
        mine = self.resources[r.movement]
        return any(f.vid != r.vid and (f.lane == r.lane or mine & self.resources[f.movement]) for f in slowed)


def path_of(lead: Tracked, t: float, *, base: float) -> LeaderPath:
    """`lead`'s planned path in the coordinates of a follower at 0 whose stop line is at `base`."""
    if lead.phase == APPROACH and lead.trajectory is not None:
        return LeaderPath(offset=base - lead.zone_length + lead.traj_x0, path=lead.trajectory)
    # in the junction it holds the crossing speed; not yet planned: it keeps its speed until it is
    speed = lead.vc if lead.phase != APPROACH else lead.speed
    return LeaderPath(offset=base - (lead.zone_length - lead.travelled), path=constant_speed(t0=t, speed=speed))
