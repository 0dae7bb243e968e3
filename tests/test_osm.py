"""Real junctions: OSM import, candidate listing, strategies on 3-, 4- (multi-lane) and 5-arm
junctions of a hand-made OSM file and of a real OSM-derived network shipped with SUMO."""

from pathlib import Path

import pytest
import sumo as sumo_pkg

from cavsumo.cli import main
from cavsumo.config import DemandConfig, NetworkConfig, PluginConfig, RunConfig, Scenario
from cavsumo.network import osm
from cavsumo.pipeline import run_scenario

pytestmark = pytest.mark.sumo

DATA = Path(__file__).parent / "data"
INGOLSTADT = Path(sumo_pkg.__file__).parent / "tools" / "game" / "fkk_in" / "ingolstadt.net.xml.gz"


@pytest.fixture(scope="module")
def town(tmp_path_factory):
    return osm.import_osm(DATA / "small_town.osm", tmp_path_factory.mktemp("town"))


def test_import_drops_signals_and_footways(town):
    cands = {c.junction_id: c for c in osm.candidates(town)}
    assert {"1": 4, "5": 5, "9": 3} == {k: c.arms for k, c in cands.items()}
    assert cands["1"].node_type == "priority"  # the OSM traffic signal is gone
    assert cands["1"].lanes_per_arm.count(2) == 2  # the four-lane street: two lanes per direction
    assert cands["1"].lon == pytest.approx(11.0, abs=1e-5) and cands["1"].lat == pytest.approx(48.0, abs=1e-5)
    assert osm.junction_at(town, 11.0041, 48.0001) == "5"


def test_signal_free_exports_a_network_once_per_file_version(town, tmp_path):
    """Every candidate of a network is made signal-free from one plain-XML export per process
    (`cavsumo osm junctions` on a city map); another file is exported on its own."""

    def types(net):
        return {c.junction_id: c.node_type for c in osm.candidates(net)}

    first = osm.signal_free(town, "1", tmp_path / "a")
    again = osm.signal_free(town, "1", tmp_path / "b")
    other = osm.signal_free(town, "5", tmp_path / "c")
    body = [net.read_text().split("-->", 1)[1] for net in (first, again, other)]  # without netconvert's header
    assert body[0] == body[1] != body[2]
    assert not list((tmp_path / "a").glob("plain.*"))  # the copies it changed are gone
    assert types(first)["1"] == "right_before_left" == types(other)["5"] != types(first)["5"]
    assert len([k for k in osm._PLAIN if k[0] == str(town.resolve())]) == 1
    copy = tmp_path / "copy.net.xml"
    copy.write_bytes(first.read_bytes())  # another file, with junction 1 already signal-free
    both = osm.signal_free(copy, "5", tmp_path / "d")
    assert types(both)["1"] == types(both)["5"] == "right_before_left"


def test_signal_free_reuses_the_last_builds_of_the_process(town, tmp_path, monkeypatch):
    """A repeated run on the same file version and junctions copies the net built before instead
    of running netconvert again; a changed file, other junctions or an evicted build are built."""
    source = tmp_path / "src.net.xml"
    source.write_bytes(town.read_bytes())
    builds = []
    real = osm._netconvert
    monkeypatch.setattr(osm, "_netconvert", lambda args, what: builds.append(args) or real(args, what))

    first = osm.signal_free(source, ["1", "5"], tmp_path / "a")
    assert len(builds) == 2  # the plain-XML export and the rebuild
    again = osm.signal_free(source, ["5", "1"], tmp_path / "b")
    assert len(builds) == 2 and again.read_bytes() == first.read_bytes()
    osm.signal_free(source, "1", tmp_path / "c")  # other junctions: built
    assert len(builds) == 3
    for k, ids in enumerate(("5", "9", ["1", "9"], ["5", "9"])):  # four more: the first is evicted
        osm.signal_free(source, ids, tmp_path / f"e{k}")
    assert len(builds) == 7
    osm.signal_free(source, ["1", "5"], tmp_path / "f")
    assert len(builds) == 8
    source.write_bytes(town.read_bytes() + b"\n")  # another version of the file: exported and built again
    changed = osm.signal_free(source, ["1", "5"], tmp_path / "g")
    assert len(builds) == 10 and changed.read_text().split("-->", 1)[1] == first.read_text().split("-->", 1)[1]
    assert len(list(osm._built_dir[0].glob("*.net.xml"))) <= osm._BUILT_KEEP


