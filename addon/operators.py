"""Operators: properties -> one call -> self.report. All work headless."""

from __future__ import annotations

import os
import traceback

import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from . import exporting, live, retarget, skeleton, solving
from . import rig as rigmod
from .properties import MODEL_ITEMS


def _rig_or_report(op, context, edit: bool = True):
    """The active rig, or None with an ERROR report; with `edit`, also None for a rig that
    cannot be changed (linked from a library)."""
    rig = rigmod.active_rig(context)
    if rig is None:
        op.report({'ERROR'}, _no_rig_message(context.view_layer.objects.active))
        return None
    if edit:
        try:
            rigmod.check_editable(rig, "rig")
        except rigmod.RigError as err:
            op.report({'ERROR'}, str(err))
            return None
    return rig


def _no_rig_message(active) -> str:
    held = rigmod.instanced_rigs(active)
    if not held:
        return "no active reachpose rig (select the armature made by Add Human)"
    # An instance of a collection holding a human (a linked asset): its rig is not in the
    # scene to be posed.
    collection = active.instance_collection
    names = ("rigs " if len(held) > 1 else "rig ") + ", ".join(f"'{rig.name}'" for rig in held)
    if collection.library is not None:
        return (
            f"'{active.name}' is an instance of collection '{collection.name}' linked from library "
            f"'{collection.library.filepath}', holding reachpose {names}: make a library override "
            f"of it to pose it (Object > Library Override > Make)"
        )
    return (
        f"'{active.name}' is an instance of collection '{collection.name}', holding reachpose "
        f"{names}: select the rig itself to pose it"
    )


def _report_outcome(op, outcome: solving.Outcome, prefix: str = "") -> None:
    if outcome.reached:
        op.report({'INFO'}, f"{prefix}{outcome.describe()}")
    elif outcome.off_target:
        op.report({'WARNING'}, f"{prefix}{outcome.describe()}")
    else:
        op.report({'WARNING'}, f"{prefix}target out of reach, closest posture applied: {outcome.describe()}")


class REACHPOSE_OT_add_human(bpy.types.Operator):
    """Add a digital human rig with its body mesh and two hand target empties"""

    bl_idname = "reachpose.add_human"
    bl_label = "Add Human"
    bl_options = {'REGISTER', 'UNDO'}

    model: EnumProperty(name="Model", items=MODEL_ITEMS, default='m50')
    filepath: StringProperty(
        name="Model File",
        subtype='FILE_PATH',
        description="A reachpose-model/1 JSON file, read when Model is From File",
    )
    posture: EnumProperty(
        name="Legs",
        items=[('standing', "Standing", "Standing legs"), ('seated', "Seated", "Seated legs (the thighs forward)")],
        default='standing',
    )

    def execute(self, context):
        filepath = None
        if self.model == 'FILE':
            if not self.filepath:
                self.report({'ERROR'}, "Model is From File, but no Model File is given")
                return {'CANCELLED'}
            filepath = bpy.path.abspath(self.filepath)
        try:
            rig = rigmod.add_human(context, self.model, posture=self.posture, filepath=filepath)
        except (ValueError, OSError, rigmod.RigError) as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"added '{rig.name}' ({rig.reachpose.model_name})")
        return {'FINISHED'}


class REACHPOSE_OT_solve(bpy.types.Operator):
    """Solve the posture reaching the target empties and key it on the current frame"""

    bl_idname = "reachpose.solve"
    bl_label = "Solve"
    bl_options = {'REGISTER', 'UNDO'}

    warm_start: BoolProperty(
        name="Warm start",
        default=True,
        description="Start from the last posture (a target more than 5 cm from where it holds the hand is also solved from neutral, and the better answer kept; not with locked joints)",
    )
    key: BoolProperty(name="Key", default=True, description="Key the posed bones on the current frame")
    target_rig: StringProperty(name="Pose rig", description="Pose this armature through the preset instead of the rig (default: the rig's setting)")
    preset: StringProperty(name="Preset", description="Retarget preset name (default: the rig's setting)")

    def execute(self, context):
        rig = _rig_or_report(self, context)
        if rig is None:
            return {'CANCELLED'}
        context.view_layer.update()  # targets moved by script need their world matrices
        try:
            job = solving.prepare_retarget(context, rig, self.target_rig, self.preset)
            outcome = solving.solve(rig, job, warm_start=self.warm_start, context=context, reconsider=True)
        except solving.SOLVE_ERRORS as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        if self.key:
            # On the frame the targets were read at, a subframe included.
            solving.key(rig, job, context.scene.frame_current + context.scene.frame_subframe)
        context.view_layer.update()
        _report_outcome(self, outcome)
        return {'FINISHED'}


