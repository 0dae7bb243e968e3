"""Check every candidate junction of a network: its control zones, and one short run each.

`junction_zones` gives, for each candidate junction, the control zone of every approach
at a scenario's speeds (what `cavsumo osm junctions` prints): how far the walk upstream
got, whether and why it was truncated, and the length the zone needs (docs/osm.md).

`scan_junctions` runs every candidate with three to five arms in its own
`python -m cavsumo run` process (as sweeps do: libsumo holds one simulation per
process, and a crash takes only its own run down) and turns each run's exit code,
last error line and summary.json into a `ScanRow`: ok, refused (exit 2: the junction
or input is not usable), unsafe (exit 3: SUMO saw collisions) or failed (anything
else). This module starts processes and reads files; it never imports libsumo.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from cavsumo.config import Scenario, load_scenario
from cavsumo.errors import EXIT_UNSAFE, CavsumoError, ConfigError
from cavsumo.errors import EXIT_USAGE as EXIT_REFUSED
from cavsumo.network.osm import Candidate
from cavsumo.network.zones import ZoneRow
from cavsumo.processes import run_cavsumo

SCAN_ARMS = (3, 5)  # the scan runs junctions with this many arms (inclusive)
STATUSES = ("ok", "refused", "unsafe", "failed")
CSV_COLUMNS = (
    "junction",
    "arms",
    "lanes_per_arm",
    "zone_m",
    "status",
    "reason",
    "collisions",
    "safety_interventions",
    "vehicles_crossed",
    "mean_delay_s",
    "vehicles_lost",
    "wall_s",
)


def one_line(text: str) -> str:
    """`text` on one line with single spaces (table cells never hold a line break or a double space)."""
    return " ".join(str(text).split())


# ---------------------------------------------------------------------------
# Zones of every candidate junction (`cavsumo osm junctions`)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class JunctionZones:
    """A candidate junction with the control zone of every approach at a scenario's speeds."""

    candidate: Candidate
    zones: tuple[ZoneRow, ...] = ()
    error: str = ""  # why the junction cannot be modelled (then `zones` is empty)
    conflicts: bool = True  # whether its movements conflict at all (else there is nothing to order)
    v_min: float = 0.0  # the scenario's [vehicle] v_min: a road must allow more than v_min + 0.5 m/s

    @property
    def too_short(self) -> tuple[str, ...]:
        """Approaches whose zone is shorter than the scenario's speeds need."""
        return tuple(z.approach for z in self.zones if not z.ok)

    @property
    def too_slow(self) -> tuple[str, ...]:
        """Approaches whose speed limit leaves no room above v_min (as `cavsumo run` checks)."""
        return tuple(z.approach for z in self.zones if z.v_max < self.v_min + 0.5)

    @property
    def verdict(self) -> str:
        """ok, too short (approaches), too slow (approaches), no conflicts, or error: why it cannot be modelled."""
        if self.error:
            return f"error: {self.error}"
        if not self.conflicts:
            return "no conflicts"
        problems = [
            f"{what} ({', '.join(names)})"
            for what, names in (("too slow", self.too_slow), ("too short", self.too_short))
            if names
        ]
        return "; ".join(problems) or "ok"


def requested_lengths(scenario: Scenario, approaches: Sequence[str]) -> dict[str, float]:
    """The zone length asked for on each approach: network.approach_lengths where it names the
    approach, else network.zone_length_m (as `cavsumo run` asks for them)."""
    given = dict(scenario.network.approach_lengths)
    return {name: given.get(name, scenario.network.zone_length_m) for name in approaches}


