"""Child processes for the many short runs of sweeps and scans: `python -m cavsumo ...` command
lines, each run in its own process, forked from a server process that has already imported
cavsumo's run pipeline (pandas, numpy, libsumo, numba: 1.5-2.5 s that a fresh interpreter pays
per run) and loaded the controllers' compiled kernels (cavsumo.control.kernels: 0.2-0.4 s).

A forked run is still one process per run (libsumo holds one simulation per process; a crash, a
collision or a Ctrl-C stays in it) and gives what the command line gives: its exit code (minus
the signal that killed it), stdout and stderr. It runs in the caller's current directory and
environment. multiprocessing's own fork server is not used: it imports the caller's main script
again in every child (a script without an `if __name__ == "__main__"` guard would run again).

A run is a fresh `python -m cavsumo` process instead where a fork could differ from one
(docs/design.md "Processes"):
- no `os.fork` on this platform, or `CAVSUMO_FORK=0` in the environment;
- the command line is not `sys.executable -m cavsumo ...`;
- the Ctrl-C test hook is set (cavsumo.checkpoints: its checkpoints sit in the imports);
- the server could not be started or has gone (its runs die with it: Linux's parent-death
  signal; a run it took is started again fresh, unless a Ctrl-C took the server down: then the
  run is interrupted, exit 130).
Variables read at import time (Python's, numba's, the BLAS libraries', the locale's, SUMO's or
cavsumo's own: `IMPORT_TIME_PREFIXES`) are the server's own, and so is the cavsumo it imported
(from a checkout in the current directory, or the installed one): each set of these seen gets its
own server (up to `MAX_SERVERS`; then fresh processes). A caller that forks (os.fork,
multiprocessing's fork) starts servers of its own in the copy.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
from concurrent.futures import Future
from pathlib import Path

from cavsumo.checkpoints import ENV as CHECKPOINT_ENV

__all__ = [
    "FORK_ENV",
    "IMPORT_TIME_PREFIXES",
    "MAX_SERVERS",
    "PRELOAD",
    "ServerGone",
    "forks",
    "run_cavsumo",
]

FORK_ENV = "CAVSUMO_FORK"  # "0": every member a fresh process (an escape hatch, and the benchmark's baseline)

PRELOAD = ("cavsumo.cli", "cavsumo.pipeline", "numba")  # what the server imports once
IMPORT_TIME_PREFIXES = (
    "PYTHON",
    "NUMBA_",
    "NPY_",
    "NUMPY_",
    "OMP_",
    "OPENBLAS_",
    "MKL_",
    "NUMEXPR_",
    "KMP_",
    "GOMP_",
    "BLIS_",
    "GOTO_",
    "CAVSUMO_",
    "LD_",
    "LANG",  # (with LC_*: the encoding of stdio, fixed when the interpreter starts)
    "LC_",
    "TZ",
    "SUMO_HOME",  # (with PROJ_*: libsumo's and sumo's imports set them where unset)
    "PROJ_",
)


def _import_time_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k.startswith(IMPORT_TIME_PREFIXES) and k != FORK_ENV}


class ServerGone(OSError):
    """The fork server ended before it answered; `interrupted`: a Ctrl-C (SIGINT) ended it."""

    def __init__(self, *, interrupted: bool) -> None:
        super().__init__("cavsumo's fork server has gone" + (" (Ctrl-C)" if interrupted else ""))
        self.interrupted = interrupted


class _Server:
    """The parent's handle on one fork server: requests go to its stdin as JSON lines, each
    child's exit code comes back on its stdout; a reader thread hands them to the waiting calls."""

    def __init__(self, argv: list[str] | None = None) -> None:
        # the pipes are made here and noted before the server starts: a copy of this process forked
        # meanwhile closes them too (_forget_servers)
        requests_r, requests_w = os.pipe()
        answers_r, answers_w = os.pipe()
        self.fds = (requests_w, answers_r)
        _pipe_fds.update(self.fds)
        try:
            self.proc = subprocess.Popen(
                argv or [sys.executable, "-m", "cavsumo.processes"],  # (argv: a stand-in server, for tests)
                stdin=requests_r,
                stdout=answers_w,
            )
        except BaseException:
            for fd in self.fds:
                _pipe_fds.discard(fd)
                os.close(fd)
            raise
        finally:
            os.close(requests_r)
            os.close(answers_w)
        self.requests = open(requests_w, "w", encoding="utf-8")  # noqa: SIM115 - open as long as the server
        self.answers = open(answers_r, encoding="utf-8")  # noqa: SIM115
        self.lock = threading.Lock()
        self.ids = itertools.count()
        self.waiting: dict[int, Future] = {}
        self.alive = True
        threading.Thread(target=self._read, name="cavsumo-fork-server", daemon=True).start()

    def _read(self) -> None:
        try:
            for line in self.answers:
                try:
                    msg = json.loads(line)
                    rid, code = msg["id"], msg.get("code")
                except (ValueError, KeyError, TypeError, AttributeError):
                    continue  # not an answer (a line an import printed, or one cut short as the server was killed)
                with self.lock:
                    fut = self.waiting.pop(rid, None)
                if fut is None:
                    continue
                if msg.get("failed"):  # it could not fork: the run is started fresh
                    fut.set_exception(ServerGone(interrupted=False))
                else:
                    fut.set_result(code)
        finally:  # the server has gone (or its pipe broke): every run still waiting is failed
            try:
                code = self.proc.wait()
            except BaseException:  # noqa: BLE001 - the waiting calls must hear of it whatever happened
                code = None
            with self.lock:
                self.alive = False
                lost, self.waiting = list(self.waiting.values()), {}
            for fut in lost:
                fut.set_exception(ServerGone(interrupted=code == -signal.SIGINT))

    def close(self) -> None:
        """Let the server go: it sees its requests end, waits for its runs and leaves."""
        with self.lock:
            self.alive = False
            try:
                self.requests.close()
            except OSError:
                pass
            _pipe_fds.discard(self.fds[0])

    def submit(self, request: dict) -> Future | None:
        """Start one run; its future gives the exit code (None: the server has gone)."""
        fut: Future = Future()
        with self.lock:
            if not self.alive:
                return None
            request["id"] = rid = next(self.ids)
            self.waiting[rid] = fut
            try:
                self.requests.write(json.dumps(request) + "\n")
                self.requests.flush()
            except OSError:
                self.waiting.pop(rid, None)
                self.alive = False
                return None
        return fut


