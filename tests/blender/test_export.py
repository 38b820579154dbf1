"""glTF and USD written by Blender's exporters, read back by pygltflib and pxr."""

from __future__ import annotations

import json

import numpy as np
import pygltflib
import pytest
import reachpose

KEYED_FRAME = 10
FPS = 24

SCENE = """
import json
import numpy as np
import session
bpy, addon = session.start_from_source()
scene = bpy.context.scene
rig = session.add_human()
rig.location = (0.4, -0.2, rig.location.z)
rig.rotation_euler = (0.0, 0.0, 0.5)
session.update()
scene.frame_set(1)
assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
scene.frame_set({frame})
session.place_paper_set(rig, 3)
assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
session.update()
posed = {{pb.name: list(rig.matrix_world @ pb.head) for pb in rig.pose.bones}}
rest = {{b.name: list(rig.matrix_world @ b.head_local) for b in rig.data.bones}}
model = session.model_of(rig)
neutral = model.frame_transforms(model.neutral)
# The rest heads are the model's neutral frame origins: a frame's parent's origin heads its
# bone (m50's joints sit on their parents' origins), and an offset bone (the clavicle's,
# moving with the spine) starts at the origin of the frame it moves with.
from mathutils import Vector
for b in rig.data.bones:
    frame = b.get("reachpose_frame")
    if frame:
        i = model.frame_names.index(frame)
        start = i if "reachpose_offset" in b else model.frame_parents[i]
        x, y, z = neutral[start, :3, 3] if start is not None else (0.0, 0.0, 0.0)
        assert (b.head_local - Vector((x, -z, y))).length < 1e-6, b.name
selected = [o.name for o in bpy.context.view_layer.objects if o.select_get()]
result = bpy.ops.reachpose.{op}(filepath={path!r})
assert result == {{'FINISHED'}}, result
assert [o.name for o in bpy.context.view_layer.objects if o.select_get()] == selected
session.emit({{"posed": posed, "rest": rest}})
"""


def blender_to_gltf(p) -> np.ndarray:
    x, y, z = p
    return np.array([x, z, -y])


def _accessor(gltf: pygltflib.GLTF2, blob: bytes, index: int) -> np.ndarray:
    accessor = gltf.accessors[index]
    view = gltf.bufferViews[accessor.bufferView]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[accessor.type]
    assert accessor.componentType == pygltflib.FLOAT
    start = (view.byteOffset or 0) + (accessor.byteOffset or 0)
    data = np.frombuffer(blob, dtype="<f4", count=accessor.count * width, offset=start)
    return data.reshape(accessor.count, width).astype(np.float64)


def _quat_matrix(x, y, z, w) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _world_positions(gltf: pygltflib.GLTF2, blob: bytes, time: float | None) -> dict[str, np.ndarray]:
    """Every node's world position, with the animation sampled at a key time (None: rest TRS)."""
    trs = {}
    for i, node in enumerate(gltf.nodes):
        trs[i] = {
            "translation": np.array(node.translation or [0, 0, 0], dtype=float),
            "rotation": np.array(node.rotation or [0, 0, 0, 1], dtype=float),
            "scale": np.array(node.scale or [1, 1, 1], dtype=float),
        }
    if time is not None:
        for animation in gltf.animations:
            for channel in animation.channels:
                sampler = animation.samplers[channel.sampler]
                times = _accessor(gltf, blob, sampler.input)[:, 0]
                key = int(np.argmin(np.abs(times - time)))
                assert abs(times[key] - time) < 1e-4, (times, time)
                trs[channel.target.node][channel.target.path] = _accessor(gltf, blob, sampler.output)[key]
    local = {}
    for i, t in trs.items():
        m = np.eye(4)
        m[:3, :3] = _quat_matrix(*t["rotation"]) * t["scale"]
        m[:3, 3] = t["translation"]
        local[i] = m
    parent = {c: i for i, n in enumerate(gltf.nodes) for c in (n.children or [])}
    world = {}

    def resolve(i: int) -> np.ndarray:
        if i not in world:
            world[i] = (resolve(parent[i]) @ local[i]) if i in parent else local[i]
        return world[i]

    return {gltf.nodes[i].name: resolve(i)[:3, 3] for i in range(len(gltf.nodes))}