def junction_zone(net_path: Path, candidate: Candidate, *, scenario: Scenario, rebuild: bool = True) -> JunctionZones:
    """One junction's zones at `scenario`'s vehicle and zone lengths (`zone_rows`), never raising.

    With `rebuild` the junction is first made signal-free exactly as `cavsumo run` does
    (`osm.signal_free` into a temporary directory): netconvert's rebuilt junction is
    usually larger, so zones come out a few metres shorter than on the network as given,
    and approach names (compass sides) can differ. Without it the network is read as given."""
    if rebuild:
        from cavsumo.network.osm import signal_free

        try:
            with tempfile.TemporaryDirectory(prefix="cavsumo-zones-") as tmp:
                return junction_zone(
                    signal_free(Path(net_path), candidate.junction_id, Path(tmp)),
                    candidate,
                    scenario=scenario,
                    rebuild=False,
                )
        except CavsumoError as exc:
            return JunctionZones(candidate, error=one_line(exc), v_min=scenario.vehicle.v_min)
    from cavsumo.network.reader import load_intersection
    from cavsumo.network.zones import control_zones, zone_rows

    try:
        model = load_intersection(Path(net_path), candidate.junction_id)
        lengths = requested_lengths(scenario, [a.name for a in model.approaches])
        zones = control_zones(Path(net_path), model, lengths, warn=False)
        rows = zone_rows(
            model, zones, scenario.vehicle, road_speeds=scenario.network.road_speeds, step_s=scenario.run.step_s
        )
        conflicts = any(model.conflict_model(scenario.network.conflict_model_name()).uses)
    except CavsumoError as exc:
        return JunctionZones(candidate, error=one_line(exc), v_min=scenario.vehicle.v_min)
    except Exception as exc:  # noqa: BLE001 - one junction sumolib cannot read must not hide the others
        return JunctionZones(candidate, error=one_line(f"{type(exc).__name__}: {exc}"), v_min=scenario.vehicle.v_min)
    return JunctionZones(candidate, tuple(rows), conflicts=conflicts, v_min=scenario.vehicle.v_min)


def junction_zones(
    net_path: Path, candidates: Sequence[Candidate], *, scenario: Scenario, rebuild: bool = True, workers: int = 2
) -> list[JunctionZones]:
    """`junction_zone` of every candidate, in their order (`workers` netconvert rebuilds at a time)."""
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    with ThreadPoolExecutor(max_workers=workers if rebuild else 1) as pool:
        return list(pool.map(lambda c: junction_zone(net_path, c, scenario=scenario, rebuild=rebuild), candidates))


def scan_scenario(
    scenario_file: Path | None,
    *,
    net: Path,
    strategy: str | None = None,
    controller: str | None = None,
    duration_s: float | None = None,
    rate: float | None = None,
    zone_m: float | None = None,
    seed: int | None = None,
) -> Scenario:
    """The scenario every run of a scan gets (without a junction), validated once up front:
    a typo fails here, not in every run."""
    from cavsumo.config import PluginConfig
    from cavsumo.control import CONTROLLERS
    from cavsumo.strategies import STRATEGIES

    sc = load_scenario(scenario_file) if scenario_file is not None else Scenario()
    changes: dict = {}
    if strategy:
        changes["strategy"] = PluginConfig(strategy, sc.strategy.params if strategy == sc.strategy.name else ())
    if controller:
        changes["controller"] = PluginConfig(controller)
    STRATEGIES.get(changes.get("strategy", sc.strategy).name)  # unknown names are a ConfigError listing the known ones
    CONTROLLERS.get(changes.get("controller", sc.controller).name)
    if rate is not None:
        changes["demand"] = dataclasses.replace(sc.demand, rates_veh_h=(rate,) * 4)
    if duration_s is not None or seed is not None:
        changes["run"] = dataclasses.replace(
            sc.run,
            duration_s=sc.run.duration_s if duration_s is None else duration_s,
            seed=sc.run.seed if seed is None else seed,
        )
    changes["network"] = dataclasses.replace(
        sc.network,
        net=str(Path(net).resolve()),
        junction="",
        lonlat=(),
        zone_length_m=sc.network.zone_length_m if zone_m is None else zone_m,
    )
    return sc.replace(**changes)


