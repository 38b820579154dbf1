"""3D View > Sidebar > Posture."""

from __future__ import annotations

import bpy

from . import rig as rigmod


class REACHPOSE_UL_dofs(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.prop(item, "locked", text="", icon='LOCKED' if item.locked else 'UNLOCKED', emboss=False)
        row.label(text=item.name)


class REACHPOSE_PT_posture(bpy.types.Panel):
    bl_label = "Posture"
    bl_idname = "REACHPOSE_PT_posture"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Posture"

    def draw(self, context):
        layout = self.layout
        scene_settings = context.scene.reachpose
        row = layout.row(align=True)
        row.prop(scene_settings, "model", text="")
        add = row.operator("reachpose.add_human", icon='ARMATURE_DATA')
        add.model = scene_settings.model
        if scene_settings.model == 'FILE':
            layout.prop(scene_settings, "model_file", text="")
            add.filepath = scene_settings.model_file

        rig = rigmod.active_rig(context)
        if rig is None:
            # A collection instance holding a human (a linked asset) says what to do.
            active = context.view_layer.objects.active
            if rigmod.instanced_rigs(active):
                layout.label(text=f"'{active.name}' instances a human", icon='INFO')
                hint = "Make a library override" if active.instance_collection.library else "Select the rig itself"
                layout.label(text=hint)
            else:
                layout.label(text="Select a reachpose rig", icon='INFO')
            return
        settings = rig.reachpose
        box = layout.box()
        box.label(text=f"{rig.name} ({settings.model_name})", icon='ARMATURE_DATA')
        box.prop(settings, "target_right", text="Right")
        box.prop(settings, "target_left", text="Left")
        box.prop(settings, "hands", expand=True)

        row = layout.row(align=True)
        row.operator("reachpose.solve", icon='KEYINGSET')
        row.prop(settings, "live", toggle=True, icon='PLAY')
        layout.operator("reachpose.reset_pose", icon='LOOP_BACK')

        col = layout.column(align=True)
        row = col.row(align=True)
        row.prop(context.scene, "frame_start", text="Start")
        row.prop(context.scene, "frame_end", text="End")
        bake = col.operator("reachpose.bake", icon='RENDER_ANIMATION')
        bake.frame_start, bake.frame_end = context.scene.frame_start, context.scene.frame_end

        box = layout.box()
        box.label(text="Pose another rig", icon='OUTLINER_OB_ARMATURE')
        box.prop(settings, "retarget_rig", text="Rig")
        box.prop(settings, "retarget_preset", text="Preset")
        row = box.row()
        row.enabled = settings.retarget_rig is not None
        row.operator("reachpose.fit_to_rig", icon='CON_SIZELIKE')
        if settings.retarget_rig is not None:
            box.label(text="Solve and Bake pose this rig", icon='INFO')

        box = layout.box()
        box.label(text="Locked joints")
        row = box.row(align=True)
        for group, label in (('SPINE', "Spine"), ('RIGHT', "Right"), ('LEFT', "Left")):
            op = row.operator("reachpose.lock_dofs", text=label, icon='LOCKED')
            op.group, op.lock = group, True
        op = row.operator("reachpose.lock_dofs", text="", icon='UNLOCKED')
        op.group, op.lock = 'ALL', False
        box.template_list("REACHPOSE_UL_dofs", "", settings, "dofs", settings, "dof_index", rows=4)

        box = layout.box()
        box.label(text=f"Status: {settings.status or '-'}")
        row = box.row()
        mm = 1000.0 / rigmod.units_per_metre(context.scene)  # the misses are held in scene units
        row.label(text=f"Right miss {mm * settings.miss_right:.1f} mm")
        row.label(text=f"Left miss {mm * settings.miss_left:.1f} mm")

        row = layout.row(align=True)
        row.operator("reachpose.export_gltf", icon='EXPORT')
        row.operator("reachpose.export_usd", icon='EXPORT')


CLASSES = (REACHPOSE_UL_dofs, REACHPOSE_PT_posture)