_lock = threading.Lock()
MAX_SERVERS = 4  # one per import-time environment seen (a library may set such a variable once)
_servers: dict[tuple[tuple[str, str], ...], _Server] = {}


def _env_key() -> tuple[tuple[str, str], ...]:
    """What a fresh `python -m cavsumo` here would import differently: the import-time variables,
    and a cavsumo package in the current directory (first on its sys.path: a checkout)."""
    here = os.getcwd()
    local = here if os.path.isfile(os.path.join(here, "cavsumo", "__init__.py")) else ""
    return (("cavsumo from", local), *sorted(_import_time_env().items()))


_abandoned: list[_Server] = []  # the parent's servers in a forked caller: kept, never closed through
_pipe_fds: set[int] = set()  # this process's ends of every server's pipes


def _forget_servers() -> None:
    """In a forked copy of a caller (os.fork, multiprocessing's fork): the servers and their reader
    threads are the parent's. The copy lets go of their pipes (a server sees its end when its
    parent leaves), and starts servers of its own."""
    global _lock
    _lock = threading.Lock()
    null = os.open(os.devnull, os.O_RDWR)
    for fd in _pipe_fds:  # (also those of a server another thread was starting)
        os.dup2(null, fd)  # not closed: the file objects still own these numbers, which stay theirs
    os.close(null)
    _pipe_fds.clear()
    for server in _servers.values():
        server.alive = False
        _abandoned.append(server)  # (their file objects' buffers may hold the parent's locks: not closed)
    _servers.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_servers)


