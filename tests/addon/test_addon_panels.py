"""What the sidebar, the Add menu and the preferences show in an animator's scene (drawn headless
with ui_harness, the way Blender draws them)."""
from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

import ui_harness as h  # noqa: E402
from addon_helpers import add_wolf  # noqa: E402
from blender_addon import panels  # noqa: E402
from blender_addon.core.model_files import BUNDLED_MODEL, BUNDLED_MODEL_LICENCE  # noqa: E402
from blender_addon.scene import control_points  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")


def point_rows(wolf) -> list[list[str]]:
    """The texts of each row of the points list as the Control Points panel draws it."""
    recording = h.draw_panel(panels.MANN_PT_points)
    (listing,) = recording.lists()
    assert listing.listtype == "MANN_UL_points" and listing.data == wolf.mann
    return [row.recording.labels() for row in listing.rows]


def test_8_other_objects_in_the_path_collection_do_not_shift_the_list():
    wolf = add_wolf()
    path = wolf.mann.path
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    path.objects.link(cube)  # first in link order after the points
    bpy.ops.object.light_add(type="POINT")
    path.objects.link(bpy.context.active_object)
    bpy.context.view_layer.objects.active = wolf
    rows = point_rows(wolf)
    assert [row[0] for row in rows] == [f"{i + 1}. {p.name}" for i, p in enumerate(control_points(wolf))]
    assert all(row[1] == "move" for row in rows)


def test_8_the_list_shows_holds_and_styles_and_a_deleted_point():
    wolf = add_wolf()
    points = control_points(wolf)
    points[1].mann_point.styles = [0, 0, 0, 1, 0, 0, 0, 0, 0]
    points[1].mann_point.motion_time = 3.0
    bpy.ops.object.select_all(action="DESELECT")
    points[2].select_set(True)
    with bpy.context.temp_override(selected_objects=[points[2]], active_object=points[2], object=points[2]):
        bpy.ops.object.delete()  # unlinked, still referenced: shown as deleted, not as a point
    bpy.context.view_layer.objects.active = wolf
    rows = point_rows(wolf)
    assert rows[1] == [f"2. {points[1].name}", "sit, 3 s"]
    assert rows[2] == ["3. (deleted)"]
    assert len(control_points(wolf)) == 3


def test_the_wolf_panel_names_the_bake_and_the_kept_action():
    wolf = add_wolf()
    bpy.context.view_layer.update()
    wolf.animation_data_create()
    wolf.animation_data.action = bpy.data.actions.new("MyWalkCycle")
    assert bpy.ops.mann.bake() == {"FINISHED"}
    labels = h.draw_panel(panels.MANN_PT_wolf).labels()
    assert f"Baked: {wolf.mann.baked_action.name}" in labels
    assert "Kept: MyWalkCycle (Clear Bake restores it)" in labels
    assert ("grow_scene_range" in {name for _, name in h.draw_panel(panels.MANN_PT_wolf).props()})


def test_the_add_armature_menu_offers_the_wolf():
    appended = [func for owner, func in h.appended_draw_functions("blender_addon")
                if owner == bpy.types.VIEW3D_MT_armature_add]
    assert len(appended) == 1
    assert h.draw_appended(bpy.types.VIEW3D_MT_armature_add, appended[0]).operators() == ["mann.add_wolf"]
    top = [func for owner, func in h.appended_draw_functions("blender_addon") if owner == bpy.types.VIEW3D_MT_add]
    assert top == [], "the wolf is under Add > Armature, not at the top of the Add menu"


def test_the_preferences_say_the_bundled_model_is_for_research_and_education_only():
    from blender_addon.preferences import preferences
    preferences(bpy.context).model_path = ""
    text = " ".join(h.draw_preferences("blender_addon").labels())
    if BUNDLED_MODEL.exists():
        assert " ".join(BUNDLED_MODEL_LICENCE.split()) in " ".join(text.split())
        assert "research and education" in text
    else:
        assert "stand-in" in text
