"""What one CAV step of `Planner.control` costs, at the states of the network benchmark's run
(docs/networks.md "Wall time").

    python benchmarks/control_step_cost.py [--duration 1200] [--every 25] [--calls 100]

The run is `cavsumo bench network`'s (grid6, every junction under DR, 300 veh/h per origin).
Every `--every` simulated seconds after the first 300 s, each junction with CAVs has its
`Planner.control` called `--calls` times over at that state, outside SUMO's step (so with warm
caches), three ways: with `safe_speed` reduced to its `getLeader` call, with no `safe_speed` at
all, and as it is (last, so that SUMO keeps the speeds the loop would set). Prints the machine,
the mean CAVs a call, and each way's cost per CAV and per call.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1200.0, help="simulated time (s)")
    ap.add_argument("--every", type=float, default=25.0, help="simulated seconds between two timings")
    ap.add_argument("--calls", type=int, default=100, help="calls of Planner.control per junction and timing")
    args = ap.parse_args()
    from cavsumo.bench import machine_info, network_scenario
    from cavsumo.config import sumo_net
    from cavsumo.pipeline import run_scenario
    from cavsumo.sim import runner, sumo
    from cavsumo.sim.safety import SAFETY_LOOKAHEAD_M

    print(machine_info(), flush=True)
    ways = ("getLeader only", "no safe_speed", "as it is")
    cost = dict.fromkeys(ways, 0.0)
    tally = {"cavs": 0, "calls": 0}
    every = int(round(args.every * 10))
    step = runner.JunctionControl.step

    def timed(self, t, dt, departed, gone):
        crossed = step(self, t, dt, departed, gone)
        if t < 300.0 or round(t * 10) % every or not self.tracker.active:
            return crossed
        planner, safety = self.planner, self.planner.safety
        get_leader = sumo.vehicle.getLeader

        def leader_only(vid, speed, wanted, dt, t, **kw):
            get_leader(vid, SAFETY_LOOKAHEAD_M)
            return wanted

        for way, stand_in in zip(ways, (leader_only, lambda vid, speed, wanted, dt, t, **kw: wanted, None)):
            if stand_in is not None:
                safety.safe_speed = stand_in  # (an instance attribute: the class's method is untouched)
            t0 = time.perf_counter()
            for _ in range(args.calls):
                planner.control(t, dt)
            cost[way] += time.perf_counter() - t0
            if stand_in is not None:
                del safety.safe_speed
        tally["cavs"] += args.calls * sum(len(q) for q in self.tracker.lane_queue.values())
        tally["calls"] += args.calls
        return crossed

    runner.JunctionControl.step = timed
    try:
        sc = network_scenario(net=sumo_net("grid6"), strategy="dr", rate=300.0, duration_s=args.duration)
        with tempfile.TemporaryDirectory() as tmp:
            run_scenario(sc, out_dir=Path(tmp) / "run")
    finally:
        runner.JunctionControl.step = step
    cavs, calls = max(tally["cavs"], 1), max(tally["calls"], 1)
    print(f"calls timed: {tally['calls']}; CAVs a call: {tally['cavs'] / calls:.2f}")
    for way, total in cost.items():
        print(f"{way:>15}: {total / cavs * 1e6:.2f} µs a CAV, {total / calls * 1e6:.2f} µs a call")


if __name__ == "__main__":
    main()
