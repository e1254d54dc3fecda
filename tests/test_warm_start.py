"""The tracker's warm start for global solves: the previous velocity carried with each vertex's frame."""
import math

import pytest
import torch
from hypothesis import given, settings, strategies as st
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

import torchsurf as ts
from torchsurf.mesh import MeshTopology, icosphere
from torchsurf.testing import blob_cluster
from torchsurf.tracking import SurfaceTracker, frame_transport, vertex_corners
from torchsurf.tracking.warm_start import corner_frames

F64 = torch.float64


def _rotation(seed, dim):
    g = torch.Generator().manual_seed(seed)
    if dim == 2:
        a = float(torch.rand((), generator=g, dtype=F64)) * 2 * math.pi
        return torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], dtype=F64), g
    return axis_angle_to_rotation_matrix(3.0 * torch.randn(1, 3, generator=g, dtype=F64))[0], g


def _polyline(n=40):
    s = torch.linspace(0, 2 * math.pi, n + 1, dtype=F64)[:-1]
    x = torch.stack([s.cos() * (1 + 0.3 * (3 * s).sin()), s.sin()], -1)
    f = torch.stack([torch.arange(n), (torch.arange(n) + 1) % n], -1)
    return x, f


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), dim=st.sampled_from([2, 3]))
def test_transport_is_exact_for_rigid_motions(seed, dim):
    """``frame_transport(v, x, x Rᵀ + b) = v Rᵀ`` for any rotation R and shift b, in 2D and 3D."""
    R, g = _rotation(seed, dim)
    x, f = icosphere(2) if dim == 3 else _polyline()
    x = x.to(F64)
    b = torch.randn(dim, generator=g, dtype=F64)
    v = torch.randn(x.shape, generator=g, dtype=F64)
    c = vertex_corners(MeshTopology(f, num_vertices=x.shape[0]))
    out = frame_transport(v, x, x @ R.T + b, c)
    assert out.dtype == F64 and out.shape == v.shape
    assert torch.allclose(out, v @ R.T, atol=1e-12)


def test_transport_keeps_lengths_and_invalid_frames_keep_v():
    x, f = icosphere(1)
    x = x.to(F64)
    c = vertex_corners(MeshTopology(f, num_vertices=x.shape[0]))
    g = torch.Generator().manual_seed(0)
    y = x + 0.05 * torch.randn(x.shape, generator=g, dtype=F64)  # not rigid: a rotation per vertex
    v = torch.randn(x.shape, generator=g, dtype=F64)
    out = frame_transport(v, x, y, c)
    assert torch.allclose(out.norm(dim=-1), v.norm(dim=-1), atol=1e-12)
    R, ok = corner_frames(y, c)
    assert ok.all() and torch.allclose(R.transpose(-1, -2) @ R, torch.eye(3, dtype=F64).expand_as(R), atol=1e-12)
    y[c[0, 0]] = y[0]  # vertex 0's first corner edge collapses: its frame is invalid, its vector kept
    out = frame_transport(v, x, y, c)
    assert torch.isfinite(out).all() and torch.equal(out[0], v[0])


def test_vertex_corners_lowest_face_cyclic_and_lonely_vertex():
    faces = torch.tensor([[2, 0, 1], [0, 3, 1]])
    c = vertex_corners(MeshTopology(faces, num_vertices=5))
    assert c.tolist() == [[1, 2], [2, 0], [0, 1], [1, 0], [4, 4]]  # vertex 4 is in no face


def test_transport_bad_shapes_raise():
    x, f = icosphere(1)
    c = vertex_corners(MeshTopology(f, num_vertices=x.shape[0]))
    with pytest.raises(ValueError, match="one shape"):
        frame_transport(x[:-1], x, x, c)
    with pytest.raises(ValueError, match="corners must have shape"):
        frame_transport(x, x, x, c[:, :1])


