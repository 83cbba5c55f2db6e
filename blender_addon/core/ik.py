"""Inverse kinematics on the dog skeleton, batched over frames (numpy only).

Every function takes a pose as world positions (..., 27, 3) and world rotations
(..., 27, 3, 3) that agree with forward kinematics, any number of leading frame
dimensions, and returns a new pose of the same kind. Joints move only by
rotating their subtree rigidly about themselves, so bone lengths never change
and the result stays FK-consistent with whatever offsets the input has.

- `solve_leg`: analytic two-bone IK (law of cosines) for a leg chain
  [*leading bones, upper, lower, paw, paw end site]. The bend plane (knee or
  elbow direction) is carried over from the input pose (or a bend direction is
  given); the paw takes a given world rotation (by default it keeps its own,
  which is what a planted paw needs); leading bones (the shoulder blade) first
  turn part of the way toward the target, further when the pair alone would
  fall short. Targets out of reach are clamped smoothly, never NaN.
- `solve_pose`: move/rotate the hips rigidly, then put chosen paws on targets
  (or keep them where they were); `lower_hips` is the common case.
- `reach`: damped least squares so an end site (HeadSite) reaches a target,
  over a joint list (Spine, Spine1, Neck, Head) with per-joint shares;
  `look_at` turns the head to a direction.
- `rotate_joint` / `blend`: rigid subtree rotation, and the weighted slerp of a
  pose toward another for ramps (weight 0 returns the input exactly).
"""
from __future__ import annotations

import numpy as np

from .rotations import axis_angle_matrix, matrix_from_quat, normalize, quat_from_matrix, slerp
from .skeleton import BONE_INDEX, CONTACT_SITES, NUM_BONES, PARENTS, ROOT, forward_kinematics, local_from_world

_EPS = 1e-9
_TINY = 1e-300  # divides safely; axes of zero turns come out zero, hence identity rotations


def _chain(*names: str) -> tuple[int, ...]:
    return tuple(BONE_INDEX[n] for n in names)


# Leg chains by paw end site: [leading bones..., upper, lower, paw, site].
LEG_CHAINS = {
    "LeftHandSite": _chain("LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftHandSite"),
    "RightHandSite": _chain("RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightHandSite"),
    "LeftFootSite": _chain("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftFootSite"),
    "RightFootSite": _chain("RightUpLeg", "RightLeg", "RightFoot", "RightFootSite"),
}
# How far the shoulder blade turns toward a front paw's target before the two-bone
# solve: a dog's scapula swings with the leg, and sharing the motion keeps the elbow
# from folding alone when the chest drops.
LEAD_FRACTION = 0.35
HEAD_CHAIN = _chain("Spine", "Spine1", "Neck", "Head")
HEAD_SITE = BONE_INDEX["HeadSite"]
# Share of the head reach each head-chain joint turns: the spine bends least, the head most.
HEAD_SHARES = (0.15, 0.3, 0.7, 1.0)


def _subtree(j: int) -> np.ndarray:
    """A joint and its descendants, in hierarchy order."""
    members = [j]
    for k in range(j + 1, NUM_BONES):  # parents precede children in BONE_NAMES
        if PARENTS[k] in members:
            members.append(k)
    return np.array(members)


SUBTREES = tuple(_subtree(j) for j in range(NUM_BONES))  # each joint with its descendants


def _index(joint) -> int:
    return BONE_INDEX[joint] if isinstance(joint, str) else int(joint)


def _frames_of(positions: np.ndarray) -> tuple[int, ...]:
    return positions.shape[:-2]


def _broadcast(value, shape: tuple[int, ...], tail: tuple[int, ...] = ()) -> np.ndarray:
    return np.broadcast_to(np.asarray(value, dtype=np.float64), shape + tail)


def _matvec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return (m @ v[..., None])[..., 0]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1, keepdims=True)


def swing(a: np.ndarray, b: np.ndarray, fraction=1.0) -> np.ndarray:
    """The rotation turning direction `a` toward `b` along the shortest arc, by `fraction` of the angle."""
    a, b = normalize(a), normalize(b)
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.sum(a * b, axis=-1)
    helper = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    antiparallel = ((sin < _EPS) & (cos < 0))[..., None]  # then any perpendicular axis will do
    axis = np.where(antiparallel, np.cross(a, helper), axis / np.maximum(sin, _TINY)[..., None])
    return axis_angle_matrix(axis, np.arctan2(sin, cos) * np.asarray(fraction, dtype=np.float64))


