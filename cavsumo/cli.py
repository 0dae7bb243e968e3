"""Command line: `cavsumo COMMAND` (`cavsumo --help` lists them with a line each).

- one run: `run`, `plot` (its figures), `export` and `replay` (a sumo-gui replay folder);
- many runs: `sweep` (local processes or a Dask cluster), `report`, `reproduce` (the paper's study);
- networks: `network` (the generated cross), `osm import | junctions | scan` (a user's map);
- plug-ins and figures: `strategies`, `controllers`, `bench`.

Bad input is reported on one line (`cavsumo: error: ...`) with exit code 2; the scenario
options of `run` go through cavsumo.config.override, as sweeps and the Python API do.
"""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from cavsumo import __version__
from cavsumo.errors import EXIT_UNSAFE, EXIT_USAGE, CavsumoError, ConfigError


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n:
        raise argparse.ArgumentTypeError(f"{what} must be {n} comma-separated numbers (N,E,S,W), got {len(values)}")
    return values


def _lengths(text: str) -> tuple[float, ...]:
    return _floats(text, 4, "--lengths")


def _rates(text: str) -> tuple[float, ...]:
    return _floats(text, 4, "--rates")


def _lonlat(text: str) -> tuple[float, ...]:
    return _floats(text, 2, "--lonlat")


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _param(text: str) -> tuple[str, Any]:
    """KEY=VALUE with the value read as TOML (2, 2.5, true, [250, 200], "text"), else as text."""
    import tomllib

    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected key=value, got {text!r}")
    key, raw = text.split("=", 1)
    try:
        value: Any = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="cavsumo",
        description="Cooperative crossing strategies for CAVs at a signal-free intersection, simulated in SUMO.",
    )
    p.add_argument("--version", action="version", version=f"cavsumo {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    run = sub.add_parser(
        "run",
        help="simulate one scenario and write a run directory",
        description="Simulate one scenario (default: scenarios/default.toml's values) and write "
        "vehicles.csv, decisions.csv, summary.json, config.toml and SUMO's outputs.",
    )
    run.add_argument("--scenario", type=Path, help="scenario TOML file (default: built-in default scenario)")
    run.add_argument("--strategy", help="crossing-sequence strategy (see `cavsumo strategies`)")
    run.add_argument(
        "--param",
        type=_param,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="strategy parameter, repeatable (e.g. --param period_s=2)",
    )
    run.add_argument("--controller", help="lower-level controller (see `cavsumo controllers`)")
    run.add_argument(
        "--set",
        type=_param,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any scenario field, repeatable: section.field (vehicle.v_max=12), strategy.<param>, "
        "controller.<param>, demand.rate (applied after the other options)",
    )
    run.add_argument("--rate", type=float, metavar="VEH_H", help="the same arrival rate on every approach lane (veh/h)")
    run.add_argument("--rates", type=_rates, metavar="N,E,S,W", help="arrival rate per approach lane (veh/h)")
    run.add_argument("--lengths", type=_lengths, metavar="N,E,S,W", help="control-zone length per approach (m)")
    run.add_argument(
        "--net",
        type=Path,
        metavar="NET.xml",
        help="run on a junction of this SUMO network (e.g. from `cavsumo osm import`; or grid6, ingolstadt, "
        "square: networks shipped with SUMO)",
    )
    run.add_argument(
        "--junction",
        metavar="ID",
        action="append",
        help="junction id in --net (see `cavsumo osm junctions NET`); repeat it to coordinate several",
    )
    run.add_argument(
        "--junctions",
        metavar="IDS|all",
        help="several junctions of --net at once, comma-separated, or all that can be controlled (docs/networks.md)",
    )
    run.add_argument("--lonlat", type=_lonlat, metavar="LON,LAT", help="or the junction of --net nearest to this point")
    run.add_argument(
        "--zone", type=float, metavar="M", help="control-zone length of every approach of --net (default 250)"
    )
    run.add_argument(
        "--conflict-zone",
        type=float,
        metavar="M",
        help="generated cross: length of the straight path through the junction "
        "(m, up to 100; default 0: netconvert's, 14.4 m)",
    )
    run.add_argument("--duration", type=float, metavar="S", help="simulated time (s)")
    run.add_argument("--seed", type=int, help="root seed for SUMO, demand and strategies")
    run.add_argument("--out", type=Path, metavar="DIR", help="run directory (default: results/run-<UTC time>)")
    run.add_argument("--force", action="store_true", help="replace an existing non-empty output directory")
    run.add_argument(
        "--export", type=Path, metavar="DIR", help="also record FCD and export a self-contained sumo-gui replay folder"
    )

    ex = sub.add_parser(
        "export",
        help="export a run (recorded with FCD) as a self-contained sumo-gui replay folder",
        description="Write DIR with a .sumocfg, the net, vehicle types, routes (first recorded state of every "
        "vehicle), the FCD trajectories and gui settings; nothing refers outside DIR.",
    )
    ex.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    ex.add_argument("out", type=Path, metavar="DIR")
    ex.add_argument("--color-by", choices=["state", "delay"], default="state", help="vehicle colours (default: state)")
    ex.add_argument("--force", action="store_true", help="replace a non-empty DIR")

    rp_ = sub.add_parser(
        "replay",
        help="replay an exported run (every vehicle gets its recorded speed each step)",
        description="Replay without any strategy or controller code. --check compares the replay's positions "
        "with the recorded FCD and prints max_deviation_m (exit 1 above 0.05 m). --gui opens "
        "sumo-gui (needs a display: use xvfb-run -a on a headless machine).",
    )
    rp_.add_argument("export_dir", type=Path, metavar="DIR")
    rp_.add_argument("--gui", action="store_true", help="show the replay in sumo-gui")
    rp_.add_argument("--screenshot", type=Path, metavar="PNG", help="write a screenshot of sumo-gui (implies --gui)")
    rp_.add_argument("--at", type=float, metavar="T", help="simulated time of the screenshot (default: half way)")
    rp_.add_argument("--check", action="store_true", help="compare with the recorded FCD")
    rp_.add_argument("--end", type=float, metavar="T", help="stop at this simulated time")
    rp_.add_argument(
        "--realtime",
        type=float,
        default=1.0,
        metavar="X",
        help="--gui: play at X times real time (default 1; 0 = as fast as possible)",
    )

    net = sub.add_parser(
        "network",
        help="build the 4-arm signal-free cross with netconvert",
        description="Build the single-lane 4-arm signal-free intersection (right_before_left) "
        "with one control-zone length per approach.",
    )
    net.add_argument(
        "--lengths",
        type=_lengths,
        default=(250.0, 250.0, 250.0, 250.0),
        metavar="N,E,S,W",
        help="control-zone length per approach in metres (default 250,250,250,250)",
    )
    net.add_argument(
        "--conflict-zone",
        type=float,
        default=0.0,
        metavar="M",
        help="length of the straight path through the junction (m, up to 100; default 0: netconvert's, 14.4 m)",
    )
    net.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory for net.xml")

    sw = sub.add_parser(
        "sweep",
        help="run a scenario sweep (every run in its own process), resumable",
        description="Run every combination of a sweep file ([sweep] table: seeds, grid, cases). "
        "DIR/results.csv gets one row per run; rerunning skips the runs already complete.",
    )
    sw.add_argument("scenario", type=Path, help="sweep file (a scenario file with a [sweep] table)")
    sw.add_argument("--out", type=Path, required=True, metavar="DIR", help="sweep directory")
    sw.add_argument("--workers", type=int, default=1, help="parallel runs (default 1)")
    sw.add_argument("--seeds", type=_ints, metavar="1,2,3", help="override the sweep's seeds")
    sw.add_argument("--duration", type=float, metavar="S", help="override the simulated time of every run")
    sw.add_argument(
        "--executor",
        choices=["local", "dask"],
        default="local",
        help="local: processes on this machine; dask: a Dask distributed cluster (default local)",
    )
    sw.add_argument("--address", metavar="ADDR", help="dask: scheduler address (default: start a LocalCluster)")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument(
        "--profile",
        metavar="NAME",
        help="settings under the sweep: paper (scenarios/paper/profile.toml) or a "
        "profile file; recorded in DIR/study.json",
    )

    rep = sub.add_parser(
        "report",
        help="tables and figures of a sweep, a directory of sweeps or the paper's study",
        description="Read the sweep DIR, or the sweeps under DIR (the paper's table1/, table2/, ... or any "
        "others), and write report.md, figures and conclusions.json.",
    )
    rep.add_argument(
        "root", type=Path, metavar="DIR", help="a sweep directory or a directory holding sweep directories"
    )
    rep.add_argument(
        "--out", type=Path, required=True, metavar="OUT", help="where to write the report (e.g. docs/results)"
    )

    pl = sub.add_parser(
        "plot",
        help="figures of a run directory (delays, decisions, trajectories) or of a sweep directory",
        description="A run directory: delays, decisions, trajectories. A sweep directory: the measures against "
        "each swept parameter (and the fit to Table I), as in `cavsumo report`.",
    )
    pl.add_argument("run_dir", type=Path, metavar="DIR", help="a run directory or a sweep directory")
    pl.add_argument("--out", type=Path, metavar="OUT", help="default: DIR/figures")

    rp = sub.add_parser(
        "reproduce",
        help="run every experiment of the paper and the report",
        description="Run the sweeps in scenarios/paper/ (Tables I-III, E/W short, computation time, fairness, "
        "alpha and beta sweeps, trajectories) into OUT/<name>/ and the report into OUT/report/.",
    )
    rp.add_argument("--out", type=Path, required=True, metavar="DIR")
    rp.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    rp.add_argument("--seeds", type=_ints, metavar="1,2,3", help="override the seeds (default: the sweep files', 1-5)")
    rp.add_argument("--duration", type=float, metavar="S", help="override the simulated time (default 1200 s)")
    rp.add_argument("--only", metavar="NAMES", help="comma-separated subset of experiments")
    rp.add_argument(
        "--scenarios", type=Path, metavar="DIR", help="directory of the sweep files (default scenarios/paper)"
    )
    rp.add_argument("--report", type=Path, metavar="DIR", help="report directory (default OUT/report)")
    rp.add_argument(
        "--profile",
        default="default",
        metavar="NAME",
        help="settings under every sweep: default, paper (scenarios/paper/profile.toml, fitted on Table I) or a file",
    )
    rp.add_argument("--executor", choices=["local", "dask"], default="local")
    rp.add_argument("--address", metavar="ADDR")
    rp.add_argument("--no-progress", action="store_true")

    osm_p = sub.add_parser("osm", help="import OpenStreetMap data and list candidate junctions")
    osm_sub = osm_p.add_subparsers(dest="osm_command", metavar="ACTION", required=True)
    imp = osm_sub.add_parser(
        "import",
        help="convert an .osm file with netconvert (signals dropped, passenger roads, junctions joined)",
        description="netconvert --osm-files FILE with --geometry.remove --junctions.join --tls.discard-loaded "
        "--no-turnarounds --osm.turn-lanes --output.original-names --keep-edges.by-vclass passenger "
        "--remove-edges.isolated --junctions.limit-turn-speed -1; writes DIR/net.xml.",
    )
    imp.add_argument("osm_file", type=Path, metavar="FILE.osm")
    imp.add_argument("--out", type=Path, required=True, metavar="DIR")
    jl = osm_sub.add_parser(
        "junctions",
        help="list junctions with three or more arms, with every approach's control zone",
        description="One row per junction with three or more arms: id, lon/lat, arms, lanes per arm, type, "
        "the zone of every approach (m; * truncated by the network) and a verdict (ok, too short "
        "for the scenario's speeds, no conflicts, or why the junction cannot be modelled); under "
        "it one indented line per approach: edge, lanes, walked length, zone used, length needed "
        "and why the walk stopped.",
    )
    jl.add_argument("net", type=Path, metavar="NET.xml")
    jl.add_argument(
        "--scenario",
        type=Path,
        metavar="FILE",
        help="scenario whose speeds and zone length are checked (default: built-in)",
    )
    jl.add_argument(
        "--zone",
        type=float,
        metavar="M",
        help="requested control-zone length of every approach (default: the scenario's, 250)",
    )
    jl.add_argument(
        "--as-is",
        action="store_true",
        help="read the network as given (fast) instead of rebuilding each junction signal-free as `cavsumo run` "
        "does (zones there are usually a few metres shorter, approach names can differ)",
    )
    jl.add_argument("--workers", type=int, default=2, help="parallel netconvert rebuilds (default 2)")
    sc_ = osm_sub.add_parser(
        "scan",
        help="run every junction with 3-5 arms (each in its own process) and tabulate the outcomes",
        description="One short `cavsumo run` per junction with three to five arms, --workers at a time; a "
        "table (and --out CSV) of status (ok / refused / unsafe / failed), reason, collisions, "
        "safety interventions, CAVs crossed, mean delay, CAVs lost and wall time. Exit code 1 "
        "if any run failed or was unsafe, else 0.",
    )
    sc_.add_argument("net", type=Path, metavar="NET.xml")
    sc_.add_argument("--strategy", help="crossing-sequence strategy (default: the scenario's)")
    sc_.add_argument("--controller", help="lower-level controller (default: the scenario's)")
    sc_.add_argument(
        "--scenario",
        type=Path,
        metavar="FILE",
        help="scenario file for every run (its network.net/junction are replaced)",
    )
    sc_.add_argument("--duration", type=float, metavar="S", help="simulated time of every run (s)")
    sc_.add_argument("--rate", type=float, metavar="VEH_H", help="arrival rate on every approach (veh/h)")
    sc_.add_argument("--zone", type=float, metavar="M", help="control-zone length of every approach (m)")
    sc_.add_argument("--seed", type=int, help="root seed of every run")
    sc_.add_argument("--workers", type=int, default=2, help="parallel runs (default 2)")
    sc_.add_argument("--out", type=Path, metavar="CSV", help="also write the table as CSV")
    sc_.add_argument(
        "--keep",
        type=Path,
        metavar="DIR",
        help="keep the run directories in DIR (default: a temporary directory, deleted)",
    )
    sc_.add_argument("--no-progress", action="store_true", help="no progress bar")

    sub.add_parser("strategies", help="list the crossing-sequence strategies and their parameters")
    sub.add_parser("controllers", help="list the controllers and their parameters")

    bench = sub.add_parser(
        "bench",
        help="benchmarks: figures are printed and optionally written as CSV",
        description="overhead: bare SUMO vs cavsumo FIFO + analytic on the same demand; "
        "strategies: decision time and sequences evaluated vs number of CAVs; "
        "optimality: gap of each strategy to the exact optimum (and exact vs the HiGHS MILP); "
        "controllers: cost per vehicle per step and whole-run wall time, analytic vs cbf-qp; "
        "sweep: the same 8-run sweep with 1 and 2 workers; "
        "network: a grid6 run with every junction under DR vs bare SUMO on the same signal-free net.",
    )
    bench.add_argument(
        "which",
        choices=["overhead", "strategies", "optimality", "controllers", "sweep", "network"],
        help="which benchmark",
    )
    bench.add_argument(
        "--rate", type=float, default=450.0, metavar="VEH_H", help="overhead: arrival rate per lane (default 450)"
    )
    bench.add_argument(
        "--duration", type=float, default=1200.0, metavar="S", help="overhead, network: simulated time (default 1200)"
    )
    bench.add_argument(
        "--repeat", type=int, default=3, help="overhead, network: repetitions, the median is reported (default 3)"
    )
    bench.add_argument(
        "--samples", type=int, default=10, help="strategies, optimality --sizes: snapshots per size (default 10)"
    )
    bench.add_argument(
        "--sizes",
        type=_sizes,
        metavar="N,N,..",
        help="strategies: CAVs per snapshot (default 5,10,..,40); optimality: measure at these sizes "
        "(default: --count snapshots with 4..12 CAVs)",
    )
    bench.add_argument(
        "--exact-budget-s",
        type=float,
        default=10.0,
        metavar="S",
        help="optimality: time the exact search gets per snapshot to prove the optimum (default 10)",
    )
    bench.add_argument(
        "--count",
        type=int,
        help="optimality: number of snapshots without --sizes (default 200); sweep: number of runs (default 8)",
    )
    bench.add_argument("--seed", type=int, default=1, help="seed of the random snapshots (default 1)")
    bench.add_argument("--plot", type=Path, metavar="FILE.png", help="strategies: also draw the figure")
    bench.add_argument("--out", type=Path, metavar="FILE.csv", help="also write the figures as CSV")
    return p


