"""Background traffic in network runs: uncontrolled vehicles driven by SUMO among the CAVs, kept
clear of by reservations and the last line of defence (docs/networks.md "Background traffic")."""

from __future__ import annotations

import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import pandas as pd
import pytest

from cavsumo.config import NetworkConfig, PluginConfig, RunConfig, Scenario, VehicleConfig, sumo_net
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
    # CAVs wait for the uncontrolled vehicles at gneJ21 (docs/networks.md: the cost of the mix);
    # 49 cross in these 300 s (43 while a CAV that lost its slot got new ones the uncontrolled
    # traffic would not let it keep, 36 before the lane locks; 84 without the mix)
    assert s["junctions_controlled"] == 1 and s["junctions"][0]["vehicles_crossed"] >= 46
    assert s["slots_lost"] < 200  # 122 (321 then)
    assert s["background_departed"] > 20
    # never faster than a_max: a CAV whose plan ran ahead while uncontrolled traffic held it back
    # jumped by up to 11.8 m/s in one step when the cut lifted (the command was not clamped)
    assert s["max_accel_mps2"] <= VehicleConfig().a_max + 1e-6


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
def cross(cross_runner):
    return cross_runner.setup


@pytest.fixture(scope="module")
def cross_runner(tmp_path_factory):
    from cavsumo.control.analytic import AnalyticController
    from cavsumo.network.build import build_cross
    from cavsumo.network.reader import load_intersection
    from cavsumo.network.zones import control_zones
    from cavsumo.sim.runner import Runner
    from cavsumo.strategies.fifo import Fifo

    net = build_cross(lengths=(250.0,) * 4, out_dir=tmp_path_factory.mktemp("cross"))
    model = load_intersection(net)
    zones = control_zones(net, model, {a.name: 250.0 for a in model.approaches})
    return Runner(
        scenario=Scenario(), model=model, zones=zones, routes={}, strategy=Fifo(), controller=AnalyticController()
    )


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


def _human(setup, movement, *, distance, speed, ahead="", locked=True):
    from cavsumo.sim.background import Watched

    return Watched(
        vid="bg.h", passage=0, approach=movement.approach, moves=(movement.index,),
        to_edge=movement.to_lane.rsplit("_", 1)[0], path_m=movement.path_length, d0=distance, odo0=0.0,
        distance=distance, speed=speed, lane=setup.lane_index[movement.from_lane], ahead=ahead, locked=locked,
    )  # fmt: skip


def _watch(setup, *humans, yields=frozenset()):
    from cavsumo.sim.background import BackgroundWatch

    watch = BackgroundWatch(setup, {}, yields=yields)
    watch.near = list(humans)
    return watch


def _lone(setup, r):
    """A tracker of `setup` with r its only CAV, not planned yet."""
    from cavsumo.sim.tracker import ZoneTracker

    tracker = ZoneTracker(setup)
    tracker.active = {r.vid: r}
    tracker.lane_queue = {r.lane: [r.vid]}
    tracker.order = []
    return tracker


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


def test_an_uncontrolled_vehicle_has_cleared_a_cav_path_only_once_its_body_is_off_it(cross):
    """Past the crossing point its body still overlaps the CAV's path sideways: it has cleared that
    path once its rear is CLEAR_M past the last point of its own path within a body's width of
    the CAV's (bs3d, FIFO, share 0.3: a CAV hit one standing 2.5 m past their crossing point, on a
    shallow crossing, that counted as gone)."""
    from cavsumo.sim.background import CLEAR_M

    cav = _cav(cross, _mv(cross, "N", "straight"), to_line=100.0, speed=15.0)
    arrival = 100.0 / 15.0
    length = cross.sc.vehicle.length_m
    for turn in ("straight", "left"):
        move = _mv(cross, "E", turn)
        watch = _watch(cross)
        near = watch.clear_at[cav.movement, move.index]
        assert near > max(o for *_, o in watch.shared[cav.movement, move.index])  # past the crossing point
        standing = _human(cross, move, distance=-(near + length + CLEAR_M) + 0.1, speed=0.0)
        assert _watch(cross, standing).blocks(cav, 0.0, arrival, free), turn
        standing.distance -= 0.2
        assert not _watch(cross, standing).blocks(cav, 0.0, arrival, free), turn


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
    cav = _cav(cross, _mv(cross, "N", "straight"), to_line=100.0, speed=15.0)
    # the CAV at the head of the queue is due later than the uncontrolled one could be: the CAV bounds it
    assert watch.leader_bound(tail, 2.0, lambda vid: 30.0, cav) == 30.0
    assert watch.leader_bound(tail, 2.0, free, cav) == pytest.approx(own_head)
    assert watch.leader_bound(tail, 2.0, lambda vid: None, cav) is None  # the queue is kept behind that CAV
    assert watch.leader_bound(_human(cross, move, distance=60.0, speed=10.0), 2.0, free, cav) == -math.inf
    # a head that may still change lanes may leave the tail's lane: nothing ahead holds the tail back
    head.locked = False
    assert watch.leader_bound(tail, 2.0, lambda vid: 30.0, cav) == -math.inf
    # a head standing at its line that must yield to the CAV's path waits for it, and so does the tail
    head.locked, head.distance, head.speed = True, 2.0, 0.0
    watch.yields = frozenset({(move.index, cav.movement)})
    assert watch.leader_bound(tail, 2.0, free, cav) is None
    assert not watch.blocks(cav, 2.0, 2.0 + 100.0 / 15.0, free)


