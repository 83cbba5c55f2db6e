"""The 27-joint MANN dog skeleton, in the network frame (Y up, metres; see `axes`).

Names, parents and rest offsets were read once from the headers of the MANN dog
BVH files (all 42 share them; centimetres converted to metres) and are kept
here as data, so nothing at run time needs the mocap. End sites are joints
named parent + "Site". In the BVH rest pose (all rotations zero) every bone
points along its parent's +X, which is not a standing dog; `STANDING_EULER_ZXY`
is a standing pose: the mean root-relative rotation of each joint over the
standing frames of one clip, rounded to 0.1 degree.

Joint frames are the BVH's: a joint's world rotation maps its local offsets to
world directions; the rest pose has every rotation = identity.
"""
from __future__ import annotations

import numpy as np

from .rotations import euler_zxy_matrix, swing_matrix

# (name, parent index, offset from the parent in the parent's frame, metres)
_JOINTS = (
    ("Hips", -1, (0.0, 0.0, 0.0)),
    ("Spine", 0, (0.0, 0.0, 0.0)),
    ("Spine1", 1, (0.19, 0.0, 0.0)),
    ("Neck", 2, (0.225, 0.006, 0.0)),
    ("Head", 3, (0.14, 0.000308777, 0.0)),
    ("HeadSite", 4, (0.17, 0.0, 0.0)),
    ("LeftShoulder", 2, (0.198, 0.037, 0.043)),
    ("LeftArm", 6, (0.08, 0.0, 0.0)),
    ("LeftForeArm", 7, (0.152, 0.0, 0.0)),
    ("LeftHand", 8, (0.178, 0.0, 0.0)),
    ("LeftHandSite", 9, (0.072, 0.0, 0.0)),
    ("RightShoulder", 2, (0.198, 0.037, -0.043)),
    ("RightArm", 11, (0.08, 0.0, 0.00151654)),
    ("RightForeArm", 12, (0.152, 0.0, 0.0)),
    ("RightHand", 13, (0.178, 0.0, 0.0)),
    ("RightHandSite", 14, (0.072, 0.0, 0.0)),
    ("LeftUpLeg", 0, (0.0598425, -0.07666, 0.0478879)),
    ("LeftLeg", 16, (0.16, 0.0, 0.0)),
    ("LeftFoot", 17, (0.18, 0.0, 0.0)),
    ("LeftFootSite", 18, (0.0, -0.108, 0.0)),
    ("RightUpLeg", 0, (0.0598425, -0.0766598, -0.0478879)),
    ("RightLeg", 20, (0.16, 0.0, 0.0)),
    ("RightFoot", 21, (0.18, 0.0, 0.0)),
    ("RightFootSite", 22, (0.0, -0.108, 0.0)),
    ("Tail", 0, (0.0683696, -0.00722574, 0.0)),
    ("Tail1", 24, (0.12, 0.0, 0.0)),
    ("Tail1Site", 25, (0.12, 0.0, 0.0)),
)

BONE_NAMES = tuple(j[0] for j in _JOINTS)
BONE_INDEX = {name: i for i, name in enumerate(BONE_NAMES)}
PARENTS = np.array([j[1] for j in _JOINTS], dtype=np.int64)
OFFSETS = np.array([j[2] for j in _JOINTS], dtype=np.float64)
NUM_BONES = len(BONE_NAMES)
ROOT = 0

# The four paw end sites, in the order of the network's contact outputs.
CONTACT_SITES = ("LeftHandSite", "RightHandSite", "LeftFootSite", "RightFootSite")
CONTACT_INDICES = np.array([BONE_INDEX[s] for s in CONTACT_SITES])
PAWS = ("LeftHand", "RightHand", "LeftFoot", "RightFoot")
END_SITES = tuple(n for n in BONE_NAMES if n.endswith("Site"))


