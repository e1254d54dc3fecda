"""``method="material"``: a known velocity's tangential part with eq 4's normal part."""
import pytest
import torch

import torchsurf as ts
from torchsurf import scenes

F64 = torch.float64


@pytest.fixture(params=[2, 3])
def scene(request):
    dim = request.param
    field = scenes.random_rigid_motion(scenes.dense_cluster(dim, 5, seed=1), 2, dim)
    x = scenes.zero_set_points(field, 0.3, 80, field.material_position(field.field.centers.mean(0)[None], 0.3)[0])
    return field, x


def test_exact_for_the_fields_own_velocity(scene):
    field, x = scene
    v = ts.surface_velocity(field, x, 0.3, method="material")
    assert torch.allclose(v, field.material_velocity(x, 0.3), atol=1e-12, rtol=0)


def test_normal_part_from_the_level_set_not_the_given_velocity(scene):
    """An approximate velocity (offset, scaled) keeps its tangential part; the normal part is eq 4's."""
    field, x = scene
    u = lambda y, t: 1.3 * field.material_velocity(y, t) + 0.05  # noqa: E731
    v = ts.surface_velocity(field, x, 0.3, method="material", velocity=u)
    n = ts.jet(field, x, 0.3).normal
    exact = field.material_velocity(x, 0.3)
    assert torch.allclose((v * n).sum(-1), (exact * n).sum(-1), atol=1e-12, rtol=0)
    ut = u(x, 0.3)
    assert torch.allclose(v - (v * n).sum(-1, keepdim=True) * n, ut - (ut * n).sum(-1, keepdim=True) * n, atol=1e-12)


def test_float32_and_gradient(scene):
    field, x = scene
    v32 = ts.surface_velocity(field, x.float(), 0.3, method="material")
    assert v32.dtype == torch.float32
    y = x[:4].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: ts.surface_velocity(field, p, 0.3, method="material"), (y,))


def test_bad_velocity_raises(scene):
    field, x = scene
    with pytest.raises(ValueError, match="material_velocity"):
        ts.surface_velocity(field.field, x, 0.0, method="material")
    with pytest.raises(ValueError, match="shape"):
        ts.surface_velocity(field, x, 0.3, method="material", velocity=lambda y, t: y[:, :1])
    with pytest.raises(TypeError, match="velocty"):
        ts.surface_velocity(field, x, 0.3, method="material", velocty=None)
