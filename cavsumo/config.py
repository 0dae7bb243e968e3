"""Scenario configuration: frozen dataclasses, strict TOML loading and dumping.

Every parameter of a run lives here with its default (docs/model.md "Defaults"). Loading is strict:
an unknown key, a wrong type or an impossible value raises `ConfigError` naming the
field, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_type_hints

import tomli_w

from cavsumo.errors import ConfigError

APPROACHES = ("N", "E", "S", "W")
TURNS = ("left", "straight", "right")


def _check(cond: bool, where: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"{where}: {msg}")


def _finite(x: float) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class RunConfig:
    """Simulated time, step and the one root seed."""

    duration_s: float = 1200.0
    step_s: float = 0.1
    seed: int = 1
    trajectories: bool = False  # also write every CAV's distance and speed per step
    fcd: bool = False  # also write SUMO's floating-car data (fcd.xml), needed for sumo-gui replay

    def __post_init__(self) -> None:
        _check(
            _finite(self.duration_s) and self.duration_s > 0, "run.duration_s", f"must be > 0, got {self.duration_s}"
        )
        _check(_finite(self.step_s) and 0 < self.step_s <= 1.0, "run.step_s", f"must be in (0, 1], got {self.step_s}")
        _check(
            isinstance(self.seed, int) and 0 <= self.seed < 2**31,
            "run.seed",
            f"must be an integer in [0, 2^31), got {self.seed}",
        )
        _check(
            isinstance(self.trajectories, bool), "run.trajectories", f"must be true or false, got {self.trajectories!r}"
        )
        _check(isinstance(self.fcd, bool), "run.fcd", f"must be true or false, got {self.fcd!r}")


@dataclass(frozen=True)
class NetworkConfig:
    """The intersection: the generated 4-arm cross (control-zone length per approach N, E,
    S, W), or a junction of any SUMO network (`net` + `junction` or `lonlat`)."""

    lengths_m: tuple[float, float, float, float] = (250.0, 250.0, 250.0, 250.0)
    conflict_model: str = "auto"  # subzones on the generated cross, geometry elsewhere
    lane_width_m: float = 3.2
    exit_length_m: float = 150.0
    net: str = ""  # a SUMO net.xml (e.g. from `cavsumo osm import`); empty: the generated cross
    junction: str = ""  # junction id in `net`
    lonlat: tuple[float, ...] = ()  # or the junction nearest to this longitude, latitude
    zone_length_m: float = 250.0  # control-zone length of every approach of `net` ...
    approach_lengths: tuple[tuple[str, float], ...] = ()  # ... unless given per approach name
    road_speeds: bool = True  # custom nets: cap v_max and the crossing speed by the zone's speed limit
    conflict_zone_m: float = (
        0.0  # generated cross: straight path through the junction (m); 0: netconvert's default (14.4 m)
    )
    # several junctions of `net` at once (docs/networks.md); ["all"]: every candidate that can be controlled
    junctions: tuple[str, ...] = ()
    # network runs: a strategy and/or controller of its own for some junctions (`[network.site.<id>]`)
    site: tuple[SiteConfig, ...] = ()

    @property
    def custom(self) -> bool:
        return bool(self.net)

    @property
    def multi(self) -> bool:
        """A network run: several junctions coordinated at once, with network-wide trips."""
        return bool(self.junctions)

    def __post_init__(self) -> None:
        _check(
            isinstance(self.net, str) and isinstance(self.junction, str),
            "network.net",
            "net and junction must be strings",
        )
        _check(
            isinstance(self.road_speeds, bool),
            "network.road_speeds",
            f"must be true or false, got {self.road_speeds!r}",
        )
        if self.lonlat:
            _check(len(self.lonlat) == 2, "network.lonlat", f"needs 2 values (lon, lat), got {len(self.lonlat)}")
            _check(
                -180 <= self.lonlat[0] <= 180 and -90 <= self.lonlat[1] <= 90,
                "network.lonlat",
                f"not a longitude, latitude: {self.lonlat}",
            )
        _check(not (self.junction and self.lonlat), "network", "give junction or lonlat, not both")
        _check(
            all(isinstance(j, str) and j for j in self.junctions) and len(set(self.junctions)) == len(self.junctions),
            "network.junctions",
            f'must be distinct junction ids (or ["all"]), got {list(self.junctions)}',
        )
        _check(
            not (self.junctions and (self.junction or self.lonlat)),
            "network",
            "give junction/lonlat (one junction) or junctions (several), not both",
        )
        _check(not (self.junctions and not self.net), "network.junctions", "needs a net")
        _check(
            "all" not in self.junctions or len(self.junctions) == 1,
            "network.junctions",
            '"all" stands alone (every junction that can be controlled)',
        )
        _check(not ((self.junction or self.lonlat) and not self.net), "network", "junction and lonlat need a net")
        _check(
            all(isinstance(s, SiteConfig) for s in self.site)
            and len({s.junction for s in self.site}) == len(self.site),
            "network.site",
            "must be one SiteConfig per junction id",
        )
        object.__setattr__(self, "site", tuple(sorted(self.site, key=lambda s: s.junction)))  # one order: one value
        _check(
            not self.site or bool(self.junctions),
            "network.site",
            "a strategy or controller per junction needs a network run (network.junctions)",
        )
        for s in self.site:
            _check(
                self.junctions == ("all",) or s.junction in self.junctions,
                f"network.site.{s.junction}",
                f"junction {s.junction!r} is not among network.junctions ({', '.join(self.junctions)})",
            )

        for name, length in (
            ("zone_length_m", self.zone_length_m),
            *((f"approach_lengths.{k}", v) for k, v in self.approach_lengths),
        ):
            _check(
                _finite(length) and 20.0 <= length <= 5000.0,
                f"network.{name}",
                f"must be in [20, 5000] m, got {length}",
            )
        _check(len(self.lengths_m) == 4, "network.lengths_m", f"needs 4 values (N, E, S, W), got {len(self.lengths_m)}")
        for name, length in zip(APPROACHES, self.lengths_m):
            _check(
                _finite(length) and 20.0 <= length <= 5000.0,
                "network.lengths_m",
                f"{name} length must be in [20, 5000] m, got {length}",
            )
        _check(
            self.conflict_model in ("auto", "subzones", "geometry"),
            "network.conflict_model",
            f"must be 'auto', 'subzones' or 'geometry', got {self.conflict_model!r}",
        )
        _check(
            _finite(self.lane_width_m) and 2.0 <= self.lane_width_m <= 5.0,
            "network.lane_width_m",
            f"must be in [2, 5] m, got {self.lane_width_m}",
        )
        _check(
            _finite(self.exit_length_m) and self.exit_length_m >= 20.0,
            "network.exit_length_m",
            f"must be >= 20 m, got {self.exit_length_m}",
        )
        _check(
            _finite(self.conflict_zone_m)
            and 0 <= self.conflict_zone_m <= 100
            and not (self.custom and self.conflict_zone_m),
            "network.conflict_zone_m",
            "applies to the generated cross only"
            if self.custom and self.conflict_zone_m
            else (
                "must be 0 (netconvert's default junction) or a straight path length of at most 100 m, "
                f"got {self.conflict_zone_m}"
            ),
        )

    def conflict_model_name(self) -> str:
        """The conflict model in use: the paper's subzones on the generated cross by default."""
        if self.conflict_model != "auto":
            return self.conflict_model
        return "geometry" if self.custom else "subzones"


