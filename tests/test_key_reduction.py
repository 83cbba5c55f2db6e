"""Editable keys: Bezier keys within a tolerance at the joints, and Blender's Euler angles."""
from __future__ import annotations

import time

import numpy as np
import pytest

from blender_addon.core import key_reduction, skeleton
from blender_addon.core.key_reduction import Curves, evaluate, handles, joint_error, reduce_keys
from blender_addon.core.retarget import ARMATURE, ROOT_SOURCE, KeyedBone, Retargeted, TargetRig, retarget, source_rest
from blender_addon.core.rotations import (EULER_ORDERS, axis_angle_matrix, continuous_euler, euler_from_matrix,
                                          make_continuous, matrix_from_euler, matrix_from_quat, quat_from_matrix)

FPS = 30
AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _matrix(rotation=np.eye(3), translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation, translation
    return m


def _chain_rig(bones=3, length=0.3) -> TargetRig:
    """Bones along +Y, each carried by the one before, the first's location keyed."""
    return TargetRig(tuple(KeyedBone(f"b{k}", k, _matrix(translation=(0.0, k * length, 0.0)),
                                     ARMATURE if k == 0 else k - 1,
                                     _matrix() if k == 0 else _matrix(translation=(0.0, length, 0.0)),
                                     keys_location=k == 0, length=length) for k in range(bones)), (), 1.0)


def _keys(rig: TargetRig, rotations: np.ndarray, locations: np.ndarray) -> Retargeted:
    """The Retargeted of basis rotations (F, K, 3, 3) and locations (F, K, 3)."""
    poses = np.empty(rotations.shape[:2] + (4, 4))
    for k, bone in enumerate(rig.bones):
        basis = np.broadcast_to(np.eye(4), (len(rotations), 4, 4)).copy()
        basis[:, :3, :3] = rotations[:, k]
        if bone.keys_location:
            basis[:, :3, 3] = locations[:, k]
        poses[:, k] = (bone.carry if bone.driver == ARMATURE else poses[:, bone.driver] @ bone.carry) @ basis
    keyed = np.array([b.keys_location for b in rig.bones])
    return Retargeted(make_continuous(quat_from_matrix(rotations)), np.where(keyed[:, None], locations, 0.0), poses)


def _swaying(rig: TargetRig, frames: int, period: float, turn=0.0) -> Retargeted:
    """Every bone swaying about X and Z with `period` frames (and the first turning `turn` rad
    about Z over the clip), the first bone's location on a circle of the same period."""
    t = np.arange(frames)[:, None]
    phase = 2 * np.pi * t / period + np.arange(len(rig.bones))
    rotations = (axis_angle_matrix(np.array(AXES["Z"]), 0.3 * np.sin(phase) + turn * t / (frames - 1) * (np.arange(len(rig.bones)) == 0))
                 @ axis_angle_matrix(np.array(AXES["X"]), 0.4 * np.cos(phase)))
    locations = np.zeros((frames, len(rig.bones), 3))
    locations[:, 0] = 0.1 * np.column_stack([np.cos(phase[:, 0]), np.sin(phase[:, 0]), np.zeros(frames)])
    return _keys(rig, rotations, locations)


# --- Bezier handles ----------------------------------------------------------------------------------------------

def _bezier(left, right, frames, values, at):
    """Blender's curve at frames `at`: per segment the cubic Bezier (key, its right handle, the next
    key's left handle, the next key), its x solved for the parameter (x is linear in it here)."""
    out = []
    for x in at:
        i = min(np.searchsorted(frames, x, side="right") - 1, len(frames) - 2)
        p0, p3 = np.stack([np.full(values.shape[1], frames[i]), values[i]], -1), \
            np.stack([np.full(values.shape[1], frames[i + 1]), values[i + 1]], -1)
        p1, p2 = right[i], left[i + 1]
        u = (x - frames[i]) / (frames[i + 1] - frames[i])
        assert np.allclose((1 - u) ** 3 * p0[:, 0] + 3 * (1 - u) ** 2 * u * p1[:, 0] + 3 * (1 - u) * u ** 2 * p2[:, 0]
                           + u ** 3 * p3[:, 0], x)  # x(u) is linear: u solves it
        out.append((1 - u) ** 3 * p0[:, 1] + 3 * (1 - u) ** 2 * u * p1[:, 1] + 3 * (1 - u) * u ** 2 * p2[:, 1]
                   + u ** 3 * p3[:, 1])
    return np.array(out)


def test_the_handles_make_blenders_bezier_the_hermite():
    rng = np.random.default_rng(0)
    frames = np.array([0, 3, 4, 11, 20])
    curves = Curves(frames, rng.normal(size=(5, 4)), rng.normal(size=(5, 4)), rng.normal(size=(5, 3)),
                    rng.normal(size=(5, 3)))
    rotation, location = evaluate(curves, 21)
    for values, slopes, expected in ((curves.rotation, curves.rotation_slope, rotation),
                                     (curves.location, curves.location_slope, location)):
        left, right = handles(frames, values, slopes)
        assert left.shape == right.shape == values.shape + (2,)
        assert np.allclose(_bezier(left, right, frames, values, np.arange(21)), expected, rtol=0, atol=1e-12)
        # The outer handles reach a third of the neighbouring interval.
        assert np.allclose(left[0, :, 0], -1.0) and np.allclose(right[-1, :, 0], 23.0)
        assert np.allclose(expected[frames], values, rtol=0, atol=1e-15)


def test_a_single_key_gets_handles_a_third_of_a_frame_long():
    left, right = handles(np.array([5]), np.array([[2.0]]), np.array([[3.0]]))
    assert np.allclose(left, [[[5 - 1 / 3, 1.0]]]) and np.allclose(right, [[[5 + 1 / 3, 3.0]]])


# --- exactness ---------------------------------------------------------------------------------------------------

def test_a_tiny_tolerance_keys_every_frame_and_reproduces_the_keys():
    rig = _chain_rig()
    keys = _swaying(rig, 40, period=7.0)
    modes = ["QUATERNION"] * 3
    curves = reduce_keys(rig, keys, 1e-12, modes)
    for k, c in enumerate(curves):
        assert np.array_equal(c.frames, np.arange(40))
        rotation, location = evaluate(c, 40)
        assert np.allclose(matrix_from_quat(rotation), matrix_from_quat(keys.rotations[:, k]), rtol=0, atol=1e-9)
        assert (location is None) == (not rig.bones[k].keys_location)
    assert np.allclose(evaluate(curves[0], 40)[1], keys.locations[:, 0], rtol=0, atol=1e-12)
    assert joint_error(rig, keys, curves, modes).max() < 1e-9


@pytest.mark.parametrize("degree", [1, 3])
def test_a_line_or_a_cubic_takes_two_keys(degree):
    rig = _chain_rig(bones=2)
    t = np.linspace(-1.0, 1.0, 50)
    path = 0.2 * t + 0.3 * t ** degree - 0.25 * t ** 2 * (degree == 3)
    euler = np.stack([path, 0.5 * path, -path], axis=-1)          # every angle a polynomial in time
    rotations = np.stack([matrix_from_euler(euler, "XYZ"), matrix_from_euler(-euler, "XYZ")], axis=1)
    locations = np.zeros((50, 2, 3))
    locations[:, 0] = np.stack([path, -2 * path, 0.1 * t], axis=-1)
    keys = _keys(rig, rotations, locations)
    modes = ["XYZ", "XYZ"]
    curves = reduce_keys(rig, keys, 1e-6, modes)
    assert [list(c.frames) for c in curves] == [[0, 49], [0, 49]]
    assert joint_error(rig, keys, curves, modes).max() < 1e-6


# --- Euler angles ------------------------------------------------------------------------------------------------

def test_blenders_xyz_euler_turns_x_first():
    # mathutils.Euler((0.1, 0.2, 0.3), order).to_matrix(), printed by Blender 5.0.
    blender = {"XYZ": [[0.9363, -0.2751, 0.2184], [0.2896, 0.9564, -0.0370], [-0.1987, 0.0978, 0.9752]],
               "ZYX": [[0.9363, -0.2896, 0.1987], [0.3130, 0.9447, -0.0978], [-0.1593, 0.1538, 0.9752]]}
    for order, expected in blender.items():
        assert np.allclose(matrix_from_euler(np.array([0.1, 0.2, 0.3]), order), expected, rtol=0, atol=1e-4)


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_an_euler_order_composes_its_axes_first_to_last(order):
    rng = np.random.default_rng(1)
    e = rng.uniform(-np.pi, np.pi, (20, 3))
    turns = [axis_angle_matrix(np.array(AXES[a]), e[:, "XYZ".index(a)]) for a in order]
    assert np.allclose(matrix_from_euler(e, order), turns[2] @ turns[1] @ turns[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_euler_angles_round_trip(order):
    rng = np.random.default_rng(2)
    m = axis_angle_matrix(rng.normal(size=(200, 3)), rng.uniform(0, np.pi, 200))
    e = euler_from_matrix(m, order)
    assert np.allclose(matrix_from_euler(e, order), m, rtol=0, atol=1e-12)
    assert np.all(np.abs(e[:, "XYZ".index(order[1])]) <= np.pi / 2 + 1e-12)
    # In gimbal lock (middle angle +-90 degrees) too.
    locked = np.zeros((2, 3))
    locked[:, "XYZ".index(order[0])], locked[:, "XYZ".index(order[2])] = 0.7, -0.4
    locked[:, "XYZ".index(order[1])] = [np.pi / 2, -np.pi / 2]
    m = matrix_from_euler(locked, order)
    assert np.allclose(matrix_from_euler(euler_from_matrix(m, order), order), m, rtol=0, atol=1e-9)


@pytest.mark.parametrize("order", EULER_ORDERS)
def test_continuous_euler_has_no_jumps_over_full_turns(order):
    t = np.linspace(0.0, 1.0, 300)
    e = np.zeros((300, 3))
    e[:, "XYZ".index(order[0])] = 3 * np.pi * t             # one and a half turns
    e[:, "XYZ".index(order[1])] = 2.0 * np.sin(2 * np.pi * t)  # past +-90 degrees: the other solution
    e[:, "XYZ".index(order[2])] = -5 * np.pi * t
    m = matrix_from_euler(e, order)
    walked = continuous_euler(euler_from_matrix(m, order), order)
    assert np.allclose(matrix_from_euler(walked, order), m, rtol=0, atol=1e-12)
    assert np.abs(np.diff(walked, axis=0)).max() < 0.1
    assert np.abs(np.diff(euler_from_matrix(m, order), axis=0)).max() > 3  # what it took out


# --- a loop ------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("modes,turn", [(["QUATERNION"] * 3, 0.0), (["ZXY", "XYZ", "YZX"], 2 * np.pi)])
def test_a_loop_keeps_its_end_values_and_gets_equal_end_slopes(modes, turn):
    rig = _chain_rig()
    keys = _swaying(rig, 61, period=20.0, turn=turn)  # frame 60 repeats frame 0 (the first bone a full turn on)
    curves = reduce_keys(rig, keys, 0.002, modes, periodic=True)
    channels = key_reduction.rotation_channels(keys, modes)
    for c, samples in zip(curves, channels):
        assert c.frames[0] == 0 and c.frames[-1] == 60
        assert np.array_equal(c.rotation[[0, -1]], samples[[0, -1]])
        assert np.array_equal(c.rotation_slope[0], c.rotation_slope[-1])
    assert np.array_equal(curves[0].location[[0, -1]], keys.locations[[0, -1], 0])
    assert np.array_equal(curves[0].location_slope[0], curves[0].location_slope[-1])
    assert joint_error(rig, keys, curves, modes).max() <= 2 * 0.002  # each bone's own keys within 2 mm
    if turn:
        assert np.isclose(channels[0][-1, 2] - channels[0][0, 2], turn)  # the full turn is in the curve


# --- a trotting wolf ---------------------------------------------------------------------------------------------

def _wolf_rig() -> TargetRig:
    """The built-in wolf (`rig.build_armature`): a ground-level root bone facing -Y, then the 27 MANN
    bones in the standing pose, each along its head to tail as Blender's bones point, carried as a
    plain armature carries them; the root and the hips key their location."""
    heads, _ = source_rest()
    tails = np.empty_like(heads)
    for j, name in enumerate(skeleton.BONE_NAMES):
        child = skeleton.PRIMARY_CHILD[j]
        if child is not None:
            tails[j] = heads[child]
        elif name == "Hips":
            tails[j] = heads[skeleton.BONE_INDEX["Tail"]] + [0.0, 0.0, 0.02]
        elif name == "Spine1":
            tails[j] = heads[skeleton.BONE_INDEX["Neck"]]
        else:  # an end site's short stub
            direction = heads[j] - heads[skeleton.PARENTS[j]]
            tails[j] = heads[j] + 0.04 * direction / np.linalg.norm(direction)

    def rest(head, tail, roll_toward):
        y = (tail - head) / np.linalg.norm(tail - head)
        z = roll_toward - roll_toward @ y * y
        z /= np.linalg.norm(z)
        return _matrix(np.column_stack([np.cross(y, z), y, z]), head)

    root = rest(np.zeros(3), np.array([0.0, -0.3, 0.0]), np.array(AXES["Z"]))
    bones, rests = [KeyedBone("root", ROOT_SOURCE, root, ARMATURE, root, True, 0.3)], []
    for j, name in enumerate(skeleton.BONE_NAMES):
        d = tails[j] - heads[j]
        rests.append(rest(heads[j], tails[j], np.array([0.0, -1.0, 0.0]) if abs(d[2]) > 0.7 * np.linalg.norm(d)
                          else np.array(AXES["Z"])))
        parent = int(skeleton.PARENTS[j])
        bones.append(KeyedBone(name, j, rests[j], 0 if parent < 0 else parent + 1,
                               np.linalg.inv(root if parent < 0 else rests[parent]) @ rests[j], name == "Hips",
                               float(np.linalg.norm(d))))
    return TargetRig(tuple(bones), (), 1.0)


@pytest.fixture(scope="module")
def trotting_wolf():
    """The shipped model trotting (about 3 m/s) along a gently curving path, 30 fps, retargeted
    onto the built-in wolf."""
    from blender_addon.core.model_files import BUNDLED_MODEL, open_model
    from blender_addon.core.rollout import synthesize
    from blender_addon.core.timeline import Timeline
    if not BUNDLED_MODEL.exists():
        pytest.skip("the bundled model is not in this checkout")
    engine, _ = open_model()
    n = 8
    points = np.column_stack([1.5 * np.sin(0.6 * np.arange(n)), -3.0 * np.arange(n), np.zeros(n)])
    motion, = synthesize(engine, [Timeline(points, time_interval=1.0)], fps=FPS)
    rig = _wolf_rig()
    keys = retarget(rig, motion.positions, matrix_from_quat(motion.rotations), motion.root_position,
                    matrix_from_quat(motion.root_rotation))
    return rig, keys


def _keys_per_second(curves, frames) -> float:
    """Keys per second per F-curve, on average over the F-curves (each bone's rotation and location
    channels are F-curves with its key frames)."""
    channels = [c.rotation.shape[1] + (0 if c.location is None else 3) for c in curves]
    keys = sum(len(c.frames) * n for c, n in zip(curves, channels))
    return keys / sum(channels) / ((frames - 1) / FPS)


@pytest.mark.parametrize("modes", ["QUATERNION", "XYZ", "mixed"])
def test_a_trot_reduced_at_5_mm_stays_within_1_cm(trotting_wolf, modes):
    rig, keys = trotting_wolf
    label = modes
    modes = ([modes] * len(rig.bones) if modes != "mixed"
             else [EULER_ORDERS[k % 6] if k % 7 else "QUATERNION" for k in range(len(rig.bones))])
    start = time.perf_counter()
    curves = reduce_keys(rig, keys, 0.005, modes)
    seconds = time.perf_counter() - start
    error = joint_error(rig, keys, curves, modes)
    frames = len(keys.rotations)
    rate = _keys_per_second(curves, frames)
    print(f"\n{label}: {frames} frames, {rate:.1f} keys/s per F-curve (full bake {FPS}), "
          f"worst joint {1000 * error.max():.2f} mm, mean {1000 * error.mean():.2f} mm, reduced in {seconds:.2f} s")
    assert error.max() <= 0.010  # each bone's own keys within 5 mm; along a chain within twice that
    assert rate < 8.0  # measured 7.7 to 7.8 (7.6 with float32 weights, 7.3 to 7.5 with the earlier 4-bit ones)


def test_a_trot_reduced_at_5_mm_takes_at_most_8_keys_per_second(trotting_wolf):
    rig, keys = trotting_wolf
    modes = ["QUATERNION"] * len(rig.bones)
    curves = reduce_keys(rig, keys, 0.005, modes)
    assert _keys_per_second(curves, len(keys.rotations)) <= 8
    assert joint_error(rig, keys, curves, modes).max() <= 0.010
