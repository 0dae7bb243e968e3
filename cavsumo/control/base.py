"""The controller contract: from a planned arrival to an acceleration each step.

A controller plans a trajectory when a CAV's target changes (`plan`) and gives the
acceleration for the next step (`command`). It never touches SUMO: the simulation
layer reads the state, calls it, and applies the result with setSpeed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from cavsumo.registry import Registry

if TYPE_CHECKING:
    from cavsumo.control.following import LeaderPath
    from cavsumo.control.trajectory import Limits, Trajectory


class Controller:
    """Base class for lower-level controllers."""

    name: ClassVar[str] = ""
    # True: `command` is exactly (trajectory.velocity(t + dt) - speed) / dt, so the step loop
    # computes it without the call (one call per CAV and step saved). A class whose `command`
    # comes from a class (or mixin) that does not say so itself is False: see __init_subclass__
    tracks_plan: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        # the nearest class in the MRO that defines `command` or `tracks_plan` decides: its own
        # claim, or False for a `command` without one
        for klass in cls.__mro__:
            if "tracks_plan" in klass.__dict__:
                cls.tracks_plan = bool(klass.__dict__["tracks_plan"])
                return
            if "command" in klass.__dict__:
                cls.tracks_plan = False
                return

    def plan(
        self,
        *,
        t0: float,
        distance: float,
        speed: float,
        arrival_time: float,
        final_speed: float,
        limits: Limits,
        leader: LeaderPath | None = None,
        spacing: float = 0.0,
    ) -> Trajectory:
        """Trajectory to the stop line arriving at `arrival_time` with `final_speed`; it must stay
        `spacing` metres (front to front) behind `leader`, the planned path of the same-lane CAV
        ahead (None: no CAV ahead). Raises InfeasibleError when no such plan exists."""
        raise NotImplementedError

    def command(
        self,
        *,
        t: float,
        dt: float,
        distance: float,
        speed: float,
        trajectory: Trajectory,
        leader_gap: float | None,
        leader_speed: float | None,
        limits: Limits,
    ) -> float:
        """Acceleration to hold over [t, t + dt]; `leader_gap` is bumper to bumper (m) to the
        same-lane CAV ahead (None when there is none)."""
        raise NotImplementedError

    @property
    def time_gap_s(self) -> float | None:
        """Reaction time the controller keeps to its leader (None: no space barrier).

        The loop uses it to admit CAVs into the zone only with that gap (SUMO's
        insertion tau) and to keep the stop-line rear headway at least φ + l/v_c."""
        return None

    @property
    def fallbacks(self) -> int:
        """Steps where the controller could not meet its constraints (0 if it has none)."""
        return getattr(self, "infeasible", 0)


def inline_command(controller: Controller) -> bool:
    """Whether the step loop may compute `controller`'s command itself (Controller.tracks_plan):
    its class says so and the instance does not replace `command`."""
    return bool(getattr(controller, "tracks_plan", False)) and "command" not in getattr(controller, "__dict__", {})


CONTROLLERS: Registry[Controller] = Registry(
    "controller", context=("seed", "vehicle"), group="cavsumo.controllers", base=Controller
)
