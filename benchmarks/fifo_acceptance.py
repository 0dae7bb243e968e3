"""Issue-2 acceptance figures: FIFO + analytic at 450 veh/h/lane, 1200 s, seeds 1-3.

Prints, per seed: collisions, CAVs entered before 1100 s that did not cross, the
arrival-tracking error distribution (realised stop-line arrival minus last plan),
and the smallest observed gap between two CAVs at one conflict resource.

    python benchmarks/fifo_acceptance.py [--rate 450] [--duration 1200] [--seeds 1,2,3]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from cavsumo.config import DemandConfig, RunConfig, Scenario
from cavsumo.pipeline import run_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=450.0)
    ap.add_argument("--duration", type=float, default=1200.0)
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--strategy", default="fifo")
    args = ap.parse_args()
    print(
        "seed,crossed,collisions,entered_before_end-100_uncrossed,err_p50_s,err_p99_s,err_max_s,share_within_0.1s,"
        "min_headway_s,min_margin_s,mean_delay_s,mean_energy,wall_s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for seed in (int(s) for s in args.seeds.split(",")):
            sc = Scenario(
                run=RunConfig(duration_s=args.duration, seed=seed), demand=DemandConfig(rates_veh_h=(args.rate,) * 4)
            )
            sc = sc.replace(strategy=args.strategy)
            res = run_scenario(sc, out_dir=Path(tmp) / f"s{seed}")
            v, s = res.vehicles, res.summary
            crossed = v[v["crossed"]]
            err = crossed["arrival_error_s"].abs().to_numpy()
            late = int((~v[v["t_enter_zone_s"] < args.duration - 100]["crossed"]).sum())
            print(
                f"{seed},{len(crossed)},{s['collisions']},{late},{np.percentile(err, 50):.2e},"
                f"{np.percentile(err, 99):.2e},{err.max():.2e},{(err <= 0.1).mean():.4f},{s['min_headway_s']:.4f},"
                f"{s['min_headway_margin_s']:.2e},"
                f"{s['mean_delay_s']:.3f},{s['mean_energy']:.4f},{s['wall_s']:.2f}"
            )


if __name__ == "__main__":
    main()
