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
    near = monitor.tracker.active.values()  # every CAV of the junction (the planner passes the slowed ones)
    left_r, left_f = long_path.path_length - 2.0, 1.0
    assert monitor.merging(r, near) == [(pytest.approx(left_r - left_f - vlen), 0.0, "f")]
    assert monitor.merging(f, near) == []  # r is behind it where they merge
    # exactly as far from the merge: one of the two (the smaller id) is ahead, never neither
    f.path_length, f.travelled = r.path_length, r.travelled
    assert [m[2] for m in monitor.merging(r, near)] == ["f"] and monitor.merging(f, near) == []
    f.path_length, f.travelled = short_path.path_length, 250.0 + short_path.path_length - 1.0
    # one at its crossing speed keeps its slot at the merge: the schedule separates the two there
    f.speed = f.vc
    assert monitor.merging(r, near) == []
    f.speed = 0.0
    # one before its stop line is not in r's way yet (the entry gate holds it while r blocks it)
    f.phase = APPROACH
    assert monitor.merging(r, near) == []
    # nor one whose body has left the junction (SUMO shows it as r's leader on the outgoing lane)
    f.phase, f.travelled = JUNCTION, 250.0 + short_path.path_length + vlen + 0.1
    assert monitor.merging(r, near) == []


def test_paths_that_do_not_merge_are_not_watched(cross):
    ms = cross.model.movements
    a = ms[0]
    b = next(m for m in ms if m.to_lane != a.to_lane and m.from_lane != a.from_lane)
    r = _cav(cross, "r", a, into_path=1.0, speed=8.0)
    f = _cav(cross, "f", b, into_path=b.path_length - 1.0, speed=0.0)
    assert _monitor(cross, r, f).merging(r, [r, f]) == []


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

    def counted(self, r, candidates):
        found = merging(self, r, candidates)
        seen.append(bool(found))
        return found

    monkeypatch.setattr(SafetyMonitor, "merging", counted)
    sc = Scenario(run=RunConfig(duration_s=95.0, seed=3), network=NetworkConfig(net=str(DRT), junctions=("all",)))
    sc = sc.replace(strategy=PluginConfig("modified-fifo"), demand__rate=900.0)
    s = run_scenario(sc, out_dir=tmp_path / "run").summary
    assert s["status"] == "complete" and s["collisions"] == 0
    assert s["junctions_controlled"] == 21
    # CAVs in the junctions did have merging CAVs ahead (fewer since a CAV waits for room on its
    # outgoing lane before it enters: tests/test_exit_room.py)
    assert sum(seen) > 0
