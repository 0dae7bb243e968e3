"""Arrival-time bounds of one vehicle at the stop line (docs/model.md "Bounds").

Notation: ``L`` distance left, ``v0`` current speed, ``v_c`` crossing speed,
``a = a_max > 0`` acceleration bound, ``d = -a_min > 0`` deceleration bound.

* ``earliest_arrival`` -- sigma, the paper's reference: full acceleration up to
  ``v_max``, then cruise; the speed at the line is free.
* ``earliest_trackable_arrival`` -- sigma-hat, the earliest arrival *at* ``v_c``:
  bang (a) - cruise (v_max) - bang (-d), or bang-bang when there is no room to
  cruise.
* ``latest_arrival`` -- the latest arrival at ``v_c``: bang (-d) - dwell (v_min)
  - bang (a), or bang-bang when there is no room to reach ``v_min``.

For every duration T with sigma-hat <= T <= latest the controller
:func:`cavsumo.control.analytic.energy_optimal` finds a feasible trajectory, and
sigma <= sigma-hat always.  All functions are pure and take plain floats.
"""

from __future__ import annotations

import math

from cavsumo import kinematics

# speeds within this of a bound are treated as on the bound (floating noise)
SPEED_TOL = 1e-9
# distances within this of zero are treated as zero
DIST_TOL = 1e-9
# relative slack on the reachability tests v_c^2 <= v0^2 + 2aL, v0^2 - v_c^2 <= 2dL
_REACH_RTOL = 1e-12


def _check_common(speed: float, a_max: float) -> None:
    if not speed >= -SPEED_TOL:
        raise ValueError(f"speed must be >= 0, got {speed}")
    if not a_max > 0:
        raise ValueError(f"a_max must be > 0, got {a_max}")


def _check_decel(a_min: float) -> None:
    if not a_min < 0:
        raise ValueError(f"a_min must be < 0 (a deceleration bound), got {a_min}")


def reachable(*, distance: float, speed: float, crossing_speed: float, a_max: float, a_min: float) -> bool:
    """True when ``crossing_speed`` can be held at the line: v_c^2 <= v0^2 + 2aL and v0^2 - v_c^2 <= 2dL.

    Needed by both the earliest and the latest arrival at a given crossing speed; a
    tiny relative slack absorbs rounding on the boundary (pure acceleration or
    pure braking).
    """
    L, v0, vc = float(distance), max(float(speed), 0.0), float(crossing_speed)
    a, d = float(a_max), -float(a_min)
    if L < -DIST_TOL:
        return False
    L = max(L, 0.0)
    slack = _REACH_RTOL * (v0 * v0 + vc * vc + (a + d) * L) + 1e-15
    return vc * vc - v0 * v0 <= 2.0 * a * L + slack and v0 * v0 - vc * vc <= 2.0 * d * L + slack


def earliest_arrival(*, distance: float, speed: float, v_max: float, a_max: float) -> float:
    """sigma: time to cover ``distance`` accelerating at ``a_max`` until ``v_max``, then cruising.

    The paper's reference for the delay (terminal speed free).  Cases:
    ``d_a = (v_max^2 - v0^2) / 2a``; if ``L >= d_a``:
    ``sigma = (v_max - v0)/a + (L - d_a)/v_max``, else ``sigma = (sqrt(v0^2 + 2aL) - v0)/a``.
    ``distance <= 0`` gives 0.  A vehicle already faster than ``v_max`` is taken as
    it is: it holds ``v0`` (sigma = L/v0), which stays a lower bound of sigma-hat.
    """
    _check_common(speed, a_max)
    if not v_max > 0:
        raise ValueError(f"v_max must be > 0, got {v_max}")
    L, v0, a, vm = float(distance), max(float(speed), 0.0), float(a_max), float(v_max)
    if L <= 0.0:
        return 0.0
    if v0 > vm + SPEED_TOL:
        return L / v0
    v0 = min(v0, vm)
    d_a = (vm * vm - v0 * v0) / (2.0 * a)
    if L >= d_a:
        return (vm - v0) / a + (L - d_a) / vm
    return (math.sqrt(v0 * v0 + 2.0 * a * L) - v0) / a


