"""The rig in Blender: building it from a model, finding its parts, posing and keying.

Everything here works headless (no UI context): objects are found through the
context's view layer, and edit mode is entered only to make the bones.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import bpy
import numpy as np
from mathutils import Matrix, Vector

import reachpose

from . import frames, naming, rotation, skeleton
from .properties import EFFECTOR_PROPERTY, FRAME_PROPERTY, MODEL_PROPERTY, OFFSET_PROPERTY, Q_PROPERTY, TARGET_PROPERTIES

TARGET_SIZE = 0.03
"""Display size (m; scene units per units_per_metre) of the target empties' spheres."""


class RigError(Exception):
    """Something the rig needs is missing; the message names it."""


@dataclass(frozen=True)
class CompiledRig:
    model: reachpose.Model
    specs: tuple[skeleton.BoneSpec, ...]


@lru_cache(maxsize=16)
def _compile(model_json: str) -> CompiledRig:
    model = reachpose.Model.from_json(model_json)
    return CompiledRig(model, tuple(skeleton.bone_specs(model)))


def clear_cache() -> None:
    """Forgets the compiled models (unregister: no add-on state outlives it)."""
    _compile.cache_clear()


def units_per_metre(scene=None) -> float:
    """Blender units to the metre in `scene` (the context's): the inverse of its Unit Scale,
    so a scene modelled in millimetres (Unit Scale 0.001) gets a life-size human, 1000
    units tall per metre. The model, the engine and every miss reported stay in metres."""
    settings = (scene or bpy.context.scene).unit_settings
    if settings.system == 'NONE' or not settings.scale_length > 0.0:
        return 1.0
    return 1.0 / settings.scale_length


def is_rig(obj) -> bool:
    return obj is not None and obj.type == 'ARMATURE' and obj.reachpose.is_rig and MODEL_PROPERTY in obj


def compiled(rig) -> CompiledRig:
    """The rig's model (as stored on the rig, so a saved .blend keeps its body) and bones."""
    if MODEL_PROPERTY not in rig:
        raise RigError(f"'{rig.name}' is not a reachpose rig (no '{MODEL_PROPERTY}' property)")
    try:
        return _compile(rig[MODEL_PROPERTY])
    except ValueError as err:
        raise RigError(f"rig '{rig.name}': stored model is invalid: {err}") from err


def active_rig(context):
    """The active object if it is a reachpose rig, else the rig whose target empty or body
    mesh is active (so dragging a target keeps the panel and operators on its rig).

    A target first: one human's empty may be parented to another human (a box one carries
    and the other reaches for), and its parent was taken, solving the wrong human. Rigs
    of the whole scene: one in an excluded collection is found, and the operator's check
    names it, where "no active rig" did not."""
    obj = context.view_layer.objects.active
    if obj is None or is_rig(obj):
        return obj
    if obj.type != 'EMPTY' and is_rig(obj.parent):
        # The rig's body mesh (targets are empties): no scan of the scene on every redraw.
        return obj.parent
    for candidate in context.scene.objects:
        if is_rig(candidate) and any(target_object(candidate, e) == obj for e in TARGET_PROPERTIES):
            return candidate
    if is_rig(obj.parent):
        return obj.parent
    return None


def instanced_rigs(obj) -> list:
    """The reachpose rigs in the collection `obj` instances (an empty placing a linked
    asset's collection), else []."""
    if obj is None or obj.instance_type != 'COLLECTION' or obj.instance_collection is None:
        return []
    return [candidate for candidate in obj.instance_collection.all_objects if is_rig(candidate)]


# --- building ---------------------------------------------------------------------------

