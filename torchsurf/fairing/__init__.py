"""Mesh fairing on the surface (§3.4): spring–mass relaxation (the paper's) and tangential Laplacian smoothing.

Both take ``(vertices, topology, field, t)`` and end every pass with the eq-11 projection. The module forms
are registered in :data:`FAIRINGS` (``"spring"``, ``"laplacian"``); :func:`make_fairing` builds one by name
with checked options.
"""
from torch import nn

from .._registry import Registry, bind_options, option_names
from .laplacian import LaplacianFairing, laplacian_fairing
from .spring import SpringFairing, spring_displacement, spring_fairing, spring_rest_lengths

__all__ = ["FAIRINGS", "make_fairing", "LaplacianFairing", "laplacian_fairing", "SpringFairing",
           "spring_displacement", "spring_fairing", "spring_rest_lengths"]

#: The fairing operators by name: ``nn.Module`` classes called as
#: ``fairing(vertices, topology, field, t, anchors=None, rest_lengths=None)``.
FAIRINGS: Registry = Registry("fairing")
FAIRINGS.register("spring", SpringFairing)
FAIRINGS.register("laplacian", LaplacianFairing)


def make_fairing(name: str, **options) -> nn.Module:
    """The fairing module ``FAIRINGS[name](**options)``.

    Raises:
        ValueError: unknown ``name`` (with the closest one and the list).
        TypeError: an option the fairing does not take (with the closest one and the list).

    Example:
        >>> from torchsurf.fairing import make_fairing
        >>> make_fairing("laplacian", iterations=3)
        LaplacianFairing(iterations=3, step=0.5, projection_iterations=3)
        >>> make_fairing("spring", iteratons=3)
        Traceback (most recent call last):
            ...
        TypeError: fairing 'spring' got an unknown option 'iteratons' (did you mean 'iterations'?); valid options: ['inner_steps', 'iterations', 'projection_iterations', 'step']
    """
    cls = FAIRINGS.get(name)
    return cls(**bind_options(options, option_names(cls.__init__, skip=1), f"fairing {name!r}"))
