"""Draw an add-on's UI headless, the way Blender does, with a layout that records and checks.

Background Blender never draws, so a broken `draw()` goes unnoticed until a user opens the
sidebar. This module calls the drawing code of registered UI classes with a RECORDING layout
that fails on what Blender would reject or show broken, and returns what was drawn.

API (everything returns a `Recording`, or None where Blender would not draw at all):

    draw_panel(panel_cls, context=None)            poll() (the parents' too), draw_header(),
                                                   draw_header_preset(), draw(); None if a poll fails
    draw_menu(menu_cls, context=None)              poll(), then each draw function (see below)
    draw_header(header_cls, context=None)          a Header's draw()
    draw_preferences(package_or_cls, context=None) the add-on preferences' draw()
    draw_ui_list(list_cls, data, propname, active_data, active_propname, context=None, **options)
                                                   one template_list() of that list
    draw_appended(owner_cls, func, context=None)   a function the add-on appended to a Blender
                                                   menu/header/panel (e.g. VIEW3D_MT_add.append)
    draw_ui_class(cls, context=None)               whichever of the above fits `cls`
    draw_all(package="blender_addon", context=None) -> {name: Recording | None}
    registered_ui_classes(package="blender_addon") -> [Panel, UIList, Menu, Header and
                                                   AddonPreferences classes the package registered]
    appended_draw_functions(package="blender_addon") -> [(owner_cls, func), ...]

`context` defaults to `bpy.context`; build one with `bpy.context.temp_override(...)` and pass
`bpy.context` inside the `with` block.

A `Recording` is a flat list of `Entry(kind, details)` in drawing order (`recording.entries`),
nested layouts included (`entry.depth`); `entry.enabled` / `entry.active` / `entry.alert` are the
layout's flags when the entry was drawn; `entry.item_index` is the item's index for what a
UIList's draw_item() drew. Helpers: `find(kind, **details)`, `labels()`, `texts()` (every visible
text: labels, button texts and the values of string, enum and pointer fields), `operators()`,
`props()`, `lists()` (one `ListDraw` per template_list, with `.rows`: a `ListRow(index, item,
recording)` per drawn item), `header` (what draw_header() drew) and `dump()` (readable text).

What the recording layout checks (a failure raises `UIDrawError`, an AssertionError; the add-on's
own exceptions propagate unchanged, with a note saying what was being drawn):

- Every call's arguments against the UILayout function's RNA definition in the running Blender
  (`bpy.types.UILayout.bl_rna.functions`): no unknown keyword, no extra positional argument,
  required ones present, types as bpy would accept them (bool or 0/1 for booleans, int for ints,
  str for strings, a bpy struct of the right type for pointers, None only where RNA allows it)
  and enum values among the enum's items. `icon=` is such an enum: Blender's icon names are the
  items of `UILayout.bl_rna.functions["prop"].parameters["icon"].enum_items` (`icon_names()`).
- prop / prop_enum / props_enum / prop_menu_enum / prop_tabs_enum: the property exists on `data`
  (its RNA properties, or a custom property '["key"]' that `data` holds); `index=` only on an
  array property and within its length; no collection property (those need template_list); the
  enum value of prop_enum among the property's items (dynamic items are asked from their Python
  callback).
- operator / operator_enum / operator_menu_enum: the operator is registered (`bpy.ops.<mod>.<name>
  .get_rna_type()`); the returned stand-in for its properties accepts only assignments to
  properties the operator has, with values of the property's type (enum values among its items).
- template_list: the UIList class is registered; `propname` is a collection property of
  `dataptr`, `active_propname` an int property of `active_dataptr`; then the list's
  filter_items() (if defined; its result must be two int lists of length 0 or len(items), the
  order a permutation) and draw_item() for every item it does not filter out, each with its own
  recording sub-layout, called exactly as Blender calls it: `data` is `dataptr`, the OWNER of the
  collection; the item's index in the collection, `flt_flag`, and `icon` = 0. Blender only draws
  the rows that are scrolled into view; the harness draws all of them. draw_filter() (if defined)
  is drawn too, as if the user had opened the filter options.
- prop_search (the property on `data`, the collection on `search_data`), template_ID (a pointer
  to an ID; `new`/`open`/`unlink` operators registered), menu / menu_contents (a registered Menu),
  popover (a registered Panel), panel() (returns a header and an open body layout).
- Layout attributes (`enabled`, `active`, `alert`, `scale_x`, `alignment`, `use_property_split`,
  `operator_context`, ...): only UILayout's RNA properties, with values of their type; read-only
  ones (`direction`) cannot be set.
- Anything else is refused loudly: a UILayout method the harness does not check raises
  `UnknownLayoutMethod` (an AttributeError and a UIDrawError) naming the method, and a name that
  UILayout does not have raises AttributeError, as in Blender. Teach the harness a new method in
  `RecordingLayout` (add a `_do_<name>` handler) rather than letting it pass unchecked.

How the draw functions are called: registered bpy classes cannot be instantiated from Python,
so each function is called unbound (`cls.draw(stand_in, context)`) with a stand-in `self`
(`_StandIn`) that has what Blender's instance has: `.layout` (the recording layout), the RNA
attributes of the base type (Panel: `text`, `is_popover`, `use_pin`, `custom_data`; UIList:
`list_id`, `layout_type`, `filter_name`, `use_filter_*`, `bitflag_filter_item` = 1 << 30 and
`bitflag_item_never_show` = 1 << 16, the values Blender's C getters return), and for the
add-on preferences every property of the real preferences instance (reads and writes go to it).
Everything else comes from the class: methods, classmethods, staticmethods and properties are
bound to the stand-in, so helper methods and `self.bl_label` work; `isinstance(self, cls)` and
zero-argument `super()` work too (the stand-in reports `cls` as its `__class__`). A function
that takes fewer parameters than Blender passes gets only as many, as bpy does. A menu whose
`draw` was extended with `append()` has its draw functions called one by one, so that an error
in one is not swallowed (Blender prints it and draws on).

Not checked: anything about looks (sizes, alignment, translation), whether an operator's poll()
passes (Blender greys the button out), that `context` members a draw function reads exist in the
real editor (give them with temp_override), and UILayout methods outside the list above.
"""
from __future__ import annotations

import functools
import inspect
import operator as _operator
import sys
import types
from dataclasses import dataclass, field

import bpy

