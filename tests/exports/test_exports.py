"""Files the engine writes, read back by independent readers: the Khronos glTF validator
(npm `gltf-validator`), pygltflib for glTF node transforms, pxr (usd-core) with UsdSkel for
USD; compared with the engine's forward kinematics through the Python bindings. And a
headless Workbench render of every cabin task, with bpy.

Run from the repository root after `cargo build --release` (tests/run.sh does it all)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pygltflib
import pytest
import reachpose
from pxr import Usd, UsdGeom, UsdSkel, UsdValidation

ROOT = Path(__file__).resolve().parents[2]
# Where cargo put the release binary (CARGO_TARGET_DIR, as cargo reads it, else target/).
CLI = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")).resolve() / "release" / "reachpose"
CABIN = ROOT / "scenes" / "vehicle_interior" / "cabin.glb"
TASKS = ROOT / "scenes" / "vehicle_interior" / "tasks.csv"
RENDER = ROOT / "scenes" / "vehicle_interior" / "render.py"
VALIDATOR = Path(__file__).with_name("validate.mjs")
PAPER_SETS_CM = [
    ((-41.7, -4.3, 38.7), (39.1, -4.4, 40.1)),
    ((-65.3, 44.7, -41.0), (39.4, -5.2, 40.6)),
    ((-41.3, 44.5, 60.9), (-36.4, 44.4, 63.8)),
]
MODEL = reachpose.Model.default()


def run_cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    result = subprocess.run([CLI, *map(str, args)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return result


def validate(paths: list[Path]) -> list[dict]:
    result = subprocess.run(
        ["node", VALIDATOR, *map(str, paths)],
        capture_output=True,
        text=True,
        cwd=VALIDATOR.parent,
    )
    assert result.returncode == 0, result.stderr
    return [json.loads(line) for line in result.stdout.splitlines()]


def glb_chunks(path: Path) -> tuple[dict, bytes]:
    """The JSON and binary chunks of a .glb, read as the format defines them."""
    data = path.read_bytes()
    assert data[:4] == b"glTF"
    json_length = int.from_bytes(data[12:16], "little")
    document = json.loads(data[20 : 20 + json_length])
    rest = data[20 + json_length :]
    binary = rest[8 : 8 + int.from_bytes(rest[:4], "little")] if rest else b""
    return document, binary


def node_worlds(path: Path) -> dict[str, np.ndarray]:
    """World matrix of every named node of the default scene (pygltflib)."""
    gltf = pygltflib.GLTF2().load(str(path))

    def local(node: pygltflib.Node) -> np.ndarray:
        if node.matrix:
            return np.array(node.matrix, dtype=float).reshape(4, 4).T
        m = np.eye(4)
        x, y, z, w = node.rotation or (0.0, 0.0, 0.0, 1.0)
        m[:3, :3] = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
        m[:3, :3] *= np.array(node.scale or (1.0, 1.0, 1.0))
        m[:3, 3] = node.translation or (0.0, 0.0, 0.0)
        return m

    worlds: dict[str, np.ndarray] = {}

    def walk(index: int, parent: np.ndarray) -> None:
        node = gltf.nodes[index]
        world = parent @ local(node)
        if node.name:
            worlds.setdefault(node.name, world)
        for child in node.children or []:
            walk(child, world)

    for index in gltf.scenes[gltf.scene or 0].nodes:
        walk(index, np.eye(4))
    return worlds


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("exports")


@pytest.fixture(scope="module")
def single(out: Path) -> dict:
    """One posture: paper set 1, both hands, as glTF and USD."""
    right, left = PAPER_SETS_CM[0]
    result = run_cli(
        "solve",
        "--unit", "cm",
        "--right", ",".join(map(str, right)),
        "--left", ",".join(map(str, left)),
        "--json",
        "--gltf", out / "single.glb",
        "--usd", out / "single.usda",
    )
    return json.loads(result.stdout)


@pytest.fixture(scope="module")
def batch(out: Path) -> list[dict]:
    """The paper's three sets and a one-handed row as a batch: an animation."""
    rows = [[*r, *l] for r, l in PAPER_SETS_CM] + [[-30.0, 10.0, 35.0, "", "", ""]]
    table = out / "batch.csv"
    with table.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["rx", "ry", "rz", "lx", "ly", "lz"])
        writer.writerows(rows)
    result = run_cli(
        "solve-batch", "--input", table, "--unit", "cm",
        "--gltf", out / "batch.glb", "--usd", out / "batch.usda",
    )
    return [json.loads(line) for line in result.stdout.splitlines()]


