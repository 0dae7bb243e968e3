"""Network layer: the generated cross (real netconvert) and the intersection model."""

from __future__ import annotations

import math
import random
import re
import subprocess
from pathlib import Path

import pytest

sumolib = pytest.importorskip("sumolib")

from cavsumo.errors import ConfigError, NetworkError  # noqa: E402
from cavsumo.network import build  # noqa: E402
from cavsumo.network.build import PAPER_GEOMETRIES, build_cross, build_paper_networks  # noqa: E402
from cavsumo.network.model import QUADRANTS  # noqa: E402
from cavsumo.network.reader import load_intersection  # noqa: E402

pytestmark = pytest.mark.sumo

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "networks"
OPPOSING_LEFTS = {("N.left", "S.left"), ("E.left", "W.left")}


@pytest.fixture(scope="module")
def paper_nets(tmp_path_factory) -> dict[str, Path]:
    return build_paper_networks(tmp_path_factory.mktemp("paper"))


@pytest.fixture(scope="module")
def model(paper_nets):
    return load_intersection(paper_nets["symmetric"])


@pytest.fixture(scope="module")
def centre(paper_nets):
    return sumolib.net.readNet(str(paper_nets["symmetric"]), withInternal=True).getNode("C")


def lane_lengths(net_path: Path) -> dict[str, float]:
    net = sumolib.net.readNet(str(net_path))
    return {e.getID(): e.getLane(0).getLength() for e in net.getEdges()}


def labelled(model, pairs) -> set[tuple[str, str]]:
    return {(model.movements[i].label, model.movements[j].label) for i, j in pairs}


def sumo_foes(model, node) -> set[tuple[int, int]]:
    n = len(model.movements)
    li = [m.link_index for m in model.movements]
    return {(i, j) for i in range(n) for j in range(i + 1, n) if node.areFoes(li[i], li[j])}


# --------------------------------------------------------------------------- build


@pytest.mark.parametrize("name", sorted(PAPER_GEOMETRIES))
def test_paper_lane_lengths(paper_nets, name):
    got = lane_lengths(paper_nets[name])
    for approach, want in zip(build.APPROACHES, PAPER_GEOMETRIES[name]):
        assert got[f"{approach}_in"] == pytest.approx(want, abs=0.01)
        assert got[f"{approach}_out"] == pytest.approx(150.0, abs=0.01)


def test_random_geometry_lengths(tmp_path):
    rng = random.Random(20240521)
    lengths = tuple(round(rng.uniform(10.0, 400.0), 3) for _ in range(4))
    net = build_cross(lengths=lengths, out_dir=tmp_path, lane_width=3.5, exit_length=61.234)
    got = lane_lengths(net)
    for approach, want in zip(build.APPROACHES, lengths):
        assert got[f"{approach}_in"] == pytest.approx(want, abs=0.01)
        assert got[f"{approach}_out"] == pytest.approx(61.234, abs=0.01)
    m = load_intersection(net)
    assert {a.name: a.zone_length for a in m.approaches} == pytest.approx(
        dict(zip(build.APPROACHES, lengths)), abs=0.01
    )


def test_rebuild_is_byte_identical(paper_nets, tmp_path):
    again = build_cross(lengths=PAPER_GEOMETRIES["one-short"], out_dir=tmp_path / "x")
    assert again.read_bytes() == paper_nets["one-short"].read_bytes()
    text = again.read_text()
    assert not re.search(r"\d{4}-\d\d-\d\dT\d\d:", text)  # no timestamp
    assert str(tmp_path) not in text  # no absolute paths


def _body(net_xml: str) -> str:
    """A net file without netconvert's header comment (which names its version)."""
    return net_xml.split("-->", 1)[1]


def test_shipped_networks_equal_fresh_build(paper_nets):
    for name, fresh in paper_nets.items():
        shipped = SHIPPED / name / "net.xml"
        assert shipped.is_file(), f"missing {shipped}; run build_paper_networks(Path('networks'))"
        ours, theirs = shipped.read_text(), fresh.read_text()
        same = _body(ours) == _body(theirs)
        version = re.search(r"netconvert (\S+)", ours[:300])
        if not same and version and version.group(1) not in theirs[:300]:  # another netconvert writes another net
            pytest.skip(f"shipped networks were built with netconvert {version.group(1)}")
        assert same, name
        for plain in ("cross.nod.xml", "cross.edg.xml"):
            assert (SHIPPED / name / plain).read_bytes() == (fresh.parent / plain).read_bytes()