def _mirror_partner(name: str) -> str:
    for a, b in (("Left", "Right"), ("Right", "Left")):
        if name.startswith(a):
            return b + name[len(a):]
    return name


# Left/right pairs: MIRROR_INDEX[j] is the joint that j becomes in the mirror image.
MIRROR_INDEX = np.array([BONE_INDEX[_mirror_partner(n)] for n in BONE_NAMES])
MIRROR_PAIRS = tuple((i, int(j)) for i, j in enumerate(MIRROR_INDEX) if i < j)

# A child that defines each joint's bone direction (None: several children or an end site).
CHILDREN = tuple(tuple(int(c) for c in np.flatnonzero(PARENTS == j)) for j in range(NUM_BONES))
PRIMARY_CHILD = tuple(c[0] if len(c) == 1 and np.linalg.norm(OFFSETS[c[0]]) > 0 else None for c in CHILDREN)
_PARENT_OR_ROOT = np.maximum(PARENTS, 0)


def _chains() -> np.ndarray:
    """(27, 27) 1 at [j, i] where joint i is j or one of its ancestors below the hips: a joint is
    the hips plus the (world-turned) offsets of the bones along its chain."""
    chains = np.zeros((NUM_BONES, NUM_BONES))
    for joint in range(NUM_BONES):
        link = joint
        while PARENTS[link] >= 0:
            chains[joint, link] = 1.0
            link = PARENTS[link]
    return chains


_CHAINS = _chains()
_SWUNG = [j for j, child in enumerate(PRIMARY_CHILD) if child is not None]  # the joints `conform` swings
_SWUNG_CHILD = [PRIMARY_CHILD[j] for j in _SWUNG]

# Standing pose (local rotations, BVH ZXY Euler degrees) with the root at the
# origin facing +Z; the hips' value is relative to that root.
STANDING_EULER_ZXY = {
    "Hips": (0.3, -1.1, 95.5),
    "Spine": (-169.8, -0.1, -2.2),
    "Spine1": (-12.3, -1.3, 4.2),
    "Neck": (-16.7, -3.6, 6.9),
    "Head": (-106.0, 82.1, 125.6),
    "LeftShoulder": (-109.0, -33.7, -140.3),
    "LeftArm": (136.5, -40.8, -124.4),
    "LeftForeArm": (-49.2, 13.4, -4.1),
    "LeftHand": (-12.6, 2.9, -16.4),
    "RightShoulder": (76.2, -28.6, 44.3),
    "RightArm": (35.7, -45.5, -51.3),
    "RightForeArm": (-56.7, -19.5, 6.0),
    "RightHand": (-9.7, 0.0, 4.4),
    "LeftUpLeg": (-126.5, -5.8, -12.1),
    "LeftLeg": (73.6, 9.3, 6.7),
    "LeftFoot": (49.0, -3.3, -5.8),
    "RightUpLeg": (-122.9, 1.9, -0.9),
    "RightLeg": (77.0, 1.7, -3.1),
    "RightFoot": (50.9, -0.1, -2.5),
    "Tail": (-53.7, 58.3, -8.0),
    "Tail1": (-6.2, -52.6, -3.7),
}
STANDING_HIPS_HEIGHT = 0.47  # metres, median over the standing frames


def forward_kinematics(root_position: np.ndarray, local_rotations: np.ndarray,
                       offsets: np.ndarray = OFFSETS) -> tuple[np.ndarray, np.ndarray]:
    """World positions (..., 27, 3) and rotations (..., 27, 3, 3) from the hips' world
    position (..., 3) and every joint's rotation relative to its parent (..., 27, 3, 3).
    `offsets` are the skeleton's by default; per-frame offsets (..., 27, 3) also work."""
    local_rotations = np.asarray(local_rotations, dtype=np.float64)
    rotations = np.empty_like(local_rotations)
    positions = np.empty(local_rotations.shape[:-2] + (3,))
    for j, p in enumerate(PARENTS):
        if p < 0:
            rotations[..., j, :, :] = local_rotations[..., j, :, :]
            positions[..., j, :] = root_position
        else:
            rotations[..., j, :, :] = rotations[..., p, :, :] @ local_rotations[..., j, :, :]
            positions[..., j, :] = positions[..., p, :] + np.einsum("...ab,...b->...a", rotations[..., p, :, :],
                                                                      offsets[..., j, :])
    return positions, rotations


