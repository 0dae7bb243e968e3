"""Contract checkers for plug-ins, like Gymnasium's environment checker: run your strategy or
controller through the checks cavsumo applies to its own (docs/strategies.md).

    from cavsumo.testing import check_strategy
    check_strategy(MyStrategy)                      # raises ContractError naming the first breach
    check_strategy("mypkg.mod:MyStrategy", params={"period_s": 1.0})

Snapshots are pure (no SUMO): CAVs on the 4 lanes of a cross with the paper's quadrant
resources, the nearest ones planned (FIFO), a committed prefix, optional finite latest
times and reservations left by CAVs that already crossed.
"""

from __future__ import annotations

import inspect
import math
import random
from typing import Any

from cavsumo.scheduling.schedule import SchedulingProblem, arrival_times, feasible, violations
from cavsumo.strategies.base import ZoneSnapshot, ZoneVehicle, reference_order


class ContractError(AssertionError):
    """A plug-in broke the contract; the message names the case and the breach."""


# the paper's quadrants for a right-hand 4-arm cross: approach -> entry quadrant;
# straight uses 2 quadrants, left 3, right 1, proceeding counter-clockwise
ENTRY = {0: 0, 1: 1, 2: 2, 3: 3}
TURN_QUADRANTS = {"right": 1, "straight": 2, "left": 3}


def quadrant_uses(lane: int, turn: str, crossing_speed: float = 15.0, width: float = 6.4):
    q0 = ENTRY[lane]
    return tuple(((q0 + k) % 4, k * (width / 2) / crossing_speed) for k in range(TURN_QUADRANTS[turn]))


def random_snapshot(rng: random.Random, n: int, *, t: float = 100.0, n_planned: int = 0) -> ZoneSnapshot:
    """n CAVs on 4 lanes at random distances; the first n_planned already have plans."""
    lanes = [rng.randrange(4) for _ in range(n)]
    turns = [rng.choice(["left", "straight", "straight", "right"]) for _ in range(n)]
    dists = sorted(rng.uniform(5, 250) for _ in range(n))
    vehicles, earliest, reference, uses, clearance = [], [], [], [], []
    for i in range(n):
        e = t + dists[i] / 15.0
        vehicles.append(ZoneVehicle(f"v{i}", lanes[i], 0, dists[i], 15.0, t - 1.0, False, False, None))
        earliest.append(e)
        reference.append(e - rng.uniform(0, 2))
        uses.append(quadrant_uses(lanes[i], turns[i]))
        clearance.append(2.5 if turns[i] == "left" else 1.5)
    problem = SchedulingProblem(
        lane=tuple(lanes),
        earliest=tuple(earliest),
        latest=tuple([float("inf")] * n),
        reference=tuple(reference),
        uses=tuple(uses),
        clearance=tuple(clearance),
        rear_headway=1.5,
        fixed=tuple([None] * n),
        counted=tuple([True] * n),
        n_resources=4,
    )
    return ZoneSnapshot(t, "arrival", tuple(vehicles), problem, (), tuple(range(n)))


def contract_snapshot(rng: random.Random, n: int, *, reason: str = "period", tight: bool = False) -> ZoneSnapshot:
    """A coherent snapshot: the nearest CAVs already planned (FIFO), some of them committed,
    the farthest new; optional finite latest times and reservations left by departed CAVs."""
    import dataclasses

    from cavsumo.strategies.base import append_new

    base = random_snapshot(rng, n)
    resource_free = tuple(base.t + rng.uniform(-2.0, 1.0) for _ in range(base.problem.n_resources))
    base = dataclasses.replace(base, problem=dataclasses.replace(base.problem, resource_free=resource_free))
    first = append_new(base)
    planned_at = dict(zip(first.order, first.arrivals))
    n_planned = rng.randrange(0, n + 1)
    p = base.problem
    # commit a prefix of the plan (as the simulation does)
    n_fixed = rng.randrange(0, n_planned + 1) if rng.random() < 0.5 else 0
    fixed: list[float | None] = [planned_at[i] if i < n_fixed else None for i in range(n)]
    latest = list(p.latest)
    if tight:
        for i in range(n):
            if fixed[i] is None and rng.random() < 0.5:
                latest[i] = max(p.earliest[i] + rng.uniform(1.0, 15.0), planned_at[i] if i < n_planned else 0.0)
    vehicles = tuple(
        dataclasses.replace(v, planned=planned_at[i] if i < n_planned else None, committed=fixed[i] is not None)
        for i, v in enumerate(base.vehicles)
    )
    problem = dataclasses.replace(p, fixed=tuple(fixed), latest=tuple(latest))
    return dataclasses.replace(
        base,
        reason=reason,
        vehicles=vehicles,
        problem=problem,
        current_order=tuple(range(n_planned)),
        new=tuple(range(n_planned, n)),
    )


