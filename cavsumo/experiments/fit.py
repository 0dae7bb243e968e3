"""The fit of a sweep to Table I: for each combination of the parameters other than strategy and
rate, how far its means are from the paper's (fit.csv, its markdown table, score heatmaps).

It is how a profile's settings were chosen (docs/reproduction.md); it only means something for
Table I's geometry.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from cavsumo.experiments import paper_values as paper
from cavsumo.experiments.plots import pyplot, save_figure
from cavsumo.experiments.stats import abs_stats, groups, rate_key, rel_err, show
from cavsumo.experiments.study import DELAYS

FIT_COLUMNS = (
    "cells",
    "delay_stop_line_err_pct",
    "delay_exit_err_pct",
    "energy_err_pct",
    "score_stop_line_pct",
    "score_exit_pct",
)


def fit_others(params: list[str]) -> list[str]:
    """The swept parameters a fit is over: all but seed, strategy and rate."""
    return [p for p in params if p not in ("seed", "strategy", "demand.rate")]


def fit_table(means: pd.DataFrame, params: list[str], *, compared: str = "stop_line") -> pd.DataFrame | None:
    """Fit of each combination of the parameters other than strategy and rate to Table I: mean
    |ours/paper − 1| (in %) over the Table I cells present (paper strategies only) for both delays
    and the energy, and the scores mean(delay error, energy error) per delay definition; best first
    by the compared delay's score. None when the sweep does not sweep strategy, demand.rate and
    something else, or has none of Table I's cells."""
    keys = [p for p in params if p != "seed"]
    others = fit_others(params)
    if "strategy" not in keys or "demand.rate" not in keys or not others:
        return None
    rows = []
    for values, g in groups(means, others):
        cells = []
        for _, r in g.iterrows():
            ref = paper.TABLE_I.get((rate_key(r["demand.rate"], "demand.rate"), r["strategy"]))
            if ref is None or r["strategy"] not in paper.PAPER_STRATEGIES:
                continue
            cells.append(
                {
                    "stop_line": rel_err(r.get("mean_delay_s"), ref[0]),
                    "exit": rel_err(r.get("mean_delay_exit_s"), ref[0]),
                    "energy": rel_err(r.get("mean_energy"), ref[1]),
                }
            )
        if not cells:
            continue
        row = {**values, "cells": len(cells)}
        for what, col in (
            ("stop_line", "delay_stop_line_err_pct"),
            ("exit", "delay_exit_err_pct"),
            ("energy", "energy_err_pct"),
        ):
            row[col] = abs_stats([c[what] for c in cells])[0]
        for delay in DELAYS:
            d, e = row[f"delay_{delay}_err_pct"], row["energy_err_pct"]
            row[f"score_{delay}_pct"] = (d + e) / 2 if d is not None and e is not None else None
        rows.append(row)
    if not rows:
        return None
    fit = pd.DataFrame(rows)
    return fit.sort_values(f"score_{compared}_pct", na_position="last", kind="stable").reset_index(drop=True)


def plot_fit(fit: pd.DataFrame, others: list[str], path: Path, *, score: str, title: str) -> bool:
    """Heatmap of a fit score over two parameters (annotated, in %); False when it has no number."""
    values = pd.to_numeric(fit[score], errors="coerce")
    if not values.notna().any():
        return False
    plt = pyplot()
    grid = fit.assign(_v=values).pivot_table(index=others[0], columns=others[1], values="_v", aggfunc="mean")
    fig, ax = plt.subplots(figsize=(1.2 * len(grid.columns) + 3, 0.6 * len(grid.index) + 2.5))
    data = grid.to_numpy(dtype=float)
    im = ax.imshow(data, cmap="viridis_r", aspect="auto")
    lo, hi = np.nanmin(data), np.nanmax(data)
    for (i, j), v in np.ndenumerate(data):
        if math.isfinite(v):  # dark text on the light (low) end of the map
            ax.text(
                j,
                i,
                f"{v:.1f}",
                ha="center",
                va="center",
                fontsize=8,
                color="black" if hi == lo or (v - lo) / (hi - lo) < 0.5 else "white",
            )
    ax.set_xticks(range(len(grid.columns)), [show(c) for c in grid.columns])
    ax.set_yticks(range(len(grid.index)), [show(c) for c in grid.index])
    ax.set(xlabel=others[1], ylabel=others[0], title=title)
    fig.colorbar(im, ax=ax, label="score (%), lower is closer")
    save_figure(fig, path, dpi=100)
    return True


def fit_figures(fit: pd.DataFrame, params: list[str], out: Path) -> list[tuple[Path, str]]:
    """One score heatmap per delay definition when exactly two parameters besides strategy and rate."""
    others = fit_others(params)
    if len(others) != 2:
        return []
    written = []
    for delay, (_, name) in DELAYS.items():
        path = out / f"fit_score_{delay}.png"
        if plot_fit(fit, others, path, score=f"score_{delay}_pct", title=f"fit to Table I, delay at the {name}"):
            written.append((path, f"fit score to Table I (delay at the {name}) over {others[0]} and {others[1]}"))
    return written


def fit_section(
    fit: pd.DataFrame, params: list[str], out: Path, *, link: str, heading: str, compared: str
) -> tuple[list[str], list[dict]]:
    """Markdown of a sweep's fit to Table I (table, heatmaps) and its rows as JSON-ready dicts;
    writes fit.csv and the heatmaps to `out`, linked from report.md as `link` + file name."""
    others = fit_others(params)
    fit.to_csv(out / "fit.csv", index=False)
    cols = others + list(FIT_COLUMNS)
    md = [
        f"{heading}# Fit to Table I",
        "",
        "Per combination of " + ", ".join(f"`{o}`" for o in others) + ": mean |ours/paper − 1| (%) over the Table I "
        "cells present (rate, strategy; paper strategies only) of the delay at the stop line, the delay to the "
        "conflict-zone exit and the energy; score = mean of (delay error, energy error) per delay definition. "
        f"Sorted by the score with the compared delay ({DELAYS[compared][1]}), best first; also `{link}fit.csv`. "
        "The score is only meaningful for Table I's geometry (symmetric 250 m cross, the same rate on every approach): "
        "a sweep on another geometry is not Table I's experiment.",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    for _, r in fit.iterrows():
        md.append(
            "| "
            + " | ".join(
                show(r[c])
                if c in others
                else str(int(r[c]))
                if c == "cells"
                else ("–" if r[c] is None or not math.isfinite(float(r[c])) else f"{float(r[c]):.1f}")
                for c in cols
            )
            + " |"
        )
    md.append("")
    for path, caption in fit_figures(fit, params, out):
        md += [f"![{caption}]({link}{path.name})", ""]
    return md, _records(fit)


def _records(df: pd.DataFrame) -> list[dict]:
    """Rows as JSON-ready dicts (NaN as null, numpy scalars as Python numbers)."""
    out = []
    for row in df.to_dict(orient="records"):
        out.append(
            {
                k: (None if isinstance(v, float) and math.isnan(v) else v.item() if hasattr(v, "item") else v)
                for k, v in row.items()
            }
        )
    return out
