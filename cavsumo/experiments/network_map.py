"""The network map of a network run or sweep: the roads as thin grey lines and every controlled
junction as a dot coloured by its mean delay per junction passage, so that where a network's
delay is made shows at a glance (docs/networks.md, "The map").

- `junction_delays(summary)` / `junction_collisions(summary)`: the values a map of one run
  shows (pure, from summary.json's `junctions` list), so tests can check them;
- `sweep_maps(sweep_dir)`: the same per strategy over a sweep of network runs (mean over the
  seeds, at the highest demand level) with one colour scale for all of them;
- `draw_map(...)`, `plot_network_map(run_dir)`, `plot_sweep_maps(maps, out)`: the PNGs.

Junctions of the net that were left to SUMO are small hollow circles; a junction where SUMO saw
a collision has a red ring.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from cavsumo.experiments.plots import pyplot, save_figure
from cavsumo.experiments.stats import ORDER, STRATEGY_LABEL, load_results, read_results, show
from cavsumo.network.sumonet import read_net

COLORBAR_LABEL = "mean delay per junction passage (s)"
CMAP = "viridis"
DPI = 100
# junction types drawn as "left to SUMO" when not controlled (dead ends and internal nodes are not junctions)
_NOT_JUNCTIONS = {"dead_end", "internal"}


# ---- the values ---------------------------------------------------------------------
def _num(value) -> float:
    """A summary number (None when nothing was measured) as a float, NaN for none."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return math.nan
    return x


def junction_delays(summary: dict) -> dict[str, float]:
    """{junction: mean_delay_s} of every controlled junction of a network run's summary (NaN
    where no CAV crossed it): the colour values of its map."""
    return {str(j["junction"]): _num(j.get("mean_delay_s")) for j in summary.get("junctions") or []}


def junction_collisions(summary: dict) -> dict[str, int]:
    """{junction: SUMO collisions attributed to it} of a network run's summary (the red rings)."""
    return {str(j["junction"]): int(j.get("collisions") or 0) for j in summary.get("junctions") or []}


def read_summary(run_dir: Path) -> dict | None:
    """A run directory's summary.json when it is a network run's (has a `junctions` list), else None."""
    path = Path(run_dir) / "summary.json"
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) and summary.get("junctions") else None


