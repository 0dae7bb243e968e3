"""One root seed drives everything: the same scenario and seed give byte-identical results."""

import pytest

from cavsumo.config import DemandConfig, PluginConfig, RunConfig, Scenario
from cavsumo.pipeline import run_scenario
from cavsumo.strategies import STRATEGIES

pytestmark = pytest.mark.sumo

PARAMS = {"mcts": (("iterations", 10),), "exact": (("budget_ms", 0.0),)}  # no wall-clock budgets


@pytest.mark.parametrize("controller", ["analytic", "cbf-qp"])
@pytest.mark.parametrize("name", STRATEGIES.names())
def test_same_seed_same_bytes(tmp_path, name, controller):
    sc = Scenario(run=RunConfig(duration_s=300.0, seed=11), demand=DemandConfig(rates_veh_h=(450.0,) * 4))
    sc = sc.replace(strategy=PluginConfig(name, PARAMS.get(name, ())), controller=controller)
    a = run_scenario(sc, out_dir=tmp_path / "a")
    b = run_scenario(sc, out_dir=tmp_path / "b")
    for f in ("vehicles.csv", "headways.csv", "tripinfo.xml"):
        left, right = (a.out_dir / f).read_bytes(), (b.out_dir / f).read_bytes()
        if f == "tripinfo.xml":  # SUMO's header carries the date and the output path
            left, right = left.split(b"-->", 1)[1], right.split(b"-->", 1)[1]
        assert left == right, f
    dec_a = a.decisions.drop(columns="wall_ms")
    assert dec_a.equals(b.decisions.drop(columns="wall_ms"))
