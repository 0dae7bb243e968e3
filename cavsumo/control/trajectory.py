"""What a controller plans: vehicle limits and piecewise constant-jerk trajectories.

A `Trajectory` is a sequence of constant-jerk pieces from position 0 at t0 (distance
travelled) to the stop line; the formulas are in cavsumo.kinematics. The controllers plan
them (cavsumo.control.analytic, cbf_qp, following) and the step loop follows them.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from functools import cached_property

from cavsumo import kinematics

Piece = tuple[float, float, float]  # (duration, u at start, jerk)


@dataclass(frozen=True)
class Limits:
    """Vehicle bounds for planning: speed in [v_min, v_max], acceleration in [a_min, a_max]."""

    v_min: float = 0.0
    v_max: float = 15.0
    a_min: float = -3.0
    a_max: float = 3.0

    def __post_init__(self) -> None:
        for name in ("v_min", "v_max", "a_min", "a_max"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"Limits.{name} must be a finite number, got {value!r}")
        if self.v_min < 0:
            raise ValueError(f"Limits.v_min must be >= 0, got {self.v_min}")
        if not self.v_max > self.v_min:
            raise ValueError(f"Limits.v_max ({self.v_max}) must exceed v_min ({self.v_min})")
        if not self.a_min < 0:
            raise ValueError(f"Limits.a_min must be < 0 (a deceleration bound), got {self.a_min}")
        if not self.a_max > 0:
            raise ValueError(f"Limits.a_max must be > 0, got {self.a_max}")


@dataclass(frozen=True)
class Trajectory:
    """Piecewise constant-jerk plan starting at absolute time t0 from position 0 (distance travelled).

    Piece ``i`` runs from ``times[i]`` to ``times[i+1]`` with initial position
    ``x[i]``, speed ``v[i]``, acceleration ``u[i]`` and constant ``jerk[i]``.  Before
    ``t0`` the plan reads as at ``t0``; after its end the vehicle keeps the final
    speed with zero acceleration.
    """

    t0: float
    times: tuple[float, ...]
    x: tuple[float, ...]
    v: tuple[float, ...]
    u: tuple[float, ...]
    jerk: tuple[float, ...]
    following: bool = False  # True: (partly) on the constrained arc behind a leader (cavsumo.control.following)

    def __post_init__(self) -> None:
        k = len(self.x)
        if k < 1 or len(self.times) != k + 1 or len(self.v) != k or len(self.u) != k or len(self.jerk) != k:
            raise ValueError("Trajectory needs k >= 1 pieces: len(times) == k + 1 and x, v, u, jerk of length k")

    @property
    def end(self) -> float:
        """Absolute time of the end of the plan (arrival at the stop line)."""
        return self.times[-1]

    @cached_property
    def _final(self) -> tuple[float, float]:
        h = self.times[-1] - self.times[-2]
        return kinematics.advance(self.x[-1], self.v[-1], self.u[-1], self.jerk[-1], h)

    @cached_property
    def arrays(self):
        """times, x, v, u and jerk as numpy arrays (for evaluating the plan at many times at once)."""
        import numpy as np

        return tuple(np.asarray(a, dtype=float) for a in (self.times, self.x, self.v, self.u, self.jerk))

    @property
    def final_position(self) -> float:
        return self._final[0]

    @property
    def final_speed(self) -> float:
        return self._final[1]

    def _piece(self, t: float) -> tuple[int, float]:
        """The piece at absolute time t before the plan's end, and the time into it (the step loop
        asks twice per CAV and step: no more than a bisection)."""
        if t <= self.t0:
            return 0, 0.0
        times = self.times
        i = bisect_right(times, t) - 1  # t < times[-1]: the last piece at most
        return i, t - times[i]

    def position(self, t: float) -> float:
        """Distance travelled since t0 at absolute time t."""
        times = self.times
        if t >= times[-1]:
            xe, ve = self._final
            return xe + ve * (t - times[-1])
        if t <= self.t0:
            return self.x[0]
        i = bisect_right(times, t) - 1  # (the step loop asks twice per CAV and step: inlined `_piece`)
        return kinematics.position(self.x[i], self.v[i], self.u[i], self.jerk[i], t - times[i])

    def velocity(self, t: float) -> float:
        """Planned speed at absolute time t."""
        times = self.times
        if t >= times[-1]:
            return self._final[1]
        if t <= self.t0:
            return self.v[0]
        i = bisect_right(times, t) - 1
        return kinematics.speed(self.v[i], self.u[i], self.jerk[i], t - times[i])

    def acceleration(self, t: float) -> float:
        """Planned acceleration at absolute time t (0 after the end)."""
        if t >= self.times[-1]:
            return 0.0
        i, s = self._piece(t)
        return self.u[i] + s * self.jerk[i]

    def energy(self) -> float:
        """Exact ``int u^2 dt`` over the plan (not halved)."""
        total = 0.0
        for i in range(len(self.x)):
            total += kinematics.piece_energy(self.u[i], self.jerk[i], self.times[i + 1] - self.times[i])
        return total


def from_pieces(t0: float, v0: float, pieces: list[Piece], end: float, *, following: bool = False) -> Trajectory:
    """The trajectory driving `pieces` (duration, u, jerk) from speed v0 at t0, ending at `end`
    (pieces shorter than 1e-13 of the span are dropped)."""
    span = max(end - t0, 0.0)
    keep = [p for p in pieces if p[0] > 1e-13 * span] or [(0.0, 0.0, 0.0)]
    times, xs, vs, us, js = [t0], [], [], [], []
    x, v, t = 0.0, v0, t0
    for h, u, j in keep:
        xs.append(x)
        vs.append(v)
        us.append(u)
        js.append(j)
        x, v = kinematics.advance(x, v, u, j, h)
        t += h
        times.append(t)
    times[-1] = end
    return Trajectory(
        t0=t0, times=tuple(times), x=tuple(xs), v=tuple(vs), u=tuple(us), jerk=tuple(js), following=following
    )