def test_junction_type_and_connections(paper_nets):
    net = sumolib.net.readNet(str(paper_nets["symmetric"]), withInternal=True)
    node = net.getNode("C")
    assert node.getType() == "right_before_left"
    assert node.getCoord() == (0.0, 0.0)
    conns = [c for c in node.getConnections() if c.getFrom().getFunction() == ""]
    assert len(conns) == 12
    assert all(c.getDirection() != "t" for c in conns)
    assert all(c.getViaLaneID() for c in conns)  # internal links on
    assert all(c.getFrom().getID()[0] != c.getTo().getID()[0] for c in conns)  # no U-turns
    assert all(lane.getSpeed() == 15.0 for e in net.getEdges() for lane in e.getLanes())


@pytest.mark.parametrize(
    "bad",
    [
        (250, 250, 250),
        (250, 250, 250, 5.0),
        (250, 250, 250, math.inf),
        (250, 250, 250, math.nan),
        (250, -1, 250, 250),
        (250, "x", 250, 250),
    ],
)
def test_bad_lengths_rejected(tmp_path, bad):
    with pytest.raises(ConfigError):
        build_cross(lengths=bad, out_dir=tmp_path)


def test_bad_other_arguments_rejected(tmp_path):
    with pytest.raises(ConfigError):
        build_cross(lengths=(250,) * 4, out_dir=tmp_path, exit_length=0.0)
    with pytest.raises(ConfigError):
        build_cross(lengths=(250,) * 4, out_dir=tmp_path, lane_width=0.5)
    with pytest.raises(ConfigError):
        build_cross(lengths=(250,) * 4, out_dir=tmp_path, speed=-1.0)


def test_netconvert_failure_is_one_line_network_error(tmp_path):
    with pytest.raises(NetworkError) as info:
        build._run_netconvert(["--node-files", "missing.nod.xml", "--output-file", "net.xml"], cwd=tmp_path)
    assert "\n" not in str(info.value) and "netconvert failed" in str(info.value)


# --------------------------------------------------------------------------- model


def test_approaches_and_movements(model):
    assert model.junction_id == "C"
    assert [a.name for a in model.approaches] == ["N", "E", "S", "W"]
    assert [a.edge_id for a in model.approaches] == ["N_in", "E_in", "S_in", "W_in"]
    assert all(a.lane_ids == (f"{a.edge_id}_0",) for a in model.approaches)
    assert len(model.movements) == 12
    assert [m.index for m in model.movements] == list(range(12))
    assert sorted(m.link_index for m in model.movements) == list(range(12))
    for turn in ("left", "straight", "right"):
        assert sum(m.turn == turn for m in model.movements) == 4
    ns = model.movement_for("N", "straight")
    assert (ns.from_lane, ns.to_lane, ns.via) == ("N_in_0", "S_out_0", (":C_1_0",))
    assert model.movement("W_in_0", "N_out_0") == model.movement_for("W", "left")
    with pytest.raises(ValueError, match="known"):
        model.movement("N_in_0", "N_out_0")  # no U-turn
    with pytest.raises(ConfigError, match="unknown conflict model 'grid'.*known: subzones, geometry"):
        model.conflict_model("grid")


def test_path_lengths(model):
    # SUMO's internal lanes on the 3.2 m cross: the left turn cuts the corner and is
    # shorter than the straight one (14.19 vs 14.40 m); the right turn is 9.03 m.
    by_turn = {}
    for m in model.movements:
        assert m.path_length > 0
        assert m.path_length == pytest.approx(sum(math.dist(p, q) for p, q in zip(m.shape, m.shape[1:])), abs=0.02)
        by_turn.setdefault(m.turn, set()).add(m.path_length)
    assert by_turn == {"straight": {14.4}, "left": {14.19}, "right": {9.03}}
    assert min(by_turn["straight"]) > max(by_turn["left"]) > max(by_turn["right"])


def test_geometry_model_matches_sumo_foes(model, centre):
    geo = model.conflict_model("geometry")
    foes = sumo_foes(model, centre)
    n = len(model.movements)
    li = [m.link_index for m in model.movements]
    # SUMO's foe table is symmetric here and lists 30 of the 66 pairs
    assert all(centre.areFoes(li[i], li[j]) == centre.areFoes(li[j], li[i]) for i in range(n) for j in range(n))
    assert len(foes) == 30
    # with the near-miss rule (1.8 m) the geometry model is exactly SUMO's table
    assert geo.conflicting_pairs() == foes
    # what each decided kind contributes
    kinds = {}
    for r, name in enumerate(geo.resources):
        kinds.setdefault(name.split(":")[0], []).append(r)
    assert len(kinds["merge"]) == 4 and all(len(geo.users(r)) == 3 for r in kinds["merge"])
    assert len(kinds["cross"]) == 16
    near = {tuple(sorted(model.movements[m].label for m in geo.users(r))) for r in kinds["near"]}
    assert near == {tuple(sorted(p)) for p in OPPOSING_LEFTS}
    merge_pairs = {(a, b) for r in kinds["merge"] for k, a in enumerate(geo.users(r)) for b in geo.users(r)[k + 1 :]}
    assert len(merge_pairs) == 12 and merge_pairs <= foes  # SUMO lists merges as foes
    # no movement pair from the same approach conflicts
    assert all(model.movements[i].approach != model.movements[j].approach for i, j in foes)


