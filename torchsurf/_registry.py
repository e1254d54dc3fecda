"""One registry type for every pluggable part (methods, row groups, solvers, jet backends, integrators,
preconditioners, warm starts, fairings, remeshers), and strict binding of options to a callable.

A :class:`Registry` is a read-only mapping ``name -> entry`` with one uniform error for an unknown name;
``@registry.register(name)`` adds an entry. :func:`bind_options` checks keyword options against a
callable's signature, so that a misspelled option raises instead of being silently ignored.
"""
from __future__ import annotations

import difflib
import functools
import inspect
from typing import Any, Callable, Dict, Iterable, Iterator, Mapping, Optional, TypeVar

__all__ = ["Registry", "bind_options", "option_names"]

T = TypeVar("T")


class Registry(Mapping[str, T]):
    """Named entries of one kind.

    Args:
        kind: what the entries are (``"method"``, ``"solver"``, …); it names the argument in errors.

    Example:
        >>> from torchsurf._registry import Registry
        >>> INTEGRATORS = Registry("integrator")
        >>> @INTEGRATORS.register("euler")
        ... def euler(f, x, t, dt):
        ...     return x + dt * f(x, t)
        >>> sorted(INTEGRATORS)
        ['euler']
        >>> INTEGRATORS.get("eulr")
        Traceback (most recent call last):
            ...
        ValueError: unknown integrator 'eulr' (did you mean 'euler'?); available: ['euler']
    """

    def __init__(self, kind: str, entries: Optional[Mapping[str, T]] = None) -> None:
        self.kind = kind
        self._entries: Dict[str, T] = dict(entries or {})

    def register(self, name: str, entry: Any = None):
        """Register ``entry`` under ``name``; without ``entry``, a decorator that registers what it decorates.
        Re-registering a name replaces the entry (so a user can override a built-in)."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"a {self.kind} name must be a non-empty string, got {name!r}")
        if entry is not None:
            self._entries[name] = entry
            return entry

        def deco(fn):
            self._entries[name] = fn
            return fn

        return deco

    def get(self, name: str, default: Any = ...) -> T:  # type: ignore[override]
        """The entry ``name``; raises ``ValueError`` naming the kind, the closest name and every available
        one (or returns ``default`` when one is given)."""
        try:
            return self._entries[name]
        except (KeyError, TypeError):
            if default is not ...:
                return default
            raise ValueError(self.unknown_message(name)) from None

    def unknown_message(self, name: object) -> str:
        close = difflib.get_close_matches(str(name), list(self._entries), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        return f"unknown {self.kind} {name!r}{hint}; available: {sorted(self._entries)}"

    def __getitem__(self, name: str) -> T:
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {sorted(self._entries)})"


@functools.lru_cache(maxsize=None)
def option_names(fn: Callable, skip: int = 0) -> tuple:
    """Names of the keyword options ``fn`` accepts, after its first ``skip`` positional parameters (cached:
    ``inspect.signature`` costs a tenth of a millisecond, on every velocity call)."""
    params = list(inspect.signature(fn).parameters.values())[skip:]
    return tuple(p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))


def bind_options(options: Mapping[str, Any], allowed: Iterable[str], where: str) -> Dict[str, Any]:
    """Return ``dict(options)`` if every key is in ``allowed``; else raise ``TypeError`` naming the unknown
    option, the closest valid one and the list of valid ones.

    Example:
        >>> from torchsurf._registry import bind_options
        >>> bind_options({"totl_weight": 3.0}, ["total_weight", "tol"], "surface_velocity(method='curvature')")
        Traceback (most recent call last):
            ...
        TypeError: surface_velocity(method='curvature') got an unknown option 'totl_weight' (did you mean 'total_weight'?); valid options: ['tol', 'total_weight']
    """
    allowed = set(allowed)
    for key in options:
        if key not in allowed:
            close = difflib.get_close_matches(key, list(allowed), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise TypeError(f"{where} got an unknown option {key!r}{hint}; valid options: {sorted(allowed)}")
    return dict(options)