POSTURE_JUMP = 0.5
"""The largest turn of a joint (radians) between two baked frames that a bake does not
report: each frame starts from the last, so the posture follows one local optimum, until
that optimum ends (a fold: a target's path over the head and behind the shoulder turned the
shoulder by 1.46 rad in one frame, at 60 frames as at 1,200)."""


class _BakeObjectGone(Exception):
    """The rig a modal bake poses is no longer in the file (undone or deleted meanwhile)."""


# The modal bakes under way. Their keys go in without handle updates until the bake ends
# (rig.key_channels); a file saved meanwhile (Ctrl+S) gets the curves made whole first.
_running_bakes: list = []


@persistent
def _settle_running_bakes(*_args) -> None:
    for bake in list(_running_bakes):
        try:
            bake._settle_keys()
        except ReferenceError:  # an operator Blender freed without ending it
            _running_bakes.remove(bake)


class REACHPOSE_OT_bake(bpy.types.Operator):
    """Solve and key every frame of a range, each warm-started from the previous one"""

    bl_idname = "reachpose.bake"
    bl_label = "Bake Reach"
    bl_options = {'REGISTER', 'UNDO'}

    frame_start: IntProperty(name="Start", default=1)
    frame_end: IntProperty(name="End", default=250)
    target_rig: StringProperty(name="Pose rig", description="Pose this armature through the preset instead of the rig (default: the rig's setting)")
    preset: StringProperty(name="Preset", description="Retarget preset name (default: the rig's setting)")

    def _begin(self, context) -> bool:
        scene = context.scene
        # The range the timeline plays: the preview range when it is on, as Blender's own
        # Bake Action takes it.
        preview = scene.use_preview_range
        if not self.properties.is_property_set("frame_start"):
            self.frame_start = scene.frame_preview_start if preview else scene.frame_start
        if not self.properties.is_property_set("frame_end"):
            self.frame_end = scene.frame_preview_end if preview else scene.frame_end
        if self.frame_end < self.frame_start:
            self.report({'ERROR'}, f"bake range {self.frame_start}..{self.frame_end} is empty")
            return False
        rig = _rig_or_report(self, context)
        if rig is None:
            return False
        try:
            job = solving.prepare_retarget(context, rig, self.target_rig, self.preset)
            if job is None:
                solving.prepare(rig, context)
        except solving.SOLVE_ERRORS as err:
            self.report({'ERROR'}, str(err))
            return False
        # Names, not the objects: between two modal steps the user may undo, which
        # replaces the objects (a Python reference to the old one would dangle).
        self.rig_name = rig.name
        self.target_name = job.target.name if job is not None else None
        self.retarget = (job.preset, job.model) if job is not None else None
        self.dof_names = list((job.model if job is not None else rigmod.compiled(rig).model).dof_names)
        keyed_object, self.keyed_paths = solving.keyed(rig, job)
        self.subframe_steps = rigmod.subframe_keys(keyed_object, self.keyed_paths, self.frame_start, self.frame_end)
        self.original_frame = (scene.frame_current, scene.frame_subframe)
        self.frames = list(range(self.frame_start, self.frame_end + 1))
        self.done = 0
        self.q = None
        self.unreached: list[tuple[int, float]] = []
        self.jumps: list[tuple[int, float, int]] = []  # (frame, turn, DOF index)
        return True

    def _look_up(self):
        """(rig, retarget job or None) for this step, found again by name."""
        rig = bpy.data.objects.get(self.rig_name)
        if not rigmod.is_rig(rig):
            raise _BakeObjectGone(f"rig '{self.rig_name}' is gone (deleted, or undone)")
        if self.retarget is None:
            return rig, None
        target = bpy.data.objects.get(self.target_name)
        if target is None:
            raise _BakeObjectGone(f"rig to pose '{self.target_name}' is gone (deleted, or undone)")
        return rig, solving.RetargetJob(rig, target, *self.retarget)

    def _step(self, context) -> None:
        rig, job = self._look_up()
        frame = self.frames[self.done]
        context.scene.frame_set(frame)
        outcome = solving.solve(rig, job, warm_start=True, initial=self.q, context=context)
        if self.done > 0 and frame in self.subframe_steps:
            # The bake owns its range on the channels it keys: subframe keys there from
            # before would pull the motion between its frames.
            rigmod.remove_keys_between(job.target if job else rig, self.keyed_paths, frame - 1, frame)
        solving.key(rig, job, frame, fast=True)
        if self.q is not None:
            turns = np.abs(outcome.q - self.q)
            dof = int(turns.argmax())
            if turns[dof] > POSTURE_JUMP:
                self.jumps.append((frame, float(turns[dof]), dof))
        self.q = outcome.q
        if not outcome.reached:
            self.unreached.append((frame, outcome.miss, outcome.off_target))
        self.done += 1

    def _settle_keys(self) -> None:
        """The curves of the frames keyed so far made whole (see rig.key_channels)."""
        keyed = bpy.data.objects.get(self.target_name or self.rig_name)
        if keyed is not None:
            rigmod.update_keyed_curves(keyed, self.keyed_paths)

    def _restore_frame(self, context) -> None:
        """Every end of a bake: its keys' curves made whole, then the frame it started on."""
        self._settle_keys()
        frame, subframe = self.original_frame
        context.scene.frame_set(frame, subframe=subframe)

    def _ended(self) -> set[str]:
        """What a bake that stopped early returns: FINISHED once it keyed a frame, so
        Blender pushes an undo step for those keys (after CANCELLED, Ctrl+Z would undo
        the user's previous action along with them)."""
        return {'FINISHED'} if self.done else {'CANCELLED'}

    def _finish(self, context, cancelled: bool = False) -> set[str]:
        self._restore_frame(context)
        last_baked = self.frames[self.done - 1] if self.done else self.frame_start - 1
        summary = f"baked frames {self.frame_start}..{last_baked}"
        if cancelled:
            self.report({'WARNING'}, f"bake cancelled after {self.done} of {len(self.frames)} frames; {summary}")
            return self._ended()
        warnings = []
        if self.jumps:
            frame, turn, dof = max(self.jumps, key=lambda jump: jump[1])
            frames = ", ".join(str(f) for f, _turn, _dof in self.jumps[:5]) + (", ..." if len(self.jumps) > 5 else "")
            warnings.append(
                f"the posture jumps on frames {frames} (by up to {turn:.2f} rad, {self.dof_names[dof]} on "
                f"frame {frame}): the local optimum the frames followed ends there"
            )
        if self.unreached:
            worst = max(miss for _f, miss, _off in self.unreached)
            # A converged frame whose posed rig missed (a constraint, a retargeted rig's
            # bones) was in reach: say which kind the frames were.
            posed_off = sum(1 for _f, _miss, off in self.unreached if off)
            kinds = []
            if len(self.unreached) > posed_off:
                kinds.append(f"{len(self.unreached) - posed_off} frames out of reach, closest postures keyed")
            if posed_off:
                kinds.append(f"{posed_off} frames whose posed hands are not where the solve put them")
            warnings.append(f"{'; '.join(kinds)} (worst miss {1000 * worst:.1f} mm)")
        if warnings:
            self.report({'WARNING'}, "; ".join([summary, *warnings]))
        else:
            self.report({'INFO'}, summary)
        return {'FINISHED'}

    def execute(self, context):
        if not self._begin(context):
            return {'CANCELLED'}
        live.pause(True)
        try:
            while self.done < len(self.frames):
                self._step(context)
                print(f"reachpose bake: frame {self.frames[self.done - 1]} ({self.done}/{len(self.frames)})", flush=True)
        except solving.SOLVE_ERRORS as err:
            self.report({'ERROR'}, f"frame {self.frames[self.done]}: {err}")
            self._restore_frame(context)
            return self._ended()
        except BaseException:
            # A bug, or KeyboardInterrupt in the bpy module: the frames keyed so far still
            # get whole curves (and the user's frame) before it goes on up.
            self._restore_frame(context)
            raise
        finally:
            live.pause(False)
        return self._finish(context)

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        if not self._begin(context):
            return {'CANCELLED'}
        wm = context.window_manager
        self.timer = wm.event_timer_add(0.001, window=context.window)
        wm.progress_begin(0, len(self.frames))
        wm.modal_handler_add(self)
        live.pause(True)
        _running_bakes.append(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        wm = context.window_manager
        if event.type == 'ESC':
            return self._end_modal(context, cancelled=True)
        if event.type in {'Z', 'Y'} and (event.ctrl or event.oskey):
            return {'RUNNING_MODAL'}  # no undo or redo under a running bake
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            self._step(context)
        except solving.SOLVE_ERRORS as err:
            self.report({'ERROR'}, f"frame {self.frames[self.done]}: {err}")
            return self._end_modal(context, cancelled=True)
        except _BakeObjectGone as err:
            # Undone or deleted between two steps (the Edit menu's Undo still gets there).
            self.report({'ERROR'}, f"bake stopped after {self.done} frames: {err}")
            return self._end_modal(context, cancelled=True, summary=False)
        except Exception as err:
            # A bug: Blender would drop the operator without ending it, and the frames
            # keyed would get no undo step. End it, report it, and keep the traceback.
            traceback.print_exc()
            self.report({'ERROR'}, f"bake stopped after {self.done} frames by an internal error: {type(err).__name__}: {err}")
            return self._end_modal(context, cancelled=True, summary=False)
        wm.progress_update(self.done)
        if context.area is not None:
            context.area.header_text_set(f"Baking reach: {self.done}/{len(self.frames)} (Esc to cancel)")
        if self.done >= len(self.frames):
            return self._end_modal(context)
        return {'RUNNING_MODAL'}

    def cancel(self, context):
        # Blender ends a running modal operator this way (a file opened meanwhile, the
        # window closed): its timer, progress and live mode's pause end with it, and the
        # curves of the frames keyed so far are made whole (a save may follow).
        if self.timer is not None:
            self._settle_keys()
        self._stop(context)

    def _stop(self, context) -> None:
        """Ends the modal run's timer, progress and pause of live mode, once."""
        if self.timer is None:
            return
        wm = context.window_manager
        wm.event_timer_remove(self.timer)
        self.timer = None
        wm.progress_end()
        live.pause(False)
        if self in _running_bakes:
            _running_bakes.remove(self)
        if context.area is not None:
            context.area.header_text_set(None)

    def _end_modal(self, context, cancelled: bool = False, summary: bool = True):
        self._stop(context)
        if not summary:  # the rig may be gone: no report of its frames
            self._restore_frame(context)
            return self._ended()
        return self._finish(context, cancelled)


class REACHPOSE_OT_reset_pose(bpy.types.Operator):
    """Put the rig back in the model's neutral posture"""

    bl_idname = "reachpose.reset_pose"
    bl_label = "Reset to Neutral"
    bl_options = {'REGISTER', 'UNDO'}

    key: BoolProperty(name="Key", default=False)

    def execute(self, context):
        rig = _rig_or_report(self, context)
        if rig is None:
            return {'CANCELLED'}
        try:
            rig_data = rigmod.compiled(rig)
            rigmod.apply_pose(rig, rig_data, rig_data.model.neutral)
        except rigmod.RigError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        if self.key:
            rigmod.key_pose(rig, rig_data.specs, context.scene.frame_current + context.scene.frame_subframe)
        solving.record(rig, solving.Outcome("neutral", rig_data.model.neutral), context.scene)
        return {'FINISHED'}


class REACHPOSE_OT_lock_dofs(bpy.types.Operator):
    """Lock or unlock a group of joints at their current angles"""

    bl_idname = "reachpose.lock_dofs"
    bl_label = "Lock Joints"
    bl_options = {'REGISTER', 'UNDO'}

    group: EnumProperty(
        name="Group",
        items=[
            ('SPINE', "Spine", "The spine joints"),
            ('RIGHT', "Right Arm", "Right clavicle, shoulder, elbow and wrist"),
            ('LEFT', "Left Arm", "Left clavicle, shoulder, elbow and wrist"),
            ('ALL', "All", "Every joint"),
        ],
        default='SPINE',
    )
    lock: BoolProperty(name="Lock", default=True)

    def execute(self, context):
        rig = _rig_or_report(self, context)
        if rig is None:
            return {'CANCELLED'}
        try:
            group = skeleton.dof_groups(rigmod.compiled(rig).model)[self.group]
        except rigmod.RigError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        for dof in rig.reachpose.dofs:
            if dof.name in group:
                dof.locked = self.lock
        return {'FINISHED'}


def _scene_model(context):
    """The scene's chosen body: a built-in model, or the Model File when From File."""
    import reachpose

    settings = context.scene.reachpose
    if settings.model == 'FILE':
        return reachpose.Model.from_file(bpy.path.abspath(settings.model_file))
    return reachpose.Model.builtin(settings.model)


class REACHPOSE_OT_fit_to_rig(bpy.types.Operator):
    """Fit the model's link lengths to another armature's bones (through a retarget preset) and store it there"""

    bl_idname = "reachpose.fit_to_rig"
    bl_label = "Fit to Rig"
    bl_options = {'REGISTER', 'UNDO'}

    rig: StringProperty(name="Rig", description="The armature to fit to (default: the active rig's 'Pose rig')")
    preset: StringProperty(name="Preset", description="Retarget preset (default: the active rig's preset)")

    def execute(self, context):
        human = rigmod.active_rig(context)
        settings = human.reachpose if human is not None else None
        target = bpy.data.objects.get(self.rig) if self.rig else (settings.retarget_rig if settings else None)
        if target is None:
            self.report({'ERROR'}, f"no armature '{self.rig}' to fit to" if self.rig else "no rig to fit to (set 'Pose rig')")
            return {'CANCELLED'}
        try:
            preset = retarget.load_preset(self.preset or (settings.retarget_preset if settings else "") or retarget.DEFAULT_PRESET)
            model = rigmod.compiled(human).model if human is not None else _scene_model(context)
            rigmod.check_editable(target, "rig to fit")
            retarget.fit(context, target, preset, model)
        except (*solving.SOLVE_ERRORS, OSError) as err:  # OSError: the scene's Model File
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"fitted {model.name} to '{target.name}' through {preset.name}")
        return {'FINISHED'}


