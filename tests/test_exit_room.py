"""A CAV before the junction does not enter while its outgoing lane has no room for it, even when
SUMO shows another vehicle as its leader: the nearest one ahead on its lane, turning elsewhere,
hides the queue on the CAV's own way out until the CAV is too close to stop (the safety monitor's
`_exit_full`)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cavsumo.config import NetworkConfig, PluginConfig, RunConfig, Scenario

pytestmark = pytest.mark.sumo


@pytest.fixture(scope="module")
def cross(tmp_path_factory):
    from cavsumo.control.analytic import AnalyticController
    from cavsumo.network.build import build_cross
    from cavsumo.network.reader import load_intersection
    from cavsumo.network.zones import control_zones
    from cavsumo.sim.runner import Runner
    from cavsumo.strategies.fifo import Fifo

    out = tmp_path_factory.mktemp("cross")
    net = build_cross(lengths=(250.0,) * 4, out_dir=out)
    model = load_intersection(net)
    zones = control_zones(net, model, {a.name: 250.0 for a in model.approaches})
    runner = Runner(
        scenario=Scenario(), model=model, zones=zones, routes={}, strategy=Fifo(), controller=AnalyticController()
    )
    return net, runner.setup


def _drive(net, setup, tmp_path, *, watch_exit: bool) -> tuple[list[str], bool]:
    """Drive CAV "c" (N straight on, at 8 m/s) through the safety monitor for 12 s with vehicle "q"
    standing on its way out and "lead", turning elsewhere, just ahead of it on its lane: the lanes
    c was on, and whether the monitor found its exit full when c was first held."""
    from cavsumo.sim import sumo
    from cavsumo.sim.safety import SafetyMonitor
    from cavsumo.sim.tracker import ZoneTracker

    straight = setup.model.movement_for("N", "straight")
    turn = next(m for m in setup.model.movements if m.approach == "N" and m.to_lane != straight.to_lane)
    out_edge, turn_edge = straight.to_lane.rsplit("_", 1)[0], turn.to_lane.rsplit("_", 1)[0]
    tmp_path.mkdir()
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        '<routes><vType id="t" sigma="0"/>'
        # standing on c's way out, its rear 3 m past the junction: no room for a 5 m body and its gap
        f'<vehicle id="q" type="t" depart="0" departPos="8" departSpeed="0"><route edges="{out_edge}"/></vehicle>'
        # and one further on: the last vehicle on the lane is the one that counts
        f'<vehicle id="q2" type="t" depart="0" departPos="100" departSpeed="0"><route edges="{out_edge}"/></vehicle>'
        f'<vehicle id="lead" type="t" depart="0" departPos="190" departSpeed="8"><route edges="N_in {turn_edge}"/>'
        "</vehicle>"
        f'<vehicle id="c" type="t" depart="0" departPos="180" departSpeed="8"><route edges="N_in {out_edge}"/>'
        "</vehicle></routes>"
    )
    sumo.start(net=net, routes=routes, out_dir=tmp_path, step_s=0.1, seed=3, duration_s=60)
    V = sumo.vehicle
    _, vc = setup.speeds["N"]
    monitor = SafetyMonitor(setup, ZoneTracker(setup))
    lanes, full = [], False
    try:
        sumo.step()
        V.setSpeed("q", 0.0)
        V.setSpeed("q2", 0.0)
        for vid in ("c", "lead"):  # as CAVs: SUMO's right of way off; lead keeps 8 m/s, c's speed goes
            V.setSpeedMode(vid, 32)  # through the monitor
        V.setSpeed("lead", 8.0)
        for k in range(120):
            sumo.step()
            lane = V.getLaneID("c")
            if not lane:  # (SUMO inserts it once there is room behind lead)
                continue
            lanes.append(lane)
            monitor.new_step()
            if lane != "N_in_0":
                V.setSpeed("c", 8.0)
                continue
            if len(lanes) == 1:
                assert V.getLeader("c", 200.0)[0] == "lead"  # SUMO shows the one turning elsewhere
                assert set(sumo.lane.getLastStepVehicleIDs(straight.to_lane)) == {"q", "q2"}
            to_line = sumo.lane.getLength(lane) - V.getLanePosition("c")
            speed = V.getSpeed("c")
            kw = dict(to_line=to_line, path_length=straight.path_length, crossing_speed=vc)
            if watch_exit:
                kw["movement"] = straight.index
            v = monitor.safe_speed("c", speed, min(8.0, speed + 0.3), 0.1, 0.1 * k, **kw)
            if v < speed and not full and watch_exit:
                full = monitor._exit_full(straight.index) and "c" in monitor.blocked
            V.setSpeed("c", v)
    finally:
        sumo.close()
    return lanes, full


def test_a_queue_on_the_way_out_holds_a_cav_whose_leader_turns_elsewhere(cross, tmp_path):
    net, setup = cross
    lanes, full = _drive(net, setup, tmp_path / "watch", watch_exit=True)
    assert len(lanes) > 60 and set(lanes) == {"N_in_0"} and full  # held at its line: it never entered
    # watching only SUMO's leader, it entered the junction with no room past it
    lanes, _ = _drive(net, setup, tmp_path / "leader", watch_exit=False)
    assert any(lane.startswith(":") for lane in lanes)


DRT = Path(__import__("sumo").__file__).parent / "tools" / "game" / "DRT" / "osm.net.xml"


def test_drt_town_no_cav_enters_a_junction_whose_exit_is_full(tmp_path, monkeypatch):
    """SUMO's DRT town, every junction, modified FIFO at 900 veh/h per origin, seed 8: a CAV behind
    one turning right entered junction 1568241285 while a queue stood on its own way out, stopped
    in the junction and was hit by a foe already too close to stop (t = 107.3 s)."""
    from cavsumo.pipeline import run_scenario
    from cavsumo.sim.safety import SafetyMonitor

    full, by_count = [], []
    exit_full = SafetyMonitor._exit_full

    def counted(self, movement, ahead=0):
        found = exit_full(self, movement, ahead)
        full.append(found)
        by_count.append(found and not exit_full(self, movement, 0))  # full only for the CAVs planned first
        return found

    monkeypatch.setattr(SafetyMonitor, "_exit_full", counted)
    sc = Scenario(run=RunConfig(duration_s=110.0, seed=8), network=NetworkConfig(net=str(DRT), junctions=("all",)))
    sc = sc.replace(strategy=PluginConfig("modified-fifo"), demand__rate=900.0)
    s = run_scenario(sc, out_dir=tmp_path / "run").summary
    assert s["status"] == "complete" and s["collisions"] == 0
    assert sum(full) > 100  # CAVs were held for full exits
    assert sum(by_count) > 100  # also for the room the CAVs planned first take (`_booked_ahead`)


def test_the_cav_ahead_on_its_own_lane_bounds_a_cav_whose_sumo_leader_turns_off(cross, tmp_path):
    """SUMO's leader of a CAV can be a nearer vehicle that takes another branch at a lane split in
    the zone; the CAV ahead on its own stop-line lane then bounds it too (the DRT town, DR at 1800
    veh/h per origin, seed 3: a CAV at 11.6 m/s 1 m behind one that turned off found the next CAV on
    its way standing 7.4 m ahead)."""
    from cavsumo.sim import sumo
    from cavsumo.sim.safety import SafetyMonitor
    from cavsumo.sim.tracker import ZoneTracker

    net, setup = cross
    straight = setup.model.movement_for("N", "straight")
    out_edge = straight.to_lane.rsplit("_", 1)[0]
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        '<routes><vType id="t" sigma="0"/>'
        + "".join(
            f'<vehicle id="{vid}" type="t" depart="0" departPos="{x}" departSpeed="0">'
            f'<route edges="N_in {out_edge}"/></vehicle>'
            for vid, x in (("ahead", 222), ("mid", 201), ("c", 192))
        )
        + "</routes>"
    )
    sumo.start(net=net, routes=routes, out_dir=tmp_path, step_s=0.1, seed=3, duration_s=60)
    V = sumo.vehicle
    try:
        sumo.step()
        V.setSpeed("ahead", 0.0)
        for vid in ("mid", "c"):  # both at 12 m/s at once, 1.8 m apart net of the min gap
            V.setSpeedMode(vid, 0)
            V.setSpeed(vid, 12.0)
        sumo.step()
        assert V.getLeader("c", 200.0)[0] == "mid" and V.getSpeed("c") == pytest.approx(12.0)
        _, vc = setup.speeds["N"]
        pos = V.getLanePosition("c")
        to_line = sumo.lane.getLength(V.getLaneID("c")) - pos
        speed = V.getSpeed("c")
        ahead = (V.getLanePosition("ahead") - V.getLength("ahead") - pos, 0.0, "ahead")  # standing 22 m on
        kw = dict(to_line=to_line, path_length=straight.path_length, crossing_speed=vc)

        def monitor():
            m = SafetyMonitor(setup, ZoneTracker(setup))
            m.new_step()
            return m

        assert monitor().safe_speed("c", speed, speed, 0.1, 0.1, **kw) == speed  # behind mid alone: free
        m = monitor()
        v = m.safe_speed("c", speed, speed, 0.1, 0.1, lane_ahead=ahead, **kw)
        assert v < speed and m.log[-1].leader == "lane ahead (ahead)"
        # still able to stop behind it after this step
        gap = ahead[0] - setup.sc.vehicle.min_gap_m - (speed + v) / 2 * 0.1
        assert v * v / (2 * -setup.sc.vehicle.a_min) <= gap + 1e-6
        # the CAV ahead that SUMO shows as its leader is bounded by that limit alone
        mid = (V.getLanePosition("mid") - V.getLength("mid") - pos, V.getSpeed("mid"), "mid")
        assert monitor().safe_speed("c", speed, speed, 0.1, 0.1, lane_ahead=mid, **kw) == speed
    finally:
        sumo.close()


def test_a_cav_held_for_a_slowed_foe_stops_at_the_line_at_the_emergency_rate_if_it_must(cross):
    """Held for a foe slowed down in the junction on its path (`urgent`), a CAV too close to stop
    at the line comfortably still stops there if braking at 3 a_min gets it there (DRT town,
    modified FIFO 600 veh/h per origin, seed 8: one 0.8 m before its line at 4.1 m/s entered
    behind a creeping foe and hit it); held for anything else, it is committed and crosses."""
    from cavsumo.sim.safety import SafetyMonitor
    from cavsumo.sim.tracker import ZoneTracker

    _, setup = cross
    monitor = SafetyMonitor(setup, ZoneTracker(setup))
    b = -setup.sc.vehicle.a_min
    args = dict(vid="c", gap=math.inf, v_lead=0.0, b=b, path_length=12.0, crossing_speed=4.1, hold=True)
    assert monitor._hold(speed=4.03, to_line=0.8, **args) is None  # 2.7 m needed at a_min
    assert monitor._hold(speed=4.03, to_line=0.8, urgent=True, **args) == 0.8  # 0.9 m at 3 a_min
    assert monitor._hold(speed=13.9, to_line=5.0, urgent=True, **args) is None  # 10.7 m even so


def _planned(setup, vid, movement):
    """A CAV of the cross's tracker, before its stop line on `movement`."""
    from cavsumo.sim.records import Tracked

    limits, vc = setup.speeds[movement.approach]
    return Tracked(
        vid=vid, movement=movement.index, lane=setup.lane_index[movement.from_lane], zone_length=250.0,
        path_length=movement.path_length, odo0=0.0, t_intended=0.0, t_enter=0.0, sigma=0.0, sigma_hat=0.0,
        uses=setup.conflicts.uses[movement.index], clearance=1.5, limits=limits, vc=vc, travelled=100.0,
    )  # fmt: skip


