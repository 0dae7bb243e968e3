"""Scenario sweeps: a grid of runs, each in its own process, locally or on a Dask cluster.

A sweep file is a scenario file with a `[sweep]` table:

    [sweep]
    seeds = [1, 2, 3, 4, 5]
    [sweep.grid]                      # every combination of these values
    strategy = ["fifo", "dr"]
    "demand.rate" = [90, 270, 450]    # one rate on every approach
    "strategy.alpha" = [0.0, 0.01]    # a strategy parameter

Keys: `strategy`, `controller`, `strategy.<param>`, `controller.<param>`,
`<section>.<field>` (run, network, demand, vehicle, headway), and `demand.rate`. A key
naming several, `"vehicle.entry_speed,vehicle.crossing_speed" = [12.0, 15.0]`, sets all
of them to each value together (tied keys).
`[[sweep.cases]]` tables add explicit combinations instead of (or besides) a grid.

Each run is identified by a hash of its fully resolved scenario and written to
`DIR/runs/<id>/` by a separate `python -m cavsumo run` process (libsumo holds one
simulation per process, and a crash takes only its own run down). `DIR/results.csv`
has one row per run: its status (and error), every swept parameter as a column, and
the summary fields. Re-running the same command skips the runs already complete, so
an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import os
import shutil
import sys
import tomllib
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from cavsumo.config import Scenario, dump_scenario, overrides, resolve_net, scenario_from_dict
from cavsumo.errors import EXIT_UNSAFE, ConfigError
from cavsumo.processes import run_cavsumo

# summary fields that measure the machine, not the simulation (differ between reruns)
TIMING_COLUMNS = ("wall_s", "loop_wall_s", "sumo_wall_s", "decision_ms_mean", "decision_ms_max", "kernel_warmup_s")


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its id, resolved scenario and the swept values that made it."""

    run_id: str
    scenario: Scenario
    values: tuple[tuple[str, Any], ...]


def run_id(scenario: Scenario) -> str:
    """A stable id from the resolved scenario: the same run always gets the same id."""
    return hashlib.sha1(dump_scenario(scenario).encode()).hexdigest()[:12]


def _read_toml(path: Path, what: str) -> dict[str, Any]:
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what} ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML ({exc})") from None


@dataclass(frozen=True)
class Profile:
    """A named set of scenario settings laid under every sweep of a study (e.g. the paper
    profile, scenarios/paper/profile.toml): a sweep file's own values and its grid win.
    `delay` says which delay the paper's tables are compared with ("stop_line" or "exit")."""

    name: str
    settings: tuple[tuple[str, Any], ...] = ()  # section -> table, as parsed
    delay: str = "stop_line"
    why: str = ""
    path: str = ""

    def under(self, data: dict[str, Any]) -> dict[str, Any]:
        """The sweep file's data with this profile's settings underneath."""
        merged = dict(data)
        for section, table in self.settings:
            own = data.get(section, {})
            merged[section] = {**table, **own} if isinstance(own, dict) and isinstance(table, dict) else own
        return merged


DEFAULT_PROFILE = Profile(
    "default", why="the written definition: arrival at the conflict zone (the stop line) minus sigma"
)


def load_profile(path: Path) -> Profile:
    """Read a profile file: scenario sections plus a `[profile]` table (name, delay, why)."""
    data = _read_toml(path, "profile")
    meta = data.pop("profile", {})
    if not isinstance(meta, dict):
        raise ConfigError(f"{path}: [profile] must be a table")
    unknown = set(meta) - {"name", "delay", "why", "description"}
    if unknown:
        raise ConfigError(f"{path}: profile.{sorted(unknown)[0]}: unknown key (known: name, delay, why, description)")
    delay = meta.get("delay", "stop_line")
    if delay not in ("stop_line", "exit"):
        raise ConfigError(f"{path}: profile.delay must be 'stop_line' or 'exit', got {delay!r}")
    try:
        scenario_from_dict(data)  # every setting must be a valid scenario value on its own
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return Profile(
        str(meta.get("name", Path(path).stem)), tuple(sorted(data.items())), delay, str(meta.get("why", "")), str(path)
    )


