"""Posing one fixed character many times, as the grasp optimisation does: a thin adapter over
``pykin_grasp.body.ShapedBody`` (the body model's own posing path, with the shape work done once)
that speaks in rotation matrices and returns the (joints, hand or world rotations) pairs the
grasp stage unpacks."""

from __future__ import annotations

import torch


class FixedShapePosing:
    """Joints and right-hand vertices of one body model and one shape, for many poses.

    Args:
        body_model: a ``pykin_grasp.body.BodyModel``.
        shape: (S,) or (1, S) shape parameters.
    """

    def __init__(self, body_model, shape: torch.Tensor):
        self.body_model = body_model
        with torch.no_grad():
            self.shaped = body_model.with_shape(shape)
        if self.shaped.shape_count != 1:
            raise ValueError(
                f"FixedShapePosing poses one character: shape must be (S,) or (1, S), got {tuple(shape.shape)}"
            )

    def __call__(self, transl: torch.Tensor, rotations: torch.Tensor, hand: bool = True, world_rotations: bool = False):
        """Pose the character.

        Args:
            transl: (B, 3) root translations, metres (as ``Pose.transl``).
            rotations: (B, 1 + Jb + Jh, 3, 3) root, body and hand local rotations (as
                ``Pose.rotation_matrices()``).
            hand: also skin the right-hand vertices.
            world_rotations: also return G (B, J - 5, 3, 3), the world rotations of the joints'
                bones (fingertips have none).

        Returns:
            joints (B, J, 3), and hand_vertices (B, Vh, 3) (None unless ``hand``), metres; or
            joints and G when ``world_rotations``.
        """
        output = self.shaped.forward_matrices(transl, rotations, hand=hand and not world_rotations)
        if world_rotations:
            return output.joints, output.joint_rotations
        # the body's hands are a vertex-major view: made pose-major once here, for the many
        # per-vertex ops of the grasp losses (on a transposed view each runs a strided loop)
        return output.joints, None if output.hand_vertices is None else output.hand_vertices.contiguous()
