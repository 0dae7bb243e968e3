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
from cavsumo.errors import CavsumoError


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
    return _emit(fig, out)


def machine_info() -> str:
    """One line naming the machine a benchmark ran on (figures only compare within one machine)."""
    import os
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:
        pass
    import numpy

    from cavsumo.sim import sumo

    return (f"machine: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {numpy.__version__}, "
            f"SUMO {sumo.version()}")


def _emit(fig: dict, out: Path | None) -> dict:
    """Print a benchmark's figures, one per line, and write them as a one-row CSV."""
    width = max(len(k) for k in fig)
    for key, value in fig.items():
        print(f"{key:>{width}}: {value:.3f}")
    _write_rows([fig], out)
    return fig


def _bench_model(scenario: Scenario):
    from cavsumo.network.build import build_cross
    from cavsumo.network.model import load_intersection

    with tempfile.TemporaryDirectory() as tmp:
        return load_intersection(build_cross(lengths=scenario.network.lengths_m, out_dir=Path(tmp)))


def _natural(strategy) -> str:
    """Event-driven strategies are timed on an arrival, time-driven ones on a replanning instant."""
    return "arrival" if strategy.period_s is None else "period"


BENCH_STRATEGIES = ("fifo", "modified-fifo", "dr", "mcts", "exact")


def strategies(*, sizes: tuple[int, ...] = (5, 10, 15, 20, 25, 30, 35, 40), samples: int = 10, seed: int = 1,
               names: tuple[str, ...] = BENCH_STRATEGIES, exact_budget_ms: float = 100.0, out: Path | None = None,
               plot: Path | None = None) -> list[dict]:
    """Decision time and sequences evaluated per strategy vs number of CAVs (the paper's Fig. 6)."""
    import dataclasses

    import numpy as np

    from cavsumo.experiments.snapshots import draw_snapshot
    from cavsumo.strategies import STRATEGIES

    sc = Scenario()
    model = _bench_model(sc)
    rng = np.random.default_rng(seed)
    rows = []
    for n in sizes:
        snaps = [draw_snapshot(rng=rng, n=n, model=model, scenario=sc) for _ in range(samples)]
        for name in names:
            params = {"budget_ms": exact_budget_ms} if name == "exact" else {}
            walls, seqs = [], []
            for k, snap in enumerate(snaps):
                strat = STRATEGIES.create(name, params, seed=seed + k)
                snap = dataclasses.replace(snap, reason=_natural(strat))
                t0 = time.perf_counter()
                plan = strat.plan(snap)
                walls.append((time.perf_counter() - t0) * 1000.0)
                seqs.append(plan.sequences_evaluated)
            rows.append({"strategy": name, "n_vehicles": n, "wall_ms_mean": float(np.mean(walls)),
                         "wall_ms_max": float(np.max(walls)), "sequences_mean": float(np.mean(seqs))})
            print(f"{name:>14} n={n:>2}  wall_ms mean {rows[-1]['wall_ms_mean']:9.3f}  max {rows[-1]['wall_ms_max']:9.3f}  "
                  f"sequences {rows[-1]['sequences_mean']:9.1f}", flush=True)
    _write_rows(rows, out)
    if plot:
        _plot_strategies(rows, plot)
    return rows


