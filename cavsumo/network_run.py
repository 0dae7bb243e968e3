"""Network runs: several signal-free junctions of a user's SUMO network coordinated at once
(docs/networks.md).

Each controlled junction gets its own control zones, conflict model, strategy instance and
controller; a CAV is planned by one junction at a time (a shared claim), handed to the next
junction's zone after it leaves one, and drives under SUMO's car following in between. The
demand is Poisson trips between the network's fringe edges (or given origins and
destinations) on routes from sumolib's shortest paths. A junction whose zones or conflicts
cannot be controlled safely is left to SUMO's right of way, with a warning naming it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import sys
import time
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

import cavsumo
from cavsumo.config import Scenario, dump_scenario
from cavsumo.control.base import CONTROLLERS
from cavsumo.demand.poisson import BACKGROUND_VTYPE, write_routes
from cavsumo.demand.trips import fringe_edges, junction_passages, trip_flows
from cavsumo.errors import ConfigError, NetworkError, SimulationError
from cavsumo.metrics.measures import (
    collision_places,
    collision_records,
    count_emergency_brakes,
    decisions_table,
    headways,
    summarise,
    vehicles_table,
)
from cavsumo.network import osm
from cavsumo.network.junction_paths import junction_paths
from cavsumo.network.model import IntersectionModel
from cavsumo.network.reader import load_intersection
from cavsumo.network.scan import scannable
from cavsumo.network.sumonet import read_net, renamed
from cavsumo.network.zones import ControlZone, control_zones, refusal, zone_rows
from cavsumo.scheduling.compiled import warmup_seconds
from cavsumo.sim import sumo
from cavsumo.sim.background import BackgroundWatch
from cavsumo.sim.context import LoopSetup
from cavsumo.sim.junction_guard import JunctionGuard
from cavsumo.sim.runner import INTERRUPTED, Interrupts, JunctionControl, simulate
from cavsumo.strategies.base import STRATEGIES

MIN_CROSSING_SPEED = 3.0  # m/s: a junction whose zones allow no faster crossing is left to SUMO


@dataclass(frozen=True)
class Site:
    """One controlled junction: its model, zones and the scenario it is planned with (its own
    strategy and controller where `[network.site.<id>]` gives them, the crossing speed lowered
    where its zones are short)."""

    junction: str
    model: IntersectionModel
    zones: dict[str, ControlZone]
    scenario: Scenario


def _warn(message: str) -> None:
    print(f"cavsumo: warning: {message}", file=sys.stderr)


def pick_junctions(net: Path, scenario: Scenario) -> list[str]:
    """The junction ids of `network.junctions`; "all": every candidate with three to five arms."""
    wanted = scenario.network.junctions
    if wanted == ("all",):
        ids = [c.junction_id for c in scannable(osm.candidates(net, lonlat=False))]
        if not ids:
            raise NetworkError(f"{net}: no junction with three to five car arms")
        return ids
    for j in wanted:
        osm.check_junction(net, j)
    return list(wanted)


def site_scenario(scenario: Scenario, junction: str) -> Scenario:
    """The scenario junction `junction` is planned with: its `[network.site]` strategy and
    controller, the scenario's where it gives none."""
    site = next((s for s in scenario.network.site if s.junction == junction), None)
    if site is None:
        return scenario
    return dataclasses.replace(
        scenario, strategy=site.strategy or scenario.strategy, controller=site.controller or scenario.controller
    )


def _left_to_sumo(junction: str, reason: str, scenario: Scenario) -> None:
    named = any(s.junction == junction for s in scenario.network.site)
    unused = f" (its [network.site.{junction}] strategy and controller are not used)" if named else ""
    _warn(f"junction {junction} is left to SUMO's right of way: {reason}{unused}")


def _crossing_speed(rows, vehicle) -> float:
    """The highest crossing speed every approach's zone allows: a CAV entering at v_max must be
    able to stop and then reach the crossing speed before the line (zones.required_length)."""
    speed = vehicle.crossing_speed
    for row in rows:
        stop = row.v_max**2 / (2 * -vehicle.a_min)
        slack = row.needed_m - stop - row.crossing_speed**2 / (2 * vehicle.a_max)
        room = row.zone_m - slack - stop
        speed = min(speed, math.sqrt(2 * vehicle.a_max * room) if room > 0 else 0.0)
    return speed


