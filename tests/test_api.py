"""The Python API (cavsumo.run / sweep / load, Scenario.from_toml and field overrides) on real
SUMO runs: what a notebook does."""

from __future__ import annotations

import pandas as pd
import pytest

import cavsumo
from cavsumo.config import Scenario
from cavsumo.errors import CavsumoError, ConfigError


@pytest.mark.sumo
def test_run_with_overrides_returns_tables_and_figures_and_load_reads_them_back(tmp_path):
    res = cavsumo.run(strategy="dr", demand__rate=450, run__duration_s=90, strategy__alpha=0.01, out_dir=tmp_path / "a")
    assert res.summary["strategy"] == "dr" and res.summary["collisions"] == 0 and res.summary["vehicles_crossed"] > 0
    assert isinstance(res.vehicles, pd.DataFrame) and isinstance(res.headways, pd.DataFrame) and len(res.decisions) > 0
    assert "alpha = 0.01" in (res.out_dir / "config.toml").read_text()
    figures = res.plot(tmp_path / "figs")
    assert figures and all(p.exists() and p.stat().st_size > 0 for p in figures)
    again = cavsumo.load(res.out_dir)
    assert again.summary == res.summary
    pd.testing.assert_frame_equal(again.vehicles, pd.read_csv(res.out_dir / "vehicles.csv"))
    assert again.headways is not None and len(again.headways) == len(res.headways)


@pytest.mark.sumo
def test_run_from_a_toml_file_and_a_sweep_from_a_dict(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[run]\nduration_s = 60.0\nseed = 3\n", encoding="utf-8")
    sc = Scenario.from_toml(path)
    assert sc.run.seed == 3
    res = cavsumo.run(path, out_dir=tmp_path / "r")
    assert res.summary["seed"] == 3
    df = cavsumo.sweep(
        {"run": {"duration_s": 60.0}, "sweep": {"seeds": [1], "grid": {"strategy": ["fifo", "dr"]}}},
        out_dir=tmp_path / "sw",
        workers=2,
    )
    assert list(df["status"]) == ["complete", "complete"] and set(df["strategy"]) == {"fifo", "dr"}


def test_overrides_are_validated_like_a_sweep_file():
    sc = Scenario().replace(demand__rate=270, vehicle__v_min=1.0, strategy="mcts", strategy__iterations=5)
    assert sc.demand.rates_veh_h == (270.0,) * 4 and sc.vehicle.v_min == 1.0
    assert sc.strategy.name == "mcts" and dict(sc.strategy.params) == {"iterations": 5}
    with pytest.raises(ConfigError, match="Scenario.replace.demand.nonsense: unknown key"):
        Scenario().replace(demand__nonsense=1)
    with pytest.raises(CavsumoError, match="not a run directory"):
        cavsumo.load("/nonexistent")