def add_human(context, model_name: str, name: str = "Human", posture: str = "standing", filepath: str | None = None):
    """The rig of built-in model `model_name`, or of the model file at `filepath` when given.

    posture: the legs of the body mesh, "standing" or "seated" (frame 0 is the origin either way).
    """
    model = reachpose.Model.from_file(filepath) if filepath else reachpose.Model.builtin(model_name)
    if not any(effector in model.effector_names for effector in TARGET_PROPERTIES):
        raise ValueError(
            f"model {model.name!r} has no right_hand or left_hand end-effector, the ones the rig's "
            f"target empties drive (its end-effectors: {', '.join(model.effector_names)})"
        )
    specs = skeleton.bone_specs(model)
    body = model.body_mesh(posture=posture)
    collection = context.collection or context.scene.collection
    if not collection.is_editable:
        # A collection linked from a library takes no new objects: as Blender's own Add menu
        # does then, the human goes into the scene's collection.
        collection = context.scene.collection

    active = context.view_layer.objects.active
    if active is not None and active.mode != 'OBJECT':
        with _acting_on(context, active):
            bpy.ops.object.mode_set(mode='OBJECT')

    name = free_rig_name(name, [e for e in TARGET_PROPERTIES if e in model.effector_names])
    armature = bpy.data.armatures.new(name)
    rig = bpy.data.objects.new(name, armature)
    collection.objects.link(rig)
    rig.show_in_front = True
    # Life-size in the scene's units; the feet stand on the 3D cursor; frame 0 (the
    # lumbosacral joint) is the origin.
    per_metre = units_per_metre(context.scene)
    rig.scale = (per_metre, per_metre, per_metre)
    vertices = frames.point_model_to_rig(body["positions"])
    feet = per_metre * float(vertices[:, 2].min())
    rig.location = Vector(context.scene.cursor.location) - Vector((0.0, 0.0, feet))
    try:
        _make_bones(context, rig, model, specs)
    except (RigError, RuntimeError) as err:  # RuntimeError: a mode switch refused
        # No boneless armature left behind.
        bpy.data.objects.remove(rig)
        bpy.data.armatures.remove(armature)
        raise RigError(f"could not make the bones of '{name}': {err}") from err

    settings = rig.reachpose
    settings.is_rig = True
    settings.model_name = model.name if filepath else model_name
    rig[MODEL_PROPERTY] = model.to_json()
    store_posture(rig, Q_PROPERTY, model.neutral)
    for dof in model.dof_names:
        settings.dofs.add().name = dof

    _add_body(rig, collection, model, specs, body, vertices)
    _add_targets(rig, collection, model)
    context.view_layer.update()
    return rig


def free_rig_name(base: str, effectors) -> str:
    """`base`, else `base.001`, `base.002`, ...: the first name for which the rig, its body
    and every `<rig>.target.<effector>` are all free object names, so the empties get
    exactly the contract's names and the name fallback cannot find a stale object (a
    deleted rig's leftover empties)."""

    def taken(name: str) -> bool:
        wanted = [name, naming.mesh_name(name), *(naming.target_name(name, e) for e in effectors)]
        return any(n in bpy.data.objects for n in wanted)

    name, number = base, 0
    while taken(name):
        number += 1
        name = f"{base}.{number:03d}"
    return name


def _acting_on(context, obj):
    """A context whose active and selected object is `obj`, for mode_set: it reads the
    context's active object, which does not follow a view layer given by temp_override
    (another scene than the window's), and switched the window's active object instead."""
    return context.temp_override(active_object=obj, object=obj, selected_objects=[obj], selected_editable_objects=[obj])


def _make_bones(context, rig, model, specs) -> None:
    """The rig's bones (made in edit mode, the rig the one selected and active object),
    each tagged with its model frame and end-effector."""
    armature = rig.data
    for obj in context.view_layer.objects.selected:
        obj.select_set(False)
    rig.select_set(True)
    context.view_layer.objects.active = rig
    with _acting_on(context, rig):
        bpy.ops.object.mode_set(mode='EDIT')
        for spec in specs:
            edit_bone = armature.edit_bones.new(spec.name)
            edit_bone.head = spec.head
            edit_bone.tail = spec.tail
            edit_bone.align_roll(Vector(spec.roll_axis))
            if spec.parent is not None:
                edit_bone.parent = armature.edit_bones[spec.parent]
        bpy.ops.object.mode_set(mode='OBJECT')
    missing = [spec.name for spec in specs if spec.name not in armature.bones]
    if missing:
        raise RigError(f"edit mode made no bone '{missing[0]}' ({len(missing)} of {len(specs)} missing)")

    for spec in specs:
        bone, pose_bone = armature.bones[spec.name], rig.pose.bones[spec.name]
        pose_bone.rotation_mode = 'QUATERNION'
        if spec.frame is not None:
            bone[FRAME_PROPERTY] = model.frame_names[spec.frame]
        if spec.offset_of is not None:
            bone[OFFSET_PROPERTY] = model.frame_names[spec.offset_of]
        if spec.effector is not None:
            bone[EFFECTOR_PROPERTY] = spec.effector
            pose_bone[EFFECTOR_PROPERTY] = spec.effector


