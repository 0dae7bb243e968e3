"""Arrival-time bounds sigma, sigma-hat and latest (docs/model.md "Bounds"), checked against hand computations."""

from __future__ import annotations

import math
import random

import pytest

from cavsumo.scheduling.bounds import (
    earliest_arrival,
    earliest_trackable_arrival,
    latest_arrival,
    reachable,
)

A, D, VMAX = 3.0, 3.0, 15.0


def sigma(L, v0, **kw):
    return earliest_arrival(distance=L, speed=v0, v_max=kw.get("v_max", VMAX), a_max=kw.get("a_max", A))


def sigma_hat(L, v0, vc, **kw):
    return earliest_trackable_arrival(
        distance=L,
        speed=v0,
        crossing_speed=vc,
        v_max=kw.get("v_max", VMAX),
        a_max=kw.get("a_max", A),
        a_min=kw.get("a_min", -D),
    )


def latest(L, v0, vc, v_min=0.0, **kw):
    return latest_arrival(
        distance=L, speed=v0, crossing_speed=vc, v_min=v_min, a_max=kw.get("a_max", A), a_min=kw.get("a_min", -D)
    )


def test_cruising_at_vmax_all_bounds_equal_L_over_vmax():
    # v0 = v_max = v_c: no acceleration at all, 150 m at 15 m/s = 10 s
    assert sigma(150.0, 15.0) == pytest.approx(10.0, abs=1e-12)
    assert sigma_hat(150.0, 15.0, 15.0) == pytest.approx(10.0, abs=1e-12)


def test_sigma_accelerate_then_cruise_by_hand():
    # v0 = 10, L = 250: d_a = (225 - 100)/6 = 125/6 m, sigma = 5/3 + (250 - 125/6)/15 = 1525/90 s
    assert sigma(250.0, 10.0) == pytest.approx(1525.0 / 90.0, abs=1e-12)


def test_sigma_never_reaches_vmax_by_hand():
    # v0 = 0, L = 30 < d_a = 37.5: sigma = sqrt(2*3*30)/3 = sqrt(180)/3
    assert sigma(30.0, 0.0) == pytest.approx(math.sqrt(180.0) / 3.0, abs=1e-12)
    # v0 = 5, L = 10: sqrt(25 + 60) - 5 over 3
    assert sigma(10.0, 5.0) == pytest.approx((math.sqrt(85.0) - 5.0) / 3.0, abs=1e-12)


def test_sigma_zero_or_negative_distance_is_zero():
    assert sigma(0.0, 7.0) == 0.0
    assert sigma(-3.0, 7.0) == 0.0


def test_sigma_above_vmax_keeps_own_speed():
    assert sigma(100.0, 20.0) == pytest.approx(5.0)


def test_sigma_hat_bang_cruise_bang_by_hand():
    # v0 = v_c = 10, L = 250: d1 = d3 = 125/6, sigma-hat = 5/3 + 5/3 + (250 - 125/3)/15 = 155/9
    assert sigma_hat(250.0, 10.0, 10.0) == pytest.approx(155.0 / 9.0, abs=1e-12)
    # v0 = 0, v_c = 5, a = 2, d = 4, L = 200: d1 = 225/4 = 56.25, d3 = 200/8 = 25,
    # sigma-hat = 7.5 + 2.5 + (200 - 81.25)/15 = 10 + 7.916666...
    assert sigma_hat(200.0, 0.0, 5.0, a_max=2.0, a_min=-4.0) == pytest.approx(10.0 + 118.75 / 15.0, abs=1e-12)


def test_sigma_hat_bang_bang_by_hand():
    # v0 = v_c = 0, L = 30: no room to reach 15; peak v^2 = 2*3*15 = 90 halfway, sigma-hat = 2 sqrt(90)/3
    assert sigma_hat(30.0, 0.0, 0.0) == pytest.approx(2.0 * math.sqrt(90.0) / 3.0, abs=1e-12)
    # v0 = 4, v_c = 6, a = 1, d = 2, L = 20: v^2 = (2*1*2*20 + 2*16 + 36)/3 = 148/3
    vh = math.sqrt(148.0 / 3.0)
    assert sigma_hat(20.0, 4.0, 6.0, a_max=1.0, a_min=-2.0) == pytest.approx((vh - 4.0) + (vh - 6.0) / 2.0, abs=1e-12)


def test_sigma_hat_pure_acceleration_boundary():
    # v_c^2 = v0^2 + 2aL exactly: the only plan is full acceleration, (v_c - v0)/a
    assert sigma_hat(12.5, 5.0, 10.0) == pytest.approx(5.0 / 3.0, abs=1e-9)


def test_sigma_hat_infeasible_is_inf():
    assert sigma_hat(10.0, 0.0, 15.0) == math.inf  # 225 > 0 + 60: cannot accelerate in time
    assert sigma_hat(10.0, 15.0, 0.0) == math.inf  # 225 > 60: cannot brake in time
    assert sigma_hat(100.0, 10.0, 16.0) == math.inf  # crossing above v_max
    assert sigma_hat(-5.0, 10.0, 10.0) == math.inf  # past the line
    assert not reachable(distance=10.0, speed=15.0, crossing_speed=0.0, a_max=A, a_min=-D)
    assert reachable(distance=37.5, speed=15.0, crossing_speed=0.0, a_max=A, a_min=-D)