def load_sweep(
    path: Path, *, seeds: Iterable[int] | None = None, duration_s: float | None = None, profile: Profile | None = None
) -> list[SweepRun]:
    """Expand a sweep file into its runs (every combination × every seed), validated;
    `profile` settings lie under the file's own."""
    from cavsumo.pipeline import resolve

    path = Path(path)
    data = _read_toml(path, "sweep")
    resolve_net(data, path.parent)
    spec = data.pop("sweep", None)
    if profile is not None:
        data = profile.under(data)
    if not isinstance(spec, dict):
        raise ConfigError(f"{path}: a sweep file needs a [sweep] table")
    try:
        base = scenario_from_dict(data)
        unknown = set(spec) - {"seeds", "grid", "cases", "description"}
        if unknown:
            raise ConfigError(f"sweep: unknown key {sorted(unknown)[0]!r} (known: seeds, grid, cases, description)")
        seed_list = list(seeds) if seeds is not None else spec.get("seeds", [base.run.seed])
        if not seed_list or not all(isinstance(s, int) and not isinstance(s, bool) for s in seed_list):
            raise ConfigError(f"sweep.seeds: must be a non-empty list of integers, got {seed_list!r}")
        grid = spec.get("grid", {})
        cases = spec.get("cases", [])
        if not isinstance(grid, dict) or not isinstance(cases, list):
            raise ConfigError("sweep.grid must be a table and sweep.cases a list of tables")
        for key, values in grid.items():
            if not isinstance(values, list) or not values:
                raise ConfigError(f"sweep.grid.{key}: must be a non-empty list of values")
        combos: list[dict[str, Any]] = []
        if grid:
            keys = list(grid)
            combos += [dict(zip(keys, vals)) for vals in itertools.product(*(grid[k] for k in keys))]
        for case in cases:
            if not isinstance(case, dict):
                raise ConfigError("sweep.cases: each case must be a table")
            combos.append(dict(case))
        if not combos:
            combos = [{}]
        runs: list[SweepRun] = []
        for combo in combos:
            for seed in seed_list:
                # "a,b" = [..]: both keys take each value (tied)
                items = [(part.strip(), value) for key, value in combo.items() for part in key.split(",")]
                sc = overrides(base, items, where="sweep")
                run = dataclasses.replace(
                    sc.run, seed=seed, duration_s=duration_s if duration_s is not None else sc.run.duration_s
                )
                sc = resolve(Scenario(**{**{f.name: getattr(sc, f.name) for f in dataclasses.fields(sc)}, "run": run}))
                values = tuple(sorted({**{k: _label(v) for k, v in combo.items()}, "seed": seed}.items()))
                runs.append(SweepRun(run_id(sc), sc, values))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{path}: the sweep lists the same run twice")
    return runs


def _label(value: Any) -> Any:
    return ",".join(f"{v:g}" for v in value) if isinstance(value, list) else value


FINISHED = ("complete", "unsafe")  # a run that simulated to the end; "unsafe" = SUMO saw collisions


def _complete(run_dir: Path) -> dict | None:
    path = run_dir / "summary.json"
    if not path.exists():
        return None
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    if summary.get("status") not in FINISHED:
        return None
    # results.csv holds one number or text per column: a network run's per-junction table stays
    # in its summary.json
    return {k: v for k, v in summary.items() if not isinstance(v, (list, dict))}


def run_one(config_path: str, run_dir: str) -> dict:
    """Run one sweep member as its own `python -m cavsumo run` process (forked from one that has
    the run pipeline imported: cavsumo.processes); never raises."""
    cmd = [sys.executable, "-m", "cavsumo", "run", "--scenario", config_path, "--out", run_dir, "--force"]
    proc = run_cavsumo(cmd)
    summary = _complete(Path(run_dir))
    if proc.returncode in (0, EXIT_UNSAFE) and summary is not None:
        return summary  # an unsafe run finished: it is kept (and flagged), not rerun
    lines = [ln.strip() for ln in (proc.stderr or proc.stdout or "").splitlines() if ln.strip()]
    return {"status": "failed", "error": lines[-1] if lines else f"exit code {proc.returncode}"}


def _write_results(out_dir: Path, runs: list[SweepRun], outcome: dict[str, dict]) -> pd.DataFrame:
    rows = []
    for r in runs:
        if r.run_id not in outcome:
            continue
        s = outcome[r.run_id]
        rows.append(
            {
                "run_id": r.run_id,
                "status": s.get("status"),
                "error": s.get("error", ""),
                **dict(r.values),
                **{k: v for k, v in s.items() if k not in ("status", "error", "seed")},
            }
        )
    df = pd.DataFrame(rows)
    tmp = out_dir / ".results.csv.tmp"
    df.to_csv(tmp, index=False)
    os.replace(tmp, out_dir / "results.csv")
    _write_index(out_dir, runs, outcome)
    return df


