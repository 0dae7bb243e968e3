"""Long runs: 2 simulated hours at 450 veh/h/lane per strategy, in a fresh process each.

    python benchmarks/long_run.py [--duration 7200] [--strategies fifo,dr,...]

Prints per strategy: peak RSS of the run's process (MiB), CAVs crossed, collisions,
and the median decision time in the first and in the last 10 simulated minutes
(replanning instants for time-driven strategies), also compared at equal numbers of
CAVs in the zone (decision time depends on that, not on how long the run has gone).
Medians: a sub-millisecond decision preempted by another process would dominate a mean.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd

CHILD = """
import resource, sys, json
from pathlib import Path
from cavsumo.config import DemandConfig, RunConfig, Scenario
from cavsumo.pipeline import run_scenario
name, duration, out = sys.argv[1], float(sys.argv[2]), Path(sys.argv[3])
sc = Scenario(run=RunConfig(duration_s=duration, seed=1), demand=DemandConfig(rates_veh_h=(450.0,) * 4)).replace(
    strategy=name
)
res = run_scenario(sc, out_dir=out)
print(json.dumps({"peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=7200.0)
    ap.add_argument("--strategies", default="fifo,modified-fifo,dr,exact,mcts")
    args = ap.parse_args()
    print(
        "strategy,peak_rss_mib,crossed,collisions,decision_ms_first_10min,decision_ms_last_10min,"
        "same_n_first_ms,same_n_last_ms,cavs_in_zone_first,cavs_in_zone_last,wall_s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.strategies.split(","):
            out = Path(tmp) / name
            proc = subprocess.run(
                [sys.executable, "-c", CHILD, name, str(args.duration), str(out)], capture_output=True, text=True
            )
            if proc.returncode != 0:
                print(f"{name},failed: {proc.stderr.strip().splitlines()[-1]}")
                continue
            rss = json.loads(proc.stdout.strip().splitlines()[-1])["peak_rss_mib"]
            s = json.loads((out / "summary.json").read_text())
            dec = pd.read_csv(out / "decisions.csv")
            if (dec["reason"] == "period").any():
                dec = dec[dec["reason"] == "period"]
            a, b = dec[dec["t_s"] < 600], dec[dec["t_s"] >= args.duration - 600]
            first, last = a["wall_ms"].median(), b["wall_ms"].median()
            # the same comparison at equal zone occupancy: mean over the CAV counts seen in both windows
            common = sorted(set(a["n_vehicles"]) & set(b["n_vehicles"]))
            fa = a[a["n_vehicles"].isin(common)].groupby("n_vehicles")["wall_ms"].median().mean()
            fb = b[b["n_vehicles"].isin(common)].groupby("n_vehicles")["wall_ms"].median().mean()
            print(
                f"{name},{rss:.0f},{s['vehicles_crossed']},{s['collisions']},{first:.3f},{last:.3f},{fa:.3f},{fb:.3f},"
                f"{a['n_vehicles'].mean():.1f},{b['n_vehicles'].mean():.1f},{s['wall_s']:.0f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
