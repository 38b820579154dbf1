"""Live mode: re-solve (warm-started, never keyed) when a live rig's target empty moves."""

from __future__ import annotations

import traceback
from types import SimpleNamespace

import bpy
from bpy.app.handlers import persistent

from . import rig as rigmod
from . import solving

# Rig name -> the target positions last solved for, so our own pose updates (which
# trigger the handler again) and unrelated edits do not re-solve.
_last_targets: dict[str, tuple] = {}
_printed: set[tuple[str, str]] = set()  # (rig name, error) pairs printed once
_busy = False
_pauses = 0  # bakes stepping the frames: each solves every frame itself
_render_running = False  # while a render renders a frame (see _rendering)
# (scene name, number of objects in the file, the scene's live rigs' names): the handler
# runs on every object edit, so it walks the scene only when objects came or went (an
# append, a delete, a load, an undo) or a rig's Live was switched.
_live_cache: tuple[str, int, list[str]] | None = None


def _read_targets(rig, view_layer) -> tuple[tuple | None, dict | None]:
    """(the key of the rig's targets, to compare with the last solved for; the targets,
    for the solve), or (None, None) when they cannot be read."""
    try:
        targets = rigmod.read_targets(rig, rigmod.compiled(rig).model, view_layer)
    except solving.SOLVE_ERRORS:
        return None, None
    return tuple((name, tuple(round(float(v), 7) for v in p)) for name, p in sorted(targets.items())), targets


def _live_rigs(scene) -> list:
    global _live_cache
    count = len(bpy.data.objects)
    if _live_cache is None or _live_cache[:2] != (scene.name, count):
        names = [obj.name for obj in scene.objects if rigmod.is_rig(obj) and obj.reachpose.live]
        _live_cache = (scene.name, count, names)
    rigs = [scene.objects.get(name) for name in _live_cache[2]]
    if any(rig is None for rig in rigs):  # renamed: walk the scene again
        _live_cache = None
        return _live_rigs(scene)
    return [rig for rig in rigs if rigmod.is_rig(rig) and rig.reachpose.live]


def _pose_animated(obj) -> bool:
    """Whether `obj`'s action (or NLA) keys its pose bones: a frame change then puts its
    keyed pose back over the one live mode solved, while the targets may stay put."""
    anim = obj.animation_data
    if anim is None:
        return False
    if len(anim.nla_tracks):
        return True
    return anim.action is not None and any(f.data_path.startswith("pose.bones[") for f in rigmod.action_fcurves(anim))


def _follow(scene, depsgraph, frame_changed: bool = False) -> None:
    """Re-solves every live rig of `scene` whose targets moved (after a frame change, also
    every one whose pose is animated), in that scene and its depsgraph's view layer (the
    handler's, which need not be the context's)."""
    global _busy
    if _busy or _pauses:
        return
    _busy = True
    try:
        where = SimpleNamespace(scene=scene, view_layer=depsgraph.view_layer)
        rigs = _live_rigs(scene)
        # A rig's targets may hang from another live rig's bones (a hand-over), which its
        # solve moves: the rigs are checked again while a pass solved any, once per rig at
        # most (a target on its own rig's bones moves with every solve).
        for number in range(len(rigs)):
            solved = [_follow_rig(obj, where, frame_changed and number == 0) for obj in rigs]
            if not any(solved):
                break
    finally:
        _busy = False


def _follow_rig(obj, where, frame_changed: bool) -> bool:
    """Re-solves one live rig if its targets moved (or, after a frame change, its pose is
    animated); whether it tried (a solve that failed may have posed it)."""
    tried = False
    try:
        if frame_changed and _pose_animated(obj.reachpose.retarget_rig or obj):
            _last_targets.pop(obj.name, None)
        # As Solve and Bake refuse it: a linked rig's pose would not be saved.
        rigmod.check_editable(obj, "rig")
        key, targets = _read_targets(obj, where.view_layer)
        if key is None or _last_targets.get(obj.name) == key:
            return False
        _last_targets[obj.name] = key
        tried = True
        # The rig's "Pose another rig" setting, as Solve and Bake read it.
        job = solving.prepare_retarget(where, obj)
        solving.solve(obj, job, warm_start=True, context=where, targets=targets)
    except Exception as err:  # noqa: BLE001 (a handler's exception is a traceback on every update)
        _report(obj, err)
    return tried