__all__ = [
    "Entry", "ListDraw", "ListRow", "Recording", "RecordingLayout", "UIDrawError", "UnknownLayoutMethod",
    "appended_draw_functions", "draw_all", "draw_appended", "draw_header", "draw_menu", "draw_panel",
    "draw_preferences", "draw_ui_class", "draw_ui_list", "icon_names", "registered_ui_classes",
]

# Blender's UILST_FLT_ITEM and UILST_FLT_ITEM_NEVER_SHOW (DNA_screen_types.h): what
# UIList.bitflag_filter_item / bitflag_item_never_show return (their RNA defaults say 0).
UILST_FLT_ITEM = 1 << 30
UILST_FLT_ITEM_NEVER_SHOW = 1 << 16


class UIDrawError(AssertionError):
    """Drawing code did something Blender would reject or show broken."""


class UnknownLayoutMethod(UIDrawError, AttributeError):
    """A UILayout method the harness does not check (so it must not pass silently)."""


# --------------------------------------------------------------------------------------------
# RNA descriptions: what a value must be to be accepted

@dataclass(frozen=True)
class _Spec:
    """What bpy accepts for one RNA property or function parameter."""
    identifier: str
    type: str                        # BOOLEAN INT FLOAT STRING ENUM POINTER COLLECTION
    required: bool = False
    never_none: bool = False
    readonly: bool = False
    array_length: int = 0            # 0: not an array
    enum_ids: tuple | None = None    # None: dynamic items (or not an enum)
    enum_names: tuple = ()
    enum_flag: bool = False
    fixed_type: str = ""
    name: str = ""
    default: object = None

    @classmethod
    def of(cls, prop, required=False) -> "_Spec":
        kind = prop.type
        enum_ids, enum_names, enum_flag = None, (), False
        if kind == "ENUM":
            enum_flag = bool(prop.is_enum_flag)
            try:
                items = list(prop.enum_items)
            except Exception:  # a dynamic enum whose callback fails without a context
                items = []
            if items:
                enum_ids = tuple(i.identifier for i in items)
                enum_names = tuple(i.name for i in items)
        array_length = int(getattr(prop, "array_length", 0) or 0) if kind in ("BOOLEAN", "INT", "FLOAT") else 0
        fixed = prop.fixed_type.identifier if kind in ("POINTER", "COLLECTION") and prop.fixed_type else ""
        if array_length:
            default = tuple(prop.default_array)
        elif kind == "ENUM":  # (a dynamic enum's default makes Blender print a warning: skip it)
            default = set(prop.default_flag) if enum_flag else (prop.default if enum_ids is not None else "")
        elif kind in ("POINTER", "COLLECTION"):
            default = None
        else:
            default = prop.default
        return cls(identifier=prop.identifier, type=kind, required=required, never_none=bool(prop.is_never_none),
                   readonly=bool(prop.is_readonly), array_length=array_length, enum_ids=enum_ids,
                   enum_names=enum_names, enum_flag=enum_flag, fixed_type=fixed, name=prop.name or prop.identifier,
                   default=default)


@functools.lru_cache(maxsize=None)
def _layout_functions() -> dict:
    """{UILayout function: ([input _Spec], [output type])}, from the running Blender's RNA."""
    functions = {}
    for fn in bpy.types.UILayout.bl_rna.functions:
        inputs = [_Spec.of(p, required=p.is_required) for p in fn.parameters if not p.is_output]
        outputs = [p.type for p in fn.parameters if p.is_output]
        functions[fn.identifier] = (inputs, outputs)
    return functions


@functools.lru_cache(maxsize=None)
def _layout_properties() -> dict:
    return {p.identifier: _Spec.of(p) for p in bpy.types.UILayout.bl_rna.properties if p.identifier != "rna_type"}


@functools.lru_cache(maxsize=None)
def icon_names() -> frozenset:
    """Every icon name Blender accepts for `icon=` (the enum behind UILayout.prop's `icon`)."""
    return frozenset(bpy.types.UILayout.bl_rna.functions["prop"].parameters["icon"].enum_items.keys())


def _rna_of(data):
    """The RNA struct description of `data` (a bpy struct or a stand-in `self`)."""
    if isinstance(data, _StandIn):
        return data._rna()
    return data.bl_rna


def _real(data):
    """The bpy struct behind `data` (a stand-in wrapping the add-on preferences unwraps)."""
    if isinstance(data, _StandIn) and data._wrapped is not None:
        return data._wrapped
    return data


def _describe(data) -> str:
    if data is None:
        return "None"
    if isinstance(data, _StandIn):
        return f"self ({object.__getattribute__(data, '_cls').__name__})"
    if not isinstance(data, bpy.types.bpy_struct):
        return repr(data)
    name = getattr(data, "name", None)
    return f"{data.bl_rna.identifier} {name!r}" if isinstance(name, str) and name else data.bl_rna.identifier


def _is_struct(value) -> bool:
    return isinstance(value, (bpy.types.bpy_struct, _StandIn))


def _derives_from(rna, identifier: str) -> bool:
    while rna is not None:
        if rna.identifier == identifier:
            return True
        rna = rna.base
    return False


def _flatten(value):
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        return [value]
    out = []
    for v in value:
        out.extend(_flatten(v))
    return out


