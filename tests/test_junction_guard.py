"""The junction guard: a vehicle SUMO drives does not enter a junction while a body queued inside
covers its path (cavsumo/sim/junction_guard.py; docs/networks.md "Vehicles SUMO drives")."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cavsumo.config import NetworkConfig, PluginConfig, RunConfig, Scenario, VehicleConfig, sumo_net
from cavsumo.network.junction_paths import blocks, junction_paths, predecessors
from cavsumo.network.sumonet import read_net

GRID6 = sumo_net("grid6")
HALF, MARGIN = 0.9, 0.3


@pytest.fixture(scope="module")
def gne_j14():
    """grid6's junction gneJ14 (unregulated: SUMO's vehicles there yield to nobody)."""
    return {p.key: p for p in junction_paths(read_net(GRID6, internal=True))["gneJ14"]}


# ---- without SUMO ------------------------------------------------------------------------------
def test_paths_follow_sumo_connections_and_block_where_they_cross(gne_j14):
    crossing, across = gne_j14[":gneJ14_4_0"], gne_j14[":gneJ14_0_0"]
    assert (crossing.from_lane, crossing.to_lane) == ("bottom_in_2", "gneE27_0")
    assert (across.from_lane, across.to_lane) == ("gneE29_0", "bottom_out_1")
    assert crossing.length == pytest.approx(15.0, abs=0.1)
    found = [
        b
        for b in blocks(list(gne_j14.values()), half_width=HALF, margin=MARGIN)
        if (b.on, b.way) == (crossing.key, across.key)
    ]
    # the centre lines cross 8.0 m along the first path: pieces of a metre cover the stretch where a
    # body is within a half width and the margin of the other path (at least that either side of
    # the crossing, more at a slant), and a vehicle across is in the way of each from before it
    lo, hi = min(b.lo for b in found), max(b.hi for b in found)
    assert lo < 8.0 - (HALF + MARGIN) and 8.0 + HALF + MARGIN < hi and hi - lo < 4 * (HALF + MARGIN)
    assert all(b.hi - b.lo <= 1.0 + 0.11 for b in found)
    assert all(0 < b.way_lo < across.length for b in found)
    # and the paths that never come that close do not block each other
    far = {(b.on, b.way) for b in blocks(list(gne_j14.values()), half_width=HALF, margin=MARGIN)}
    assert (":gneJ14_2_0", ":gneJ14_5_0") not in far


def test_predecessors_lead_from_the_incoming_lane_through_the_internal_lanes(gne_j14):
    before = predecessors(gne_j14.values())
    assert before[":gneJ14_4_0"] == ["bottom_in_2"]
    assert ":gneJ14_4_0" in before["gneE27_0"]


# ---- with SUMO ---------------------------------------------------------------------------------
def _drive(tmp_path: Path, *, guarded: bool, claimed: set[str] = frozenset(), creep: float = 0.0) -> dict:
    """H stops 2 m into gneE27 (or goes on at `creep` m/s) and G, right behind it, stands (creeps)
    in gneJ14 over the crossing with V's path (gneE29 to bottom_out) until H moves on at 20 s; V
    comes at 13.9 m/s. What V did, and SUMO's collisions."""
    from cavsumo.sim import sumo
    from cavsumo.sim.junction_guard import JunctionGuard

    tmp_path.mkdir()
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        '<routes><vType id="t" length="5" minGap="2.5" accel="3" decel="3" emergencyDecel="9" sigma="0"/>'
        '<vehicle id="H" type="t" depart="0" departLane="2" departPos="25" departSpeed="8">'
        '<route edges="bottom_in gneE27"/></vehicle>'
        '<vehicle id="G" type="t" depart="0" departLane="2" departPos="12" departSpeed="8">'
        '<route edges="bottom_in gneE27"/></vehicle>'
        '<vehicle id="V" type="t" depart="2" departLane="0" departPos="0" departSpeed="13.9">'
        '<route edges="gneE29 bottom_out"/></vehicle></routes>'
    )
    plain = read_net(GRID6, internal=False)
    guard = JunctionGuard(
        paths=junction_paths(read_net(GRID6, internal=True)),
        watched=["gneJ14"],
        claimed=set(claimed),
        lane_lengths={lane.getID(): lane.getLength() for e in plain.getEdges() for lane in e.getLanes()},
        centres={"gneJ14": plain.getNode("gneJ14").getCoord()},
        vehicle=VehicleConfig(),
        step_s=0.1,
    )
    seen = {"lanes_while_g_stands": set(), "entered_at": None, "modes": set(), "collisions": set()}
    stopped = False
    V = sumo.vehicle
    sumo.start(net=GRID6, routes=routes, out_dir=tmp_path, step_s=0.1, seed=1, duration_s=40)
    try:
        for k in range(400):
            sumo.step()
            t = k * 0.1
            departed, gone = sumo.simulation.getDepartedIDList(), set(sumo.simulation.getArrivedIDList())
            ids = set(V.getIDList())
            if "H" in ids and not stopped and V.getLaneID("H") == "gneE27_0" and V.getLanePosition("H") > 1.5:
                V.setSpeedMode("H", 0)
                V.setSpeed("H", creep)
                stopped = True
            if stopped and t >= 20 and "H" in ids:
                V.setSpeed("H", -1)
                V.setSpeedMode("H", 31)
            if guarded:
                guard.step(t, 0.1, departed, gone)
            seen["collisions"] |= {(c.collider, c.victim) for c in sumo.simulation.getCollisions()}
            if "V" in ids:
                lane = V.getLaneID("V")
                if "G" in ids and V.getSpeed("G") < 0.1 and V.getLaneID("G") == ":gneJ14_4_0":
                    seen["lanes_while_g_stands"].add(lane)
                if lane.startswith(":gneJ14") and seen["entered_at"] is None:
                    seen["entered_at"] = t
                seen["modes"].add(V.getSpeedMode("V"))
    finally:
        sumo.close()
    seen.update(holds=guard.holds, held=set(guard.vehicles), log=guard.log, left=not guard.held)
    return seen


