"""Helpers imported inside a bpy subprocess (see conftest.run_blender)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]

# The paper's three target sets, centimetres in model frame 0 (PAPER.md).
PAPER_SETS = {
    1: {"right_hand": (-41.7, -4.3, 38.7), "left_hand": (39.1, -4.4, 40.1)},
    2: {"right_hand": (-65.3, 44.7, -41.0), "left_hand": (39.4, -5.2, 40.6)},
    3: {"right_hand": (-41.3, 44.5, 60.9), "left_hand": (-36.4, 44.4, 63.8)},
}
TOLERANCE = 1e-3  # metres: every bpy-level check is "within 1 mm"


def start_from_source():
    """A factory-fresh Blender with the add-on registered from the source tree."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    sys.path.insert(0, str(REPO))
    import addon

    addon.register()
    return bpy, addon


def add_human(model: str = "m50"):
    import bpy

    assert bpy.ops.reachpose.add_human(model=model) == {'FINISHED'}
    return bpy.context.view_layer.objects.active


def add_human_and_metarig():
    """A human rig and Rigify's human meta-rig (the active object), Rigify enabled."""
    import bpy

    bpy.ops.preferences.addon_enable(module='rigify')
    human = add_human()
    bpy.ops.object.armature_human_metarig_add()
    return human, bpy.context.view_layer.objects.active


def new_active_collection(name: str = "People"):
    """A collection in the scene, made the active one: humans added go into it (a library
    asset's collection)."""
    import bpy

    collection = bpy.data.collections.new(name)
    bpy.context.scene.collection.children.link(collection)
    bpy.context.view_layer.active_layer_collection = bpy.context.view_layer.layer_collection.children[name]
    return collection


def link_from_a_saved_library(collection: str = "People"):
    """Saves the file as library.blend (in the working folder), starts an empty file and
    links collection `collection` from the library; returns the linked collection."""
    import os

    import bpy

    library = os.path.abspath("library.blend")
    bpy.ops.wm.save_as_mainfile(filepath=library)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with bpy.data.libraries.load(library, link=True) as (_source, linked):
        linked.collections = [collection]
    return linked.collections[0]


def pose_other_rig_for_paper_set(human, other, preset_name: str, number: int) -> dict[str, float]:
    """Places `human`'s empties at paper set `number` on `other` (through its fit), solves
    through the preset, and returns each hand bone's miss (m, world)."""
    import bpy
    import numpy as np
    from addon import retarget

    preset = retarget.load_preset(preset_name)
    bpy.context.view_layer.objects.active = human
    for effector, p_cm in PAPER_SETS[number].items():
        target(human, effector).location = retarget.target_model_to_world(other, preset, np.array(p_cm) / 100.0)
    assert bpy.ops.reachpose.solve(target_rig=other.name, preset=preset_name) == {'FINISHED'}
    update()
    tails = retarget.effector_points(other, preset)
    return {e: float(np.linalg.norm(tails[e] - np.array(target(human, e).matrix_world.translation))) for e in tails}


def model_of(rig):
    import reachpose

    return reachpose.Model.from_json(rig["reachpose_model"])


def target(rig, effector: str):
    import bpy

    return bpy.data.objects[f"{rig.name}.target.{effector}"]


def model_to_world(rig, p_model_m) -> tuple[float, float, float]:
    """Model frame -> armature space (x, -z, y) -> world, written out independently of the add-on."""
    from mathutils import Vector

    x, y, z = p_model_m
    return tuple(rig.matrix_world @ Vector((x, -z, y)))


def place_paper_set(rig, number: int) -> None:
    """Puts the target empties (world location; they must be unparented) at a paper set."""
    for effector, p_cm in PAPER_SETS[number].items():
        target(rig, effector).location = model_to_world(rig, np.array(p_cm) / 100.0)


def key_paper_sets(rig, sets: dict[int, int]) -> None:
    """Keys the target empties' locations at paper set `sets[frame]` on each frame: an
    animation of the targets to bake or follow."""
    import bpy

    for frame, number in sets.items():
        bpy.context.scene.frame_set(frame)
        place_paper_set(rig, number)
        for effector in ("right_hand", "left_hand"):
            target(rig, effector).keyframe_insert("location", frame=frame)


def update() -> None:
    import bpy

    bpy.context.view_layer.update()


def effector_tail_misses(rig) -> dict[str, float]:
    """World distance of each reachpose_effector bone's tail from its target empty."""
    update()
    misses = {}
    for pose_bone in rig.pose.bones:
        effector = pose_bone.bone.get("reachpose_effector")
        if effector is None:
            continue
        tail = rig.matrix_world @ pose_bone.tail
        misses[effector] = (tail - target(rig, effector).matrix_world.translation).length
    assert set(misses) == {"right_hand", "left_hand"}, misses
    return misses


