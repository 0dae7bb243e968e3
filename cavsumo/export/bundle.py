"""Export a run directory as a self-contained sumo-gui replay folder (docs/replay.md).

SUMO has no file format for per-vehicle speed schedules, so the folder holds what a
small driver (`cavsumo.export.replay`) needs to reproduce the run exactly: one
`<vehicle insertionChecks="none">` per vehicle at its first recorded FCD state, the
recorded trajectories (fcd.xml), the SUMO options of the original run, and each
vehicle's colour schedule. Every file refers to the others by bare file name only.

Timing (docs/design.md "Step timing"): FCD frame k has time k*dt and is the state read after the
(k+1)-th `simulationStep()`; a vehicle that first appears in frame k was inserted in
that step, so `depart = k*dt` with the frame's lane, position and speed reproduces it.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from cavsumo.errors import CavsumoError

FORMAT = 1
REPLAY_JSON = "replay.json"
SUMOCFG = "replay.sumocfg"
NET = "net.net.xml"
VTYPES = "vtypes.add.xml"
ROUTES = "vehicles.rou.xml"
FCD = "fcd.xml"
GUI_SETTINGS = "gui-settings.xml"

COLOR_MODES = ("state", "delay")
# RGBA; free = outside the control zone (after the junction), controlled = zone entry to
# stop-line arrival, crossing = stop-line arrival to junction exit
STATE_COLORS: dict[str, tuple[int, int, int, int]] = {
    "free": (200, 200, 200, 255),
    "controlled": (30, 144, 255, 255),
    "crossing": (255, 140, 0, 255),
}
NO_DELAY_COLOR = (200, 200, 200, 255)  # a CAV that never reached the stop line
DELAY_SCALE_S = 10.0  # delay colour: green at 0 s, yellow at half, red at and above this
VIEW_HALF_WIDTH_M = 160.0  # the view shows this far up and down from the junction (about ±260 m across)

# options of the original run carried into the replay (its physics must match), taken
# from the configuration SUMO writes at the top of fcd.xml
_CARRIED_GROUPS = ("processing",)
_DEFAULT_OPTIONS = (
    ("step-method.ballistic", "true"),
    ("collision.check-junctions", "true"),
    ("collision.action", "warn"),
    ("time-to-teleport", "-1"),
)


@dataclass(frozen=True)
class FcdVehicle:
    """One vehicle in one FCD frame."""

    id: str
    x: float
    y: float
    speed: float
    lane: str
    pos: float
    type: str
    angle: float = 0.0  # degrees, 0 = north, clockwise (SUMO's convention)


def iter_frames(path: Path) -> Iterator[tuple[float, list[FcdVehicle]]]:
    """Stream the `<timestep>` frames of an FCD file: (time, vehicles), constant memory."""
    try:
        context = ET.iterparse(str(path), events=("start", "end"))
        root = None
        for event, elem in context:
            if event == "start":
                if root is None:
                    root = elem
                continue
            if elem.tag != "timestep":
                continue
            vehicles = [
                FcdVehicle(
                    v.get("id", ""),
                    float(v.get("x", "nan")),
                    float(v.get("y", "nan")),
                    float(v.get("speed", "nan")),
                    v.get("lane", ""),
                    float(v.get("pos", "nan")),
                    v.get("type", ""),
                    float(v.get("angle", "0")),
                )
                for v in elem.iter("vehicle")
            ]
            yield float(elem.get("time", "nan")), vehicles
            root.clear()  # frames are direct children of the root: drop what was read
    except ET.ParseError as exc:
        raise CavsumoError(f"{path} is not a readable FCD file ({exc})") from None


def step_index(t: float, dt: float) -> int:
    return int(round(t / dt))


def _header_configuration(path: Path) -> ET.Element | None:
    """The `<...Configuration>` SUMO writes in the comment at the top of its outputs."""
    with open(path, encoding="utf-8", errors="replace") as f:
        head = f.read(65536)
    m = re.search(r"<!--(.*?)-->", head, re.S)
    if not m:
        return None
    c = re.search(r"<(\w*[Cc]onfiguration)\b.*?</\1>", m.group(1), re.S)
    if not c:
        return None
    try:
        return ET.fromstring(c.group(0))
    except ET.ParseError:
        return None


def _copy_without_header_comment(src: Path, dst: Path) -> None:
    """Copy a SUMO XML file, dropping the comment before the root element (it names the
    absolute paths of the original run)."""
    with open(src, encoding="utf-8") as fin, open(dst, "w", encoding="utf-8") as fout:
        in_comment = False
        for line in fin:
            stripped = line.lstrip()
            if in_comment:
                if "-->" in line:
                    in_comment = False
                continue
            if stripped.startswith("<!--"):
                in_comment = "-->" not in line
                continue
            if stripped.startswith("<") and not stripped.startswith("<?"):
                fout.write(line)
                break
            if stripped.startswith("<?"):
                fout.write(line)
        shutil.copyfileobj(fin, fout, 1 << 20)


def _run_options(fcd: Path, run_config: dict) -> tuple[list[tuple[str, str]], float, str]:
    """SUMO options of the original run that the replay must share, its step length and
    where they came from ("fcd-header" or "defaults")."""
    conf = _header_configuration(fcd)
    step = float(run_config.get("step_s", 0.1))
    if conf is None:
        return list(_DEFAULT_OPTIONS), step, "defaults"
    options: list[tuple[str, str]] = []
    for group in conf:
        for opt in group:
            value = opt.get("value")
            if value is None:
                continue
            if group.tag == "time" and opt.tag == "step-length":
                step = float(value)
            if group.tag in _CARRIED_GROUPS and "/" not in value and "\\" not in value:
                options.append((opt.tag, value))
    return options, step, "fcd-header"


def _read_toml(path: Path) -> dict:
    if not path.is_file():
        return {}
    import tomllib

    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError:
        return {}


def _route_table(routes: Path) -> tuple[list[ET.Element], dict[str, str], dict[str, str]]:
    """vTypes, route id -> edges, and flow/vehicle id -> route id of the run's route file."""
    if not routes.is_file():
        raise CavsumoError(f"{routes.parent} has no routes.rou.xml: is it a cavsumo run directory?")
    root = ET.parse(routes).getroot()
    vtypes = [e for e in root if e.tag == "vType"]
    edges = {e.get("id", ""): e.get("edges", "") for e in root if e.tag == "route"}
    owner: dict[str, str] = {}
    for e in root:
        if e.tag in ("flow", "vehicle"):
            inner = e.find("route")
            if inner is not None:
                rid = f"{e.get('id')}__route"
                edges[rid] = inner.get("edges", "")
            else:
                rid = e.get("route", "")
            owner[e.get("id", "")] = rid
    return vtypes, edges, owner


