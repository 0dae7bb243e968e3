"""The compiled kernels of the controllers (cavsumo.control.kernels) give their reference's floats
to the last bit: the energy-optimal solve's pieces (every family of it), and the rear-end checks'
grids, caps, verdicts and worst grid points, on random leaders and followers (stopping queues,
joins, constant-speed leaders, NaN plans); follow_plan picks the same plans either way."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cavsumo.control import analytic
from cavsumo.control import kernels as K
from cavsumo.control.analytic import energy_optimal
from cavsumo.control.following import (
    LAG_S,
    LeaderPath,
    _Bound,
    _caps_numpy,
    _first_violation_numpy,
    _grid,
    _grid_size,
    _kernel_args,
    constant_speed,
    follow_plan,
)
from cavsumo.control.trajectory import Limits, Trajectory
from cavsumo.errors import InfeasibleError

LIM = Limits(v_min=0.0, v_max=15.0, a_min=-3.0, a_max=3.0)
SPACING = 8.0


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Bit-equal arrays (NaN where the other has NaN)."""
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def _plans(rng: np.random.Generator, n: int) -> list[Trajectory]:
    plans = []
    while len(plans) < n:
        t0 = float(rng.uniform(0.0, 30.0))
        try:
            plans.append(
                energy_optimal(
                    t0=t0,
                    distance=float(rng.uniform(5.0, 300.0)),
                    speed=float(rng.uniform(0.0, 15.0)),
                    arrival_time=t0 + float(rng.uniform(0.5, 60.0)),
                    final_speed=float(rng.choice([15.0, 9.4, 3.0, 0.0])),
                    limits=LIM,
                )
            )
        except InfeasibleError:
            continue
    plans.append(constant_speed(t0=3.0, speed=12.7))
    return plans


@pytest.mark.parametrize("t0, t1", [(0.0, 0.0), (1.3, 1.3), (0.0, 0.2), (2.1, 7.35), (17.3, 61.9), (1e-3, 1e3)])
def test_the_grid_is_numpys_linspace(t0, t1):
    assert _same(K.grid(t0, t1, _grid_size(t0, t1)), _grid(t0, t1))


def test_caps_and_verdicts_equal_the_numpy_reference_to_the_last_bit():
    rng = np.random.default_rng(11)
    plans = _plans(rng, 60)
    verdicts = {True: 0, False: 0}
    for _ in range(400):
        lead, plan = plans[int(rng.integers(len(plans)))], plans[int(rng.integers(len(plans)))]
        leader = LeaderPath(offset=float(rng.uniform(-20.0, 60.0)), path=lead)
        t0 = float(rng.uniform(plan.t0 - 1.0, plan.t0 + 2.0))
        t1 = max(t0, plan.end + float(rng.uniform(-3.0, 3.0)))
        ts = _grid(t0, t1)
        brake = float(rng.choice([3.0, 4.5]))
        ref = _caps_numpy(leader, SPACING, brake, ts)
        got = K.caps(*_kernel_args(lead), leader.offset, SPACING, brake, ts, LAG_S)
        assert _same(got[0], ref[0]) and _same(got[1], ref[1])
        for end in (plan.end, t1, t0 + 0.5 * (t1 - t0)):
            n = max(int(np.searchsorted(ts, end + 1e-9, side="right")), 1)
            want = _first_violation_numpy(plan, ts[:n], ref[0][:n], ref[1][:n], brake)
            have = K.first_violation(*_kernel_args(plan), ts, n, ref[0], ref[1], brake, 0.01, 0.05, 2.0)
            assert have == want
            verdicts[want < 0] += 1
    assert verdicts[True] > 50 and verdicts[False] > 50  # both answers and many worst points compared


def test_a_nan_in_a_plan_gives_the_reference_verdict():
    ts = _grid(0.0, 4.0)
    lead = constant_speed(t0=0.0, speed=10.0)
    caps = _caps_numpy(LeaderPath(offset=30.0, path=lead), SPACING, 3.0, ts)
    for k in (0, 3, len(ts) - 1):
        cap = caps[0].copy()
        cap[k] = math.nan
        for plan in (constant_speed(t0=0.0, speed=14.0), constant_speed(t0=0.0, speed=2.0)):
            want = _first_violation_numpy(plan, ts, cap, caps[1], 3.0)
            have = K.first_violation(*_kernel_args(plan), ts, len(ts), cap, caps[1], 3.0, 0.01, 0.05, 2.0)
            assert have == want == k  # the first NaN is the worst point, as numpy's argmax has it


