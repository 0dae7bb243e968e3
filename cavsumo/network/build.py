"""Build the generated four-arm cross (paper §II) with netconvert.

The cross has one lane per direction, right-hand traffic, no U-turns and a
``right_before_left`` centre junction ``C`` at (0, 0). Incoming edges are
``N_in, E_in, S_in, W_in`` (named by the compass side the road comes from),
outgoing edges ``N_out, ...``. Each incoming lane is exactly as long as the
requested control zone: netconvert cuts every lane back by the junction size,
so the node distances are corrected from a measured build and the result is
verified.

The junction's size is netconvert's default (corner radius 4 m) unless a
``conflict_zone`` is requested: the length of the straight path through the
junction (a straight movement's internal lane, e.g. ``N_in -> S_out``). It is
set with the ``radius`` attribute of the centre node (straight path = 2 x
(radius + lane width)), measured and corrected like the lane lengths.

Identical arguments give a byte-identical ``net.xml``: netconvert runs in
``out_dir`` with relative file names (no absolute paths in its header) and the
only time-dependent text, the date in the header comment, is removed.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType

from cavsumo.errors import ConfigError, NetworkError

__all__ = [
    "APPROACHES",
    "MAX_CONFLICT_ZONE",
    "MIN_LENGTH",
    "PAPER_GEOMETRIES",
    "NETCONVERT_OPTIONS",
    "build_cross",
    "build_paper_networks",
    "netconvert_binary",
]

APPROACHES: tuple[str, ...] = ("N", "E", "S", "W")
"""Order of the approaches in every ``lengths`` tuple."""

MIN_LENGTH = 10.0
"""Shortest control zone / exit edge accepted (m)."""

MAX_CONFLICT_ZONE = 100.0
"""Longest straight path through the junction accepted (m)."""

DEFAULT_RADIUS = 4.0
"""netconvert's default corner radius (m): the smallest junction built here."""

PAPER_GEOMETRIES: Mapping[str, tuple[float, float, float, float]] = MappingProxyType(
    {
        "symmetric": (250.0, 250.0, 250.0, 250.0),
        "one-short": (150.0, 250.0, 250.0, 250.0),
        "ew-short": (250.0, 150.0, 250.0, 150.0),
    }
)
"""Control-zone lengths (N, E, S, W) of the paper's three geometries (docs/model.md "Defaults")."""

NETCONVERT_OPTIONS: tuple[str, ...] = (
    "--no-turnarounds",  # no U-turn connections
    "--junctions.limit-turn-speed",
    "-1",  # turns keep the crossing speed
    "--offset.disable-normalization",  # keep the centre junction at (0, 0)
)
"""Options added to every netconvert call (internal links stay on: the default)."""

_UNIT = {"N": (0.0, 1.0), "E": (1.0, 0.0), "S": (0.0, -1.0), "W": (-1.0, 0.0)}
_NODES_FILE = "cross.nod.xml"
_EDGES_FILE = "cross.edg.xml"
_NET_FILE = "net.xml"
_TOLERANCE = 0.01  # required accuracy of the lane lengths (m)
_ZONE_TOLERANCE = 0.5  # required accuracy of the straight path through the junction (m)
_ZONE_FIELD = "conflict zone (network.conflict_zone_m, --conflict-zone)"
_HEADER_DATE = re.compile(r"<!-- generated on \S+ by ")


def netconvert_binary() -> str:
    """Path of the netconvert binary (from the eclipse-sumo wheel or SUMO_HOME)."""
    try:
        import sumolib
    except ImportError as exc:  # pragma: no cover - dependency of the package
        raise NetworkError("sumolib is not installed; install eclipse-sumo and sumolib") from exc
    _ensure_sumo_home()
    return sumolib.checkBinary("netconvert")


def _ensure_sumo_home() -> None:
    """Let netconvert find its XML schemas: the eclipse-sumo wheel knows SUMO_HOME."""
    if "SUMO_HOME" in os.environ:
        return
    try:
        import sumo  # noqa: F401  (sets os.environ["SUMO_HOME"] when imported)
    except ImportError:
        pass


def _run_netconvert(args: Sequence[str], cwd: Path) -> None:
    """Run netconvert in ``cwd``; any failure becomes a one-line NetworkError."""
    cmd = [netconvert_binary(), *args]
    try:
        subprocess.run(cmd, cwd=cwd, check=True, capture_output=True, text=True)
    except FileNotFoundError as exc:
        raise NetworkError(f"netconvert not found ({cmd[0]}); install eclipse-sumo") from exc
    except subprocess.CalledProcessError as exc:
        lines = [ln.strip() for ln in (exc.stderr or "").splitlines() if ln.strip()]
        errors = [ln for ln in lines if ln.startswith("Error")]
        detail = (errors or lines or [f"exit code {exc.returncode}"])[0]
        raise NetworkError(f"netconvert failed in {cwd}: {detail}") from exc


