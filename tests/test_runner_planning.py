"""The step loop's planning behind a leader, without SUMO: an arrival no plan can keep the
distance for is flagged, and the next decision's earliest arrival is raised to one that can."""

from __future__ import annotations

import pytest

from cavsumo.config import Scenario
from cavsumo.control.analytic import AnalyticController
from cavsumo.control.following import constant_speed
from cavsumo.network.build import build_cross
from cavsumo.network.reader import load_intersection
from cavsumo.network.zones import control_zones
from cavsumo.sim.records import Tracked
from cavsumo.sim.runner import Runner
from cavsumo.strategies.fifo import Fifo


@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    net = build_cross(lengths=(250.0,) * 4, out_dir=tmp_path_factory.mktemp("cross"))
    model = load_intersection(net)
    zones = control_zones(net, model, {a.name: 250.0 for a in model.approaches})
    return Runner(
        scenario=Scenario(), model=model, zones=zones, routes={}, strategy=Fifo(), controller=AnalyticController()
    )


def _cav(runner, vid, *, travelled, speed):
    m = runner.setup.model.movements[0]
    limits, vc = runner.setup.speeds[m.approach]
    return Tracked(
        vid=vid,
        movement=m.index,
        lane=0,
        zone_length=250.0,
        path_length=m.path_length,
        odo0=0.0,
        t_intended=0.0,
        t_enter=0.0,
        sigma=0.0,
        sigma_hat=0.0,
        uses=(),
        clearance=1.5,
        limits=limits,
        vc=vc,
        travelled=travelled,
        speed=speed,
    )


def test_an_arrival_too_close_behind_the_leader_raises_the_earliest(runner):
    t = 10.0
    lead = _cav(runner, "lead", travelled=150.0, speed=15.0)  # 100 m to go at full speed, planned so
    lead.trajectory = runner.controller.plan(
        t0=t, distance=100.0, speed=15.0, arrival_time=t + 100.0 / 15.0, final_speed=15.0, limits=lead.limits
    )
    lead.traj_x0, lead.planned = lead.travelled, lead.trajectory.end
    follower = _cav(runner, "f", travelled=140.0, speed=15.0)  # 10 m behind, at the same speed
    runner.tracker.active = {"lead": lead, "f": follower}
    runner.tracker.lane_queue = {0: ["lead", "f"]}
    planner = runner.planner
    a = t + 110.0 / 15.0  # full speed to the line: leaves no braking reserve behind the leader
    unresolved = planner.rear_end_unresolved
    traj = planner._trajectory(follower, t, a)
    assert planner.rear_end_unresolved == unresolved + 1  # the schedule is kept (free plan) ...
    assert abs(traj.end - a) < 1e-9 and not traj.following
    assert follower.behind > a  # ... and the next decision may not ask for less than this
    later = planner._trajectory(follower, t, follower.behind)
    assert abs(later.end - follower.behind) < 1e-9 and planner.rear_end_unresolved == unresolved + 1
    runner.tracker.order = ["lead", "f"]
    snap, _ = planner.snapshot(t, "period", [])
    assert snap.problem.earliest[1] >= follower.behind - 1e-9


def test_constant_speed_leader_path_is_the_junction_hold():
    path = constant_speed(t0=3.0, speed=12.0)
    assert path.position(5.0) == pytest.approx(24.0) and path.velocity(100.0) == 12.0


def test_a_cav_too_slow_near_the_line_restarts_and_reserves_its_whole_path(runner):
    """Held 2 m before the line it cannot reach its crossing speed there: it is planned to what it
    can reach, holds every resource from its arrival, and for longer than the path takes."""
    planner = runner.planner
    r = _cav(runner, "held", travelled=248.0, speed=0.0)
    r.uses = ((0, 5.0), (3, 12.0))
    runner.tracker.active = {"held": r}
    runner.tracker.lane_queue = {0: ["held"]}
    base = runner.setup.clearance(runner.setup.model.movements[r.movement])
    lo, _ = planner.window(r, 0.0)
    assert lo == float("inf")  # no arrival at the crossing speed from here
    assert planner._restart(r)
    assert 0.0 < r.line_speed < r.vc and r.uses == ((0, 0.0), (3, 0.0))
    assert r.clearance > r.path_length / r.vc + base  # accelerating from below vc takes longer
    lo, hi = planner.window(r, 0.0)
    assert lo < float("inf") and hi >= lo
    traj = planner._trajectory(r, 0.0, lo)
    assert traj.end == pytest.approx(lo) and traj.velocity(traj.end) == pytest.approx(r.line_speed, abs=1e-6)
    # a second restart keeps the reservation it made (no growing clearance)
    clearance = r.clearance
    planner._restart(r)
    assert r.clearance == pytest.approx(clearance, rel=0.05)


