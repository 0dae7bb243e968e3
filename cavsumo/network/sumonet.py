"""sumolib's reading of a SUMO network, parsed once per process and file version.

One `cavsumo run` on a real map reads its network several times (the junction check, the
junction model, the control zones, the demand's drivable routes), and a network run does so
for every junction it controls: sumolib's parse of a city network takes about half a second
each time (docs/measurements.md). `read_net` keeps the last few parses, keyed by the file's
path, size and modification time, so a file rewritten in place is read again. Callers only
read the returned `sumolib.net.Net`; none changes it.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path

KEEP = 4  # parsed networks kept per process (a run reads one network, with and without internal lanes)

_parsed: OrderedDict[tuple, object] = OrderedDict()
_lock = threading.Lock()  # `cavsumo osm junctions` reads networks from several threads


def file_version(path: Path | str) -> tuple[str, int, int]:
    """What names one version of a file: its resolved path, size and modification time."""
    resolved = Path(path).resolve()
    stat = resolved.stat()
    return str(resolved), stat.st_size, stat.st_mtime_ns


def read_net(net_path: Path | str, *, internal: bool):
    """sumolib's `Net` of the file at `net_path` (`internal`: with the junctions' internal lanes);
    raises what sumolib raises on an unreadable file."""
    import sumolib

    key = (*file_version(net_path), internal)
    with _lock:
        net = _parsed.get(key)
        if net is not None:
            _parsed.move_to_end(key)
            return net
    net = sumolib.net.readNet(key[0], withInternal=internal)  # outside the lock: threads parse in parallel
    with _lock:
        _parsed[key] = net
        while len(_parsed) > KEEP:
            _parsed.popitem(last=False)
    return net


def renamed(old: Path | str, new: Path | str) -> None:
    """`old` was just renamed to `new` (os.replace keeps its size and modification time): its
    parses are kept under `new`'s name, and dropped under `old`'s."""
    version = file_version(new)
    with _lock:
        for internal in (True, False):
            net = _parsed.pop((str(Path(old).resolve()), *version[1:], internal), None)
            if net is not None:
                _parsed[(*version, internal)] = net
