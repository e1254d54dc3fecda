"""Input checks shared by the public entry points.

Every check raises ``ValueError`` or ``TypeError`` whose message names the argument and the expected
shape or range, as kornia does at its boundaries.
"""
from __future__ import annotations

import functools
import inspect
import math
from typing import Optional, Sequence, Tuple

import torch
from torch import Tensor

from ._registry import bind_options, option_names

__all__ = ["set_checks", "checks_enabled", "checks", "check_tensor", "check_points", "check_finite", "check_field_output", "as_time", "floating_dtype_of",
           "safe_norm", "strict_options", "check_count", "check_reduction", "check_chunk_size", "check_weights",
           "check_point_batch", "check_faces", "vmap_points", "REDUCTIONS"]


# ------------------------------------------------------------------------------- the global switch
# Value checks (finiteness, ranges) read tensor values on the host: one device synchronisation each. They
# can be switched off, as kornia's checks can, for hot loops, ``torch.compile`` (no graph break) and
# ``torch.func.vmap`` (no data-dependent control flow). Shape, dtype and option checks cost no sync and
# stay on either way.
_CHECKS = [True]


def set_checks(enabled: bool) -> bool:
    """Turn the value checks of every public entry point on (default) or off; returns the previous setting.

    With checks off, :func:`~torchsurf.surface_velocity` (methods ``"normal"``, ``"total"``, ``"curvature"``,
    blob and autodiff backends), :func:`~torchsurf.project`, the spring fairing and a tracker step make no
    host synchronisation: no ``bool()``/``.item()`` of a tensor and no data-dependent shapes. What is
    skipped is only the *checking*: non-finite inputs then give zero velocities (masked, marked invalid)
    instead of a ``ValueError``, and invalid points are still masked by ``torch.where`` in every case. The
    blob backend takes its dense path (no neighbour search, whose candidate lists have data-dependent
    sizes). Shape, dtype and option errors are still raised.

    Example:
        >>> import torchsurf as ts
        >>> previous = ts.set_checks(False)
        >>> ts.checks_enabled()
        False
        >>> _ = ts.set_checks(previous)
    """
    if not isinstance(enabled, bool):
        raise TypeError(f"enabled must be a bool, got {type(enabled).__name__}")
    previous = _CHECKS[0]
    _CHECKS[0] = enabled
    return previous


def checks_enabled() -> bool:
    """Whether the value checks are on (see :func:`set_checks`)."""
    return _CHECKS[0]


def _transformed(x: object) -> bool:
    """Whether ``x`` is a tensor of a ``torch.func`` transform (vmap, grad, jvp), whose values cannot be
    read: a value check there can only fail with "data-dependent control flow", so it is skipped."""
    return isinstance(x, Tensor) and torch._C._functorch.is_functorch_wrapped_tensor(x)


