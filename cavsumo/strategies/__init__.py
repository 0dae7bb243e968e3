"""Crossing-sequence strategies; importing this package registers all of them."""

from cavsumo.strategies import dynamic_resequencing, exact, fifo, mcts, modified_fifo  # noqa: F401  (registers)
from cavsumo.strategies.base import STRATEGIES, CrossingPlan, Strategy, ZoneSnapshot, ZoneVehicle

__all__ = ["STRATEGIES", "CrossingPlan", "Strategy", "ZoneSnapshot", "ZoneVehicle"]
