"""`cavsumo report` and `cavsumo plot`: the report of a study, with the paper's tables (ours beside
the paper's), any sweep by parameter, and the figures.

`build_report(root, out)` writes `out/report.md`, one PNG per figure and
`out/conclusions.json` for what it finds under `root`:

- the paper's study (as written by `cavsumo reproduce`: table1/, table2/, ew_short/,
  table3/, computation_time/, fairness/, dr_alpha/, mcts_beta/, trajectories/): Tables
  I–III in the paper's layout with per-cell relative errors, the study's figures
  (paper_figures.py) and each paper conclusion checked on our numbers; sweeps that are
  missing are said so;
- any other sweep (`root` itself when it holds results.csv, or each subdirectory that
  does): sweep_report.py's table of the main measures per combination of the swept
  parameters, figures of the measures against each numeric parameter and, when it sweeps
  strategies and Table I's rates besides other parameters, the fit of every combination to
  Table I (fit.py); a sweep of network runs also gets a network map per strategy
  (network_map.py: each junction's mean delay over the seeds at the highest demand level, one
  colour scale for all strategies).

Every report starts with the safety totals over every run (safety_totals.py: CAVs crossed,
SUMO collisions, safety interventions, unsafe and failed runs). Our values are means over
seeds with a 95 % confidence interval (Student t, stats.py). `root/study.json` (optional,
study.py) says which delay is compared with the paper's: {"delay": "stop_line" | "exit",
"profile": name, "why": sentence}.

`plot_dir(path)` draws a run directory's figures (plots.py) or a sweep directory's, and for
network runs their network maps.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from cavsumo.errors import CavsumoError
from cavsumo.experiments import paper_values as paper
from cavsumo.experiments.network_map import demand_note, plot_network_map, plot_sweep_maps, sweep_maps
from cavsumo.experiments.paper_figures import (
    decisions_by_size,
    plot_computation,
    plot_fairness,
    plot_rates,
    plot_tradeoff,
    plot_trajectories,
    tradeoff,
    travel_times,
)
from cavsumo.experiments.paper_values import PAPER_SWEEPS
from cavsumo.experiments.plots import plot_run
from cavsumo.experiments.safety_totals import safety_section, safety_totals
from cavsumo.experiments.stats import (
    ORDER,
    STRATEGY_LABEL,
    abs_stats,
    ci95,
    fmt_ci,
    load_results,
    rate_key,
    read_results,
    rel_err,
    unsafe_flag,
    unsafe_runs,
)
from cavsumo.experiments.study import DELAYS, load_study, other_delay
from cavsumo.experiments.sweep_report import MEASURES, plot_sweep, sweep_section
from cavsumo.metrics.definitions import legend, unit

# imported from here by cli.py, reproduce.py and the tests
__all__ = ["build_report", "ci95", "load_study", "plot_dir", "plot_run"]

ENERGY_UNIT = unit("mean_energy")
# the measures the paper's tables show, defined under the report's intro (cavsumo.metrics.definitions)
PAPER_LEGEND = (
    "mean_delay_s",
    "mean_delay_exit_s",
    "mean_energy",
    ("decisions.csv", "wall_ms"),
    ("decisions.csv", "sequences_evaluated"),
    "zone_time_mean_s",
    "zone_time_std_s",
    "queue_wait_mean_s",
    "travel_time_mean_s",
    "travel_time_std_s",
    "vehicles_crossed",
    "collisions",
    "safety_interventions",
)


# ---- tables -------------------------------------------------------------------------
def _pct(x: float) -> str:
    """A relative error in % with its sign (– for none)."""
    return "–" if x is None or not math.isfinite(x) else f"{x:+.1f} %"


def rate_table(df: pd.DataFrame, ref: dict, key: str, *, compared: str = "stop_line") -> tuple[str, dict, dict]:
    """Markdown table (rate, strategy): our mean ± CI of both delays and of the energy, the paper's
    values and the relative errors ours/paper − 1 per cell; plus the means per cell (compared delay,
    energy, other delay) and the error summary over the paper strategies' cells (mean and max
    |relative error| in %, for the compared delay and, prefixed other_, the other one)."""
    lines = [
        "| arrival rates (veh/h/lane) | strategy | delay at the stop line (s), ours "
        "| delay to conflict-zone exit (s), ours "
        f"| delay (s), paper | ours/paper − 1, stop line | ours/paper − 1, exit | energy ({ENERGY_UNIT}), ours "
        f"| energy ({ENERGY_UNIT}), paper | ours/paper − 1, energy | runs |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    means: dict = {}
    cells: list[dict] = []
    for level in sorted(df[key].unique(), key=lambda v: [float(x) for x in str(v).split(",")]):
        sub = df[df[key] == level]
        for name in ORDER:
            rows = sub[sub["strategy"] == name]
            if rows.empty:
                continue
            d = {
                "stop_line": ci95(rows["mean_delay_s"].to_numpy()),
                "exit": ci95(rows["mean_delay_exit_s"].to_numpy())
                if "mean_delay_exit_s" in rows
                else (math.nan, math.nan),
            }
            e = ci95(rows["mean_energy"].to_numpy())
            means[(level, name)] = (d[compared][0], e[0], d[other_delay(compared)][0])
            p = ref.get((rate_key(level, key), name))
            err = (
                {
                    "stop_line": rel_err(d["stop_line"][0], p[0]),
                    "exit": rel_err(d["exit"][0], p[0]),
                    "energy": rel_err(e[0], p[1]),
                }
                if p
                else {"stop_line": math.nan, "exit": math.nan, "energy": math.nan}
            )
            if p and name in paper.PAPER_STRATEGIES:
                cells.append(err)
            pd_, pe = (f"{p[0]:.4f}", f"{p[1]:.4f}") if p else ("–", "–")
            lines.append(
                f"| {level} | {STRATEGY_LABEL[name]} | {fmt_ci(*d['stop_line'])} | {fmt_ci(*d['exit'])} | {pd_} | "
                f"{_pct(err['stop_line'])} | {_pct(err['exit'])} | {fmt_ci(*e, digits=4)} | {pe} | "
                f"{_pct(err['energy'])} | "
                f"{len(rows)}{unsafe_flag(unsafe_runs(rows))} |"
            )
    return "\n".join(lines), means, error_summary(cells, compared=compared)


def error_summary(cells: list[dict], *, compared: str) -> dict:
    """Mean and max |ours/paper − 1| (in %) over the cells, for the compared delay, the energy and,
    under keys prefixed other_, the other delay (the energy repeated, so each set stands alone)."""
    out: dict = {"n_cells": len(cells)}
    for prefix, delay in (("", compared), ("other_", other_delay(compared))):
        out[f"{prefix}delay"] = delay
        out[f"{prefix}delay_rel_err_mean"], out[f"{prefix}delay_rel_err_max"] = abs_stats([c[delay] for c in cells])
        out[f"{prefix}energy_rel_err_mean"], out[f"{prefix}energy_rel_err_max"] = abs_stats(
            [c["energy"] for c in cells]
        )
    return out


def _error_line(err: dict) -> str:
    """The error summary of a table as one sentence under it."""

    def mm(prefix: str, what: str) -> str:
        mean, mx = err[f"{prefix}{what}_rel_err_mean"], err[f"{prefix}{what}_rel_err_max"]
        return "–" if mean is None else f"mean {mean:.1f} %, max {mx:.1f} %"

    return (
        f"|ours/paper − 1| over the {err['n_cells']} cells with a paper value (MCTS, DR, modified FIFO, FIFO): "
        f"compared delay ({DELAYS[err['delay']][1]}) {mm('', 'delay')}; other delay ({DELAYS[err['other_delay']][1]}) "
        f"{mm('other_', 'delay')}; energy {mm('', 'energy')}."
    )


# ---- the paper's study -------------------------------------------------------------
def _winner_share(means: dict, col: int, who: str, among=paper.PAPER_STRATEGIES) -> tuple[int, int]:
    """(levels where `who` has the lowest value of column `col` among `among`, levels with all of them)."""
    levels = sorted({lv for lv, _ in means})
    wins = total = 0
    for lv in levels:
        vals = {n: means[(lv, n)][col] for n in among if (lv, n) in means}
        if len(vals) == len(among):
            total += 1
            wins += int(min(vals, key=vals.get) == who)
    return wins, total


def _paper_sections(root: Path, out: Path, *, study: dict) -> tuple[list[str], dict, list[str]]:
    """The paper's tables and figures for the study layout under `root`: markdown, conclusions, missing sweeps."""
    compared = study["delay"]
    md: list[str] = []
    conclusions: dict = {
        "compared_delay": {
            "delay": compared,
            "column": DELAYS[compared][0],
            "profile": study["profile"],
            "why": study["why"],
        },
        "relative_errors": {},
    }
    missing = []
    means_by: dict[str, dict] = {}
    for name, title, ref, key in (
        ("table1", "Table I — symmetric intersection (250 m)", paper.TABLE_I, "demand.rate"),
        ("table2", "Table II — one approach 150 m", paper.TABLE_II, "demand.rate"),
        ("ew_short", "E/W approaches 150 m, N/S 250 m (paper Fig. 5)", {}, "demand.rate"),
        ("table3", "Table III — different arrival rates per lane (N,E,S,W)", paper.TABLE_III, "demand.rates_veh_h"),
    ):
        df = load_results(root / name)
        if df is None or df.empty:
            missing.append(name)
            continue
        table, means, errors = rate_table(df, ref, key, compared=compared)
        means_by[name] = means
        md += [f"## {title}", "", table, ""]
        if ref:
            md += [_error_line(errors), ""]
            conclusions["relative_errors"][name] = errors
        if key == "demand.rate":
            fig = f"delay_energy_{name}.png"
            plot_rates(df, out / fig, title.split(" — ")[-1] if " — " in title else title)
            md += [f"![{name}]({fig})", ""]
    for name in ("table1", "table2", "ew_short", "table3"):
        if name in means_by:
            conclusions[f"mcts_lowest_delay_{name}"] = _winner_share(means_by[name], 0, "mcts")
            conclusions[f"dr_lowest_energy_{name}"] = _winner_share(means_by[name], 1, "dr")
    if "table1" in means_by:
        m = means_by["table1"]
        conclusions["fifo_vs_modified_fifo_delay_ratio_symmetric"] = {
            str(lv): m[(lv, "modified-fifo")][0] / m[(lv, "fifo")][0]
            for lv, n in m
            if n == "fifo" and (lv, "modified-fifo") in m
        }
    if "table2" in means_by:
        m = means_by["table2"]
        conclusions["modified_fifo_over_fifo_delay_ratio_one_short"] = {
            str(lv): m[(lv, "modified-fifo")][0] / m[(lv, "fifo")][0]
            for lv, n in m
            if n == "fifo" and (lv, "modified-fifo") in m
        }

    df = load_results(root / "computation_time")
    if df is not None and not df.empty:
        table = decisions_by_size(root / "computation_time", df)
        table.to_csv(out / "computation_time.csv", index=False)
        plot_computation(table, out / "computation_time.png")
        overall = {n: float(table[table["strategy"] == n]["wall_ms"].mean()) for n in table["strategy"].unique()}
        seqs = {
            n: float(table[(table["strategy"] == n) & (table["decisions"] >= 5)]["sequences"].mean())
            for n in table["strategy"].unique()
        }
        conclusions["decision_ms_mean"] = overall
        conclusions["sequences_mean"] = seqs
        md += [
            "## Computation time (paper Fig. 6)",
            "",
            "Decisions in SUMO at 450 veh/h/lane, grouped by the number of CAVs in the zone (time-driven strategies "
            "at their replanning instants). Per-size table: `computation_time.csv`.",
            "",
            "| strategy | mean decision time (ms) | mean sequences per decision |",
            "|---|---|---|",
        ]
        md += [
            f"| {STRATEGY_LABEL.get(n, n)}{unsafe_flag(unsafe_runs(df[df['strategy'] == n]))} | {overall[n]:.3f} "
            f"| {seqs[n]:.1f} |"
            for n in ORDER
            if n in overall
        ]
        md += ["", "![computation time](computation_time.png)", ""]
    else:
        missing.append("computation_time")

    df = load_results(root / "fairness")
    if df is not None and not df.empty:
        tt = travel_times(root / "fairness", df)
        zt = travel_times(root / "fairness", df, column="zone_time_s")
        fig_path = out / "fairness_travel_times.png"
        plot_fairness(tt, zt, fig_path)
        md += [
            "## Fairness (paper §V, Fig. 7)",
            "",
            "The paper's travel time is the time in the control zone (zone entry to the conflict zone): its "
            'point-queue model lets CAVs travel "in the free-flow state until they get to the boundary" (§IV), and at '
            "0.5 veh/s per lane, far above capacity, a time that included the queue would grow with the arrival time "
            "over the whole 20 minutes. We give both: the time in the zone, and the point-queue wait before it "
            "(with a feasible admission, `demand.admission`, the queue stays outside the zone).",
            "",
            "| strategy | time in zone mean / std (s), ours | travel time mean / std (s), paper "
            "| point-queue wait mean (s), ours | travel time incl. the wait mean / std (s), ours |",
            "|---|---|---|---|---|",
        ]
        for n in ("fifo", "dr"):
            if n in tt:
                p = paper.FAIRNESS[n]
                flag = unsafe_flag(unsafe_runs(df[df["strategy"] == n]))
                md.append(
                    f"| {STRATEGY_LABEL[n]}{flag} | {zt[n].mean():.2f} / {zt[n].std(ddof=1):.2f} | "
                    f"{p[0]:.2f} / {p[1]:.2f} | {tt[n].mean() - zt[n].mean():.2f} | "
                    f"{tt[n].mean():.2f} / {tt[n].std(ddof=1):.2f} |"
                )
        if "fifo" in zt and "dr" in zt:
            lower = bool(zt["dr"].mean() < zt["fifo"].mean())
            wider = bool(zt["dr"].std(ddof=1) > zt["fifo"].std(ddof=1))
            conclusions["fairness_dr_lower_mean_higher_spread"] = {"lower_mean": lower, "higher_spread": wider}
            md += [
                "",
                f"DR against FIFO, time in the zone: lower mean **{'yes' if lower else 'no'}**, higher spread "
                f"**{'yes' if wider else 'no'}** (the paper: yes, yes).",
            ]
        md += ["", f"![fairness]({fig_path.name})", ""]
        conclusions["fairness_travel_time"] = {n: [float(a.mean()), float(a.std(ddof=1))] for n, a in tt.items()}
        conclusions["fairness_zone_time"] = {n: [float(a.mean()), float(a.std(ddof=1))] for n, a in zt.items()}
    else:
        missing.append("fairness")
    for name, key, title in (
        ("dr_alpha", "strategy.alpha", "DR balancing factor α (paper Fig. 8)"),
        ("mcts_beta", "strategy.beta", "MCTS fairness penalty β (paper §V)"),
    ):
        df = load_results(root / name)
        if df is None or df.empty:
            missing.append(name)
            continue
        g = tradeoff(root / name, df, key)
        plot_tradeoff(g, key, out / f"{name}.png", title)
        md += [
            f"## {title}",
            "",
            f"| {key.split('.')[-1]} | time in zone mean / std (s) | travel time mean / std (s) | mean delay (s) "
            "| runs |",
            "|---|---|---|---|---|",
        ]
        md += [
            f"| {r[key]:g}{unsafe_flag(unsafe_runs(df[df[key] == r[key]]))} | {r['zone_time_mean_s']:.2f} / "
            f"{r['zone_time_std_s']:.2f} | {r['travel_time_mean_s']:.2f} / "
            f"{r['travel_time_std_s']:.2f} | {r['mean_delay_s']:.3f} | {int(r['runs'])} |"
            for _, r in g.iterrows()
        ]
        if len(g) >= 3:  # the trade-off as a trend: does a larger value raise the mean and lower the spread?
            x = g[key].to_numpy(dtype=float)
            slope_mean = float(np.polyfit(x, g["zone_time_mean_s"].to_numpy(dtype=float), 1)[0])
            slope_std = float(np.polyfit(x, g["zone_time_std_s"].to_numpy(dtype=float), 1)[0])
            trades = slope_mean > 0 > slope_std
            conclusions[f"{name}_trend"] = {"mean_slope": slope_mean, "std_slope": slope_std, "trades": trades}
            verdict = (
                "a trade-off (mean up, spread down), as in the paper"
                if trades
                else "no trade-off of the paper kind (mean up, spread down)"
            )
            md += [
                "",
                f"Linear trend over {key.split('.')[-1]}: mean time in the zone {slope_mean:+.3g} s per unit, its std "
                f"{slope_std:+.3g} s per unit: {verdict}.",
            ]
        md += ["", f"![{name}]({name}.png)", ""]
        conclusions[f"{name}_tradeoff"] = g[
            [key, "zone_time_mean_s", "zone_time_std_s", "travel_time_mean_s", "travel_time_std_s"]
        ].values.tolist()
    df = load_results(root / "trajectories")
    if df is not None and not df.empty and plot_trajectories(root / "trajectories", df, out / "trajectories.png"):
        md += ["## Time–space trajectories on one lane (paper Fig. 3)", "", "![trajectories](trajectories.png)", ""]
    else:
        missing.append("trajectories")
    return md, conclusions, missing


