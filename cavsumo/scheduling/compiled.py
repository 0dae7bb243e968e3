"""Which implementation of the scheduling inner loops a strategy uses, and their warm-up.

`kernel = "compiled"` runs the numba-compiled loops (cavsumo.scheduling.kernels and the
exact search's kernel); `kernel = "python"` the pure Python/numpy reference they are
tested against. numba compiles on first call (or loads its on-disk cache, `cache=True`),
so a strategy warms its kernels up when it is created, never inside a decision: the
time spent is recorded once per process and reported (docs/measurements.md).

Processes that warm the same kernels at once (a sweep's or a scan's runs, the test suite's
workers, on a fresh install) take turns through a lock file: one compiles and writes numba's
cache, the others wait for it and then load the cache, instead of each compiling the same
code (half a minute of CPU for the exact search's kernel).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: every process compiles for itself
    fcntl = None  # type: ignore[assignment]

KERNELS = ("compiled", "python")

_WARMUP_S: dict[str, float] = {}


def check_kernel(kernel: str) -> str:
    """The kernel name, or a ValueError naming the choices."""
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")
    return kernel


def warm_up(name: str, compile_all: Callable[[], None]) -> float:
    """Run `compile_all` once per process (it calls every kernel of `name` on tiny inputs);
    return the seconds it took now (0.0 when `name` was already warm)."""
    if name in _WARMUP_S:
        return 0.0
    t0 = time.perf_counter()
    with _one_at_a_time(name):
        compile_all()
    _WARMUP_S[name] = time.perf_counter() - t0
    return _WARMUP_S[name]


def lock_path(name: str) -> Path:
    """The lock file of kernel family `name`: one per installed copy of cavsumo, numba, Python and
    numba cache directory (processes that share numba's cache share it)."""
    import numba

    cache = os.environ.get("NUMBA_CACHE_DIR", "")
    key = f"{Path(__file__).resolve().parent}|{numba.__version__}|{sys.version_info[:2]}|{cache}"
    digest = hashlib.sha1(key.encode()).hexdigest()[:12]
    return Path(tempfile.gettempdir()) / f"cavsumo-numba-{name}-{digest}.lock"


@contextlib.contextmanager
def _one_at_a_time(name: str) -> Iterator[None]:
    """Hold `name`'s lock file (module doc); no lock where the platform or the temp dir has none."""
    if fcntl is None:
        yield
        return
    try:
        fh = open(lock_path(name), "a")  # noqa: SIM115 - closed below
    except OSError:
        yield
        return
    with fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def warmup_seconds() -> dict[str, float]:
    """Seconds each kernel family took to compile or load in this process."""
    return dict(_WARMUP_S)
