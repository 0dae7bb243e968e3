"""`cavsumo osm junctions` (every approach's zone) and `cavsumo osm scan` (one real run per junction)
over every candidate junction of the networks shipped in the eclipse-sumo wheel."""

import csv
import re
from pathlib import Path

import pytest
import sumo as sumo_pkg

from cavsumo.cli import main
from cavsumo.network import osm, scan
from cavsumo.network.build import netconvert_binary

pytestmark = pytest.mark.sumo

GAME = Path(sumo_pkg.__file__).parent / "tools" / "game"
NETS = {
    "ingolstadt": GAME / "fkk_in" / "ingolstadt.net.xml.gz",
    "bs3d": GAME / "bs3d" / "bs.net.xml",
    "grid6": GAME / "grid6" / "grid6.net.xml",
    "square": GAME / "square" / "square.net.xml",
    "a10kw": GAME / "A10KW" / "osm.net.xml",
}
URBAN = "[vehicle]\nv_max = 10.0\nentry_speed = 10.0\ncrossing_speed = 10.0\n"
LONG_ID = "cluster_" + "_".join(str(1000000000 + i) for i in range(6))  # 73 characters, like OSM's joined clusters
TEE_ID = "cluster_26153648_34043448"


def _netconvert(tmp: Path, nodes: str, edges: str) -> Path:
    import subprocess

    (tmp / "n.nod.xml").write_text(f"<nodes>{nodes}</nodes>")
    (tmp / "e.edg.xml").write_text(f"<edges>{edges}</edges>")
    net = tmp / "net.xml"
    subprocess.run(
        [
            netconvert_binary(),
            "--node-files",
            str(tmp / "n.nod.xml"),
            "--edge-files",
            str(tmp / "e.edg.xml"),
            "--no-turnarounds",
            "--output-file",
            str(net),
        ],
        check=True,
        capture_output=True,
    )
    return net


def _road(a: str, b: str, lanes: int = 1) -> str:
    return (
        f'<edge id="{a}_to_{b}" from="{a}" to="{b}" numLanes="{lanes}" speed="13.89"/>'
        f'<edge id="{b}_to_{a}" from="{b}" to="{a}" numLanes="{lanes}" speed="13.89"/>'
    )


@pytest.fixture(scope="module")
def long_ids(tmp_path_factory):
    """A 4-arm junction with a 73-character id (400 m arms) next to a 3-arm one with a short northern arm."""
    tmp = tmp_path_factory.mktemp("long")
    nodes = (
        f'<node id="{LONG_ID}" x="0" y="0" type="priority"/><node id="{TEE_ID}" x="400" y="0" type="priority"/>'
        '<node id="n" x="0" y="400"/><node id="s" x="0" y="-400"/><node id="w" x="-400" y="0"/>'
        '<node id="e" x="800" y="0"/><node id="t" x="400" y="90"/>'
    )
    edges = (
        _road(LONG_ID, "n")
        + _road(LONG_ID, "s", 2)
        + _road(LONG_ID, "w")
        + _road(LONG_ID, TEE_ID)
        + _road(TEE_ID, "e")
        + _road(TEE_ID, "t")
    )
    return _netconvert(tmp, nodes, edges)


@pytest.fixture(scope="module")
def urban(tmp_path_factory):
    path = tmp_path_factory.mktemp("scenario") / "urban.toml"
    path.write_text(URBAN)
    return path


def _spans(line: str) -> list[tuple[int, int]]:
    """(start, end) of every cell: runs of text with single spaces inside, two or more between cells."""
    return [m.span() for m in re.finditer(r"\S+(?: \S+)*", line)]


def _check_aligned(lines: list[str], right: set[str]) -> None:
    header = lines[0]
    names = [header[a:b] for a, b in _spans(header)]
    for line in lines[1:]:
        spans = _spans(line)
        assert len(spans) == len(names), f"{len(spans)} cells, header has {len(names)}: {line!r}"
        for name, (a, b), (ha, hb) in zip(names, spans, _spans(header)):
            if name in right:
                assert b == hb, f"column {name!r} not right-aligned in {line!r}"
            else:
                assert a == ha, f"column {name!r} does not start under its header in {line!r}"


# ---------------------------------------------------------------------------
# osm junctions
# ---------------------------------------------------------------------------