def _add_targets(rig, collection, model) -> None:
    """A sphere empty per hand the model has, at the hand's neutral position, named
    ``<rig>.target.<effector>`` and held by the rig's target pointer."""
    hands = model.forward(model.neutral)
    matrix_world = model_frame_matrix(rig)
    for effector, prop in TARGET_PROPERTIES.items():
        if effector not in hands:
            continue
        empty = bpy.data.objects.new(naming.target_name(rig.name, effector), None)
        empty.empty_display_type = 'SPHERE'
        empty.empty_display_size = TARGET_SIZE * units_per_metre()
        empty.location = frames.model_point_to_world(matrix_world, hands[effector])
        collection.objects.link(empty)
        setattr(rig.reachpose, prop, empty)


def _add_body(rig, collection, model, specs, body, vertices) -> None:
    mesh = bpy.data.meshes.new(naming.mesh_name(rig.name))
    mesh.from_pydata(vertices.tolist(), [], body["triangles"].tolist())
    mesh.shade_smooth()
    mesh.update()
    obj = bpy.data.objects.new(naming.mesh_name(rig.name), mesh)
    collection.objects.link(obj)
    obj.parent = rig
    obj.matrix_parent_inverse = Matrix.Identity(4)
    modifier = obj.modifiers.new("Armature", 'ARMATURE')
    modifier.object = rig
    group_of_frame = skeleton.frame_of_vertex_group(model, specs)
    vertex_frames = body["vertex_frames"]
    for frame in np.unique(vertex_frames):
        group = obj.vertex_groups.get(group_of_frame[int(frame)]) or obj.vertex_groups.new(name=group_of_frame[int(frame)])
        group.add(np.flatnonzero(vertex_frames == frame).tolist(), 1.0, 'REPLACE')


# --- finding the parts ----------------------------------------------------------------

def _in_a_scene(obj) -> bool:
    """False for an object deleted from the scene but still in bpy.data: the 3D View's
    Delete leaves it there while the rig's pointer holds a user, as does unlinking it
    from every collection."""
    return obj is not None and obj.name in bpy.data.objects and bool(obj.users_scene)


def _find_target(rig, effector: str):
    """(the target empty or None, why it is missing)."""
    prop = TARGET_PROPERTIES.get(effector)
    pointed = getattr(rig.reachpose, prop) if prop else None
    if _in_a_scene(pointed):
        return pointed, ""
    name = naming.target_name(rig.name, effector)
    named = bpy.data.objects.get(name)
    # By name only an empty, as the pointers' poll takes: a mesh that happens to carry
    # the name is not a target.
    if _in_a_scene(named) and named.type == 'EMPTY':
        return named, ""
    gone = [obj.name for obj in (pointed, named) if obj is not None and obj.name in bpy.data.objects and not _in_a_scene(obj)]
    if gone:
        why = f"'{gone[0]}' is in no scene (deleted or unlinked from every collection)"
    elif named is not None:
        why = f"no pointer, and '{name}' is a {named.type.lower()} object, not an empty"
    else:
        why = f"no pointer and no object named '{name}'"
    return None, why


def target_object(rig, effector: str):
    """The target empty of an effector: by pointer first, by name as fallback (an empty
    only, the pointers' rule; a script may point them at any object); an object that is in
    no scene counts as missing."""
    return _find_target(rig, effector)[0]


def missing_target_error(rig, effector: str) -> RigError:
    why = _find_target(rig, effector)[1]
    return RigError(f"rig '{rig.name}': target empty of {effector} is missing ({why})")


def wanted_effectors(rig, model) -> list[str]:
    hands = rig.reachpose.hands
    wanted = {'BOTH': ["right_hand", "left_hand"], 'RIGHT': ["right_hand"], 'LEFT': ["left_hand"]}[hands]
    return [e for e in wanted if e in model.effector_names]


