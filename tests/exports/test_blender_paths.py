"""One posture through the three paths a user sees it by: the add-on's rig posed in
Blender, the engine's glTF imported into Blender, the engine's USD imported into Blender
(Blender's own importers, headless bpy). The skinned body's world vertices must agree.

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
SAME = 1e-4  # metres: single-precision vertices and transforms

PROBE = """
import json, sys
sys.path.insert(0, {blender_tests!r})
import numpy as np
import session
bpy, addon = session.start_from_source()
from addon import rig as rigmod

def world_vertices(obj):
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    co = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    m = np.array(evaluated.matrix_world)
    evaluated.to_mesh_clear()
    return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]

def imported_body(load):
    before = set(bpy.data.objects.keys())
    load()
    new = [o for o in bpy.data.objects if o.name not in before and o.type == "MESH"]
    body = max(new, key=lambda o: len(o.data.vertices))
    bpy.context.scene.frame_set(1)
    bpy.context.view_layer.update()
    return world_vertices(body)

rig = session.add_human("m50")
rig.location = (0.0, 0.0, 0.0)   # frame 0 at the origin, as in the engine's files
rigmod.apply_pose(rig, rigmod.compiled(rig), np.array({q!r}))
bpy.context.view_layer.update()
addon_body = world_vertices(next(c for c in rig.children if c.type == "MESH"))
bodies = {{
    "gltf": imported_body(lambda: bpy.ops.import_scene.gltf(filepath={gltf!r})),
    "usd": imported_body(lambda: bpy.ops.wm.usd_import(filepath={usd!r})),
}}
print("RESULT " + json.dumps({{k: float(np.abs(v - addon_body).max()) if v.shape == addon_body.shape else None
                              for k, v in bodies.items()}}))
"""


@pytest.fixture(scope="module")
def paths(tmp_path_factory) -> dict:
    """Paper set 3, both hands: the engine's solve, its glTF and USD, and the vertex
    differences of the two imports from the add-on's rig posed with the solve's q."""
    tmp = tmp_path_factory.mktemp("blender_paths")
    gltf, usd = tmp / "pose.glb", tmp / "pose.usda"
    done = subprocess.run(
        [CLI, "solve", "--unit", "cm", "--right", "-41.3,44.5,60.9", "--left=-36.4,44.4,63.8",
         "--json", "--gltf", gltf, "--usd", usd],
        capture_output=True, text=True,
    )
    assert done.returncode == 0, done.stderr
    q = json.loads(done.stdout)["q"]
    script = tmp / "probe.py"
    script.write_text(textwrap.dedent(PROBE.format(
        blender_tests=str(ROOT / "tests" / "blender"), q=q, gltf=str(gltf), usd=str(usd))))
    user, temp = tmp / "blender_user", tmp / "temp"
    user.mkdir()
    temp.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user), TMPDIR=str(temp), PYTHONDONTWRITEBYTECODE="1")
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, cwd=tmp, timeout=240)
    assert run.returncode == 0, (run.stdout + run.stderr)[-4000:]
    return json.loads(next(l for l in run.stdout.splitlines() if l.startswith("RESULT "))[len("RESULT "):])


def test_engine_gltf_in_blender_is_the_addons_posture(paths):
    assert paths["gltf"] is not None and paths["gltf"] < SAME, paths


def test_engine_usd_of_one_posture_in_blender_is_the_addons_posture(paths):
    # A single posture is a time sample at 0 besides the default: Blender 5.0's USD
    # importer reads only time samples (from the default alone, the bind pose).
    assert paths["usd"] is not None and paths["usd"] < SAME, paths


@pytest.mark.parametrize("body", ["m50", "f05", "m95"])
def test_seated_feet_stay_above_the_cabin_floor(body):
    # The seated legs are a driver's (shanks forward and down): hung straight down they
    # went 10 to 20 cm through the cabin's floor.
    import pygltflib  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415
    import reachpose  # noqa: PLC0415

    gltf = pygltflib.GLTF2().load(str(CABIN))
    seat = next(n for n in gltf.nodes if n.name == "seat")
    lowest = np.array(reachpose.Model.builtin(body).body_mesh(posture="seated")["positions"])[:, 1].min()
    # The floor's top is at y = 0; the seat is the m50's and does not move, so the m95's
    # heels go 1 cm into the floor and the f05's stay 5 cm above it.
    assert -0.012 < seat.translation[1] + lowest < 0.06
