"""What scenes/vehicle_interior/render.py's cameras show of a driver posed into the cabin:
the head and the hands are in the frame and not hidden behind the cabin (a ray from the
camera meets the body first, or something within a few centimetres of the point: the
wheel's rim passes through the gripping fingers). Checked with Blender's own ray cast on
the evaluated (skinned) scene, headless.

Run from the repository root after `cargo build --release`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CLI = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")).resolve() / "release" / "reachpose"
CABIN = ROOT / "scenes" / "vehicle_interior" / "cabin.glb"
RENDER_DIR = ROOT / "scenes" / "vehicle_interior"
NEAR = 0.08  # metres: a first hit this close before the point is at the point (the hand)

PROBE = """
import json, sys
sys.path.insert(0, {render_dir!r})
import bpy
from bpy_extras.object_utils import world_to_camera_view
import numpy as np
from mathutils import Vector
import render

result = {{}}
# render.py's views, and any others given as (eye, look, lens) in the cabin's coordinates.
views = {{name: (*view, None) for name, view in render.VIEWS.items()}} | {extra_views!r}
for view, (eye, look, lens) in views.items():
    camera = render.setup({scene!r}, 640, 480, "side")
    eye, look = render.gltf_to_blender(eye), render.gltf_to_blender(look)
    camera.location = eye
    camera.rotation_euler = (look - eye).to_track_quat("-Z", "Y").to_euler()
    if lens is not None:
        camera.data.lens = lens
    scene = bpy.context.scene
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    skin = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    body = next(o for o in bpy.data.objects if o.type == "MESH" and o.name.endswith("_body"))
    points = {{name: skin.matrix_world @ skin.pose.bones[name].head for name in ("right_hand_end", "left_hand_end")}}
    # The head: 6 cm below the body's highest point.
    evaluated = body.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    co = np.array([tuple(evaluated.matrix_world @ v.co) for v in mesh.vertices])
    evaluated.to_mesh_clear()
    points["head"] = Vector(co[co[:, 2].argmax()]) - Vector((0.0, 0.0, 0.06))
    seen = {{}}
    for name, point in points.items():
        uv = world_to_camera_view(scene, camera, point)
        ray = point - camera.location
        hit, location, _n, _i, obj, _m = scene.ray_cast(depsgraph, camera.location, ray.normalized(), distance=ray.length)
        seen[name] = {{
            "in_frame": bool(0.0 <= uv.x <= 1.0 and 0.0 <= uv.y <= 1.0 and uv.z > 0.0),
            "first_hit": obj.name if hit else None,
            "short_by": float(ray.length - (location - camera.location).length) if hit else 0.0,
            "body": body.name,
        }}
    result[view] = seen
print("RESULT " + json.dumps(result))
"""


def _posed(tmp: Path, name: str, right: str, left: str) -> Path:
    out = tmp / f"{name}.glb"
    done = subprocess.run(
        [CLI, "pose-scene", "--scene", CABIN, "--out", out, "--right", right, "--left", left],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    return out


def _probe(tmp: Path, scene: Path, extra_views: dict | None = None) -> dict:
    script = tmp / "probe.py"
    probe = PROBE.format(render_dir=str(RENDER_DIR), scene=str(scene), extra_views=extra_views or {})
    script.write_text(textwrap.dedent(probe))
    user, temp = tmp / "blender_user", tmp / "temp"
    user.mkdir(exist_ok=True)
    temp.mkdir(exist_ok=True)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user), TMPDIR=str(temp), PYTHONDONTWRITEBYTECODE="1")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, cwd=tmp, timeout=240)
    assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
    line = next(l for l in done.stdout.splitlines() if l.startswith("RESULT "))
    return json.loads(line[len("RESULT "):])


def _visible(seen: dict) -> bool:
    return seen["in_frame"] and (seen["first_hit"] in (None, seen["body"]) or seen["short_by"] < NEAR)


BOTH = ("head", "right_hand_end", "left_hand_end")


@pytest.mark.parametrize(
    "task,right,left,front,side",
    [
        # From the windscreen, the head and both hands on the wheel (the old eye, below the
        # dashboard's top, saw the dashboard where the hands were and the wheel where the
        # chest was); from the passenger side the head and the near (right) hand, the left
        # one may be behind the body.
        ("grip_9_and_3", "wheel_3", "wheel_9", BOTH, ("head", "right_hand_end")),
        ("grip_10_and_2", "wheel_2", "wheel_10", BOTH, ("head", "right_hand_end")),
        # The radio sits under the dashboard's rear edge (the grip point 2 cm from the
        # centre stack, within the dashboard's height): neither view sees that hand.
        ("tune_radio", "radio", "wheel_9", ("head", "left_hand_end"), ("head",)),
    ],
)
def test_cabin_views_show_the_head_and_the_hands(tmp_path, task, right, left, front, side):
    seen = _probe(tmp_path, _posed(tmp_path, task, right, left))
    for view, names in (("front", front), ("side", side)):
        for name in names:
            assert _visible(seen[view][name]), (view, name, seen[view][name])


def _batch_view() -> tuple:
    """The batch renderer's default seated camera (addon/batch_worker.py, in the human's
    model frame) at the cabin's seat node, in the cabin's coordinates: frame 0 sits at the
    node, unrotated, so the model frame's axes are the cabin's."""
    import pygltflib  # noqa: PLC0415

    sys.path.insert(0, str(ROOT / "addon"))
    try:
        import batch_worker  # noqa: PLC0415
    finally:
        sys.path.remove(str(ROOT / "addon"))
    gltf = pygltflib.GLTF2().load(str(CABIN))
    seat = next(n for n in gltf.nodes if n.name == "seat")
    assert seat.rotation in (None, [0.0, 0.0, 0.0, 1.0])
    view = batch_worker.CAMERAS["seated"]
    place = lambda p: tuple(float(a + b) for a, b in zip(seat.translation, p))  # noqa: E731
    return place(view["eye"]), place(view["look"]), view["lens"]


with open(RENDER_DIR / "tasks.csv", newline="") as _tasks:
    import csv  # noqa: E402

    TASKS = [tuple(row.values()) for row in csv.DictReader(_tasks)]


@pytest.mark.parametrize("task,right,left", TASKS)
def test_the_batchs_seated_camera_shows_the_head_and_every_reaching_hand(tmp_path, task, right, left):
    """The batch's default seated camera sees the head and each hand that reaches, in every
    task the cabin ships: from the passenger seat at shoulder height, the centre stack hid
    the hand tuning the radio and the torso the hand at the door (found by an outside review
    of the contact sheet)."""
    seen = _probe(tmp_path, _posed(tmp_path, task, right, left), {"batch": _batch_view()})["batch"]
    wanted = ["head"] + [f"{hand}_hand_end" for hand, node in (("right", right), ("left", left)) if node]
    for name in wanted:
        assert _visible(seen[name]), (name, seen[name])