@dataclass(frozen=True)
class DemandConfig:
    """Poisson arrivals: a rate per approach lane (veh/h, N, E, S, W) split by turning shares."""

    rates_veh_h: tuple[float, float, float, float] = (360.0, 360.0, 360.0, 360.0)
    left: float = 0.25
    straight: float = 0.5
    right: float = 0.25
    approach_rates: tuple[tuple[str, float], ...] = ()  # custom nets: veh/h per approach name
    # how the point queue admits CAVs into the zone: "insertion" (SUMO inserts a CAV as soon as
    # it fits behind the one ahead), "feasible" (only when some plan keeps every constraint,
    # v_min included: docs/model.md), "auto" (feasible when vehicle.v_min > 0 on the generated cross)
    admission: str = "auto"
    # network runs (network.junctions): trips between origin and destination edges; empty: every
    # fringe edge of the net, each origin at `demand.rate` veh/h (docs/networks.md)
    origins: tuple[tuple[str, float], ...] = ()  # origin edge -> veh/h
    destinations: tuple[str, ...] = ()
    # network runs: the share of trips driven by uncontrolled vehicles (SUMO's own driver model, not
    # CAVs); the CAVs treat them as obstacles and as fixed reservations (docs/networks.md)
    background_share: float = 0.0

    def __post_init__(self) -> None:
        _check(
            _finite(self.background_share) and 0 <= self.background_share < 1,
            "demand.background_share",
            f"must be in [0, 1) (a share of the trips), got {self.background_share}",
        )
        for name, rate in self.origins:
            _check(
                _finite(rate) and 0 <= rate <= 3600,
                f"demand.origins.{name}",
                f"must be in [0, 3600] veh/h, got {rate}",
            )
        _check(all(isinstance(d, str) and d for d in self.destinations), "demand.destinations", "must be edge ids")
        _check(
            self.admission in ("auto", "insertion", "feasible"),
            "demand.admission",
            f"must be 'auto', 'insertion' or 'feasible', got {self.admission!r}",
        )
        for name, rate in self.approach_rates:
            _check(
                _finite(rate) and 0 <= rate <= 3600,
                f"demand.approach_rates.{name}",
                f"must be in [0, 3600] veh/h, got {rate}",
            )
        _check(
            len(self.rates_veh_h) == 4,
            "demand.rates_veh_h",
            f"needs 4 values (N, E, S, W), got {len(self.rates_veh_h)}",
        )
        for name, rate in zip(APPROACHES, self.rates_veh_h):
            _check(
                _finite(rate) and 0 <= rate <= 3600,
                "demand.rates_veh_h",
                f"{name} rate must be in [0, 3600] veh/h, got {rate}",
            )
        _check(sum(self.rates_veh_h) > 0, "demand.rates_veh_h", "at least one rate must be > 0")
        for turn in TURNS:
            share = getattr(self, turn)
            _check(_finite(share) and 0 <= share <= 1, f"demand.{turn}", f"share must be in [0, 1], got {share}")
        total = self.left + self.straight + self.right
        _check(abs(total - 1.0) < 1e-9, "demand", f"turning shares must sum to 1, got {total:g}")

    def shares(self) -> dict[str, float]:
        return {turn: getattr(self, turn) for turn in TURNS}


