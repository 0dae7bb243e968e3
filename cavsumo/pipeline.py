"""Run one scenario end to end and write its run directory (docs/design.md "Output formats").

The directory is assembled in a hidden sibling folder and renamed into place only when
complete, so no half-written run directory is left: an error before the simulation leaves
nothing (the staging folder is removed), a SUMO error or a Ctrl-C during it leaves the whole
directory with what was measured, marked "failed" or "partial" (docs/reliability.md).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from cavsumo.checkpoints import checkpoint

checkpoint("imports")  # test hook (cavsumo.checkpoints): a Ctrl-C in the middle of the imports

import cavsumo  # noqa: E402
from cavsumo import control as _control  # noqa: F401  (registers controllers)
from cavsumo import strategies as _strategies  # noqa: F401  (registers strategies)
from cavsumo.config import APPROACHES, PluginConfig, Scenario, SiteConfig, dump_scenario
from cavsumo.control.base import CONTROLLERS
from cavsumo.demand.poisson import approach_rates, make_flows, poisson_arrivals, write_routes
from cavsumo.errors import CavsumoError, ConfigError, NetworkError, SimulationError
from cavsumo.metrics.measures import (
    collision_places,
    collision_records,
    count_collisions,
    count_emergency_brakes,
    decisions_table,
    headways,
    summarise,
    trajectories_table,
    vehicles_table,
)
from cavsumo.network import osm
from cavsumo.network.build import build_cross
from cavsumo.network.model import IntersectionModel, check_approach_names
from cavsumo.network.reader import load_intersection
from cavsumo.network.zones import control_zones, refusal, zone_rows
from cavsumo.scheduling.compiled import warmup_seconds
from cavsumo.sim import sumo
from cavsumo.sim.runner import INTERRUPTED, Interrupts, Runner
from cavsumo.strategies.base import STRATEGIES


@dataclass(frozen=True)
class RunResult:
    """What a run produced: its tables, summary and the directory they were written to."""

    out_dir: Path
    vehicles: pd.DataFrame
    decisions: pd.DataFrame
    summary: dict
    headways: pd.DataFrame | None = None

    def plot(self, out: Path | None = None) -> list[Path]:
        """The run's figures (as `cavsumo plot`), written beside the run or into `out`."""
        from cavsumo.experiments.report import plot_dir

        return plot_dir(self.out_dir, out)


def resolve(scenario: Scenario) -> Scenario:
    """The scenario with every plug-in parameter spelled out (defaults filled in), its own and
    each `[network.site]` junction's; an unknown name or parameter is a ConfigError."""
    sites = []
    for site in scenario.network.site:
        plugins = {}
        for kind, registry in (("strategy", STRATEGIES), ("controller", CONTROLLERS)):
            plugin = getattr(site, kind)
            if plugin is not None:
                try:
                    plugins[kind] = _resolved(registry, plugin, scenario)
                except ConfigError as exc:
                    raise ConfigError(f"network.site.{site.junction}.{kind}: {exc}") from None
        sites.append(SiteConfig(site.junction, **plugins))
    return scenario.replace(
        strategy=_resolved(STRATEGIES, scenario.strategy, scenario),
        controller=_resolved(CONTROLLERS, scenario.controller, scenario),
        **({"network": dataclasses.replace(scenario.network, site=tuple(sites))} if sites else {}),
    )


def _resolved(registry, plugin: PluginConfig, scenario: Scenario) -> PluginConfig:
    """`plugin` with its registry's defaults filled in, once it is known to build."""
    registry.create(plugin.name, plugin.param_dict(), seed=scenario.run.seed, vehicle=scenario.vehicle)
    params = registry.defaults(plugin.name) | plugin.param_dict()
    return PluginConfig(plugin.name, tuple(sorted(params.items())))


def prepare_out_dir(out_dir: Path, *, overwrite: bool) -> Path:
    """Check the target and return the hidden staging folder to build the run in."""
    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())) and not overwrite:
        raise CavsumoError(f"output directory {out_dir} exists and is not empty (use --force to replace it)")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir()
    return staging


def commit_out_dir(staging: Path, out_dir: Path) -> None:
    if out_dir.exists():
        shutil.rmtree(out_dir) if out_dir.is_dir() else out_dir.unlink()
    os.replace(staging, out_dir)


def zone_lengths(scenario: Scenario, model: IntersectionModel) -> dict[str, float]:
    """Requested control-zone length per approach name."""
    net = scenario.network
    if not net.custom:
        return dict(zip(APPROACHES, net.lengths_m))
    given = check_approach_names(model, dict(net.approach_lengths), field="network.approach_lengths")
    return {a.name: given.get(a.name, net.zone_length_m) for a in model.approaches}