def test_an_infinite_arrival_is_planned_to_the_earliest(runner):
    """A strategy that gets no finite earliest arrival for a CAV may hand back inf: the CAV is
    planned to its earliest instead of failing the run."""
    r = _cav(runner, "f", travelled=100.0, speed=10.0)
    runner.tracker.active = {"f": r}
    runner.tracker.lane_queue = {0: ["f"]}
    lo, _ = runner.planner.window(r, 5.0)
    traj = runner.planner._trajectory(r, 5.0, float("inf"))
    assert traj.end == pytest.approx(lo)


def _standing_pair(runner, t, *, lead_plan=None, lead_arrival=None):
    """A CAV standing 50 m before the line, planned from `t` to cross 8 s later (or on `lead_plan`,
    arriving at `lead_arrival`), and one standing 8 m behind it: the tracker's only CAVs."""
    lead = _cav(runner, "lead", travelled=200.0, speed=0.0)
    lead.trajectory = lead_plan or runner.controller.plan(
        t0=t, distance=50.0, speed=0.0, arrival_time=t + 8.0, final_speed=lead.line_speed, limits=lead.limits
    )
    lead.traj_x0 = lead.travelled
    lead.planned = lead.trajectory.end if lead_arrival is None else lead_arrival
    f = _cav(runner, "f", travelled=192.0, speed=0.0)
    runner.tracker.active = {"lead": lead, "f": f}
    runner.tracker.lane_queue = {0: ["lead", "f"]}
    return lead, f


def test_a_plan_kept_behind_an_unchanged_leader_plan_is_not_re_solved_every_step(runner):
    """A CAV held off its plan whose re-plan found no plan to its slot that keeps the distance
    behind its leader's plan keeps that plan; for KEPT_RETRY_S it is not re-solved again while
    its leader's plan, its position and its speed stay as they were (above capacity those
    searches were most of the loop's time), but at once when one of them changes or the slot
    is out of its reach."""
    from cavsumo.sim.planning import KEPT_RETRY_S

    t = 10.0
    lead, f = _standing_pair(runner, t)
    planner = runner.planner
    a = lead.planned + 0.5  # no plan to this time keeps the distance behind the leader
    planner._retarget(f, t, a)
    assert f.kept is None and abs(f.planned - a) < 1e-9  # the first plan to it: the free plan, kept by the schedule
    planner._retarget(f, t + 0.1, a)  # re-solved to the time it has: nothing better, the plan is kept
    assert f.kept is not None and f.kept[0] == t + 0.1 and abs(f.planned - a) < 1e-9
    kept = f.kept

    def waits(at, **change):
        f.kept = kept
        saved = {k: getattr(f, k) for k in change}
        for k, v in change.items():
            setattr(f, k, v)
        try:
            return planner._still_kept(f, at)
        finally:
            for k, v in saved.items():
                setattr(f, k, v)

    assert waits(t + 0.2) and waits(t + 0.1 + KEPT_RETRY_S - 0.05)
    assert not waits(t + 0.1 + KEPT_RETRY_S)  # tried again after a while
    assert f.kept is None
    assert not waits(t + 0.2, travelled=192.1) and not waits(t + 0.2, speed=0.1)  # it moved
    assert not waits(t + 0.2, planned=t + 1.0)  # a slot it can no longer reach: found lost at once
    f.kept, own = kept, f.trajectory
    f.trajectory = runner.controller.plan(
        t0=t + 0.2, distance=58.0, speed=0.0, arrival_time=a + 2.0, final_speed=f.line_speed, limits=f.limits
    )
    try:
        assert not planner._still_kept(f, t + 0.2)  # a new plan of its own since (a decision, a new slot)
    finally:
        f.trajectory = own
    f.kept = kept
    old = lead.trajectory
    lead.trajectory = runner.controller.plan(
        t0=t + 0.2, distance=50.0, speed=0.0, arrival_time=t + 9.0, final_speed=lead.line_speed, limits=lead.limits
    )
    try:
        assert not planner._still_kept(f, t + 0.2)  # the leader has a new plan
    finally:
        lead.trajectory = old