def _write_index(out_dir: Path, runs: list[SweepRun], outcome: dict[str, dict]) -> None:
    """runs/index.csv: every run of the sweep (done or not) with its folder and swept values,
    so a run folder is found by its parameters (the folder names are hashes)."""
    index = pd.DataFrame(
        [
            {
                "run_id": r.run_id,
                "folder": f"runs/{r.run_id}",
                **dict(r.values),
                "status": outcome.get(r.run_id, {}).get("status", "pending"),
            }
            for r in runs
        ],
        columns=None if runs else ["run_id", "folder", "status"],
    )
    tmp = out_dir / ".index.csv.tmp"
    index.to_csv(tmp, index=False)
    os.replace(tmp, out_dir / "runs" / "index.csv")


def run_sweep(
    runs: list[SweepRun],
    *,
    out_dir: Path,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
    progress: bool = True,
    on_result: Callable[[SweepRun, dict], None] | None = None,
) -> pd.DataFrame:
    """Run every member not yet complete in `out_dir`; returns (and writes) results.csv.
    One sweep at a time per directory: a second one would delete the first's runs in progress."""
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    if executor not in ("local", "dask"):
        raise ConfigError(f"--executor must be 'local' or 'dask', got {executor!r}")
    out_dir = Path(out_dir)
    (out_dir / "runs").mkdir(parents=True, exist_ok=True)
    with _exclusive(out_dir):
        return _run_sweep(
            runs,
            out_dir=out_dir,
            workers=workers,
            executor=executor,
            address=address,
            progress=progress,
            on_result=on_result,
        )


@contextlib.contextmanager
def _exclusive(out_dir: Path):
    """Hold `out_dir/.sweep.lock` (an OS lock, released when the process ends, even killed)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    with open(out_dir / ".sweep.lock", "a+", encoding="utf-8") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            owner = fh.read().strip() or "?"
            raise ConfigError(
                f"{out_dir}: another sweep (pid {owner}) is running into this directory; "
                "wait for it or use another --out"
            ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _run_sweep(
    runs: list[SweepRun],
    *,
    out_dir: Path,
    workers: int,
    executor: str,
    address: str | None,
    progress: bool,
    on_result: Callable[[SweepRun, dict], None] | None,
) -> pd.DataFrame:
    (out_dir / "scenarios").mkdir(exist_ok=True)
    for stale in (out_dir / "runs").glob(".*.partial-*"):  # left by a killed run
        shutil.rmtree(stale, ignore_errors=True)
    outcome: dict[str, dict] = {}
    todo: list[SweepRun] = []
    for r in runs:
        done = _complete(out_dir / "runs" / r.run_id)
        if done is not None:
            outcome[r.run_id] = done
        else:
            todo.append(r)
            (out_dir / "scenarios" / f"{r.run_id}.toml").write_text(dump_scenario(r.scenario), encoding="utf-8")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(runs), initial=len(runs) - len(todo), unit="run", desc="sweep", dynamic_ncols=True)
    args = {r.run_id: (str(out_dir / "scenarios" / f"{r.run_id}.toml"), str(out_dir / "runs" / r.run_id)) for r in todo}
    by_id = {r.run_id: r for r in todo}
    _write_index(out_dir, runs, outcome)  # findable from the start, statuses filled in as runs finish

    def record(rid: str, summary: dict) -> None:
        outcome[rid] = summary
        _write_results(out_dir, runs, outcome)
        if bar is not None:
            bar.update(1)
            if summary.get("status") == "unsafe":
                bar.write(
                    f"run {rid} UNSAFE: {summary.get('collisions')} collision(s): {summary.get('collisions_where', '')}"
                )
            elif summary.get("status") != "complete":
                bar.write(f"run {rid} failed: {summary.get('error')}")
        if on_result is not None:
            on_result(by_id[rid], summary)

    try:
        if executor == "local":
            pool = ThreadPoolExecutor(max_workers=workers)
            try:
                futures = {pool.submit(run_one, *args[rid]): rid for rid in args}
                for fut in as_completed(futures):
                    record(futures[fut], fut.result())
            finally:
                # on Ctrl-C: start nothing new; the running children got the signal too
                pool.shutdown(wait=True, cancel_futures=True)
        else:
            _run_dask(args, workers=workers, address=address, record=record)
    finally:
        if bar is not None:
            bar.close()
    return _write_results(out_dir, runs, outcome)


def _run_dask(
    args: dict[str, tuple[str, str]], *, workers: int, address: str | None, record: Callable[[str, dict], None]
) -> None:
    """Submit every run to a Dask scheduler (an existing one, or a LocalCluster)."""
    from distributed import Client, LocalCluster
    from distributed import as_completed as dask_completed

    cluster = None
    if address:
        client = Client(address)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        futures = {client.submit(run_one, *args[rid], key=f"cavsumo-{rid}", pure=False): rid for rid in args}
        for fut in dask_completed(list(futures)):
            try:
                summary = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker fails one run, not the sweep
                summary = {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
            record(futures[fut], summary)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
