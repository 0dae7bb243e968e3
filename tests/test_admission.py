"""Feasible zone admission (the paper's point queue): the pure rule, the Poisson arrivals it
draws, and real SUMO runs above capacity with v_min > 0."""

import math

import numpy as np
import pandas as pd
import pytest

from cavsumo.config import DemandConfig, HeadwayConfig, NetworkConfig, RunConfig, Scenario, VehicleConfig
from cavsumo.demand.poisson import Flow, poisson_arrivals
from cavsumo.errors import ConfigError
from cavsumo.pipeline import run_scenario
from cavsumo.scheduling.admission import Candidate, Reservation, admission_time, planned_state, room_to_enter
from cavsumo.scheduling.bounds import latest_arrival


# ---- the rule, without SUMO -----------------------------------------------------------
def test_admission_time_is_the_append_time_or_none_past_the_latest():
    planned = [
        Reservation(lane=0, arrival=30.0, uses=((0, 0.0), (1, 1.0)), clearance=1.5),
        Reservation(lane=1, arrival=31.0, uses=((1, 0.0),), clearance=2.5),
    ]
    state = planned_state(resource_free=[-math.inf, -math.inf], lane_last={}, planned=planned)
    # same lane as the first: after it by the rear headway (30 + 2) ...
    cand = Candidate(lane=0, earliest=20.0, latest=40.0, uses=((0, 0.0),), clearance=1.5)
    assert admission_time(state, cand, rear_headway=2.0) == pytest.approx(32.0)
    # ... resource 1 is busy until 31 + 0 + 2.5 = 33.5; reached 0.5 s after the stop line
    cand = Candidate(lane=2, earliest=20.0, latest=40.0, uses=((1, 0.5),), clearance=1.5)
    assert admission_time(state, cand, rear_headway=2.0) == pytest.approx(33.0)
    # the same CAV with a latest arrival before that cannot be served: it waits
    assert admission_time(state, Candidate(2, 20.0, 32.9, ((1, 0.5),), 1.5), rear_headway=2.0) is None
    # a slack keeps the admitted plan off the bound
    assert admission_time(state, Candidate(2, 20.0, 33.1, ((1, 0.5),), 1.5), rear_headway=2.0) == pytest.approx(33.0)
    assert admission_time(state, Candidate(2, 20.0, 33.1, ((1, 0.5),), 1.5), rear_headway=2.0, slack_s=0.2) is None
    # with nothing planned it is its own earliest
    empty = planned_state(resource_free=[-math.inf, -math.inf], lane_last={}, planned=[])
    assert admission_time(empty, cand, rear_headway=2.0) == pytest.approx(20.0)


def test_room_to_enter_is_the_krauss_safe_speed():
    # v_safe = -tau b + sqrt((tau b)^2 + v_l^2 + 2 b g): 15 m/s behind a CAV at 5 m/s needs g >= 48.33 m (tau 1, b 3)
    assert room_to_enter(gap=48.4, leader_speed=5.0, speed=15.0, tau=1.0, decel=3.0)
    assert not room_to_enter(gap=48.2, leader_speed=5.0, speed=15.0, tau=1.0, decel=3.0)
    assert not room_to_enter(gap=-0.1, leader_speed=15.0, speed=0.1, tau=1.0, decel=3.0)
    gaps = np.linspace(0, 120, 241)
    ok = [room_to_enter(gap=g, leader_speed=3.0, speed=15.0, tau=1.8, decel=3.0) for g in gaps]
    assert ok == sorted(ok) and any(ok) and not all(ok)  # monotone in the gap