def _paper_intro(study: dict) -> list[str]:
    """The head of the paper study's report: what the values are and which delay is compared."""
    compared = study["delay"]
    col, name = DELAYS[compared]
    profile = f" (profile `{study['profile']}`)" if study["profile"] else ""
    why = (
        f" Why: {study['why'].rstrip()}" + ("" if study["why"].rstrip()[-1:] in ".!?" else ".") if study["why"] else ""
    )
    return [
        "# Reproduction of Xu et al., cooperative driving strategies at signal-free intersections",
        "",
        "Our values: mean ± 95 % confidence interval over seeds (Student t); the paper's values beside them. "
        f"Energy is ∫u² dt over the control zone ({ENERGY_UNIT}), as in the paper. Two delays stand in the tables: "
        "the arrival at the conflict zone (the stop line) minus σ, the paper's written definition, and the delay to "
        "the conflict-zone exit (t_exit − σ: the other reading of the paper's numbers, which docs/reproduction.md "
        "tests against Table I), each with its relative error ours/paper − 1 per cell and, per table, the mean and max "
        "|relative error| over the paper's strategies (exact excluded).",
        "",
        f"**Compared delay: {name}** (`{col}`){profile}: the one the paper conclusions below (lowest delay, "
        f"FIFO ratios) use.{why}",
        "",
        *legend(PAPER_LEGEND),
    ]


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def network_maps_section(sweep_dir: Path, *, name: str, out: Path, link: str, heading: str) -> tuple[list[str], dict]:
    """Markdown of a network sweep's maps (one per strategy, and all of them side by side) and
    their values for conclusions.json; nothing when the sweep has no finished network run."""
    maps = sweep_maps(sweep_dir)
    if maps is None or not maps.nets:
        return [], {}
    files = plot_sweep_maps(maps, out, name=name)
    lo, hi = maps.scale
    level = demand_note(maps)
    md = [
        f"{heading}# Network map",
        "",
        "Each controlled junction coloured by its mean delay per junction passage (`mean_delay_s` of the run's "
        "`junctions` table, mean over the seeds)"
        + (f", at {level}" if level else "")
        + f"; one colour scale for every map ({lo:.3g}–{hi:.3g} s). Hollow circles: junctions left to SUMO; red "
        "ring: SUMO collisions at the junction (any seed). Runs that failed or have no junctions table are left out.",
        "",
    ]
    combined = [f for f in files if f.name == "network_maps.png"]
    singles = [f for f in files if f.name != "network_maps.png"]
    shown = combined or singles[:1]
    md += [f"![network map]({link}{f.name})" for f in shown] + [""]
    if combined:
        md += ["One map per strategy: " + ", ".join(f"[{maps.labels[f.stem[4:]]}]({link}{f.name})" for f in singles)
               + ".", ""]  # fmt: skip
    conclusions = {
        "demand": {maps.demand_key: maps.demand_level} if maps.demand_key else None,
        "scale_s": [lo, hi],
        "files": {f.stem[4:]: f.name for f in singles},
        "runs": maps.runs,
        "mean_delay_s": {g: {j: _finite(v) for j, v in d.items()} for g, d in maps.delays.items()},
        "collisions": maps.collisions,
    }
    return md, conclusions