@pytest.mark.sumo
def test_a_vehicle_sumo_drives_waits_before_its_line_while_a_queued_body_covers_its_path(tmp_path):
    without = _drive(tmp_path / "without", guarded=False)
    # SUMO's own driver (at this unregulated junction) enters over G's body
    assert ":gneJ14_0_0" in without["lanes_while_g_stands"]
    guarded = _drive(tmp_path / "with", guarded=True)
    assert guarded["lanes_while_g_stands"] == {"gneE29_0"}
    assert guarded["held"] == {"V"} and guarded["holds"] > 50
    assert {(h.vid, h.body, h.junction) for h in guarded["log"]} == {("V", "G", "gneJ14")}
    # held, SUMO's deceleration bound is off (with it a set speed also cut off SUMO's own emergency
    # stop behind a vehicle ahead); once G moves on, V is SUMO's again (its own speed mode back) and
    # crosses
    assert guarded["modes"] == {31, 27}
    assert guarded["entered_at"] is not None and guarded["entered_at"] > 20.0
    assert guarded["left"]


@pytest.mark.sumo
def test_a_body_creeping_over_a_path_is_in_the_way_too(tmp_path):
    """G creeps at 1.5 m/s through gneJ14 over V's path: V waits for it. (On the DRT town, FIFO at
    1800 veh/h per origin with a 0.3 mix, seed 19, t = 270.8 s, a CAV creeping at 1.0-1.5 m/s
    in a queue inside cluster_101333380_... was hit by a right-turner the guard had let go
    when the CAV went faster than 1 m/s: SLOW_MPS is 2 m/s since.)"""
    free = _drive(tmp_path / "free", guarded=False, creep=1.5)
    guarded = _drive(tmp_path / "guarded", guarded=True, creep=1.5)
    assert guarded["collisions"] == set() and guarded["held"] == {"V"} and guarded["holds"] > 0
    assert {(h.vid, h.body) for h in guarded["log"]} == {("V", "G")}
    assert guarded["entered_at"] > free["entered_at"]


@pytest.mark.sumo
def test_the_guard_leaves_a_cav_a_junction_controls_alone(tmp_path):
    seen = _drive(tmp_path / "claimed", guarded=True, claimed={"V"})
    assert seen["holds"] == 0 and ":gneJ14_0_0" in seen["lanes_while_g_stands"]


