"""Robustness of the inputs the tool builds on: only routes SUMO can drive, no half-written
OSM import, and no simulation step too coarse for the headways. Real netconvert and SUMO.

None of the networks shipped with SUMO's games (bs3d, A10KW, fkk_in, grid6, square, ...)
has a junction where the routes are undrivable, so the test network is made here: a
4-arm junction C whose arms each have an approach edge Xa (100 m) fed by an upstream edge
Xu (200 m). On a `bus_only` arm the upstream edge reaches the approach only through a bus
lane; on a `no_left` arm cars may not turn left (a connection closed to passenger cars); on a
`closed` arm no connection is open to cars.
"""

import subprocess
import sys
import warnings
from pathlib import Path

import pandas as pd
import pytest

from cavsumo.config import DemandConfig, HeadwayConfig, RunConfig, Scenario, load_scenario
from cavsumo.demand.poisson import approach_rates, make_flows, route_gaps
from cavsumo.errors import ConfigError
from cavsumo.network.build import netconvert_binary
from cavsumo.network.reader import load_intersection

pytestmark = pytest.mark.sumo

ARMS = {"N": (0, 1), "E": (1, 0), "S": (0, -1), "W": (-1, 0)}
LEFT_OF = {"N": "Eo", "E": "So", "S": "Wo", "W": "No"}  # the outgoing edge a left turn from each arm takes


def make_net(out: Path, *, bus_only: str = "", no_left: str = "", closed: str = "") -> Path:
    """The test junction C as plain XML, built with netconvert."""
    nodes = ['<node id="C" x="0" y="0" type="priority"/>']
    edges, conns = [], []
    for a, (dx, dy) in ARMS.items():
        nodes += [
            f'<node id="{a}0" x="{300 * dx}" y="{300 * dy}"/>',
            f'<node id="{a}1" x="{100 * dx}" y="{100 * dy}"/>',
        ]
        edges += [
            f'<edge id="{a}u" from="{a}0" to="{a}1" numLanes="1" speed="15"/>',
            f'<edge id="{a}o" from="C" to="{a}1" numLanes="1" speed="15"/>',
            f'<edge id="{a}b" from="{a}1" to="{a}0" numLanes="1" speed="15"/>',
        ]
        if a in bus_only:  # lane 0 for buses only, and the upstream edge joins only that lane
            edges.append(
                f'<edge id="{a}a" from="{a}1" to="C" numLanes="2" speed="15"><lane index="0" allow="bus"/></edge>'
            )
            conns.append(f'<connection from="{a}u" to="{a}a" fromLane="0" toLane="0"/>')
        else:
            edges.append(f'<edge id="{a}a" from="{a}1" to="C" numLanes="1" speed="15"/>')
        if a in no_left or a in closed:  # no left turn for cars, or (closed) no movement for cars at all
            lane = 1 if a in bus_only else 0
            for to in sorted({"No", "Eo", "So", "Wo"} - {f"{a}o"}):
                shut = ' disallow="passenger"' if to == LEFT_OF[a] or a in closed else ""
                conns.append(f'<connection from="{a}a" to="{to}" fromLane="{lane}" toLane="0"{shut}/>')
    out.mkdir(parents=True, exist_ok=True)
    for name, tag, items in (("nod", "nodes", nodes), ("edg", "edges", edges), ("con", "connections", conns)):
        (out / f"c.{name}.xml").write_text(f"<{tag}>\n" + "\n".join(items) + f"\n</{tag}>\n")
    net = out / "c.net.xml"
    subprocess.run(
        [
            netconvert_binary(),
            "-n",
            str(out / "c.nod.xml"),
            "-e",
            str(out / "c.edg.xml"),
            "-x",
            str(out / "c.con.xml"),
            "--no-turnarounds",
            "-o",
            str(net),
        ],
        check=True,
        capture_output=True,
    )
    return net


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cavsumo", *args], capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def broken(tmp_path_factory):
    """West arm only through a bus lane, no left turn for cars from the north."""
    return make_net(tmp_path_factory.mktemp("broken"), bus_only="W", no_left="N")


