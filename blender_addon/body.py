"""The built-in wolf's body: one smooth, closed surface generated in code, skinned to the rig.

How it is made (no mesh asset, so nothing of unknown licence ships):
1. An edge skeleton (`wolf_skeleton`) runs along the bones of the rest pose, with extra branches
   for the snout, the ears and the paws' toes. Each node has a skin radius (width, depth), so the
   chest is deep, the waist narrow, the tail bushy in the middle; each edge belongs to one bone.
2. Blender's Skin modifier turns that tree into one closed quad mesh and a Subdivision modifier
   rounds it; both are applied (the evaluated mesh becomes the body's own mesh).
3. Weights (`skin_weights`) are computed in numpy: a vertex belongs to the skeleton edges it is
   nearest to, distance measured in units of the local skin radius (so a belly vertex goes to the
   chest, not to the thinner leg nearby), with a smooth falloff between edges, smoothed over the
   surface, at most `MAX_INFLUENCES` bones, normalised. End-site bones never get weight.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np

from .core import skeleton

SUBDIVISION_LEVELS = 2
MAX_INFLUENCES = 3
# Falloff between neighbouring skeleton edges, in units of the skin radius: how wide the blend
# across a joint is. Narrower creases joints; wider lets the chest follow the legs.
BLEND_WIDTH = 0.25
MIN_WEIGHT = 0.04  # influences below this are dropped before normalising
WEIGHT_SMOOTHING_STEPS = 5


@dataclass
class EdgeSkeleton:
    """A tree of points with skin radii (width, depth) and, per edge, the bone it follows."""
    points: list = field(default_factory=list)
    radii: list = field(default_factory=list)
    edges: list = field(default_factory=list)
    edge_bones: list = field(default_factory=list)

    def add(self, position, width: float, depth: float, parent: int | None = None,
            bone: str | None = None) -> int:
        self.points.append(np.asarray(position, dtype=np.float64))
        self.radii.append((width, depth))
        index = len(self.points) - 1
        if parent is not None:
            self.edges.append((parent, index))
            self.edge_bones.append(bone)
        return index


def wolf_skeleton(heads: np.ndarray) -> EdgeSkeleton:
    """The wolf's edge skeleton around the rest-pose joint positions `heads` (27, 3), Blender
    coordinates facing -Y. Radii are before subdivision, which shrinks them by about a quarter."""
    joint = {name: heads[j] for j, name in enumerate(skeleton.BONE_NAMES)}
    up = np.array([0.0, 0.0, 1.0])
    forward = np.array([0.0, -1.0, 0.0])

    def between(a: str, b: str, t: float) -> np.ndarray:
        return (1.0 - t) * joint[a] + t * joint[b]

    s = EdgeSkeleton()
    # The trunk, from the croup (where the hind legs branch off) forward, its ring centres below
    # the spine where the body is deep. The rump behind the croup carries the tail, so the tail's
    # root is not in the croup's crowded hull, whose small faces would stretch when the tail and
    # the hips bend.
    croup = s.add(joint["Hips"] - 0.01 * up, 0.085, 0.085)
    rump = s.add(joint["Hips"] + 0.065 * -forward - 0.005 * up, 0.07, 0.072, croup, "Hips")
    waist = s.add(between("Hips", "Spine1", 0.5), 0.062, 0.066, croup, "Spine")
    chest = s.add(joint["Spine1"] - 0.04 * up, 0.088, 0.115, waist, "Spine")
    brisket = s.add(between("Spine1", "Neck", 0.55) - 0.07 * up, 0.1, 0.145, chest, "Spine1")
    withers = s.add(joint["Neck"] - 0.02 * up, 0.08, 0.09, brisket, "Spine1")
    neck = s.add(between("Neck", "Head", 0.5) + 0.01 * up, 0.05, 0.062, withers, "Neck")
    skull = s.add(joint["Head"] + 0.01 * up, 0.056, 0.056, neck, "Neck")
    # The head: a tapering snout to the nose and two upright, pointed ears.
    snout = s.add(between("Head", "HeadSite", 0.55) - 0.018 * up, 0.032, 0.03, skull, "Head")
    s.add(joint["HeadSite"] - 0.025 * up, 0.015, 0.016, snout, "Head")
    side = np.array([1.0, 0.0, 0.0])
    for sign in (1.0, -1.0):
        ear_base = s.add(joint["Head"] + sign * 0.032 * side + 0.058 * up - 0.005 * forward,
                         0.028, 0.009, skull, "Head")
        s.add(joint["Head"] + sign * 0.044 * side + 0.13 * up - 0.015 * forward, 0.003, 0.002,
              ear_base, "Head")
    # The tail: thin at the root, bushy in the middle, to a tip beyond the end site.
    tail_root = s.add(between("Tail", "Tail1", 0.4), 0.032, 0.032, rump, "Tail")
    tail_mid = s.add(joint["Tail1"], 0.05, 0.05, tail_root, "Tail")
    tail_brush = s.add(between("Tail1", "Tail1Site", 0.6), 0.055, 0.055, tail_mid, "Tail1")
    s.add(joint["Tail1Site"] + 0.6 * (joint["Tail1Site"] - joint["Tail1"]), 0.012, 0.012,
          tail_brush, "Tail1")
    # Legs: each joint a ring, each paw a pad with a short toe forward.
    for prefix in ("Left", "Right"):
        shoulder = s.add(joint[prefix + "Shoulder"], 0.055, 0.075, withers, "Spine1")
        arm = s.add(joint[prefix + "Arm"], 0.05, 0.066, shoulder, prefix + "Shoulder")
        elbow = s.add(joint[prefix + "ForeArm"], 0.032, 0.04, arm, prefix + "Arm")
        wrist = s.add(joint[prefix + "Hand"], 0.02, 0.022, elbow, prefix + "ForeArm")
        paw = s.add(joint[prefix + "HandSite"] + 0.006 * up, 0.024, 0.028, wrist, prefix + "Hand")
        s.add(joint[prefix + "HandSite"] + 0.036 * forward, 0.021, 0.013, paw, prefix + "Hand")

        hip = s.add(joint[prefix + "UpLeg"], 0.05, 0.06, croup, "Hips")
        thigh = s.add(between(prefix + "UpLeg", prefix + "Leg", 0.5), 0.055, 0.075, hip, prefix + "UpLeg")
        knee = s.add(joint[prefix + "Leg"], 0.034, 0.044, thigh, prefix + "UpLeg")
        hock = s.add(joint[prefix + "Foot"], 0.02, 0.025, knee, prefix + "Leg")
        paw = s.add(joint[prefix + "FootSite"] + 0.006 * up, 0.024, 0.028, hock, prefix + "Foot")
        s.add(joint[prefix + "FootSite"] + 0.036 * forward, 0.021, 0.013, paw, prefix + "Foot")
    return s


def skinned_surface(context, skeleton_edges: EdgeSkeleton, name: str) -> bpy.types.Mesh:
    """The closed surface around `skeleton_edges`: Skin then Subdivision, applied (a new mesh)."""
    source = bpy.data.meshes.new(name + "Skeleton")
    source.from_pydata([tuple(p) for p in skeleton_edges.points], skeleton_edges.edges, [])
    holder = bpy.data.objects.new(name + "Skeleton", source)
    skin = holder.modifiers.new("Skin", "SKIN")  # also creates the mesh's skin radius layer
    # The rest pose (from motion capture) is not mirror-symmetric; Skin's symmetry option then
    # left holes at the hips' branches.
    skin.use_x_symmetry = False
    source.skin_vertices[0].data.foreach_set("radius", np.ravel(skeleton_edges.radii).astype(np.float32))
    source.skin_vertices[0].data[0].use_root = True
    subdivision = holder.modifiers.new("Subdivision", "SUBSURF")
    subdivision.levels = subdivision.render_levels = SUBDIVISION_LEVELS
    # Modifiers are only evaluated for an object in the scene: link it for the one evaluation.
    context.scene.collection.objects.link(holder)
    try:
        depsgraph = context.evaluated_depsgraph_get()
        depsgraph.update()
        mesh = bpy.data.meshes.new_from_object(holder.evaluated_get(depsgraph))
    finally:
        bpy.data.objects.remove(holder)
        bpy.data.meshes.remove(source)
        context.view_layer.update()  # drops the removed object from the view layer's list
    mesh.name = name
    mesh.shade_smooth()
    return mesh


def _segment_distances(points: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """Distance (n, e) from each point to each segment, and where along it (0..1) the nearest is."""
    axis = ends - starts
    offsets = points[:, None, :] - starts[None, :, :]
    along = np.clip((offsets * axis).sum(-1) / np.maximum((axis * axis).sum(-1), 1e-12), 0.0, 1.0)
    nearest = starts[None] + along[..., None] * axis[None]
    return np.linalg.norm(points[:, None, :] - nearest, axis=-1), along


def skin_weights(vertices: np.ndarray, edges_of_mesh: np.ndarray, skeleton_edges: EdgeSkeleton,
                 bone_names: list[str]) -> np.ndarray:
    """Weights (n_vertices, n_bones) over `bone_names` (deforming bones only): each row sums to 1
    and has at most MAX_INFLUENCES non-zero entries."""
    points = np.asarray(skeleton_edges.points)
    mean_radius = np.asarray(skeleton_edges.radii).mean(axis=1)
    edges = np.asarray(skeleton_edges.edges)
    distance, along = _segment_distances(vertices, points[edges[:, 0]], points[edges[:, 1]])
    radius = (1.0 - along) * mean_radius[edges[:, 0]] + along * mean_radius[edges[:, 1]]
    relative = distance / radius
    closeness = np.exp(-((relative - relative.min(axis=1, keepdims=True)) / BLEND_WIDTH) ** 2)
    bone_of_edge = np.array([bone_names.index(b) for b in skeleton_edges.edge_bones])
    weights = np.zeros((len(vertices), len(bone_names)))
    for e, bone in enumerate(bone_of_edge):  # a bone's weight: its closest edge
        weights[:, bone] = np.maximum(weights[:, bone], closeness[:, e])
    weights /= weights.sum(axis=1, keepdims=True)
    # Averaging with the neighbours over the surface softens the seams where the nearest edge
    # changes (e.g. between the two front legs under the brisket).
    ends = np.concatenate([edges_of_mesh[:, 0], edges_of_mesh[:, 1]])
    other_ends = np.concatenate([edges_of_mesh[:, 1], edges_of_mesh[:, 0]])
    for _ in range(WEIGHT_SMOOTHING_STEPS):
        summed = weights + np.stack([np.bincount(ends, weights[other_ends, k], len(vertices))
                                     for k in range(len(bone_names))], axis=1)
        weights = summed / summed.sum(axis=1, keepdims=True)
    weaker = np.argsort(-weights, axis=1)[:, MAX_INFLUENCES:]
    np.put_along_axis(weights, weaker, 0.0, axis=1)
    weights[weights < MIN_WEIGHT] = 0.0
    return weights / weights.sum(axis=1, keepdims=True)


def deforming_bones() -> list[str]:
    """The bones that carry weight: all but the end sites."""
    return [n for n in skeleton.BONE_NAMES if n not in skeleton.END_SITES]


def build_wolf_body(context, heads: np.ndarray, name: str) -> bpy.types.Object:
    """A new body object (not linked anywhere) with one vertex group per deforming bone."""
    skeleton_edges = wolf_skeleton(heads)
    mesh = skinned_surface(context, skeleton_edges, name)
    count = len(mesh.vertices)
    vertices = np.empty(count * 3)
    mesh.vertices.foreach_get("co", vertices)
    mesh_edges = np.empty(len(mesh.edges) * 2, dtype=np.int64)
    mesh.edges.foreach_get("vertices", mesh_edges)
    bones = deforming_bones()
    weights = skin_weights(vertices.reshape(-1, 3), mesh_edges.reshape(-1, 2), skeleton_edges, bones)
    body = bpy.data.objects.new(name, mesh)
    for b, bone in enumerate(bones):
        group = body.vertex_groups.new(name=bone)
        for v in np.flatnonzero(weights[:, b]):
            group.add([int(v)], float(weights[v, b]), "REPLACE")
    return body