def _build(registry, plugin, params: dict[str, Any] | None, seed: int):
    """An instance of `plugin` (a registered name, "module:Class", or a class)."""
    params = dict(params or {})
    if isinstance(plugin, str):
        return registry.create(plugin, params, seed=seed)
    if registry.base is not None and not (isinstance(plugin, type) and issubclass(plugin, registry.base)):
        raise ContractError(f"{plugin!r} is not a {registry.base.__name__} subclass")
    if "seed" in inspect.signature(plugin.__init__).parameters:
        params["seed"] = seed
    return plugin(**params)


def _same_lane_order_kept(snap: ZoneSnapshot, order) -> bool:
    by_lane: dict[int, list[int]] = {}
    for i in order:
        by_lane.setdefault(snap.problem.lane[i], []).append(i)
    return all(
        [snap.vehicles[i].distance_m for i in m] == sorted(snap.vehicles[i].distance_m for i in m)
        for m in by_lane.values()
    )


def check_strategy(strategy, *, params: dict[str, Any] | None = None, cases: int = 25, seed: int = 7) -> None:
    """The strategy contract on `cases` random snapshots (1–15 CAVs, replanning and arrival
    instants, tight latest times in every other case): a permutation of the zone CAVs, same-lane
    order kept, every headway (also against reservations), committed CAVs at their times,
    times never before the order's earliest schedule, a feasible plan whenever the current
    plan is, and the same plan from a second instance with the same seed."""
    from cavsumo.strategies.base import STRATEGIES

    for case in range(cases):
        rng = random.Random(1000 + case)
        reason = "period" if case % 3 else "arrival"
        snap = contract_snapshot(rng, rng.randrange(1, 16), reason=reason, tight=case % 2 == 1)
        plan = _build(STRATEGIES, strategy, params, seed).plan(snap)
        p = snap.problem
        where = f"case {case} ({p.size} CAVs, {reason})"
        if sorted(plan.order) != list(range(p.size)):
            raise ContractError(f"{where}: the order is not a permutation of the zone CAVs: {plan.order}")
        if len(plan.arrivals) != len(plan.order):
            raise ContractError(f"{where}: {len(plan.arrivals)} arrival times for {len(plan.order)} CAVs")
        if not _same_lane_order_kept(snap, plan.order):
            raise ContractError(f"{where}: the order changes the order of CAVs within a lane")
        earliest = arrival_times(p, plan.order)
        early = [(i, a, b) for i, a, b in zip(plan.order, plan.arrivals, earliest) if a < b - 1e-9]
        if early:
            i, a, b = early[0]
            raise ContractError(f"{where}: CAV {i} is planned at {a:.3f}, before the order allows ({b:.3f})")
        problems = violations(p, plan.order, plan.arrivals)
        if problems:
            raise ContractError(f"{where}: {problems[0]}")
        ref = reference_order(snap)
        if feasible(p, ref, arrival_times(p, ref)) and not feasible(p, plan.order, plan.arrivals):
            raise ContractError(f"{where}: the current plan was feasible, the returned one is not")
        if plan.sequences_evaluated < 1:
            raise ContractError(f"{where}: sequences_evaluated must be >= 1, got {plan.sequences_evaluated}")
        again = _build(STRATEGIES, strategy, params, seed).plan(snap)
        if again != plan:
            raise ContractError(f"{where}: not deterministic: a second instance with the same seed planned differently")