def test_a_cav_ahead_of_its_plan_is_planned_from_where_it_is_not_kept_on_the_old_plan(runner):
    """A CAV that drove ahead of its plan (following a CAV that waited for a new slot) and gets
    no plan to its slot that keeps the distance behind its leader takes the free plan from where it
    is: the old plan would have it stand where it already is (Ingolstadt DR, 900 veh/h, seed 2: it
    was told to stop at once from 4.8 m/s, and the CAV behind hit it)."""
    t = 10.0
    lead, f = _standing_pair(runner, t)
    planner = runner.planner
    a = lead.planned + 0.5
    planner._retarget(f, t, a)
    old = f.trajectory
    f.travelled, f.speed = 194.0, 3.0  # 2 m ahead of a plan that still stands
    assert f.travelled - f.traj_x0 - old.position(t + 0.5) > 1.0
    unresolved = planner.rear_end_unresolved
    planner._retarget(f, t + 0.5, a)
    assert f.trajectory is not old and f.trajectory.t0 == t + 0.5 and f.traj_x0 == 194.0
    assert f.trajectory.velocity(t + 0.6) > 2.0  # no stop from 3 m/s within a step
    assert abs(f.planned - a) < 1e-9 and planner.rear_end_unresolved == unresolved + 1
    assert f.kept is None


def test_the_loop_skips_the_tracking_re_plan_of_a_kept_plan_and_makes_it_later(runner, monkeypatch):
    """`Planner.control` itself: a CAV off its plan whose last re-plan kept it behind an unchanged
    leader plan is not re-planned until KEPT_RETRY_S has passed (the speeds it sets are recorded
    instead of sent to SUMO, and the safety monitor passes them on: not what is tested here)."""
    from cavsumo.sim import planning
    from cavsumo.sim.planning import KEPT_RETRY_S, TRACKING_TOL_M

    t = 10.0
    # the leader stands, on its plan (not re-planned itself)
    lead, f = _standing_pair(runner, t, lead_plan=constant_speed(t0=t, speed=0.0), lead_arrival=t + 30.0)
    runner.tracker.exiting = {}
    planner = runner.planner
    a = t + 8.0  # a plan to it would run into the standing leader
    planner._retarget(f, t, a)
    planner._retarget(f, t + 0.1, a)
    assert f.kept is not None
    sent = {}
    monkeypatch.setattr(planning.sumo.vehicle, "setSpeed", lambda vid, v: sent.__setitem__(vid, v))
    monkeypatch.setattr(planner.safety, "safe_speed", lambda vid, speed, wanted, dt, t, **kw: wanted)
    # f stands while its plan moves on: off it by more than the tolerance
    at = t + 0.1 + KEPT_RETRY_S - 0.1
    assert abs(f.travelled - f.traj_x0 - f.trajectory.position(at)) > TRACKING_TOL_M
    before = planner.tracking_replans
    planner.control(at, 0.1)
    assert planner.tracking_replans == before and set(sent) == {"lead", "f"}  # waited: no re-plan
    planner.control(t + 0.1 + KEPT_RETRY_S, 0.1)
    assert planner.tracking_replans == before + 1  # and re-planned once the wait is over


def test_an_idle_junction_skips_its_step_but_keeps_its_period_and_its_pending_cavs(runner, monkeypatch):
    """A junction with no CAV, none pending due and no insertion or removal this step does
    nothing but advance its period; a pending CAV due now, or any insertion, takes the full step."""
    control = runner.control
    tracker = control.tracker
    tracker.active, tracker.exiting, tracker.lane_queue = {}, {}, {}
    looked = []
    monkeypatch.setattr(tracker, "arrivals", lambda t, departed: looked.append(t) or [])
    monkeypatch.setattr(control, "period", 2.0)
    monkeypatch.setattr(control, "next_period", 2.0)
    monkeypatch.setattr(tracker, "wake", [(5.0, 0, "pending")])
    assert control.step(2.0, 0.1, (), set()) is False
    assert looked == [] and control.next_period == 4.0  # idle: its period still moves on
    control.step(5.0, 0.1, (), set())  # the pending CAV is due: looked at
    control.step(5.1, 0.1, ("somewhere",), set())  # an insertion anywhere in the network: looked at
    assert looked == [5.0, 5.1]