def rigid_pose(hips: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`forward_kinematics(hips, local_from_world(rotations))` from the hips' world position
    (..., 3) and every joint's world rotation (..., 27, 3, 3): the skeleton's joint positions
    (..., 27, 3) posed by those rotations, and the rotations (which forward kinematics would only
    give back). Each bone turned into the world at once, the joints are sums along their chains."""
    rotations = np.asarray(rotations, dtype=np.float64)
    bones = (rotations[..., _PARENT_OR_ROOT, :, :] @ OFFSETS[:, :, None])[..., 0]
    return np.asarray(hips, dtype=np.float64)[..., None, :] + _CHAINS @ bones, rotations


def local_from_world(rotations: np.ndarray) -> np.ndarray:
    """Each joint's rotation relative to its parent; the hips keep their world rotation."""
    parent_rot = rotations[..., _PARENT_OR_ROOT, :, :]
    local = np.swapaxes(parent_rot, -1, -2) @ rotations
    local[..., ROOT, :, :] = rotations[..., ROOT, :, :]
    return local


def standing_pose() -> tuple[np.ndarray, np.ndarray]:
    """World positions (27, 3) and rotations (27, 3, 3) of the standing dog, root at the origin facing +Z."""
    euler = np.zeros((NUM_BONES, 3))
    for name, angles in STANDING_EULER_ZXY.items():
        euler[BONE_INDEX[name]] = angles
    return forward_kinematics(np.array([0.0, STANDING_HIPS_HEIGHT, 0.0]), euler_zxy_matrix(euler))


def bone_lengths() -> np.ndarray:
    """Distance of every joint from its parent (the hips: 0)."""
    return np.linalg.norm(OFFSETS, axis=-1)


# Mirroring across the root's sagittal plane (x -> -x in the root frame). The
# joint frames' left axis is local +Z, so a world reflection of x paired with a
# local reflection of z keeps every rotation proper.
_MIRROR_WORLD = np.diag([-1.0, 1.0, 1.0])
_MIRROR_LOCAL = np.diag([1.0, 1.0, -1.0])


def mirror_pose(positions: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The left/right mirror image of a pose given in a root frame (x is the lateral axis)."""
    mirrored_pos = positions[..., MIRROR_INDEX, :] @ _MIRROR_WORLD
    mirrored_rot = _MIRROR_WORLD @ rotations[..., MIRROR_INDEX, :, :] @ _MIRROR_LOCAL
    return mirrored_pos, mirrored_rot


def conform(positions: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fit a predicted pose to the rigid skeleton.

    The network predicts every joint's world position and rotation separately, so
    bone lengths drift and rotations disagree slightly with positions. Each joint
    with a single child is swung (smallest rotation) so its bone points at the
    predicted child, then forward kinematics from the predicted hips rebuilds
    positions with the true bone lengths. The result is exactly reproducible by
    any rig with these offsets, which is what a keyframed bake needs.
    """
    rotations = np.array(rotations, dtype=np.float64)
    # Each joint is swung on its own (by its own rotation and the predicted positions): all at once.
    swung = rotations[..., _SWUNG, :, :]
    bone_now = (swung @ OFFSETS[_SWUNG_CHILD][..., None])[..., 0]
    bone_target = positions[..., _SWUNG_CHILD, :] - positions[..., _SWUNG, :]
    rotations[..., _SWUNG, :, :] = swing_matrix(bone_now, bone_target) @ swung
    return rigid_pose(positions[..., ROOT, :], rotations)
