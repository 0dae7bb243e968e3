"""Above capacity on the generated cross: collisions and safety interventions for every strategy and controller.

    python benchmarks/safety_queues.py [--rates 800,1800,3600] [--duration 1200] [--seeds 1] [--workers 2]

One CSV row per (rate, controller, strategy, seed): status, SUMO collisions, safety
interventions (the last line of defence overriding a plan), plans on the constrained
arc behind a leader, plans left unconstrained, smallest bumper gap in the zone (m),
smallest headway at a conflict resource (s), CAVs crossed / never inserted, mean delay
and wall time. MCTS and exact run with their 100 ms budgets.
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from cavsumo.bench import machine_info

PARAMS = {"mcts": (("budget_ms", 100),), "exact": (("budget_ms", 100),)}
FIELDS = (
    "status",
    "collisions",
    "safety_interventions",
    "rear_end_plans",
    "rear_end_unresolved",
    "min_rear_gap_m",
    "min_headway_s",
    "vehicles_crossed",
    "vehicles_not_inserted",
    "mean_delay_s",
    "wall_s",
)


def one(job: tuple[float, str, str, int, float, str]) -> str:
    from cavsumo.config import DemandConfig, PluginConfig, RunConfig, Scenario
    from cavsumo.pipeline import run_scenario

    rate, ctrl, strat, seed, duration, tmp = job
    sc = Scenario(
        run=RunConfig(duration_s=duration, seed=seed),
        demand=DemandConfig(rates_veh_h=(rate,) * 4),
        strategy=PluginConfig(strat, PARAMS.get(strat, ())),
        controller=PluginConfig(ctrl),
    )
    s = run_scenario(sc, out_dir=Path(tmp) / f"{rate:g}-{ctrl}-{strat}-{seed}").summary
    vals = [f"{s[k]:.4g}" if isinstance(s[k], float) else str(s[k]) for k in FIELDS]
    return ",".join([f"{rate:g}", ctrl, strat, str(seed), *vals])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="800,1800,3600")
    ap.add_argument("--duration", type=float, default=1200.0)
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--controllers", default="analytic,cbf-qp")
    ap.add_argument("--strategies", default="fifo,modified-fifo,dr,mcts,exact")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"# {machine_info()}")
    print("rate,controller,strategy,seed," + ",".join(FIELDS), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [
            (float(r), c, s, int(seed), args.duration, tmp)
            for r, c, s, seed in itertools.product(
                args.rates.split(","), args.controllers.split(","), args.strategies.split(","), args.seeds.split(",")
            )
        ]
        with ProcessPoolExecutor(args.workers) as pool:
            for line in pool.map(one, jobs):
                print(line, flush=True)


if __name__ == "__main__":
    main()