def rotation_from_vector(vector: np.ndarray) -> np.ndarray:
    """The rotation by |vector| radians about `vector` (exactly the identity for 0)."""
    angle = np.linalg.norm(vector, axis=-1)
    # Dividing here (not in rotations.normalize, which swaps tiny axes for +Z) keeps a
    # tiny turn about its own axis instead of a tiny turn about a stray one.
    return axis_angle_matrix(vector / np.maximum(angle, _TINY)[..., None], angle)


def rotate_joint(positions: np.ndarray, rotations: np.ndarray, joint, rotation: np.ndarray,
                 pivot: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Turn a joint and its whole subtree rigidly by the world rotation (..., 3, 3) about
    the joint (or about `pivot`, which moves the joint itself too)."""
    positions, rotations = positions.copy(), rotations.copy()
    _rotate_joint_in_place(positions, rotations, joint, rotation, pivot)
    return positions, rotations


def _rotate_joint_in_place(positions: np.ndarray, rotations: np.ndarray, joint, rotation: np.ndarray,
                           pivot: np.ndarray | None = None) -> None:
    """`rotate_joint` on the arrays given (a chain of turns copies the pose once, not per turn)."""
    j = _index(joint)
    sub = SUBTREES[j]
    origin = (positions[..., j, :] if pivot is None else np.asarray(pivot, dtype=np.float64))[..., None, :]
    rotation = np.asarray(rotation, dtype=np.float64)[..., None, :, :]
    positions[..., sub, :] = origin + _matvec(rotation, positions[..., sub, :] - origin)
    rotations[..., sub, :, :] = rotation @ rotations[..., sub, :, :]


def translate(positions: np.ndarray, rotations: np.ndarray, offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The whole pose moved by a world offset (..., 3)."""
    return positions + np.asarray(offset, dtype=np.float64)[..., None, :], rotations.copy()


def bone_offsets(positions: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """Each joint's offset in its parent's frame, as the pose itself has it (the root: 0)."""
    parent = np.maximum(PARENTS, 0)
    offsets = _matvec(np.swapaxes(rotations[..., parent, :, :], -1, -2), positions - positions[..., parent, :])
    offsets[..., ROOT, :] = 0.0
    return offsets


def blend(positions: np.ndarray, rotations: np.ndarray, target_positions: np.ndarray,
          target_rotations: np.ndarray, weight) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, the pose `weight` of the way from the first to the second: local
    rotations slerp, the root position lerps. Weight 0 gives the first pose exactly,
    weight 1 the second exactly (no rotation round trip)."""
    weight = _broadcast(weight, _frames_of(positions))
    if np.all(weight == 1):  # the common case: the solution as it is, without the slerp round trip
        return target_positions, target_rotations
    if np.all(weight == 0):
        return positions, rotations
    q0 = quat_from_matrix(local_from_world(rotations))
    q1 = quat_from_matrix(local_from_world(target_rotations))
    local = matrix_from_quat(slerp(q0, q1, weight[..., None]))
    root = positions[..., ROOT, :] + weight[..., None] * (target_positions[..., ROOT, :] - positions[..., ROOT, :])
    mixed_pos, mixed_rot = forward_kinematics(root, local, bone_offsets(positions, rotations))
    w_pos, w_rot = weight[..., None, None], weight[..., None, None, None]
    mixed_pos = np.where(w_pos == 0, positions, np.where(w_pos == 1, target_positions, mixed_pos))
    mixed_rot = np.where(w_rot == 0, rotations, np.where(w_rot == 1, target_rotations, mixed_rot))
    return mixed_pos, mixed_rot


def _soft_clamp(d: np.ndarray, low: np.ndarray, high: np.ndarray, softness: float) -> np.ndarray:
    """Clamp to [low, high]; within `softness` * high of either bound the value eases
    into it (tanh, C1) so a leg approaching full stretch does not snap straight."""
    band = np.maximum(softness * high, _EPS)
    top, bottom = high - band, low + band
    d = np.where(d > top, top + band * np.tanh((d - top) / band), d)
    d = np.where(d < bottom, bottom - band * np.tanh((bottom - d) / band), d)
    return np.clip(d, low, high)


def _frame(direction: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The orthonormal frame [direction, normal, direction x normal] as columns."""
    x = normalize(direction)
    y = normalize(normal - _dot(normal, x) * x)
    return np.stack([x, y, np.cross(x, y)], axis=-1)


def two_bone(root: np.ndarray, middle: np.ndarray, end: np.ndarray, target: np.ndarray,
             hinge: np.ndarray, softness: float = 0.01,
             bend_toward: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World rotations (..., 3, 3) to apply to the upper and lower bone so `end` reaches
    `target` (clamped to the reach), keeping the bend plane; and the reached point.

    The bend-plane normal is that of the input pose, carried along by the swing of
    the root->end line onto the root->target line, so the knee keeps its direction
    relative to the leg. A straight input leg has no plane: `hinge` (an axis near
    the knee's bend axis) stands in. `bend_toward` (a world direction), where given,
    chooses the side of the root->target line the knee goes to instead.
    """
    upper, lower, reach = middle - root, end - middle, end - root
    l1 = np.linalg.norm(upper, axis=-1, keepdims=True)
    l2 = np.linalg.norm(lower, axis=-1, keepdims=True)
    normal = np.cross(upper, lower)
    straight = np.linalg.norm(normal, axis=-1, keepdims=True) < 1e-6 * l1 * l2
    normal = normalize(np.where(straight, np.cross(np.cross(reach, hinge), reach), normal))
    to_target = target - root
    distance = np.linalg.norm(to_target, axis=-1, keepdims=True)
    direction = np.where(distance > _EPS, to_target / np.maximum(distance, _EPS), normalize(reach))
    new_normal = _matvec(swing(reach, direction), normal)
    if bend_toward is not None:
        side = bend_toward - _dot(bend_toward, direction) * direction
        usable = np.linalg.norm(side, axis=-1, keepdims=True) > 1e-6
        new_normal = np.where(usable, normalize(np.cross(side, direction)), new_normal)
    distance = np.maximum(_soft_clamp(distance, np.abs(l1 - l2), l1 + l2, softness), _EPS)
    cos_root = np.clip((l1 ** 2 + distance ** 2 - l2 ** 2) / (2 * l1 * distance), -1.0, 1.0)
    sin_root = np.sqrt(1.0 - cos_root ** 2)
    # With normal = upper x lower the knee lies on the direction x normal side of the root->end line.
    new_middle = root + l1 * (cos_root * direction + sin_root * np.cross(direction, new_normal))
    new_end = root + distance * direction
    upper_turn = _frame(new_middle - root, new_normal) @ np.swapaxes(_frame(upper, normal), -1, -2)
    lower_turn = _frame(new_end - new_middle, new_normal) @ np.swapaxes(_frame(lower, normal), -1, -2)
    return upper_turn, lower_turn, new_end


def bend_direction(positions: np.ndarray, chain) -> np.ndarray:
    """The unit direction (..., 3) the knee/elbow of a leg chain points to, away from
    the line through the upper bone's root and the paw joint."""
    chain = LEG_CHAINS[chain] if isinstance(chain, str) else tuple(_index(j) for j in chain)
    root, middle, end = (positions[..., j, :] for j in chain[-4:-1])
    axis = normalize(end - root)
    knee = middle - root
    return normalize(knee - _dot(knee, axis) * axis)


def _lead_fraction(pivot, upper, paw, paw_target, fraction, reach_limit, steps: int = 12):
    """How far a leading bone (the shoulder blade) turns toward the target: `fraction`
    of the way, or further (up to all of it) where the two-bone pair would otherwise
    fall short, so the blade lends its length before the leg overstretches."""
    def short_of_reach(f):
        moved = pivot + _matvec(swing(paw - pivot, paw_target - pivot, f), upper - pivot)
        return np.linalg.norm(paw_target - moved, axis=-1) - reach_limit
    low = np.broadcast_to(np.asarray(fraction, dtype=np.float64), reach_limit.shape).copy()
    needs_more = short_of_reach(low) > 0
    if not np.any(needs_more):
        return low
    # Bisection per frame for the least turn that brings the target within reach.
    lo, hi = low.copy(), np.ones_like(low)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        over = short_of_reach(mid) > 0
        lo, hi = np.where(over, mid, lo), np.where(over, hi, mid)
    return np.where(needs_more, hi, low)


def solve_leg(positions: np.ndarray, rotations: np.ndarray, chain, target: np.ndarray,
              paw_rotation: np.ndarray | None = None, lead_fraction: float | None = None,
              weight=1.0, softness: float = 0.01, bend_toward: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Put a leg chain's end site on `target` (..., 3).

    `chain`: a paw end site name (see LEG_CHAINS) or joint indices/names
    [*leading, upper, lower, paw, site]. `paw_rotation` (..., 3, 3): the paw's world
    rotation in the result (default: its current one). `lead_fraction`: the share
    of the swing toward the target that each leading bone takes first (default
    LEAD_FRACTION), more where the two-bone pair would fall short of the target.
    `bend_toward` (..., 3): the world direction the knee/elbow should point
    (default: keep the input's bend plane). `softness`: the share of the reach over
    which out-of-reach targets ease in. `weight` (...,) blends the result with the
    input pose.
    """
    chain = LEG_CHAINS[chain] if isinstance(chain, str) else tuple(_index(j) for j in chain)
    *leading, upper, lower, paw, site = chain
    lead_fraction = LEAD_FRACTION if lead_fraction is None else lead_fraction
    target = np.asarray(target, dtype=np.float64)
    paw_rotation = rotations[..., paw, :, :] if paw_rotation is None else np.asarray(paw_rotation, dtype=np.float64)
    # The site hangs off the paw rigidly, so the paw joint's own target follows from the paw rotation.
    site_in_paw = _matvec(np.swapaxes(rotations[..., paw, :, :], -1, -2),
                          positions[..., site, :] - positions[..., paw, :])
    paw_target = target - _matvec(paw_rotation, site_in_paw)

    pos, rot = positions.copy(), rotations.copy()
    reach_limit = (1.0 - 2 * softness) * (np.linalg.norm(pos[..., lower, :] - pos[..., upper, :], axis=-1)
                                          + np.linalg.norm(pos[..., paw, :] - pos[..., lower, :], axis=-1))
    for j in leading:
        fraction = _lead_fraction(pos[..., j, :], pos[..., upper, :], pos[..., paw, :], paw_target,
                                  lead_fraction, reach_limit)
        turn = swing(pos[..., paw, :] - pos[..., j, :], paw_target - pos[..., j, :], fraction)
        _rotate_joint_in_place(pos, rot, j, turn)
    hinge = rot[..., lower, :, 2]  # the knee/elbow's local Z is close to its bend axis in the dog rig
    upper_turn, lower_turn, _ = two_bone(pos[..., upper, :], pos[..., lower, :], pos[..., paw, :],
                                         paw_target, hinge, softness, bend_toward)
    _rotate_joint_in_place(pos, rot, upper, upper_turn)
    _rotate_joint_in_place(pos, rot, lower, lower_turn @ np.swapaxes(upper_turn, -1, -2))
    _rotate_joint_in_place(pos, rot, paw, paw_rotation @ np.swapaxes(rot[..., paw, :, :], -1, -2))
    return blend(positions, rotations, pos, rot, weight)


def solve_pose(positions: np.ndarray, rotations: np.ndarray, hips_offset: np.ndarray | None = None,
               hips_rotation: np.ndarray | None = None, leg_targets: dict | None = None, weights=1.0,
               paw_rotations: dict | None = None, softness: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Move the hips (and with them the whole body) by a world offset (..., 3) and a
    world rotation (..., 3, 3) about the hips joint, then solve the legs named in
    `leg_targets` (paw end site -> target (..., 3), or None to keep the paw where it
    was in the input). Paws keep their input world rotation unless `paw_rotations`
    (site -> (..., 3, 3)) says otherwise; legs not named ride along with the body.
    `weights` (...,) blend the result with the input pose."""
    leg_targets, paw_rotations = leg_targets or {}, paw_rotations or {}
    pos, rot = positions, rotations
    if hips_rotation is not None:
        pos, rot = rotate_joint(pos, rot, ROOT, hips_rotation)
    if hips_offset is not None:
        pos, rot = translate(pos, rot, _broadcast(hips_offset, _frames_of(positions), (3,)))
    for site, target in leg_targets.items():
        chain = LEG_CHAINS[site]
        target = positions[..., chain[-1], :] if target is None else target
        paw = paw_rotations.get(site, rotations[..., chain[-2], :, :])
        pos, rot = solve_leg(pos, rot, chain, target, paw_rotation=paw, softness=softness)
    return blend(positions, rotations, pos, rot, weights)


def lower_hips(positions: np.ndarray, rotations: np.ndarray, delta, planted=CONTACT_SITES,
               weights=1.0) -> tuple[np.ndarray, np.ndarray]:
    """The body lowered by `delta` metres (scalar or per frame) with the `planted` paws kept in place."""
    drop = _broadcast(delta, _frames_of(positions))[..., None] * np.array([0.0, -1.0, 0.0])
    return solve_pose(positions, rotations, hips_offset=drop, leg_targets={s: None for s in planted}, weights=weights)


def reach(positions: np.ndarray, rotations: np.ndarray, target: np.ndarray, joints=HEAD_CHAIN, end=HEAD_SITE,
          shares=HEAD_SHARES, axis: np.ndarray | None = None, off_axis=1.0, iterations: int = 12, weight=1.0,
          damping: float = 0.02, max_step: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Turn `joints` (root first; their subtrees follow) so the `end` site reaches
    `target` (..., 3), by damped least squares on the joints' world rotation vectors.

    Each iteration solves for the smallest weighted turn of all joints together that
    moves the end toward the target (weights `shares`: a joint with twice the share
    turns twice as much), so the bend spreads along the chain in fixed proportions
    and converges in a few iterations (CCD crawls when the chain must fold in).
    `axis` (..., 3), or one per joint (..., n, 3), where given, is the preferred hinge
    (e.g. the lateral axis for a nod): turns about other axes are weighted by
    `off_axis` (scalar or per joint; 0 = that joint turns only about `axis`).
    `damping` (m) keeps near-straight chains stable; steps are capped at `max_step`
    (m); out-of-reach targets end with the chain stretched toward them. Returns the
    pose blended with the input by `weight`.
    """
    joints = tuple(_index(j) for j in joints)
    end = _index(end)
    target = np.asarray(target, dtype=np.float64)
    frames = _frames_of(positions)
    share = np.asarray(shares[:len(joints)], dtype=np.float64)
    if axis is None:
        metric = share[:, None, None] * np.eye(3)                                  # (n, 3, 3)
    else:
        axis = np.asarray(axis, dtype=np.float64)
        per_joint = axis.ndim == len(frames) + 2  # (..., n, 3)
        hinge = normalize(axis if per_joint else _broadcast(axis, frames, (3,))[..., None, :])
        along = hinge[..., :, None] * hinge[..., None, :]                          # (..., 1, 3, 3)
        off = np.broadcast_to(np.asarray(off_axis, dtype=np.float64), share.shape)
        metric = share[:, None, None] * (along + off[:, None, None] * (np.eye(3) - along))  # (..., n, 3, 3)
    pos, rot = positions, rotations
    for _ in range(iterations):
        error = target - pos[..., end, :]
        size = np.linalg.norm(error, axis=-1, keepdims=True)
        error = error * np.minimum(1.0, max_step / np.maximum(size, _EPS))
        # d(end) = sum_j w_j x (end - p_j) = sum_j J_j w_j with J_j = -[end - p_j]x
        jacobian = -_cross_matrix(pos[..., end, None, :] - pos[..., joints, :])   # (..., n, 3, 3)
        jw = jacobian @ metric
        system = np.sum(jw @ np.swapaxes(jacobian, -1, -2), axis=-3) + damping ** 2 * np.eye(3)
        multiplier = np.linalg.solve(system, error[..., None])[..., None, :, :]     # (..., 1, 3, 1)
        turns = (np.swapaxes(jw, -1, -2) @ multiplier)[..., 0]                      # (..., n, 3)
        for k, j in enumerate(joints):
            pos, rot = rotate_joint(pos, rot, j, rotation_from_vector(turns[..., k, :]))
    return blend(positions, rotations, pos, rot, weight)


def _cross_matrix(v: np.ndarray) -> np.ndarray:
    """[v]x: the matrix with [v]x @ u = v x u."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack([np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)], -2)


def look_at(positions: np.ndarray, rotations: np.ndarray, direction: np.ndarray, joints=("Neck", "Head"),
            shares=(0.5, 1.0), end=HEAD_SITE, weight=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Turn the head so the last joint -> `end` line points along `direction` (..., 3),
    the earlier joints taking their share of the turn first."""
    joints = tuple(_index(j) for j in joints)
    end = _index(end)
    pos, rot = positions, rotations
    for j, share in zip(joints, shares):
        turn = swing(pos[..., end, :] - pos[..., joints[-1], :], direction, share)
        pos, rot = rotate_joint(pos, rot, j, turn)
    return blend(positions, rotations, pos, rot, weight)
