"""Limb IK in local rotations: one two-bone solve (``geometry.two_bone_ik``, one compiled call
for every frame) turned back into the local rotations of a pose, shared by the foot clean-up
(p2), the wrist correction (p3), the procedural generator and the target pose.

Local rotations follow ``body.pose``: each is expressed in the world-aligned axes of the rest
pose, so a joint's world rotation is ``world[parent] @ local[joint]`` and its position is
``joints[parent] + world[parent] @ (rest[joint] - rest[parent])``. A world-frame rotation ``D``
applied to a joint's subtree therefore changes its local rotation to
``world[parent]^T @ D @ world[joint]``.

    solution = solve_limb(local, (hip, knee, foot), targets, world=world, joints=joints,
                          parents=bm.parents, hinge_axis=knee_axes)
    local, joints = solution.local, solution.moved_joints(joints, bm.parents)
"""

from __future__ import annotations

from dataclasses import dataclass

from types import SimpleNamespace

import numpy as np

from pykin_grasp import rotations

__all__ = ["LimbSolution", "solve_limb", "world_rotations", "subtree", "hinge_plane_normals", "bend_poles"]


def world_rotations(local: np.ndarray, parents) -> np.ndarray:
    """World rotations of local rotations down the joint tree.

    Args:
        local: (..., R, 3, 3) local rotations of the first R joints (root first; every parent
            index smaller than its child's, as in ``BodyModel.parents``).
        parents: (>= R,) parent joint index per joint, -1 for the root.
    Returns:
        (..., R, 3, 3) world rotations, same dtype.
    """
    local = np.asarray(local)
    world = np.empty_like(local)
    world[..., 0, :, :] = local[..., 0, :, :]
    for joint in range(1, local.shape[-3]):
        world[..., joint, :, :] = world[..., parents[joint], :, :] @ local[..., joint, :, :]
    return world


def subtree(joint: int, parents) -> list[int]:
    """``joint`` and every joint below it, in index order."""
    below = [joint]
    for child in range(joint + 1, len(parents)):
        if parents[child] in below:
            below.append(child)
    return below


