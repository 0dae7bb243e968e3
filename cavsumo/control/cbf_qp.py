"""CBF-QP controller (OCBF, Xiao & Cassandras; docs/controllers.md "cbf-qp").

The analytic energy-optimal plan is the reference (`u_ref`, `v_ref`); each step the
controller solves, over `w = [u, δ]`,

    min ½(u − u_ref)² + ½·p·δ²
    s.t. a_min ≤ u ≤ a_max
         2e(u − u_ref) − δ ≤ −ε·e²,   e = v − v_ref          (CLF on speed tracking)
         φ·u ≤ v_p − v + k·b,  b = x_p − x − φ·v − l          (rear-end CBF)
         u ≤ k_v(v_max − v),   −u ≤ k_v(v − v_min)            (speed CBFs)

(the CLF uses V = e², whose derivative is 2e(u − u_ref) because v_ref' = u_ref).
In one dimension the hard rows are an interval [lo, hi] for u, and δ = max(0, 2e(u −
u_ref) + εe²) at the optimum, so the QP is a convex piecewise quadratic in u whose
free minimiser is u* = u_ref − 2pεe³/(1 + 4pe²) (there the CLF row is active); the
optimum is u* projected onto [lo, hi]. `tests/test_cbf_qp.py` checks this closed form
against a general QP solver on 10 000 random cases.

Fallback when the hard rows conflict (lo > hi): safety first — the speed CBFs are
dropped and the CAV brakes as the rear-end CBF asks, limited by a_min (so u = a_min
when even that is not enough). Each fallback is counted (`cbf_infeasible`).
"""

from __future__ import annotations

import math

from cavsumo.config import VehicleConfig
from cavsumo.control import kernels
from cavsumo.control.analytic import energy_optimal
from cavsumo.control.base import CONTROLLERS, Controller
from cavsumo.control.following import LeaderPath, follow_plan
from cavsumo.control.trajectory import Limits, Trajectory


def solve_cbf_qp(*, u_ref: float, e: float, lo: float, hi: float, eps: float, p: float) -> float:
    """The 1-D OCBF QP in closed form: the CLF-relaxed minimiser projected onto [lo, hi]."""
    u = u_ref - 2.0 * p * eps * e * e * e / (1.0 + 4.0 * p * e * e)
    return hi if u > hi else lo if u < lo else u


@CONTROLLERS.register("cbf-qp")
class CbfQpController(Controller):
    """Analytic reference tracked through a CLF, with rear-end and speed barrier functions."""

    parameter_docs = {
        "eps": "CLF rate ε on the speed-tracking error",
        "p": "weight of the CLF relaxation δ",
        "phi": "rear-end reaction time φ (s) in b = x_p − x − φ·v − l",
        "k": "class-K gain of the rear-end CBF",
        "k_v": "class-K gain of the speed CBFs",
    }

    def __init__(
        self,
        *,
        eps: float = 10.0,
        p: float = 0.1,
        phi: float = 1.8,
        k: float = 0.5,
        k_v: float = 5.0,
        vehicle: VehicleConfig | None = None,
    ) -> None:
        for name, value in (("eps", eps), ("p", p), ("phi", phi), ("k", k), ("k_v", k_v)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        self.eps, self.p, self.phi, self.k, self.k_v = float(eps), float(p), float(phi), float(k), float(k_v)
        vehicle = vehicle or VehicleConfig()
        self.min_gap = vehicle.min_gap_m
        self.infeasible = 0
        kernels.warm()  # the solve and rear-end checks of its plans, compiled (cavsumo.control.kernels)

    @property
    def time_gap_s(self) -> float:
        return self.phi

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
        return follow_plan(
            energy_optimal,
            t0=t0,
            distance=distance,
            speed=speed,
            arrival_time=arrival_time,
            final_speed=final_speed,
            limits=limits,
            leader=leader,
            spacing=spacing,
        )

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
        u_ref = (trajectory.velocity(t + dt) - speed) / dt
        e = speed - trajectory.velocity(t)
        lo, hi = limits.a_min, limits.a_max
        kv = self.k_v
        hi = min(hi, kv * (limits.v_max - speed))
        lo = max(lo, -kv * (speed - limits.v_min))
        rear = math.inf
        if leader_gap is not None:
            b = leader_gap - self.min_gap - self.phi * speed  # x_p − x − φv − l with l = length + min gap
            rear = (leader_speed - speed + self.k * b) / self.phi  # type: ignore[operator]
            hi = min(hi, rear)
        if lo > hi:
            self.infeasible += 1
            return max(limits.a_min, min(rear, limits.a_max))
        return solve_cbf_qp(u_ref=u_ref, e=e, lo=lo, hi=hi, eps=self.eps, p=self.p)
