"""The field protocol.

A field is any callable ``f(x, t)`` with ``x`` of shape ``(..., D)`` (D = 2 or 3) and ``t`` a float or
0-dim tensor, returning ``(...)``, positive inside the surface ``f = 0`` (eq 1). Plain functions and
neural fields qualify; :class:`ImplicitField` only adds the conveniences the library's own fields share.
"""
from __future__ import annotations

from typing import Callable, Tuple, Union

from torch import Tensor, nn

Field = Union[Callable[[Tensor, Tensor], Tensor], nn.Module]

__all__ = ["Field", "ImplicitField", "field_dim"]


class ImplicitField(nn.Module):
    """Base class of the library's fields. Subclasses set ``dim`` and implement ``forward(x, t)``; those that
    can tell where their zero set lies implement :meth:`bounds` (then :func:`~torchsurf.from_field` needs no
    box)."""

    dim: int

    def check_time(self, t: Tensor) -> None:
        """Raise ``ValueError`` if ``t`` is outside the field's time range (default: any time is valid)."""

    def bounds(self, t: Tensor | float = 0.0) -> Tuple[Tensor, Tensor]:
        """A box ``(lo (D,), hi (D,))`` holding the zero set ``f(·, t) = 0`` (detached).

        The base class cannot know one and raises ``NotImplementedError``; :class:`~torchsurf.fields.BlobField`
        and :class:`~torchsurf.fields.RigidMotion` (of a field with bounds) implement it.
        """
        raise NotImplementedError(f"{type(self).__name__} does not implement bounds(t): pass bounds to from_field")


def field_dim(field: Field) -> int | None:
    """The spatial dimension a field declares (``dim`` attribute), or ``None`` if it declares none."""
    d = getattr(field, "dim", None)
    return int(d) if d is not None else None


def check_field_time(field: Field, t: Tensor) -> None:
    """The field's time-range check (a host sync for keyframed fields); nothing when checks are off."""
    from .._checks import checks_enabled

    if not checks_enabled():
        return
    check = getattr(field, "check_time", None)
    if callable(check):
        check(t)
