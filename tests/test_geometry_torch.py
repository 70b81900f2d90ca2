"""signed_distance_torch: forward equals the core's signed distance; backward equals finite
differences of it and is the outward unit direction; gradient descent pushes points out."""

import numpy as np
import torch

from geometry_cases import hand, points_around
from pykin_grasp import geometry as geo


def test_forward_and_backward_match_the_core_and_finite_differences():
    source = hand()
    mesh = geo.Mesh.from_trimesh(source)
    points = points_around(source, 60, seed=0)
    x = torch.tensor(points, dtype=torch.float64, requires_grad=True)
    signed = geo.signed_distance_torch(mesh, x)
    np.testing.assert_allclose(signed.detach().numpy(), mesh.signed_distance(points))
    signed.sum().backward()
    gradient = x.grad.numpy()
    np.testing.assert_allclose(np.linalg.norm(gradient, axis=1), 1.0, atol=1e-5)
    # The core computes in float32, so the step must dwarf its rounding (~1e-8 m).
    step = 1e-4
    for axis in range(3):
        offset = np.zeros(3)
        offset[axis] = step
        numeric = (mesh.signed_distance(points + offset) - mesh.signed_distance(points - offset)) / (2 * step)
        # Away from the medial axis (where the nearest point jumps) they agree closely.
        agree = np.abs(numeric - gradient[:, axis]) < 1e-2
        assert agree.mean() > 0.95


def test_batch_dims_dtype_and_chain_rule():
    source = hand()
    mesh = geo.Mesh.from_trimesh(source)
    points = torch.tensor(points_around(source, 20, seed=1).reshape(4, 10, 3), dtype=torch.float32, requires_grad=True)
    signed = geo.signed_distance_torch(mesh, points)
    assert signed.shape == (4, 10) and signed.dtype == torch.float32
    weights = torch.arange(40, dtype=torch.float32).reshape(4, 10)
    (weights * signed).sum().backward()
    _, direction = mesh.signed_distance_and_gradient(points.detach().reshape(-1, 3).numpy())
    np.testing.assert_allclose(points.grad.reshape(-1, 3).numpy(), weights.reshape(-1, 1).numpy() * direction, rtol=1e-6)


def test_gradient_descent_removes_penetration():
    source = hand()
    mesh = geo.Mesh.from_trimesh(source)
    inside = points_around(source, 200, seed=2)
    inside = torch.tensor(inside[mesh.contains(inside)][:50])
    x = inside.clone().requires_grad_(True)
    optimiser = torch.optim.SGD([x], lr=1e-3)
    for _ in range(60):
        optimiser.zero_grad()
        penetration = torch.relu(-geo.signed_distance_torch(mesh, x)).sum()
        penetration.backward()
        optimiser.step()
    assert (geo.signed_distance_torch(mesh, x.detach()) > -1e-3).all()
