"""Strategies on real junctions: the hand-made OSM town and SUMO's Ingolstadt network.

    python benchmarks/osm_junctions.py [--out docs/figures] [--duration 600]

Draws each junction (its lanes and the movements through it) and prints one row per
(junction, strategy): CAVs crossed, collisions, arrivals within 0.1 s of the plan,
mean delay and energy, decision time.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import sumo as sumo_pkg  # noqa: E402
import sumolib  # noqa: E402

from cavsumo.config import DemandConfig, NetworkConfig, PluginConfig, RunConfig, Scenario  # noqa: E402
from cavsumo.network import osm  # noqa: E402
from cavsumo.network.reader import load_intersection  # noqa: E402
from cavsumo.pipeline import run_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
INGOLSTADT = Path(sumo_pkg.__file__).parent / "tools" / "game" / "fkk_in" / "ingolstadt.net.xml.gz"


def draw(net_path: Path, junction: str, path: Path, title: str) -> None:
    """The network around the junction, and the movements' centre lines through it."""
    with tempfile.TemporaryDirectory() as tmp:
        patched = osm.signal_free(net_path, junction, Path(tmp))
        net = sumolib.net.readNet(str(patched), withInternal=True)
        model = load_intersection(patched, junction)
    cx, cy = net.getNode(junction).getCoord()[:2]
    fig, ax = plt.subplots(figsize=(6, 6))
    for edge in net.getEdges(withInternal=False):
        for lane in edge.getLanes():
            xs, ys = zip(*lane.getShape())
            ax.plot(xs, ys, color="0.6", lw=1)
    for m in model.movements:
        xs, ys = zip(*m.shape)
        ax.plot(
            xs, ys, lw=1.2, color={"left": "tab:red", "straight": "tab:blue", "right": "tab:green"}.get(m.turn, "k")
        )
    r = 120
    ax.set(xlim=(cx - r, cx + r), ylim=(cy - r, cy + r), aspect="equal", title=title)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    ap.add_argument("--duration", type=float, default=600.0)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        town = osm.import_osm(ROOT / "tests" / "data" / "small_town.osm", Path(tmp) / "town")
        cases = [
            (town, "1", "town junction 1 (4 arms, 2-lane N/S)", 250.0),
            (town, "5", "town junction 5 (5 arms)", 250.0),
            (town, "9", "town junction 9 (3 arms)", 250.0),
            (INGOLSTADT, "gneJ21", "Ingolstadt gneJ21 (4 arms, 3-5 lanes)", 200.0),
        ]
        print("junction,strategy,crossed,collisions,within_0.1s,mean_delay_s,mean_energy,decision_ms_mean")
        for net, junction, title, rate in cases:
            draw(net, junction, args.out / f"junction_{Path(net).stem.split('.')[0]}_{junction}.png", title)
            for name in ("fifo", "modified-fifo", "dr", "mcts", "exact"):
                sc = Scenario(
                    run=RunConfig(duration_s=args.duration, seed=1),
                    network=NetworkConfig(net=str(net), junction=junction),
                    demand=DemandConfig(rates_veh_h=(rate,) * 4),
                ).replace(strategy=PluginConfig(name))
                s = run_scenario(sc, out_dir=Path(tmp) / f"{junction}-{name}").summary
                print(
                    f"{title.split(' (')[0]},{name},{s['vehicles_crossed']},{s['collisions']},"
                    f"{s['arrival_within_0_1s_share']:.4f},"
                    f"{s['mean_delay_s']:.3f},{s['mean_energy']:.4f},{s['decision_ms_mean']:.3f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