def _behind_tail(net, setup, tmp_path, order: tuple[str, ...], background=None) -> tuple[list[str], bool]:
    """Drive CAV "c" (N straight on, at 8 m/s) through the safety monitor for 12 s towards a queue's
    tail "q" that leaves room for one body past the junction, with the CAVs `order` planned (c,
    and "a" from another approach into the same outgoing lane, which stays before its line) and
    the uncontrolled vehicles `background` (movement, distance to its line, entered its zone) near
    the junction: the lanes c was on, and whether the monitor held it for its exit."""
    from cavsumo.sim import sumo
    from cavsumo.sim.background import BackgroundWatch, Watched
    from cavsumo.sim.safety import SafetyMonitor
    from cavsumo.sim.tracker import ZoneTracker

    straight = setup.model.movement_for("N", "straight")
    other = next(m for m in setup.model.movements if m.to_lane == straight.to_lane and m.approach != "N")
    out_edge = straight.to_lane.rsplit("_", 1)[0]
    veh = setup.sc.vehicle
    room = veh.length_m + veh.min_gap_m
    rear = 1.3 * room + veh.min_gap_m  # the tail's rear this far past the junction: room for one body, not two
    tmp_path.mkdir()
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        f'<routes><vType id="t" sigma="0" length="{veh.length_m}" minGap="{veh.min_gap_m}"/>'
        f'<vehicle id="q" type="t" depart="0" departPos="{rear + veh.length_m}" departSpeed="0">'
        f'<route edges="{out_edge}"/></vehicle>'
        f'<vehicle id="c" type="t" depart="0" departPos="180" departSpeed="8"><route edges="N_in {out_edge}"/>'
        "</vehicle></routes>"
    )
    tracker = ZoneTracker(setup)
    cavs = {"c": _planned(setup, "c", straight), "a": _planned(setup, "a", other)}
    tracker.active = {vid: cavs[vid] for vid in order}
    tracker.order = list(order)
    watch = None
    if background is not None:
        watch = BackgroundWatch(setup, {})
        watch.near = [
            Watched(
                vid=f"bg.{k}",
                passage=0,
                approach=m.approach,
                moves=(m.index,),
                to_edge=m.to_lane.rsplit("_", 1)[0],
                path_m=m.path_length,
                d0=d,
                odo0=0.0,
                distance=d,
                speed=8.0,
                lane=setup.lane_index[m.from_lane],
                entered=entered,
                locked=True,
            )  # fmt: skip
            for k, (m, d, entered) in enumerate(background)
        ]
    monitor = SafetyMonitor(setup, tracker, background=watch)
    sumo.start(net=net, routes=routes, out_dir=tmp_path, step_s=0.1, seed=3, duration_s=60)
    V = sumo.vehicle
    lanes, held = [], False
    try:
        sumo.step()
        V.setSpeed("q", 0.0)
        V.setSpeedMode("c", 32)
        V.setSpeed("c", 8.0)
        for k in range(120):
            sumo.step()
            lane = V.getLaneID("c")
            lanes.append(lane)
            monitor.new_step()
            if lane != "N_in_0":
                V.setSpeed("c", 8.0)
                continue
            to_line = sumo.lane.getLength(lane) - V.getLanePosition("c")
            if len(lanes) == 1:
                leader, gap = V.getLeader("c", 200.0)
                past = gap - to_line - straight.path_length
                assert leader == "q" and room <= past < 2 * room  # SUMO's leader: the tail, room for one
            speed = V.getSpeed("c")
            kw = dict(to_line=to_line, path_length=straight.path_length, crossing_speed=8.0, movement=straight.index)
            V.setSpeed("c", monitor.safe_speed("c", speed, min(8.0, speed + 0.3), 0.1, 0.1 * k, **kw))
            held = held or "c" in monitor.blocked
    finally:
        sumo.close()
    return lanes, held


