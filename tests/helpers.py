"""Small builders shared by the tests.

Pure (SUMO-free) snapshots, `wait_for`, and `interrupt_at` (Ctrl-C at a moment of a real run).
"""

from __future__ import annotations

from cavsumo.testing import contract_snapshot, quadrant_uses, random_snapshot  # noqa: F401  (the tests' builders)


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
        proc = subprocess.Popen(
            cmd,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=err,
            stdin=subprocess.DEVNULL,
            preexec_fn=ignore,
            start_new_session=whole_group,
        )
    try:
        wait_for(
            lambda: at_moment() or proc.poll() is not None,
            timeout_s=INTERRUPT_TIMEOUT_S,
            what=f"the run to reach {moment}",
        )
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