def test_a_cav_waits_until_an_uncontrolled_vehicle_ahead_on_its_path_has_cleared_the_junction(cross):
    """Followed into the junction, SUMO's driver could slow the CAV down there (it dawdles, or
    brakes for a foe), past the CAV's reservation, into the path of a CAV that can no longer stop:
    the CAV enters once that one has cleared its conflicts (square, MCTS, seed 5, share 0.3: one
    collision when CAVs followed it)."""
    move = _mv(cross, "N", "straight")
    cav = _cav(cross, move, to_line=100.0, speed=15.0)
    arrival = 100.0 / 15.0
    ahead = _human(cross, move, distance=20.0, speed=5.0)
    assert _watch(cross, ahead).blocks(cav, 0.0, arrival, free)
    # its rear off the CAV's path (past the end of it): nothing left to wait for
    from cavsumo.sim.background import CLEAR_M

    watch = _watch(cross, ahead)
    assert watch.clear_at[move.index, move.index] == pytest.approx(move.path_length)
    ahead.distance = -(move.path_length + cross.sc.vehicle.length_m + CLEAR_M + 0.1)
    assert not watch.blocks(cav, 0.0, arrival, free)


@pytest.mark.parametrize("lead_on_my_lane", [False, True])
def test_a_cav_about_to_cross_holds_the_cav_that_uncontrolled_traffic_queues_behind(cross_runner, lead_on_my_lane):
    """The planner's side of the queue rule: the CAV at the head of an uncontrolled vehicle's lane,
    held anyway (it lost its slot), is held until r has cleared its path, and r goes; unless that
    CAV is ahead of r on r's own lane (it crosses before r anyway: held for r, it would hold r)."""
    from cavsumo.sim.planning import Planner
    from cavsumo.sim.safety import SafetyMonitor
    from cavsumo.sim.tracker import ZoneTracker
    from cavsumo.strategies.fifo import Fifo

    setup = cross_runner.setup
    mine = _mv(setup, "N", "straight")
    r = _cav(setup, mine, to_line=40.0, speed=10.0)
    lead_move = mine if lead_on_my_lane else _mv(setup, "E", "straight")
    lead = _cav(setup, lead_move, to_line=20.0 if lead_on_my_lane else 30.0, speed=0.0)
    lead.vid = "cav.lead"
    # the uncontrolled one waits behind the lead on its lane, then crosses r's path: left from N, or
    # straight on from E
    human = _human(
        setup,
        _mv(setup, "N", "left") if lead_on_my_lane else lead_move,
        distance=25.0 if lead_on_my_lane else 37.0,
        speed=0.0,
        ahead="cav.lead",
    )
    tracker = ZoneTracker(setup)
    tracker.active = {r.vid: r, lead.vid: lead}
    tracker.order = [lead.vid, r.vid] if lead_on_my_lane else [r.vid, lead.vid]
    lead.planned = 30.0  # r has no plan yet: it is expected at its earliest
    watch = _watch(setup, human)
    watch.watched = {human.vid: human}
    planner = Planner(setup, tracker, SafetyMonitor(setup, tracker), strategy=Fifo(), controller=None, background=watch)
    planner.late = {"cav.lead"}  # the lead lost its slot: held anyway
    assert planner._expected(r, 1.0) - 1.0 <= watch.commit_s  # r is about to cross
    held = planner._background_holds(r, 1.0, 0.1)
    if lead_on_my_lane:
        assert "cav.lead" not in planner.bg_held
        assert held  # the uncontrolled one comes soon after the lead, across r's path: r waits
    else:
        assert not held and planner.bg_held["cav.lead"] > planner._expected(r, 1.0)


