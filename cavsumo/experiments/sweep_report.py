"""The report of any sweep, by parameter: per combination of the swept parameters (the seeds
aggregated) the mean ± 95 % CI of the main measures, as a table (by_parameter.csv), as figures
against each numeric parameter and, when the sweep has Table I's cells, its fit to Table I.

`plot_sweep` draws the same figures for `cavsumo plot SWEEP_DIR`.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import pandas as pd

from cavsumo.errors import CavsumoError
from cavsumo.experiments.fit import fit_figures, fit_section, fit_table
from cavsumo.experiments.plots import pyplot, save_figure
from cavsumo.experiments.stats import (
    STRATEGY_LABEL,
    ci95,
    fmt_ci,
    groups,
    load_results,
    read_results,
    show,
    unsafe_flag,
    unsafe_runs,
)
from cavsumo.experiments.study import load_study
from cavsumo.metrics.definitions import heading

# the measures of a sweep's table and figures: summary column, label with its unit
# (cavsumo.metrics.definitions, docs/measures.md), digits
MEASURES = tuple(
    (col, heading(col), digits)
    for col, digits in (
        ("mean_delay_s", 3),
        ("mean_delay_exit_s", 3),
        ("mean_energy", 4),
        ("travel_time_mean_s", 2),
        ("zone_time_mean_s", 2),
        ("vehicles_crossed", 1),
        ("collisions", 2),
        ("safety_interventions", 2),
        ("decision_ms_mean", 3),
    )
)
MAX_LINES = 10  # lines per sweep figure (combinations of the other parameters); more are left out and said so
MAX_BARS = 24


def swept_params(sweep_dir: Path, df: pd.DataFrame) -> list[str]:
    """The swept keys of a sweep, seed included (strategy and controller first): the columns of
    runs/index.csv, or, for sweeps written before it, the results.csv columns that are sweep keys
    (dotted `<section>.<field>` keys, seed, and strategy/controller when they vary)."""
    index = sweep_dir / "runs" / "index.csv"
    names: list[str] = []
    if index.exists():
        try:
            names = [c for c in pd.read_csv(index, nrows=0).columns if c not in ("run_id", "folder", "status", "error")]
        except pd.errors.EmptyDataError:
            names = []
    if not names:
        cols = list(df.columns)
        rest = cols[cols.index("error") + 1 :] if "error" in cols else cols
        names = [
            c for c in rest if "." in c or c == "seed" or (c in ("strategy", "controller") and df[c].nunique() > 1)
        ]
    names = [c for c in names if c in df.columns]
    return sorted(names, key=lambda c: (c not in ("strategy", "controller"), names.index(c)))


def _present(df: pd.DataFrame) -> list[tuple[str, str, int]]:
    """The measures with at least one number in `df`."""
    return [m for m in MEASURES if m[0] in df.columns and pd.to_numeric(df[m[0]], errors="coerce").notna().any()]


def sweep_means(df: pd.DataFrame, params: list[str]) -> pd.DataFrame:
    """Per combination of the swept parameters (the seeds aggregated): runs, unsafe runs, and the
    mean and 95 % CI half-width (`<measure>_ci95`) of every measure present."""
    keys = [p for p in params if p != "seed"]
    measures = _present(df)
    rows = []
    for values, g in groups(df, keys):
        row = {**values, "runs": len(g), "unsafe_runs": unsafe_runs(g)}
        for col, _, _ in measures:
            row[col], row[f"{col}_ci95"] = ci95(pd.to_numeric(g[col], errors="coerce").to_numpy())
        rows.append(row)
    return pd.DataFrame(rows)


def _line_label(values: dict) -> str:
    """A combination of parameter values as a legend or tick label."""
    return (
        ", ".join(
            STRATEGY_LABEL.get(v, v) if k == "strategy" else f"{k.split('.')[-1]}={show(v)}" for k, v in values.items()
        )
        or "all runs"
    )


def _slug(key: str) -> str:
    """A parameter key as a file name part."""
    return re.sub(r"[^A-Za-z0-9_]+", "_", key).strip("_")


def _numeric(series: pd.Series) -> bool:
    """Numbers on an axis (booleans and rate-set labels are categories)."""
    return series.dtype != bool and bool(pd.to_numeric(series, errors="coerce").notna().all())


def sweep_table(means: pd.DataFrame, params: list[str]) -> str:
    """Markdown table: one row per combination of the swept parameters, mean ± CI of each measure."""
    keys = [p for p in params if p != "seed"]
    measures = [m for m in MEASURES if m[0] in means.columns]
    head = keys + ["runs"] + [label for _, label, _ in measures]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in means.iterrows():
        cells = [show(r[k]) for k in keys] + [f"{int(r['runs'])}{unsafe_flag(int(r['unsafe_runs']))}"]
        cells += [fmt_ci(r[col], r[f"{col}_ci95"], digits) for col, _, digits in measures]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_sweep_figures(means: pd.DataFrame, params: list[str], out: Path) -> list[tuple[Path, str]]:
    """For each numeric swept parameter: every measure against it, one line per combination of
    the other swept parameters (at most MAX_LINES); without a numeric one, bars per combination.
    Returns (figure, caption) pairs."""
    plt = pyplot()
    keys = [p for p in params if p != "seed"]
    measures = [m for m in MEASURES if m[0] in means.columns]
    if not measures or means.empty:
        return []
    numeric = [k for k in keys if _numeric(means[k]) and means[k].nunique() > 1]
    ncols = min(3, len(measures))
    nrows = math.ceil(len(measures) / ncols)
    written = []
    for k in numeric:
        others = [o for o in keys if o != k]
        lines = list(groups(means, others))
        shown = lines[:MAX_LINES]
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.8 * ncols, 3.5 * nrows), squeeze=False)
        for ax, (col, label, _) in zip(axes.flat, measures):
            for values, g in shown:
                g = g.assign(_x=pd.to_numeric(g[k])).sort_values("_x")
                ax.errorbar(g["_x"], g[col], yerr=g[f"{col}_ci95"], marker="o", capsize=3, label=_line_label(values))
            ax.set(xlabel=k, ylabel=label)
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[len(measures) :]:
            ax.set_visible(False)
        axes.flat[0].legend(fontsize=7)
        path = save_figure(fig, out / f"sweep_{_slug(k)}.png", dpi=100)
        caption = f"the measures against {k}" + (f", one line per {', '.join(others)}" if others else "")
        if len(lines) > len(shown):
            caption += f" (the first {len(shown)} of {len(lines)} combinations)"
        written.append((path, caption))
    if not numeric:
        bars = list(means.head(MAX_BARS).iterrows())
        labels = [_line_label({k: r[k] for k in keys}) for _, r in bars]
        fig, axes = plt.subplots(
            nrows, ncols, figsize=(4.8 * ncols, 3.5 * nrows + 0.15 * max(len(s) for s in labels)), squeeze=False
        )
        for ax, (col, label, _) in zip(axes.flat, measures):
            ax.bar(range(len(bars)), [r[col] for _, r in bars], yerr=[r[f"{col}_ci95"] for _, r in bars], capsize=3)
            ax.set_xticks(range(len(bars)), labels, rotation=60, ha="right", fontsize=7)
            ax.set(ylabel=label)
            ax.grid(alpha=0.3, axis="y")
        for ax in list(axes.flat)[len(measures) :]:
            ax.set_visible(False)
        path = save_figure(fig, out / "sweep_measures.png", dpi=100)
        caption = "the measures per combination" + (
            f" (the first {len(bars)} of {len(means)})" if len(means) > len(bars) else ""
        )
        written.append((path, caption))
    return written


def _sweep_parts(
    sweep_dir: Path, *, compared: str
) -> tuple[pd.DataFrame, list[str], pd.DataFrame, pd.DataFrame | None] | None:
    """A sweep's finished runs, swept parameters, means per combination and fit (None: nothing finished)."""
    raw = read_results(sweep_dir)
    df = load_results(sweep_dir)
    if raw is None or df is None or df.empty:
        return None
    params = swept_params(sweep_dir, raw)
    means = sweep_means(df, params)
    return df, params, means, fit_table(means, params, compared=compared)


