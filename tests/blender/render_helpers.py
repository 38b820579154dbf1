"""A Workbench picture of a posed Rigify rig: a capsule per deform bone (rigs have no mesh)."""

from __future__ import annotations


def switch_to_fk(target) -> None:
    """Rigify's limbs follow their FK controls at IK_FK = 1. The switch works through
    drivers, which re-evaluate only once the rig is tagged and the frame re-set."""
    import bpy

    for bone in target.pose.bones:
        if "IK_FK" in bone:
            bone["IK_FK"] = 1.0
    target.update_tag()
    bpy.context.scene.frame_set(bpy.context.scene.frame_current)


def render_rig(target, human, path: str, frame=None) -> None:
    """frame: the world matrix (unscaled, z up) the camera is placed in, by default the
    target's own (a rig built z-up at scale 1)."""
    import bpy
    from mathutils import Vector

    scene = bpy.context.scene
    switch_to_fk(target)
    bones = [b for b in target.pose.bones if b.bone.use_deform and not any(k in b.name for k in ("f_", "thumb", "palm", "breast", "pelvis", "heel"))]
    mw = target.matrix_world
    for b in bones:
        head, tail = mw @ b.head, mw @ b.tail
        length = (tail - head).length
        if length < 1e-4:
            continue
        radius = min(0.045, max(0.02, 0.22 * length))
        bpy.ops.mesh.primitive_cylinder_add(radius=radius, depth=length, location=(head + tail) / 2)
        cyl = bpy.context.active_object
        cyl.rotation_euler = (tail - head).to_track_quat('Z', 'Y').to_euler()
        cyl.color = (0.75, 0.7, 0.6, 1.0)
    human.hide_render = True
    for child in human.children:
        child.hide_render = True
    for effector in ("right_hand", "left_hand"):
        empty = bpy.data.objects[f"{human.name}.target.{effector}"]
        bpy.ops.mesh.primitive_uv_sphere_add(radius=0.03, location=empty.matrix_world.translation)
        bpy.context.active_object.color = (0.9, 0.1, 0.1, 1.0)
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    placed = mw if frame is None else frame
    centre = placed @ Vector((-0.1, -0.2, 1.2))
    camera.location = placed @ Vector((2.6, -2.8, 1.5))
    camera.rotation_euler = (centre - camera.location).to_track_quat('-Z', 'Y').to_euler()
    scene.camera = camera
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.display.shading.light = 'STUDIO'
    scene.display.shading.color_type = 'OBJECT'
    scene.render.resolution_x, scene.render.resolution_y = 360, 420
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