def _check_value(spec: _Spec, value, what: str, enum_ids=None) -> None:
    """Raise UIDrawError unless bpy would accept `value` for `spec` (as an argument or assignment)."""
    if spec.array_length:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise UIDrawError(f"{what}: expected a sequence of {spec.array_length} values, not {type(value).__name__}")
        flat = _flatten(value)
        if len(flat) != spec.array_length:
            raise UIDrawError(f"{what}: expected {spec.array_length} values, got {len(flat)}")
        scalar = _Spec(spec.identifier, spec.type, never_none=True)
        for v in flat:
            _check_value(scalar, v, what)
        return
    kind = spec.type
    if value is None:
        if kind in ("STRING", "POINTER") and not spec.never_none:
            return
        raise UIDrawError(f"{what}: does not accept None")
    if kind == "BOOLEAN":
        if isinstance(value, bool) or (type(value) is int and value in (0, 1)):
            return
        raise UIDrawError(f"{what}: expected True/False or 0/1, not {type(value).__name__} {value!r}")
    if kind == "INT":
        if isinstance(value, float):
            raise UIDrawError(f"{what}: expected an int, not float {value!r}")
        try:
            _operator.index(value)
        except TypeError:
            raise UIDrawError(f"{what}: expected an int, not {type(value).__name__} {value!r}") from None
        return
    if kind == "FLOAT":
        numeric = hasattr(type(value), "__float__") or hasattr(type(value), "__index__")
        if isinstance(value, (str, bytes)) or not numeric:
            raise UIDrawError(f"{what}: expected a float, not {type(value).__name__} {value!r}")
        return
    if kind == "STRING":
        if not isinstance(value, str):
            raise UIDrawError(f"{what}: expected a str, not {type(value).__name__} {value!r}")
        return
    if kind == "ENUM":
        ids = enum_ids if enum_ids is not None else spec.enum_ids
        if spec.enum_flag:
            if not isinstance(value, (set, frozenset)):
                raise UIDrawError(f"{what}: expected a set of enum identifiers, not {type(value).__name__} {value!r}")
            values = value
        else:
            if not isinstance(value, str):
                raise UIDrawError(f"{what}: expected an enum identifier (str), not {type(value).__name__} {value!r}")
            values = (value,)
        if ids is not None:
            for v in values:
                if v not in ids:
                    if spec.identifier == "icon" and ids is spec.enum_ids and len(ids) > 100:
                        raise UIDrawError(f"{what}: {v!r} is not a Blender icon name (see ui_harness.icon_names())")
                    raise UIDrawError(f"{what}: enum {v!r} not found in {tuple(ids)}")
        return
    if kind == "POINTER":
        if not _is_struct(value):
            raise UIDrawError(f"{what}: expected a bpy struct, not {type(value).__name__} {value!r}")
        if spec.fixed_type and spec.fixed_type != "AnyType" and not _derives_from(_rna_of(value), spec.fixed_type):
            raise UIDrawError(f"{what}: expected a {spec.fixed_type}, not {_rna_of(value).identifier}")
        return
    raise UIDrawError(f"{what}: the harness cannot check assigning a {kind} property")


def _python_class_annotation(py_cls, name):
    """The bpy.props definition (a deferred property) of `name` in a Python-defined class, or None."""
    if py_cls is None:
        return None
    for klass in py_cls.__mro__:
        annotation = vars(klass).get("__annotations__", {}).get(name)
        if annotation is None:
            continue
        if isinstance(annotation, str):  # `from __future__ import annotations`: evaluate the bpy.props call
            module = sys.modules.get(klass.__module__)
            try:
                # noqa: S307 (it is a bpy.props call, as Blender itself evaluates it at registration)
                annotation = eval(annotation, dict(vars(module)) if module else {})
            except Exception:
                return None
        return annotation if hasattr(annotation, "keywords") else None
    return None


def _dynamic_enum_ids(py_cls, name, owner, context):
    """The identifiers of a dynamic enum, asked from its Python `items` callback; None if unknown."""
    deferred = _python_class_annotation(py_cls, name)
    items = deferred.keywords.get("items") if deferred is not None else None
    if not callable(items):
        return None
    return tuple(item[0] for item in items(owner, context) if item)


# --------------------------------------------------------------------------------------------
# What was drawn

@dataclass
class Entry:
    """One thing drawn: `kind` is the UILayout method ("label", "prop", "operator", "row", ...)."""
    kind: str
    details: dict
    depth: int = 0
    enabled: bool = True
    active: bool = True
    alert: bool = False
    item_index: int | None = None

    def __getitem__(self, key):
        return self.details[key]

    def get(self, key, default=None):
        return self.details.get(key, default)

    @property
    def texts(self) -> list:
        """The visible strings of this entry."""
        out = [t for t in (self.details.get("text"),) if isinstance(t, str) and t]
        shown = self.details.get("shown")
        if isinstance(shown, str) and shown:
            out.append(shown)
        return out

    def __repr__(self):
        keys = ("text", "icon", "idname", "property", "shown", "listtype", "properties")
        brief = {k: self.details[k] for k in keys if self.details.get(k) not in (None, "", "NONE", {})}
        flags = "" if self.enabled and self.active else f" enabled={self.enabled} active={self.active}"
        return f"Entry({self.kind}{' ' if brief else ''}{brief if brief else ''}{flags})"


@dataclass
class ListRow:
    index: int
    item: object
    recording: "Recording"


@dataclass
class ListDraw:
    """One template_list(): what was listed and a recording per drawn item."""
    listtype: str
    list_id: str
    data: object
    propname: str
    active_data: object
    active_propname: str
    items: list
    rows: list = field(default_factory=list)
    filter: "Recording | None" = None


class Recording:
    """Everything a draw function drew, in order (see the module docstring)."""

    def __init__(self, title: str):
        self.title = title
        self.entries: list[Entry] = []
        self.header: Recording | None = None
        self._lists: list[ListDraw] = []

    def __iter__(self):
        return iter(self.entries)

    def __len__(self):
        return len(self.entries)

    def __repr__(self):
        return f"<Recording {self.title!r}: {len(self.entries)} entries>"

    def find(self, kind: str | None = None, **details) -> list[Entry]:
        return [e for e in self.entries if (kind is None or e.kind == kind)
                and all(e.details.get(k) == v for k, v in details.items())]

    def labels(self) -> list[str]:
        return [e.details.get("text") or "" for e in self.entries if e.kind == "label"]

    def texts(self) -> list[str]:
        return [t for e in self.entries for t in e.texts]

    def operators(self) -> list[str]:
        return [e.details["idname"] for e in self.entries if "idname" in e.details and e.kind.startswith("operator")]

    def props(self) -> list[tuple]:
        return [(e.details["data"], e.details["property"]) for e in self.entries if e.kind.startswith("prop")]

    def lists(self) -> list[ListDraw]:
        return list(self._lists)

    def dump(self) -> str:
        lines = [repr(self)]
        if self.header is not None:
            lines += ["  [header]"] + ["    " + "  " * e.depth + repr(e) for e in self.header.entries]
        lines += ["  " + "  " * e.depth + repr(e) for e in self.entries]
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Stand-in `self` for registered classes