def _exporter_reason(err: RuntimeError) -> str:
    """Why an exporter failed, from the error bpy.ops raises: its last line that is not a
    'Location:' line."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip() and not line.startswith("Location:")]
    return lines[-1] if lines else "no reason given"


def _nla_strips(obj) -> int:
    """How many NLA strips `obj` has."""
    anim = obj.animation_data
    return sum(len(track.strips) for track in anim.nla_tracks) if anim is not None else 0


class _ExportBase(ExportHelper):
    """What the glTF and USD export operators share; a subclass sets `extensions` and
    `export(context, rig, filepath, whole_scene)`. ExportHelper gives `filepath` and the
    file browser, with the .blend's name and the first extension filled in."""

    bl_options = {'REGISTER', 'UNDO'}
    # Several extensions are right for each format: `check` adds the first only to a name
    # with none of them (so the browser's overwrite warning sees the file written).
    check_extension = None

    whole_scene: BoolProperty(name="Whole Scene", default=False, description="Export every object, not just the rig and its children")

    # The file name extensions the exporter writes; a name without one gets the first.
    extensions: tuple[str, ...] = ()

    def check(self, context) -> bool:
        """The file browser's check: a name without one of `extensions` gets the first."""
        name = os.path.basename(self.filepath)
        if not name or os.path.splitext(name)[1].lower() in self.extensions:
            return False
        self.filepath += self.extensions[0]
        return True

    def execute(self, context):
        rig = _rig_or_report(self, context, edit=False)
        if rig is None:
            return {'CANCELLED'}
        if not self.filepath:
            self.report({'ERROR'}, "no file path given")
            return {'CANCELLED'}
        filepath = bpy.path.abspath(self.filepath)
        suffix = os.path.splitext(filepath)[1].lower()
        if not suffix:
            filepath += self.extensions[0]  # as Blender's exporters do
        elif suffix not in self.extensions:
            self.report({'ERROR'}, f"{self.filepath}: {self.bl_label} writes {', '.join(self.extensions)} files")
            return {'CANCELLED'}
        try:
            result = self.export(context, rig, filepath, self.whole_scene)
        except (exporting.ExportError, rigmod.RigError) as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        except RuntimeError as err:  # the exporter's own error report
            self.report({'ERROR'}, f"export to {filepath} failed: {_exporter_reason(err)}")
            return {'CANCELLED'}
        if 'FINISHED' not in result:
            self.report({'ERROR'}, f"export to {filepath} failed")
            return {'CANCELLED'}
        left_out = self.parents_left_out(context, rig) if not self.whole_scene else []
        if left_out:
            self.report(
                {'WARNING'},
                f"exported {filepath}; '{left_out[0].name}', which the rig hangs from, cannot be "
                f"selected in this view layer, so the file has the rig without its motion",
            )
        elif exporting.keyed_range(rig) is None and _nla_strips(rig):
            self.report(
                {'WARNING'},
                f"exported {filepath} with '{rig.name}' in its current posture: its animation "
                f"is in NLA strips, which the export does not carry (make the take the active action)",
            )
        else:
            self.report({'INFO'}, f"exported {filepath}")
        return {'FINISHED'}

    @staticmethod
    def parents_left_out(context, rig) -> list:
        return []


