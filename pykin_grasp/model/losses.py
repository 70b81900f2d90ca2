"""The training losses of paper III.A, eqs. 1-7, as functions over masked (B, T, ...) tensors.

Every term is a per-frame norm (L1 norms, and the L2 norm of the contact error) summed over the
valid frames (or frame pairs / triples for the differences) and divided by their count; padding
frames enter no term. The counts can be given from outside (DDP: the counts of the whole global
batch) so that the distributed gradient equals the one-process gradient of the doubled batch.

Beyond the paper, two foot terms over the valid frame pairs (t, t + 1), each foot's speed
``|P_f(t + 1) - P_f(t)|`` (m per frame) of the predicted joints: ``feet`` weights it by the
data's contact label c_f(t) (a planted foot stays put, as motion in-betweening work penalises
foot sliding), ``foot_contact`` by the predicted contact probability (the contacts the network
reports agree with the feet it moves).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from pykin_grasp.model.config import ModelConfig

__all__ = ["LossCounts", "LossTerms", "loss_counts", "loss_terms", "fingers_in_wrist_frame", "pose_parts"]


@dataclass
class LossCounts:
    """Denominators of the terms: valid frames, valid consecutive pairs, valid triples (floats)."""

    frames: torch.Tensor
    pairs: torch.Tensor
    triples: torch.Tensor


@dataclass
class LossTerms:
    """The terms of eq. 7 (0-d tensors) and their weighted total.

    translation, root, body, hand, contact: the five parts of L1 (eq. 1), unweighted.
    l1: their weighted sum; l2: eq. 2; l3: eq. 3 (joints, their velocity, their acceleration);
    l4: eq. 6 (finger joints in the wrist frame); feet, foot_contact: the foot terms (see the
    module docstring); total: L1 + w2 L2 + w3 L3 + w4 L4 (eq. 7) + w_feet feet + w_foot_contact
    foot_contact.
    """

    translation: torch.Tensor
    root: torch.Tensor
    body: torch.Tensor
    hand: torch.Tensor
    contact: torch.Tensor
    l1: torch.Tensor
    l2: torch.Tensor
    l3: torch.Tensor
    l4: torch.Tensor
    feet: torch.Tensor
    foot_contact: torch.Tensor
    total: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


def pose_parts(X: torch.Tensor, body_count: int) -> dict[str, torch.Tensor]:
    """Split pose vectors (..., D) into t (..., 3), phi (..., 6), theta_b (..., 6 Jb), theta_r (..., 6 Jh)."""
    end = 9 + 6 * body_count
    return {"translation": X[..., :3], "root": X[..., 3:9], "body": X[..., 9:end], "hand": X[..., end:]}


def loss_counts(mask: torch.Tensor) -> LossCounts:
    """The local denominators of a (B, T) bool mask of valid frames."""
    m = mask.float()
    pairs = m[:, 1:] * m[:, :-1]
    triples = pairs[:, 1:] * m[:, :-2]
    return LossCounts(frames=m.sum(), pairs=pairs.sum(), triples=triples.sum())


def _masked_mean(per_frame: torch.Tensor, weights: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
    return (per_frame * weights).sum() / count.clamp_min(1.0)


def fingers_in_wrist_frame(joints: torch.Tensor, wrist_rotation: torch.Tensor, wrist: int, fingers: list[int]) -> torch.Tensor:
    """Finger joints in the local wrist frame: R_w^T (J_f - J_w).

    Args:
        joints: (..., J, 3) world joint positions; wrist_rotation: (..., 3, 3) the wrist's world rotation.
        wrist: the wrist joint index; fingers: the finger joint indices (F).
    Returns:
        (..., F, 3) positions, metres.
    """
    offsets = joints[..., fingers, :] - joints[..., wrist : wrist + 1, :]
    # Row-vector form of R^T v: v @ R.
    return offsets @ wrist_rotation


def loss_terms(
    pred_X: torch.Tensor,
    pred_contacts: torch.Tensor,
    true_X: torch.Tensor,
    true_contacts: torch.Tensor,
    mask: torch.Tensor,
    config: ModelConfig,
    body_count: int,
    pred_joints: torch.Tensor | None = None,
    true_joints: torch.Tensor | None = None,
    pred_fingers: torch.Tensor | None = None,
    true_fingers: torch.Tensor | None = None,
    counts: LossCounts | None = None,
    feet: list[int] | None = None,
) -> LossTerms:
    """The losses of eqs. 1-7.

    Args:
        pred_X, true_X: (B, T, D) predicted and ground-truth pose vectors.
        pred_contacts, true_contacts: (B, T, 2) contact probabilities and labels.
        mask: (B, T) bool, True on real frames.
        config: the loss weights (``w_*``); a term whose weight is 0 is not computed.
        body_count: Jb (splits X into its parts).
        pred_joints, true_joints: (B, T, J, 3) joint positions (needed when ``w_joints > 0``).
        pred_fingers, true_fingers: (B, T, F, 3) finger joints in the wrist frame (``w_fingers > 0``).
        counts: the denominators; default those of ``mask``.
        feet: the (left, right) foot joint indices into the joints, in the contacts' order
            (needed when ``w_feet`` or ``w_foot_contact`` > 0; they read ``pred_joints``).
    Returns:
        LossTerms.
    """
    counts = loss_counts(mask) if counts is None else counts
    m = mask.to(pred_X.dtype)
    pairs = m[:, 1:] * m[:, :-1]
    triples = pairs[:, 1:] * m[:, :-2]
    zero = pred_X.new_zeros(())
    pred, true = pose_parts(pred_X, body_count), pose_parts(true_X, body_count)
    part = {name: _masked_mean((pred[name] - true[name]).abs().sum(-1), m, counts.frames) for name in pred}
    contact = _masked_mean(torch.linalg.vector_norm(pred_contacts - true_contacts, dim=-1), m, counts.frames)
    l1 = (
        config.w_translation * part["translation"]
        + config.w_root * part["root"]
        + config.w_body * part["body"]
        + config.w_hand * part["hand"]
        + config.w_contact * contact
    )
    l2 = zero
    if config.w_smooth > 0:
        for name in ("root", "body", "hand"):
            d_pred = pred[name][:, 1:] - pred[name][:, :-1]
            d_true = true[name][:, 1:] - true[name][:, :-1]
            l2 = l2 + _masked_mean((d_pred - d_true).abs().sum(-1), pairs, counts.pairs)
    l3 = zero
    if config.w_joints > 0:
        if pred_joints is None or true_joints is None:
            raise ValueError("L3 (w_joints > 0) needs pred_joints and true_joints (B, T, J, 3)")
        error = pred_joints - true_joints
        velocity = error[:, 1:] - error[:, :-1]  # = dJ^ - dJ
        acceleration = velocity[:, 1:] - velocity[:, :-1]
        l3 = (
            _masked_mean(error.abs().sum((-1, -2)), m, counts.frames)
            + _masked_mean(velocity.abs().sum((-1, -2)), pairs, counts.pairs)
            + _masked_mean(acceleration.abs().sum((-1, -2)), triples, counts.triples)
        )
    l4 = zero
    if config.w_fingers > 0:
        if pred_fingers is None or true_fingers is None:
            raise ValueError("L4 (w_fingers > 0) needs pred_fingers and true_fingers (B, T, F, 3)")
        l4 = _masked_mean((pred_fingers - true_fingers).abs().sum((-1, -2)), m, counts.frames)
    foot = foot_contact = zero
    if config.w_feet > 0 or config.w_foot_contact > 0:
        if pred_joints is None or feet is None or len(feet) != pred_contacts.shape[-1]:
            raise ValueError(f"the foot terms (w_feet, w_foot_contact > 0) need pred_joints (B, T, J, 3) and {pred_contacts.shape[-1]} foot joint indices, got feet={feet}")
        positions = pred_joints[..., feet, :]  # (B, T, 2, 3)
        speed = torch.linalg.vector_norm(positions[:, 1:] - positions[:, :-1], dim=-1)  # (B, T-1, 2) m per frame
        if config.w_feet > 0:
            foot = _masked_mean((speed * true_contacts[:, :-1].to(speed.dtype)).sum(-1), pairs, counts.pairs)
        if config.w_foot_contact > 0:
            foot_contact = _masked_mean((speed * pred_contacts[:, :-1]).sum(-1), pairs, counts.pairs)
    total = l1 + config.w_smooth * l2 + config.w_joints * l3 + config.w_fingers * l4 + config.w_feet * foot + config.w_foot_contact * foot_contact
    return LossTerms(part["translation"], part["root"], part["body"], part["hand"], contact, l1, l2, l3, l4, foot, foot_contact, total)
