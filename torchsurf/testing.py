"""Alias of :mod:`torchsurf.scenes` (the reference scenes), kept so that ``torchsurf.testing`` imports work."""
from .scenes import *  # noqa: F401,F403
from .scenes import __all__  # noqa: F401
