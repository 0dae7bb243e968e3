"""sumo-gui export and replay of recorded runs (docs/replay.md)."""

from cavsumo.export.bundle import export_run
from cavsumo.export.replay import CHECK_TOLERANCE_M, ReplayResult, replay

__all__ = ["CHECK_TOLERANCE_M", "ReplayResult", "export_run", "replay"]
