"""The reader of El Topo's frame files in ``benchmarks/eltopo_enright.py`` (talpa's ``write_binary_file``
layout), on a frame written here: an octahedron plus what El Topo leaves in its files (a deleted triangle,
an unreferenced vertex), in both byte orders."""
import importlib.util
import math
import os

import numpy as np
import pytest
import torch

HERE = os.path.dirname(__file__)


def _reader():
    spec = importlib.util.spec_from_file_location(
        "eltopo_enright", os.path.join(HERE, "..", "benchmarks", "eltopo_enright.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _write(path, t, x, tris, big):
    e = ">" if big else "<"
    with open(path, "wb") as fh:
        fh.write(bytes([1 if big else 0]))
        fh.write(np.array([t], f"{e}f8").tobytes())
        fh.write(np.array([len(x)], f"{e}u4").tobytes())
        fh.write(np.asarray(x, f"{e}f8").tobytes())
        fh.write(np.ones(len(x), f"{e}f8").tobytes())  # masses
        fh.write(np.array([len(tris)], f"{e}u4").tobytes())
        fh.write(np.asarray(tris, f"{e}u4").tobytes())


@pytest.mark.parametrize("big", [False, True])
def test_read_frame_drops_deleted_triangles_and_unused_vertices(tmp_path, big):
    mod = _reader()
    octa = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    x = octa[:3] + [[9.0, 9.0, 9.0]] + octa[3:]  # vertex 3 is unreferenced
    idx = {0: 0, 1: 1, 2: 2, 3: 4, 4: 5, 5: 6}
    faces = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    tris = [[idx[i] for i in f] for f in faces]
    tris.insert(3, [0, 0, 0])  # a deleted triangle, as the non-destructive mesh keeps it
    path = tmp_path / "frame0000.bin"
    _write(path, 0.25, x, tris, big)
    t, v, f = mod.read_frame(str(path))
    assert t == 0.25 and mod.read_header_time(str(path)) == 0.25
    assert v.shape == (6, 3) and f.shape == (8, 3) and f.dtype == torch.int64
    assert not (v == 9.0).any()
    assert math.isclose(mod.signed_volume(v, f), 4.0 / 3.0, rel_tol=1e-12)  # the octahedron's volume