def test_geometry_without_near_miss_rule_misses_exactly_the_opposing_lefts(paper_nets, model, centre):
    # The opposing left turns' centre lines pass 1.70 m apart (sqrt(2) * 1.2 m, between
    # (0.6, 0.6) and (-0.6, -0.6)): a 1.65 m vehicle width leaves them without a
    # resource, 1.75 m gives them one.
    nl, sl = model.movement_for("N", "left"), model.movement_for("S", "left")
    assert min(math.dist(p, q) for p in nl.shape for q in sl.shape) == pytest.approx(1.2 * math.sqrt(2), abs=1e-6)
    narrow = load_intersection(paper_nets["symmetric"], vehicle_width=1.65).conflict_model("geometry")
    missing = sumo_foes(model, centre) - narrow.conflicting_pairs()
    assert labelled(model, missing) == OPPOSING_LEFTS
    assert narrow.conflicting_pairs() <= sumo_foes(model, centre)
    wide = load_intersection(paper_nets["symmetric"], vehicle_width=1.75).conflict_model("geometry")
    assert wide.conflicting_pairs() == sumo_foes(model, centre)


def test_geometry_offsets(model):
    geo = model.conflict_model("geometry")
    for m in model.movements:
        offsets = [s for _, s in geo.uses[m.index]]
        assert offsets == sorted(offsets)
        assert all(0.0 <= s <= m.path_length for s in offsets)
    ns, es = model.movement_for("N", "straight"), model.movement_for("E", "straight")
    r = geo.resources.index("cross:N.straight|E.straight")
    # they cross at (-1.6, 1.6): 5.6 m into N->S (entry at y=7.2), 8.8 m into E->W (entry at x=7.2)
    assert geo.offset(ns.index, r) == pytest.approx(5.6, abs=1e-6)
    assert geo.offset(es.index, r) == pytest.approx(8.8, abs=1e-6)
    merge = geo.resources.index("merge:W_out_0")
    assert {model.movements[m].label for m in geo.users(merge)} == {"N.right", "E.straight", "S.left"}
    for m in geo.users(merge):
        assert geo.offset(m, merge) == model.movements[m].path_length
    nl = model.movement_for("N", "left")
    near = geo.resources.index("near:N.left|S.left")
    assert geo.offset(nl.index, near) == pytest.approx(nl.path_length / 2, abs=0.01)


def test_subzone_model(model):
    sub = model.conflict_model("subzones")
    assert sub.resources == QUADRANTS
    count = {"straight": 2, "left": 3, "right": 1}
    for m in model.movements:
        row = sub.uses[m.index]
        assert len(row) == count[m.turn]
        offsets = [s for _, s in row]
        assert offsets[0] == 0.0 and all(a < b for a, b in zip(offsets, offsets[1:]))
        assert offsets[-1] < m.path_length
    q = {m.label: [sub.resources[r] for r in sub.resources_of(m.index)] for m in model.movements}
    assert q["N.straight"] == ["NW", "SW"]
    assert q["N.left"] == ["NW", "NE", "SE"]
    assert q["N.right"] == ["NW"]
    assert q["W.left"] == ["SW", "NW", "NE"]
    assert sub.uses[model.movement_for("N", "straight").index][1][1] == pytest.approx(7.2)  # the centre line y=0
    # opposite straights share no quadrant
    pairs = labelled(model, sub.conflicting_pairs())
    assert ("N.straight", "S.straight") not in pairs and ("E.straight", "W.straight") not in pairs
    # a right turn shares its quadrant only with its own approach's movements (same lane),
    # the straight it merges with, the opposing left it merges with, and the left turn
    # from its left (which passes the same quadrant near the centre)
    nw = sub.resources.index("NW")
    assert {model.movements[m].label for m in sub.users(nw)} == {
        "N.right",
        "N.straight",
        "N.left",
        "E.straight",
        "S.left",
        "W.left",
    }