@pytest.fixture(scope="module")
def paper(out: Path) -> Path:
    directory = out / "paper"
    run_cli("paper", "--out", directory)
    return directory


def read_tasks() -> list[dict[str, str]]:
    with TASKS.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def posed_tasks(out: Path) -> dict[str, tuple[Path, dict]]:
    posed = {}
    for task in read_tasks():
        path = out / f"cabin_{task['name']}.glb"
        result = run_cli(
            "pose-scene", "--scene", CABIN, "--out", path,
            "--right", task["right_target"], "--left", task["left_target"], "--json",
        )
        posed[task["name"]] = (path, json.loads(result.stdout))
    return posed


def test_every_glb_the_engine_writes_is_valid(single, batch, paper, posed_tasks, out):
    files = [out / "single.glb", out / "batch.glb", CABIN]
    files += sorted(paper.glob("*.glb"))
    files += [path for path, _ in posed_tasks.values()]
    assert len(files) == 3 + 6 + len(read_tasks())
    for report in validate(files):
        assert report["errors"] == 0 and report["warnings"] == 0, report
        # Infos only for the cabin's empty placement nodes.
        assert all("NODE_EMPTY" in m for m in report["messages"]), report


def test_gltf_joints_are_the_engines_frame_transforms(single, out):
    q = np.array(single["q"])
    worlds = node_worlds(out / "single.glb")
    for name, transform in zip(MODEL.frame_names, MODEL.frame_transforms(q)):
        assert np.abs(worlds[name] - transform).max() < 1e-5, name
    for name, effector in single["effectors"].items():
        end = worlds[f"{name}_end"][:3, 3]
        assert np.linalg.norm(end - np.array(effector["target"])) < 1e-4
        assert np.linalg.norm(worlds[f"target_{name}"][:3, 3] - effector["target"]) < 1e-6


def paper_solutions() -> dict[str, dict]:
    """The engine's answers for the files `paper --out` writes, by file stem."""
    solutions = {}
    for n, (right, left) in enumerate(PAPER_SETS_CM, start=1):
        for mode, hands in (("dual", {"right": right, "left": left}), ("single", {"right": right})):
            solution = MODEL.solve(**hands, unit="cm")
            solutions[f"set{n}_{mode}"] = {"q": list(solution.q)}
    return solutions


