"""What the step loop keeps per CAV and per event, and the record of a whole run.

`Tracked` is the mutable per-CAV record (state, plan and measurements); the events are named
tuples, so the measures (cavsumo.metrics.measures) build their tables from them directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from cavsumo.control.trajectory import Limits, Trajectory
from cavsumo.demand.poisson import Flow
from cavsumo.scheduling.admission import Reservation

APPROACH, JUNCTION, DONE = 0, 1, 2  # Tracked.phase: before the stop line, in the junction, measured
SLOWED_MPS = 0.5  # a CAV in the junction this much below its crossing speed is off its schedule
HOLD_MARGIN_M = 1.0  # a hold point is this far beyond the distance a CAV needs to reach its crossing speed from a stop


def hold_distance(crossing_speed: float, a_max: float) -> float:
    """How far before the stop line a CAV's hold point is: from a stop there it still reaches its
    crossing speed by the line (plus HOLD_MARGIN_M)."""
    return crossing_speed * crossing_speed / (2 * a_max) + HOLD_MARGIN_M


@dataclass(slots=True)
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
    max_accel: float = -math.inf  # largest speed change per step / step in the zone (m/s²)
    fuel_mg: float = 0.0
    passed: int = 0  # resources already passed
    fallbacks: int = 0
    traj_x0: float = 0.0  # distance travelled when the current trajectory was planned
    behind: float = -math.inf  # earliest arrival found to keep the distance behind its leader
    behind_searched: float = -math.inf  # when that was last searched
    requeued: float = -math.inf  # when it was last sequenced again after losing its slot
    blocked_at: float = -math.inf  # when the entry gate last found its exit blocked
    floor: float = -math.inf  # vehicle.earliest_arrival = "entry_speed": no sooner than at the entry speed
    slots_lost: int = 0  # times it could not keep its planned arrival and was sequenced again
    restart_vc: float = 0.0  # > 0: lost its slot too close to the line to reach vc; planned to this speed there
    lane_change_mode: int | None = None  # SUMO's before the zone locked its lane (None: not locked)
    # its last re-plan kept its plan (none to its slot keeps the distance behind its leader's plan):
    # (when, its distance and speed then, its leader's plan and that plan's start, its own plan); None: not so
    kept: tuple | None = None
    # the speed the control loop last set in SUMO (NaN: none yet). SUMO keeps a set speed until the
    # next setSpeed, so the same value again is not sent (cavsumo.sim.planning.Planner.control)
    sent: float = math.nan

    @property
    def slowed(self) -> bool:
        """Below its crossing speed by more than SLOWED_MPS (one planned to cross slower, a restart:
        all but stopped): in the junction, traffic past it slowed it down and it blocks its
        conflicts for longer than its reservation."""
        if self.restart_vc:
            return self.speed < min(SLOWED_MPS, self.restart_vc / 2)
        return self.speed < self.vc - SLOWED_MPS

    @property
    def line_speed(self) -> float:
        """The speed it is planned to cross the stop line at."""
        return self.restart_vc or self.vc

    def time_uses(self) -> tuple[tuple[int, float], ...]:
        """`uses` as (resource, time offset s from the stop line) at the crossing speed."""
        return tuple((z, s / self.vc) for z, s in self.uses)


class Pending(NamedTuple):
    """A CAV SUMO inserted that has not reached its control zone yet."""

    flow: Flow
    distance0: float  # to its approach's stop line at insertion (m)
    odometer0: float  # SUMO's odometer at insertion (m)
    t_intended: float  # when it wanted to enter (its departure, or its point-queue arrival)


class Admitted(NamedTuple):
    """The CAV feasible admission added to SUMO on an approach, not yet in the zone."""

    vid: str
    reservation: Reservation
    t_step: float  # the step it was added for


class Decision(NamedTuple):
    """One strategy call (a row of decisions.csv)."""

    t: float
    reason: str
    n_vehicles: int
    wall_ms: float
    sequences_evaluated: int
    objective_s: float


class Passage(NamedTuple):
    """A CAV passing a conflict resource, and the clearance it leaves after it."""

    resource: int
    t: float
    vehicle: str
    clearance: float


class TrajectoryRow(NamedTuple):
    """One CAV's state at one step (trajectories.csv.gz)."""

    t: float
    vehicle: str
    lane: int
    distance_m: float
    speed: float


class SafetyCut(NamedTuple):
    """The last line of defence cut a CAV's speed behind a vehicle ahead."""

    t: float
    vehicle: str
    leader: str
    gap_m: float
    cut_mps: float


@dataclass
class RunRecord:
    """Everything the loop measured; cavsumo.metrics.measures turns it into the run's tables."""

    tracked: list[Tracked]
    decisions: list[Decision]
    passages: list[Passage]
    not_inserted: int
    steps: int
    wall_s: float
    infeasible_plans: int
    sumo_wall_s: float = math.nan  # of wall_s, inside SUMO's simulation steps
    min_rear_gap_m: float = math.inf
    min_rear_barrier_m: float = math.inf
    barrier_violations: int = 0
    tracking_replans: int = 0
    controller_fallbacks: int = 0
    trajectories: list[TrajectoryRow] | None = None
    uncontrolled: int = 0
    safety_interventions: int = 0
    safety_log: list[SafetyCut] | None = None
    rear_end_plans: int = 0  # plans that needed the constrained (leader-following) arc
    rear_end_unresolved: int = 0  # plans left unconstrained because no arc behind the leader met the arrival
    lost: int = 0  # CAVs that left SUMO while controlled (teleport, removal)
    admission: str = "insertion"  # the point queue: SUMO's insertion, or the runner's feasible admission
    admission_late: int = 0  # feasible admission: CAVs SUMO inserted later than the step they were admitted for
    plans_rejected: int = 0  # strategy plans with a CAV past its latest arrival (the current plan was kept)
    slots_lost: int = 0  # CAVs (and lane followers) sequenced again after they could not keep their arrival
    restarts: int = 0  # of those, CAVs too close to the line to reach the crossing speed (cross slower)
    status: str = "complete"  # or "partial" (interrupted) / "failed" (SUMO error): what was measured until then
    error: str = ""
