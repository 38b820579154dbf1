"""reachpose for Blender: poses a digital human so its hands reach two target empties.

Installed as an extension this package is ``bl_ext.<repo>.reachpose``; loaded from a
source tree it has another name. Modules refer to each other relatively, never by an
absolute package name.
"""

from __future__ import annotations

import bpy

from . import live, operators, panel, properties
from . import rig as rigmod

_CLASSES = operators.CLASSES + panel.CLASSES


def _menu_add(self, context) -> None:
    self.layout.operator("reachpose.add_human", text="reachpose Human", icon='ARMATURE_DATA')


def register() -> None:
    properties.register()
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    live.register()
    operators.register()
    bpy.types.VIEW3D_MT_add.append(_menu_add)


def unregister() -> None:
    bpy.types.VIEW3D_MT_add.remove(_menu_add)
    operators.unregister()
    live.unregister()
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
    properties.unregister()
    rigmod.clear_cache()