class _StandIn:
    """Plays the instance Blender would pass as `self` (see the module docstring)."""

    def __init__(self, cls, attrs: dict, wrapped=None):
        object.__setattr__(self, "_cls", cls)
        object.__setattr__(self, "_attrs", dict(attrs))
        object.__setattr__(self, "_wrapped", wrapped)

    @property
    def __class__(self):  # isinstance(self, cls) and zero-argument super() inside the class's methods
        return object.__getattribute__(self, "_cls")

    def _rna(self):
        wrapped = object.__getattribute__(self, "_wrapped")
        return wrapped.bl_rna if wrapped is not None else object.__getattribute__(self, "_cls").bl_rna

    def __getattr__(self, name):
        cls = object.__getattribute__(self, "_cls")
        attrs = object.__getattribute__(self, "_attrs")
        wrapped = object.__getattribute__(self, "_wrapped")
        if name in attrs:
            return attrs[name]
        if wrapped is not None and name in wrapped.bl_rna.properties:
            return getattr(wrapped, name)
        try:
            static = inspect.getattr_static(cls, name)
        except AttributeError:
            raise AttributeError(f"'{cls.__name__}' object has no attribute '{name}'") from None
        if isinstance(static, staticmethod):
            return static.__func__
        if isinstance(static, classmethod):
            return types.MethodType(static.__func__, cls)
        if isinstance(static, types.FunctionType):
            return types.MethodType(static, self)
        if isinstance(static, property):
            return static.fget(self)
        return getattr(cls, name)

    def __setattr__(self, name, value):
        wrapped = object.__getattribute__(self, "_wrapped")
        if wrapped is not None and name in wrapped.bl_rna.properties:
            setattr(wrapped, name, value)
        else:
            object.__getattribute__(self, "_attrs")[name] = value

    def __repr__(self):
        return f"<stand-in self for {object.__getattribute__(self, '_cls').__name__}>"


def _call_with_arity(func, args):
    """Call `func(*args)` with only as many positional arguments as it takes (as bpy does)."""
    try:
        params = list(inspect.signature(func).parameters.values())
    except (TypeError, ValueError):
        return func(*args)
    if not any(p.kind == p.VAR_POSITIONAL for p in params):
        args = args[:sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params)]
    return func(*args)


def _user_call(where: str, func, *args):
    """Call add-on drawing code; its own exceptions get a note naming what was being drawn."""
    try:
        return _call_with_arity(func, args)
    except Exception as exc:
        if not (isinstance(exc, UIDrawError) and str(exc).startswith(where)):
            exc.add_note(f"ui_harness: raised while drawing {where}")
        raise


# --------------------------------------------------------------------------------------------
# Registered types and operators

def _registered_type(name, base, what: str):
    if not isinstance(name, str) or not name:
        raise UIDrawError(f"{what}: expected the name of a registered {base.__name__}, got {name!r}")
    cls = getattr(bpy.types, name, None)
    if not (isinstance(cls, type) and issubclass(cls, base)) or not getattr(cls, "is_registered", True):
        raise UIDrawError(f"{what}: no {base.__name__} {name!r} is registered")
    return cls


@dataclass
class _OperatorInfo:
    idname: str
    rna: object
    py_cls: object
    props: dict

    @property
    def label(self) -> str:
        return self.rna.name or self.idname


def _operator_info(idname, what: str) -> _OperatorInfo:
    if not isinstance(idname, str) or not idname:
        raise UIDrawError(f"{what}: expected an operator idname, got {idname!r}")
    if "_OT_" in idname:
        module, name = idname.split("_OT_", 1)
        module = module.lower()
    elif idname.count(".") == 1:
        module, name = idname.split(".")
    else:
        raise UIDrawError(f"{what}: {idname!r} is not an operator idname ('module.name')")
    try:
        rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
    except (AttributeError, KeyError, RuntimeError):
        raise UIDrawError(f"{what}: no operator {idname!r} is registered") from None
    props = {p.identifier: p for p in rna.properties if p.identifier != "rna_type"}
    return _OperatorInfo(f"{module}.{name}", rna, getattr(bpy.types, rna.identifier, None), props)


class RecordedOperator:
    """What layout.operator() returns: the operator's properties, checked on assignment."""

    def __init__(self, info: _OperatorInfo, values: dict, where: str, context):
        object.__setattr__(self, "_info", info)
        object.__setattr__(self, "_values", values)
        object.__setattr__(self, "_where", where)
        object.__setattr__(self, "_context", context)

    def __setattr__(self, name, value):
        info = object.__getattribute__(self, "_info")
        where = object.__getattribute__(self, "_where")
        prop = info.props.get(name)
        what = f"{where}: {info.idname}.{name} = {value!r}"
        if prop is None:
            raise UIDrawError(f"{what}: operator {info.idname!r} has no property {name!r} "
                              f"(it has {sorted(info.props) or 'none'})")
        spec = _Spec.of(prop)
        enum_ids = None
        if spec.type == "ENUM" and spec.enum_ids is None:
            enum_ids = _dynamic_enum_ids(info.py_cls, name, self, object.__getattribute__(self, "_context"))
        _check_value(spec, value, what, enum_ids)
        object.__getattribute__(self, "_values")[name] = value

    def __getattr__(self, name):
        info = object.__getattribute__(self, "_info")
        values = object.__getattribute__(self, "_values")
        if name in values:
            return values[name]
        if name in info.props:
            return _Spec.of(info.props[name]).default
        raise AttributeError(f"'{info.rna.identifier}' operator properties have no attribute '{name}'")

    def __repr__(self):
        info = object.__getattribute__(self, "_info")
        return f"<operator properties {info.idname} {object.__getattribute__(self, '_values')}>"


# --------------------------------------------------------------------------------------------
# The recording layout

# What a panel's layout starts with (the RNA defaults of these are not what Blender's layouts hold).
_LAYOUT_START = {"active": True, "enabled": True, "scale_x": 1.0, "scale_y": 1.0, "use_property_decorate": True,
                 "operator_context": "INVOKE_REGION_WIN", "direction": "VERTICAL"}


def _initial_state() -> dict:
    state = {name: spec.default for name, spec in _layout_properties().items()}
    state.update({k: v for k, v in _LAYOUT_START.items() if k in state})
    return state


_INHERITED = ("active", "enabled", "alert", "operator_context", "emboss", "use_property_split",
              "use_property_decorate", "activate_init", "active_default")