def test_usd_joints_equal_fk_at_every_time_sample(single, batch, paper, out):
    files = [(out / "single.usda", [single]), (out / "batch.usda", batch)]
    files += [(paper / f"{stem}.usda", [row]) for stem, row in paper_solutions().items()]
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    for path, rows in files:
        stage = Usd.Stage.Open(str(path))
        # USD's own validators (UsdSkel bindings, stage metadata, composition, ...).
        errors = UsdValidation.ValidationContext(validators).Validate(stage)
        assert not errors, (path, [(e.GetName(), e.GetMessage()) for e in errors])
        assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
        assert UsdGeom.GetStageUpAxis(stage) == "Y"
        assert stage.GetTimeCodesPerSecond() == 24.0
        assert stage.GetEndTimeCode() == len(rows) - 1
        assert "provenance" in stage.GetRootLayer().customLayerData
        root = UsdSkel.Root(stage.GetPrimAtPath("/Human"))
        cache = UsdSkel.Cache()
        cache.Populate(root, Usd.PrimDefaultPredicate)
        query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Human/Skeleton")))
        assert query
        names = [str(j).split("/")[-1] for j in query.GetJointOrder()]
        # Row k at time k; at the default time (a viewer that plays no animation) the
        # first row, a single posture's only one.
        times = [(Usd.TimeCode(k), row) for k, row in enumerate(rows)]
        for time, row in times + [(Usd.TimeCode.Default(), rows[0])]:
            transforms = query.ComputeJointSkelTransforms(time)
            fk = MODEL.frame_transforms(np.array(row["q"]))
            for name, expected in zip(MODEL.frame_names, fk):
                # USD matrices are row-vector: transpose to compare.
                got = np.array(transforms[names.index(name)]).T
                assert np.abs(got - expected).max() < 1e-5, (path.name, time, name)
        # A time sample per row, a single posture's too (Blender's importer reads only
        # time samples).
        animation = UsdSkel.Animation(stage.GetPrimAtPath("/Human/Skeleton/Postures"))
        assert animation.GetRotationsAttr().GetNumTimeSamples() == len(rows)
        # The body mesh is bound to the skeleton, every vertex with one influence.
        bindings = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
        assert len(bindings) == 1
        targets = bindings[0].GetSkinningTargets()
        assert [t.GetPrim().GetName() for t in targets] == ["Body"]
        assert targets[0].HasJointInfluences()
        assert targets[0].GetNumInfluencesPerComponent() == 1


def test_batch_glb_is_an_animation_at_24_per_second(batch, out):
    gltf = pygltflib.GLTF2().load(str(out / "batch.glb"))
    assert len(gltf.animations) == 1
    sampler = gltf.animations[0].samplers[0]
    times = gltf.accessors[sampler.input]
    assert times.count == len(batch)
    assert times.max[0] == pytest.approx((len(batch) - 1) / 24.0)


def test_paper_out_writes_the_named_files(paper):
    expected = {
        f"set{n}_{mode}.{ext}"
        for n in (1, 2, 3)
        for mode in ("dual", "single")
        for ext in ("glb", "usda")
    }
    assert {p.name for p in paper.iterdir()} == expected
    # Not overwritten without --force: exit 2, the files untouched.
    before = {p.name: p.read_bytes() for p in paper.iterdir()}
    result = subprocess.run([CLI, "paper", "--out", str(paper)], capture_output=True, text=True)
    assert result.returncode == 2 and "--force" in result.stderr
    assert {p.name: p.read_bytes() for p in paper.iterdir()} == before


def test_every_task_is_posed_into_the_cabin(posed_tasks):
    cabin, cabin_binary = glb_chunks(CABIN)
    grips = node_worlds(CABIN)
    for task in read_tasks():
        path, solution = posed_tasks[task["name"]]
        assert solution["status"] == "converged", task
        posed, posed_binary = glb_chunks(path)
        # Everything in the cabin kept, unchanged, in order; its binary data too.
        kinds = ("nodes", "meshes", "materials", "textures", "images", "samplers",
                 "accessors", "bufferViews")
        for kind in kinds:
            before, after = cabin[kind], posed[kind]
            assert after[: len(before)] == before, kind
        assert posed_binary[: len(cabin_binary)] == cabin_binary
        (human,) = [n for n in posed["nodes"] if n.get("name") == "reachpose_root"]
        assert human["extras"]["model"] == MODEL.name and human["extras"]["solver"]
        worlds = node_worlds(path)
        for hand, node in (("right_hand", task["right_target"]), ("left_hand", task["left_target"])):
            if not node:
                assert hand not in solution["effectors"]
                continue
            end = worlds[f"{hand}_end"][:3, 3]
            assert np.linalg.norm(end - grips[node][:3, 3]) < 1e-4, (task["name"], hand)
        # Frame 0 sits at the seat.
        assert np.abs(worlds["reachpose_root"] - grips["seat"]).max() < 1e-6