def test_a_cav_that_lost_its_slot_is_sequenced_again_only_once_uncontrolled_traffic_lets_it_go(cross_runner):
    """A new slot that the background rule would hold the CAV past is lost at once: on Ingolstadt
    (share 0.3) CAVs standing at their hold point for an uncontrolled vehicle got one every 8 s
    (the back-off's most) and lost it again: 980 slots lost in a 600 s DR run, 461 now)."""
    from cavsumo.sim.planning import Planner
    from cavsumo.sim.safety import SafetyMonitor
    from cavsumo.strategies.fifo import Fifo

    setup = cross_runner.setup
    r = _cav(setup, _mv(setup, "N", "straight"), to_line=30.0, speed=0.0)
    tracker = _lone(setup, r)
    standing = _human(setup, _mv(setup, "E", "straight"), distance=1.0, speed=0.0)  # at its line, across r's path
    gone = _human(setup, _mv(setup, "E", "straight"), distance=-40.0, speed=10.0)  # past it
    for human, due in ((standing, False), (gone, True)):
        watch = _watch(setup, human)
        watch.watched = {human.vid: human}
        planner = Planner(
            setup, tracker, SafetyMonitor(setup, tracker), strategy=Fifo(), controller=None, background=watch
        )
        planner.late = {r.vid}
        assert planner._requeue_now(r, 100.0, tracker.lane_queue[r.lane]) is due
    # without uncontrolled traffic the rule is as before: sequenced again once its back-off is over
    plain = Planner(setup, tracker, SafetyMonitor(setup, tracker), strategy=Fifo(), controller=None, background=None)
    plain.late = {r.vid}
    assert plain._requeue_now(r, 100.0, tracker.lane_queue[r.lane])


@pytest.mark.parametrize("floor_s", [None, 8.0])
def test_a_cav_given_a_slot_it_cannot_reach_loses_it_when_it_can_still_stop(cross_runner, floor_s):
    """A floor past a CAV's latest arrival at its crossing speed (an uncontrolled vehicle's
    reservation) makes its window [floor, floor]: the strategy plans it there, its controller
    cannot, and it kept its old plan while the CAVs planned with it counted on the slot (the
    square, share 0.3, modified FIFO seed 3: on its old plan it hit a CAV crossing slowly from
    the line 1.5 s ahead of it). Now it loses that slot: held, and sequenced again."""
    from cavsumo.control.analytic import AnalyticController
    from cavsumo.sim.planning import Planner
    from cavsumo.sim.safety import SafetyMonitor
    from cavsumo.strategies.fifo import Fifo

    setup = cross_runner.setup
    r = _cav(setup, _mv(setup, "N", "straight"), to_line=25.0, speed=12.0)
    tracker = _lone(setup, r)
    planner = Planner(setup, tracker, SafetyMonitor(setup, tracker), strategy=Fifo(), controller=AnalyticController())
    lo, hi = planner.window(r, 0.0)
    assert hi - lo < 1.0 and (floor_s is None or floor_s > hi)  # it can neither wait long nor stop and go again
    if floor_s is not None:
        r.floor = floor_s
    planner.decide(0.0, "arrival", [r.vid])
    assert lo - 1e-6 <= r.planned <= hi + 1e-6  # its plan is one it can follow
    assert (r.vid in planner.late) is (floor_s is not None)


