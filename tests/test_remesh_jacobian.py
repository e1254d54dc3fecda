"""``remesh(..., interpolation="jacobian", jacobians={"X": "J"})``: attributes interpolated with a Jacobian the
caller carries (no fit on the mesh): exact for attributes linear in space through every operation, far
closer than linear weights for quadratic ones, 2D and 3D, float32 and float64, gradcheck, module, bad input."""
import pytest
import torch

import torchsurf as ts
from torchsurf.mesh import Remesher, remesh

F64 = torch.float64
M = torch.tensor([[1.0, -2.0, 0.5], [0.3, 0.7, -1.1]], dtype=F64)  # A(x) = M x + b: (V, 2) from (V, 3)
B = torch.tensor([0.2, -0.4], dtype=F64)


def sphere(x, t):
    return 1.0 - (x * x).sum(-1)


def ellipsoid(x, t):
    return 1.0 - ((x / torch.tensor([2.0, 1.0, 1.0], dtype=x.dtype, device=x.device)) ** 2).sum(-1)


def quad(x):
    """A quadratic attribute of space ``(V, 2)`` and its exact Jacobian ``(V, 2, 3)``."""
    a = torch.stack([x[:, 0] ** 2 + x[:, 1] * x[:, 2], x[:, 1] ** 2 - 0.5 * x[:, 0] * x[:, 2]], 1)
    J = torch.stack([torch.stack([2 * x[:, 0], x[:, 2], x[:, 1]], 1),
                     torch.stack([-0.5 * x[:, 2], 2 * x[:, 1], -0.5 * x[:, 0]], 1)], 1)
    return a, J


def coarse_ellipsoid(dtype=F64):
    v, f = ts.icosphere(1, dtype=dtype)
    return v * torch.tensor([2.0, 1.0, 1.0], dtype=dtype), f  # long edges along x: many splits


def split_only(**kw):
    return dict(lo=1e-9, flip=None, relax_weight=0.0, iterations=3, **kw)


class TestLinearAttributesAreExact:
    """An attribute linear in space, ``A = M x + b``, with its Jacobian ``M``: every new or moved vertex gets
    ``A(x')`` exactly, although its position was projected off the chord (linear weights cannot follow)."""

    @pytest.mark.parametrize("opts", [split_only(), dict(iterations=3), dict(iterations=3, collapse="midpoint",
                                                                            relax="all", relax_weight=0.5)])
    def test_every_operation(self, opts):
        v, f = coarse_ellipsoid()
        A = v @ M.T + B
        J = M.expand(v.shape[0], 2, 3).clone()
        L = 0.5 * float(ts.MeshTopology(f, num_vertices=v.shape[0]).edge_lengths(v).mean())
        out = remesh(v, f, ellipsoid, attributes={"A": A, "J": J}, target_length=L, interpolation="jacobian",
                     jacobians={"A": "J"}, **opts)
        lin = remesh(v, f, ellipsoid, attributes={"A": A}, target_length=L, **opts)
        assert out.info["splits"] > 50
        assert torch.equal(out.faces, lin.faces) and torch.equal(out.vertices, lin.vertices)  # the mesh is the same
        err = (out.attributes["A"] - (out.vertices @ M.T + B)).norm(dim=-1).max()
        err_lin = (lin.attributes["A"] - (lin.vertices @ M.T + B)).norm(dim=-1).max()
        assert float(err) < 1e-12 and float(err_lin) > 1e-3
        Jc = M.expand(out.vertices.shape[0], 2, 3)  # a constant Jacobian stays itself (to round-off)
        assert torch.allclose(out.attributes["J"], Jc, rtol=0, atol=1e-14)

    def test_polyline(self):
        n = 12
        s = torch.arange(n, dtype=F64) * (2 * torch.pi / n)
        v = torch.stack([torch.cos(s), torch.sin(s)], 1)
        f = torch.stack([torch.arange(n), (torch.arange(n) + 1) % n], 1)
        M2 = M[:, :2]
        A = v @ M2.T + B
        out = remesh(v, f, lambda x, t: 1.0 - (x * x).sum(-1), attributes={"A": A, "J": M2.expand(n, 2, 2).clone()},
                     target_length=0.2, iterations=3, interpolation="jacobian", jacobians={"A": "J"})
        assert out.info["splits"] > 10
        assert float((out.attributes["A"] - (out.vertices @ M2.T + B)).norm(dim=-1).max()) < 1e-12


def test_quadratic_attribute_far_closer_than_linear():
    # A quadratic of space with its exact Jacobian at the input vertices; new vertices get an interpolated
    # Jacobian. Measured: max error 0.0093 against 0.43 for linear weights (360 splits), in both dtypes.
    v, f = coarse_ellipsoid()
    A, J = quad(v)
    out = remesh(v, f, ellipsoid, attributes={"A": A, "J": J}, target_length=0.3, interpolation="jacobian",
                 jacobians={"A": "J"}, **split_only())
    lin = remesh(v, f, ellipsoid, attributes={"A": A}, target_length=0.3, **split_only())
    assert out.info["splits"] > 100
    exact = quad(out.vertices)[0]
    err = (out.attributes["A"] - exact).norm(dim=-1).max()
    err_lin = (lin.attributes["A"] - exact).norm(dim=-1).max()
    assert float(err) < 0.03 * float(err_lin)


