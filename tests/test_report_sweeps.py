"""`cavsumo report` and `cavsumo plot` on any sweep: tables by parameter, figures, runs/index.csv,
safety totals, the fit to Table I, and the paper tables' relative errors (checked by hand)."""

import json
import math
import re

import numpy as np
import pandas as pd
import pytest

from cavsumo.cli import main
from cavsumo.errors import CavsumoError
from cavsumo.experiments import paper_values as paper
from cavsumo.experiments.report import build_report, load_study
from cavsumo.experiments.sweep import load_sweep, run_sweep

SWEEP = """
[run]
duration_s = 90.0
[sweep]
seeds = [1, 2]
[sweep.grid]
strategy = ["fifo", "dr"]
"demand.rate" = [270, 450]
"network.conflict_zone_m" = [0.0, 30.0]
"""
T95_1 = 12.706  # Student t, 1 degree of freedom (2 seeds)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """One real sweep (16 short SUMO runs) shared by the tests."""
    root = tmp_path_factory.mktemp("sweeps")
    spec = root / "s.toml"
    spec.write_text(SWEEP)
    out = root / "mine"
    df = run_sweep(load_sweep(spec), out_dir=out, workers=2, progress=False)
    assert (df["status"] == "complete").all()
    return out


@pytest.fixture(scope="module")
def report(sweep, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return out, build_report(sweep, out)


def table_rows(text: str, header_start: str) -> list[list[str]]:
    """The body rows of the markdown table whose header starts with `header_start`, split into cells."""
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(header_start))
    rows = []
    for ln in lines[start + 2 :]:
        if not ln.startswith("|"):
            break
        rows.append([c.strip() for c in ln.strip("|").split("|")])
    return rows


def mean_half(cell: str) -> tuple[float, float]:
    m, h = cell.split(" ± ")
    return float(m), float(h)


@pytest.mark.sumo
def test_runs_index_finds_every_run_folder_by_its_parameters(sweep):
    index = pd.read_csv(sweep / "runs" / "index.csv")
    results = pd.read_csv(sweep / "results.csv")
    assert len(index) == 16 and list(index.columns) == [
        "run_id",
        "folder",
        "demand.rate",
        "network.conflict_zone_m",
        "seed",
        "strategy",
        "status",
    ]
    assert (index["status"] == "complete").all()
    assert len(index.groupby(["strategy", "demand.rate", "network.conflict_zone_m", "seed"])) == 16
    merged = index.merge(results, on="run_id", suffixes=("", "_r"))
    for key in ("demand.rate", "network.conflict_zone_m", "seed", "strategy"):
        assert (merged[key] == merged[f"{key}_r"]).all()
    for _, row in index.iterrows():
        folder = sweep / row["folder"]
        assert folder.is_dir() and row["folder"] == f"runs/{row['run_id']}"
        config = (folder / "config.toml").read_text()
        assert (
            f'name = "{row["strategy"]}"' in config and f"conflict_zone_m = {row['network.conflict_zone_m']}" in config
        )
    assert not list(sweep.glob(".*.tmp"))  # written atomically


@pytest.mark.sumo
def test_report_on_a_sweep_tables_every_combination(sweep, report):
    out, conclusions = report
    text = (out / "report.md").read_text()
    results = pd.read_csv(sweep / "results.csv")
    rows = table_rows(text, "| strategy | demand.rate | network.conflict_zone_m | runs |")
    assert len(rows) == 8
    head = next(ln for ln in text.splitlines() if ln.startswith("| strategy | demand.rate |"))
    cols = [c.strip() for c in head.strip("|").split("|")]
    for cells in rows:
        strategy, rate, zone, runs = cells[0], float(cells[1]), float(cells[2]), int(cells[3])
        sub = results[
            (results["strategy"] == strategy)
            & (results["demand.rate"] == rate)
            & (results["network.conflict_zone_m"] == zone)
        ]
        assert runs == len(sub) == 2
        for col, label in (
            ("mean_delay_s", "delay at the stop line (s)"),
            ("mean_delay_exit_s", "delay to conflict-zone exit (s)"),
            ("mean_energy", "energy ∫u² dt (m²/s³)"),
            ("vehicles_crossed", "CAVs crossed"),
        ):
            mean, half = mean_half(cells[cols.index(label)])
            values = sub[col].to_numpy()
            assert mean == pytest.approx(values.mean(), abs=0.051), (label, cells)
            assert half == pytest.approx(T95_1 * values.std(ddof=1) / math.sqrt(2), abs=0.051), (label, cells)
    for fig in ("sweep_demand_rate.png", "sweep_network_conflict_zone_m.png"):
        assert (out / fig).stat().st_size > 10_000 and f"]({fig})" in text
    # safety totals: the sums over results.csv, on top of the report
    total = conclusions["safety"]["total"]
    assert total == {
        "runs": 16,
        "failed_runs": 0,
        "unsafe_runs": 0,
        "vehicles_crossed": int(results["vehicles_crossed"].sum()),
        "collisions": int(results["collisions"].sum()),
        "safety_interventions": int(results["safety_interventions"].sum()),
    }
    assert conclusions["safety"]["per_sweep"] == {"mine": total}
    assert text.index("## Safety across the study") < text.index("### Results by parameter")
    assert f"| **total** | 16 | 0 | 0 | {total['vehicles_crossed']} | {total['collisions']} |" in text
    assert json.loads((out / "conclusions.json").read_text())["safety"]["total"] == total


