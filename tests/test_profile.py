"""Study profiles: settings laid under every sweep (`cavsumo reproduce --profile`)."""

import json
from pathlib import Path

import pytest

from cavsumo.cli import main
from cavsumo.config import load_scenario
from cavsumo.errors import ConfigError
from cavsumo.experiments import reproduce as reproduce_mod
from cavsumo.experiments.reproduce import UnsafeStudy, default_scenarios, resolve_profile
from cavsumo.experiments.sweep import load_profile, load_sweep

PROFILE = """[profile]
name = "tiny"
delay = "exit"
why = "a test"
[network]
conflict_zone_m = 30.0
[vehicle]
v_min = 2.0
[headway]
left_s = 2.0
"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_profile_settings_lie_under_the_sweep_file_and_its_grid(tmp_path):
    prof = load_profile(_write(tmp_path, "p.toml", PROFILE))
    assert (prof.name, prof.delay, prof.why) == ("tiny", "exit", "a test")
    sweep = _write(
        tmp_path,
        "s.toml",
        '[sweep]\nseeds = [1]\n[sweep.grid]\n"vehicle.v_min" = [0.0, 3.0]\n[headway]\nleft_s = 2.5\n',
    )
    runs = load_sweep(sweep, profile=prof)
    assert [r.scenario.vehicle.v_min for r in runs] == [0.0, 3.0]  # the grid wins
    assert all(r.scenario.headway.left_s == 2.5 for r in runs)  # the file's own value wins
    assert all(r.scenario.network.conflict_zone_m == 30.0 for r in runs)  # the profile fills the rest
    plain = load_sweep(sweep)
    assert all(r.scenario.network.conflict_zone_m == 0.0 for r in plain)
    assert {r.run_id for r in plain}.isdisjoint(r.run_id for r in runs)  # a profile's runs never mix with others


def test_tied_grid_keys_take_each_value_together(tmp_path):
    sweep = _write(
        tmp_path,
        "s.toml",
        '[sweep]\nseeds = [1]\n[sweep.grid]\n"vehicle.entry_speed,vehicle.crossing_speed" = [12.0, 14.0]\n',
    )
    runs = load_sweep(sweep)
    assert [(r.scenario.vehicle.entry_speed, r.scenario.vehicle.crossing_speed) for r in runs] == [
        (12.0, 12.0),
        (14.0, 14.0),
    ]


def test_bad_profiles_are_refused_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match="profile.delay"):
        load_profile(_write(tmp_path, "a.toml", '[profile]\ndelay = "later"\n'))
    with pytest.raises(ConfigError, match="vehicle.v_min"):
        load_profile(_write(tmp_path, "b.toml", "[vehicle]\nv_min = -1.0\n"))
    with pytest.raises(ConfigError, match="profile.colour"):
        load_profile(_write(tmp_path, "c.toml", '[profile]\ncolour = "red"\n'))
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--profile", "nope"]) == 2


def test_the_shipped_paper_profile_loads_under_every_paper_sweep():
    prof = resolve_profile("paper", default_scenarios())
    assert prof.name == "paper" and prof.why
    for name in reproduce_mod.PAPER_SWEEPS:
        runs = load_sweep(default_scenarios() / f"{name}.toml", seeds=[1], profile=prof)
        assert runs and all(
            r.scenario.network.conflict_zone_m == dict(prof.settings)["network"]["conflict_zone_m"] for r in runs
        )


@pytest.mark.sumo
def test_reproduce_under_a_profile_records_it_and_refuses_to_mix(tmp_path):
    scen = tmp_path / "scen"
    scen.mkdir()
    _write(
        scen,
        "table1.toml",
        '[run]\nduration_s = 60.0\n[sweep]\nseeds = [1]\n[sweep.grid]\nstrategy = ["fifo"]\n"demand.rate" = [270]\n',
    )
    _write(scen, "profile.toml", PROFILE.replace('name = "tiny"', 'name = "paper"'))
    out = tmp_path / "study"
    assert (
        main(
            [
                "reproduce",
                "--out",
                str(out),
                "--scenarios",
                str(scen),
                "--only",
                "table1",
                "--profile",
                "paper",
                "--no-progress",
            ]
        )
        == 0
    )
    study = json.loads((out / "study.json").read_text())
    assert study["profile"] == "paper" and study["delay"] == "exit"
    run_dir = next(p for p in (out / "table1" / "runs").iterdir() if p.is_dir())
    sc = load_scenario(run_dir / "config.toml")
    assert sc.network.conflict_zone_m == 30.0 and sc.vehicle.v_min == 2.0 and sc.admission == "feasible"
    assert main(["reproduce", "--out", str(out), "--scenarios", str(scen), "--only", "table1", "--no-progress"]) == 2


def test_reproduce_fails_when_the_study_had_a_collision(tmp_path, monkeypatch):
    scen = tmp_path / "scen"
    scen.mkdir()
    _write(scen, "table1.toml", "[sweep]\nseeds = [1]\n")
    monkeypatch.setattr(reproduce_mod, "run_sweep", lambda runs, **kw: None)
    monkeypatch.setattr(
        reproduce_mod, "build_report", lambda root, out: {"safety": {"total": {"collisions": 2, "unsafe_runs": 1}}}
    )
    with pytest.raises(UnsafeStudy, match="2 SUMO collision"):
        reproduce_mod.reproduce(out=tmp_path / "o", scenarios=scen, only=("table1",), progress=False)
    assert UnsafeStudy.exit_code == 3


@pytest.mark.sumo
def test_sweep_under_a_profile_file(tmp_path):
    prof = _write(tmp_path, "p.toml", PROFILE)
    sweep = _write(tmp_path, "s.toml", "[run]\nduration_s = 60.0\n[sweep]\nseeds = [1]\n")
    out = tmp_path / "sw"
    assert main(["sweep", str(sweep), "--out", str(out), "--profile", str(prof), "--no-progress"]) == 0
    assert json.loads((out / "study.json").read_text())["profile"] == "tiny"
    run_dir = next(p for p in (out / "runs").iterdir() if p.is_dir())
    assert load_scenario(run_dir / "config.toml").network.conflict_zone_m == 30.0
