"""``python -m torchsurf.sim SCENE CACHE --frames K --fps F``: see :func:`torchsurf.sim.splishsplash.main`."""
import sys

from .splishsplash import main

sys.exit(main())