def _sweep_dirs(root: Path) -> list[tuple[str, Path]]:
    """`root` itself when it is a sweep directory, else its subdirectories that are."""
    if (root / "results.csv").exists():
        return [(root.resolve().name, root)]
    return [(p.name, p) for p in sorted(root.iterdir()) if p.is_dir() and (p / "results.csv").exists()]


# ---- the commands -----------------------------------------------------------------
def build_report(root: Path, out: Path) -> dict:
    """Write report.md, the figures and conclusions.json for what is under `root` (the paper's
    study, any sweep, or a directory of sweeps) and return the conclusions; the safety totals are
    in conclusions["safety"] (["total"]["collisions"] > 0: the study is not clean)."""
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise CavsumoError(f"{root} is not a directory of sweeps")
    sweeps = _sweep_dirs(root)
    if not sweeps:
        raise CavsumoError(
            f"nothing to report: no results.csv found under {root} "
            "(neither a sweep directory nor a directory of sweeps)"
        )
    study = load_study(root)
    out.mkdir(parents=True, exist_ok=True)
    single = len(sweeps) == 1 and sweeps[0][1] == root
    paper_layout = not single and any(name in PAPER_SWEEPS for name, _ in sweeps)
    raws = {name: read_results(path) for name, path in sweeps}
    safety_md, safety = safety_section({name: safety_totals(raw) for name, raw in raws.items()})
    conclusions: dict = {"safety": safety}
    unsafe = {name: s["unsafe_runs"] for name, s in safety["per_sweep"].items() if s["unsafe_runs"]}
    conclusions["unsafe_runs"] = unsafe
    if paper_layout:
        md = _paper_intro(study)
    else:
        md = [
            f"# Sweep report: {root.resolve().name}",
            "",
            "Our values: mean ± 95 % confidence interval over seeds (Student t), per combination of the swept "
            "parameters, of each run's value below.",
            "",
            *legend([col for col, _, _ in MEASURES]),
        ]
    if unsafe:
        md += [
            "> **⚠ Unsafe runs.** SUMO detected collisions in "
            + ", ".join(f"{n} run(s) of {k}" for k, n in unsafe.items())
            + ". Their numbers are included and every aggregate built from them is marked ⚠; they are not a clean "
            "comparison (docs/reliability.md).",
            "",
        ]
    md += safety_md
    missing: list[str] = []
    if paper_layout:
        paper_md, paper_conc, missing = _paper_sections(root, out, study=study)
        md += paper_md
        conclusions.update(paper_conc)
    generic = [(name, path) for name, path in sweeps if not (paper_layout and name in PAPER_SWEEPS)]
    fits: list[dict] = []
    if generic and not single:
        md += ["## Other sweeps" if paper_layout else "## Sweeps", ""]
    for name, path in generic:
        sub_out, link = (out, "") if single else (out / name, f"{name}/")
        sec_md, sec_conc = sweep_section(
            path, name=name, out=sub_out, link=link, heading="##" if single else "###", compared=study["delay"]
        )
        md += sec_md
        conclusions.setdefault("sweeps", {})[name] = {k: v for k, v in sec_conc.items() if k != "fit"}
        map_md, map_conc = network_maps_section(
            path, name=name, out=sub_out, link=link, heading="##" if single else "###"
        )
        md += map_md
        if map_conc:
            conclusions["sweeps"][name]["network_maps"] = map_conc
        fits += [{"sweep": name, **row} for row in sec_conc.get("fit", [])]
    if fits:
        conclusions["fit"] = fits
    if missing:
        md += ["## Not in this report", "", "No results found for: " + ", ".join(missing) + ".", ""]
    (out / "report.md").write_text("\n".join(md), encoding="utf-8")
    (out / "conclusions.json").write_text(json.dumps(conclusions, indent=2, default=str) + "\n", encoding="utf-8")
    return conclusions


def plot_dir(path: Path, out: Path | None = None) -> list[Path]:
    """`cavsumo plot`: a run directory's figures, or a sweep directory's; a network run's also
    network_map.png, a network sweep's the maps per strategy."""
    path = Path(path)
    if (path / "vehicles.csv").exists():
        written = plot_run(path, out)
        net_map = plot_network_map(path, out)
        return written + ([net_map] if net_map else [])
    if (path / "results.csv").exists():
        written = plot_sweep(path, out)
        maps = sweep_maps(path)
        if maps is not None and maps.nets:
            written += plot_sweep_maps(maps, Path(out) if out else path / "figures", name=path.resolve().name)
        return written
    hint = (
        "; it holds sweeps: use cavsumo report"
        if path.is_dir() and any((p / "results.csv").exists() for p in path.iterdir())
        else ""
    )
    raise CavsumoError(f"{path} is not a run directory (no vehicles.csv) nor a sweep directory (no results.csv){hint}")