@pytest.mark.sumo
def test_fit_to_table_one_recomputes_from_the_means(sweep, report):
    out, conclusions = report
    text = (out / "report.md").read_text()
    assert "### Fit to Table I" in text and "only meaningful for Table I's geometry" in text
    fit = pd.read_csv(out / "fit.csv")
    assert len(fit) == 2 and sorted(fit["network.conflict_zone_m"]) == [0.0, 30.0]
    means = (
        pd.read_csv(sweep / "results.csv")
        .groupby(["network.conflict_zone_m", "strategy", "demand.rate"])[
            ["mean_delay_s", "mean_delay_exit_s", "mean_energy"]
        ]
        .mean()
    )
    for _, row in fit.iterrows():
        errs = {"stop": [], "exit": [], "energy": []}
        for (zone, strategy, rate), m in means.iterrows():
            if zone != row["network.conflict_zone_m"]:
                continue
            d, e = paper.TABLE_I[(int(rate), strategy)]
            errs["stop"].append(abs(m["mean_delay_s"] / d - 1) * 100)
            errs["exit"].append(abs(m["mean_delay_exit_s"] / d - 1) * 100)
            errs["energy"].append(abs(m["mean_energy"] / e - 1) * 100)
        assert row["cells"] == 4
        assert row["delay_stop_line_err_pct"] == pytest.approx(np.mean(errs["stop"]))
        assert row["delay_exit_err_pct"] == pytest.approx(np.mean(errs["exit"]))
        assert row["energy_err_pct"] == pytest.approx(np.mean(errs["energy"]))
        assert row["score_stop_line_pct"] == pytest.approx((np.mean(errs["stop"]) + np.mean(errs["energy"])) / 2)
        assert row["score_exit_pct"] == pytest.approx((np.mean(errs["exit"]) + np.mean(errs["energy"])) / 2)
    assert list(fit["score_stop_line_pct"]) == sorted(fit["score_stop_line_pct"])  # best first
    assert [r["network.conflict_zone_m"] for r in conclusions["fit"]] == list(fit["network.conflict_zone_m"])
    assert len(table_rows(text, "| network.conflict_zone_m | cells |")) == 2