def forks(cmd: list[str]) -> bool:
    """Whether `run_cavsumo(cmd)` forks the run from a server (else: a fresh process)."""
    if cmd[:3] != [sys.executable, "-m", "cavsumo"] or CHECKPOINT_ENV in os.environ or not hasattr(os, "fork"):
        return False
    if os.environ.get(FORK_ENV, "1") == "0":
        return False
    server = _servers.get(_env_key())
    return server.alive if server is not None else len(_servers) < MAX_SERVERS


def run_cavsumo(cmd: list[str]) -> subprocess.CompletedProcess:
    """Run the command line `cmd` (`sys.executable -m cavsumo ...`) to its end, stdin closed and
    its output captured as text, forked from the server of the caller's import-time environment
    where that is the same as a fresh process (module doc)."""
    if forks(cmd):
        with tempfile.TemporaryDirectory(prefix="cavsumo-run-") as tmp:
            out, err = Path(tmp) / "stdout", Path(tmp) / "stderr"
            request = {"argv": cmd[3:], "cwd": os.getcwd(), "env": dict(os.environ), "out": str(out), "err": str(err)}
            key = _env_key()
            with _lock:
                server = _servers.get(key)
                if server is None and len(_servers) < MAX_SERVERS:
                    try:
                        server = _servers[key] = _Server()
                    except OSError:
                        pass
            fut = server.submit(request) if server is not None else None
            if fut is not None:
                try:
                    code = fut.result()
                except ServerGone as exc:
                    if exc.interrupted:  # a Ctrl-C to the group: the run is interrupted, not started again
                        return subprocess.CompletedProcess(cmd, 130, _read(out), _read(err) or f"{exc}\n")
                else:
                    return subprocess.CompletedProcess(cmd, code, _read(out), _read(err))
    return subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)