class RecordingLayout:
    """A stand-in for bpy.types.UILayout that checks every call and records what it drew."""

    def __init__(self, sinks: list, where: str, context, depth=0, state=None, item_index=None):
        object.__setattr__(self, "_sinks", sinks)  # the recordings every entry goes to
        object.__setattr__(self, "_where", where)
        object.__setattr__(self, "_context", context)
        object.__setattr__(self, "_depth", depth)
        object.__setattr__(self, "_item_index", item_index)
        object.__setattr__(self, "_state", _initial_state() if state is None else state)

    # ---- attributes
    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        state = object.__getattribute__(self, "_state")
        if name in state:
            return state[name]
        functions = _layout_functions()
        where = object.__getattribute__(self, "_where")
        if name in functions:
            raise UnknownLayoutMethod(
                f"{where}: layout.{name}() is a UILayout method the ui_harness does not check; teach "
                f"tests/addon/ui_harness.py what Blender checks for it (a RecordingLayout._do_{name} handler)")
        raise AttributeError(f"{where}: 'UILayout' object has no attribute '{name}'")

    def __setattr__(self, name, value):
        where = object.__getattribute__(self, "_where")
        spec = _layout_properties().get(name)
        if spec is None:
            raise UIDrawError(f"{where}: layout.{name} = {value!r}: UILayout has no property {name!r}")
        if spec.readonly:
            raise UIDrawError(f"{where}: layout.{name} is read-only")
        _check_value(spec, value, f"{where}: layout.{name} = {value!r}")
        object.__getattribute__(self, "_state")[name] = value

    def __repr__(self):
        return f"<RecordingLayout in {object.__getattribute__(self, '_where')}>"

    # ---- plumbing
    def _bind(self, method: str, args, kwargs) -> dict:
        inputs, _ = _layout_functions()[method]
        what = f"{self._where}: layout.{method}()"
        if len(args) > len(inputs):
            raise UIDrawError(f"{what} takes at most {len(inputs)} positional arguments, got {len(args)}")
        bound = {spec.identifier: value for spec, value in zip(inputs, args)}
        names = {spec.identifier: spec for spec in inputs}
        for key, value in kwargs.items():
            if key not in names:
                raise UIDrawError(f"{what} was called with an invalid keyword argument {key!r}; "
                                  f"it takes {tuple(names)}")
            if key in bound:
                raise UIDrawError(f"{what} got multiple values for argument {key!r}")
            bound[key] = value
        for spec in inputs:
            if spec.identifier in bound:
                _check_value(spec, bound[spec.identifier], f"{what} argument {spec.identifier!r}")
            elif spec.required:
                raise UIDrawError(f"{what} is missing its required argument {spec.identifier!r}")
        given = set(bound)
        for spec in inputs:
            bound.setdefault(spec.identifier, spec.default)
        bound["_given"] = given
        return bound

    def _record(self, kind: str, **details) -> Entry:
        state = self._state
        entry = Entry(kind, details, self._depth, bool(state.get("enabled", True)), bool(state.get("active", True)),
                      bool(state.get("alert", False)), self._item_index)
        for sink in self._sinks:
            sink.entries.append(entry)
        return entry

    def _child(self, where=None, sinks=None, item_index=None, depth=None, direction="VERTICAL") -> "RecordingLayout":
        state = _initial_state()
        state["direction"] = direction
        for name in _INHERITED:
            if name in state:
                state[name] = self._state[name]
        return RecordingLayout(self._sinks if sinks is None else sinks, where or self._where, self._context,
                               self._depth + 1 if depth is None else depth, state,
                               self._item_index if item_index is None else item_index)

    def _call(self, method, args, kwargs):
        if method not in _layout_functions():  # a method this Blender's UILayout does not have
            raise AttributeError(f"{self._where}: 'UILayout' object has no attribute '{method}'")
        bound = self._bind(method, args, kwargs)
        return getattr(self, "_do_" + method)(method, bound)

    def _property(self, what, data, name):
        """(RNA property spec or None for a custom property, value) of `data.name`; fails if absent."""
        if not isinstance(name, str):
            raise UIDrawError(f"{what}: expected a property name, got {name!r}")
        real = _real(data)
        if name.startswith('["') and name.endswith('"]'):
            key = name[2:-2]
            try:
                present = key in real.keys()
            except (TypeError, AttributeError):
                raise UIDrawError(f"{what}: {_describe(data)} cannot hold custom properties") from None
            if not present:
                raise UIDrawError(f"{what}: {_describe(data)} has no custom property {key!r}")
            return None, real[key]
        prop = _rna_of(data).properties.get(name)
        if prop is None or name == "rna_type":
            raise UIDrawError(f"{what}: property not found: {_rna_of(data).identifier}.{name}")
        return _Spec.of(prop), getattr(data, name)

    # ---- sub-layouts
    def _layout_item(self, method, bound):
        details = {k: v for k, v in bound.items() if k in bound["_given"]}
        self._record(method, **details)
        return self._child(direction="HORIZONTAL" if method in ("row", "split") else "VERTICAL")

    _do_row = _do_column = _do_box = _do_split = _do_grid_flow = _do_column_flow = _layout_item

    def _do_panel(self, method, bound):
        self._record("panel", idname=bound["idname"], default_closed=bound["default_closed"])
        return self._child(), self._child()

    # ---- simple items
    def _do_label(self, method, bound):
        self._record("label", text=bound["text"] or "", icon=bound["icon"], icon_value=bound["icon_value"])

    def _do_separator(self, method, bound):
        self._record("separator", factor=bound["factor"])

    def _do_separator_spacer(self, method, bound):
        self._record("separator_spacer")

    def _do_context_pointer_set(self, method, bound):
        self._record("context_pointer_set", name=bound["name"], data=bound["data"])

    def _do_context_string_set(self, method, bound):
        self._record("context_string_set", name=bound["name"], value=bound["value"])

    # ---- properties
    def _prop_entry(self, method, bound, spec, value, **extra):
        given = bound["_given"]
        if "text" in given and bound["text"] is not None:
            text = bound["text"]
        else:
            text = bound["property"][2:-2] if spec is None else spec.name
        shown = None
        if spec is not None and spec.type == "STRING":
            shown = value
        elif spec is not None and spec.type == "POINTER" and value is not None:
            shown = getattr(value, "name", None)
        elif spec is not None and spec.type == "ENUM" and not spec.enum_flag and isinstance(value, str):
            shown = dict(zip(spec.enum_ids or (), spec.enum_names)).get(value, value)
        details = {"data": _real(bound["data"]), "property": bound["property"], "text": text,
                   "icon": bound.get("icon", "NONE"), "value": value, "shown": shown}
        details.update({k: bound[k] for k in ("index", "slider", "toggle", "expand", "emboss", "icon_only")
                        if k in given})
        details.update(extra)
        return self._record(method, **details)

    def _do_prop(self, method, bound):
        what = f"{self._where}: layout.prop({_describe(bound['data'])}, {bound['property']!r})"
        spec, value = self._property(what, bound["data"], bound["property"])
        if spec is not None and spec.type == "COLLECTION":
            raise UIDrawError(f"{what}: a collection property cannot be drawn with prop(); use template_list")
        index = bound["index"]
        if index != -1:
            if spec is not None:
                is_array = spec.array_length > 0
            else:
                is_array = hasattr(value, "__len__") and not isinstance(value, str)
            if not is_array:
                raise UIDrawError(f"{what}: index={index} on a property that is not an array")
            length = spec.array_length if spec is not None else len(value)
            if spec is not None and spec.array_length and hasattr(value, "__len__"):
                length = len(_flatten(value))  # dynamic-length arrays
            if not 0 <= index < length:
                raise UIDrawError(f"{what}: index={index} is out of range (the array has {length} values)")
        self._prop_entry(method, bound, spec, value)

    def _enum_property(self, what, data, name):
        spec, value = self._property(what, data, name)
        if spec is None or spec.type != "ENUM":
            raise UIDrawError(f"{what}: {name!r} is not an enum property")
        ids = spec.enum_ids
        if ids is None:
            ids = _dynamic_enum_ids(type(_real(data)), name, _real(data), self._context)
        return spec, value, ids

    def _do_prop_enum(self, method, bound):
        what = f"{self._where}: layout.prop_enum({_describe(bound['data'])}, {bound['property']!r}, {bound['value']!r})"
        spec, value, ids = self._enum_property(what, bound["data"], bound["property"])
        if ids is not None and bound["value"] not in ids:
            raise UIDrawError(f"{what}: enum {bound['value']!r} not found in {tuple(ids)}")
        self._prop_entry(method, bound, spec, value, enum_value=bound["value"])

    def _do_props_enum(self, method, bound):
        what = f"{self._where}: layout.{method}({_describe(bound['data'])}, {bound['property']!r})"
        spec, value, _ = self._enum_property(what, bound["data"], bound["property"])
        self._prop_entry(method, bound, spec, value)

    _do_prop_menu_enum = _do_prop_tabs_enum = _do_props_enum

    def _do_prop_search(self, method, bound):
        what = (f"{self._where}: layout.prop_search({_describe(bound['data'])}, {bound['property']!r}, "
                f"{_describe(bound['search_data'])}, {bound['search_property']!r})")
        spec, value = self._property(what, bound["data"], bound["property"])
        if spec is None or spec.type not in ("POINTER", "STRING"):
            raise UIDrawError(f"{what}: the searched property must be a pointer or string property")
        search, _ = self._property(what, bound["search_data"], bound["search_property"])
        if search is None or search.type != "COLLECTION":
            raise UIDrawError(f"{what}: {bound['search_property']!r} is not a collection property")
        if spec.type == "POINTER" and search.fixed_type and spec.fixed_type and \
                not _derives_from(getattr(bpy.types, search.fixed_type).bl_rna, spec.fixed_type):
            raise UIDrawError(f"{what}: the collection holds {search.fixed_type}, the property wants {spec.fixed_type}")
        self._prop_entry(method, bound, spec, value, search_data=bound["search_data"],
                         search_property=bound["search_property"])

    def _do_template_ID(self, method, bound):
        what = f"{self._where}: layout.template_ID({_describe(bound['data'])}, {bound['property']!r})"
        spec, value = self._property(what, bound["data"], bound["property"])
        if spec is None or spec.type != "POINTER" or \
                not _derives_from(getattr(bpy.types, spec.fixed_type).bl_rna, "ID"):
            raise UIDrawError(f"{what}: template_ID needs a pointer property to an ID")
        for key in ("new", "open", "unlink"):
            if bound[key]:
                _operator_info(bound[key], f"{what} {key}=")
        bound.setdefault("icon", "NONE")
        self._prop_entry(method, bound, spec, value, new=bound["new"], open=bound["open"], unlink=bound["unlink"])

    # ---- operators and menus
    def _do_operator(self, method, bound):
        what = f"{self._where}: layout.{method}({bound['operator']!r})"
        info = _operator_info(bound["operator"], what)
        values = {}
        text = bound["text"] if "text" in bound["_given"] and bound["text"] is not None else info.label
        details = {"idname": info.idname, "text": text, "icon": bound.get("icon", "NONE"), "properties": values}
        if method != "operator":
            prop = info.props.get(bound["property"])
            if prop is None or prop.type != "ENUM":
                raise UIDrawError(f"{what}: operator {info.idname!r} has no enum property {bound['property']!r}")
            details["property"] = bound["property"]
        self._record(method, **details)
        return RecordedOperator(info, values, what, self._context) if method != "operator_enum" else None

    _do_operator_menu_enum = _do_operator_enum = _do_operator

    def _do_menu(self, method, bound):
        what = f"{self._where}: layout.{method}({bound['menu']!r})"
        cls = _registered_type(bound["menu"], bpy.types.Menu, what)
        text = bound.get("text")
        if text is None or "text" not in bound["_given"]:
            text = getattr(cls, "bl_label", bound["menu"])
        self._record(method, menu=bound["menu"], text=text, icon=bound.get("icon", "NONE"))

    _do_menu_contents = _do_menu

    def _do_popover(self, method, bound):
        what = f"{self._where}: layout.popover({bound['panel']!r})"
        cls = _registered_type(bound["panel"], bpy.types.Panel, what)
        text = bound["text"]
        if "text" not in bound["_given"] or text is None:
            text = getattr(cls, "bl_label", "")
        self._record("popover", panel=bound["panel"], text=text, icon=bound["icon"])

    # ---- lists
    def _do_template_list(self, method, bound):
        listtype, list_id = bound["listtype_name"], bound["list_id"]
        data, propname = bound["dataptr"], bound["propname"]
        active_data, active_propname = bound["active_dataptr"], bound["active_propname"]
        what = (f"{self._where}: layout.template_list({listtype!r}, {list_id!r}, {_describe(data)}, {propname!r}, "
                f"{_describe(active_data)}, {active_propname!r})")
        cls = _registered_type(listtype, bpy.types.UIList, what)
        items = []
        if data is not None:
            spec, collection = self._property(what, data, propname)
            if spec is None or spec.type != "COLLECTION":
                raise UIDrawError(f"{what}: {propname!r} is not a collection property of {_describe(data)}")
            items = list(collection)
        active, _ = self._property(what, active_data, active_propname)
        if active is None or active.type != "INT" or active.array_length:
            raise UIDrawError(f"{what}: {active_propname!r} is not an int property of {_describe(active_data)}")
        dyntip = bound["item_dyntip_propname"]
        if dyntip:
            for item in items:
                prop = item.bl_rna.properties.get(dyntip)
                if prop is None or prop.type != "STRING":
                    raise UIDrawError(f"{what}: item_dyntip_propname {dyntip!r} is not a string property of "
                                      f"{item.bl_rna.identifier}")
        listing = ListDraw(listtype, list_id, _real(data), propname, _real(active_data), active_propname, items)
        self._record("template_list", listtype=listtype, list_id=list_id, data=_real(data), propname=propname,
                     active_data=_real(active_data), active_propname=active_propname, list=listing)
        for sink in self._sinks:
            sink._lists.append(listing)
        _draw_list_items(self, cls, listing, bound, vars(self).get("_list_options") or {})


