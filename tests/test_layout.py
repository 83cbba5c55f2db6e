"""Feature layout, skeleton and axis conversion: the definitions everything else builds on."""
import numpy as np
import pytest

from blender_addon.core import axes, features, skeleton
from blender_addon.core.rotations import (make_continuous, matrix_from_axes, matrix_from_quat, quat_from_matrix,
                                          slerp, swing_matrix)


def _random_input(rng, batch=()):
    traj = features.Trajectory(pos=rng.normal(size=batch + (12, 2)), dir=rng.normal(size=batch + (12, 2)),
                               vel=rng.normal(size=batch + (12, 2)), speed=rng.normal(size=batch + (12,)),
                               styles=rng.random(batch + (12, 9)))
    bones = features.BoneState(*(rng.normal(size=batch + (27, 3)) for _ in range(4)))
    return traj, bones


def test_dimensions_and_gating_indices_match_the_reference():
    assert (features.INPUT_DIM, features.OUTPUT_DIM, features.GATING_DIM) == (516, 367, 22)
    expected = [321, 322, 323, 381, 382, 383, 429, 430, 431, 477, 478, 479, 102, *range(103, 112)]
    assert features.GATING_INDICES.tolist() == expected
    # The other gate a model may have: MANN's and the paw end sites' heights.
    assert features.GATING_INPUTS["paw velocities"] is features.GATING_INDICES
    heights = features.GATING_INPUTS["paw velocities and heights"]
    assert heights[:22].tolist() == expected and [features.input_names()[i] for i in heights[22:]] == [
        "LeftHandSite.posy", "RightHandSite.posy", "LeftFootSite.posy", "RightFootSite.posy"]
    assert len(features.input_names()) == 516 and len(features.output_names()) == 367
    assert features.input_names()[102] == "traj6.speed"
    assert features.input_names()[321] == "LeftHandSite.velx"


def test_sample_offsets_are_the_same_in_training_and_at_run_time():
    assert np.allclose(features.SAMPLE_OFFSETS, np.arange(-6, 6) / 6)


def test_input_encode_decode_round_trips():
    rng = np.random.default_rng(1)
    traj, bones = _random_input(rng, batch=(3,))
    x = features.encode_input(traj, bones)
    assert x.shape == (3, 516) and x.dtype == np.float32
    traj2, bones2 = features.decode_input(x)
    for a, b in [(traj.pos, traj2.pos), (traj.dir, traj2.dir), (traj.vel, traj2.vel), (traj.speed, traj2.speed),
                 (traj.styles, traj2.styles), (bones.pos, bones2.pos), (bones.fwd, bones2.fwd),
                 (bones.up, bones2.up), (bones.vel, bones2.vel)]:
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    assert np.array_equal(features.encode_input(traj2, bones2), x)


def test_output_encode_decode_round_trips():
    rng = np.random.default_rng(2)
    y = rng.normal(size=(5, 367)).astype(np.float32)
    out = features.decode_output(y)
    assert out.traj.pos.shape == (5, 6, 2) and out.bones.pos.shape == (5, 27, 3)
    assert out.root.shape == (5, 3) and out.contacts.shape == (5, 4)
    assert np.array_equal(features.encode_output(out), y)
    # Named slices point where the names say.
    names = features.output_names()
    assert names[features.OUTPUT.root.start] == "root.dx" and names[-1] == "contact.RightFootSite"


def test_skeleton_matches_the_bvh_facts():
    assert len(skeleton.BONE_NAMES) == 27
    assert skeleton.BONE_NAMES[10] == "LeftHandSite" and skeleton.BONE_NAMES[23] == "RightFootSite"
    assert [skeleton.BONE_NAMES[i] for i in skeleton.CONTACT_INDICES] == list(skeleton.CONTACT_SITES)
    assert skeleton.CONTACT_INDICES.tolist() == [10, 15, 19, 23]
    lengths = dict(zip(skeleton.BONE_NAMES, skeleton.bone_lengths()))
    assert lengths["Spine1"] == pytest.approx(0.19) and lengths["LeftLeg"] == pytest.approx(0.16)
    assert lengths["LeftFoot"] == pytest.approx(0.18)
    # Every parent comes before its children, so one pass of forward kinematics works.
    assert all(p < j for j, p in enumerate(skeleton.PARENTS))


def test_mirror_index_is_an_involution_pairing_left_and_right():
    m = skeleton.MIRROR_INDEX
    assert np.array_equal(m[m], np.arange(27))
    for i, j in skeleton.MIRROR_PAIRS:
        assert skeleton.BONE_NAMES[i].replace("Left", "Right") == skeleton.BONE_NAMES[j]


