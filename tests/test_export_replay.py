"""sumo-gui export and replay (docs/replay.md): real runs, real SUMO, real files."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from cavsumo.config import DemandConfig, PluginConfig, RunConfig, Scenario
from cavsumo.errors import CavsumoError
from cavsumo.export import CHECK_TOLERANCE_M, export_run, replay
from cavsumo.export.bundle import STATE_COLORS
from cavsumo.pipeline import run_scenario
from cavsumo.strategies import STRATEGIES

pytestmark = pytest.mark.sumo

PARAMS = {"mcts": (("iterations", 8),), "exact": (("budget_ms", 0.0),)}  # no wall-clock budgets
TEXT_SUFFIXES = {".xml", ".json", ".sumocfg"}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One 120 s run at 450 veh/h/lane with FCD per strategy, exported; built lazily."""
    base = tmp_path_factory.mktemp("export")
    made: dict[str, tuple[Path, Path]] = {}

    def get(name: str) -> tuple[Path, Path]:
        if name not in made:
            sc = Scenario(run=RunConfig(duration_s=120.0, fcd=True), demand=DemandConfig(rates_veh_h=(450.0,) * 4))
            sc = sc.replace(strategy=PluginConfig(name, PARAMS.get(name, ())))
            run_dir = run_scenario(sc, out_dir=base / f"run-{name}").out_dir
            cfg = export_run(run_dir, base / f"export-{name}")
            assert cfg.is_file() and cfg.suffix == ".sumocfg"
            made[name] = (run_dir, cfg.parent)
        return made[name]

    return get


@pytest.mark.parametrize("name", STRATEGIES.names())
def test_replay_reproduces_the_run(runs, name):
    run_dir, export_dir = runs(name)
    res = replay(export_dir, check=True)
    assert res.max_deviation_m is not None and res.max_deviation_m <= CHECK_TOLERANCE_M, res
    meta = json.loads((export_dir / "replay.json").read_text())
    assert res.vehicles == len(meta["vehicles"]) > 30
    assert res.steps == meta["frames"] == 1200


def _text_files(folder: Path):
    return [p for p in folder.iterdir() if p.suffix in TEXT_SUFFIXES]


def test_export_is_self_contained(runs, tmp_path):
    run_dir, export_dir = runs("fifo")
    for path in _text_files(export_dir):
        text = path.read_text(encoding="utf-8")
        assert ".." not in text, path.name
        assert str(run_dir) not in text and str(export_dir) not in text, path.name
        # an attribute value or option that is an absolute path
        assert not re.search(r'(value|file)="(/|[A-Za-z]:\\)', text), path.name
    # copied elsewhere, with the run directory gone, it still replays exactly
    moved = tmp_path / "elsewhere" / "replay"
    shutil.copytree(export_dir, moved)
    hidden = run_dir.with_name(run_dir.name + "-hidden")
    run_dir.rename(hidden)
    try:
        res = replay(moved, check=True)
    finally:
        hidden.rename(run_dir)
    assert res.max_deviation_m <= CHECK_TOLERANCE_M


def test_export_contents(runs):
    run_dir, export_dir = runs("fifo")
    cfg = ET.parse(export_dir / "replay.sumocfg").getroot()
    for opt in cfg.iter():
        if opt.tag.endswith(("-file", "-files")):
            for name in opt.get("value").split(","):
                assert (export_dir / name).is_file() and "/" not in name
    options = {o.tag: o.get("value") for o in cfg.find("processing")}
    assert options["step-method.ballistic"] == "true"
    assert options["collision.check-junctions"] == "true" and options["collision.action"] == "warn"

    flows = {f.get("id"): f.get("route") for f in ET.parse(run_dir / "routes.rou.xml").getroot().iter("flow")}
    run_routes = {r.get("id"): r.get("edges") for r in ET.parse(run_dir / "routes.rou.xml").getroot().iter("route")}
    root = ET.parse(export_dir / "vehicles.rou.xml").getroot()
    routes = {r.get("id"): r.get("edges") for r in root.iter("route")}
    vehicles = list(root.iter("vehicle"))
    departs = [float(v.get("depart")) for v in vehicles]
    assert departs == sorted(departs)
    for v in vehicles:
        assert v.get("insertionChecks") == "none"
        assert routes[v.get("route")] == run_routes[flows[v.get("id").rsplit(".", 1)[0]]]

    meta = json.loads((export_dir / "replay.json").read_text())
    assert meta["step_s"] == 0.1 and meta["color_by"] == "state"
    assert ["collision.action", "warn"] in meta["sumo_options"]
    crossed = [v for v in meta["vehicles"].values() if v["t_exit_s"] is not None]
    assert crossed
    for v in crossed:  # free -> controlled from insertion (zone entry), crossing, free again
        colors = [tuple(c) for _, c in v["colors"]]
        assert colors == [STATE_COLORS["controlled"], STATE_COLORS["crossing"], STATE_COLORS["free"]]
        steps = [s for s, _ in v["colors"]]
        assert steps[0] == v["depart_step"] and steps[1] == pytest.approx(v["t_arrive_s"] / 0.1, abs=1)