def test_gltf_keeps_skin_animation_and_the_neutral_bind_pose(run_blender, out_dir):
    path = out_dir / "human.glb"
    result, _ = run_blender(SCENE.format(frame=KEYED_FRAME, op="export_gltf", path=str(path)))
    gltf = pygltflib.GLTF2().load(str(path))
    blob = gltf.binary_blob()
    joints = {gltf.nodes[j].name for j in gltf.skins[0].joints}
    assert joints == set(result["posed"])
    assert any(m.primitives[0].attributes.JOINTS_0 is not None for m in gltf.meshes)
    posed = _world_positions(gltf, blob, KEYED_FRAME / FPS)
    rest = _world_positions(gltf, blob, None)
    for name in joints:
        assert np.linalg.norm(posed[name] - blender_to_gltf(result["posed"][name])) < 1e-3, name
        assert np.linalg.norm(rest[name] - blender_to_gltf(result["rest"][name])) < 1e-3, name
    # The inverse bind matrices are the rest (neutral) pose too.
    ibm = _accessor(gltf, blob, gltf.skins[0].inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    for k, j in enumerate(gltf.skins[0].joints):
        name = gltf.nodes[j].name
        bind = np.linalg.inv(ibm[k])[:3, 3]
        assert np.linalg.norm(bind - blender_to_gltf(result["rest"][name])) < 1e-3, name
    # The file says which body it holds: the rig's model, whole, in the armature's extras,
    # and each bone's model frame (a bone a segment: the frame it ends at) in its own.
    (armature,) = [n for n in gltf.nodes if isinstance(n.extras, dict) and "reachpose_model" in n.extras]
    model = reachpose.Model.from_json(armature.extras["reachpose_model"])
    assert model.to_json() == reachpose.Model.default().to_json()
    frames = {gltf.nodes[j].extras.get("reachpose_frame") for j in gltf.skins[0].joints} - {None}
    assert frames <= set(model.frame_names) and {"right_palm", "left_palm"} <= frames


def test_usd_keeps_skel_animation_and_the_neutral_bind_pose(run_blender, out_dir):
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom, UsdSkel, UsdValidation

    path = out_dir / "human.usda"
    result, _ = run_blender(SCENE.format(frame=KEYED_FRAME, op="export_usd", path=str(path)))
    stage = Usd.Stage.Open(str(path))
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert not errors, [(e.GetName(), e.GetMessage()) for e in errors]
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    skeletons = [p for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton)]
    assert len(skeletons) == 1
    skeleton = UsdSkel.Skeleton(skeletons[0])
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(skeletons[0].GetParent()), Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(skeleton)
    names = [str(j).split("/")[-1] for j in query.GetJointOrder()]
    by_usd_name = {name.replace(".", "_"): name for name in result["posed"]}
    assert sorted(names) == sorted(by_usd_name)
    skel_to_world = np.array(UsdGeom.Xformable(skeletons[0]).ComputeLocalToWorldTransform(KEYED_FRAME)).T
    posed = query.ComputeJointSkelTransforms(KEYED_FRAME)
    binds = skeleton.GetBindTransformsAttr().Get()
    rest_world = np.array(UsdGeom.Xformable(skeletons[0]).ComputeLocalToWorldTransform(1)).T  # the rig object does not move
    assert len(binds) == len(names)
    for k, usd_name in enumerate(names):
        name = by_usd_name[usd_name]
        head = (skel_to_world @ np.array(posed[k]).T)[:3, 3]
        assert np.linalg.norm(head - np.array(result["posed"][name])) < 1e-3, name
        bind_head = (rest_world @ np.array(binds[k]).T)[:3, 3]
        assert np.linalg.norm(bind_head - np.array(result["rest"][name])) < 1e-3, name


