"""A "longest queue first" crossing-sequence strategy for cavsumo, installed as a plug-in.

Its distribution declares the entry point `longest-queue` in the group `cavsumo.strategies`,
so once installed `cavsumo run --strategy longest-queue` finds it by that short name.
"""

from longest_queue.strategy import LongestQueueFirst

__all__ = ["LongestQueueFirst"]
