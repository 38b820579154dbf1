"""A scene script for `batch.py --scene`: the vehicle-interior cabin with the two cameras
of scenes/vehicle_interior/render.py ("side", the default, and "front"). batch.py runs it
in a fresh Blender with the add-on enabled; it adds no human, so batch.py seats one at the
cabin's `seat` node."""

import runpy
from pathlib import Path

import bpy

CABIN = Path(__file__).resolve().parents[2] / "scenes" / "vehicle_interior"
render = runpy.run_path(
    str(CABIN / "render.py"), run_name="cabin_render"
)  # its VIEWS, not its main()

bpy.ops.import_scene.gltf(filepath=str(CABIN / "cabin.glb"))
scene = bpy.context.scene
for name, (eye, target) in render["VIEWS"].items():
    eye, target = render["gltf_to_blender"](eye), render["gltf_to_blender"](target)
    data = bpy.data.cameras.new(name)
    data.lens = 24
    camera = bpy.data.objects.new(name, data)
    scene.collection.objects.link(camera)
    camera.location = eye
    camera.rotation_euler = (target - eye).to_track_quat("-Z", "Y").to_euler()
scene.camera = bpy.data.objects["side"]