def test_tracker_starts_the_next_solve_at_the_carried_velocity():
    """On a rigidly rotating scene the carried warm start is the next solve's answer: the tracker's
    second velocity call, at the rotated mesh, needs (almost) no CG iteration; the untransported
    previous velocity (the old warm start) needs many."""
    blob = blob_cluster(3)
    w = torch.tensor([0.3, -0.2, 0.9], dtype=F64)
    field = ts.RigidMotion(blob, w)
    x, f = ts.from_field(field, 0.0, resolution=8)
    dt = 0.05
    x1 = field.material_position(x, dt)
    tr = SurfaceTracker(field, method="isometric", fairing_iterations=0, progress=False)
    tr(x, f, 0.0, dt, 1)  # sets the mesh
    v0, _ = tr.velocity(x, 0.0, return_info=True)
    v1, info = tr.velocity(x1, dt, return_info=True)
    its_plain = int(ts.surface_velocity(field, x1, dt, method="isometric", edges=tr._edges, v0=v0,
                                        return_info=True)[1]["cg_iterations"])
    assert int(info["cg_iterations"]) <= 2 < 10 <= its_plain, (int(info["cg_iterations"]), its_plain)
    exact = field.material_velocity(x1, dt)
    assert ((v1 - exact).norm(dim=-1) / exact.norm(dim=-1)).median() < 1e-6


def test_tracker_warm_starts_change_the_cost_not_the_answer():
    """Every warm start tracks to the same mesh (to the solver's tolerance); the carried one needs fewest
    CG iterations over the run. An unknown name raises."""
    import torchsurf.velocity.isometric as iso
    blob = blob_cluster(3)
    field = ts.RigidMotion(blob, torch.tensor([0.3, -0.2, 0.9], dtype=F64))
    x, f = ts.from_field(field, 0.0, resolution=8)
    its, pcg = [], iso.pcg

    def counting(*a, **k):
        out = pcg(*a, **k)
        its.append(out[1])
        return out

    trajs, total = {}, {}
    iso.pcg = counting
    try:
        for ws in ("carried", "previous", "none"):
            its.clear()
            tr = SurfaceTracker(field, method="isometric", fairing_iterations=0, progress=False, warm_start=ws)
            trajs[ws], total[ws] = tr(x, f, 0.0, 0.2, 4), sum(its)
    finally:
        iso.pcg = pcg
    for ws in ("previous", "none"):
        assert (trajs[ws] - trajs["carried"]).abs().max() < 1e-9
    assert total["carried"] < total["previous"] <= total["none"], total
    with pytest.raises(ValueError, match="warm_start"):
        SurfaceTracker(field, method="isometric", warm_start="extrapolated")


def test_docstring_example():
    import doctest

    from torchsurf.tracking import warm_start
    res = doctest.testmod(warm_start, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted > 0 and res.failed == 0


def test_warm_start_registry_custom_entry_is_called_with_history_and_corners():
    """WARM_STARTS is a Registry: a user's warm start gets the history (newest first, at most
    WARM_START_HISTORY pairs, shapes of the mesh) and the frame corners; it changes the cost, not the answer."""
    from torchsurf._registry import Registry
    from torchsurf.tracking import WARM_START_HISTORY, WARM_STARTS
    assert isinstance(WARM_STARTS, Registry)
    field = ts.RigidMotion(blob_cluster(3), torch.tensor([0.3, -0.2, 0.9], dtype=F64))
    x, f = ts.from_field(field, 0.0, resolution=6)
    seen = []

    @WARM_STARTS.register("test_spy")
    def spy(history, xq, corners):
        seen.append((len(history), all(v.shape == xq.shape and xa.shape == xq.shape for v, xa in history),
                     tuple(corners.shape)))
        return history[0][0]

    try:
        a = SurfaceTracker(field, method="isometric", fairing_iterations=0, progress=False, warm_start="test_spy")(x, f, 0.0, 0.1, 2)
    finally:
        WARM_STARTS._entries.pop("test_spy")  # Registry has no public removal
    b = SurfaceTracker(field, method="isometric", fairing_iterations=0, progress=False, warm_start="none")(x, f, 0.0, 0.1, 2)
    assert (a - b).abs().max() < 1e-9
    assert len(seen) == 2 * 4 - 1  # every RK4 stage but the very first has a history
    assert all(ok and n <= WARM_START_HISTORY and c == (x.shape[0], 2) for n, ok, c in seen)
    assert [n for n, _, _ in seen][:2] == [1, 2]
    with pytest.raises(ValueError, match="warm_start"):
        SurfaceTracker(field, method="isometric", warm_start="test_spy")