class REACHPOSE_OT_export_gltf(_ExportBase, bpy.types.Operator):
    """Export the rig, its skinned mesh and keyed animation as glTF (.glb or .gltf)"""

    bl_idname = "reachpose.export_gltf"
    bl_label = "Export glTF"
    filter_glob: StringProperty(default="*.glb;*.gltf", options={'HIDDEN'})
    extensions = (".glb", ".gltf")
    filename_ext = extensions[0]

    @staticmethod
    def export(context, rig, filepath, whole_scene):
        return exporting.export_gltf(context, rig, filepath, whole_scene)

    @staticmethod
    def parents_left_out(context, rig) -> list:
        return exporting.gltf_parents(context, rig)[1]


class REACHPOSE_OT_export_usd(_ExportBase, bpy.types.Operator):
    """Export the rig, its skinned mesh and keyed animation as USD (UsdSkel)"""

    bl_idname = "reachpose.export_usd"
    bl_label = "Export USD"
    filter_glob: StringProperty(default="*.usd;*.usda;*.usdc;*.usdz", options={'HIDDEN'})
    extensions = (".usd", ".usda", ".usdc", ".usdz")
    filename_ext = extensions[0]

    @staticmethod
    def export(context, rig, filepath, whole_scene):
        return exporting.export_usd(context, rig, filepath, whole_scene)


CLASSES = (
    REACHPOSE_OT_add_human,
    REACHPOSE_OT_solve,
    REACHPOSE_OT_bake,
    REACHPOSE_OT_reset_pose,
    REACHPOSE_OT_lock_dofs,
    REACHPOSE_OT_fit_to_rig,
    REACHPOSE_OT_export_gltf,
    REACHPOSE_OT_export_usd,
)


def register() -> None:
    handlers = bpy.app.handlers.save_pre
    if not any(live.same_handler(h, _settle_running_bakes) for h in handlers):
        handlers.append(_settle_running_bakes)


def unregister() -> None:
    handlers = bpy.app.handlers.save_pre
    for handler in [h for h in handlers if live.same_handler(h, _settle_running_bakes)]:
        handlers.remove(handler)
    _running_bakes.clear()
