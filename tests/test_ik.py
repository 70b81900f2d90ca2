"""Two-bone IK: answers run back through the chain, properties over random chains, bad input."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pykin_grasp.geometry.ik import TwoBoneIK, two_bone_ik


def random_chains(rng, n, dtype=np.float64):
    root = rng.normal(size=(n, 3))
    mid = root + rng.normal(size=(n, 3)) * 0.4
    end = mid + rng.normal(size=(n, 3)) * 0.4
    target = root + rng.normal(size=(n, 3)) * 0.5
    return [a.astype(dtype) for a in (root, mid, end, target)]


def rebuild(root, mid, end, solution):
    """Joint positions implied by the rotations alone: the chain run forwards."""
    new_mid = root + np.einsum("nij,nj->ni", solution.root_rotation, mid - root)
    new_end = new_mid + np.einsum("nij,nj->ni", solution.mid_rotation, end - mid)
    return new_mid, new_end


def assert_rotations(rotations, atol):
    identity = np.broadcast_to(np.eye(3), rotations.shape)
    np.testing.assert_allclose(rotations @ np.swapaxes(rotations, 1, 2), identity, atol=atol)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=atol)


def test_answer_runs_back_through_the_chain():
    rng = np.random.default_rng(0)
    root, mid, end, target = random_chains(rng, 2000)
    solution = two_bone_ik(root, mid, end, target)
    assert_rotations(solution.root_rotation, 1e-10)
    assert_rotations(solution.mid_rotation, 1e-10)
    new_mid, new_end = rebuild(root, mid, end, solution)
    np.testing.assert_allclose(new_mid, solution.mid, atol=1e-10)
    np.testing.assert_allclose(new_end, solution.end, atol=1e-10)
    np.testing.assert_allclose(solution.end[solution.reached], target[solution.reached], atol=1e-10)
    # both reachable and unreachable targets occur in this sample
    assert 0.2 < solution.reached.mean() < 0.95


def test_unreachable_targets_give_stretched_or_folded_chains_pointing_at_them():
    rng = np.random.default_rng(1)
    root, mid, end, _ = random_chains(rng, 500)
    upper = np.linalg.norm(mid - root, axis=1)
    lower = np.linalg.norm(end - mid, axis=1)
    direction = rng.normal(size=(500, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    far = root + direction * (upper + lower + 0.5)[:, None]
    near = root + direction * (0.5 * np.abs(upper - lower))[:, None]
    for target, expected_reach in ((far, upper + lower), (near, np.abs(upper - lower))):
        solution = two_bone_ik(root, mid, end, target)
        assert not solution.reached.any()
        np.testing.assert_allclose(solution.end, root + direction * expected_reach[:, None], atol=1e-10)
        # the middle joint lies on the root-target line too
        offset = solution.mid - root
        np.testing.assert_allclose(np.linalg.norm(np.cross(offset, direction), axis=1), 0, atol=1e-9)


def test_in_plane_target_keeps_the_bend_plane_and_its_side():
    # a leg in the x-z plane, knee forwards; targets in that plane
    root = np.tile([0.0, 0.0, 1.0], (50, 1))
    mid = np.tile([0.08, 0.0, 0.55], (50, 1))
    end = np.tile([0.0, 0.0, 0.1], (50, 1))
    rng = np.random.default_rng(2)
    target = np.column_stack([rng.uniform(-0.3, 0.3, 50), np.zeros(50), rng.uniform(0.2, 0.6, 50)])
    solution = two_bone_ik(root, mid, end, target)
    assert solution.reached.all()
    np.testing.assert_allclose(solution.mid[:, 1], 0, atol=1e-12)
    old_side = np.cross(end - root, mid - root)[:, 1]
    new_side = np.cross(target - root, solution.mid - root)[:, 1]
    assert (np.sign(new_side) == np.sign(old_side)).all()


def test_pole_turns_the_middle_joint_towards_it():
    rng = np.random.default_rng(3)
    root, mid, end, target = random_chains(rng, 300)
    pole = root + rng.normal(size=(300, 3))
    solution = two_bone_ik(root, mid, end, target, pole=pole)
    axis = target - root
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)

    def across(points):
        offset = points - root
        return offset - np.sum(offset * axis, axis=1, keepdims=True) * axis

    bend, wanted = across(solution.mid), across(pole)
    bent = np.linalg.norm(bend, axis=1) > 1e-6  # stretched/folded chains have no bend to check
    cosine = np.sum(bend * wanted, axis=1) / (np.linalg.norm(bend, axis=1) * np.linalg.norm(wanted, axis=1) + 1e-300)
    np.testing.assert_allclose(cosine[bent], 1.0, atol=1e-9)
    new_mid, new_end = rebuild(root, mid, end, solution)
    np.testing.assert_allclose(new_end, solution.end, atol=1e-10)


def test_middle_rotation_relative_to_root_is_a_hinge_about_the_old_bend_normal():
    rng = np.random.default_rng(4)
    root, mid, end, target = random_chains(rng, 200)
    solution = two_bone_ik(root, mid, end, target)
    normal = np.cross(mid - root, end - mid)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    relative = np.swapaxes(solution.root_rotation, 1, 2) @ solution.mid_rotation
    np.testing.assert_allclose(np.einsum("nij,nj->ni", relative, normal), normal, atol=1e-9)


chain_coordinate = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
point = st.tuples(chain_coordinate, chain_coordinate, chain_coordinate)


@settings(max_examples=200, deadline=None)
@given(root=point, upper=point, lower=point, target_fraction=st.floats(0.0, 1.0), direction=point)
def test_property_bone_lengths_kept_and_reachable_targets_reached(root, upper, lower, target_fraction, direction):
    root, upper, lower, direction = (np.array(v, dtype=np.float64) for v in (root, upper, lower, direction))
    upper_length, lower_length = np.linalg.norm(upper), np.linalg.norm(lower)
    bend_sine = np.linalg.norm(np.cross(upper, lower)) / max(upper_length * lower_length, 1e-300)
    if min(upper_length, lower_length) < 1e-3 or bend_sine < 1e-3 or np.linalg.norm(direction) < 1e-3:
        return  # zero-length bones and bend-plane-free chains are tested as errors below
    shortest, longest = abs(upper_length - lower_length), upper_length + lower_length
    distance = shortest + target_fraction * (longest - shortest)
    target = root + direction / np.linalg.norm(direction) * distance
    mid, end = root + upper, root + upper + lower
    solution = two_bone_ik(root[None], mid[None], end[None], target[None])
    assert solution.reached[0]
    np.testing.assert_allclose(solution.end[0], target, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(solution.mid[0] - root), upper_length, rtol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(solution.end[0] - solution.mid[0]), lower_length, rtol=1e-9)


def test_float32_and_float64_agree():
    rng = np.random.default_rng(5)
    chains64 = random_chains(rng, 5000)
    chains32 = [a.astype(np.float32) for a in chains64]
    # compare on the same (float32-rounded) chains so only the storage differs
    solution64 = two_bone_ik(*[a.astype(np.float64) for a in chains32])
    solution32 = two_bone_ik(*chains32)
    assert solution32.mid.dtype == np.float32 and solution32.root_rotation.dtype == np.float32
    assert solution64.mid.dtype == np.float64
    np.testing.assert_allclose(solution32.end, solution64.end, atol=1e-6)
    np.testing.assert_allclose(solution32.root_rotation, solution64.root_rotation, atol=1e-6)
    np.testing.assert_array_equal(solution32.reached, solution64.reached)


def test_float32_arithmetic_stays_within_its_stated_bound():
    # float32 input is solved in float32 arithmetic (float64 near degenerate cases). Its bound:
    # a few float32 ulps (eps = 1.2e-7) for each of the dozen-odd dependent operations on unit
    # vectors, amplified at most 3.6x where the swing nears a half turn: 16 eps on rotation
    # entries, 16 eps times the chain's size (|root| + both bones) on positions.
    rng = np.random.default_rng(15)
    root, mid, end, target = random_chains(rng, 200_000, np.float32)
    pole = root + rng.normal(size=root.shape).astype(np.float32)
    eps = float(np.finfo(np.float32).eps)
    as64 = [a.astype(np.float64) for a in (root, mid, end, target, pole)]
    upper, lower = np.linalg.norm(as64[1] - as64[0], axis=1), np.linalg.norm(as64[2] - as64[1], axis=1)
    size = np.linalg.norm(as64[0], axis=1) + upper + lower
    for poles in ({}, {"pole": pole}):
        solution32 = two_bone_ik(root, mid, end, target, **poles)
        solution64 = two_bone_ik(*as64[:4], **({"pole": as64[4]} if poles else {}))
        np.testing.assert_array_equal(solution32.reached, solution64.reached)
        for name in ("mid", "end"):
            error = np.abs(getattr(solution32, name) - getattr(solution64, name)).max(axis=1)
            assert (error <= 16 * eps * size).all(), f"{name}: worst {error.max():.2e}"
        for name in ("root_rotation", "mid_rotation"):
            error = np.abs(getattr(solution32, name) - getattr(solution64, name)).max()
            assert error <= 16 * eps, f"{name}: worst {error:.2e}"
        # the invariants, to the same bound: bone lengths kept, a reached end on its target
        new_mid, new_end = (getattr(solution32, name).astype(np.float64) for name in ("mid", "end"))
        np.testing.assert_array_less(np.abs(np.linalg.norm(new_mid - as64[0], axis=1) - upper), 16 * eps * size)
        np.testing.assert_array_less(np.abs(np.linalg.norm(new_end - new_mid, axis=1) - lower), 16 * eps * size)
        np.testing.assert_array_equal(solution32.end[solution32.reached], target[solution32.reached])


def test_non_contiguous_and_fortran_inputs_are_read_correctly():
    rng = np.random.default_rng(6)
    root, mid, end, target = random_chains(rng, 100)
    expected = two_bone_ik(root, mid, end, target)
    wide = np.zeros((100, 6))
    wide[:, ::2] = target
    strided_target = wide[:, ::2]
    assert not strided_target.flags.c_contiguous
    fortran_root = np.asfortranarray(root)
    solution = two_bone_ik(fortran_root, mid, end, strided_target)
    np.testing.assert_array_equal(solution.end, expected.end)
    np.testing.assert_array_equal(solution.root_rotation, expected.root_rotation)


def test_empty_batch():
    empty = np.zeros((0, 3))
    solution = two_bone_ik(empty, empty, empty, empty)
    assert solution.mid.shape == (0, 3) and solution.root_rotation.shape == (0, 3, 3)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["root", "mid", "end", "target", "pole"])
def test_non_finite_input_is_rejected(bad, where):
    rng = np.random.default_rng(7)
    arrays = dict(zip(["root", "mid", "end", "target"], random_chains(rng, 40)))
    arrays["pole"] = arrays["root"] + 1.0
    arrays[where] = arrays[where].copy()
    arrays[where][17, 1] = bad
    with pytest.raises(ValueError, match="chain 17: .*finite"):
        two_bone_ik(**arrays)


def test_zero_length_bones_are_rejected():
    rng = np.random.default_rng(8)
    root, mid, end, target = random_chains(rng, 20)
    mid_on_root = mid.copy()
    mid_on_root[5] = root[5]
    with pytest.raises(ValueError, match="chain 5: the upper .* zero length"):
        two_bone_ik(root, mid_on_root, end, target)
    end_on_mid = end.copy()
    end_on_mid[9] = mid[9]
    with pytest.raises(ValueError, match="chain 9: the lower .* zero length"):
        two_bone_ik(root, mid, end_on_mid, target)


def test_straight_chain_needing_a_bend_asks_for_a_pole():
    root = np.array([[0.0, 0.0, 1.0]])
    mid = np.array([[0.0, 0.0, 0.55]])
    end = np.array([[0.0, 0.0, 0.1]])
    target = np.array([[0.0, 0.0, 0.5]])
    with pytest.raises(ValueError, match="pole"):
        two_bone_ik(root, mid, end, target)
    solution = two_bone_ik(root, mid, end, target, pole=np.array([[1.0, 0.0, 0.6]]))
    assert solution.reached[0] and solution.mid[0, 0] > 0
    np.testing.assert_allclose(np.linalg.norm(solution.mid - root), 0.45, rtol=1e-12)


@pytest.mark.parametrize(
    "change, error, message",
    [
        (lambda a: {**a, "mid": a["mid"][:, :2]}, ValueError, r"mid must have shape \(N, 3\)"),
        (lambda a: {**a, "target": a["target"][:5]}, ValueError, r"target must have shape \(10, 3\)"),
        (lambda a: {**a, "root": a["root"][None]}, ValueError, r"root must have shape \(N, 3\)"),
        (lambda a: {**a, "end": a["end"].astype(np.float32)}, TypeError, "same dtype as root"),
        (lambda a: {**a, "root": a["root"].astype(np.int64)}, TypeError, "float32 or float64"),
        (lambda a: {**a, "pole": a["root"][:3]}, ValueError, r"pole must have shape \(10, 3\)"),
        (lambda a: {**a, "target": "not an array"}, TypeError, "float32 or float64"),
    ],
)
def test_bad_shapes_and_dtypes_are_rejected(change, error, message):
    rng = np.random.default_rng(9)
    arrays = dict(zip(["root", "mid", "end", "target"], random_chains(rng, 10)))
    with pytest.raises(error, match=message):
        two_bone_ik(**change(arrays))


def test_targets_nearly_behind_the_chain_keep_the_bend_plane():
    # 16 chains so that the vector kernel sees whole blocks; swings within a few degrees of a
    # half turn are handed to the careful one-chain path
    angles = np.radians(np.linspace(175.0, 180.0, 16))
    root = np.tile([0.0, 0.0, 1.0], (16, 1))
    mid = np.tile([0.08, 0.0, 0.55], (16, 1))
    end = np.tile([0.0, 0.0, 0.1], (16, 1))
    # the old chain points down (-z); targets swing towards +z inside the x-z bend plane
    target = root + 0.6 * np.column_stack([np.sin(angles), np.zeros(16), -np.cos(angles)])
    solution = two_bone_ik(root, mid, end, target)
    assert solution.reached.all()
    np.testing.assert_allclose(solution.end, target, atol=1e-12)
    np.testing.assert_allclose(solution.mid[:, 1], 0.0, atol=1e-12)
    new_mid, new_end = rebuild(root, mid, end, solution)
    np.testing.assert_allclose(new_end, target, atol=1e-10)
    assert_rotations(solution.root_rotation, 1e-10)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), dtype=st.sampled_from([np.float32, np.float64]))
def test_property_with_poles_in_both_dtypes(seed, dtype):
    rng = np.random.default_rng(seed)
    root, mid, end, _ = random_chains(rng, 24, np.float64)
    upper = np.linalg.norm(mid - root, axis=1)
    lower = np.linalg.norm(end - mid, axis=1)
    direction = rng.normal(size=(24, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    fraction = rng.uniform(0.05, 0.95, 24)
    distance = np.abs(upper - lower) + fraction * (upper + lower - np.abs(upper - lower))
    target = root + direction * distance[:, None]
    pole = root + rng.normal(size=(24, 3))
    arrays = [a.astype(dtype) for a in (root, mid, end, target, pole)]
    solution = two_bone_ik(*arrays[:4], pole=arrays[4])
    tolerance = 1e-9 if dtype == np.float64 else 2e-5
    root, mid, end, target = (a.astype(np.float64) for a in arrays[:4])
    assert solution.reached.all()
    np.testing.assert_allclose(solution.end, target, atol=tolerance)
    np.testing.assert_allclose(np.linalg.norm(solution.mid - root, axis=1), np.linalg.norm(mid - root, axis=1), atol=tolerance)
    np.testing.assert_allclose(np.linalg.norm(solution.end - solution.mid, axis=1), np.linalg.norm(end - mid, axis=1), atol=tolerance)


def test_the_core_itself_refuses_fortran_order_rather_than_scrambling():
    from pykin_grasp import _core

    rng = np.random.default_rng(7)
    root, mid, end, target = (np.ascontiguousarray(a) for a in random_chains(rng, 5))
    _core.two_bone_ik(root, mid, end, target)
    with pytest.raises(ValueError, match="C-contiguous"):
        _core.two_bone_ik(np.asfortranarray(root), mid, end, target)
    with pytest.raises(ValueError, match="C-contiguous"):
        _core.two_bone_ik(root, mid, end, target, pole=np.asfortranarray(target + 1.0))
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        _core.two_bone_ik(root[:, :2].copy(), mid, end, target)


def test_out_reuses_the_callers_arrays_and_matches_a_fresh_call():
    rng = np.random.default_rng(10)
    for dtype in (np.float32, np.float64):
        first = random_chains(rng, 1000, dtype)
        second = random_chains(rng, 1000, dtype)
        out = two_bone_ik(*first)
        arrays = [out.mid, out.end, out.root_rotation, out.mid_rotation, out.reached]
        returned = two_bone_ik(*second, out=out)
        assert returned is out
        assert all(a is b for a, b in zip(arrays, [out.mid, out.end, out.root_rotation, out.mid_rotation, out.reached]))
        fresh = two_bone_ik(*second)
        for name in ("mid", "end", "root_rotation", "mid_rotation", "reached"):
            np.testing.assert_array_equal(getattr(out, name), getattr(fresh, name))
        # with poles too, and on arrays the caller allocated
        pole = second[0] + rng.normal(size=(1000, 3)).astype(dtype)
        own = TwoBoneIK(
            mid=np.empty((1000, 3), dtype),
            end=np.empty((1000, 3), dtype),
            root_rotation=np.empty((1000, 3, 3), dtype),
            mid_rotation=np.empty((1000, 3, 3), dtype),
            reached=np.empty(1000, bool),
        )
        two_bone_ik(*second, pole=pole, out=own)
        fresh = two_bone_ik(*second, pole=pole)
        np.testing.assert_array_equal(own.root_rotation, fresh.root_rotation)
        np.testing.assert_array_equal(own.end, fresh.end)


def _outputs(n, dtype=np.float64, **changes):
    arrays = dict(
        mid=np.zeros((n, 3), dtype),
        end=np.zeros((n, 3), dtype),
        root_rotation=np.zeros((n, 3, 3), dtype),
        mid_rotation=np.zeros((n, 3, 3), dtype),
        reached=np.zeros(n, bool),
    )
    arrays.update(changes)
    return TwoBoneIK(**arrays)


def _read_only(shape):
    array = np.zeros(shape)
    array.flags.writeable = False
    return array


@pytest.mark.parametrize(
    "make_out, error, message",
    [
        (lambda inputs: (np.zeros((10, 3)),) * 5, TypeError, "out must be a TwoBoneIK"),
        (lambda inputs: _outputs(10, mid=np.zeros((10, 3), np.float32)), TypeError, r"out.mid must have dtype float64"),
        (lambda inputs: _outputs(10, reached=np.zeros(10, np.int8)), TypeError, r"out.reached must have dtype bool"),
        (lambda inputs: _outputs(10, root_rotation=[[0.0] * 9] * 10), TypeError, r"out.root_rotation must be a numpy array"),
        (lambda inputs: _outputs(9), ValueError, r"out.mid must have shape \(10, 3\)"),
        (lambda inputs: _outputs(10, mid_rotation=np.zeros((10, 9))), ValueError, r"out.mid_rotation must have shape \(10, 3, 3\)"),
        (lambda inputs: _outputs(10, end=np.zeros((3, 10)).T), ValueError, "out.end must be C-contiguous"),
        (lambda inputs: _outputs(10, root_rotation=_read_only((10, 3, 3))), ValueError, "out.root_rotation must be writeable"),
        (lambda inputs: _outputs(10, mid=inputs["target"]), ValueError, "out.mid shares memory with the input target"),
        (lambda inputs: _outputs(10, end=inputs["root"]), ValueError, "out.end shares memory with the input root"),
        (lambda inputs: _outputs(10, mid=np.zeros((10, 3)), end=None), TypeError, "out.end must be a numpy array"),
    ],
)
def test_bad_out_is_rejected(make_out, error, message):
    rng = np.random.default_rng(11)
    inputs = dict(zip(["root", "mid", "end", "target"], random_chains(rng, 10)))
    with pytest.raises(error, match=message):
        two_bone_ik(**inputs, out=make_out(inputs))


def test_out_arrays_sharing_memory_with_each_other_are_rejected():
    rng = np.random.default_rng(12)
    inputs = random_chains(rng, 10)
    shared = np.zeros((10, 3))
    with pytest.raises(ValueError, match="out.mid and out.end share memory"):
        two_bone_ik(*inputs, out=_outputs(10, mid=shared, end=shared))
    rotations = np.zeros((10, 3, 3))
    with pytest.raises(ValueError, match="out.root_rotation and out.mid_rotation share memory"):
        two_bone_ik(*inputs, out=_outputs(10, root_rotation=rotations, mid_rotation=rotations))


def test_the_core_refuses_out_arrays_that_overlap_the_inputs():
    # the wrapper checks first; the core must refuse too rather than read what it overwrites
    from pykin_grasp import _core

    rng = np.random.default_rng(13)
    root, mid, end, target = random_chains(rng, 10)
    out = _outputs(10)
    arrays = (out.mid, out.end, out.root_rotation, out.mid_rotation, out.reached)
    _core.two_bone_ik(root, mid, end, target, out=arrays)
    with pytest.raises(ValueError, match="out.mid must be a writeable array"):
        _core.two_bone_ik(root, mid, end, target, out=(target,) + arrays[1:])
    with pytest.raises(ValueError, match=r"output root_rotation must hold 90 values"):
        _core.two_bone_ik(root, mid, end, target, out=arrays[:2] + (np.zeros((5, 3, 3)),) + arrays[3:])


def test_a_failed_call_with_out_raises_and_leaves_the_arrays_unspecified_but_usable():
    rng = np.random.default_rng(14)
    root, mid, end, target = random_chains(rng, 100)
    out = two_bone_ik(root, mid, end, target)
    broken = target.copy()
    broken[42, 0] = np.nan
    with pytest.raises(ValueError, match="chain 42: .*finite"):
        two_bone_ik(root, mid, end, broken, out=out)
    # documented as unspecified after a failure; a later good call overwrites every value
    two_bone_ik(root, mid, end, target, out=out)
    fresh = two_bone_ik(root, mid, end, target)
    np.testing.assert_array_equal(out.mid_rotation, fresh.mid_rotation)
    np.testing.assert_array_equal(out.reached, fresh.reached)
