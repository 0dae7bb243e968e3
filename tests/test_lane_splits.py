"""Lane splits inside control zones: where one lane becomes two at a node the zone passes, the
branches overlap where they start and SUMO shows no leader across them, so the last line of
defence must look at the other branch (cavsumo.network.zones.LaneSplit)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import sumolib

from cavsumo.config import NetworkConfig, Scenario, sumo_net
from cavsumo.control.analytic import AnalyticController
from cavsumo.network import osm
from cavsumo.network.build import build_cross
from cavsumo.network.geometry import Polyline, reach_within, stations
from cavsumo.network.reader import load_intersection
from cavsumo.network.zones import SPLIT_LOOKAHEAD_M, control_zones, lane_splits
from cavsumo.sim import sumo
from cavsumo.sim.runner import Runner
from cavsumo.strategies.fifo import Fifo


def _line(*pts):
    return Polyline(tuple(pts), stations(pts))


def test_reach_within_is_where_two_parting_lines_are_a_width_apart():
    straight = _line((0.0, 0.0), (10.0, 0.0))
    parting = _line((0.0, 0.0), (10.0, 3.2))
    # the parting line is 0.32 x off the straight one: 2.3 m apart at x = 2.3 / 0.32
    want = 2.3 / 0.32 * math.hypot(1.0, 0.32)
    assert reach_within(parting, straight, 2.3) == pytest.approx(want, abs=0.12)
    # a point x along the straight line is 0.32 x / hypot(1, 0.32) from the parting one
    assert reach_within(straight, parting, 2.3) == pytest.approx(want, abs=0.12)
    # parallel lanes a lane width apart never overlap
    assert reach_within(_line((0.0, 3.2), (10.0, 3.2)), straight, 2.3) == -math.inf
    # and the whole line overlaps a line it stays close to
    assert reach_within(_line((0.0, 1.0), (10.0, 1.0)), straight, 2.3) == pytest.approx(10.0)


@pytest.fixture(scope="module")
def ingolstadt_zones():
    net = sumo_net("ingolstadt")
    model = load_intersection(net, "gneJ21")
    return net, control_zones(net, model, {a.name: 300.0 for a in model.approaches}, warn=False)


def test_the_splits_of_a_zone_are_found_with_their_overlap_and_lead_in(ingolstadt_zones):
    _, zones = ingolstadt_zones
    splits = {s.node: s for z in zones.values() for s in z.splits}
    assert {"gneJ29", "gneJ18", "gneJ30"} <= set(splits)
    for split in splits.values():
        internal = [(lane, reach) for lane, start, reach in split.branches if lane.startswith(":")]
        assert len(internal) >= 2
        lengths = {lane: start for lane, start, _ in split.branches if not lane.startswith(":")}
        for _, reach in internal:
            # the branches overlap for a few metres from the split start, never beyond their internal lane
            assert 2.0 < reach < max(lengths.values())
        lead = {lane: ahead for lane, ahead, _ in split.lead_in}
        assert lead[split.from_lane] > 0
        assert all(lead[lane] == 0.0 for lane, _ in internal)
        assert all(0.0 <= d < SPLIT_LOOKAHEAD_M + 200.0 for d in lead.values())
    # the walk back from a split goes on over single lanes that lead nowhere else
    lead = {lane: (ahead, sure) for lane, ahead, sure in splits["gneJ18"].lead_in}
    assert lead["29119850_3"][0] > lead["29119850.76_4"][0] and lead["29119850_3"][1]


def test_zones_without_splits_have_none(tmp_path):
    net = build_cross(lengths=(250.0,) * 4, out_dir=tmp_path)
    model = load_intersection(net)
    zones = control_zones(net, model, {a.name: 250.0 for a in model.approaches})
    assert all(z.splits == () for z in zones.values())


A10KW = Path(sumo_net("grid6")).parents[1] / "A10KW" / "osm.net.xml"
JUNCTION = "cluster_2348249220_2620251422_59909497_59909498"
SPLIT = "2620251419"  # lane 360414561_0 splits into lanes 0 and 1 of 256366923#0, in the zone of approach S


def _site(junction: str, out: Path):
    """A junction of A10KW made signal-free as a run makes it, with its zones and scenario."""
    net = osm.signal_free(A10KW, junction, out)
    model = load_intersection(net, junction)
    zones = control_zones(net, model, {a.name: 250.0 for a in model.approaches}, warn=False)
    return net, Scenario(network=NetworkConfig(net=str(net), junction=junction)), model, zones


def _monitor(site):
    net, scenario, model, zones = site
    runner = Runner(
        scenario=scenario, model=model, zones=zones, routes={}, strategy=Fifo(), controller=AnalyticController()
    )
    return runner.control.safety


def _routes(path: Path, scenario: Scenario, body: str) -> Path:
    veh = scenario.vehicle
    path.write_text(
        f'<routes><vType id="cav" length="{veh.length_m}" minGap="{veh.min_gap_m}" accel="{veh.a_max}" '
        f'decel="{-veh.a_min}" emergencyDecel="9" sigma="0"/>{body}</routes>'
    )
    return path


@pytest.fixture(scope="module")
def a10kw_site(tmp_path_factory):
    site = _site(JUNCTION, tmp_path_factory.mktemp("a10kw"))
    assert [s.node for s in site[3]["S"].splits] == [SPLIT]
    return site


def test_a_branch_turning_off_the_zones_road_and_lanes_that_also_lead_elsewhere(a10kw_site):
    net_path, _, _, zones = a10kw_site
    net = sumolib.net.readNet(str(net_path), withInternal=True)
    # lane 1 of 253109043 goes on along the road (4935288_1) or turns off it (253109044_0)
    (split,) = lane_splits(net, [net.getEdge("253109043"), net.getEdge("4935288")])
    assert split.node == "21432441" and split.from_lane == "253109043_1"
    assert {lane for lane, _, _ in split.branches} >= {"4935288_1", "253109044_0"}
    # approach W: lane 0 of -256366931#1 also leads to a footway, which no car takes
    (split,) = zones["W"].splits
    assert all(sure for _, _, sure in split.lead_in)


@pytest.mark.parametrize("rule", [True, False], ids=["split-rule", "no-split-rule"])
def test_a_cav_stops_behind_a_vehicle_standing_on_the_other_branch_of_a_split(a10kw_site, tmp_path, rule):
    """The A10KW collision of a mixed network run, replayed: a vehicle stands 7.6 m into one branch
    of the split (a queue reaching back over it), a CAV comes at 15 m/s on the other. The last line
    of defence stops it behind; without the split rule SUMO counts a collision."""
    net, scenario, model, zones = a10kw_site
    runner = Runner(
        scenario=scenario, model=model, zones=zones, routes={}, strategy=Fifo(), controller=AnalyticController()
    )
    monitor = runner.control.safety
    if not rule:
        monitor.split_lanes = {}
    veh = scenario.vehicle
    routes = tmp_path / "split.rou.xml"
    routes.write_text(
        f'<routes><vType id="cav" length="{veh.length_m}" minGap="{veh.min_gap_m}" accel="{veh.a_max}" '
        f'decel="{-veh.a_min}" emergencyDecel="9" sigma="0"/>'
        '<route id="straight" edges="360414561 256366923#0 256366926#0"/>'
        '<vehicle id="lead" type="cav" route="straight" depart="0" departPos="550" departSpeed="1"/>'
        '<vehicle id="fast" type="cav" route="straight" depart="0" departPos="100" departSpeed="15"/>'
        "</routes>"
    )
    sumo.start(net=net, routes=routes, out_dir=tmp_path, step_s=0.1, seed=3, duration_s=60)
    V = sumo.vehicle
    collisions, stood = 0, False
    try:
        sumo.step()
        sumo.lane.setDisallowed("256366923#0_0", ["passenger"])  # the lead takes branch 1
        V.setSpeed("lead", 1.0)
        V.setSpeedMode("fast", sumo.SPEED_MODE_CONTROLLED)
        for _ in range(450):
            t = sumo.simulation.getTime()
            if not stood and V.getLaneID("lead") == f":{SPLIT}_0_1" and V.getLanePosition("lead") >= 7.4:
                V.setSpeed("lead", 0.0)  # stands with its rear 2.4 m past the split start
                sumo.lane.setAllowed("256366923#0_0", sumo.lane.getAllowed("256366923#0_1"))
                stood = True
            if t >= 40.0:
                V.setSpeed("lead", -1)  # the queue moves on
            v = V.getSpeed("fast")
            V.setSpeed("fast", monitor.safe_speed("fast", v, min(15.0, v + veh.a_max * 0.1), 0.1, t, to_line=1000.0))
            sumo.step()
            collisions += sumo.simulation.getCollidingVehiclesNumber()
            if collisions:
                break
            if t == pytest.approx(39.0):
                held = (V.getLaneID("fast"), V.getSpeed("fast"))
        fast_edge = V.getRoadID("fast") if not collisions else ""
    finally:
        sumo.close()
    assert stood
    if not rule:
        assert collisions > 0
        return
    assert collisions == 0
    assert held[0] in ("360414561_0", f":{SPLIT}_0_0") and held[1] < 0.1  # stopped behind it on the other branch
    assert fast_edge in ("256366923#0", "256366926#0") or fast_edge.startswith(":")  # and went on after it


def test_a_cav_on_a_lane_that_also_leads_elsewhere_looks_at_the_split_only_on_its_way(tmp_path):
    """Junction cluster_1643085231_..., approach W: lane 0 of 164719877 goes on towards the split at
    node 2314229802 or turns back at node 21533060. With a vehicle standing on a branch of that
    split, a CAV going on sees it, one turning back does not."""
    junction = "cluster_1643085231_21432440_32500280_32500282"
    site = _site(junction, tmp_path)
    net, scenario, _, zones = site
    (split,) = [s for s in zones["W"].splits if s.node == "2314229802"]
    ahead = next(d for lane, d, sure in split.lead_in if lane == "164719877_0" and not sure)
    monitor = _monitor(site)
    routes = _routes(
        tmp_path / "w.rou.xml",
        scenario,
        '<route id="on" edges="164719877 403940535 151495016#0"/><route id="back" edges="164719877 -164719877"/>'
        '<route id="lead" edges="403940535 151495016#0"/>'
        '<vehicle id="lead" type="cav" route="lead" depart="0" departPos="50" departSpeed="1"/>',
    )
    sumo.start(net=net, routes=routes, out_dir=tmp_path, step_s=0.1, seed=3, duration_s=60)
    V = sumo.vehicle
    try:
        sumo.step()
        V.setSpeed("lead", 1.0)
        for _ in range(400):
            sumo.step()
            if V.getLaneID("lead").startswith(":2314229802_") and V.getLanePosition("lead") >= 7.0:
                break
        V.setSpeed("lead", 0.0)
        for vid, route, pos in (("going-on", "on", 100.0), ("turning-back", "back", 150.0)):
            V.add(vid, route, typeID="cav", departPos=str(pos), departSpeed="0")
        sumo.step()
        for vid in ("going-on", "turning-back"):
            V.setSpeed(vid, 0.0)
        sumo.step()
        assert V.getLaneID("going-on") == V.getLaneID("turning-back") == "164719877_0"
        rear = V.getLanePosition("lead") - scenario.vehicle.length_m
        front = V.getLanePosition("going-on") - ahead  # from the split start (negative: before it)
        found = monitor._beside("going-on")
        turning = monitor._beside("turning-back")
    finally:
        sumo.close()
    assert [other for _, _, other in found] == ["lead"]
    assert found[0][0] == pytest.approx(rear - front - scenario.vehicle.min_gap_m - 0.05, abs=0.05)
    assert turning == []
