"""The only module that imports libsumo: start, stop and the handles the runner uses.

libsumo runs one simulation per process, in process (no socket), which is what makes
per-vehicle getters and setSpeed cheap enough for batch runs.
"""

from __future__ import annotations

import dis
import os
from pathlib import Path

import libsumo
import sumo  # noqa: F401  (sets SUMO_HOME for the wheel's binaries)
import sumolib
from libsumo import _libsumo

from cavsumo.checkpoints import checkpoint

# The calls the step loop makes for every CAV and step. libsumo's Python wrappers for them only
# pass their arguments on to libsumo's compiled functions, and that extra Python call cost 6 % of
# a network run's loop (docs/networks.md "Wall time"): they are called directly, as long as the
# wrapper does nothing else (`_passes_on`; tests/test_sumo_layer.py checks that all are).
HOT_CALLS = {
    "vehicle": (
        "getSpeed",
        "getDistance",
        "getFuelConsumption",
        "setSpeed",
        "getLaneID",
        "getRoadID",
        "getLanePosition",
        "getRouteID",
        "getDrivingDistance",
    ),
    "lane": ("getLastStepVehicleIDs", "getLastStepVehicleNumber"),
    "simulation": ("getDepartedIDList", "getArrivedIDList", "getStartingTeleportIDList"),
}


def _passes_on(wrapper, compiled: str) -> bool:
    """Whether libsumo's Python `wrapper` is just `return _libsumo.<compiled>(<its arguments>)`: it
    loads nothing but `_libsumo`, that function and its own arguments in order, and only calls and
    returns. Else a libsumo release made it do more, and it is kept."""
    code = getattr(wrapper, "__code__", None)
    if code is None or not hasattr(_libsumo, compiled) or code.co_flags & 0x0C:  # no *args, **kwargs
        return False
    if code.co_names != ("_libsumo", compiled) or code.co_nlocals != code.co_argcount or code.co_freevars:
        return False
    ops = [(i.opname, i.argval) for i in dis.get_instructions(code) if i.opname not in _PLUMBING]
    args = [("LOAD_FAST", a) for a in code.co_varnames[: code.co_argcount]]
    return len(ops) >= 2 and ops[1][0] in _ATTR and ops == [("LOAD_GLOBAL", "_libsumo"), (ops[1][0], compiled), *args]


_PLUMBING = {"RESUME", "CACHE", "PUSH_NULL", "PRECALL", "CALL", "RETURN_VALUE", "NOP"}
_ATTR = {"LOAD_ATTR", "LOAD_METHOD"}


class _Domain:
    """A libsumo domain (libsumo.vehicle, ...) with its HOT_CALLS bound to libsumo's compiled
    functions (the same calls, the same exceptions); every other attribute is libsumo's own."""

    def __init__(self, name: str) -> None:
        self._domain = getattr(libsumo, name)
        for call in HOT_CALLS.get(name, ()):
            if _passes_on(getattr(self._domain, call), f"{name}_{call}"):
                setattr(self, call, getattr(_libsumo, f"{name}_{call}"))
        if name == "vehicle" and hasattr(_libsumo, "vehicle_getLeader"):
            # ("", -1.0) when there is no leader, where libsumo's wrapper may give None: the callers
            # take either
            self.getLeader = _libsumo.vehicle_getLeader

    def __getattr__(self, attr: str):
        return getattr(self._domain, attr)


vehicle = _Domain("vehicle")
simulation = _Domain("simulation")
lane = _Domain("lane")
edge = libsumo.edge
junction = libsumo.junction
TraCIException = libsumo.TraCIException
FatalTraCIError = libsumo.FatalTraCIError
step = libsumo.simulationStep
VAR_SPEED = libsumo.VAR_SPEED
CMD_GET_VEHICLE_VARIABLE = libsumo.CMD_GET_VEHICLE_VARIABLE

# speed mode 32: follow setSpeed exactly (no safe-speed, accel or right-of-way checks)
# while still letting SUMO detect every collision; 31 is SUMO's default.
SPEED_MODE_CONTROLLED = 32
SPEED_MODE_DEFAULT = 31


def binary(name: str = "sumo") -> str:
    return sumolib.checkBinary(name)


def version() -> str:
    """The simulator's version, e.g. '1.28.0': libsumo's, which runs every simulation (its
    wheel can lag behind eclipse-sumo's, which supplies netconvert, duarouter and sumo-gui)."""
    return libsumo.getVersion()[1].removeprefix("SUMO ").strip()


def tools_version() -> str:
    """eclipse-sumo's version: the netconvert, duarouter and sumo-gui that build the networks and
    routes and replay exports."""
    import importlib.metadata

    try:
        return importlib.metadata.version("eclipse-sumo")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - non-wheel installs
        return "unknown"


def start(
    *,
    net: Path,
    routes: Path,
    out_dir: Path,
    step_s: float,
    seed: int,
    duration_s: float,
    extra: tuple[str, ...] = (),
    fcd: bool = False,
) -> None:
    """Start headless SUMO with ballistic stepping, junction collision checks and outputs."""
    args = [
        binary("sumo"),
        "--net-file",
        str(net),
        "--route-files",
        str(routes),
        "--begin",
        "0",
        "--end",
        f"{duration_s:g}",
        "--step-length",
        f"{step_s:g}",
        "--step-method.ballistic",
        "true",
        "--seed",
        str(seed),
        "--collision.check-junctions",
        "true",
        "--collision.action",
        "warn",
        "--collision-output",
        str(out_dir / "collisions.xml"),
        "--tripinfo-output",
        str(out_dir / "tripinfo.xml"),
        "--tripinfo-output.write-unfinished",
        "true",
        "--device.emissions.probability",
        "1",
        "--time-to-teleport",
        "-1",
        "--no-step-log",
        "true",
        "--log",
        str(out_dir / "sumo.log"),
        "--duration-log.disable",
        "true",
        *(("--fcd-output", str(out_dir / "fcd.xml")) if fcd else ()),
        *extra,
    ]
    try:
        libsumo.start(args)
        checkpoint("sumo-start")  # test hook (cavsumo.checkpoints): a SIGINT during the start is seen here
    except BaseException:  # a failed or interrupted start leaves no simulation loaded
        close()
        raise


def close() -> None:
    try:
        libsumo.close()
    except Exception:  # noqa: BLE001 - closing a dead simulation must not mask the real error
        pass


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY"))


def _with_net(net: Path, fn):
    """Load only a network into libsumo (no simulation running) and call fn()."""
    try:
        libsumo.start([binary("sumo"), "--net-file", str(net), "--no-step-log", "true", "--no-warnings", "true"])
        return fn()
    finally:
        close()


def xy_to_lonlat(net: Path, points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Network coordinates to longitude/latitude with SUMO's own projection."""
    return _with_net(net, lambda: [tuple(simulation.convertGeo(x, y, False)) for x, y in points])


def lonlat_to_xy(net: Path, lon: float, lat: float) -> tuple[float, float]:
    return _with_net(net, lambda: tuple(simulation.convertGeo(lon, lat, True)))
