"""CBF-QP in SUMO: every strategy at saturation keeps the rear-end barrier and collides never."""

import pytest

from cavsumo.config import DemandConfig, PluginConfig, RunConfig, Scenario
from cavsumo.pipeline import run_scenario
from cavsumo.strategies import STRATEGIES

pytestmark = pytest.mark.sumo

# reproducible and quick, no wall-clock budgets (100 ms in benchmarks/controllers_in_sumo.py);
# exact with budget 0 is the proven optimum (a handful of CAVs at 450 veh/h: fast)
PARAMS = {"mcts": (("iterations", 8),), "exact": (("budget_ms", 0.0),)}


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("name", STRATEGIES.names())
def test_cbf_qp_every_strategy_450(tmp_path, name, seed):
    # 600 s: about 300 CAVs per run, 900 per strategy over the seeds
    sc = Scenario(run=RunConfig(duration_s=600.0, seed=seed), demand=DemandConfig(rates_veh_h=(450.0,) * 4))
    sc = sc.replace(strategy=PluginConfig(name, PARAMS.get(name, ())), controller="cbf-qp")
    res = run_scenario(sc, out_dir=tmp_path / "run")
    s, v = res.summary, res.vehicles
    assert s["collisions"] == 0
    assert s["min_rear_barrier_m"] >= -0.05
    assert s["rear_barrier_violations"] == 0
    assert s["min_headway_s"] >= 1.5 - 0.1
    crossed = v[v["crossed"]]
    assert (crossed["arrival_error_s"].abs() <= 0.1).mean() >= 0.99
    assert s["cbf_infeasible"] == 0
    assert s["slots_lost"] == 0 and s["restarts"] == 0  # the CBF's deviations from a plan are not lost slots
    assert crossed["fuel_mg"].gt(0).all() and s["mean_fuel_mg"] > 0


def test_analytic_reports_barrier_it_does_not_enforce(tmp_path):
    sc = Scenario(run=RunConfig(duration_s=600.0, seed=1), demand=DemandConfig(rates_veh_h=(450.0,) * 4))
    s = run_scenario(sc, out_dir=tmp_path / "a").summary
    # the analytic controller keeps SUMO's own gap at entry (tau = 1 s), not the 1.8 s barrier
    assert s["min_rear_barrier_m"] < 0 < s["min_rear_gap_m"]
    assert s["collisions"] == 0
