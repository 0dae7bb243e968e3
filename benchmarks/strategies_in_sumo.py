"""Every strategy in SUMO with the analytic controller: safety, plan tracking, DR's sequences.

    python benchmarks/strategies_in_sumo.py [--rates 90,270,450] [--duration 600] [--seed 1]

Prints one CSV row per (strategy, rate): collisions, CAVs crossed, the share of CAVs
arriving within 0.1 s of their final plan, how many CAVs had their plan changed,
the smallest gap at a resource, mean delay and energy, sequences evaluated per
decision and the mean / max decision time.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from cavsumo.config import DemandConfig, RunConfig, Scenario
from cavsumo.pipeline import run_scenario
from cavsumo.strategies import STRATEGIES


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="90,270,450")
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--strategies", default=",".join(STRATEGIES.names()))
    args = ap.parse_args()
    print(
        "strategy,rate_veh_h,collisions,crossed,within_0.1s,replanned_cavs,min_headway_s,mean_delay_s,"
        "mean_energy,sequences_mean,decision_ms_mean,decision_ms_max,infeasible_plans,wall_s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.strategies.split(","):
            for rate in (float(r) for r in args.rates.split(",")):
                sc = Scenario(
                    run=RunConfig(duration_s=args.duration, seed=args.seed),
                    demand=DemandConfig(rates_veh_h=(rate,) * 4),
                )
                res = run_scenario(sc.replace(strategy=name), out_dir=Path(tmp) / f"{name}-{rate:g}")
                s, v = res.summary, res.vehicles
                crossed = v[v["crossed"]]
                print(
                    f"{name},{rate:g},{s['collisions']},{len(crossed)},{s['arrival_within_0_1s_share']:.4f},"
                    f"{int((crossed['plan_changes'] > 0).sum())},{s['min_headway_s']:.3f},{s['mean_delay_s']:.3f},"
                    f"{s['mean_energy']:.4f},{s['sequences_mean']:.2f},{s['decision_ms_mean']:.3f},{s['decision_ms_max']:.2f},"
                    f"{s['infeasible_plans']},{s['wall_s']:.1f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
