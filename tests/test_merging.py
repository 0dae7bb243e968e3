"""CAVs whose paths merge inside a junction: each one in the junction keeps the distance to those
ahead of it on the other paths into its outgoing lane, projected onto its own path (the safety
monitor's `merging`), so that one stopped there by traffic backing up from the outgoing lane is
not run into (SUMO shows no leader across two paths before they have merged)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cavsumo.config import NetworkConfig, PluginConfig, RunConfig, Scenario
from cavsumo.sim.records import APPROACH, JUNCTION, Tracked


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


def _cav(setup, vid, movement, *, into_path, speed, phase=JUNCTION):
    """A CAV `into_path` metres past its stop line (negative: before it)."""
    limits, vc = setup.speeds[movement.approach]
    return Tracked(
        vid=vid, movement=movement.index, lane=setup.lane_index[movement.from_lane], zone_length=250.0,
        path_length=movement.path_length, odo0=0.0, t_intended=0.0, t_enter=0.0, sigma=0.0, sigma_hat=0.0,
        uses=setup.conflicts.uses[movement.index], clearance=1.5, limits=limits, vc=vc,
        travelled=250.0 + into_path, speed=speed, phase=phase,
    )  # fmt: skip


def _monitor(setup, *cavs):
    from cavsumo.sim.safety import SafetyMonitor
    from cavsumo.sim.tracker import ZoneTracker

    tracker = ZoneTracker(setup)
    tracker.active = {r.vid: r for r in cavs}
    return SafetyMonitor(setup, tracker)


def _merging_pair(setup):
    """Two movements from different approaches into the same outgoing lane, the longer path first."""
    ms = setup.model.movements
    a, b = next((a, b) for a in ms for b in ms if a.to_lane == b.to_lane and a.from_lane != b.from_lane)
    return (a, b) if a.path_length >= b.path_length else (b, a)


def test_a_cav_in_the_junction_sees_the_one_ahead_on_a_merging_path(cross):
    long_path, short_path = _merging_pair(cross)
    vlen = cross.sc.vehicle.length_m
    r = _cav(cross, "r", long_path, into_path=2.0, speed=8.0)
    f = _cav(cross, "f", short_path, into_path=short_path.path_length - 1.0, speed=0.0)  # 1 m from the merge
    monitor = _monitor(cross, r, f)
    left_r, left_f = long_path.path_length - 2.0, 1.0
    assert monitor.merging(r) == [(pytest.approx(left_r - left_f - vlen), 0.0, "f")]
    assert monitor.merging(f) == []  # r is behind it where they merge
    # exactly as far from the merge: one of the two (the smaller id) is ahead, never neither
    f.path_length, f.travelled = r.path_length, r.travelled
    assert [m[2] for m in monitor.merging(r)] == ["f"] and monitor.merging(f) == []
    f.path_length, f.travelled = short_path.path_length, 250.0 + short_path.path_length - 1.0
    # one at its crossing speed keeps its slot at the merge: the schedule separates the two there
    f.speed = f.vc
    assert monitor.merging(r) == []
    f.speed = 0.0
    # one before its stop line is not in r's way yet (the entry gate holds it while r blocks it)
    f.phase = APPROACH
    assert monitor.merging(r) == []
    # nor one whose body has left the junction (SUMO shows it as r's leader on the outgoing lane)
    f.phase, f.travelled = JUNCTION, 250.0 + short_path.path_length + vlen + 0.1
    assert monitor.merging(r) == []


def test_paths_that_do_not_merge_are_not_watched(cross):
    ms = cross.model.movements
    a = ms[0]
    b = next(m for m in ms if m.to_lane != a.to_lane and m.from_lane != a.from_lane)
    r = _cav(cross, "r", a, into_path=1.0, speed=8.0)
    f = _cav(cross, "f", b, into_path=b.path_length - 1.0, speed=0.0)
    assert _monitor(cross, r, f).merging(r) == []


DRT = Path(__import__("sumo").__file__).parent / "tools" / "game" / "DRT" / "osm.net.xml"


@pytest.mark.sumo
def test_no_cav_runs_into_one_stopped_where_their_paths_merge(tmp_path, monkeypatch):
    """SUMO's DRT town (tools/game/DRT), every junction, modified FIFO at 900 veh/h per origin,
    seed 3: traffic backed up from an outgoing lane stopped a CAV at the end of its 20 m right turn
    through a 15-node cluster junction; a CAV on a 49 m straight into the same lane, in the junction
    since before, hit it at t = 93.1 s. It now keeps its distance to the stopped one's projection."""
    from cavsumo.pipeline import run_scenario
    from cavsumo.sim.safety import SafetyMonitor

    seen = []
    merging = SafetyMonitor.merging

    def counted(self, r):
        found = merging(self, r)
        seen.append(bool(found))
        return found

    monkeypatch.setattr(SafetyMonitor, "merging", counted)
    sc = Scenario(run=RunConfig(duration_s=95.0, seed=3), network=NetworkConfig(net=str(DRT), junctions=("all",)))
    sc = sc.replace(strategy=PluginConfig("modified-fifo"), demand__rate=900.0)
    s = run_scenario(sc, out_dir=tmp_path / "run").summary
    assert s["status"] == "complete" and s["collisions"] == 0
    assert s["junctions_controlled"] == 21
    assert sum(seen) > 100  # CAVs in the junctions did have merging CAVs ahead


