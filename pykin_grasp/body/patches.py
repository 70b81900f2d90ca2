"""What the compiled core's skinned-mesh queries take of a body, shared by the scene-collision
metric and the scene-clearance stage: vertex patches (each joint's vertices in small spatially
compact groups, with the bones that carry them and a rest ball around each, so that
``_core.skinned_box_contacts`` can skip a whole patch whose ball cannot reach a box) and the bone
tree of ``_core.bone_transforms`` (the transforms of ``ShapedBody.bone_transforms`` without
torch's per-level overhead)."""

from __future__ import annotations

import numpy as np

__all__ = ["PATCH_VERTICES", "compiled_bone_tree", "patch_groups", "patch_spheres"]

# Vertices per patch (the vertices of one joint, split in halves along their widest axis until
# this size): small enough for a tight ball, large enough that the bound costs less than
# skinning the patch.
PATCH_VERTICES = 32


def patch_groups(rest: np.ndarray, nearest: np.ndarray, weights: np.ndarray, size: int = PATCH_VERTICES):
    """The vertices in patches for ``_core.skinned_box_contacts``: each joint's vertices (by
    ``nearest``) halved along their widest rest axis until at most ``size`` remain (none empty).

    Args:
        rest: (V, 3) rest vertices, m. nearest: (V,) their joints. weights: (V, N) skinning weights.
    Returns:
        (start (P + 1,), vertex (V,), bone_start (P + 1,), bone (Q,): the bones that carry each
        patch's vertices), int64.
    """
    patches = []
    for joint in np.unique(nearest):
        pending = [np.flatnonzero(nearest == joint)]
        while pending:
            ids = pending.pop()
            if len(ids) <= size:
                patches.append(ids)
                continue
            points = rest[ids]
            ids = ids[np.argsort(points[:, np.argmax(np.ptp(points, axis=0))], kind="stable")]
            pending += [ids[len(ids) // 2 :], ids[: len(ids) // 2]]
    bones = [np.flatnonzero((weights[ids] != 0).any(axis=0)) for ids in patches]
    start = np.cumsum([0] + [len(ids) for ids in patches]).astype(np.int64)
    bone_start = np.cumsum([0] + [len(b) for b in bones]).astype(np.int64)
    return start, np.concatenate(patches).astype(np.int64), bone_start, np.concatenate(bones).astype(np.int64)


def patch_spheres(rest: np.ndarray, start: np.ndarray, vertex: np.ndarray) -> np.ndarray:
    """(P, 4) each patch's rest ball (centre of its bounding box, radius to its farthest vertex), m."""
    points = rest[vertex]
    lo = np.minimum.reduceat(points, start[:-1], axis=0)
    hi = np.maximum.reduceat(points, start[:-1], axis=0)
    centre = 0.5 * (lo + hi)
    reach = np.linalg.norm(points - np.repeat(centre, np.diff(start), axis=0), axis=1)
    return np.ascontiguousarray(np.c_[centre, np.maximum.reduceat(reach, start[:-1])])


def compiled_bone_tree(shaped_body) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """(tree, root_head) of one shaped body for ``_core.bone_transforms(rotations, *tree, root)``:
    tree = (slot_of_bone, level order, bone parents, offsets, heads, rotation offsets), float64 /
    int64, C-contiguous; root_head (3,): the root bone's head at transl 0, m (root = transl +
    root_head)."""
    model = shaped_body.model
    skeleton = shaped_body.rest
    bones = len(model.bone_parents)
    offsets = skeleton.rotation_offsets
    tree = (
        np.ascontiguousarray(model.slot_of_bone.cpu().numpy(), dtype=np.int64),
        np.ascontiguousarray(model.levels.order.cpu().numpy(), dtype=np.int64),
        np.asarray(model.bone_parents, dtype=np.int64),
        np.ascontiguousarray(skeleton.offsets[0].double().cpu().numpy()),
        np.ascontiguousarray(skeleton.heads[0].double().cpu().numpy()),
        np.ascontiguousarray(np.broadcast_to(np.eye(3), (bones, 3, 3)) if offsets is None else offsets[0].double().cpu().numpy()),
    )
    return tree, skeleton.heads[0, 0].double().cpu().numpy()