def test_standing_pose_stands_on_four_paws_facing_forward():
    pos, rot = skeleton.standing_pose()
    paws = pos[skeleton.CONTACT_INDICES]
    assert np.all(np.abs(paws[:, 1]) < 0.04), paws
    assert pos[0, 1] == pytest.approx(0.47)
    head = skeleton.BONE_INDEX["HeadSite"]
    assert pos[head, 2] > 0.5  # head ahead (+Z) of the hips
    left = [skeleton.BONE_INDEX[n] for n in ("LeftUpLeg", "LeftShoulder")]
    right = [skeleton.BONE_INDEX[n] for n in ("RightUpLeg", "RightShoulder")]
    assert np.all(pos[left, 0] > pos[right, 0])  # the network frame's left is +X
    assert np.allclose(np.linalg.det(rot), 1.0)


def test_mirroring_twice_is_identity_and_keeps_bone_lengths():
    pos, rot = skeleton.standing_pose()
    mpos, mrot = skeleton.mirror_pose(pos, rot)
    assert np.allclose(np.linalg.det(mrot), 1.0)
    back = skeleton.mirror_pose(mpos, mrot)
    assert np.allclose(back[0], pos) and np.allclose(back[1], rot)
    # The mirror image is a valid pose of the same skeleton (to the skeleton's own 1.5 mm asymmetry).
    fk_pos, _ = skeleton.forward_kinematics(mpos[0], skeleton.local_from_world(mrot))
    assert np.abs(fk_pos - mpos).max() < 2e-3


def test_conform_restores_bone_lengths_and_follows_predicted_directions():
    rng = np.random.default_rng(3)
    pos, rot = skeleton.standing_pose()
    noisy = pos + rng.normal(scale=0.01, size=pos.shape)
    cpos, crot = skeleton.conform(noisy, rot)
    lengths = np.linalg.norm(cpos[1:] - cpos[skeleton.PARENTS[1:]], axis=-1)
    assert np.allclose(lengths, skeleton.bone_lengths()[1:])
    fk_pos, fk_rot = skeleton.forward_kinematics(cpos[0], skeleton.local_from_world(crot))
    assert np.allclose(fk_pos, cpos) and np.allclose(fk_rot, crot)
    # Each single-child bone points at the predicted child.
    for j, c in enumerate(skeleton.PRIMARY_CHILD):
        if c is not None:
            a, b = cpos[c] - cpos[j], noisy[c] - noisy[j]
            assert np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b) > 1 - 1e-9


def test_axes_turn_network_forward_into_blender_minus_y():
    assert np.allclose(axes.to_blender([0, 0, 1]), [0, -1, 0])  # forward
    assert np.allclose(axes.to_blender([0, 1, 0]), [0, 0, 1])   # up
    assert np.allclose(axes.to_blender([1, 0, 0]), [1, 0, 0])   # left stays +X
    v = np.random.default_rng(4).normal(size=(10, 3))
    assert np.allclose(axes.to_network(axes.to_blender(v)), v)
    assert np.linalg.det(axes.NETWORK_TO_BLENDER) == pytest.approx(1.0)  # a rotation, not a mirror
    xz = v[:, [0, 2]]
    assert np.allclose(axes.ground_to_network(axes.ground_to_blender(xz)), xz)
    assert np.allclose(axes.ground_to_blender(xz), axes.to_blender(np.stack([xz[:, 0], 0 * xz[:, 0], xz[:, 1]], 1))[:, :2])


def test_rotation_conversion_commutes_with_vectors():
    _, rot = skeleton.standing_pose()
    v = np.array([0.1, 0.2, 0.3])
    assert np.allclose(axes.rotations_to_blender(rot) @ axes.to_blender(v), axes.to_blender(rot @ v))
    # ... and is the change of basis by the axis matrices, exactly, both ways.
    turn = axes.NETWORK_TO_BLENDER
    assert np.array_equal(axes.rotations_to_blender(rot), turn @ rot @ turn.T)
    assert np.array_equal(axes.rotations_to_network(rot), turn.T @ rot @ turn)
    assert np.array_equal(axes.rotations_to_network(axes.rotations_to_blender(rot)), rot)


def test_quaternions_round_trip_and_stay_continuous():
    _, rot = skeleton.standing_pose()
    q = quat_from_matrix(rot)
    assert np.allclose(matrix_from_quat(q), rot)
    seq = np.stack([q, -q, q, -q])
    cont = make_continuous(seq)
    assert np.all(np.sum(cont[1:] * cont[:-1], -1) > 0)
    mid = slerp(q, q, 0.5)
    assert np.allclose(np.abs(np.sum(mid * q, -1)), 1.0)
    m = matrix_from_axes(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]))  # degenerate: up parallel
    assert np.isfinite(m).all() and np.linalg.det(m) == pytest.approx(1.0)