def _number(name: str, value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None


def _check_length(name: str, value: float) -> float:
    v = _number(name, value)
    if not math.isfinite(v) or v < MIN_LENGTH:
        raise ConfigError(f"{name} must be finite and at least {MIN_LENGTH:g} m, got {value!r}")
    return v


def _check_zone(conflict_zone, width: float) -> float:
    """The requested straight path length (0: netconvert's default junction)."""
    z = _number(_ZONE_FIELD, conflict_zone)
    if not math.isfinite(z) or z < 0 or z > MAX_CONFLICT_ZONE:
        raise ConfigError(
            f"{_ZONE_FIELD} must be 0 (netconvert's default) or at most {MAX_CONFLICT_ZONE:g} m, got {conflict_zone!r}"
        )
    smallest = 2 * (DEFAULT_RADIUS + width)
    if 0 < z < smallest - _ZONE_TOLERANCE:
        raise NetworkError(
            f"{_ZONE_FIELD} {z:g} m is smaller than netconvert's default junction for {width:g} m lanes "
            f"({smallest:.2f} m straight path); use 0 for that one or a value >= {smallest:g}"
        )
    return z


def _validate(lengths, lane_width, speed, exit_length) -> tuple[tuple[float, ...], float, float, float]:
    if isinstance(lengths, (str, bytes)) or not isinstance(lengths, Sequence) or len(lengths) != 4:
        raise ConfigError(f"lengths must be 4 control-zone lengths in order N, E, S, W, got {lengths!r}")
    zone = tuple(_check_length(f"length of approach {a}", v) for a, v in zip(APPROACHES, lengths))
    exit_len = _check_length("exit_length", exit_length)
    width = _number("lane_width", lane_width)
    if not math.isfinite(width) or not 2.0 <= width <= 6.0:
        raise ConfigError(f"lane_width must be between 2 and 6 m, got {lane_width!r}")
    v = _number("speed", speed)
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigError(f"speed must be positive and finite, got {speed!r}")
    return zone, width, v, exit_len


def _fmt(x: float) -> str:
    """Short, deterministic coordinate text (millimetres suffice)."""
    s = f"{x:.3f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _write_plain(
    out_dir: Path,
    entry: dict[str, float],
    exit_: dict[str, float],
    lane_width: float,
    speed: float,
    radius: float | None = None,
) -> None:
    """Write the plain node and edge files for the given node distances (and centre radius)."""
    radius_attr = "" if radius is None else f' radius="{_fmt(radius)}"'
    nodes = ["<nodes>", f'    <node id="C" x="0" y="0" type="right_before_left"{radius_attr}/>']
    for a in APPROACHES:
        ux, uy = _UNIT[a]
        for suffix, dist in (("entry", entry[a]), ("exit", exit_[a])):
            nodes.append(f'    <node id="{a}_{suffix}" x="{_fmt(ux * dist)}" y="{_fmt(uy * dist)}"/>')
    nodes.append("</nodes>\n")
    edges = ["<edges>"]
    attrs = f'numLanes="1" speed="{_fmt(speed)}" width="{_fmt(lane_width)}"'
    for a in APPROACHES:
        edges.append(f'    <edge id="{a}_in" from="{a}_entry" to="C" {attrs}/>')
    for a in APPROACHES:
        edges.append(f'    <edge id="{a}_out" from="C" to="{a}_exit" {attrs}/>')
    edges.append("</edges>\n")
    (out_dir / _NODES_FILE).write_text("\n".join(nodes), encoding="utf-8")
    (out_dir / _EDGES_FILE).write_text("\n".join(edges), encoding="utf-8")


