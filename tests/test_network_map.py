"""The network map (docs/networks.md, "The map"): `cavsumo plot` of a real grid6 network run draws
network_map.png coloured by each junction's mean delay, and `cavsumo report` of a real network
sweep draws one map per strategy on one colour scale, at the highest demand level."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys

import pandas as pd
import pytest
from PIL import Image

from cavsumo.config import NetworkConfig, PluginConfig, RunConfig, Scenario, sumo_net
from cavsumo.experiments.network_map import junction_delays, run_net, shared_scale, sweep_maps
from cavsumo.pipeline import run_scenario

pytestmark = pytest.mark.sumo

JUNCTIONS = ("0/0", "0/1", "1/1")
RATES = [200, 400]  # veh/h per fringe origin: the maps show 400


def _cavsumo(*args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "cavsumo", *args], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc


def _valid_png(path) -> None:
    assert path.exists() and path.stat().st_size > 1000, path
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size[0] > 200 and im.size[1] > 200
        im.verify()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """One 120 s DR run controlling three junctions of grid6."""
    sc = Scenario(run=RunConfig(duration_s=120.0, seed=2), network=NetworkConfig(net=str(sumo_net("grid6")),
                  junctions=JUNCTIONS))  # fmt: skip
    sc = sc.replace(strategy=PluginConfig("dr", ()), demand__rate=400.0)
    return run_scenario(sc, out_dir=tmp_path_factory.mktemp("map") / "run").out_dir


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory):
    """FIFO and DR on two junctions of grid6 at two demand levels, one seed, 60 s each."""
    from cavsumo.api import sweep

    out = tmp_path_factory.mktemp("mapsweep") / "sweep"
    spec = {"run": {"duration_s": 60.0}, "network": {"net": "grid6", "junctions": ["0/0", "0/1"]},
            "sweep": {"seeds": [1], "grid": {"strategy": ["fifo", "dr"], "demand.rate": RATES}}}  # fmt: skip
    df = sweep(spec, out_dir=out, workers=2)
    assert set(df["status"]) == {"complete"} and len(df) == 4
    return out


def test_plot_of_a_network_run_draws_its_map_coloured_by_the_summary_delays(run_dir, tmp_path):
    out = tmp_path / "figures"
    proc = _cavsumo("plot", str(run_dir), "--out", str(out))
    assert str(out / "network_map.png") in proc.stdout.split()
    _valid_png(out / "network_map.png")
    summary = json.loads((run_dir / "summary.json").read_text())
    values = junction_delays(summary)
    assert list(values) == list(JUNCTIONS)
    assert values == {j["junction"]: pytest.approx(j["mean_delay_s"]) for j in summary["junctions"]}
    # and they are the mean delay of the CAVs that crossed each junction (vehicles.csv)
    v = pd.read_csv(run_dir / "vehicles.csv")
    by_junction = v[v["crossed"].astype(bool)].groupby("junction")["delay_s"].mean()
    assert all(math.isclose(values[j], by_junction[j], rel_tol=1e-9) for j in JUNCTIONS)
    assert run_net(run_dir) == run_dir / "net.xml"  # the run's signal-free copy


def test_report_of_a_network_sweep_draws_one_map_per_strategy_on_one_scale(sweep_dir, tmp_path):
    out = tmp_path / "report"
    _cavsumo("report", str(sweep_dir), "--out", str(out))
    for name in ("map_fifo.png", "map_dr.png", "network_maps.png"):
        _valid_png(out / name)
    md = (out / "report.md").read_text()
    assert "![network map](network_maps.png)" in md and "(map_fifo.png)" in md and "(map_dr.png)" in md
    assert "demand.rate = 400 (the highest)" in md
    maps = json.loads((out / "conclusions.json").read_text())["sweeps"]["sweep"]["network_maps"]
    # each strategy's values: the junction delays of its run at the highest demand level
    index = pd.read_csv(sweep_dir / "runs" / "index.csv")
    expected = {}
    for _, row in index[index["demand.rate"] == max(RATES)].iterrows():
        summary = json.loads((sweep_dir / row["folder"] / "summary.json").read_text())
        expected[row["strategy"]] = {j["junction"]: j["mean_delay_s"] for j in summary["junctions"]}
    assert maps["demand"] == {"demand.rate": max(RATES)} and maps["runs"] == {"fifo": 1, "dr": 1}
    assert maps["mean_delay_s"] == {s: {j: pytest.approx(d) for j, d in e.items()} for s, e in expected.items()}
    assert maps["scale_s"] == pytest.approx(list(shared_scale(d for e in expected.values() for d in e.values())))
    assert maps["files"] == {"fifo": "map_fifo.png", "dr": "map_dr.png"}


def test_runs_without_a_junctions_table_are_left_off_the_maps(sweep_dir, tmp_path):
    copy = tmp_path / "sweep"
    shutil.copytree(sweep_dir, copy)
    index = pd.read_csv(copy / "runs" / "index.csv")
    dr_high = index[(index["strategy"] == "dr") & (index["demand.rate"] == max(RATES))]["folder"].iloc[0]
    path = copy / dr_high / "summary.json"
    path.write_text(json.dumps({k: v for k, v in json.loads(path.read_text()).items() if k != "junctions"}))
    maps = sweep_maps(copy)
    assert list(maps.delays) == ["fifo"] and maps.demand_level == max(RATES)
    assert sweep_maps(tmp_path) is None  # not a sweep