def test_only_the_named_attributes_are_corrected():
    v, f = coarse_ellipsoid()
    A, J = quad(v)
    c = torch.randn(v.shape[0], 3, dtype=F64, generator=torch.Generator().manual_seed(2))
    out = remesh(v, f, ellipsoid, attributes={"A": A, "J": J, "c": c}, target_length=0.3, interpolation="jacobian",
                 jacobians={"A": "J"}, **split_only())
    lin = remesh(v, f, ellipsoid, attributes={"A": A, "J": J, "c": c}, target_length=0.3, **split_only())
    assert torch.equal(out.attributes["c"], lin.attributes["c"])
    assert torch.equal(out.attributes["J"], lin.attributes["J"])  # the Jacobian itself: linear weights
    assert not torch.equal(out.attributes["A"], lin.attributes["A"])


def test_float32_follows_float64():
    out = {}
    for dtype in (torch.float32, F64):
        v, f = coarse_ellipsoid(dtype)
        A, J = quad(v)
        out[dtype] = remesh(v, f, ellipsoid, attributes={"A": A, "J": J}, target_length=0.3, interpolation="jacobian",
                            jacobians={"A": "J"}, **split_only())
        assert out[dtype].vertices.dtype == out[dtype].attributes["A"].dtype == out[dtype].attributes["J"].dtype == dtype
    a, b = out[torch.float32], out[F64]
    assert torch.equal(a.faces, b.faces)
    assert float((a.attributes["A"].double() - b.attributes["A"]).abs().max()) < 1e-4
    assert float((b.attributes["A"] - quad(b.vertices)[0]).norm(dim=-1).max()) < 0.02


def test_module_equals_function():
    v, f = coarse_ellipsoid()
    A, J = quad(v)
    kw = dict(target_length=0.3, interpolation="jacobian", jacobians={"A": "J"}, iterations=2)
    a = Remesher(**kw)(v, f, ellipsoid, 0.0, attributes={"A": A, "J": J})
    b = remesh(v, f, ellipsoid, 0.0, attributes={"A": A, "J": J}, **kw)
    assert torch.equal(a.vertices, b.vertices) and torch.equal(a.attributes["A"], b.attributes["A"])


def test_gradcheck():
    # a jittered, stretched icosphere on a two-blob field: no symmetric ties, so the perturbations of
    # gradcheck change no decision (as tests/test_remesh.py::TestGradients)
    centers = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.1, 0.05]], dtype=F64)
    g = torch.Generator().manual_seed(0)
    v, f = ts.icosphere(1, dtype=F64)
    v = v * torch.tensor([2.0, 1.0, 1.0], dtype=F64) + 0.05 * torch.randn(v.shape, generator=g, dtype=F64)
    v = ts.project(ts.BlobField(centers, radii=1.0), 0.4 * v, 0.0, iterations=8)
    L = 0.8 * float(ts.MeshTopology(f, num_vertices=v.shape[0]).edge_lengths(v).mean())
    A, J = quad(v)
    kw = dict(target_length=L, iterations=1, interpolation="jacobian", jacobians={"A": "J"})
    ref = remesh(v, f, ts.BlobField(centers, radii=1.0), 0.0, attributes={"A": A, "J": J}, **kw)
    assert min(ref.info["splits"], ref.info["collapses"]) > 0

    def fn(x, a, j, c):
        out = remesh(x, f, ts.BlobField(c, radii=1.0), 0.0, attributes={"A": a, "J": j}, **kw)
        assert torch.equal(out.faces, ref.faces)
        return out.vertices, out.attributes["A"], out.attributes["J"]

    assert torch.autograd.gradcheck(fn, (v.clone().requires_grad_(), A.clone().requires_grad_(),
                                         J.clone().requires_grad_(), centers.clone().requires_grad_()), fast_mode=True)


@pytest.mark.parametrize("kwargs, err, match", [
    (dict(interpolation="jacobian"), ValueError, "needs jacobians"),
    (dict(jacobians={"A": "J"}), ValueError, 'only used with interpolation="jacobian"'),
    (dict(interpolation="jacobian", jacobians={"A": "K"}), ValueError, "'K', which is not among"),
    (dict(interpolation="jacobian", jacobians={"A": "A"}), TypeError, "another attribute"),
    (dict(interpolation="jacobian", jacobians={}), TypeError, "non-empty dict"),
    (dict(interpolation="jacobian", jacobians={"A": "Jbad"}), ValueError, r"must have shape \(\d+, 2, 3\)"),
])
def test_bad_input(kwargs, err, match):
    v, f = coarse_ellipsoid()
    A, J = quad(v)
    attrs = {"A": A, "J": J, "Jbad": J[:, :, :2].contiguous()}
    with pytest.raises(err, match=match):
        remesh(v, f, ellipsoid, attributes=attrs, target_length=0.3, **kwargs)


def test_module_checks_at_construction():
    with pytest.raises(ValueError, match="needs jacobians"):
        Remesher(interpolation="jacobian")
    with pytest.raises(ValueError, match="only used with"):
        Remesher(jacobians={"X": "J"})


def test_a_float64_jacobian_keeps_a_float32_attribute_float32():
    v, f = coarse_ellipsoid(torch.float32)
    A, J = quad(v)
    out = remesh(v, f, ellipsoid, attributes={"A": A, "J": J.double()}, target_length=0.3, interpolation="jacobian",
                 jacobians={"A": "J"}, **split_only())
    assert out.attributes["A"].dtype == torch.float32 and out.attributes["J"].dtype == F64
