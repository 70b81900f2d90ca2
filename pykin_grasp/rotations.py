"""The one place for rotation and heading maths, on ``pytorch_kinematics.transforms``.

Every function takes torch tensors or numpy arrays with any leading batch dims and returns the
same kind (numpy in, numpy float64 out), so the numpy-based generator and the torch-based model
share one implementation.

Conventions (``docs/DESIGN.md``):
- 6D = the first two ROWS of the rotation matrix (``matrix_to_rotation_6d``).
- Quaternions are (w, x, y, z), as pytorch_kinematics writes them.
- Heading ψ is a yaw about +Z measured from the body models' rest facing, −Y: ψ = 0 faces −Y,
  ψ = π/2 faces +X. The forward vector of heading ψ is (sin ψ, −cos ψ).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from pytorch_kinematics import transforms as _tf

__all__ = [
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "matrix_to_rotation_6d",
    "rotation_6d_to_matrix",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "orthonormalize",
    "rotation_between",
    "slerp",
    "yaw_matrix",
    "heading_vector",
    "heading_of",
    "yaw_of_matrix",
    "wrap_angle",
]


def _array_api(function):
    """Let a torch function take numpy arrays and Python numbers too (computed in float64,
    returned as numpy)."""

    def is_plain(value):
        return isinstance(value, (np.ndarray, np.generic, float, int)) and not isinstance(value, bool)

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        values = (*args, *kwargs.values())
        if any(isinstance(a, torch.Tensor) for a in values) or not any(is_plain(a) for a in values):
            return function(*args, **kwargs)

        def to_torch(value):
            if is_plain(value):
                return torch.from_numpy(np.array(value, dtype=np.float64, order="C"))
            return value

        result = function(*(to_torch(a) for a in args), **{k: to_torch(v) for k, v in kwargs.items()})
        return result.numpy() if isinstance(result, torch.Tensor) else result

    return wrapper


@_array_api
def axis_angle_to_matrix(rotation_vectors):
    """(..., 3) axis * angle (radians) -> (..., 3, 3) rotation matrices.

    Rodrigues' formula with Taylor terms below 1e-4 rad, so the gradient is finite at exactly
    zero rotation (the grasp optimisation starts its variables there; the quaternion route of
    ``pytorch_kinematics`` gives NaN gradients at zero)."""
    angle_squared = (rotation_vectors * rotation_vectors).sum(-1, keepdim=True)
    small = angle_squared < 1e-8
    # sqrt of a clamped value keeps the gradient finite at exactly zero rotation
    angle = torch.sqrt(angle_squared.clamp(min=1e-8))
    sin_term = torch.where(small, 1.0 - angle_squared / 6.0, torch.sin(angle) / angle)
    cos_term = torch.where(small, 0.5 - angle_squared / 24.0, (1.0 - torch.cos(angle)) / angle_squared.clamp(min=1e-8))
    x, y, z = rotation_vectors.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*rotation_vectors.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rotation_vectors.dtype, device=rotation_vectors.device)
    return eye + sin_term[..., None] * skew + cos_term[..., None] * (skew @ skew)


@_array_api
def matrix_to_axis_angle(matrices):
    """(..., 3, 3) rotation matrices -> (..., 3) axis * angle, angle in [0, π]."""
    vectors = _tf.matrix_to_axis_angle(matrices)
    # pytorch_kinematics may answer an angle in (π, 2π): the same rotation the short way round.
    angle = vectors.norm(dim=-1, keepdim=True)
    return torch.where(angle > math.pi, vectors * (1 - 2 * math.pi / angle.clamp_min(1e-12)), vectors)


@_array_api
def matrix_to_rotation_6d(matrices):
    """(..., 3, 3) -> (..., 6): the first two rows, flattened."""
    return _tf.matrix_to_rotation_6d(matrices)


@_array_api
def rotation_6d_to_matrix(six_d):
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two rows (any 6 numbers give a rotation)."""
    return _tf.rotation_6d_to_matrix(six_d)


@_array_api
def matrix_to_quaternion(matrices):
    """(..., 3, 3) -> (..., 4) unit quaternions (w, x, y, z), w >= 0."""
    quaternions = _tf.matrix_to_quaternion(matrices)
    return torch.where(quaternions[..., :1] < 0, -quaternions, quaternions)


@_array_api
def quaternion_to_matrix(quaternions):
    """(..., 4) quaternions (w, x, y, z), any norm > 0 -> (..., 3, 3)."""
    return _tf.quaternion_to_matrix(quaternions)


