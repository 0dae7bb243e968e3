"""Background traffic in network runs: uncontrolled vehicles driven by SUMO among the CAVs, kept
clear of by reservations and the last line of defence (docs/networks.md "Background traffic")."""

from __future__ import annotations

import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import pandas as pd
import pytest

from cavsumo.config import NetworkConfig, PluginConfig, RunConfig, Scenario, sumo_net
from cavsumo.demand.poisson import BACKGROUND_PREFIX, BACKGROUND_VTYPE, VTYPE_ID, Flow, write_routes
from cavsumo.errors import ConfigError
from cavsumo.pipeline import run_scenario

GRID6 = sumo_net("grid6")
PARAMS = {"mcts": (("iterations", 20),), "exact": (("budget_ms", 0.0),)}


def _scenario(strategy: str, *, net=GRID6, rate: float = 300.0, share: float = 0.3, duration: float = 300.0):
    sc = Scenario(run=RunConfig(duration_s=duration, seed=3), network=NetworkConfig(net=str(net), junctions=("all",)))
    return sc.replace(
        strategy=PluginConfig(strategy, PARAMS.get(strategy, ())), demand__rate=rate, demand__background_share=share
    )


# ---- without SUMO ------------------------------------------------------------------------------
def test_the_routes_split_each_stream_into_cavs_and_uncontrolled_vehicles(tmp_path):
    from cavsumo.config import VehicleConfig

    flows = [Flow("a__b", "", "b", "", ("a", "b"), 0.1)]
    write_routes(flows=flows, vehicle=VehicleConfig(), duration_s=600, path=tmp_path / "r.xml", background_share=0.25)
    root = ET.parse(tmp_path / "r.xml").getroot()
    types = {t.get("id"): t for t in root.iter("vType")}
    assert set(types) == {VTYPE_ID, BACKGROUND_VTYPE}
    assert types[BACKGROUND_VTYPE].get("impatience") == "off"
    assert float(types[VTYPE_ID].get("apparentDecel")) == float(types[BACKGROUND_VTYPE].get("emergencyDecel"))
    rates = {f.get("id"): float(f.get("period")[4:-1]) for f in root.iter("flow")}
    assert rates == pytest.approx({"a__b": 0.075, BACKGROUND_PREFIX + "a__b": 0.025})
    # no background: the file of every run so far, byte for byte (no second type, no apparentDecel)
    write_routes(flows=flows, vehicle=VehicleConfig(), duration_s=600, path=tmp_path / "c.xml")
    text = (tmp_path / "c.xml").read_text()
    assert BACKGROUND_VTYPE not in text and "apparentDecel" not in text and 'period="exp(0.1)"' in text


@pytest.mark.parametrize("share", [-0.1, 1.0, math.nan])
def test_a_share_outside_0_1_is_refused(share):
    with pytest.raises(ConfigError, match="demand.background_share"):
        _scenario("dr", share=share)


def test_background_traffic_needs_a_network_run():
    with pytest.raises(ConfigError, match="background traffic needs a network run"):
        Scenario().replace(demand__background_share=0.2)


