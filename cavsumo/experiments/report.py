"""Tables in the paper's layout (ours beside the paper's) and the study's figures.

`build_report(root, out)` reads the sweep directories under `root` (as written by
`cavsumo reproduce`: table1/, table2/, ew_short/, table3/, computation_time/,
fairness/, dr_alpha/, mcts_beta/, trajectories/) and writes `out/report.md`, one PNG
per figure and `out/conclusions.json` (each paper conclusion checked on our numbers).
Sweeps that are missing are skipped and said so. Our values are means over seeds with
a 95 % confidence interval (Student t).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from cavsumo.errors import CavsumoError
from cavsumo.experiments import paper_values as paper

STRATEGY_LABEL = {"mcts": "MCTS", "dr": "DR", "modified-fifo": "modified FIFO", "fifo": "FIFO", "exact": "exact (ours)"}
ORDER = ("mcts", "dr", "modified-fifo", "fifo", "exact")
# two-sided 95 % Student t quantiles by degrees of freedom
_T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228,
        12: 2.179, 15: 2.131, 20: 2.086, 30: 2.042}


def ci95(values: np.ndarray) -> tuple[float, float]:
    """Mean and half-width of its 95 % confidence interval (0 for a single value)."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return math.nan, math.nan
    if len(values) == 1:
        return float(values[0]), 0.0
    df = len(values) - 1
    t = _T95.get(df) or next((v for k, v in sorted(_T95.items()) if k >= df), 1.96)
    return float(values.mean()), float(t * values.std(ddof=1) / math.sqrt(len(values)))


def _fmt(mean: float, half: float, digits: int = 3) -> str:
    return "–" if not math.isfinite(mean) else f"{mean:.{digits}f} ± {half:.{digits}f}"


def load_results(sweep_dir: Path) -> pd.DataFrame | None:
    path = sweep_dir / "results.csv"
    if not path.exists():
        return None
    df = pd.read_csv(path)
    return df[df["status"].isin(["complete", "unsafe"])]  # unsafe runs stay in, flagged in every table


def _unsafe(rows: pd.DataFrame) -> int:
    return int((rows["status"] == "unsafe").sum()) if "status" in rows else 0


def _flag(n: int) -> str:
    """The mark an aggregate built from runs with collisions carries."""
    return f" ⚠ {n} unsafe" if n else ""


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


# ---- tables -------------------------------------------------------------------------
def rate_table(df: pd.DataFrame, ref: dict, key: str) -> tuple[str, dict]:
    """Markdown table (rate, strategy) with our mean ± CI and the paper's value; plus the means."""
    exit_col = "mean_delay_exit_s" in df.columns and df["mean_delay_exit_s"].notna().any()
    lines = ["| arrival rates (veh/h/lane) | strategy | delay (s), ours | delay, paper | energy, ours | energy, paper | runs |"
             + (" delay to conflict-zone exit (s), ours |" if exit_col else ""),
             "|---|---|---|---|---|---|---|" + ("---|" if exit_col else "")]
    means: dict = {}
    for level in sorted(df[key].unique(), key=lambda v: [float(x) for x in str(v).split(",")]):
        sub = df[df[key] == level]
        for name in ORDER:
            rows = sub[sub["strategy"] == name]
            if rows.empty:
                continue
            d = ci95(rows["mean_delay_s"].to_numpy())
            e = ci95(rows["mean_energy"].to_numpy())
            means[(level, name)] = (d[0], e[0])
            p = ref.get((int(level) if key == "demand.rate" else str(level), name))
            flag = _flag(_unsafe(rows))
            extra = f" {_fmt(*ci95(rows['mean_delay_exit_s'].dropna().to_numpy()))} |" if exit_col and rows["mean_delay_exit_s"].notna().any() \
                else (" – |" if exit_col else "")
            lines.append(f"| {level} | {STRATEGY_LABEL[name]} | {_fmt(*d)} | {p[0]:.4f} | {_fmt(*e, digits=4)} | {p[1]:.4f} | {len(rows)}{flag} |{extra}"
                         if p else f"| {level} | {STRATEGY_LABEL[name]} | {_fmt(*d)} | – | {_fmt(*e, digits=4)} | – | {len(rows)}{flag} |{extra}")
    return "\n".join(lines), means