# -- 1. only routes SUMO can drive -------------------------------------------------------


def test_route_gaps_find_what_sumo_refuses(broken):
    gaps = route_gaps(broken)
    assert gaps(("Wu", "Wa", "Eo")) == ("Wu", "Wa")  # bus lane only
    assert gaps(("Nu", "Na", "Eo")) == ("Na", "Eo")  # left turn closed to cars
    assert gaps(("Nu", "Na", "So")) is None and gaps(("Wa", "Eo")) is None and gaps(("Su", "Sa", "Wo")) is None


def test_undrivable_movements_are_skipped_and_their_share_moved(broken):
    model = load_intersection(broken, "C")
    upstream = {a.name: (f"{a.edge_id[0]}u", a.edge_id) for a in model.approaches}
    demand = DemandConfig(rates_veh_h=(360.0,) * 4)
    rates = approach_rates(model, demand, generated=False)
    with pytest.warns(UserWarning) as caught:
        flows = make_flows(model, upstream, rates, demand, gaps=route_gaps(broken))
    messages = sorted(str(w.message) for w in caught)
    assert len(messages) == 4  # W to its three exits, N's left turn
    assert all("connected for passenger cars): movement skipped" in m for m in messages)
    assert "approach N: no drivable route to outgoing edge Eo (edges Na and Eo" in messages[0]
    assert "its share goes to the approach's other movements" in messages[0]
    assert all(m.startswith("approach W:") and "no CAVs enter from it" in m for m in messages[1:])
    gaps = route_gaps(broken)
    assert all(gaps(f.edges) is None for f in flows)
    per = {a: sum(f.rate for f in flows if f.approach == a) * 3600 for a in "NESW"}
    assert per == pytest.approx({"N": 360.0, "E": 360.0, "S": 360.0, "W": 0.0})  # N keeps its rate
    assert {f.turn for f in flows if f.approach == "N"} == {"straight", "right"}


