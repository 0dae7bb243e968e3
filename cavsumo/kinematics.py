"""Motion along a path, the one place for its formulas: constant-jerk pieces and full braking.

A piece starts at position x, speed v, acceleration u and holds jerk j; after s seconds it is at
``x + s (v + s (u/2 + s j/6))`` with speed ``v + s (u + s j/2)``. The functions take floats or
numpy arrays. Used by the trajectories (cavsumo.control.trajectory), the controllers and the
arrival-time bounds (cavsumo.scheduling.bounds).
"""

from __future__ import annotations

import math


def position(x, v, u, j, s):
    """Position after `s` seconds on a piece starting at (x, v, u) with jerk j."""
    return x + s * (v + s * (u / 2 + s * j / 6))


def speed(v, u, j, s):
    """Speed after `s` seconds on a piece starting at (v, u) with jerk j."""
    return v + s * (u + s * j / 2)


def advance(x: float, v: float, u: float, j: float, h: float) -> tuple[float, float]:
    """Position and speed at the end of a piece of duration h."""
    return position(x, v, u, j, h), speed(v, u, j, h)


def piece_energy(u: float, j: float, h: float) -> float:
    """Exact ``int u^2 dt`` over a piece of duration h starting at acceleration u with jerk j."""
    return h * (u * u + h * (u * j + h * j * j / 3))


def least_energy(distance: float, speed: float, final_speed: float, duration: float) -> float:
    """``int u^2 dt`` of the unconstrained optimum from (0, speed) to (distance, final_speed) in
    `duration` > 0 (docs/controllers.md "The unconstrained optimum"): no plan between those states
    takes less, whatever its bounds."""
    L, v0, vc, T = distance, speed, final_speed, duration
    return 4.0 * (3.0 * L * L - 3.0 * L * T * (v0 + vc) + T * T * (v0 * v0 + v0 * vc + vc * vc)) / T**3


def braking(v0: float, v1: float, decel: float) -> tuple[float, float]:
    """Time and distance to brake from v0 down to v1 at `decel` > 0 (a CAV above v_max)."""
    return (v0 - v1) / decel, (v0 * v0 - v1 * v1) / (2.0 * decel)


def stopping_speed(gap: float, speed: float, decel: float, dt: float) -> float:
    """The largest speed for the next ballistic step of `dt` from `speed` after which braking at
    `decel` > 0 still stops within `gap` metres."""
    c = max(gap - speed * dt / 2, 0.0)
    return max(0.0, -decel * dt / 2 + math.sqrt((decel * dt / 2) ** 2 + 2 * decel * c))