def build_intersection(scenario: Scenario, out_dir: Path):
    """The network in `out_dir` (generated, or the user's with the junction made signal-free),
    its IntersectionModel, control zones and Poisson flows."""
    net_cfg = scenario.network
    if net_cfg.custom:
        source = Path(net_cfg.net)
        if not source.exists():
            raise NetworkError(f"network.net: {source} does not exist")
        junction = net_cfg.junction or (osm.junction_at(source, *net_cfg.lonlat) if net_cfg.lonlat else "")
        if not junction:
            raise ConfigError(
                "network.net needs network.junction (an id) or network.lonlat (see `cavsumo osm junctions NET`)"
            )
        net = osm.signal_free(source, junction, out_dir)
        model = load_intersection(net, junction)
    else:
        net = build_cross(
            lengths=net_cfg.lengths_m,
            out_dir=out_dir,
            lane_width=net_cfg.lane_width_m,
            speed=scenario.vehicle.v_max,
            exit_length=net_cfg.exit_length_m,
            conflict_zone=net_cfg.conflict_zone_m,
        )
        model = load_intersection(net)
    model.conflict_model(net_cfg.conflict_model_name())  # a clear error if the model does not exist here
    if not any(model.conflict_model(net_cfg.conflict_model_name()).uses):
        raise NetworkError(f"junction {model.junction_id!r} has no conflicts between its movements")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        zones = control_zones(net, model, zone_lengths(scenario, model))
    for w in caught:
        print(f"cavsumo: warning: {w.message}", file=sys.stderr)
    if net_cfg.custom:
        # CAVs enter in SUMO's traffic at any speed: the zone must let one stopped at its
        # start reach the crossing speed, and one at full speed stop (at the approach's speeds)
        rows = zone_rows(model, zones, scenario.vehicle, road_speeds=net_cfg.road_speeds, step_s=scenario.run.step_s)
        for row in rows:
            if row.v_max < scenario.vehicle.v_min + 0.5:
                raise NetworkError(
                    f"approach {row.approach} of junction {model.junction_id!r}: the road's speed limit "
                    f"{row.v_max:.2f} m/s leaves no room above [vehicle] v_min {scenario.vehicle.v_min:g} m/s"
                )
            if not row.ok:
                raise NetworkError(refusal(row, model.junction_id))
    rates = approach_rates(model, scenario.demand, generated=not net_cfg.custom)
    from cavsumo.demand.poisson import route_gaps  # (kept inside the demand part of this function)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # only routes SUMO can drive: a movement a car cannot reach is left out with a warning
        flows = make_flows(
            model, {name: z.upstream for name, z in zones.items()}, rates, scenario.demand, gaps=route_gaps(net)
        )
    for w in caught:
        print(f"cavsumo: warning: {w.message}", file=sys.stderr)
    if not flows:
        raise ConfigError("the demand has no flow: every approach rate is 0")
    return model, zones, flows, net


def _netconvert_interrupted(exc: NetworkError) -> bool:
    """netconvert died of a SIGINT: Ctrl-C in a terminal reaches it (same process group) too."""
    import signal
    import subprocess

    cause = exc.__cause__
    return isinstance(cause, subprocess.CalledProcessError) and cause.returncode == -signal.SIGINT


def _mark_interrupted(summary: dict) -> dict:
    """The summary of a run that a Ctrl-C cut short after its loop (or after a SUMO error)."""
    error = summary.get("error") or ""
    if INTERRUPTED not in error:
        error = f"{error}; then {INTERRUPTED}" if error else INTERRUPTED
    return {**summary, "status": "partial", "error": error}


