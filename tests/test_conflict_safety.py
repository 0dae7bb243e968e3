"""Property: CAVs scheduled under either conflict model never touch inside the junction.

The cross is built at several junction sizes. Random sets of CAVs (random movements,
random earliest arrival times) are sequenced in a random order that keeps each lane's
order and timed by the project's own scheduler (`cavsumo.scheduling.schedule`, the
problem built as the runner builds it: uses = (resource, offset / v_c)). Each CAV then
crosses at the constant crossing speed along its movement's centre line (SUMO lane
positions; straight on along the incoming lane before the stop line and along the
outgoing lane after the junction). A body is the piece of centre line from 5 m behind
the front to the min gap (2.5 m) in front of it; while both bodies are in the junction
they must stay more than a vehicle width (1.8 m) apart, checked every 0.02 s.

The checker is independent of the model's own safety analysis (it samples the bodies);
the paper's bare quadrant model fails it on a large junction, which shows it can fail.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("sumolib")

from cavsumo.errors import NetworkError  # noqa: E402
from cavsumo.network.build import build_cross  # noqa: E402
from cavsumo.network.model import QUADRANTS, SAFE_HEADWAY_M, ConflictModel  # noqa: E402
from cavsumo.network.reader import load_intersection  # noqa: E402
from cavsumo.scheduling.schedule import SchedulingProblem, arrival_times, violations  # noqa: E402

pytestmark = pytest.mark.sumo  # builds networks with netconvert

LENGTH, MIN_GAP, WIDTH = 5.0, 2.5, 1.8
DT = 0.02  # s, the time grid of the check
SAMPLE = 0.1  # m, spacing of the points a body is checked at
HEADWAY = 1.5  # s, rear and lateral
SIZES = {"default": 0.0, "15m": 15.0, "30m": 30.0, "45m": 45.0}  # straight path through the junction
SPEEDS = (15.0, 10.0)
CASES = 120  # random CAV sets per size, model and speed


@pytest.fixture(scope="module")
def nets(tmp_path_factory):
    root = tmp_path_factory.mktemp("sizes")
    return {name: build_cross(lengths=(250.0,) * 4, out_dir=root / name, conflict_zone=z) for name, z in SIZES.items()}


@pytest.fixture(scope="module")
def models(nets):
    return {name: load_intersection(net) for name, net in nets.items()}


# --------------------------------------------------------------------------- the paper's bare model


def _quadrant(x: float, y: float) -> int:
    return QUADRANTS.index(("N" if y >= 0 else "S") + ("E" if x >= 0 else "W"))


def paper_subzones(model) -> ConflictModel:
    """The paper's model as it was: the four quadrants around the centre (0, 0), the
    offset where each movement's centre line enters each (0 for the first), nothing else."""
    uses = []
    for m in model.movements:
        row: dict[int, float] = {}
        for (x0, y0), (x1, y1), s0, s1 in zip(m.shape, m.shape[1:], m.shape_s, m.shape_s[1:]):
            n = max(2, int((s1 - s0) / 0.001))
            for k in range(n):  # walk the segment in 1 mm steps
                f = (k + 0.5) / n
                q = _quadrant(x0 + f * (x1 - x0), y0 + f * (y1 - y0))
                if q not in row:
                    row[q] = 0.0 if not row else s0 + k / n * (s1 - s0)
        uses.append(tuple(sorted(row.items(), key=lambda rs: rs[1])))
    return ConflictModel("paper-subzones", QUADRANTS, tuple(uses))


# --------------------------------------------------------------------------- kinematics and the check


def centre_points(m, s: np.ndarray) -> np.ndarray:
    """Points of m's centre line at lane positions s (any shape), straight on beyond both ends."""
    ss, pts = np.asarray(m.shape_s), np.asarray(m.shape)
    out = np.stack([np.interp(s, ss, pts[:, 0]), np.interp(s, ss, pts[:, 1])], axis=-1)
    (hx0, hy0), (hx1, hy1) = m.headings
    before, after = (s < ss[0])[..., None], (s > ss[-1])[..., None]
    back = np.stack([pts[0, 0] + (s - ss[0]) * hx0, pts[0, 1] + (s - ss[0]) * hy0], axis=-1)
    ahead = np.stack([pts[-1, 0] + (s - ss[-1]) * hx1, pts[-1, 1] + (s - ss[-1]) * hy1], axis=-1)
    return np.where(before, back, np.where(after, ahead, out))


BODY = np.arange(-LENGTH, MIN_GAP + 1e-9, SAMPLE)  # offsets of the checked points from the front
MID = (MIN_GAP - LENGTH) / 2  # the body's middle; every point is within 3.75 m of it


