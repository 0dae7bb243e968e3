"""Network runs: every junction of SUMO's grid6 coordinated at once, each strategy collision-free,
every CAV planned by each junction it crosses, and the bad inputs of a network run."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

from cavsumo.config import NetworkConfig, PluginConfig, RunConfig, Scenario, sumo_net
from cavsumo.demand.trips import junction_passages, trip_flows
from cavsumo.errors import ConfigError
from cavsumo.network_run import build_sites, fringe_edges_of
from cavsumo.pipeline import run_scenario

GRID6 = sumo_net("grid6")
PARAMS = {"mcts": (("iterations", 20),), "exact": (("budget_ms", 0.0),)}

pytestmark = pytest.mark.sumo


def _scenario(strategy: str = "fifo", *, duration: float = 240.0, rate: float = 300.0, **network) -> Scenario:
    sc = Scenario(run=RunConfig(duration_s=duration, seed=3), network=NetworkConfig(net=str(GRID6), **network))
    return sc.replace(strategy=PluginConfig(strategy, PARAMS.get(strategy, ())), demand__rate=rate)


# junctions controlled (the scan's accepted), rate: grid6 at 600 veh/h per origin, where FIFO and
# modified FIFO collided before CAVs held by traffic past a junction were sequenced again
NETWORKS = {"grid6": (10, 600.0), "ingolstadt": (1, 200.0)}


@pytest.mark.parametrize("strategy", ["fifo", "modified-fifo", "dr", "mcts", "exact"])
@pytest.mark.parametrize("name", list(NETWORKS))
def test_every_accepted_junction_coordinated_for_600_s_without_a_collision(tmp_path, name, strategy):
    controlled, rate = NETWORKS[name]
    sc = _scenario(strategy, duration=600.0, rate=rate, junctions=("all",)).replace(network__net=str(sumo_net(name)))
    res = run_scenario(sc, out_dir=tmp_path / "run")
    s = res.summary
    assert s["status"] == "complete" and s["collisions"] == 0
    assert s["junctions_controlled"] == controlled and len(s["junctions"]) == controlled
    assert all(j["vehicles_crossed"] > 0 and j["collisions"] == 0 for j in s["junctions"])
    assert all(j["vehicles_uncontrolled"] == 0 and j["vehicles_lost"] == 0 for j in s["junctions"])
    assert s["max_accel_mps2"] == max(j["max_accel_mps2"] for j in s["junctions"]) <= sc.vehicle.a_max + 1e-6
    # queues spill back past the junctions: CAVs are held, lose their slots and get new ones (FIFO,
    # which never re-plans, always loses some here)
    assert s["slots_lost"] == sum(j["slots_lost"] for j in s["junctions"]) >= (strategy == "fifo")
    if name == "ingolstadt":  # holding CAVs behind traffic that is only slower crossed 137-152 here
        assert s["junctions"][0]["vehicles_crossed"] >= 180  # 187 each (175 while CAVs kept the lane lock)
        # released past gneJ21, a CAV changes lanes for the rest of its route again: each one out of
        # the junction 2 min before the end finished its trip (9 stood at a lane's end while the
        # zone's lane lock stayed on; its trips take at most a minute)
        out = pd.read_csv(res.out_dir / "vehicles.csv")
        left = out.loc[out["t_exit_s"] < 600.0 - 120.0, "vehicle_id"]
        finished = pd.read_csv(res.out_dir / "trips.csv").set_index("vehicle")["finished"]
        assert len(left) > 100 and finished.loc[left].all()
    assert s["vehicles_departed"] > 100 and s["throughput_veh_h"] > 0
    assert s["network_travel_time_p95_s"] >= s["network_travel_time_mean_s"] > 0
    # every CAV that finished its trip was planned by each junction its route crosses, once per passage
    trips = pd.read_csv(res.out_dir / "trips.csv")
    planned = pd.read_csv(res.out_dir / "vehicles.csv").groupby(["vehicle_id", "junction"]).size()
    net = res.out_dir / "net.xml"
    origins, destinations = fringe_edges_of(net)
    flows = {
        f.route_id: f for f in trip_flows(net, rates_veh_h=dict.fromkeys(origins, rate), destinations=destinations)
    }

    (tmp_path / "again").mkdir()
    _, sites = build_sites(sc, tmp_path / "again")
    checked = 0
    for vid in trips.loc[trips["finished"], "vehicle"]:
        route = vid.rsplit(".", 1)[0]
        for site in sites:
            passes = len(junction_passages([flows[route]], site.model, site.zones).get(route, ()))
            if passes:
                assert planned.get((vid, site.junction), 0) == passes, (vid, site.junction)
                checked += 1
    assert checked > 100


def test_a_cav_does_not_enter_behind_traffic_that_could_stop_it_in_the_junction(tmp_path):
    """SUMO's square far above capacity (exact, 900 veh/h per origin, seed 2): a slow CAV entered
    A0 behind one crossing at 2 m/s, which stopped 13 m on; it stood in the junction and a foe
    already committed at its crossing speed hit it (t = 76.8 s). A CAV now enters only if the
    vehicle ahead past the junction, braking fully from then on, leaves room for its body."""
    net = NetworkConfig(net=str(sumo_net("square")), junctions=("all",))
    sc = Scenario(run=RunConfig(duration_s=80.0, seed=2), network=net)
    sc = sc.replace(strategy=PluginConfig("exact", PARAMS["exact"]), demand__rate=900.0)
    s = run_scenario(sc, out_dir=tmp_path / "run").summary
    assert s["status"] == "complete" and s["collisions"] == 0
    assert s["junctions_controlled"] == 4 and s["slots_lost"] > 50  # far above capacity: CAVs are held


def test_the_same_seed_gives_the_same_network_run(tmp_path):
    a = run_scenario(_scenario("dr", junctions=("0/0", "0/1", "1/1"), duration=120.0), out_dir=tmp_path / "a")
    b = run_scenario(_scenario("dr", junctions=("0/0", "0/1", "1/1"), duration=120.0), out_dir=tmp_path / "b")
    for f in ("vehicles.csv", "trips.csv", "headways.csv"):
        assert (a.out_dir / f).read_bytes() == (b.out_dir / f).read_bytes(), f
    assert [j["junction"] for j in a.summary["junctions"]] == ["0/0", "0/1", "1/1"]


def test_the_command_line_runs_several_junctions(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "cavsumo", "run", "--net", "grid6", "--junction", "0/0", "--junction", "1/0",
           "--duration", "90", "--out", str(out)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "junctions controlled" in proc.stdout and "0/0" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert [j["junction"] for j in summary["junctions"]] == ["0/0", "1/0"] and summary["collisions"] == 0


@pytest.mark.parametrize(
    ("network", "demand", "message"),
    [
        ({"junctions": ("nope",)}, {}, "nope"),
        ({"junctions": ("all", "0/0")}, {}, '"all" stands alone'),
        ({"junctions": ("0/0",), "junction": "0/1"}, {}, "not both"),
        ({"junctions": ("0/0",)}, {"origins": (("no_such_edge", 100.0),)}, "no_such_edge"),
    ],
)
def test_bad_network_runs_are_one_line_errors_and_leave_nothing(tmp_path, network, demand, message):
    out = tmp_path / "run"
    with pytest.raises((ConfigError, Exception), match=message) as exc:
        sc = Scenario(run=RunConfig(duration_s=30.0), network=NetworkConfig(net=str(GRID6), **network))
        if demand:
            sc = sc.replace(**{f"demand__{k}": [list(v) for v in val] if k == "origins" else val
                               for k, val in demand.items()})  # fmt: skip
        run_scenario(sc, out_dir=out)
    assert type(exc.value).__module__.startswith("cavsumo")
    assert not out.exists() and not list(tmp_path.glob(".run.partial-*"))


def test_a_sweep_of_network_runs_keeps_the_junction_tables_in_the_run_directories(tmp_path):
    from cavsumo.api import sweep

    spec = {"run": {"duration_s": 60.0}, "network": {"net": "grid6", "junctions": ["0/0", "0/1"]},
            "sweep": {"seeds": [1], "grid": {"strategy": ["fifo", "dr"]}}}  # fmt: skip
    df = sweep(spec, out_dir=tmp_path / "sweep", workers=2)
    assert sorted(df["strategy"]) == ["dr", "fifo"] and set(df["status"]) == {"complete"}
    assert "junctions" not in df.columns and (df["junctions_controlled"] == 2).all()
    assert (df["collisions"] == 0).all() and (df["vehicles_crossed"] > 0).all()


def test_a_network_run_exports_and_replays_faithfully(tmp_path):
    run, export = tmp_path / "run", tmp_path / "export"
    base = [sys.executable, "-m", "cavsumo"]
    cmd = [*base, "run", "--net", "grid6", "--junctions", "0/0,0/1,gneJ10", "--duration", "60", "--out", str(run),
           "--export", str(export)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    check = subprocess.run([*base, "replay", str(export), "--check"], capture_output=True, text=True, timeout=300)
    assert check.returncode == 0, check.stderr
    assert float(check.stdout.split("max_deviation_m=")[1]) < 0.1