def test_gltf_exports_only_the_rigs_active_action(run_blender, tmp_path):
    """Other actions in the file (an older take of the rig kept with a fake user, one on
    an NLA track, another armature's) are not written: one animation, the rig's keyed one."""
    path = tmp_path / "takes.glb"
    result, _ = run_blender(
        f"""
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        scene.frame_set(3)
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
        old = rig.animation_data.action.copy()
        old.name = "OldTake"
        old.use_fake_user = True
        stashed = rig.animation_data.action.copy()
        stashed.name = "OnTrack"
        track = rig.animation_data.nla_tracks.new()
        track.strips.new("OnTrack", 50, stashed)
        scene.frame_set(12)
        session.place_paper_set(rig, 3)
        assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
        other = bpy.data.objects.new("Other", bpy.data.armatures.new("Other"))
        scene.collection.objects.link(other)
        other.keyframe_insert("location", frame=1)
        other.location.x = 1.0
        other.keyframe_insert("location", frame=40)
        bpy.context.view_layer.objects.active = rig
        assert bpy.ops.reachpose.export_gltf(filepath={str(path)!r}) == {{'FINISHED'}}
        session.emit({{"action": rig.animation_data.action.name, "bones": [b.name for b in rig.data.bones if "reachpose_frame" in b]}})
        """
    )
    gltf = pygltflib.GLTF2().load(str(path))
    blob = gltf.binary_blob()
    assert [a.name for a in gltf.animations] == [result["action"]], [a.name for a in gltf.animations]
    animation = gltf.animations[0]
    targets = {gltf.nodes[c.target.node].name for c in animation.channels}
    # The posed bones, and the root (sampled too, never keyed); nothing of the other armature.
    assert targets == set(result["bones"]) | {"root"}, targets ^ set(result["bones"])
    for channel in animation.channels:
        times = _accessor(gltf, blob, animation.samplers[channel.sampler].input)[:, 0]
        # Keyed on frames 3 and 12, sampled every frame between (force sampling).
        assert abs(times[0] - 3 / FPS) < 1e-4 and abs(times[-1] - 12 / FPS) < 1e-4, times


def test_a_posture_solved_without_keys_is_exported(run_blender, tmp_path):
    """Live mode and Solve with Key off leave no action: the glTF carries the posture as a
    one-frame animation at the current frame (it held the neutral pose only, and USD the
    posture), and the temporary action is gone again after the export."""
    path = tmp_path / "unkeyed.glb"
    result, _ = run_blender(
        f"""
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        scene.frame_set(7)
        session.place_paper_set(rig, 2)
        assert bpy.ops.reachpose.solve(key=False) == {{'FINISHED'}}
        session.update()
        posed = {{pb.name: list(rig.matrix_world @ pb.head) for pb in rig.pose.bones}}
        rest = {{b.name: list(rig.matrix_world @ b.head_local) for b in rig.data.bones}}
        # An action on the armature data (a keyed custom property): keying the rig could
        # add a slot to it, and the export then deleted it.
        rig.data["glow"] = 1.0
        rig.data.keyframe_insert('["glow"]', frame=1)
        theirs = rig.data.animation_data.action
        assert bpy.ops.reachpose.export_gltf(filepath={str(path)!r}) == {{'FINISHED'}}
        assert rig.animation_data is None and list(bpy.data.actions) == [theirs], list(bpy.data.actions)
        assert rig.data.animation_data.action == theirs
        session.emit({{"posed": posed, "rest": rest, "still": session.effector_tail_misses(rig)}})
        """
    )
    gltf = pygltflib.GLTF2().load(str(path))
    blob = gltf.binary_blob()
    assert len(gltf.animations) == 1
    posed = _world_positions(gltf, blob, 7 / FPS)
    rest = _world_positions(gltf, blob, None)
    moved = 0.0
    for name in result["posed"]:
        assert np.linalg.norm(posed[name] - blender_to_gltf(result["posed"][name])) < 1e-3, name
        assert np.linalg.norm(rest[name] - blender_to_gltf(result["rest"][name])) < 1e-3, name
        moved = max(moved, float(np.linalg.norm(np.subtract(result["posed"][name], result["rest"][name]))))
    assert moved > 0.3, moved
    assert max(result["still"].values()) < 1e-3  # the pose is the same after the export


