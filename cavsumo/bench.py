"""Benchmarks (not timed tests): figures are printed and can be written as CSV.

`overhead`: the same net and Poisson demand simulated by bare SUMO (libsumo stepping,
SUMO's own drivers) and by cavsumo (FIFO + analytic controller); the ratio of wall
times is what cavsumo costs on top of SUMO. Two bare baselines: SUMO's drivers obeying
the right_before_left junction (they yield and queue, so SUMO moves more vehicles per
step), and the same drivers ignoring junction foes (free flow, the vehicle count
cavsumo sees). All runs are in this process, alternating; medians of `repeat` runs.
"""

from __future__ import annotations

import csv
import statistics
import tempfile
import time
from pathlib import Path

from cavsumo.config import DemandConfig, RunConfig, Scenario


def _free_flow_routes(routes: Path, out: Path) -> Path:
    """The same route file with SUMO's drivers told to ignore junction foes."""
    text = routes.read_text(encoding="utf-8")
    out.write_text(text.replace('<vType id="cav"', '<vType id="cav" jmIgnoreFoeProb="1" jmIgnoreJunctionFoeProb="1"', 1), encoding="utf-8")
    return out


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
    bare, free, full, loop = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for k in range(repeat):
            res = run_scenario(sc, out_dir=tmp / f"cav{k}")
            full.append(res.summary["wall_s"])
            loop.append(res.summary["loop_wall_s"])
            bare_dir = tmp / f"bare{k}"
            bare_dir.mkdir()
            bare.append(_bare_sumo(res.out_dir / "net.xml", res.out_dir / "routes.rou.xml", bare_dir, sc))
            free_routes = _free_flow_routes(res.out_dir / "routes.rou.xml", bare_dir / "free.rou.xml")
            free.append(_bare_sumo(res.out_dir / "net.xml", free_routes, bare_dir, sc))
    fig = {
        "rate_veh_h": float(rate),
        "duration_s": float(duration_s),
        "bare_sumo_s": statistics.median(bare),
        "bare_sumo_free_flow_s": statistics.median(free),
        "cavsumo_loop_s": statistics.median(loop),
        "cavsumo_total_s": statistics.median(full),
    }
    fig["ratio_loop"] = fig["cavsumo_loop_s"] / fig["bare_sumo_s"]
    fig["ratio_total"] = fig["cavsumo_total_s"] / fig["bare_sumo_s"]
    fig["ratio_loop_vs_free_flow"] = fig["cavsumo_loop_s"] / fig["bare_sumo_free_flow_s"]
    fig["ratio_total_vs_free_flow"] = fig["cavsumo_total_s"] / fig["bare_sumo_free_flow_s"]
    for key, value in fig.items():
        print(f"{key:>24}: {value:.3f}")
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(out, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(fig))
            writer.writeheader()
            writer.writerow(fig)
    return fig
