"""examples/compare_strategies.ipynb: executed headless (nbclient, the python3 kernel of this interpreter) in a
temporary directory, so its sweep and run land under tmp; and committed without outputs."""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd
import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "compare_strategies.ipynb"
STRATEGIES = ("fifo", "modified-fifo", "dr", "mcts")
TIMEOUT_S = 1200  # per cell: generous, a loaded machine is slow (the whole notebook: ~45 s on 2 idle cores)


def outputs_of(nb, cell_id: str) -> list:
    cells = [c for c in nb.cells if c.get("id") == cell_id]
    assert len(cells) == 1, f"the notebook has no single cell with id {cell_id!r}"
    return cells[0].outputs


def texts(outputs) -> str:
    """Everything a cell showed as text: streams, plain-text and HTML results."""
    parts = []
    for out in outputs:
        if out.output_type == "stream":
            parts.append(out.text)
        elif out.output_type in ("execute_result", "display_data"):
            parts += [out.data.get("text/plain", ""), out.data.get("text/html", "")]
    return "\n".join(parts)


def pngs(outputs) -> list[str]:
    return [o.data["image/png"] for o in outputs if o.output_type == "display_data" and "image/png" in o.data]


def test_the_committed_notebook_has_no_outputs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata.kernelspec.name == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code), "strip the outputs"
    assert "widgets" not in nb.metadata and all(not c.metadata for c in nb.cells)
    source = "\n".join(c.source for c in code)
    assert "import cavsumo" in source and "subprocess" not in source and "!cavsumo" not in source


@pytest.mark.sumo
def test_the_notebook_runs_and_shows_the_table_and_the_figures(tmp_path):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        nb, timeout=TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    had_results = (NOTEBOOK.parent / "results").exists()
    start = time.monotonic()
    client.execute()  # raises CellExecutionError naming the cell if any cell fails
    print(f"notebook executed in {time.monotonic() - start:.1f} s")
    assert not [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]

    sweep_dir = tmp_path / "results" / "compare-strategies" / "sweep"
    assert (sweep_dir / "results.csv").exists() and (tmp_path / "results" / "compare-strategies" / "dr-450").is_dir()
    results = pd.read_csv(sweep_dir / "results.csv")
    assert len(results) == len(STRATEGIES) * 3 and (results["status"] == "complete").all()
    assert set(results["strategy"]) == set(STRATEGIES) and (results["collisions"] == 0).all()
    assert had_results or not (NOTEBOOK.parent / "results").exists(), "the notebook wrote into examples/"
    table = texts(outputs_of(nb, "table"))
    assert all(s in table for s in STRATEGIES) and "delay (s)" in table and "energy (m²/s³)" in table
    assert all(str(rate) in table for rate in (270, 450, 630))
    assert len(pngs(outputs_of(nb, "figure"))) == 1
    run = texts(outputs_of(nb, "run"))
    assert "'status': 'complete'" in run and "'collisions': 0" in run
    assert pngs(outputs_of(nb, "run-plot")), "res.plot() showed no figure"
