"""The intersection as the schedulers see it: approaches, movements and conflict models.

Plain data (frozen dataclasses) and the constants they are built with. How the data
is obtained lives elsewhere, so that everything using the model needs only this
module: ``reader`` reads one junction of a SUMO ``net.xml`` into an
IntersectionModel, ``conflicts`` builds its conflict models (the module doc there
explains both models and the safety analysis), ``geometry`` holds the plane
geometry both use.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from cavsumo.errors import ConfigError, NetworkError
from cavsumo.network.geometry import EPS, Point, stations

__all__ = [
    "Approach",
    "CONFLICT_MODELS",
    "ConflictModel",
    "IntersectionModel",
    "Movement",
    "MIN_GAP",
    "Point",
    "QUADRANTS",
    "SAFE_HEADWAY_M",
    "TURNS",
    "VEHICLE_LENGTH",
    "VEHICLE_WIDTH",
    "check_approach_names",
]

VEHICLE_WIDTH = 1.8
"""Vehicle width (m) below which two non-crossing centre lines still conflict."""

VEHICLE_LENGTH = 5.0
"""Vehicle length (m) of the bodies the safety analysis keeps apart."""

MIN_GAP = 2.5
"""Free space (m) every body keeps in front of it (SUMO's minGap)."""

SAFE_HEADWAY_M = 15.0
"""Headway distance ``Δt·v_c`` (m) every conflict model is made safe for: 1.5 s at 10 m/s."""

TURNS: tuple[str, ...] = ("left", "straight", "right")

QUADRANTS: tuple[str, ...] = ("NE", "NW", "SW", "SE")
"""Subzone resources, in the order of the mathematical quadrants I-IV."""

CONFLICT_MODELS: Mapping[str, str] = MappingProxyType(
    {
        "subzones": (
            "the paper's four quadrants; only for a four-arm junction with right-hand traffic "
            "whose straight, left and right movements pass 2, 3 and 1 quadrants"
        ),
        "geometry": "the crossing, merge and near-miss points of the centre lines; any junction",
    }
)
"""The conflict models by name, with what each is and where it applies (``conflicts``)."""


@dataclass(frozen=True)
class Approach:
    """An incoming edge of the junction and its control zone.

    ``name`` is the compass side the road comes from (N/E/S/W) when every
    approach gets a distinct one from the geometry, else the edge id.
    ``zone_length`` is the length of the incoming lane (the shortest one if the
    edge has several), i.e. the control zone available on this edge.
    """

    name: str
    edge_id: str
    lane_ids: tuple[str, ...]
    zone_length: float


@dataclass(frozen=True)
class Movement:
    """One junction connection (incoming lane -> outgoing lane) usable by cars.

    ``via`` are the internal lanes in driving order, ``path_length`` their total
    length (stop line to the outgoing lane), ``link_index`` the junction link
    index (for ``sumolib`` ``node.areFoes``), ``shape`` the centre line through
    the junction, ``shape_s`` the lane position (m from the stop line, as SUMO counts
    it along each internal lane) of each point of ``shape``, ``headings`` the unit
    directions of the incoming lane at the stop line and of the outgoing lane at
    its start.
    """

    index: int
    approach: str
    from_lane: str
    to_lane: str
    via: tuple[str, ...]
    turn: str
    path_length: float
    link_index: int
    shape: tuple[Point, ...]
    shape_s: tuple[float, ...] = ()
    headings: tuple[Point, Point] | None = None

    @property
    def label(self) -> str:
        """Short readable name, e.g. ``N.left``."""
        return f"{self.approach}.{self.turn}"

    def position(self, s: float) -> Point:
        """The centre-line point at lane position ``s`` (m from the stop line).

        Before the stop line (``s < 0``) the line is continued straight back along
        the incoming lane's direction, past the end of the path straight on along the
        outgoing lane's (``headings``; the first/last segment where they are unknown).
        """
        pts, ss = self.shape, self.shape_s or stations(self.shape)
        if len(pts) < 2:
            raise NetworkError(f"movement {self.label} has no centre line")
        if s < ss[0] or s > ss[-1]:
            end = 0 if s < ss[0] else -1
            if self.headings is not None and any(self.headings[0 if end == 0 else 1]):
                hx, hy = self.headings[0 if end == 0 else 1]
            else:
                (ax, ay), (bx, by) = (pts[0], pts[1]) if end == 0 else (pts[-2], pts[-1])
                n = math.hypot(bx - ax, by - ay)
                hx, hy = (bx - ax) / n, (by - ay) / n
            d = s - ss[end]
            return pts[end][0] + d * hx, pts[end][1] + d * hy
        k = max(i for i in range(len(pts) - 1) if ss[i] <= s) if s < ss[-1] else len(pts) - 2
        (x0, y0), (x1, y1), s0, s1 = pts[k], pts[k + 1], ss[k], ss[k + 1]
        f = (s - s0) / (s1 - s0) if s1 - s0 > EPS else 0.0
        return x0 + f * (x1 - x0), y0 + f * (y1 - y0)


@dataclass(frozen=True)
class ConflictModel:
    """Conflict resources and where each movement reaches them.

    ``uses[m]`` lists ``(resource index, offset m from the stop line)`` for
    movement ``m``, sorted by offset. Two movements conflict when they share a
    resource; the scheduler keeps their arrivals there ``Δt`` apart.
    ``min_headway_m`` is the smallest headway distance ``Δt·v_c`` (every lateral
    and the rear headway times the crossing speed) at which these resources keep
    any two vehicle bodies apart (None: not analysed).
    """

    name: str
    resources: tuple[str, ...]
    uses: tuple[tuple[tuple[int, float], ...], ...]
    min_headway_m: float | None = None

    def __post_init__(self) -> None:
        for m, row in enumerate(self.uses):
            offsets = [s for _, s in row]
            if offsets != sorted(offsets):
                raise ValueError(f"conflict model {self.name}: offsets of movement {m} are not sorted")
            for r, s in row:
                if not 0 <= r < len(self.resources) or not math.isfinite(s) or s < 0:
                    raise ValueError(f"conflict model {self.name}: bad use ({r}, {s}) of movement {m}")
            if len({r for r, _ in row}) != len(row):
                raise ValueError(f"conflict model {self.name}: movement {m} uses a resource twice")

    def resources_of(self, movement: int) -> tuple[int, ...]:
        """Resource indices used by ``movement``, in the order it reaches them."""
        return tuple(r for r, _ in self.uses[movement])

    def offset(self, movement: int, resource: int) -> float:
        """Distance (m) from the stop line at which ``movement`` reaches ``resource``."""
        for r, s in self.uses[movement]:
            if r == resource:
                return s
        raise ValueError(f"movement {movement} does not use resource {self.resources[resource]!r}")

    def users(self, resource: int) -> tuple[int, ...]:
        """Movements that use ``resource``, by index."""
        return tuple(m for m, row in enumerate(self.uses) if any(r == resource for r, _ in row))

    def conflicting_pairs(self) -> frozenset[tuple[int, int]]:
        """All movement pairs ``(i, j)``, ``i < j``, that share at least one resource."""
        pairs = set()
        for r in range(len(self.resources)):
            us = self.users(r)
            pairs.update((a, b) for k, a in enumerate(us) for b in us[k + 1 :])
        return frozenset(pairs)


@dataclass(frozen=True)
class IntersectionModel:
    """Approaches, movements and conflict models of one junction."""

    junction_id: str
    approaches: tuple[Approach, ...]
    movements: tuple[Movement, ...]
    conflicts: Mapping[str, ConflictModel] = field(hash=False)
    refused: Mapping[str, str] = field(default_factory=dict, hash=False)
    """Conflict models that cannot be made safe here, with the reason."""

    def __post_init__(self) -> None:
        for name in ("conflicts", "refused"):
            if not isinstance(getattr(self, name), MappingProxyType):
                object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))

    def movement(self, from_lane: str, to_lane: str) -> Movement:
        """The movement from lane ``from_lane`` to lane ``to_lane``."""
        for m in self.movements:
            if m.from_lane == from_lane and m.to_lane == to_lane:
                return m
        known = ", ".join(f"{m.from_lane}->{m.to_lane}" for m in self.movements)
        raise ValueError(f"no movement {from_lane}->{to_lane} at junction {self.junction_id}; known: {known}")

    def movement_for(self, approach: str, turn: str) -> Movement:
        """The single movement of ``approach`` with ``turn`` ('left'/'straight'/'right')."""
        found = [m for m in self.movements if m.approach == approach and m.turn == turn]
        if len(found) == 1:
            return found[0]
        known = ", ".join(m.label for m in self.movements)
        what = "several movements" if found else "no movement"
        raise ValueError(f"{what} {approach}.{turn} at junction {self.junction_id}; known: {known}")

    def approach(self, name: str) -> Approach:
        """The approach called ``name``."""
        for a in self.approaches:
            if a.name == name:
                return a
        known = ", ".join(a.name for a in self.approaches)
        raise ValueError(f"no approach {name!r} at junction {self.junction_id}; known: {known}")

    def conflict_model(self, name: str) -> ConflictModel:
        """The conflict model called ``name`` ('subzones' or 'geometry').

        Raises NetworkError for a model refused here (see ``refused``), ConfigError
        for one that does not exist or does not apply to this junction.
        """
        if name in self.refused:
            raise NetworkError(
                f"conflict model {name!r} is not safe at junction {self.junction_id}: {self.refused[name]}"
            )
        try:
            return self.conflicts[name]
        except KeyError:
            here = ", ".join(sorted(self.conflicts)) or "none"
            if name in CONFLICT_MODELS:
                raise ConfigError(
                    f"conflict model {name!r} does not apply at junction {self.junction_id} "
                    f"({CONFLICT_MODELS[name]}); available here: {here}"
                ) from None
            raise ConfigError(
                f"unknown conflict model {name!r} for junction {self.junction_id}; "
                f"known: {', '.join(CONFLICT_MODELS)}; available here: {here}"
            ) from None


def check_approach_names(model: IntersectionModel, given: dict, *, field: str) -> dict:
    """`given` (values by approach name) after checking every name is an approach here."""
    names = {a.name for a in model.approaches}
    unknown = sorted(set(given) - names)
    if unknown:
        raise ConfigError(
            f"{field}: no approach {unknown[0]!r} at this junction (approaches: {', '.join(sorted(names))})"
        )
    return given
