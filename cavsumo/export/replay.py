"""Replay an exported run in sumo or sumo-gui, optionally checking it against the record.

No strategy or controller runs here: every step each vehicle gets the speed it had in
the recorded FCD (speed mode 32, ballistic stepping as in the original run), so SUMO
moves it along the same trajectory.

Timing (docs/design.md "Step timing"), with steps indexed by integers: after the (k+1)-th
`simulationStep()` the simulation shows FCD frame k (time k*dt); a `setSpeed` issued
then is the speed of frame k+1. So after reading frame k each vehicle gets its
frame-(k+1) speed and the colour it has in frame k+1. Vehicles first seen in frame
k+1 are inserted in that step at their recorded state and colour (the route file).
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from cavsumo.errors import CavsumoError, SimulationError
from cavsumo.export.bundle import FORMAT, REPLAY_JSON, FcdVehicle, iter_frames, step_index

CHECK_TOLERANCE_M = 0.05  # `cavsumo replay --check` fails above this position deviation
NO_DISPLAY = "no display for sumo-gui: run it under xvfb-run, e.g. `xvfb-run -a cavsumo replay DIR --gui`"
VIEW = "View #0"
WINDOW_SIZE = "1280,960"
ARRIVAL_EPS_M = 0.1  # SUMO's POSITION_EPS: a vehicle this close to its arrival position arrives
ARRIVAL_MARGIN_M = 1e-3
# The recorded speeds are rounded (SUMO writes 2 decimals by default), which alone lets
# positions drift by ~2 cm over a vehicle's trip; a small correction of the speed by the
# along-track error to the recorded position keeps the replay within the rounding of the
# record. A speed offset d applied for one step moves the vehicle by d*dt over the next
# two steps, so this removes about TRACKING_GAIN of the error every step.
TRACKING_GAIN = 0.2
CHECK_PRECISION = 6

_gui_started = False  # libsumo cannot start sumo-gui a second time in one process


@dataclass(frozen=True)
class ReplayResult:
    """What a replay did: the largest position deviation from the record (with `check`),
    the vehicles it inserted, the steps it ran and the screenshot it wrote."""

    max_deviation_m: float | None
    vehicles: int
    steps: int
    screenshot: Path | None


def load_export(export_dir: Path) -> dict:
    """The export's replay.json, after checking that its files are there."""
    export_dir = Path(export_dir)
    if not export_dir.is_dir():
        raise CavsumoError(
            f"export directory {export_dir} does not exist (create it with `cavsumo export RUN_DIR DIR`)"
        )
    meta_path = export_dir / REPLAY_JSON
    if not meta_path.is_file():
        raise CavsumoError(
            f"{export_dir} is not a cavsumo export (no {REPLAY_JSON}): create one with `cavsumo export RUN_DIR DIR`"
        )
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise CavsumoError(f"{meta_path} is not valid JSON ({exc})") from None
    if meta.get("format") != FORMAT:
        raise CavsumoError(f"{meta_path} has export format {meta.get('format')!r}; this cavsumo reads format {FORMAT}")
    for name in meta["files"].values():
        if not (export_dir / name).is_file():
            raise CavsumoError(f"{export_dir} is incomplete: {name} is missing (export the run again)")
    return meta


def _frames_by_step(path: Path, dt: float) -> Iterator[tuple[int, list[FcdVehicle]]]:
    for t, vehicles in iter_frames(path):
        yield step_index(t, dt), vehicles


def _frame_at(frames: Iterator[tuple[int, list[FcdVehicle]]], pending: list, k: int) -> list[FcdVehicle]:
    """Vehicles of frame k from a step-ordered frame stream (`pending` holds a read-ahead)."""
    while True:
        if not pending:
            nxt = next(frames, None)
            if nxt is None:
                return []
            pending.append(nxt)
        step, vehicles = pending[0]
        if step < k:
            pending.pop()
            continue
        if step == k:
            pending.pop()
            return vehicles
        return []  # no frame for this step (e.g. --fcd-output.skip-empty)


