"""From the CAVs in the control zone to a scheduling problem: one rule for both the step loop
and the benchmark snapshots.

A CAV's plan is *committed* once it may no longer change: it is in the junction, or it has a
plan and is within braking distance of the stop line, and so is every CAV planned before one
of those. Committed CAVs are therefore a prefix of the plan: keeping their times and
sequencing everyone else after them keeps the current plan feasible (docs/model.md
"Scheduling").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from cavsumo.scheduling.schedule import SchedulingProblem


@dataclass(frozen=True)
class ZoneCav:
    """One CAV as the scheduler sees it at a decision: its state and its arrival window.

    `earliest`/`latest` are the physical window from the current state (absolute times, s);
    `floor` a later earliest arrival the CAV must keep when its plan may still change (behind
    its leader, or no sooner than at its entry speed); `arrived` the stop-line arrival time of
    a CAV already in the junction."""

    lane: int
    distance_m: float
    speed: float
    earliest: float
    latest: float
    reference: float
    uses: tuple[tuple[int, float], ...]  # (resource, time offset from the stop line, s)
    clearance: float
    planned: float | None = None
    arrived: float | None = None
    floor: float = -math.inf


def committed_prefix(cavs: Sequence[ZoneCav], order: Sequence[int], *, brake: float) -> frozenset[int]:
    """Indices of the committed CAVs: the plan `order` up to its last CAV that is in the junction
    or planned and within braking distance (at deceleration `brake` > 0) of the stop line."""
    last = -1
    for k, i in enumerate(order):
        c = cavs[i]
        if c.arrived is not None or (c.planned is not None and c.distance_m <= c.speed * c.speed / (2 * brake)):
            last = k
    return frozenset(order[: last + 1])


def build_problem(
    cavs: Sequence[ZoneCav],
    *,
    committed: frozenset[int],
    rear_headway: float,
    n_resources: int,
    resource_free: tuple[float, ...] = (),
    lane_last: tuple[tuple[int, float], ...] = (),
) -> SchedulingProblem:
    """The scheduling problem of `cavs` (vehicle i is index i).

    A CAV in the junction is fixed at its arrival and not counted in the objective; a committed
    one is fixed at its plan. A planned CAV's window is widened to include its plan (rounding
    must not make a plan it is following infeasible), and an uncommitted one starts no sooner
    than its `floor`."""
    earliest, latest, fixed = [], [], []
    for i, c in enumerate(cavs):
        if c.arrived is not None:
            lo = hi = c.arrived
        else:
            lo, hi = c.earliest, c.latest
            if c.planned is not None:
                lo, hi = min(lo, c.planned), max(hi, c.planned)
            if i not in committed and c.floor > lo:
                lo, hi = c.floor, max(hi, c.floor)
        earliest.append(lo)
        latest.append(hi)
        fixed.append(c.arrived if c.arrived is not None else (c.planned if i in committed else None))
    return SchedulingProblem(
        lane=tuple(c.lane for c in cavs),
        earliest=tuple(earliest),
        latest=tuple(latest),
        reference=tuple(c.reference for c in cavs),
        uses=tuple(c.uses for c in cavs),
        clearance=tuple(c.clearance for c in cavs),
        rear_headway=rear_headway,
        fixed=tuple(fixed),
        counted=tuple(c.arrived is None for c in cavs),
        n_resources=n_resources,
        resource_free=resource_free,
        lane_last=lane_last,
    )
