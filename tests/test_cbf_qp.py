"""CBF-QP controller: the closed form against a general QP solver, barriers, fallback."""

import math

import numpy as np
import pytest
import quadprog

from cavsumo.config import VehicleConfig
from cavsumo.control.analytic import energy_optimal
from cavsumo.control.base import CONTROLLERS
from cavsumo.control.cbf_qp import CbfQpController, solve_cbf_qp
from cavsumo.control.trajectory import Limits


def general_qp(u_ref, e, lo, hi, eps, p):
    """min ½(u−u_ref)² + ½pδ² s.t. 2e(u−u_ref) − δ ≤ −εe², lo ≤ u ≤ hi, by quadprog
    (Goldfarb–Idnani dual active set: a general dense QP solver, exact to rounding).

    quadprog solves min ½wᵀGw − aᵀw s.t. Cᵀw ≥ b."""
    G = np.diag([1.0, p])
    a = np.array([u_ref, 0.0])
    C = np.array([[-2 * e, 1.0], [1.0, 0.0], [-1.0, 0.0]]).T
    b = np.array([-2 * e * u_ref + eps * e * e, lo, -hi])
    return quadprog.solve_qp(G, a, C, b)[0][0]


def test_closed_form_matches_general_qp_on_10000_cases():
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(10_000):
        u_ref = rng.uniform(-6, 6)
        e = rng.normal(0, 1.5) * (rng.random() < 0.9)
        lo = rng.uniform(-6, 2)
        hi = lo + rng.exponential(2.0)
        eps, p = rng.uniform(0.5, 20), rng.uniform(0.01, 2)
        closed = solve_cbf_qp(u_ref=u_ref, e=e, lo=lo, hi=hi, eps=eps, p=p)
        assert lo - 1e-12 <= closed <= hi + 1e-12
        worst = max(worst, abs(closed - general_qp(u_ref, e, lo, hi, eps, p)))
    assert worst < 1e-6


def limits():
    return Limits(v_min=0.0, v_max=15.0, a_min=-3.0, a_max=3.0)


def test_tracks_reference_without_leader():
    ctrl = CbfQpController(vehicle=VehicleConfig())
    traj = energy_optimal(t0=0.0, distance=250.0, speed=15.0, arrival_time=20.0, final_speed=15.0, limits=limits())
    x, v, dt = 0.0, 15.0, 0.1
    for k in range(200):
        t = k * dt
        u = ctrl.command(
            t=t, dt=dt, distance=250 - x, speed=v, trajectory=traj, leader_gap=None, leader_speed=None, limits=limits()
        )
        v_new = v + u * dt
        x += (v + v_new) / 2 * dt
        v = v_new
    assert x == pytest.approx(250.0, abs=0.05)
    assert ctrl.fallbacks == 0


def test_rear_barrier_brakes_for_a_close_leader():
    ctrl = CbfQpController(vehicle=VehicleConfig())
    traj = energy_optimal(t0=0.0, distance=200.0, speed=15.0, arrival_time=200 / 15, final_speed=15.0, limits=limits())
    # leader 30 m ahead at 14 m/s: b = 30 − 2.5 − 1.8·15 = 0.5, the CBF asks u <= -0.417
    u = ctrl.command(
        t=0.0, dt=0.1, distance=200.0, speed=15.0, trajectory=traj, leader_gap=30.0, leader_speed=14.0, limits=limits()
    )
    b = 30.0 - 2.5 - 1.8 * 15.0
    assert u == pytest.approx((14.0 - 15.0 + 0.5 * b) / 1.8)
    assert ctrl.fallbacks == 0


def test_conflicting_rows_fall_back_to_full_braking_and_are_counted():
    ctrl = CbfQpController(vehicle=VehicleConfig())
    traj = energy_optimal(t0=0.0, distance=200.0, speed=15.0, arrival_time=200 / 15, final_speed=15.0, limits=limits())
    u = ctrl.command(
        t=0.0, dt=0.1, distance=200.0, speed=15.0, trajectory=traj, leader_gap=3.0, leader_speed=0.0, limits=limits()
    )
    assert u == -3.0
    assert ctrl.fallbacks == 1


def test_speed_barriers_keep_speed_in_bounds():
    ctrl = CbfQpController(vehicle=VehicleConfig())
    traj = energy_optimal(t0=0.0, distance=200.0, speed=15.0, arrival_time=200 / 15, final_speed=15.0, limits=limits())
    u = ctrl.command(
        t=0.0, dt=0.1, distance=200.0, speed=15.0, trajectory=traj, leader_gap=None, leader_speed=None, limits=limits()
    )
    assert 15.0 + u * 0.1 <= 15.0 + 1e-12


def test_registered_with_parameters():
    names = {p.name: p.default for p in CONTROLLERS.parameters("cbf-qp")}
    assert names == {"eps": 10.0, "p": 0.1, "phi": 1.8, "k": 0.5, "k_v": 5.0}
    from cavsumo.errors import ConfigError

    with pytest.raises(ConfigError, match="phi must be a positive number"):
        CONTROLLERS.create("cbf-qp", {"phi": -1.0})
    assert math.isclose(CONTROLLERS.create("cbf-qp", {"phi": 2.0}).time_gap_s, 2.0)