# ---------------------------------------------------------------------------
# One run per junction (`cavsumo osm scan`)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ScanRow:
    """The outcome of one junction's run."""

    junction: str
    arms: int
    lanes_per_arm: tuple[int, ...]
    zone_m: tuple[tuple[str, float], ...]  # zone used per approach, on the network the run used
    status: str  # ok / refused / unsafe / failed
    reason: str = ""  # the one-line error (refused, failed) or where the collisions were (unsafe)
    collisions: int | None = None
    safety_interventions: int | None = None
    vehicles_crossed: int | None = None
    mean_delay_s: float | None = None
    vehicles_lost: int | None = None
    wall_s: float = 0.0
    run_dir: str = ""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {', '.join(STATUSES)}, got {self.status!r}")

    @property
    def zones_text(self) -> str:
        """e.g. N:250;E:66"""
        return ";".join(f"{name}:{length:.0f}" for name, length in self.zone_m)

    def record(self) -> dict[str, object]:
        """The row as CSV_COLUMNS (None as empty)."""

        def num(v, digits):
            return "" if v is None else round(v, digits)

        return {
            "junction": self.junction,
            "arms": self.arms,
            "lanes_per_arm": ",".join(map(str, self.lanes_per_arm)),
            "zone_m": self.zones_text,
            "status": self.status,
            "reason": self.reason,
            "collisions": num(self.collisions, 0),
            "safety_interventions": num(self.safety_interventions, 0),
            "vehicles_crossed": num(self.vehicles_crossed, 0),
            "mean_delay_s": num(self.mean_delay_s, 3),
            "vehicles_lost": num(self.vehicles_lost, 0),
            "wall_s": round(self.wall_s, 2),
        }


def scannable(candidates: Sequence[Candidate]) -> list[Candidate]:
    """The junctions a scan runs: three to five arms."""
    return [c for c in candidates if SCAN_ARMS[0] <= c.arms <= SCAN_ARMS[1]]


def run_command(
    *,
    net: Path,
    junction: str,
    out_dir: Path,
    strategy: str | None = None,
    controller: str | None = None,
    scenario_file: Path | None = None,
    duration_s: float | None = None,
    rate: float | None = None,
    zone_m: float | None = None,
    seed: int | None = None,
) -> list[str]:
    """The `python -m cavsumo run` command line of one junction's run."""
    cmd = [sys.executable, "-m", "cavsumo", "run", "--net", str(Path(net).resolve()), "--junction", junction]
    for flag, value in (
        ("--scenario", None if scenario_file is None else Path(scenario_file).resolve()),
        ("--strategy", strategy),
        ("--controller", controller),
        ("--duration", duration_s),
        ("--rate", rate),
        ("--zone", zone_m),
        ("--seed", seed),
    ):
        if value is not None and value != "":
            cmd += [flag, f"{value:g}" if isinstance(value, float) else str(value)]
    return [*cmd, "--out", str(out_dir), "--force"]


def run_dir_names(junctions: Sequence[str]) -> dict[str, str]:
    """A directory name `<id>-run` per junction id (characters a path cannot hold replaced, kept unique)."""
    names: dict[str, str] = {}
    taken: set[str] = set()
    for jid in junctions:
        base = re.sub(r"[^A-Za-z0-9._-]", "_", jid).lstrip(".")[:120] or "junction"
        name, n = f"{base}-run", 2
        while name.lower() in taken:
            name, n = f"{base}-{n}-run", n + 1
        taken.add(name.lower())
        names[jid] = name
    return names


def _read_summary(run_dir: Path) -> dict | None:
    try:
        return json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def _error_line(stderr: str, stdout: str, returncode: int) -> str:
    """The run's one-line error: its last `cavsumo: error:` line, else its last line on stderr."""
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("cavsumo: error:")]
    if errors:
        return one_line(errors[-1].removeprefix("cavsumo: error:"))
    lines = lines or [ln.strip() for ln in stdout.splitlines() if ln.strip()]
    if lines:
        return one_line(lines[-1])
    return f"killed by signal {-returncode}" if returncode < 0 else f"exit code {returncode}"


