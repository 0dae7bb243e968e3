"""Energy-optimal fixed-time trajectory with speed and acceleration bounds (docs/model.md "Controller")."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from cavsumo.control.analytic import (
    Limits,
    Trajectory,
    energy_optimal,
    energy_unconstrained,
    unconstrained_coefficients,
)
from cavsumo.errors import InfeasibleError
from cavsumo.scheduling.bounds import earliest_trackable_arrival, latest_arrival

LIM = Limits()


def plan(L, v0, vc, T, lim=LIM, t0=0.0):
    return energy_optimal(t0=t0, distance=L, speed=v0, arrival_time=t0 + T, final_speed=vc, limits=lim)


def window(L, v0, vc, lim):
    sh = earliest_trackable_arrival(
        distance=L, speed=v0, crossing_speed=vc, v_max=lim.v_max, a_max=lim.a_max, a_min=lim.a_min
    )
    lt = latest_arrival(distance=L, speed=v0, crossing_speed=vc, v_min=lim.v_min, a_max=lim.a_max, a_min=lim.a_min)
    return sh, lt


def random_case(rng, *, near_bounds=True):
    """(L, v0, vc, T, limits) with sigma-hat <= T <= latest."""
    while True:
        lim = Limits(
            v_min=rng.choice([0.0, 0.0, 0.0, 2.0]),
            v_max=rng.choice([15.0, 15.0, 13.9]),
            a_min=-rng.uniform(1.5, 4.5),
            a_max=rng.uniform(1.0, 3.5),
        )
        L = rng.uniform(2.0, 300.0)
        v0 = rng.choice([rng.uniform(0.0, lim.v_max), rng.uniform(0.0, lim.v_max), lim.v_max, 0.0])
        vc = rng.uniform(lim.v_min, lim.v_max)
        sh, lt = window(L, v0, vc, lim)
        if not math.isfinite(sh) or lt < sh:
            continue
        top = min(lt, sh + 90.0)
        r = rng.random()
        if near_bounds:
            r = rng.choice([0.0, 1e-12, 1e-9, 1e-6, 1e-3, r, r, r, 1.0 - 1e-6, 1.0])
        return L, v0, vc, sh + r * (top - sh), lim


def dense(tr: Trajectory, n=1500):
    ts = np.linspace(tr.t0, tr.end, n)
    # add both sides of every breakpoint
    ts = np.sort(np.concatenate([ts, np.array(tr.times[1:-1]) - 1e-9, np.array(tr.times[1:-1]) + 1e-9]))
    ts = ts[(ts >= tr.t0) & (ts <= tr.end)]
    return ts, np.array([tr.velocity(t) for t in ts]), np.array([tr.acceleration(t) for t in ts])


def assert_feasible(tr, L, v0, vc, T, lim, t0=0.0):
    assert tr.t0 == t0 and tr.times[0] == t0
    assert tr.end == pytest.approx(t0 + T, abs=1e-12)
    assert tr.position(tr.end) == pytest.approx(L, abs=1e-6)
    assert tr.velocity(tr.end) == pytest.approx(vc, abs=1e-6)
    assert all(b >= a for a, b in zip(tr.times, tr.times[1:]))
    _, v, u = dense(tr)
    lo = min(lim.v_min, v0, vc)
    assert v.min() >= lo - 1e-9 and v.max() <= lim.v_max + 1e-9
    assert u.min() >= lim.a_min - 1e-9 and u.max() <= lim.a_max + 1e-9


def piece_jumps(tr):
    """|u| jumps at interior breakpoints."""
    out = []
    for i in range(len(tr.x) - 1):
        h = tr.times[i + 1] - tr.times[i]
        out.append(abs(tr.u[i] + tr.jerk[i] * h - tr.u[i + 1]))
    return out


# ---------------------------------------------------------------- limits and trajectory basics


def test_limits_validation():
    with pytest.raises(ValueError, match="v_min"):
        Limits(v_min=-1.0)
    with pytest.raises(ValueError, match="v_max"):
        Limits(v_min=5.0, v_max=5.0)
    with pytest.raises(ValueError, match="a_min"):
        Limits(a_min=0.0)
    with pytest.raises(ValueError, match="a_max"):
        Limits(a_max=-1.0)
    with pytest.raises(ValueError):
        Limits(v_max=math.inf)


def test_trajectory_before_and_after_plan():
    tr = plan(100.0, 10.0, 12.0, 9.0, t0=50.0)
    assert tr.position(10.0) == 0.0 and tr.velocity(10.0) == 10.0
    # after the end: straight line at the final speed, zero acceleration
    assert tr.position(59.0 + 2.0) == pytest.approx(100.0 + 2.0 * 12.0, abs=1e-9)
    assert tr.velocity(70.0) == pytest.approx(12.0, abs=1e-12)
    assert tr.acceleration(70.0) == 0.0


def test_trivial_at_the_line():
    tr = plan(0.0, 7.0, 7.0, 0.0, t0=3.0)
    assert tr.end == 3.0 and tr.energy() == 0.0
    assert tr.position(4.0) == pytest.approx(7.0)


def test_standing_at_the_line_waiting():
    tr = plan(0.0, 0.0, 0.0, 10.0)
    assert tr.end == 10.0 and tr.energy() == 0.0 and tr.position(5.0) == 0.0


# ---------------------------------------------------------------- unconstrained closed form


@pytest.mark.parametrize("L,v0,vc,T", [(100.0, 10.0, 12.0, 9.0), (200.0, 12.0, 8.0, 18.0), (50.0, 3.0, 9.0, 8.0)])
def test_unconstrained_matches_closed_form(L, v0, vc, T):
    A = 6 * ((v0 + vc) * T - 2 * L) / T**3
    B = (6 * L - 2 * (2 * v0 + vc) * T) / T**2
    assert unconstrained_coefficients(distance=L, speed=v0, duration=T, final_speed=vc) == pytest.approx((A, B))
    tr = plan(L, v0, vc, T)
    assert len(tr.x) == 1 and tr.jerk[0] == pytest.approx(A, rel=1e-12) and tr.u[0] == pytest.approx(B, rel=1e-12)
    for tau in np.linspace(0.0, T, 17):
        if tau < T:
            assert tr.acceleration(tau) == pytest.approx(A * tau + B, abs=1e-12)
        assert tr.velocity(tau) == pytest.approx(v0 + B * tau + A * tau**2 / 2, abs=1e-10)
        assert tr.position(tau) == pytest.approx(v0 * tau + B * tau**2 / 2 + A * tau**3 / 6, abs=1e-9)
    half = energy_unconstrained(distance=L, speed=v0, duration=T, final_speed=vc)
    # Simpson's rule is exact for the quadratic u^2
    simpson = T / 6 * (B**2 + 4 * (A * T / 2 + B) ** 2 + (A * T + B) ** 2)
    assert half == pytest.approx(simpson / 2, rel=1e-12)
    assert tr.energy() == pytest.approx(2 * half, rel=1e-12)


def test_energy_unconstrained_zero_for_constant_speed():
    assert energy_unconstrained(distance=150.0, speed=10.0, duration=15.0, final_speed=10.0) == pytest.approx(
        0.0, abs=1e-12
    )


# ---------------------------------------------------------------- constrained cases by hand


def test_at_sigma_hat_bang_cruise_bang():
    # v0 = v_c = 10, L = 250: sigma-hat = 155/9; accelerate 5/3 s, cruise 125/9 s, brake 5/3 s
    tr = plan(250.0, 10.0, 10.0, 155.0 / 9.0)
    assert tr.u == pytest.approx((3.0, 0.0, -3.0)) and tr.jerk == (0.0, 0.0, 0.0)
    assert np.diff(tr.times) == pytest.approx([5.0 / 3.0, 125.0 / 9.0, 5.0 / 3.0])
    assert tr.energy() == pytest.approx(2 * 9.0 * 5.0 / 3.0)


def test_cruise_arc_at_vmax_by_hand():
    # v0 = v_c = 10, L = 250, T = 17.5 > sigma-hat: ramps of slope k up to 15 and back, cruise between.
    # Shortfall vs cruising: v_max T - L = 12.5 = 2 * (Delta * l / 3) with Delta = 5 and l = sqrt(2 Delta / k)
    # -> l = 3.75 s, k = 2 Delta / l^2 = 32/45; energy = 2 * k^2 l^3 / 3 = 160/9; cruise 10 s.
    tr = plan(250.0, 10.0, 10.0, 17.5)
    assert np.diff(tr.times) == pytest.approx([3.75, 10.0, 3.75], abs=1e-9)
    assert tr.jerk[0] == pytest.approx(-32.0 / 45.0, rel=1e-9)
    assert tr.v[1] == pytest.approx(15.0, abs=1e-9) and tr.u[1] == 0.0
    assert tr.energy() == pytest.approx(160.0 / 9.0, rel=1e-9)
    assert max(piece_jumps(tr)) < 1e-9  # u continuous at the junctions


def test_dwell_at_standstill_by_hand():
    # v0 = v_c = 10, L = 250, T = 100, v_min = 0: ramps down to 0 and back up (mirror of the case above):
    # 250 = 2 * (2 Delta l / 3) with Delta = 10 -> l = 37.5 s, k = 20 / l^2; dwell 25 s; energy = 64/9
    tr = plan(250.0, 10.0, 10.0, 100.0)
    assert np.diff(tr.times) == pytest.approx([37.5, 25.0, 37.5], abs=1e-7)
    assert tr.v[1] == pytest.approx(0.0, abs=1e-9)
    assert tr.position(50.0) == pytest.approx(125.0, abs=1e-7)
    assert tr.energy() == pytest.approx(64.0 / 9.0, rel=1e-8)


def test_cruise_first_when_starting_at_vmax():
    # v0 = 15, v_c = 5, L = 200: sigma-hat = 10/3 + (200 - 200/6)/15; a little later: cruise, then ramp down
    sh, _ = window(200.0, 15.0, 5.0, LIM)
    assert sh == pytest.approx(10.0 / 3.0 + (200.0 - 200.0 / 6.0) / 15.0)
    tr = plan(200.0, 15.0, 5.0, sh + 0.3)
    assert tr.u[0] == 0.0 and tr.jerk[0] == 0.0 and tr.v[0] == 15.0
    assert_feasible(tr, 200.0, 15.0, 5.0, sh + 0.3, LIM)


def test_latest_with_vmin_floor():
    # v_min = 5: latest = 10/3 + 45 (brake 5/3 s, 45 s at 5 m/s, accelerate 5/3 s)
    lim = Limits(v_min=5.0)
    _, lt = window(250.0, 10.0, 10.0, lim)
    tr = plan(250.0, 10.0, 10.0, lt, lim)
    assert tr.u == pytest.approx((-3.0, 0.0, 3.0))
    assert np.diff(tr.times) == pytest.approx([5.0 / 3.0, 45.0, 5.0 / 3.0])
    tr = plan(250.0, 10.0, 10.0, lt - 1.0, lim)
    assert_feasible(tr, 250.0, 10.0, 10.0, lt - 1.0, lim)
    assert min(dense(tr)[1]) == pytest.approx(5.0, abs=1e-9)  # rides the floor
    with pytest.raises(InfeasibleError, match="later"):
        plan(250.0, 10.0, 10.0, lt + 1e-3, lim)
    tr = plan(250.0, 10.0, 10.0, lt + 5e-7, lim)  # within tolerance: the limiting plan, ending at latest
    assert tr.end == pytest.approx(lt, abs=1e-12) and tr.u == pytest.approx((-3.0, 0.0, 3.0))


def test_saturated_control_arcs():
    # strong speed change in a short time: u saturates at a_max before ramping down to v_max
    lim = Limits(a_max=1.5, a_min=-2.0)
    sh, lt = window(150.0, 0.0, 12.0, lim)
    T = sh + 0.2
    tr = plan(150.0, 0.0, 12.0, T, lim)
    assert_feasible(tr, 150.0, 0.0, 12.0, T, lim)
    assert tr.u[0] == pytest.approx(1.5) and tr.jerk[0] == 0.0 and tr.times[1] > 1.0
    assert max(piece_jumps(tr)) < 1e-9


def test_above_vmax_brakes_first():
    tr = plan(200.0, 18.0, 15.0, 14.0)
    assert tr.u[0] == -3.0 and tr.times[1] == pytest.approx(1.0)
    ts, v, u = dense(tr)
    assert v[ts >= 1.0 + 1e-6].max() <= 15.0 + 1e-9
    assert tr.position(tr.end) == pytest.approx(200.0, abs=1e-6)


# ---------------------------------------------------------------- infeasible requests


def test_infeasible_requests():
    sh, _ = window(250.0, 10.0, 10.0, LIM)
    with pytest.raises(InfeasibleError, match="earlier"):
        plan(250.0, 10.0, 10.0, sh - 1e-4)
    with pytest.raises(InfeasibleError, match="reached"):
        plan(10.0, 15.0, 0.0, 5.0)
    with pytest.raises(InfeasibleError, match="outside"):
        plan(100.0, 10.0, 16.0, 10.0)
    with pytest.raises(InfeasibleError, match="later"):
        plan(20.0, 10.0, 10.0, 10.0)  # cannot slow down enough in 20 m
    # within 1e-6 of sigma-hat: the bang-cruise-bang limit, ending at sigma-hat
    tr = plan(250.0, 10.0, 10.0, sh - 5e-7)
    assert tr.end == pytest.approx(sh, abs=1e-12) and tr.u == pytest.approx((3.0, 0.0, -3.0))


# ---------------------------------------------------------------- random feasible cases


def test_random_feasible_cases():
    rng = random.Random(11)
    for _ in range(400):
        L, v0, vc, T, lim = random_case(rng)
        t0 = rng.uniform(0.0, 1000.0)
        tr = plan(L, v0, vc, T, lim, t0=t0)
        assert_feasible(tr, L, v0, vc, T, lim, t0=t0)
        sh, lt = window(L, v0, vc, lim)
        if T - sh > 1e-3 and lt - T > 1e-3:
            assert max(piece_jumps(tr), default=0.0) < 1e-6, (L, v0, vc, T, lim)


def test_no_bounded_plan_takes_less_than_the_unconstrained_optimum():
    # the join search's energy floor (cavsumo.control.following): kinematics.least_energy
    from cavsumo import kinematics

    rng = random.Random(8)
    for _ in range(300):
        L, v0, vc, T, lim = random_case(rng)
        if T <= 0:
            continue
        tr = plan(L, v0, vc, T, lim)
        assert kinematics.least_energy(L, v0, vc, T) <= tr.energy() * (1 + 1e-9) + 1e-12


def test_energy_decreases_away_from_sigma_hat():
    # more time (up to the unconstrained optimum's) never costs more energy near sigma-hat
    sh, _ = window(250.0, 10.0, 10.0, LIM)
    energies = [plan(250.0, 10.0, 10.0, sh + dt).energy() for dt in (0.0, 1e-6, 1e-3, 0.1, 0.5, 1.0, 2.0)]
    assert all(b < a for a, b in zip(energies, energies[1:]))


# ---------------------------------------------------------------- optimality vs a discretised QP


def qp_energy(L, v0, vc, T, lim, N=100):
    """Minimum of int u^2 over piecewise-constant u on N intervals (exact dynamics), solved by SLSQP.

    Unknowns are the grid speeds v_1..v_{N-1} (v_0 = v0, v_N = vc); u_k = (v_{k+1} - v_k)/h and
    the distance is exactly h * sum (v_k + v_{k+1})/2.  Piecewise-constant controls are a subset
    of the continuous ones and the speed is piecewise linear (bounds at the grid points hold
    everywhere), so this is an upper bound of the continuous optimum converging to it as N grows.
    """
    optimize = pytest.importorskip("scipy.optimize")
    h = T / N
    n = N - 1
    lo_v, hi_v = min(lim.v_min, v0, vc), lim.v_max

    def diffs(v):
        return np.diff(np.concatenate(([v0], v, [vc])))

    def energy(v):
        dv = diffs(v)
        return dv @ dv / h

    def grad(v):
        dv = diffs(v)
        return 2.0 * (dv[:-1] - dv[1:]) / h

    Dm = np.eye(N, n) - np.eye(N, n, k=-1)  # diffs(v) = Dm @ v + off
    off = np.zeros(N)
    off[0], off[-1] = -v0, vc
    constraints = [
        {"type": "ineq", "fun": lambda v: Dm @ v + off - lim.a_min * h, "jac": lambda v: Dm},
        {"type": "ineq", "fun": lambda v: lim.a_max * h - Dm @ v - off, "jac": lambda v: -Dm},
        {
            "type": "eq",
            "fun": lambda v: np.array([h * v.sum() + h * (v0 + vc) / 2 - L]),
            "jac": lambda v: np.full((1, n), h),
        },
    ]
    start = np.clip(np.linspace(v0, vc, N + 1)[1:-1], lo_v, hi_v)
    res = optimize.minimize(
        energy,
        start,
        jac=grad,
        method="SLSQP",
        bounds=optimize.Bounds(np.full(n, lo_v), np.full(n, hi_v)),
        constraints=constraints,
        options={"maxiter": 500, "ftol": 1e-12},
    )
    assert res.success, res.message
    return float(res.fun)


def test_optimal_against_discretised_qp():
    rng = random.Random(5)
    done = 0
    while done < 20:
        L, v0, vc, _, lim = random_case(rng, near_bounds=False)
        sh, lt = window(L, v0, vc, lim)
        top = min(lt, sh + 60.0)
        T = sh + rng.uniform(0.03, 1.0) * (top - sh)
        tr = plan(L, v0, vc, T, lim)
        A, B = unconstrained_coefficients(distance=L, speed=v0, duration=T, final_speed=vc)
        if len(tr.x) == 1 and tr.jerk[0] == pytest.approx(A) and tr.u[0] == pytest.approx(B):
            continue  # only cases with an active bound
        ours, ref = tr.energy(), qp_energy(L, v0, vc, T, lim)
        assert ours <= ref * (1 + 1e-5) + 1e-7, (L, v0, vc, T, lim, ours, ref)
        assert ours >= ref * (1 - 1e-2) - 1e-6, (L, v0, vc, T, lim, ours, ref)
        done += 1


def test_qp_reference_agrees_on_unconstrained_case():
    # sanity of the reference itself: it reproduces the closed form within discretisation error
    ref = qp_energy(100.0, 10.0, 12.0, 9.0, LIM)
    exact = 2 * energy_unconstrained(distance=100.0, speed=10.0, duration=9.0, final_speed=12.0)
    assert ref == pytest.approx(exact, rel=1e-3) and ref >= exact * (1 - 1e-9)


# ---------------------------------------------------------------- tracking with SUMO-like steps


def test_ballistic_tracking():
    rng = random.Random(3)
    dt = 0.1
    for _ in range(60):
        L, v0, vc, T, lim = random_case(rng)
        n = math.ceil(T / dt - 1e-9)
        T_grid = n * dt
        sh, lt = window(L, v0, vc, lim)
        if T_grid > lt:
            continue
        tr = plan(L, v0, vc, T_grid, lim)
        x, v = 0.0, v0
        for k in range(n):
            u = (tr.velocity((k + 1) * dt) - v) / dt
            v_new = v + u * dt
            x += (v + v_new) / 2 * dt
            v = v_new
        assert abs(x - L) < 0.05, (L, v0, vc, T_grid, lim, x)
        assert v == pytest.approx(vc, abs=1e-6)