def test_poisson_arrivals_are_seeded_poisson_and_named_like_sumo_flows():
    flows = [
        Flow("N_left_0", "N", "x", "left", ("a", "x"), 0.1),
        Flow("N_straight_1", "N", "y", "straight", ("a", "y"), 0.2),
        Flow("E_right_2", "E", "z", "right", ("b", "z"), 0.05),
    ]
    a = poisson_arrivals(flows, duration_s=20000.0, seed=3)
    assert a == poisson_arrivals(flows, duration_s=20000.0, seed=3)
    assert a != poisson_arrivals(flows, duration_s=20000.0, seed=4)
    assert set(a) == {"N", "E"}
    north = a["N"]
    assert [x.t for x in north] == sorted(x.t for x in north) and all(0 <= x.t < 20000 for x in north)
    ids = [x.vid for q in a.values() for x in q]
    assert len(ids) == len(set(ids)) and "N_left_0.0" in ids
    # counts within 4 sigma of the Poisson mean, exponential gaps (coefficient of variation 1)
    for route, rate in (("N_left_0", 0.1), ("N_straight_1", 0.2)):
        times = np.array([x.t for x in north if x.route_id == route])
        assert abs(len(times) - rate * 20000) < 4 * math.sqrt(rate * 20000)
        gaps = np.diff(times)
        assert 0.9 < gaps.std() / gaps.mean() < 1.1


def test_admission_setting_is_checked_and_resolved():
    assert Scenario().admission == "insertion"
    assert Scenario(vehicle=VehicleConfig(v_min=5.0)).admission == "feasible"
    assert (
        Scenario(vehicle=VehicleConfig(v_min=5.0), demand=DemandConfig(admission="insertion")).admission == "insertion"
    )
    with pytest.raises(ConfigError, match="demand.admission"):
        DemandConfig(admission="maybe")
    with pytest.raises(ConfigError, match="generated cross"):
        Scenario(network=NetworkConfig(net="x.net.xml"), demand=DemandConfig(admission="feasible"))


# ---- real SUMO above capacity -----------------------------------------------------------
def _saturated(strategy: str, seed: int = 1) -> Scenario:
    """0.5 veh/s per lane (the paper's fairness setting), v_min 5 m/s, a 30 m conflict zone."""
    return Scenario(
        run=RunConfig(duration_s=240.0, seed=seed),
        network=NetworkConfig(conflict_zone_m=30.0),
        demand=DemandConfig(rates_veh_h=(1800.0,) * 4),
        vehicle=VehicleConfig(v_min=5.0),
        headway=HeadwayConfig(left_s=2.5),
    ).replace(strategy=strategy)