# ---- figures ------------------------------------------------------------------------
def plot_rates(df: pd.DataFrame, path: Path, title: str) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name in ORDER:
        rows = df[df["strategy"] == name]
        if rows.empty:
            continue
        rates = sorted(rows["demand.rate"].unique())
        for ax, col in zip(axes, ("mean_delay_s", "mean_energy")):
            stats = [ci95(rows[rows["demand.rate"] == r][col].to_numpy()) for r in rates]
            ax.errorbar(rates, [s[0] for s in stats], yerr=[s[1] for s in stats], marker="o", capsize=3, label=STRATEGY_LABEL[name])
    axes[0].set(xlabel="arrival rate (veh/h/lane)", ylabel="average delay (s)", title=f"(a) delay — {title}")
    axes[1].set(xlabel="arrival rate (veh/h/lane)", ylabel="average energy ∫u² dt", title=f"(b) energy — {title}")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def decisions_by_size(sweep_dir: Path, df: pd.DataFrame) -> pd.DataFrame:
    """Mean decision time and sequences per (strategy, CAVs in the zone) over every run."""
    frames = []
    for _, row in df.iterrows():
        dec = pd.read_csv(sweep_dir / "runs" / row["run_id"] / "decisions.csv")
        # time-driven strategies are measured at their replanning instants
        if (dec["reason"] == "period").any():
            dec = dec[dec["reason"] == "period"]
        dec = dec.assign(strategy=row["strategy"])
        frames.append(dec)
    all_dec = pd.concat(frames)
    return all_dec.groupby(["strategy", "n_vehicles"]).agg(wall_ms=("wall_ms", "mean"), sequences=("sequences_evaluated", "mean"),
                                                            decisions=("wall_ms", "size")).reset_index()


def plot_computation(table: pd.DataFrame, path: Path) -> None:
    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for name in ORDER:
        rows = table[(table["strategy"] == name) & (table["decisions"] >= 5)]
        if rows.empty:
            continue
        ax1.plot(rows["n_vehicles"], rows["wall_ms"], marker=".", label=STRATEGY_LABEL[name])
        ax2.plot(rows["n_vehicles"], rows["sequences"], marker=".", label=STRATEGY_LABEL[name])
    ax1.set(xlabel="CAVs in the control zone", ylabel="computation time (ms)", yscale="log", title="(a) computation time")
    ax2.set(xlabel="CAVs in the control zone", ylabel="crossing sequences considered", yscale="log", title="(b) sequences considered")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3, which="both")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def travel_times(sweep_dir: Path, df: pd.DataFrame, key: str = "strategy", column: str = "travel_time_s") -> dict:
    """Pooled per-CAV times of the runs, by the value of `key`: `travel_time_s` (intended
    depart to stop line, point-queue wait included) or `zone_time_s` (zone entry to stop line)."""
    out: dict = {}
    for _, row in df.iterrows():
        v = pd.read_csv(sweep_dir / "runs" / row["run_id"] / "vehicles.csv")
        v = v[v["crossed"]]
        values = v["t_arrive_s"] - v["t_enter_zone_s"] if column == "zone_time_s" else v[column]
        out.setdefault(row[key], []).append(values.to_numpy())
    return {k: np.concatenate(v) for k, v in out.items()}