@_array_api
def orthonormalize(matrices):
    """(..., 3, 3) near-rotations (e.g. averages of rotations) -> the rotation their first two
    rows give by Gram-Schmidt (the same projection as a 6D round trip)."""
    return _tf.rotation_6d_to_matrix(_tf.matrix_to_rotation_6d(matrices))


@_array_api
def rotation_between(a, b):
    """(..., 3, 3) the smallest rotations taking directions a (..., 3) onto b (..., 3).

    Opposite directions turn by π about an axis perpendicular to a (any such axis is smallest).
    """
    a = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    b = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    axis = torch.linalg.cross(a, b)
    sin = axis.norm(dim=-1, keepdim=True)
    cos = (a * b).sum(-1, keepdim=True)
    angle = torch.atan2(sin, cos)
    # Near-opposite vectors have no defined cross product: use any axis perpendicular to a.
    helper = torch.where(a[..., :1].abs() < 0.9, torch.tensor([1.0, 0.0, 0.0], dtype=a.dtype), torch.tensor([0.0, 1.0, 0.0], dtype=a.dtype))
    fallback = torch.linalg.cross(a, helper.expand_as(a))
    fallback = fallback / fallback.norm(dim=-1, keepdim=True)
    unit = torch.where(sin > 1e-12, axis / sin.clamp_min(1e-300), torch.where(cos < 0, fallback, torch.zeros_like(a)))
    return axis_angle_to_matrix(unit * angle)


@_array_api
def slerp(a, b, weights):
    """Spherical interpolation of rotation matrices at constant angular speed.

    Args:
        a, b: (..., 3, 3) start and end rotations (broadcast against each other).
        weights: (T,) interpolation weights, 0 = a, 1 = b (values outside extrapolate).
    Returns:
        (T, ..., 3, 3) rotations along the shorter arc from a to b.
    """
    a, b = torch.broadcast_tensors(a, b)
    q0 = _tf.matrix_to_quaternion(a)
    q1 = _tf.matrix_to_quaternion(b)
    # q and -q are one rotation: take the shorter arc.
    q1 = torch.where((q0 * q1).sum(-1, keepdim=True) < 0, -q1, q1)
    cos = (q0 * q1).sum(-1).clamp(-1.0, 1.0)
    angle = torch.acos(cos)
    sin = torch.sin(angle)
    w = torch.as_tensor(weights, dtype=a.dtype, device=a.device).reshape(-1, *([1] * angle.dim()))
    # Nearly equal rotations: slerp's weights tend to lerp's; use those to avoid 0/0.
    near = sin < 1e-6
    safe_sin = torch.where(near, torch.ones_like(sin), sin)
    wa = torch.where(near, 1 - w, torch.sin((1 - w) * angle) / safe_sin)
    wb = torch.where(near, w, torch.sin(w * angle) / safe_sin)
    q = wa[..., None] * q0 + wb[..., None] * q1
    return _tf.quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))


@_array_api
def yaw_matrix(yaw):
    """(..., 3, 3) rotations by ``yaw`` (...,) radians about +Z (counter-clockwise from above)."""
    yaw = torch.as_tensor(yaw)
    cos, sin = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(yaw), torch.ones_like(yaw)
    rows = [torch.stack([cos, -sin, zero], -1), torch.stack([sin, cos, zero], -1), torch.stack([zero, zero, one], -1)]
    return torch.stack(rows, -2)


@_array_api
def heading_vector(heading):
    """(..., 2) the horizontal unit forward vector of heading ψ (...,): (sin ψ, −cos ψ)."""
    heading = torch.as_tensor(heading)
    return torch.stack([torch.sin(heading), -torch.cos(heading)], -1)


@_array_api
def heading_of(forward):
    """(...,) the heading ψ in (−π, π] of horizontal forward vectors (..., 2) or (..., 3)."""
    return torch.atan2(forward[..., 0], -forward[..., 1])


@_array_api
def yaw_of_matrix(matrices):
    """(...,) the heading ψ a body faces when its root has world rotation (..., 3, 3): the yaw
    of its rest forward −Y after the rotation (the twist about that axis is ignored)."""
    forward = -matrices[..., :, 1]  # R @ (0, -1, 0)
    return torch.atan2(forward[..., 0], -forward[..., 1])


def wrap_angle(angle):
    """Angles (float, array or tensor) wrapped into (−π, π]."""
    wrapped = (angle + math.pi) % (2 * math.pi) - math.pi
    if isinstance(wrapped, (float, int)):
        return math.pi if wrapped == -math.pi else wrapped
    return wrapped + 2 * math.pi * (wrapped == -math.pi)