def scan_one(net: Path, candidate: Candidate, *, scenario: Scenario, cmd: list[str], run_dir: Path) -> ScanRow:
    """Run one junction in its own process and classify the outcome; never raises for a bad run.

    The zones reported are those of the network the run used (its run directory's net.xml),
    or, where the run left none (refused), of the same signal-free rebuild."""
    c = candidate
    t0 = time.perf_counter()
    try:
        proc = run_cavsumo(cmd)  # its own process (forked from a preloaded one: cavsumo.processes)
        code, err, out = proc.returncode, proc.stderr or "", proc.stdout or ""
    except OSError as exc:
        code, err, out = -1, f"cannot start {cmd[0]}: {exc}", ""
    wall = time.perf_counter() - t0
    summary = _read_summary(run_dir) or {}
    collisions = summary.get("collisions")
    if code == 0 and summary.get("status") == "complete" and not collisions:
        status, reason = "ok", ""
    elif code == EXIT_UNSAFE or (code == 0 and collisions):
        status, reason = "unsafe", one_line(summary.get("collisions_where") or _error_line(err, out, code))
    elif code == EXIT_REFUSED:
        status, reason = "refused", _error_line(err, out, code)
    else:
        status = "failed"
        if code == 0:
            state = "missing" if not summary else "status " + repr(summary.get("status"))
            reason = f"exit code 0 but summary.json is {state}"
        else:
            reason = _error_line(err, out, code)
    used = run_dir / "net.xml"
    zones = (
        junction_zone(used, c, scenario=scenario, rebuild=False)
        if used.is_file()
        else junction_zone(net, c, scenario=scenario, rebuild=True)
    )
    return ScanRow(
        junction=c.junction_id,
        arms=c.arms,
        lanes_per_arm=c.lanes_per_arm,
        zone_m=tuple((z.approach, z.zone_m) for z in zones.zones),
        status=status,
        reason=reason,
        collisions=collisions,
        safety_interventions=summary.get("safety_interventions"),
        vehicles_crossed=summary.get("vehicles_crossed"),
        mean_delay_s=summary.get("mean_delay_s"),
        vehicles_lost=summary.get("vehicles_lost"),
        wall_s=wall,
        run_dir=str(run_dir) if run_dir.exists() else "",
    )


def write_scan_csv(rows: Sequence[ScanRow], path: Path) -> Path:
    """Write the rows as CSV (CSV_COLUMNS) atomically: a hidden sibling renamed into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    try:
        with tmp.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS)
            writer.writeheader()
            for row in rows:
                writer.writerow(row.record())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def scan_junctions(
    net: Path,
    candidates: Sequence[Candidate],
    *,
    strategy: str | None = None,
    controller: str | None = None,
    scenario_file: Path | None = None,
    duration_s: float | None = None,
    rate: float | None = None,
    zone_m: float | None = None,
    seed: int | None = None,
    workers: int = 2,
    keep: Path | None = None,
    out: Path | None = None,
    progress: bool = True,
    on_row: Callable[[ScanRow], None] | None = None,
) -> list[ScanRow]:
    """Run every junction of `scannable(candidates)` in its own process, `workers` at a time.

    The options are handed to every `cavsumo run` as given, after one check here (`scan_scenario`).
    Run directories go to `keep` (kept) or to a temporary directory deleted afterwards.
    `out` (CSV) is rewritten after every finished run. Rows come back in `candidates`' order."""
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    scenario = scan_scenario(
        scenario_file,
        net=net,
        strategy=strategy,
        controller=controller,
        duration_s=duration_s,
        rate=rate,
        zone_m=zone_m,
        seed=seed,
    )
    targets = scannable(candidates)
    if not targets:
        raise CavsumoError(f"{net} has no junction with {SCAN_ARMS[0]} to {SCAN_ARMS[1]} arms")
    if keep is not None:
        keep = Path(keep)
        if keep.exists() and not keep.is_dir():
            raise CavsumoError(f"--keep {keep} exists and is not a directory")
        keep.mkdir(parents=True, exist_ok=True)
        root = keep
    else:
        root = Path(tempfile.mkdtemp(prefix="cavsumo-scan-"))
    names = run_dir_names([t.junction_id for t in targets])
    done: dict[str, ScanRow] = {}
    bar = None
    try:
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(targets), unit="run", desc="scan", dynamic_ncols=True)
        pool = ThreadPoolExecutor(max_workers=workers)
        try:
            futures = {}
            for t in targets:
                jid = t.junction_id
                run_dir = root / names[jid]
                cmd = run_command(
                    net=net,
                    junction=jid,
                    out_dir=run_dir,
                    strategy=strategy,
                    controller=controller,
                    scenario_file=scenario_file,
                    duration_s=duration_s,
                    rate=rate,
                    zone_m=zone_m,
                    seed=seed,
                )
                futures[pool.submit(scan_one, net, t, scenario=scenario, cmd=cmd, run_dir=run_dir)] = jid
            for fut in as_completed(futures):
                row = fut.result()
                done[futures[fut]] = row
                if out is not None:
                    write_scan_csv([done[t.junction_id] for t in targets if t.junction_id in done], out)
                if bar is not None:
                    bar.update(1)
                    if row.status in ("unsafe", "failed"):
                        bar.write(f"junction {row.junction}: {row.status}: {row.reason}")
                if on_row is not None:
                    on_row(row)
        finally:
            # on Ctrl-C: start nothing new; the running children got the signal too
            pool.shutdown(wait=True, cancel_futures=True)
    finally:
        if bar is not None:
            bar.close()
        if keep is None:
            shutil.rmtree(root, ignore_errors=True)
    rows = [done[t.junction_id] for t in targets]
    if keep is None:
        rows = [dataclasses.replace(r, run_dir="") for r in rows]
    return rows


