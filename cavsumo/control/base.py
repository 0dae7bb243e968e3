"""The controller contract: from a planned arrival to an acceleration each step.

A controller plans a trajectory when a CAV's target changes (`plan`) and gives the
acceleration for the next step (`command`). It never touches SUMO: the simulation
layer reads the state, calls it, and applies the result with setSpeed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from cavsumo.registry import Registry

if TYPE_CHECKING:
    from cavsumo.control.analytic import Limits, Trajectory


class Controller:
    """Base class for lower-level controllers."""

    name: ClassVar[str] = ""

    def plan(self, *, t0: float, distance: float, speed: float, arrival_time: float, final_speed: float, limits: Limits) -> Trajectory:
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
    ) -> float:
        """Acceleration to hold over [t, t + dt]; `leader_gap` is bumper to bumper (m)."""
        raise NotImplementedError


CONTROLLERS: Registry[Controller] = Registry("controller")
