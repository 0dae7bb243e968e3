"""Which implementation of the scheduling inner loops a strategy uses, and their warm-up.

`kernel = "compiled"` runs the numba-compiled loops (cavsumo.scheduling.kernels and the
exact search's kernel); `kernel = "python"` the pure Python/numpy reference they are
tested against. numba compiles on first call (or loads its on-disk cache, `cache=True`),
so a strategy warms its kernels up when it is created, never inside a decision: the
time spent is recorded once per process and reported (docs/measurements.md).
"""

from __future__ import annotations

import time
from collections.abc import Callable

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
    compile_all()
    _WARMUP_S[name] = time.perf_counter() - t0
    return _WARMUP_S[name]


def warmup_seconds() -> dict[str, float]:
    """Seconds each kernel family took to compile or load in this process."""
    return dict(_WARMUP_S)