def run_net(run_dir: Path) -> Path | None:
    """The network a run drove on: the signal-free copy in the run directory (net.xml, written by
    osm.signal_free), else the source net of its config.toml (a name of SUMO_NETS or a path)."""
    run_dir = Path(run_dir)
    if (run_dir / "net.xml").exists():
        return run_dir / "net.xml"
    copies = sorted(run_dir.glob("*.net.xml"))
    if copies:
        return copies[0]
    try:
        data = tomllib.loads((run_dir / "config.toml").read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return None
    from cavsumo.config import resolve_net

    resolve_net(data, run_dir)
    net = data.get("network", {}).get("net")
    return Path(net) if net and Path(net).exists() else None


@dataclass
class SweepMaps:
    """The maps of a sweep of network runs: per group (a strategy, plus any other swept parameter
    but the seed and the demand) the mean over its runs of each junction's mean delay, the
    collisions summed over them, the net, and the colour scale shared by all groups."""

    demand_key: str | None  # the swept demand parameter (None: one demand level)
    demand_level: object  # the level mapped (the highest), None without demand_key
    delays: dict[str, dict[str, float]] = field(default_factory=dict)
    collisions: dict[str, dict[str, int]] = field(default_factory=dict)
    runs: dict[str, int] = field(default_factory=dict)
    nets: dict[str, Path] = field(default_factory=dict)
    labels: dict[str, str] = field(default_factory=dict)  # group -> title ("DR", "DR, alpha=0.1")
    scale: tuple[float, float] = (0.0, 1.0)


def _level_key(value):
    """A demand level as a sort key: a number, or a rate set "300,300,..." as its list of numbers."""
    try:
        return (0, [float(x) for x in str(value).strip("[]() ").split(",")])
    except ValueError:
        return (1, str(value))


def shared_scale(values) -> tuple[float, float]:
    """One colour scale for several maps: from min(0, lowest) to the highest finite value."""
    finite = [v for v in values if math.isfinite(v)]
    lo = min([0.0, *finite])
    hi = max(finite) if finite else 1.0
    return lo, hi if hi > lo else lo + 1.0


def group_label(values: dict) -> str:
    """A group of a sweep (strategy and other swept values) as a title."""
    return (
        ", ".join(
            STRATEGY_LABEL.get(v, str(v)) if k == "strategy" else f"{k.split('.')[-1]}={show(v)}"
            for k, v in values.items()
        )
        or "all runs"
    )


def group_slug(values: dict) -> str:
    """A group of a sweep as a file name part: the strategy name, then key=value of the others."""
    parts = [str(v) if k == "strategy" else f"{k.split('.')[-1]}_{show(v)}" for k, v in values.items()]
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", "_".join(parts)).strip("_") or "all"


def sweep_maps(sweep_dir: Path) -> SweepMaps | None:
    """The per-strategy junction delays of a sweep of network runs (None: no finished network run).

    Runs that failed, and runs whose summary.json has no `junctions` table, are skipped. With
    several demand levels (a swept `demand.*` key) only the highest is mapped; the other swept
    parameters but the seed make the groups (one map per strategy in the usual case)."""
    from cavsumo.experiments.sweep_report import swept_params

    sweep_dir = Path(sweep_dir)
    raw, df = read_results(sweep_dir), load_results(sweep_dir)
    if raw is None or df is None or df.empty or "run_id" not in df.columns:
        return None
    df = df.astype({"run_id": str})
    folders = {str(r): sweep_dir / "runs" / str(r) for r in raw.get("run_id", pd.Series(dtype=str)).astype(str)}
    summaries = {rid: read_summary(folders[rid]) for rid in df["run_id"] if rid in folders}
    df = df[df["run_id"].map(lambda r: summaries.get(r) is not None)]
    if df.empty:
        return None
    params = [p for p in swept_params(sweep_dir, raw) if p != "seed"]
    demand = [p for p in params if p.startswith("demand.") and df[p].nunique(dropna=False) > 1]
    demand_key = demand[0] if demand else None
    level = None
    if demand_key:
        level = max(df[demand_key].dropna().unique(), key=_level_key)
        level = level.item() if hasattr(level, "item") else level  # a plain number for conclusions.json
        df = df[df[demand_key] == level]
    keys = [p for p in params if p != demand_key]
    if "strategy" not in keys and "strategy" in df.columns and df["strategy"].nunique() > 1:
        keys = ["strategy", *keys]
    maps = SweepMaps(demand_key=demand_key, demand_level=level)
    grouped = df.groupby(keys, dropna=False, sort=False) if keys else [((), df)]
    order = {name: i for i, name in enumerate(ORDER)}
    groups = []
    for values, rows in grouped:
        values = values if isinstance(values, tuple) else (values,)
        groups.append((dict(zip(keys, values)), rows))
    groups.sort(key=lambda g: (order.get(g[0].get("strategy"), len(order)), group_slug(g[0])))
    for values, rows in groups:
        slug = group_slug(values)
        per_run = [summaries[r] for r in rows["run_id"]]
        table = pd.DataFrame([junction_delays(s) for s in per_run])
        maps.delays[slug] = {j: float(np.nanmean(table[j])) if table[j].notna().any() else math.nan for j in table}
        crashes = pd.DataFrame([junction_collisions(s) for s in per_run]).fillna(0)
        maps.collisions[slug] = {j: int(crashes[j].sum()) for j in crashes}
        maps.runs[slug] = len(per_run)
        net = next((n for n in (run_net(folders[r]) for r in rows["run_id"]) if n is not None), None)
        if net is not None:
            maps.nets[slug] = net
        maps.labels[slug] = group_label(values)
    maps.scale = shared_scale(v for d in maps.delays.values() for v in d.values())
    return maps


# ---- the drawing --------------------------------------------------------------------
def _draw(ax, net, delays: dict[str, float], collisions: dict[str, int], norm, cmap, *, fontsize: float = 7):
    """Roads, left-to-SUMO junctions and the controlled junctions coloured by delay, on one axes."""
    from matplotlib.collections import LineCollection

    lines = [np.asarray(e.getShape(), dtype=float) for e in net.getEdges(withInternal=False) if len(e.getShape()) > 1]
    ax.add_collection(LineCollection(lines, colors="0.6", linewidths=0.8, zorder=1))
    nodes = {n.getID(): n for n in net.getNodes()}
    others = [n.getCoord() for i, n in nodes.items() if i not in delays and n.getType() not in _NOT_JUNCTIONS]
    if others:
        xy = np.asarray(others, dtype=float)[:, :2]
        ax.scatter(xy[:, 0], xy[:, 1], s=18, facecolors="none", edgecolors="0.45", linewidths=0.8, zorder=2)
    for j, value in delays.items():
        if j not in nodes:
            continue
        x, y = nodes[j].getCoord()[:2]
        face = cmap(norm(value)) if math.isfinite(value) else "white"
        ax.scatter([x], [y], s=110, c=[face], edgecolors="black", linewidths=0.7, zorder=3)
        if collisions.get(j):
            ax.scatter([x], [y], s=330, facecolors="none", edgecolors="red", linewidths=2.0, zorder=4)
        off = 9 if collisions.get(j) else 5
        ax.annotate(j, (x, y), xytext=(off, off), textcoords="offset points", fontsize=fontsize, zorder=5)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.margins(0.04)
    ax.set_xticks([])
    ax.set_yticks([])


def draw_map(
    net: Path,
    delays: dict[str, float],
    out: Path,
    *,
    collisions: dict[str, int] | None = None,
    title: str = "",
    scale: tuple[float, float] | None = None,
) -> Path:
    """Write the map of `net` with `delays` ({junction: s}) as a PNG at `out` and return `out`."""
    plt = pyplot()
    from matplotlib.colors import Normalize

    cmap = plt.get_cmap(CMAP)
    norm = Normalize(*(scale or shared_scale(delays.values())))
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    _draw(ax, read_net(net, internal=False), delays, collisions or {}, norm, cmap)
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.8, label=COLORBAR_LABEL)
    ax.set_title(title, fontsize=9)
    _legend(ax, delays, collisions or {})
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, Path(out), dpi=DPI)


