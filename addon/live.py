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


def _target_key(rig) -> tuple | None:
    try:
        targets = rigmod.read_targets(rig, rigmod.compiled(rig).model)
    except (rigmod.RigError, ValueError):
        return None
    return tuple((name, tuple(round(float(v), 7) for v in p)) for name, p in sorted(targets.items()))


@persistent
def on_depsgraph_update(scene, depsgraph) -> None:
    global _busy
    if _busy:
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


def _any_live() -> bool:
    return any(rigmod.is_rig(obj) and obj.reachpose.live for obj in bpy.data.objects)


def sync_handler() -> None:
    """Installs the handler while some rig is live (and removes it otherwise)."""
    handlers = bpy.app.handlers.depsgraph_update_post
    installed = on_depsgraph_update in handlers
    wanted = _any_live()
    if wanted and not installed:
        handlers.append(on_depsgraph_update)
    elif not wanted and installed:
        handlers.remove(on_depsgraph_update)
    if not wanted:
        _last_targets.clear()


@persistent
def _on_load(_dummy) -> None:
    _last_targets.clear()
    sync_handler()


def register() -> None:
    bpy.app.handlers.load_post.append(_on_load)


def unregister() -> None:
    for handlers, fn in ((bpy.app.handlers.depsgraph_update_post, on_depsgraph_update), (bpy.app.handlers.load_post, _on_load)):
        while fn in handlers:
            handlers.remove(fn)
    _last_targets.clear()
