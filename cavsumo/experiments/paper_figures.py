"""The paper study's figures and the per-CAV numbers they draw: delay and energy against the
arrival rate (Tables I–III, Fig. 5), computation time (Fig. 6), fairness (Fig. 7), the α/β
trade-offs (Fig. 8, §V) and time–space trajectories (Fig. 3)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from cavsumo.experiments.plots import pyplot, save_figure
from cavsumo.experiments.stats import ORDER, STRATEGY_LABEL, ci95


def plot_rates(df: pd.DataFrame, path: Path, title: str) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name in ORDER:
        rows = df[df["strategy"] == name]
        if rows.empty:
            continue
        rates = sorted(rows["demand.rate"].unique())
        for ax, col in zip(axes, ("mean_delay_s", "mean_energy")):
            stats = [ci95(rows[rows["demand.rate"] == r][col].to_numpy()) for r in rates]
            ax.errorbar(
                rates,
                [s[0] for s in stats],
                yerr=[s[1] for s in stats],
                marker="o",
                capsize=3,
                label=STRATEGY_LABEL[name],
            )
    axes[0].set(xlabel="arrival rate (veh/h/lane)", ylabel="average delay (s)", title=f"(a) delay — {title}")
    axes[1].set(xlabel="arrival rate (veh/h/lane)", ylabel="average energy ∫u² dt", title=f"(b) energy — {title}")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    save_figure(fig, path)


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
    return (
        all_dec.groupby(["strategy", "n_vehicles"])
        .agg(wall_ms=("wall_ms", "mean"), sequences=("sequences_evaluated", "mean"), decisions=("wall_ms", "size"))
        .reset_index()
    )


def plot_computation(table: pd.DataFrame, path: Path) -> None:
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for name in ORDER:
        rows = table[(table["strategy"] == name) & (table["decisions"] >= 5)]
        if rows.empty:
            continue
        ax1.plot(rows["n_vehicles"], rows["wall_ms"], marker=".", label=STRATEGY_LABEL[name])
        ax2.plot(rows["n_vehicles"], rows["sequences"], marker=".", label=STRATEGY_LABEL[name])
    ax1.set(
        xlabel="CAVs in the control zone", ylabel="computation time (ms)", yscale="log", title="(a) computation time"
    )
    ax2.set(
        xlabel="CAVs in the control zone",
        ylabel="crossing sequences considered",
        yscale="log",
        title="(b) sequences considered",
    )
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3, which="both")
        ax.legend()
    save_figure(fig, path)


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
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, data, what in (
        (axes[0], tt, "travel time incl. point queue (s)"),
        (axes[1], zt, "time in the control zone (s)"),
    ):
        bins = np.linspace(min(a.min() for a in data.values()), max(a.max() for a in data.values()), 50)
        for name in ("fifo", "dr"):
            if name in data:
                a = data[name]
                ax.hist(
                    a,
                    bins=bins,
                    alpha=0.55,
                    label=f"{STRATEGY_LABEL[name]}: mean {a.mean():.2f} s, std {a.std(ddof=1):.2f} s",
                )
        ax.set(xlabel=what, ylabel="CAVs")
        ax.legend()
    fig.suptitle("0.5 veh/s per lane")
    save_figure(fig, path)


def tradeoff(sweep_dir: Path, df: pd.DataFrame, key: str) -> pd.DataFrame:
    """Per parameter value: mean and std of the travel time and of the time in the zone
    (pooled over the seeds' CAVs), and the mean delay."""
    tt = travel_times(sweep_dir, df, key=key)
    zt = travel_times(sweep_dir, df, key=key, column="zone_time_s")
    rows = []
    for value in sorted(tt):
        rows.append(
            {
                key: value,
                "travel_time_mean_s": float(tt[value].mean()),
                "travel_time_std_s": float(tt[value].std(ddof=1)),
                "zone_time_mean_s": float(zt[value].mean()),
                "zone_time_std_s": float(zt[value].std(ddof=1)),
                "mean_delay_s": float(df[df[key] == value]["mean_delay_s"].mean()),
                "runs": int((df[key] == value).sum()),
            }
        )
    return pd.DataFrame(rows)


def plot_tradeoff(g: pd.DataFrame, key: str, path: Path, title: str) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(g["zone_time_std_s"], g["zone_time_mean_s"], marker="o")
    for _, r in g.iterrows():
        ax.annotate(
            f"{key.split('.')[-1]}={r[key]:g}",
            (r["zone_time_std_s"], r["zone_time_mean_s"]),
            textcoords="offset points",
            xytext=(4, 4),
            fontsize=8,
        )
    ax.set(
        xlabel="std of the time in the control zone (s) — fairness",
        ylabel="mean time in the control zone (s) — efficiency",
        title=title,
    )
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def plot_trajectories(sweep_dir: Path, df: pd.DataFrame, path: Path, *, lane: int = 0, span_s: float = 120.0) -> bool:
    plt = pyplot()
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
    save_figure(fig, path)
    return True
