"""Real junctions: import OpenStreetMap data, list candidate junctions, make one signal-free.

`import_osm` runs netconvert with options chosen for this tool (docs/osm.md "What happens"):
`--junctions.join` merges the clusters of nodes OSM draws at one intersection,
`--tls.discard-loaded` drops OSM's traffic signals, `--keep-edges.by-vclass passenger`
keeps the roads cars use, `--remove-edges.isolated` drops the bits left over,
`--geometry.remove` simplifies edge geometry, `--osm.turn-lanes` reads turn lanes,
`--output.original-names` keeps the OSM ids, `--no-turnarounds` forbids U-turns and
`--junctions.limit-turn-speed -1` lets CAVs cross at the crossing speed (the model's
assumption). `signal_free` then gives the chosen junction the `right_before_left` type
(junction collision checks stay on; `unregulated` would switch them off).
"""

from __future__ import annotations

import atexit
import itertools
import math
import os
import shutil
import subprocess
import tempfile
import threading
import xml.etree.ElementTree as ET
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cavsumo.errors import NetworkError
from cavsumo.network.build import netconvert_binary
from cavsumo.network.sumonet import file_version, read_net

OSM_OPTIONS: tuple[str, ...] = (
    "--geometry.remove",
    "--junctions.join",
    "--tls.discard-loaded",
    "--no-turnarounds",
    "--osm.turn-lanes",
    "--output.original-names",
    "--keep-edges.by-vclass",
    "passenger",
    "--remove-edges.isolated",
    "--junctions.limit-turn-speed",
    "-1",
)


@dataclass(frozen=True)
class Candidate:
    """A junction where strategies can be compared: three or more arms."""

    junction_id: str
    lon: float | None
    lat: float | None
    x: float
    y: float
    arms: int
    lanes_per_arm: tuple[int, ...]
    node_type: str


def _netconvert(args: list[str], what: str) -> None:
    cmd = [netconvert_binary(), *args]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except FileNotFoundError:
        raise NetworkError("netconvert not found; install eclipse-sumo") from None
    if proc.returncode != 0:
        lines = [ln.strip() for ln in f"{proc.stderr}\n{proc.stdout}".splitlines() if ln.strip()]
        errors = [ln for ln in lines if ln.startswith("Error")]
        other = [ln for ln in lines if not ln.startswith(("Warning", "Quitting", "pj_obj_create"))]
        detail = (errors or other or [f"exit code {proc.returncode:d}"])[0]
        raise NetworkError(f"netconvert rejected {what}: {detail}")


def import_osm(osm_file: Path, out_dir: Path) -> Path:
    """Convert an OSM file into `out_dir/net.xml` for this tool.

    netconvert writes into a hidden file next to `net.xml`, which is renamed into place only
    once the network is read back and has a road for passenger cars: a failed import leaves
    no (partial or empty) `net.xml`, an existing one untouched, and removes the directories
    it created."""

    osm_file = Path(osm_file)
    if not osm_file.is_file():
        raise NetworkError(f"{osm_file}: no such OSM file")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise NetworkError(f"{out_dir} exists and is not a directory")
    created = [d for d in (out_dir, *out_dir.parents) if not d.exists()]  # deepest first
    net = out_dir / "net.xml"
    part = out_dir / f".net.partial-{os.getpid()}.xml"
    try:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise NetworkError(f"cannot create {out_dir} ({exc.strerror})") from None
        try:
            _netconvert(
                ["--osm-files", str(osm_file.resolve()), *OSM_OPTIONS, "--output-file", str(part)], str(osm_file)
            )
        except NetworkError as exc:
            if "No edges loaded" in str(exc):  # what is left after keeping passenger roads only
                raise NetworkError(f"{osm_file}: the import has no roads for passenger cars ({exc})") from None
            raise
        if not part.exists() or not any(
            not e.getID().startswith(":") and e.allows("passenger") for e in _read(part).getEdges()
        ):
            raise NetworkError(f"{osm_file}: the import has no roads for passenger cars")
        os.replace(part, net)
    except BaseException:
        part.unlink(missing_ok=True)
        for d in created:  # only what we made, and only if still empty
            try:
                d.rmdir()
            except OSError:
                break
        raise
    return net


def _read(net_path: Path):
    try:
        return read_net(net_path, internal=True)
    except Exception as exc:  # noqa: BLE001 - sumolib raises many kinds on bad files
        raise NetworkError(f"{net_path}: not a readable SUMO network ({type(exc).__name__}: {exc})") from None


