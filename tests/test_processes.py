"""cavsumo.processes: sweep and scan members forked from a preloaded server give what a fresh
`python -m cavsumo` process gives (bytes, exit codes, errors), in the caller's directory and
environment; a Ctrl-C to the process group reaches them; the server leaves with its caller."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

import cavsumo
from cavsumo import processes
from cavsumo.processes import forks, run_cavsumo
from tests.helpers import _netconvert_stand_in, wait_for

CAVSUMO = [sys.executable, "-m", "cavsumo"]
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _forking(monkeypatch):
    """These tests are about forked runs: not turned off by a CAVSUMO_FORK=0 in the caller's shell,
    and each starts with no server (others' environments do not use up MAX_SERVERS); its own
    servers leave after it."""
    monkeypatch.delenv(processes.FORK_ENV, raising=False)
    servers: dict = {}
    monkeypatch.setattr(processes, "_servers", servers)
    yield
    for server in servers.values():
        server.close()


def _with_checkout() -> dict[str, str]:
    """The environment with this checkout first on PYTHONPATH (for scripts that import cavsumo and tests)."""
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}


def _session_processes(sid: int) -> list[str]:
    """Command lines of the live processes of session `sid`."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            if os.getsid(int(pid)) != sid:
                continue
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, ProcessLookupError):
            continue
        if state != "Z":
            found.append(cmdline)
    return found


