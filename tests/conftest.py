"""Suite-wide setup: numba's on-disk cache of the compiled kernels is filled once, before the
xdist workers start. Otherwise, on a clean clone, each worker and each CLI process a test starts
compiles the same kernels at the same time (about a minute of CPU each; docs/measurements.md
"Test suite")."""

from __future__ import annotations

import subprocess
import sys

# two processes, one per core: the exact search's kernels take as long as the others together
WARM = (
    "from cavsumo.scheduling import exact_kernel\nexact_kernel.warm()",
    "from cavsumo.scheduling import kernels\nfrom cavsumo.strategies import mcts_compiled\n"
    "kernels.warm()\nmcts_compiled.warm()",
)


def pytest_configure(config) -> None:
    if hasattr(config, "workerinput") or not config.getoption("numprocesses", None):
        return  # a worker (the controller warmed the cache), or no workers at all
    procs = [subprocess.Popen([sys.executable, "-c", code], cwd=config.rootpath) for code in WARM]
    for p in procs:
        p.wait()  # a failure shows in the tests that use the kernels
