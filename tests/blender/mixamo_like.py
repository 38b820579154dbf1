"""A Mixamo-style armature built in bpy, as Blender's FBX importer brings a character from
Mixamo's auto-rigger: ``mixamorig:`` bone names, a T-pose, bones in centimetres in a Y-up
armature space (the figure facing +Z there), the object turned 90 degrees about X and
scaled 0.01. No Mixamo file ships here (nothing is fetched); the retarget preset is
authored on one of these and tested on others of other proportions, rolls and axes."""

from __future__ import annotations

import numpy as np

PREFIX = "mixamorig:"

# (bone, parent, head) in centimetres, Y up, the figure facing +Z, its left +X; a bone's
# tail is its first child's head unless given (the last entry).
_BONES = [
    ("Hips", None, (0.0, 99.0, 1.0)),
    ("Spine", "Hips", (0.0, 108.0, 0.5)),
    ("Spine1", "Spine", (0.0, 120.0, 0.0)),
    ("Spine2", "Spine1", (0.0, 133.0, -0.5)),
    ("Neck", "Spine2", (0.0, 149.0, -1.0)),
    ("Head", "Neck", (0.0, 158.0, 1.0)),
    ("HeadTop_End", "Head", (0.0, 176.0, 1.0)),
]
_ARM = [("Shoulder", (6.0, 143.0, -1.0)), ("Arm", (17.0, 144.0, -2.0)), ("ForeArm", (44.0, 144.0, -2.0)), ("Hand", (70.0, 144.0, -1.0))]
_HAND_TAIL = (79.0, 144.0, -1.0)
_LEG = [("UpLeg", (9.0, 93.0, 0.0)), ("Leg", (9.0, 51.0, 1.0)), ("Foot", (9.0, 8.0, -3.0)), ("ToeBase", (9.0, 1.0, 10.0))]
_TOE_END = (9.0, 1.0, 18.0)


def _drop(point, shoulder, sign: float, degrees: float):
    """`point` turned about the shoulder joint, in the frontal plane, by `degrees` down."""
    a = np.radians(degrees) * -sign
    c, s = np.cos(a), np.sin(a)
    x, y = point[0] - shoulder[0], point[1] - shoulder[1]
    return np.array((shoulder[0] + c * x - s * y, shoulder[1] + s * x + c * y, point[2]))


def _layout(arm_scale: float, spine_scale: float, arm_drop: float = 0.0):
    """(name, parent, head, tail) in centimetres, Y up: the spine's heights above the hips
    scaled by spine_scale, each arm's lengths from its clavicle by arm_scale, the arms
    turned arm_drop degrees down from the T-pose about the shoulder (45: an A-pose)."""
    entries = []
    for name, parent, head in _BONES:
        x, y, z = head
        entries.append([name, parent, np.array((x, 99.0 + (y - 99.0) * spine_scale, z))])
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        parent = "Spine2"
        base = None
        for part, (x, y, z) in _ARM + [("_tail", _HAND_TAIL)]:
            point = np.array((sign * x, 99.0 + (y - 99.0) * spine_scale, z))
            if base is None:
                base = point
            else:
                point = base + (point - base) * arm_scale
            if part not in ("Shoulder", "Arm"):
                shoulder = next(e[2] for e in entries if e[0] == f"{side}Arm")
                point = _drop(point, shoulder, sign, arm_drop)
            if part != "_tail":
                entries.append([f"{side}{part}", parent, point])
                parent = f"{side}{part}"
            else:
                entries.append([None, parent, point])
        parent = "Hips"
        for part, (x, y, z) in _LEG + [("_tail", _TOE_END)]:
            point = np.array((sign * x, y, z))
            if part != "_tail":
                entries.append([f"{side}{part}", parent, point])
                parent = f"{side}{part}"
            else:
                entries.append([None, parent, point])
    heads = {e[0]: e[2] for e in entries if e[0]}
    tails = {}
    for name, parent, point in entries:
        if parent is not None and parent not in tails:
            tails[parent] = point
    tails.setdefault("HeadTop_End", heads["HeadTop_End"] + np.array((0.0, 10.0, 0.0)))
    return [(name, parent, heads[name], tails[name]) for name, parent, _ in entries if name]


def add(context, name: str = "mixamo", y_up: bool = True, arm_scale: float = 1.0, spine_scale: float = 1.0, roll: float = 0.0, arm_drop: float = 0.0):
    """Adds the armature object and returns it. y_up: as the FBX importer makes it (Y-up
    armature space, the object turned 90 degrees about X and scaled 0.01); else Z-up
    armature space in metres, facing -Y (as Blender builds rigs). roll: every bone's roll
    (radians): bone rolls differ between rigs and must not matter. arm_drop: degrees the
    arms rest below the T-pose."""
    import bpy

    armature = bpy.data.armatures.new(name)
    rig = bpy.data.objects.new(name, armature)
    context.scene.collection.objects.link(rig)
    for obj in context.view_layer.objects.selected:
        obj.select_set(False)
    context.view_layer.objects.active = rig
    rig.select_set(True)
    bpy.ops.object.mode_set(mode='EDIT')
    for bone, parent, head, tail in _layout(arm_scale, spine_scale, arm_drop):
        if not y_up:  # Y-up cm -> Blender's Z-up metres, facing -Y
            head, tail = np.array((head[0], -head[2], head[1])) / 100.0, np.array((tail[0], -tail[2], tail[1])) / 100.0
        edit = armature.edit_bones.new(PREFIX + bone)
        edit.head, edit.tail = tuple(head), tuple(tail)
        edit.roll = roll
        if parent is not None:
            edit.parent = armature.edit_bones[PREFIX + parent]
            edit.use_connect = bool(np.allclose(armature.edit_bones[PREFIX + parent].tail, edit.head))
    bpy.ops.object.mode_set(mode='OBJECT')
    if y_up:
        rig.rotation_euler = (np.pi / 2, 0.0, 0.0)
        rig.scale = (0.01, 0.01, 0.01)
    for pose_bone in rig.pose.bones:
        pose_bone.rotation_mode = 'QUATERNION'
    context.view_layer.update()
    return rig