@pytest.mark.sumo
def test_a_forked_run_is_the_same_as_a_fresh_process(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # relative paths are the caller's
    cmd = [*CAVSUMO, "run", "--duration", "30", "--out", "forked", "--force"]
    assert forks(cmd)
    forked = run_cavsumo(cmd)
    assert forked.returncode == 0, forked.stderr
    assert processes._servers[processes._env_key()].alive
    assert "results:" in forked.stdout
    fresh = subprocess.run([*CAVSUMO, "run", "--duration", "30", "--out", "fresh"], capture_output=True, text=True)
    assert fresh.returncode == 0, fresh.stderr
    for name in ("vehicles.csv", "headways.csv"):  # (decisions.csv has wall times)
        assert (tmp_path / "forked" / name).read_bytes() == (tmp_path / "fresh" / name).read_bytes(), name
    # bad input: the same exit code and one-line error
    bad = [*CAVSUMO, "run", "--strategy", "no-such-strategy", "--out", "bad"]
    a, b = run_cavsumo(bad), subprocess.run(bad, capture_output=True, text=True)
    assert (a.returncode, a.stderr) == (b.returncode, b.stderr)
    assert a.returncode == 2 and a.stderr.startswith("cavsumo: error: unknown strategy")
    assert not (tmp_path / "bad").exists()
    # the command line's own exits (argparse's SystemExit: help is 0, an unknown option 2)
    for argv in (["--help"], ["run", "--no-such-option"], ["--version"]):
        a, b = run_cavsumo([*CAVSUMO, *argv]), subprocess.run([*CAVSUMO, *argv], capture_output=True, text=True)
        assert (a.returncode, a.stdout, a.stderr) == (b.returncode, b.stdout, b.stderr), argv
        assert a.returncode == (2 if "--no-such-option" in argv else 0)
    # a plug-in module in the caller's directory (first on a fresh process's sys.path) is found; it
    # sees what sumo's package sets at import where the caller has none (SUMO_HOME, PROJ_LIB, PROJ_DATA)
    source = (Path(__file__).parent / "plugin_example.py").read_text()
    probe = (
        "import json, os\n"
        'with open(os.environ["PROBE_OUT"], "w") as fh:\n'
        '    json.dump({k: os.environ.get(k) for k in ("SUMO_HOME", "PROJ_LIB", "PROJ_DATA")}, fh)\n'
    )
    (tmp_path / "local_plugin.py").write_text(source + "\nMine = LongestQueueFirst\n" + probe)
    for name in ("SUMO_HOME", "PROJ_LIB", "PROJ_DATA"):
        monkeypatch.delenv(name, raising=False)
    seen = {}
    for how, call in (("forked", run_cavsumo), ("fresh", lambda c: subprocess.run(c, capture_output=True, text=True))):
        monkeypatch.setenv("PROBE_OUT", str(tmp_path / f"{how}.json"))
        plug = [*CAVSUMO, "run", "--duration", "20", "--strategy", "local_plugin:Mine", "--out", f"plug-{how}"]
        assert how == "fresh" or forks(plug)
        plugged = call(plug)
        assert plugged.returncode == 0, plugged.stderr
        assert '"strategy": "local_plugin:Mine"' in (tmp_path / f"plug-{how}" / "summary.json").read_text()
        seen[how] = json.loads((tmp_path / f"{how}.json").read_text())
    assert seen["forked"] == seen["fresh"] and seen["fresh"]["SUMO_HOME"], seen


@pytest.mark.sumo
def test_a_forked_run_sees_the_callers_environment_of_now(tmp_path, monkeypatch):
    """A variable set after the server started reaches the run (here sumolib's NETCONVERT_BINARY: a
    stand-in that marks its start and waits for a release file); one read at import time (Python's)
    gets a server of its own."""
    run_cavsumo([*CAVSUMO, "run", "--duration", "10", "--out", str(tmp_path / "first")])  # the server runs
    binary, mark, release = _netconvert_stand_in(tmp_path)
    monkeypatch.setenv("NETCONVERT_BINARY", str(binary))
    cmd = [*CAVSUMO, "run", "--duration", "10", "--lengths", "211,250,250,250", "--out", str(tmp_path / "run")]
    assert forks(cmd)
    result: list[subprocess.CompletedProcess] = []
    worker = threading.Thread(target=lambda: result.append(run_cavsumo(cmd)))
    worker.start()
    try:
        wait_for(lambda: mark.exists() or not worker.is_alive(), timeout_s=120, what="the stand-in netconvert")
    finally:
        release.touch()
        worker.join()
    assert mark.exists() and result[0].returncode == 0, result[0].stderr
    monkeypatch.setenv(processes.FORK_ENV, "0")  # the escape hatch
    assert not forks(cmd)
    monkeypatch.delenv(processes.FORK_ENV)
    assert forks(cmd)
    first = processes._servers[processes._env_key()]
    monkeypatch.setenv("PYTHONFAULTHANDLER", "1")
    if len(processes._servers) < processes.MAX_SERVERS:
        assert forks(cmd)
    again = run_cavsumo([*CAVSUMO, "run", "--duration", "10", "--out", str(tmp_path / "again")])
    assert again.returncode == 0, again.stderr
    assert processes._servers.get(processes._env_key()) is not first


@pytest.mark.sumo
def test_ctrl_c_to_a_sweeps_process_group_reaches_its_forked_runs(tmp_path):
    """A terminal's Ctrl-C while a forked member builds its network: the member and the sweep stop
    (exit 130), nothing is left complete, and the server leaves with the sweep."""
    binary, mark, release = _netconvert_stand_in(tmp_path)
    spec = tmp_path / "s.toml"
    spec.write_text('[run]\nduration_s = 60.0\n[sweep]\nseeds = [1]\n[sweep.grid]\nstrategy = ["fifo"]\n')
    out = tmp_path / "sw"
    env = {k: v for k, v in os.environ.items() if k != "CAVSUMO_TEST_PAUSE_AT"}
    env["NETCONVERT_BINARY"] = str(binary)
    proc = subprocess.Popen(
        [*CAVSUMO, "sweep", str(spec), "--out", str(out), "--workers", "1", "--no-progress"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        wait_for(lambda: mark.exists() or proc.poll() is not None, timeout_s=180, what="the member's netconvert")
        assert proc.poll() is None, proc.stderr.read()
        assert any("cavsumo.processes" in c for c in _session_processes(proc.pid))  # the member was forked
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        release.touch()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert not list(out.glob("runs/*/summary.json"))
    wait_for(lambda: not _session_processes(proc.pid), timeout_s=60, what="the fork server to leave")


def test_a_forked_caller_starts_servers_of_its_own(tmp_path):
    """A caller forked after its server started (os.fork, multiprocessing's fork) does not wait on
    the parent's server, whose answers go to the parent: its runs fork from a server of its own."""
    script = tmp_path / "forked_caller.py"
    script.write_text(
        "import os, sys\n"
        "from cavsumo.processes import forks, run_cavsumo\n"
        "cmd = [sys.executable, '-m', 'cavsumo', '--version']\n"
        "assert run_cavsumo(cmd).returncode == 0\n"
        "pid = os.fork()\n"
        "if pid == 0:\n"
        "    print('child', forks(cmd), run_cavsumo(cmd).stdout.strip(), flush=True)\n"
        "    sys.exit(0)\n"
        "_, status = os.waitpid(pid, 0)\n"
        "print('parent', os.waitstatus_to_exitcode(status), run_cavsumo(cmd).returncode, flush=True)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, str(script)],
        env=_with_checkout(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=300)
    finally:  # a hung copy (and its server) must not outlive the test
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == 0, err
    assert out.splitlines() == ["child True cavsumo " + cavsumo.__version__, "parent 0 0"], out


def _children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def _state(pid: int) -> str:
    """The process's state letter (Z: ended, not yet reaped), "" once it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return ""


def _gone(pid: int) -> bool:
    return _state(pid) in ("Z", "")


@pytest.mark.sumo
def test_a_run_dies_with_its_server_and_is_run_again_fresh(tmp_path, monkeypatch):
    """A server killed while it runs a member: the member dies with it (never two copies of one run
    writing the same folder) and the caller runs it again as a fresh process."""
    assert run_cavsumo([*CAVSUMO, "--version"]).returncode == 0  # the server runs
    server = processes._servers[processes._env_key()]
    binary, mark, release = _netconvert_stand_in(tmp_path)
    monkeypatch.setenv("NETCONVERT_BINARY", str(binary))
    out = tmp_path / "run"
    cmd = [*CAVSUMO, "run", "--duration", "10", "--lengths", "212,250,250,250", "--out", str(out)]
    result: list[subprocess.CompletedProcess] = []
    worker = threading.Thread(target=lambda: result.append(run_cavsumo(cmd)))
    worker.start()
    try:
        wait_for(lambda: mark.exists() or not worker.is_alive(), timeout_s=120, what="the stand-in netconvert")
        (member,) = _children(server.proc.pid)
        os.kill(server.proc.pid, signal.SIGKILL)
        wait_for(lambda: _gone(member), timeout_s=60, what="the member to die with its server")
    finally:
        release.touch()
        worker.join()
    assert result[0].returncode == 0, result[0].stderr
    assert '"status": "complete"' in (out / "summary.json").read_text()
    assert not forks(cmd)  # that environment's later runs are fresh processes


SIGINT_DEATH = "signal.signal(signal.SIGINT, signal.SIG_DFL); os.kill(os.getpid(), signal.SIGINT)"  # (the
# test may run with SIGINT ignored, as a shell's background job: a Ctrl-C that kills is the default action)


@pytest.mark.parametrize(("death", "code"), [(SIGINT_DEATH, 130), ("os._exit(3)", 0)])
def test_a_server_gone_before_it_answered(monkeypatch, death, code):
    """A server that ends before it answers (a stand-in that reads one request): a Ctrl-C ended it
    (SIGINT, before it could ignore them) and the run is interrupted (130), not started again;
    otherwise the run is started again as a fresh process."""
    stand_in = f"import os, signal, sys; sys.stdin.readline(); {death}"
    server = processes._Server([sys.executable, "-c", stand_in])
    monkeypatch.setitem(processes._servers, processes._env_key(), server)
    done = run_cavsumo([*CAVSUMO, "--version"])
    assert done.returncode == code, done.stderr
    assert (done.stdout.strip() == f"cavsumo {cavsumo.__version__}") == (code == 0)
    assert not server.alive


def test_a_server_whose_start_prints_to_stdout_still_answers(tmp_path, monkeypatch):
    """What the server's start prints on stdout (a sitecustomize here) is not taken for an answer."""
    (tmp_path / "sitecustomize.py").write_text("print('hello from sitecustomize')\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(tmp_path), str(ROOT)])))
    cmd = [*CAVSUMO, "--version"]
    assert forks(cmd)
    result: list[subprocess.CompletedProcess] = []
    worker = threading.Thread(target=lambda: result.append(run_cavsumo(cmd)), daemon=True)
    worker.start()
    wait_for(lambda: not worker.is_alive(), timeout_s=120, what="the forked run's answer")
    assert result[0].returncode == 0 and result[0].stdout == f"cavsumo {cavsumo.__version__}\n", result[0]
    assert processes._servers[processes._env_key()].alive


@pytest.mark.sumo
def test_runs_outlive_a_caller_that_died(tmp_path):
    """The caller dies with two forked runs going; one ends while the server, stopped, has not yet
    seen the caller's end: the server, answering no one, still waits for the other, which completes."""
    script = tmp_path / "caller.py"
    script.write_text(
        "import os, sys, threading\n"
        "from pathlib import Path\n"
        "from cavsumo import processes\n"
        "from tests.helpers import _netconvert_stand_in, wait_for\n"
        "tmp = Path(sys.argv[1])\n"
        "for name, lengths in (('a', '214,250,250,250'), ('b', '215,250,250,250')):\n"
        "    (tmp / name).mkdir()\n"
        "    binary, mark, _ = _netconvert_stand_in(tmp / name)\n"
        "    os.environ['NETCONVERT_BINARY'] = str(binary)\n"
        "    cmd = [sys.executable, '-m', 'cavsumo', 'run', '--duration', '10', '--lengths', lengths,\n"
        "           '--out', str(tmp / name / 'run')]\n"
        "    threading.Thread(target=processes.run_cavsumo, args=(cmd,), daemon=True).start()\n"
        "    wait_for(mark.exists, timeout_s=120, what='the stand-in netconvert')\n"
        "(server,) = processes._servers.values()\n"
        "print(server.proc.pid, flush=True)\n"
        "sys.stdin.read()\n"
    )
    caller = subprocess.Popen(
        [sys.executable, str(script), str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=_with_checkout(),
        cwd=ROOT,
    )
    server = int(caller.stdout.readline())
    members = _children(server)
    assert len(members) == 2
    os.kill(server, signal.SIGSTOP)
    try:
        caller.kill()
        caller.wait()
        (tmp_path / "a" / "netconvert.release").touch()  # run a ends while the server is stopped
        wait_for(lambda: any(_state(pid) == "Z" for pid in members), timeout_s=120, what="run a to end")
    finally:
        os.kill(server, signal.SIGCONT)  # it wakes to the caller's end and run a's at once
    assert '"status": "complete"' in (tmp_path / "a" / "run" / "summary.json").read_text()
    (tmp_path / "b" / "netconvert.release").touch()
    wait_for(lambda: (tmp_path / "b" / "run" / "summary.json").exists(), timeout_s=120, what="run b to complete")
    assert '"status": "complete"' in (tmp_path / "b" / "run" / "summary.json").read_text()
    wait_for(lambda: _gone(server), timeout_s=60, what="the server to leave after its runs")
