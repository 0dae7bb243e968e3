"""Sweeps: expansion, local and Dask execution, failures, resuming after SIGINT and SIGKILL."""

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from cavsumo.checkpoints import ENV as CHECKPOINT_ENV
from cavsumo.cli import main
from cavsumo.config import PluginConfig, Scenario
from cavsumo.errors import ConfigError
from cavsumo.experiments.sweep import TIMING_COLUMNS, SweepRun, load_sweep, run_id, run_sweep
from tests.helpers import wait_for

ROOT = Path(__file__).resolve().parents[1]

SWEEP = """
[sweep]
seeds = [1, 2]
[sweep.grid]
strategy = ["fifo", "dr"]
"demand.rate" = [270, 450]
[run]
duration_s = 60.0
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def deterministic(df):
    return df.drop(columns=[c for c in TIMING_COLUMNS if c in df.columns]).sort_values("run_id").reset_index(drop=True)


def test_expansion_is_grid_times_seeds(tmp_path):
    runs = load_sweep(write(tmp_path, SWEEP))
    assert len(runs) == 8
    values = {r.values for r in runs}
    assert (("demand.rate", 450), ("seed", 2), ("strategy", "dr")) in values
    dr450 = next(r for r in runs if dict(r.values) == {"demand.rate": 450, "seed": 2, "strategy": "dr"})
    assert dr450.scenario.demand.rates_veh_h == (450.0,) * 4
    from cavsumo.strategies.base import STRATEGIES

    params = dr450.scenario.strategy.param_dict()
    assert params == STRATEGIES.defaults("dr") and params["alpha"] == 0.0  # resolved: defaults spelled out
    assert len({r.run_id for r in runs}) == 8
    assert load_sweep(write(tmp_path, SWEEP), seeds=[7])[0].scenario.run.seed == 7


def test_paper_scenarios_expand():
    counts = {
        p.stem: len(load_sweep(p)) for p in sorted((ROOT / "scenarios" / "paper").glob("*.toml")) if p.stem != "profile"
    }
    assert counts["calibration"] == 7 * 4 * 4 * 5  # conflict zone x speed x strategy x rate, one seed
    assert counts["calibration_vmin"] == 5 * 2
    assert counts["table1"] == 5 * 5 * 5 and counts["table3"] == 5 * 4 * 5 and counts["dr_alpha"] == 7 * 5
    assert set(counts) >= {
        "table1",
        "table2",
        "ew_short",
        "table3",
        "computation_time",
        "fairness",
        "dr_alpha",
        "mcts_beta",
    }


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("[run]\nduration_s = 5.0\n", "needs a [sweep] table"),
        ("[sweep]\n[sweep.grid]\nbogus = [1]\n", "unknown key 'bogus'"),
        ('[sweep]\n[sweep.grid]\n"demand.nope" = [1]\n', "unknown key"),
        ('[sweep]\n[sweep.grid]\n"strategy.alpha" = [0.1]\n', "has no parameter 'alpha'"),
        ('[sweep]\n[sweep.grid]\nstrategy = ["nope"]\n', "unknown strategy 'nope'"),
        ('[sweep]\n[sweep.grid]\n"demand.rate" = [-5]\n', "rate must be in [0, 3600]"),
        ("[sweep]\nseeds = []\n", "sweep.seeds"),
        ("[sweep]\n[sweep.grid]\nstrategy = []\n", "non-empty list"),
        ("[sweep]\nseeds = [1, 1]\n", "same run twice"),
    ],
)
def test_bad_sweeps_are_config_errors(tmp_path, text, fragment):
    with pytest.raises(ConfigError) as err:
        load_sweep(write(tmp_path, text))
    assert fragment in str(err.value) and "\n" not in str(err.value)


@pytest.mark.sumo
def test_local_sweep_resumes_and_records_failures(tmp_path):
    runs = load_sweep(write(tmp_path, SWEEP))[:3]
    broken = Scenario().replace(strategy=PluginConfig("not-a-strategy"))
    runs.append(SweepRun(run_id(broken), broken, (("case", "broken"),)))
    df = run_sweep(runs, out_dir=tmp_path / "out", workers=2, progress=False)
    assert len(df) == 4
    assert (df["status"] == "complete").sum() == 3
    bad = df[df["status"] == "failed"].iloc[0]
    assert "unknown strategy 'not-a-strategy'" in bad["error"]
    assert (tmp_path / "out" / "results.csv").exists()
    stamp = {p: p.stat().st_mtime for p in (tmp_path / "out" / "runs").glob("*/summary.json")}
    again = run_sweep(runs, out_dir=tmp_path / "out", workers=2, progress=False)
    assert {p: p.stat().st_mtime for p in (tmp_path / "out" / "runs").glob("*/summary.json")} == stamp
    assert len(again) == 4


@pytest.mark.sumo
def test_dask_local_cluster_gives_the_local_results(tmp_path):
    runs = load_sweep(write(tmp_path, SWEEP))[:4]
    local = run_sweep(runs, out_dir=tmp_path / "local", workers=2, progress=False)
    dask = run_sweep(runs, out_dir=tmp_path / "dask", workers=2, executor="dask", progress=False)
    assert (dask["status"] == "complete").all()
    pd.testing.assert_frame_equal(deterministic(local), deterministic(dask))


KILLED = SWEEP.replace("[270, 450]", "[270]")  # 4 runs: one done, one under way and two pending at the kill


def _sweep_cmd(spec: Path) -> list[str]:
    return [sys.executable, "-m", "cavsumo", "sweep", str(spec), "--workers", "1", "--no-progress"]


def _without_hook() -> dict:
    return {k: v for k, v in os.environ.items() if k != CHECKPOINT_ENV}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """(results.csv of the KILLED sweep run without interruption, a sweep directory in which only
    its first run is done, by a sweep of that run alone: the same run id), shared by both signals."""
    tmp = tmp_path_factory.mktemp("uninterrupted")
    path = write(tmp, KILLED)
    done = subprocess.run(
        _sweep_cmd(path) + ["--out", str(tmp / "ref")], capture_output=True, text=True, env=_without_hook()
    )
    assert done.returncode == 0, done.stderr
    first = write(
        tmp,
        KILLED.replace('strategy = ["fifo", "dr"]', 'strategy = ["fifo"]').replace("seeds = [1, 2]", "seeds = [1]"),
        "first.toml",
    )
    assert [r.run_id for r in load_sweep(first)] == [load_sweep(path)[0].run_id]
    done = subprocess.run(
        _sweep_cmd(first) + ["--out", str(tmp / "first")], capture_output=True, text=True, env=_without_hook()
    )
    assert done.returncode == 0, done.stderr
    return pd.read_csv(tmp / "ref" / "results.csv"), tmp / "first"


@pytest.mark.sumo
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_killed_sweep_resumes_to_the_same_results(tmp_path, sig, uninterrupted):
    """Killed while its first run is done and its next one under way: the rerun skips the done
    run, reruns the rest and ends with an uninterrupted sweep's results. The runs of the killed
    sweep are held at their first crossing by the test hook (cavsumo.checkpoints) until signalled,
    so none can finish before the kill, however slow or fast the machine."""
    path = write(tmp_path, KILLED)
    cmd = _sweep_cmd(path)
    env = _without_hook()
    reference, first_done = uninterrupted
    out = tmp_path / "cut"
    shutil.copytree(first_done, out)  # the first run was finished by an earlier sweep
    proc = subprocess.Popen(
        cmd + ["--out", str(out)],
        env={**env, CHECKPOINT_ENV: "loop"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        wait_for(lambda: any((out / "runs").glob(".*.partial-*")), timeout_s=300, what="the second run under way")
        os.killpg(proc.pid, sig)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    statuses = [json.loads(p.read_text())["status"] for p in (out / "runs").glob("*/summary.json")]
    assert statuses.count("complete") == 1  # the first run only: really cut short
    if sig == signal.SIGINT:
        assert proc.returncode == 130
    resumed = subprocess.run(cmd + ["--out", str(out)], capture_output=True, text=True, env=env)
    assert resumed.returncode == 0, resumed.stderr
    assert not list((out / "runs").glob(".*partial*"))
    pd.testing.assert_frame_equal(deterministic(reference), deterministic(pd.read_csv(out / "results.csv")))


def test_one_sweep_at_a_time_per_directory(tmp_path, capsys):
    """A second sweep into a directory in use is refused (it would delete the first's runs in progress)."""
    from cavsumo.experiments.sweep import _exclusive

    spec = tmp_path / "s.toml"
    spec.write_text("[run]\nduration_s = 30.0\n[sweep]\nseeds = [1]\n", encoding="utf-8")
    out = tmp_path / "sw"
    out.mkdir()
    with _exclusive(out):
        with pytest.raises(ConfigError, match="another sweep .* is running into this directory"):
            run_sweep(load_sweep(spec), out_dir=out, progress=False)
        assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 2
        assert "another sweep" in capsys.readouterr().err
    assert not (out / "results.csv").exists()  # nothing was written by the refused sweeps