@dataclass(frozen=True)
class VehicleConfig:
    """Vehicle limits and size (identical for every CAV)."""

    length_m: float = 5.0
    min_gap_m: float = 2.5
    v_max: float = 15.0
    v_min: float = 0.0
    a_max: float = 3.0
    a_min: float = -3.0
    entry_speed: float = 15.0
    crossing_speed: float = 15.0
    # the earliest arrival a strategy may plan: "fastest" (full acceleration to v_max, then
    # the crossing speed) or "entry_speed" (no sooner than holding the speed the CAV entered
    # with, the rule of the paper's predecessors: t0 + L / v0); sigma stays the fastest
    earliest_arrival: str = "fastest"

    def __post_init__(self) -> None:
        _check(
            self.earliest_arrival in ("fastest", "entry_speed"),
            "vehicle.earliest_arrival",
            f"must be 'fastest' or 'entry_speed', got {self.earliest_arrival!r}",
        )
        for name in ("length_m", "min_gap_m", "v_max", "a_max"):
            value = getattr(self, name)
            _check(_finite(value) and value > 0, f"vehicle.{name}", f"must be > 0, got {value}")
        _check(
            _finite(self.v_min) and 0 <= self.v_min < self.v_max,
            "vehicle.v_min",
            f"must be in [0, v_max), got {self.v_min}",
        )
        _check(
            _finite(self.a_min) and self.a_min < 0, "vehicle.a_min", f"must be < 0 (a deceleration), got {self.a_min}"
        )
        for name in ("entry_speed", "crossing_speed"):
            value = getattr(self, name)
            _check(
                _finite(value) and 0 < value <= self.v_max and value >= self.v_min,
                f"vehicle.{name}",
                f"must be in (v_min, v_max], got {value}",
            )

    @property
    def braking_distance_m(self) -> float:
        """Distance to stop from the entry speed at full deceleration."""
        return self.entry_speed**2 / (2 * -self.a_min)


@dataclass(frozen=True)
class HeadwayConfig:
    """Safety time headways: rear-end at the stop line, lateral after a CAV of each turn."""

    rear_s: float = 1.5
    left_s: float = 1.5
    straight_s: float = 1.5
    right_s: float = 1.5

    def __post_init__(self) -> None:
        for name in ("rear_s", "left_s", "straight_s", "right_s"):
            value = getattr(self, name)
            _check(_finite(value) and 0 < value <= 60, f"headway.{name}", f"must be in (0, 60] s, got {value}")

    def lateral(self, turn: str) -> float:
        return getattr(self, f"{turn}_s")


