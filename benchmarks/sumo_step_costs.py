"""What SUMO's own step costs with what a cavsumo run adds around it (docs/measurements.md
"Network runs").

    python benchmarks/sumo_step_costs.py [--duration 1200] [--repeat 2]

The network benchmark's demand (`cavsumo bench network`: grid6, every junction, 300 veh/h per
origin) is built once through cavsumo, then simulated by bare SUMO through libsumo once per mode,
the modes alternating, `--repeat` rounds:

- `bare`: SUMO's steps alone.
- `influenced`: every vehicle gets a TraCI influencer at its departure (`setSpeed(-1)`, which
  leaves its driving to SUMO), as every CAV of a run has.
- `calls`: after every step every vehicle's speed, odometer, fuel rate and leader within 200 m
  are read through libsumo's calls (the step loop's reads).
- `subscriptions`: the same four values subscribed at each departure and read with
  `getAllSubscriptionResults` (SUMO computes them inside its step).
- `busy`: no calls, but about as much Python work between steps as a run's step loop does
  (reading `BUSY_READS` objects scattered over a large list: about 0.17 ms a step here, as the
  benchmark run spends between its steps): what
  the memory that work touches costs SUMO's next step (its data is no longer in the CPU caches).

Prints the machine, then per mode the time inside SUMO's steps, the time reading, and the
vehicle steps (the same in every mode: no mode changes how the vehicles drive). The sums of the
values read both ways are printed too: equal, the two ways read the same SUMO.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

MODES = ("bare", "influenced", "calls", "subscriptions", "busy")
BUSY_READS = 400  # objects read between two steps in the `busy` mode


class _Item:
    __slots__ = ("a", "b")

    def __init__(self, k: int) -> None:
        self.a, self.b = float(k), 2.0 * k


def simulate(mode: str, *, net: Path, routes: Path, out_dir: Path, step_s: float, duration_s: float) -> dict:
    """One bare SUMO run in `mode`: seconds in the steps and reading, vehicle steps, sum read."""
    import libsumo
    from libsumo import constants as tc

    from cavsumo.sim import sumo

    out_dir.mkdir()
    sumo.start(net=net, routes=routes, out_dir=out_dir, step_s=step_s, seed=1, duration_s=duration_s)
    V, sim = libsumo.vehicle, libsumo.simulation
    watched = (tc.VAR_SPEED, tc.VAR_DISTANCE, tc.VAR_FUELCONSUMPTION, tc.VAR_LEADER)
    steps = reads = total = 0.0
    vehicle_steps = 0
    clock = time.perf_counter
    items = [_Item(k) for k in range(200_000)] if mode == "busy" else []
    at = 0
    try:
        for _ in range(int(round(duration_s / step_s))):
            s0 = clock()
            sumo.step()
            steps += clock() - s0
            vehicle_steps += V.getIDCount()
            r0 = clock()
            if mode == "influenced":
                for vid in sim.getDepartedIDList():
                    V.setSpeed(vid, -1)
            elif mode == "calls":
                for vid in V.getIDList():
                    lead = V.getLeader(vid, 200.0)  # None: no leader (SUMO's ("", -1))
                    gap = lead[1] if lead else -1.0
                    total += V.getSpeed(vid) + V.getDistance(vid) + V.getFuelConsumption(vid) + gap
            elif mode == "subscriptions":
                for vid in sim.getDepartedIDList():
                    V.subscribe(vid, watched, parameters={tc.VAR_LEADER: 200.0})
                for got in V.getAllSubscriptionResults().values():
                    gap = got[tc.VAR_LEADER][1]
                    total += got[tc.VAR_SPEED] + got[tc.VAR_DISTANCE] + got[tc.VAR_FUELCONSUMPTION] + gap
            elif mode == "busy":
                for _ in range(BUSY_READS):
                    item = items[at]
                    total += item.a * item.b
                    at = (at + 9973) % len(items)
            reads += clock() - r0
    finally:
        sumo.close()
    return {"steps_s": steps, "reads_s": reads, "vehicle_steps": vehicle_steps, "sum": total}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1200.0, help="simulated time (s)")
    ap.add_argument("--repeat", type=int, default=2, help="rounds of all modes, alternating")
    args = ap.parse_args()
    from cavsumo.bench import machine_info, network_demand

    print(machine_info())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        net, routes, step_s = network_demand(tmp, args.duration)
        for k in range(args.repeat):
            for mode in MODES:
                got = simulate(
                    mode, net=net, routes=routes, out_dir=tmp / f"{mode}{k}", step_s=step_s, duration_s=args.duration
                )
                print(
                    f"round {k + 1} {mode:>13}: steps {got['steps_s']:.3f} s, reading {got['reads_s']:.3f} s, "
                    f"{got['vehicle_steps']} vehicle steps"
                    + (f", sum read {got['sum']:.3f}" if mode in ("calls", "subscriptions") else ""),
                    flush=True,
                )


if __name__ == "__main__":
    main()
