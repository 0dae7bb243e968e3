"""Report, plot and reproduce on a small real study (short SUMO runs)."""

import json

import numpy as np
import pytest

from cavsumo.cli import main
from cavsumo.experiments.report import ci95

pytestmark = pytest.mark.sumo

SMALL = {
    # MCTS with a fixed iteration count (reproducible; its 100 ms wall budget made every run ~3x slower)
    "table1": '[sweep]\nseeds = [1, 2]\n[sweep.grid]\nstrategy = ["fifo", "modified-fifo", "dr", "mcts"]\n'
    '"demand.rate" = [270, 450]\n[strategy]\nname = "mcts"\niterations = 30\n',
    "table2": '[sweep]\nseeds = [1]\n[sweep.grid]\nstrategy = ["fifo", "modified-fifo"]\n"demand.rate" = [450]\n'
    "[network]\nlengths_m = [150.0, 250.0, 250.0, 250.0]\n",
    "computation_time": '[sweep]\nseeds = [1]\n[sweep.grid]\nstrategy = ["fifo", "dr"]\n'
    "[demand]\nrates_veh_h = [450.0, 450.0, 450.0, 450.0]\n",
    "fairness": '[sweep]\nseeds = [1]\n[sweep.grid]\nstrategy = ["fifo", "dr"]\n'
    "[demand]\nrates_veh_h = [1800.0, 1800.0, 1800.0, 1800.0]\n[headway]\nleft_s = 2.5\n",
    "dr_alpha": '[sweep]\nseeds = [1]\n[sweep.grid]\n"strategy.alpha" = [0.0, 0.01, 0.03]\n[strategy]\nname = "dr"\n'
    "[demand]\nrates_veh_h = [1800.0, 1800.0, 1800.0, 1800.0]\n",
    "trajectories": '[sweep]\nseeds = [1]\n[sweep.grid]\nstrategy = ["fifo", "dr"]\n[run]\ntrajectories = true\n',
}


def test_ci95():
    mean, half = ci95(np.array([1.0, 2.0, 3.0]))
    assert mean == 2.0 and half == pytest.approx(4.303 * 1.0 / np.sqrt(3))
    assert ci95(np.array([5.0])) == (5.0, 0.0)


def test_small_reproduction_writes_tables_figures_and_conclusions(tmp_path):
    scen = tmp_path / "scen"
    scen.mkdir()
    for name, text in SMALL.items():  # 100 s runs: the report's structure and conclusions, not their values
        run = "[run]\nduration_s = 100.0\n"
        (scen / f"{name}.toml").write_text(
            text.replace("[run]\n", run) if "[run]" in text else text.replace("[sweep]\n", run + "[sweep]\n", 1)
        )
    out = tmp_path / "study"
    code = main(
        [
            "reproduce",
            "--out",
            str(out),
            "--workers",
            "2",
            "--scenarios",
            str(scen),
            "--no-progress",
            "--only",
            ",".join(SMALL),
            "--seeds",
            "1",
        ]
    )  # one seed: intervals over seeds are test_report_sweeps
    assert code == 0
    report = out / "report"
    text = (report / "report.md").read_text()
    assert "Table I" in text and "| 450 | FIFO |" in text and "6.3254" in text  # the paper's value beside ours
    assert "delay to conflict-zone exit (s), ours |" in text and "the paper's written definition" in text  # both delays
    for fig in [
        "delay_energy_table1.png",
        "delay_energy_table2.png",
        "computation_time.png",
        "fairness_travel_times.png",
        "dr_alpha.png",
        "trajectories.png",
    ]:
        assert (report / fig).stat().st_size > 10_000, fig
    conclusions = json.loads((report / "conclusions.json").read_text())
    assert conclusions["mcts_lowest_delay_table1"][1] == 2
    assert set(conclusions["decision_ms_mean"]) == {"fifo", "dr"}
    assert "Not in this report" in text and "mcts_beta" in text  # what was not run is said
    assert set(conclusions["fairness_dr_lower_mean_higher_spread"]) == {"lower_mean", "higher_spread"}
    trend = conclusions["dr_alpha_trend"]  # a line through the three alphas' (mean, std) of the time in the zone
    rows = conclusions["dr_alpha_tradeoff"]
    assert len(rows) == 3 and trend["trades"] == (trend["mean_slope"] > 0 > trend["std_slope"])
    assert np.sign(trend["mean_slope"]) == np.sign(np.polyfit([r[0] for r in rows], [r[1] for r in rows], 1)[0])
    assert "Linear trend over alpha" in text and "DR against FIFO, time in the zone" in text
    # plot one run
    run_dir = next(p for p in (out / "trajectories" / "runs").iterdir() if p.is_dir())  # runs/index.csv beside them
    assert main(["plot", str(run_dir)]) == 0
    assert (run_dir / "figures" / "trajectories.png").exists()


def test_bad_report_and_reproduce_inputs(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope"), "--out", str(tmp_path / "r")]) == 2
    assert "not a directory of sweeps" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--only", "table9"]) == 2
    assert "unknown experiment 'table9'" in capsys.readouterr().err
    assert main(["plot", str(tmp_path)]) == 2
    assert "not a run directory" in capsys.readouterr().err