def _normal_incoming(node) -> list:
    return [e for e in node.getIncoming() if not e.getID().startswith(":") and e.allows("passenger")]


def candidates(net_path: Path, *, lonlat: bool = True) -> list[Candidate]:
    """Junctions with at least three incoming roads, with their position and lanes per arm
    (`lonlat`: also their longitude and latitude on a geo-referenced network, which takes
    starting SUMO on it, seconds on a city's map; else None)."""
    from cavsumo.sim import sumo

    net = _read(Path(net_path))
    nodes = [n for n in net.getNodes() if len(_normal_incoming(n)) >= 3]
    geo = lonlat and (net.hasGeoProj() if hasattr(net, "hasGeoProj") else False)
    lonlat = (
        sumo.xy_to_lonlat(Path(net_path), [n.getCoord()[:2] for n in nodes]) if nodes and geo else [None] * len(nodes)
    )
    out = []
    for node, ll in zip(nodes, lonlat):
        inc = _normal_incoming(node)
        x, y = node.getCoord()[:2]
        out.append(
            Candidate(
                node.getID(),
                ll[0] if ll else None,
                ll[1] if ll else None,
                x,
                y,
                len(inc),
                tuple(len(e.getLanes()) for e in inc),
                node.getType(),
            )
        )
    return sorted(out, key=lambda c: (-c.arms, c.junction_id))


def junction_at(net_path: Path, lon: float, lat: float) -> str:
    """The candidate junction nearest to a longitude/latitude; outside the network is an error."""
    from cavsumo.sim import sumo

    net = _read(Path(net_path))
    if not (hasattr(net, "hasGeoProj") and net.hasGeoProj()):
        raise NetworkError(f"{net_path} has no geo-reference: give --junction ID instead of --lonlat")
    x, y = sumo.lonlat_to_xy(Path(net_path), lon, lat)
    (xmin, ymin), (xmax, ymax) = _bounds(net)
    if not (xmin <= x <= xmax and ymin <= y <= ymax):
        raise NetworkError(f"lon/lat {lon:g},{lat:g} is outside the network")
    cands = [n for n in net.getNodes() if len(_normal_incoming(n)) >= 3]
    if not cands:
        raise NetworkError(f"{net_path} has no junction with three or more arms")
    best = min(cands, key=lambda n: math.dist(n.getCoord()[:2], (x, y)))
    return best.getID()


def _bounds(net):
    b = net.getBoundary()  # xmin, ymin, xmax, ymax
    return (b[0], b[1]), (b[2], b[3])


def check_junction(net_path: Path, junction_id: str) -> None:
    """A usable junction exists, has three or more arms and at least one conflict."""
    net = _read(Path(net_path))
    if not net.hasNode(junction_id):
        raise NetworkError(f"junction {junction_id!r} is not in {net_path}")
    node = net.getNode(junction_id)
    arms = len(_normal_incoming(node))
    if arms < 3:
        raise NetworkError(f"junction {junction_id!r} has {arms} arm(s); strategies need three or more")


_PLAIN: dict[tuple, tuple[Path, ...]] = {}  # a network file's version -> its plain XML files (below)
_PLAIN_LOCK = threading.Lock()


def _plain_parts(net_path: Path) -> tuple[Path, ...]:
    """SUMO's plain XML of a network (plain.nod.xml, .edg.xml, .con.xml and, if any, .tll.xml and
    .typ.xml), written once per process and file version into a temporary directory: `cavsumo osm
    junctions` makes every candidate of a network signal-free in turn, from the same plain XML."""
    key = file_version(net_path)
    with _PLAIN_LOCK:  # one export per file version, even when threads ask for it at once
        parts = _PLAIN.get(key)
        if parts is None:
            tmp = Path(tempfile.mkdtemp(prefix="cavsumo-plain-"))
            atexit.register(shutil.rmtree, tmp, ignore_errors=True)
            _netconvert(["--sumo-net-file", key[0], "--plain-output-prefix", str(tmp / "plain")], str(net_path))
            parts = _PLAIN[key] = tuple(sorted(tmp.glob("plain.*")))
    return parts


_BUILT: OrderedDict[tuple, Path] = OrderedDict()  # (file version, junction ids) -> a copy of its signal-free net
_BUILT_KEEP = 4  # the last few only: a scan builds one per junction
_BUILT_LOCK = threading.Lock()
_built_dir: list[Path] = []  # this process's directory of copies (made on first use)
_built_no = itertools.count()


def _cleanup(path: Path, pid: int) -> None:
    if os.getpid() == pid:  # not in a forked copy that exits normally: the directory is its parent's
        shutil.rmtree(path, ignore_errors=True)