def test_hidden_rig_or_body_is_exported_and_stays_hidden(run_blender, tmp_path):
    """The exporters take selected objects, and Blender selects no hidden one: a body hidden
    with the eye icon or disabled in viewports was left out of the glTF and the USD (no
    mesh), a hidden rig left a mesh with no skeleton, all reported as exported; a body in
    an excluded collection was a Python traceback. Now hidden parts are exported and hidden
    again after; one the view layer cannot select is an ERROR naming it."""
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom, UsdSkel

    result, _ = run_blender(
        f"""
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
        body = bpy.data.objects[rig.name + ".body"]
        body.hide_set(True)
        rig.hide_viewport = True
        assert bpy.ops.reachpose.export_gltf(filepath={str(tmp_path / "hidden.glb")!r}) == {{'FINISHED'}}
        assert bpy.ops.reachpose.export_usd(filepath={str(tmp_path / "hidden.usda")!r}) == {{'FINISHED'}}
        assert body.hide_get() and not body.hide_viewport
        assert rig.hide_viewport and not rig.hide_get()
        rig.hide_viewport = False
        # A body in a collection the view layer excludes, or one disabled in viewports, cannot be selected.
        bodies = bpy.data.collections.new("Bodies")
        bpy.context.scene.collection.children.link(bodies)
        for collection in list(body.users_collection):
            collection.objects.unlink(body)
        bodies.objects.link(body)
        switches = {{"exclude": bpy.context.view_layer.layer_collection.children["Bodies"], "hide_viewport": bodies}}
        errors = []
        for switch, holder in switches.items():
            setattr(holder, switch, True)
            bpy.context.view_layer.objects.active = rig
            for call, name in ((bpy.ops.reachpose.export_gltf, "x.glb"), (bpy.ops.reachpose.export_usd, "x.usda")):
                try:
                    call(filepath={str(tmp_path)!r} + "/" + switch + name)
                except RuntimeError as err:
                    errors.append(str(err))
                else:
                    raise AssertionError(f"{{switch}}: export did not fail")
                assert not body.hide_viewport and not rig.hide_viewport and not rig.hide_get()
            setattr(holder, switch, False)
        session.emit({{"errors": errors, "joints": len(rig.data.bones)}})
        """
    )
    assert len(result["errors"]) == 4 and all("'Human.body' cannot be exported" in e for e in result["errors"]), result
    assert not any(tmp_path.glob("exclude*")) and not any(tmp_path.glob("hide_viewport*"))
    gltf = pygltflib.GLTF2().load(str(tmp_path / "hidden.glb"))
    assert len(gltf.meshes) == 1 and len(gltf.skins) == 1
    assert len(gltf.skins[0].joints) == result["joints"]
    stage = Usd.Stage.Open(str(tmp_path / "hidden.usda"))
    assert any(p.IsA(UsdGeom.Mesh) for p in stage.Traverse())
    assert any(p.IsA(UsdSkel.Skeleton) for p in stage.Traverse())


def test_export_paths_without_or_with_a_wrong_extension_and_exporter_failures(run_blender, tmp_path):
    """A USD path without a USD extension (or a glTF name given to it) was a Python
    traceback from Blender's exporter; a glTF path without an extension was written as
    <path>.glb but reported as <path>. Now a missing extension gets the first one and the
    report names the file written; a foreign one, or a path the exporter cannot write (a
    folder), is an ERROR, nothing written."""
    (tmp_path / "folder.glb").mkdir()
    (tmp_path / "folder.usda").mkdir()
    result, output = run_blender(
        f"""
        import session
        bpy, addon = session.start_from_source()
        session.add_human()
        tmp = {str(tmp_path)!r}
        assert bpy.ops.reachpose.export_gltf(filepath=tmp + "/plain") == {{'FINISHED'}}
        assert bpy.ops.reachpose.export_usd(filepath=tmp + "/plain_usd") == {{'FINISHED'}}
        errors = {{}}
        for name, call, path in (
            ("usd_glb", bpy.ops.reachpose.export_usd, "/pose.glb"),
            ("gltf_usda", bpy.ops.reachpose.export_gltf, "/pose.usda"),
            ("usd_txt", bpy.ops.reachpose.export_usd, "/pose.txt"),
            ("gltf_folder", bpy.ops.reachpose.export_gltf, "/folder.glb"),
            ("usd_folder", bpy.ops.reachpose.export_usd, "/folder.usda"),
        ):
            try:
                call(filepath=tmp + path)
            except RuntimeError as err:
                errors[name] = str(err)
            else:
                raise AssertionError(name + " did not fail")
        session.emit(errors)
        """
    )
    assert f"exported {tmp_path / 'plain.glb'}" in output
    assert f"exported {tmp_path / 'plain_usd.usd'}" in output
    assert (tmp_path / "plain.glb").is_file() and (tmp_path / "plain_usd.usd").is_file()
    assert "Export USD writes .usd, .usda, .usdc, .usdz files" in result["usd_glb"]
    assert "Export USD writes" in result["usd_txt"]
    assert "Export glTF writes .glb, .gltf files" in result["gltf_usda"]
    for name in ("gltf_folder", "usd_folder"):
        assert "failed: " in result[name] and "Traceback" not in result[name], result[name]
    assert not any((tmp_path / n).exists() for n in ("pose.glb", "pose.usda", "pose.txt", "pose.glb.glb"))


