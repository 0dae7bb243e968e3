"""Lower-level controllers; importing this package registers all of them."""

from cavsumo.control import analytic, cbf_qp  # noqa: F401  (registers)
from cavsumo.control.base import CONTROLLERS, Controller

__all__ = ["CONTROLLERS", "Controller"]