def _scenario_from_args(args: argparse.Namespace):
    """The scenario file (or the built-in one) with the command line's changes, applied together
    by the override function sweeps and the Python API use (cavsumo.config.overrides): a new
    --strategy or --controller drops the scenario's parameters for the old one, the same name
    keeps them."""
    from cavsumo.config import Scenario, load_scenario, overrides

    sc = load_scenario(args.scenario) if args.scenario else Scenario()
    if args.rate is not None and args.rates is not None:
        raise ConfigError("give either --rate or --rates, not both")
    changes: list[tuple[str, Any]] = []  # (key, value), applied in this order
    if args.strategy:
        changes.append(("strategy", args.strategy))
    changes += [(f"strategy.{key}", value) for key, value in args.param]
    if args.controller:
        changes.append(("controller", args.controller))
    if args.rate is not None:
        changes.append(("demand.rate", args.rate))
    if args.rates is not None:
        changes.append(("demand.rates_veh_h", list(args.rates)))
    if args.lengths is not None:
        changes.append(("network.lengths_m", list(args.lengths)))
    if args.net is not None:
        from cavsumo.config import SUMO_NETS, sumo_net

        net = sumo_net(str(args.net)) if str(args.net) in SUMO_NETS else args.net.resolve()
        changes.append(("network.net", str(net)))
    several = list(args.junction or []) + [j.strip() for j in (args.junctions or "").split(",") if j.strip()]
    if len(several) > 1 or args.junctions:  # a network run: one id or point gives way to the list
        changes += [("network.lonlat", []), ("network.junction", ""), ("network.junctions", several)]
    elif several:  # a junction id replaces the scenario's point, and the other way round
        changes += [("network.lonlat", []), ("network.junctions", []), ("network.junction", several[0])]
    if args.lonlat:
        changes += [("network.junction", ""), ("network.junctions", []), ("network.lonlat", list(args.lonlat))]
    if args.zone is not None:
        changes.append(("network.zone_length_m", args.zone))
    if args.conflict_zone is not None:
        changes.append(("network.conflict_zone_m", args.conflict_zone))
    if args.duration is not None:
        changes.append(("run.duration_s", args.duration))
    if args.seed is not None:
        changes.append(("run.seed", args.seed))
    changes += [(key, value) for key, value in args.set]
    return overrides(sc, changes, where="--set")


