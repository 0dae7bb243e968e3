"""Safety totals over every run of a study: runs, failed and unsafe runs, CAVs crossed, SUMO
collisions and safety interventions, per sweep and overall (the top of every report)."""

from __future__ import annotations

import pandas as pd


def safety_totals(raw: pd.DataFrame) -> dict:
    """Totals over every run of a sweep: runs, failed and unsafe runs, CAVs crossed, SUMO
    collisions and safety interventions (failed runs have no numbers and count 0)."""

    def total(col: str) -> int:
        return int(pd.to_numeric(raw[col], errors="coerce").fillna(0).sum()) if col in raw.columns else 0

    status = raw["status"] if "status" in raw.columns else pd.Series([], dtype=object)
    return {
        "runs": int(len(raw)),
        "failed_runs": int((~status.isin(["complete", "unsafe"])).sum()),
        "unsafe_runs": int((status == "unsafe").sum()),
        "vehicles_crossed": total("vehicles_crossed"),
        "collisions": total("collisions"),
        "safety_interventions": total("safety_interventions"),
    }


def safety_section(per_sweep: dict[str, dict]) -> tuple[list[str], dict]:
    """The markdown table of the safety totals per sweep and overall, and the same as a dict."""
    fields = ("runs", "failed_runs", "unsafe_runs", "vehicles_crossed", "collisions", "safety_interventions")
    total = {f: sum(s[f] for s in per_sweep.values()) for f in fields}
    md = [
        "## Safety across the study",
        "",
        "Totals over every run (failed runs have no numbers): CAVs that crossed, collisions SUMO detected, and the "
        "runner's safety interventions (a commanded speed cut so the CAV could still stop behind the vehicle ahead; "
        "none with sound plans).",
        "",
        "| experiment | runs | failed runs | unsafe runs | CAVs crossed | SUMO collisions | safety interventions |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in list(per_sweep.items()) + [("**total**", total)]:
        md.append(f"| {name} | " + " | ".join(str(s[f]) for f in fields) + " |")
    return md + [""], {"per_sweep": per_sweep, "total": total}