class checks:  # noqa: N801  (a context manager used like a function, as torch.no_grad)
    """Context manager (and decorator) that sets the value checks for a block and restores them after.

    Example:
        >>> import torch, torchsurf as ts
        >>> blob = ts.BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> x = torch.tensor([[0.0, 0.45, 0.0]], dtype=torch.float64)
        >>> with ts.checks(False):  # no host synchronisation in this block
        ...     v = ts.surface_velocity(blob, x, 0.0, method="curvature")
        >>> v.shape, ts.checks_enabled()
        (torch.Size([1, 3]), True)
    """

    def __init__(self, enabled: bool = False) -> None:
        if not isinstance(enabled, bool):
            raise TypeError(f"enabled must be a bool, got {type(enabled).__name__}")
        self.enabled = enabled
        self._previous = []

    def __enter__(self) -> "checks":
        self._previous.append(set_checks(self.enabled))
        return self

    def __exit__(self, *exc) -> None:
        set_checks(self._previous.pop())

    def __call__(self, fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            with checks(self.enabled):
                return fn(*args, **kwargs)

        return wrapper


def check_tensor(x: object, name: str) -> Tensor:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    return x


def check_points(x: object, name: str = "x", dims: Sequence[int] = (2, 3), batched: bool = True) -> Tensor:
    """Check ``x`` has shape ``(N, D)`` (``batched``) or ``(..., D)`` with ``D`` in ``dims``, floating."""
    x = check_tensor(x, name)
    if batched and x.dim() != 2:
        raise ValueError(f"{name} must have shape (N, D) with D in {tuple(dims)}, got {tuple(x.shape)}")
    if x.dim() < 1 or x.shape[-1] not in dims:
        raise ValueError(f"{name} must have shape (..., D) with D in {tuple(dims)}, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating point tensor, got {x.dtype}")
    return x


def check_finite(x: Tensor, name: str) -> Tensor:
    """Raise ``ValueError`` if ``x`` has a non-finite entry (a host sync; nothing when checks are off)."""
    if not _CHECKS[0] or _transformed(x):
        return x
    # A finite sum has only finite terms: one reduction, several times cheaper than an elementwise test on
    # CPU; the elementwise test runs only when the sum is not finite (a NaN/inf entry, or an overflow).
    if bool(torch.isfinite(x.detach().sum())):
        return x
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} must be finite, got {int((~torch.isfinite(x)).sum())} non-finite entries")
    return x


def check_field_output(value: object, x: Tensor, name: str = "field") -> Tensor:
    """Check that a field evaluated at points ``x`` ``(..., D)`` returned one floating value per point.

    Raises:
        TypeError: ``value`` is not a tensor (e.g. a NumPy array), or not floating.
        ValueError: ``value``'s shape is not ``x.shape[:-1]`` (e.g. ``(N, 1)``, ``(N, 3)`` or a scalar for
            ``x`` of shape ``(N, D)``).

    Example:
        >>> import torch
        >>> from torchsurf._checks import check_field_output
        >>> x = torch.zeros(5, 3)
        >>> check_field_output(x[:, :1], x)
        Traceback (most recent call last):
            ...
        ValueError: field must return shape (N,) = (5,) (one value per point of x (5, 3)), got (5, 1)
    """
    want = tuple(x.shape[:-1])
    label = "(N,)" if x.dim() == 2 else "(...)"
    if not isinstance(value, Tensor):
        raise TypeError(f"{name} must return a torch.Tensor of shape {label} = {want} (one value per point of x "
                        f"{tuple(x.shape)}), got {type(value).__module__}.{type(value).__name__}")
    if tuple(value.shape) != want:
        raise ValueError(f"{name} must return shape {label} = {want} (one value per point of x {tuple(x.shape)}), "
                         f"got {tuple(value.shape)}")
    if not value.is_floating_point():
        raise TypeError(f"{name} must return a floating point tensor, got {value.dtype}")
    return value


# ---------------------------------------------------------------------------------- checks of the losses
#: The ``reduction`` options of every loss.
REDUCTIONS = ("mean", "sum", "none")


def check_reduction(reduction: object) -> str:
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
    return reduction  # type: ignore[return-value]


def check_chunk_size(chunk_size: object, name: str = "chunk_size") -> int:
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"{name} must be a positive int, got {chunk_size!r}")
    return chunk_size


def check_weights(weights: object) -> Tuple[float, float]:
    """``None`` → ``(1, 1)``; else two finite non-negative numbers (per-direction weights)."""
    if weights is None:
        return 1.0, 1.0
    if isinstance(weights, Tensor):
        weights = weights.detach().cpu().reshape(-1).tolist()
    try:
        w = tuple(float(v) for v in weights)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"weights must be a pair (w_xy, w_yx) of non-negative numbers, got {weights!r}") from None
    if len(w) != 2 or not all(math.isfinite(v) and v >= 0 for v in w):
        raise ValueError(f"weights must be a pair (w_xy, w_yx) of finite non-negative numbers, got {weights!r}")
    return w  # type: ignore[return-value]