def plot_fairness(tt: dict[str, np.ndarray], zt: dict[str, np.ndarray], path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, data, what in ((axes[0], tt, "travel time incl. point queue (s)"), (axes[1], zt, "time in the control zone (s)")):
        bins = np.linspace(min(a.min() for a in data.values()), max(a.max() for a in data.values()), 50)
        for name in ("fifo", "dr"):
            if name in data:
                a = data[name]
                ax.hist(a, bins=bins, alpha=0.55, label=f"{STRATEGY_LABEL[name]}: mean {a.mean():.2f} s, std {a.std(ddof=1):.2f} s")
        ax.set(xlabel=what, ylabel="CAVs")
        ax.legend()
    fig.suptitle("0.5 veh/s per lane")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def tradeoff(sweep_dir: Path, df: pd.DataFrame, key: str) -> pd.DataFrame:
    """Per parameter value: mean and std of the travel time and of the time in the zone
    (pooled over the seeds' CAVs), and the mean delay."""
    tt = travel_times(sweep_dir, df, key=key)
    zt = travel_times(sweep_dir, df, key=key, column="zone_time_s")
    rows = []
    for value in sorted(tt):
        rows.append({key: value, "travel_time_mean_s": float(tt[value].mean()), "travel_time_std_s": float(tt[value].std(ddof=1)),
                     "zone_time_mean_s": float(zt[value].mean()), "zone_time_std_s": float(zt[value].std(ddof=1)),
                     "mean_delay_s": float(df[df[key] == value]["mean_delay_s"].mean()), "runs": int((df[key] == value).sum())})
    return pd.DataFrame(rows)


def plot_tradeoff(g: pd.DataFrame, key: str, path: Path, title: str) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(g["zone_time_std_s"], g["zone_time_mean_s"], marker="o")
    for _, r in g.iterrows():
        ax.annotate(f"{key.split('.')[-1]}={r[key]:g}", (r["zone_time_std_s"], r["zone_time_mean_s"]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set(xlabel="std of the time in the control zone (s) — fairness", ylabel="mean time in the control zone (s) — efficiency", title=title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_trajectories(sweep_dir: Path, df: pd.DataFrame, path: Path, *, lane: int = 0, span_s: float = 120.0) -> bool:
    plt = _plt()
    rows = [r for _, r in df.iterrows() if r["strategy"] in ("fifo", "dr")]
    rows = sorted(rows, key=lambda r: ORDER.index(r["strategy"]) * -1)
    if not rows:
        return False
    fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 4), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, row in zip(axes, rows):
        f = sweep_dir / "runs" / row["run_id"] / "trajectories.csv.gz"
        if not f.exists():
            continue
        tr = pd.read_csv(f)
        start = tr["t_s"].max() / 4  # a window a quarter into the run, past the start-up
        tr = tr[(tr["lane"] == lane) & tr["t_s"].between(start, start + span_s) & (tr["distance_to_stop_m"] >= 0)]
        for _, g in tr.groupby("vehicle_id"):
            ax.plot(g["t_s"], -g["distance_to_stop_m"], lw=0.9, color="tab:blue")
        ax.set(xlabel="time (s)", title=f"{STRATEGY_LABEL[row['strategy']]}: lane {lane}, seed {row['seed']}")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("position relative to the stop line (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


# ---- conclusions --------------------------------------------------------------------
def _winner_share(means: dict, col: int, who: str, among=paper.PAPER_STRATEGIES) -> tuple[int, int]:
    levels = sorted({lv for lv, _ in means})
    wins = total = 0
    for lv in levels:
        vals = {n: means[(lv, n)][col] for n in among if (lv, n) in means}
        if len(vals) == len(among):
            total += 1
            wins += int(min(vals, key=vals.get) == who)
    return wins, total


def build_report(root: Path, out: Path) -> dict:
    """Write report.md, the figures and conclusions.json for the sweeps found under `root`."""
    root, out = Path(root), Path(out)
    if not root.is_dir():
        raise CavsumoError(f"{root} is not a directory of sweeps")
    out.mkdir(parents=True, exist_ok=True)
    md = ["# Reproduction of Xu et al., cooperative driving strategies at signal-free intersections", "",
          "Our values: mean ± 95 % confidence interval over seeds (Student t); the paper's values beside them. "
          "Energy is ∫u² dt over the control zone, as in the paper. The delay compared with the paper's is the arrival at "
          "the conflict zone (the stop line) minus σ, the paper's written definition; where the runs have it, the delay to "
          "the conflict-zone exit (t_exit − σ) stands in the last column (the paper's ≈ 2.2 s at low demand looks like the "
          "time to cross a ≈ 30 m conflict zone: docs/reproduction.md).", ""]
    conclusions: dict = {}
    missing = []
    means_by: dict[str, dict] = {}
    for name, title, ref, key in (("table1", "Table I — symmetric intersection (250 m)", paper.TABLE_I, "demand.rate"),
                                  ("table2", "Table II — one approach 150 m", paper.TABLE_II, "demand.rate"),
                                  ("ew_short", "E/W approaches 150 m, N/S 250 m (paper Fig. 5)", {}, "demand.rate"),
                                  ("table3", "Table III — different arrival rates per lane (N,E,S,W)", paper.TABLE_III, "demand.rates_veh_h")):
        df = load_results(root / name)
        if df is None or df.empty:
            missing.append(name)
            continue
        table, means = rate_table(df, ref, key)
        means_by[name] = means
        md += [f"## {title}", "", table, ""]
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
            str(lv): m[(lv, "modified-fifo")][0] / m[(lv, "fifo")][0] for lv, n in m if n == "fifo" and (lv, "modified-fifo") in m}
    if "table2" in means_by:
        m = means_by["table2"]
        conclusions["modified_fifo_over_fifo_delay_ratio_one_short"] = {
            str(lv): m[(lv, "modified-fifo")][0] / m[(lv, "fifo")][0] for lv, n in m if n == "fifo" and (lv, "modified-fifo") in m}

    df = load_results(root / "computation_time")
    if df is not None and not df.empty:
        table = decisions_by_size(root / "computation_time", df)
        table.to_csv(out / "computation_time.csv", index=False)
        plot_computation(table, out / "computation_time.png")
        overall = {n: float(table[table["strategy"] == n]["wall_ms"].mean()) for n in table["strategy"].unique()}
        seqs = {n: float(table[(table["strategy"] == n) & (table["decisions"] >= 5)]["sequences"].mean()) for n in table["strategy"].unique()}
        conclusions["decision_ms_mean"] = overall
        conclusions["sequences_mean"] = seqs
        md += ["## Computation time (paper Fig. 6)", "",
               "Decisions in SUMO at 450 veh/h/lane, grouped by the number of CAVs in the zone (time-driven strategies at their "
               "replanning instants). Per-size table: `computation_time.csv`.", "",
               "| strategy | mean decision time (ms) | mean sequences per decision |", "|---|---|---|"]
        md += [f"| {STRATEGY_LABEL.get(n, n)}{_flag(_unsafe(df[df['strategy'] == n]))} | {overall[n]:.3f} | {seqs[n]:.1f} |"
               for n in ORDER if n in overall]
        md += ["", "![computation time](computation_time.png)", ""]
    else:
        missing.append("computation_time")

    df = load_results(root / "fairness")
    if df is not None and not df.empty:
        tt = travel_times(root / "fairness", df)
        zt = travel_times(root / "fairness", df, column="zone_time_s")
        fig_path = out / "fairness_travel_times.png"
        plot_fairness(tt, zt, fig_path)
        md += ["## Fairness (paper §V, Fig. 7)", "",
               "Travel time from the intended depart (the point-queue wait included, as defined here) and time in the control "
               "zone. At 0.5 veh/s per lane the point queue grows for the whole run, so the first is dominated by when a CAV "
               "arrived; the second shows how the strategy treats the CAVs in the zone.", "",
               "| strategy | travel time mean / std (s), ours | time in zone mean / std (s), ours | travel time mean / std, paper |", "|---|---|---|---|"]
        for n in ("fifo", "dr"):
            if n in tt:
                p = paper.FAIRNESS[n]
                md.append(f"| {STRATEGY_LABEL[n]}{_flag(_unsafe(df[df['strategy'] == n]))} | {tt[n].mean():.2f} / {tt[n].std(ddof=1):.2f} | {zt[n].mean():.2f} / {zt[n].std(ddof=1):.2f} | {p[0]:.2f} / {p[1]:.2f} |")
        md += ["", f"![fairness]({fig_path.name})", ""]
        conclusions["fairness_travel_time"] = {n: [float(a.mean()), float(a.std(ddof=1))] for n, a in tt.items()}
        conclusions["fairness_zone_time"] = {n: [float(a.mean()), float(a.std(ddof=1))] for n, a in zt.items()}
    else:
        missing.append("fairness")
    for name, key, title in (("dr_alpha", "strategy.alpha", "DR balancing factor α (paper Fig. 8)"),
                             ("mcts_beta", "strategy.beta", "MCTS fairness penalty β (paper §V)")):
        df = load_results(root / name)
        if df is None or df.empty:
            missing.append(name)
            continue
        g = tradeoff(root / name, df, key)
        plot_tradeoff(g, key, out / f"{name}.png", title)
        md += [f"## {title}", "", f"| {key.split('.')[-1]} | time in zone mean / std (s) | travel time mean / std (s) | mean delay (s) | runs |",
               "|---|---|---|---|---|"]
        md += [f"| {r[key]:g}{_flag(_unsafe(df[df[key] == r[key]]))} | {r['zone_time_mean_s']:.2f} / {r['zone_time_std_s']:.2f} | {r['travel_time_mean_s']:.2f} / "
               f"{r['travel_time_std_s']:.2f} | {r['mean_delay_s']:.3f} | {int(r['runs'])} |" for _, r in g.iterrows()]
        md += ["", f"![{name}]({name}.png)", ""]
        conclusions[f"{name}_tradeoff"] = g[[key, "zone_time_mean_s", "zone_time_std_s", "travel_time_mean_s", "travel_time_std_s"]].values.tolist()
    df = load_results(root / "trajectories")
    if df is not None and not df.empty and plot_trajectories(root / "trajectories", df, out / "trajectories.png"):
        md += ["## Time–space trajectories on one lane (paper Fig. 3)", "", "![trajectories](trajectories.png)", ""]
    else:
        missing.append("trajectories")
    unsafe = {}
    for sweep in sorted(p for p in root.iterdir() if (p / "results.csv").exists()):
        n = _unsafe(pd.read_csv(sweep / "results.csv"))
        if n:
            unsafe[sweep.name] = n
    conclusions["unsafe_runs"] = unsafe
    if unsafe:
        md[3:3] = ["> **⚠ Unsafe runs.** SUMO detected collisions in " + ", ".join(f"{n} run(s) of {k}" for k, n in unsafe.items())
                   + ". Their numbers are included and every aggregate built from them is marked ⚠; they are not a clean "
                   "comparison (docs/reliability.md).", ""]
    if missing:
        md += ["## Not in this report", "", "No results found for: " + ", ".join(missing) + ".", ""]
    (out / "report.md").write_text("\n".join(md), encoding="utf-8")
    (out / "conclusions.json").write_text(json.dumps(conclusions, indent=2, default=str) + "\n", encoding="utf-8")
    return conclusions


def plot_run(run_dir: Path, out: Path | None = None) -> list[Path]:
    """Single-run figures: delay per CAV, decision time vs CAVs, trajectories (if recorded)."""
    run_dir = Path(run_dir)
    if not (run_dir / "vehicles.csv").exists():
        raise CavsumoError(f"{run_dir} is not a run directory (no vehicles.csv)")
    out = Path(out) if out else run_dir / "figures"
    out.mkdir(parents=True, exist_ok=True)
    plt = _plt()
    written = []
    v = pd.read_csv(run_dir / "vehicles.csv")
    v = v[v["crossed"]]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    ax1.plot(v["t_enter_zone_s"], v["delay_s"], ".", ms=3)
    ax1.set(xlabel="control-zone entry (s)", ylabel="delay (s)", title="delay per CAV")
    ax2.hist(v["travel_time_s"], bins=40)
    ax2.set(xlabel="travel time (s)", ylabel="CAVs", title="travel times")
    fig.tight_layout()
    fig.savefig(out / "vehicles.png", dpi=110)
    plt.close(fig)
    written.append(out / "vehicles.png")
    dec = pd.read_csv(run_dir / "decisions.csv")
    if len(dec):
        fig, ax = plt.subplots(figsize=(6, 4))
        for reason, g in dec.groupby("reason"):
            ax.plot(g["n_vehicles"], g["wall_ms"], ".", ms=3, label=reason)
        ax.set(xlabel="CAVs in the zone", ylabel="decision time (ms)", yscale="log", title="strategy decisions")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "decisions.png", dpi=110)
        plt.close(fig)
        written.append(out / "decisions.png")
    traj = run_dir / "trajectories.csv.gz"
    if traj.exists():
        tr = pd.read_csv(traj)
        lanes = sorted(tr["lane"].unique())
        fig, axes = plt.subplots(len(lanes), 1, figsize=(10, 2.2 * len(lanes)), sharex=True)
        for ax, lane in zip(np.atleast_1d(axes), lanes):
            for _, g in tr[(tr["lane"] == lane) & (tr["distance_to_stop_m"] >= 0)].groupby("vehicle_id"):
                ax.plot(g["t_s"], -g["distance_to_stop_m"], lw=0.7)
            ax.set(ylabel=f"lane {lane} (m)")
        np.atleast_1d(axes)[-1].set_xlabel("time (s)")
        fig.tight_layout()
        fig.savefig(out / "trajectories.png", dpi=110)
        plt.close(fig)
        written.append(out / "trajectories.png")
    return written
