"""The built-in wolf's body: one closed surface, weighted to the deforming bones only, that
folds into a sit and a lie without tearing or stretching its faces, shaped like a wolf (head and
snout ahead, ears up, tail behind)."""
from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

import numpy as np  # noqa: E402
from mathutils import Quaternion, Vector  # noqa: E402

from blender_addon.core import skeleton  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")

# The longest an edge of the body may grow, relative to its rest length, in the poses below.
# Measured: at most 2.1 in both, round the hips and the tail's root. Baked motions with the
# bundled model bend the tail further: there the worst of the 9,000 edges reaches 3.0 (walk) to
# 6.0 (sit), a few short edges under the tail's root; 99.9% of them stay under 2.2 (walk) to 3.9.
MAX_EDGE_STRETCH = 3.0

# Joint pitches (degrees about the wolf's side axis, +X; positive turns a bone pointing forward
# downward), each relative to its parent, that fold the standing wolf into a sit (front up, hind
# legs folded under it, front legs upright) and a lie (hind legs folded, front legs forward). The
# root stays where it is, so the folded legs hang in the air: what is tested is the joints' bend.
FOLDED_HIND_LEGS = {"LeftUpLeg": -70.0, "RightUpLeg": -70.0, "LeftLeg": 120.0, "RightLeg": 120.0,
                    "LeftFoot": -60.0, "RightFoot": -60.0}
SIT_PITCH = {**FOLDED_HIND_LEGS, "Spine": -35.0, "LeftArm": 35.0, "RightArm": 35.0, "Neck": 20.0}
LIE_PITCH = {**FOLDED_HIND_LEGS, "LeftForeArm": -70.0, "RightForeArm": -70.0, "LeftHand": -20.0,
             "RightHand": -20.0, "Neck": 15.0}


def _wolf_and_body():
    assert bpy.ops.mann.add_wolf() == {"FINISHED"}
    wolf = bpy.context.active_object
    body = next(o for o in wolf.children if o.type == "MESH")
    return wolf, body


def _rest_vertices(body) -> np.ndarray:
    co = np.empty(len(body.data.vertices) * 3)
    body.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def _evaluated_vertices(body) -> np.ndarray:
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = body.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        co = np.empty(len(mesh.vertices) * 3)
        mesh.vertices.foreach_get("co", co)
    finally:
        evaluated.to_mesh_clear()
    return co.reshape(-1, 3)


def _edges(body) -> np.ndarray:
    edges = np.empty(len(body.data.edges) * 2, dtype=np.int64)
    body.data.edges.foreach_get("vertices", edges)
    return edges.reshape(-1, 2)


def _weights(body) -> dict[str, np.ndarray]:
    """Each vertex group's weight per vertex (0 where a vertex is not in it)."""
    names = {g.index: g.name for g in body.vertex_groups}
    weights = {name: np.zeros(len(body.data.vertices)) for name in names.values()}
    for v in body.data.vertices:
        for g in v.groups:
            weights[names[g.group]][v.index] = g.weight
    return weights


def _components(count: int, edges: np.ndarray) -> int:
    """How many connected pieces `edges` make of `count` vertices (label propagation)."""
    label = np.arange(count)
    while True:
        lower = np.minimum(label[edges[:, 0]], label[edges[:, 1]])
        before = label.copy()
        np.minimum.at(label, edges[:, 0], lower)
        np.minimum.at(label, edges[:, 1], lower)
        label = label[label]
        if np.array_equal(label, before):
            return len(np.unique(label))


def _pose(wolf, pitch: dict[str, float]) -> None:
    for bone in wolf.pose.bones:
        side_axis = bone.bone.matrix_local.to_3x3().inverted() @ Vector((1.0, 0.0, 0.0))
        bone.rotation_quaternion = Quaternion(side_axis, np.radians(pitch.get(bone.name, 0.0)))
    bpy.context.view_layer.update()


