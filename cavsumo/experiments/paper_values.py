"""The numbers printed in the paper (Xu et al., Tables I–III and §V), for side-by-side reports, and
the names of the study's experiments (`cavsumo reproduce` and the report share them)."""

from __future__ import annotations

# (rate veh/h/lane, strategy) -> (average delay s, average energy)
TABLE_I = {
    (90, "mcts"): (2.1770, 0.0253),
    (90, "dr"): (2.1770, 0.0253),
    (90, "modified-fifo"): (2.2353, 0.0399),
    (90, "fifo"): (2.2353, 0.0399),
    (180, "mcts"): (2.4447, 0.0975),
    (180, "dr"): (2.4634, 0.0849),
    (180, "modified-fifo"): (2.5822, 0.1077),
    (180, "fifo"): (2.5822, 0.1077),
    (270, "mcts"): (2.6552, 0.2186),
    (270, "dr"): (2.7270, 0.1376),
    (270, "modified-fifo"): (3.1263, 0.2586),
    (270, "fifo"): (3.1263, 0.2586),
    (360, "mcts"): (3.2535, 0.6379),
    (360, "dr"): (3.4248, 0.3578),
    (360, "modified-fifo"): (4.4207, 0.6980),
    (360, "fifo"): (4.4145, 0.6973),
    (450, "mcts"): (4.0706, 0.9212),
    (450, "dr"): (4.4325, 0.7664),
    (450, "modified-fifo"): (6.6261, 2.0094),
    (450, "fifo"): (6.3254, 1.8600),
}
TABLE_II = {
    (90, "mcts"): (2.1934, 0.0724),
    (90, "dr"): (2.1934, 0.0724),
    (90, "modified-fifo"): (2.2276, 0.0950),
    (90, "fifo"): (3.0406, 1.0353),
    (180, "mcts"): (2.4491, 0.1925),
    (180, "dr"): (2.4592, 0.1817),
    (180, "modified-fifo"): (2.6281, 0.2582),
    (180, "fifo"): (3.9139, 1.8821),
    (270, "mcts"): (2.6569, 0.3697),
    (270, "dr"): (2.7529, 0.4375),
    (270, "modified-fifo"): (3.0658, 0.5392),
    (270, "fifo"): (4.6047, 2.7749),
    (360, "mcts"): (3.2322, 0.9428),
    (360, "dr"): (3.4250, 0.9020),
    (360, "modified-fifo"): (4.5203, 1.1992),
    (360, "fifo"): (5.9534, 3.7580),
    (450, "mcts"): (3.8585, 2.3008),
    (450, "dr"): (4.2526, 1.5560),
    (450, "modified-fifo"): (6.4420, 2.3650),
    (450, "fifo"): (8.5438, 5.5766),
}
# rate set "N,E,S,W" (lanes 1-4) -> strategy -> (delay, energy)
TABLE_III = {
    ("180,360,180,360", "mcts"): (2.5275, 0.1260),
    ("180,360,180,360", "dr"): (2.5361, 0.1107),
    ("180,360,180,360", "modified-fifo"): (2.9188, 0.2076),
    ("180,360,180,360", "fifo"): (2.9188, 0.2076),
    ("225,450,225,450", "mcts"): (3.0165, 0.3447),
    ("225,450,225,450", "dr"): (3.0959, 0.2503),
    ("225,450,225,450", "modified-fifo"): (3.7916, 0.4511),
    ("225,450,225,450", "fifo"): (3.7916, 0.4511),
    ("180,270,360,450", "mcts"): (2.7212, 0.2260),
    ("180,270,360,450", "dr"): (2.7793, 0.1566),
    ("180,270,360,450", "modified-fifo"): (3.3132, 0.3017),
    ("180,270,360,450", "fifo"): (3.3132, 0.3017),
    ("270,360,450,540", "mcts"): (3.2875, 0.5609),
    ("270,360,450,540", "dr"): (3.4612, 0.3628),
    ("270,360,450,540", "modified-fifo"): (4.9855, 0.9128),
    ("270,360,450,540", "fifo"): (4.9809, 0.9188),
}
# §V, 0.5 veh/s per lane: strategy -> (mean travel time s, standard deviation s)
FAIRNESS = {"dr": (39.06, 6.65), "fifo": (42.27, 3.41)}

PAPER_STRATEGIES = ("mcts", "dr", "modified-fifo", "fifo")
# the study's experiments: sweep files in scenarios/paper/, directories `cavsumo reproduce` writes
PAPER_SWEEPS = (
    "table1",
    "table2",
    "ew_short",
    "table3",
    "computation_time",
    "fairness",
    "dr_alpha",
    "mcts_beta",
    "trajectories",
)
