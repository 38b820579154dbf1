"""Data the add-on keeps on a rig object (``obj.reachpose``) and on the scene."""

from __future__ import annotations

import json
import zlib

import bpy
import reachpose
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

# Effector name -> the pointer property holding its target empty.
TARGET_PROPERTIES = {"right_hand": "target_right", "left_hand": "target_left"}

MODEL_PROPERTY = "reachpose_model"
"""Custom property on the rig object: the model as reachpose-model/1 JSON."""
Q_PROPERTY = "reachpose_q"
"""Custom property on the rig object: the last posture applied (radians)."""
EFFECTOR_PROPERTY = "reachpose_effector"
"""Custom property on a bone that ends at an end-effector: the effector's name."""
FRAME_PROPERTY = "reachpose_frame"
"""Custom property on every bone that follows a model frame: the frame's name."""
OFFSET_PROPERTY = "reachpose_offset"
"""Custom property on a bone spanning a frame's fixed offset (parent origin to joint, moving
with the parent): the name of the frame whose joint it leads to."""


def _is_empty(_self, obj) -> bool:
    return obj.type == 'EMPTY'


def _is_armature(_self, obj) -> bool:
    return obj.type == 'ARMATURE' and not obj.reachpose.is_rig


def _live_changed(self, context) -> None:
    from . import live

    live.forget_targets()


_preset_items_held: list[tuple[str, str, str, str, int]] = []
"""The last items _preset_items returned. Blender keeps pointers to the strings of a
dynamic enum's items, so Python must hold them (bpy.props.EnumProperty's documented
caveat); emptied by unregister."""

_PRESET_NUMBERS = {"rigify_fk": 0, "rigify_metarig": 1}
"""A .blend stores an enum choice as its item's number: the presets that were the menu's
first items keep theirs (rigify_fk, the default, is 0), and every other preset's number is
its name's (so a preset added to the folder moves no one's choice)."""


def preset_number(name: str) -> int:
    return _PRESET_NUMBERS.get(name, 2 + zlib.crc32(name.encode()) % (2**31 - 3))


def _preset_items(_self, _context):
    from . import retarget

    items = [
        (name, name, f"retarget preset {path}", 'NONE', preset_number(name))
        for name, path in sorted(retarget.preset_paths().items())
    ]
    if items != _preset_items_held:
        _preset_items_held[:] = items
    return _preset_items_held


# Every setting of a rig can be changed on a library override of it (a linked asset's
# human): without the flag Blender saves no override of it, so a reopened file had the
# library's values back and the target pointers at the linked empties, not the override's.
OVERRIDABLE = {'LIBRARY_OVERRIDABLE'}


class ReachposeDof(bpy.types.PropertyGroup):
    # name (inherited): the model's dof name.
    locked: BoolProperty(name="Locked", description="Hold this joint at its current angle while solving", override=OVERRIDABLE)


class ReachposeRig(bpy.types.PropertyGroup):
    is_rig: BoolProperty(name="reachpose rig", default=False, override=OVERRIDABLE)
    model_name: StringProperty(name="Model", override=OVERRIDABLE)
    target_right: PointerProperty(name="Right hand target", type=bpy.types.Object, poll=_is_empty, override=OVERRIDABLE)
    target_left: PointerProperty(name="Left hand target", type=bpy.types.Object, poll=_is_empty, override=OVERRIDABLE)
    hands: EnumProperty(
        name="Hands",
        items=[
            ('BOTH', "Both", "Both hands reach their targets"),
            ('RIGHT', "Right", "Only the right hand reaches; the left is free"),
            ('LEFT', "Left", "Only the left hand reaches; the right is free"),
        ],
        default='BOTH',
        override=OVERRIDABLE,
    )
    live: BoolProperty(
        name="Live",
        description="Re-solve (without keying) whenever a target empty moves",
        default=False,
        update=_live_changed,
        override=OVERRIDABLE,
    )
    retarget_rig: PointerProperty(
        name="Pose rig",
        type=bpy.types.Object,
        poll=_is_armature,
        description="Another armature (Rigify) that solve and bake pose through the preset instead of this rig",
        override=OVERRIDABLE,
    )
    retarget_preset: EnumProperty(
        name="Preset", items=_preset_items, description="The mapping preset of the other armature", override=OVERRIDABLE
    )
    dofs: CollectionProperty(type=ReachposeDof, override=OVERRIDABLE)
    dof_index: IntProperty(override=OVERRIDABLE)
    status: StringProperty(name="Last status", default="", override=OVERRIDABLE)
    miss_right: FloatProperty(
        name="Right miss",
        unit='LENGTH',
        default=0.0,
        description="Last solve: world distance in the scene from the right hand bone's tail to its target empty",
        override=OVERRIDABLE,
    )
    miss_left: FloatProperty(
        name="Left miss",
        unit='LENGTH',
        default=0.0,
        description="Last solve: world distance in the scene from the left hand bone's tail to its target empty",
        override=OVERRIDABLE,
    )


def _model_tooltip(name: str) -> str:
    """The built-in model's own description, its first sentence (the model file is the one
    source of what each body is), else its model name."""
    model = reachpose.Model.builtin(name)
    description = json.loads(model.to_json()).get("description") or model.name
    return description.split(". ")[0].rstrip(".")


MODEL_ITEMS = [(name, name, _model_tooltip(name)) for name in reachpose.Model.builtin_names()] + [
    ('FILE', "From File", "A reachpose-model/1 file (Model File)")
]
"""The bodies Add Human offers: the engine's built-in models, or a model file."""


class ReachposeScene(bpy.types.PropertyGroup):
    model: EnumProperty(name="Model", items=MODEL_ITEMS, default='m50')
    model_file: StringProperty(
        name="Model File",
        subtype='FILE_PATH',
        description="A reachpose-model/1 JSON file, for Model From File",
    )


CLASSES = (ReachposeDof, ReachposeRig, ReachposeScene)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.reachpose = PointerProperty(type=ReachposeRig, override=OVERRIDABLE)
    bpy.types.Scene.reachpose = PointerProperty(type=ReachposeScene)


def unregister() -> None:
    del bpy.types.Scene.reachpose
    del bpy.types.Object.reachpose
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    _preset_items_held.clear()
