"""Live mode: re-solve (warm-started, never keyed) when a live rig's target empty moves."""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent

from . import rig as rigmod
from . import retarget, solving

# Rig name -> the target positions last solved for, so our own pose updates (which
# trigger the handler again) and unrelated edits do not re-solve.
_last_targets: dict[str, tuple] = {}
_busy = False
_pauses = 0  # bakes stepping the frames: each solves every frame itself
# (scene name, number of objects in the file, the scene's live rigs' names): the handler
# runs on every object edit, so it walks the scene only when objects came or went (an
# append, a delete, a load, an undo) or a rig's Live was switched.
_live_cache: tuple[str, int, list[str]] | None = None


def _target_key(rig) -> tuple | None:
    try:
        targets = rigmod.read_targets(rig, rigmod.compiled(rig).model)
    except (rigmod.RigError, ValueError):
        return None
    return tuple((name, tuple(round(float(v), 7) for v in p)) for name, p in sorted(targets.items()))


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


@persistent
def on_depsgraph_update(scene, depsgraph) -> None:
    global _busy
    if _busy or _pauses or not depsgraph.id_type_updated('OBJECT'):
        return
    _busy = True
    try:
        for obj in _live_rigs(scene):
            key = _target_key(obj)
            if key is None or _last_targets.get(obj.name) == key:
                continue
            _last_targets[obj.name] = key
            try:
                # The rig's "Pose another rig" setting, as Solve and Bake read it.
                job = solving.prepare_retarget(bpy.context, obj)
                solving.solve(obj, job, warm_start=True)
            except (rigmod.RigError, retarget.RetargetError, ValueError) as err:
                obj.reachpose.status = f"error: {err}"
    finally:
        _busy = False


def forget_targets() -> None:
    """Forgets the live rigs and the targets last solved for (live mode switched, a file
    loaded, an undo): the next move of an empty, or the switch itself, solves afresh."""
    global _live_cache
    _live_cache = None
    _last_targets.clear()


def pause(paused: bool) -> None:
    """Live mode waits while a bake steps through the frames (it would solve each twice);
    each pause(True) is ended by one pause(False)."""
    global _pauses
    _pauses = max(0, _pauses + (1 if paused else -1))


@persistent
def _on_load(_dummy) -> None:
    global _pauses
    _pauses = 0  # a bake cut off by the load ends with it
    forget_targets()


@persistent
def _on_undo(_scene, _dummy=None) -> None:
    forget_targets()


def register() -> None:
    # Installed for as long as the add-on is: a rig can turn live without the switch being
    # touched here (a file loaded, a rig appended, an undo, the add-on enabled after the
    # file was open). Without a live rig the handler returns after one pass over the scene.
    bpy.app.handlers.depsgraph_update_post.append(on_depsgraph_update)
    bpy.app.handlers.load_post.append(_on_load)
    bpy.app.handlers.undo_post.append(_on_undo)
    bpy.app.handlers.redo_post.append(_on_undo)


def unregister() -> None:
    global _pauses
    app = bpy.app.handlers
    for handlers, fn in (
        (app.depsgraph_update_post, on_depsgraph_update),
        (app.load_post, _on_load),
        (app.undo_post, _on_undo),
        (app.redo_post, _on_undo),
    ):
        while fn in handlers:
            handlers.remove(fn)
    _pauses = 0
    forget_targets()