def test_a_forked_child_keeps_its_signal_free_builds_apart(town, tmp_path):
    """A forked process (a sweep member, a user's multiprocessing) starts with no kept builds and
    writes its copies elsewhere: neither process is handed the other's net."""
    import os

    source = tmp_path / "src.net.xml"
    source.write_bytes(town.read_bytes())
    mine = osm.signal_free(source, "1", tmp_path / "parent")
    kept = dict(osm._BUILT)
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: report what it found, build another junction, leave at once
        try:
            fresh = not osm._BUILT and not osm._built_dir
            osm.signal_free(source, "5", tmp_path / "child")
            apart = osm._built_dir[0] not in {c.parent for c in kept.values()}
            osm._cleanup(osm._built_dir[0], os.getpid())
            os.write(write, b"ok" if fresh and apart else b"shared")
        finally:
            os._exit(0)
    os.close(write)
    with os.fdopen(read, "rb") as fh:
        answer = fh.read()
    os.waitpid(pid, 0)
    assert answer == b"ok"
    assert osm._BUILT == kept and all(c.is_file() for c in kept.values())
    again = osm.signal_free(source, "1", tmp_path / "again")
    assert again.read_bytes() == mine.read_bytes()


def test_cli_lists_junctions(town, capsys):
    assert main(["osm", "junctions", str(town)]) == 0
    out = capsys.readouterr().out
    assert "lanes per arm" in out and "48.002000" in out


@pytest.mark.parametrize("junction", ["1", "5", "9"])
@pytest.mark.parametrize("strategy", ["fifo", "modified-fifo", "dr", "mcts", "exact"])
def test_every_strategy_on_the_hand_made_junctions(town, tmp_path, junction, strategy):
    params = {"mcts": (("iterations", 8),), "exact": (("budget_ms", 0.0),)}.get(strategy, ())  # no wall-clock budgets
    sc = Scenario(
        run=RunConfig(duration_s=600.0, seed=1),
        network=NetworkConfig(net=str(town), junction=junction),
        demand=DemandConfig(rates_veh_h=(250.0,) * 4),
    ).replace(strategy=PluginConfig(strategy, params))
    res = run_scenario(sc, out_dir=tmp_path / "run")
    s, v = res.summary, res.vehicles
    assert s["collisions"] == 0
    assert s["vehicles_crossed"] > 80
    assert (v[v["crossed"]]["arrival_error_s"].abs() <= 0.1).mean() >= 0.99
    assert s["min_headway_s"] >= 1.5 - 0.1
    approaches = set(v["approach"])
    assert len(approaches) == {"1": 4, "5": 5, "9": 3}[junction]


@pytest.mark.parametrize("strategy", ["fifo", "dr", "mcts"])
def test_real_osm_network_multilane_junction(tmp_path, strategy):
    params = (("iterations", 8),) if strategy == "mcts" else ()
    sc = Scenario(
        run=RunConfig(duration_s=600.0, seed=2),
        network=NetworkConfig(net=str(INGOLSTADT), junction="gneJ21"),
        demand=DemandConfig(rates_veh_h=(200.0,) * 4),
    ).replace(strategy=PluginConfig(strategy, params))
    res = run_scenario(sc, out_dir=tmp_path / "run")
    assert res.summary["collisions"] == 0
    assert res.summary["vehicles_crossed"] > 80
    lanes = res.vehicles["movement"].nunique()
    assert lanes >= 6


