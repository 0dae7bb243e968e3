"""The Python API for notebooks and scripts: run, sweep and load without the command line, and
the types a plug-in strategy or controller is written against (`from cavsumo.api import Strategy`).

    import cavsumo
    res = cavsumo.run(strategy="dr", demand__rate=450, run__duration_s=600)
    res.summary["mean_delay_s"], res.vehicles.head(), res.plot()
    df = cavsumo.sweep({"run": {"duration_s": 300}, "sweep": {"seeds": [1, 2],
                        "grid": {"strategy": ["fifo", "dr"], "demand.rate": [270, 450]}}})
    again = cavsumo.load(res.out_dir)

Everything runs in this process (SUMO through libsumo); sweeps start one process per run,
as `cavsumo sweep` does (local workers or a Dask cluster).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from cavsumo.config import Scenario, load_scenario
from cavsumo.control.base import CONTROLLERS, Controller
from cavsumo.control.following import LeaderPath
from cavsumo.control.trajectory import Limits, Piece, Trajectory
from cavsumo.errors import CavsumoError, ConfigError, InfeasibleError
from cavsumo.scheduling.schedule import SchedulingProblem, arrival_times, feasible, objective
from cavsumo.strategies.base import (
    STRATEGIES,
    CrossingPlan,
    Strategy,
    ZoneSnapshot,
    ZoneVehicle,
    append_new,
    fixed_prefix,
    free_lanes,
    plan_of,
)

__all__ = [
    # running
    "run", "sweep", "load", "RunResult", "Scenario",  # noqa: F822  (RunResult: module __getattr__)
    # writing a strategy (docs/writing-a-strategy.md)
    "Strategy", "ZoneSnapshot", "ZoneVehicle", "CrossingPlan", "SchedulingProblem", "STRATEGIES",
    "arrival_times", "feasible", "objective", "append_new", "fixed_prefix", "free_lanes", "plan_of",
    # writing a controller (docs/controllers.md)
    "Controller", "CONTROLLERS", "Limits", "Trajectory", "Piece", "LeaderPath", "InfeasibleError",
]  # fmt: skip


def __getattr__(name: str):
    """`RunResult` lives with the run pipeline, which loads libsumo: imported on first use."""
    if name == "RunResult":
        from cavsumo.pipeline import RunResult

        return RunResult
    raise AttributeError(f"module 'cavsumo.api' has no attribute {name!r}")


def _default_dir(kind: str) -> Path:
    return Path("results") / (f"{kind}-" + datetime.now(UTC).strftime("%Y%m%d-%H%M%S-%f"))


def run(
    scenario: Scenario | str | Path | None = None,
    *,
    out_dir: str | Path | None = None,
    overwrite: bool = False,
    **overrides: Any,
):
    """Simulate one scenario (default: the built-in one) and return its `RunResult`.

    `scenario` is a Scenario or a TOML path; `overrides` set single fields as
    `section__field=value` (`demand__rate=450`, `strategy__alpha=0.01`) or whole plug-ins
    (`strategy="mcts"`, `controller="cbf-qp"`). Results go to `out_dir` (default
    results/run-<UTC time>)."""
    from cavsumo.pipeline import run_scenario

    sc = load_scenario(scenario) if isinstance(scenario, (str, Path)) else (scenario or Scenario())
    if overrides:
        sc = sc.replace(**overrides)
    return run_scenario(sc, out_dir=Path(out_dir) if out_dir else _default_dir("run"), overwrite=overwrite)


def sweep(
    spec: str | Path | Mapping[str, Any],
    *,
    out_dir: str | Path | None = None,
    workers: int = 2,
    executor: str = "local",
    address: str | None = None,
    progress: bool = False,
) -> pd.DataFrame:
    """Run a sweep (a sweep file, or the same content as a dict) and return results.csv as a
    DataFrame; runs already complete in `out_dir` are kept (a sweep resumes)."""
    import tomli_w

    from cavsumo.experiments.sweep import load_sweep, run_sweep

    out = Path(out_dir) if out_dir else _default_dir("sweep")
    if isinstance(spec, Mapping):
        out.mkdir(parents=True, exist_ok=True)
        path = out / "sweep.toml"
        try:
            path.write_text(tomli_w.dumps(dict(spec)), encoding="utf-8")
        except TypeError as exc:
            raise ConfigError(f"sweep spec: {exc}") from None
    else:
        path = Path(spec)
    return run_sweep(
        load_sweep(path), out_dir=out, workers=workers, executor=executor, address=address, progress=progress
    )


def load(run_dir: str | Path):
    """A finished run directory read back as a `RunResult` (tables as DataFrames)."""
    from cavsumo.pipeline import RunResult

    path = Path(run_dir)
    if not (path / "summary.json").exists() or not (path / "vehicles.csv").exists():
        raise CavsumoError(f"{path} is not a run directory (no summary.json and vehicles.csv)")
    headways = path / "headways.csv"
    return RunResult(
        path,
        pd.read_csv(path / "vehicles.csv"),
        pd.read_csv(path / "decisions.csv"),
        json.loads((path / "summary.json").read_text(encoding="utf-8")),
        pd.read_csv(headways) if headways.exists() else None,
    )
