"""The UI harness itself (tests/addon/ui_harness.py), on small throwaway UI classes registered here.

It must draw a correct panel and record what it drew, and fail on what Blender would reject or
show broken: a property that does not exist, an operator that is not registered, a UIList
draw_item() that takes `data` for something other than the collection's owner, an index out of
range, a layout method it does not check, and the rest of its checks.
"""
from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy")

from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,  # noqa: E402
                       FloatVectorProperty, IntProperty, PointerProperty, StringProperty)

import ui_harness as h  # noqa: E402
from ui_harness import UIDrawError, UnknownLayoutMethod  # noqa: E402

MODULE = __name__


# ---------------------------------------------------------------------------- throwaway classes

def _dynamic_modes(self, context):
    return [("X", "Ex", ""), ("Y", "Why", "")]


class HARNESS_PG_item(bpy.types.PropertyGroup):
    value: FloatProperty(name="Value")
    vector: FloatVectorProperty(name="Vector", size=3)


class HARNESS_PG_owner(bpy.types.PropertyGroup):
    items: CollectionProperty(type=HARNESS_PG_item)
    active: IntProperty(name="Active")
    mode: EnumProperty(name="Mode", items=[("A", "Ay", ""), ("B", "Bee", "")])
    flag: BoolProperty(name="Flag")
    note: StringProperty(name="Note", default="hello")
    dynamic: EnumProperty(name="Dynamic", items=_dynamic_modes)
    target: PointerProperty(name="Target", type=bpy.types.Object)
    action: PointerProperty(name="Action", type=bpy.types.Action)


class HARNESS_OT_do(bpy.types.Operator):
    """Do it"""
    bl_idname = "harness.do"
    bl_label = "Do It"
    mode: EnumProperty(items=[("A", "Ay", ""), ("B", "Bee", "")])
    dynamic: EnumProperty(items=_dynamic_modes)
    count: IntProperty()
    factor: FloatProperty()
    offset: FloatVectorProperty(size=3)

    def execute(self, context):
        return {"FINISHED"}


class HARNESS_UL_items(bpy.types.UIList):
    """Correct: `data` is the collection's owner (HARNESS_PG_owner)."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        marker = "*" if getattr(active_data, active_propname) == index else ""
        row.label(text=f"{index + 1}. {item.name}{marker}", icon="DOT")
        row.prop(item, "value", text="")
        assert data.items[index] == item


class HARNESS_UL_scene_items(bpy.types.UIList):
    """Wrong: treats `data` as the scene the panel is about, not as the collection's owner."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        owner = data.harness  # AttributeError: data is HARNESS_PG_owner
        layout.label(text=owner.items[index].name)


class HARNESS_UL_filtered(bpy.types.UIList):
    """Hides items whose name contains filter_name ("e" by default) and draws the rest reversed."""

    def filter_items(self, context, data, propname):
        items = getattr(data, propname)
        needle = self.filter_name or "e"
        flags = [0 if needle in item.name else self.bitflag_filter_item for item in items]
        order = list(reversed(range(len(items))))
        return flags, order

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname):  # fewer args: fine
        layout.label(text=item.name)

    def draw_filter(self, context, layout):
        layout.prop(self, "filter_name", text="")


class HARNESS_UL_bad_filter(bpy.types.UIList):
    def filter_items(self, context, data, propname):
        return [self.bitflag_filter_item], []  # one flag for three items

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        layout.label(text=item.name)


class _HarnessPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Harness"