def _layout_method(name):
    def method(self, *args, **kwargs):
        return self._call(name, args, kwargs)
    method.__name__ = name
    method.__doc__ = f"UILayout.{name}(), checked and recorded."
    return method


for _name in [n[4:] for n in list(vars(RecordingLayout)) if n.startswith("_do_")]:
    setattr(RecordingLayout, _name, _layout_method(_name))
del _name


def _list_stand_in(cls, listing: ListDraw, bound: dict, options: dict):
    attrs = {p.identifier: _Spec.of(p).default for p in bpy.types.UIList.bl_rna.properties
             if p.identifier not in ("rna_type", "bl_idname")}
    attrs.update(bitflag_filter_item=UILST_FLT_ITEM, bitflag_item_never_show=UILST_FLT_ITEM_NEVER_SHOW,
                 bl_idname=cls.bl_rna.identifier, list_id=listing.list_id, layout_type=bound["type"],
                 use_filter_sort_reverse=bool(bound["sort_reverse"]), use_filter_sort_lock=bool(bound["sort_lock"]))
    unknown = set(options) - set(attrs)
    if unknown:
        raise TypeError(f"draw_ui_list(): UIList has no attribute(s) {sorted(unknown)}")
    attrs.update(options)
    return _StandIn(cls, attrs)