def model_frame_matrix(rig) -> np.ndarray:
    """Armature space -> world for the model frame as the root bone carries it.

    The root bone stands for model frame 0 and the spine hangs from it, so a posed root
    (the pelvis turned in pose mode, or moved by a constraint: Child Of a seat) moves the
    whole model: frame 0 in world is ``rig.matrix_world @ (root pose @ root rest^-1)``,
    with the root's evaluated pose (its channels and its constraints, as of the last
    view-layer update). Use with frames.world_point_to_model / model_point_to_world.
    """
    root = rig.pose.bones.get(naming.ROOT_BONE)
    if root is None:
        raise RigError(f"rig '{rig.name}' has no bone '{naming.ROOT_BONE}'")
    motion = np.array(root.matrix) @ frames.rigid_inverse(np.array(root.bone.matrix_local))
    return np.array(rig.matrix_world) @ motion


def _enabled_in_viewport(obj, view_layer) -> bool:
    """Blender's rule for an object the viewport evaluates: not disabled in viewports, and in
    a collection reached through layer collections none of which is excluded or disabled in
    viewports. (Hiding with the eye icon does not stop evaluation. An object reached only
    through a pointer, such as the rig's target property, is in the depsgraph too, but its
    transform is not kept up to date, so the depsgraph cannot tell.)"""
    if obj.hide_viewport:
        return False
    holders = set(obj.users_collection)

    def reached(layer_collection) -> bool:
        if layer_collection.exclude or layer_collection.collection.hide_viewport:
            return False
        return layer_collection.collection in holders or any(reached(c) for c in layer_collection.children)

    return reached(view_layer.layer_collection)


def check_evaluated(obj, what: str, in_a_scene: bool = False, view_layer=None) -> None:
    """Raises RigError unless the view layer evaluates `obj`. Blender brings matrix_world up
    to date only for what it evaluates: an object disabled in viewports (itself or through a
    collection) or in a collection excluded from the view layer keeps the matrix it last had,
    so a solve would reach where it was, not where it is, and report no miss. An armature
    in Edit Mode has no evaluated pose to measure the hands on. `view_layer`: the context's
    by default."""
    view_layer = view_layer or bpy.context.view_layer
    if not in_a_scene and not _in_a_scene(obj):  # (users_scene takes time in big files)
        raise RigError(f"{what} '{obj.name}' is in no scene (deleted or unlinked from every collection)")
    if obj.mode == 'EDIT':
        raise RigError(f"{what} '{obj.name}' is in Edit Mode: leave it (Tab) to pose it")
    if not _enabled_in_viewport(obj, view_layer):
        raise RigError(
            f"{what} '{obj.name}' is not evaluated in view layer '{view_layer.name}' (it or its "
            f"collection is disabled in viewports, or its collection is excluded), so its world "
            f"position is out of date: enable it"
        )


def check_editable(obj, what: str) -> None:
    """Raises RigError for linked data (from a library, or a system override): Blender lets
    a script write its pose and keys, but they are not saved and a reload drops them."""
    if not obj.is_editable:
        where = f"linked from library '{obj.library.filepath}'" if obj.library else "a non-editable library override"
        raise RigError(
            f"{what} '{obj.name}' is {where}, so it cannot be posed or keyed here: "
            f"make it a library override first (Object > Library Override > Make)"
        )


def target_empty(rig, effector: str, view_layer=None):
    """The target empty of an effector, checked: RigError if it is missing or not evaluated
    (in `view_layer`, the context's by default)."""
    obj = target_object(rig, effector)
    if obj is None:
        raise missing_target_error(rig, effector)
    # (target_object found it in a scene)
    check_evaluated(obj, f"target empty of {effector}", in_a_scene=True, view_layer=view_layer)
    return obj


def read_targets(rig, model, view_layer=None) -> dict[str, np.ndarray]:
    """Each wanted effector's target in the model frame (world -> rig object -> posed
    root -> model); the empties checked as target_empty does."""
    matrix_world = model_frame_matrix(rig)
    wanted = wanted_effectors(rig, model)
    if not wanted:
        hand = {'RIGHT': "right_hand", 'LEFT': "left_hand"}.get(rig.reachpose.hands, "right_hand or left_hand")
        raise RigError(
            f"rig '{rig.name}': Hands is {rig.reachpose.hands.title()}, but its model "
            f"{model.name!r} has no {hand} end-effector (its end-effectors: {', '.join(model.effector_names)})"
        )
    targets = {}
    for effector in wanted:
        obj = target_empty(rig, effector, view_layer)
        targets[effector] = frames.world_point_to_model(matrix_world, obj.matrix_world.translation)
    return targets


