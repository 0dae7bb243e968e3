"""The contract every registered strategy and controller must meet, through the public
checkers of cavsumo.testing (Gymnasium-style): the plan is a permutation of the zone CAVs,
same-lane order is kept, every headway holds (also against reservations of CAVs that
already left), committed CAVs keep their times, the output is identical for the same
seed, and the plan is feasible whenever the current plan with new CAVs appended is."""

import pytest

from cavsumo.strategies import STRATEGIES
from cavsumo.strategies.base import CrossingPlan, Strategy, append_new, plan_of
from cavsumo.testing import ContractError, check_controller, check_strategy

NAMES = STRATEGIES.names()
# every strategy, and the python reference kernel of those that have a compiled one
VARIANTS = [(n, None) for n in NAMES] + [
    (n, "python") for n in NAMES if "kernel" in [p.name for p in STRATEGIES.parameters(n)]
]


@pytest.mark.parametrize("name, kernel", VARIANTS)
def test_contract(name, kernel):
    """cavsumo.testing.check_strategy, the checker plug-in authors run, on every built-in."""
    params = {} if kernel is None else {"kernel": kernel}
    if "iterations" in [p.name for p in STRATEGIES.parameters(name)]:
        params["iterations"] = 40  # a fixed count: reproducible
    check_strategy(name, params=params, cases=25, seed=7)


def test_the_checker_catches_each_breach():
    class Reversed(Strategy):
        def __init__(self) -> None:
            self.period_s = None

        def plan(self, snapshot):
            plan = append_new(snapshot)
            order = tuple(reversed(plan.order))
            return plan_of(snapshot.problem, order, 1)

    class Moody(Strategy):
        calls = 0

        def __init__(self) -> None:
            self.period_s = None

        def plan(self, snapshot):
            Moody.calls += 1
            plan = append_new(snapshot)
            return CrossingPlan(plan.order, plan.arrivals, plan.objective_s, Moody.calls)

    class Hasty(Strategy):
        def __init__(self) -> None:
            self.period_s = None

        def plan(self, snapshot):
            plan = append_new(snapshot)
            return CrossingPlan(plan.order, tuple(a - 1.0 for a in plan.arrivals), plan.objective_s, 1)

    with pytest.raises(ContractError, match="within a lane"):
        check_strategy(Reversed)
    with pytest.raises(ContractError, match="not deterministic"):
        check_strategy(Moody)
    with pytest.raises(ContractError, match="before the order allows"):
        check_strategy(Hasty)
    with pytest.raises(ContractError, match="is not a Strategy subclass"):
        check_strategy(dict)


@pytest.mark.parametrize("name", ["analytic", "cbf-qp"])
def test_controller_contract(name):
    check_controller(name)


def test_the_controller_checker_catches_bad_commands():
    from cavsumo.control.analytic import AnalyticController

    class Floored(AnalyticController):
        def command(self, **kw):
            return 10.0  # far above a_max

    with pytest.raises(ContractError, match="outside"):
        check_controller(Floored)


@pytest.mark.parametrize("name", NAMES)
def test_rejects_unknown_parameter(name):
    from cavsumo.errors import ConfigError

    with pytest.raises(ConfigError, match="has no parameter 'nonsense'"):
        STRATEGIES.create(name, {"nonsense": 1})


def test_unknown_strategy_lists_known():
    from cavsumo.errors import ConfigError

    with pytest.raises(ConfigError) as err:
        STRATEGIES.create("magic", {})
    for name in NAMES:
        assert name in str(err.value)