def assert_reached(rig, scale: float = 1.0) -> None:
    misses = effector_tail_misses(rig)
    assert all(m < TOLERANCE * scale for m in misses.values()), misses


def assert_limits_held(rig) -> None:
    model = model_of(rig)
    q = np.array(rig["reachpose_q"])
    limits = model.dof_limits
    assert np.all(q >= limits[:, 0] - 1e-9) and np.all(q <= limits[:, 1] + 1e-9), q


def baked_take_in_the_nla(rig):
    """Bakes frames 1..20 (paper set 1 to set 3) and pushes that take down into an NLA
    strip at frame 1, leaving no active action. Returns (take, track, strip)."""
    import bpy

    key_paper_sets(rig, {1: 1, 20: 3})
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.reachpose.bake(frame_start=1, frame_end=20) == {'FINISHED'}
    anim = rig.animation_data
    take = anim.action
    track = anim.nla_tracks.new()
    strip = track.strips.new("take", 1, take)
    anim.action = None
    return take, track, strip


def channelbag_of(obj, action):
    """`action`'s channel bag for `obj`'s slot in it (its first slot by default)."""
    from bpy_extras import anim_utils

    anim = obj.animation_data
    slot = anim.action_slot if anim.action == action and anim.action_slot else action.slots[0]
    return anim_utils.action_get_channelbag_for_slot(action, slot)


def channelbag(rig):
    from bpy_extras import anim_utils

    anim = rig.animation_data
    if anim is None or anim.action is None:
        return None
    return anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot)


def keys(rig) -> dict[str, dict[float, float]]:
    """data_path[index] -> {frame: value} of every F-curve of the rig's action."""
    bag = channelbag(rig)
    if bag is None:
        return {}
    return {
        f"{fc.data_path}[{fc.array_index}]": {kp.co[0]: kp.co[1] for kp in fc.keyframe_points}
        for fc in bag.fcurves
    }


def posed_bone_names(rig) -> list[str]:
    return [b.name for b in rig.data.bones if "reachpose_frame" in b]


def assert_keyed_on(rig, frame: int) -> None:
    all_keys = keys(rig)
    for bone in posed_bone_names(rig):
        for prop, n in (("location", 3), ("rotation_quaternion", 4)):
            for i in range(n):
                path = f'pose.bones["{bone}"].{prop}[{i}]'
                assert frame in all_keys.get(path, {}), f"no key for {path} on frame {frame}"


def pose_snapshot(rig) -> list[list[float]]:
    update()
    return [list(np.array(pb.matrix).ravel()) for pb in rig.pose.bones]


def emit(result) -> None:
    print("RESULT " + json.dumps(result), flush=True)



class _WindowManager:
    """What a modal bake calls on the window manager, doing nothing (bpy has no window)."""

    def event_timer_add(self, *args, **kwargs):
        return "timer"

    def event_timer_remove(self, timer):
        pass

    def progress_begin(self, *args):
        pass

    def progress_update(self, *args):
        pass

    def progress_end(self):
        pass

    def modal_handler_add(self, operator):
        pass


def bake_context():
    """A context for a stand-in bake as a window gives one (made afresh after a load: it
    holds the current scene)."""
    import types

    import bpy

    return types.SimpleNamespace(window="window", window_manager=_WindowManager(), scene=bpy.context.scene,
                                 view_layer=bpy.context.view_layer, area=None)


def bake_stand_in(frame_start: int = 1, frame_end: int = 5):
    """The bake operator's methods on a plain object, so a test can drive invoke and modal
    (bpy runs no modal operators without a window); reports are printed and kept in
    `reports`."""
    import inspect
    import types

    from addon import operators

    methods = {n: f for n, f in vars(operators.REACHPOSE_OT_bake).items() if inspect.isfunction(f)}

    def init(self):
        self.frame_start, self.frame_end, self.target_rig, self.preset = frame_start, frame_end, "", ""
        self.properties = types.SimpleNamespace(is_property_set=lambda name: True)
        self.reports = []

    def report(self, kind, message):
        print("report", kind, message)
        self.reports.append((set(kind), message))

    return type("BakeStandIn", (), {**methods, "__init__": init, "report": report})()


def event(kind: str, ctrl: bool = False, shift: bool = False):
    import types

    return types.SimpleNamespace(type=kind, value='PRESS', ctrl=ctrl, shift=shift, oskey=False, alt=False)
