"""Strategies from outside the package: `package.module:ClassName` and entry points, in
process, through the CLI, in a 2-worker sweep and on a Dask LocalCluster; broken plug-ins
are one-line errors naming them."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from cavsumo.cli import main
from cavsumo.errors import ConfigError
from cavsumo.scheduling.schedule import violations
from cavsumo.strategies import STRATEGIES
from tests.helpers import contract_snapshot

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = "tests.plugin_example:LongestQueueFirst"


def test_a_class_named_by_module_path_is_a_strategy_with_its_parameters():
    strat = STRATEGIES.create(PLUGIN, {"period_s": 3.0}, seed=1)
    assert strat.period_s == 3.0
    assert [p.name for p in STRATEGIES.parameters(PLUGIN)] == ["period_s"]
    assert STRATEGIES.origin(PLUGIN) == PLUGIN
    for case in range(20):
        snap = contract_snapshot(random.Random(case), 12)
        plan = strat.plan(snap)
        assert violations(snap.problem, plan.order, plan.arrivals) == []


@pytest.mark.parametrize(
    "name, message",
    [
        ("no_such_package.module:Thing", "cannot be loaded: ModuleNotFoundError"),
        ("tests.plugin_example:Missing", "cannot be loaded: AttributeError"),
        ("tests.plugin_example:NotAStrategy", "is not a Strategy subclass"),
        (
            "tests.plugin_example:PositionalStrategy",
            "constructor parameter 'period_s' must be a keyword with a default",
        ),
    ],
)
def test_a_broken_plug_in_is_one_line_naming_it(name, message):
    with pytest.raises(ConfigError, match=message) as info:
        STRATEGIES.get(name)
    assert name in str(info.value) and "\n" not in str(info.value)


def env_with_root() -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH", "")]))}


@pytest.mark.sumo
def test_cli_runs_an_external_strategy_and_refuses_a_broken_one(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "cavsumo",
            "run",
            "--strategy",
            PLUGIN,
            "--param",
            "period_s=1.5",
            "--duration",
            "120",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        env=env_with_root(),
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["strategy"] == PLUGIN and summary["collisions"] == 0 and summary["vehicles_crossed"] > 0
    assert 'name = "tests.plugin_example:LongestQueueFirst"' in (out / "config.toml").read_text()
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "cavsumo",
            "run",
            "--strategy",
            "tests.plugin_example:NotAStrategy",
            "--out",
            str(tmp_path / "bad"),
        ],
        capture_output=True,
        text=True,
        env=env_with_root(),
    )
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "is not a Strategy subclass" in bad.stderr
    assert not (tmp_path / "bad").exists()


@pytest.mark.sumo
@pytest.mark.parametrize("executor", ["local", "dask"])
def test_a_sweep_runs_an_external_strategy_in_every_worker(tmp_path, monkeypatch, executor):
    monkeypatch.setenv("PYTHONPATH", env_with_root()["PYTHONPATH"])  # worker processes inherit it
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        textwrap.dedent(f"""
        [run]
        duration_s = 60.0
        [sweep]
        seeds = [1, 2]
        [sweep.grid]
        strategy = ["fifo", "{PLUGIN}"]
    """),
        encoding="utf-8",
    )
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--workers", "2", "--executor", executor, "--no-progress"]) == 0
    results = pd.read_csv(out / "results.csv")
    assert len(results) == 4 and (results["status"] == "complete").all()
    assert set(results["strategy"]) == {"fifo", PLUGIN}
    assert (results["collisions"] == 0).all()


def test_an_installed_entry_point_is_found_listed_and_run(tmp_path, monkeypatch, capsys):
    """A distribution on sys.path declaring `cavsumo.strategies` (as `pip install` leaves it)."""
    dist = tmp_path / "longest_queue-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: longest-queue\nVersion: 0.1\n", encoding="utf-8")
    (dist / "entry_points.txt").write_text(
        "[cavsumo.strategies]\nlongest-queue = lq_plugin:LongestQueue\n", encoding="utf-8"
    )
    (tmp_path / "lq_plugin.py").write_text(
        "from tests.plugin_example import LongestQueueFirst\n\n\nclass LongestQueue(LongestQueueFirst):\n"
        '    """The example strategy, installed as a distribution."""\n',
        encoding="utf-8",
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(STRATEGIES, "_entry_points", None)  # discover again with the new path
    try:
        assert "longest-queue" in STRATEGIES.names()
        assert "longest-queue 0.1" in STRATEGIES.origin("longest-queue")
        snap = contract_snapshot(random.Random(3), 10)
        plan = STRATEGIES.create("longest-queue", {}, seed=1).plan(snap)
        assert violations(snap.problem, plan.order, plan.arrivals) == []
        assert main(["strategies"]) == 0
        listing = capsys.readouterr().out
        assert (
            "longest-queue: The example strategy, installed as a distribution.  [entry point cavsumo.strategies:"
            in listing
        )
        assert "    period_s = 2.0  replanning period (s)" in listing
    finally:
        STRATEGIES._items.pop("longest-queue", None)
        STRATEGIES._origin.pop("longest-queue", None)
        STRATEGIES._entry_points = None


def test_an_unknown_name_says_how_to_name_an_external_class():
    with pytest.raises(ConfigError, match=r"or name a class as package.module:ClassName"):
        STRATEGIES.get("nope")


def test_the_external_example_meets_the_contract():
    from cavsumo.testing import check_strategy

    check_strategy(PLUGIN)
    check_strategy(PLUGIN, params={"period_s": 0.5}, cases=10)