def test_the_body_is_one_closed_surface():
    _, body = _wolf_and_body()
    mesh = body.data
    assert 1000 < len(mesh.vertices) < 8000, "a smooth body of a few thousand vertices"
    assert _components(len(mesh.vertices), _edges(body)) == 1, "one connected surface, not a part per bone"
    faces_per_edge = np.zeros(len(mesh.edges), dtype=np.int64)
    loop_edges = np.empty(len(mesh.loops), dtype=np.int64)
    mesh.loops.foreach_get("edge_index", loop_edges)
    np.add.at(faces_per_edge, loop_edges, 1)
    assert np.all(faces_per_edge == 2), "closed: every edge between exactly two faces"


def test_every_vertex_is_weighted_to_one_to_three_deforming_bones_summing_to_one():
    wolf, body = _wolf_and_body()
    weights = _weights(body)
    deforming = [n for n in weights if wolf.data.bones[n].use_deform]
    assert all(not np.any(weights[n]) for n in weights if n not in deforming), "no weight on end sites"
    assert not any(n in weights for n in skeleton.END_SITES)
    table = np.stack([weights[n] for n in deforming], axis=1)
    np.testing.assert_allclose(table.sum(axis=1), 1.0, atol=1e-5)
    influences = (table > 0).sum(axis=1)
    assert influences.min() >= 1 and influences.max() <= 3


@pytest.mark.parametrize("pitch", [SIT_PITCH, LIE_PITCH], ids=["sit", "lie"])
def test_folding_into_a_sit_or_a_lie_neither_tears_nor_overstretches_the_body(pitch):
    wolf, body = _wolf_and_body()
    edges = _edges(body)
    rest = _evaluated_vertices(body)
    np.testing.assert_allclose(rest, _rest_vertices(body), atol=1e-5)  # the rest pose deforms nothing
    _pose(wolf, pitch)
    posed = _evaluated_vertices(body)

    length = lambda co: np.linalg.norm(co[edges[:, 0]] - co[edges[:, 1]], axis=1)  # noqa: E731
    stretch = length(posed) / length(rest)
    assert stretch.max() < MAX_EDGE_STRETCH, f"an edge stretched {stretch.max():.2f} times its rest length"

    # Tearing: a vertex that belongs mostly to a bone whose pose carries it well away from its rest
    # place must have gone along with the bone.
    weights = _weights(body)
    for name, weight in weights.items():
        bone = wolf.pose.bones[name]
        matrix = np.array(bone.matrix) @ np.linalg.inv(np.array(bone.bone.matrix_local))
        carried = rest @ matrix[:3, :3].T + matrix[:3, 3]
        owned = (weight > 0.9) & (np.linalg.norm(carried - rest, axis=1) > 0.1)
        if owned.any():
            moved = np.linalg.norm(posed[owned] - rest[owned], axis=1)
            assert moved.min() > 0.05, f"vertices of {name} stayed at their rest place"
            np.testing.assert_allclose(posed[owned], carried[owned], atol=0.02)


def test_head_ears_and_tail_are_where_a_wolf_has_them():
    wolf, body = _wolf_and_body()
    rest = _rest_vertices(body)
    weights = _weights(body)
    part = {name: rest[w > 0.5] for name, w in weights.items()}
    joint = {n: np.array(wolf.data.bones[n].head_local) for n in skeleton.BONE_NAMES}

    # Facing -Y: the head and its snout ahead of the chest, reaching the nose.
    assert part["Head"][:, 1].max() < part["Spine1"][:, 1].min()
    assert part["Head"][:, 1].min() < joint["HeadSite"][1] + 0.01
    # Two pointed ears well above the skull, one each side of the head.
    skull_top = joint["Head"][2] + 0.06
    ears = part["Head"][part["Head"][:, 2] > skull_top + 0.02]
    assert len(ears) > 0, "ears above the head"
    assert np.ptp(ears[:, 2]) > 0.03
    middle = joint["Head"][0]
    assert (ears[:, 0] > middle + 0.02).any() and (ears[:, 0] < middle - 0.02).any()
    # The tail behind the hips.
    tail = np.concatenate([part["Tail"], part["Tail1"]])
    assert tail[:, 1].min() > joint["Hips"][1]
    # A deep chest over a narrower waist: the chest reaches further down.
    assert part["Spine1"][:, 2].min() < part["Spine"][part["Spine"][:, 1] > joint["Spine1"][1] + 0.06][:, 2].min() - 0.03