@pytest.mark.sumo
def test_the_cli_refuses_background_on_one_junction_in_one_line(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "cavsumo", "run", "--set", "demand.background_share=0.2", "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2 and "demand.background_share" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not out.exists()


# ---- real SUMO -------------------------------------------------------------------------------
@pytest.mark.sumo
@pytest.mark.parametrize("strategy", ["fifo", "dr", "mcts"])
def test_grid6_with_uncontrolled_vehicles_has_no_collision(tmp_path, strategy, capfd):
    res = run_scenario(_scenario(strategy), out_dir=tmp_path / "run")
    s = res.summary
    err = capfd.readouterr().err
    assert s["status"] == "complete" and s["collisions"] == 0
    # the four outer junctions have fringe edges of 43-53 m: uncontrolled vehicles start too close
    for j in ("gneJ10", "gneJ12", "gneJ14", "gneJ17"):
        assert f"junction {j} is left to SUMO's right of way: uncontrolled vehicles start" in err
    assert s["junctions_controlled"] == 6
    trips = pd.read_csv(res.out_dir / "trips.csv")
    bg = trips[trips["background"]]
    assert s["background_departed"] == len(bg) > 15
    assert 0.1 < len(bg) / len(trips) < 0.5  # the share of the trips (Poisson, ~100 trips: not exactly 0.3)
    assert bg["finished"].sum() > 10 and s["background_travel_time_mean_s"] > 0
    assert s["cav_travel_time_mean_s"] > 0
    # no uncontrolled vehicle is ever planned by a junction
    planned = pd.read_csv(res.out_dir / "vehicles.csv")
    assert not planned["vehicle_id"].str.startswith(BACKGROUND_PREFIX).any() and len(planned) > 150
    # decisions are taken when one enters a zone: the strategy schedules around it
    decisions = pd.read_csv(res.out_dir / "decisions.csv")
    assert (decisions["reason"] == "background").sum() > 10


@pytest.mark.sumo
def test_ingolstadt_with_uncontrolled_vehicles_has_no_collision(tmp_path):
    res = run_scenario(_scenario("dr", net=sumo_net("ingolstadt"), rate=200.0), out_dir=tmp_path / "r")
    s = res.summary
    assert s["status"] == "complete" and s["collisions"] == 0
    # CAVs wait for the uncontrolled vehicles at gneJ21 (docs/networks.md: the cost of the mix)
    assert s["junctions_controlled"] == 1 and s["junctions"][0]["vehicles_crossed"] > 20
    assert s["background_departed"] > 20


@pytest.mark.sumo
def test_traffic_queued_behind_a_cav_that_lost_its_slot_does_not_stall_square(tmp_path):
    """On SUMO's square (four junctions whose exits spill back into each other) a CAV that lost its
    slot, its exit full, stands at its hold point with uncontrolled vehicles queued behind it. The
    CAVs about to cross keep it back until they have cleared; before, every CAV of the junction
    waited for the queue behind it, and the network stalled (194 CAV passages in 400 s; 224 now,
    247 before committed CAVs cut below their plan held their foes too)."""
    res = run_scenario(_scenario("dr", net=sumo_net("square"), rate=200.0, duration=400.0), out_dir=tmp_path / "r")
    s = res.summary
    assert s["status"] == "complete" and s["collisions"] == 0
    assert sum(j["vehicles_crossed"] for j in s["junctions"]) >= 210


# ---- the rules, without SUMO (the generated cross) ---------------------------------------------
@pytest.fixture(scope="module")
def cross(tmp_path_factory):
    from cavsumo.control.analytic import AnalyticController
    from cavsumo.network.build import build_cross
    from cavsumo.network.reader import load_intersection
    from cavsumo.network.zones import control_zones
    from cavsumo.sim.runner import Runner
    from cavsumo.strategies.fifo import Fifo

    net = build_cross(lengths=(250.0,) * 4, out_dir=tmp_path_factory.mktemp("cross"))
    model = load_intersection(net)
    zones = control_zones(net, model, {a.name: 250.0 for a in model.approaches})
    runner = Runner(
        scenario=Scenario(), model=model, zones=zones, routes={}, strategy=Fifo(), controller=AnalyticController()
    )
    return runner.setup


def _mv(setup, approach, turn):
    return setup.model.movement_for(approach, turn)


def _cav(setup, movement, *, to_line, speed):
    from cavsumo.sim.records import Tracked

    limits, vc = setup.speeds[movement.approach]
    return Tracked(
        vid="cav", movement=movement.index, lane=setup.lane_index[movement.from_lane], zone_length=250.0,
        path_length=movement.path_length, odo0=0.0, t_intended=0.0, t_enter=0.0, sigma=0.0, sigma_hat=0.0,
        uses=setup.conflicts.uses[movement.index], clearance=1.5, limits=limits, vc=vc,
        travelled=250.0 - to_line, speed=speed,
    )  # fmt: skip


def _human(setup, movement, *, distance, speed, ahead=""):
    from cavsumo.sim.background import Watched

    return Watched(
        vid="bg.h", passage=0, approach=movement.approach, moves=(movement.index,), path_m=movement.path_length,
        d0=distance, odo0=0.0, distance=distance, speed=speed, lane=setup.lane_index[movement.from_lane],
        ahead=ahead,
    )  # fmt: skip


def _watch(setup, *humans, yields=frozenset()):
    from cavsumo.sim.background import BackgroundWatch

    watch = BackgroundWatch(setup, {}, yields=yields)
    watch.near = list(humans)
    return watch


def free(_vid):
    return -math.inf  # what it follows is no CAV on its approach


def test_a_cav_waits_for_an_uncontrolled_vehicle_that_could_reach_a_shared_conflict_first(cross):
    cav = _cav(cross, _mv(cross, "N", "straight"), to_line=100.0, speed=15.0)
    arrival = 100.0 / 15.0
    near = _human(cross, _mv(cross, "E", "straight"), distance=60.0, speed=15.0)  # at the conflict in ~5 s
    far = _human(cross, _mv(cross, "E", "straight"), distance=400.0, speed=15.0)  # ~27 s away
    assert _watch(cross, near).blocks(cav, 0.0, arrival, free)
    assert not _watch(cross, far).blocks(cav, 0.0, arrival, free)
    # one on a path that shares no conflict (it turns right from the north too: behind it on its lane)
    behind = _human(cross, _mv(cross, "N", "right"), distance=150.0, speed=15.0)
    assert not _watch(cross, behind).blocks(cav, 0.0, arrival, free)
    # kept behind a CAV planned after this one (the planner's bound None), or waiting at the line for it
    near_behind_cav = _human(cross, _mv(cross, "E", "straight"), distance=60.0, speed=15.0, ahead="cav.1")
    assert not _watch(cross, near_behind_cav).blocks(cav, 0.0, arrival, lambda vid: None)
    assert _watch(cross, near_behind_cav).blocks(cav, 0.0, arrival, free)
    standing = _human(cross, _mv(cross, "E", "straight"), distance=1.0, speed=0.0)
    assert _watch(cross, standing).blocks(cav, 0.0, arrival, free)
    pair = (_mv(cross, "E", "straight").index, _mv(cross, "N", "straight").index)
    assert not _watch(cross, standing, yields=frozenset({pair})).blocks(cav, 0.0, arrival, free)
    # it has passed the conflict: nothing to wait for
    gone = _human(cross, _mv(cross, "E", "straight"), distance=-40.0, speed=15.0)
    assert not _watch(cross, gone).blocks(cav, 0.0, arrival, free)


def test_the_reservation_puts_a_cav_after_an_uncontrolled_vehicle_it_cannot_beat(cross):
    cav = _cav(cross, _mv(cross, "N", "straight"), to_line=100.0, speed=15.0)
    # one standing 50 m before its line: it could be at the conflict in about 6 s, and is expected
    # to have cleared it (at half its acceleration) in about 9 s
    near = _human(cross, _mv(cross, "E", "straight"), distance=50.0, speed=0.0)
    floor = _watch(cross, near).floor(cav, 0.0, 100.0 / 15.0)
    assert 100.0 / 15.0 + 1.0 < floor < 12.0  # later than the CAV could be there
    # one far away: the CAV clears the conflict long before, so it goes first
    far = _human(cross, _mv(cross, "E", "straight"), distance=400.0, speed=15.0)
    assert _watch(cross, far).floor(cav, 0.0, 100.0 / 15.0) == -math.inf
    # one following another vehicle comes after that one: no reservation of its own
    queued = _human(cross, _mv(cross, "E", "straight"), distance=60.0, speed=15.0, ahead="x")
    assert _watch(cross, queued).floor(cav, 0.0, 100.0 / 15.0) == -math.inf


def test_an_uncontrolled_vehicle_comes_no_sooner_than_the_queue_ahead_of_it(cross):
    move = _mv(cross, "E", "straight")
    head = _human(cross, move, distance=40.0, speed=0.0, ahead="cav.1")
    head.vid = "bg.head"
    tail = _human(cross, move, distance=60.0, speed=10.0, ahead="bg.head")
    watch = _watch(cross, head, tail)
    watch.watched = {"bg.head": head, "bg.tail": tail}
    own_head = watch.reach(head, 40.0, 2.0)
    assert own_head == pytest.approx(2.0 + 5.0 + 2.5 / 15.0)  # from a stop: 5 s to 15 m/s over 37.5 m, then 2.5 m
    # the CAV at the head of the queue is due later than the uncontrolled one could be: the CAV bounds it
    assert watch.leader_bound(tail, 2.0, lambda vid: 30.0) == 30.0
    assert watch.leader_bound(tail, 2.0, free) == pytest.approx(own_head)
    assert watch.leader_bound(tail, 2.0, lambda vid: None) is None  # the queue is kept behind that CAV
    assert watch.leader_bound(_human(cross, move, distance=60.0, speed=10.0), 2.0, free) == -math.inf


def test_an_uncontrolled_vehicle_starting_near_a_junction_is_too_close_for_the_mix(cross):
    watch = _watch(cross)
    assert watch.too_close(30.0, "E", _mv(cross, "E", "straight").to_lane.rsplit("_", 1)[0])
    assert not watch.too_close(500.0, "E", _mv(cross, "E", "straight").to_lane.rsplit("_", 1)[0])


@pytest.mark.sumo
def test_a_run_with_uncontrolled_vehicles_replays_from_its_export(tmp_path):
    run = [sys.executable, "-m", "cavsumo", "run", "--net", "grid6", "--junctions", "all", "--rate", "300"]
    args = ["--duration", "120", "--set", "demand.background_share=0.3"]
    p = subprocess.run(
        [*run, *args, "--export", str(tmp_path / "exp"), "--out", str(tmp_path / "run")], capture_output=True, text=True
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert "bg." in (tmp_path / "exp" / "vehicles.rou.xml").read_text()  # they are in the replay too
    p = subprocess.run(
        [sys.executable, "-m", "cavsumo", "replay", str(tmp_path / "exp"), "--check"], capture_output=True, text=True
    )
    assert p.returncode == 0, p.stderr[-2000:]
    deviation = float(p.stdout.split("max_deviation_m=")[1].split()[0])
    assert deviation <= 0.05
