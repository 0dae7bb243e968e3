"""The contract every registered strategy and controller must meet, through the public
checkers of cavsumo.testing (Gymnasium-style): the plan is a permutation of the zone CAVs,
same-lane order is kept, every headway holds (also against reservations of CAVs that
already left), committed CAVs keep their times, the output is identical for the same
seed, and the plan is feasible whenever the current plan with new CAVs appended is."""

import pytest

from cavsumo.control.base import inline_command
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


def test_only_a_controller_that_says_so_has_its_command_computed_inline():
    """Controller.tracks_plan: the analytic controller's command is the plan's speed one step
    ahead, so the loop computes it without the call; a subclass with its own command is called
    (unless it says it tracks the plan, which the checker then holds it to)."""
    from cavsumo.control.analytic import AnalyticController
    from cavsumo.control.cbf_qp import CbfQpController

    class Own(AnalyticController):
        def command(self, **kw):
            return 0.5 * super().command(**kw)

    class Claims(Own):
        tracks_plan = True

    class Inherits(AnalyticController):
        pass

    class Under(Claims):
        pass

    class Disclaims(AnalyticController):
        tracks_plan = False

    class GentleMixin:
        def command(self, **kw):
            return min(super().command(**kw), 0.1)

    class Mixed(GentleMixin, AnalyticController):
        pass

    class Replaced(AnalyticController):
        def __init__(self):
            self.command = lambda **kw: 0.0

    assert AnalyticController.tracks_plan and Inherits.tracks_plan and Under.tracks_plan
    assert not CbfQpController.tracks_plan and not Own.tracks_plan and not Disclaims.tracks_plan
    assert not Mixed.tracks_plan  # its command comes from a mixin that does not say so
    assert inline_command(AnalyticController()) and not inline_command(Mixed())
    assert not inline_command(Replaced())  # the instance's own command is called
    check_controller(AnalyticController)
    with pytest.raises(ContractError, match="tracks_plan is True"):
        check_controller(Claims)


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


@pytest.mark.sumo
def test_the_loop_calls_a_controller_with_its_own_command(tmp_path):
    """A plug-in controller deriving from the analytic one with its own `command`: the step loop
    calls it for every planned CAV and step (it is not computed inline), and its commands drive
    the run (its CAVs accelerate at most 0.1 m/s², the analytic controller's more)."""
    from cavsumo.config import RunConfig, Scenario
    from cavsumo.control.analytic import AnalyticController
    from cavsumo.control.base import CONTROLLERS
    from cavsumo.pipeline import run_scenario

    calls = []

    @CONTROLLERS.register("test-gentle")
    class Gentle(AnalyticController):
        def command(self, **kw):
            calls.append(kw["t"])
            return min(super().command(**kw), 0.1)

    sc = Scenario(run=RunConfig(duration_s=60.0, seed=3))
    try:
        gentle = run_scenario(sc.replace(controller="test-gentle"), out_dir=tmp_path / "gentle")
    finally:
        CONTROLLERS._items.pop("test-gentle")
    plain = run_scenario(sc, out_dir=tmp_path / "plain")
    assert gentle.summary["collisions"] == 0 and len(gentle.vehicles) > 5
    assert len(calls) > 100
    assert gentle.summary["max_accel_mps2"] <= 0.1 + 1e-6 < plain.summary["max_accel_mps2"]


@pytest.mark.sumo
def test_the_loop_never_brakes_a_cav_harder_than_it_can(tmp_path):
    """A command below full braking (a stale plan asking a CAV to stand where it already is, or a
    plug-in's) is applied at a_min: followers keep their distance for a leader that brakes at
    a_min, so a CAV stopped within a step is hit from behind (Ingolstadt DR, 900 veh/h, seed 2:
    two collisions). Only the safety monitor may cut harder, and in this run it does not."""
    import xml.etree.ElementTree as ET

    from cavsumo.config import RunConfig, Scenario
    from cavsumo.control.analytic import AnalyticController
    from cavsumo.control.base import CONTROLLERS
    from cavsumo.pipeline import run_scenario

    @CONTROLLERS.register("test-harsh")
    class Harsh(AnalyticController):
        def command(self, **kw):
            return -1000.0 if kw["t"] >= 20.0 else super().command(**kw)  # "stop now" from 20 s on

    sc = Scenario(run=RunConfig(duration_s=40.0, seed=3, fcd=True))
    try:
        res = run_scenario(sc.replace(controller="test-harsh"), out_dir=tmp_path / "harsh")
    finally:
        CONTROLLERS._items.pop("test-harsh")
    assert res.summary["collisions"] == 0 and res.summary["safety_interventions"] == 0
    last: dict[str, float] = {}
    worst = 0.0
    braked = set()
    for step in ET.parse(tmp_path / "harsh" / "fcd.xml").getroot().iter("timestep"):
        for veh in step.iter("vehicle"):
            vid, v = veh.get("id"), float(veh.get("speed"))
            if vid in last:
                worst = min(worst, (v - last[vid]) / sc.run.step_s)
                if v < last[vid] - 1e-6 and float(step.get("time")) > 20.0:
                    braked.add(vid)
            last[vid] = v
    a_min = sc.vehicle.a_min
    assert len(braked) >= 3, braked  # the commands were applied: CAVs braked
    assert worst >= a_min - 1e-6, worst  # at a_min at most
