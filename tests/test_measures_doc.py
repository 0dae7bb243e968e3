"""The measure definitions (cavsumo/metrics/definitions.py) against docs/measures.md and a real run."""

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from cavsumo.config import DemandConfig, RunConfig, Scenario
from cavsumo.experiments.sweep_report import MEASURES as REPORT_MEASURES
from cavsumo.metrics.definitions import FILES, MEASURES, heading, measures_json, unit
from cavsumo.metrics.measures import DECISION_COLUMNS, VEHICLE_COLUMNS

DOC = Path(__file__).resolve().parents[1] / "docs" / "measures.md"


def doc_tables() -> dict[str, dict[str, dict[str, str]]]:
    """docs/measures.md's tables: per `### file` heading, measure name -> its cells."""
    tables: dict[str, dict[str, dict[str, str]]] = {}
    current = None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        if line.startswith("### "):
            current = tables.setdefault(line[4:].strip(), {})
        elif line.startswith("## "):
            current = None
        elif current is not None and line.startswith("| `"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            assert len(cells) == 4, f"docs/measures.md: a row needs 4 cells: {line}"
            name, definition, unit_, where = cells
            current[name.strip("`")] = {"definition": definition, "unit": unit_, "where": where}
    return tables


def test_every_measure_is_in_the_doc_with_its_unit():
    tables = doc_tables()
    assert set(tables) == set(FILES), "docs/measures.md: one table per file of a run directory"
    for file, measures in FILES.items():
        rows = tables[file]
        for m in measures:
            assert m.name in rows, f"docs/measures.md, {file}: no row for {m.name}"
            assert rows[m.name]["unit"] == m.unit, (file, m.name, rows[m.name]["unit"], m.unit)
            assert rows[m.name]["definition"] == m.definition, (
                f"docs/measures.md, {file}, {m.name}: the definition differs from the code's "
                "(regenerate the tables with `python -m cavsumo.metrics.definitions`)"
            )
        stale = set(rows) - {m.name for m in measures}
        assert not stale, f"docs/measures.md, {file}: rows for measures the code does not have: {sorted(stale)}"


def test_definitions_are_well_formed():
    for file, measures in FILES.items():
        names = [m.name for m in measures]
        assert len(names) == len(set(names)), file
        for m in measures:
            assert m.unit and m.definition.endswith("."), (file, m.name)
            assert "|" not in m.definition + m.unit, (file, m.name)  # a markdown table cell
    assert [m.name for m in FILES["vehicles.csv"]] == VEHICLE_COLUMNS
    assert [m.name for m in FILES["decisions.csv"]] == DECISION_COLUMNS
    assert unit("mean_energy") == "m²/s³" and unit("energy", "vehicles.csv") == "m²/s³"
    assert unit("mean_delay_s") == "s" and unit("decision_ms_mean") == "ms"


def test_report_headers_carry_units():
    for col, label, _ in REPORT_MEASURES:
        assert label == heading(col)
        if MEASURES[col].unit not in ("count", "text"):
            assert label.endswith(f"({MEASURES[col].unit})"), label
    assert heading("mean_energy") == "energy ∫u² dt (m²/s³)"
    assert heading("mean_delay_s") == "delay at the stop line (s)"


@pytest.mark.sumo
def test_a_real_run_defines_every_number(tmp_path):
    from cavsumo.pipeline import run_scenario

    sc = Scenario(run=RunConfig(duration_s=90.0, seed=3), demand=DemandConfig(rates_veh_h=(450.0,) * 4))
    res = run_scenario(sc, out_dir=tmp_path / "run")
    summary = json.loads((res.out_dir / "summary.json").read_text(encoding="utf-8"))
    numeric = [k for k, v in summary.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    assert len(numeric) > 30
    undefined = [k for k in summary if k not in MEASURES]
    assert not undefined, f"summary.json fields without a definition in cavsumo/metrics/definitions.py: {undefined}"
    for k in numeric:
        assert math.isfinite(summary[k]), k
    assert 0 < summary["sumo_wall_s"] < summary["loop_wall_s"]  # SUMO's steps: a part of the loop
    # the run directory explains itself: measures.json is the code's table
    written = json.loads((res.out_dir / "measures.json").read_text(encoding="utf-8"))
    assert written == measures_json()
    assert set(written["files"]["summary.json"]) >= set(summary)
    for file in ("vehicles.csv", "decisions.csv", "headways.csv"):
        columns = list(pd.read_csv(res.out_dir / file, nrows=0).columns)
        assert columns == list(written["files"][file]), file