def _route_of(vid: str, owner: dict[str, str]) -> str | None:
    if vid in owner:
        return owner[vid]
    prefix = vid.rsplit(".", 1)[0]  # flow "N_left_2" makes vehicles "N_left_2.0", "N_left_2.1", ...
    return owner.get(prefix)


def _float(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def _vehicle_table(path: Path) -> dict[str, dict[str, float]]:
    if not path.is_file():
        return {}
    with open(path, newline="", encoding="utf-8") as f:
        return {
            row["vehicle_id"]: {k: _float(row.get(k)) for k in ("t_enter_zone_s", "t_arrive_s", "t_exit_s", "delay_s")}
            for row in csv.DictReader(f)
        }


def _delay_color(delay: float) -> tuple[int, int, int, int]:
    if not math.isfinite(delay):
        return NO_DELAY_COLOR
    f = min(max(delay / DELAY_SCALE_S, 0.0), 1.0)
    green, yellow, red = (0, 200, 0), (255, 220, 0), (230, 0, 0)
    a, b, w = (green, yellow, f * 2) if f <= 0.5 else (yellow, red, f * 2 - 1)
    return tuple(int(round(a[i] + (b[i] - a[i]) * w)) for i in range(3)) + (255,)  # type: ignore[return-value]


def _color_schedule(times: dict[str, float] | None, first_step: int, dt: float, color_by: str) -> list[list]:
    """[[step, [r, g, b, a]], ...]: the colour a vehicle has from FCD frame `step` on."""
    if color_by == "delay":
        return [[first_step, list(_delay_color(times["delay_s"] if times else math.nan))]]
    if not times:
        return [[first_step, list(STATE_COLORS["free"])]]
    events = [(times["t_enter_zone_s"], "controlled"), (times["t_arrive_s"], "crossing"), (times["t_exit_s"], "free")]
    schedule = [[first_step, list(STATE_COLORS["free"])]]
    for t, state in events:
        if not math.isfinite(t):
            break
        # the first frame at or after the event (arrival and exit are interpolated in a step)
        k = max(first_step, int(math.ceil(t / dt - 1e-6)))
        color = list(STATE_COLORS[state])
        if schedule[-1][0] == k:
            schedule[-1][1] = color
        else:
            schedule.append([k, color])
    return schedule


def _junction_center(net: Path, junction_id: str | None = None) -> tuple[float, float]:
    """Centre of the controlled junction: `junction_id` if the net has it, else the
    right-before-left (then any non-dead-end) junction with most incoming lanes."""
    best, center = (-1, -1), (0.0, 0.0)
    for _, elem in ET.iterparse(str(net), events=("end",)):
        if elem.tag == "junction" and elem.get("type") not in ("internal", "dead_end"):
            xy = (float(elem.get("x", 0.0)), float(elem.get("y", 0.0)))
            if junction_id is not None and elem.get("id") == junction_id:
                return xy
            rank = (int(elem.get("type") == "right_before_left"), len(elem.get("incLanes", "").split()))
            if rank > best:
                best, center = rank, xy
        if elem.tag in ("edge", "junction", "connection"):
            elem.clear()
    return center


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def _write_xml(root: ET.Element, path: Path) -> None:
    ET.indent(root, space="    ")
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)


