"""``SurfaceTracker(method="material", material_jacobian="J")``: ``J = ∂X/∂x`` advanced with the known
velocity (``dJ/dt = −J ∇u``). Exact for rigid motions, second order on the Enright flow, and with
``Remesher(interpolation="jacobian")`` the carried material position stays far closer to the material than
with linear weights; bad input; float32."""
import math

import pytest
import torch

import torchsurf as ts
from torchsurf.fields.rigid import rotation_matrix

F64 = torch.float64


def ball(dtype=F64, resolution=8):
    blob = ts.BlobField(torch.zeros(1, 3, dtype=dtype), radii=1.0)
    return blob, *ts.from_field(blob, 0.0, resolution=resolution, dtype=dtype)


def eye(V, D=3, dtype=F64):
    return torch.eye(D, dtype=dtype).expand(V, D, D).clone()


def exact_jacobian(field, x, t):
    """``∂Φ⁻¹(x; t → 0)/∂x`` ``(V, 3, 3)`` by autograd through the flow map."""
    with torch.enable_grad():
        xx = x.detach().requires_grad_(True)
        X = field.back_to_start(xx, t)
        rows = [torch.autograd.grad(X[:, i].sum(), xx, retain_graph=True)[0] for i in range(3)]
    return torch.stack(rows, 1)


@pytest.mark.parametrize("dim", [2, 3])
def test_rigid_motion_is_exact(dim):
    # ∇u is the constant rotation generator, so J = expm(−t Ω) = Rᵀ(t) for any step
    if dim == 3:
        blob = ts.BlobField(torch.tensor([[0.2, 0.0, 0.0]], dtype=F64), radii=1.0)
        w = torch.tensor([0.3, -1.2, 0.8], dtype=F64)
    else:
        blob = ts.BlobField(torch.tensor([[0.2, 0.0]], dtype=F64), radii=1.0)
        w = torch.tensor(1.3, dtype=F64)
    field = ts.RigidMotion(blob, angular_velocity=w, linear_velocity=0.4, pivot=0.1)
    v, f = ts.from_field(field, 0.0, resolution=8, dtype=F64)
    tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0, material_jacobian="J")
    res = tr.track(v, f, 0.0, 0.9, 3, attributes={"X": v.clone(), "J": eye(v.shape[0], dim)})
    R = rotation_matrix(w * 0.9, dim)
    assert float((res.attributes["J"] - R.T).abs().max()) < 1e-12


def test_enright_second_order():
    # measured: max |J − J_exact| / max |J_exact| to t = 0.3: 0.041, 0.0101, 0.0025, 0.00063 in 4, 8, 16, 32
    # steps (4.0x per halving of dt)
    field = ts.fields.enright()
    v, f = ts.from_field(field, 0.0, resolution=8, bounds=torch.tensor([[0.19] * 3, [0.51] * 3], dtype=F64),
                         dtype=F64)
    errs = []
    for steps in (8, 16):
        tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0, material_jacobian="J")
        res = tr.track(v, f, 0.0, 0.3, steps, attributes={"X": v.clone(), "J": eye(v.shape[0])})
        Je = exact_jacobian(field, res.vertices, 0.3)
        errs.append(float((res.attributes["J"] - Je).abs().max() / Je.abs().max()))
    assert errs[1] < 3e-3 and errs[0] / errs[1] > 3.5  # second order: 4x per halving


def test_with_jacobian_remesher_follows_the_material():
    # Enright to T/8 at resolution 10 with a remesh every step: the carried X from the Jacobian against
    # linear weights (measured: 1.1e-4 against 3.6e-3 of the diameter, rms)
    field = ts.fields.enright()
    box = torch.tensor([[0.19] * 3, [0.51] * 3], dtype=F64)
    v, f = ts.from_field(field, 0.0, resolution=10, bounds=box, project_iterations=5, dtype=F64)
    L = float(ts.MeshTopology(f, num_vertices=v.shape[0]).edge_lengths(v).mean())
    common = dict(target_length=L, iterations=2, relax_weight=0.0, collapse="half_edge",
                  surface_attributes={"X": 0.0})
    err = {}
    for mode in ("linear", "jacobian"):
        rm = ts.mesh.Remesher(**common, **(dict(interpolation="jacobian", jacobians={"X": "J"}) if mode == "jacobian" else {}))
        tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0, remesh=rm,
                               material_jacobian="J" if mode == "jacobian" else None)
        attrs = {"X": v.clone(), "J": eye(v.shape[0])}
        with torch.no_grad():
            res = tr.track(v, f, 0.0, 0.375, 10, attributes=attrs)
        assert sum(r["splits"] for r in tr.info["remesh"]) > 50
        d = (res.vertices - field.material_position(res.attributes["X"], 0.375)).norm(dim=-1)
        err[mode] = float(d.pow(2).mean().sqrt()) / 0.3
    assert err["jacobian"] < 0.1 * err["linear"]


