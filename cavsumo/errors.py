"""User-facing errors: the CLI prints them on one line and exits with code 2."""

EXIT_USAGE = 2  # bad input or an impossible request (CavsumoError)
EXIT_UNSAFE = 3  # the run finished but SUMO saw collisions: its results are not a clean run


class CavsumoError(Exception):
    """Bad input or an impossible request, reported to the user without a traceback."""


class ConfigError(CavsumoError):
    """A scenario file or CLI option is malformed or names an impossible value."""


class NetworkError(CavsumoError):
    """A network cannot be built or has no usable junction."""


class InfeasibleError(CavsumoError):
    """No trajectory or schedule satisfies the vehicle limits."""


class SimulationError(CavsumoError):
    """SUMO failed during a run (exit code 1: not a problem with the input)."""

    exit_code = 1