class HARNESS_PT_good(_HarnessPanel, bpy.types.Panel):
    bl_label = "Good"

    @classmethod
    def poll(cls, context):
        return context.scene.harness is not None

    def draw_header(self, context):
        self.layout.label(text="", icon="INFO")

    def draw(self, context):
        layout = self.layout
        owner = context.scene.harness
        layout.use_property_split = True
        layout.label(text=self.bl_label + " panel", icon="SCENE_DATA")
        col = layout.column(align=True)
        col.prop(owner, "mode", expand=True)
        col.prop(owner, "flag", toggle=True)
        col.prop(owner, "note")
        row = layout.row()
        row.template_list("HARNESS_UL_items", "", owner, "items", owner, "active", rows=3)
        side = row.column(align=True)
        side.operator("harness.do", icon="ADD", text="").mode = "B"
        op = side.operator("harness.do")
        op.count = 3
        op.factor = 2
        op.offset = (1.0, 2.0, 3.0)
        side.separator()
        box = layout.box()
        box.enabled = False
        item = owner.items[owner.active]
        box.prop(item, "vector", index=2, text="Z", slider=True)
        box.prop(item, "value", emboss=False, icon_only=True)


class HARNESS_PT_child(_HarnessPanel, bpy.types.Panel):
    bl_label = "Child"
    bl_parent_id = "HARNESS_PT_good"

    def draw(self, context):
        self.layout.label(text="child")


class HARNESS_PT_hidden(_HarnessPanel, bpy.types.Panel):
    bl_label = "Hidden"

    @classmethod
    def poll(cls, context):
        return False

    def draw(self, context):
        raise RuntimeError("a panel whose poll fails is not drawn")


class HARNESS_PT_child_of_hidden(_HarnessPanel, bpy.types.Panel):
    bl_label = "Child of hidden"
    bl_parent_id = "HARNESS_PT_hidden"

    def draw(self, context):
        raise RuntimeError("the child of a panel whose poll fails is not drawn")


class HARNESS_PT_missing_property(_HarnessPanel, bpy.types.Panel):  # (a)
    bl_label = "Missing property"

    def draw(self, context):
        self.layout.prop(context.scene.harness, "does_not_exist")


class HARNESS_PT_unregistered_operator(_HarnessPanel, bpy.types.Panel):  # (b)
    bl_label = "Unregistered operator"

    def draw(self, context):
        self.layout.operator("harness.not_registered", text="Nope")


class HARNESS_PT_wrong_list_data(_HarnessPanel, bpy.types.Panel):  # (c)
    bl_label = "Wrong list data"

    def draw(self, context):
        owner = context.scene.harness
        self.layout.template_list("HARNESS_UL_scene_items", "", owner, "items", owner, "active")


class HARNESS_PT_index_out_of_range(_HarnessPanel, bpy.types.Panel):  # (d)
    bl_label = "Index out of range"

    def draw(self, context):
        item = context.scene.harness.items[0]
        for i in range(4):  # the vector has 3 values
            self.layout.prop(item, "vector", index=i)


class HARNESS_PT_unknown_method(_HarnessPanel, bpy.types.Panel):  # (e)
    bl_label = "Unknown method"

    def draw(self, context):
        self.layout.label(text="before")
        self.layout.template_color_ramp(context.scene.harness, "note")


class _DrawMixin:
    """Helpers a panel inherits: methods, classmethods, staticmethods, properties, super()."""

    @property
    def owner(self):
        return bpy.context.scene.harness

    def heading(self):
        return f"{self.bl_label}: {self.owner.note}"

    @classmethod
    def kind(cls):
        return cls.__name__

    @staticmethod
    def icon():
        return "OBJECT_DATA"

    def draw(self, context):
        self.layout.label(text="from the mixin")


class HARNESS_PT_stand_in(_HarnessPanel, _DrawMixin, bpy.types.Panel):
    bl_label = "Stand-in"

    def draw(self, context):
        assert isinstance(self, HARNESS_PT_stand_in) and isinstance(self, bpy.types.Panel)
        assert self.is_popover is False and self.text == "Stand-in"
        self.layout.label(text=self.heading(), icon=self.icon())
        self.layout.label(text=self.kind())
        super().draw(context)


class HARNESS_PT_probe(_HarnessPanel, bpy.types.Panel):
    """Draws whatever PROBE does (the tests of single checks set it)."""
    bl_label = "Probe"

    def draw(self, context):
        PROBE(self.layout, context)