def test_sigma_hat_at_the_line():
    assert sigma_hat(0.0, 8.0, 8.0) == 0.0
    assert sigma_hat(0.0, 8.0, 7.0) == math.inf


def test_sigma_hat_above_vmax_brakes_first():
    # v0 = 18: brake 1 s (3 m/s^2) covering (324 - 225)/6 = 16.5 m, then cruise the remaining 183.5 m
    # at 15 (v_c = 15): 1 + 183.5/15
    assert sigma_hat(200.0, 18.0, 15.0) == pytest.approx(1.0 + 183.5 / 15.0, abs=1e-12)
    # floating noise above v_max is clamped
    assert sigma_hat(150.0, 15.0 + 1e-12, 15.0) == pytest.approx(10.0, abs=1e-9)


def test_latest_can_stop_and_wait_is_inf():
    # stopping from 10 takes 100/6 m, restarting to 10 another 100/6 m: 33.3 m <= 250
    assert latest(250.0, 10.0, 10.0) == math.inf
    assert latest(100.0 / 3.0, 10.0, 10.0) == math.inf  # exactly enough room


def test_latest_bang_bang_by_hand():
    # L = 20 < 33.3: lowest speed v*^2 = (3*100 + 3*100 - 2*3*3*20)/6 = 40, latest = 2 (10 - sqrt 40)/3
    assert latest(20.0, 10.0, 10.0) == pytest.approx(2.0 * (10.0 - math.sqrt(40.0)) / 3.0, abs=1e-12)


def test_latest_dwell_at_vmin_by_hand():
    # v_min = 5: d1 = d3 = (100 - 25)/6 = 12.5; latest = 5/3 + 5/3 + (250 - 25)/5 = 10/3 + 45
    assert latest(250.0, 10.0, 10.0, v_min=5.0) == pytest.approx(10.0 / 3.0 + 45.0, abs=1e-12)


def test_latest_infeasible_is_minus_inf():
    assert latest(10.0, 15.0, 0.0) == -math.inf
    assert latest(10.0, 0.0, 15.0) == -math.inf
    assert latest(100.0, 10.0, 1.0, v_min=2.0) == -math.inf  # crossing below the floor


def test_latest_below_vmin_relaxes_floor():
    # v0 = 1 < v_min = 2: floor becomes 1; v_c = 3: d3 = (9 - 1)/6 = 4/3 m to accelerate at the end,
    # latest = 2/3 + (100 - 4/3)/1
    assert latest(100.0, 1.0, 3.0, v_min=2.0) == pytest.approx(2.0 / 3.0 + 100.0 - 4.0 / 3.0, abs=1e-12)


def test_bounds_reject_bad_limits():
    with pytest.raises(ValueError):
        earliest_trackable_arrival(distance=10, speed=5, crossing_speed=5, v_max=15, a_max=3, a_min=3)
    with pytest.raises(ValueError):
        earliest_arrival(distance=10, speed=5, v_max=15, a_max=0)
    with pytest.raises(ValueError):
        latest_arrival(distance=10, speed=5, crossing_speed=5, v_min=-1, a_max=3, a_min=-3)


def test_random_orderings():
    """sigma <= sigma-hat <= latest, sigma-hat finite iff latest finite-or-inf, on random inputs."""
    rng = random.Random(7)
    checked = 0
    for _ in range(4000):
        L = rng.uniform(0.0, 300.0)
        v0 = rng.choice([rng.uniform(0.0, 15.0), rng.uniform(15.0, 20.0), 0.0, 15.0])
        vc = rng.uniform(0.0, 15.0)
        a, d = rng.uniform(0.5, 4.0), rng.uniform(0.5, 6.0)
        vmin = rng.choice([0.0, 0.0, rng.uniform(0.0, 5.0)])
        s = earliest_arrival(distance=L, speed=v0, v_max=VMAX, a_max=a)
        sh = earliest_trackable_arrival(distance=L, speed=v0, crossing_speed=vc, v_max=VMAX, a_max=a, a_min=-d)
        lt = latest_arrival(distance=L, speed=v0, crossing_speed=vc, v_min=vmin, a_max=a, a_min=-d)
        assert s <= sh * (1 + 1e-12) + 1e-12
        feasible = reachable(distance=L, speed=v0, crossing_speed=vc, a_max=a, a_min=-d)
        assert math.isfinite(sh) == feasible
        if vc >= vmin:
            assert (lt > -math.inf) == feasible
        if feasible and vc >= vmin:
            assert sh <= lt * (1 + 1e-12) + 1e-12
            checked += 1
        # sigma-hat is at least the time to cover L at the faster of v0 and v_max
        assert sh >= L / max(v0, VMAX) - 1e-12
    assert checked > 1000
