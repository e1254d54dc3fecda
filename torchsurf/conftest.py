"""pytest configuration of the docstring examples (``python -m pytest --doctest-modules torchsurf``).

Each example runs in a namespace of its own: the module's globals are removed, so an example sees only the
names it imports, as a user who copies it would. The shared ``doctest_namespace`` is left empty on purpose:
every example starts with its imports (``>>> import torch, torchsurf as ts``). Loaded by pytest only;
``import torchsurf`` never imports this module.
"""
from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def pytest_collection_modifyitems(items) -> None:
    for item in items:
        dtest = getattr(item, "dtest", None)  # a doctest item (pytest's DoctestItem)
        if dtest is not None and _HERE in Path(str(item.path)).resolve().parents:
            dtest.globs.clear()
