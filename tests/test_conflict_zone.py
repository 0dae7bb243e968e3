"""Junction size as a parameter: `[network] conflict_zone_m` / `--conflict-zone` on the generated cross."""

from __future__ import annotations

import json
import math

import pytest

sumolib = pytest.importorskip("sumolib")

from cavsumo.cli import main  # noqa: E402
from cavsumo.config import DemandConfig, NetworkConfig, RunConfig, Scenario, load_scenario  # noqa: E402
from cavsumo.errors import ConfigError, NetworkError  # noqa: E402
from cavsumo.network.build import APPROACHES, build_cross  # noqa: E402
from cavsumo.network.reader import load_intersection  # noqa: E402

pytestmark = pytest.mark.sumo

LENGTHS = (250.0, 150.0, 200.0, 120.0)


def straight_paths(net_path) -> list[float]:
    model = load_intersection(net_path)
    return [m.path_length for m in model.movements if m.turn == "straight"]


def lane_lengths(net_path) -> dict[str, float]:
    net = sumolib.net.readNet(str(net_path))
    return {e.getID(): e.getLane(0).getLength() for e in net.getEdges()}


@pytest.mark.parametrize("size, width", [(15.0, 3.2), (22.5, 3.2), (30.0, 3.2), (45.0, 3.2), (100.0, 3.2), (30.0, 3.5)])
def test_straight_path_is_the_requested_size_and_lanes_stay_exact(tmp_path, size, width):
    net = build_cross(lengths=LENGTHS, out_dir=tmp_path, lane_width=width, conflict_zone=size)
    paths = straight_paths(net)
    assert len(paths) == 4
    assert all(abs(p - size) <= 0.5 for p in paths), paths
    got = lane_lengths(net)
    for a, want in zip(APPROACHES, LENGTHS):
        assert got[f"{a}_in"] == pytest.approx(want, abs=0.01)
        assert got[f"{a}_out"] == pytest.approx(150.0, abs=0.01)
    assert 'radius="' in (tmp_path / "cross.nod.xml").read_text()
    model = load_intersection(net)
    assert {a.name: a.zone_length for a in model.approaches} == pytest.approx(dict(zip(APPROACHES, LENGTHS)), abs=0.01)
    # the turns grow with the junction: right < left < straight
    by_turn = {m.turn: m.path_length for m in model.movements}
    assert by_turn["right"] < by_turn["left"] < by_turn["straight"]


def test_default_junction_is_unchanged(tmp_path):
    plain = build_cross(lengths=LENGTHS, out_dir=tmp_path / "a")
    zero = build_cross(lengths=LENGTHS, out_dir=tmp_path / "b", conflict_zone=0.0)
    assert plain.read_bytes() == zero.read_bytes()
    assert "radius" not in (tmp_path / "b" / "cross.nod.xml").read_text()
    assert straight_paths(zero) == [14.4] * 4  # netconvert's default for 3.2 m lanes


def test_too_small_a_junction_is_a_one_line_network_error(tmp_path):
    with pytest.raises(NetworkError) as info:
        build_cross(lengths=LENGTHS, out_dir=tmp_path, conflict_zone=10.0)
    text = str(info.value)
    assert "network.conflict_zone_m" in text and "14.40 m" in text and "\n" not in text
    # within the 0.5 m tolerance of the default size it is built
    assert all(
        abs(p - 14.0) <= 0.5 for p in straight_paths(build_cross(lengths=LENGTHS, out_dir=tmp_path, conflict_zone=14.0))
    )


@pytest.mark.parametrize("bad", [-1.0, 100.5, math.nan, math.inf, "x"])
def test_bad_conflict_zone_values_are_rejected(tmp_path, bad):
    with pytest.raises(ConfigError, match="conflict_zone"):
        build_cross(lengths=LENGTHS, out_dir=tmp_path, conflict_zone=bad)


def test_config_field(tmp_path):
    assert NetworkConfig().conflict_zone_m == 0.0
    with pytest.raises(ConfigError, match=r"network\.conflict_zone_m.*at most 100"):
        NetworkConfig(conflict_zone_m=120.0)
    with pytest.raises(ConfigError, match=r"network\.conflict_zone_m: applies to the generated cross only"):
        NetworkConfig(net="city.net.xml", junction="J1", conflict_zone_m=30.0)
    path = tmp_path / "s.toml"
    path.write_text("[network]\nconflict_zone_m = 30\n")
    assert load_scenario(path).network.conflict_zone_m == 30.0
    path.write_text('[network]\nconflict_zone_m = "big"\n')
    with pytest.raises(ConfigError, match="network.conflict_zone_m"):
        load_scenario(path)


def test_cli_network_builds_the_size(tmp_path):
    assert main(["network", "--lengths", "250,250,250,250", "--conflict-zone", "30", "--out", str(tmp_path)]) == 0
    assert all(abs(p - 30.0) <= 0.5 for p in straight_paths(tmp_path / "net.xml"))


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--conflict-zone", "10"], "network.conflict_zone_m"),
        (["--conflict-zone", "500"], "network.conflict_zone_m"),
        (["--net", "city.net.xml", "--junction", "J1", "--conflict-zone", "30"], "applies to the generated cross only"),
    ],
)
def test_cli_run_bad_conflict_zone_is_one_line_exit_2(tmp_path, capsys, argv, fragment):
    out = tmp_path / "never"
    assert main(["run", *argv, "--duration", "10", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cavsumo: error:") and fragment in err and "\n" not in err
    assert not out.exists()


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("conflict_model", ["subzones", "geometry"])
@pytest.mark.parametrize("size", [30.0, 45.0])
def test_large_junction_runs_without_collisions(tmp_path, size, conflict_model, seed):
    """450 veh/h per lane for 600 s. Before the subzone model was made safe, its bare
    quadrants gave 0/0/0 collisions at 30 m and 18/34/37 at 45 m (seeds 1-3, 1200 s)."""
    sc = Scenario(
        run=RunConfig(duration_s=600.0, seed=seed),
        demand=DemandConfig(rates_veh_h=(450.0,) * 4),
        network=NetworkConfig(conflict_zone_m=size, conflict_model=conflict_model),
    )
    from cavsumo.pipeline import run_scenario

    result = run_scenario(sc, out_dir=tmp_path / "run")
    s = result.summary
    assert s["collisions"] == 0, s.get("collisions_where")
    assert s["status"] == "complete"
    assert s["vehicles_crossed"] > 250  # 4 lanes x 450 veh/h x 600 s = 300 expected
    config = load_scenario(result.out_dir / "config.toml")
    assert config.network.conflict_zone_m == size and config.network.conflict_model == conflict_model
    paths = straight_paths(result.out_dir / "net.xml")
    assert all(abs(p - size) <= 0.5 for p in paths)
    assert json.loads((result.out_dir / "summary.json").read_text())["collisions"] == 0
