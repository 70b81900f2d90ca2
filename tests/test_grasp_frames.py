"""Candidate grasp frames on placed objects (object side of the target pose; no body model needed)."""

import numpy as np
import pytest
import trimesh

from pykin_grasp import objects
from pykin_grasp.grasp import grasp_frames


def _scene(name, direction=0.4, height=0.8, seed=0):
    return objects.place_on_table(objects.load(name, seed=seed), distance=1.0, direction=direction, height=height, yaw=0.3 + seed)


@pytest.mark.parametrize("name", objects.names())
def test_frames_sit_on_the_surface_with_a_right_handed_orthonormal_hand_frame(name):
    scene = _scene(name)
    frames = grasp_frames(scene, np.zeros(2), count=4, seed=1)
    assert len(frames) == 4
    _, distance, _ = trimesh.proximity.closest_point(scene.object_mesh(), frames.points)
    assert distance.max() < 1e-5
    np.testing.assert_allclose(frames.palm_normals, -frames.normals, atol=1e-12)
    for vectors in (frames.normals, frames.fingers, frames.thumbs):
        np.testing.assert_allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.sum(frames.fingers * frames.palm_normals, axis=1), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.sum(frames.thumbs * frames.palm_normals, axis=1), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.cross(frames.thumbs, frames.fingers), frames.palm_normals, atol=1e-9)
    # the normal is the outward one: a step along it leaves the solid
    assert not scene.object_mesh().contains(frames.points + 1e-3 * frames.normals).any()


def test_side_frames_face_the_characters_right_and_front_thumb_up():
    scene = _scene("bottle", direction=0.0)
    frames = grasp_frames(scene, np.zeros(2), count=4, seed=0)
    side = np.array([kind == "side" for kind in frames.kinds])
    assert side.sum() >= 2
    to_character = -scene.object_center()[:2] / np.linalg.norm(scene.object_center()[:2])
    right = np.array([-to_character[1], to_character[0]])
    horizontal = frames.normals[side, :2]
    # between the object's right side and its front, as the character sees it; never its left
    assert np.all(horizontal @ right > 0.0)
    # side frames score normal . unit(right + 0.6 to_character) > 0.7: at most asin(...) behind the side
    assert np.all(horizontal @ to_character > np.sin(np.arctan(0.6) - np.arccos(0.7)) - 1e-6)
    assert np.all(frames.thumbs[side, 2] > 0.9)


def test_flat_objects_get_top_frames_palm_down():
    frames = grasp_frames(_scene("donut"), np.zeros(2), count=3, seed=0)
    assert set(frames.kinds) == {"top"}
    assert np.all(frames.palm_normals[:, 2] < -0.8)


def test_frames_are_deterministic_per_seed_and_spread_out():
    scene = _scene("can")
    first, again, other = (grasp_frames(scene, np.zeros(2), 4, seed) for seed in (3, 3, 4))
    np.testing.assert_array_equal(first.points, again.points)
    assert not np.array_equal(first.points, other.points)
    gaps = np.linalg.norm(first.points[:, None] - first.points[None], axis=-1)[np.triu_indices(4, 1)]
    assert gaps.min() > 0.005


def test_bad_arguments_raise():
    scene = _scene("mug")
    with pytest.raises(ValueError, match="count"):
        grasp_frames(scene, np.zeros(2), count=0)
    with pytest.raises(ValueError, match="stands on the object"):
        grasp_frames(scene, scene.object_center()[:2], count=2)