def _legend(ax, delays: dict[str, float], collisions: dict[str, int]) -> None:
    """What the markers mean, under the map."""
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], ls="none", marker="o", ms=8, mfc="0.7", mec="black", label="controlled"),
        Line2D([], [], ls="none", marker="o", ms=4, mfc="none", mec="0.45", label="left to SUMO"),
    ]
    if not all(math.isfinite(v) for v in delays.values()):
        handles.append(Line2D([], [], ls="none", marker="o", ms=8, mfc="white", mec="black", label="no CAV crossed"))
    if any(collisions.values()):
        handles.append(Line2D([], [], ls="none", marker="o", ms=11, mfc="none", mec="red", mew=2, label="collisions"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.01), ncol=4, fontsize=7, frameon=False)


def plot_network_map(run_dir: Path, out: Path | None = None) -> Path | None:
    """`cavsumo plot RUN_DIR` of a network run: OUT/network_map.png (None: not a network run, or its net is gone)."""
    run_dir = Path(run_dir)
    summary = read_summary(run_dir)
    net = run_net(run_dir)
    if summary is None or net is None:
        return None
    out = Path(out) if out else run_dir / "figures"
    title = (
        f"{summary.get('network', net.name)}: {STRATEGY_LABEL.get(summary.get('strategy'), summary.get('strategy'))}, "
        f"seed {summary.get('seed')}, {show(_num(summary.get('duration_s')))} s, "
        f"{len(summary['junctions'])} junctions controlled"
    )
    return draw_map(
        net, junction_delays(summary), out / "network_map.png", collisions=junction_collisions(summary), title=title
    )


def demand_note(maps: SweepMaps) -> str:
    """Which demand level a sweep's maps show ("" with one level)."""
    return f"{maps.demand_key} = {show(maps.demand_level)} (the highest)" if maps.demand_key else ""


def plot_sweep_maps(maps: SweepMaps, out: Path, *, name: str = "") -> list[Path]:
    """One map per group of a sweep (out/map_<group>.png) on the shared colour scale, and all of
    them side by side with one colour bar (out/network_maps.png; the last path)."""
    plt = pyplot()
    from matplotlib.colors import Normalize

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    labels = maps.labels
    note = demand_note(maps)
    written = []
    drawn = [slug for slug in maps.delays if slug in maps.nets]
    for slug in drawn:
        title = ", ".join(x for x in (name, labels.get(slug, slug), note, f"mean over {maps.runs[slug]} run(s)") if x)
        written.append(
            draw_map(
                maps.nets[slug],
                maps.delays[slug],
                out / f"map_{slug}.png",
                collisions=maps.collisions[slug],
                title=title,
                scale=maps.scale,
            )
        )
    if len(drawn) > 1:
        cmap, norm = plt.get_cmap(CMAP), Normalize(*maps.scale)
        cols = min(len(drawn), 3)
        rows = math.ceil(len(drawn) / cols)
        fig, axes = plt.subplots(
            rows, cols, figsize=(3.6 * cols + 0.8, 3.4 * rows), squeeze=False, layout="constrained"
        )
        for ax, slug in zip(axes.flat, drawn):
            net = read_net(maps.nets[slug], internal=False)
            _draw(ax, net, maps.delays[slug], maps.collisions[slug], norm, cmap, fontsize=6)
            ax.set_title(labels.get(slug, slug), fontsize=9)
        for ax in list(axes.flat)[len(drawn) :]:
            ax.set_axis_off()
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=axes.ravel().tolist(), shrink=0.8,
                     label=COLORBAR_LABEL)  # fmt: skip
        crashes = any(v for c in maps.collisions.values() for v in c.values())
        runs = sorted(set(maps.runs.values()))
        parts = (
            name,
            note,
            f"mean over {'/'.join(map(str, runs))} run(s) each",
            "hollow circles: left to SUMO",
            "red ring: collisions" if crashes else "",
        )
        fig.suptitle(", ".join(x for x in parts if x), fontsize=9)
        path = out / "network_maps.png"
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        written.append(path)
    return written
