"""Small builders shared by the tests: pure (SUMO-free) snapshots, `wait_for`, and `interrupt_at` (Ctrl-C at a moment of a real run)."""

from __future__ import annotations

import random

from cavsumo.scheduling.schedule import SchedulingProblem
from cavsumo.strategies.base import ZoneSnapshot, ZoneVehicle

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
        lane=tuple(lanes), earliest=tuple(earliest), latest=tuple([float("inf")] * n), reference=tuple(reference),
        uses=tuple(uses), clearance=tuple(clearance), rear_headway=1.5, fixed=tuple([None] * n),
        counted=tuple([True] * n), n_resources=4,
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
        base, reason=reason, vehicles=vehicles, problem=problem,
        current_order=tuple(range(n_planned)), new=tuple(range(n_planned, n)),
    )


def wait_for(event, *, timeout_s: float, what: str, poll_s: float = 0.05) -> None:
    """Poll until `event()` is true (a file, a line, a count appeared); fail naming `what` after
    `timeout_s`. Tests wait for what they need to see, never for a fixed time."""
    import time

    deadline = time.monotonic() + timeout_s
    while not event():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


INTERRUPT_TIMEOUT_S = 180  # generous: a loaded machine is slow, never wrong


def _netconvert_stand_in(tmp_path):
    """A netconvert (sumolib's NETCONVERT_BINARY) that marks its start, then waits for a release
    file before running the real one."""
    import stat

    from cavsumo.network.build import netconvert_binary

    real = netconvert_binary()
    mark, release = tmp_path / "netconvert.started", tmp_path / "netconvert.release"
    script = tmp_path / "netconvert"
    script.write_text(f'#!/bin/sh\n: > "{mark}"\nwhile [ ! -e "{release}" ]; do sleep 0.02; done\nexec "{real}" "$@"\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return script, mark, release


def interrupt_at(tmp_path, moment: str, *, args=(), sigint_ignored: bool = False, whole_group: bool = False):
    """Start `python -m cavsumo run --duration 60 ARGS`, wait until it is at `moment` (a name of
    cavsumo.checkpoints, or "netconvert"), send it SIGINT (or its whole process group, as a
    terminal's Ctrl-C does) and return (exit code, stderr, out dir). `sigint_ignored`: start it
    with SIGINT ignored, as a background job of a shell script is."""
    import os
    import signal
    import subprocess
    import sys

    from cavsumo.checkpoints import ENV

    out = tmp_path / "run"
    env = dict(os.environ)
    env.pop(ENV, None)
    err_path = tmp_path / "stderr.txt"
    release = None
    if moment == "netconvert":
        binary, mark, release = _netconvert_stand_in(tmp_path)
        env["NETCONVERT_BINARY"] = str(binary)
        at_moment = mark.exists
    else:
        env[ENV] = moment
        at_moment = lambda: f"checkpoint {moment}:" in err_path.read_text(errors="replace")  # noqa: E731
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
    cmd = [sys.executable, "-m", "cavsumo", "run", "--duration", "60", *args, "--out", str(out)]
    with err_path.open("w") as err:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err, stdin=subprocess.DEVNULL,
                                preexec_fn=ignore, start_new_session=whole_group)
    try:
        wait_for(lambda: at_moment() or proc.poll() is not None, timeout_s=INTERRUPT_TIMEOUT_S, what=f"the run to reach {moment}")
        assert proc.poll() is None, f"the run ended before {moment}: {err_path.read_text()}"
        if whole_group:
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        if release is not None:
            release.touch()  # had the signal been lost, the run would go on (and show it)
        proc.wait(timeout=INTERRUPT_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err_path.read_text(errors="replace"), out
