"""Ctrl-C at each moment of `cavsumo run`: exit 130 and either a run directory marked partial
(once the step loop ran) or nothing at all (docs/reliability.md).

Each moment is made observable by the test hook of cavsumo.checkpoints (the process says on
stderr that it reached the moment and waits for the signal) or, for netconvert, by a stand-in
binary (sumolib's NETCONVERT_BINARY) that reports and waits; the test waits for that and only
then signals: no sleeping, no race with the run's speed.
"""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from cavsumo.checkpoints import ENV
from tests.helpers import INTERRUPT_TIMEOUT_S, interrupt_at, wait_for

pytestmark = pytest.mark.sumo


def assert_nothing_written(tmp_path: Path, out: Path) -> None:
    assert not out.exists()
    assert not list(tmp_path.glob(".*partial*")), "a staging folder was left behind"


def assert_partial(tmp_path: Path, out: Path) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "partial" and "interrupted" in summary["error"]
    assert (out / "vehicles.csv").exists() and (out / "config.toml").exists() and (out / "decisions.csv").exists()
    assert not list(tmp_path.glob(".*partial*"))
    return summary


@pytest.mark.parametrize("moment", ["imports", "netconvert", "sumo-start"])
def test_ctrl_c_before_the_loop_writes_nothing(tmp_path, moment):
    code, err, out = interrupt_at(tmp_path, moment)
    assert code == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert_nothing_written(tmp_path, out)


def test_ctrl_c_in_the_loop_keeps_the_results_so_far(tmp_path):
    code, err, out = interrupt_at(tmp_path, "loop")
    assert code == 130 and "interrupted" in err, err
    summary = assert_partial(tmp_path, out)
    assert summary["vehicles_crossed"] >= 1  # the loop stopped right after the first crossing
    assert len((out / "vehicles.csv").read_text().splitlines()) >= 2  # a header and the CAVs so far


def test_ctrl_c_while_writing_marks_the_finished_run_partial(tmp_path):
    code, err, out = interrupt_at(tmp_path, "writing")
    assert code == 130 and "interrupted" in err, err
    summary = assert_partial(tmp_path, out)
    assert summary["vehicles_crossed"] > 1  # everything was simulated: only the status says otherwise


@pytest.mark.parametrize("moment", ["netconvert", "loop"])
def test_ctrl_c_to_the_whole_process_group(tmp_path, moment):
    """A terminal's Ctrl-C reaches netconvert (a subprocess) too: its death is an interrupt, not an error."""
    code, err, out = interrupt_at(tmp_path, moment, whole_group=True)
    assert code == 130 and "interrupted" in err, err
    if moment == "loop":
        assert_partial(tmp_path, out)
    else:
        assert_nothing_written(tmp_path, out)


@pytest.mark.parametrize("moment", ["sumo-start", "loop"])
def test_ctrl_c_is_seen_even_when_sigint_came_in_ignored(tmp_path, moment):
    """The CI failure: started as a background job of a script (SIGINT ignored), the run used to
    go on and end "complete" with exit 0."""
    code, err, out = interrupt_at(tmp_path, moment, sigint_ignored=True)
    assert code == 130 and "interrupted" in err, err
    if moment == "loop":
        assert_partial(tmp_path, out)
    else:
        assert_nothing_written(tmp_path, out)


def test_ctrl_c_after_the_commit_exits_130_and_keeps_the_finished_run(tmp_path):
    """The run directory is complete and in place: a Ctrl-C now cannot unmake it, but is not lost."""
    code, err, out = interrupt_at(tmp_path, "committed")
    assert code == 130 and "interrupted" in err, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete" and (out / "vehicles.csv").exists()
    assert not list(tmp_path.glob(".*partial*"))


def test_ctrl_c_while_python_shuts_down_is_never_exit_0(tmp_path):
    """After main() returned, a SIGINT used to land in an atexit callback ("Exception ignored")
    and the process exited 0; now it ends the process by SIGINT (the shell's 130)."""
    err_path = tmp_path / "stderr.txt"
    code = (
        "import atexit, runpy, sys; from cavsumo.checkpoints import checkpoint; atexit.register(checkpoint, 'exit'); "
        "sys.argv = ['cavsumo', 'strategies']; runpy.run_module('cavsumo', run_name='__main__')"
    )
    with err_path.open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-c", code], env={**os.environ, ENV: "exit"}, stdout=subprocess.DEVNULL, stderr=err
        )
    try:
        wait_for(
            lambda: "checkpoint exit:" in err_path.read_text() or proc.poll() is not None,
            timeout_s=INTERRUPT_TIMEOUT_S,
            what="the process to shut down",
        )
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=INTERRUPT_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGINT, err_path.read_text()


def test_main_in_process_puts_the_callers_sigint_handler_back(capsys):
    from cavsumo.cli import main

    def mine(signum, frame):  # pragma: no cover - never called
        pass

    before = signal.signal(signal.SIGINT, mine)
    try:
        assert main(["strategies"]) == 0
        assert signal.getsignal(signal.SIGINT) is mine
    finally:
        signal.signal(signal.SIGINT, before)
    capsys.readouterr()


def test_without_the_hook_no_checkpoint_waits():
    """Outside tests (the variable unset) checkpoint() is one comparison and returns at once."""
    code = "from cavsumo.checkpoints import NAMES, checkpoint; [checkpoint(n) for n in NAMES * 1000]; print('ok')"
    env = {k: v for k, v in os.environ.items() if k != ENV}
    done = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=INTERRUPT_TIMEOUT_S
    )
    assert done.returncode == 0 and done.stdout.strip() == "ok" and "checkpoint" not in done.stderr
