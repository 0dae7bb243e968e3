"""A strategy and controller per junction of a network run (`[network.site.<id>]`,
docs/networks.md "A strategy per junction"): parsing, round trip, overrides and one-line
errors (no SUMO), then real grid6 runs where junctions are planned by different strategies
and controllers."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib

import pandas as pd
import pytest
import sumolib

from cavsumo.config import (
    NetworkConfig,
    PluginConfig,
    RunConfig,
    Scenario,
    SiteConfig,
    dump_scenario,
    load_scenario,
    overrides,
    resolve_net,
    scenario_from_dict,
    sumo_net,
)
from cavsumo.errors import ConfigError
from cavsumo.pipeline import run_scenario

GRID6 = sumo_net("grid6")

SITES_TOML = """
[run]
duration_s = 120
seed = 3

[network]
net = "grid6"
junctions = ["0/0", "0/1", "1/1"]

[network.site."0/0"]
strategy = "dr"

[network.site."1/1"]
strategy = { name = "fifo" }
controller = { name = "cbf-qp", phi = 1.8 }

[demand]
rates_veh_h = [300, 300, 300, 300]
"""


def _data(text: str = SITES_TOML) -> dict:
    data = tomllib.loads(text)
    resolve_net(data, GRID6.parent)
    return data


def _network(**kw) -> Scenario:
    return Scenario(run=RunConfig(duration_s=30.0), network=NetworkConfig(net=str(GRID6), **kw))


def test_sites_parse_into_frozen_values_and_round_trip(tmp_path):
    sc = scenario_from_dict(_data())
    assert sc.network.site == (
        SiteConfig("0/0", strategy=PluginConfig("dr")),
        SiteConfig("1/1", strategy=PluginConfig("fifo"), controller=PluginConfig("cbf-qp", (("phi", 1.8),))),
    )
    hash(sc)
    path = tmp_path / "config.toml"
    path.write_text(dump_scenario(sc), encoding="utf-8")
    assert load_scenario(path) == sc
    # the table's order does not matter; without sites nothing is written (config.toml as before)
    assert NetworkConfig(net="x", junctions=("a", "b"), site=(SiteConfig("b", PluginConfig("dr")),
                         SiteConfig("a", PluginConfig("dr")))).site[0].junction == "a"  # fmt: skip
    assert "site" not in tomllib.loads(dump_scenario(Scenario()))["network"]


def test_overrides_set_one_junctions_plugins():
    sc = scenario_from_dict(_data())
    out = overrides(
        sc,
        [
            ("network.site.0/1.strategy", "mcts"),
            ("network.site.0/1.strategy.iterations", 20),
            ("network.site.1/1.controller.phi", 2.0),
            ("network.site.0/0.strategy", "dr"),  # the same name keeps its parameters
        ],
    )
    site = {s.junction: s for s in out.network.site}
    assert site["0/1"] == SiteConfig("0/1", strategy=PluginConfig("mcts", (("iterations", 20),)))
    assert site["1/1"].controller == PluginConfig("cbf-qp", (("phi", 2.0),))
    assert site["0/0"] == sc.network.site[0]
    again = sc.replace(network__site={"0/1": {"controller": "cbf-qp"}})
    assert again.network.site == (SiteConfig("0/1", controller=PluginConfig("cbf-qp")),)


@pytest.mark.parametrize(
    ("network", "message"),
    [
        ({"net": "grid6", "junction": "0/0", "site": {"0/0": {"strategy": "dr"}}}, "needs a network run"),
        ({"net": "grid6", "junctions": ["0/0"], "site": {"1/1": {"strategy": "dr"}}}, "not among network.junctions"),
        ({"net": "grid6", "junctions": ["0/0"], "site": {"0/0": {}}}, "give a strategy and/or a controller"),
        ({"net": "grid6", "junctions": ["0/0"], "site": {"0/0": {"strat": "dr"}}}, "network.site.0/0.strat: unknown"),
        ({"net": "grid6", "junctions": ["0/0"], "site": {"0/0": {"strategy": {"alpha": 1}}}}, "name: missing"),
        ({"net": "grid6", "junctions": ["0/0"], "site": {"0/0": {"strategy": [1]}}}, "must be a name or a table"),
        ({"net": "grid6", "junctions": ["0/0"], "site": "dr"}, "network.site: must be a table"),
    ],
)
def test_bad_sites_are_one_line_config_errors(network, message):
    data = {"network": network}
    resolve_net(data, GRID6.parent)
    with pytest.raises(ConfigError, match=message) as exc:
        scenario_from_dict(data)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize(
    ("site", "message"),
    [
        ({"0/0": {"strategy": "nope"}}, r"network.site.0/0.strategy: unknown strategy 'nope' \(known: .*dr"),
        ({"0/0": {"controller": "nope"}}, r"network.site.0/0.controller: unknown controller 'nope'"),
        ({"0/0": {"strategy": {"name": "dr", "bogus": 1}}}, r"strategy 'dr' has no parameter 'bogus'"),
        ({"0/0": {"controller": {"name": "cbf-qp", "phi": -1.0}}}, r"network.site.0/0.controller: .*phi"),
    ],
)
def test_unknown_plugins_and_parameters_fail_before_anything_is_written(tmp_path, site, message):
    sc = _network(junctions=("0/0", "0/1")).replace(network__site=site)
    out = tmp_path / "run"
    with pytest.raises(ConfigError, match=message) as exc:
        run_scenario(sc, out_dir=out)
    assert "\n" not in str(exc.value)
    assert not out.exists() and not list(tmp_path.glob(".run.partial-*"))


@pytest.mark.sumo
def test_a_site_that_all_does_not_pick_is_an_error(tmp_path):
    sc = _network(junctions=("all",)).replace(network__site={"gneJ9": {"strategy": "dr"}})  # the net's end
    out = tmp_path / "run"
    with pytest.raises(ConfigError, match=r'network.site.gneJ9: .*not one of the junctions .*\["all"\]'):
        run_scenario(sc, out_dir=out)
    assert not out.exists() and not list(tmp_path.glob(".run.partial-*"))


@pytest.mark.sumo
def test_junctions_planned_by_different_strategies_and_controllers(tmp_path):
    scenario, out = tmp_path / "sites.toml", tmp_path / "run"
    scenario.write_text(SITES_TOML.replace('net = "grid6"', f'net = "{GRID6.as_posix()}"'), encoding="utf-8")
    cmd = [sys.executable, "-m", "cavsumo", "run", "--scenario", str(scenario), "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert s["status"] == "complete" and s["collisions"] == 0
    own = {j["junction"]: (j["strategy"], j["controller"]) for j in s["junctions"]}
    assert own == {"0/0": ("dr", "analytic"), "0/1": ("fifo", "analytic"), "1/1": ("fifo", "cbf-qp")}
    assert (s["strategy"], s["controller"]) == ("fifo", "analytic")  # the scenario's default
    assert s["per_junction"] is True and s["strategies"] == ["dr", "fifo"]
    assert s["controllers"] == ["analytic", "cbf-qp"]
    assert all(j["vehicles_crossed"] > 0 and j["collisions"] == 0 for j in s["junctions"])
    # DR re-sequences (more than one sequence per decision at times); FIFO evaluates exactly one
    seqs = pd.read_csv(out / "decisions.csv").groupby("junction")["sequences_evaluated"]
    assert seqs.max()["0/0"] > 1 and seqs.max()["0/1"] == seqs.min()["0/1"] == 1 and seqs.max()["1/1"] == 1
    # the printed table has a strategy / controller per junction
    row = next(line for line in proc.stdout.splitlines() if line.startswith("1/1 "))
    assert "fifo / cbf-qp" in row and "per junction below" in proc.stdout
    # config.toml records every site's plug-ins with their parameters spelled out, and reruns as is
    again = load_scenario(out / "config.toml")
    site = {x.junction: x for x in again.network.site}
    assert site["0/0"].strategy.name == "dr" and "alpha" in site["0/0"].strategy.param_dict()
    assert site["1/1"].controller.param_dict()["phi"] == 1.8 and site["0/0"].controller is None
    assert dump_scenario(again) == (out / "config.toml").read_text(encoding="utf-8")


@pytest.mark.sumo
def test_a_named_site_left_to_sumo_is_a_warning(tmp_path, capsys):
    # trips from left_in to bottom_out pass 0/0 only: 2/1 (named in [network.site]) is left to SUMO
    sc = _network(junctions=("0/0", "2/1")).replace(
        network__site={"2/1": {"strategy": "dr"}},
        demand__origins={"left_in": 300.0},
        demand__destinations=["bottom_out"],
    )
    res = run_scenario(sc, out_dir=tmp_path / "run")
    err = capsys.readouterr().err
    assert "junction 2/1 is left to SUMO's right of way" in err and "[network.site.2/1]" in err
    assert [j["junction"] for j in res.summary["junctions"]] == ["0/0"]
    assert res.summary["per_junction"] is False and res.summary["strategies"] == ["fifo"]
    # left to SUMO, 2/1 keeps its own type in the run's network (grid6's junctions have traffic lights)
    types = {n.getID(): n.getType() for n in sumolib.net.readNet(str(tmp_path / "run" / "net.xml")).getNodes()}
    assert types["0/0"] == "right_before_left" and types["2/1"] == "traffic_light"
    assert not (tmp_path / "run" / "restore").exists()


@pytest.mark.sumo
def test_the_command_line_rejects_a_site_not_among_the_junctions(tmp_path):
    scenario, out = tmp_path / "sites.toml", tmp_path / "run"
    scenario.write_text(SITES_TOML.replace('net = "grid6"', f'net = "{GRID6.as_posix()}"'), encoding="utf-8")
    cmd = [sys.executable, "-m", "cavsumo", "run", "--scenario", str(scenario), "--junctions", "0/0,0/1",
           "--out", str(out)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("cavsumo: error: ") and "network.site.1/1" in line and "not among network.junctions" in line
    assert not out.exists() and not list(tmp_path.glob(".run.partial-*"))


@pytest.mark.sumo
def test_a_net_rebuilt_with_other_controlled_junctions_is_not_taken(tmp_path, capsys):
    """`restore_left` takes the net rebuilt with only the controlled junctions signal-free only
    when every controlled junction comes out as the routes, zones and models were built on."""
    import dataclasses

    from cavsumo.network_run import build_sites, restore_left

    sc = _network(junctions=("0/0", "2/1"))
    net, sites = build_sites(sc, tmp_path)
    assert [s.junction for s in sites] == ["0/0", "2/1"]
    assert restore_left(sc, net, sites) == net  # both controlled: nothing to restore

    def types():
        return {n.getID(): n.getType() for n in sumolib.net.readNet(str(net)).getNodes()}

    first = net.read_bytes()
    site = sites[0]
    changed = dataclasses.replace(site, model=dataclasses.replace(site.model, movements=site.model.movements[1:]))
    assert restore_left(sc, net, [changed]) == net
    assert "keep the right_before_left type" in capsys.readouterr().err
    assert net.read_bytes() == first and types()["2/1"] == "right_before_left"
    assert restore_left(sc, net, [site]) == net  # the same junction as built on: taken
    assert types()["0/0"] == "right_before_left" and types()["2/1"] == "traffic_light"
    assert not (tmp_path / "restore").exists()