def _write_rows(rows: list[dict], out: Path | None) -> None:
    if not out or not rows:
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _plot_strategies(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for name in dict.fromkeys(r["strategy"] for r in rows):
        rs = [r for r in rows if r["strategy"] == name]
        ax1.plot([r["n_vehicles"] for r in rs], [r["wall_ms_mean"] for r in rs], marker="o", label=name)
        ax2.plot([r["n_vehicles"] for r in rs], [r["sequences_mean"] for r in rs], marker="o", label=name)
    ax1.set(xlabel="CAVs in the control zone", ylabel="decision time (ms)", yscale="log", title="(a) computation time")
    ax2.set(xlabel="CAVs in the control zone", ylabel="complete sequences evaluated", yscale="log", title="(b) sequences considered")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def optimality(*, count: int = 200, sizes: tuple[int, int] = (4, 12), seed: int = 1, milp_max_n: int = 8,
               names: tuple[str, ...] = ("fifo", "modified-fifo", "dr", "mcts"), out: Path | None = None) -> dict:
    """Gap of each strategy's objective to the exact optimum on random snapshots, and the
    exact search checked against the HiGHS MILP of the paper's eq. (1) for small n."""
    import dataclasses

    import numpy as np

    from cavsumo.experiments.snapshots import draw_snapshot
    from cavsumo.scheduling.milp import solve_milp
    from cavsumo.strategies import STRATEGIES
    from cavsumo.strategies.base import append_new, fixed_prefix, free_lanes

    sc = Scenario()
    model = _bench_model(sc)
    rng = np.random.default_rng(seed)
    gaps: dict[tuple[str, int], list[float]] = {}
    milp_diff = 0.0
    milp_checked = 0
    dr_worse_than_fifo = 0
    for k in range(count):
        n = int(rng.integers(sizes[0], sizes[1] + 1))
        snap = dataclasses.replace(draw_snapshot(rng=rng, n=n, model=model, scenario=sc), reason="period")
        best = STRATEGIES.create("exact", {}, seed=seed).plan(snap).objective_s
        if n <= milp_max_n:
            j_milp, _ = solve_milp(snap.problem, prefix=fixed_prefix(snap), lanes=free_lanes(snap))
            milp_diff = max(milp_diff, abs(j_milp - best))
            milp_checked += 1
        fifo_j = append_new(dataclasses.replace(snap, reason="arrival")).objective_s
        for name in names:
            strat = STRATEGIES.create(name, {}, seed=seed + k)
            plan = strat.plan(dataclasses.replace(snap, reason=_natural(strat)))
            if name == "dr" and plan.objective_s > fifo_j + 1e-9:
                dr_worse_than_fifo += 1
            gaps.setdefault((name, n), []).append(100.0 * (plan.objective_s - best) / max(best, 1e-9))
    rows = []
    for (name, n), g in sorted(gaps.items()):
        rows.append({"strategy": name, "n_vehicles": n, "samples": len(g), "gap_mean_pct": float(np.mean(g)),
                     "gap_max_pct": float(np.max(g))})
    for name in names:
        g = [x for (nm, _), xs in gaps.items() if nm == name for x in xs]
        rows.append({"strategy": name, "n_vehicles": "all", "samples": len(g), "gap_mean_pct": float(np.mean(g)),
                     "gap_max_pct": float(np.max(g))})
        print(f"{name:>14}  gap mean {rows[-1]['gap_mean_pct']:7.3f} %  max {rows[-1]['gap_max_pct']:7.3f} %  ({len(g)} snapshots)")
    print(f"exact vs HiGHS MILP: max |difference| {milp_diff:.2e} s over {milp_checked} snapshots with n <= {milp_max_n}")
    print(f"DR worse than FIFO on the same insertion: {dr_worse_than_fifo} of {count}")
    _write_rows(rows, out)
    return {"rows": rows, "milp_max_diff_s": milp_diff, "milp_checked": milp_checked, "dr_worse_than_fifo": dr_worse_than_fifo}


def controllers(*, calls: int = 20000, rate: float = 450.0, duration_s: float = 1200.0, repeat: int = 3, out: Path | None = None) -> dict:
    """Controller cost per vehicle per step (micro-benchmark of `command`), and the wall
    time of a whole FIFO run with each controller (medians, measured in this run)."""
    import numpy as np

    from cavsumo.config import VehicleConfig
    from cavsumo.control.analytic import Limits, energy_optimal
    from cavsumo.control.base import CONTROLLERS
    from cavsumo.run import run_scenario

    limits = Limits()
    rng = np.random.default_rng(1)
    cases = []
    for _ in range(200):
        dist = float(rng.uniform(100, 250))
        traj = energy_optimal(t0=0.0, distance=dist, speed=15.0, arrival_time=dist / 15 + float(rng.uniform(0, 8)), final_speed=15.0, limits=limits)
        t = float(rng.uniform(0, traj.end))
        cases.append((t, traj, traj.velocity(t), float(rng.uniform(25, 60)), float(rng.uniform(8, 15))))
    fig: dict = {}
    for name in ("analytic", "cbf-qp"):
        ctrl = CONTROLLERS.create(name, {}, vehicle=VehicleConfig())
        per = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for k in range(calls):
                t, traj, v, gap, vl = cases[k % len(cases)]
                ctrl.command(t=t, dt=0.1, distance=100.0, speed=v, trajectory=traj, leader_gap=gap, leader_speed=vl, limits=limits)
            per.append((time.perf_counter() - t0) / calls * 1e6)
        fig[f"{name}_us_per_call"] = statistics.median(per)
    walls: dict[str, list[float]] = {"analytic": [], "cbf-qp": []}
    sc = Scenario(run=RunConfig(duration_s=duration_s, seed=1), demand=DemandConfig(rates_veh_h=(rate,) * 4))
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeat):
            for name in walls:
                res = run_scenario(sc.replace(controller=name), out_dir=Path(tmp) / f"{name}{k}")
                walls[name].append(res.summary["wall_s"])
    fig["analytic_run_s"] = statistics.median(walls["analytic"])
    fig["cbf_qp_run_s"] = statistics.median(walls["cbf-qp"])
    fig["run_ratio_cbf_over_analytic"] = fig["cbf_qp_run_s"] / fig["analytic_run_s"]
    return _emit(fig, out)


def sweep_speedup(*, runs: int = 8, duration_s: float = 1200.0, rate: float = 450.0, out: Path | None = None) -> dict:
    """Wall time of the same CPU-bound sweep with 1 and with 2 local workers (one run each)."""
    from cavsumo.experiments.sweep import load_sweep, run_sweep

    fig: dict = {"runs": float(runs), "duration_s": duration_s}
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "sweep.toml"
        seeds = ", ".join(str(s) for s in range(1, runs + 1))
        spec.write_text(f"[run]\nduration_s = {duration_s}\n[demand]\nrates_veh_h = [{rate}, {rate}, {rate}, {rate}]\n"
                        f"[sweep]\nseeds = [{seeds}]\n", encoding="utf-8")
        plan = load_sweep(spec)
        for workers in (1, 2):
            t0 = time.perf_counter()
            df = run_sweep(plan, out_dir=Path(tmp) / f"w{workers}", workers=workers, progress=False)
            fig[f"workers_{workers}_s"] = time.perf_counter() - t0
            if not (df["status"] == "complete").all():
                raise CavsumoError(f"benchmark sweep run failed: {df.loc[df['status'] != 'complete', 'error'].iloc[0]}")
    fig["speedup"] = fig["workers_1_s"] / fig["workers_2_s"]
    return _emit(fig, out)