@pytest.mark.sumo
def test_two_uncontrolled_vehicles_no_longer_collide_in_ingolstadts_controlled_junction(tmp_path, monkeypatch):
    """The repro of docs/networks.md (DR with the mix, 300 veh/h per origin, share 0.3, seed 4): at
    91.5 s one uncontrolled vehicle stood in gneJ21 behind a queue and another drove into it from its
    line. With the guard: no collision, and the guard held vehicles there. (The traffic of the
    repro is that of CAVs whose exit room did not count the CAVs planned first into the same lane,
    `SafetyMonitor._booked_ahead`, nor the uncontrolled vehicles that may enter it first,
    `_background_ahead`: with those counts no vehicle needs the guard in these 100 s.)"""
    from cavsumo.pipeline import run_scenario
    from cavsumo.sim.junction_guard import JunctionGuard
    from cavsumo.sim.safety import SafetyMonitor

    sc = Scenario(
        run=RunConfig(duration_s=100.0, seed=4),
        network=NetworkConfig(net=str(sumo_net("ingolstadt")), junctions=("all",)),
    ).replace(strategy=PluginConfig("dr"), demand__rate=300.0, demand__background_share=0.3)
    summary = json.loads((run_scenario(sc, out_dir=tmp_path / "now").out_dir / "summary.json").read_text())
    assert summary["collisions"] == 0
    monkeypatch.setattr(SafetyMonitor, "_booked_ahead", lambda self, vid, movement: 0)
    monkeypatch.setattr(SafetyMonitor, "_background_ahead", lambda self, vid, movement, to_line: 0)
    summary = json.loads((run_scenario(sc, out_dir=tmp_path / "guarded").out_dir / "summary.json").read_text())
    assert summary["collisions"] == 0
    assert summary["guard_holds"] > 0 and summary["guard_vehicles"] > 0 and summary["guard_junctions"] > 1
    # the same run with the guard only watching: the collision is back
    monkeypatch.setattr(JunctionGuard, "_hold_for", lambda self, *a, **k: None)
    from cavsumo.errors import SimulationError

    try:
        out = run_scenario(sc, out_dir=tmp_path / "watching").out_dir
    except SimulationError:
        out = tmp_path / "watching"
    unguarded = json.loads((out / "summary.json").read_text())
    assert unguarded["collisions"] >= 1 and "gneJ21" in unguarded["collisions_where"]


BS3D = Path(__import__("sumo").__file__).parent / "tools" / "game" / "bs3d" / "bs.net.xml"


def _bs3d_guard(watched):
    from cavsumo.sim.junction_guard import JunctionGuard

    plain = read_net(BS3D, internal=False)
    return JunctionGuard(
        paths=junction_paths(read_net(BS3D, internal=True)),
        watched=watched,
        claimed=set(),
        lane_lengths={lane.getID(): lane.getLength() for e in plain.getEdges() for lane in e.getLanes()},
        centres={j: plain.getNode(j).getCoord() for j in watched},
        vehicle=VehicleConfig(),
        step_s=0.1,
    )


