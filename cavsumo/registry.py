"""One small registry for plug-ins (strategies, controllers).

Plug-ins are classes whose constructors take explicit keyword-only parameters, so a
typo in a scenario file is an error and every result can record its parameters.
"""

from __future__ import annotations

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

    def __init__(self, kind: str, *, context: tuple[str, ...] = ()) -> None:
        self.kind = kind
        self.context = context
        self._items: dict[str, type[T]] = {}

    def register(self, name: str) -> Callable[[type[T]], type[T]]:
        def decorate(cls: type[T]) -> type[T]:
            if name in self._items:
                raise ValueError(f"{self.kind} {name!r} is registered twice")
            self._items[name] = cls
            cls.name = name  # type: ignore[attr-defined]
            return cls

        return decorate

    def names(self) -> tuple[str, ...]:
        return tuple(sorted(self._items))

    def get(self, name: str) -> type[T]:
        try:
            return self._items[name]
        except KeyError:
            known = ", ".join(self.names())
            raise ConfigError(f"unknown {self.kind} {name!r} (known: {known})") from None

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