@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    from cavsumo.control.analytic import AnalyticController
    from cavsumo.network.build import build_cross
    from cavsumo.network.reader import load_intersection
    from cavsumo.network.zones import control_zones
    from cavsumo.sim.runner import Runner
    from cavsumo.strategies.fifo import Fifo

    net = build_cross(lengths=(250.0,) * 4, out_dir=tmp_path_factory.mktemp("cross2"))
    model = load_intersection(net)
    zones = control_zones(net, model, {a.name: 250.0 for a in model.approaches})
    return Runner(
        scenario=Scenario(), model=model, zones=zones, routes={}, strategy=Fifo(), controller=AnalyticController()
    ).planner


def test_a_cav_stops_before_a_conflict_point_a_slowed_one_due_there_first_has_not_cleared(planner):
    """DRT town, modified FIFO at 900 veh/h, seed 8: a CAV slowed down in the junction by traffic
    past it was late at a crossing point; a foe past the point where it could stop at its line
    ran into it (t = 107.3 s). That foe now stops CLEAR_POINT_M before the point instead."""
    from cavsumo.sim.planning import CLEAR_POINT_M

    setup = planner.setup
    ms = setup.model.movements
    # two movements from different approaches sharing a resource that is not at the end of both
    pairs = [
        (a, b, z, sa, dict(b_uses)[z])
        for a in ms
        for b in ms
        if a.approach != b.approach and a.to_lane != b.to_lane
        for b_uses in [setup.conflicts.uses[b.index]]
        for z, sa in setup.conflicts.uses[a.index]
        if z in dict(b_uses) and sa > CLEAR_POINT_M + 1.0
    ]
    a, b, z, s_a, s_b = pairs[0]
    r = _cav(setup, "r", a, into_path=-1.0, speed=8.0, phase=APPROACH)  # 1 m before its line
    r.planned = 20.0
    f = _cav(setup, "f", b, into_path=s_b - 2.0, speed=1.0)  # slowed, 2 m before the point
    f.t_arrive = 15.0
    stop = planner._crossing_stop(r, [f])
    assert stop is not None and stop[1] == "f"
    assert stop[0] <= s_a - CLEAR_POINT_M + 1.0 + 1e-9  # no farther than CLEAR_POINT_M before r's first such point
    # r due at every shared point before f: it goes on (the schedule has f after it there)
    r.planned = f.t_arrive - 100.0
    assert planner._crossing_stop(r, [f]) is None
    r.planned = 20.0
    # a CAV before its stop line is not one that blocks (the entry rules hold it)
    f.phase = APPROACH
    assert planner._crossing_stop(r, [f]) is None
    f.phase = JUNCTION
    # f's rear CLEAR_POINT_M past every point it shares with r: nothing to wait for
    f.travelled = 250.0 + max(dict(f.uses).values()) + setup.sc.vehicle.length_m + CLEAR_POINT_M + 0.1
    assert planner._crossing_stop(r, [f]) is None


@pytest.mark.sumo
def test_no_committed_cav_runs_into_one_late_at_a_crossing_point(tmp_path):
    """The DRT town at 900 veh/h per origin, modified FIFO, seed 8: a CAV slowed down by traffic
    past junction 1568241285 was late at a crossing point, and a foe already past the point where
    it could stop at its line hit it (t = 107.3 s); it now stops before the point."""
    from cavsumo.pipeline import run_scenario

    sc = Scenario(run=RunConfig(duration_s=110.0, seed=8), network=NetworkConfig(net=str(DRT), junctions=("all",)))
    sc = sc.replace(strategy=PluginConfig("modified-fifo"), demand__rate=900.0)
    s = run_scenario(sc, out_dir=tmp_path / "run").summary
    assert s["status"] == "complete" and s["collisions"] == 0