def _netconvert_cross(out_dir: Path) -> tuple[dict[str, float], list[float]]:
    """Run netconvert on the plain files, strip the date; lane lengths by edge id, straight path lengths."""
    _run_netconvert(
        ["--node-files", _NODES_FILE, "--edge-files", _EDGES_FILE, "--output-file", _NET_FILE, *NETCONVERT_OPTIONS],
        cwd=out_dir,
    )
    net_path = out_dir / _NET_FILE
    text = net_path.read_text(encoding="utf-8")
    text, n = _HEADER_DATE.subn("<!-- generated by ", text, count=1)
    if n != 1:
        raise NetworkError(f"unexpected netconvert header in {net_path}; cannot make the build reproducible")
    net_path.write_text(text, encoding="utf-8")

    import sumolib

    net = sumolib.net.readNet(str(net_path), withInternal=True)
    lengths = {}
    for a in APPROACHES:
        for kind in ("in", "out"):
            edge_id = f"{a}_{kind}"
            if not net.hasEdge(edge_id):
                raise NetworkError(f"netconvert dropped edge {edge_id} in {net_path}")
            lengths[edge_id] = net.getEdge(edge_id).getLane(0).getLength()
    centre = net.getNode("C")
    if centre.getType() != "right_before_left":
        raise NetworkError(f"junction C in {net_path} has type {centre.getType()}, expected right_before_left")
    conns = [c for c in centre.getConnections() if c.getFrom().getFunction() != "internal"]
    dirs = sorted(c.getDirection() for c in conns)
    if dirs != sorted("lrs" * 4):
        raise NetworkError(f"junction C in {net_path} has connections {dirs}, expected l/s/r from each approach")
    straight = [
        net.getLane(c.getViaLaneID()).getLength() for c in conns if c.getDirection() == "s" and c.getViaLaneID()
    ]
    if len(straight) != 4:
        raise NetworkError(f"junction C in {net_path} has no internal lanes for its straight movements")
    return lengths, straight


def build_cross(
    *,
    lengths: tuple[float, float, float, float],
    out_dir: Path,
    lane_width: float = 3.2,
    speed: float = 15.0,
    exit_length: float = 150.0,
    conflict_zone: float = 0.0,
) -> Path:
    """Build the cross into ``out_dir/net.xml`` and return its path.

    ``lengths`` are the control-zone lengths (m) of approaches N, E, S, W: each
    incoming lane ends up that long within 0.01 m (verified). Outgoing lanes are
    ``exit_length`` long. ``conflict_zone`` (m) is the length of the straight path
    through the junction, met within 0.5 m (verified); 0 keeps netconvert's
    default junction (14.40 m for 3.2 m lanes). The plain input files
    (``cross.nod.xml``, ``cross.edg.xml``) are left beside ``net.xml`` so the build
    can be rerun by hand. Raises ConfigError for bad arguments and NetworkError when
    netconvert fails, the conflict zone is smaller than the default junction or the
    lengths cannot be met.
    """
    zone, width, v, exit_len = _validate(lengths, lane_width, speed, exit_length)
    zone_want = _check_zone(conflict_zone, width)
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise NetworkError(f"cannot create {out_dir}: {exc}") from exc

    # the corner radius (netconvert's default 4 m) plus the crossing lane's width is the
    # distance from the centre to the stop line, half the straight path; measured and
    # corrected below anyway.
    radius = None if zone_want == 0 else max(DEFAULT_RADIUS, zone_want / 2 - width)
    guess = (DEFAULT_RADIUS if radius is None else radius) + width
    want = {f"{a}_in": zone[i] for i, a in enumerate(APPROACHES)}
    want.update({f"{a}_out": exit_len for a in APPROACHES})
    dist = {e: length + guess for e, length in want.items()}
    for _attempt in range(4):
        _write_plain(
            out_dir,
            {a: dist[f"{a}_in"] for a in APPROACHES},
            {a: dist[f"{a}_out"] for a in APPROACHES},
            width,
            v,
            radius,
        )
        got, straight = _netconvert_cross(out_dir)
        errors = {e: want[e] - got[e] for e in want}
        zone_error = 0.0 if radius is None else zone_want - sum(straight) / len(straight)
        zone_ok = radius is None or all(abs(zone_want - s) <= _ZONE_TOLERANCE for s in straight)
        if all(abs(err) < _TOLERANCE - 1e-9 for err in errors.values()) and zone_ok and abs(zone_error) < _TOLERANCE:
            return out_dir / _NET_FILE
        dist = {e: dist[e] + errors[e] for e in want}
        if radius is not None:
            radius = max(DEFAULT_RADIUS, radius + zone_error / 2)
    if all(abs(err) < _TOLERANCE - 1e-9 for err in errors.values()) and zone_ok:
        return out_dir / _NET_FILE  # the straight path is within 0.5 m, which is the promise
    if not zone_ok:
        raise NetworkError(
            f"cannot build a {_ZONE_FIELD} of {zone_want:g} m: netconvert gives straight paths of "
            f"{', '.join(f'{s:.2f}' for s in straight)} m in {out_dir}"
        )
    worst = max(errors, key=lambda e: abs(errors[e]))
    raise NetworkError(
        f"cannot build lane {worst}_0 with length {want[worst]:.2f} m (got {got[worst]:.2f} m) in {out_dir}"
    )


def build_paper_networks(root: Path) -> dict[str, Path]:
    """Build every geometry of PAPER_GEOMETRIES into ``root/<name>/net.xml``."""
    root = Path(root)
    return {name: build_cross(lengths=lengths, out_dir=root / name) for name, lengths in PAPER_GEOMETRIES.items()}
