"""Issue-2 acceptance: FIFO + analytic at 450 veh/h/lane for 20 minutes, seeds 1-3 (real SUMO)."""

import pytest

from cavsumo.config import DemandConfig, RunConfig, Scenario
from cavsumo.pipeline import run_scenario

pytestmark = pytest.mark.sumo


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_saturated_fifo_is_safe_and_on_time(tmp_path, seed):
    sc = Scenario(run=RunConfig(duration_s=1200.0, seed=seed), demand=DemandConfig(rates_veh_h=(450.0,) * 4))
    res = run_scenario(sc, out_dir=tmp_path / "run")
    v, s = res.vehicles, res.summary
    assert s["collisions"] == 0
    # 4 lanes x 450 veh/h x 1/3 h = 600 expected; Poisson spread is ~25
    assert 500 < len(v) < 700
    assert v[v["t_enter_zone_s"] < 1100.0]["crossed"].all()
    crossed = v[v["crossed"]]
    assert (crossed["arrival_error_s"].abs() <= 0.1).mean() >= 0.99
    assert s["min_headway_s"] >= 1.5 - 0.1
    assert s["vehicles_not_inserted"] <= 4