def test_subzones_more_conservative_than_sumo(model, centre):
    sub = model.conflict_model("subzones").conflicting_pairs()
    other_approach = {(i, j) for i, j in sub if model.movements[i].approach != model.movements[j].approach}
    foes = sumo_foes(model, centre)
    assert foes <= other_approach
    # the extra pairs: each right turn against the left turn entering its quadrant
    assert labelled(model, other_approach - foes) == {
        ("N.right", "W.left"),
        ("N.left", "E.right"),
        ("E.left", "S.right"),
        ("S.left", "W.right"),
    }


def test_model_is_frozen(model):
    with pytest.raises(AttributeError):
        model.junction_id = "X"
    with pytest.raises(TypeError):
        model.conflicts["x"] = None


def test_no_usable_junction(tmp_path):
    (tmp_path / "line.nod.xml").write_text(
        '<nodes><node id="A" x="0" y="0"/><node id="B" x="100" y="0"/><node id="C" x="200" y="0"/></nodes>\n'
    )
    (tmp_path / "line.edg.xml").write_text(
        '<edges><edge id="AB" from="A" to="B" numLanes="1"/><edge id="BC" from="B" to="C" numLanes="1"/></edges>\n'
    )
    subprocess.run(
        [
            build.netconvert_binary(),
            "--node-files",
            "line.nod.xml",
            "--edge-files",
            "line.edg.xml",
            "--output-file",
            "net.xml",
        ],
        cwd=tmp_path,
        check=True,
        capture_output=True,
    )
    with pytest.raises(NetworkError, match="no usable junction"):
        load_intersection(tmp_path / "net.xml")
    with pytest.raises(NetworkError, match="missing"):
        load_intersection(tmp_path / "net.xml", junction_id="B")


def test_unreadable_network(tmp_path):
    with pytest.raises(NetworkError, match="does not exist"):
        load_intersection(tmp_path / "nope.net.xml")
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge")
    with pytest.raises(NetworkError, match="cannot read"):
        load_intersection(bad)


def test_junction_without_subzones_is_geometry_only(tmp_path):
    # a T junction: three approaches, no quadrant model, geometry still agrees with SUMO
    (tmp_path / "t.nod.xml").write_text(
        '<nodes><node id="C" x="0" y="0" type="right_before_left"/><node id="E" x="100" y="0"/>'
        '<node id="S" x="0" y="-100"/><node id="W" x="-100" y="0"/></nodes>\n'
    )
    (tmp_path / "t.edg.xml").write_text(
        "<edges>"
        + "".join(
            f'<edge id="{a}_in" from="{a}" to="C" numLanes="1" width="3.2"/>'
            f'<edge id="{a}_out" from="C" to="{a}" numLanes="1" width="3.2"/>'
            for a in "ESW"
        )
        + "</edges>\n"
    )
    subprocess.run(
        [
            build.netconvert_binary(),
            "--node-files",
            "t.nod.xml",
            "--edge-files",
            "t.edg.xml",
            "--output-file",
            "net.xml",
            "--no-turnarounds",
        ],
        cwd=tmp_path,
        check=True,
        capture_output=True,
    )
    m = load_intersection(tmp_path / "net.xml")
    assert [a.name for a in m.approaches] == ["E", "S", "W"]
    assert len(m.movements) == 6 and list(m.conflicts) == ["geometry"]
    node = sumolib.net.readNet(str(tmp_path / "net.xml"), withInternal=True).getNode("C")
    assert m.conflict_model("geometry").conflicting_pairs() == sumo_foes(m, node)
    with pytest.raises(ConfigError, match="'subzones' does not apply at junction C.*available here: geometry"):
        m.conflict_model("subzones")


def test_a_network_is_parsed_once_until_its_file_changes(tmp_path):
    """read_net keeps sumolib's parse per file version (cavsumo/network/sumonet.py): a run reads
    its network several times, a rewritten file is read again."""
    from cavsumo.network.sumonet import read_net

    net = build_cross(lengths=(250.0, 250.0, 250.0, 250.0), out_dir=tmp_path / "a")
    first = read_net(net, internal=True)
    assert read_net(net, internal=True) is first
    assert read_net(str(net), internal=True) is first  # a str path names the same file
    without = read_net(net, internal=False)
    assert without is not first and not any(e.getFunction() == "internal" for e in without.getEdges())
    old_lengths = {e.getID(): e.getLength() for e in first.getEdges(withInternal=False)}
    other = build_cross(lengths=(120.0, 130.0, 140.0, 150.0), out_dir=tmp_path / "b")
    net.write_bytes(other.read_bytes())  # rewritten in place: another size
    again = read_net(net, internal=True)
    assert again is not first
    assert {e.getID(): e.getLength() for e in again.getEdges(withInternal=False)} != old_lengths