def PROBE(layout, context):  # replaced by the tests
    layout.label(text="probe")


class HARNESS_MT_menu(bpy.types.Menu):
    bl_label = "Harness Menu"

    def draw(self, context):
        self.layout.operator("harness.do", text="From the menu")


def _appended(self, context):
    self.layout.separator()
    self.layout.operator("harness.do", text="Appended", icon="PLUS")


def _appended_broken(self, context):
    self.layout.operator("harness.missing")


CLASSES = (HARNESS_PG_item, HARNESS_PG_owner, HARNESS_OT_do, HARNESS_UL_items, HARNESS_UL_scene_items,
           HARNESS_UL_filtered, HARNESS_UL_bad_filter, HARNESS_PT_good, HARNESS_PT_child, HARNESS_PT_hidden,
           HARNESS_PT_child_of_hidden, HARNESS_PT_missing_property, HARNESS_PT_unregistered_operator,
           HARNESS_PT_wrong_list_data, HARNESS_PT_index_out_of_range, HARNESS_PT_unknown_method,
           HARNESS_PT_stand_in, HARNESS_PT_probe, HARNESS_MT_menu)


@pytest.fixture
def scene(empty_blender):
    """An empty factory scene with the throwaway classes registered and three items listed."""
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.harness = PointerProperty(type=HARNESS_PG_owner)
    bpy.types.VIEW3D_MT_add.append(_appended)
    HARNESS_MT_menu.append(_appended)
    scene = bpy.context.scene
    for name in ("alpha", "beta", "gamma"):
        scene.harness.items.add().name = name
    scene.harness.active = 1
    scene.harness.items[1].vector = (1.0, 2.0, 3.0)
    scene["key"] = 1.5
    try:
        yield scene
    finally:
        HARNESS_MT_menu.remove(_appended)
        HARNESS_MT_menu.remove(_appended_broken)
        bpy.types.VIEW3D_MT_add.remove(_appended)
        bpy.types.VIEW3D_MT_add.remove(_appended_broken)
        del bpy.types.Scene.harness
        for cls in reversed(CLASSES):
            bpy.utils.unregister_class(cls)


@pytest.fixture
def probe(scene, monkeypatch):
    """probe(func) draws HARNESS_PT_probe with `func(layout, context)` as its draw."""
    def run(func):
        monkeypatch.setitem(globals(), "PROBE", func)
        return h.draw_panel(HARNESS_PT_probe)
    return run


# ---------------------------------------------------------------------------- a correct panel

def test_a_correct_panel_draws_and_records_what_it_drew(scene):
    recording = h.draw_panel(HARNESS_PT_good)
    assert recording is not None

    assert recording.header.find("label", icon="INFO")
    assert recording.labels()[0] == "Good panel"
    assert [e.kind for e in recording.entries][:5] == ["label", "column", "prop", "prop", "prop"]
    assert [name for _, name in recording.props()][:3] == ["mode", "flag", "note"]
    note = recording.find("prop", property="note")[0]
    assert note["text"] == "Note" and note["shown"] == "hello" and note.depth == 1
    assert recording.find("prop", property="mode")[0]["shown"] == "Ay"

    # The list: one row per item, each drawn with the collection's owner as `data`.
    (listing,) = recording.lists()
    assert listing.listtype == "HARNESS_UL_items" and listing.data == scene.harness
    assert [row.index for row in listing.rows] == [0, 1, 2]
    assert [row.recording.labels() for row in listing.rows] == [["1. alpha"], ["2. beta*"], ["3. gamma"]]
    assert [e.item_index for e in recording.find("label") if e.item_index is not None] == [0, 1, 2]
    assert "2. beta*" in recording.texts()  # the rows are in the flat list too

    # Operators, with the properties the panel set.
    assert recording.operators() == ["harness.do", "harness.do"]
    first, second = recording.find("operator")
    assert first["text"] == "" and first["icon"] == "ADD" and first["properties"] == {"mode": "B"}
    assert second["text"] == "Do It" and second["properties"] == {"count": 3, "factor": 2, "offset": (1.0, 2.0, 3.0)}

    # The disabled box's entries know they are disabled.
    z = recording.find("prop", property="vector")[0]
    assert (z["index"], z["text"], z["value"][2], z.enabled) == (2, "Z", 3.0, False)
    assert recording.find("prop", property="note")[0].enabled
    assert "HARNESS_PT_good" in recording.dump() or "Good panel" in recording.dump()


