"""Every documented option, misspelled, raises a TypeError that names it (issue 16: no option is silently
ignored). The documented options are read from the signatures, so a new option is covered automatically."""
import inspect

import pytest
import torch

import torchsurf as ts
from torchsurf import losses, scenes
from torchsurf._registry import option_names
from torchsurf.velocity import METHODS, SOLVERS, valid_options

F64 = torch.float64


def misspell(name: str, valid) -> str:
    """A plausible typo of ``name`` that is not itself a valid option: a dropped letter, else a doubled one."""
    for cand in [name[:i] + name[i + 1:] for i in range(len(name) - 1, 0, -1)] + [name + name[-1]]:
        if cand and cand not in valid and cand.isidentifier():
            return cand
    raise AssertionError(name)


@pytest.fixture(scope="module")
def scene():
    field = scenes.random_rigid_motion(scenes.blob_cluster(3), 1, 3)
    v, f = ts.from_field(field, 0.0, resolution=8)
    return field, v, f


def _method_solver_pairs():
    pairs = []
    for m in METHODS:
        own = METHODS[m]().solver
        solvers = [own] if own else [s for s in SOLVERS if s not in ("isometric", "material")]
        pairs += [(m, s) for s in solvers]
    return pairs


@pytest.mark.parametrize("method,solver", _method_solver_pairs())
def test_surface_velocity_and_estimator(scene, method, solver):
    field, v, f = scene
    valid = valid_options(method, solver)
    for opt in valid:
        bad = misspell(opt, valid)
        with pytest.raises(TypeError, match=f"'{bad}'"):
            ts.surface_velocity(field, v, 0.0, method=method, solver=solver, **{bad: 1.0})
        with pytest.raises(TypeError, match=f"'{bad}'"):
            ts.VelocityEstimator(method=method, solver=solver, **{bad: 1.0})
    # the message lists the valid options
    with pytest.raises(TypeError, match="valid options"):
        ts.surface_velocity(field, v, 0.0, method=method, solver=solver, totl_weight=3.0)


def test_issue_examples(scene):
    field, v, f = scene
    with pytest.raises(TypeError, match="did you mean 'total_weight'"):
        ts.surface_velocity(field, v, 0.0, totl_weight=3.0)
    with pytest.raises(TypeError, match="fairing_iters"):
        ts.SurfaceTracker(field, fairing_iters=0)
    with pytest.raises(TypeError, match="isometry_wieght"):
        ts.SurfaceTracker(field, method="isometric", isometry_wieght=5)


@pytest.mark.parametrize("method", ["curvature", "isometric", "normal"])
def test_tracker(scene, method):
    field, v, f = scene
    own = option_names(ts.SurfaceTracker.__init__, skip=2)
    valid = set(own) | set(valid_options(method))
    for opt in list(own) + list(valid_options(method)):
        if opt in ("method",):
            continue
        bad = misspell(opt, valid)
        with pytest.raises(TypeError, match=f"'{bad}'"):
            ts.SurfaceTracker(field, method=method, **{bad: 1})


def _public(kind, extra):
    """The fairing operators ``extra`` and the losses' public classes or functions (``kind``)."""
    return list(extra) + [getattr(losses, n) for n in losses.__all__ if kind(getattr(losses, n))]


@pytest.mark.parametrize("cls", _public(inspect.isclass, [ts.SpringFairing, ts.LaplacianFairing]),
                         ids=lambda c: c.__name__)
def test_modules(cls):
    valid = option_names(cls.__init__, skip=1)
    for opt in valid:
        bad = misspell(opt, valid)
        with pytest.raises(TypeError, match=f"'{bad}'"):
            cls(**{bad: 1})


@pytest.mark.parametrize("fn", _public(inspect.isfunction, [ts.spring_fairing, ts.laplacian_fairing]),
                         ids=lambda f: f.__name__)
def test_functions(fn):
    """Functions reject unknown keywords before touching their inputs (their signature has no **kwargs)."""
    params = inspect.signature(fn).parameters.values()
    assert not any(p.kind == p.VAR_KEYWORD for p in params), fn.__name__
    _call_with_misspelled_options(fn, fn, "'{bad}'|{bad}")


def _call_with_misspelled_options(signature_of, call, pattern):
    """Call ``call`` once per optional parameter of ``signature_of`` with that option misspelled (required
    arguments ``None``) and expect a TypeError matching ``pattern`` (``{bad}``: the misspelled name)."""
    params = [p for p in inspect.signature(signature_of).parameters.values() if p.name != "self"]
    required = [p for p in params if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    valid = [p.name for p in params]
    for opt in [p.name for p in params if p.default is not p.empty]:
        bad = misspell(opt, valid)
        with pytest.raises(TypeError, match=pattern.format(bad=bad)):
            call(*[None] * len(required), **{bad: 1})


def test_registries_name_the_closest_entry(scene):
    field, v, f = scene
    with pytest.raises(ValueError, match="did you mean 'curvature'"):
        ts.surface_velocity(field, v, 0.0, method="curvture")
    with pytest.raises(ValueError, match="did you mean 'lstsq'"):
        ts.surface_velocity(field, v, 0.0, solver="lstsqr")
    edges = ts.MeshTopology(f, num_vertices=v.shape[0]).edges
    with pytest.raises(ValueError, match="multigrid"):
        ts.surface_velocity(field, v, 0.0, method="isometric", edges=edges, preconditioner="multigird")
    with pytest.raises(ValueError, match="did you mean 'rk4'"):
        ts.SurfaceTracker(field, integrator="rk5")


@pytest.mark.parametrize("obj", [ts.from_field, ts.icosphere, ts.project, ts.jet, ts.mesh.remesh, ts.mesh.Remesher,
                                 ts.BlobField, ts.KeyframedBlobField, ts.RigidMotion, ts.FlowMapField],
                         ids=lambda o: o.__name__)
def test_entry_points_name_the_valid_options(obj):
    """The README promises that unknown options raise a TypeError naming the valid ones; these entry points
    used to give Python's bare "got an unexpected keyword argument" instead."""
    _call_with_misspelled_options(obj.__init__ if inspect.isclass(obj) else obj, obj,
                                  "unknown option '{bad}' .*valid options")