def check_point_batch(x: object, name: str, dims: Optional[Sequence[int]] = None) -> Tuple[Tensor, bool]:
    """Check ``x`` is a finite floating ``(N, D)`` or ``(B, N, D)`` tensor with ``N >= 1``.

    Returns ``(x as (B, N, D), batched)``.
    """
    x = check_tensor(x, name)
    if x.dim() not in (2, 3):
        want = "(N, D) or (B, N, D)" if dims is None else f"(N, D) or (B, N, D) with D in {tuple(dims)}"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    if dims is not None and x.shape[-1] not in dims:
        raise ValueError(f"{name} must have shape (N, D) or (B, N, D) with D in {tuple(dims)}, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating point tensor, got {x.dtype}")
    if x.shape[-2] == 0 or x.shape[-1] == 0 or (x.dim() == 3 and x.shape[0] == 0):
        raise ValueError(f"{name} must be non-empty, got shape {tuple(x.shape)}")
    check_finite(x, name)
    return (x if x.dim() == 3 else x.unsqueeze(0)), x.dim() == 3


def check_faces(faces: object, num_vertices: int, name: str = "faces", dim: Optional[int] = None) -> Tensor:
    """Check an integer ``(F, 3)`` (triangles) or ``(F, 2)`` (segments) tensor with indices in ``[0, V)``.

    Lighter than :func:`torchsurf.mesh.validate_faces`: a loss target need not be manifold. ``dim`` (the
    vertices' D) forbids triangles in 2D.
    """
    f = check_tensor(faces, name)
    if f.dim() != 2 or f.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (F, 3) (triangles) or (F, 2) (segments), got {tuple(f.shape)}")
    if f.dtype.is_floating_point or f.dtype.is_complex or f.dtype == torch.bool:
        raise TypeError(f"{name} must be an integer tensor, got {f.dtype}")
    if f.shape[0] == 0:
        raise ValueError(f"{name} is empty: the mesh must have at least one face")
    if dim is not None and f.shape[1] == 3 and dim != 3:
        raise ValueError(f"{name} has triangles (F, 3), which need 3D vertices, got D={dim}")
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= num_vertices:
        raise ValueError(f"{name} has indices out of range [0, {num_vertices}) (min {lo}, max {hi})")
    return f.long()



def as_time(t: object, like: Tensor, name: str = "t", check: bool = True) -> Tensor:
    """Return ``t`` as a 0-dim tensor with ``like``'s dtype and device (gradients are kept).

    ``check=False`` skips the value check, for use inside torch.func transforms where ``t`` may be a
    dual tensor whose value cannot be read.
    """
    if isinstance(t, Tensor):
        if t.numel() != 1:
            raise ValueError(f"{name} must be a float or a 0-dim tensor, got shape {tuple(t.shape)}")
        t = t.reshape(())
        if t.dtype != like.dtype or t.device != like.device:
            t = t.to(dtype=like.dtype, device=like.device)
    elif isinstance(t, (int, float)):
        t = torch.tensor(float(t), dtype=like.dtype, device=like.device)
    else:
        raise TypeError(f"{name} must be a float or a 0-dim tensor, got {type(t).__name__}")
    if check and _CHECKS[0] and not _transformed(t) and not bool(torch.isfinite(t)):
        raise ValueError(f"{name} must be finite, got {float(t)}")
    return t


def floating_dtype_of(*tensors: Tensor) -> torch.dtype:
    for x in tensors:
        if isinstance(x, Tensor) and x.is_floating_point():
            return x.dtype
    return torch.get_default_dtype()