def _forget_builds() -> None:
    """In a forked child: a cache of its own (the parent's copies stay the parent's to replace and
    remove; sharing their names would hand one process another's net)."""
    global _BUILT_LOCK, _built_no
    _BUILT.clear()
    _built_dir.clear()
    _built_no = itertools.count()
    _BUILT_LOCK = threading.Lock()  # (another thread of the parent may have held it at the fork)


if hasattr(os, "register_at_fork"):  # (POSIX only: elsewhere there is no fork)
    os.register_at_fork(after_in_child=_forget_builds)


def _reuse(key: tuple, net: Path) -> bool:
    """Copy the net built for `key` earlier in this process to `net`; False when there is none."""
    with _BUILT_LOCK:
        built = _BUILT.get(key)
        if built is None:
            return False
        _BUILT.move_to_end(key)
    try:
        shutil.copyfile(built, net)
    except OSError:  # its copy is gone (evicted meanwhile by another thread): built again
        return False
    return True


def _remember(key: tuple, net: Path) -> None:
    with _BUILT_LOCK:
        if not _built_dir:
            _built_dir.append(Path(tempfile.mkdtemp(prefix="cavsumo-signal-free-")))
            atexit.register(_cleanup, _built_dir[0], os.getpid())
        copy = _built_dir[0] / f"{next(_built_no)}.net.xml"
        part = copy.with_name(copy.name + ".part")
        shutil.copyfile(net, part)
        os.replace(part, copy)  # never a half-written copy under its name
        old = _BUILT.get(key)
        if old is not None:  # (another thread built the same meanwhile)
            old.unlink(missing_ok=True)
        _BUILT[key] = copy
        _BUILT.move_to_end(key)
        while len(_BUILT) > _BUILT_KEEP:
            _, old = _BUILT.popitem(last=False)
            old.unlink(missing_ok=True)


def signal_free(net_path: Path, junction_id: str | Sequence[str], out_dir: Path) -> Path:
    """A copy of the network in `out_dir/net.xml` with `junction_id` (one id, or several) of type
    right_before_left.

    The network goes through SUMO's plain XML (nodes, edges, connections, signal plans):
    the junction's type is changed and its signal plan dropped there, then netconvert
    rebuilds it (patching a signalised junction of a built net directly crashes
    netconvert 1.28 on some networks). Coordinates and geo-reference are kept. The last few
    networks built are kept for the process (a forked child starts with none): a run repeated on
    the same file version and junctions (seeds, strategies, a benchmark's repeats) copies its net
    instead of rebuilding it; the copy keeps the first build's netconvert header.
    """
    ids = {junction_id} if isinstance(junction_id, str) else set(junction_id)
    for one in sorted(ids):
        check_junction(net_path, one)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    key = (file_version(net_path), frozenset(ids))
    if _reuse(key, out_dir / "net.xml"):
        return out_dir / "net.xml"
    plain = out_dir / "plain"
    for part in _plain_parts(Path(net_path)):
        shutil.copyfile(part, out_dir / part.name)
    nodes = ET.parse(f"{plain}.nod.xml")
    tl_ids = set()
    for node in nodes.getroot().iter("node"):
        if node.get("id") in ids:
            node.set("type", "right_before_left")
            if node.get("tl"):
                tl_ids.add(node.attrib.pop("tl"))
    nodes.write(f"{plain}.nod.xml", encoding="UTF-8", xml_declaration=True)
    args = [
        "--node-files",
        f"{plain}.nod.xml",
        "--edge-files",
        f"{plain}.edg.xml",
        "--connection-files",
        f"{plain}.con.xml",
    ]
    tll = Path(f"{plain}.tll.xml")
    if tll.exists():
        tree = ET.parse(tll)
        root = tree.getroot()
        for el in list(root):
            if (el.tag == "tlLogic" and el.get("id") in tl_ids) or (el.tag == "connection" and el.get("tl") in tl_ids):
                root.remove(el)
        tree.write(tll, encoding="UTF-8", xml_declaration=True)
        args += ["--tllogic-files", str(tll)]
    typ = Path(f"{plain}.typ.xml")
    if typ.exists():
        args += ["--type-files", str(typ)]
    net = out_dir / "net.xml"
    _netconvert(
        [
            *args,
            "--no-turnarounds",
            "--offset.disable-normalization",
            "--junctions.limit-turn-speed",
            "-1",
            "--output-file",
            str(net),
        ],
        str(net_path),
    )
    for part in out_dir.glob("plain.*"):
        part.unlink()
    _remember(key, net)
    return net
