"""A Workbench render of a posed human: not blank (and worth a look: tests/out/blender)."""

from __future__ import annotations

import numpy as np
from PIL import Image


def test_workbench_render_of_a_posed_frame(run_blender, out_dir):
    path = out_dir / "posed_set3.png"
    run_blender(
        f"""
        import math
        from mathutils import Vector
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        session.place_paper_set(rig, 3)
        assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
        # Two small spheres make the targets visible in the render (empties do not render).
        for effector in ("right_hand", "left_hand"):
            bpy.ops.mesh.primitive_uv_sphere_add(radius=0.03, location=session.target(rig, effector).location)
            bpy.context.active_object.color = (0.9, 0.1, 0.1, 1.0)
        camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
        scene.collection.objects.link(camera)
        # Three-quarter view from the front left: the reach to the right-front in profile.
        camera.location = rig.matrix_world @ Vector((2.8, -2.6, 0.5))
        direction = rig.matrix_world @ Vector((-0.2, -0.3, -0.05)) - camera.location
        camera.rotation_euler = direction.to_track_quat('-Z', 'Y').to_euler()
        scene.camera = camera
        scene.render.engine = 'BLENDER_WORKBENCH'
        scene.display.shading.light = 'STUDIO'
        scene.display.shading.color_type = 'OBJECT'
        scene.render.resolution_x, scene.render.resolution_y = 320, 400
        scene.render.film_transparent = False
        scene.render.filepath = {str(path)!r}
        bpy.ops.render.render(write_still=True)
        """,
        timeout=180,
    )
    image = np.asarray(Image.open(path).convert("L"), dtype=np.float64)
    assert image.shape == (400, 320)
    assert image.std() > 10.0  # a figure on the background, not one flat colour
    background = np.median(np.concatenate([image[0], image[-1], image[:, 0], image[:, -1]]))
    assert (np.abs(image - background) > 30).mean() > 0.03
