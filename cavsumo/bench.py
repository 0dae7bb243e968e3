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
    out.write_text(
        text.replace('<vType id="cav"', '<vType id="cav" jmIgnoreFoeProb="1" jmIgnoreJunctionFoeProb="1"', 1),
        encoding="utf-8",
    )
    return out


def _bare_sumo(net: Path, routes: Path, out_dir: Path, scenario: Scenario) -> tuple[float, float]:
    """Bare SUMO on `net` and `routes`: the wall time of the whole run (start, steps, close) and
    of its steps alone."""
    from cavsumo.sim import sumo

    n_steps = int(round(scenario.run.duration_s / scenario.run.step_s))
    t0 = time.perf_counter()
    sumo.start(
        net=net,
        routes=routes,
        out_dir=out_dir,
        step_s=scenario.run.step_s,
        seed=scenario.run.seed,
        duration_s=scenario.run.duration_s,
        extra=("--no-warnings", "true"),
    )
    try:
        s0 = time.perf_counter()
        for _ in range(n_steps):
            sumo.step()
        steps = time.perf_counter() - s0
    finally:
        sumo.close()
    return time.perf_counter() - t0, steps


def _timed_runs(sc: Scenario, repeat: int, *, also=None):
    """`repeat` runs of `sc`, each followed by bare SUMO on its net and routes (and `also`, a
    further timing from the run): the wall times (total, loop, bare, also), the time SUMO's steps
    took (in the run and in bare SUMO), and the last summary."""
    from cavsumo.pipeline import run_scenario

    full, loop, bare, extra, steps, bare_steps = [], [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for k in range(repeat):
            res = run_scenario(sc, out_dir=tmp / f"cav{k}")
            full.append(res.summary["wall_s"])
            loop.append(res.summary["loop_wall_s"])
            steps.append(res.summary["sumo_wall_s"])
            bare_dir = tmp / f"bare{k}"
            bare_dir.mkdir()
            wall, step_s = _bare_sumo(res.out_dir / "net.xml", res.out_dir / "routes.rou.xml", bare_dir, sc)
            bare.append(wall)
            bare_steps.append(step_s)
            if also is not None:
                extra.append(also(res, bare_dir))
    return full, loop, bare, extra, (steps, bare_steps), res.summary


def overhead(*, rate: float = 450.0, duration_s: float = 1200.0, repeat: int = 3, out: Path | None = None) -> dict:
    """Wall time of bare SUMO vs cavsumo FIFO + analytic on identical demand."""

    sc = Scenario(run=RunConfig(duration_s=duration_s, seed=1), demand=DemandConfig(rates_veh_h=(rate,) * 4))

    def free_flow(res, bare_dir: Path) -> float:
        free_routes = _free_flow_routes(res.out_dir / "routes.rou.xml", bare_dir / "free.rou.xml")
        return _bare_sumo(res.out_dir / "net.xml", free_routes, bare_dir, sc)[0]

    full, loop, bare, free, _, _ = _timed_runs(sc, repeat, also=free_flow)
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


def network_scenario(*, net: Path, strategy: str, rate: float, duration_s: float) -> Scenario:
    """The network benchmark's run: every junction of `net` under `strategy`, `rate` veh/h per
    fringe origin, seed 1 (also `network_demand`'s, for benchmarks/)."""
    from cavsumo.config import NetworkConfig, PluginConfig

    sc = Scenario(run=RunConfig(duration_s=duration_s, seed=1), network=NetworkConfig(net=str(net), junctions=("all",)))
    return sc.replace(strategy=PluginConfig(strategy), demand__rate=rate)


def network_demand(out_dir: Path, duration_s: float) -> tuple[Path, Path, float]:
    """The network benchmark's signal-free grid6 and its routes, written by a cavsumo run of it in
    `out_dir/run`, and the step length (benchmarks/ that simulate the same demand in bare SUMO)."""
    from cavsumo.config import sumo_net
    from cavsumo.pipeline import run_scenario

    sc = network_scenario(net=sumo_net("grid6"), strategy="dr", rate=300.0, duration_s=duration_s)
    res = run_scenario(sc, out_dir=out_dir / "run")
    return res.out_dir / "net.xml", res.out_dir / "routes.rou.xml", sc.run.step_s


def network(
    *,
    net: Path | None = None,
    strategy: str = "dr",
    rate: float = 300.0,
    duration_s: float = 1200.0,
    repeat: int = 1,
    out: Path | None = None,
) -> dict:
    """Wall time of a network run with every junction controlled vs bare SUMO on the same
    signal-free network and routes (right-before-left junctions, no control).

    The medians are over `repeat` runs in this process; the first run also loads the compiled
    kernels and builds the signal-free net (later runs copy it: cavsumo.network.osm.signal_free),
    so its total is reported on its own as `cavsumo_first_total_s`."""
    from cavsumo.config import sumo_net

    net = Path(net) if net else sumo_net("grid6")
    sc = network_scenario(net=net, strategy=strategy, rate=rate, duration_s=duration_s)
    full, loop, bare, _, (steps, bare_steps), summary = _timed_runs(sc, repeat)
    fig = {
        "network": net.name,
        "strategy": strategy,
        "junctions": summary["junctions_controlled"],
        "vehicles": summary["vehicles_departed"],
        "rate_veh_h": float(rate),
        "duration_s": float(duration_s),
        "bare_sumo_s": statistics.median(bare),
        "cavsumo_loop_s": statistics.median(loop),
        "cavsumo_total_s": statistics.median(full),
        "cavsumo_first_total_s": full[0],
        # where the loop's time goes: SUMO's own steps, and everything between them
        "bare_sumo_steps_s": statistics.median(bare_steps),
        "cavsumo_sumo_steps_s": statistics.median(steps),
        "cavsumo_between_steps_s": statistics.median(lp - st for lp, st in zip(loop, steps)),
    }
    fig["ratio_loop"] = fig["cavsumo_loop_s"] / fig["bare_sumo_s"]
    fig["ratio_total"] = fig["cavsumo_total_s"] / fig["bare_sumo_s"]
    fig["ratio_first_total"] = fig["cavsumo_first_total_s"] / fig["bare_sumo_s"]
    fig["ratio_sumo_steps"] = fig["cavsumo_sumo_steps_s"] / fig["bare_sumo_steps_s"]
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
    import numba
    import numpy

    from cavsumo.sim import sumo

    return (
        f"machine: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {numpy.__version__}, "
        f"numba {numba.__version__}, SUMO {sumo.version()} (tools {sumo.tools_version()})"
    )


def _emit(fig: dict, out: Path | None) -> dict:
    """Print a benchmark's figures, one per line, and write them as a one-row CSV."""
    print(machine_info())
    width = max(len(k) for k in fig)
    for key, value in fig.items():
        print(f"{key:>{width}}: {value:.3f}" if isinstance(value, float) else f"{key:>{width}}: {value}")
    _write_rows([fig], out)
    return fig


def _bench_model(scenario: Scenario):
    from cavsumo.network.build import build_cross
    from cavsumo.network.reader import load_intersection

    with tempfile.TemporaryDirectory() as tmp:
        return load_intersection(build_cross(lengths=scenario.network.lengths_m, out_dir=Path(tmp)))


def _natural(strategy) -> str:
    """Event-driven strategies are timed on an arrival, time-driven ones on a replanning instant."""
    return "arrival" if strategy.period_s is None else "period"


BENCH_STRATEGIES = ("fifo", "modified-fifo", "dr", "dr[python]", "mcts", "mcts[python]", "exact", "exact[python]")


def parse_variant(label: str) -> tuple[str, dict]:
    """`name` or `name[kernel]` -> (registered name, parameters): the benchmark's row labels."""
    if label.endswith("]") and "[" in label:
        name, kernel = label[:-1].split("[", 1)
        return name, {"kernel": kernel}
    return label, {}


def strategies(
    *,
    sizes: tuple[int, ...] = (5, 10, 15, 20, 25, 30, 35, 40),
    samples: int = 10,
    seed: int = 1,
    names: tuple[str, ...] = BENCH_STRATEGIES,
    exact_budget_ms: float = 100.0,
    out: Path | None = None,
    plot: Path | None = None,
) -> list[dict]:
    """Decision time and sequences evaluated per strategy vs number of CAVs (the paper's Fig. 6).

    Both kernels of a strategy that has them are measured in this one run (`mcts` is the
    compiled default, `mcts[python]` the reference), on the same snapshots, alternating."""
    import dataclasses

    import numpy as np

    from cavsumo.experiments.snapshots import draw_snapshot
    from cavsumo.scheduling.compiled import warmup_seconds
    from cavsumo.strategies import STRATEGIES

    print(machine_info(), flush=True)
    sc = Scenario()
    model = _bench_model(sc)
    rng = np.random.default_rng(seed)
    variants = {label: parse_variant(label) for label in names}
    for _label, (name, params) in variants.items():  # compile (or load) every kernel before timing
        STRATEGIES.create(name, params | ({"budget_ms": exact_budget_ms} if name == "exact" else {}), seed=seed)
    warm = warmup_seconds()
    if warm:
        print(
            "kernel warm-up (once per process, at strategy creation): "
            + ", ".join(f"{k} {v:.2f} s" for k, v in sorted(warm.items())),
            flush=True,
        )
    rows = []
    for n in sizes:
        snaps = [draw_snapshot(rng=rng, n=n, model=model, scenario=sc) for _ in range(samples)]
        for label, (name, params) in variants.items():
            if name == "exact":
                params = params | {"budget_ms": exact_budget_ms}
            walls, seqs = [], []
            for k, snap in enumerate(snaps):
                strat = STRATEGIES.create(name, params, seed=seed + k)
                snap = dataclasses.replace(snap, reason=_natural(strat))
                t0 = time.perf_counter()
                plan = strat.plan(snap)
                walls.append((time.perf_counter() - t0) * 1000.0)
                seqs.append(plan.sequences_evaluated)
            rows.append(
                {
                    "strategy": label,
                    "n_vehicles": n,
                    "wall_ms_mean": float(np.mean(walls)),
                    "wall_ms_max": float(np.max(walls)),
                    "sequences_mean": float(np.mean(seqs)),
                }
            )
            print(
                f"{label:>14} n={n:>2}  wall_ms mean {rows[-1]['wall_ms_mean']:9.3f}  "
                f"max {rows[-1]['wall_ms_max']:9.3f}  sequences {rows[-1]['sequences_mean']:10.1f}",
                flush=True,
            )
    for name in dict.fromkeys(name for name, _ in variants.values()):
        fast = {r["n_vehicles"]: r for r in rows if r["strategy"] == name}
        slow = {r["n_vehicles"]: r for r in rows if r["strategy"] == f"{name}[python]"}
        for n in sorted(set(fast) & set(slow)):
            if name == "mcts":
                ratio = fast[n]["sequences_mean"] / max(slow[n]["sequences_mean"], 1.0)
                print(f"mcts n={n:>2}: compiled / python sequences in the same budget = {ratio:.1f}")
            else:
                ratio = slow[n]["wall_ms_mean"] / max(fast[n]["wall_ms_mean"], 1e-9)
                print(f"{name} n={n:>2}: python / compiled decision time = {ratio:.1f}")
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
    ax2.set(
        xlabel="CAVs in the control zone",
        ylabel="complete sequences evaluated",
        yscale="log",
        title="(b) sequences considered",
    )
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _gaps_on(
    snap, names: tuple[str, ...], seed: int, best: float, bound: float
) -> dict[str, tuple[float, float, float]]:
    """Each strategy's (objective, % gap to the best known sequence, % gap to the lower bound)."""
    import dataclasses

    from cavsumo.strategies import STRATEGIES

    out = {}
    for label in names:
        name, params = parse_variant(label)
        strat = STRATEGIES.create(name, params, seed=seed)
        j = strat.plan(dataclasses.replace(snap, reason=_natural(strat))).objective_s
        out[label] = (j, 100.0 * (j - best) / max(best, 1e-9), 100.0 * (j - bound) / max(bound, 1e-9))
    return out


def optimality(
    *,
    count: int = 200,
    size_range: tuple[int, int] = (4, 12),
    sizes: tuple[int, ...] = (),
    samples: int = 10,
    exact_budget_s: float = 10.0,
    seed: int = 1,
    milp_max_n: int = 8,
    names: tuple[str, ...] = ("fifo", "modified-fifo", "dr", "mcts"),
    out: Path | None = None,
) -> dict:
    """Gap of each strategy's objective to the exact search on random snapshots (MCTS at its
    default 100 ms), and how fast `exact` proves the optimum.

    Without `sizes`: `count` snapshots with n drawn in `size_range`, and the exact search
    checked against the HiGHS MILP of the paper's eq. (1) for n <= milp_max_n. With
    `sizes`: `samples` snapshots per size; the reference is the best sequence `exact`
    finds within `exact_budget_s` (its optimum when proven), the gap is also given to its
    lower bound, and the share of snapshots proven optimal within 100 ms and within the
    budget is reported (one search gives both: the search order does not depend on the
    budget)."""
    import dataclasses

    import numpy as np

    from cavsumo.experiments.snapshots import draw_snapshot
    from cavsumo.scheduling.milp import solve_milp
    from cavsumo.strategies.base import append_new, fixed_prefix, free_lanes
    from cavsumo.strategies.exact import prove

    print(machine_info(), flush=True)
    sc = Scenario()
    model = _bench_model(sc)
    rng = np.random.default_rng(seed)
    plan_sizes = (
        list(sizes) * samples if sizes else [int(rng.integers(size_range[0], size_range[1] + 1)) for _ in range(count)]
    )
    if sizes:
        plan_sizes.sort(key=list(sizes).index)
    gaps: dict[tuple[str, int], list[tuple[float, float]]] = {}
    proofs: dict[int, list[tuple[bool, float]]] = {}
    milp_diff, milp_checked, dr_worse_than_fifo = 0.0, 0, 0
    for k, n in enumerate(plan_sizes):
        snap = dataclasses.replace(draw_snapshot(rng=rng, n=n, model=model, scenario=sc), reason="period")
        result = prove(snap, budget_s=exact_budget_s)
        proofs.setdefault(n, []).append((result.optimal, result.elapsed_ms))
        best = result.objective_s
        if not sizes and n <= milp_max_n:
            j_milp, _ = solve_milp(snap.problem, prefix=fixed_prefix(snap), lanes=free_lanes(snap))
            milp_diff = max(milp_diff, abs(j_milp - best))
            milp_checked += 1
        per = _gaps_on(snap, names, seed + k, best, result.bound_s)
        if "dr" in per and per["dr"][0] > append_new(dataclasses.replace(snap, reason="arrival")).objective_s + 1e-9:
            dr_worse_than_fifo += 1
        for label, (_, gap, gap_bound) in per.items():
            gaps.setdefault((label, n), []).append((gap, gap_bound))
    rows = []
    keys = sorted(gaps, key=lambda key: (names.index(key[0]), key[1]))
    by_size = bool(sizes)
    for label, n in keys:
        g = np.array(gaps[(label, n)])
        rows.append(
            {
                "strategy": label,
                "n_vehicles": n,
                "samples": len(g),
                "gap_mean_pct": float(g[:, 0].mean()),
                "gap_max_pct": float(g[:, 0].max()),
                "gap_to_bound_mean_pct": float(g[:, 1].mean()),
            }
        )
        if by_size:
            print(
                f"{label:>14} n={n:>2}  gap mean {rows[-1]['gap_mean_pct']:7.3f} %  "
                f"max {rows[-1]['gap_max_pct']:7.3f} %  "
                f"to the bound {rows[-1]['gap_to_bound_mean_pct']:7.3f} %  ({len(g)} snapshots)",
                flush=True,
            )
    for label in names:
        g = np.array([x for (nm, _), xs in gaps.items() if nm == label for x in xs])
        rows.append(
            {
                "strategy": label,
                "n_vehicles": "all",
                "samples": len(g),
                "gap_mean_pct": float(g[:, 0].mean()),
                "gap_max_pct": float(g[:, 0].max()),
                "gap_to_bound_mean_pct": float(g[:, 1].mean()),
            }
        )
        print(
            f"{label:>14}  all  gap mean {rows[-1]['gap_mean_pct']:7.3f} %  max {rows[-1]['gap_max_pct']:7.3f} %  "
            f"({len(g)} snapshots)"
        )
    for n in sorted(proofs):
        p = proofs[n]
        proven = [ms for ok, ms in p if ok]
        row = {
            "strategy": "exact (proof)",
            "n_vehicles": n,
            "samples": len(p),
            "proven_100ms_share": sum(ms <= 100.0 for ms in proven) / len(p),
            "proven_share": len(proven) / len(p),
            "prove_ms_median": float(np.median(proven)) if proven else float("nan"),
            "prove_ms_max": float(np.max(proven)) if proven else float("nan"),
        }
        rows.append(row)
        print(
            f"         exact n={n:>2}  proven within 100 ms {100 * row['proven_100ms_share']:5.1f} %  within "
            f"{exact_budget_s:g} s {100 * row['proven_share']:5.1f} %  "
            f"time to prove median {row['prove_ms_median']:.1f} ms max {row['prove_ms_max']:.1f} ms",
            flush=True,
        )
    if milp_checked:
        print(
            f"exact vs HiGHS MILP: max |difference| {milp_diff:.2e} s over {milp_checked} snapshots "
            f"with n <= {milp_max_n}"
        )
    if "dr" in names:
        print(f"DR worse than FIFO on the same insertion: {dr_worse_than_fifo} of {len(plan_sizes)}")
    _write_rows_union(rows, out)
    return {
        "rows": rows,
        "milp_max_diff_s": milp_diff,
        "milp_checked": milp_checked,
        "dr_worse_than_fifo": dr_worse_than_fifo,
    }


def _write_rows_union(rows: list[dict], out: Path | None) -> None:
    """Rows with different fields in one CSV (missing cells empty)."""
    if not out or not rows:
        return
    fields = list(dict.fromkeys(k for r in rows for k in r))
    _write_rows([{k: r.get(k, "") for k in fields} for r in rows], out)


def controllers(
    *, calls: int = 20000, rate: float = 450.0, duration_s: float = 1200.0, repeat: int = 3, out: Path | None = None
) -> dict:
    """Controller cost per vehicle per step (micro-benchmark of `command`), and the wall
    time of a whole FIFO run with each controller (medians, measured in this run)."""
    import numpy as np

    from cavsumo.config import VehicleConfig
    from cavsumo.control.analytic import energy_optimal
    from cavsumo.control.base import CONTROLLERS
    from cavsumo.control.trajectory import Limits
    from cavsumo.pipeline import run_scenario

    limits = Limits()
    rng = np.random.default_rng(1)
    cases = []
    for _ in range(200):
        dist = float(rng.uniform(100, 250))
        traj = energy_optimal(
            t0=0.0,
            distance=dist,
            speed=15.0,
            arrival_time=dist / 15 + float(rng.uniform(0, 8)),
            final_speed=15.0,
            limits=limits,
        )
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
                ctrl.command(
                    t=t,
                    dt=0.1,
                    distance=100.0,
                    speed=v,
                    trajectory=traj,
                    leader_gap=gap,
                    leader_speed=vl,
                    limits=limits,
                )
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
    """Wall time of the same CPU-bound sweep with 1 and with 2 local workers (one run each), and
    with 1 worker whose runs are fresh processes instead of forked ones (cavsumo.processes)."""
    import os

    from cavsumo.experiments.sweep import load_sweep, run_sweep
    from cavsumo.processes import FORK_ENV

    fig: dict = {"runs": float(runs), "duration_s": duration_s}
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "sweep.toml"
        seeds = ", ".join(str(s) for s in range(1, runs + 1))
        spec.write_text(
            f"[run]\nduration_s = {duration_s}\n[demand]\nrates_veh_h = [{rate}, {rate}, {rate}, {rate}]\n"
            f"[sweep]\nseeds = [{seeds}]\n",
            encoding="utf-8",
        )
        plan = load_sweep(spec)
        for label, workers, fork in (
            ("workers_1_s", 1, True),
            ("workers_2_s", 2, True),
            ("workers_1_fresh_s", 1, False),
        ):
            before = os.environ.get(FORK_ENV)
            os.environ[FORK_ENV] = "1" if fork else "0"
            try:
                t0 = time.perf_counter()
                df = run_sweep(plan, out_dir=Path(tmp) / label, workers=workers, progress=False)
                fig[label] = time.perf_counter() - t0
            finally:
                if before is None:
                    os.environ.pop(FORK_ENV)
                else:
                    os.environ[FORK_ENV] = before
            if not (df["status"] == "complete").all():
                raise CavsumoError(f"benchmark sweep run failed: {df.loc[df['status'] != 'complete', 'error'].iloc[0]}")
    fig["speedup"] = fig["workers_1_s"] / fig["workers_2_s"]
    fig["fork_speedup"] = fig["workers_1_fresh_s"] / fig["workers_1_s"]
    return _emit(fig, out)