def compare_fcd(recorded: Path, replayed: Path, dt: float, *, last_step: int) -> float:
    """Largest x/y distance (m) between the two FCD files over every (step, vehicle) of
    steps 0..last_step; a vehicle present in only one of them counts as infinite."""
    rec, rep = _frames_by_step(recorded, dt), _frames_by_step(replayed, dt)
    rec_pending: list = []
    rep_pending: list = []
    worst = 0.0
    for k in range(last_step + 1):
        a = _frame_at(rec, rec_pending, k)
        b = {v.id: v for v in _frame_at(rep, rep_pending, k)}
        if len(a) != len(b):
            return math.inf
        for v in a:
            w = b.get(v.id)
            if w is None:
                return math.inf
            d = math.hypot(v.x - w.x, v.y - w.y)
            if d > worst:
                worst = d
    return worst


def _hold_before_arrival(V, vid: str, speed: float, dt: float, lane_length: dict[str, float]) -> float:
    """The speed for a vehicle's last recorded frame, lowered if needed so that rounding
    of the recorded speeds cannot make SUMO let it arrive one step early (a vehicle
    arrives once its front is within ARRIVAL_EPS_M of its route's end)."""
    from cavsumo.sim import sumo

    route = V.getRoute(vid)
    if not route or V.getRoadID(vid) != route[-1]:
        return speed
    lane = V.getLaneID(vid)
    if lane not in lane_length:
        lane_length[lane] = sumo.libsumo.lane.getLength(lane)
    limit = lane_length[lane] - ARRIVAL_EPS_M - ARRIVAL_MARGIN_M
    v_now = V.getSpeed(vid)
    # ballistic step: the position advances by (v_now + speed) / 2 * dt
    cap = 2.0 * (limit - V.getLanePosition(vid)) / dt - v_now
    return speed if speed <= cap else max(0.0, cap)