def min_distance(mi, ai: float, mj, aj: float, v: float) -> float:
    """Smallest distance between the two bodies on the time grid while both are in the junction
    (front plus min gap past the stop line, rear not yet out); inf if they never are together."""
    lo = max(ai, aj) - MIN_GAP / v
    hi = min(ai + (mi.path_length + LENGTH) / v, aj + (mj.path_length + LENGTH) / v)
    t = np.arange(math.ceil(lo / DT), math.floor(hi / DT) + 1) * DT
    if not len(t):
        return math.inf
    si, sj = v * (t - ai), v * (t - aj)
    # bodies whose middles are 9.3 m apart cannot be closer than 1.8 m: skip those steps
    near = np.linalg.norm(centre_points(mi, si + MID) - centre_points(mj, sj + MID), axis=1) < LENGTH + MIN_GAP + WIDTH
    if not near.any():
        return math.inf
    pi = centre_points(mi, si[near, None] + BODY[None, :])
    pj = centre_points(mj, sj[near, None] + BODY[None, :])
    # every pair of points at every step; x and y apart and the root of the smallest square
    # only: the same numbers as sqrt(((pi - pj) ** 2).sum(-1)).min(), without a 4-d array
    dx = pi[:, :, None, 0] - pj[:, None, :, 0]
    dy = pi[:, :, None, 1] - pj[:, None, :, 1]
    return float(np.sqrt((dx * dx + dy * dy).min()))


def schedule(
    model,
    cm: ConflictModel,
    movements: list[int],
    earliest: list[float],
    v: float,
    rng: np.random.Generator | None = None,
    headway: float = HEADWAY,
) -> list[float]:
    """Arrival times at the stop line of a random order that keeps each lane's order
    (without ``rng``: the order given)."""
    lanes = sorted({m.from_lane for m in model.movements})
    n = len(movements)
    lane = [lanes.index(model.movements[k].from_lane) for k in movements]
    problem = SchedulingProblem(
        lane=tuple(lane),
        earliest=tuple(earliest),
        latest=(math.inf,) * n,
        reference=tuple(earliest),
        uses=tuple(tuple((r, s / v) for r, s in cm.uses[k]) for k in movements),
        clearance=(headway,) * n,
        rear_headway=headway,
        fixed=(None,) * n,
        counted=(True,) * n,
        n_resources=len(cm.resources),
    )
    queues: dict[int, list[int]] = {}
    for i in sorted(range(n), key=lambda i: earliest[i]):  # a lane's CAVs in the order they arrive
        queues.setdefault(lane[i], []).append(i)
    order = []
    while rng is not None and queues:
        pick = sorted(queues)[int(rng.integers(len(queues)))]
        order.append(queues[pick].pop(0))
        if not queues[pick]:
            del queues[pick]
    if rng is None:
        order = list(range(n))
    arrivals = arrival_times(problem, order)
    assert violations(problem, order, arrivals) == []
    by_cav = dict(zip(order, arrivals))
    return [by_cav[i] for i in range(n)]


def worst_case(model, cm: ConflictModel, v: float, *, seed: int, cases: int = CASES, stop_at_clash: bool = False):
    """(smallest body distance, description) over random CAV sets."""
    rng = np.random.default_rng(seed)
    worst = (math.inf, "")
    for _ in range(cases):
        n = int(rng.integers(2, 11))
        movements = [int(k) for k in rng.integers(len(model.movements), size=n)]
        earliest = [float(t) for t in rng.uniform(0.0, 1.0 * n, size=n)]  # dense: the scheduler packs them
        arrivals = schedule(model, cm, movements, earliest, v, rng)
        for i in range(n):
            mi = model.movements[movements[i]]
            for j in range(i + 1, n):
                mj = model.movements[movements[j]]
                d = min_distance(mi, arrivals[i], mj, arrivals[j], v)
                if d < worst[0]:
                    worst = (d, f"{mi.label} at {arrivals[i]:.2f} s, {mj.label} at {arrivals[j]:.2f} s")
                    if stop_at_clash and d < WIDTH:
                        return worst
    return worst


# --------------------------------------------------------------------------- tests


def test_checker_sees_a_crossing_and_a_safe_pass(models):
    m = models["default"]
    ns, es = m.movement_for("N", "straight"), m.movement_for("E", "straight")
    # they cross 5.6 m into N->S and 8.8 m into E->W: arriving 3.2 m apart they meet there
    assert min_distance(ns, 0.0, es, -3.2 / 15.0, 15.0) < 0.05
    assert min_distance(ns, 0.0, es, 10.0, 15.0) == math.inf  # never in the junction together
    ss = m.movement_for("S", "straight")
    assert min_distance(ns, 0.0, ss, 0.0, 15.0) == pytest.approx(3.2, abs=1e-6)  # opposite lanes side by side


