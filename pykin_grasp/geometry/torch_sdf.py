"""Signed distance as a differentiable torch operation, for gradient descent on vertices
(hand refinement, penetration losses).

The forward pass runs in the compiled core; the backward pass does not differentiate through
it: the gradient of the signed distance with respect to a point is the outward unit direction
(from the nearest surface point, turned outward; the pseudo-normal on the surface), which the
forward pass already computed.
"""

from __future__ import annotations

import torch

from pykin_grasp.geometry.mesh import Mesh


class _SignedDistance(torch.autograd.Function):
    @staticmethod
    def forward(ctx, points: torch.Tensor, mesh: Mesh) -> torch.Tensor:
        flat = points.detach().reshape(-1, 3).cpu().contiguous().numpy()
        signed, gradient = mesh.signed_distance_and_gradient(flat)
        ctx.save_for_backward(torch.from_numpy(gradient).to(points.device).reshape(points.shape))
        return torch.from_numpy(signed).to(points.device).reshape(points.shape[:-1])

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_output: torch.Tensor):
        (direction,) = ctx.saved_tensors
        return grad_output.unsqueeze(-1) * direction, None


def signed_distance_torch(mesh: Mesh, points: torch.Tensor) -> torch.Tensor:
    """Differentiable signed distance of ``points`` to a watertight ``mesh``.

    Args:
        mesh: a watertight ``Mesh``.
        points: (..., 3) float32 or float64 tensor (any device; computed on the CPU), metres.

    Returns:
        (...) tensor of signed distances, negative inside, positive outside, same dtype and
        device as ``points``; ``d sd / d points`` is the outward unit direction.

    Raises:
        TypeError: not a Mesh / not a float32|float64 tensor. ValueError: shape, NaN/Inf, or a
        mesh that is not watertight.
    """
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a pykin_grasp.geometry.Mesh, got {type(mesh).__name__}")
    if not isinstance(points, torch.Tensor):
        raise TypeError(f"points must be a torch.Tensor of shape (..., 3), got {type(points).__name__}")
    if points.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"points must be float32 or float64, got {points.dtype}")
    if points.ndim == 0 or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., 3), got {tuple(points.shape)}")
    return _SignedDistance.apply(points, mesh)
