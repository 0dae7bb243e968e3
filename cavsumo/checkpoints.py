"""Test hook: named moments of `cavsumo run` at which a test can interrupt it exactly.

With ``CAVSUMO_TEST_PAUSE_AT=NAME`` in the environment, the process stops at checkpoint NAME,
prints ``cavsumo: checkpoint NAME: waiting for SIGINT`` on stderr and waits until it receives a
SIGINT; that signal is then delivered again right there, to whatever SIGINT handler is in force
at that point, exactly as if Ctrl-C had been pressed at that moment. A test waits for the line
(no sleeping), sends the signal and checks the outcome (tests/test_interrupt.py).

Unset (always, outside tests) `checkpoint` is one string comparison. The names, in run order:

- ``imports``     in the middle of `cavsumo.pipeline`'s imports (pandas done, libsumo not yet)
- ``sumo-start``  right after `libsumo.start` returned (a SIGINT that comes while SUMO starts
                  and loads the network is seen by Python there: it only runs handlers
                  between bytecodes)
- ``loop``        in the step loop, once the first CAV has crossed the junction
- ``writing``     while the run directory is written (tables done, summary.json not yet)
- ``committed``   right after the run directory was renamed into place

netconvert runs as a subprocess and needs no checkpoint: sumolib's ``NETCONVERT_BINARY``
variable lets a test put a stand-in there that reports and waits.
"""

from __future__ import annotations

import os

ENV = "CAVSUMO_TEST_PAUSE_AT"
NAMES = ("imports", "sumo-start", "loop", "writing", "committed")
_PAUSE_AT = os.environ.get(ENV, "")
_GIVE_UP_S = 600.0  # a test that never signals does not leave the process waiting forever


def checkpoint(name: str) -> None:
    """Pause here for a SIGINT when the test hook names this checkpoint; otherwise nothing."""
    if name == _PAUSE_AT:
        _pause(name)


def _pause(name: str) -> None:
    import signal
    import sys
    import time

    got: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        print(f"cavsumo: checkpoint {name}: waiting for SIGINT", file=sys.stderr, flush=True)
        deadline = time.monotonic() + _GIVE_UP_S
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)  # a signal cuts the sleep short (no lost wake-up as with signal.pause)
    finally:
        if previous is not None:  # None: a handler installed outside Python, which cannot be put back
            signal.signal(signal.SIGINT, previous)
    if got:
        signal.raise_signal(signal.SIGINT)  # to the handler in force here (SIG_IGN: lost, as in the real case)