def _fmt(v: Any, spec: str = ".3f") -> str:
    return "-" if v is None else format(v, spec)


def _print_network_summary(s: dict, out_dir: Path) -> None:
    """A network run: the totals, then a line per junction (with its strategy / controller when
    `[network.site]` gives some junctions their own)."""
    fmt = _fmt
    own = {j["junction"]: f"{j['strategy']} / {j['controller']}" for j in s["junctions"] if "strategy" in j}
    mixed = len(set(own.values())) > 1 or s.get("per_junction", False)
    rows = [
        (
            "strategy / controller",
            f"{s['strategy']} / {s['controller']}" + (" (default; per junction below)" if mixed else ""),
        ),
        ("seed, simulated time", f"{s['seed']}, {s['duration_s']:g} s"),
        ("junctions controlled", f"{s['junctions_controlled']} of {s['network']}"),
        ("vehicles departed / throughput (veh/h)", f"{s['vehicles_departed']} / {fmt(s['throughput_veh_h'], '.0f')}"),
        (
            "network travel time mean / p95 (s)",
            f"{fmt(s['network_travel_time_mean_s'], '.1f')} / {fmt(s['network_travel_time_p95_s'], '.1f')}",
        ),
        ("network delay (time loss) mean (s)", fmt(s["network_delay_mean_s"], ".2f")),
        ("collisions / safety interventions", f"{s['collisions']} / {s['safety_interventions']}"),
        ("wall time (s)", fmt(s["wall_s"], ".1f")),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    plugins = max([len("strategy / controller"), *map(len, own.values())]) if mixed else 0
    head = f"{'strategy / controller':<{plugins}}  " if mixed else ""
    print(f"junction  {head}crossed  mean delay (s)  crossing speed (m/s)  collisions  safety interventions")
    for j in s["junctions"]:
        cell = f"{own.get(j['junction'], '-'):<{plugins}}  " if mixed else ""
        print(
            f"{j['junction']:<8}  {cell}{j['vehicles_crossed']:>7}  {fmt(j['mean_delay_s'], '>14.3f')}  "
            f"{j['crossing_speed']:>20g}  {j['collisions']:>10}  {j['safety_interventions']:>20}"
        )
    print(f"results: {out_dir}  (each number defined, with its unit, in docs/measures.md)")


def _print_summary(s: dict, out_dir: Path) -> None:
    if "junctions" in s:
        return _print_network_summary(s, out_dir)
    fmt = _fmt
    rows = [
        ("strategy / controller", f"{s['strategy']} / {s['controller']}"),
        ("seed, simulated time", f"{s['seed']}, {s['duration_s']:g} s"),
        (
            "CAVs crossed / in zone at end / never inserted",
            f"{s['vehicles_crossed']} / {s['vehicles_uncrossed']} / {s['vehicles_not_inserted']}",
        ),
        ("mean delay at the stop line (s)", fmt(s["mean_delay_s"])),
        ("mean energy ∫u² dt (m^2/s^3)", fmt(s["mean_energy"], ".4f")),
        ("travel time mean / std (s)", f"{fmt(s['travel_time_mean_s'], '.2f')} / {fmt(s['travel_time_std_s'], '.2f')}"),
        ("collisions / safety interventions", f"{s['collisions']} / {s.get('safety_interventions', 0)}"),
        ("min headway at a resource (s)", fmt(s["min_headway_s"])),
        (
            "arrivals within 0.1 s of plan",
            fmt(s["arrival_within_0_1s_share"], ".2%") if s["arrival_within_0_1s_share"] is not None else "-",
        ),
        ("decision time mean / max (ms)", f"{fmt(s['decision_ms_mean'])} / {fmt(s['decision_ms_max'])}"),
        (
            "wall time (s)",
            fmt(s["wall_s"], ".1f")
            + (
                f" (of which compiled-kernel warm-up {s['kernel_warmup_s']:.1f})"
                if s.get("kernel_warmup_s", 0) >= 0.05
                else ""
            ),
        ),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    print(f"results: {out_dir}  (each number defined, with its unit, in measures.json)")


def cmd_run(args: argparse.Namespace) -> int:
    import dataclasses

    sc = _scenario_from_args(args)  # before the heavy imports: a bad scenario fails at once
    from cavsumo.pipeline import run_scenario

    if args.export is not None:
        sc = sc.replace(run=dataclasses.replace(sc.run, fcd=True))
    out = args.out or Path("results") / ("run-" + datetime.now(UTC).strftime("%Y%m%d-%H%M%S"))
    if args.export is not None:
        from cavsumo.export import export_run

        if args.export.exists() and any(args.export.iterdir()) and not args.force:
            raise CavsumoError(f"export directory {args.export} exists and is not empty (use --force to replace it)")
    result = run_scenario(sc, out_dir=out, overwrite=args.force)
    _print_summary(result.summary, result.out_dir)
    if args.export is not None:
        print(f"replay: {export_run(result.out_dir, args.export, overwrite=args.force)}")
    return _unsafe_exit(result.summary)


def _unsafe_exit(s: dict) -> int:
    """0 for a clean run; for one with collisions a prominent warning on stderr and EXIT_UNSAFE."""
    if s.get("status") != "unsafe":
        return 0
    bar = "!" * 78
    print(
        f"{bar}\ncavsumo: UNSAFE RUN: SUMO detected {s['collisions']} collision(s): {s.get('collisions_where', '')}\n"
        'these results are not a clean run (summary.json status "unsafe"); '
        f"please report it with the run's config.toml\n{bar}",
        file=sys.stderr,
    )
    return EXIT_UNSAFE


def cmd_export(args: argparse.Namespace) -> int:
    from cavsumo.export import export_run

    print(export_run(args.run_dir, args.out, color_by=args.color_by, overwrite=args.force))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from cavsumo.export import CHECK_TOLERANCE_M, replay

    res = replay(
        args.export_dir,
        gui=args.gui or args.screenshot is not None,
        screenshot=args.screenshot,
        at=args.at,
        check=args.check,
        end=args.end,
        realtime=args.realtime,
    )
    if res.screenshot is not None:
        print(f"screenshot: {res.screenshot}")
    if args.check:
        print(f"max_deviation_m={res.max_deviation_m:.6f}")
        if res.max_deviation_m is None or res.max_deviation_m > CHECK_TOLERANCE_M:
            print(f"cavsumo: replay deviates more than {CHECK_TOLERANCE_M} m from the record", file=sys.stderr)
            return 1
    return 0


def cmd_network(args: argparse.Namespace) -> int:
    from cavsumo.config import NetworkConfig
    from cavsumo.network.build import build_cross

    NetworkConfig(lengths_m=tuple(args.lengths), conflict_zone_m=args.conflict_zone)  # validates
    args.out.mkdir(parents=True, exist_ok=True)
    path = build_cross(lengths=tuple(args.lengths), out_dir=args.out, conflict_zone=args.conflict_zone)
    print(path)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from cavsumo.experiments.reproduce import default_scenarios, resolve_profile
    from cavsumo.experiments.study import record_study
    from cavsumo.experiments.sweep import load_sweep, run_sweep

    profile = resolve_profile(args.profile, default_scenarios()) if args.profile else None
    runs = load_sweep(args.scenario, seeds=args.seeds, duration_s=args.duration, profile=profile)
    if profile is not None:
        record_study(args.out, profile)
    df = run_sweep(
        runs,
        out_dir=args.out,
        workers=args.workers,
        executor=args.executor,
        address=args.address,
        progress=not args.no_progress,
    )
    unsafe = int((df["status"] == "unsafe").sum()) if len(df) else 0
    failed = int((~df["status"].isin(["complete", "unsafe"])).sum()) if len(df) else 0
    print(
        f"{len(df)} runs, {len(df) - failed - unsafe} complete, {unsafe} unsafe (collisions), {failed} failed: "
        f"{args.out / 'results.csv'}"
    )
    return 1 if failed or unsafe else 0


def cmd_osm(args: argparse.Namespace) -> int:
    from cavsumo.network import osm

    if args.osm_command == "import":
        print(osm.import_osm(args.osm_file, args.out))
        return 0
    from cavsumo.network import scan

    if not args.net.is_file():
        raise CavsumoError(f"{args.net}: no such network file")
    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if args.osm_command == "scan":  # options checked once, before any run
        scan.scan_scenario(
            args.scenario,
            net=args.net,
            strategy=args.strategy,
            controller=args.controller,
            duration_s=args.duration,
            rate=args.rate,
            zone_m=args.zone,
            seed=args.seed,
        )
        sc = None
    else:
        sc = scan.scan_scenario(args.scenario, net=args.net, zone_m=args.zone)
    rows = osm.candidates(args.net)
    if not rows:
        raise CavsumoError(f"{args.net} has no junction with three or more arms")
    if args.osm_command == "junctions":
        zones = scan.junction_zones(args.net, rows, scenario=sc, rebuild=not args.as_is, workers=args.workers)
        for line in _junction_table(zones):
            print(line)
        return 0
    result = scan.scan_junctions(
        args.net,
        rows,
        strategy=args.strategy,
        controller=args.controller,
        scenario_file=args.scenario,
        duration_s=args.duration,
        rate=args.rate,
        zone_m=args.zone,
        seed=args.seed,
        workers=args.workers,
        keep=args.keep,
        out=args.out,
        progress=not args.no_progress,
    )
    for line in scan.scan_table(result):
        print(line)
    print(
        scan.scan_summary(result)
        + (f"; table: {args.out}" if args.out else "")
        + (f"; run directories: {args.keep}" if args.keep else "")
    )
    bad = scan.counts(result)
    return 1 if bad["unsafe"] or bad["failed"] else 0


def _junction_table(junctions) -> list[str]:
    """`cavsumo osm junctions`: one row per junction (zones compact, * truncated), then one indented
    line per approach."""
    from cavsumo.network.scan import format_columns

    header = ("junction", "lon", "lat", "arms", "lanes per arm", "type", "zones (m, * truncated)", "verdict")
    cells = []
    for j in junctions:
        c = j.candidate
        zones = " | ".join(f"{z.approach} {z.zone_m:.0f}{'*' if z.truncated else ''}" for z in j.zones) or "-"
        cells.append(
            (
                c.junction_id,
                "-" if c.lon is None else f"{c.lon:.6f}",
                "-" if c.lat is None else f"{c.lat:.6f}",
                str(c.arms),
                ",".join(map(str, c.lanes_per_arm)),
                c.node_type,
                zones,
                j.verdict,
            )
        )
    table = format_columns(header, cells, right=("lon", "lat", "arms"))
    sub = [
        [
            (
                z.approach,
                "" if z.edge_id == z.approach else f"edge {z.edge_id}",
                f"{z.lanes} lane{'s' if z.lanes != 1 else ''}",
                f"walked {z.walked_m:.1f} m",
                f"zone {z.zone_m:.1f} of {z.requested_m:g} m",
                f"needs {z.needed_m:.1f} m",
                "ok" if z.ok else "too short",
                f"truncated: {z.stop_reason}" if z.truncated else "",
            )
            for z in j.zones
        ]
        for j in junctions
    ]
    flat = [r for rs in sub for r in rs]
    widths = [max((len(r[i]) for r in flat), default=0) for i in range(8)]
    lines = [table[0]]
    for row, approaches in zip(table[1:], sub):
        lines.append(row)
        for a in approaches:
            lines.append(("    " + "  ".join(cell.ljust(w) for cell, w in zip(a, widths))).rstrip())
    return lines


def cmd_report(args: argparse.Namespace) -> int:
    from cavsumo.experiments.report import build_report

    conclusions = build_report(args.root, args.out)
    print(args.out / "report.md")
    total = conclusions["safety"]["total"]
    if total["collisions"]:
        print(
            f"cavsumo: warning: {total['collisions']} SUMO collision(s) in {total['unsafe_runs']} run(s) of the study "
            f"(report.md, Safety across the study)",
            file=sys.stderr,
        )
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from cavsumo.experiments.report import plot_dir

    for path in plot_dir(args.run_dir, args.out):
        print(path)
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from cavsumo.experiments.reproduce import reproduce

    only = tuple(n.strip() for n in args.only.split(",")) if args.only else None
    reproduce(
        out=args.out,
        workers=args.workers,
        seeds=args.seeds,
        duration_s=args.duration,
        only=only,
        scenarios=args.scenarios,
        report=args.report,
        executor=args.executor,
        address=args.address,
        progress=not args.no_progress,
        profile=args.profile,
    )
    return 0


def _list_plugins(registry) -> int:
    for name in registry.names():
        cls = registry.get(name)
        doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        origin = registry.origin(name)
        print(f"{name}: {doc}" + ("" if origin == "built-in" else f"  [{origin}]"))
        params = registry.parameters(name)
        if not params:
            print("    (no parameters)")
        for p in params:
            note = f"  {p.doc}" if p.doc else ""
            print(f"    {p.name} = {p.default!r}{note}")
    return 0


def cmd_strategies(args: argparse.Namespace) -> int:
    from cavsumo.strategies import STRATEGIES

    return _list_plugins(STRATEGIES)


def cmd_controllers(args: argparse.Namespace) -> int:
    import cavsumo.control.analytic  # noqa: F401  (registers)
    from cavsumo.control.base import CONTROLLERS

    return _list_plugins(CONTROLLERS)


def _sizes(text: str) -> tuple[int, ...]:
    """`--sizes 20,25,30`: positive CAV counts."""
    try:
        sizes = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"sizes must be >= 1, got {text!r}")
    return sizes


def cmd_bench(args: argparse.Namespace) -> int:
    for bad, what in (
        (args.exact_budget_s <= 0, f"--exact-budget-s must be > 0, got {args.exact_budget_s:g}"),
        (args.duration <= 0, f"--duration must be > 0, got {args.duration:g}"),
        (args.samples < 1, f"--samples must be >= 1, got {args.samples}"),
        (args.repeat < 1, f"--repeat must be >= 1, got {args.repeat}"),
        (args.count is not None and args.count < 1, f"--count must be >= 1, got {args.count}"),
    ):
        if bad:
            raise ConfigError(f"bench: {what}")
    from cavsumo import bench

    if args.which == "overhead":
        bench.overhead(rate=args.rate, duration_s=args.duration, repeat=args.repeat, out=args.out)
    elif args.which == "network":  # every grid6 junction under DR vs bare SUMO (docs/networks.md)
        bench.network(rate=300.0, duration_s=args.duration, repeat=args.repeat, out=args.out)
    elif args.which == "strategies":
        bench.strategies(
            samples=args.samples,
            seed=args.seed,
            out=args.out,
            plot=args.plot,
            **({"sizes": args.sizes} if args.sizes else {}),
        )
    elif args.which == "optimality":
        bench.optimality(
            count=200 if args.count is None else args.count,
            seed=args.seed,
            out=args.out,
            sizes=args.sizes or (),
            samples=args.samples,
            exact_budget_s=args.exact_budget_s,
        )
    elif args.which == "controllers":
        bench.controllers(rate=args.rate, duration_s=args.duration, repeat=args.repeat, out=args.out)
    else:
        bench.sweep_speedup(
            runs=8 if args.count is None else args.count, duration_s=args.duration, rate=args.rate, out=args.out
        )
    return 0


COMMANDS = {
    "run": cmd_run,
    "network": cmd_network,
    "sweep": cmd_sweep,
    "export": cmd_export,
    "replay": cmd_replay,
    "osm": cmd_osm,
    "report": cmd_report,
    "plot": cmd_plot,
    "reproduce": cmd_reproduce,
    "strategies": cmd_strategies,
    "controllers": cmd_controllers,
    "bench": cmd_bench,
}


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Python warnings from cavsumo (truncated zones, skipped movements, coarse steps) on one line."""
    print(f"cavsumo: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    import signal
    import threading
    import warnings

    warnings.showwarning = _show_warning
    # Ctrl-C always interrupts (exit 130), also when SIGINT came in ignored: a background job of a
    # shell script (`cavsumo run ... &`) starts so, and its SIGINT was lost (docs/reliability.md)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.default_int_handler) if in_main_thread else None
    try:
        parser = _parser()
        args = parser.parse_args(argv)
        if not args.command:
            parser.print_help()
            return EXIT_USAGE
        return COMMANDS[args.command](args)
    except CavsumoError as exc:
        print(f"cavsumo: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", EXIT_USAGE)
    except KeyboardInterrupt:
        if in_main_thread:
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C does not cut this short
        print(
            "cavsumo: interrupted (a run directory written so far is marked partial in its summary.json)",
            file=sys.stderr,
        )
        return 130
    except Exception as exc:  # noqa: BLE001 - SUMO's own errors outside a run's step loop: one line, never a traceback
        if type(exc).__module__.split(".")[0] not in ("libsumo", "traci"):
            raise
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(
            f"cavsumo: error: SUMO failed: {first}",
            file=sys.stderr,
        )
        return 1
    finally:
        if in_main_thread:
            # as the program (argv None), a Ctrl-C from here to the process's end kills it by SIGINT
            # (the shell's 130) instead of going unseen while Python shuts down (exit 0); called
            # in-process (argv given), the caller's handler is put back
            if argv is None:
                for stream in (sys.stdout, sys.stderr):
                    try:
                        stream.flush()  # what was printed is out before a SIGINT could end the process
                    except (OSError, ValueError):
                        pass
            signal.signal(
                signal.SIGINT,
                signal.SIG_DFL if argv is None else previous if previous is not None else signal.default_int_handler,
            )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