def test_poll_decides_what_is_drawn_including_the_parents_poll(scene):
    assert h.draw_panel(HARNESS_PT_child).labels() == ["child"]
    assert h.draw_panel(HARNESS_PT_hidden) is None
    assert h.draw_panel(HARNESS_PT_child_of_hidden) is None


def test_the_stand_in_self_has_the_class_helpers_isinstance_and_super(scene):
    recording = h.draw_panel(HARNESS_PT_stand_in)
    assert recording.labels() == ["Stand-in: hello", "HARNESS_PT_stand_in", "from the mixin"]
    assert recording.find("label")[0]["icon"] == "OBJECT_DATA"


# ---------------------------------------------------------------------------- the required failures

def test_a_property_that_does_not_exist_fails(scene):
    with pytest.raises(UIDrawError, match=r"HARNESS_PT_missing_property.draw.*property not found: "
                                          r"HARNESS_PG_owner\.does_not_exist"):
        h.draw_panel(HARNESS_PT_missing_property)


def test_an_operator_that_is_not_registered_fails(scene):
    with pytest.raises(UIDrawError, match=r"no operator 'harness.not_registered' is registered"):
        h.draw_panel(HARNESS_PT_unregistered_operator)


def test_a_list_that_takes_data_for_something_other_than_the_collections_owner_fails(scene):
    with pytest.raises(AttributeError, match="'HARNESS_PG_owner' object has no attribute 'harness'") as info:
        h.draw_panel(HARNESS_PT_wrong_list_data)
    notes = "\n".join(getattr(info.value, "__notes__", []))
    assert "HARNESS_UL_scene_items.draw_item for item 0" in notes, notes
    assert "HARNESS_PT_wrong_list_data.draw" in notes, notes
    # The same list drawn straight from the owner fails the same way.
    with pytest.raises(AttributeError, match="has no attribute 'harness'"):
        h.draw_ui_list(HARNESS_UL_scene_items, scene.harness, "items", scene.harness, "active")


def test_an_index_out_of_range_fails(scene):
    with pytest.raises(UIDrawError, match=r"index=3 is out of range \(the array has 3 values\)"):
        h.draw_panel(HARNESS_PT_index_out_of_range)


def test_an_unknown_layout_method_fails_naming_it(scene):
    with pytest.raises(UnknownLayoutMethod, match=r"layout\.template_color_ramp\(\)") as info:
        h.draw_panel(HARNESS_PT_unknown_method)
    assert isinstance(info.value, AttributeError)


# ---------------------------------------------------------------------------- more checks, one at a time