def test_a_renamed_bone_or_an_invalid_model_is_an_export_error_not_a_traceback(run_blender, tmp_path):
    """A rig with no action is keyed for the glTF export from its stored model: a bone
    renamed since raised KeyError, an invalid stored model RigError, each a traceback out
    of the operator. Each is an ERROR naming it, with no file written, nothing left
    behind, and the user's selection as it was."""
    path = tmp_path / "posture.glb"
    run_blender(
        f"""
        import os
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.solve(key=False) == {{'FINISHED'}}
        selected = sorted(o.name for o in bpy.context.selected_objects)

        def export():
            bpy.context.view_layer.objects.active = rig
            try:
                bpy.ops.reachpose.export_gltf(filepath={str(path)!r})
            except RuntimeError as err:
                return str(err)
            raise AssertionError("exported")

        bone = next(b for b in rig.data.bones if "reachpose_frame" in b)
        name = bone.name
        bone.name = "renamed"
        message = export()
        assert f"rig 'Human' has no bone '{{name}}' (renamed or deleted)" in message, message
        assert "Traceback" not in message, message
        # Keyed (an action of its own), and to USD too: both had written a skeleton short
        # of the bone (glTF with a made-up one for its vertex group), extras of the whole
        # model, and FINISHED (a first-time user's audit).
        bone.name = name
        assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
        bone.name = "renamed"
        for operator, suffix in ((bpy.ops.reachpose.export_gltf, ".glb"), (bpy.ops.reachpose.export_usd, ".usda")):
            try:
                operator(filepath={str(path)!r}[:-4] + "_keyed" + suffix)
            except RuntimeError as err:
                assert f"has no bone '{{name}}'" in str(err), err
            else:
                raise AssertionError("exported a rig short of a bone")
            assert not os.path.exists({str(path)!r}[:-4] + "_keyed" + suffix)
        rig.animation_data_clear()
        for action in list(bpy.data.actions):
            bpy.data.actions.remove(action)
        bone.name = name
        model = rig["reachpose_model"]
        rig["reachpose_model"] = '{{"format": "reachpose-model/1"}}'
        message = export()
        assert "rig 'Human': stored model is invalid" in message, message
        assert "Traceback" not in message, message
        rig["reachpose_model"] = model
        assert not os.path.exists({str(path)!r})
        assert rig.animation_data is None and len(bpy.data.actions) == 0
        assert sorted(o.name for o in bpy.context.selected_objects) == selected
        """
    )