@pytest.mark.sumo
def test_cli_plot_on_a_sweep_and_errors_on_nothing(sweep, tmp_path, capsys):
    assert main(["plot", str(sweep), "--out", str(tmp_path / "figs")]) == 0
    printed = capsys.readouterr().out.split()
    assert sorted(p.split("/")[-1] for p in printed) == ["sweep_demand_rate.png", "sweep_network_conflict_zone_m.png"]
    assert all((tmp_path / "figs" / p.split("/")[-1]).stat().st_size > 10_000 for p in printed)
    empty = tmp_path / "empty"
    (empty / "sub").mkdir(parents=True)
    assert main(["report", str(empty), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "no results.csv found under" in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()
    assert main(["plot", str(empty)]) == 2
    err = capsys.readouterr().err
    assert "nor a sweep directory" in err and err.count("\n") == 1


def crafted(path, rows):
    """A sweep directory with only a results.csv (enough for the report's tables)."""
    path.mkdir(parents=True)
    pd.DataFrame(rows).to_csv(path / "results.csv", index=False)
    return path


def summary(**values):
    base = {
        "run_id": "x",
        "status": "complete",
        "error": "",
        "vehicles_crossed": 10,
        "collisions": 0,
        "safety_interventions": 0,
    }
    return {**base, **values}


def test_a_directory_of_sweeps_reports_each_and_draws_the_fit_heatmaps(tmp_path):
    root = tmp_path / "mine"
    rows = []
    for i, (alpha, zone, strategy, rate, seed) in enumerate(
        (a, z, s, r, sd)
        for a in (0.0, 0.01)
        for z in (0.0, 30.0)
        for s in ("dr", "fifo")
        for r in (90, 450)
        for sd in (1, 2)
    ):
        d, e = paper.TABLE_I[(rate, strategy)]
        k = 1 + alpha * 10 + zone / 100 + 0.01 * seed
        rows.append(
            summary(
                run_id=f"r{i}",
                strategy=strategy,
                **{"demand.rate": rate, "network.conflict_zone_m": zone, "strategy.alpha": alpha},
                seed=seed,
                mean_delay_s=d * k,
                mean_delay_exit_s=d * (k + 0.2),
                mean_energy=e * k,
                collisions=1 if i == 3 else 0,
            )
        )
    rows[3]["status"] = "unsafe"
    crafted(root / "a", rows)
    crafted(
        root / "b",
        [
            summary(run_id="b1", strategy="fifo", seed=1, **{"demand.rate": 180}, mean_delay_s=1.0, mean_energy=0.1),
            summary(run_id="b2", strategy="fifo", seed=2, **{"demand.rate": 360}, mean_delay_s=2.0, mean_energy=0.2),
            {"run_id": "b3", "status": "failed", "error": "boom", "strategy": "fifo", "seed": 3, "demand.rate": 360},
        ],
    )
    out = tmp_path / "report"
    conclusions = build_report(root, out)
    text = (out / "report.md").read_text()
    assert "### Sweep `a`" in text and "### Sweep `b`" in text and "Not in this report" not in text
    assert conclusions["safety"]["per_sweep"]["b"] == {
        "runs": 3,
        "failed_runs": 1,
        "unsafe_runs": 0,
        "vehicles_crossed": 20,
        "collisions": 0,
        "safety_interventions": 0,
    }
    assert conclusions["safety"]["total"]["collisions"] == 1 and conclusions["unsafe_runs"] == {"a": 1}
    assert "⚠ Unsafe runs" in text and "| 2 ⚠ 1 unsafe |" in text
    # sweep a: strategy, rate and two other parameters -> 4 fit rows, two heatmaps
    fit = pd.read_csv(out / "a" / "fit.csv")
    assert len(fit) == 4 and list(fit.columns[:2]) == ["network.conflict_zone_m", "strategy.alpha"]
    best = fit.iloc[0]
    assert (best["network.conflict_zone_m"], best["strategy.alpha"]) == (0.0, 0.0)
    # by hand: every cell is off by k − 1 = 1.5 % (seeds 1, 2), delay and energy alike
    assert best["delay_stop_line_err_pct"] == pytest.approx(1.5) and best["score_stop_line_pct"] == pytest.approx(1.5)
    for delay in ("stop_line", "exit"):
        assert (out / "a" / f"fit_score_{delay}.png").stat().st_size > 5_000
    assert [r["sweep"] for r in conclusions["fit"]] == ["a"] * 4
    assert (out / "b" / "sweep_demand_rate.png").stat().st_size > 5_000 and "](b/sweep_demand_rate.png)" in text
    assert (
        len(table_rows(text.split("### Sweep `b`")[1], "| demand.rate | runs |")) == 2
    )  # strategy never varies: not swept


def test_paper_tables_carry_relative_errors_checked_by_hand(tmp_path):
    root = tmp_path / "study"
    factors = {
        ("mcts", 90): 1.10,
        ("dr", 90): 0.90,
        ("modified-fifo", 90): 1.0,
        ("fifo", 90): 1.30,
        ("mcts", 450): 1.0,
        ("dr", 450): 0.5,
        ("modified-fifo", 450): 1.0,
        ("fifo", 450): 1.2,
    }
    offset = {"mcts": 0.0, "dr": 1.0, "modified-fifo": 1.0, "fifo": 1.0}  # exit delay = paper × (factor + offset)
    rows = []
    for (strategy, rate), f in factors.items():
        d, e = paper.TABLE_I[(rate, strategy)]
        for seed, jitter in ((1, -0.01), (2, 0.01)):  # seeds average to the factor exactly
            rows.append(
                summary(
                    run_id=f"{strategy}{rate}{seed}",
                    strategy=strategy,
                    seed=seed,
                    **{"demand.rate": rate},
                    mean_delay_s=d * (f + jitter),
                    mean_delay_exit_s=d * (f + offset[strategy] + jitter),
                    mean_energy=e * 2 * f,
                )
            )
    rows += [
        summary(
            run_id="ex",
            strategy="exact",
            seed=1,
            **{"demand.rate": 90},
            mean_delay_s=99.0,
            mean_delay_exit_s=99.0,
            mean_energy=99.0,
        )
    ]
    crafted(root / "table1", rows)
    (root / "study.json").write_text(
        json.dumps({"delay": "exit", "profile": "zone30", "why": "the paper's 2.2 s at 90 veh/h"})
    )
    conclusions = build_report(root, tmp_path / "report")
    text = (tmp_path / "report" / "report.md").read_text()
    assert (
        "**Compared delay: conflict-zone exit** (`mean_delay_exit_s`) (profile `zone30`)" in text
        and "2.2 s at 90 veh/h." in text
    )
    # per cell: FIFO at 90 veh/h: stop line +30 %, exit +130 %, energy 2·1.3 − 1 = +160 %
    assert "| 90 | FIFO |" in text
    fifo90 = next(ln for ln in text.splitlines() if ln.startswith("| 90 | FIFO |"))
    assert "| +30.0 % | +130.0 % |" in fifo90 and "| +160.0 % |" in fifo90 and "| 2.2353 |" in fifo90
    exact = next(c for c in table_rows(text, "| arrival rates") if c[1] == "exact (ours)")
    assert exact[4:7] == ["–"] * 3 and exact[8:10] == ["–"] * 2  # no paper value, no error, and it enters no mean
    stop = [abs(f - 1) * 100 for f in factors.values()]
    exit_ = [abs(f + offset[s] - 1) * 100 for (s, _), f in factors.items()]
    energy = [abs(2 * f - 1) * 100 for f in factors.values()]
    err = conclusions["relative_errors"]["table1"]
    assert err["n_cells"] == 8 and err["delay"] == "exit" and err["other_delay"] == "stop_line"
    assert err["delay_rel_err_mean"] == pytest.approx(np.mean(exit_)) and err["delay_rel_err_max"] == pytest.approx(
        max(exit_)
    )
    assert err["other_delay_rel_err_mean"] == pytest.approx(np.mean(stop)) and err[
        "other_delay_rel_err_max"
    ] == pytest.approx(max(stop))
    assert err["energy_rel_err_mean"] == pytest.approx(np.mean(energy)) and err["energy_rel_err_max"] == pytest.approx(
        max(energy)
    )
    line = (
        f"compared delay (conflict-zone exit) mean {np.mean(exit_):.1f} %, max {max(exit_):.1f} %; "
        f"other delay (stop line) mean {np.mean(stop):.1f} %"
    )
    assert line in text
    assert conclusions["compared_delay"]["profile"] == "zone30"
    # the conclusions use the compared delay: MCTS is lowest on the exit delay at both rates, DR on the stop-line one
    assert tuple(conclusions["mcts_lowest_delay_table1"]) == (2, 2)
    (root / "study.json").unlink()
    assert tuple(build_report(root, tmp_path / "report2")["mcts_lowest_delay_table1"]) == (0, 2)
    assert "Not in this report" in text and "table2" in text


def test_bad_study_file_is_an_error(tmp_path):
    (tmp_path / "study.json").write_text('{"delay": "zone"}')
    with pytest.raises(CavsumoError, match='must be "stop_line" or "exit"'):
        load_study(tmp_path)
    (tmp_path / "study.json").write_text("{not json")
    with pytest.raises(CavsumoError, match="cannot read"):
        load_study(tmp_path)
    assert load_study(tmp_path / "nowhere")["delay"] == "stop_line"
    assert re.match(r"^[a-z_]+$", load_study(tmp_path / "nowhere")["delay"])