def test_run_on_a_junction_with_undrivable_routes(broken, tmp_path):
    """Used to stop with libsumo's FatalTraCIError "has no valid route" (exit 1). The west zone
    now ends where cars cannot come from (the zone rule), so only N's left turn is skipped."""
    out = tmp_path / "run"
    proc = cli("run", "--net", str(broken), "--junction", "C", "--duration", "60", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "valid route" not in proc.stderr
    warned = [ln for ln in proc.stderr.splitlines() if ln.startswith("cavsumo: warning: approach ")]
    assert [ln for ln in warned if "no drivable route to outgoing edge" in ln] == [
        next(
            ln for ln in warned if ln.startswith("cavsumo: warning: approach N: no drivable route to outgoing edge Eo")
        )
    ]
    assert any(ln.startswith("cavsumo: warning: approach W: the zone ends") for ln in warned)
    vehicles = pd.read_csv(out / "vehicles.csv")
    assert len(vehicles) > 10 and set(vehicles["approach"]) <= {"N", "E", "S", "W"}
    assert not ((vehicles["approach"] == "N") & (vehicles["turn"] == "left")).any()


def test_junction_without_any_drivable_route_is_refused(tmp_path):
    net = make_net(tmp_path / "dead", closed="NESW")
    out = tmp_path / "run"
    proc = cli("run", "--net", str(net), "--junction", "C", "--duration", "30", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cavsumo: error: junction 'C': no drivable route through it"), (
        proc.stderr
    )
    assert not out.exists() and not any(p.name.startswith(".run") for p in tmp_path.iterdir())


# -- 2. a failed OSM import leaves nothing behind ----------------------------------------

ISOLATED_ROAD = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6">
  <node id="1" lat="48.0" lon="11.0"/><node id="2" lat="48.001" lon="11.0"/><node id="3" lat="48.001" lon="11.001"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><nd ref="3"/><tag k="highway" v="residential"/></way>
</osm>
"""
FOOTWAY = ISOLATED_ROAD.replace('"residential"', '"footway"')


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("<osm><node id='1' lat='x' lon='y'/></osm>", "netconvert rejected"),
        ("<osm><node id='1' lat='48' lon='11'/><way id='1'><nd ref='1'/>", "netconvert rejected"),
        (ISOLATED_ROAD, "the import has no roads for passenger cars"),  # netconvert succeeds with an empty net
        (FOOTWAY, "the import has no roads for passenger cars"),
    ],
    ids=["bad-number", "truncated", "isolated-road", "footway"],
)
def test_failed_osm_import_leaves_no_net(tmp_path, text, fragment):
    bad = tmp_path / "bad.osm"
    bad.write_text(text)
    proc = cli("osm", "import", str(bad), "--out", "new/dir", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cavsumo: error:") and fragment in lines[0], proc.stderr
    assert not (tmp_path / "new").exists()  # the directories it would have created are gone


def test_failed_osm_import_keeps_an_existing_directory_and_net(tmp_path):
    from cavsumo.errors import NetworkError
    from cavsumo.network.osm import import_osm

    bad = tmp_path / "bad.osm"
    bad.write_text(ISOLATED_ROAD)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(NetworkError, match="no roads for passenger cars"):
        import_osm(bad, empty)
    assert empty.is_dir() and list(empty.iterdir()) == []
    previous = tmp_path / "previous"
    good = import_osm(Path(__file__).parent / "data" / "small_town.osm", previous)
    before = good.read_bytes()
    with pytest.raises(NetworkError):
        import_osm(bad, previous)
    assert [p.name for p in previous.iterdir()] == ["net.xml"] and good.read_bytes() == before


# -- 3. a step too coarse for the headways -----------------------------------------------


def test_step_too_coarse_for_the_headways_is_refused():
    with pytest.raises(ConfigError, match=r"run\.step_s: 1 s is too coarse for the 1\.5 s headway .*use <= 0\.3 s"):
        Scenario(run=RunConfig(step_s=1.0))
    with pytest.raises(
        ConfigError, match=r"run\.step_s: 0\.15 s is too coarse for the 0\.7 s headway \(headway\.left_s\).*<= 0\.14 s"
    ):
        Scenario(run=RunConfig(step_s=0.15), headway=HeadwayConfig(left_s=0.7))
    with pytest.warns(UserWarning, match="is coarse"):  # exactly 1/5: valid, with a warning
        Scenario(run=RunConfig(step_s=0.14), headway=HeadwayConfig(left_s=0.7, rear_s=1.4))


def test_step_merely_imprecise_is_a_warning_and_the_defaults_are_quiet():
    from cavsumo.experiments.sweep import load_profile, load_sweep

    with pytest.warns(
        UserWarning, match=r"run\.step_s 0\.2 s is coarse for the 1\.5 s headway.*<= 0\.15 s is recommended"
    ):
        Scenario(run=RunConfig(step_s=0.2))
    scenarios = Path(__file__).parents[1] / "scenarios"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Scenario()
        Scenario(run=RunConfig(step_s=0.15))
        for path in sorted(scenarios.rglob("*.toml")):  # every shipped scenario, paper sweep and profile
            text = path.read_text()
            load_sweep(path) if "[sweep" in text else load_profile(path) if "[profile]" in text else load_scenario(path)


def test_step_too_coarse_through_the_cli(tmp_path):
    scenario = tmp_path / "s.toml"
    scenario.write_text("[run]\nstep_s = 1.0\nduration_s = 30.0\n")
    proc = cli("run", "--scenario", str(scenario), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "run.step_s: 1 s is too coarse for the 1.5 s headway" in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()
