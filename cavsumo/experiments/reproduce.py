"""`cavsumo reproduce`: every sweep of the paper's study, then the report.

The sweep files live in the repository's `scenarios/paper/` (one per experiment);
each runs into `OUT/<name>/` and the report into `OUT/report/` (or `--report DIR`).
Resumable like any sweep: rerunning continues where it stopped.

`profile` lays one set of settings under every sweep: "default" (the tool's defaults),
"paper" (scenarios/paper/profile.toml, fitted on Table I: docs/reproduction.md) or a
profile file. `OUT/study.json` records it, and the report compares the delay it names.
"""

from __future__ import annotations

import time
from pathlib import Path

from cavsumo.errors import EXIT_UNSAFE, CavsumoError
from cavsumo.experiments.paper_values import PAPER_SWEEPS
from cavsumo.experiments.report import build_report
from cavsumo.experiments.study import record_study
from cavsumo.experiments.sweep import DEFAULT_PROFILE, Profile, load_profile, load_sweep, run_sweep


def default_scenarios() -> Path:
    return Path(__file__).resolve().parents[2] / "scenarios" / "paper"


class UnsafeStudy(CavsumoError):
    """SUMO saw collisions somewhere in the study: the reproduction check fails."""

    exit_code = EXIT_UNSAFE


def resolve_profile(profile: str | Path, scenarios: Path) -> Profile:
    """ "default", "paper" (the sweep directory's profile.toml) or a profile file."""
    if str(profile) == "default":
        return DEFAULT_PROFILE
    path = scenarios / "profile.toml" if str(profile) == "paper" else Path(profile)
    if not path.exists():
        raise CavsumoError(f"profile {profile!r}: {path} not found (use default, paper or a profile file)")
    return load_profile(path)


def reproduce(
    *,
    out: Path,
    workers: int = 2,
    seeds: tuple[int, ...] | None = None,
    duration_s: float | None = None,
    only: tuple[str, ...] | None = None,
    scenarios: Path | None = None,
    report: Path | None = None,
    executor: str = "local",
    address: str | None = None,
    progress: bool = True,
    profile: str | Path = "default",
) -> dict:
    """Run the paper's sweeps under one profile and build the report; returns the wall time
    per sweep. Raises UnsafeStudy (exit 3) after the report if any run had a collision."""
    scenarios = Path(scenarios) if scenarios else default_scenarios()
    prof = resolve_profile(profile, scenarios)
    names = only or PAPER_SWEEPS
    unknown = [n for n in names if n not in PAPER_SWEEPS]
    if unknown:
        raise CavsumoError(f"unknown experiment {unknown[0]!r} (known: {', '.join(PAPER_SWEEPS)})")
    files = {n: scenarios / f"{n}.toml" for n in names}
    for _n, f in files.items():
        if not f.exists():
            raise CavsumoError(f"sweep file {f} not found (use --scenarios DIR)")
    # validate everything before running anything
    plans = {
        n: load_sweep(f, seeds=seeds if n != "trajectories" else None, duration_s=duration_s, profile=prof)
        for n, f in files.items()
    }
    record_study(Path(out), prof)
    times: dict[str, float] = {}
    for n, runs in plans.items():
        t0 = time.perf_counter()
        print(f"== {n}: {len(runs)} runs (profile {prof.name})", flush=True)
        run_sweep(runs, out_dir=Path(out) / n, workers=workers, executor=executor, address=address, progress=progress)
        times[n] = time.perf_counter() - t0
    t0 = time.perf_counter()
    conclusions = build_report(Path(out), Path(report) if report else Path(out) / "report")
    times["report"] = time.perf_counter() - t0
    times["total"] = sum(times.values())
    for n, s in times.items():
        print(f"{n:>18}: {s:8.1f} s")
    total = conclusions.get("safety", {}).get("total", {})
    if total.get("collisions", 0):
        raise UnsafeStudy(
            f"the study is not safe: {total['collisions']} SUMO collision(s) "
            f"in {total.get('unsafe_runs', '?')} run(s); see the report's safety table"
        )
    return times
