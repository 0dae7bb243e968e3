"""The worked plug-in example, examples/longest-queue-strategy, as a researcher uses it: pip
installs the distribution (into a temporary target directory, so the rest of the suite never
sees it) and every process finds the strategy by its entry-point name `longest-queue`, on
PYTHONPATH: `cavsumo run`, `cavsumo strategies`, a 2-worker sweep, the same sweep on a Dask
LocalCluster, and the example's own tests. (tests/test_plugins.py covers `module:Class` names,
a hand-made .dist-info and broken plug-ins.)"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from cavsumo.strategies import STRATEGIES

pytestmark = pytest.mark.sumo

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "longest-queue-strategy"
NAME = "longest-queue"
ORIGIN = "entry point cavsumo.strategies:longest-queue = longest_queue:LongestQueueFirst (cavsumo-longest-queue 0.1.0)"


def builds_wheels_offline() -> bool:
    """Whether this environment's setuptools can build a wheel: by itself from 70.1 on, before
    only with the `wheel` package."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        major, minor = (int(x) for x in version("setuptools").split(".")[:2])
    except (PackageNotFoundError, ValueError):
        return False
    if (major, minor) >= (70, 1):
        return True
    try:
        version("wheel")
    except PackageNotFoundError:
        return False
    return True


def pip_install(src: Path, target: Path) -> None:
    """`pip install --target`, offline where it can be: without build isolation the build uses
    this environment's setuptools; where that cannot build wheels, pip builds in an isolated
    environment with setuptools from the package index instead."""
    base = [sys.executable, "-m", "pip", "install", "--no-deps", "--disable-pip-version-check", "--target"]
    offline = None
    if builds_wheels_offline():
        offline = subprocess.run(
            [*base, str(target), "--no-build-isolation", "--no-index", str(src)], capture_output=True, text=True
        )
        if offline.returncode == 0:
            return
        shutil.rmtree(target, ignore_errors=True)
    isolated = subprocess.run([*base, str(target), str(src)], capture_output=True, text=True)
    assert isolated.returncode == 0, (
        "pip could not install the example"
        + (f"\n--- without build isolation:\n{offline.stderr[-2000:]}" if offline is not None else "")
        + f"\n--- with build isolation:\n{isolated.stderr[-2000:]}"
    )


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict[str, str]:
    """The environment of a process that sees the installed example (and nothing else new)."""
    base = tmp_path_factory.mktemp("example-package")
    src = base / "src"  # build from a copy: the build leaves build/ and *.egg-info beside the sources
    shutil.copytree(
        EXAMPLE,
        src,
        ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__", ".pytest_cache", ".benchmarks"),
    )
    target = base / "site"
    pip_install(src, target)
    assert (target / "longest_queue" / "strategy.py").exists()
    assert (target / "cavsumo_longest_queue-0.1.0.dist-info" / "entry_points.txt").exists()
    path = os.pathsep.join(filter(None, [str(target), os.environ.get("PYTHONPATH", "")]))
    return {**os.environ, "PYTHONPATH": path, "PYTHONDONTWRITEBYTECODE": "1"}


def cavsumo(env: dict[str, str], *args: str, cwd: Path) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, "-m", "cavsumo", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 0, f"cavsumo {' '.join(args)} exited {proc.returncode}:\n{proc.stderr[-3000:]}"
    return proc


def test_cavsumo_strategies_lists_it_with_its_entry_point(env, tmp_path):
    listing = cavsumo(env, "strategies", cwd=tmp_path).stdout
    assert f"{NAME}: Time-driven: the lane with the most free CAVs crosses first, every period.  [{ORIGIN}]" in listing
    assert "    period_s = 2.0  replanning period (s)" in listing
    assert "    queue_m = 0.0  count only the free CAVs this close to the stop line (m)" in listing


def test_cavsumo_run_runs_it_by_its_short_name(env, tmp_path):
    out = tmp_path / "run"
    cavsumo(
        env,
        *("run", "--strategy", NAME, "--param", "period_s=1.5", "--param", "queue_m=60"),
        *("--duration", "120", "--out", str(out)),
        cwd=tmp_path,
    )
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["strategy"] == NAME and summary["status"] == "complete"
    assert summary["vehicles_crossed"] > 0 and summary["collisions"] == 0
    assert summary["decisions"] > 0 and summary["infeasible_plans"] == 0
    config = (out / "config.toml").read_text(encoding="utf-8")
    assert f'[strategy]\nname = "{NAME}"\nperiod_s = 1.5\nqueue_m = 60\n' in config


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_a_sweep_runs_it_in_every_worker(env, tmp_path, executor):
    """Local workers and Dask workers are processes started with this environment: PYTHONPATH
    reaches each run's `python -m cavsumo run`."""
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        textwrap.dedent(f"""
            [run]
            duration_s = 120.0
            [sweep]
            seeds = [1]
            [sweep.grid]
            strategy = ["fifo", "{NAME}"]
        """),
        encoding="utf-8",
    )
    out = tmp_path / "out"
    cavsumo(
        env,
        "sweep",
        str(spec),
        "--out",
        str(out),
        "--workers",
        "2",
        "--executor",
        executor,
        "--no-progress",
        cwd=tmp_path,
    )
    results = pd.read_csv(out / "results.csv")
    assert sorted(results["strategy"]) == ["fifo", NAME]
    assert (results["status"] == "complete").all(), results[["strategy", "status", "error"]]
    assert (results["collisions"] == 0).all() and (results["vehicles_crossed"] > 0).all()


def test_the_examples_own_tests_pass_against_the_installed_package(env, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs", str(EXAMPLE / "tests")],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,  # not the example directory: `longest_queue` is imported from the installed copy
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout and "skipped" not in proc.stdout, proc.stdout[-1000:]  # the entry point too


def test_the_rest_of_the_suite_does_not_see_it(tmp_path):
    assert NAME not in STRATEGIES.names()
    proc = subprocess.run(
        [sys.executable, "-c", "from cavsumo.strategies import STRATEGIES; print(STRATEGIES.names())"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "fifo" in proc.stdout and NAME not in proc.stdout