def test_float32():
    field = ts.RigidMotion(ts.BlobField(torch.zeros(1, 3), radii=1.0), angular_velocity=torch.tensor([0.0, 0.0, 1.0]))
    v, f = ts.from_field(field, 0.0, resolution=8)
    tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0, material_jacobian="J")
    res = tr.track(v, f, 0.0, 0.5, 2, attributes={"X": v.clone(), "J": eye(v.shape[0], dtype=torch.float32)})
    assert res.attributes["J"].dtype == torch.float32
    R = rotation_matrix(torch.tensor([0.0, 0.0, 0.5]), 3)
    assert float((res.attributes["J"] - R.T).abs().max()) < 1e-5


def test_velocity_option_is_used():
    # a user velocity (here the rigid one, passed explicitly) is what J follows, not the field's own
    blob, v, f = ball()
    w = torch.tensor([0.0, 0.0, 2.0], dtype=F64)
    field = ts.RigidMotion(blob, angular_velocity=w)
    tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0, material_jacobian="J",
                           velocity=lambda x, t: torch.zeros_like(x) + x * 0.0)
    res = tr.track(v, f, 0.0, 0.5, 2, attributes={"X": v.clone(), "J": eye(v.shape[0])})
    assert torch.allclose(res.attributes["J"], eye(v.shape[0]), atol=0, rtol=0)  # ∇u = 0


def test_bad_input():
    blob, v, f = ball()
    with pytest.raises(ValueError, match="needs method='material'"):
        ts.SurfaceTracker(blob, method="normal", material_jacobian="J")
    with pytest.raises(TypeError, match="attribute name"):
        ts.SurfaceTracker(blob, method="material", material_jacobian=3)
    field = ts.RigidMotion(blob, angular_velocity=torch.tensor([0.0, 0.0, 1.0], dtype=F64))
    tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0, material_jacobian="J")
    with pytest.raises(ValueError, match=r"shape \(V, k, 3\); got absent"):
        tr.track(v, f, 0.0, 0.1, 1, attributes={"X": v})
    with pytest.raises(ValueError, match=r"got \(\d+, 3\)"):
        tr.track(v, f, 0.0, 0.1, 1, attributes={"X": v, "J": v})
    with pytest.raises(RuntimeError, match="use tracker.track"):
        tr(v, f, 0.0, 0.1, 1)
    tr2 = ts.SurfaceTracker(blob, method="material", fairing_iterations=0, material_jacobian="J",
                            velocity=lambda x, t: torch.zeros_like(x))
    tr2.estimator.options.pop("velocity")  # a field without material_velocity and no velocity=
    with pytest.raises(ValueError, match="material_velocity"):
        tr2.track(v, f, 0.0, 0.1, 1, attributes={"X": v, "J": eye(v.shape[0])})


def test_jacobian_of_the_identity_flow_stays_identity():
    blob, v, f = ball()
    field = ts.RigidMotion(blob, angular_velocity=torch.zeros(3, dtype=F64))
    tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0, material_jacobian="J")
    res = tr.track(v, f, 0.0, 1.0, 2, attributes={"X": v.clone(), "J": eye(v.shape[0])})
    assert torch.equal(res.attributes["J"], eye(v.shape[0])) and not math.isnan(float(res.attributes["J"].sum()))


def test_2d_single_vortex_polyline():
    # the 2D single vortex (period 2) to t = 0.5, a 68-segment circle remeshed every step (63 splits):
    # measured 2.0e-6 against 3.9e-4 of the diameter (rms) with linear weights, the same polyline
    field = ts.fields.single_vortex(period=2.0)
    v, f = ts.from_field(field, 0.0, resolution=24, bounds=torch.tensor([[0.3, 0.55], [0.7, 0.95]], dtype=F64),
                         project_iterations=5, dtype=F64)
    L = float((v[f[:, 1]] - v[f[:, 0]]).norm(dim=-1).mean())
    common = dict(target_length=L, iterations=2, collapse="half_edge", surface_attributes={"X": 0.0})
    out = {}
    for mode in ("linear", "jacobian"):
        rm = ts.mesh.Remesher(**common, **(dict(interpolation="jacobian", jacobians={"X": "J"}) if mode == "jacobian" else {}))
        tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0, remesh=rm,
                               material_jacobian="J" if mode == "jacobian" else None)
        with torch.no_grad():
            out[mode] = tr.track(v, f, 0.0, 0.5, 20, attributes={"X": v.clone(), "J": eye(v.shape[0], 2)})
        assert sum(r["splits"] for r in tr.info["remesh"]) > 30
    assert torch.equal(out["linear"].faces, out["jacobian"].faces)
    err = {k: float((r.vertices - field.material_position(r.attributes["X"], 0.5)).norm(dim=-1).pow(2).mean().sqrt())
           for k, r in out.items()}
    assert err["jacobian"] < 0.05 * err["linear"]