# How far (armature units) a bone's rest head or tail may lie from where its model puts it:
# float32 rounding, far below any edit.
_REST_TOLERANCE = 1e-4


def check_bones_present(rig, specs) -> None:
    """Raises RigError unless the rig has every bone of its model (the exports check this
    much: a file short of a bone, with extras describing the whole model)."""
    for spec in specs:
        if spec.name not in rig.pose.bones:
            # Rigs added by earlier builds had no bones for fixed offsets of frames with a
            # link of their own (the built-in models have none such).
            if spec.offset_of is not None:
                hint = "; it spans a fixed offset, which rigs added by earlier versions lack: add the human again"
            else:
                hint = " (renamed or deleted): name it back, or add the human again"
            raise RigError(f"rig '{rig.name}' has no bone '{spec.name}'{hint}")


def check_bones(rig, specs) -> None:
    """Raises RigError unless the rig has every bone of its model, at rest where the model
    puts it: the solve poses the bones by the model's frames in armature space, so a rig
    whose transform was applied to its bones (Ctrl+A) or whose bones were edited would be
    posed off its targets."""
    check_bones_present(rig, specs)
    for spec in specs:
        bone = rig.data.bones[spec.name]
        off = max(np.linalg.norm(np.array(bone.head_local) - spec.head), np.linalg.norm(np.array(bone.tail_local) - spec.tail))
        if off > _REST_TOLERANCE:
            raise RigError(
                f"rig '{rig.name}': bone '{spec.name}' is {1000 * off:.1f} mm from where its model puts it "
                f"at rest (a transform applied to the rig, Ctrl+A, or its bones edited): undo that, or "
                f"add the human again; move, turn and scale the rig object instead"
            )


# How far from 1 a posed bone's scale may be: float32 rounding, far below a scale anyone set.
_SCALE_TOLERANCE = 1e-6


def check_unscaled(rig, specs) -> None:
    """Raises RigError for a posed bone with a pose scale: posing writes location and
    rotation only (an animator's scale is theirs), and a scaled bone would carry the hands
    off where the solve put them."""
    for pose_bone in posed_bones(rig, specs):
        if max(abs(s - 1.0) for s in pose_bone.scale) > _SCALE_TOLERANCE:
            scale = ", ".join(f"{s:.4g}" for s in pose_bone.scale)
            raise RigError(
                f"rig '{rig.name}': bone '{pose_bone.name}' is scaled ({scale}) in its pose, which "
                f"would leave the hands off their targets: clear its scale (Alt+S in Pose Mode)"
            )


def check_placement(rig) -> None:
    """Raises RigError for a rig placed by other than a rotation, a translation and a scale
    along its own axes: flattened (a zero scale: a raw "Singular matrix" before), mirrored
    (a negative scale: its right hand reached the right target across its chest) or
    sheared (a parent scaled unevenly across a rotation: a distorted body). As pose-scene
    and the batch refuse such a seat."""
    linear = np.array(rig.matrix_world, dtype=np.float64)[:3, :3]
    lengths = np.linalg.norm(linear, axis=0)
    if not np.all(np.isfinite(linear)) or lengths.min() <= 1e-9 * max(lengths.max(), 1e-300):
        raise RigError(f"rig '{rig.name}' has a zero scale (or its parent has): give it a scale on every axis")
    if np.linalg.det(linear) < 0.0:
        raise RigError(
            f"rig '{rig.name}' is mirrored (a negative scale, its own or a parent's): its left and "
            f"right would swap; give it a positive scale"
        )
    axes = linear / lengths
    if np.abs(axes.T @ axes - np.eye(3)).max() > 1e-4:
        raise RigError(
            f"rig '{rig.name}' is sheared (a parent scaled unevenly across a rotation): its body "
            f"would be distorted; scale the parent evenly or unparent the rig"
        )


