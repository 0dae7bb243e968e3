"""Zone admission that respects feasibility: the paper's point queue (§IV), without SUMO.

A CAV waiting at the zone entry is admitted only when it could keep every constraint on
some plan: appended to the current plan (every CAV in the zone keeps its arrival time),
its earliest arrival after every headway must not be later than the latest arrival it
can still make from the entry (which is finite once v_min > 0: it cannot wait in the
zone), and the CAV ahead must have left it room to enter at its speed. Otherwise it
stays in the point queue, so the zone holds only CAVs that can be served, and the queue
outside, not the zone, absorbs demand above capacity.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from cavsumo.scheduling.schedule import EPS, ScheduleState, earliest_after, reserve


@dataclass(frozen=True)
class Reservation:
    """A planned (or made) stop-line arrival and what it blocks after it."""

    lane: int
    arrival: float
    uses: tuple[tuple[int, float], ...]  # (resource, offset s from the stop line)
    clearance: float


@dataclass(frozen=True)
class Candidate:
    """The CAV at the head of a point queue, as it would enter now."""

    lane: int
    earliest: float  # absolute s
    latest: float  # absolute s (inf when v_min = 0)
    uses: tuple[tuple[int, float], ...]
    clearance: float


def planned_state(
    *, resource_free: Sequence[float], lane_last: dict[int, float], planned: Iterable[Reservation]
) -> ScheduleState:
    """Resource free times and last arrival per lane once every planned arrival is made."""
    state = ScheduleState(list(resource_free), dict(lane_last))
    for p in planned:
        reserve(state, lane=p.lane, arrival=p.arrival, uses=p.uses, clearance=p.clearance)
    return state


def admission_time(
    state: ScheduleState, candidate: Candidate, *, rear_headway: float, slack_s: float = 0.0
) -> float | None:
    """The candidate's arrival when appended to the plan, or None if it could not make it
    at least `slack_s` before its latest arrival (a plan right at the bound, on the
    slowest profile, turns infeasible by the millimetres SUMO's stepping leaves)."""
    a = earliest_after(
        state, lane=candidate.lane, earliest=candidate.earliest, uses=candidate.uses, rear_headway=rear_headway
    )
    return a if a <= candidate.latest - slack_s + EPS else None


def room_to_enter(*, gap: float, leader_speed: float, speed: float, tau: float, decel: float) -> bool:
    """Whether a CAV entering at `speed` with `gap` (m, bumper to bumper) to the CAV ahead can
    still stop behind it if it braked fully, with reaction time `tau`: the safe speed of
    SUMO's insertion check (Krauss), so the CAV is inserted at once (the paper's point queue
    lets a CAV in when "the preceding CAV allows adequate space")."""
    if gap < 0:
        return False
    v_safe = -tau * decel + math.sqrt((tau * decel) ** 2 + leader_speed**2 + 2 * decel * gap)
    return speed <= v_safe + 1e-9
