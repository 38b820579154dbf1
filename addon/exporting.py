"""glTF and USD through Blender's own exporters, with the settings that keep the
armature, the skin and the keyed animation, and the rest pose (the model's neutral
posture) as the bind pose."""

from __future__ import annotations

import math

import bpy

from . import rig as rigmod


def _objects_to_export(rig) -> list:
    objects = [rig]
    objects.extend(rig.children_recursive)
    return objects


def _parents(obj) -> list:
    """The objects `obj` hangs from, nearest first."""
    chain = []
    while obj.parent is not None:
        obj = obj.parent
        chain.append(obj)
    return chain


def gltf_parents(context, rig) -> tuple[list, list]:
    """The rig's parents the glTF export takes (nearest first, up to the first the view
    layer cannot select: excluded or in a collection disabled in viewports), and those
    it leaves out, whose motion the file then lacks (as it did before parents were
    exported; an excluded parent had made the export an error)."""
    parents = _parents(rig)
    view_layer = context.view_layer
    for k, parent in enumerate(parents):
        if parent.name not in view_layer.objects or any(c.hide_viewport for c in parent.users_collection):
            return parents[:k], parents[k:]
    return parents, []


def check_bones(rig) -> None:
    """RigError when a bone of the model is gone (renamed or deleted): the file would have
    a skeleton short of it (Blender's exporter even adds a made-up bone for its vertex
    group) while its extras describe the whole model; or for an invalid stored model."""
    rigmod.check_bones_present(rig, rigmod.compiled(rig).specs)


class ExportError(Exception):
    """An object to export that the exporters would leave out; the message names it."""


class _Selection:
    """Selects exactly the given objects for an exporter, then restores the user's selection.

    The exporters take selected objects only, and Blender does not select a hidden one:
    an object hidden (eye icon) or disabled in viewports is shown for the export and hidden
    again after. One it still cannot select (its collection is disabled in viewports or excluded)
    is an ExportError, raised before anything is changed."""

    def __init__(self, context, objects) -> None:
        self.context, self.objects = context, objects

    def __enter__(self):
        view_layer = self.context.view_layer
        for obj in self.objects:
            if obj.name not in view_layer.objects:
                raise ExportError(
                    f"'{obj.name}' cannot be exported: it is in no collection of view layer "
                    f"'{view_layer.name}' (its collection is excluded)"
                )
        self.saved = [obj for obj in view_layer.objects if obj.select_get()]
        self.active = view_layer.objects.active
        self.hidden = [(obj, obj.hide_get(), obj.hide_viewport) for obj in self.objects]
        for obj in self.objects:
            obj.hide_viewport = False
            obj.hide_set(False)
        for obj in self.saved:
            obj.select_set(False)
        for obj in self.objects:
            obj.select_set(True)
        unselectable = [obj.name for obj in self.objects if not obj.select_get()]
        if unselectable:
            self.__exit__()
            raise ExportError(
                f"'{unselectable[0]}' cannot be exported: view layer '{view_layer.name}' cannot "
                f"select it (its collection is disabled in viewports)"
            )
        view_layer.objects.active = self.objects[0]
        return self

    def __exit__(self, *_exc) -> None:
        view_layer = self.context.view_layer
        for obj, hidden, disabled in self.hidden:
            obj.hide_viewport = disabled
            obj.hide_set(hidden)
        for obj in view_layer.objects:
            obj.select_set(obj in self.saved)
        view_layer.objects.active = self.active


class _PostureAsAction:
    """Keys the rig's current posture into a temporary action when it has none, and removes
    that action after. glTF holds a pose only as animation (its nodes' own transforms are
    the rest pose), so a posture solved without keys (live mode, Solve with Key off) would
    be exported as the neutral one; USD writes the current pose either way."""

    def __init__(self, context, rig) -> None:
        self.context, self.rig = context, rig

    def __enter__(self):
        anim = self.rig.animation_data
        self.action = None
        self.had_animation_data = anim is not None
        if anim is not None and anim.action is not None:
            return anim.action
        # An action of our own, assigned before keying: left to itself, keying may add a
        # slot to an action another datablock of the rig already has (its armature's).
        self.action = bpy.data.actions.new(f"{self.rig.name} posture")
        self.rig.animation_data_create().action = self.action
        rigmod.key_pose(self.rig, rigmod.compiled(self.rig).specs, self.context.scene.frame_current)
        return self.action

    def __exit__(self, *_exc) -> None:
        if self.action is None:
            return
        self.rig.animation_data.action = None
        bpy.data.actions.remove(self.action)
        if not self.had_animation_data:
            self.rig.animation_data_clear()