def test_junctions_columns_with_a_long_id(long_ids, urban, capsys):
    assert main(["osm", "junctions", str(long_ids), "--scenario", str(urban)]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = [ln for ln in lines if not ln.startswith(" ")]
    assert rows[0].split()[:3] == ["junction", "lon", "lat"] and "lanes per arm" in rows[0]
    assert [r.split()[0] for r in rows[1:]] == [LONG_ID, TEE_ID]
    _check_aligned(rows, right={"lon", "lat", "arms"})
    assert all(len(re.split(r" {2,}", r)) == 8 for r in rows)
    assert rows[1].endswith("ok") and rows[2].endswith("ok")
    # one indented line per approach, aligned among themselves
    approach_lines = [ln for ln in lines if ln.startswith("    ")]
    assert len(approach_lines) == 4 + 3
    assert (
        len({ln.index("walked") for ln in approach_lines}) == 1
        and len({ln.index("needs") for ln in approach_lines}) == 1
    )
    truncated = [ln for ln in approach_lines if "truncated:" in ln]
    assert len(truncated) == 1 and truncated[0].split()[:3] == ["N", "edge", f"t_to_{TEE_ID}"]  # 250 m elsewhere
    assert "2 lanes" in "".join(approach_lines)


def test_junctions_zone_and_verdicts(long_ids, urban, capsys):
    # a 450 m zone is truncated everywhere: the arms are 400 m (less the junctions) long
    assert main(["osm", "junctions", str(long_ids), "--scenario", str(urban), "--zone", "450"]) == 0
    lines = capsys.readouterr().out.splitlines()
    row = next(ln for ln in lines if ln.startswith(LONG_ID))
    assert row.count("*") == 4 and row.endswith("ok")
    notes = [ln for ln in lines if ln.startswith("    ") and "truncated:" in ln]
    assert (
        len(notes) == 4 + 3
        and any(f"at node {TEE_ID}" in ln for ln in notes)
        and any(f"at node {LONG_ID}" in ln for ln in notes)
    )
    # at 20 m/s (road speeds off) the short arm is too short, the others are not
    fast = urban.parent / "fast.toml"
    fast.write_text(
        "[vehicle]\nv_max = 20.0\nentry_speed = 20.0\ncrossing_speed = 20.0\n[network]\nroad_speeds = false\n"
    )
    assert main(["osm", "junctions", str(long_ids), "--scenario", str(fast), "--zone", "200"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert next(ln for ln in lines if ln.startswith(LONG_ID)).endswith("  ok")
    assert next(ln for ln in lines if ln.startswith(TEE_ID)).endswith("  too short (N)")
    short = [ln for ln in lines if ln.startswith("    ") and "  too short  " in ln]
    assert len(short) == 1 and short[0].split()[0] == "N" and "truncated: " in short[0]


def test_junctions_on_a_real_network_lists_why(capsys, urban):
    assert main(["osm", "junctions", str(NETS["ingolstadt"]), "--scenario", str(urban)]) == 0
    lines = capsys.readouterr().out.splitlines()
    verdict = {ln.split()[0]: ln for ln in lines if not ln.startswith(" ")}
    assert verdict["gneJ21"].endswith("ok")
    assert verdict["307836291"].endswith("no conflicts")
    assert "too short (E, S)" in verdict["335525545"]
    _check_aligned([ln for ln in lines if not ln.startswith(" ")], right={"lon", "lat", "arms"})


def test_junctions_bad_input(tmp_path, capsys):
    assert main(["osm", "junctions", str(tmp_path / "missing.net.xml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("cavsumo: error:") and "no such network file" in err and "\n" not in err
    road = _netconvert(tmp_path, '<node id="a" x="0" y="0"/><node id="b" x="500" y="0"/>', _road("a", "b"))
    for command in ("junctions", "scan"):
        assert (
            main(["osm", command, str(road), "--no-progress"] if command == "scan" else ["osm", command, str(road)])
            == 2
        )
        err = capsys.readouterr().err.strip()
        assert (
            err.startswith("cavsumo: error:") and "has no junction with three or more arms" in err and "\n" not in err
        )
    assert main(["osm", "scan", str(tmp_path / "missing.net.xml")]) == 2
    assert "no such network file" in capsys.readouterr().err


def test_scan_bad_options_fail_once(long_ids, tmp_path, capsys):
    for argv, fragment in (
        (["--strategy", "nope"], "unknown strategy 'nope'"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--zone", "5"], "zone_length_m"),
        (["--scenario", str(tmp_path / "no.toml")], "cannot read scenario"),
    ):
        assert main(["osm", "scan", str(long_ids), "--no-progress", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert fragment in err and "\n" not in err


# ---------------------------------------------------------------------------
# osm scan
# ---------------------------------------------------------------------------


def test_scan_table_csv_and_kept_runs(long_ids, urban, tmp_path, capsys):
    out, keep = tmp_path / "t" / "scan.csv", tmp_path / "runs"
    code = main(
        [
            "osm",
            "scan",
            str(long_ids),
            "--scenario",
            str(urban),
            "--strategy",
            "dr",
            "--duration",
            "60",
            "--rate",
            "300",
            "--out",
            str(out),
            "--keep",
            str(keep),
            "--no-progress",
        ]
    )
    lines = capsys.readouterr().out.splitlines()
    assert code == 0
    assert lines[-1].startswith("2 junctions: 2 ok, 0 refused, 0 unsafe, 0 failed")
    table = lines[:-1]
    _check_aligned(
        table,
        right={
            "arms",
            "collisions",
            "safety_interventions",
            "vehicles_crossed",
            "mean_delay_s",
            "vehicles_lost",
            "wall_s",
        },
    )
    rows = list(csv.DictReader(out.open()))
    assert [r["junction"] for r in rows] == [LONG_ID, TEE_ID]
    assert list(rows[0]) == list(scan.CSV_COLUMNS)
    assert dict(z.split(":") for z in rows[0]["zone_m"].split(";")) == {"N": "250", "E": "250", "S": "250", "W": "250"}
    assert sorted(rows[0]["lanes_per_arm"].split(",")) == ["1", "1", "1", "2"]
    assert "N:" in rows[1]["zone_m"] and rows[1]["zone_m"].count(";") == 2
    assert all(r["status"] == "ok" and r["collisions"] == "0" and int(r["vehicles_crossed"]) > 0 for r in rows)
    assert not [p for p in out.parent.iterdir() if p.name != "scan.csv"]  # written atomically: no temporary left
    kept = sorted(p.name for p in keep.iterdir())
    assert kept == sorted(f"{j}-run" for j in (LONG_ID, TEE_ID))
    assert all((keep / k / "summary.json").is_file() for k in kept)


def test_run_dir_names_are_unique_paths():
    names = scan.run_dir_names(["0/0", "0_0", "a b", "..x", "0/0 "])
    assert names["0/0"] == "0_0-run" and names["0_0"] == "0_0-2-run"
    assert all("/" not in n and not n.startswith(".") for n in names.values())
    assert len(set(names.values())) == len(names)


@pytest.fixture(scope="module")
def urban_dr(urban):
    """The urban scenario with DR in its Python reference kernel: the same plans bit for bit as
    the compiled default (tests/test_kernels.py), without loading numba in each of the ~45 run
    processes of the scans (a quarter of their time)."""
    path = urban.parent / "urban-dr.toml"
    path.write_text(URBAN + '[strategy]\nname = "dr"\nkernel = "python"\n')
    return path


@pytest.fixture(scope="module", params=sorted(NETS))
def scanned(request, tmp_path_factory, urban, urban_dr):
    """One scan per network (every junction with 3-5 arms, urban speeds, dr, 120 s at 300 veh/h, 2 workers)."""
    name = request.param
    tmp = tmp_path_factory.mktemp(f"scan-{name}")
    code = main(
        [
            "osm",
            "scan",
            str(NETS[name]),
            "--scenario",
            str(urban_dr),
            "--duration",
            "120",
            "--rate",
            "300",
            "--seed",
            "1",
            "--workers",
            "2",
            "--out",
            str(tmp / "scan.csv"),
            "--keep",
            str(tmp / "runs"),
            "--no-progress",
        ]
    )
    rows = list(csv.DictReader((tmp / "scan.csv").open()))
    return name, code, rows, tmp / "runs", urban


@pytest.mark.slow
def test_scan_every_junction_of_the_sumo_networks(scanned):
    name, code, rows, runs, _ = scanned
    expected = [c.junction_id for c in osm.candidates(NETS[name]) if 3 <= c.arms <= 5]
    assert [r["junction"] for r in rows] == expected
    assert all(r["status"] in scan.STATUSES for r in rows)
    collided = {r["junction"]: (r["collisions"], r["reason"]) for r in rows if r["collisions"] not in ("", "0")}
    assert not collided, f"{name}: collisions at {collided} (run directories in {runs})"
    bad = {r["junction"]: (r["status"], r["reason"]) for r in rows if r["status"] in ("unsafe", "failed")}
    assert not bad, f"{name}: unsafe or failed runs {bad} (run directories in {runs})"
    assert code == 0
    for r in rows:
        if r["status"] == "refused":
            assert r["reason"].strip() and "\n" not in r["reason"] and not r["reason"].startswith("cavsumo:"), r
        if r["status"] == "ok":
            assert int(r["vehicles_crossed"]) > 0 and r["collisions"] == "0", r
    assert sum(r["status"] == "ok" for r in rows) >= 1, f"{name}: no junction ran"
    from cavsumo.config import load_scenario

    assert {load_scenario(c).strategy.name for c in runs.glob("*/config.toml")} == {"dr"}


@pytest.mark.slow
def test_junctions_verdict_predicts_the_run(scanned):
    """`osm junctions` says ok exactly where the run is not refused, and shows the zones the run used."""
    name, _code, rows, _runs, urban = scanned
    net = NETS[name]
    zones = scan.junction_zones(net, scan.scannable(osm.candidates(net)), scenario=scan.scan_scenario(urban, net=net))
    verdict = {z.candidate.junction_id: z for z in zones}
    wrong = {
        r["junction"]: (verdict[r["junction"]].verdict, r["status"], r["reason"])
        for r in rows
        if (verdict[r["junction"]].verdict == "ok") != (r["status"] == "ok")
    }
    assert not wrong, f"{name}: osm junctions' verdict disagrees with the run: {wrong}"
    for r in rows:
        listed = ";".join(f"{z.approach}:{z.zone_m:.0f}" for z in verdict[r["junction"]].zones)
        assert r["zone_m"] == listed, (name, r["junction"])
        short = re.match(r"approach (\S+) of junction .*?: the control zone can only be ([0-9.]+) m", r["reason"])
        if short:
            assert f"{short[1]}:{float(short[2]):.0f}" in r["zone_m"].split(";"), r