def gui_settings(center: tuple[float, float], zoom: float) -> ET.Element:
    """`<viewsettings>`: vehicles drawn in their own colour (set by the replay driver with
    setColor), a 50 m grid, and a view on the junction."""
    root = ET.Element("viewsettings")
    scheme = ET.SubElement(root, "scheme", name="cavsumo replay")
    ET.SubElement(scheme, "opengl", antialiase="1", dither="0")
    ET.SubElement(
        scheme, "background", backgroundColor="0.93,0.93,0.89", showGrid="1", gridXSize="50.00", gridYSize="50.00"
    )
    # vehicleMode 0: "given vehicle/type/route color"; quality 1: filled boxes, so the
    # whole vehicle shows its state colour; exaggerated to stay visible when zoomed out
    ET.SubElement(
        scheme,
        "vehicles",
        vehicleMode="0",
        vehicleQuality="1",
        vehicle_exaggeration="2.00",
        vehicle_minSize="1.00",
        showBlinker="0",
    )
    ET.SubElement(scheme, "legend", showSizeLegend="1")
    ET.SubElement(root, "viewport", x=_fmt(center[0]), y=_fmt(center[1]), zoom=_fmt(zoom))
    # 0: libsumo's close() hangs after a sumo-gui delay of ~50 ms or more (SUMO 1.28);
    # `cavsumo replay --gui` paces the replay itself
    ET.SubElement(root, "delay", value="0")
    return root


def _net_zoom(net: Path, center: tuple[float, float]) -> float:
    """sumo-gui zoom that shows about ±VIEW_HALF_WIDTH_M around `center` (100 = whole net)."""
    for _, elem in ET.iterparse(str(net), events=("end",)):
        if elem.tag == "location":
            b = [float(v) for v in elem.get("convBoundary", "0,0,0,0").split(",")]
            size = max(b[2] - b[0], b[3] - b[1])
            return max(100.0, 100.0 * size / (2 * VIEW_HALF_WIDTH_M))
    return 100.0