def test_run_by_lonlat_and_scenario_file(town, tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(f'[network]\nnet = "{town}"\nlonlat = [11.0041, 48.0001]\n[run]\nduration_s = 120.0\n')
    assert main(["run", "--scenario", str(path), "--out", str(tmp_path / "r")]) == 0
    from cavsumo.config import load_scenario

    assert load_scenario(tmp_path / "r" / "config.toml").network.lonlat == (11.0041, 48.0001)
    assert (tmp_path / "r" / "net.xml").exists()


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--junction", "nope"], "junction 'nope' is not in"),
        (["--junction", "4"], "has 1 arm(s)"),
        (["--lonlat", "12.5,40.0"], "is outside the network"),
        (
            [
                "--lonlat",
                "11.0",
            ],
            "--lonlat must be 2 comma-separated numbers",
        ),
    ],
)
def test_bad_junctions_are_one_line_errors(town, tmp_path, capsys, argv, fragment):
    out = tmp_path / "never"
    code = (
        main(["run", "--net", str(town), *argv, "--duration", "30", "--out", str(out)])
        if argv[0] != "--lonlat" or "," in argv[1]
        else None
    )
    if code is None:
        with pytest.raises(SystemExit) as exc:
            main(["run", "--net", str(town), *argv, "--out", str(out)])
        assert exc.value.code == 2
    else:
        assert code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert fragment in err
    assert not out.exists()


def test_junction_without_conflicts_and_short_zones(tmp_path, capsys):
    assert main(["run", "--net", str(INGOLSTADT), "--junction", "307836291", "--out", str(tmp_path / "a")]) == 2
    assert "has no conflicts" in capsys.readouterr().err
    assert main(["run", "--net", str(INGOLSTADT), "--junction", "335525545", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "m are needed to stop from v_max" in err and "set [vehicle] v_max and crossing_speed to at most" in err


def test_osm_file_netconvert_rejects(tmp_path, capsys):
    bad = tmp_path / "bad.osm"
    bad.write_text("<osm><node id='1' lat='x' lon='y'/></osm>")
    assert main(["osm", "import", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cavsumo: error:") and "\n" not in err
    assert main(["osm", "import", str(tmp_path / "missing.osm"), "--out", str(tmp_path / "o")]) == 2
    assert "no such OSM file" in capsys.readouterr().err


def test_sweep_on_a_users_junction(town, tmp_path):
    from cavsumo.experiments.sweep import load_sweep, run_sweep

    path = tmp_path / "sw.toml"
    path.write_text(
        f'[network]\nnet = "{town}"\njunction = "5"\n[run]\nduration_s = 120.0\n'
        '[sweep]\nseeds = [1]\n[sweep.grid]\nstrategy = ["fifo", "dr"]\n'
    )
    df = run_sweep(load_sweep(path), out_dir=tmp_path / "out", workers=2, progress=False)
    assert (df["status"] == "complete").all() and set(df["strategy"]) == {"fifo", "dr"}


BS3D = Path(sumo_pkg.__file__).parent / "tools" / "game" / "bs3d" / "bs.net.xml"


def test_road_speed_limits_set_the_planned_speeds(tmp_path, capsys):
    """bs3d's 30 km/h approaches: planned at the road's 8.33 m/s, not the vehicle's 15 m/s; with
    road speeds off the same junction needs a zone the network does not have."""
    import pandas as pd

    out = tmp_path / "run"
    code = main(
        ["run", "--net", str(BS3D), "--junction", "34814866", "--duration", "90", "--rate", "300", "--out", str(out)]
    )
    assert code == 0, capsys.readouterr().err
    scenario = (out / "config.toml").read_text()
    assert "road_speeds = true" in scenario
    (out / "again.toml").write_text(scenario.replace("trajectories = false", "trajectories = true"))
    assert main(["run", "--scenario", str(out / "again.toml"), "--out", str(tmp_path / "traj")]) == 0
    traj = pd.read_csv(tmp_path / "traj" / "trajectories.csv.gz")
    approach = traj[traj["distance_to_stop_m"] > 0]
    assert len(approach) > 100 and approach["speed"].max() <= 8.34  # never above the road's limit in the zone
    capsys.readouterr()
    (tmp_path / "fast.toml").write_text(scenario.replace("road_speeds = true", "road_speeds = false"))
    assert main(["run", "--scenario", str(tmp_path / "fast.toml"), "--out", str(tmp_path / "fast")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "m are needed to stop from v_max 15.00 m/s" in err and "at most" in err
    assert not (tmp_path / "fast").exists()
