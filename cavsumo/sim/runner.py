"""The libsumo step loop: one simulation, step by step.

Each step (0.1 s, ballistic): the zone tracker reads every controlled CAV and notes entries,
arrivals, passages and exits (cavsumo.sim.tracker); on its trigger the planner calls the
strategy and applies its plan (cavsumo.sim.planning); feasible admission adds waiting CAVs
(cavsumo.sim.point_queue); then every CAV's speed is set through the safety monitor
(cavsumo.sim.safety). docs/design.md "One run" shows where this sits.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

from cavsumo.checkpoints import checkpoint
from cavsumo.config import Scenario
from cavsumo.control.base import Controller
from cavsumo.demand.poisson import Arrival, Flow
from cavsumo.network.model import IntersectionModel
from cavsumo.network.zones import ControlZone
from cavsumo.sim import sumo
from cavsumo.sim.background import BackgroundWatch
from cavsumo.sim.context import LoopSetup
from cavsumo.sim.junction_guard import JunctionGuard
from cavsumo.sim.planning import Planner
from cavsumo.sim.point_queue import PointQueue
from cavsumo.sim.records import RunRecord
from cavsumo.sim.safety import SafetyMonitor
from cavsumo.sim.tracker import ZoneTracker, vanished_now
from cavsumo.strategies.base import Strategy

__all__ = ["INTERRUPTED", "Interrupts", "JunctionControl", "LoopOutcome", "RunRecord", "Runner", "simulate"]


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


class JunctionControl:
    """One junction's control: its tracker, planner, safety monitor and (feasible admission) point
    queue, over its fixed data `setup` (cavsumo.sim.context.LoopSetup). `claimed`, `release` and
    `passages` are for network runs (cavsumo.sim.tracker.ZoneTracker), and `background` watches
    their uncontrolled vehicles (cavsumo.sim.background; None: the demand has none)."""

    def __init__(
        self,
        *,
        setup: LoopSetup,
        strategy: Strategy,
        controller: Controller,
        arrivals: dict[str, list[Arrival]] | None = None,
        claimed: set[str] | None = None,
        release: bool = False,
        passages: dict[str, tuple[Flow, ...]] | None = None,
        background: BackgroundWatch | None = None,
    ) -> None:
        self.setup = setup
        self.tracker = ZoneTracker(self.setup, claimed=claimed, release=release, passages=passages)
        self.background = background
        self.safety = SafetyMonitor(self.setup, self.tracker, background=background)
        self.planner = Planner(
            self.setup, self.tracker, self.safety, strategy=strategy, controller=controller, background=self.background
        )
        # feasible admission: the runner's own point queue per approach (None: SUMO inserts the flows)
        self.point_queue = (
            PointQueue(self.setup, self.tracker, controller=controller, arrivals=arrivals)
            if arrivals is not None
            else None
        )
        self.strategy = strategy
        self.controller = controller
        self.period = strategy.period_s
        self.next_period = self.period if self.period else math.inf

    def step(self, t: float, dt: float, departed: tuple[str, ...], gone: set[str]) -> bool:
        """One step at time t (the state SUMO just computed; `departed` and `gone`: SUMO's
        insertions and removals this step); True when a CAV left the junction."""
        tracker, planner, queue, period = self.tracker, self.planner, self.point_queue, self.period
        if not (departed or gone or tracker.active or tracker.exiting) and queue is None and self.background is None:
            wake = tracker.wake
            if not wake or wake[0][0] > t:  # idle (a third of a network's junction steps): nothing to do
                while t >= self.next_period - 1e-9:
                    self.next_period += period  # type: ignore[operator]
                return False
        if gone:
            tracker.drop_vanished(gone)
        wake = tracker.wake
        new = tracker.arrivals(t, departed) if departed or (wake and wake[0][0] <= t) else []  # (its own test, inlined)
        if queue is not None and new:
            queue.entered(new, t)
        crossed = tracker.measure(t, dt, new)
        seen = self.background.update(t, departed, gone) if self.background is not None else False
        due = t >= self.next_period - 1e-9
        if tracker.active and (new or due or seen or (planner.late and planner.requeue_due(t))):
            reason = "period" if due else "arrival" if new else "background" if seen else "late"
            planner.decide(t, reason, new)
        while t >= self.next_period - 1e-9:
            self.next_period += period  # type: ignore[operator]
        if queue is not None:
            queue.admit(t, dt)
        planner.control(t, dt)
        return crossed

    def waiting(self, t: float) -> int:
        """CAVs in the point queue that had arrived by `t` (0 when SUMO inserts the flows)."""
        return self.point_queue.waiting(t) if self.point_queue is not None else 0

    def record(
        self, *, status: str, error: str, not_inserted: int, steps: int, wall_s: float, sumo_s: float
    ) -> RunRecord:
        """Everything measured so far."""
        tracker, planner, safety, queue = self.tracker, self.planner, self.safety, self.point_queue
        return RunRecord(
            tracked=tracker.done + list(tracker.active.values()),
            decisions=planner.decisions,
            passages=tracker.passages,
            not_inserted=not_inserted,
            steps=steps,
            wall_s=wall_s,
            sumo_wall_s=sumo_s,
            infeasible_plans=planner.infeasible_plans,
            min_rear_gap_m=safety.min_rear_gap,
            min_rear_barrier_m=safety.min_barrier,
            barrier_violations=safety.barrier_violations,
            tracking_replans=planner.tracking_replans,
            controller_fallbacks=self.controller.fallbacks,
            trajectories=tracker.trajectory_rows,
            uncontrolled=tracker.uncontrolled,
            safety_interventions=safety.interventions,
            safety_log=safety.log,
            rear_end_plans=planner.rear_end_plans,
            rear_end_unresolved=planner.rear_end_unresolved,
            lost=tracker.lost,
            status=status,
            error=error,
            admission="feasible" if queue is not None else "insertion",
            admission_late=queue.late if queue is not None else 0,
            plans_rejected=planner.plans_rejected,
            slots_lost=planner.slots_lost,
            restarts=planner.restarts,
        )


@dataclass
class LoopOutcome:
    """How the step loop ended."""

    status: str  # "complete", "partial" (Ctrl-C) or "failed" (SUMO error)
    error: str
    steps: int
    wall_s: float
    sumo_s: float  # of wall_s, inside SUMO's simulation steps
    pending: int  # vehicles still in SUMO's insertion backlog at the end
    finished: bool  # the loop ran to the end (`pending` counted)


def simulate(
    controls: list[JunctionControl],
    *,
    scenario: Scenario,
    out_dir: Path,
    net: Path,
    route_file: Path,
    interrupts: Interrupts,
    guard: JunctionGuard | None = None,
) -> LoopOutcome:
    """Start SUMO and step every junction's control until the end (or a Ctrl-C / SUMO error);
    `guard` (network runs) then holds the vehicles SUMO drives out of blocked junction paths."""
    sc = scenario
    dt = sc.run.step_s
    n_steps = int(round(sc.run.duration_s / dt))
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
    simulation = sumo.simulation
    wall0 = time.perf_counter()
    steps = 0
    sumo_s = 0.0
    pending = 0
    finished = crossed = False
    try:
        try:
            interrupts.immediate = True  # from here a Ctrl-C stops the loop at once
            if interrupts.hit:
                raise KeyboardInterrupt
            clock = time.perf_counter
            for k in range(n_steps):
                s0 = clock()
                sumo.step()
                sumo_s += clock() - s0
                steps += 1
                t = k * dt  # the state just read is the FCD state of time k*dt (docs/design.md "Step timing")
                departed = simulation.getDepartedIDList()
                gone = vanished_now()
                for control in controls:
                    if control.step(t, dt, departed, gone) and not crossed:
                        crossed = True
                        checkpoint("loop")
                if guard is not None:
                    guard.step(t, dt, departed, gone)
        finally:  # the loop is over: a Ctrl-C from here only sets interrupts.hit
            interrupts.immediate = False
        pending = len(sumo.simulation.getPendingVehicles())
        finished = True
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
    return LoopOutcome(status, error, steps, wall, sumo_s, pending, finished)


class Runner:
    """One simulation of one junction, driven by a thin step loop."""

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
        self.control = JunctionControl(
            setup=LoopSetup.build(scenario=scenario, model=model, zones=zones, routes=routes, controller=controller),
            strategy=strategy,
            controller=controller,
            arrivals=arrivals,
        )
        self.setup, self.tracker, self.planner = self.control.setup, self.control.tracker, self.control.planner
        self.strategy = strategy
        self.controller = controller

    def run(self, out_dir: Path, *, net: Path, route_file: Path, interrupts: Interrupts | None = None) -> RunRecord:
        """Simulate; a Ctrl-C in the loop gives a "partial" record of what was measured so far, one
        before the first step a KeyboardInterrupt (nothing to keep). `interrupts`: the caller's
        SIGINT handling if it spans more than the simulation (cavsumo.pipeline.run_scenario)."""
        if interrupts is None:
            with Interrupts() as own:
                return self.run(out_dir, net=net, route_file=route_file, interrupts=own)
        end = simulate(
            [self.control], scenario=self.sc, out_dir=out_dir, net=net, route_file=route_file, interrupts=interrupts
        )
        not_inserted = end.pending + self.control.waiting(self.sc.run.duration_s) if end.finished else 0
        return self.control.record(
            status=end.status,
            error=end.error,
            not_inserted=not_inserted,
            steps=end.steps,
            wall_s=end.wall_s,
            sumo_s=end.sumo_s,
        )