def _dump_meta(meta: dict) -> str:
    """replay.json: one line per top-level key and per vehicle (small, still readable)."""

    def line(key: str, value: object, indent: str) -> str:
        return f"{indent}{json.dumps(key)}: {json.dumps(value, allow_nan=False, separators=(', ', ': '))}"

    head = [line(k, v, " ") for k, v in meta.items() if k != "vehicles"]
    rows = [line(vid, v, "  ") for vid, v in meta["vehicles"].items()]
    return "{\n" + ",\n".join(head) + ',\n "vehicles": {\n' + ",\n".join(rows) + "\n }\n}\n"


def export_run(run_dir: Path, out_dir: Path, *, color_by: str = "state", overwrite: bool = False) -> Path:
    """Write a self-contained replay folder for `run_dir` to `out_dir`; return its .sumocfg."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    if color_by not in COLOR_MODES:
        raise CavsumoError(f"unknown colour mode {color_by!r}: use one of {', '.join(COLOR_MODES)}")
    if not run_dir.is_dir():
        raise CavsumoError(f"run directory {run_dir} does not exist")
    fcd = run_dir / "fcd.xml"
    if not fcd.is_file():
        raise CavsumoError(
            f"{run_dir} has no fcd.xml: rerun it with `[run] fcd = true` in the scenario or `cavsumo run --export DIR`"
        )
    net = run_dir / "net.xml"
    if not net.is_file():
        raise CavsumoError(f"{run_dir} has no net.xml: is it a cavsumo run directory?")
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        if not overwrite:
            raise CavsumoError(f"export directory {out_dir} exists and is not empty (use --force to replace it)")
    if out_dir.resolve() == run_dir.resolve():
        raise CavsumoError("the export directory must differ from the run directory")

    config = _read_toml(run_dir / "config.toml")
    summary = {}
    if (run_dir / "summary.json").is_file():
        try:
            summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            summary = {}
    options, dt, options_source = _run_options(fcd, config.get("run", {}))
    vtypes, route_edges, owner = _route_table(run_dir / "routes.rou.xml")
    times = _vehicle_table(run_dir / "vehicles.csv")

    # first recorded state of every vehicle, in order of appearance
    first: dict[str, tuple[int, FcdVehicle]] = {}
    last_seen: dict[str, int] = {}
    n_frames = 0
    last_step = -1
    for t, vehicles in iter_frames(fcd):
        k = step_index(t, dt)
        n_frames += 1
        last_step = k
        for v in vehicles:
            last_seen[v.id] = k
            if v.id not in first:
                first[v.id] = (k, v)
    if n_frames == 0:
        raise CavsumoError(f"{fcd} holds no time steps")

    staging = out_dir.parent / f".{out_dir.name}.partial"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    try:
        _copy_without_header_comment(net, staging / NET)
        _copy_without_header_comment(fcd, staging / FCD)

        add = ET.Element("additional")
        for vt in vtypes:
            add.append(vt)
        _write_xml(add, staging / VTYPES)

        routes = ET.Element("routes")
        used_routes: dict[tuple[str, str], str] = {}  # (run's route id, edges) -> exported route id
        rows = []
        for order, (vid, (k, v)) in enumerate(first.items()):
            rid = _route_of(vid, owner)
            if rid is None or rid not in route_edges:
                raise CavsumoError(f"vehicle {vid} in fcd.xml has no flow or route in routes.rou.xml")
            edges = route_edges[rid].split()
            edge, _, lane_index = v.lane.rpartition("_")
            if edge not in edges:
                raise CavsumoError(f"vehicle {vid} first appears on lane {v.lane}, which is not on its route")
            # the route from where the vehicle was first recorded (its first edge in cavsumo runs)
            key = (rid, " ".join(edges[edges.index(edge) :]))
            if key not in used_routes:
                used_routes[key] = (
                    rid if not any(r == rid for r in used_routes.values()) else f"{rid}_{len(used_routes)}"
                )
            rows.append((k, order, vid, v, used_routes[key], lane_index))
        for (_, route_edges_text), route_id in used_routes.items():
            ET.SubElement(routes, "route", id=route_id, edges=route_edges_text)
        vehicles_meta: dict[str, dict] = {}
        rows.sort(key=lambda r: (r[0], r[1]))  # sorted by depart: SUMO drops vehicles of unsorted files
        for k, _, vid, v, route_id, lane_index in rows:
            sched = _color_schedule(times.get(vid), k, dt, color_by)
            r, g, b, a = sched[0][1]
            ET.SubElement(
                routes,
                "vehicle",
                id=vid,
                type=v.type or (vtypes[0].get("id", "DEFAULT_VEHTYPE") if vtypes else "DEFAULT_VEHTYPE"),
                route=route_id,
                depart=_fmt(k * dt),
                departLane=lane_index,
                departPos=_fmt(v.pos),
                departSpeed=_fmt(v.speed),
                insertionChecks="none",
                color=f"{r},{g},{b},{a}",
            )
            # last_step < the run's last step: the vehicle left the network after it
            meta: dict = {"depart_step": k, "last_step": last_seen[vid], "colors": sched}
            for name, value in (times.get(vid) or {}).items():
                meta[name] = value if math.isfinite(value) else None
            vehicles_meta[vid] = meta
        _write_xml(routes, staging / ROUTES)

        network = config.get("network", {})
        junction = next((str(network[k]) for k in ("junction", "junction_id") if network.get(k)), None)
        center = _junction_center(net, junction)
        zoom = _net_zoom(net, center)
        _write_xml(gui_settings(center, zoom), staging / GUI_SETTINGS)

        cfg = ET.Element("configuration")
        inp = ET.SubElement(cfg, "input")
        ET.SubElement(inp, "net-file", value=NET)
        ET.SubElement(inp, "route-files", value=ROUTES)
        ET.SubElement(inp, "additional-files", value=VTYPES)
        ET.SubElement(inp, "gui-settings-file", value=GUI_SETTINGS)
        tm = ET.SubElement(cfg, "time")
        ET.SubElement(tm, "begin", value="0")
        ET.SubElement(tm, "end", value=_fmt((last_step + 1) * dt))
        ET.SubElement(tm, "step-length", value=_fmt(dt))
        proc = ET.SubElement(cfg, "processing")
        for name, value in options:
            ET.SubElement(proc, name, value=value)
        rep = ET.SubElement(cfg, "report")
        ET.SubElement(rep, "no-step-log", value="true")
        ET.SubElement(rep, "duration-log.disable", value="true")
        _write_xml(cfg, staging / SUMOCFG)

        meta_all = {
            "format": FORMAT,
            "strategy": summary.get("strategy"),
            "controller": summary.get("controller"),
            "seed": summary.get("seed"),
            "sumo_version": summary.get("sumo_version"),
            "step_s": dt,
            "frames": n_frames,
            "last_step": last_step,
            "duration_s": (last_step + 1) * dt,
            "sumo_options": [list(o) for o in options],
            "sumo_options_source": options_source,
            "speed_mode": 32,
            "color_by": color_by,
            "state_colors": {k: list(v) for k, v in STATE_COLORS.items()},
            "delay_scale_s": DELAY_SCALE_S,
            "files": {
                "sumocfg": SUMOCFG,
                "net": NET,
                "vtypes": VTYPES,
                "routes": ROUTES,
                "fcd": FCD,
                "gui_settings": GUI_SETTINGS,
            },
            "view": {"x": center[0], "y": center[1], "zoom": zoom},
            "vehicles": vehicles_meta,
        }
        (staging / REPLAY_JSON).write_text(_dump_meta(meta_all), encoding="utf-8")
        if out_dir.exists():
            shutil.rmtree(out_dir) if out_dir.is_dir() else out_dir.unlink()
        staging.replace(out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out_dir / SUMOCFG