def test_bare_paper_model_is_what_the_model_starts_from(models, nets):
    for name, net in nets.items():
        bare = load_intersection(net, safe_headway_m=math.inf).conflict_model("subzones")
        paper = paper_subzones(models[name])
        assert bare.resources == paper.resources == QUADRANTS
        for row, want in zip(bare.uses, paper.uses):
            assert [r for r, _ in row] == [r for r, _ in want]
            assert [s for _, s in row] == pytest.approx([s for _, s in want], abs=0.01)
    # on netconvert's default junction the model is still exactly the paper's
    default = models["default"].conflict_model("subzones")
    assert default.resources == QUADRANTS
    assert default.uses == load_intersection(nets["default"], safe_headway_m=math.inf).conflict_model("subzones").uses


@pytest.mark.parametrize("v", SPEEDS)
def test_paper_model_collides_on_a_large_junction(models, v):
    """The test can fail: the bare quadrants let bodies touch on the 45 m junction."""
    model = models["45m"]
    d, what = worst_case(model, paper_subzones(model), v, seed=7, stop_at_clash=True)
    assert d < WIDTH, f"expected the bare subzone model to let two bodies touch (closest: {what})"


def test_paper_model_is_safe_on_the_default_junction(models):
    model = models["default"]
    for v in SPEEDS:
        d, what = worst_case(model, paper_subzones(model), v, seed=3)
        assert d >= WIDTH, what


@pytest.mark.parametrize("v", SPEEDS)
@pytest.mark.parametrize("conflict_model", ["subzones", "geometry"])
@pytest.mark.parametrize("size", list(SIZES))
def test_no_two_bodies_touch(models, size, conflict_model, v):
    model = models[size]
    cm = model.conflict_model(conflict_model)
    assert cm.min_headway_m is not None and cm.min_headway_m <= SAFE_HEADWAY_M <= HEADWAY * v
    seed = 1000 * list(SIZES).index(size) + 10 * int(v) + (conflict_model == "geometry")
    d, what = worst_case(model, cm, v, seed=seed)
    assert d >= WIDTH, f"{size} {conflict_model} v_c={v}: bodies {d:.3f} m apart ({what})"


def test_min_headway_is_the_real_limit(models, nets):
    """Two CAVs with equal earliest times, so the second is placed exactly at the headway:
    at 0.2 m above the model's min_headway_m no pair touches, 0.3 m below it some pair
    does (the bound is tight), for the bare quadrants and the geometry model as built."""
    model = models["45m"]
    bare = load_intersection(nets["45m"], safe_headway_m=math.inf).conflict_model("subzones")
    v = 10.0
    for cm in (bare, model.conflict_model("geometry")):
        h = cm.min_headway_m
        for distance, touches in ((h + 0.2, False), (h - 0.3, True)):
            found = math.inf
            for i in range(len(model.movements)):
                for j in range(len(model.movements)):
                    if i != j:
                        a = schedule(model, cm, [i, j], [0.0, 0.0], v, headway=distance / v)
                        found = min(found, min_distance(model.movements[i], a[0], model.movements[j], a[1], v))
            assert (found < WIDTH) == touches, (cm.name, distance, found)


def test_fixed_models_reach_the_promised_headway(models, nets):
    for name, model in models.items():
        bare = load_intersection(nets[name], safe_headway_m=math.inf)
        for cm_name, cm in model.conflicts.items():
            assert cm.min_headway_m <= SAFE_HEADWAY_M
            # the fix only adds resources: every pair the bare model kept apart stays apart
            assert set(bare.conflict_model(cm_name).resources) <= set(cm.resources)
            assert bare.conflict_model(cm_name).conflicting_pairs() <= cm.conflicting_pairs()
    assert models["45m"].conflict_model("subzones").min_headway_m <= SAFE_HEADWAY_M
    assert load_intersection(nets["45m"], safe_headway_m=math.inf).conflict_model("subzones").min_headway_m > 25.0


def test_a_model_that_cannot_be_made_safe_is_refused_in_one_line(nets):
    # 20 m vehicles: a right turner must be 24.3 m ahead of the straight CAV behind it,
    # more than 1.5 s at 10 m/s plus anything the 9 m right-turn path can add
    model = load_intersection(nets["default"], vehicle_length=20.0)
    assert set(model.refused) == {"subzones", "geometry"} and not model.conflicts
    for name in ("subzones", "geometry"):
        with pytest.raises(NetworkError) as info:
            model.conflict_model(name)
        text = str(info.value)
        assert text.startswith(f"conflict model '{name}' is not safe at junction C: ") and "\n" not in text
        assert "must be 24.3 m ahead of" in text
