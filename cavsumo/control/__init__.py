"""Lower-level controllers; importing this package registers all of them."""

from cavsumo.control import analytic  # noqa: F401  (registers)
from cavsumo.control.base import CONTROLLERS, Controller

__all__ = ["CONTROLLERS", "Controller"]