@pytest.mark.sumo
def test_a_cav_still_changing_lanes_in_its_zone_is_slowed_so_that_it_can_stop_at_its_hold_point(cross, tmp_path):
    """Taken over only on its movement's lane, a CAV that reached its zone on another one must
    still be able to wait for its slot then, and reach its crossing speed by the line (Ingolstadt,
    share 0.3: CAVs taken over too close to the line, too fast to wait, crossed into planned CAVs
    under MCTS and DR)."""
    from cavsumo.network.build import build_cross
    from cavsumo.sim import sumo
    from cavsumo.sim.records import hold_distance
    from cavsumo.sim.tracker import ZoneTracker

    net = build_cross(lengths=(250.0,) * 4, out_dir=tmp_path)
    veh = cross.sc.vehicle
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        f'<routes><vType id="cav" accel="{veh.a_max}" decel="{-veh.a_min}" sigma="0" maxSpeed="{veh.v_max}"/>'
        '<vehicle id="c" type="cav" depart="0" departSpeed="max"><route edges="N_in S_out"/></vehicle></routes>'
    )
    tracker = ZoneTracker(cross)
    _, vc = cross.speeds["N"]
    hold = hold_distance(vc, veh.a_max)  # from there it reaches vc by the line
    sumo.start(net=net, routes=routes, out_dir=tmp_path, step_s=cross.sc.run.step_s, seed=3, duration_s=60)
    V = sumo.vehicle
    try:
        sumo.step()
        length = sumo.lane.getLength(V.getLaneID("c"))
        assert V.getSpeed("c") > 10.0
        for _ in range(300):
            tracker._cap("c", length - V.getLanePosition("c") - hold)  # each step still not on its lane
            sumo.step()
            assert length - V.getLanePosition("c") > hold - 0.5, "it passed its hold point"
        assert V.getSpeed("c") < 0.1 and "c" in tracker.capped
    finally:
        sumo.close()


@pytest.mark.sumo
def test_an_uncontrolled_vehicle_turning_off_a_cavs_lane_still_bounds_it_in_the_junction(cross, tmp_path):
    """Ahead of a CAV on its lane, an uncontrolled vehicle that enters the junction on a path that
    parts from the CAV's is on a junction lane the CAV never uses, but their bodies still overlap
    there: it stays a rear-end limit (the square, share 0.3, MCTS seed 5: its limit was dropped
    the step it entered, the CAV sped up from 2.7 to 7.0 m/s into it, 2.4 m bumper to bumper)."""
    from cavsumo.network.build import build_cross
    from cavsumo.sim import sumo
    from cavsumo.sim.tracker import ZoneTracker

    net = build_cross(lengths=(250.0,) * 4, out_dir=tmp_path)
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        '<routes><vehicle id="bg.x" depart="0" departSpeed="max"><route edges="N_in W_out"/></vehicle>'
        '<vehicle id="cav.y" depart="1" departSpeed="max"><route edges="N_in S_out"/></vehicle></routes>'
    )
    tracker = ZoneTracker(cross)
    straight, turn = _mv(cross, "N", "straight"), _mv(cross, "N", "right")
    assert turn.to_lane.startswith("W_out")  # the turn parts from the straight path inside the junction
    r = _cav(cross, straight, to_line=100.0, speed=10.0)
    r.vid = "cav.y"
    tracker.active = {r.vid: r}
    sumo.start(net=net, routes=routes, out_dir=tmp_path, step_s=0.1, seed=3, duration_s=60)
    V = sumo.vehicle
    seen = False
    try:
        for _ in range(400):
            sumo.step()
            if "bg.x" in sumo.vehicle.getIDList() and V.getLaneID("bg.x") in turn.via:
                seen = True
                assert tracker.on_my_path("cav.y", "bg.x")
                break
        assert seen, "the uncontrolled vehicle never entered its turn"
        # a CAV planned by this junction there is its lane leader instead (the planner's rule)
        tracker.active["bg.x"] = r
        assert not tracker.on_my_path("cav.y", "bg.x")
    finally:
        sumo.close()


@pytest.mark.sumo
def test_lane_locks_hold_until_every_junction_let_go_and_restore_the_mode(tmp_path):
    from cavsumo.network.build import build_cross
    from cavsumo.sim import sumo
    from cavsumo.sim.background import LaneLocks

    net = build_cross(lengths=(250.0,) * 4, out_dir=tmp_path)
    routes = tmp_path / "r.rou.xml"
    routes.write_text('<routes><vehicle id="bg.x" depart="0"><route edges="N_in S_out"/></vehicle></routes>')
    sumo.start(net=net, routes=routes, out_dir=tmp_path, step_s=0.1, seed=3, duration_s=10)
    try:
        sumo.step()
        V = sumo.vehicle
        V.setLaneChangeMode("bg.x", 1365)
        locks = LaneLocks()
        locks.lock("bg.x", "A")
        locks.lock("bg.x", "B")
        assert V.getLaneChangeMode("bg.x") == 0
        locks.release("bg.x", "A")
        assert V.getLaneChangeMode("bg.x") == 0  # B still holds it
        locks.release("bg.x", "B")
        assert V.getLaneChangeMode("bg.x") == 1365 and not locks.saved and not locks.holders
        locks.release("bg.x", "B")  # again: nothing left to do
        assert V.getLaneChangeMode("bg.x") == 1365
    finally:
        sumo.close()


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
