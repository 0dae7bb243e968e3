"""`cavsumo reproduce`: every sweep of the paper's study, then the report.

The sweep files live in the repository's `scenarios/paper/` (one per experiment);
each runs into `OUT/<name>/` and the report into `OUT/report/` (or `--report DIR`).
Resumable like any sweep: rerunning continues where it stopped.
"""

from __future__ import annotations

import time
from pathlib import Path

from cavsumo.errors import CavsumoError
from cavsumo.experiments.report import build_report
from cavsumo.experiments.sweep import load_sweep, run_sweep

PAPER_SWEEPS = ("table1", "table2", "ew_short", "table3", "computation_time", "fairness", "dr_alpha", "mcts_beta", "trajectories")


def default_scenarios() -> Path:
    return Path(__file__).resolve().parents[2] / "scenarios" / "paper"


def reproduce(*, out: Path, workers: int = 2, seeds: tuple[int, ...] | None = None, duration_s: float | None = None,
              only: tuple[str, ...] | None = None, scenarios: Path | None = None, report: Path | None = None,
              executor: str = "local", address: str | None = None, progress: bool = True) -> dict:
    """Run the paper's sweeps and build the report; returns the wall time per sweep."""
    scenarios = Path(scenarios) if scenarios else default_scenarios()
    names = only or PAPER_SWEEPS
    unknown = [n for n in names if n not in PAPER_SWEEPS]
    if unknown:
        raise CavsumoError(f"unknown experiment {unknown[0]!r} (known: {', '.join(PAPER_SWEEPS)})")
    files = {n: scenarios / f"{n}.toml" for n in names}
    for n, f in files.items():
        if not f.exists():
            raise CavsumoError(f"sweep file {f} not found (use --scenarios DIR)")
    # validate everything before running anything
    plans = {n: load_sweep(f, seeds=seeds if n != "trajectories" else None, duration_s=duration_s) for n, f in files.items()}
    times: dict[str, float] = {}
    for n, runs in plans.items():
        t0 = time.perf_counter()
        print(f"== {n}: {len(runs)} runs", flush=True)
        run_sweep(runs, out_dir=Path(out) / n, workers=workers, executor=executor, address=address, progress=progress)
        times[n] = time.perf_counter() - t0
    t0 = time.perf_counter()
    build_report(Path(out), Path(report) if report else Path(out) / "report")
    times["report"] = time.perf_counter() - t0
    times["total"] = sum(times.values())
    for n, s in times.items():
        print(f"{n:>18}: {s:8.1f} s")
    return times
