"""Scenario loading: defaults, strict validation, round trip."""

import tomllib
from pathlib import Path

import pytest

from cavsumo.config import Scenario, dump_scenario, load_scenario, scenario_from_dict
from cavsumo.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_default_file_equals_builtin_defaults():
    assert load_scenario(ROOT / "scenarios" / "default.toml") == Scenario()


def test_round_trip(tmp_path):
    sc = scenario_from_dict({"demand": {"rates_veh_h": [90, 180, 270, 450]}, "strategy": {"name": "fifo"}})
    path = tmp_path / "s.toml"
    path.write_text(dump_scenario(sc))
    assert load_scenario(path) == sc
    assert sc.demand.rates_veh_h == (90.0, 180.0, 270.0, 450.0)


@pytest.mark.parametrize(
    "data, fragment",
    [
        ({"demand": {"rate": 5}}, "demand.rate: unknown key"),
        ({"bogus": {}}, "bogus: unknown section"),
        ({"demand": {"rates_veh_h": [-1, 1, 1, 1]}}, "rate must be in [0, 3600]"),
        ({"demand": {"rates_veh_h": [0, 0, 0, 0]}}, "at least one rate"),
        ({"demand": {"left": 0.5}}, "shares must sum to 1"),
        ({"demand": {"rates_veh_h": "fast"}}, "must be a list"),
        ({"network": {"lengths_m": [30, 250, 250, 250]}}, "shorter than the braking distance"),
        ({"network": {"lengths_m": [250, 250, 250]}}, "needs 4 values"),
        ({"network": {"conflict_model": "magic"}}, "conflict_model"),
        ({"run": {"duration_s": 0}}, "run.duration_s"),
        ({"run": {"seed": 1.5}}, "must be an integer"),
        ({"vehicle": {"a_min": 3}}, "vehicle.a_min"),
        ({"headway": {"rear_s": -1}}, "headway.rear_s"),
    ],
)
def test_bad_values_name_the_field(data, fragment):
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(data)
    assert fragment in str(err.value)
    assert "\n" not in str(err.value)


def test_syntax_error_is_config_error(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[run\nduration_s = 3")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_scenario(path)


def test_dump_is_valid_toml():
    data = tomllib.loads(dump_scenario(Scenario()))
    assert data["strategy"]["name"] == "fifo"
    assert data["network"]["lengths_m"] == [250.0] * 4