def sweep_section(
    sweep_dir: Path, *, name: str, out: Path, link: str, heading: str, compared: str
) -> tuple[list[str], dict]:
    """Markdown of one sweep (by-parameter table, figures, fit to Table I) and its conclusions;
    files go to `out`, linked from report.md as `link` + file name."""
    parts = _sweep_parts(sweep_dir, compared=compared)
    md = [f"{heading} Sweep `{name}`", ""]
    if parts is None:
        raw = read_results(sweep_dir)
        return md + [f"No finished run ({0 if raw is None else len(raw)} recorded, none complete).", ""], {"runs": 0}
    df, params, means, fit = parts
    out.mkdir(parents=True, exist_ok=True)
    keys = [p for p in params if p != "seed"]
    seeds = sorted(df["seed"].dropna().unique().tolist()) if "seed" in df.columns else []
    swept = ", ".join(f"`{k}` ({df[k].nunique(dropna=False)} values)" for k in keys) or "nothing but the seed"
    md += [
        f"{len(df)} finished runs. Swept: {swept}; seeds {', '.join(show(s) for s in seeds) or '–'} "
        f"(mean ± 95 % CI over them). Per combination: `{link}by_parameter.csv`. "
        + (
            f"Run folders by parameter: `{sweep_dir / 'runs' / 'index.csv'}`."
            if (sweep_dir / "runs" / "index.csv").exists()
            else "Run folders by parameter: their config.toml (a sweep written before runs/index.csv)."
        ),
        "",
        f"{heading}# Results by parameter",
        "",
        sweep_table(means, params),
        "",
    ]
    means.to_csv(out / "by_parameter.csv", index=False)
    for path, caption in plot_sweep_figures(means, params, out):
        md += [f"![{caption}]({link}{path.name})", ""]
    conclusions: dict = {"parameters": keys, "seeds": seeds, "combinations": len(means), "runs": len(df)}
    if fit is not None:
        fit_md, conclusions["fit"] = fit_section(fit, params, out, link=link, heading=heading, compared=compared)
        md += fit_md
    return md, conclusions


def plot_sweep(sweep_dir: Path, out: Path | None = None) -> list[Path]:
    """A sweep's figures (the report's: measures against each numeric parameter, the fit heatmaps)."""
    sweep_dir = Path(sweep_dir)
    parts = _sweep_parts(sweep_dir, compared=load_study(sweep_dir)["delay"])
    if parts is None:
        raise CavsumoError(f"{sweep_dir}: no finished run in results.csv")
    _, params, means, fit = parts
    out = Path(out) if out else sweep_dir / "figures"
    out.mkdir(parents=True, exist_ok=True)
    written = [p for p, _ in plot_sweep_figures(means, params, out)]
    if fit is not None:
        written += [p for p, _ in fit_figures(fit, params, out)]
    return written