@pytest.fixture(scope="module", params=["fifo", "dr"])
def saturated(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("admission") / request.param
    res = run_scenario(_saturated(request.param), out_dir=out)
    return res, pd.read_csv(out / "vehicles.csv")


@pytest.mark.sumo
def test_feasible_admission_keeps_every_plan_and_headway(saturated):
    res, v = saturated
    s = res.summary
    assert s["admission"] == "feasible" and s["status"] == "complete"
    assert s["collisions"] == 0 and s["safety_interventions"] == 0
    # every admitted CAV got a plan it could keep (17-199 in 300 s without the rule); DR may leave a CAV on its
    # slowest plan, whose one feasible arrival SUMO's millimetres then miss by microseconds (counted, kept)
    assert s["infeasible_plans"] <= 0.05 * s["vehicles_crossed"]
    assert s["min_headway_margin_s"] > -0.01
    assert s["arrival_within_0_1s_share"] == 1.0
    assert s["admission_late"] == 0  # SUMO inserted each admitted CAV at once: its reservation held
    assert s["rear_end_unresolved"] == 0  # admitted only with a plan that keeps its distance behind the CAV ahead


@pytest.mark.sumo
def test_the_point_queue_stays_outside_and_the_zone_time_is_bounded(saturated):
    res, v = saturated
    s = res.summary
    crossed = v[v["crossed"]]
    bound = latest_arrival(distance=250.0, speed=15.0, crossing_speed=15.0, v_min=5.0, a_max=3.0, a_min=-3.0)
    assert bound == pytest.approx(43.33, abs=0.01)
    assert crossed["zone_time_s"].max() <= bound + 0.2  # no CAV waits in the zone longer than v_min allows
    assert s["vehicles_not_inserted"] > 50  # demand far above capacity: the queue is outside
    assert crossed["queue_wait_s"].max() > 30.0 and s["queue_wait_mean_s"] > 0
    np.testing.assert_allclose(crossed["travel_time_s"], crossed["queue_wait_s"] + crossed["zone_time_s"], atol=1e-9)
    assert s["zone_time_mean_s"] == pytest.approx(crossed["zone_time_s"].mean())


@pytest.mark.sumo
def test_feasible_admission_is_deterministic(tmp_path):
    sc = _saturated("fifo", seed=2).replace(run=RunConfig(duration_s=90.0, seed=2))
    a = run_scenario(sc, out_dir=tmp_path / "a")
    b = run_scenario(sc, out_dir=tmp_path / "b")
    pd.testing.assert_frame_equal(pd.read_csv(a.out_dir / "vehicles.csv"), pd.read_csv(b.out_dir / "vehicles.csv"))


# ---- the earliest arrival a strategy may plan ---------------------------------------------
@pytest.mark.sumo
@pytest.mark.parametrize("rule", ["fastest", "entry_speed"])
def test_earliest_arrival_rule_at_low_demand(tmp_path, rule):
    """CAVs entering at 13 m/s with 13 m/s to cross: "entry_speed" lets an unhindered CAV hold its
    speed (energy ~0, delay = L/v0 - sigma against the fastest arrival), "fastest" plans the
    bang-cruise-bang arrival (delay ~0, energy spent speeding up and braking back)."""
    sc = Scenario(
        run=RunConfig(duration_s=200.0, seed=4),
        demand=DemandConfig(rates_veh_h=(60.0,) * 4),
        vehicle=VehicleConfig(entry_speed=13.0, crossing_speed=13.0, earliest_arrival=rule),
    )
    res = run_scenario(sc, out_dir=tmp_path / rule)
    v = res.vehicles[res.vehicles["crossed"]]
    assert res.summary["collisions"] == 0 and len(v) >= 5
    # sigma: accelerate 13 -> 15 m/s at 3 m/s^2 (0.667 s, 9.33 m), then 240.67 m at 15 m/s
    sigma = 2.0 / 3.0 + (250.0 - (15.0**2 - 13.0**2) / 6.0) / 15.0
    cruise = 250.0 / 13.0 - sigma
    lone = v[v["delay_s"] < cruise + 0.05] if rule == "entry_speed" else v
    if rule == "entry_speed":
        assert (v["delay_s"] >= cruise - 0.02).all()  # never sooner than holding the entry speed
        assert lone["delay_s"].median() == pytest.approx(cruise, abs=0.02)
        assert lone["energy"].median() < 0.01
    else:
        assert v["delay_s"].median() < 0.6 * cruise and v["energy"].median() > 0.1


# ---- a strategy's infeasible plan is not executed ------------------------------------------
@pytest.fixture
def late_strategy():
    """A plug-in that plans every new CAV 5 s past its latest arrival (an infeasible plan)."""
    from cavsumo.strategies.base import STRATEGIES, CrossingPlan, Strategy, append_new

    @STRATEGIES.register("test-late")
    class Late(Strategy):
        def __init__(self) -> None:
            self.period_s = None

        def plan(self, snapshot):
            p = append_new(snapshot)
            late = [
                a if i not in snapshot.new else max(a, snapshot.problem.latest[i] + 5.0)
                for i, a in zip(p.order, p.arrivals)
            ]
            return CrossingPlan(p.order, tuple(late), p.objective_s, 1)

    yield "test-late"
    STRATEGIES._items.pop("test-late")


@pytest.mark.sumo
def test_a_plan_past_the_latest_arrival_is_replaced_by_the_current_plan(tmp_path, late_strategy):
    """With v_min > 0 a CAV cannot arrive later than its latest; the runner keeps the current plan
    (new CAVs appended, FIFO's rule) instead of planning them to the latest, off the schedule."""
    base = Scenario(
        run=RunConfig(duration_s=150.0, seed=5),
        demand=DemandConfig(rates_veh_h=(450.0,) * 4),
        vehicle=VehicleConfig(v_min=5.0),
    )
    late = run_scenario(base.replace(strategy=late_strategy), out_dir=tmp_path / "late")
    fifo = run_scenario(base.replace(strategy="fifo"), out_dir=tmp_path / "fifo")
    assert late.summary["plans_rejected"] == late.summary["decisions"] > 20  # every decision (each has a new CAV)
    assert fifo.summary["plans_rejected"] == 0 and late.summary["collisions"] == 0
    cols = ["vehicle_id", "t_enter_zone_s", "t_arrive_s", "delay_s"]
    pd.testing.assert_frame_equal(late.vehicles[cols], fifo.vehicles[cols])
