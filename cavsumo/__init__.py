"""cavsumo: cooperative crossing strategies for CAVs at signal-free intersections, in SUMO."""

__version__ = "0.1.0"