def test_renders_of_the_posed_cabin_are_not_blank(posed_tasks, out):
    from PIL import Image  # noqa: PLC0415 - only this test needs it

    pictures = {}
    for name, (path, _) in posed_tasks.items():
        png = out / f"{name}.png"
        # A relative output path, as the README's command gives it (Blender read it
        # against a .blend file there is none of, and could not save).
        subprocess.run(
            [sys.executable, str(RENDER), str(path), png.name, "--resolution", "320x240"],
            check=True,
            capture_output=True,
            cwd=out,
        )
        pixels = np.asarray(Image.open(png).convert("RGB"), dtype=float)
        assert pixels.std() > 10, f"{name}: blank render"
        pictures[name] = pixels
    # Different tasks, different pictures.
    assert np.abs(pictures["grip_9_and_3"] - pictures["tune_radio"]).mean() > 1.0


def test_python_exports_match_fk(out):
    model = MODEL
    right, left = (np.array(p) / 100.0 for p in PAPER_SETS_CM[2])
    first = model.solve(right=right, left=left)
    second = model.solve(right=right + (0.0, 0.0, -0.1), left=left, initial=first.q)
    qs = np.stack([first.q, second.q])
    glb, usda = out / "python.glb", out / "python.usda"
    reachpose.export_gltf(model, first.q, glb, targets={"right_hand": right, "left_hand": left})
    reachpose.export_usd(model, qs, usda, legs="seated")
    (report,) = validate([glb])
    assert report["errors"] == 0 and report["warnings"] == 0, report
    # Provenance as the CLI's, less what only a solve knows (it held generator and model).
    provenance = glb_chunks(glb)[0]["asset"]["extras"]
    assert provenance["model"] == model.name and provenance["units"].startswith("metres")
    assert np.allclose(provenance["postures"][0]["targets"]["right_hand"], right)
    worlds = node_worlds(glb)
    for name, transform in zip(model.frame_names, model.frame_transforms(first.q)):
        assert np.abs(worlds[name] - transform).max() < 1e-5, name
    stage = Usd.Stage.Open(str(usda))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Human"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Human/Skeleton")))
    names = [str(j).split("/")[-1] for j in query.GetJointOrder()]
    for k, q in enumerate(qs):
        transforms = query.ComputeJointSkelTransforms(Usd.TimeCode(k))
        hand = names.index("right_hand_end")
        expected = model.forward(q)["right_hand"]
        assert np.linalg.norm(np.array(transforms[hand].ExtractTranslation()) - expected) < 1e-5
    # Existing files are kept unless overwrite=True; bad postures are ValueErrors.
    with pytest.raises(FileExistsError):
        reachpose.export_gltf(model, first.q, glb)
    with pytest.raises(ValueError, match="30 dofs"):
        reachpose.export_usd(model, first.q[:5], out / "short.usda")
    bad = first.q.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="spine_2_lateral"):
        reachpose.export_usd(model, bad, out / "nan.usda")
    with pytest.raises(ValueError, match="legs"):
        reachpose.export_gltf(model, first.q, out / "legs.glb", legs="kneeling")
    # A marker as far as no target may be (1e300 m became infinity in the glTF).
    with pytest.raises(ValueError, match=r"targets\[\"right_hand\"\] has a coordinate beyond 1e6 m"):
        reachpose.export_gltf(model, first.q, out / "far.glb", targets={"right_hand": (1e300, 0, 0)})
    assert not (out / "far.glb").exists()
    # A directory is no file to write, overwrite or not (it was "exists; pass
    # overwrite=True", and then "Is a directory").
    for overwrite in (False, True):
        with pytest.raises(OSError, match="is a directory; give the path of a file"):
            reachpose.export_gltf(model, first.q, out, overwrite=overwrite)
    reachpose.export_gltf(model, second.q, glb, overwrite=True)
    assert np.abs(node_worlds(glb)["right_palm"][:3, 3] - model.forward(second.q)["right_hand"]).max() < 1e-5