def counts(rows: Sequence[ScanRow]) -> dict[str, int]:
    """Rows per status, in STATUSES order."""
    return {s: sum(r.status == s for r in rows) for s in STATUSES}


def scan_summary(rows: Sequence[ScanRow]) -> str:
    """e.g. '12 junctions: 8 ok, 4 refused, 0 unsafe, 0 failed'"""
    return f"{len(rows)} junctions: " + ", ".join(f"{n} {s}" for s, n in counts(rows).items())


def format_columns(header: Sequence[str], rows: Sequence[Sequence[str]], *, right: Sequence[str] = ()) -> list[str]:
    """Lines of a table whose columns are as wide as their content, two spaces apart; columns named
    in `right` are right-aligned and the last column is not padded."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]

    def line(cells: Sequence[str]) -> str:
        parts = []
        for i, (cell, w) in enumerate(zip(cells, widths)):
            last = i == len(widths) - 1
            parts.append(cell.rjust(w) if header[i] in right else (cell if last else cell.ljust(w)))
        return "  ".join(parts).rstrip()

    return [line(header), *(line(r) for r in rows)]


def scan_table(rows: Sequence[ScanRow]) -> list[str]:
    """The scan's rows as aligned text lines (the CSV's columns, reason last)."""

    def num(v, spec="d"):
        return "-" if v is None else format(v, spec)

    header = (
        "junction",
        "arms",
        "lanes_per_arm",
        "zone_m",
        "status",
        "collisions",
        "safety_interventions",
        "vehicles_crossed",
        "mean_delay_s",
        "vehicles_lost",
        "wall_s",
        "reason",
    )
    cells = [
        (
            r.junction,
            str(r.arms),
            ",".join(map(str, r.lanes_per_arm)),
            r.zones_text or "-",
            r.status,
            num(r.collisions),
            num(r.safety_interventions),
            num(r.vehicles_crossed),
            num(r.mean_delay_s, ".3f"),
            num(r.vehicles_lost),
            f"{r.wall_s:.1f}",
            r.reason or "-",
        )
        for r in rows
    ]
    right = (
        "arms",
        "collisions",
        "safety_interventions",
        "vehicles_crossed",
        "mean_delay_s",
        "vehicles_lost",
        "wall_s",
    )
    return format_columns(header, cells, right=right)
