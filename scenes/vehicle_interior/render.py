"""Renders a glTF scene (the cabin with a posed driver) to a PNG with Blender's Workbench
engine, headless: `python render.py IN.glb OUT.png [--resolution 640x480] [--view side|front]`.

Needs the `bpy` module (PyPI `bpy`, CPython 3.11). Cameras are placed in the cabin's
frame (y up, forward +z, x to the driver's left; Blender's import turns it z-up)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import bpy
from mathutils import Vector

# Where the camera stands and what it looks at, in glTF (cabin) coordinates.
VIEWS = {
    # From the passenger seat, a little ahead: the driver's right side and both hands.
    "side": ((-1.35, 1.05, 0.85), (0.0, 0.62, 0.22)),
    # From the windscreen, just above the dashboard's front edge (z 1.06, top y 0.85) and
    # below the roof (y 1.285), looking back at the driver's head, torso and both hands on
    # the wheel. (The eye used to be at (0.05, 1.0, 1.75), below the line from the
    # dashboard's top to the driver: the dashboard hid both hands and the wheel the chest.)
    "front": ((0.0, 1.22, 1.2), (0.0, 0.8, 0.2)),
}


def gltf_to_blender(p: tuple[float, float, float]) -> Vector:
    """glTF is y-up; Blender's importer maps (x, y, z) to (x, -z, y)."""
    x, y, z = p
    return Vector((x, -z, y))


def setup(scene_path: Path, width: int, height: int, view: str):
    """A fresh Blender with the scene imported and the view's camera and render settings;
    returns the camera."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=str(scene_path))
    scene = bpy.context.scene
    eye, target = (gltf_to_blender(p) for p in VIEWS[view])
    camera_data = bpy.data.cameras.new("camera")
    camera_data.lens = 24
    camera = bpy.data.objects.new("camera", camera_data)
    scene.collection.objects.link(camera)
    camera.location = eye
    camera.rotation_euler = (target - eye).to_track_quat("-Z", "Y").to_euler()
    scene.camera = camera
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "MATERIAL"
    scene.display.shading.show_shadows = True
    scene.render.resolution_x = width
    scene.render.resolution_y = height
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    return camera


def render(scene_path: Path, out_path: Path, width: int, height: int, view: str) -> None:
    setup(scene_path, width, height, view)
    # Absolute: Blender reads a relative render path against the .blend file, and there is
    # none (`posed.png` failed with "cannot save").
    bpy.context.scene.render.filepath = str(out_path.resolve())
    bpy.ops.render.render(write_still=True)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--resolution", default="640x480")
    parser.add_argument("--view", choices=sorted(VIEWS), default="side")
    args = parser.parse_args(argv)
    try:
        width, height = (int(v) for v in args.resolution.lower().split("x"))
    except ValueError:
        parser.error(f"--resolution must be WxH, got {args.resolution!r}")
    if not args.scene.is_file():
        parser.error(f"no such scene file: {args.scene}")
    render(args.scene, args.out, width, height, args.view)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
