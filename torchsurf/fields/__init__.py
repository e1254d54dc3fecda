"""Time-varying implicit fields ``f(x, t)``, positive inside (eq 1)."""
from .base import Field, ImplicitField, field_dim
from .blob import BlobField, blob_value
from .keyframes import KeyframedBlobField, finite_difference_velocities, from_keyframes
from .rigid import RigidMotion, rotation_matrix
from .flow_map import FlowMapField, GradientMemo, flow_map, velocity_jet_autodiff
from .enright import SeparableVelocity, SphereField, enright, single_vortex

__all__ = ["Field", "ImplicitField", "field_dim", "BlobField", "blob_value", "KeyframedBlobField",
           "finite_difference_velocities", "from_keyframes", "RigidMotion", "rotation_matrix", "FlowMapField",
           "GradientMemo", "flow_map", "velocity_jet_autodiff", "SeparableVelocity", "SphereField", "enright", "single_vortex"]
