"""Faults: a SUMO error mid-run and Ctrl-C leave a run directory marked failed / partial."""

import json

import pytest

from cavsumo.config import RunConfig, Scenario
from cavsumo.errors import SimulationError
from cavsumo.pipeline import run_scenario
from cavsumo.sim import planning, sumo
from tests.helpers import interrupt_at

pytestmark = pytest.mark.sumo


def test_vehicle_removed_externally_is_counted_and_the_run_goes_on(tmp_path, monkeypatch):
    original = planning.Planner.control
    removed = []

    def sabotage(self, t, dt):
        original(self, t, dt)
        if 30.0 <= t < 30.05 and self.tracker.active:  # someone else removes a controlled CAV from SUMO
            removed.append(next(iter(self.tracker.active)))
            sumo.vehicle.remove(removed[-1])

    monkeypatch.setattr(planning.Planner, "control", sabotage)
    out = tmp_path / "run"
    summary = run_scenario(Scenario(run=RunConfig(duration_s=120.0)), out_dir=out).summary
    assert len(removed) == 1
    assert summary["status"] == "complete" and summary["vehicles_lost"] == 1
    assert summary["collisions"] == 0 and summary["vehicles_crossed"] > 0


def test_a_sumo_error_mid_run_marks_the_run_failed(tmp_path, monkeypatch):
    original = planning.Planner.control

    def sabotage(self, t, dt):
        original(self, t, dt)
        if 30.0 <= t < 30.05:
            sumo.vehicle.getSpeed("no-such-vehicle")  # SUMO raises mid-run

    monkeypatch.setattr(planning.Planner, "control", sabotage)
    out = tmp_path / "run"
    with pytest.raises(SimulationError, match="SUMO failed at t=30"):
        run_scenario(Scenario(run=RunConfig(duration_s=120.0)), out_dir=out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "SUMO failed" in summary["error"]
    assert summary["vehicles_crossed"] > 0  # what was measured until then is kept


def test_ctrl_c_writes_results_so_far_marked_partial(tmp_path):
    """Ctrl-C in the step loop of an MCTS run (at its first crossing, held there by the test hook
    until the signal comes: tests/test_interrupt.py has every other moment)."""
    code, err, out = interrupt_at(tmp_path, "loop", args=("--strategy", "mcts", "--param", "iterations=20"))
    assert code == 130
    assert "interrupted" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "partial" and summary["strategy"] == "mcts"
    assert (out / "vehicles.csv").exists() and (out / "config.toml").exists()
    assert not list(tmp_path.glob(".*partial*"))
