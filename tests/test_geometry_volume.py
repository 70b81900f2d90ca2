"""Voxel intersection volumes against manifold3d's exact booleans and a brute-force count of
lattice centres with trimesh's containment test."""

import numpy as np
import pytest
from manifold3d import Manifold

from geometry_cases import icosphere
from pykin_grasp import geometry as geo
from pykin_grasp.geometry import reference_meshes


def mesh_of(solid) -> geo.Mesh:
    return geo.Mesh(*reference_meshes.to_arrays(solid))


def grasp_at(offset=(0.0, 0.0, 0.0)):
    """A hand pushed palm-first into a solid, apple-sized ball: a hand-sized overlap (~50 cm³).
    ``offset`` moves both, i.e. moves the lattice relative to the pair."""
    hand = reference_meshes.hand_proxy().translate([0.05 + offset[0], offset[1], offset[2]])
    ball = Manifold.sphere(0.045, circular_segments=64).translate(
        [0.08 + offset[0], -0.01 + offset[1], -0.03 + offset[2]]
    )
    return hand, ball


@pytest.fixture(scope="module")
def grasp():
    return grasp_at()


def test_hand_sized_overlap_is_within_15_percent_at_5mm(grasp):
    # A 5 mm lattice samples 9 mm fingers coarsely, so the error depends on where the lattice
    # falls: check several sub-voxel placements, each within 15 %, and that they average out.
    rng = np.random.default_rng(0)
    errors = []
    for offset in rng.uniform(0.0, 0.005, size=(8, 3)):
        hand, ball = grasp_at(offset)
        exact = (hand ^ ball).volume()
        assert 20e-6 < exact < 80e-6
        volume = geo.intersection_volume(mesh_of(hand), mesh_of(ball), pitch=0.005)
        errors.append((volume - exact) / exact)
    assert np.max(np.abs(errors)) < 0.15, errors
    assert abs(np.mean(errors)) < 0.05, errors


def test_volume_converges_as_the_pitch_shrinks(grasp):
    hand, ball = grasp
    exact = (hand ^ ball).volume()
    hand_mesh, ball_mesh = mesh_of(hand), mesh_of(ball)
    errors = [
        abs(geo.intersection_volume(hand_mesh, ball_mesh, pitch=pitch) - exact) / exact
        for pitch in (0.005, 0.0025, 0.00125, 0.000625)
    ]
    assert errors[-1] < 0.02 and errors[-1] < errors[0] and errors[-2] < 0.04, errors


def test_thin_walled_mug_converges_to_the_exact_volume():
    mug = reference_meshes.mug()
    hand = reference_meshes.hand_proxy().translate([0.0, -0.05, 0.05])
    exact = (mug ^ hand).volume()
    mug_mesh, hand_mesh = mesh_of(mug), mesh_of(hand)
    fine = geo.intersection_volume(hand_mesh, mug_mesh, pitch=0.0005)
    assert abs(fine - exact) / exact < 0.03


def test_voxel_volume_counts_the_lattice_centres_trimesh_finds_inside():
    sphere = icosphere()
    pitch = 0.01
    axis = (np.arange(-6, 6) + 0.5) * pitch
    centres = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = sphere.contains(centres)
    assert geo.Mesh.from_trimesh(sphere).voxel_volume(pitch) == pytest.approx(
        inside.sum() * pitch**3, rel=1e-12
    )


def test_frames_give_the_same_volumes_as_one_mesh_per_frame(grasp):
    hand, ball = grasp
    vertices, faces = reference_meshes.to_arrays(hand)
    ball_mesh = mesh_of(ball)
    shifts = np.linspace(-0.2, 0.04, 7)
    frames = np.stack([vertices + [s, 0.0, 0.0] for s in shifts])
    volumes = geo.intersection_volumes(frames, faces, ball_mesh, pitch=0.005)
    one_by_one = [
        geo.intersection_volume(geo.Mesh(frame, faces), ball_mesh, pitch=0.005) for frame in frames
    ]
    np.testing.assert_allclose(volumes, one_by_one, rtol=1e-12)
    assert volumes.shape == (7,) and volumes[0] == 0.0 and volumes[-1] > volumes[3] > 0.0
    f32 = geo.intersection_volumes(frames.astype(np.float32), faces, ball_mesh, pitch=0.005)
    np.testing.assert_allclose(f32, volumes, rtol=0.02)


def test_volume_needs_watertight_meshes_and_a_positive_pitch():
    sphere = icosphere()
    closed = geo.Mesh.from_trimesh(sphere)
    holed = geo.Mesh(sphere.vertices, sphere.faces[1:])
    with pytest.raises(ValueError, match="watertight"):
        geo.intersection_volume(holed, closed)
    with pytest.raises(ValueError, match="watertight"):
        geo.intersection_volume(closed, holed)
    with pytest.raises(ValueError, match="watertight"):
        geo.intersection_volumes(sphere.vertices[None], sphere.faces[1:], closed)
    for pitch in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="pitch"):
            geo.intersection_volume(closed, closed, pitch=pitch)
    with pytest.raises(TypeError, match="Mesh"):
        geo.intersection_volume(sphere, closed)
    with pytest.raises(ValueError, match="pitch"):
        closed.voxel_volume(1e-9)


def test_volume_is_invariant_to_moving_both_meshes_by_whole_voxels(grasp):
    hand, ball = grasp
    base = geo.intersection_volume(mesh_of(hand), mesh_of(ball), pitch=0.004)
    shift = [0.004 * 7, -0.004 * 3, 0.004 * 11]
    moved = geo.intersection_volume(
        mesh_of(hand.translate(shift)), mesh_of(ball.translate(shift)), pitch=0.004
    )
    assert moved == pytest.approx(base, rel=0.02)
