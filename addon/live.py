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
_paused = False  # a bake is stepping the frames: it solves each one itself


def _target_key(rig) -> tuple | None:
    try:
        targets = rigmod.read_targets(rig, rigmod.compiled(rig).model)
    except (rigmod.RigError, ValueError):
        return None
    return tuple((name, tuple(round(float(v), 7) for v in p)) for name, p in sorted(targets.items()))


@persistent
def on_depsgraph_update(scene, depsgraph) -> None:
    global _busy
    if _busy or _paused or not depsgraph.id_type_updated('OBJECT'):
        return
    _busy = True
    try:
        for obj in scene.objects:
            if not (rigmod.is_rig(obj) and obj.reachpose.live):
                continue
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
    """Forgets the targets last solved for when live mode is switched (the next move of an
    empty, or the switch itself, solves afresh)."""
    _last_targets.clear()


def pause(paused: bool) -> None:
    """Live mode waits while a bake steps through the frames (it would solve each twice)."""
    global _paused
    _paused = paused


@persistent
def _on_load(_dummy) -> None:
    _last_targets.clear()


def register() -> None:
    # Installed for as long as the add-on is: a rig can turn live without the switch being
    # touched here (a file loaded, a rig appended, an undo, the add-on enabled after the
    # file was open). Without a live rig the handler returns after one pass over the scene.
    bpy.app.handlers.depsgraph_update_post.append(on_depsgraph_update)
    bpy.app.handlers.load_post.append(_on_load)


def unregister() -> None:
    for handlers, fn in ((bpy.app.handlers.depsgraph_update_post, on_depsgraph_update), (bpy.app.handlers.load_post, _on_load)):
        while fn in handlers:
            handlers.remove(fn)
    _last_targets.clear()