@dataclass(frozen=True)
class PluginConfig:
    """A plug-in by registry name with its explicit parameters."""

    name: str
    params: tuple[tuple[str, Any], ...] = ()

    def param_dict(self) -> dict[str, Any]:
        return dict(self.params)


@dataclass(frozen=True)
class SiteConfig:
    """One junction of a network run with its own strategy and/or controller
    (`[network.site.<junction>]`); None: the scenario's `[strategy]` / `[controller]`."""

    junction: str
    strategy: PluginConfig | None = None
    controller: PluginConfig | None = None

    def __post_init__(self) -> None:
        where = f"network.site.{self.junction}"
        _check(isinstance(self.junction, str) and bool(self.junction), "network.site", "junction ids must be strings")
        for kind in ("strategy", "controller"):
            plugin = getattr(self, kind)
            _check(
                plugin is None or (isinstance(plugin, PluginConfig) and isinstance(plugin.name, str) and plugin.name),
                f"{where}.{kind}",
                f"must be a PluginConfig with a name, got {plugin!r}",
            )
        _check(self.strategy is not None or self.controller is not None, where, "give a strategy and/or a controller")


def _strategy_default() -> PluginConfig:
    return PluginConfig("fifo")


def _controller_default() -> PluginConfig:
    return PluginConfig("analytic")