def test_the_room_past_the_junction_counts_the_cavs_planned_first_into_the_same_lane(cross, tmp_path):
    """A queue's tail leaves room past the junction for one body: a CAV from another approach
    planned first into the same outgoing lane takes it, so the CAV behind must stop before its
    line while it still can (the DRT town, FIFO at 900 veh/h per origin, seed 7, t = 135.8 s: one
    from 143308527#7 took the last room on -318210394#0 at 1652675104, the CAV from -334308447#0,
    no longer able to stop, followed it in, stood in the junction and was hit by a foe)."""
    net, setup = cross
    for order in (("c",), ("c", "a")):  # alone, or planned before a: the room is c's
        lanes, held = _behind_tail(net, setup, tmp_path / "-".join(order), order)
        assert not held and any(lane.startswith(":") for lane in lanes)
    for order in (("a", "c"), ("a",)):  # a planned first (or c not yet planned): a takes the room
        lanes, held = _behind_tail(net, setup, tmp_path / "-".join(order), order)
        assert held and len(lanes) == 120 and set(lanes) == {"N_in_0"}  # c stopped before its line


def test_the_room_past_the_junction_counts_the_uncontrolled_vehicles_that_may_enter_the_same_lane_first(
    cross, tmp_path
):
    """The same tail, and an uncontrolled vehicle in its zone from another approach bound for the
    same outgoing lane: SUMO drives it and the CAVs are scheduled after it, so it may take the last
    room first, and the CAV must stop before its line. One behind the CAV on its own lane, one
    bound elsewhere, one not yet in its zone, and one already in the junction (counted with the
    bodies there once SUMO has it on an internal lane) leave the room to the CAV."""
    net, setup = cross
    straight = setup.model.movement_for("N", "straight")
    other = next(m for m in setup.model.movements if m.to_lane == straight.to_lane and m.approach != "N")
    elsewhere = next(m for m in setup.model.movements if m.approach == other.approach and m.to_lane != straight.to_lane)
    lanes, held = _behind_tail(net, setup, tmp_path / "first", ("c",), background=[(other, 100.0, True)])
    assert held and len(lanes) == 120 and set(lanes) == {"N_in_0"}  # c stopped before its line
    for name, near in (
        ("behind", [(straight, 150.0, True)]),
        ("elsewhere", [(elsewhere, 100.0, True)]),
        ("outside", [(other, 100.0, False)]),
        ("inside", [(other, -3.0, True)]),
    ):
        lanes, held = _behind_tail(net, setup, tmp_path / name, ("c",), background=near)
        assert not held and any(lane.startswith(":") for lane in lanes), name