def _draw_list_items(layout: RecordingLayout, cls, listing: ListDraw, bound: dict, options: dict):
    """What Blender does inside template_list(): filter, then draw the filter options and the items."""
    context = layout._context
    name = cls.bl_rna.identifier
    ui_list = _list_stand_in(cls, listing, bound, options)
    data, active_data = bound["dataptr"], bound["active_dataptr"]
    n = len(listing.items)
    flags, order = [], []
    filter_items = getattr(cls, "filter_items", None)
    if filter_items is not None:
        where = f"{layout._where}: {name}.filter_items({_describe(data)}, {listing.propname!r})"
        result = _user_call(where, filter_items, ui_list, context, data, listing.propname)
        try:
            flags, order = result
            flags, order = [_operator.index(f) for f in flags], [_operator.index(o) for o in order]
        except (TypeError, ValueError):
            raise UIDrawError(f"{where} must return two lists of ints (flags, new order), got {result!r}") from None
        if len(flags) not in (0, n) or len(order) not in (0, n):
            raise UIDrawError(f"{where} returned {len(flags)} flags and {len(order)} order indices for {n} items "
                              "(each must be 0 or one per item)")
        if order and sorted(order) != list(range(n)):
            raise UIDrawError(f"{where} returned a new order that is not a permutation of 0..{n - 1}: {order}")
    draw_filter = getattr(cls, "draw_filter", None)
    if draw_filter is not None:
        recording = Recording(f"{name}.draw_filter")
        sub = layout._child(where=f"{name}.draw_filter", sinks=layout._sinks + [recording])
        _user_call(f"{name}.draw_filter", draw_filter, ui_list, context, sub)
        listing.filter = recording
    shown = [i for i in range(n)
             if not flags or (flags[i] & UILST_FLT_ITEM and not flags[i] & UILST_FLT_ITEM_NEVER_SHOW)]
    if order:
        shown.sort(key=lambda i: order[i])
    draw_item = getattr(cls, "draw_item", None)
    for index in shown:
        item = listing.items[index]
        where = f"{name}.draw_item for item {index} ({_describe(item)}) of {_describe(data)}.{listing.propname}"
        recording = Recording(where)
        sub = layout._child(where=where, sinks=layout._sinks + [recording], item_index=index)
        if draw_item is None:  # Blender's default: the item's name
            sub.label(text=getattr(item, "name", "") or "")
        else:
            _user_call(where, draw_item, ui_list, context, sub, data, item, 0, active_data, listing.active_propname,
                       index, flags[index] if flags else 0)
        listing.rows.append(ListRow(index, item, recording))


# --------------------------------------------------------------------------------------------
# Drawing whole classes

def _context(context):
    return bpy.context if context is None else context


def _require_registered(cls, base):
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise TypeError(f"expected a {base.__name__} class, got {cls!r}")
    if not cls.is_registered:
        raise UIDrawError(f"{cls.__name__} is not registered")


def _poll(cls, context) -> bool:
    poll = getattr(cls, "poll", None)
    if poll is None:
        return True
    try:
        return bool(poll(context))
    except Exception as exc:
        exc.add_note(f"ui_harness: raised by {cls.__name__}.poll()")
        raise


def _root(title, context):
    recording = Recording(title)
    return recording, RecordingLayout([recording], title, context)


def draw_panel(panel_cls, context=None) -> Recording | None:
    """poll() the panel and its parents, then draw_header(), draw_header_preset() and draw()."""
    context = _context(context)
    _require_registered(panel_cls, bpy.types.Panel)
    name = panel_cls.bl_rna.identifier
    parent_id = getattr(panel_cls, "bl_parent_id", "")
    seen = {name}
    while parent_id:
        if parent_id in seen:
            raise UIDrawError(f"{name}: bl_parent_id makes a cycle at {parent_id!r}")
        seen.add(parent_id)
        parent = _registered_type(parent_id, bpy.types.Panel, f"{name}.bl_parent_id")
        if not _poll(parent, context):
            return None
        parent_id = getattr(parent, "bl_parent_id", "")
    if not _poll(panel_cls, context):
        return None
    recording, layout = _root(f"{name}.draw", context)
    stand_in = _StandIn(panel_cls, {"layout": layout, "bl_idname": name, "text": getattr(panel_cls, "bl_label", ""),
                                    "is_popover": False, "use_pin": False, "custom_data": None})
    options = getattr(panel_cls, "bl_options", set())
    if "HIDE_HEADER" not in options:
        for method in ("draw_header", "draw_header_preset"):
            func = getattr(panel_cls, method, None)
            if func is not None:
                header, header_layout = _root(f"{name}.{method}", context)
                stand_in.layout = header_layout
                _user_call(f"{name}.{method}", func, stand_in, context)
                if recording.header is None:
                    recording.header = header
                else:
                    recording.header.entries.extend(header.entries)
    stand_in.layout = layout
    draw = getattr(panel_cls, "draw", None)
    if draw is not None:
        _user_call(f"{name}.draw", draw, stand_in, context)
    return recording


