"""The rear-end constraint of the paper's problem (x_p − x ≥ l) in the planned trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from cavsumo.control.analytic import energy_optimal
from cavsumo.control.following import LeaderPath, RearEndInfeasible, constant_speed, follow_plan, keeps_distance
from cavsumo.control.trajectory import Limits
from cavsumo.errors import InfeasibleError

LIM = Limits(v_min=0.0, v_max=15.0, a_min=-3.0, a_max=3.0)
SPACING = 8.0  # length 5 + min gap 2.5 + margin 0.5
VC = 15.0


def _leader(zone=250.0, t0=0.0, arrival=60.0):
    """A leader that entered the zone at full speed and waits (stops) for a late crossing."""
    return energy_optimal(t0=t0, distance=zone, speed=15.0, arrival_time=arrival, final_speed=VC, limits=LIM)


def _sample(traj, t0, t1, n=4000):
    ts = np.linspace(t0, t1, n)
    return ts, np.array([traj.position(t) for t in ts]), np.array([traj.velocity(t) for t in ts])


def test_the_unconstrained_plans_of_a_queue_collide():
    """Two CAVs with similar long delays get nearly the same plan: they stop at the same spot."""
    lead = _leader()
    # follower enters 2 s later at the zone start, crosses 1.5 s after the leader
    free = energy_optimal(t0=2.0, distance=250.0, speed=15.0, arrival_time=61.5, final_speed=VC, limits=LIM)
    path = LeaderPath(offset=250.0 - 250.0 + lead.position(2.0) * 0 + 0.0, path=lead)  # same zone start
    ts = np.linspace(2.0, 61.5, 2000)
    gap = np.array([path.offset + lead.position(t) - free.position(t) for t in ts])
    assert gap.min() < SPACING  # the plain energy-optimal plan violates x_p − x ≥ l
    assert not keeps_distance(free, path, SPACING, brake=3.0)


@pytest.mark.parametrize("delay", [1.5, 2.5, 6.0])
def test_the_constrained_plan_keeps_the_distance_and_the_arrival(delay):
    lead = _leader()
    # the follower is 30 m behind the leader's zone start when it is planned at t = 2 s
    t0, behind = 2.0, 30.0 - 15.0 * 2.0
    dist = 250.0 + behind
    path = LeaderPath(offset=dist - 250.0, path=lead)
    arrival = 60.0 + delay
    plan = follow_plan(
        energy_optimal,
        t0=t0,
        distance=dist,
        speed=15.0,
        arrival_time=arrival,
        final_speed=VC,
        limits=LIM,
        leader=path,
        spacing=SPACING,
    )
    assert plan.following
    ts, x, v = _sample(plan, t0, arrival)
    xl = np.array([path.offset + lead.position(t) for t in ts])
    assert (xl - x).min() >= SPACING - 0.02  # planner tolerance: still 0.5 m above SUMO's min gap
    assert abs(plan.position(arrival) - dist) < 1e-6 and abs(plan.velocity(arrival) - VC) < 1e-6
    assert v.min() >= -1e-9 and v.max() <= LIM.v_max + 1e-9
    acc = np.diff(v) / np.diff(ts)
    assert acc.min() >= LIM.a_min - 1e-3 and acc.max() <= LIM.a_max + 1e-3


def test_a_free_plan_is_kept_when_it_is_far_enough_behind():
    lead = energy_optimal(t0=0.0, distance=250.0, speed=15.0, arrival_time=250.0 / 15.0, final_speed=VC, limits=LIM)
    path = LeaderPath(offset=0.0, path=lead)
    plan = follow_plan(
        energy_optimal,
        t0=0.0,
        distance=250.0 - 0.0 + 0.0 + 40.0,
        speed=15.0,
        arrival_time=290.0 / 15.0 + 1.0,
        final_speed=VC,
        limits=LIM,
        leader=LeaderPath(offset=40.0, path=lead),
        spacing=SPACING,
    )
    assert not plan.following
    assert path.offset == 0.0


def test_an_arrival_that_leaves_no_braking_margin_is_refused_with_the_free_plan():
    """10 m behind a leader at the same speed, with an arrival that forbids slowing down."""
    lead = constant_speed(t0=0.0, speed=VC)
    with pytest.raises(RearEndInfeasible) as info:
        follow_plan(
            energy_optimal,
            t0=0.0,
            distance=100.0,
            speed=15.0,
            arrival_time=100.0 / 15.0,
            final_speed=VC,
            limits=LIM,
            leader=LeaderPath(offset=10.0, path=lead),
            spacing=SPACING,
        )
    assert isinstance(info.value, InfeasibleError)
    assert abs(info.value.free.end - 100.0 / 15.0) < 1e-9


def test_a_follower_queued_a_centimetre_too_close_still_gets_a_plan():
    """Joins of the shadow leave a few centimetres (tracking noise): a queued follower 1 cm inside
    the spacing of a standing leader that is re-planned must still get a plan behind it (this
    case, from an MCTS run at 1800 veh/h/lane, used to end unresolved)."""
    lead = energy_optimal(t0=76.0, distance=178.3185, speed=0.0, arrival_time=120.3799, final_speed=VC, limits=LIM)
    leader = LeaderPath(offset=7.9898, path=lead)
    plan = follow_plan(
        energy_optimal,
        t0=76.0,
        distance=186.3083,
        speed=0.0,
        arrival_time=123.9706,
        final_speed=VC,
        limits=LIM,
        leader=leader,
        spacing=SPACING,
    )
    assert abs(plan.end - 123.9706) < 1e-9
    ts, x, _ = _sample(plan, 76.0, 123.9706)
    assert (np.array([leader.offset + lead.position(t) for t in ts]) - x).min() >= SPACING - 0.02


def test_the_check_at_the_last_failing_point_agrees_with_the_whole_grid():
    """`_Bound.holds` first checks the grid point where the last plan failed: for every plan and
    every such point it says what the whole grid says (a rejection there is a rejection)."""
    from cavsumo.control.following import _Bound

    lead = _leader()
    rng = np.random.default_rng(7)
    seen = {True: 0, False: 0}
    for _ in range(60):
        t0 = float(rng.uniform(0.0, 10.0))
        dist = float(250.0 + rng.uniform(-10.0, 40.0))
        path = LeaderPath(offset=dist - 250.0 - lead.position(t0) + float(rng.uniform(-5.0, 5.0)), path=lead)
        arrival = float(rng.uniform(55.0, 75.0))
        bound = _Bound(path, SPACING, 3.0, t0, arrival)
        try:
            plan = energy_optimal(
                t0=t0,
                distance=dist,
                speed=float(rng.uniform(5.0, 15.0)),
                arrival_time=arrival,
                final_speed=VC,
                limits=LIM,
            )
        except InfeasibleError:
            continue
        whole = bound.holds(plan)  # hint 0: the whole grid
        seen[whole] += 1
        for k in range(1, len(bound.ts)):
            bound.hint = k
            assert bound.holds(plan) == whole
    assert seen[True] > 0 and seen[False] > 0  # both answers were checked


def test_a_dead_end_rejects_only_plans_the_grid_rejects():
    """`_Bound.dead_end`: no plan from the start state that ends past it keeps the limits (the join
    search skips those candidates unsolved); checked on random followers, leaders and join times,
    where it finds dead ends and where it does not."""
    from cavsumo.control.following import _Bound

    lead = _leader()
    rng = np.random.default_rng(3)
    pruned = kept = 0
    for _ in range(150):
        t0 = float(rng.uniform(0.0, 30.0))
        speed = float(rng.uniform(0.0, 15.0))
        path = LeaderPath(offset=float(rng.uniform(-10.0, 40.0)) - lead.position(t0), path=lead)
        arrival = float(rng.uniform(t0 + 5.0, 75.0))
        bound = _Bound(path, SPACING, 3.0, t0, arrival)
        dead = bound.dead_end(speed)
        for t1 in np.linspace(t0 + 0.5, arrival, 12):
            for x1 in (5.0, 30.0, 80.0):
                try:
                    arc = energy_optimal(
                        t0=t0, distance=x1, speed=speed, arrival_time=float(t1), final_speed=3.0, limits=LIM
                    )
                except InfeasibleError:
                    continue
                if arc.end >= dead:
                    pruned += 1
                    assert not bound.holds(arc), (t0, speed, t1, x1)
                else:
                    kept += 1
    assert pruned > 50 and kept > 50


def test_the_join_search_shortcuts_pick_what_the_whole_search_picks(monkeypatch):
    """The join search skips candidates past a dead end and candidates whose energy floor cannot
    beat the best join found: it picks the very plan the whole search picks, and raises where that
    raises (random followers behind a leader that stops; the shortcuts switched off for the
    reference)."""
    import math

    from cavsumo.control import following

    lead = _leader()
    rng = np.random.default_rng(11)
    cases = []
    for _ in range(80):
        t0 = float(rng.uniform(0.0, 6.0))
        dist = float(rng.uniform(230.0, 300.0))
        cases.append(
            dict(
                t0=t0,
                distance=dist,
                speed=float(rng.uniform(8.0, 15.0)),
                arrival_time=60.0 + float(rng.uniform(0.3, 15.0)),
                final_speed=VC,
                limits=LIM,
                leader=LeaderPath(offset=dist - 250.0 + float(rng.uniform(-25.0, 0.0)), path=lead),
                spacing=SPACING,
            )
        )

    def outcomes():
        out = []
        for kw in cases:
            try:
                plan = follow_plan(energy_optimal, **kw)
                out.append((plan.following, plan.times, plan.x, plan.v, plan.u, plan.jerk))
            except RearEndInfeasible:
                out.append("rear-end")
            except InfeasibleError:
                out.append("infeasible")
        return out

    fast = outcomes()
    monkeypatch.setattr(following._Bound, "dead_end", lambda self, v0: math.inf)
    monkeypatch.setattr(following, "JOIN_ENERGY_RTOL", math.inf)
    assert outcomes() == fast
    joins = sum(1 for o in fast if isinstance(o, tuple) and o[0])
    assert joins >= 10 and fast.count("rear-end") >= 5, (joins, fast.count("rear-end"))
