"""What every number a run writes means: one table of measure definitions and units.

`FILES` maps each output file of a run directory (summary.json, vehicles.csv, decisions.csv,
headways.csv) to its measures in file order: name, unit, definition and, for the measures the
reports show, a short label. `MEASURES` is the summary.json part by name (its fields are also
the columns of a sweep's results.csv). The run directory gets the table as `measures.json`
(`measures_json`), the reports take their headers and legend from it (`heading`, `legend`),
and docs/measures.md holds it as markdown tables (`markdown_tables`; `python -m
cavsumo.metrics.definitions` prints them, tests/test_measures_doc.py checks the page).

Conventions: times ending in `_s` in vehicles.csv and decisions.csv are absolute simulation
times (s from the start) unless the name says otherwise (`delay_s`, `travel_time_s`, ...);
"crossed" CAVs are those that reached the stop line before the end of the run, and the means
and spreads of summary.json are over them; σ ("sigma") is the earliest stop-line arrival from
the state at control-zone entry, accelerating at a_max up to v_max, then cruising (terminal
speed free; docs/model.md "Bounds").
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

DOC = "docs/measures.md"
# units that a heading does not repeat (a count or a name says what it is)
_SILENT_UNITS = ("count", "text", "id", "index", "true/false", "integer")


@dataclass(frozen=True)
class Measure:
    """One measure: its key or column, unit, definition and (reported ones) a short label."""

    name: str
    unit: str
    definition: str
    label: str = ""


def _m(name: str, unit: str, definition: str, label: str = "") -> Measure:
    return Measure(name, unit, " ".join(definition.split()), label)


NOTES = f'see {DOC} "Reading the safety monitors"'
SIGMA = "σ (the earliest stop-line arrival at v_max and a_max from the zone-entry state)"

SUMMARY = (
    _m("strategy", "text", "Crossing-sequence strategy: its registered name or `module:Class`."),
    _m("controller", "text", "Controller that turns the planned arrivals into accelerations."),
    _m("seed", "integer", "Root seed of the run: SUMO's `--seed`, the demand and the strategy's random numbers."),
    _m("duration_s", "s", "Simulated time of the run (`[run] duration_s`)."),
    _m(
        "vehicles_crossed",
        "count",
        "CAVs that entered their control zone and reached the stop line (the conflict-zone entry) before the end "
        "of the run. The per-CAV means and spreads of summary.json are over these CAVs.",
        "CAVs crossed",
    ),
    _m(
        "vehicles_uncrossed",
        "count",
        "CAVs that entered their control zone but had not reached the stop line at the end (still in the zone, "
        "or removed by SUMO before it).",
    ),
    _m(
        "vehicles_not_inserted",
        "count",
        "CAVs whose intended depart came before the end but that never entered the network: still in SUMO's "
        "insertion backlog or in the runner's feasible-admission queue (the point queue) at the end.",
    ),
    _m(
        "mean_delay_s",
        "s",
        f"Mean of `delay_s` = stop-line arrival − {SIGMA}; the paper's written definition.",
        "delay at the stop line",
    ),
    _m(
        "mean_delay_exit_s",
        "s",
        "Mean of `delay_exit_s` = conflict-zone (junction) exit − σ, the same σ: the stop-line delay plus the "
        "time through the junction.",
        "delay to conflict-zone exit",
    ),
    _m(
        "mean_energy",
        "m²/s³",
        "Mean of `energy` = ∫u² dt from control-zone entry to the stop line, u the acceleration SUMO realised "
        "(speed change per step); the paper's energy measure.",
        "energy ∫u² dt",
    ),
    _m(
        "mean_fuel_mg",
        "mg",
        "Mean of `fuel_mg`: SUMO's fuel use (its default passenger-car emission model) over the same interval.",
    ),
    _m(
        "travel_time_mean_s",
        "s",
        "Mean of `travel_time_s` = stop-line arrival − intended depart (the point-queue wait included).",
        "travel time",
    ),
    _m(
        "travel_time_std_s",
        "s",
        "Sample standard deviation (n − 1) of `travel_time_s`: the fairness measure, lower is more even "
        "service (empty with fewer than 2 CAVs).",
        "travel time std",
    ),
    _m(
        "zone_time_mean_s",
        "s",
        "Mean of `zone_time_s` = stop-line arrival − control-zone entry: the paper's travel time in its "
        "fairness experiment.",
        "time in the control zone",
    ),
    _m(
        "zone_time_std_s",
        "s",
        "Sample standard deviation (n − 1) of `zone_time_s`: the paper's fairness spread.",
        "time in the control zone std",
    ),
    _m(
        "queue_wait_mean_s",
        "s",
        "Mean of `queue_wait_s` = control-zone entry − intended depart: the wait in the point queue before the zone.",
    ),
    _m("queue_wait_max_s", "s", "Largest `queue_wait_s`."),
    _m(
        "collisions",
        "count",
        "Collision records SUMO wrote to collisions.xml (junction collision checks on, action warn). Any "
        'collision makes the run `"unsafe"`.',
        "SUMO collisions",
    ),
    _m(
        "min_headway_s",
        "s",
        "Smallest `gap_s` of headways.csv: the least time between two successive CAVs passing one conflict resource.",
    ),
    _m(
        "min_headway_margin_s",
        "s",
        "Smallest `gap_s − required_s` of headways.csv. Zero or above: every headway the schedule asks for was "
        "kept. Slightly negative (about −1e-4 s with `analytic`, down to about −0.13 s with `cbf-qp`, whose "
        f"barrier lags the plan) comes from tracking, not from the schedule, and is no collision by itself; {NOTES}.",
    ),
    _m(
        "arrival_error_max_s",
        "s",
        "Largest absolute `arrival_error_s` (realised minus last planned stop-line arrival).",
    ),
    _m("arrival_error_p99_s", "s", "99th percentile of the absolute `arrival_error_s`."),
    _m(
        "arrival_within_0_1s_share",
        "share (0–1)",
        "Share of crossed CAVs whose absolute `arrival_error_s` is at most 0.1 s.",
    ),
    _m("decisions", "count", "Strategy decisions (rows of decisions.csv)."),
    _m(
        "decision_ms_mean",
        "ms",
        "Mean wall-clock time of one strategy decision (`wall_ms` of decisions.csv); depends on the machine.",
        "decision time",
    ),
    _m("decision_ms_max", "ms", "Longest strategy decision (wall clock); depends on the machine."),
    _m(
        "sequences_mean",
        "count",
        "Mean number of complete crossing sequences a decision evaluated (`sequences_evaluated`; 1 for FIFO).",
        "sequences per decision",
    ),
    _m(
        "infeasible_plans",
        "count",
        "Planned arrivals the controller could not meet from the CAV's state; the closest feasible arrival was "
        "used instead.",
    ),
    _m(
        "min_rear_gap_m",
        "m",
        "Smallest bumper-to-bumper gap between a planned CAV in its zone and the CAV ahead on its lane, over every "
        "step. The planned standstill gap is SUMO's min gap + 0.5 m (3 m by default); SUMO counts a collision "
        "below the min gap (2.5 m). Empty if no CAV ever had a leader.",
    ),
    _m(
        "max_accel_mps2",
        "m/s²",
        "Largest acceleration SUMO realised for a CAV in its control zone (speed change per step over the step), "
        "over every CAV and step: never above the vehicle's a_max (3 m/s² by default). Empty if no CAV was "
        "controlled for two steps.",
    ),
    _m(
        "min_rear_barrier_m",
        "m",
        "Smallest rear-end barrier b = gap − min gap − φ·v over the same pairs and steps (φ: the controller's time "
        "gap, cbf-qp's `phi`, or 1.8 s for a controller without one such as `analytic`). A monitor of cbf-qp's "
        f"1.8 s time-gap rule; {NOTES}.",
    ),
    _m(
        "rear_barrier_violations",
        "count",
        "CAV-steps with b below −0.05 m, i.e. a CAV closer behind its leader than the CBF time gap φ. Not a "
        "collision: `cbf-qp` keeps it at 0; `analytic` does not plan for it (it keeps a 3 m standstill gap and a "
        f"braking reserve instead), so thousands of steps are normal there; {NOTES}.",
    ),
    _m(
        "cbf_infeasible",
        "count",
        "Controller steps whose constraints conflicted, so the controller fell back (cbf-qp: speed CBFs dropped, "
        "braking as the rear-end CBF asks); 0 for `analytic`.",
    ),
    _m(
        "tracking_replans",
        "count",
        "Plans re-solved to the same arrival because the CAV was more than 0.1 m off its planned position (e.g. "
        "held back by the CBF or a safety cut); one that kept its plan behind an unchanged leader plan waits up "
        'to 0.5 s before the next ([controllers.md](controllers.md) "Tracking").',
    ),
    _m(
        "safety_interventions",
        "count",
        "CAV-steps in which the last line of defence cut the commanded speed so that the CAV could still stop "
        "behind the vehicle ahead on its path if that one braked fully. 0 with sound plans.",
        "safety interventions",
    ),
    _m(
        "rear_end_plans",
        "count",
        "Plans put on the leader's shadow (the constrained arc that keeps the rear-end constraint behind a "
        "same-lane leader).",
    ),
    _m(
        "rear_end_unresolved",
        "count",
        "Plans left unconstrained because no arc behind the leader met the planned arrival (the safety check "
        "then guards the gap).",
    ),
    _m(
        "vehicles_lost",
        "count",
        "CAVs SUMO removed while controlled (teleport, removal by another client, a route ending early).",
    ),
    _m(
        "vehicles_uncontrolled",
        "count",
        "CAVs that reached the junction (or left the network) without ever being controlled: never on a lane "
        "of their movement inside the zone. 0 in a sound run.",
    ),
    _m(
        "admission",
        "text",
        'The point queue used: "insertion" (SUMO\'s insertion backlog) or "feasible" (the runner admits a CAV '
        "only when it can be served).",
    ),
    _m(
        "admission_late",
        "count",
        "Feasible admission only: CAVs SUMO inserted more than 1.5 steps after the step they were admitted for.",
    ),
    _m(
        "plans_rejected",
        "count",
        "Strategy plans that put a CAV past its latest arrival; the current plan with the new CAVs appended was "
        "kept instead.",
    ),
    _m(
        "slots_lost",
        "count",
        "CAVs sequenced again because they could not keep their planned arrival after the last line of defence "
        "cut their speed (traffic past the junction holds them), counting the planned CAVs behind them on their "
        "lanes. 0 in a one-junction run with sound plans; spillback past the junction causes them in a network "
        "run.",
    ),
    _m(
        "restarts",
        "count",
        "Of `slots_lost`, the CAVs that lost their slot too close to the stop line to reach the crossing speed: "
        "they cross slower, reserving every resource of their path until they have cleared the junction.",
    ),
    _m("steps", "count", "Simulation steps run."),
    _m(
        "loop_wall_s",
        "s",
        "Wall-clock time of the step loop (SUMO, strategy, controller); depends on the machine.",
    ),
    _m(
        "sumo_wall_s",
        "s",
        "Of `loop_wall_s`, the time inside SUMO's own simulation steps; the rest is cavsumo's work and its "
        "calls into SUMO between steps. Depends on the machine.",
    ),
    _m("emergency_brakes", "count", 'SUMO\'s "performs emergency braking" warnings in sumo.log.'),
    _m(
        "wall_s",
        "s",
        "Wall-clock time of the whole run (network, demand, loop, measures) up to the summary; depends on the machine.",
    ),
    _m(
        "kernel_warmup_s",
        "s",
        "Wall-clock time this run spent compiling or loading numba kernels (0 when the process had them warm).",
    ),
    _m("sumo_version", "text", "Version of the SUMO that simulated (libsumo)."),
    _m(
        "sumo_tools_version",
        "text",
        "Version of the SUMO tools that built the network and routes (eclipse-sumo: netconvert, duarouter); "
        "libsumo's wheel can lag behind.",
    ),
    _m("cavsumo_version", "text", "cavsumo version."),
    _m(
        "status",
        "text",
        '"complete"; "unsafe" (SUMO saw a collision); "partial" (interrupted by Ctrl-C, results so far); '
        '"failed" (SUMO error, results so far).',
    ),
    _m("error", "text", "Why a run is partial or failed (empty otherwise)."),
    _m("collisions_where", "text", "Lane, time and vehicles of the first three collisions (empty without one)."),
)

VEHICLES = (
    _m("vehicle_id", "id", "SUMO vehicle id (`<flow>.<k>`)."),
    _m("approach", "text", "Approach the CAV came from (N, E, S, W on the generated cross)."),
    _m("movement", "text", "Approach and turn, e.g. `N-left`."),
    _m("turn", "text", "left, straight or right."),
    _m(
        "t_depart_intended_s",
        "s",
        "Intended depart: when the CAV arrived at the point queue (SUMO's depart minus its depart delay, or the "
        "arrival drawn for the runner's queue).",
    ),
    _m("t_enter_zone_s", "s", "Control-zone entry: the step the CAV was taken into control."),
    _m(
        "t_arrive_s",
        "s",
        "Stop-line arrival (the conflict-zone entry), interpolated within the ballistic step; empty if not crossed.",
    ),
    _m(
        "t_exit_s",
        "s",
        "Conflict-zone exit: the CAV's front reaches the end of its path through the junction (interpolated).",
    ),
    _m(
        "sigma_s",
        "s",
        "σ: the earliest possible stop-line arrival from the zone-entry state, accelerating at a_max up to v_max, "
        "then cruising (terminal speed free). The delay reference.",
    ),
    _m(
        "sigma_hat_s",
        "s",
        "σ̂: the earliest arrival at the crossing speed (bang–cruise–bang), the earliest a strategy may plan by "
        "default.",
    ),
    _m("delay_s", "s", "`t_arrive_s − sigma_s`."),
    _m("energy", "m²/s³", "∫u² dt from control-zone entry to the stop line (u: the acceleration SUMO realised)."),
    _m("fuel_mg", "mg", "SUMO's fuel use (default passenger car) over the same interval."),
    _m("travel_time_s", "s", "`t_arrive_s − t_depart_intended_s` (the point-queue wait included)."),
    _m("crossed", "true/false", "Reached the stop line before the end of the run."),
    _m("t_planned_s", "s", "Last planned stop-line arrival (the end of the CAV's last trajectory)."),
    _m("arrival_error_s", "s", "`t_arrive_s − t_planned_s`."),
    _m("plan_changes", "count", "Decisions that changed the CAV's planned arrival (its first plan not counted)."),
    _m("delay_exit_s", "s", "`t_exit_s − sigma_s`."),
    _m("zone_time_s", "s", "`t_arrive_s − t_enter_zone_s`: time in the control zone."),
    _m("queue_wait_s", "s", "`t_enter_zone_s − t_depart_intended_s`: wait in the point queue before the zone."),
)

DECISIONS = (
    _m("t_s", "s", "Simulation time of the decision."),
    _m(
        "reason",
        "text",
        "arrival (a CAV entered the zone), period (a replanning instant) or late (a CAV could not keep its "
        "planned arrival and is sequenced again).",
    ),
    _m("n_vehicles", "count", "Controlled CAVs in the snapshot (in the zone or the junction), new ones included."),
    _m("wall_ms", "ms", "Wall-clock time of the strategy's `plan` call; depends on the machine."),
    _m("sequences_evaluated", "count", "Complete crossing sequences the strategy evaluated for this decision."),
    _m(
        "objective_s",
        "s",
        "J = Σ (a_i − σ_i) of the plan applied, over the CAVs not yet in the junction (a_i: planned arrivals).",
    ),
)

HEADWAYS = (
    _m("resource", "index", "Conflict resource (index in the run's conflict model)."),
    _m("leader", "id", "CAV that passed the resource first."),
    _m("follower", "id", "The next CAV to pass it."),
    _m(
        "gap_s",
        "s",
        "Time between the two passages (each CAV's front at the resource's offset along its path, interpolated).",
    ),
    _m(
        "required_s",
        "s",
        "Headway required after the leader: the larger of the `[headway]` value for its turn and its body clearance.",
    ),
)

FILES: dict[str, tuple[Measure, ...]] = {
    "summary.json": SUMMARY,
    "vehicles.csv": VEHICLES,
    "decisions.csv": DECISIONS,
    "headways.csv": HEADWAYS,
}
MEASURES: dict[str, Measure] = {m.name: m for m in SUMMARY}
# summary fields that the reports tabulate (sweep tables and figures, the paper's tables, safety totals)
REPORTED = (
    "mean_delay_s",
    "mean_delay_exit_s",
    "mean_energy",
    "travel_time_mean_s",
    "travel_time_std_s",
    "zone_time_mean_s",
    "zone_time_std_s",
    "vehicles_crossed",
    "collisions",
    "safety_interventions",
    "decision_ms_mean",
    "sequences_mean",
)


def measure(name: str, file: str = "summary.json") -> Measure:
    """The definition of a summary field (or of a column of `file`)."""
    for m in FILES[file]:
        if m.name == name:
            return m
    raise KeyError(f"{file} has no measure {name!r} (see {DOC})")


def unit(name: str, file: str = "summary.json") -> str:
    return measure(name, file).unit


def heading(name: str, file: str = "summary.json") -> str:
    """A table header or axis label: the measure's label (or name) with its unit, e.g. 'delay at the stop line (s)'."""
    m = measure(name, file)
    text = m.label or m.name
    return text if m.unit in _SILENT_UNITS else f"{text} ({m.unit})"