@dataclass(frozen=True)
class Scenario:
    """Everything one run needs; `Scenario()` is the built-in default scenario."""

    run: RunConfig = field(default_factory=RunConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    demand: DemandConfig = field(default_factory=DemandConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    headway: HeadwayConfig = field(default_factory=HeadwayConfig)
    strategy: PluginConfig = field(default_factory=_strategy_default)
    controller: PluginConfig = field(default_factory=_controller_default)

    def __post_init__(self) -> None:
        brake = self.vehicle.braking_distance_m
        custom = [("zone_length_m", self.network.zone_length_m), *self.network.approach_lengths]
        for name, length in custom if self.network.custom else ():
            _check(
                length >= brake,
                f"network.{name}",
                f"control zone {length:g} m is shorter than the braking distance {brake:g} m at the entry speed",
            )
        for name, length in zip(APPROACHES, self.network.lengths_m):
            _check(
                length >= brake,
                "network.lengths_m",
                f"{name} control zone {length:g} m is shorter than the braking distance {brake:g} m at the entry speed",
            )
        reach = abs(self.vehicle.crossing_speed**2 - self.vehicle.entry_speed**2) / (
            2 * min(self.vehicle.a_max, -self.vehicle.a_min)
        )
        for name, length in zip(APPROACHES, self.network.lengths_m):
            _check(
                length >= reach,
                "network.lengths_m",
                f"{name} control zone {length:g} m is too short to reach the crossing speed",
            )
        _check(
            self.demand.background_share == 0 or self.network.multi,
            "demand.background_share",
            "background traffic needs a network run (network.junctions, e.g. --junctions all)",
        )
        _check(
            not (self.demand.admission == "feasible" and self.network.custom),
            "demand.admission",
            "'feasible' applies to the generated cross (on a user's network CAVs reach the zone from upstream)",
        )
        # SUMO moves CAVs and sees them cross stop lines and conflict points once per step, so a
        # headway is resolved only to within a step: refuse a step above 1/5 of the smallest
        # headway (with 1 s steps a 1.5 s headway was measured as 1.4968 s), warn above 1/10
        import warnings

        refuse, warn = 5, 10
        field_name, headway = min(
            ((n, getattr(self.headway, n)) for n in ("rear_s", "left_s", "straight_s", "right_s")), key=lambda p: p[1]
        )
        step = self.run.step_s
        _check(
            step <= headway / refuse * (1 + 1e-9),
            "run.step_s",
            f"{step:g} s is too coarse for the {headway:g} s headway (headway.{field_name}): "
            "SUMO resolves a crossing only to within a step; "
            f"use <= {math.floor(round(headway / refuse * 1000, 6)) / 1000:g} s (1/{refuse} of the smallest headway)",
        )
        if step > headway / warn * (1 + 1e-9):
            warnings.warn(
                f"run.step_s {step:g} s is coarse for the {headway:g} s headway (headway.{field_name}): headways and "
                "arrival times are resolved only to a step; "
                f"<= {math.floor(round(headway / warn * 1000, 6)) / 1000:g} s is recommended",
                stacklevel=3,
            )

    @property
    def admission(self) -> str:
        """The point queue in use: "feasible" or "insertion" (`demand.admission` resolved)."""
        if self.demand.admission != "auto":
            return self.demand.admission
        return "feasible" if self.vehicle.v_min > 0 and not self.network.custom else "insertion"

    def replace(self, **sections: Any) -> Scenario:
        """A copy with some sections replaced; `strategy='dr'` style names are accepted, and
        single fields as `section__field=value` (`demand__rate=450`, `strategy__alpha=0.01`,
        `run__duration_s=300`), validated as in a sweep file."""
        fields = {k: sections.pop(k) for k in [k for k in sections if "__" in k]}
        for key in ("strategy", "controller"):
            if isinstance(sections.get(key), str):
                sections[key] = PluginConfig(sections[key])
        out = dataclasses.replace(self, **sections)
        return overrides(out, [(k.replace("__", "."), v) for k, v in fields.items()], where="Scenario.replace")

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Read and validate a scenario TOML file (as `cavsumo run --scenario`)."""
        return load_scenario(path)


_SECTIONS = {
    "run": RunConfig,
    "network": NetworkConfig,
    "demand": DemandConfig,
    "vehicle": VehicleConfig,
    "headway": HeadwayConfig,
}


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check a TOML value against a dataclass field type (ints accepted for floats)."""
    text = str(hint)
    if hint == tuple[SiteConfig, ...]:
        return _sites(value, where)
    if text.startswith("tuple[tuple[str"):
        if value == []:
            return ()
        _check(isinstance(value, dict), where, f"must be a table of name = number, got {value!r}")
        for k, v in value.items():
            _check(_finite(v), f"{where}.{k}", f"must be a number, got {v!r}")
        return tuple(sorted((str(k), float(v)) for k, v in value.items()))
    if text.startswith("tuple[str"):
        value = [value] if isinstance(value, str) else value
        _check(isinstance(value, list), where, f"must be a list of strings, got {value!r}")
        for item in value:
            _check(isinstance(item, str), where, f"list items must be strings, got {item!r}")
        return tuple(value)
    if text.startswith("tuple"):
        _check(isinstance(value, list), where, f"must be a list, got {value!r}")
        for item in value:
            _check(_finite(item), where, f"list items must be numbers, got {item!r}")
        return tuple(float(v) for v in value)
    if hint is float or text == "float":
        _check(_finite(value), where, f"must be a number, got {value!r}")
        return float(value)
    if hint is int or text == "int":
        _check(isinstance(value, int) and not isinstance(value, bool), where, f"must be an integer, got {value!r}")
        return value
    if hint is bool or text == "bool":
        _check(isinstance(value, bool), where, f"must be true or false, got {value!r}")
        return value
    if hint is str or text == "str":
        _check(isinstance(value, str), where, f"must be a string, got {value!r}")
        return value
    return value


def _section(cls: type, data: Any, name: str) -> Any:
    _check(isinstance(data, dict), name, "must be a table")
    hints = get_type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        _check(key in known, f"{name}.{key}", f"unknown key (known: {', '.join(known)})")
        kwargs[key] = _coerce(value, hints[key], f"{name}.{key}")
    return cls(**kwargs)


def _plugin(data: Any, name: str, default: PluginConfig | None) -> PluginConfig:
    """A plug-in given by name or as a table of `name` and its parameters (`name` defaults to
    `default`'s; without a default it is required)."""
    if isinstance(data, str):
        _check(bool(data), name, "must be a plug-in name, got ''")
        return PluginConfig(data)
    _check(isinstance(data, dict), name, "must be a name or a table with a 'name' key")
    data = dict(data)
    _check("name" in data or default is not None, f"{name}.name", "missing (the plug-in's registry name)")
    plugin_name = data.pop("name", default.name if default is not None else "")
    _check(isinstance(plugin_name, str), f"{name}.name", f"must be a string, got {plugin_name!r}")
    for key, value in data.items():
        _check(
            isinstance(value, (int, float, bool, str)),
            f"{name}.{key}",
            f"must be a number, boolean or string, got {value!r}",
        )
    return PluginConfig(plugin_name, tuple(sorted(data.items())))


def _sites(value: Any, where: str) -> tuple[SiteConfig, ...]:
    """`[network.site.<junction>]` tables: `strategy` and/or `controller`, each a name or a
    table of `name` and the plug-in's parameters."""
    if value == []:
        return ()
    _check(
        isinstance(value, dict), where, f"must be a table of junction id = {{ strategy, controller }}, got {value!r}"
    )
    out = []
    for junction, table in value.items():
        here = f"{where}.{junction}"
        _check(isinstance(table, dict), here, f"must be a table with strategy and/or controller, got {table!r}")
        for key in table:
            _check(key in ("strategy", "controller"), f"{here}.{key}", "unknown key (known: strategy, controller)")
        out.append(SiteConfig(str(junction), **{k: _plugin(v, f"{here}.{k}", None) for k, v in table.items()}))
    return tuple(sorted(out, key=lambda s: s.junction))


def _site_tables(sites: tuple[SiteConfig, ...]) -> dict[str, Any]:
    """`network.site` as TOML-ready tables (each plug-in as `name` plus its parameters)."""
    return {
        s.junction: {
            kind: {"name": plugin.name, **dict(plugin.params)}
            for kind in ("strategy", "controller")
            if (plugin := getattr(s, kind)) is not None
        }
        for s in sites
    }


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Build a validated Scenario from a parsed TOML document."""
    known = list(_SECTIONS) + ["strategy", "controller"]
    for key in data:
        _check(key in known, key, f"unknown section (known: {', '.join(known)})")
    kwargs: dict[str, Any] = {name: _section(cls, data[name], name) for name, cls in _SECTIONS.items() if name in data}
    if "strategy" in data:
        kwargs["strategy"] = _plugin(data["strategy"], "strategy", _strategy_default())
    if "controller" in data:
        kwargs["controller"] = _plugin(data["controller"], "controller", _controller_default())
    return Scenario(**kwargs)


# networks shipped with the eclipse-sumo wheel, by name (`net = "grid6"`, `--net grid6`)
SUMO_NETS = {"grid6": ("tools", "game", "grid6", "grid6.net.xml"), "ingolstadt": ("tools", "game", "fkk_in",
             "ingolstadt.net.xml.gz"), "square": ("tools", "game", "square", "square.net.xml")}  # fmt: skip


def sumo_net(name: str) -> Path:
    """The path of a network shipped with SUMO (SUMO_NETS)."""
    import sumo

    return Path(sumo.__file__).parent.joinpath(*SUMO_NETS[name])


def resolve_net(data: dict, base: Path) -> None:
    """In a scenario's (or sweep's) TOML data, `network.net` named after a network SUMO ships
    (SUMO_NETS), or relative to the file's folder `base`, becomes an absolute path."""
    net = data.get("network", {}).get("net") if isinstance(data.get("network"), dict) else None
    if isinstance(net, str) and net in SUMO_NETS:
        data["network"]["net"] = str(sumo_net(net))
    elif isinstance(net, str) and net and not Path(net).is_absolute():
        data["network"]["net"] = str((base / net).resolve())


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read scenario ({exc.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML ({exc})") from None
    resolve_net(data, path.parent)
    try:
        return scenario_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The fully resolved scenario as plain TOML-ready data."""
    out: dict[str, Any] = {}
    for name in _SECTIONS:
        section = dataclasses.asdict(getattr(scenario, name))
        out[name] = {k: _plain(v) for k, v in section.items() if not (name == "network" and k == "site")}
    if scenario.network.site:  # only when given: every other config.toml (and sweep run id) stays as it was
        out["network"]["site"] = _site_tables(scenario.network.site)
    for name in ("strategy", "controller"):
        plugin: PluginConfig = getattr(scenario, name)
        out[name] = {"name": plugin.name, **dict(plugin.params)}
    return out


def _plain(value: Any) -> Any:
    """TOML-ready: name/value pairs become a table, other tuples lists."""
    if (
        isinstance(value, (tuple, list))
        and value
        and all(isinstance(p, (tuple, list)) and len(p) == 2 and isinstance(p[0], str) for p in value)
    ):
        return {k: v for k, v in value}
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


def dump_scenario(scenario: Scenario) -> str:
    return tomli_w.dumps(scenario_to_dict(scenario))


def override(scenario: Scenario, key: str, value: Any, *, where: str = "override") -> Scenario:
    """The scenario with one key set (see `overrides`)."""
    return overrides(scenario, [(key, value)], where=where)


def overrides(scenario: Scenario, items: Iterable[tuple[str, Any]], *, where: str = "override") -> Scenario:
    """The scenario with every (key, value) of `items` set, in order, validated by the dataclasses:
    `strategy`, `controller` (names; a new name drops the old one's parameters, the same name
    keeps them), `strategy.<param>`, `controller.<param>`, `<section>.<field>`, `demand.rate`
    (all four approaches), and one junction's plug-ins of a network run as
    `network.site.<junction>.strategy` (or `.controller`, the same rules) and
    `network.site.<junction>.strategy.<param>`. A section is validated once with all its new
    fields, so fields that constrain each other (vehicle.v_max and vehicle.entry_speed, or
    network.junctions and network.site) change together. The one override function of the CLI,
    sweeps and the Python API; `where` prefixes errors."""
    plugins = {"strategy": scenario.strategy, "controller": scenario.controller}
    fields: dict[str, dict[str, Any]] = {}
    sites: dict[str, SiteConfig] | None = None  # network.site, once an item changes it
    for key, value in items:
        section, _, name = key.partition(".")
        if key == "network.site":
            sites = {s.junction: s for s in _sites(value, f"{where}.{key}")}
        elif key.startswith("network.site."):
            sites = {s.junction: s for s in scenario.network.site} if sites is None else sites
            _site_override(sites, key, value, where)
        elif key in plugins:
            if not isinstance(value, str):
                raise ConfigError(f"{where}.{key}: values must be names, got {value!r}")
            current = plugins[key]
            plugins[key] = PluginConfig(value, current.params if current.name == value else ())
        elif section in plugins and name:
            params = dict(plugins[section].params)
            params[name] = value
            plugins[section] = PluginConfig(plugins[section].name, tuple(sorted(params.items())))
        elif key == "demand.rate":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{where}.demand.rate: values must be numbers, got {value!r}")
            fields.setdefault("demand", {})["rates_veh_h"] = (float(value),) * 4
        elif section in _SECTIONS and name:
            hints = get_type_hints(_SECTIONS[section])
            if name not in hints:
                raise ConfigError(f"{where}.{key}: unknown key (known: {', '.join(sorted(hints))})")
            fields.setdefault(section, {})[name] = _coerce(value, hints[name], f"{where}.{key}")
        else:
            raise ConfigError(
                f"{where}: unknown key {key!r} (use strategy, controller, strategy.<param>, <section>.<field>, "
                "demand.rate)"
            )
    if sites is not None:
        fields.setdefault("network", {})["site"] = tuple(sites.values())
    changes: dict[str, Any] = {s: dataclasses.replace(getattr(scenario, s), **f) for s, f in fields.items()}
    changes.update({k: v for k, v in plugins.items() if v != getattr(scenario, k)})
    return dataclasses.replace(scenario, **changes) if changes else scenario


def _site_override(sites: dict[str, SiteConfig], key: str, value: Any, where: str) -> None:
    """Apply `network.site.<junction>.strategy[.<param>]` (or `.controller`) to `sites`."""
    match = re.fullmatch(r"network\.site\.(.+)\.(strategy|controller)(?:\.([^.]+))?", key)
    if match is None:
        raise ConfigError(f"{where}.{key}: use network.site.<junction>.strategy (or .controller), or .strategy.<param>")
    junction, kind, param = match.groups()
    site = sites.get(junction)
    current: PluginConfig | None = getattr(site, kind) if site is not None else None
    if param is None:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{where}.{key}: values must be names, got {value!r}")
        plugin = PluginConfig(value, current.params if current is not None and current.name == value else ())
    else:
        if current is None:
            raise ConfigError(f"{where}.{key}: name the plug-in first (network.site.{junction}.{kind})")
        _check(
            isinstance(value, (int, float, bool, str)),
            f"{where}.{key}",
            f"must be a number, boolean or string, got {value!r}",
        )
        plugin = PluginConfig(current.name, tuple(sorted({**current.param_dict(), param: value}.items())))
    sites[junction] = (
        SiteConfig(junction, **{kind: plugin}) if site is None else dataclasses.replace(site, **{kind: plugin})
    )
