"""FIFO (paper §III-A): a new CAV is appended to the sequence; earlier CAVs keep their times."""

from __future__ import annotations

from cavsumo.strategies.base import STRATEGIES, CrossingPlan, Strategy, ZoneSnapshot, append_new


@STRATEGIES.register("fifo")
class Fifo(Strategy):
    """Event-driven first-in-first-out by control-zone entry."""

    def __init__(self) -> None:
        self.period_s = None

    def plan(self, snapshot: ZoneSnapshot) -> CrossingPlan:
        return append_new(snapshot)