def run_scenario(scenario: Scenario, *, out_dir: Path, overwrite: bool = False) -> RunResult:
    """Build the network and demand, simulate, measure and write `out_dir`.

    Ctrl-C (docs/reliability.md): before the first simulation step nothing is written (no
    `out_dir`, no staging folder left); from then on the run directory is written with what was
    measured so far and `"status": "partial"`; either way KeyboardInterrupt is raised."""
    if scenario.network.multi:  # several junctions of a network at once (docs/networks.md)
        from cavsumo.network_run import run_network

        return run_network(scenario, out_dir=out_dir, overwrite=overwrite)
    wall0 = time.perf_counter()
    warm0 = sum(warmup_seconds().values())
    scenario = resolve(scenario)  # creates the strategy once: compiled kernels warm up here
    out_dir = Path(out_dir)
    staging = prepare_out_dir(out_dir, overwrite=overwrite)
    try:
        try:
            model, zones, flows, net = build_intersection(scenario, staging)
        except NetworkError as exc:
            if _netconvert_interrupted(exc):
                raise KeyboardInterrupt from None
            raise
        strategy = STRATEGIES.create(scenario.strategy.name, scenario.strategy.param_dict(), seed=scenario.run.seed)
        controller = CONTROLLERS.create(
            scenario.controller.name, scenario.controller.param_dict(), seed=scenario.run.seed, vehicle=scenario.vehicle
        )
        route_file = staging / "routes.rou.xml"
        feasible = scenario.admission == "feasible"  # the runner keeps the point queue (docs/model.md)
        routes = write_routes(
            flows=flows,
            vehicle=scenario.vehicle,
            duration_s=scenario.run.duration_s,
            path=route_file,
            tau=controller.time_gap_s or 1.0,
            at_zone_start=not scenario.network.custom,
            with_flows=not feasible,
        )
        arrivals = (
            poisson_arrivals(flows, duration_s=scenario.run.duration_s, seed=scenario.run.seed) if feasible else None
        )
        runner = Runner(
            scenario=scenario,
            model=model,
            zones=zones,
            routes=routes,
            strategy=strategy,
            controller=controller,
            arrivals=arrivals,
        )
        # from SUMO's start to the commit a Ctrl-C only marks the run (the step loop stops at once)
        with Interrupts() as interrupts:
            record = runner.run(staging, net=net, route_file=route_file, interrupts=interrupts)
            vehicles = vehicles_table(record, model)
            decisions = decisions_table(record)
            gaps = headways(record)
            crashes = collision_records(staging / "collisions.xml")
            collisions = count_collisions(staging / "collisions.xml")
            status = record.status
            if status == "complete" and collisions:
                status = "unsafe"  # a run with a collision is not a clean run (docs/reliability.md)
            summary = {
                "strategy": scenario.strategy.name,
                "controller": scenario.controller.name,
                "seed": scenario.run.seed,
                "duration_s": scenario.run.duration_s,
                **summarise(vehicles=vehicles, decisions=decisions, gaps=gaps, record=record, collisions=collisions),
                "emergency_brakes": count_emergency_brakes(staging / "sumo.log"),
                "wall_s": time.perf_counter() - wall0,
                # compiling / loading numba kernels in this run (0 when the process had them warm)
                "kernel_warmup_s": sum(warmup_seconds().values()) - warm0,
                "sumo_version": sumo.version(),
                "sumo_tools_version": sumo.tools_version(),
                "cavsumo_version": cavsumo.__version__,
                "status": status,
                "error": record.error,
                "collisions_where": collision_places(crashes) if crashes else "",
            }
            vehicles.to_csv(staging / "vehicles.csv", index=False)
            decisions.to_csv(staging / "decisions.csv", index=False)
            gaps.to_csv(staging / "headways.csv", index=False)
            traj = trajectories_table(record)
            if traj is not None:
                traj.to_csv(staging / "trajectories.csv.gz", index=False, float_format="%.3f")
            (staging / "config.toml").write_text(dump_scenario(scenario), encoding="utf-8")
            checkpoint("writing")  # test hook (cavsumo.checkpoints)
            if interrupts.hit and summary["status"] != "partial":  # Ctrl-C after the loop: still marked
                summary = _mark_interrupted(summary)
            (staging / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
            from cavsumo.metrics.definitions import measures_json  # what each number means (docs/measures.md)

            (staging / "measures.json").write_text(
                json.dumps(measures_json(), indent=2, ensure_ascii=False) + "\n", encoding="utf-8"
            )
            commit_out_dir(staging, out_dir)
            if interrupts.hit and summary["status"] != "partial":  # ... even during the last write or the rename
                summary = _mark_interrupted(summary)
                tmp = out_dir / ".summary.json.tmp"
                tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
                os.replace(tmp, out_dir / "summary.json")
        checkpoint("committed")  # test hook (cavsumo.checkpoints): the run is over (a Ctrl-C now: exit 130, run kept)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    # an interrupted or failed simulation still leaves its run directory, marked as such
    if summary["status"] == "partial":
        raise KeyboardInterrupt
    if record.status == "failed":
        raise SimulationError(f"{record.error} (results so far in {out_dir}, marked failed)")
    return RunResult(out_dir, vehicles, decisions, summary, gaps)