def test_a_vehicle_held_behind_a_short_lane_stops_before_the_junction_upstream():
    """A 2 m lane s between junctions J1 and J2 (as bs3d's 33049407#3 in a run's rebuilt net): a
    vehicle stopped at its end would stand in J1 (two such on bs3d, each held for the other's
    rear, waited for ever). Held for J2 it stops before J1: behind the short lane and the
    longest path into it."""
    from cavsumo.network.junction_paths import Path as JPath
    from cavsumo.sim.junction_guard import JunctionGuard

    def path(j, key, a, b, shape):
        length = sum(((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 for (x0, y0), (x1, y1) in zip(shape, shape[1:]))
        return JPath(j, a, b, (key,), (0.0,), length, tuple(shape))

    paths = {
        "J1": [
            path("J1", ":J1_0_0", "a_0", "s_0", [(-14, 0), (-2, 0)]),
            path("J1", ":J1_1_0", "e_0", "s_0", [(-8, -6), (-2, 0)]),
        ],
        "J2": [
            path("J2", ":J2_0_0", "s_0", "b_0", [(0, 0), (10, 0)]),
            path("J2", ":J2_1_0", "c_0", "d_0", [(5, -5), (5, 5)]),
        ],
    }
    lengths = {"a_0": 100.0, "e_0": 100.0, "s_0": 2.0, "b_0": 100.0, "c_0": 100.0, "d_0": 100.0}
    guard = JunctionGuard(
        paths=paths, watched=["J2"], claimed=set(), lane_lengths=lengths, centres={"J2": (5.0, 0.0)},
        vehicle=VehicleConfig(), step_s=0.1,
    )  # fmt: skip
    assert guard._back(":J2_0_0") == pytest.approx(2.0 + 12.0)  # the longer of J1's two paths into s
    assert guard._back(":J2_1_0") == 0.0  # from c, a lane long enough
    assert "s_0" in guard._lanes_before(":J2_0_0") and "a_0" in guard._lanes_before(":J2_0_0")


@pytest.mark.sumo
def test_a_rear_in_the_junction_blocks_only_along_the_path_it_came_by(tmp_path):
    """B comes from -33049407#4 through 269964113 onto the 2.3 m lane -33049407#3 and stops there,
    its rear in the junction: it blocks the U-turn whose end its rear covers, not the paths from
    33049407#3 that only the U-turn into its lane comes near."""
    from cavsumo.sim import sumo

    guard = _bs3d_guard(["269964113"])
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        '<routes><vType id="t" length="5" minGap="2.5" accel="3" decel="3" emergencyDecel="9" sigma="0"/>'
        '<vehicle id="B" type="t" depart="0" departPos="last" departSpeed="3">'
        '<route edges="-33049407#4 -33049407#3 -33049407#2"/></vehicle></routes>'
    )
    V, found, stood = sumo.vehicle, None, 0.0
    sumo.start(net=BS3D, routes=routes, out_dir=tmp_path, step_s=0.1, seed=1, duration_s=30)
    try:
        for k in range(300):
            sumo.step()
            guard.step(k * 0.1, 0.1, sumo.simulation.getDepartedIDList(), set())
            if "B" not in V.getIDList():
                continue
            if V.getLaneID("B") == "-33049407#3_0" and V.getSpeedMode("B") != 0:
                V.setSpeedMode("B", 0)
                V.setSpeed("B", 0)
            elif V.getSpeedMode("B") == 0 and V.getSpeed("B") == 0 and found is None and k > 5:
                stood = V.getLanePosition("B")
                found = guard._blocked(k * 0.1)
                if not found:
                    found = None  # SUMO reports the standing vehicle a step later
                else:
                    break
    finally:
        sumo.close()
    assert found is not None
    # what B's rear covers along its own path (from -33049407#4), and along all paths into its lane
    length = VehicleConfig().length_m
    came = ":269964113_1_0"
    into = [k for k, p in guard.path.items() if p.to_lane == "-33049407#3_0"]

    def covered(keys):
        out = set()
        for k in keys:
            lo = guard.path[k].length - (length - stood)
            out |= {b.way for b in guard.blocks_on[k] if lo <= b.hi and guard.path[k].length >= b.lo}
        return out

    assert set(found) == covered([came]) and all(found[k][1] == "B" for k in found)
    assert covered(into) - covered([came])  # the union would hold vehicles B is not in the way of


@pytest.mark.parametrize("name", ["DRT/osm.net.xml", "bs3d/bs.net.xml", "A10KW/osm.net.xml", "grid6/grid6.net.xml",
                                  "fkk_in/ingolstadt.net.xml.gz", "corridor/corridor.net.xml"])  # fmt: skip
def test_the_compiled_blocks_are_numpys_at_every_junction_of_real_networks(name):
    """cavsumo.network.kernels.pair against its numpy reference: the same blocks, to the last bit,
    at every junction of six of SUMO's networks (the DRT town's 384 among them)."""
    from cavsumo.network.model import VEHICLE_WIDTH

    paths = junction_paths(read_net(Path(__import__("sumo").__file__).parent / "tools" / "game" / name, internal=True))
    found = 0
    for ps in paths.values():
        compiled = blocks(ps, half_width=VEHICLE_WIDTH / 2, margin=0.3)
        assert compiled == blocks(ps, half_width=VEHICLE_WIDTH / 2, margin=0.3, compiled=False)
        found += len(compiled)
    assert found > 700  # (every one of these nets has junctions whose paths touch)


DRT = Path(__import__("sumo").__file__).parent / "tools" / "game" / "DRT" / "osm.net.xml"
CLUSTER = (
    "cluster_101333380_1652675105_1704693841_2169462573_3366619456_3366620150_3366620151_3366620152_"
    "3366620154_3366620155_3366620157_3646631965_5226716099_5226720613_5226721573"
)


def _cluster(tmp_path: Path, *, guarded: bool, b_pos: float, b_depart: float) -> tuple[list, set, bool]:
    """On the DRT town's traffic light cluster_101333380_... (its phase 4: the left turn from lane 3
    of 414563781 on a minor green, the straight path from lane 4 on a major one), A turns left
    from lane 3 and B goes straight on from lane 4 at 13.89 m/s, both driven by SUMO: the
    collisions, the vehicles the guard held, and whether B got past the junction."""
    from cavsumo.sim import sumo
    from cavsumo.sim.junction_guard import JunctionGuard

    tmp_path.mkdir()
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        '<routes><vType id="t" length="5" minGap="2.5" accel="3" decel="3" emergencyDecel="9" sigma="0"/>'
        '<vehicle id="A" type="t" depart="0" departLane="3" departPos="30" departSpeed="3">'
        '<route edges="414563781 206889086#1"/></vehicle>'
        f'<vehicle id="B" type="t" depart="{b_depart}" departLane="4" departPos="{b_pos}" departSpeed="13.89">'
        '<route edges="414563781 40191607#1"/></vehicle></routes>'
    )
    plain = read_net(DRT, internal=False)
    guard = JunctionGuard(
        paths=junction_paths(read_net(DRT, internal=True)),
        watched=[CLUSTER],
        claimed=set(),
        lane_lengths={lane.getID(): lane.getLength() for e in plain.getEdges() for lane in e.getLanes()},
        centres={CLUSTER: plain.getNode(CLUSTER).getCoord()},
        vehicle=VehicleConfig(),
        step_s=0.1,
    )
    V, collisions, past = sumo.vehicle, [], False
    sumo.start(net=DRT, routes=routes, out_dir=tmp_path, step_s=0.1, seed=1, duration_s=30)
    try:
        sumo.libsumo.trafficlight.setPhase(CLUSTER, 3)
        sumo.libsumo.trafficlight.setPhaseDuration(CLUSTER, 60)
        for k in range(200):
            sumo.step()
            if guarded:
                guard.step(k * 0.1, 0.1, sumo.simulation.getDepartedIDList(), set(sumo.simulation.getArrivedIDList()))
            collisions += [(c.collider, c.victim) for c in sumo.simulation.getCollisions()]
            past = past or ("B" in V.getIDList() and V.getRoadID("B") == "40191607#1")
    finally:
        sumo.close()
    return collisions, set(guard.vehicles), past


@pytest.mark.sumo
def test_two_paths_from_one_road_that_cross_are_never_taken_at_once(tmp_path):
    """SUMO lets a left turn from lane 3 into the junction while the straight path from lane 4, which
    it crosses, has a vehicle coming at full speed, and they collide (a DRT-town network run, FIFO
    at 1800 veh/h per origin with a 0.3 mix, seed 18, t = 261.6 s; bare SUMO on that run's demand
    had 7 collisions there). The guard gives the path to the body that entered first: the other
    waits before the crossing, even at full speed, and then goes on."""
    collisions, _, _ = _cluster(tmp_path / "bare", guarded=False, b_pos=0.0, b_depart=0.0)
    assert ("B", "A") in collisions
    for b_pos, b_depart in ((0.0, 0.0), (10.0, 0.5), (20.0, 1.0), (30.0, 2.0)):  # (each collides unguarded)
        collisions, held, past = _cluster(
            tmp_path / f"{b_pos}-{b_depart}", guarded=True, b_pos=b_pos, b_depart=b_depart
        )
        assert collisions == [] and held == {"B"} and past, (b_pos, b_depart)
