"""Every strategy with each controller at saturation: safety monitors and arrival tracking.

    python benchmarks/controllers_in_sumo.py [--rate 450] [--duration 1200] [--seeds 1,2,3]

One CSV row per (controller, strategy, seed): collisions, CAVs crossed, the arrival
error distribution (|realised − final plan|: p50, p99, max, share within 0.1 s), the
smallest bumper-to-bumper gap to the same-lane leader in the zone, the smallest value
of the rear-end barrier x_p − x − φ·v − l (φ = 1.8 s), steps where it was below
−0.05 m, CBF fallbacks, emergency brakes, mean delay, energy and fuel.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from cavsumo.config import DemandConfig, RunConfig, Scenario
from cavsumo.pipeline import run_scenario
from cavsumo.strategies import STRATEGIES


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=450.0)
    ap.add_argument("--duration", type=float, default=1200.0)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--controllers", default="analytic,cbf-qp")
    ap.add_argument("--strategies", default=",".join(STRATEGIES.names()))
    args = ap.parse_args()
    print(
        "controller,strategy,seed,collisions,crossed,err_p50_s,err_p99_s,err_max_s,within_0.1s,min_rear_gap_m,"
        "min_barrier_m,barrier_violation_steps,cbf_infeasible,tracking_replans,emergency_brakes,mean_delay_s,mean_energy,mean_fuel_mg,wall_s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for ctrl in args.controllers.split(","):
            for name in args.strategies.split(","):
                for seed in (int(s) for s in args.seeds.split(",")):
                    sc = Scenario(
                        run=RunConfig(duration_s=args.duration, seed=seed),
                        demand=DemandConfig(rates_veh_h=(args.rate,) * 4),
                    )
                    res = run_scenario(
                        sc.replace(strategy=name, controller=ctrl), out_dir=Path(tmp) / f"{ctrl}-{name}-{seed}"
                    )
                    s, v = res.summary, res.vehicles
                    err = v[v["crossed"]]["arrival_error_s"].abs().to_numpy()
                    print(
                        f"{ctrl},{name},{seed},{s['collisions']},{s['vehicles_crossed']},{np.percentile(err, 50):.1e},"
                        f"{np.percentile(err, 99):.1e},{err.max():.1e},{(err <= 0.1).mean():.4f},"
                        f"{s['min_rear_gap_m']:.2f},{s['min_rear_barrier_m']:.3f},{s['rear_barrier_violations']},"
                        f"{s['cbf_infeasible']},{s['tracking_replans']},{s['emergency_brakes']},"
                        f"{s['mean_delay_s']:.3f},{s['mean_energy']:.4f},{s['mean_fuel_mg']:.0f},{s['wall_s']:.1f}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
