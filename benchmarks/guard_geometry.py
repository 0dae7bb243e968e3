"""What the junction guard's geometry costs to build, compiled and with its numpy reference
(docs/networks.md "Wall time").

    python benchmarks/guard_geometry.py [--net game/DRT/osm.net.xml] [--repeat 3]

`--net` is relative to SUMO's tools folder. Every junction of the net has its paths' blocks
computed both ways (cavsumo.network.junction_paths.blocks, `compiled` True and False),
alternating, after one warm-up; prints the machine, the junctions and blocks, whether both ways
gave the same blocks, and each way's median seconds for the whole net.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--net", default="game/DRT/osm.net.xml", help="a net under SUMO's tools folder")
    ap.add_argument("--repeat", type=int, default=3, help="timed rounds of each way")
    args = ap.parse_args()
    import sumo

    from cavsumo.bench import machine_info
    from cavsumo.network import kernels
    from cavsumo.network.junction_paths import blocks, junction_paths
    from cavsumo.network.model import VEHICLE_WIDTH
    from cavsumo.network.sumonet import read_net
    from cavsumo.sim.junction_guard import BODY_MARGIN_M

    print(machine_info(), flush=True)
    paths = junction_paths(read_net(Path(sumo.__file__).parent / "tools" / args.net, internal=True))
    kernels.warm()
    times: dict[bool, list[float]] = {True: [], False: []}
    found: dict[bool, list] = {}
    for _ in range(args.repeat):
        for compiled in (True, False):
            t0 = time.perf_counter()
            found[compiled] = [
                blocks(ps, half_width=VEHICLE_WIDTH / 2, margin=BODY_MARGIN_M, compiled=compiled)
                for ps in paths.values()
            ]
            times[compiled].append(time.perf_counter() - t0)
    print(f"junctions: {len(paths)}; blocks: {sum(map(len, found[True]))}; same: {found[True] == found[False]}")
    for compiled, label in ((True, "compiled"), (False, "numpy")):
        print(f"{label:>8}: {statistics.median(times[compiled]):.3f} s")


if __name__ == "__main__":
    main()
