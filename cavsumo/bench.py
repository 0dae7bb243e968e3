"""Benchmarks (not timed tests): figures are printed and can be written as CSV.

`overhead`: the same net and Poisson demand simulated by bare SUMO (libsumo stepping,
SUMO's own car following) and by cavsumo (FIFO + analytic controller); the ratio of
wall times is what cavsumo costs on top of SUMO. Both run in this process, one after
the other, alternating, and the median of `repeat` runs is reported.
"""

from __future__ import annotations

import csv
import statistics
import tempfile
import time
from pathlib import Path

from cavsumo.config import DemandConfig, RunConfig, Scenario


def _bare_sumo(net: Path, routes: Path, out_dir: Path, scenario: Scenario) -> float:
    from cavsumo.sim import sumo

    n_steps = int(round(scenario.run.duration_s / scenario.run.step_s))
    t0 = time.perf_counter()
    sumo.start(net=net, routes=routes, out_dir=out_dir, step_s=scenario.run.step_s, seed=scenario.run.seed, duration_s=scenario.run.duration_s,
               extra=("--no-warnings", "true"))
    try:
        for _ in range(n_steps):
            sumo.step()
    finally:
        sumo.close()
    return time.perf_counter() - t0


def overhead(*, rate: float = 450.0, duration_s: float = 1200.0, repeat: int = 3, out: Path | None = None) -> dict:
    """Wall time of bare SUMO vs cavsumo FIFO + analytic on identical demand."""
    from cavsumo.run import run_scenario

    sc = Scenario(run=RunConfig(duration_s=duration_s, seed=1), demand=DemandConfig(rates_veh_h=(rate,) * 4))
    bare, full, loop = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for k in range(repeat):
            res = run_scenario(sc, out_dir=tmp / f"cav{k}")
            full.append(res.summary["wall_s"])
            loop.append(res.summary["loop_wall_s"])
            bare_dir = tmp / f"bare{k}"
            bare_dir.mkdir()
            bare.append(_bare_sumo(res.out_dir / "net.xml", res.out_dir / "routes.rou.xml", bare_dir, sc))
    fig = {
        "rate_veh_h": rate,
        "duration_s": duration_s,
        "bare_sumo_s": statistics.median(bare),
        "cavsumo_loop_s": statistics.median(loop),
        "cavsumo_total_s": statistics.median(full),
    }
    fig["ratio_loop"] = fig["cavsumo_loop_s"] / fig["bare_sumo_s"]
    fig["ratio_total"] = fig["cavsumo_total_s"] / fig["bare_sumo_s"]
    for key, value in fig.items():
        print(f"{key:>16}: {value:.3f}" if isinstance(value, float) else f"{key:>16}: {value}")
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(out, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(fig))
            writer.writeheader()
            writer.writerow(fig)
    return fig