REJECTED = {
    "icon that does not exist": (lambda l, c: l.label(text="x", icon="NOT_AN_ICON"), "not a Blender icon name"),
    "operator icon that does not exist": (lambda l, c: l.operator("harness.do", icon="PLUSS"), "not a Blender icon"),
    "unknown keyword": (lambda l, c: l.label(txt="x"), "invalid keyword argument 'txt'"),
    "text that is not a string": (lambda l, c: l.label(text=5), "expected a str"),
    "too many positional arguments": (lambda l, c: l.label("a", "b", True, "NONE", 0, 1), "at most 5 positional"),
    "missing required argument": (lambda l, c: l.prop(c.scene.harness), "missing its required argument 'property'"),
    "prop of None": (lambda l, c: l.prop(None, "flag"), "does not accept None"),
    "prop of something not a struct": (lambda l, c: l.prop([1], "flag"), "expected a bpy struct"),
    "prop of a collection": (lambda l, c: l.prop(c.scene.harness, "items"), "use template_list"),
    "index on a property that is not an array": (lambda l, c: l.prop(c.scene.harness, "flag", index=0),
                                                 "not an array"),
    "negative index": (lambda l, c: l.prop(c.scene.harness.items[0], "vector", index=-2), "out of range"),
    "custom property that is not there": (lambda l, c: l.prop(c.scene, '["nope"]'), "no custom property 'nope'"),
    "prop_enum value not an item": (lambda l, c: l.prop_enum(c.scene.harness, "mode", "C"), "'C' not found"),
    "prop_enum of a dynamic enum, value not an item": (lambda l, c: l.prop_enum(c.scene.harness, "dynamic", "Z"),
                                                       "'Z' not found"),
    "prop_enum of a property that is not an enum": (lambda l, c: l.prop_enum(c.scene.harness, "flag", "A"),
                                                    "not an enum"),
    "operator property that does not exist": (lambda l, c: setattr(l.operator("harness.do"), "nothing", 1),
                                              "has no property 'nothing'"),
    "operator enum value not an item": (lambda l, c: setattr(l.operator("harness.do"), "mode", "C"),
                                        "'C' not found"),
    "operator dynamic enum value not an item": (lambda l, c: setattr(l.operator("harness.do"), "dynamic", "Q"),
                                                "'Q' not found"),
    "operator int property given a float": (lambda l, c: setattr(l.operator("harness.do"), "count", 1.5),
                                            "expected an int"),
    "operator vector of the wrong length": (lambda l, c: setattr(l.operator("harness.do"), "offset", (1, 2)),
                                            "expected 3 values"),
    "operator idname that is not one": (lambda l, c: l.operator("harness_do"), "not an operator idname"),
    "operator_enum of a property that is not an enum": (lambda l, c: l.operator_enum("harness.do", "count"),
                                                        "no enum property 'count'"),
    "enabled set to None": (lambda l, c: setattr(l, "enabled", None), "does not accept None"),
    "enabled set to an object": (lambda l, c: setattr(l, "enabled", c.scene), "expected True/False or 0/1"),
    "scale set to a string": (lambda l, c: setattr(l, "scale_y", "big"), "expected a float"),
    "alignment not an item": (lambda l, c: setattr(l, "alignment", "MIDDLE"), "'MIDDLE' not found"),
    "read-only layout property": (lambda l, c: setattr(l, "direction", "VERTICAL"), "read-only"),
    "layout property that does not exist": (lambda l, c: setattr(l, "use_magic", True), "no property 'use_magic'"),
    "template_list of a UIList that is not registered": (
        lambda l, c: l.template_list("HARNESS_UL_nope", "", c.scene.harness, "items", c.scene.harness, "active"),
        "no UIList 'HARNESS_UL_nope' is registered"),
    "template_list of a property that is not a collection": (
        lambda l, c: l.template_list("HARNESS_UL_items", "", c.scene.harness, "active", c.scene.harness, "active"),
        "'active' is not a collection property"),
    "template_list of a collection that does not exist": (
        lambda l, c: l.template_list("HARNESS_UL_items", "", c.scene, "items", c.scene.harness, "active"),
        "property not found: Scene.items"),
    "template_list with an active property that is not an int": (
        lambda l, c: l.template_list("HARNESS_UL_items", "", c.scene.harness, "items", c.scene.harness, "mode"),
        "'mode' is not an int property"),
    "filter_items of the wrong length": (
        lambda l, c: l.template_list("HARNESS_UL_bad_filter", "", c.scene.harness, "items", c.scene.harness,
                                     "active"),
        "returned 1 flags and 0 order indices for 3 items"),
    "menu that is not registered": (lambda l, c: l.menu("HARNESS_MT_nope"), "no Menu 'HARNESS_MT_nope'"),
    "popover of a panel that is not registered": (lambda l, c: l.popover("HARNESS_PT_nope"), "no Panel"),
    "prop_search of a collection that does not exist": (
        lambda l, c: l.prop_search(c.scene.harness, "target", c.scene, "objectz"), "property not found: Scene.objectz"),
    "prop_search of incompatible types": (
        lambda l, c: l.prop_search(c.scene.harness, "target", bpy.data, "actions"), "the property wants Object"),
    "template_ID of a property that is not an ID pointer": (lambda l, c: l.template_ID(c.scene.harness, "note"),
                                                            "pointer property to an ID"),
    "template_ID with an operator that is not registered": (
        lambda l, c: l.template_ID(c.scene.harness, "action", new="harness.nope"), "no operator 'harness.nope'"),
    "a name UILayout does not have": (lambda l, c: l.no_such_method(), "'UILayout' object has no attribute"),
}