def _read(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""


# ---- the server (`python -m cavsumo.processes`) -----------------------------------------------
def serve() -> None:
    """Import the run pipeline, then fork one child per request line until stdin closes; report
    each child's exit code when it ends (on a pipe of its own: what the imports print goes to
    stderr). A Ctrl-C to the process group is for the runs, not for the server (it ignores
    SIGINT, like multiprocessing's fork server). When stdin closes it waits for its runs."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # first: a Ctrl-C while it imports is the runs' too
    import importlib

    answers = os.fdopen(os.dup(1), "w", encoding="utf-8")
    os.dup2(2, 1)
    start_dir = os.getcwd()  # `python -m` put it first on sys.path, as it does the caller's for a fresh process
    before = dict(os.environ)
    for name in PRELOAD:
        importlib.import_module(name)
    # every run plans with the controllers' compiled kernels: loaded once here, not in each run
    importlib.import_module("cavsumo.control.kernels").warm()
    # what the imports set (libsumo's: SUMO_HOME, PROJ_LIB, PROJ_DATA where unset); the caller's
    # values of these before its imports are the server's (they are import-time variables)
    imported_env = {
        k: os.environ.get(k)
        for k in set(before) | set(os.environ)
        if k.startswith(IMPORT_TIME_PREFIXES) and before.get(k) != os.environ.get(k)
    }  # (None: deleted)
    parent_death = _parent_death_signal()
    wake_r, wake_w = os.pipe()
    for fd in (wake_r, wake_w):
        os.set_blocking(fd, False)
    signal.signal(signal.SIGCHLD, lambda signum, frame: None)
    signal.set_wakeup_fd(wake_w)
    requests = sys.stdin.fileno()
    running: dict[int, int] = {}  # pid -> request id
    try:
        _serve_requests(
            requests,
            wake_r,
            wake_w,
            answers,
            running,
            start_dir=start_dir,
            imported_env=imported_env,
            parent_death=parent_death,
        )
    finally:  # however it ends: its runs finish on their own (they die with it: _parent_death_signal)
        for pid in running:
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass


def _serve_requests(
    requests: int,
    wake_r: int,
    wake_w: int,
    answers,
    running: dict[int, int],
    *,
    start_dir: str,
    imported_env: dict[str, str | None],
    parent_death,
) -> None:
    """The server's loop: fork a child per request line, answer each ended child's exit code;
    returns when the caller has gone (stdin closed)."""
    import select

    server_pid = os.getpid()
    buffer = b""
    while True:
        try:
            ready, _, _ = select.select([requests, wake_r], [], [])
        except InterruptedError:
            continue
        if wake_r in ready:
            while True:
                try:
                    if not os.read(wake_r, 4096):
                        break
                except BlockingIOError:
                    break
        chunk = os.read(requests, 65536) if requests in ready else None
        if chunk == b"":  # the caller has gone: no one to answer (its pipe is broken)
            return
        while running:  # reap every child that ended
            pid, status = os.waitpid(-1, os.WNOHANG)
            if pid == 0:
                break
            rid = running.pop(pid, None)
            if rid is not None:
                _answer(answers, {"id": rid, "code": os.waitstatus_to_exitcode(status)})
        if not chunk:
            continue
        buffer += chunk
        *lines, buffer = buffer.split(b"\n")
        for line in lines:
            try:
                request = json.loads(line)
                rid = request["id"]
            except (ValueError, KeyError, TypeError):
                continue  # not a request of run_cavsumo's
            try:
                pid = os.fork()
            except OSError:  # no process to be had: the caller runs it fresh (or reports that failure)
                _answer(answers, {"id": rid, "failed": True})
                continue
            if pid == 0:
                code = 1
                try:
                    parent_death(server_pid)
                    fds = (requests, wake_r, wake_w, answers.fileno())
                    code = _child(request, fds, start_dir, imported_env)
                finally:
                    os._exit(code)
            running[pid] = rid


def _answer(answers, msg: dict) -> None:
    try:
        answers.write(json.dumps(msg) + "\n")
        answers.flush()
    except OSError:  # the caller has gone (its end of the pipe is closed): the runs go on
        pass


def _parent_death_signal():
    """A function for the forked child that makes it die with the server (Linux's
    PR_SET_PDEATHSIG), so that a run is never left going when the caller starts it again fresh."""
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return lambda server_pid: None

    def die_with(server_pid: int) -> None:
        prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() != server_pid:  # the server died before that: so does the run
            os._exit(1)

    return die_with


def _child(request: dict, server_fds: tuple[int, ...], start_dir: str, imported_env: dict[str, str | None]) -> int:
    """In the forked process: the caller's directory, environment and argv, stdin from /dev/null,
    stdout and stderr to files; then the command line's main. Returns its exit code, after the exit
    handlers (the child leaves by os._exit, which runs none; those of the server's imports are
    those a fresh process's imports register)."""
    import atexit
    import traceback

    code = 1
    try:
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        for fd in server_fds:
            os.close(fd)
        for fd, path, flags in (
            (0, os.devnull, os.O_RDONLY),
            (1, request["out"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
            (2, request["err"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
        ):
            new = os.open(path, flags, 0o600)
            if new != fd:  # (fd 0 was the server's request pipe, closed above: the open may reuse it)
                os.dup2(new, fd)
                os.close(new)
        os.chdir(request["cwd"])
        if sys.path and sys.path[0] == start_dir:  # a plug-in module in the caller's directory is found
            sys.path[0] = request["cwd"]
        os.environ.clear()
        os.environ.update(request["env"])
        for key, value in imported_env.items():  # as a fresh process's imports set them
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        argv = request["argv"]
        import cavsumo
        from cavsumo.cli import main

        sys.argv = [os.path.join(os.path.dirname(cavsumo.__file__), "__main__.py"), *argv]  # as `python -m` sets it

        code = main(argv)
    except SystemExit as exc:  # as the interpreter exits: None is 0, a message is printed and 1
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:  # noqa: BLE001 - what a fresh process would print before it died
        traceback.print_exc()
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL)  # as `python -m cavsumo`: a late Ctrl-C is never exit 0
        atexit._run_exitfuncs()  # as the interpreter does on any exit but a signal's
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
    return code


if __name__ == "__main__":
    serve()
