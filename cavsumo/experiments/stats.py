"""What every report table is built from: a sweep's results, means with a 95 % confidence
interval, relative errors against the paper, the unsafe-run flag, and how values print.

Shared by the paper's tables (report.py), the report of any sweep (sweep_report.py) and the
fit to Table I (fit.py), so that a number reads the same wherever it stands.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

STRATEGY_LABEL = {"mcts": "MCTS", "dr": "DR", "modified-fifo": "modified FIFO", "fifo": "FIFO", "exact": "exact (ours)"}
ORDER = ("mcts", "dr", "modified-fifo", "fifo", "exact")
# two-sided 95 % Student t quantiles by degrees of freedom
_T95 = {
    1: 12.706,
    2: 4.303,
    3: 3.182,
    4: 2.776,
    5: 2.571,
    6: 2.447,
    7: 2.365,
    8: 2.306,
    9: 2.262,
    10: 2.228,
    12: 2.179,
    15: 2.131,
    20: 2.086,
    30: 2.042,
}


# ---- results.csv --------------------------------------------------------------------
def read_results(sweep_dir: Path) -> pd.DataFrame | None:
    """Every row of results.csv (failed runs too); None without the file."""
    path = sweep_dir / "results.csv"
    if not path.exists():
        return None
    try:
        return pd.read_csv(path)
    except pd.errors.EmptyDataError:  # a sweep with no run recorded yet
        return pd.DataFrame(columns=["run_id", "status", "error"])


def load_results(sweep_dir: Path) -> pd.DataFrame | None:
    """The finished runs of results.csv (complete or unsafe); None without the file."""
    df = read_results(sweep_dir)
    if df is None:
        return None
    if "status" not in df.columns:
        return df.iloc[0:0]
    return df[df["status"].isin(["complete", "unsafe"])]  # unsafe runs stay in, flagged in every table


def unsafe_runs(rows: pd.DataFrame) -> int:
    """How many of the runs SUMO saw a collision in."""
    return int((rows["status"] == "unsafe").sum()) if "status" in rows else 0


def unsafe_flag(n: int) -> str:
    """The mark an aggregate built from runs with collisions carries."""
    return f" ⚠ {n} unsafe" if n else ""


def groups(df: pd.DataFrame, keys: list[str]):
    """(values dict, rows) per combination of `keys` (one group when there is none)."""
    if not keys:
        yield {}, df
        return
    for values, rows in df.groupby(keys, dropna=False, sort=True):
        values = values if isinstance(values, tuple) else (values,)
        yield dict(zip(keys, values)), rows


# ---- numbers ------------------------------------------------------------------------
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


def rel_err(ours, ref: float) -> float:
    """Relative error ours/paper − 1 in %; NaN when either side is missing."""
    try:
        ours = float(ours)
    except (TypeError, ValueError):
        return math.nan
    return 100.0 * (ours / ref - 1.0) if math.isfinite(ours) and ref else math.nan


def abs_stats(values) -> tuple[float | None, float | None]:
    """Mean and max of |values| over the finite ones (None when there is none)."""
    a = np.abs(np.asarray(values, dtype=float))
    a = a[np.isfinite(a)]
    return (float(a.mean()), float(a.max())) if len(a) else (None, None)


def rate_key(level, key: str):
    """The paper tables' key for a level of `key` (an integer rate or a rate-set label)."""
    if key != "demand.rate":
        return str(level)
    try:
        value = float(level)
    except (TypeError, ValueError):
        return None
    return int(value) if value.is_integer() else None


# ---- how they print -----------------------------------------------------------------
def fmt_ci(mean: float, half: float, digits: int = 3) -> str:
    """Mean ± half-width to `digits` decimals (– for no number)."""
    return "–" if not math.isfinite(mean) else f"{mean:.{digits}f} ± {half:.{digits}f}"


def show(value) -> str:
    """A parameter value as a table cell or axis label shows it."""
    if isinstance(value, float):
        return "–" if math.isnan(value) else f"{value:g}"
    return str(value)
