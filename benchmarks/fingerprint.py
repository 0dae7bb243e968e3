"""Fingerprints of seeded runs, to show a refactor changes no behaviour.

    python benchmarks/fingerprint.py > before.json   # on the old code
    python benchmarks/fingerprint.py > after.json    # on the new code
    diff before.json after.json                      # empty: byte-identical outputs

Each case runs one strategy with one controller on the built-in cross (and one on an
asymmetric network); the fingerprint is the SHA-256 of vehicles.csv, headways.csv,
SUMO's tripinfo.xml (without its dated header) and decisions.csv without its wall-clock
column. Budgets are iteration counts, never times, so the runs are deterministic.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

from cavsumo.config import DemandConfig, NetworkConfig, PluginConfig, RunConfig, Scenario, VehicleConfig
from cavsumo.pipeline import run_scenario

PARAMS = {"mcts": (("iterations", 20),), "exact": (("budget_ms", 0.0),)}
CASES = [
    (s, c, r)
    for s in ("fifo", "modified-fifo", "dr", "mcts", "exact")
    for c in ("analytic", "cbf-qp")
    for r in (450.0, 900.0)
]
# feasible admission (the runner's point queue, v_min > 0), also with the entry-speed earliest arrival
ADMISSION_CASES = [("fifo", "analytic", 900.0), ("dr", "cbf-qp", 900.0), ("mcts", "analytic", 700.0)]


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def fingerprint(out: Path) -> dict[str, str]:
    trip = (out / "tripinfo.xml").read_bytes().split(b"-->", 1)[1]
    dec = (out / "decisions.csv").read_text().splitlines()
    head = dec[0].split(",")
    drop = head.index("wall_ms") if "wall_ms" in head else None
    rows = "\n".join(",".join(v for i, v in enumerate(line.split(",")) if i != drop) for line in dec)
    return {
        "vehicles": _digest((out / "vehicles.csv").read_bytes()),
        "headways": _digest((out / "headways.csv").read_bytes()),
        "tripinfo": _digest(trip),
        "decisions": _digest(rows.encode()),
    }


def main() -> None:
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        for i, (strategy, controller, rate) in enumerate(CASES):
            lengths = (250.0,) * 4 if i % 2 == 0 else (250.0, 150.0, 250.0, 100.0)
            sc = Scenario(
                run=RunConfig(duration_s=240.0, seed=7),
                demand=DemandConfig(rates_veh_h=(rate,) * 4),
                network=NetworkConfig(lengths_m=lengths),
            )
            sc = sc.replace(strategy=PluginConfig(strategy, PARAMS.get(strategy, ())), controller=controller)
            res = run_scenario(sc, out_dir=Path(tmp) / str(i))
            result[f"{strategy}/{controller}/{rate:g}/{'sym' if i % 2 == 0 else 'asym'}"] = fingerprint(res.out_dir)
            print(i, file=sys.stderr, end=" ", flush=True)
        for i, (strategy, controller, rate) in enumerate(ADMISSION_CASES):
            sc = Scenario(
                run=RunConfig(duration_s=240.0, seed=5),
                demand=DemandConfig(rates_veh_h=(rate,) * 4),
                vehicle=VehicleConfig(v_min=2.0, earliest_arrival="entry_speed" if i % 2 else "fastest"),
            )
            sc = sc.replace(strategy=PluginConfig(strategy, PARAMS.get(strategy, ())), controller=controller)
            res = run_scenario(sc, out_dir=Path(tmp) / f"adm{i}")
            result[f"{strategy}/{controller}/{rate:g}/admission"] = fingerprint(res.out_dir)
    json.dump(result, sys.stdout, indent=1, sort_keys=True)
    print()


if __name__ == "__main__":
    main()
