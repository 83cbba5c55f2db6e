"""Every UI class the add-on registers draws, the way Blender draws it, in the scenes a user meets.

Background Blender never draws, so this draws every registered Panel (after its poll), Menu,
Header, the preferences, every function the add-on appended to Blender's menus, and through the
panels' template_list() every UIList row, with the checking layout of ui_harness.py. A draw
that Blender would reject, show broken, or that raises, fails here.

The tests are generic: they find what to draw through `registered_ui_classes("blender_addon")`
and assert only what any version of the add-on must show (a row per control point with its name,
the bake button with a wolf), not how the panels are laid out. (Before the bpy-layer rewrite,
the three states with control points failed here: MANN_UL_points.draw_item took `data`, the path
Collection that owned the listed objects, for the wolf.)
"""
from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

import ui_harness as h  # noqa: E402
from addon_helpers import ADDON, PATH  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")

def _new_objects(before: set) -> list:
    return [o for o in bpy.data.objects if o not in before]


def _add_wolf_and_points(locations=PATH):
    """A wolf made with the operators and its control points; returns (wolf, [points in path order])."""
    assert bpy.ops.mann.add_wolf() == {"FINISHED"}
    wolf = bpy.context.active_object
    points = []
    for location in locations:
        before = set(bpy.data.objects)
        assert bpy.ops.mann.add_control_point(location=location) == {"FINISHED"}
        new = [o for o in _new_objects(before) if o.type == "EMPTY"]
        assert len(new) == 1, f"add_control_point made {new}"
        points.append(new[0])
    return wolf, points


def _activate(obj):
    view_layer = bpy.context.view_layer
    for other in view_layer.objects:
        other.select_set(False)
    if obj is not None:
        obj.select_set(True)
    view_layer.objects.active = obj


def _empty():
    return None, None, []


def _wolf_with_points():
    wolf, points = _add_wolf_and_points()
    return wolf, wolf, points


def _point_active():
    wolf, points = _add_wolf_and_points()
    return points[1], wolf, points


def _wolf_without_points():
    wolf, points = _add_wolf_and_points(())
    return wolf, wolf, points


def _baked():
    wolf, points = _add_wolf_and_points()
    _activate(wolf)
    assert bpy.ops.mann.bake() == {"FINISHED"}
    return wolf, wolf, points


STATES = {
    "empty scene": _empty,
    "wolf with 4 points, wolf active": _wolf_with_points,
    "wolf with 4 points, a point active": _point_active,
    "wolf without points": _wolf_without_points,
    "after a bake": _baked,
}


def _draw_everything(active):
    """{name: Recording | None} of every UI class and appended draw function, `active` the active object."""
    _activate(active)
    if active is None:
        return h.draw_all(ADDON, bpy.context)
    with bpy.context.temp_override(active_object=active, object=active, selected_objects=[active]):
        assert bpy.context.active_object == active
        return h.draw_all(ADDON, bpy.context)


def _all(drawn, method):
    return [x for recording in drawn.values() if recording is not None for x in getattr(recording, method)()]


def _assert_a_list_shows_the_points(drawn, points):
    """Some template_list draws exactly one row per control point, in path order, naming the point."""
    names = [p.name for p in points]
    candidates = [listing for listing in _all(drawn, "lists") if len(listing.rows) == len(points)]
    problems = []
    for listing in candidates:
        shown = []
        for row in listing.rows:
            texts = row.recording.texts()
            matches = [n for n in names if any(n in t for t in texts)]
            shown.append(max(matches, key=len) if matches else None)  # "Wolf Point" is in "Wolf Point.001"
        if shown == names:
            return listing
        problems.append(f"{listing.listtype} rows name {shown}")
    lists = [(listing.listtype, len(listing.rows)) for listing in _all(drawn, "lists")]
    raise AssertionError(f"no list draws one row per control point naming it {names}; lists drawn: {lists}; "
                         f"{problems}")


@pytest.mark.parametrize("state", list(STATES))
def test_every_ui_class_draws(state):
    classes = h.registered_ui_classes(ADDON)
    assert any(issubclass(c, bpy.types.Panel) for c in classes), f"no panels registered from {ADDON}: {classes}"
    active, wolf, points = STATES[state]()

    drawn = _draw_everything(active)

    # Every Panel, Menu, Header and the preferences was drawn (None: its poll, or a parent's, failed).
    expected = {c.bl_rna.identifier for c in classes if not issubclass(c, bpy.types.UIList)}
    assert expected <= set(drawn)
    preferences = [c for c in classes if issubclass(c, bpy.types.AddonPreferences)]
    for cls in preferences:
        assert drawn[cls.bl_rna.identifier].props(), "the preferences draw no setting"

    shown_operators = set(_all(drawn, "operators"))
    if wolf is None:
        assert "mann.add_wolf" in shown_operators, "nothing offers to add a wolf in an empty scene"
        return
    assert "mann.bake" in shown_operators, "no panel shows the bake button for the active wolf"
    if points:
        assert "mann.add_control_point" in shown_operators, "no panel offers to add a control point"
        _assert_a_list_shows_the_points(drawn, points)
        if state == "wolf with 4 points, wolf active":
            drawn_lists = {listing.listtype for listing in _all(drawn, "lists")}
            registered_lists = {c.bl_rna.identifier for c in classes if issubclass(c, bpy.types.UIList)}
            assert registered_lists <= drawn_lists, (
                f"registered UILists no panel drew with a wolf and its points: {registered_lists - drawn_lists}")


def test_the_preferences_draw_with_the_add_on_enabled():
    recording = h.draw_preferences(ADDON)
    assert recording.props(), recording.dump()
    preferences = bpy.context.preferences.addons[ADDON].preferences
    assert any(data == preferences for data, _ in recording.props()), "no setting of the preferences is drawn"