def where(name: str, file: str) -> str:
    """Where a measure appears: its file, results.csv for the summary's, and the reports."""
    if file != "summary.json":
        return file
    return "summary.json, results.csv" + (", report" if name in REPORTED else "")


def legend(names: Iterable[str | tuple[str, str]]) -> list[str]:
    """Markdown lines defining the measures a report shows, one bullet each with its unit: summary
    fields by name, columns of another file as (file, name)."""
    lines = [f"What the numbers are (every measure of a run, with its unit: {DOC}):", ""]
    for entry in names:
        file, name = entry if isinstance(entry, tuple) else ("summary.json", entry)
        m = measure(name, file)
        where_ = "" if file == "summary.json" else f" of {file}"
        lines.append(f"- **{heading(name, file)}** (`{name}`{where_}): {m.definition}")
    return lines + [""]


def measures_json() -> dict:
    """The table for a run directory's measures.json: per file, each measure's unit and definition."""
    return {
        "about": f"What each number of this run directory means (cavsumo {DOC}).",
        "sigma": SIGMA,
        "files": {f: {m.name: {"unit": m.unit, "definition": m.definition} for m in ms} for f, ms in FILES.items()},
    }


def markdown_tables() -> str:
    """docs/measures.md's tables: one per file, rows `| name | definition | unit | where |`."""
    out: list[str] = []
    for file, ms in FILES.items():
        out += [f"### {file}", "", "| measure | definition | unit | where |", "|---|---|---|---|"]
        out += [f"| `{m.name}` | {m.definition} | {m.unit} | {where(m.name, file)} |" for m in ms]
        out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    print(markdown_tables(), end="")