def export_gltf(context, rig, filepath: str, whole_scene: bool = False) -> set[str]:
    """The rig's active action only: one glTF animation, named after the action. ('ACTIONS'
    mode would add every stored action the armature can play, and NLA tracks, as
    animations of their own; 'ACTIVE_ACTIONS' takes the assigned actions alone, merged
    into one animation, which for the rig and its children is the rig's keyed action.)
    A rig with no action is exported with its current posture as a one-frame animation.
    A rig hanging from other objects (a car, a cart) is exported with them: the glTF
    exporter writes the transforms and motion of exported objects only, and the human
    stood still where Blender showed it moving (USD writes a parent's transforms)."""
    check_bones(rig)
    fmt = 'GLTF_SEPARATE' if filepath.lower().endswith(".gltf") else 'GLB'
    objects = _objects_to_export(rig) + gltf_parents(context, rig)[0]
    with _Selection(context, objects), _PostureAsAction(context, rig) as action:
        return bpy.ops.export_scene.gltf(
            filepath=filepath,
            export_format=fmt,
            use_selection=not whole_scene,
            export_yup=True,
            export_apply=False,  # applying the armature modifier would bake the pose into the mesh
            export_skins=True,
            export_animations=True,
            export_animation_mode='ACTIVE_ACTIONS',
            export_nla_strips_merged_animation_name=action.name,
            export_force_sampling=True,
            export_rest_position_armature=True,  # the neutral posture is the bind pose
            export_reset_pose_bones=True,
            export_def_bones=False,
            export_leaf_bone=False,
            export_optimize_animation_size=False,  # keep every keyed frame
            # The rig's model and posture, and each bone's frame, as node extras: the file
            # says which body it holds (the batch recognises it in a scene).
            export_extras=True,
            export_cameras=whole_scene,
            export_lights=whole_scene,
        )


class _FrameRange:
    """The scene's frame range set to `frames` (first, last) while exporting, then
    restored (None: left as it is). The USD exporter writes the scene's range only: a bake
    outside it had no time samples, and one posture was a clip of 250 frames."""

    def __init__(self, scene, frames) -> None:
        self.scene, self.frames = scene, frames

    def __enter__(self):
        scene = self.scene
        self.saved = (scene.frame_start, scene.frame_end)
        if self.frames is not None:
            scene.frame_start, scene.frame_end = self.frames
        return self

    def __exit__(self, *_exc) -> None:
        self.scene.frame_start, self.scene.frame_end = self.saved


def keyed_range(rig):
    """The frames (first, last) of the rig's active action's keys, or None without one."""
    anim = rig.animation_data
    if anim is None or anim.action is None:
        return None
    first, last = anim.action.frame_range
    return math.floor(first), math.ceil(last)


def _usd_range(scene, rig, whole_scene: bool):
    """The frames a USD export writes: the rig's keys, as glTF takes the rig's action (with
    Whole Scene, the scene's range widened to hold them, for the other objects' motion)."""
    keyed = keyed_range(rig)
    if keyed is None or not whole_scene:
        return keyed
    return min(scene.frame_start, keyed[0]), max(scene.frame_end, keyed[1])


def export_usd(context, rig, filepath: str, whole_scene: bool = False) -> set[str]:
    check_bones(rig)
    frames = _usd_range(context.scene, rig, whole_scene)
    with _Selection(context, _objects_to_export(rig)), _FrameRange(context.scene, frames):
        return bpy.ops.wm.usd_export(
            filepath=filepath,
            selected_objects_only=not whole_scene,
            export_animation=True,
            export_armatures=True,
            only_deform_bones=False,
            export_materials=True,
            export_custom_properties=False,  # the model JSON is for Blender, not for USD viewers
            evaluation_mode='RENDER',
        )
