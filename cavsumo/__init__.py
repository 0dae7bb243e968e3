"""cavsumo: cooperative crossing strategies for CAVs at signal-free intersections, in SUMO.

`cavsumo.run`, `cavsumo.sweep` and `cavsumo.load` are the Python API (docs/python-api.md);
`cavsumo.testing` checks plug-ins against the contract.
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    """The API functions, imported on first use (`import cavsumo` stays light for the CLI)."""
    if name in ("run", "sweep", "load"):
        from cavsumo import api

        return getattr(api, name)
    raise AttributeError(f"module 'cavsumo' has no attribute {name!r}")