def build_sites(scenario: Scenario, out_dir: Path) -> tuple[Path, list[Site]]:
    """The network with every chosen junction signal-free, and the junctions that can be controlled."""
    cfg = scenario.network
    source = Path(cfg.net)
    if not source.exists():
        raise NetworkError(f"network.net: {source} does not exist")
    ids = pick_junctions(source, scenario)
    for site in cfg.site:  # listed junctions are checked by NetworkConfig, ["all"] only now
        if site.junction not in ids:
            raise ConfigError(
                f"network.site.{site.junction}: {site.junction!r} is not one of the junctions "
                f'network.junctions = ["all"] picks on {source.name} (three to five car arms: `cavsumo osm scan`)'
            )
    net = osm.signal_free(source, ids, out_dir)
    sites = []
    for j in ids:
        try:
            model = load_intersection(net, j)
            conflicts = model.conflict_model(cfg.conflict_model_name())
            if not any(conflicts.uses):
                raise NetworkError(f"junction {j!r} has no conflicts between its movements")
            lengths = {a.name: dict(cfg.approach_lengths).get(a.name, cfg.zone_length_m) for a in model.approaches}
            with warnings.catch_warnings(record=True):
                warnings.simplefilter("always")  # truncated zones are the rule in a network: summarised below
                zones = control_zones(net, model, lengths, stop_at=frozenset(ids) - {j})
            sc = site_scenario(scenario, j)
            rows = zone_rows(model, zones, sc.vehicle, road_speeds=cfg.road_speeds, step_s=sc.run.step_s)
            if not all(row.ok for row in rows):
                vc = _crossing_speed(rows, sc.vehicle)
                if vc < max(MIN_CROSSING_SPEED, sc.vehicle.v_min + 0.5):
                    bad = next(row for row in rows if not row.ok)
                    raise NetworkError(refusal(bad, j))
                sc = sc.replace(vehicle=dataclasses.replace(sc.vehicle, crossing_speed=math.floor(vc * 10) / 10))
                rows = zone_rows(model, zones, sc.vehicle, road_speeds=cfg.road_speeds, step_s=sc.run.step_s)
                if not all(row.ok for row in rows):
                    raise NetworkError(refusal(next(row for row in rows if not row.ok), j))
                _warn(f"junction {j}: its zones are short, CAVs cross it at {sc.vehicle.crossing_speed:g} m/s")
            sites.append(Site(j, model, zones, sc))
        except (NetworkError, ConfigError) as exc:
            _left_to_sumo(j, str(exc), scenario)
    if not sites:
        raise NetworkError(f"no junction of {source.name} can be controlled (see the warnings)")
    return net, sites


def restore_left(scenario: Scenario, net: Path, sites: list[Site]) -> Path:
    """The run's network with every junction left to SUMO's right of way back to its own type
    (priority, traffic light, ...): `build_sites` made every picked junction signal-free
    (right_before_left) before it knew which ones can be controlled. It rebuilds the network with
    only the controlled ones signal-free and takes it when every road and every controlled
    junction is as before (netconvert places them from the same plain XML), so that the routes,
    zones and models built on the first network hold on it. Else the first network stays, with
    a warning: the junctions left to SUMO then keep right-before-left."""
    picked = pick_junctions(Path(scenario.network.net), scenario)
    kept = [site.junction for site in sites]
    if set(picked) == set(kept):
        return net
    work = net.parent / "restore"
    try:
        again = osm.signal_free(Path(scenario.network.net), kept, work)
        same = _roads(again) == _roads(net) and all(load_intersection(again, s.junction) == s.model for s in sites)
        if same:
            again.replace(net)
            renamed(again, net)  # its parses stay valid: the same file under its new name
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if not same:
        _warn(
            "the junctions left to SUMO's right of way keep the right_before_left type: rebuilt with "
            "their own types, the network's roads or controlled junctions came out different"
        )
    return net


