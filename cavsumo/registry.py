"""One small registry for plug-ins (strategies, controllers).

Plug-ins are classes whose constructors take explicit keyword-only parameters, so a
typo in a scenario file is an error and every result can record its parameters.

Three ways in: the built-ins register themselves by name; an installed distribution
declares an entry point in the group (`cavsumo.strategies`, `cavsumo.controllers`);
any importable class can be named as `package.module:ClassName` (in `--strategy`,
`[strategy] name`, sweep grids: each process, local or Dask, imports it by that name).
A plug-in that cannot be imported, is not a subclass of the base, or whose constructor
takes positional or default-less parameters is a one-line ConfigError naming it.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from cavsumo.errors import ConfigError

T = TypeVar("T")


@dataclass(frozen=True)
class Parameter:
    """One user-settable constructor parameter of a plug-in."""

    name: str
    default: Any
    annotation: str
    doc: str = ""


class Registry(Generic[T]):
    """Maps names to plug-in classes and builds them from user parameters.

    `context` names are supplied by the tool (e.g. `seed`), never by the user.
    """

    def __init__(self, kind: str, *, context: tuple[str, ...] = (), group: str = "", base: type | None = None) -> None:
        self.kind = kind
        self.context = context
        self.group = group  # entry-point group of external plug-ins ("" = none)
        self.base = base  # every plug-in must subclass it (None = no check)
        self._items: dict[str, type[T]] = {}
        self._origin: dict[str, str] = {}  # name -> where an external plug-in came from
        self._entry_points: dict[str, Any] | None = None

    def register(self, name: str) -> Callable[[type[T]], type[T]]:
        def decorate(cls: type[T]) -> type[T]:
            if name in self._items:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self._items[name] = cls
            cls.name = name  # type: ignore[attr-defined]
            return cls

        return decorate

    def names(self) -> tuple[str, ...]:
        """Built-in names and those of installed entry points (external ones not imported yet)."""
        return tuple(sorted(set(self._items) | set(self._discovered())))

    def origin(self, name: str) -> str:
        """Where plug-in `name` comes from: "built-in", or its entry point / module."""
        self.get(name)
        return self._origin.get(name, "built-in")

    def _discovered(self) -> dict[str, Any]:
        if self._entry_points is None:
            from importlib.metadata import entry_points

            self._entry_points = {ep.name: ep for ep in entry_points(group=self.group)} if self.group else {}
        return self._entry_points

    def get(self, name: str) -> type[T]:
        if name in self._items:
            return self._items[name]
        if ":" in name:
            module, _, attr = name.partition(":")
            cls = self._load(name, lambda: getattr(importlib.import_module(module), attr), f"module {module}")
            self._origin[name] = f"{module}:{attr}"
            return cls
        ep = self._discovered().get(name)
        if ep is not None:
            dist = getattr(ep, "dist", None)
            where = f"entry point {self.group}:{name} = {ep.value}" + (f" ({dist.name} {dist.version})" if dist else "")
            cls = self._load(name, ep.load, where)
            self._origin[name] = where
            return cls
        known = ", ".join(self.names())
        raise ConfigError(f"unknown {self.kind} {name!r} (known: {known}; or name a class as package.module:ClassName)")

    def _load(self, name: str, load: Callable[[], Any], where: str) -> type[T]:
        """Import an external plug-in and check it: any failure is one line naming it."""
        try:
            cls = load()
        except Exception as exc:  # noqa: BLE001 - whatever the plug-in's import raises
            raise ConfigError(
                f"{self.kind} plug-in {name!r} ({where}) cannot be loaded: "
                f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            ) from None
        if not isinstance(cls, type) or (self.base is not None and not issubclass(cls, self.base)):
            base = self.base.__name__ if self.base is not None else "class"
            raise ConfigError(f"{self.kind} plug-in {name!r} is not a {base} subclass: {cls!r}")
        for p in list(inspect.signature(cls.__init__).parameters.values())[1:]:
            if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) or (p.default is p.empty and p.name not in self.context):
                raise ConfigError(
                    f"{self.kind} plug-in {name!r}: constructor parameter {p.name!r} must be a keyword "
                    "with a default (no positional-only, *args or **kwargs)"
                )
        if not getattr(cls, "name", ""):
            cls.name = name  # type: ignore[attr-defined]
        self._items[name] = cls
        return cls

    def parameters(self, name: str) -> tuple[Parameter, ...]:
        """The user-settable parameters of a plug-in with their defaults."""
        cls = self.get(name)
        docs = getattr(cls, "parameter_docs", {})
        out = []
        for p in inspect.signature(cls.__init__).parameters.values():
            if p.name == "self" or p.name in self.context:
                continue
            ann = p.annotation if isinstance(p.annotation, str) else getattr(p.annotation, "__name__", "")
            out.append(Parameter(p.name, p.default, ann, docs.get(p.name, "")))
        return tuple(out)

    def create(self, name: str, params: Mapping[str, Any], **context: Any) -> T:
        """Build plug-in `name`; unknown or mistyped parameters are a ConfigError."""
        cls = self.get(name)
        known = {p.name: p for p in self.parameters(name)}
        for key, value in params.items():
            if key not in known:
                listed = ", ".join(known) or "none"
                raise ConfigError(f"{self.kind} {name!r} has no parameter {key!r} (known: {listed})")
            default = known[key].default
            if isinstance(default, bool) != isinstance(value, bool) or (
                isinstance(default, (int, float)) and not isinstance(value, (int, float))
            ):
                raise ConfigError(
                    f"{self.kind} {name!r} parameter {key!r} must be {type(default).__name__}, got {value!r}"
                )
        sig = inspect.signature(cls.__init__).parameters
        extra = {k: v for k, v in context.items() if k in sig}
        try:
            return cls(**params, **extra)
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"{self.kind} {name!r}: {exc}") from None

    def defaults(self, name: str) -> dict[str, Any]:
        return {p.name: p.default for p in self.parameters(name)}
