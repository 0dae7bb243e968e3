"""The body clearance behind a lateral headway: enough at any speed, unchanged where 1.5 s suffices."""

from __future__ import annotations

import pytest

from cavsumo.network.build import build_cross
from cavsumo.network.clearance import needed_clearance
from cavsumo.network.reader import load_intersection


@pytest.fixture(scope="module")
def cross(tmp_path_factory):
    return load_intersection(build_cross(lengths=(100.0,) * 4, out_dir=tmp_path_factory.mktemp("cross")))


def test_the_default_headway_covers_the_bodies_at_the_papers_speed(cross):
    need = needed_clearance(cross, speeds={m.index: 15.0 for m in cross.movements}, length=5.0, min_gap=3.0)
    assert 0.0 < max(need.values()) < 1.5  # so the paper's runs are unchanged


def test_clearance_grows_as_the_crossing_speed_drops(cross):
    fast = needed_clearance(cross, speeds={m.index: 15.0 for m in cross.movements}, length=5.0, min_gap=3.0)
    slow = needed_clearance(cross, speeds={m.index: 5.0 for m in cross.movements}, length=5.0, min_gap=3.0)
    for k in fast:
        assert slow[k] == pytest.approx(fast[k] * 3.0, rel=1e-9)  # a time: distance over speed
    # a straight crossing a perpendicular straight: its rear leaves the foe's path after
    # length + min gap + about one vehicle width, the foe's front enters about a half width before
    straight = next(m for m in cross.movements if m.label == "N.straight")
    assert 1.8 < slow[straight.index] < 5.0


def test_merges_need_a_car_length_and_the_gap(cross):
    right = next(m for m in cross.movements if m.label == "N.right")
    need = needed_clearance(cross, speeds={m.index: 10.0 for m in cross.movements}, length=5.0, min_gap=3.0)
    assert need[right.index] >= (5.0 + 3.0) / 10.0


def test_stretches_are_the_runs_of_true():
    """The vectorised runs equal a walk over the flags, at both ends and in between."""
    import numpy as np

    from cavsumo.network.clearance import _stretches

    def walk(flags):
        runs, start = [], None
        for k, c in enumerate(flags):
            if c and start is None:
                start = k
            elif not c and start is not None:
                runs.append((start, k - 1))
                start = None
        return runs + ([(start, len(flags) - 1)] if start is not None else [])

    rng = np.random.default_rng(5)
    cases = [np.zeros(0, bool), np.ones(1, bool), np.zeros(3, bool), np.ones(4, bool)]
    cases += [rng.random(n) < p for n in (1, 2, 7, 50, 300) for p in (0.1, 0.5, 0.9)]
    for flags in cases:
        assert _stretches(flags) == walk(flags)