def stored_q(rig, model) -> np.ndarray:
    q = np.asarray(rig.get(Q_PROPERTY, []), dtype=np.float64)
    return q if q.shape == (model.dof_count,) else np.array(model.neutral)


# --- posing ---------------------------------------------------------------------------

def posed_bones(rig, specs):
    return [rig.pose.bones[s.name] for s in specs if s.frame is not None]


def apply_pose(rig, rig_data: CompiledRig, q, checked: bool = False) -> None:
    """Poses the bones to posture q from the engine's frame transforms (location and
    rotation; nothing else changes); does not key. `checked`: the caller has just run
    check_bones and check_unscaled (a solve's prepare)."""
    specs = rig_data.specs
    if not checked:
        check_bones(rig, specs)
        check_unscaled(rig, specs)
    bones = []
    for spec in specs:
        parent = rig.data.bones[spec.name].parent
        bones.append((spec.name, spec.frame, parent.name if parent else None))
    rest = {spec.name: np.array(rig.data.bones[spec.name].matrix_local) for spec in specs}
    bases = skeleton.pose_bases(rig_data.model, q, bones, rest)
    for spec in specs:
        if spec.frame is None:
            continue
        pose_bone = rig.pose.bones[spec.name]
        pose_bone.location = Matrix(bases[spec.name].tolist()).to_translation()
        # In the bone's own rotation mode (quaternion as built), so an animator's choice
        # of Euler, and their Euler keys, keep working.
        rotation.set_rotation(pose_bone, pose_bone.rotation_mode, bases[spec.name])
    store_posture(rig, Q_PROPERTY, q)


def store_posture(obj, name: str, q) -> None:
    """Stores posture `q` in custom property `name` of `obj`, flagged so that a library
    override of it saves its own (its locked joints are held at these angles): Blender
    keeps an override of an ID property only if the library's is flagged. Flagged at
    every write of local data, so a rig stored before the flag gets it at its next solve."""
    obj[name] = [float(v) for v in q]
    if obj.library is None and obj.override_library is None:
        obj.property_overridable_library_set(f'["{name}"]', True)


def effector_tails(rig, specs) -> dict[str, np.ndarray]:
    """World positions of the tails of the bones that end at end-effectors: the reach as
    the rig shows it (its evaluated pose, constraints included: call after a view-layer
    update)."""
    matrix_world = rig.matrix_world
    return {
        spec.effector: np.array(matrix_world @ rig.pose.bones[spec.name].tail)
        for spec in specs
        if spec.effector is not None
    }


def constrained_bones(rig) -> list[str]:
    """The rig's bones but the root with an enabled constraint: they can pull the posed
    bones off a posture (the root's constraints carry the model frame instead)."""
    return [
        b.name
        for b in rig.pose.bones
        if b.name != naming.ROOT_BONE and any(c.enabled and c.influence > 0.0 for c in b.constraints)
    ]


def keyed_channels(rig, specs) -> list[tuple[str, str]]:
    """(bone name, property) of every channel key_pose keys: each posed bone's location
    and its rotation in its rotation mode."""
    channels = []
    for pose_bone in posed_bones(rig, specs):
        channels.append((pose_bone.name, "location"))
        channels.append((pose_bone.name, rotation.data_path(pose_bone.rotation_mode)))
    return channels


def keyed_paths(rig, specs) -> set[str]:
    """The F-curve data paths key_pose keys."""
    return {rotation.bone_path(bone, prop) for bone, prop in keyed_channels(rig, specs)}


def action_fcurves(anim) -> list:
    """The F-curves of the action `anim` (an object's animation_data) plays: those of its
    slot from Blender 4.4 on (slotted actions), else the action's own (4.2, 4.3: no slots,
    and no channelbag helper)."""
    if not hasattr(anim, "action_slot"):
        return list(anim.action.fcurves)
    from bpy_extras import anim_utils

    channelbag = anim_utils.action_get_channelbag_for_slot(anim.action, anim.action_slot)
    return list(channelbag.fcurves) if channelbag is not None else []


def _curves_of(obj, paths: set[str]):
    """The F-curves of `obj`'s action whose data path is in `paths` (none without one)."""
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return []
    return [fcurve for fcurve in action_fcurves(anim) if fcurve.data_path in paths]