def test_quaternions_of_every_kind_of_rotation_give_their_matrices_back():
    """Random rotations and the half turns about each axis (each of Shepperd's four pivots), in a
    batch of any shape: w >= 0 and the matrix back."""
    rng = np.random.default_rng(5)
    rotations = matrix_from_quat(rng.normal(size=(40, 3, 4)))
    rotations[0, 0], rotations[0, 1], rotations[0, 2] = np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])
    rotations[1, 0] = np.eye(3)
    q = quat_from_matrix(rotations)
    assert q.shape == (40, 3, 4) and np.all(q[..., 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(matrix_from_quat(q), rotations, atol=1e-12)
    np.testing.assert_allclose(quat_from_matrix(rotations[1, 0]), [1.0, 0.0, 0.0, 0.0])


def test_swing_is_the_smallest_proper_rotation_even_for_opposed_directions():
    rng = np.random.default_rng(11)
    a, b = rng.normal(size=(200, 3)), rng.normal(size=(200, 3))
    b[0], b[1], b[2] = -a[0], -a[1] * 3 + 1e-7, a[2] * 2  # opposed, nearly opposed, parallel
    a[3], b[3] = (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)
    m = swing_matrix(a, b)
    unit_a, unit_b = (v / np.linalg.norm(v, axis=-1, keepdims=True) for v in (a, b))
    np.testing.assert_allclose((m @ unit_a[..., None])[..., 0], unit_b, atol=1e-9)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    np.testing.assert_allclose(m[2], np.eye(3), atol=1e-15)
    # The smallest: the axis a x b stays where it is (away from the opposed pair, where any axis is).
    axis = np.cross(a[4:], b[4:])
    np.testing.assert_allclose((m[4:] @ axis[..., None])[..., 0], axis, atol=1e-9)


def test_carry_forward_copies_the_pose_future_trajectory_and_root_velocity():
    rng = np.random.default_rng(5)
    traj, bones = _random_input(rng, batch=(2,))
    carried = features.decode_output(features.encode_input(traj, bones) @ features.carry_forward_matrix())
    np.testing.assert_allclose(carried.bones.pos, bones.pos, rtol=1e-6)
    np.testing.assert_allclose(carried.bones.vel, bones.vel, rtol=1e-6)
    np.testing.assert_allclose(carried.traj.pos, traj.pos[:, 6:], rtol=1e-6)
    np.testing.assert_allclose(carried.traj.dir, traj.dir[:, 6:], rtol=1e-6)
    np.testing.assert_allclose(carried.root[:, [0, 2]], traj.vel[:, 6], rtol=1e-6)
    assert np.all(carried.root[:, 1] == 0) and np.all(carried.contacts == 0)


def test_carry_forward_of_chosen_parts():
    full = features.carry_forward_matrix()
    pose_and_path = features.carry_forward_matrix(("traj", "bones"))
    assert not pose_and_path[:, features.OUTPUT.root].any()
    assert np.array_equal(pose_and_path[:, :features.OUTPUT.root.start], full[:, :features.OUTPUT.root.start])
    assert not features.carry_forward_matrix(()).any()
    with pytest.raises(ValueError):
        features.carry_forward_matrix(("contacts",))
    carried_columns = full.any(axis=0)
    assert set(features.output_quantities()[carried_columns]) == set(features.CARRIED_QUANTITIES)


def test_unit_axes_scales_every_forward_and_up_vector_and_nothing_else():
    y = np.random.default_rng(6).normal(size=(3, features.OUTPUT_DIM)).astype(np.float32)
    out = features.decode_output(features.unit_axes(y))
    raw = features.decode_output(y)
    for name in ("fwd", "up"):
        np.testing.assert_allclose(np.linalg.norm(getattr(out.bones, name), axis=-1), 1.0, rtol=1e-5)
        np.testing.assert_allclose(getattr(out.bones, name) * np.linalg.norm(getattr(raw.bones, name), axis=-1,
                                                                             keepdims=True),
                                   getattr(raw.bones, name), rtol=1e-5, atol=1e-6)
    for name in ("pos", "vel"):
        np.testing.assert_array_equal(getattr(out.bones, name), getattr(raw.bones, name))
    np.testing.assert_array_equal(out.traj.pos, raw.traj.pos)
    np.testing.assert_array_equal(out.contacts, raw.contacts)