def hinge_plane_normals(mid: np.ndarray, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """(N, 3) unit normals of the planes through ``mid``, ``first`` and ``second`` (N, 3) each,
    e.g. the knee-ankle-foot plane of a leg (the knee's hinge plane, paper Fig. 2).

    Raises ValueError where the three points are collinear (no plane).
    """
    normal = np.cross(first - mid, second - mid)
    size = np.linalg.norm(normal, axis=-1, keepdims=True)
    scale = np.linalg.norm(first - mid, axis=-1, keepdims=True) * np.linalg.norm(second - mid, axis=-1, keepdims=True)
    if np.any(size <= 1e-6 * np.maximum(scale, 1e-12)):
        raise ValueError("the hinge plane is undefined: its three joints are collinear in some frame")
    return normal / size


@dataclass(frozen=True)
class LimbSolution:
    """A solved limb, as new local rotations and the world motions of its segments.

    Attributes:
        local: (N, R, 3, 3) the local rotations with the chain's root and middle joints changed
            (and the end joint's, when ``end_rotation`` was given); a new array.
        chain: (root, mid, end) joint indices.
        root_delta: (N, 3, 3) world rotation applied about the root to its subtree.
        mid_delta: (N, 3, 3) world rotation applied about the middle joint to its subtree
            (``root_delta`` included).
        end_delta: (N, 3, 3) world rotation applied about the end joint to its subtree
            (``mid_delta`` unless ``end_rotation`` changed the end's world rotation).
        mid: (N, 3) new middle-joint positions; end: (N, 3) new end-joint positions (on the
            target where ``reached``).
        reached: (N,) bool, False where the target was out of reach (the chain then points at it).
        old_mid, old_end: (N, 3) the positions before.
    """

    local: np.ndarray
    chain: tuple[int, int, int]
    root_delta: np.ndarray
    mid_delta: np.ndarray
    end_delta: np.ndarray
    mid: np.ndarray
    end: np.ndarray
    reached: np.ndarray
    old_mid: np.ndarray
    old_end: np.ndarray

    def moved_joints(self, joints: np.ndarray, parents) -> np.ndarray:
        """(N, J, 3) ``joints`` with the chain's subtrees moved rigidly as solved (a new array).

        ``joints`` must be the positions the solve started from. The chain's end must be a
        descendant of its middle joint, the middle joint of its root; joints between them
        whose rotations did not change ride the segment above them.
        """
        root, mid, end = self.chain
        joints = np.array(joints, dtype=np.float64, copy=True)
        root_position = joints[:, root].copy()
        mid_set, end_set = subtree(mid, parents), subtree(end, parents)
        upper = [j for j in subtree(root, parents) if j not in mid_set and j != root]
        lower = [j for j in mid_set if j not in end_set]
        if upper:
            joints[:, upper] = root_position[:, None] + np.einsum("nij,nkj->nki", self.root_delta, joints[:, upper] - root_position[:, None])
        joints[:, lower] = self.mid[:, None] + np.einsum("nij,nkj->nki", self.mid_delta, joints[:, lower] - self.old_mid[:, None])
        joints[:, end_set] = self.end[:, None] + np.einsum("nij,nkj->nki", self.end_delta, joints[:, end_set] - self.old_end[:, None])
        return joints


def bend_poles(root: np.ndarray, mid: np.ndarray, end: np.ndarray, fallback: np.ndarray, reach: float) -> np.ndarray:
    """Pole points (T, 3) for ``two_bone_ik`` / :func:`solve_limb` that keep the chain's current
    bend plane (so a chain that already reaches its target is left as it is), or bend towards
    ``fallback`` (T, 3) unit directions where the chain is nearly straight (no plane of its own)."""
    axis = end - root
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    out = mid - root
    out = out - np.sum(out * axis, axis=-1, keepdims=True) * axis
    size = np.linalg.norm(out, axis=-1, keepdims=True)
    # Blend from the chain's own bend direction to the fallback as the chain straightens (a hard
    # switch at some bend size flips the middle joint between two frames).
    share = np.clip(size / 0.02, 0.0, 1.0)
    share = share * share * (3.0 - 2.0 * share)
    direction = share * out / np.maximum(size, 1e-12) + (1.0 - share) * fallback
    direction = np.where(np.linalg.norm(direction, axis=-1, keepdims=True) > 1e-6, direction, fallback)
    return mid + reach * direction / np.linalg.norm(direction, axis=-1, keepdims=True)


def _turn_about(axis: np.ndarray, start: np.ndarray, stop: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about the unit ``axis`` (N, 3) by the signed angle from ``start`` to
    ``stop`` (N, 3), both seen in the plane normal to the axis."""
    angle = np.arctan2(np.sum(np.cross(start, stop) * axis, axis=-1), np.sum(start * stop, axis=-1))
    return rotations.axis_angle_to_matrix(axis * angle[:, None])


def _check_points(name: str, value, count: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (count, 3):
        raise ValueError(f"{name} must have shape ({count}, 3), got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or Inf")
    return np.ascontiguousarray(array)


def _planar_ik(root, mid, end, target, axis):
    """``geometry.two_bone_ik`` of chains that lie in planes normal to ``axis`` (N, 3); a chain that
    is straight (no bend plane of its own) is bent in that plane, towards ``axis`` x (target -
    root), where a bend is needed (a stretched leg whose foot must come closer)."""
    from pykin_grasp import geometry

    upper, lower = mid - root, end - mid
    bend = np.linalg.norm(np.cross(upper, lower), axis=-1)
    scale = np.linalg.norm(upper, axis=-1) * np.linalg.norm(lower, axis=-1)
    straight = bend <= 1e-4 * np.maximum(scale, 1e-300)
    if not straight.any():
        return geometry.two_bone_ik(root, mid, end, target)
    line = target - root
    across = np.cross(axis, line / np.maximum(np.linalg.norm(line, axis=-1, keepdims=True), 1e-300))
    pole = mid + 0.1 * across
    fields = ("mid", "end", "root_rotation", "mid_rotation", "reached")
    parts = {}
    for rows, with_pole in ((np.flatnonzero(~straight), False), (np.flatnonzero(straight), True)):
        if not len(rows):
            continue
        solved = geometry.two_bone_ik(root[rows], mid[rows], end[rows], target[rows], pole[rows] if with_pole else None)
        for name in fields:
            value = np.asarray(getattr(solved, name))
            if name not in parts:
                parts[name] = np.empty((len(root), *value.shape[1:]), dtype=value.dtype)
            parts[name][rows] = value
    return SimpleNamespace(**parts)


def solve_limb(
    local,
    chain,
    target,
    pole=None,
    *,
    world,
    joints,
    parents,
    hinge_axis=None,
    hinge_side=None,
    end_rotation=None,
) -> LimbSolution:
    """Moves a chain's end joint to ``target`` by turning its root and middle joints, and
    returns the new local rotations.

    Both segments keep their lengths (the compiled two-bone IK). Three ways to choose the bend:
    neither ``pole`` nor ``hinge_axis``: the chain keeps its bend plane, carried by the smallest
    swing (a knee keeps bending the way it bent); ``pole``: the middle joint bends towards that
    point; ``hinge_axis``: the paper's solve in the middle joint's hinge plane (Fig. 2): the root
    is projected into the plane through the middle joint normal to the axis, the target turned
    about the root into that plane (its distance from the root kept), the chain solved there
    (its middle joint then turns about the hinge axis only), and the whole chain turned about
    the root from the in-plane target onto the real one.

    Args:
        local: (N, R, 3, 3) local rotations (root first, as ``Pose.rotation_matrices()``).
        chain: (root, mid, end) joint indices; ``end`` may be any descendant of ``mid`` whose
            path's rotations stay as they are (a leg's foot with the ankle fixed).
        target: (N, 3) where each end joint should go, metres.
        pole: optional (N, 3) points the middle joints bend towards.
        world: (N, R, 3, 3) the world rotations of ``local`` (:func:`world_rotations`).
        joints: (N, J, 3) the joint positions of ``local``.
        parents: (J,) parent index per joint.
        hinge_axis: optional (N, 3) the middle joint's hinge axes (e.g. :func:`hinge_plane_normals`
            of knee, ankle, foot); not with ``pole``.
        hinge_side: optional (N, 3) points, only with ``hinge_axis``: of the two mirror in-plane
            solutions, the one whose middle joint lies on their side of the root-target line
            (else the chain keeps its own in-plane bend, whose side flips where the chain passes
            through straight).
        end_rotation: None keeps the end joint's local rotation (its world rotation turns with
            the chain); "world" keeps its world rotation; an (N, 3, 3) array sets it (a wrist or
            an ankle placed with its own orientation). Only for an end that is a child of ``mid``.
    Returns:
        :class:`LimbSolution`, float64.
    Raises:
        ValueError: shapes, NaN/Inf, a chain that is not root -> mid -> end down the tree, both
            ``pole`` and ``hinge_axis``, an ``end_rotation`` on an end not next to ``mid``; the
            compiled solver's errors (zero-length bone, straight chain with no plane) pass through.
    """
    from pykin_grasp import geometry

    local = np.asarray(local, dtype=np.float64)
    if local.ndim != 4 or local.shape[-2:] != (3, 3):
        raise ValueError(f"local must have shape (N, R, 3, 3), got {local.shape}")
    count, rotation_count = local.shape[:2]
    world = np.asarray(world, dtype=np.float64)
    if world.shape != local.shape:
        raise ValueError(f"world must have the shape of local {local.shape}, got {world.shape}")
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[0] != count or joints.shape[2] != 3:
        raise ValueError(f"joints must have shape ({count}, J, 3), got {joints.shape}")
    if not (np.isfinite(local).all() and np.isfinite(world).all() and np.isfinite(joints).all()):
        raise ValueError("local, world and joints must be finite (no NaN/Inf)")
    try:
        root, mid, end = (int(j) for j in chain)
    except (TypeError, ValueError) as error:
        raise TypeError(f"chain must be three joint indices (root, mid, end), got {chain!r}") from error
    if not (0 <= root < rotation_count and 0 <= mid < rotation_count and 0 <= end < joints.shape[1]):
        raise ValueError(f"chain {chain} must index rotated joints (< {rotation_count}) and joints (< {joints.shape[1]})")
    if mid not in subtree(root, parents)[1:] or end not in subtree(mid, parents)[1:]:
        raise ValueError(f"chain {chain} must run down the joint tree: root -> mid -> end")
    target = _check_points("target", target, count)
    if pole is not None and hinge_axis is not None:
        raise ValueError("give either pole or hinge_axis, not both: each decides the bend plane")
    if hinge_side is not None and hinge_axis is None:
        raise ValueError("hinge_side picks the side of the in-plane solve: it needs hinge_axis")

    root_p, mid_p, end_p = joints[:, root].copy(), joints[:, mid].copy(), joints[:, end].copy()
    if hinge_axis is None:
        pole_p = None if pole is None else _check_points("pole", pole, count)
        ik = geometry.two_bone_ik(root_p, mid_p, end_p, target, pole_p)
        root_delta, mid_delta = np.asarray(ik.root_rotation), np.asarray(ik.mid_rotation)
        new_mid, new_end, reached = np.asarray(ik.mid), np.asarray(ik.end), np.asarray(ik.reached)
    else:
        axis = _check_points("hinge_axis", hinge_axis, count)
        axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-300)
        offset = np.sum((root_p - mid_p) * axis, axis=-1)  # the root's height over the hinge plane
        projected_root = root_p - offset[:, None] * axis
        # the target turned about the root into the plane: same distance from the root
        reach = target - root_p
        distance = np.linalg.norm(reach, axis=-1)
        along = np.clip(-offset, -distance, distance)
        in_plane = reach - np.sum(reach * axis, axis=-1, keepdims=True) * axis
        size = np.linalg.norm(in_plane, axis=-1, keepdims=True)
        # a target straight along the axis has no in-plane direction: keep the current one
        fallback = end_p - projected_root
        fallback -= np.sum(fallback * axis, axis=-1, keepdims=True) * axis
        direction = np.where(size > 1e-9, in_plane / np.maximum(size, 1e-300), fallback / np.linalg.norm(fallback, axis=-1, keepdims=True))
        target_in_plane = root_p + along[:, None] * axis + np.sqrt(np.maximum(distance**2 - along**2, 0.0))[:, None] * direction
        ik = _planar_ik(projected_root, mid_p, end_p, target_in_plane, axis)
        planar_root, planar_mid = np.asarray(ik.root_rotation).copy(), np.asarray(ik.mid_rotation).copy()
        if hinge_side is not None:
            side = _check_points("hinge_side", hinge_side, count)
            # where the middle joint landed across the root-target line from the side point, take
            # the mirror solution in the plane (both joints still turning about the axis only)
            line = target_in_plane - projected_root
            across = np.cross(axis, line / np.maximum(np.linalg.norm(line, axis=-1, keepdims=True), 1e-300))
            solved = np.asarray(ik.mid) - projected_root
            wrong = np.sum(solved * across, axis=-1) * np.sum((side - projected_root) * across, axis=-1) < 0
            if wrong.any():
                mirrored = projected_root + solved - 2.0 * np.sum(solved * across, axis=-1, keepdims=True) * across
                root_turn = _turn_about(axis, mid_p - projected_root, mirrored - projected_root)
                lower = np.einsum("nij,nj->ni", root_turn, end_p - mid_p)
                mid_turn = _turn_about(axis, lower, target_in_plane - mirrored) @ root_turn
                planar_root[wrong], planar_mid[wrong] = root_turn[wrong], mid_turn[wrong]
        # both rotations of the planar solve are about the axis, so they turn about the real
        # root as about its projection; then one turn about the root onto the real target
        onto = rotations.rotation_between(target_in_plane - root_p, reach)
        root_delta = onto @ planar_root
        mid_delta = onto @ planar_mid
        new_mid = root_p + np.einsum("nij,nj->ni", root_delta, mid_p - root_p)
        new_end = new_mid + np.einsum("nij,nj->ni", mid_delta, end_p - mid_p)
        reached = np.asarray(ik.reached) & (np.linalg.norm(new_end - target, axis=-1) < 1e-6)
        new_end = np.where(reached[:, None], target, new_end)

    new_local = local.copy()
    root_world = root_delta @ world[:, root]
    mid_world = mid_delta @ world[:, mid]
    new_local[:, root] = np.swapaxes(world[:, parents[root]], -1, -2) @ root_world
    new_local[:, mid] = np.swapaxes(root_world, -1, -2) @ mid_world
    end_delta = mid_delta
    if end_rotation is not None:
        if parents[end] != mid or end >= rotation_count:
            raise ValueError("end_rotation is only for an end joint that is a rotated child of mid")
        if isinstance(end_rotation, str):
            if end_rotation != "world":
                raise ValueError(f"end_rotation must be None, 'world' or an (N, 3, 3) array, got {end_rotation!r}")
            end_world = world[:, end]
        else:
            end_world = np.asarray(end_rotation, dtype=np.float64)
            if end_world.shape != (count, 3, 3):
                raise ValueError(f"end_rotation must have shape ({count}, 3, 3), got {end_world.shape}")
        new_local[:, end] = np.swapaxes(mid_world, -1, -2) @ end_world
        end_delta = end_world @ np.swapaxes(world[:, end], -1, -2)
    return LimbSolution(
        local=new_local,
        chain=(root, mid, end),
        root_delta=root_delta,
        mid_delta=mid_delta,
        end_delta=end_delta,
        mid=new_mid,
        end=new_end,
        reached=reached,
        old_mid=mid_p,
        old_end=end_p,
    )
