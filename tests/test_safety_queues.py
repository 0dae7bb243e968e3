"""Above capacity CAVs queue inside the zone: no collision and no safety intervention, with every
strategy and both controllers; a run that does collide is flagged unsafe and exits 3."""

from __future__ import annotations

import json

import pytest

from cavsumo.cli import EXIT_UNSAFE, main
from cavsumo.config import DemandConfig, PluginConfig, RunConfig, Scenario
from cavsumo.control import analytic
from cavsumo.control.analytic import energy_optimal
from cavsumo.pipeline import run_scenario
from cavsumo.sim import safety

pytestmark = pytest.mark.sumo

STRATEGIES = {
    "fifo": (),
    "modified-fifo": (),
    "dr": (),
    "mcts": (("iterations", 20),),
    "exact": (("budget_ms", 20),),
}


@pytest.mark.parametrize("controller", ["analytic", "cbf-qp"])
@pytest.mark.parametrize("strategy", list(STRATEGIES))
@pytest.mark.parametrize("rate", [800.0, 1800.0, 3600.0])
def test_queues_in_the_zone_are_collision_free(tmp_path, rate, strategy, controller):
    sc = Scenario(
        run=RunConfig(duration_s=100.0, seed=1),
        demand=DemandConfig(rates_veh_h=(rate,) * 4),
        strategy=PluginConfig(strategy, STRATEGIES[strategy]),
        controller=PluginConfig(controller),
    )
    s = run_scenario(sc, out_dir=tmp_path / "run").summary
    assert s["status"] == "complete"
    assert s["collisions"] == 0
    assert s["safety_interventions"] == 0, "the last line of defence had to override the plan"
    assert s["vehicles_lost"] == 0
    assert s["min_rear_gap_m"] > sc.vehicle.min_gap_m  # SUMO counts a collision below the min gap
    if rate >= 1800:  # the demand really is above capacity: CAVs wait in the point queue and in the zone
        assert s["vehicles_not_inserted"] > 0 and s["mean_delay_s"] > 3.0


def test_an_unconstrained_queue_collides_and_the_run_says_so(tmp_path, monkeypatch, capsys):
    """Without the rear-end constraint and the safety check (the plain energy-optimal plans of the
    first round) the same queue collides: the run is marked unsafe and the CLI exits 3."""

    def unconstrained(plan, *, leader, spacing, **kw):
        return energy_optimal(**kw)

    monkeypatch.setattr(analytic, "follow_plan", unconstrained)
    monkeypatch.setattr(safety.SafetyMonitor, "safe_speed", lambda self, vid, speed, wanted, dt, t, **kw: wanted)
    out = tmp_path / "run"
    code = main(["run", "--rate", "800", "--duration", "300", "--seed", "1", "--out", str(out)])
    err = capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert code == EXIT_UNSAFE
    assert summary["status"] == "unsafe" and summary["collisions"] > 0
    assert "UNSAFE RUN" in err and f"{summary['collisions']} collision(s)" in err and "_in_0 at t=" in err


def test_sweeps_keep_unsafe_runs_and_the_report_flags_them(tmp_path, monkeypatch, capsys):
    """A sweep member that collided is finished (not rerun), recorded as unsafe, makes the sweep
    exit 1, and every report table built from it carries the flag."""
    from cavsumo.config import load_scenario

    root = tmp_path / "study"
    spec = tmp_path / "fair.toml"
    spec.write_text(
        "[run]\nduration_s = 300.0\n[demand]\nrates_veh_h = [800.0, 800.0, 800.0, 800.0]\n"
        '[sweep]\nseeds = [1]\n[sweep.grid]\nstrategy = ["fifo", "dr"]\n'
    )
    assert main(["sweep", str(spec), "--out", str(root / "fairness"), "--no-progress"]) == 0
    runs = root / "fairness" / "runs"
    fifo = next(d for d in runs.iterdir() if d.is_dir() and load_scenario(d / "config.toml").strategy.name == "fifo")
    # the same member once more, without the rear-end constraint and the safety check: it collides
    monkeypatch.setattr(analytic, "follow_plan", lambda plan, *, leader, spacing, **kw: energy_optimal(**kw))
    monkeypatch.setattr(safety.SafetyMonitor, "safe_speed", lambda self, vid, speed, wanted, dt, t, **kw: wanted)
    assert main(["run", "--scenario", str(fifo / "config.toml"), "--out", str(fifo), "--force"]) == EXIT_UNSAFE
    monkeypatch.undo()
    capsys.readouterr()
    assert main(["sweep", str(spec), "--out", str(root / "fairness"), "--no-progress"]) == 1  # resumed: nothing rerun
    assert "1 unsafe (collisions)" in capsys.readouterr().out
    import pandas as pd

    results = pd.read_csv(root / "fairness" / "results.csv")
    assert sorted(results["status"]) == ["complete", "unsafe"]
    assert json.loads((fifo / "summary.json").read_text())["status"] == "unsafe"  # kept as it was
    assert main(["report", str(root), "--out", str(tmp_path / "report")]) == 0
    text = (tmp_path / "report" / "report.md").read_text()
    assert "⚠ Unsafe runs" in text and "| FIFO ⚠ 1 unsafe |" in text
    assert json.loads((tmp_path / "report" / "conclusions.json").read_text())["unsafe_runs"] == {"fairness": 1}


@pytest.mark.parametrize("controller", ["analytic", "cbf-qp"])
@pytest.mark.parametrize("strategy", ["fifo", "dr"])
def test_crossing_slower_than_v_max_keeps_every_headway(tmp_path, strategy, controller):
    """CAVs brake from 15 to a 10 m/s crossing speed at the line: the rear headway grows by the
    braking time, so the plans stay safe and no schedule is broken by the safety check."""
    from cavsumo.config import VehicleConfig

    sc = Scenario(
        run=RunConfig(duration_s=300.0, seed=1),
        demand=DemandConfig(rates_veh_h=(450.0,) * 4),
        vehicle=VehicleConfig(crossing_speed=10.0),
        strategy=PluginConfig(strategy),
        controller=PluginConfig(controller),
    )
    s = run_scenario(sc, out_dir=tmp_path / "run").summary
    assert s["collisions"] == 0 and s["safety_interventions"] == 0
    if controller == "analytic":
        assert s["min_headway_margin_s"] > -0.001  # every lateral headway kept
    else:  # the 1.8 s barrier holds CAVs back from some plans (docs/controllers.md): late, never unsafe
        assert s["min_headway_margin_s"] > -0.2
