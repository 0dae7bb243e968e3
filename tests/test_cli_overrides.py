"""The command line's scenario options go through the override function sweeps and the Python
API use: same keys, same results, same errors; a new plug-in name drops the old one's params."""

from __future__ import annotations

from pathlib import Path

import pytest

from cavsumo.cli import _parser, _scenario_from_args, main
from cavsumo.config import PluginConfig, Scenario
from cavsumo.errors import ConfigError

SCENARIO = """
[strategy]
name = "mcts"
iterations = 50

[controller]
name = "cbf-qp"
phi = 2.0

[network]
net = "NET"
lonlat = [11.4, 48.7]
"""
NET = Path(__file__).resolve().parents[1] / "networks" / "symmetric" / "net.xml"


def _sc(tmp_path, *argv):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.replace("NET", str(NET)))
    return _scenario_from_args(_parser().parse_args(["run", "--scenario", str(path), *argv]))


def test_the_same_plugin_name_keeps_its_params_a_new_one_drops_them(tmp_path):
    assert _sc(tmp_path, "--controller", "cbf-qp").controller == PluginConfig("cbf-qp", (("phi", 2.0),))
    assert _sc(tmp_path, "--controller", "analytic").controller == PluginConfig("analytic")
    assert _sc(tmp_path, "--strategy", "mcts").strategy.params == (("iterations", 50),)
    assert _sc(tmp_path, "--strategy", "dr").strategy == PluginConfig("dr")
    both = _sc(tmp_path, "--param", "iterations=80", "--param", "beta=0.5").strategy
    assert both == PluginConfig("mcts", (("beta", 0.5), ("iterations", 80)))


def test_options_equal_the_python_api_overrides(tmp_path):
    argv = ["run", "--rate", "450", "--seed", "3", "--duration", "60", "--set", "vehicle.a_max=2.5",
            "--set", "network.lengths_m=[250, 200, 250, 150]", "--set", "strategy.period_s=1.5"]  # fmt: skip
    cli = _scenario_from_args(_parser().parse_args(argv))
    api = Scenario().replace(
        demand__rate=450, run__seed=3, run__duration_s=60, vehicle__a_max=2.5,
        network__lengths_m=[250, 200, 250, 150], strategy__period_s=1.5,
    )  # fmt: skip
    assert cli == api
    assert cli.network.lengths_m == (250.0, 200.0, 250.0, 150.0) and cli.vehicle.a_max == 2.5


def test_a_junction_id_replaces_the_scenario_point(tmp_path):
    sc = _sc(tmp_path, "--junction", "J7")
    assert sc.network.junction == "J7" and sc.network.lonlat == ()
    sc = _sc(tmp_path, "--lonlat", "11.5,48.8")
    assert sc.network.lonlat == (11.5, 48.8) and sc.network.junction == ""


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--set", "bogus.x=1"], "--set: unknown key 'bogus.x'"),
        (["--set", "vehicle.nope=1"], "--set.vehicle.nope: unknown key"),
        (["--set", "vehicle.v_max=fast"], "must be a number"),
        (["--set", "novalue"], "expected key=value"),
    ],
)
def test_bad_overrides_are_one_line_errors(tmp_path, capsys, argv, message):
    out = tmp_path / "run"
    try:
        code = main(["run", "--duration", "10", "--out", str(out), *argv])
    except SystemExit as exc:  # argparse's own errors: its usage line, then the error
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert message in err.splitlines()[-1] and "Traceback" not in err
    assert not out.exists()


def test_override_errors_are_config_errors():
    with pytest.raises(ConfigError, match="vehicle.v_max"):
        _scenario_from_args(_parser().parse_args(["run", "--set", "vehicle.v_max=-1"]))


def test_fields_that_constrain_each_other_change_together():
    argv = ["run", "--set", "vehicle.v_max=12", "--set", "vehicle.entry_speed=12", "--set", "vehicle.crossing_speed=12"]
    sc = _scenario_from_args(_parser().parse_args(argv))
    assert (sc.vehicle.v_max, sc.vehicle.entry_speed, sc.vehicle.crossing_speed) == (12.0, 12.0, 12.0)
    same = Scenario().replace(vehicle__v_max=12, vehicle__entry_speed=12, vehicle__crossing_speed=12)
    assert same == sc
