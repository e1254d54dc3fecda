"""torch.compile of the sync-free path of ``surface_velocity`` (blob backend, value checks off).

Compilation costs tens of seconds (minutes on a busy CPU), so the tests are marked slow; each compiles once.
"""
from __future__ import annotations

import pytest
import torch

import torchsurf as ts
from torchsurf.scenes import blob_cluster, zero_set_points

pytestmark = pytest.mark.slow


def _scene(dtype, n=300):
    base = blob_cluster(3)
    vel = torch.tensor([[0.3, 0.0, 0.1], [-0.2, 0.4, 0.0], [0.0, -0.3, 0.2]], dtype=torch.float64)
    f64 = ts.BlobField(base.centers, base.radii, base.weights, threshold=base.threshold, velocities=vel)
    x = zero_set_points(f64, 0.0, n, base.centers[0])
    field = ts.BlobField(base.centers.to(dtype), base.radii.to(dtype), base.weights.to(dtype),
                         threshold=base.threshold, velocities=vel.to(dtype))
    return field, f64, x.to(dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_compiled_equals_eager_dynamic_sizes(dtype):
    import torch._dynamo
    from torch._dynamo.utils import counters

    field, f64, x = _scene(dtype)
    t = torch.tensor(0.1, dtype=dtype)

    def fn(x, t):
        return ts.surface_velocity(field, x, t, method="curvature")

    torch._dynamo.reset()
    counters.clear()
    compiled = torch.compile(fn, fullgraph=True, dynamic=True)  # fullgraph: any graph break raises
    with ts.checks(False):
        sizes = (x.shape[0], 200, 77)
        outs = [(compiled(x[:n].clone(), t), fn(x[:n].clone(), t)) for n in sizes]
    assert counters["stats"]["unique_graphs"] == 1  # no recompilation per point count
    assert sum(counters["graph_break"].values()) == 0
    for vc, ve in outs:
        assert vc.dtype == dtype and vc.shape == ve.shape
        if dtype == torch.float64:
            assert (vc - ve).abs().max() <= 1e-12
        else:
            # float32: the compiled kernels fuse and reorder float32 arithmetic; where the curvature rows
            # are well conditioned (rcond > 1e-2 in float64) compiled and eager agree to ~1e-4 of the speed
            # scale. At ill-conditioned points the two roundings can fall on either side of the rank rule.
            _, info = ts.surface_velocity(f64, x[: vc.shape[0]].double(), 0.1, method="curvature", return_info=True)
            good = info["valid"] & (info["rcond"] > 1e-2)
            assert good.sum() > 5
            err = (vc - ve).norm(dim=-1)[good]
            assert err.max() <= 1e-4 * ve.norm(dim=-1).max()