@pytest.mark.parametrize("case", list(REJECTED))
def test_what_blender_rejects_fails(probe, case):
    func, message = REJECTED[case]
    with pytest.raises((UIDrawError, AttributeError), match=message.replace("(", r"\(").replace(")", r"\)")) as info:
        probe(func)
    assert "HARNESS_PT_probe.draw" in str(info.value) or "HARNESS_PT_probe.draw" in "".join(
        getattr(info.value, "__notes__", [])), str(info.value)


def _accepted(layout, context):
    owner = context.scene.harness
    layout.use_property_decorate = False
    layout.alignment = "RIGHT"
    layout.operator_context = "EXEC_DEFAULT"
    layout.scale_x = 2
    layout.active = 0
    layout.alert = True
    layout.emboss = "NONE"
    layout.label(text=None)
    layout.label(text="value", icon_value=0)
    layout.prop(context.scene, '["key"]', text="Key")
    layout.prop(owner.items[0], "vector", index=0, slider=True, toggle=1, icon_only=False, emboss=True)
    layout.prop(owner, "mode", expand=True, text="")
    layout.prop_enum(owner, "mode", "B")
    layout.prop_enum(owner, "dynamic", "Y")
    layout.props_enum(owner, "mode")
    layout.prop_menu_enum(owner, "mode")
    layout.prop_search(owner, "target", context.scene, "objects", text="Target", icon="OBJECT_DATA")
    layout.template_ID(owner, "action", new="harness.do")
    op = layout.operator("harness.do", text="Go", depress=True, emboss=False)
    op.dynamic = "X"
    op.mode = "A"
    assert (op.mode, op.count) == ("A", 0)  # what was set, else the default
    layout.operator_menu_enum("harness.do", "mode", text="Mode").count = 2
    layout.operator_enum("harness.do", "mode")
    layout.menu("HARNESS_MT_menu", icon="DOWNARROW_HLT")
    layout.menu_contents("HARNESS_MT_menu")
    layout.popover("HARNESS_PT_child", text="More")
    header, body = layout.panel("HARNESS_sub", default_closed=True)
    header.label(text="Sub")
    body.prop(owner, "note", text="")
    split = layout.split(factor=0.3, align=True)
    split.column().label(text="left")
    grid = layout.grid_flow(row_major=True, columns=2, even_columns=True, even_rows=False, align=True)
    grid.column_flow(columns=2).box().row(heading="Heading").separator(factor=2.0)
    layout.separator_spacer()
    layout.context_pointer_set("harness_owner", owner)


def test_what_blender_accepts_passes_and_is_recorded(probe):
    recording = probe(_accepted)
    kinds = [e.kind for e in recording.entries]
    for kind in ("label", "prop", "prop_enum", "props_enum", "prop_menu_enum", "prop_search", "template_ID",
                 "operator", "operator_menu_enum", "operator_enum", "menu", "menu_contents", "popover", "panel",
                 "split", "grid_flow", "column_flow", "box", "row", "separator", "separator_spacer",
                 "context_pointer_set"):
        assert kind in kinds, kind
    key = recording.find("prop", property='["key"]')[0]
    assert (key["text"], key["value"]) == ("Key", 1.5)
    assert key.active is False and key.alert is True
    assert recording.find("operator_menu_enum")[0]["properties"] == {"count": 2}
    assert recording.find("menu")[0]["text"] == "Harness Menu"
    assert recording.find("popover")[0]["text"] == "More"
    assert "Sub" in recording.labels() and "hello" in recording.texts()