def safe_norm(x: Tensor, dim: int = -1) -> Tuple[Tensor, Tensor]:
    """``(|x|, ok)`` along ``dim``, with a finite (zero) gradient where ``x`` vanishes.

    ``ok`` is False where ``|x|² <= tiny^½`` (``tiny`` the dtype's smallest normal number): there the norm is
    returned as 0, and a caller dividing by it must use ``ok``, since ``1/|x|²`` would overflow.

    Example:
        >>> import torch
        >>> from torchsurf._checks import safe_norm
        >>> x = torch.tensor([[3.0, 4.0], [0.0, 0.0]], requires_grad=True)
        >>> n, ok = safe_norm(x)
        >>> n.sum().backward()
        >>> n.tolist(), ok.tolist(), x.grad.tolist()
        ([5.0, 0.0], [True, False], [[0.6000000238418579, 0.800000011920929], [0.0, 0.0]])
    """
    n2 = (x * x).sum(dim)
    ok = n2 > torch.finfo(x.dtype).tiny ** 0.5
    n = torch.sqrt(torch.where(ok, n2, torch.ones_like(n2)))
    return torch.where(ok, n, torch.zeros_like(n)), ok


def check_count(value: object, name: str, minimum: int = 0) -> int:
    """``value`` as an ``int >= minimum`` (``bool`` is rejected: ``iterations=True`` is a mistake)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        kind = "a non-negative int" if minimum == 0 else f"an int >= {minimum}"
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return value


def strict_options(obj):
    """Decorator: an unknown keyword option of a function (or of a class's constructor) raises ``TypeError``
    naming it, the closest valid option and the list of valid ones (:func:`torchsurf._registry.bind_options`),
    instead of Python's bare "unexpected keyword argument". Known options cost one set test per call.

    Example:
        >>> from torchsurf._checks import strict_options
        >>> @strict_options
        ... def fair(x, iterations=10, step=0.5):
        ...     return x
        >>> fair(1.0, iteratons=3)
        Traceback (most recent call last):
            ...
        TypeError: fair() got an unknown option 'iteratons' (did you mean 'iterations'?); valid options: ['iterations', 'step', 'x']
    """
    if inspect.isclass(obj):
        init = obj.__init__
        names = frozenset(n for n in option_names(init) if n != "self")
        where = f"{obj.__name__}()"

        @functools.wraps(init)
        def __init__(self, *args, **kwargs):
            if kwargs and not names.issuperset(kwargs):
                bind_options(kwargs, names, where)
            init(self, *args, **kwargs)

        obj.__init__ = __init__
        return obj
    names = frozenset(option_names(obj))
    where = f"{obj.__name__}()"

    @functools.wraps(obj)
    def wrapper(*args, **kwargs):
        if kwargs and not names.issuperset(kwargs):
            bind_options(kwargs, names, where)
        return obj(*args, **kwargs)

    return wrapper


# ------------------------------------------------------------------------------- vmap over points
def vmap_points(fn, x: Tensor, t: Tensor):
    """``torch.func.vmap(fn, in_dims=(0, None))(x, t)`` over points ``x`` ``(N, ...)``, also for ``N = 0``.

    ``vmap`` cannot map over an empty batch (the transformed function sees an empty tensor and fails, e.g.
    in ``grad``), so with no points one stand-in point is mapped and none of its results kept: the outputs
    have their usual shapes with ``N = 0``, the usual dtypes, and stay connected to ``x`` (zero gradients).

    Example:
        >>> import torch
        >>> from torch.func import grad
        >>> from torchsurf._checks import vmap_points
        >>> g = vmap_points(grad(lambda xi, ti: (xi * xi).sum() * ti), torch.zeros(0, 3), torch.tensor(2.0))
        >>> tuple(g.shape)
        (0, 3)
    """
    from torch.func import vmap
    from torch.utils._pytree import tree_map

    if x.shape[0] == 0:
        stand_in = x.new_zeros((1,) + tuple(x.shape[1:])) + x.sum()
        return tree_map(lambda a: a[:0], vmap(fn, in_dims=(0, None))(stand_in, t))
    return vmap(fn, in_dims=(0, None))(x, t)