def test_export_by_delay(runs, tmp_path):
    run_dir, _ = runs("fifo")
    export_dir = export_run(run_dir, tmp_path / "by-delay", color_by="delay").parent
    meta = json.loads((export_dir / "replay.json").read_text())
    assert meta["color_by"] == "delay"
    assert all(len(v["colors"]) == 1 for v in meta["vehicles"].values())
    assert len({tuple(v["colors"][0][1]) for v in meta["vehicles"].values()}) > 1
    with pytest.raises(CavsumoError, match="colour mode"):
        export_run(run_dir, tmp_path / "bad", color_by="speed")


def test_export_refuses_a_non_empty_target(runs, tmp_path):
    run_dir, _ = runs("fifo")
    target = tmp_path / "target"
    target.mkdir()
    (target / "keep.txt").write_text("x")
    with pytest.raises(CavsumoError, match="not empty"):
        export_run(run_dir, target)
    assert (target / "keep.txt").is_file()
    export_run(run_dir, target, overwrite=True)
    assert not (target / "keep.txt").exists() and (target / "replay.json").is_file()


def test_export_of_a_run_without_fcd(runs, tmp_path):
    run_dir, _ = runs("fifo")
    no_fcd = tmp_path / "run"
    shutil.copytree(run_dir, no_fcd, ignore=shutil.ignore_patterns("fcd.xml"))
    with pytest.raises(CavsumoError) as err:
        export_run(no_fcd, tmp_path / "out")
    msg = str(err.value)
    assert "\n" not in msg and "fcd = true" in msg and "--export" in msg
    assert not (tmp_path / "out").exists()


def test_replay_of_a_missing_or_foreign_dir(tmp_path):
    with pytest.raises(CavsumoError, match="does not exist"):
        replay(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CavsumoError, match="not a cavsumo export"):
        replay(tmp_path / "empty")


def test_gui_without_display_is_an_error(runs, monkeypatch, tmp_path):
    _, export_dir = runs("fifo")
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(CavsumoError, match="xvfb-run"):
        replay(export_dir, gui=True)
    with pytest.raises(CavsumoError, match="xvfb-run"):
        replay(export_dir, screenshot=tmp_path / "x.png", at=10.0)


def _busy_time(meta: dict) -> float:
    """A time with the most CAVs crossing the junction (they show orange)."""
    counts: dict[int, int] = {}
    for v in meta["vehicles"].values():
        if v["t_arrive_s"] is not None and v["t_exit_s"] is not None:
            for k in range(int(v["t_arrive_s"] / 0.1) + 1, int(v["t_exit_s"] / 0.1)):
                counts[k] = counts.get(k, 0) + 1
    return max(counts, key=lambda k: (counts[k], -k)) * 0.1


def _gui_run(cmd: list[str], *, env: dict, timeout_s: float = 120.0, tries: int = 2) -> subprocess.CompletedProcess:
    """Run a sumo-gui command in its own process group. sumo-gui 1.28 under Xvfb now and then
    hangs at start-up or close (seen once in ~10 suite runs, never in the replay itself): such
    a try is killed with its whole group and run again; a second hang fails the test."""
    for _attempt in range(tries):
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True
        )
        try:
            out, err = proc.communicate(timeout=timeout_s)
            return subprocess.CompletedProcess(cmd, proc.returncode, out, err)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    raise AssertionError(f"sumo-gui hung {tries} times (more than {timeout_s:g} s each)")


def test_gui_screenshot_under_xvfb(runs, tmp_path):
    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run not installed (Debian: apt-get install xvfb xauth); CI installs it")
    _, export_dir = runs("fifo")
    at = _busy_time(json.loads((export_dir / "replay.json").read_text()))
    png = tmp_path / "shot.png"
    code = textwrap.dedent(f"""
        from pathlib import Path
        from cavsumo.export import replay
        res = replay(Path({str(export_dir)!r}), screenshot=Path({str(png)!r}), at={at!r}, check=True)
        print("deviation", res.max_deviation_m)
    """)
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    proc = _gui_run(["xvfb-run", "-a", sys.executable, "-c", code], env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert png.is_file() and png.stat().st_size > 3_000  # a flat-colour view compresses to ~7 kB
    deviation = float(re.search(r"deviation (\S+)", proc.stdout).group(1))
    assert deviation <= CHECK_TOLERANCE_M  # sumo-gui reproduces the run as well
    from PIL import Image  # matplotlib's dependency

    pixels = Image.open(png).convert("RGB")
    assert pixels.width >= 640 and pixels.height >= 400
    colors = {c for _, c in pixels.getcolors(maxcolors=1 << 20)}

    def shown(rgb):
        return any(sum(abs(a - b) for a, b in zip(c, rgb)) < 30 for c in colors)

    assert shown(STATE_COLORS["controlled"][:3]) and shown(STATE_COLORS["crossing"][:3])