def replay(
    export_dir: Path,
    *,
    gui: bool = False,
    screenshot: Path | None = None,
    at: float | None = None,
    check: bool = False,
    end: float | None = None,
    realtime: float = 1.0,
) -> ReplayResult:
    """Replay an export (see the module doc).

    gui: show it in sumo-gui (needs a display; paced at `realtime` x real time, 0 = as
    fast as possible). screenshot: write a PNG of the view at time `at` (default: half
    way) and stop there unless `end` is given; implies gui, never paced. check: compare
    every recorded (time, vehicle) position with the replay's own FCD. end: stop at this
    simulated time (s)."""
    from cavsumo.sim import sumo

    global _gui_started
    export_dir = Path(export_dir)
    meta = load_export(export_dir)
    if screenshot is not None:
        gui = True
    if gui and not sumo.has_display():
        raise CavsumoError(NO_DISPLAY)
    if gui and _gui_started:
        raise CavsumoError("sumo-gui can be started only once per process (libsumo): replay again in a new process")
    if not (math.isfinite(realtime) and realtime >= 0):
        raise CavsumoError(f"the real-time factor must be >= 0, got {realtime}")
    dt = float(meta["step_s"])
    stop = int(meta["last_step"])
    if end is not None:
        if not math.isfinite(end) or end < 0:
            raise CavsumoError(f"--end must be a time >= 0 s, got {end}")
        stop = min(stop, step_index(end, dt))
    shot_step = None
    if screenshot is not None:
        screenshot = Path(screenshot).resolve()
        if at is None:
            at = stop * dt / 2
        if not math.isfinite(at) or not 0 <= step_index(at, dt) <= stop:
            raise CavsumoError(f"--at {at:g} s is outside the replayed time 0..{stop * dt:g} s")
        # the view exists only after the first step: frame 0 (no vehicle yet) cannot be shot
        shot_step = max(step_index(at, dt), 1)
        if end is None:
            stop = shot_step  # nothing after the screenshot is needed
        screenshot.parent.mkdir(parents=True, exist_ok=True)
        if screenshot.exists():
            screenshot.unlink()
    if gui:
        stop = max(stop, 1)  # closing sumo-gui right after its first step kills the process
    pace = dt / realtime if gui and screenshot is None and realtime > 0 else 0.0
    files = meta["files"]
    cfg = export_dir / files["sumocfg"]

    # colour changes: a change that shows in frame s is applied after reading frame s-1
    color_changes: dict[int, list[tuple[str, tuple[int, ...]]]] = defaultdict(list)
    if gui:
        for vid, v in meta["vehicles"].items():
            for s, c in v["colors"][1:]:
                color_changes[s - 1].append((vid, tuple(c)))
    # vehicles that left the network during the recording, by their last recorded frame
    last_frame: dict[int, set[str]] = defaultdict(set)
    for vid, v in meta["vehicles"].items():
        if v["last_step"] < int(meta["last_step"]):
            last_frame[v["last_step"]].add(vid)
    lane_length: dict[str, float] = {}

    with tempfile.TemporaryDirectory(prefix="cavsumo-replay-") as tmp:
        tmpdir = Path(tmp)
        # end one step after the last one run: sumo-gui must not reach its end on its own
        # while libsumo still holds it (a very short replay then hung or exited)
        args = [
            sumo.binary("sumo-gui" if gui else "sumo"),
            "-c",
            str(cfg),
            "--end",
            f"{(stop + 2) * dt:g}",
            "--log",
            str(tmpdir / "sumo.log"),
        ]
        if check:
            # more digits than the record: the deviation is then the replay's, not SUMO's rounding
            args += ["--fcd-output", str(tmpdir / "fcd.xml"), "--precision", str(CHECK_PRECISION)]
        if not gui:
            args += ["--no-warnings", "true"]  # the original run's log has them (collisions etc.)
        else:
            # a sumo-gui delay of ~50 ms or more makes libsumo's close() hang (1.28): pace here
            args += [
                "--start",
                "--quit-on-end",
                "--delay",
                "0",
                "--window-size",
                WINDOW_SIZE,
                "-g",
                str(export_dir / files["gui_settings"]),
            ]
        try:
            if gui:
                _gui_started = True
            sumo.libsumo.start(args)
        except sumo.TraCIException as exc:
            raise SimulationError(f"SUMO could not load {cfg}: {exc}") from None
        V = sumo.vehicle
        set_speed, set_color, get_position = V.setSpeed, V.setColor, V.getPosition
        frames = _frames_by_step(export_dir / files["fcd"], dt)
        pending: list = []
        current = {v.id: v for v in _frame_at(frames, pending, 0)}  # recorded frame k
        seen: set[str] = set()
        steps = 0
        wall0 = time.perf_counter()
        try:
            for k in range(stop + 1):
                sumo.step()  # the simulation now shows frame k
                steps += 1
                present = set(V.getIDList())
                for vid in present - seen:
                    V.setSpeedMode(vid, sumo.SPEED_MODE_CONTROLLED)
                    seen.add(vid)
                if k == stop:
                    break
                for vid in last_frame.get(k, ()):
                    if vid in present:  # the record drops it in frame k+1: it left the network
                        V.remove(vid, sumo.libsumo.constants.REMOVE_ARRIVED)
                        present.discard(vid)
                leaving = last_frame.get(k + 1, ())
                nxt = _frame_at(frames, pending, k + 1)
                for v in nxt:
                    if v.id not in present:
                        continue  # inserted in the next step at its recorded state
                    speed = v.speed
                    r = current.get(v.id)
                    if r is not None:  # along-track error to the recorded position of frame k
                        x, y = get_position(v.id)
                        a = math.radians(r.angle)
                        e = (r.x - x) * math.sin(a) + (r.y - y) * math.cos(a)
                        speed = max(0.0, speed + TRACKING_GAIN * e / dt)
                    if v.id in leaving:
                        speed = _hold_before_arrival(V, v.id, speed, dt, lane_length)
                    set_speed(v.id, speed)
                current = {v.id: v for v in nxt}
                for vid, c in color_changes.get(k, ()):
                    if vid in present:
                        set_color(vid, c)
                if k + 1 == shot_step:
                    # taken when the view is next drawn, i.e. after the next step: frame k+1
                    sumo.libsumo.gui.screenshot(VIEW, str(screenshot))
                if pace:
                    lag = wall0 + (k + 1) * pace - time.perf_counter()
                    if lag > 0:
                        time.sleep(lag)
        except sumo.TraCIException as exc:
            raise SimulationError(f"SUMO failed during the replay: {exc}") from None
        finally:
            sumo.close()
        deviation = None
        if check:
            deviation = compare_fcd(export_dir / files["fcd"], tmpdir / "fcd.xml", dt, last_step=stop)
    shot = None
    if screenshot is not None:
        if not screenshot.is_file() or screenshot.stat().st_size == 0:
            raise SimulationError(f"sumo-gui did not write the screenshot {screenshot}")
        shot = screenshot
    return ReplayResult(deviation, len(seen), steps, shot)