def test_a_rig_on_a_moving_parent_moves_in_the_gltf(run_blender, tmp_path):
    """A human in a moving cart: the glTF export of the rig and its children wrote the rig
    standing still (the exporter writes the motion of exported objects only), its joints
    up to 0.6 m from where Blender showed them, while USD had them right (a first-time
    user's audit). The rig's parents are exported with it, and the joints follow."""
    path = tmp_path / "cart.glb"
    result, output = run_blender(
        f"""
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        cart = bpy.data.objects.new("cart", None)
        scene.collection.objects.link(cart)
        rig = session.add_human()
        rig.parent = cart
        for frame, x, turn in ((1, 0.0, 0.0), (11, 0.3, 0.25), (21, 0.6, 0.5)):
            cart.location = (x, 0.0, 0.0)
            cart.rotation_euler = (0.0, 0.0, turn)
            cart.keyframe_insert("location", frame=frame)
            cart.keyframe_insert("rotation_euler", frame=frame)
        scene.frame_set(1)
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=21) == {{'FINISHED'}}
        posed = {{}}
        for frame in (1, 11, 21):
            scene.frame_set(frame)
            posed[frame] = {{pb.name: list(rig.matrix_world @ pb.head) for pb in rig.pose.bones}}
        bpy.context.view_layer.objects.active = rig
        assert bpy.ops.reachpose.export_gltf(filepath={str(path)!r}) == {{'FINISHED'}}
        session.emit({{"posed": posed, "fps": scene.render.fps / scene.render.fps_base}})
        # A parent the view layer cannot select (an excluded collection) is left out, with
        # a warning, as before parents were exported (it had made the export an error).
        vehicles = bpy.data.collections.new("Vehicles")
        scene.collection.children.link(vehicles)
        scene.collection.objects.unlink(cart)
        vehicles.objects.link(cart)
        bpy.context.view_layer.layer_collection.children["Vehicles"].exclude = True
        bpy.context.view_layer.objects.active = rig
        assert bpy.ops.reachpose.export_gltf(filepath={str(path.with_name("left_out.glb"))!r}) == {{'FINISHED'}}
        """
    )
    assert (tmp_path / "left_out.glb").stat().st_size > 1000
    assert "'cart', which the rig hangs from, cannot be selected in this view layer" in output, output[-3000:]
    gltf = pygltflib.GLTF2().load(str(path))
    blob = gltf.binary_blob()
    joints = {gltf.nodes[j].name for j in gltf.skins[0].joints}
    for frame, bones in result["posed"].items():
        positions = _world_positions(gltf, blob, int(frame) / result["fps"])  # frame f at f / fps
        worst = max(np.linalg.norm(positions[n] - blender_to_gltf(bones[n])) for n in joints)
        assert worst < 1e-3, (frame, worst)


def test_usd_carries_a_bake_outside_the_scene_range_and_nla_only_takes_warn(run_blender, tmp_path):
    """The USD exporter writes the scene's frame range only: a bake of frames 50..60 with
    the scene at 1..40 was exported with no time samples, and said "exported". The range is
    widened to the rig's keys for the export (and put back). A rig whose take is only in an
    NLA strip exports its current posture: that is now a WARNING, not a silent one-frame
    file (both found by an outside audit of animation data)."""
    pytest.importorskip("pxr")
    from pxr import Usd, UsdSkel

    usd, nla = tmp_path / "range.usdc", tmp_path / "nla_only.glb"
    _, output = run_blender(
        f"""
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        scene.frame_start, scene.frame_end = 1, 40
        session.key_paper_sets(rig, {{50: 1, 60: 3}})
        assert bpy.ops.reachpose.bake(frame_start=50, frame_end=60) == {{'FINISHED'}}
        bpy.context.view_layer.objects.active = rig
        assert bpy.ops.reachpose.export_usd(filepath={str(usd)!r}) == {{'FINISHED'}}
        assert (scene.frame_start, scene.frame_end) == (1, 40)
        anim = rig.animation_data
        anim.nla_tracks.new().strips.new("take", 50, anim.action)
        anim.action = None
        print("NLA ONLY:")
        assert bpy.ops.reachpose.export_gltf(filepath={str(nla)!r}) == {{'FINISHED'}}
        """
    )
    stage = Usd.Stage.Open(str(usd))
    animation = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    samples = animation.GetRotationsAttr().GetTimeSamples()
    assert samples[0] <= 50 and samples[-1] >= 60, samples
    nla_only = output.split("NLA ONLY:")[1]
    assert "Warning" in nla_only and "NLA strips" in nla_only, nla_only[-2000:]