def _draw_functions(cls):
    draw = getattr(cls, "draw", None)
    if draw is None:
        return []
    return list(getattr(draw, "_draw_funcs", None) or [draw])


def draw_menu(menu_cls, context=None) -> Recording | None:
    """poll() the menu, then call each of its draw functions (those appended too)."""
    context = _context(context)
    _require_registered(menu_cls, bpy.types.Menu)
    if not _poll(menu_cls, context):
        return None
    name = menu_cls.bl_rna.identifier
    recording, layout = _root(f"{name}.draw", context)
    stand_in = _StandIn(menu_cls, {"layout": layout, "bl_idname": name})
    for func in _draw_functions(menu_cls):
        default_context = layout.operator_context
        _user_call(f"{name}: {func.__qualname__}", func, stand_in, context)
        layout.operator_context = default_context
    return recording


def draw_header(header_cls, context=None) -> Recording:
    """A Header's draw functions."""
    context = _context(context)
    _require_registered(header_cls, bpy.types.Header)
    name = header_cls.bl_rna.identifier
    recording, layout = _root(f"{name}.draw", context)
    stand_in = _StandIn(header_cls, {"layout": layout, "bl_idname": name})
    for func in _draw_functions(header_cls):
        _user_call(f"{name}: {func.__qualname__}", func, stand_in, context)
    return recording


def draw_preferences(package_or_cls="blender_addon", context=None) -> Recording:
    """The add-on preferences' draw(), with `self` reading and writing the real preferences."""
    context = _context(context)
    package = package_or_cls.bl_idname if isinstance(package_or_cls, type) else package_or_cls
    addon = context.preferences.addons.get(package)
    if addon is None or addon.preferences is None:
        raise UIDrawError(f"the add-on {package!r} is not enabled or has no preferences")
    prefs = addon.preferences
    cls = type(prefs)
    recording, layout = _root(f"{cls.__name__}.draw", context)
    draw = getattr(cls, "draw", None)
    if draw is not None:
        _user_call(f"{cls.__name__}.draw", draw, _StandIn(cls, {"layout": layout}, wrapped=prefs), context)
    return recording


def draw_ui_list(list_cls, data, propname, active_data, active_propname, context=None, list_id="",
                 **options) -> Recording:
    """One template_list() of `list_cls` over `data.propname`, checked as in a panel; `options`
    set the list's attributes (filter_name, use_filter_sort_alpha, ...) before filter_items() and
    draw_item() run."""
    context = _context(context)
    _require_registered(list_cls, bpy.types.UIList)
    name = list_cls.bl_rna.identifier
    recording, layout = _root(f"template_list({name})", context)
    object.__setattr__(layout, "_list_options", options)
    layout.template_list(name, list_id, data, propname, active_data, active_propname)
    return recording


def draw_appended(owner_cls, func, context=None) -> Recording:
    """A draw function appended to a (Blender's) menu, header or panel, called as that class's `self`."""
    context = _context(context)
    recording, layout = _root(f"{owner_cls.__name__}+{func.__qualname__}", context)
    _user_call(f"{func.__qualname__} appended to {owner_cls.__name__}", func,
               _StandIn(owner_cls, {"layout": layout}), context)
    return recording


def draw_ui_class(cls, context=None) -> Recording | None:
    """Draw a registered Panel, Menu, Header or AddonPreferences class."""
    if issubclass(cls, bpy.types.Panel):
        return draw_panel(cls, context)
    if issubclass(cls, bpy.types.Menu):
        return draw_menu(cls, context)
    if issubclass(cls, bpy.types.Header):
        return draw_header(cls, context)
    if issubclass(cls, bpy.types.AddonPreferences):
        return draw_preferences(cls, context)
    if issubclass(cls, bpy.types.UIList):
        raise TypeError(f"{cls.__name__} is a UIList: draw it with draw_ui_list() or through a panel's template_list()")
    raise TypeError(f"not a UI class: {cls!r}")


_UI_BASES = ("Panel", "UIList", "Menu", "Header", "AddonPreferences")


def _in_package(cls_or_func, package: str) -> bool:
    module = getattr(cls_or_func, "__module__", "") or ""
    return module == package or module.startswith(package + ".")


def _subclasses(base):
    stack, seen = list(base.__subclasses__()), []
    while stack:
        cls = stack.pop(0)
        if cls not in seen:
            seen.append(cls)
            stack.extend(cls.__subclasses__())
    return seen


def registered_ui_classes(package: str = "blender_addon") -> list:
    """Every Panel, UIList, Menu, Header and AddonPreferences class defined in `package` (a
    module name prefix) that is registered now, in that order of kinds, then by name."""
    found = []
    for rank, base_name in enumerate(_UI_BASES):
        classes = [c for c in _subclasses(getattr(bpy.types, base_name))
                   if _in_package(c, package) and c.is_registered]
        found += sorted(set(classes), key=lambda c: c.bl_rna.identifier)
    return found


def appended_draw_functions(package: str = "blender_addon") -> list:
    """(owner class, function) for each draw function `package` appended or prepended to a
    registered menu, header or panel (e.g. `bpy.types.VIEW3D_MT_add.append(func)`)."""
    found = []
    for base_name in ("Menu", "Header", "Panel"):
        for cls in _subclasses(getattr(bpy.types, base_name)):
            draw = vars(cls).get("draw")
            funcs = getattr(draw, "_draw_funcs", None) if draw is not None else None
            if not funcs or not getattr(cls, "is_registered", False):
                continue
            found += [(cls, func) for func in funcs if _in_package(func, package) and (cls, func) not in found]
    return found


def draw_all(package: str = "blender_addon", context=None) -> dict:
    """Draw every registered Panel, Menu, Header and the preferences of `package`, and every draw
    function it appended to other menus; UILists are drawn by the panels' template_list().
    Returns {name: Recording, or None where a poll failed}."""
    context = _context(context)
    drawn = {}
    for cls in registered_ui_classes(package):
        if issubclass(cls, bpy.types.UIList):
            continue
        drawn[cls.bl_rna.identifier] = draw_ui_class(cls, context)
    for owner, func in appended_draw_functions(package):
        drawn[f"{owner.bl_rna.identifier}+{func.__module__}.{func.__qualname__}"] = draw_appended(owner, func, context)
    return drawn
