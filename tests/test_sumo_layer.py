"""The simulation layer's libsumo handles: the hot calls bound to libsumo's compiled functions
behave as libsumo's own wrappers (cavsumo.sim.sumo.HOT_CALLS)."""

from __future__ import annotations

import inspect
import re

import libsumo
import pytest
from libsumo import _libsumo

from cavsumo.config import RunConfig, Scenario
from cavsumo.network.build import build_cross
from cavsumo.pipeline import run_scenario
from cavsumo.sim import sumo


@pytest.mark.parametrize("domain", sorted(sumo.HOT_CALLS))
def test_libsumos_wrappers_of_the_hot_calls_only_pass_their_arguments_on_and_are_skipped(domain):
    # a libsumo release whose wrapper does more keeps its wrapper (sumo._passes_on), and fails here
    for call in sumo.HOT_CALLS[domain]:
        body = [line.strip() for line in inspect.getsource(getattr(getattr(libsumo, domain), call)).splitlines()]
        body = [line for line in body if line and not line.startswith(("@", "def "))]
        assert len(body) == 1 and re.fullmatch(rf"return _libsumo\.{domain}_{call}\(.*\)", body[0]), (call, body)
        assert getattr(getattr(sumo, domain), call) is getattr(libsumo._libsumo, f"{domain}_{call}")


def test_a_wrapper_that_does_more_is_kept():
    def wrapper(vehID):  # as libsumo's getLeader: more than the compiled call
        val = _libsumo.vehicle_getLeader(vehID, 100.0)
        return None if val[0] == "" and legacy else val

    def passing(vehID):
        return _libsumo.vehicle_getSpeed(vehID)

    legacy = True
    assert not sumo._passes_on(wrapper, "vehicle_getLeader")
    assert sumo._passes_on(passing, "vehicle_getSpeed")
    assert not sumo._passes_on(passing, "vehicle_getAccel")  # another function than it calls
    assert not sumo._passes_on(libsumo.vehicle.getLeader, "vehicle_getLeader")  # libsumo's own such wrapper


def _start(tmp_path, vehicles: str) -> None:
    """SUMO on the 200 m cross with routes we (west to east) and ew and these vehicles."""
    net = build_cross(lengths=(200.0,) * 4, out_dir=tmp_path)
    routes = tmp_path / "r.rou.xml"
    routes.write_text(
        f'<routes><route id="we" edges="W_in E_out"/><route id="ew" edges="E_in W_out"/>{vehicles}</routes>',
        encoding="utf-8",
    )
    sumo.start(net=net, routes=routes, out_dir=tmp_path, step_s=0.1, seed=1, duration_s=60)


def test_the_bound_calls_read_and_set_what_libsumos_wrappers_do(tmp_path):
    _start(
        tmp_path,
        '<vehicle id="a" route="we" depart="0" departSpeed="10"/>'
        '<vehicle id="b" route="we" depart="2" departSpeed="10"/>',
    )
    try:
        departed = []
        for _ in range(40):
            sumo.step()
            departed += sumo.simulation.getDepartedIDList()
        assert departed == ["a", "b"]
        V, W = sumo.vehicle, libsumo.vehicle
        assert V.getSpeed is not W.getSpeed  # the compiled function, not the wrapper
        for vid in departed:
            for call in sumo.HOT_CALLS["vehicle"]:
                if call.startswith("get") and call != "getDrivingDistance":
                    assert getattr(V, call)(vid) == getattr(W, call)(vid), call
            assert V.getDrivingDistance(vid, "E_out", 10.0) == W.getDrivingDistance(vid, "E_out", 10.0)
        lane = V.getLaneID("a")
        assert sumo.lane.getLastStepVehicleIDs(lane) == libsumo.lane.getLastStepVehicleIDs(lane)
        assert V.getLeader("b", 200.0) == W.getLeader("b", 200.0)
        assert V.getLeader("b", 200.0)[0] == "a"
        assert W.getLeader("a", 200.0) is None and V.getLeader("a", 200.0)[0] == ""  # documented difference
        before = V.getSpeed("a")
        V.setSpeed("a", 3.0)
        sumo.step()
        assert V.getSpeed("a") < before - 0.2  # braking towards the speed set
        with pytest.raises(sumo.TraCIException):
            V.getSpeed("nobody")
        assert sumo.vehicle.getIDCount() == 2  # everything else: libsumo's own
    finally:
        sumo.close()


def test_sumo_keeps_a_set_speed_so_setting_it_again_changes_nothing(tmp_path):
    # what Planner.control relies on when it does not send the same speed twice (Tracked.sent):
    # one vehicle gets each speed once, its twin on the opposite approach gets it every step
    _start(
        tmp_path,
        '<vehicle id="once" route="we" depart="0" departSpeed="10"/>'
        '<vehicle id="every" route="ew" depart="0" departSpeed="10"/>',
    )
    try:
        sumo.step()
        V = sumo.vehicle
        for vid in ("once", "every"):
            V.setSpeedMode(vid, sumo.SPEED_MODE_CONTROLLED)
        plan = [12.0] * 60 + [7.5] * 60 + [0.0] * 30
        for k, v in enumerate(plan):
            if k == 0 or v != plan[k - 1]:
                V.setSpeed("once", v)
            V.setSpeed("every", v)
            sumo.step()
            assert V.getSpeed("once") == V.getSpeed("every") == v
            assert V.getDistance("once") == V.getDistance("every")
        assert V.getDistance("once") > 100.0
    finally:
        sumo.close()


def test_a_run_sends_each_cav_a_speed_only_when_it_changes(tmp_path, monkeypatch):
    sent: list[tuple[str, float]] = []
    set_speed = sumo.vehicle.setSpeed

    def counting(vid, v):
        sent.append((vid, v))
        set_speed(vid, v)

    monkeypatch.setattr(sumo.vehicle, "setSpeed", counting)
    result = run_scenario(Scenario(run=RunConfig(duration_s=90.0, seed=2)), out_dir=tmp_path / "run")
    last: dict[str, float] = {}
    repeats = 0
    for vid, v in sent:
        repeats += last.get(vid) == v
        last[vid] = v
    assert result.summary["collisions"] == 0 and result.summary["vehicles_crossed"] > 10
    assert len(sent) > 1000 and repeats == 0  # (without Tracked.sent most calls repeat the last speed)