def test_pose_scene_in_a_scaled_scene(tmp_path):
    # A scene modelled in millimetres (the root scaled by 0.001), the seat turned 30
    # degrees about the vertical, the targets under a parent scaled unevenly: the human is
    # seated at the seat's position and orientation at its own size, and its hands reach
    # the target nodes' world positions.
    turn = np.radians(30.0)
    seat_world = np.eye(4)
    seat_world[:3, :3] = [[np.cos(turn), 0, np.sin(turn)], [0, 1, 0], [-np.sin(turn), 0, np.cos(turn)]]
    seat_world[:3, 3] = [0.2, 0.0, 0.3]
    targets = {"right_hand": (-0.417, -0.043, 0.387), "left_hand": (0.391, -0.044, 0.401)}
    world_targets = {h: (seat_world @ np.append(p, 1.0))[:3] for h, p in targets.items()}
    props_scale = np.array([3.0, 1.5, 0.7])
    nodes = [
        pygltflib.Node(name="vehicle", scale=[0.001] * 3, children=[1, 2]),
        pygltflib.Node(
            name="seat",
            translation=list(seat_world[:3, 3] * 1000.0),
            rotation=[0.0, float(np.sin(turn / 2)), 0.0, float(np.cos(turn / 2))],
        ),
        pygltflib.Node(name="props", scale=list(props_scale), children=[3, 4]),
    ]
    for hand, point in world_targets.items():
        local = point / (0.001 * props_scale)
        nodes.append(pygltflib.Node(name=f"target_{hand}", translation=list(local)))
    scene = pygltflib.GLTF2(scenes=[pygltflib.Scene(nodes=[0])], scene=0, nodes=nodes)
    scene_path, out_path = tmp_path / "mm.glb", tmp_path / "posed.glb"
    scene.save_binary(str(scene_path))

    result = run_cli("pose-scene", "--scene", scene_path, "--out", out_path, "--json")
    solution = json.loads(result.stdout)
    assert solution["status"] == "converged"
    for hand, target in targets.items():
        assert np.allclose(solution["effectors"][hand]["target"], target, atol=1e-6)
    worlds = node_worlds(out_path)
    fk = MODEL.frame_transforms(np.array(solution["q"]))
    for name, transform in zip(MODEL.frame_names, fk):
        assert np.abs(worlds[name] - seat_world @ transform).max() < 1e-5, name
    for hand, point in world_targets.items():
        assert np.linalg.norm(worlds[f"{hand}_end"][:3, 3] - point) < 1e-4, hand
    report = validate([out_path])[0]
    assert report["errors"] == 0, report


def test_usd_of_a_model_named_with_any_text_reads_back(tmp_path):
    # The model's name is free text, written into customLayerData: a carriage return in
    # it (raw in a .usda string) made pxr refuse the whole file.
    document = json.loads(MODEL.to_json())
    document["name"] = 'line\rbreak\nquote" back\\slash\ttab \x01 日本'
    model_path, usd_path = tmp_path / "named.json", tmp_path / "named.usda"
    model_path.write_text(json.dumps(document), encoding="utf-8")
    result = run_cli(
        "solve", "--model", model_path, "--right=-0.3,0.1,0.35", "--json", "--usd", usd_path
    )
    stage = Usd.Stage.Open(str(usd_path))
    layer_data = stage.GetRootLayer().customLayerData
    assert layer_data["model"] == document["name"]
    assert json.loads(layer_data["provenance"])["model"] == document["name"]
    solution = json.loads(result.stdout)
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath("/Human/Skeleton"))
    query = UsdSkel.Cache().GetSkelQuery(skeleton)
    transforms = query.ComputeJointSkelTransforms(Usd.TimeCode.Default())
    fk = MODEL.frame_transforms(np.array(solution["q"]))
    palm = MODEL.frame_names.index("right_palm") + 1  # joint 0 is the root
    assert np.abs(np.array(transforms[palm]).T - fk[palm - 1]).max() < 1e-5