def subframe_keys(obj, paths: set[str], first: int, last: int) -> set[int]:
    """The scene frames f in first+1..last with a key strictly between f - 1 and f on
    `obj`'s F-curves whose data path is in `paths`: where a bake from `first` to `last` has
    keys of an earlier take to remove (remove_keys_between), found once, not every frame."""
    steps: set[int] = set()
    for fcurve in _curves_of(obj, paths):
        times = _scene_times(obj, _key_times(fcurve))
        inside = times[(times > first) & (times < last) & (times != np.floor(times))]
        steps.update(int(t) + 1 for t in np.floor(inside))
    return steps


def _key_times(fcurve) -> np.ndarray:
    co = np.empty(2 * len(fcurve.keyframe_points))
    fcurve.keyframe_points.foreach_get("co", co)
    return co[0::2]


def _scene_times(obj, action_times: np.ndarray) -> np.ndarray:
    """`obj`'s action times as scene frames: the same but in the NLA's tweak mode, where
    the action plays through its strip (offset, scaled, repeated), as keyframe_insert maps
    them. Compared as scene frames, a strip at 11 had its keys outside the bake removed and
    those inside kept."""
    anim = obj.animation_data
    if anim is None or not getattr(anim, "use_tweak_mode", False):
        return action_times
    return np.array([anim.nla_tweak_strip_time_to_scene(float(t)) for t in action_times])


def remove_keys_between(obj, paths: set[str], after: float, before: float) -> None:
    """Removes the keys strictly between scene frames `after` and `before` on `obj`'s
    F-curves whose data path is in `paths` (a bake's subframe keys between two frames it
    keys)."""
    for fcurve in _curves_of(obj, paths):
        times = _scene_times(obj, _key_times(fcurve))
        doomed = np.flatnonzero((times > after) & (times < before))
        points = fcurve.keyframe_points
        # By index, last first: a removal shifts the keys after it, so a key object taken
        # before it would point at its neighbour (or past the end).
        for i in reversed(doomed.tolist()):
            points.remove(points[i], fast=True)
        if doomed.size:
            fcurve.update()


def key_channels(obj, channels, frame: float, fast: bool = False) -> None:
    """Keys each (pose bone name, property) of `channels` on `obj` at `frame`.

    fast (a bake): into the F-curves the channels already have, without Blender
    recalculating a curve's handles on every key, as keyframe_insert does (a bake of N
    frames took time in N^2: 62 ms a frame after 1,400 frames); `update_keyed_curves`
    recalculates each once at the end. A channel with no F-curve yet goes through
    keyframe_insert, and so does every channel of an action that does not simply replace
    what lies under it: in the NLA's tweak mode (keyframe_insert maps the frames to the
    strip's), or blended (Combine, Add, ...) or at an influence below 1, where
    keyframe_insert keys the value that makes the blend come out at the pose (the posed
    values keyed as they were missed the targets by up to 1.2 m)."""
    anim = obj.animation_data
    curves = {}
    plain = (
        anim is not None
        and anim.action is not None
        and not anim.use_tweak_mode
        and anim.action_blend_type == 'REPLACE'
        and anim.action_influence == 1.0
    )
    if fast and plain:
        curves = {(fcurve.data_path, fcurve.array_index): fcurve for fcurve in action_fcurves(anim)}
    for bone, prop in channels:
        pose_bone = obj.pose.bones[bone]
        if curves:
            path = rotation.bone_path(bone, prop)
            values = getattr(pose_bone, prop)
            found = [curves.get((path, i)) for i in range(len(values))]
            if all(fcurve is not None for fcurve in found):
                for fcurve, value in zip(found, values):
                    fcurve.keyframe_points.insert(frame, value, options={'FAST'})
                continue
        pose_bone.keyframe_insert(prop, frame=frame, group=bone)


def update_keyed_curves(obj, paths: set[str]) -> None:
    """Sorts and recalculates the handles of `obj`'s F-curves whose data path is in
    `paths` (after key_channels(fast=True))."""
    for fcurve in _curves_of(obj, paths):
        fcurve.update()


def key_pose(rig, specs, frame: float) -> None:
    """Keys the posed bones' location and rotation (in each bone's rotation mode) on
    `frame` (a subframe too)."""
    key_channels(rig, keyed_channels(rig, specs), frame)