def _bits(pieces) -> list[tuple[int, ...]]:
    """Pieces as the bits of their floats (-0.0 and 0.0 apart)."""
    return [tuple(np.array(p, dtype=float).view(np.int64).tolist()) for p in pieces]


def test_the_compiled_solve_gives_the_reference_pieces_to_the_last_bit():
    # random durations across the window of each case: every family of the solve (unconstrained,
    # the fast family with and without v_max, and its mirror for slow arrivals down to v_min)
    rng = np.random.default_rng(17)
    branches = {"unconstrained": 0, "fast": 0, "mirrored": 0}
    from cavsumo.scheduling.bounds import earliest_trackable_arrival, latest_arrival

    checked = 0
    while checked < 3000:
        a, d = float(rng.choice([1.5, 3.0, 4.0])), float(rng.choice([3.0, 4.5, 6.0]))
        vmin, vmax = float(rng.choice([0.0, 0.0, 2.0])), float(rng.choice([12.7, 15.0, 20.0]))
        v0 = float(rng.uniform(vmin, vmax))
        vc = float(rng.choice([vmax, rng.uniform(vmin, vmax), vmin]))
        L = float(rng.uniform(1.0, 400.0))
        lo = earliest_trackable_arrival(distance=L, speed=v0, crossing_speed=vc, v_max=vmax, a_max=a, a_min=-d)
        hi = latest_arrival(distance=L, speed=v0, crossing_speed=vc, v_min=vmin, a_max=a, a_min=-d)
        if not (math.isfinite(lo) and hi >= lo and lo > 0):
            continue
        T = float(lo + (min(hi, lo + 120.0) - lo) * rng.choice([0.0, 1e-9, rng.uniform(), 1.0]))
        args = (T, L, v0, vc, min(vmin, v0, vc), vmax, a, d)
        ref = analytic._solve(*args)
        assert _bits(analytic._solve_compiled(*args)) == _bits(ref), args
        branches["unconstrained" if len(ref) == 1 else "fast" if L >= 0.5 * (v0 + vc) * T else "mirrored"] += 1
        checked += 1
    assert min(branches.values()) > 200, branches


@pytest.mark.parametrize(
    "args",
    [  # T**2 by libm's pow is not T * T here: found by the fingerprints (benchmarks/fingerprint.py)
        (9.649644736269352, 109.53385007685995, 11.65432595072886, 15.0, 0.0, 15.0, 3.0, 3.0),
        (23.72321834175787, 248.50611739166135, 14.877652166773217, 15.0, 0.0, 15.0, 3.0, 3.0),
    ],
)
def test_the_compiled_solve_squares_as_python_does(args):
    assert _bits(analytic._solve_compiled(*args)) == _bits(analytic._solve(*args))


def _follow_outcomes(rng: np.random.Generator, n: int) -> list:
    """follow_plan's plans (as bits) or errors for n random followers behind a leader that stops."""
    lead = energy_optimal(t0=0.0, distance=250.0, speed=15.0, arrival_time=60.0, final_speed=15.0, limits=LIM)
    out = []
    for _ in range(n):
        t0 = float(rng.uniform(0.0, 20.0))
        dist = float(250.0 + rng.uniform(-10.0, 40.0))
        kw = dict(
            t0=t0,
            distance=dist,
            speed=float(rng.uniform(0.0, 15.0)),
            arrival_time=float(rng.uniform(58.0, 75.0)),
            final_speed=15.0,
            limits=LIM,
            spacing=SPACING,
            leader=LeaderPath(offset=dist - 250.0 - lead.position(t0), path=lead),
        )
        try:
            p = follow_plan(energy_optimal, **kw)
            out.append(_bits([p.times, p.x, p.v, p.u, p.jerk]) + [p.following])
        except InfeasibleError as exc:
            out.append(type(exc).__name__)
    return out


@pytest.mark.parametrize("reference", ["numpy checks", "python solve"])
def test_follow_plan_gives_the_same_plans_with_the_references(reference, monkeypatch):
    compiled = _follow_outcomes(np.random.default_rng(5), 80)
    if reference == "numpy checks":
        monkeypatch.setattr(_Bound.__init__, "__kwdefaults__", {"compiled": False})
    else:
        monkeypatch.setattr(analytic, "_solve_compiled", analytic._solve)
    assert _follow_outcomes(np.random.default_rng(5), 80) == compiled
    assert sum(isinstance(o, list) and o[-1] for o in compiled) > 5  # joins were searched
