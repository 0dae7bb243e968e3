"""Per-vehicle and per-run measures from what the loop recorded.

What each column and summary field means, with its unit: `cavsumo.metrics.definitions`
(docs/measures.md).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd

from cavsumo.network.model import IntersectionModel
from cavsumo.sim.runner import RunRecord

VEHICLE_COLUMNS = [
    "vehicle_id",
    "approach",
    "movement",
    "turn",
    "t_depart_intended_s",
    "t_enter_zone_s",
    "t_arrive_s",
    "t_exit_s",
    "sigma_s",
    "sigma_hat_s",
    "delay_s",
    "energy",
    "fuel_mg",
    "travel_time_s",
    "crossed",
    "t_planned_s",
    "arrival_error_s",
    "plan_changes",
    "delay_exit_s",
    "zone_time_s",
    "queue_wait_s",
]
DECISION_COLUMNS = ["t_s", "reason", "n_vehicles", "wall_ms", "sequences_evaluated", "objective_s"]


def vehicles_table(record: RunRecord, model: IntersectionModel) -> pd.DataFrame:
    """One row per CAV that entered the control zone, in order of entry. Two delays against
    σ (the earliest arrival at zone entry): `delay_s` to the stop line (the conflict-zone
    entry, the paper's written definition) and `delay_exit_s` to the conflict-zone exit.
    `travel_time_s` (intended depart to stop line) = `queue_wait_s` (in the point queue,
    before the zone) + `zone_time_s` (zone entry to stop line)."""
    rows = []
    for r in sorted(record.tracked, key=lambda r: (r.t_enter, r.vid)):
        mv = model.movements[r.movement]
        crossed = not math.isnan(r.t_arrive)
        planned = r.planned if r.planned is not None else math.nan
        rows.append(
            (
                r.vid,
                mv.approach,
                f"{mv.approach}-{mv.turn}",
                mv.turn,
                r.t_intended,
                r.t_enter,
                r.t_arrive,
                r.t_exit,
                r.sigma,
                r.sigma_hat,
                r.t_arrive - r.sigma if crossed else math.nan,
                r.energy if crossed else math.nan,
                r.fuel_mg if crossed else math.nan,
                r.t_arrive - r.t_intended if crossed else math.nan,
                crossed,
                planned,
                r.t_arrive - planned if crossed else math.nan,
                r.plan_changes,
                r.t_exit - r.sigma,
                r.t_arrive - r.t_enter if crossed else math.nan,
                r.t_enter - r.t_intended,
            )
        )
    return pd.DataFrame(rows, columns=VEHICLE_COLUMNS)


def decisions_table(record: RunRecord) -> pd.DataFrame:
    return pd.DataFrame(record.decisions, columns=DECISION_COLUMNS)


def headways(record: RunRecord) -> pd.DataFrame:
    """Observed gap between successive CAVs at each resource, with the headway required."""
    if not record.passages:
        return pd.DataFrame(columns=["resource", "leader", "follower", "gap_s", "required_s"])
    df = pd.DataFrame(record.passages, columns=["resource", "t", "vehicle", "clearance"]).sort_values(["resource", "t"])
    out = []
    for z, g in df.groupby("resource", sort=True):
        t = g["t"].to_numpy()
        v = g["vehicle"].to_numpy()
        c = g["clearance"].to_numpy()
        for k in range(1, len(g)):
            out.append((int(z), v[k - 1], v[k], t[k] - t[k - 1], c[k - 1]))
    return pd.DataFrame(out, columns=["resource", "leader", "follower", "gap_s", "required_s"])


def count_collisions(path: Path) -> int:
    """Number of <collision> records SUMO wrote (0 when the file is empty or missing)."""
    if not path.exists() or path.stat().st_size == 0:
        return 0
    try:
        return sum(1 for _ in ET.parse(path).getroot().iter("collision"))
    except ET.ParseError:
        return sum(
            1 for line in path.read_text(encoding="utf-8", errors="replace").splitlines() if "<collision " in line
        )


def collision_records(path: Path) -> list[dict]:
    """SUMO's <collision> records (time, lane, collider, victim, type, speeds) in file order."""
    if not path.exists() or path.stat().st_size == 0:
        return []
    try:
        return [dict(el.attrib) for el in ET.parse(path).getroot().iter("collision")]
    except ET.ParseError:
        return []


def collision_places(records: list[dict], limit: int = 3) -> str:
    """A short 'where' for a warning: the lanes and times of the first collisions."""
    parts = [
        f"{r.get('lane', '?')} at t={r.get('time', '?')} s ({r.get('collider', '?')} into {r.get('victim', '?')})"
        for r in records[:limit]
    ]
    more = f" and {len(records) - limit} more" if len(records) > limit else ""
    return "; ".join(parts) + more


def count_emergency_brakes(log: Path) -> int:
    """SUMO's 'performs emergency braking' warnings in its log."""
    if not log.exists():
        return 0
    with open(log, encoding="utf-8", errors="replace") as fh:
        return sum(1 for line in fh if "emergency braking" in line)


def _f(x: float) -> float | None:
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else float(x)


def summarise(
    *, vehicles: pd.DataFrame, decisions: pd.DataFrame, gaps: pd.DataFrame, record: RunRecord, collisions: int
) -> dict:
    """The per-run numbers of summary.json (means over crossed CAVs; each defined in
    `cavsumo.metrics.definitions.MEASURES`)."""
    crossed = vehicles[vehicles["crossed"].astype(bool)]  # (an empty column is object dtype: not a mask)
    err = crossed["arrival_error_s"].abs().to_numpy()
    tt = crossed["travel_time_s"].to_numpy()
    margin = (gaps["gap_s"] - gaps["required_s"]).to_numpy() if len(gaps) else np.array([])
    return {
        "vehicles_crossed": int(len(crossed)),
        "vehicles_uncrossed": int(len(vehicles) - len(crossed)),
        "vehicles_not_inserted": int(record.not_inserted),
        "mean_delay_s": _f(crossed["delay_s"].mean()) if len(crossed) else None,
        "mean_delay_exit_s": _f(crossed["delay_exit_s"].mean()) if crossed["delay_exit_s"].notna().any() else None,
        "mean_energy": _f(crossed["energy"].mean()) if len(crossed) else None,
        "mean_fuel_mg": _f(crossed["fuel_mg"].mean()) if len(crossed) else None,
        "travel_time_mean_s": _f(float(tt.mean())) if len(tt) else None,
        "travel_time_std_s": _f(float(tt.std(ddof=1))) if len(tt) > 1 else None,
        "zone_time_mean_s": _f(float(crossed["zone_time_s"].mean())) if len(crossed) else None,
        "zone_time_std_s": _f(float(crossed["zone_time_s"].std(ddof=1))) if len(crossed) > 1 else None,
        "queue_wait_mean_s": _f(float(crossed["queue_wait_s"].mean())) if len(crossed) else None,
        "queue_wait_max_s": _f(float(crossed["queue_wait_s"].max())) if len(crossed) else None,
        "collisions": int(collisions),
        "min_headway_s": _f(float(gaps["gap_s"].min())) if len(gaps) else None,
        "min_headway_margin_s": _f(float(margin.min())) if len(margin) else None,
        "arrival_error_max_s": _f(float(err.max())) if len(err) else None,
        "arrival_error_p99_s": _f(float(np.percentile(err, 99))) if len(err) else None,
        "arrival_within_0_1s_share": _f(float((err <= 0.1).mean())) if len(err) else None,
        "decisions": int(len(decisions)),
        "decision_ms_mean": _f(float(decisions["wall_ms"].mean())) if len(decisions) else None,
        "decision_ms_max": _f(float(decisions["wall_ms"].max())) if len(decisions) else None,
        "sequences_mean": _f(float(decisions["sequences_evaluated"].mean())) if len(decisions) else None,
        "infeasible_plans": int(record.infeasible_plans),
        "min_rear_gap_m": _f(record.min_rear_gap_m),
        "max_accel_mps2": _f(max((r.max_accel for r in record.tracked), default=math.nan)),
        "min_rear_barrier_m": _f(record.min_rear_barrier_m),
        "rear_barrier_violations": int(record.barrier_violations),
        "cbf_infeasible": int(record.controller_fallbacks),
        "tracking_replans": int(record.tracking_replans),
        "safety_interventions": int(record.safety_interventions),
        "rear_end_plans": int(record.rear_end_plans),
        "rear_end_unresolved": int(record.rear_end_unresolved),
        "vehicles_lost": int(record.lost),
        "vehicles_uncontrolled": int(record.uncontrolled),
        "admission": record.admission,
        "admission_late": int(record.admission_late),
        "plans_rejected": int(record.plans_rejected),
        "slots_lost": int(record.slots_lost),
        "restarts": int(record.restarts),
        "steps": int(record.steps),
        "loop_wall_s": _f(record.wall_s),
        "sumo_wall_s": _f(record.sumo_wall_s),
    }


TRAJECTORY_COLUMNS = ["t_s", "vehicle_id", "lane", "distance_to_stop_m", "speed"]


def trajectories_table(record: RunRecord) -> pd.DataFrame | None:
    """Every controlled CAV's distance to its stop line and speed per step (if recorded)."""
    if record.trajectories is None:
        return None
    return pd.DataFrame(record.trajectories, columns=TRAJECTORY_COLUMNS)