def test_filter_items_hides_and_orders_the_rows_and_draw_filter_is_drawn(scene):
    recording = h.draw_ui_list(HARNESS_UL_filtered, scene.harness, "items", scene.harness, "active")
    (listing,) = recording.lists()
    assert [row.index for row in listing.rows] == [2, 0]  # "beta" has an "e"; the rest reversed
    assert [row.recording.labels() for row in listing.rows] == [["gamma"], ["alpha"]]
    assert listing.filter.find("prop", property="filter_name")

    # The list's attributes can be set, as a user's filter would.
    listing = h.draw_ui_list(HARNESS_UL_filtered, scene.harness, "items", scene.harness, "active",
                             filter_name="a").lists()[0]
    assert listing.rows == []  # every name has an "a"
    with pytest.raises(TypeError, match="filter_nam"):
        h.draw_ui_list(HARNESS_UL_filtered, scene.harness, "items", scene.harness, "active", filter_nam="a")


def test_menus_and_appended_draw_functions(scene):
    recording = h.draw_menu(HARNESS_MT_menu)
    assert [e["text"] for e in recording.find("operator")] == ["From the menu", "Appended"]

    appended = h.appended_draw_functions(MODULE)
    assert (bpy.types.VIEW3D_MT_add, _appended) in appended and (HARNESS_MT_menu, _appended) in appended
    recording = h.draw_appended(bpy.types.VIEW3D_MT_add, _appended)
    assert recording.find("operator", idname="harness.do", icon="PLUS")

    # Blender's own menu drawing swallows an appended function's error; the harness does not.
    HARNESS_MT_menu.append(_appended_broken)
    with pytest.raises(UIDrawError, match="harness.missing"):
        h.draw_menu(HARNESS_MT_menu)


def test_registered_ui_classes_finds_what_the_module_registered(scene):
    found = h.registered_ui_classes(MODULE)
    expected = {c for c in CLASSES if issubclass(c, (bpy.types.Panel, bpy.types.UIList, bpy.types.Menu))}
    assert set(found) == expected
    assert found.index(HARNESS_PT_good) < found.index(HARNESS_UL_items) < found.index(HARNESS_MT_menu)
    assert h.registered_ui_classes("no_such_package") == []

    bpy.utils.unregister_class(HARNESS_PT_child)
    try:
        assert HARNESS_PT_child not in h.registered_ui_classes(MODULE)
        with pytest.raises(UIDrawError, match="not registered"):
            h.draw_panel(HARNESS_PT_child)
    finally:
        bpy.utils.register_class(HARNESS_PT_child)


def test_draw_all_draws_every_class_and_appended_function(scene, monkeypatch):
    for cls in (HARNESS_PT_missing_property, HARNESS_PT_unregistered_operator, HARNESS_PT_wrong_list_data,
                HARNESS_PT_index_out_of_range, HARNESS_PT_unknown_method):
        bpy.utils.unregister_class(cls)
    try:
        drawn = h.draw_all(MODULE)
    finally:
        for cls in (HARNESS_PT_missing_property, HARNESS_PT_unregistered_operator, HARNESS_PT_wrong_list_data,
                    HARNESS_PT_index_out_of_range, HARNESS_PT_unknown_method):
            bpy.utils.register_class(cls)
    assert drawn["HARNESS_PT_hidden"] is None and drawn["HARNESS_PT_child_of_hidden"] is None
    assert drawn["HARNESS_PT_good"].lists()[0].listtype == "HARNESS_UL_items"
    assert "HARNESS_UL_items" not in drawn  # lists are drawn by the panels
    assert any(key.startswith("VIEW3D_MT_add+") for key in drawn)

    with pytest.raises(UIDrawError):
        h.draw_all(MODULE)  # with the broken panels registered
