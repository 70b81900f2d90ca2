"""The Anny backend (`anny` on PyPI: Apache-2.0 code, CC0 assets, ships in its wheel).

Anny's default rig has 104 bones (MakeHuman's, with full fingers and toes). The bones below
play the roles of SMPL-X's joints; each role's joint is the head of its bone and the role's
rotation drives that bone. The foot role (SMPL-X rotates the toes about the ball of the foot)
drives the five toe bases together, its joint being the head of the middle toe. Every other
bone (pelvis.L/R, spine05/03, shoulder01, the twist bones upperleg02/lowerleg02/upperarm02/
lowerarm02, neck02/03, the distal toes, the eyes, the metacarpals and the left-hand fingers)
follows its parent with its rest rotation.

Anny's pose parameters ('local-ref') are, per bone, a rotation in world-aligned axes applied
in the chain of its parents, which is this package's convention, so the mapping is exact:
`to_native` gives the `pose_parameters` with which Anny's own forward reproduces our joints
and vertices. Anny's root delta is the root's world pose; our `transl` is the root's offset
from its rest position (as in SMPL-X), so identity rotations and zero translation give
Anny's rest mesh. Anny is Z-up already, facing -Y.

Fingertips: Anny has no tip bones; each tip is the rest position of the mesh vertex at the
end of the distal phalanx (a vertex skinned to that bone only), moved rigidly with it.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import torch

from pykin_grasp.body import kinematics
from pykin_grasp.body.model import BODY_ROLES, HAND_ROLES, TIP_ROLES, BodyModel, RestSkeleton
from pykin_grasp.body.pose import Pose

logger = logging.getLogger(__name__)

ANNY_BONE_OF_ROLE = {
    "pelvis": "root",
    "left_hip": "upperleg01.L",
    "right_hip": "upperleg01.R",
    "spine1": "spine04",  # spine05 sits on the root's head, so the first real spine joint is spine04
    "left_knee": "lowerleg01.L",
    "right_knee": "lowerleg01.R",
    "spine2": "spine02",
    "left_ankle": "foot.L",
    "right_ankle": "foot.R",
    "spine3": "spine01",  # the parent of the neck and the clavicles, like SMPL-X's spine3
    "left_foot": "toe3-1.L",
    "right_foot": "toe3-1.R",
    "neck": "neck01",
    "left_collar": "clavicle.L",
    "right_collar": "clavicle.R",
    "head": "head",
    "left_shoulder": "upperarm01.L",
    "right_shoulder": "upperarm01.R",
    "left_elbow": "lowerarm01.L",
    "right_elbow": "lowerarm01.R",
    "left_wrist": "wrist.L",
    "right_wrist": "wrist.R",
}
# Anny numbers the fingers thumb = 1 .. pinky = 5.
_ANNY_FINGER = {"thumb": 1, "index": 2, "middle": 3, "ring": 4, "pinky": 5}
for _finger, _number in _ANNY_FINGER.items():
    for _segment in (1, 2, 3):
        ANNY_BONE_OF_ROLE[f"right_{_finger}{_segment}"] = f"finger{_number}-{_segment}.R"
# The foot roles drive every toe base of their side.
_TOE_BASES = {side: [f"toe{toe}-1.{side}" for toe in range(1, 6)] for side in ("L", "R")}

# Default and sampled phenotypes. Anny's age runs newborn (-1/3) .. baby (0) .. child (1/3)
# .. young adult (2/3) .. old (1); its default 0.5 is a teenager, so adults start at 2/3.
ANNY_DEFAULT_PHENOTYPE = {"gender": 0.5, "age": 2.0 / 3.0, "muscle": 0.5, "weight": 0.5, "height": 0.5, "proportions": 0.5}
ANNY_RANDOM_PHENOTYPE_RANGES = {
    "gender": (0.0, 1.0),
    "age": (0.6, 0.95),
    "muscle": (0.2, 0.8),
    "weight": (0.2, 0.8),
    "height": (0.2, 0.8),
    "proportions": (0.0, 0.5),
}
# A vertex belongs to the hand when the hand's bones carry this much of its skinning weight;
# at 0.9 the cut is a single clean loop around the wrist.
_HAND_WEIGHT_THRESHOLD = 0.9

_ANNY_INSTANCE = None


def anny_instance():
    """The process's one Anny model (float64, CPU); built on first use.

    Anny's first load ever builds a cache (about a minute); later loads read it (about a second).
    """
    global _ANNY_INSTANCE
    if _ANNY_INSTANCE is None:
        import anny
        from anny.paths import get_anny_cache_path

        cache = get_anny_cache_path()
        # A missing cache is the slow case the user should hear about without configuring logging.
        first_build = cache is None or not any(Path(cache).glob("*/build_compact_model_data_*"))
        logger.log(
            logging.WARNING if first_build else logging.INFO,
            "Loading the Anny body model, once per process%s",
            f" (building Anny's cache in {cache}: about a minute, once)" if first_build else "",
        )
        started = time.perf_counter()

        _ANNY_INSTANCE = anny.Anny(skinning_method="lbs").eval()
        logger.info("Anny loaded in %.1f s", time.perf_counter() - started)
    return _ANNY_INSTANCE


class AnnyBodyModel(BodyModel):
    """The Anny model behind the `BodyModel` interface (shape = 6 phenotypes in [0, 1])."""

    backend = "anny"

    def __init__(self) -> None:
        native = anny_instance()
        if native.bone_orientation != "cached" or native.rest_orientation_refiner is not None:
            raise RuntimeError("this Anny version builds rest orientations differently than supported")
        if native.local_change_labels or native.facial_action_labels:
            raise RuntimeError("expected an Anny model without local changes or facial actions")
        labels = list(native.bone_labels)
        bone = {label: i for i, label in enumerate(labels)}
        parents = [int(p) for p in native.bone_parents]
        slot_of_role = {role: i for i, role in enumerate(BODY_ROLES + HAND_ROLES)}
        slot_of_bone = [-1] * len(labels)
        for role, label in ANNY_BONE_OF_ROLE.items():
            slot_of_bone[bone[label]] = slot_of_role[role]
        for side, role in (("L", "left_foot"), ("R", "right_foot")):
            for label in _TOE_BASES[side]:
                slot_of_bone[bone[label]] = slot_of_role[role]

        dense_weights = native.dense_vertex_bone_weights
        default = torch.tensor([[ANNY_DEFAULT_PHENOTYPE[k] for k in native.phenotype_labels]], dtype=torch.float64)
        rest = native.get_rest_model(native._get_phenotype_blendshape_coefficients(
            default, default.new_zeros(1, 0), default.new_zeros(1, 0)
        ))
        rest_vertices, rest_heads = rest["rest_vertices"][0], rest["rest_bone_heads"][0]
        tip_bones = [bone[f"finger{_ANNY_FINGER[name]}-3.R"] for name in _ANNY_FINGER]
        tip_vertex_ids = [
            _tip_vertex(rest_vertices, dense_weights, rest_heads, bone_id, parents[bone_id])
            for bone_id in tip_bones
        ]
        hand_bones = [
            i for i, label in enumerate(labels)
            if label == "wrist.R" or (label.endswith(".R") and label.startswith(("finger", "metacarpal")))
        ]  # fmt: skip
        hand_vertex_ids, hand_faces = kinematics.cut_and_seal_patch(
            native.get_triangular_faces(), dense_weights[:, hand_bones].sum(1) >= _HAND_WEIGHT_THRESHOLD
        )
        joint_names = [ANNY_BONE_OF_ROLE[role] for role in BODY_ROLES + HAND_ROLES]
        joint_names += [f"finger{_ANNY_FINGER[role[6:-4]]}-tip.R" for role in TIP_ROLES]
        super().__init__(
            joint_names=joint_names,
            bone_parents=parents,
            slot_of_bone=slot_of_bone,
            joint_bones=[bone[ANNY_BONE_OF_ROLE[role]] for role in BODY_ROLES + HAND_ROLES],
            tip_bones=tip_bones,
            tip_vertex_ids=tip_vertex_ids,
            hand_vertex_ids=hand_vertex_ids,
            hand_faces=hand_faces,
            faces=native.get_triangular_faces(),
            vertex_bone_weights=dense_weights.clone(),
            shape_size=len(native.phenotype_labels),
        )
        self.phenotype_labels = list(native.phenotype_labels)
        self.bone_labels = labels
        self._extrapolate = bool(native.extrapolate_phenotypes)
        buffers = {
            "template_vertices": native.template_vertices,
            "vertex_blendshapes": native.blendshapes,
            "template_bone_heads": native.template_bone_heads,
            "bone_heads_blendshapes": native.bone_heads_blendshapes,
            "template_orientation_matrices": native.bone_template_orientation_matrices,
            "orientation_blendshapes": native.bone_orientation_blendshapes,
            "reference_orientations": native.reference_bone_orientations,
            "phenotype_mask": native.stacked_phenotype_blend_shapes_mask,
            "phenotype_projection": native.phenotype_blendshape_projection,
        }
        for name, tensor in buffers.items():
            self.register_buffer(name, None if tensor is None else tensor.detach().clone(), persistent=False)
        parent_tensor = torch.tensor([0] + parents[1:])
        self.register_buffer("parent_of_bone", parent_tensor, persistent=False)

    @property
    def anny_model(self):
        """Anny's own model (float64, CPU), to run `anny_model(**bm.to_native(pose, shape))`."""
        return anny_instance()

    # ---- shape -------------------------------------------------------------------------

    def default_shape(self) -> torch.Tensor:
        """(1, 6) phenotypes (gender, age, muscle, weight, height, proportions): a young adult."""
        values = [ANNY_DEFAULT_PHENOTYPE[label] for label in self.phenotype_labels]
        return torch.tensor([values], dtype=self.dtype, device=self.device)

    def random_shapes(self, n: int, seed: int = 0) -> torch.Tensor:
        """(n, 6) phenotypes drawn uniformly in `ANNY_RANDOM_PHENOTYPE_RANGES` (adults)."""
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive int, got {n!r}")
        generator = torch.Generator().manual_seed(seed)
        low, high = (
            torch.tensor([ANNY_RANDOM_PHENOTYPE_RANGES[label][i] for label in self.phenotype_labels], dtype=torch.float64)
            for i in (0, 1)
        )
        unit = torch.rand(n, len(self.phenotype_labels), generator=generator, dtype=torch.float64)
        return (low + (high - low) * unit).to(dtype=self.dtype, device=self.device)

    def _blendshape_coefficients(self, phenotypes: torch.Tensor) -> torch.Tensor:
        """(Bs, C) Anny's blendshape coefficients of (Bs, 6) phenotypes (Anny's own formula)."""
        from anny.models.phenotype import make_phenotype_anchors, phenotype_blendshape_weights

        weights = phenotype_blendshape_weights(
            phenotypes,
            self.phenotype_labels,
            make_phenotype_anchors(self.dtype, self.device),
            self.phenotype_mask,
            extrapolate=self._extrapolate,
        )
        return weights if self.phenotype_projection is None else weights @ self.phenotype_projection

    def _rest_skeleton(self, shape: torch.Tensor) -> RestSkeleton:
        # Anny's own rig projects with roma's special Procrustes, whose backward is finite at
        # the repeated singular values of near-rotations (a plain SVD's is NaN there).
        import roma

        coefficients = self._blendshape_coefficients(shape)
        heads = self.template_bone_heads + torch.einsum("cnd,bc->bnd", self.bone_heads_blendshapes, coefficients)
        orientation_matrices = self.template_orientation_matrices + torch.einsum(
            "bc,cnij->bnij", coefficients, self.orientation_blendshapes
        )
        rest_orientations = roma.special_procrustes(orientation_matrices)
        # Anny's bones take their reference orientation U_c instead of their rest one R_c:
        # A_c = U_c R_c^T turns the rest frame into the reference frame (the root's A is I
        # for the offsets, Anny's convention, but not for skinning).
        reference_from_rest = self.reference_orientations @ rest_orientations.transpose(-1, -2)
        offset_rotations = torch.cat(
            [torch.eye(3, dtype=self.dtype, device=self.device).expand(shape.shape[0], 1, 3, 3), reference_from_rest[:, 1:]],
            dim=1,
        )
        parent = self.parent_of_bone
        offsets = (offset_rotations[:, parent] @ (heads - heads[:, parent])[..., None])[..., 0]
        return RestSkeleton(heads=heads, offsets=offsets, rotation_offsets=reference_from_rest)

    def _rest_vertices(self, shape: torch.Tensor, vertex_ids: torch.Tensor | None) -> torch.Tensor:
        coefficients = self._blendshape_coefficients(shape)
        template, blendshapes = self.template_vertices, self.vertex_blendshapes
        if vertex_ids is not None:
            template, blendshapes = template[vertex_ids], blendshapes[:, vertex_ids]
        return template + torch.einsum("cvd,bc->bvd", blendshapes, coefficients)

    # ---- Anny's own parameters ---------------------------------------------------------

    def to_native(self, pose: Pose, shape: torch.Tensor | None = None) -> dict:
        """Anny's parameters for `pose` (leading dims flattened to B) and `shape`.

        Returns:
            {"pose_parameters": (B, 104, 4, 4) local-ref deltas, "phenotype_kwargs": (Bs, 6)},
            float64 on the CPU like `anny_model`, so that `bm.anny_model(**native)` poses Anny.
        """
        self._check_pose(pose)
        shape = self._check_shape(self.default_shape() if shape is None else shape)
        native = self.anny_model
        rest = self._rest_skeleton(shape)
        flat_rotations = pose.rotation_matrices().reshape(-1, self.slot_count, 3, 3)
        flat_transl = pose.transl.reshape(-1, 3)
        if shape.shape[0] > 1:
            repeat = flat_transl.shape[0] // shape.shape[0]
            root_heads = rest.heads[:, 0].repeat_interleave(repeat, dim=0)
        else:
            root_heads = rest.heads[:, 0]
        identity = torch.eye(3, dtype=self.dtype, device=self.device).expand(flat_transl.shape[0], 1, 3, 3)
        rotations = torch.cat([flat_rotations, identity], dim=1)[:, self.slot_of_bone]
        reference_root = self.reference_orientations[0]
        # Anny's root delta [D_0 | d_0] is applied as [U_0^T D_0 U_0 | U_0^T d_0] in 'local-ref'.
        rotations = rotations.clone()
        rotations[:, 0] = reference_root @ flat_rotations[:, 0]
        deltas = torch.eye(4, dtype=self.dtype, device=self.device).repeat(flat_transl.shape[0], len(self.bone_labels), 1, 1)
        deltas[:, :, :3, :3] = rotations
        deltas[:, 0, :3, 3] = ((flat_transl + root_heads) @ reference_root.T)
        return {
            "pose_parameters": deltas.detach().to(device=native.device, dtype=native.dtype),
            "phenotype_kwargs": shape.detach().to(device=native.device, dtype=native.dtype),
        }


def _tip_vertex(rest_vertices, weights, rest_heads, bone_id: int, parent_id: int) -> int:
    """The vertex skinned to `bone_id` alone that lies furthest along the bone's direction."""
    direction = torch.nn.functional.normalize(rest_heads[bone_id] - rest_heads[parent_id], dim=0)
    candidates = torch.nonzero(weights[:, bone_id] > 1.0 - 1e-6).flatten()
    if len(candidates) == 0:
        raise RuntimeError(f"no vertex is skinned to bone {bone_id} alone: cannot place its fingertip")
    reach = (rest_vertices[candidates] - rest_heads[bone_id]) @ direction
    return int(candidates[reach.argmax()])