def junction_guard(scenario: Scenario, net: Path, sites: list[Site], claimed: set[str]) -> JunctionGuard:
    """The guard of the junctions SUMO decides (cavsumo/sim/junction_guard.py): every junction left
    to SUMO's right of way, and with uncontrolled vehicles the controlled ones too (there SUMO
    decides among those); without them no vehicle SUMO drives reaches a controlled junction's line."""
    with_internal = read_net(net, internal=True)
    paths = junction_paths(with_internal)
    controlled = {site.junction for site in sites}
    mixed = scenario.demand.background_share > 0
    watched = [j for j, ps in paths.items() if len(ps) > 1 and (mixed or j not in controlled)]
    lengths = {
        lane.getID(): lane.getLength() for edge in read_net(net, internal=False).getEdges() for lane in edge.getLanes()
    }
    centres = {j: tuple(with_internal.getNode(j).getCoord()) for j in watched}
    return JunctionGuard(
        paths=paths,
        watched=watched,
        claimed=claimed,
        centres=centres,
        lane_lengths=lengths,
        vehicle=scenario.vehicle,
        step_s=scenario.run.step_s,
    )


def _roads(net: Path) -> dict[str, tuple]:
    """Each road lane's length and shape (what routes and control zones rest on)."""
    return {
        lane.getID(): (lane.getLength(), tuple(lane.getShape()))
        for edge in read_net(net, internal=False).getEdges()
        for lane in edge.getLanes()
    }


def _origin_rates(scenario: Scenario, origins: list[str]) -> dict[str, float]:
    demand = scenario.demand
    if demand.origins:
        return dict(demand.origins)
    if len(set(demand.rates_veh_h)) != 1:
        raise ConfigError("a network run takes one rate for every origin (demand.rate) or [demand] origins")
    return dict.fromkeys(origins, demand.rates_veh_h[0])


def network_trips(tripinfo: Path) -> pd.DataFrame:
    """Per vehicle over the whole network (SUMO's tripinfo): travel time, delay against the
    free-flow time (SUMO's timeLoss), stops, distance and fuel."""
    rows = []
    if tripinfo.exists():
        for el in ET.parse(tripinfo).getroot().iter("tripinfo"):
            em = el.find("emissions")
            rows.append(
                {
                    "vehicle": el.get("id"),
                    "depart_s": float(el.get("depart")),
                    "arrival_s": float(el.get("arrival")),
                    "finished": float(el.get("arrival")) >= 0,
                    "travel_time_s": float(el.get("duration")),
                    "delay_s": float(el.get("timeLoss")),
                    "stops": int(el.get("waitingCount")),
                    "route_length_m": float(el.get("routeLength")),
                    "fuel_mg": float(em.get("fuel_abs")) if em is not None else math.nan,
                    "background": el.get("vType") == BACKGROUND_VTYPE,
                }
            )
    return pd.DataFrame(
        rows,
        columns=[
            "vehicle",
            "depart_s",
            "arrival_s",
            "finished",
            "travel_time_s",
            "delay_s",
            "stops",
            "route_length_m",
            "fuel_mg",
            "background",
        ],
    )


def _mean(df: pd.DataFrame, column: str) -> float | None:
    return float(df[column].mean()) if column in df and len(df) else None


def _junction_of(record: dict, sites: list[Site]) -> str:
    lane = record.get("lane", "")
    for s in sites:
        if lane.startswith(f":{s.junction}_") or lane.rsplit("_", 1)[0] in {z.edge_id for z in s.zones.values()}:
            return s.junction
    return ""


