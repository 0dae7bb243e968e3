"""Every registered strategy in SUMO with the analytic controller (real libsumo runs)."""

import pytest

from cavsumo.config import DemandConfig, PluginConfig, RunConfig, Scenario
from cavsumo.pipeline import run_scenario
from cavsumo.strategies import STRATEGIES

pytestmark = pytest.mark.sumo

# MCTS with a fixed iteration count: reproducible and quick; its 100 ms default is
# exercised by benchmarks/strategies_in_sumo.py. exact with no wall budget: the proven optimum
# whatever the machine's load (under 1 ms per decision here)
PARAMS = {"mcts": (("iterations", 8),), "exact": (("budget_ms", 0.0),)}


@pytest.mark.parametrize("rate", [90.0, 270.0, 450.0])
@pytest.mark.parametrize("name", STRATEGIES.names())
def test_strategy_in_sumo(tmp_path, name, rate):
    sc = Scenario(run=RunConfig(duration_s=600.0, seed=1), demand=DemandConfig(rates_veh_h=(rate,) * 4))
    sc = sc.replace(strategy=PluginConfig(name, PARAMS.get(name, ())))
    res = run_scenario(sc, out_dir=tmp_path / "run")
    s, v = res.summary, res.vehicles
    assert s["collisions"] == 0
    assert s["min_headway_s"] >= 1.5 - 0.1
    crossed = v[v["crossed"]]
    # plans that changed other CAVs' targets are followed too
    assert (crossed["arrival_error_s"].abs() <= 0.1).mean() >= 0.99
    assert v[v["t_enter_zone_s"] < 500]["crossed"].all()
    if name in ("fifo", "modified-fifo"):
        assert (crossed["plan_changes"] == 0).all() or name == "modified-fifo"
    assert s["sequences_mean"] >= 1


def test_dr_evaluates_about_one_sequence_per_lane(tmp_path):
    sc = Scenario(run=RunConfig(duration_s=900.0, seed=2), demand=DemandConfig(rates_veh_h=(450.0,) * 4)).replace(
        strategy="dr"
    )
    res = run_scenario(sc, out_dir=tmp_path / "dr")
    assert 2.5 <= res.summary["sequences_mean"] <= 6.0


def test_resequencing_beats_fifo_at_saturation(tmp_path):
    base = Scenario(run=RunConfig(duration_s=600.0, seed=1), demand=DemandConfig(rates_veh_h=(450.0,) * 4))
    delay = {}
    for name in ("fifo", "dr", "exact"):
        strategy = PluginConfig(name, PARAMS.get(name, ()))
        delay[name] = run_scenario(base.replace(strategy=strategy), out_dir=tmp_path / name).summary["mean_delay_s"]
    assert delay["exact"] <= delay["dr"] <= delay["fifo"]
