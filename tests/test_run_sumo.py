"""End-to-end runs with real SUMO through libsumo: files, invariants, CLI, determinism."""

import json
import math

import pandas as pd
import pytest

from cavsumo.cli import main
from cavsumo.config import DemandConfig, RunConfig, Scenario, VehicleConfig, load_scenario
from cavsumo.pipeline import run_scenario

pytestmark = pytest.mark.sumo

FILES = ["vehicles.csv", "decisions.csv", "summary.json", "config.toml", "tripinfo.xml", "collisions.xml", "net.xml"]


@pytest.fixture(scope="module")
def heavy_run(tmp_path_factory):
    """300 s at 450 veh/h/lane, FIFO + analytic: the saturated case of the paper."""
    out = tmp_path_factory.mktemp("runs") / "fifo450"
    sc = Scenario(run=RunConfig(duration_s=300.0, seed=2), demand=DemandConfig(rates_veh_h=(450.0,) * 4))
    return run_scenario(sc, out_dir=out)


def test_run_directory_is_complete(heavy_run):
    for name in FILES:
        assert (heavy_run.out_dir / name).exists(), name
    summary = json.loads((heavy_run.out_dir / "summary.json").read_text())
    for key in [
        "strategy",
        "controller",
        "seed",
        "duration_s",
        "vehicles_crossed",
        "vehicles_uncrossed",
        "mean_delay_s",
        "mean_energy",
        "travel_time_mean_s",
        "travel_time_std_s",
        "collisions",
        "min_headway_s",
        "decision_ms_mean",
        "decision_ms_max",
        "sequences_mean",
        "wall_s",
        "sumo_version",
        "sumo_tools_version",
        "cavsumo_version",
    ]:
        assert key in summary, key
    # the simulator is libsumo, whose wheel can lag behind eclipse-sumo's tools: each is named
    import libsumo

    assert "SUMO " + summary["sumo_version"] == libsumo.getVersion()[1]
    assert summary["strategy"] == "fifo" and summary["controller"] == "analytic"
    df = pd.read_csv(heavy_run.out_dir / "vehicles.csv")
    assert list(df.columns[:15]) == [
        "vehicle_id",
        "approach",
        "movement",
        "turn",
        "t_depart_intended_s",
        "t_enter_zone_s",
        "t_arrive_s",
        "t_exit_s",
        "sigma_s",
        "sigma_hat_s",
        "delay_s",
        "energy",
        "fuel_mg",
        "travel_time_s",
        "crossed",
    ]
    dec = pd.read_csv(heavy_run.out_dir / "decisions.csv")
    assert list(dec.columns) == ["t_s", "reason", "n_vehicles", "wall_ms", "sequences_evaluated", "objective_s"]
    assert len(dec) > 0 and (dec["sequences_evaluated"] == 1).all()


def test_no_collisions_and_plans_are_followed(heavy_run):
    s = heavy_run.summary
    v = heavy_run.vehicles
    assert s["collisions"] == 0
    assert 0 < s["max_accel_mps2"] <= VehicleConfig().a_max + 1e-6  # the vehicle's limit, reached
    assert s["vehicles_crossed"] > 100  # 4 lanes x 450 veh/h x 300 s = 150 expected
    crossed = v[v["crossed"]]
    # realised stop-line arrival within 0.1 s of the last planned time
    assert (crossed["arrival_error_s"].abs() <= 0.1).mean() >= 0.99
    # delay is measured against the earliest arrival: never negative beyond a step
    assert crossed["delay_s"].min() >= -0.05
    # the delay to the conflict-zone exit adds the crossing of the junction (at v_c)
    done = crossed[crossed["t_exit_s"].notna()]
    assert ((done["delay_exit_s"] - done["delay_s"]) - (done["t_exit_s"] - done["t_arrive_s"])).abs().max() < 1e-9
    assert 0.5 < (done["delay_exit_s"] - done["delay_s"]).mean() < 1.5  # 9-14 m at 15 m/s
    assert abs(s["mean_delay_exit_s"] - done["delay_exit_s"].mean()) < 1e-9
    # every CAV that entered early enough has crossed
    assert v[v["t_enter_zone_s"] < 250]["crossed"].all()
    assert s["min_headway_s"] >= 1.5 - 0.1
    assert s["min_headway_margin_s"] >= -0.1
    # travel time includes the point-queue wait
    assert (crossed["travel_time_s"] >= crossed["t_arrive_s"] - crossed["t_enter_zone_s"] - 1e-6).all()


def test_rerun_from_config_is_identical(heavy_run, tmp_path):
    again = run_scenario(load_scenario(heavy_run.out_dir / "config.toml"), out_dir=tmp_path / "again")
    a = (heavy_run.out_dir / "vehicles.csv").read_bytes()
    b = (again.out_dir / "vehicles.csv").read_bytes()
    assert a == b


def test_seed_changes_the_run(tmp_path):
    sc = Scenario(run=RunConfig(duration_s=60.0, seed=5))
    a = run_scenario(sc, out_dir=tmp_path / "a")
    b = run_scenario(sc.replace(run=RunConfig(duration_s=60.0, seed=6)), out_dir=tmp_path / "b")
    assert not a.vehicles["t_depart_intended_s"].equals(b.vehicles["t_depart_intended_s"])


def test_cli_run_prints_summary_and_writes(tmp_path, capsys):
    out = tmp_path / "cli"
    code = main(
        ["run", "--duration", "60", "--rate", "270", "--seed", "4", "--lengths", "150,250,250,250", "--out", str(out)]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "mean delay" in text and str(out) in text
    sc = load_scenario(out / "config.toml")
    assert sc.network.lengths_m == (150.0, 250.0, 250.0, 250.0)
    assert sc.demand.rates_veh_h == (270.0,) * 4
    assert sc.run.seed == 4
    # refuses to overwrite, without touching the existing results
    assert main(["run", "--duration", "10", "--out", str(out)]) == 2
    assert (out / "summary.json").exists()


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["run", "--strategy", "nope"], "unknown strategy 'nope'"),
        (["run", "--controller", "nope"], "unknown controller 'nope'"),
        (["run", "--rate", "-5"], "rate must be in [0, 3600]"),
        (["run", "--lengths", "20,250,250,250"], "shorter than the braking distance"),
        (["run", "--param", "speed=3"], "has no parameter 'speed'"),
        (["run", "--duration", "0"], "run.duration_s"),
        (["run", "--rate", "100", "--rates", "1,2,3,4"], "either --rate or --rates"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, argv, fragment):
    out = tmp_path / "never"
    assert main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and err.startswith("cavsumo: error:") and "\n" not in err
    assert not out.exists()
    assert not any(p.name.startswith(".never") for p in tmp_path.iterdir())


def test_bad_scenario_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[demand]\nrates_veh_h = [1, 2]\n")
    assert main(["run", "--scenario", str(bad), "--out", str(tmp_path / "x")]) == 2
    assert "needs 4 values" in capsys.readouterr().err


def test_network_command_builds_exact_lengths(tmp_path):
    import sumolib

    assert main(["network", "--lengths", "150,250,200,250", "--out", str(tmp_path)]) == 0
    net = sumolib.net.readNet(str(tmp_path / "net.xml"))
    for edge, length in zip(["N_in", "E_in", "S_in", "W_in"], [150, 250, 200, 250]):
        assert math.isclose(net.getEdge(edge).getLanes()[0].getLength(), length, abs_tol=0.01)