def run_network(scenario: Scenario, *, out_dir: Path, overwrite: bool = False):
    """Build, simulate, measure and write a network run (the same run directory as one junction's,
    with a `junction` column and `junctions` in summary.json, plus trips.csv)."""
    from cavsumo.pipeline import RunResult, commit_out_dir, prepare_out_dir, resolve

    wall0 = time.perf_counter()
    warm0 = sum(warmup_seconds().values())
    scenario = resolve(scenario)
    if scenario.admission == "feasible":
        raise ConfigError("network runs use SUMO's insertion (demand.admission = 'insertion')")
    out_dir = Path(out_dir)
    staging = prepare_out_dir(out_dir, overwrite=overwrite)
    try:
        net, sites = build_sites(scenario, staging)
        origins, destinations = fringe_edges_of(net)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            flows = trip_flows(
                net,
                rates_veh_h=_origin_rates(scenario, origins),
                destinations=list(scenario.demand.destinations) or destinations,
            )
        for w in caught:
            _warn(str(w.message))
        crossed_by = {site.junction: junction_passages(flows, site.model, site.zones) for site in sites}
        flows, crossed_by = _plannable(flows, crossed_by)
        for site in [site for site in sites if not crossed_by[site.junction]]:
            _left_to_sumo(site.junction, "no trip of the demand crosses it", scenario)
        sites = [site for site in sites if crossed_by[site.junction]]
        seed = scenario.run.seed
        controllers, setups = {}, {}
        for site in sites:
            sc = site.scenario
            controllers[site.junction] = controller = CONTROLLERS.create(
                sc.controller.name, sc.controller.param_dict(), seed=seed, vehicle=sc.vehicle
            )
            setups[site.junction] = LoopSetup.build(
                scenario=sc, model=site.model, zones=site.zones,
                routes={route: passages[0] for route, passages in crossed_by[site.junction].items()},
                controller=controller,
            )  # fmt: skip
        watches = {}
        if scenario.demand.background_share > 0:
            sites, watches = _take_the_mix(scenario, sites, crossed_by, setups, read_net(net, internal=False))
        net = restore_left(scenario, net, sites)
        claimed: set[str] = set()
        controls = []
        for k, site in enumerate(sites):
            sc = site.scenario
            strategy = STRATEGIES.create(sc.strategy.name, sc.strategy.param_dict(), seed=(seed * 1009 + k) % 2**31)
            controls.append((site, strategy, controllers[site.junction]))
        route_file = staging / "routes.rou.xml"
        tau = max((c.time_gap_s or 1.0) for _, _, c in controls)
        write_routes(
            flows=flows,
            vehicle=scenario.vehicle,
            duration_s=scenario.run.duration_s,
            path=route_file,
            tau=tau,
            at_zone_start=False,
            depart_lanes=_depart_lanes(flows, sites, crossed_by),
            background_share=scenario.demand.background_share,
        )
        junction_controls = [
            JunctionControl(
                setup=setups[site.junction],
                passages=crossed_by[site.junction],
                strategy=strategy,
                controller=controller,
                claimed=claimed,
                release=True,
                background=watches.get(site.junction),
            )
            for site, strategy, controller in controls
        ]
        guard = junction_guard(scenario, net, sites, claimed)
        with Interrupts() as interrupts:
            end = simulate(
                junction_controls,
                scenario=scenario,
                out_dir=staging,
                net=net,
                route_file=route_file,
                interrupts=interrupts,
                guard=guard,
            )
            summary, tables = _measure(scenario, sites, junction_controls, end, staging)
            # the junction guard's work (docs/networks.md "Vehicles SUMO drives")
            summary["guard_junctions"] = guard.junctions
            summary["guard_holds"] = guard.holds
            summary["guard_vehicles"] = len(guard.vehicles)
            summary["wall_s"] = time.perf_counter() - wall0
            summary["kernel_warmup_s"] = sum(warmup_seconds().values()) - warm0
            for name, df in tables.items():
                df.to_csv(staging / name, index=False)
            (staging / "config.toml").write_text(dump_scenario(scenario), encoding="utf-8")
            if interrupts.hit and summary["status"] != "partial":
                summary = {**summary, "status": "partial", "error": summary["error"] or INTERRUPTED}
            (staging / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
            commit_out_dir(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    if summary["status"] == "partial":
        raise KeyboardInterrupt
    if end.status == "failed":
        raise SimulationError(f"{end.error} (results so far in {out_dir}, marked failed)")
    return RunResult(out_dir, tables["vehicles.csv"], tables["decisions.csv"], summary, tables["headways.csv"])


def _take_the_mix(
    scenario: Scenario, sites: list[Site], crossed_by: dict, setups: dict, sumo_net
) -> tuple[list[Site], dict[str, BackgroundWatch]]:
    """The junctions that can take uncontrolled vehicles among their CAVs, each with its watch of
    them: where none starts its trip so close that it could reach a conflict before a CAV that can
    no longer stop has cleared it (cavsumo.sim.background). The others are left to SUMO's right of
    way, with a warning."""
    length = {e.getID(): e.getLength() for e in sumo_net.getEdges()}
    keep, watches = [], {}
    for site in sites:
        passages = crossed_by[site.junction]
        watch = BackgroundWatch(setups[site.junction], passages, yields=right_of_way(sumo_net, site.model))
        close = None
        for first, *_ in passages.values():
            edge = site.zones[first.approach].edge_id
            start = sum(length[e] for e in first.edges[: first.edges.index(edge) + 1])
            if watch.too_close(start, first.approach, first.to_edge):
                close = (first.edges[0], start)
                break
        if close is None:
            keep.append(site)
            watches[site.junction] = watch
        else:
            _left_to_sumo(
                site.junction,
                f"uncontrolled vehicles start {close[1]:.0f} m before it (edge {close[0]}): too close for CAVs "
                "that can no longer stop to keep clear of them (demand.background_share)",
                scenario,
            )
    if not keep:
        raise NetworkError(
            "no junction can take uncontrolled vehicles among its CAVs (see the warnings): "
            "demand.background_share = 0, or give [demand] origins farther from the junctions"
        )
    return keep, watches


def right_of_way(net, model: IntersectionModel) -> frozenset[tuple[int, int]]:
    """(movement, movement it must yield to) at a junction under SUMO's right of way (the
    junction's request matrix in the signal-free net: right before left). Uncontrolled vehicles
    yield so to CAVs (cavsumo.sim.background)."""
    node = net.getNode(model.junction_id)
    conn = {}
    for m in model.movements:
        lane = net.getLane(m.from_lane)
        conn[m.index] = next((c for c in lane.getOutgoing() if c.getToLane().getID() == m.to_lane), None)
    return frozenset(
        (a.index, b.index)
        for a in model.movements
        for b in model.movements
        if a.index != b.index and conn[a.index] and conn[b.index] and node.forbids(conn[b.index], conn[a.index])
    )


def _plannable(flows, crossed_by: dict[str, dict]) -> tuple[list, dict[str, dict]]:
    """The trips every controlled junction on their route can plan (and each junction's passages
    of them): a passage by a movement the junction does not model would cross it uncontrolled
    among controlled CAVs, so such a route is left out (a route may cross a junction twice: turn
    bans make some paths loop round a block)."""
    bad = {route for passages in crossed_by.values() for route, ps in passages.items() if not all(p.turn for p in ps)}
    if bad:
        _warn(
            f"{len(bad)} of {len(flows)} origin-destination routes cross a controlled junction by a "
            "movement it does not model: left out of the demand"
        )
    if len(bad) == len(flows):
        raise NetworkError("no origin-destination route can be planned by every junction it crosses")
    keep = [f for f in flows if f.route_id not in bad]
    return keep, {j: {r: ps for r, ps in passages.items() if r not in bad} for j, passages in crossed_by.items()}


def _depart_lanes(flows, sites: list[Site], crossed_by: dict) -> dict[str, int]:
    """A trip that starts on a controlled approach starts on the lane of its movement there:
    with a lane per movement it could not change lanes inside the zone."""
    lanes = {}
    for f in flows:
        for site in sites:
            first = crossed_by[site.junction].get(f.route_id, ())
            if first and first[0].edges[0] == site.zones[first[0].approach].edge_id:
                move = next(
                    (m for m in site.model.movements
                     if m.approach == first[0].approach and m.to_lane.rsplit("_", 1)[0] == first[0].to_edge),
                    None,
                )  # fmt: skip
                if move is not None:
                    lanes[f.route_id] = int(move.from_lane.rsplit("_", 1)[1])
    return lanes


def _largest(values) -> float | None:
    """The largest of `values` that is not None (None: none is)."""
    return max((v for v in values if v is not None), default=None)


def fringe_edges_of(net: Path) -> tuple[list[str], list[str]]:
    origins, destinations = fringe_edges(read_net(net, internal=False))
    if not origins or not destinations:
        raise NetworkError(f"{net.name}: no fringe edges to start and end trips (give [demand] origins)")
    return origins, destinations


def _measure(scenario, sites, controls, end, staging: Path) -> tuple[dict, dict[str, pd.DataFrame]]:
    """Per junction the measures of a one-junction run; over the network, per vehicle and totals."""
    crashes = collision_records(staging / "collisions.xml")
    per_junction, vehicles, decisions, gaps = [], [], [], []
    for site, control in zip(sites, controls):
        record = control.record(
            status=end.status, error=end.error, not_inserted=0, steps=end.steps, wall_s=end.wall_s, sumo_s=end.sumo_s
        )
        v = vehicles_table(record, site.model)
        d = decisions_table(record)
        g = headways(record)
        mine = sum(1 for c in crashes if _junction_of(c, sites) == site.junction)
        per_junction.append(
            {
                "junction": site.junction,
                "strategy": site.scenario.strategy.name,
                "controller": site.scenario.controller.name,
                "crossing_speed": site.scenario.vehicle.crossing_speed,
                **summarise(vehicles=v, decisions=d, gaps=g, record=record, collisions=mine),
            }
        )
        vehicles.append(v.assign(junction=site.junction))
        decisions.append(d.assign(junction=site.junction))
        gaps.append(g.assign(junction=site.junction))
    crossed_rows = pd.concat(vehicles, ignore_index=True)
    crossed_rows = crossed_rows[crossed_rows["crossed"].astype(bool)] if "crossed" in crossed_rows else crossed_rows
    all_decisions = pd.concat(decisions, ignore_index=True)
    trips = network_trips(staging / "tripinfo.xml")
    done = trips[trips["finished"]]
    plugins = [(site.scenario.strategy, site.scenario.controller) for site in sites]
    status = end.status
    if status == "complete" and crashes:
        status = "unsafe"
    summary = {
        # the scenario's [strategy] and [controller]; with [network.site] every one in use (per
        # junction: `junctions`), and `per_junction` true when some junction differs
        "strategy": scenario.strategy.name,
        "controller": scenario.controller.name,
        "strategies": sorted({j["strategy"] for j in per_junction}),
        "controllers": sorted({j["controller"] for j in per_junction}),
        "per_junction": any(own != (scenario.strategy, scenario.controller) for own in plugins),
        "seed": scenario.run.seed,
        "duration_s": scenario.run.duration_s,
        "network": Path(scenario.network.net).name,
        "junctions_controlled": len(sites),
        "vehicles_departed": len(trips),
        "throughput_veh_h": len(done) / scenario.run.duration_s * 3600.0,
        "network_travel_time_mean_s": float(done["travel_time_s"].mean()) if len(done) else None,
        "network_travel_time_p95_s": float(np.percentile(done["travel_time_s"], 95)) if len(done) else None,
        "network_delay_mean_s": float(done["delay_s"].mean()) if len(done) else None,
        "network_stops_mean": float(done["stops"].mean()) if len(done) else None,
        "network_fuel_mean_mg": float(done["fuel_mg"].mean()) if len(done) else None,
        # with uncontrolled vehicles (demand.background_share): their trips and the CAVs' apart
        "background_share": scenario.demand.background_share,
        "background_departed": int(trips["background"].sum()),
        "cav_travel_time_mean_s": _mean(done[~done["background"]], "travel_time_s"),
        "background_travel_time_mean_s": _mean(done[done["background"]], "travel_time_s"),
        "vehicles_crossed": int(sum(j["vehicles_crossed"] for j in per_junction)),
        # over every junction passage, as a one-junction run's (docs/measures.md)
        "mean_delay_s": _mean(crossed_rows, "delay_s"),
        "mean_energy": _mean(crossed_rows, "energy"),
        "decision_ms_mean": _mean(all_decisions, "wall_ms"),
        "collisions": len(crashes),
        "safety_interventions": int(sum(j["safety_interventions"] for j in per_junction)),
        "max_accel_mps2": _largest(j["max_accel_mps2"] for j in per_junction),
        "slots_lost": int(sum(j["slots_lost"] for j in per_junction)),
        "restarts": int(sum(j["restarts"] for j in per_junction)),
        "emergency_brakes": count_emergency_brakes(staging / "sumo.log"),
        "steps": end.steps,
        "loop_wall_s": end.wall_s,
        "sumo_wall_s": end.sumo_s,
        "sumo_version": sumo.version(),
        "sumo_tools_version": sumo.tools_version(),
        "cavsumo_version": cavsumo.__version__,
        "status": status,
        "error": end.error,
        "collisions_where": collision_places(crashes) if crashes else "",
        "junctions": per_junction,
    }
    tables = {
        "vehicles.csv": pd.concat(vehicles, ignore_index=True),
        "decisions.csv": pd.concat(decisions, ignore_index=True),
        "headways.csv": pd.concat(gaps, ignore_index=True),
        "trips.csv": trips,
    }
    return summary, tables