def earliest_trackable_arrival(
    *, distance: float, speed: float, crossing_speed: float, v_max: float, a_max: float, a_min: float
) -> float:
    """sigma-hat: earliest arrival reaching the line at exactly ``crossing_speed``.

    With ``d1 = (v_max^2 - v0^2)/2a``, ``d3 = (v_max^2 - v_c^2)/2d``:
    if ``d1 + d3 <= L`` the fastest plan is bang-cruise-bang,
    ``(v_max - v0)/a + (v_max - v_c)/d + (L - d1 - d3)/v_max``; otherwise bang-bang
    peaking at ``v^ = sqrt((2adL + d v0^2 + a v_c^2)/(a + d))``,
    ``(v^ - v0)/a + (v^ - v_c)/d``.  Returns ``math.inf`` when ``v_c`` cannot be
    reached at the line (``v_c^2 > v0^2 + 2aL`` or ``v0^2 - v_c^2 > 2dL``) or
    exceeds ``v_max``.  A vehicle faster than ``v_max`` first brakes at ``a_min``
    down to ``v_max`` (the quickest way back within the limit); speeds above
    ``v_max`` by less than ``SPEED_TOL`` are clamped.
    """
    _check_common(speed, a_max)
    _check_decel(a_min)
    if not v_max > 0:
        raise ValueError(f"v_max must be > 0, got {v_max}")
    L, v0, vc = float(distance), max(float(speed), 0.0), float(crossing_speed)
    a, d, vm = float(a_max), -float(a_min), float(v_max)
    if vc < -SPEED_TOL or vc > vm + SPEED_TOL:
        return math.inf
    vc = min(max(vc, 0.0), vm)
    if not reachable(distance=L, speed=v0, crossing_speed=vc, a_max=a, a_min=-d):
        return math.inf
    L = max(L, 0.0)
    t_pre = 0.0
    if v0 > vm + SPEED_TOL:
        # forced braking down to v_max; fits before the line since v_c <= v_max
        t_pre, braked = kinematics.braking(v0, vm, d)
        L = max(L - braked, 0.0)
    v0 = min(v0, vm)
    d1 = (vm * vm - v0 * v0) / (2.0 * a)
    d3 = (vm * vm - vc * vc) / (2.0 * d)
    if d1 + d3 <= L:
        return t_pre + (vm - v0) / a + (vm - vc) / d + (L - d1 - d3) / vm
    vh = math.sqrt(max((2.0 * a * d * L + d * v0 * v0 + a * vc * vc) / (a + d), 0.0))
    vh = min(max(vh, v0, vc), vm)
    return t_pre + (vh - v0) / a + (vh - vc) / d


def latest_arrival(
    *, distance: float, speed: float, crossing_speed: float, v_min: float, a_max: float, a_min: float
) -> float:
    """Latest arrival reaching the line at exactly ``crossing_speed``.

    The slowest plan brakes at ``a_min`` to ``v_min``, dwells there, and accelerates
    at ``a_max`` to ``v_c`` just in time.  With ``d1 = (v0^2 - v_min^2)/2d``,
    ``d3 = (v_c^2 - v_min^2)/2a``:

    * ``d1 + d3 <= L`` and ``v_min = 0``: the vehicle can stop and wait -> ``math.inf``;
    * ``d1 + d3 <= L`` and ``v_min > 0``:
      ``(v0 - v_min)/d + (v_c - v_min)/a + (L - d1 - d3)/v_min``;
    * otherwise bang-bang through the lowest speed
      ``v* = sqrt((a v0^2 + d v_c^2 - 2adL)/(a + d))``: ``(v0 - v*)/d + (v_c - v*)/a``;
    * the line cannot be reached at ``v_c`` (see :func:`reachable`) or
      ``v_c < v_min``: ``-math.inf`` (no feasible arrival).

    A vehicle already slower than ``v_min`` relaxes the floor to its own speed.
    """
    _check_common(speed, a_max)
    _check_decel(a_min)
    if not v_min >= 0:
        raise ValueError(f"v_min must be >= 0, got {v_min}")
    L, v0, vc = float(distance), max(float(speed), 0.0), float(crossing_speed)
    a, d = float(a_max), -float(a_min)
    if vc < float(v_min) - SPEED_TOL or vc < -SPEED_TOL:
        return -math.inf
    vc = max(vc, 0.0)
    if not reachable(distance=L, speed=v0, crossing_speed=vc, a_max=a, a_min=-d):
        return -math.inf
    L = max(L, 0.0)
    vlo = min(float(v_min), v0, vc)
    d1 = (v0 * v0 - vlo * vlo) / (2.0 * d)
    d3 = (vc * vc - vlo * vlo) / (2.0 * a)
    if d1 + d3 <= L:
        if vlo <= 0.0:
            return math.inf
        return (v0 - vlo) / d + (vc - vlo) / a + (L - d1 - d3) / vlo
    vs = math.sqrt(max((a * v0 * v0 + d * vc * vc - 2.0 * a * d * L) / (a + d), 0.0))
    vs = max(min(vs, v0, vc), vlo)
    return (v0 - vs) / d + (vc - vs) / a