def _report(rig, err: Exception) -> None:
    """Shows why a live rig did not follow in its status, and prints it once (a bug's with
    its traceback): the handler runs on every update."""
    expected = isinstance(err, solving.SOLVE_ERRORS)
    message = str(err) if expected else f"{type(err).__name__}: {err}"
    try:
        rig.reachpose.status = f"error: {message}"
    except (AttributeError, ReferenceError, TypeError):
        pass  # a rig that cannot be written (linked): the console has it
    if (rig.name, message) not in _printed:
        _printed.add((rig.name, message))
        print(f"reachpose live mode: '{rig.name}': {message}")
        if not expected:
            traceback.print_exception(err)


@persistent
def on_depsgraph_update(scene, depsgraph) -> None:
    if depsgraph.id_type_updated('OBJECT'):
        _follow(scene, depsgraph)


def _rendering() -> bool:
    # Headless (bpy.ops.render.render in background) a render is no job: its handlers tell.
    return _render_running or bpy.app.is_job_running('RENDER')


@persistent
def _on_render_start(*_args) -> None:
    global _render_running
    _render_running = True


@persistent
def _on_render_end(*_args) -> None:
    global _render_running
    _render_running = False


@persistent
def on_frame_change(scene, depsgraph) -> None:
    # A target moved by its animation, a driver or a constraint, or the rig's own keys
    # posing it: a frame change sends no depsgraph update. Not in a render, which shows
    # the rig as it is keyed. (A bake's frames: it pauses live mode.)
    if not _rendering():
        _follow(scene, depsgraph, frame_changed=True)


def forget_targets() -> None:
    """Forgets the live rigs, the targets last solved for and the errors printed (live mode
    switched, a file loaded, an undo): the next move of an empty, or the switch itself,
    solves afresh."""
    global _live_cache
    _live_cache = None
    _last_targets.clear()
    _printed.clear()


def pause(paused: bool) -> None:
    """Live mode waits while a bake steps through the frames (it would solve each twice);
    each pause(True) is ended by one pause(False)."""
    global _pauses
    _pauses = max(0, _pauses + (1 if paused else -1))


@persistent
def _on_load(_dummy) -> None:
    global _pauses, _render_running
    _pauses = 0  # a bake cut off by the load ends with it
    _render_running = False
    forget_targets()


@persistent
def _on_undo(_scene, _dummy=None) -> None:
    forget_targets()


def _handlers():
    app = bpy.app.handlers
    return (
        (app.depsgraph_update_post, on_depsgraph_update),
        (app.frame_change_post, on_frame_change),
        # An animation's frames are set between render_pre and render_post, each frame's.
        # Not from render_init to render_complete: a render that fails to start (a movie
        # file it cannot open) sends render_init alone, and live mode stopped for good.
        (app.render_pre, _on_render_start),
        (app.render_post, _on_render_end),
        (app.render_complete, _on_render_end),
        (app.render_cancel, _on_render_end),
        (app.load_post, _on_load),
        (app.undo_post, _on_undo),
        (app.redo_post, _on_undo),
    )


def same_handler(handler, fn) -> bool:
    """The same handler, also as a reloaded module's copy (an add-on disabled and enabled)."""
    return getattr(handler, "__module__", None) == fn.__module__ and getattr(handler, "__qualname__", None) == fn.__qualname__


def register() -> None:
    # Installed for as long as the add-on is: a rig can turn live without the switch being
    # touched here (a file loaded, a rig appended, an undo, the add-on enabled after the
    # file was open). Without a live rig the handler returns after one pass over the scene.
    for handlers, fn in _handlers():
        if not any(same_handler(h, fn) for h in handlers):
            handlers.append(fn)


def unregister() -> None:
    global _pauses, _render_running
    for handlers, fn in _handlers():
        for handler in [h for h in handlers if same_handler(h, fn)]:
            handlers.remove(handler)
    _pauses = 0
    _render_running = False
    forget_targets()