def check_controller(controller, *, params: dict[str, Any] | None = None, cases: int = 20, seed: int = 7) -> None:
    """The controller contract on `cases` random single-CAV plans (no leader) stepped at 0.1 s:
    `plan` reaches the stop line at the requested time, `command` returns finite accelerations
    within the limits, the speed stays in [0, v_max], the CAV arrives within 0.2 s of its plan,
    the same inputs give the same commands, and one that says `tracks_plan` commands exactly the
    plan's speed one step ahead (the loop computes that command without calling it)."""
    from cavsumo.config import VehicleConfig
    from cavsumo.control.base import CONTROLLERS, inline_command
    from cavsumo.control.trajectory import Limits
    from cavsumo.scheduling.bounds import earliest_trackable_arrival, latest_arrival

    vehicle = VehicleConfig()
    limits = Limits(v_min=vehicle.v_min, v_max=vehicle.v_max, a_min=vehicle.a_min, a_max=vehicle.a_max)

    def build():
        params_ = dict(params or {})
        if isinstance(controller, str):
            return CONTROLLERS.create(controller, params_, seed=seed, vehicle=vehicle)
        sig = inspect.signature(controller.__init__).parameters
        extra = {k: v for k, v in (("seed", seed), ("vehicle", vehicle)) if k in sig}
        return controller(**params_, **extra)

    dt = 0.1
    for case in range(cases):
        rng = random.Random(2000 + case)
        distance, speed = rng.uniform(80.0, 250.0), rng.uniform(5.0, vehicle.v_max)
        vc = vehicle.crossing_speed
        lo = earliest_trackable_arrival(
            distance=distance,
            speed=speed,
            crossing_speed=vc,
            v_max=vehicle.v_max,
            a_max=vehicle.a_max,
            a_min=vehicle.a_min,
        )
        hi = latest_arrival(
            distance=distance,
            speed=speed,
            crossing_speed=vc,
            v_min=vehicle.v_min,
            a_max=vehicle.a_max,
            a_min=vehicle.a_min,
        )
        if not (math.isfinite(lo) and hi >= lo):
            continue
        target = lo + rng.uniform(0.0, min(hi - lo, 10.0))
        runs = []
        for _ in range(2):
            ctrl = build()
            traj = ctrl.plan(t0=0.0, distance=distance, speed=speed, arrival_time=target, final_speed=vc, limits=limits)
            t, x, v, accs = 0.0, 0.0, speed, []
            while x < distance and t < target + 30.0:
                a = ctrl.command(
                    t=t,
                    dt=dt,
                    distance=distance - x,
                    speed=v,
                    trajectory=traj,
                    leader_gap=None,
                    leader_speed=None,
                    limits=limits,
                )
                if inline_command(ctrl) and a != (traj.velocity(t + dt) - v) / dt:
                    raise ContractError(  # the loop computes such a command inline (Controller.tracks_plan)
                        f"case {case}: tracks_plan is True but command returned {a!r} m/s², not the plan's "
                        f"speed one step ahead at t={t:.1f}"
                    )
                if not math.isfinite(a) or a < limits.a_min - 1e-6 or a > limits.a_max + 1e-6:
                    raise ContractError(
                        f"case {case}: command returned {a!r} m/s², outside "
                        f"[{limits.a_min}, {limits.a_max}] at t={t:.1f}"
                    )
                v_next = max(v + a * dt, 0.0)
                x += (v + v_next) / 2 * dt
                v, t = v_next, t + dt
                if v > limits.v_max + 1e-6:
                    raise ContractError(f"case {case}: speed {v:.3f} m/s above v_max at t={t:.1f}")
                accs.append(a)
            if abs(t - target) > 0.2 + dt:
                raise ContractError(f"case {case}: reached the stop line at {t:.2f} s, planned {target:.2f} s")
            runs.append(accs)
        if runs[0] != runs[1]:
            raise ContractError(f"case {case}: not deterministic: the same inputs gave different commands")
