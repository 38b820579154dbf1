"""The picture docs/follow_vs_cold.png: the two neighbouring frames of a smooth motion
where cold solves jump the most, solved cold and with follow=True (docs/solvers.md, "Following a
path"). Run from the repository root with the test virtualenv:
`.venv/bin/python docs/follow_vs_cold.py [OUT.png]`."""

import math
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "blender"))
import session  # noqa: E402  (the Blender tests' helpers: the add-on from the source tree)

bpy, addon = session.start_from_source()
import reachpose  # noqa: E402
from addon import batch_tasks  # noqa: E402
from addon import rig as rig_module  # noqa: E402
from mathutils import Vector  # noqa: E402

out = Path(sys.argv[1]) if len(sys.argv) > 1 else REPO / "docs" / "follow_vs_cold.png"
model = reachpose.Model.default()
# The loop about the paper's set 2 of examples/follow_path.rs, 2,000 frames.
frames = 2000
t = np.arange(frames) / frames * 2 * math.pi
r0, l0 = np.array([-0.653, 0.447, -0.410]), np.array([0.394, -0.052, 0.406])
right = np.stack([r0[0] + 0.15 * np.sin(t), r0[1] + 0.1 * np.sin(2 * t), r0[2] + 0.15 * (1 - np.cos(t))], 1)
left = np.stack([l0[0] - 0.1 * np.sin(t), l0[1] + 0.1 * (1 - np.cos(t)), l0[2] - 0.1 * np.sin(t)], 1)
cold = reachpose.solve_batch(model, right=right, left=left)
follow = reachpose.solve_batch(model, right=right, left=left, follow=True)
k = int(np.abs(np.diff(cold["q"], axis=0)).max(1).argmax()) + 1

human = session.add_human()
compiled = rig_module.compiled(human)
scene = bpy.context.scene
camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
scene.collection.objects.link(camera)
centre = human.matrix_world @ Vector((-0.15, 0.0, 0.3))
camera.location = human.matrix_world @ Vector((2.0, -2.6, 0.9))
camera.rotation_euler = (centre - camera.location).to_track_quat("-Z", "Y").to_euler()
scene.camera = camera
scene.render.engine = "BLENDER_WORKBENCH"
scene.display.shading.light = "STUDIO"
scene.display.shading.color_type = "OBJECT"
scene.world = bpy.data.worlds.new("white")
scene.world.color = (1.0, 1.0, 1.0)
scene.render.resolution_x, scene.render.resolution_y = 320, 400
spheres = []
for _ in ("right_hand", "left_hand"):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.03)
    bpy.context.active_object.color = (0.9, 0.1, 0.1, 1.0)
    spheres.append(bpy.context.active_object)

body = next(child for child in human.children if child.type == "MESH")
shown = [(label, result, frame) for label, result in (("cold", cold), ("follow=True", follow)) for frame in (k - 1, k)]


def pose(result, frame) -> None:
    rig_module.apply_pose(human, compiled, result["q"][frame])
    for sphere, point in zip(spheres, (right[frame], left[frame])):
        sphere.location = session.model_to_world(human, point)
    bpy.context.view_layer.update()


def shown_points() -> np.ndarray:
    """World points of the posed body and the target spheres, for every picture."""
    points = []
    for _label, result, frame in shown:
        pose(result, frame)
        evaluated = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = evaluated.to_mesh()
        co = np.empty(3 * len(mesh.vertices))
        mesh.vertices.foreach_get("co", co)
        m = np.array(evaluated.matrix_world)
        points.append(co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3])
        evaluated.to_mesh_clear()
        points += [np.array(sphere.location) + 0.03 * np.array(c) for sphere in spheres for c in np.ndindex(3, 3, 3)]
    return np.vstack([np.atleast_2d(p) for p in points])


def fit_camera(points: np.ndarray, margin: float = 0.9) -> None:
    """Moves the camera along its view axis (same direction) until every point is inside
    `margin` of the half-frame (the whole figure: the camera had cut the legs off)."""
    location, _ = batch_tasks.camera_fit(
        points, camera.matrix_world, camera.data.sensor_width, camera.data.lens,
        scene.render.resolution_x, scene.render.resolution_y, margin,
    )
    camera.location = Vector(location)
    bpy.context.view_layer.update()


fit_camera(shown_points())
pictures = []
for label, result, frame in shown:
    pose(result, frame)
    path = out.with_name(f"{out.stem}_{len(pictures)}.png")
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    picture = Image.open(path).convert("RGB")
    path.unlink()
    step = np.abs(result["q"][frame] - result["q"][frame - 1]).max()
    ImageDraw.Draw(picture).text((8, 8), f"{label}, frame {frame}: {step:.3f} rad from the last", fill=(0, 0, 0))
    pictures.append(picture)
width, height = pictures[0].size
sheet = Image.new("RGB", (2 * width, 2 * height), "white")
for i, picture in enumerate(pictures):
    sheet.paste(picture, ((i % 2) * width, (i // 2) * height))
sheet.save(out)
print(f"{out}: frames {k - 1} and {k}")
