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
from cavsumo.sim.background import earliest_time

GRID6 = sumo_net("grid6")
PARAMS = {"mcts": (("iterations", 20),), "exact": (("budget_ms", 0.0),)}


def _scenario(strategy: str, *, net=GRID6, rate: float = 300.0, share: float = 0.3, duration: float = 300.0):
    sc = Scenario(run=RunConfig(duration_s=duration, seed=3), network=NetworkConfig(net=str(net), junctions=("all",)))
    return sc.replace(
        strategy=PluginConfig(strategy, PARAMS.get(strategy, ())), demand__rate=rate, demand__background_share=share
    )


# ---- without SUMO ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("distance", "speed", "expected"),
    [
        (0.0, 5.0, 0.0),  # already there
        (30.0, 15.0, 2.0),  # at v_max all the way
        (6.0, 0.0, 2.0),  # from a stop, all within the ramp: 1/2 a t^2 = 6 at a = 3
        (37.5 + 30.0, 0.0, 5.0 + 2.0),  # ramp to 15 m/s (5 s, 37.5 m), then 30 m at 15 m/s
        (40.0, 20.0, 2.0),  # faster than v_max: it keeps its speed
    ],
)
def test_earliest_time_is_full_acceleration_to_v_max(distance, speed, expected):
    assert earliest_time(distance, speed, a_max=3.0, v_max=15.0) == pytest.approx(expected)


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
