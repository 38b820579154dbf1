"""add_human and solve from the source tree: the rig is the model, the hands reach."""

from __future__ import annotations

import pytest


def test_add_human_builds_the_rig_from_the_model(run_blender):
    result, _ = run_blender(
        """
        import numpy as np
        from mathutils import Vector
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human("m50")
        model = session.model_of(rig)
        neutral = model.frame_transforms(model.neutral)
        origins = {name: neutral[i, :3, 3] for i, name in enumerate(model.frame_names)}
        assert rig.type == 'ARMATURE' and rig.reachpose.is_rig
        # Rest pose = neutral: every frame-following bone ends at its frame's neutral origin,
        # an offset bone (the clavicle's) at the joint it leads to, here that frame's origin.
        for bone in rig.data.bones:
            frame = bone.get("reachpose_offset", bone.get("reachpose_frame"))
            if frame is None:
                continue
            x, y, z = origins[frame]
            assert (bone.tail_local - Vector((x, -z, y))).length < 1e-6, bone.name
        # Effector bones end exactly at the effector point; names follow .L/.R.
        hands = model.forward(model.neutral)
        effector_bones = {b.name: b["reachpose_effector"] for b in rig.data.bones if "reachpose_effector" in b}
        assert effector_bones == {"palm.R": "right_hand", "palm.L": "left_hand"}, effector_bones
        session.assert_reached(rig)  # the empties sit at the neutral hand positions
        for effector in ("right_hand", "left_hand"):
            empty = session.target(rig, effector)
            assert empty.empty_display_type == 'SPHERE'
            assert getattr(rig.reachpose, {"right_hand": "target_right", "left_hand": "target_left"}[effector]) == empty
            x, y, z = hands[effector]
            assert (empty.location - rig.matrix_world @ Vector((x, -z, y))).length < 1e-6
        # The body is skinned: every vertex in exactly one group, named after a bone.
        body = [c for c in rig.children if c.type == 'MESH'][0]
        assert body.modifiers["Armature"].object == rig
        groups = {g.index: g.name for g in body.vertex_groups}
        assert set(groups.values()) <= {b.name for b in rig.data.bones}
        assert all(len(v.groups) == 1 for v in body.data.vertices)
        assert len(body.data.vertices) == len(model.body_mesh()["positions"])
        assert model.to_json() == rig["reachpose_model"]
        # Zero-length DH links are merged: fewer bones than frames, no zero-length bone.
        assert len(rig.data.bones) < len(model.frame_names)
        assert all(b.length > 1e-3 for b in rig.data.bones)
        assert bpy.types.REACHPOSE_PT_posture.bl_category == "Posture"
        session.emit({"bones": [b.name for b in rig.data.bones]})
        """
    )
    assert "shoulder_rotation.R" in result["bones"] and "root" in result["bones"]


@pytest.mark.parametrize("offsets", [False, True])
def test_posed_bones_stay_joined_and_move_with_their_frames(run_blender, offsets):
    """In any posture each bone's head is where it joins its parent bone at rest, and each
    bone moves rigidly with the model frame it is tagged with. A joint turns a bone about
    its own axis: the clavicle's bone, which spans the fixed offset from the spine top to
    the sternoclavicular joint, used to turn about that joint and swing its head up to
    16 mm off the spine top. With offsets: m50 with a fixed offset also on a frame with a
    link of its own (the upper arm's) and on the first frame (off frame 0's origin)."""
    run_blender(
        f"""
        import json
        import numpy as np
        import reachpose
        import session
        bpy, addon = session.start_from_source()
        doc = json.loads(reachpose.Model.default().to_json())
        if {offsets!r}:
            for frame, offset in (("right_shoulder_rotation", [0.03, 0.02, 0.0]), (doc["frames"][0]["name"], [0.0, 0.05, 0.01])):
                entry = next(f for f in doc["frames"] if f["name"] == frame)
                entry["fixed"] = [[1, 0, 0, offset[0]], [0, 1, 0, offset[1]], [0, 0, 1, offset[2]], [0, 0, 0, 1]]
        with open("model.json", "w") as f:
            json.dump(doc, f)
        assert bpy.ops.reachpose.add_human(model='FILE', filepath="model.json") == {{'FINISHED'}}
        rig = bpy.context.view_layer.objects.active
        offset_bones = {{b.name: b["reachpose_offset"] for b in rig.data.bones if "reachpose_offset" in b}}
        expected = {{"clavicle_protraction.R", "clavicle_protraction.L"}}
        if {offsets!r}:
            expected |= {{"shoulder_rotation_offset.R", doc["frames"][0]["name"]}}  # no link of its own
        assert set(offset_bones) == expected, offset_bones
        rig_data = addon.rig.compiled(rig)
        model = rig_data.model
        lower, upper = np.array(model.dof_limits).T
        to_rig = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]])
        neutral = model.frame_transforms(model.neutral)
        rest = {{b.name: np.array(b.matrix_local) for b in rig.data.bones}}
        rng = np.random.default_rng(7)
        postures = [lower, upper] + [rng.uniform(lower, upper) for _ in range(6)]
        for q in postures:
            addon.rig.apply_pose(rig, rig_data, q)
            session.update()
            frames = model.frame_transforms(q)
            for b in rig.data.bones:
                pose_bone = rig.pose.bones[b.name]
                if b.parent is not None:
                    parent = rig.pose.bones[b.parent.name]
                    at_rest = b.parent.matrix_local.inverted() @ b.head_local
                    posed = parent.matrix.inverted() @ pose_bone.head
                    assert (posed - at_rest).length < 1e-6, (b.name, (posed - at_rest).length)
                frame = b.get("reachpose_frame")
                if frame is not None:
                    i = model.frame_names.index(frame)
                    motion = to_rig @ frames[i] @ np.linalg.inv(neutral[i]) @ np.linalg.inv(to_rig)
                    expected = motion @ rest[b.name]
                    assert np.abs(np.array(pose_bone.matrix) - expected).max() < 1e-5, b.name  # float32 matrices
        """
    )


def test_a_rig_whose_transform_was_applied_or_in_edit_mode_is_an_error(run_blender):
    """Applying the rig's transform (Ctrl+A) moves it into the bones' rest pose, which the
    solve poses by the model: the hands landed 0.2-3 m off with 'converged' or
    'unreachable'. In Edit Mode the pose is not evaluated: the misses read 0.5 m. Both
    are now errors naming the cause, with nothing changed."""
    _, output = run_blender(
        """
        import pytest
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        bpy.ops.object.mode_set(mode='EDIT')
        with pytest.raises(RuntimeError, match="Edit Mode"):
            bpy.ops.reachpose.solve()
        bpy.ops.object.mode_set(mode='OBJECT')
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        for apply in ({"location": True, "rotation": False, "scale": False},
                      {"location": False, "rotation": True, "scale": False},
                      {"location": False, "rotation": False, "scale": True}):
            bpy.ops.ed.undo_push()
            human = session.add_human()
            human.location, human.rotation_euler, human.scale = (0.5, 1.0, 0.2), (0.0, 0.0, 1.2), (2.0, 2.0, 2.0)
            session.update()
            session.place_paper_set(human, 1)
            for obj in bpy.context.view_layer.objects:
                obj.select_set(obj == human)
            bpy.context.view_layer.objects.active = human
            assert bpy.ops.object.transform_apply(**apply) == {'FINISHED'}
            before = session.pose_snapshot(human)
            with pytest.raises(RuntimeError, match="Ctrl.A"):
                bpy.ops.reachpose.solve()
            assert session.pose_snapshot(human) == before
        """
    )
    assert "mm from where its model puts it" in output, output[-2000:]


def test_a_rig_without_its_offset_bone_says_to_add_the_human_again(run_blender):
    """A rig added before offsets had bones of their own (here: that bone deleted) cannot be
    posed; the error says why and what to do."""
    _, output = run_blender(
        """
        import json
        import pytest
        import reachpose
        import session
        bpy, addon = session.start_from_source()
        doc = json.loads(reachpose.Model.default().to_json())
        entry = next(f for f in doc["frames"] if f["name"] == "right_shoulder_rotation")
        entry["fixed"] = [[1, 0, 0, 0.03], [0, 1, 0, 0.02], [0, 0, 1, 0], [0, 0, 0, 1]]
        with open("model.json", "w") as f:
            json.dump(doc, f)
        assert bpy.ops.reachpose.add_human(model='FILE', filepath="model.json") == {'FINISHED'}
        rig = bpy.context.view_layer.objects.active
        bpy.ops.object.mode_set(mode='EDIT')
        rig.data.edit_bones.remove(rig.data.edit_bones["shoulder_rotation_offset.R"])
        bpy.ops.object.mode_set(mode='OBJECT')
        with pytest.raises(RuntimeError, match="add the human again"):
            bpy.ops.reachpose.solve()
        """
    )
    assert "has no bone 'shoulder_rotation_offset.R'; it spans a fixed offset" in output, output[-2000:]


@pytest.mark.parametrize("model", ["m50", "f05", "m95"])
def test_paper_sets_are_reached_and_keyed(run_blender, model):
    run_blender(
        f"""
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human({model!r})
        for number, frame in ((1, 1), (2, 5), (3, 9)):
            bpy.context.scene.frame_set(frame)
            session.place_paper_set(rig, number)
            assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
            assert rig.reachpose.status == "converged", rig.reachpose.status
            session.assert_reached(rig)
            session.assert_keyed_on(rig, frame)
            session.assert_limits_held(rig)
        # Only the keyed frames carry keys, and the root bone is never keyed.
        frames = {{f for k in session.keys(rig).values() for f in k}}
        assert frames == {{1.0, 5.0, 9.0}}, frames
        assert not any('"root"' in path for path in session.keys(rig))
        """
    )


def test_solve_after_a_far_move_keeps_the_better_of_warm_and_cold(run_blender):
    """A warm start follows the local optimum it starts in: Solve on paper set 3 right after
    set 2 raised the right elbow at twice the objective of the cold answer (found by an
    outside review of renders). A target moved beyond 5 cm is also solved cold, and the
    better answer kept; a small move stays warm, and locked joints keep the warm start."""
    run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        model = session.model_of(rig)
        session.place_paper_set(rig, 2)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        q2 = np.array(rig["reachpose_q"])
        session.place_paper_set(rig, 3)
        session.update()
        targets = addon.rig.read_targets(rig, model)
        warm, cold = model.solve(targets=targets, initial=q2), model.solve(targets=targets)
        assert warm.objective > 1.5 * cold.objective, (warm.objective, cold.objective)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert np.abs(np.array(rig["reachpose_q"]) - cold.q).max() < 1e-9
        session.assert_reached(rig)

        # A 1 cm move: the warm answer, whatever the cold one.
        q3 = np.array(rig["reachpose_q"])
        session.target(rig, "right_hand").location.x += 0.01
        session.update()
        targets = addon.rig.read_targets(rig, model)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        near = model.solve(targets=targets, initial=q3)
        assert np.abs(np.array(rig["reachpose_q"]) - near.q).max() < 1e-9

        # Locked joints are held at the warm start's angles: no cold solve.
        assert bpy.ops.reachpose.solve(warm_start=False) == {'FINISHED'}
        session.place_paper_set(rig, 2)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        q2 = np.array(rig["reachpose_q"])
        rig.reachpose.dofs[0].locked = True
        session.place_paper_set(rig, 3)
        session.update()
        targets = addon.rig.read_targets(rig, model)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        locked = model.solve(targets=targets, initial=q2, locked=[0])
        assert np.abs(np.array(rig["reachpose_q"]) - locked.q).max() < 1e-9
        """
    )


def test_a_far_moves_cold_answer_is_kept_only_when_better(run_blender):
    """_reconsidered's choices, on a stand-in model: the cold answer replaces the warm one
    only after a far move, without locked joints, when it converged, and lower (or the
    warm one did not converge)."""
    run_blender(
        """
        import types
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        from addon.solving import _reconsidered

        class Model:
            def __init__(self, cold):
                self.cold = cold
            def forward(self, q):
                return {"right_hand": np.zeros(3)}
            def solve(self, targets):
                return self.cold

        def answer(status, objective):
            return types.SimpleNamespace(status=status, objective=objective)

        far, near, q = {"right_hand": (0.06, 0.0, 0.0)}, {"right_hand": (0.04, 0.0, 0.0)}, np.zeros(30)
        warm = answer("converged", 2.0)
        lower = answer("converged", 1.0)
        assert _reconsidered(Model(lower), far, q, [], warm) is lower
        assert _reconsidered(Model(answer("converged", 3.0)), far, q, [], warm) is warm
        assert _reconsidered(Model(answer("not_converged", 0.5)), far, q, [], warm) is warm
        assert _reconsidered(Model(lower), near, q, [], warm) is warm
        assert _reconsidered(Model(lower), far, q, [3], warm) is warm
        assert _reconsidered(Model(lower), far, None, [], warm) is warm
        unfinished = answer("not_converged", 0.5)
        higher = answer("converged", 9.0)
        assert _reconsidered(Model(higher), far, q, [], unfinished) is higher
        """
    )


@pytest.mark.parametrize("set_number", [1, 2, 3])
def test_moved_rotated_scaled_rig_and_parented_empty(run_blender, set_number):
    run_blender(
        f"""
        import math
        from mathutils import Matrix, Vector
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        rig.location = (1.0, -2.0, 0.3)
        rig.rotation_euler = (0.0, 0.0, math.radians(90.0))
        rig.scale = (1.5, 1.5, 1.5)
        session.update()
        session.place_paper_set(rig, {set_number})
        # The left target hangs under a carrier that is itself moved and turned.
        carrier = bpy.data.objects.new("carrier", None)
        bpy.context.scene.collection.objects.link(carrier)
        carrier.location = (-3.0, 0.5, 1.0)
        carrier.rotation_euler = (0.3, 0.0, 1.1)
        session.update()
        left = session.target(rig, "left_hand")
        world = left.matrix_world.copy()
        left.parent = carrier
        left.matrix_world = world
        carrier.location.x += 0.0  # unchanged world position of the target, new parenting
        session.update()
        assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
        session.assert_reached(rig)
        session.assert_limits_held(rig)
        # Move the carrier: the target follows it, and a new solve follows the target.
        carrier.location = (-3.0, 0.45, 1.02)
        session.update()
        bpy.context.scene.frame_set(2)
        assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
        session.assert_reached(rig)
        session.assert_keyed_on(rig, 2)
        """
    )


def test_out_of_reach_warns_and_applies_the_closest_posture(run_blender):
    _, output = run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        far = (-200.0, 40.0, 30.0)  # 2 m to the right: no arm reaches
        session.target(rig, "right_hand").location = session.model_to_world(rig, np.array(far) / 100)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "unreachable"
        model = session.model_of(rig)
        expected = model.solve(right=far, left=model.forward(model.neutral)["left_hand"] * 100, unit="cm")
        miss = session.effector_tail_misses(rig)["right_hand"]
        assert abs(miss - expected.errors["right_hand"]) < 1e-3, (miss, expected.errors)
        assert abs(rig.reachpose.miss_right - expected.errors["right_hand"]) < 1e-6
        session.assert_keyed_on(rig, 1)
        session.assert_limits_held(rig)
        """
    )
    assert "Warning" in output and "out of reach" in output and " mm" in output


def test_missing_empty_or_bone_is_an_error_naming_it_and_changes_nothing(run_blender):
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        before = session.pose_snapshot(rig)
        # Found by name when the pointer is cleared.
        rig.reachpose.target_left = None
        assert bpy.ops.reachpose.solve(key=False) == {'FINISHED'}
        bpy.ops.reachpose.reset_pose()
        before = session.pose_snapshot(rig)
        q_before = list(rig["reachpose_q"])
        bpy.data.objects.remove(session.target(rig, "left_hand"))
        try:
            bpy.ops.reachpose.solve()
        except RuntimeError as err:
            assert "Human.target.left_hand" in str(err) and "missing" in str(err), err
        else:
            raise AssertionError("solve without a left target did not fail")
        assert session.pose_snapshot(rig) == before
        assert list(rig["reachpose_q"]) == q_before
        assert session.keys(rig) == {}
        # A missing bone is named too.
        bpy.ops.object.mode_set(mode='EDIT')
        rig.data.edit_bones["palm.R"].name = "renamed"
        bpy.ops.object.mode_set(mode='OBJECT')
        try:
            bpy.ops.reachpose.solve()
        except RuntimeError as err:
            assert "palm.R" in str(err), err
        else:
            raise AssertionError("solve without palm.R did not fail")
        assert session.keys(rig) == {}
        """
    )


def test_a_second_human_has_its_own_targets_and_a_selected_target_finds_its_rig(run_blender):
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        first = session.add_human("m50")
        second = session.add_human("f05")
        assert second.name == "Human.001" and second.reachpose.model_name == "f05"
        assert second.reachpose.target_right.name == "Human.001.target.right_hand"
        session.place_paper_set(first, 1)
        bpy.context.view_layer.objects.active = session.target(first, "right_hand")
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        session.assert_reached(first)
        assert session.keys(second) == {}
        """
    )


def test_posture_panel_draws_against_a_recording_layout(run_blender):
    """Headless Blender has no UI to draw into; a stand-in layout checks that every
    property and operator the panel names exists."""
    result, _ = run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        seen = {"props": [], "operators": []}

        class Layout:
            def __getattr__(self, name):
                return lambda *args, **kwargs: Layout()
            def prop(self, data, name, **kwargs):
                assert name in data.bl_rna.properties, name
                seen["props"].append(name)
            def operator(self, idname, **kwargs):
                category, op = idname.split(".")
                assert hasattr(getattr(bpy.ops, category), op), idname
                seen["operators"].append(idname)
                return Layout()
            def __setattr__(self, name, value):
                pass

        class Panel:
            layout = Layout()

        addon.panel.REACHPOSE_PT_posture.draw(Panel(), bpy.context)  # no rig yet
        session.add_human()
        addon.panel.REACHPOSE_PT_posture.draw(Panel(), bpy.context)
        session.emit(seen)
        """
    )
    assert {"reachpose.solve", "reachpose.bake", "reachpose.export_gltf", "reachpose.export_usd"} <= set(result["operators"])
    assert {"live", "target_right", "target_left", "hands"} <= set(result["props"])


def test_add_human_from_a_model_file(run_blender):
    run_blender(
        """
        import json
        import numpy as np
        from mathutils import Vector
        import reachpose
        import session
        bpy, addon = session.start_from_source()
        # A body of its own: m50 with forearms 4 cm longer and elbows resting bent.
        doc = json.loads(reachpose.Model.default().to_json())
        doc["name"] = "long_forearms"
        for frame in doc["frames"]:
            if frame["name"].endswith("wrist_flexion"):
                frame["d"] += 0.04 if frame["d"] >= 0 else -0.04
        for dof in doc["dofs"]:
            if dof["name"].endswith("elbow_flexion"):
                dof["neutral"] = 0.3
            # Joint names of its own: the lock groups follow the frame tree, not names.
            for old, new in (("spine_", "lumbar_"), ("right_", "dx_"), ("left_", "sx_")):
                dof["name"] = dof["name"].replace(old, new)
        path = "long_forearms.json"  # in the session's working folder
        with open(path, "w") as f:
            json.dump(doc, f)
        expected = reachpose.Model.from_file(path)
        assert expected.to_json() != reachpose.Model.default().to_json()

        def fails(needle, **props):
            count = len(bpy.data.objects)
            try:
                bpy.ops.reachpose.add_human(**props)
            except RuntimeError as err:
                assert needle in str(err), err
            else:
                raise AssertionError(f"add_human({props}) did not fail")
            assert len(bpy.data.objects) == count

        fails("no Model File", model='FILE')
        fails("cannot read model file", model='FILE', filepath="/no/such/model.json")
        with open("broken.json", "w") as f:
            f.write("{not json")
        fails("not valid reachpose-model/1", model='FILE', filepath="broken.json")
        for effector in doc["end_effectors"]:
            effector["name"] = "grip_" + effector["name"][0]
        with open("no_hands.json", "w") as f:
            json.dump(doc, f)
        fails("no right_hand or left_hand", model='FILE', filepath="no_hands.json")

        assert bpy.ops.reachpose.add_human(model='FILE', filepath=path) == {'FINISHED'}
        rig = bpy.context.view_layer.objects.active
        assert rig.reachpose.model_name == "long_forearms"
        model = session.model_of(rig)
        assert model.to_json() == expected.to_json()
        # The bones and the empties follow the file's body, not m50's.
        neutral = model.frame_transforms(model.neutral)
        origins = {name: neutral[i, :3, 3] for i, name in enumerate(model.frame_names)}
        for bone in rig.data.bones:
            frame = bone.get("reachpose_offset", bone.get("reachpose_frame"))
            if frame is not None:
                x, y, z = origins[frame]
                assert (bone.tail_local - Vector((x, -z, y))).length < 1e-6, bone.name
        hands = model.forward(model.neutral)
        for effector in ("right_hand", "left_hand"):
            x, y, z = hands[effector]
            assert (session.target(rig, effector).location - rig.matrix_world @ Vector((x, -z, y))).length < 1e-6
        for group, prefix in (('SPINE', "lumbar_"), ('RIGHT', "dx_"), ('LEFT', "sx_")):
            assert bpy.ops.reachpose.lock_dofs(group=group, lock=True) == {'FINISHED'}
            locked = {d.name for d in rig.reachpose.dofs if d.locked}
            assert locked == {n for n in model.dof_names if n.startswith(prefix)}, (group, locked)
            assert bpy.ops.reachpose.lock_dofs(group='ALL', lock=False) == {'FINISHED'}
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged", rig.reachpose.status
        session.assert_reached(rig)
        session.assert_limits_held(rig)
        """
    )


def test_an_empty_deleted_from_the_scene_is_missing(run_blender):
    """The 3D View's Delete leaves the empty in bpy.data (the rig's pointer keeps a user)
    but in no scene; unlinking it from every collection does the same. Either way it is
    missing: an ERROR naming it, nothing posed, keyed or stored."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()

        def refuses(rig, empty_name, op=bpy.ops.reachpose.solve, **props):
            bpy.context.view_layer.objects.active = rig
            before = session.pose_snapshot(rig)
            q_before = list(rig["reachpose_q"])
            keys_before = session.keys(rig)
            try:
                op(**props)
            except RuntimeError as err:
                assert empty_name in str(err) and "missing" in str(err) and "in no scene" in str(err), err
            else:
                raise AssertionError(f"{op} with '{empty_name}' in no scene did not fail")
            assert session.pose_snapshot(rig) == before
            assert list(rig["reachpose_q"]) == q_before
            assert session.keys(rig) == keys_before

        rig = session.add_human()
        right = session.target(rig, "right_hand")
        right.location.y -= 0.3
        for obj in bpy.context.view_layer.objects:
            obj.select_set(False)
        right.select_set(True)
        bpy.context.view_layer.objects.active = right
        assert bpy.ops.object.delete() == {'FINISHED'}
        ghost = bpy.data.objects.get("Human.target.right_hand")
        assert ghost is not None and not ghost.users_scene  # the case the add-on must see through
        refuses(rig, "Human.target.right_hand")
        refuses(rig, "Human.target.right_hand", bpy.ops.reachpose.bake, frame_start=1, frame_end=3)
        # Pointer cleared: the name fallback must not take the ghost either.
        rig.reachpose.target_right = None
        refuses(rig, "Human.target.right_hand")

        second = session.add_human()
        left = session.target(second, "left_hand")
        left.location.x += 0.1
        for collection in list(left.users_collection):
            collection.objects.unlink(left)
        refuses(second, f"{second.name}.target.left_hand")
        # Linked back, it is found again and reached.
        bpy.context.scene.collection.objects.link(left)
        assert bpy.ops.reachpose.solve(key=False) == {'FINISHED'}
        session.assert_reached(second)
        """
    )


def test_a_posed_root_bone_carries_the_model_frame(run_blender):
    """The spine hangs from the root bone: with the root turned and moved in pose mode,
    solve, bake and live mode read the targets in the frame the root carries, and the
    hand bones' world tails end at the empties."""
    run_blender(
        """
        import numpy as np
        from mathutils import Quaternion, Vector
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        rig.location = (0.5, 1.0, 0.2)
        rig.rotation_euler = (0.0, 0.0, 0.4)
        session.update()
        root = rig.pose.bones["root"]
        root.rotation_quaternion = Quaternion((0.0, 1.0, 0.0), 0.5) @ Quaternion((0.0, 0.0, 1.0), 0.3)
        root.location = (0.03, 0.0, -0.05)
        # Read from the root's evaluated pose, as of the last update.
        session.update()
        model = session.model_of(rig)
        targets = addon.rig.read_targets(rig, model)
        frame0 = rig.matrix_world @ root.matrix @ root.bone.matrix_local.inverted()
        for effector, p in targets.items():
            x, y, z = p
            world = frame0 @ Vector((x, -z, y))
            assert (world - session.target(rig, effector).matrix_world.translation).length < 1e-5, effector
        # The empties are where the neutral hands were; the turned root moved the hands off them.
        assert min(session.effector_tail_misses(rig).values()) > 0.03
        tails = {pb.bone["reachpose_effector"]: rig.matrix_world @ pb.tail
                 for pb in rig.pose.bones if "reachpose_effector" in pb.bone}
        session.target(rig, "right_hand").location = tails["right_hand"] + Vector((0.0, -0.2, 0.05))
        session.target(rig, "left_hand").location = tails["left_hand"] + Vector((0.05, -0.1, 0.1))
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged", rig.reachpose.status
        session.assert_reached(rig)
        assert max(rig["reachpose_errors"].values()) < 1e-3

        # Bake over an animated target: every frame played back reaches.
        right = session.target(rig, "right_hand")
        for frame, dz in ((1, 0.0), (4, 0.15)):
            scene.frame_set(frame)
            right.location = tails["right_hand"] + Vector((0.0, -0.2, dz))
            right.keyframe_insert("location", frame=frame)
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=4) == {'FINISHED'}
        for frame in range(1, 5):
            scene.frame_set(frame)
            session.assert_reached(rig)

        # Live mode on a second rig with a posed root.
        other = session.add_human()
        other.pose.bones["root"].rotation_quaternion = Quaternion((0.0, 1.0, 0.0), -0.4)
        other.reachpose.live = True
        session.target(other, "left_hand").location.y -= 0.15
        session.update()  # the live handler solves
        assert other.reachpose.status == "converged", other.reachpose.status
        session.assert_reached(other)
        assert session.keys(other) == {}
        """
    )


def test_constraints_on_the_rigs_bones(run_blender):
    """A constraint on the root bone (Child Of a seat that turns and moves) carries the
    model frame as a posed root does: solve and bake reach the empties. One on a spine
    bone pulls the posed hands off: a WARNING naming the bone, and the misses reported
    are the posed tails' (the solve's own answer had said 0.005 mm). So is an empty
    parented to the rig's own palm, which moves when the rig is posed."""
    result, output = run_blender(
        """
        import math
        from mathutils import Vector
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        seat = bpy.data.objects.new("seat", None)
        scene.collection.objects.link(seat)
        root = rig.pose.bones["root"]
        child_of = root.constraints.new('CHILD_OF')
        child_of.target = seat
        child_of.set_inverse_pending = False
        for frame, x, turn in ((1, 0.0, 0.0), (3, 0.3, 0.4)):
            seat.location = (x, 0.1, 0.05)
            seat.rotation_euler = (0.0, 0.0, turn)
            seat.keyframe_insert("location", frame=frame)
            seat.keyframe_insert("rotation_euler", frame=frame)
        scene.frame_set(3)
        session.update()
        # Targets 15-20 cm from the hands where the seat has put them.
        for effector, offset in (("right_hand", (0.0, -0.2, 0.05)), ("left_hand", (0.05, -0.15, 0.1))):
            bone = next(pb for pb in rig.pose.bones if pb.bone.get("reachpose_effector") == effector)
            session.target(rig, effector).location = rig.matrix_world @ bone.tail + Vector(offset)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged", rig.reachpose.status
        session.assert_reached(rig)
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=3) == {'FINISHED'}
        for frame in (1, 2, 3):
            scene.frame_set(frame)
            session.assert_reached(rig)

        # A spine bone turned by a constraint: the hands miss, and the report says why.
        spine = next(pb for pb in rig.pose.bones if pb.name.startswith("spine_") and pb.children)
        tilt = bpy.data.objects.new("tilt", None)
        scene.collection.objects.link(tilt)
        tilt.rotation_euler = (0.5, 0.0, 0.3)
        turn = spine.constraints.new('COPY_ROTATION')
        turn.target = tilt
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        measured = session.effector_tail_misses(rig)
        assert max(measured.values()) > 0.01, measured
        for effector, miss in measured.items():
            assert abs(rig["reachpose_errors"][effector] - miss) < 1e-5, (effector, miss)
        spine.constraints.remove(turn)

        # A target that moves with the rig's own palm.
        left = session.target(rig, "left_hand")
        world = left.matrix_world.copy()
        left.parent = rig
        left.parent_type = 'BONE'
        left.parent_bone = "palm.R"
        session.update()
        left.matrix_world = world
        session.target(rig, "right_hand").location.z += 0.25  # the right palm moves, and the left empty with it
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        measured = session.effector_tail_misses(rig)
        assert abs(rig["reachpose_errors"]["left_hand"] - measured["left_hand"]) < 1e-5, measured
        session.emit({"spine": spine.name, "moved_mm": 1000 * measured["left_hand"]})
        """
    )
    warnings = [line for line in output.splitlines() if line.startswith("Warning")]
    assert any("not where the solve put them" in line and result["spine"] in line for line in warnings), output
    assert result["moved_mm"] > 10.0, result
    assert any("moved when the rig was posed" in line for line in warnings), output


def test_misses_are_world_distances_on_a_scaled_rig(run_blender):
    """On a rig scaled 2x the reported miss (WARNING text, miss_right, reachpose_errors,
    the bake's worst miss) is the distance in the scene between the hand bone's world
    tail and the empty, not the model-frame (rig-local) one."""
    import re

    result, output = run_blender(
        """
        import math
        from mathutils import Quaternion, Vector
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        rig.scale = (2.0, 2.0, 2.0)
        rig.rotation_euler = (0.0, 0.0, math.radians(30.0))
        rig.pose.bones["root"].rotation_quaternion = Quaternion((0.0, 1.0, 0.0), 0.2)
        session.update()
        session.target(rig, "right_hand").location = rig.matrix_world @ Vector((-3.0, -0.5, 0.5))
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "unreachable"
        world = session.effector_tail_misses(rig)["right_hand"]
        model_frame = rig["reachpose_errors"]["right_hand"]
        assert world > 3.0, world
        assert abs(rig["reachpose_errors"]["right_hand"] - world) < 1e-4, (model_frame, world)
        assert abs(rig.reachpose.miss_right - world) < 1e-4, (rig.reachpose.miss_right, world)
        assert abs(rig["reachpose_errors"]["left_hand"] - session.effector_tail_misses(rig)["left_hand"]) < 1e-4
        assert bpy.ops.reachpose.bake(frame_start=2, frame_end=3) == {'FINISHED'}
        assert abs(rig.reachpose.miss_right - world) < 1e-3
        session.emit({"world_mm": 1000 * world})
        """
    )
    world_mm = result["world_mm"]
    reported = [float(m) for m in re.findall(r"miss right_hand ([0-9.]+) mm", output)]
    worst = [float(m) for m in re.findall(r"worst miss ([0-9.]+) mm", output)]
    assert len(reported) == 1 and abs(reported[0] - world_mm) < 0.2, (reported, world_mm)
    assert len(worst) == 1 and abs(worst[0] - world_mm) < 1.0, (worst, world_mm)


def test_an_effector_on_a_frame_without_a_link_ends_its_bone(run_blender):
    """m50 plus an effector at the origin of right_elbow_flexion, a frame with no link of
    its own: its stub bone ends (tail) at the effector point, and stays there posed."""
    run_blender(
        """
        import json
        import numpy as np
        from mathutils import Vector
        import reachpose
        import session
        bpy, addon = session.start_from_source()
        doc = json.loads(reachpose.Model.default().to_json())
        doc["end_effectors"].append({"name": "right_elbow", "frame": "right_elbow_flexion", "point": [0.0, 0.0, 0.0]})
        with open("elbow.json", "w") as f:
            json.dump(doc, f)
        assert bpy.ops.reachpose.add_human(model='FILE', filepath="elbow.json") == {'FINISHED'}
        rig = bpy.context.view_layer.objects.active
        model = session.model_of(rig)
        tagged = {b["reachpose_effector"]: b for b in rig.data.bones if "reachpose_effector" in b}
        assert set(tagged) == {"right_hand", "left_hand", "right_elbow"}, set(tagged)
        elbow = tagged["right_elbow"]
        assert abs(elbow.length - 0.03) < 1e-6, elbow.length

        def model_world(p):
            x, y, z = p
            return rig.matrix_world @ Vector((x, -z, y))

        neutral = model.forward(model.neutral)
        for effector, bone in tagged.items():
            x, y, z = neutral[effector]
            assert (bone.tail_local - Vector((x, -z, y))).length < 1e-6, (effector, bone.name)
        session.place_paper_set(rig, 2)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged", rig.reachpose.status
        session.update()
        for effector in ("right_hand", "left_hand"):
            tail = rig.matrix_world @ rig.pose.bones[tagged[effector].name].tail
            assert (tail - session.target(rig, effector).matrix_world.translation).length < 1e-3, effector
        posed = model.forward(np.array(rig["reachpose_q"]))
        pose_bone = rig.pose.bones[elbow.name]
        assert (rig.matrix_world @ pose_bone.tail - model_world(posed["right_elbow"])).length < 1e-5
        # The bone moved rigidly with its frame: still 3 cm, pointing along the frame's y axis.
        assert abs(pose_bone.length - 0.03) < 1e-6
        frame = model.frame_transforms(np.array(rig["reachpose_q"]))[model.frame_names.index("right_elbow_flexion")]
        head = rig.matrix_world @ pose_bone.head
        expected_head = model_world(posed["right_elbow"] - 0.03 * frame[:3, 1])
        assert (head - expected_head).length < 1e-5, (head, expected_head)
        """
    )


def test_add_human_picks_a_name_whose_targets_are_free(run_blender):
    """A deleted rig's leftover empties keep their names: the next rig takes the first
    name (Human, Human.001, ...) whose rig, body and target names are all free, and its
    empties are named exactly <rig>.target.<effector>."""
    result, _ = run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        old = session.add_human()
        bpy.data.objects.remove(bpy.data.objects["Human.body"])
        bpy.data.objects.remove(old)  # the user deletes the rig, keeps the empties
        # A stray object holding the next candidate's right target name, too.
        stray = bpy.data.objects.new("Human.001.target.right_hand", None)
        bpy.context.scene.collection.objects.link(stray)
        stale = {n: tuple(bpy.data.objects[n].location) for n in ("Human.target.right_hand", "Human.target.left_hand")}
        rig = session.add_human()
        assert rig.name == "Human.002", rig.name
        for effector, prop in (("right_hand", "target_right"), ("left_hand", "target_left")):
            assert getattr(rig.reachpose, prop).name == f"Human.002.target.{effector}"
        assert "Human.002.body" in bpy.data.objects
        # The name fallback finds the rig's own empty, not a stale one.
        rig.reachpose.target_right = None
        rig.reachpose.target_left = None
        session.target(rig, "right_hand").location.y -= 0.2
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        session.assert_reached(rig)
        assert {n: tuple(bpy.data.objects[n].location) for n in stale} == stale
        session.emit(sorted(o.name for o in bpy.data.objects))
        """
    )
    assert not any(name.count(".target.") and name.endswith(".001") for name in result), result


def test_frame_names_blender_would_clash_or_cut_and_two_effectors_on_a_frame(run_blender):
    """A valid model whose frame is named 'root' (the rig's own root bone), whose right
    palm frame has a 70-character name (Blender cuts names at 63 bytes) and whose right
    palm carries a second effector: every frame gets a bone of its own, the root bone is
    not taken over (a second solve still reaches, the legs stay put), and each effector
    has a bone whose tail it is."""
    run_blender(
        """
        import json
        import numpy as np
        from mathutils import Vector
        import reachpose
        import session
        bpy, addon = session.start_from_source()
        doc = json.loads(reachpose.Model.default().to_json())

        def rename(old, new):
            for frame in doc["frames"]:
                if frame["name"] == old:
                    frame["name"] = new
                if frame["parent"] == old:
                    frame["parent"] = new
            for effector in doc["end_effectors"]:
                if effector["frame"] == old:
                    effector["frame"] = new

        long_name = "right_" + "x" * 70
        rename("spine_1_twist", "root")   # a frame with a link of its own (a bone)
        rename("right_palm", long_name)
        doc["end_effectors"].append({"name": "right_tip", "frame": long_name, "point": [0.0, 0.0, 0.08]})
        with open("names.json", "w") as f:
            json.dump(doc, f)
        assert bpy.ops.reachpose.add_human(model='FILE', filepath="names.json") == {'FINISHED'}
        rig = bpy.context.view_layer.objects.active
        model = session.model_of(rig)
        root = rig.data.bones["root"]
        assert root.parent is None and "reachpose_frame" not in root
        framed = [b["reachpose_frame"] for b in rig.data.bones if "reachpose_frame" in b]
        assert "root" in framed and long_name in framed, framed
        assert all(len(b.name.encode()) <= 63 for b in rig.data.bones)
        assert len({b.name for b in rig.data.bones}) == len(rig.data.bones)
        tagged = {b["reachpose_effector"]: b for b in rig.data.bones if "reachpose_effector" in b}
        assert set(tagged) == {"right_hand", "left_hand", "right_tip"}, set(tagged)
        neutral = model.forward(model.neutral)
        for effector, bone in tagged.items():
            x, y, z = neutral[effector]
            assert (bone.tail_local - Vector((x, -z, y))).length < 1e-6, (effector, bone.name)
        body = bpy.data.objects[rig.name + ".body"]
        legs_rest = [tuple(body.matrix_world @ v.co) for v in body.data.vertices]
        for number in (1, 3, 1):
            session.place_paper_set(rig, number)
            assert bpy.ops.reachpose.solve() == {'FINISHED'}
            assert rig.reachpose.status == "converged", rig.reachpose.status
            session.update()
            for effector, target in (("right_hand", "right_hand"), ("left_hand", "left_hand")):
                tail = rig.matrix_world @ rig.pose.bones[tagged[effector].name].tail
                assert (tail - session.target(rig, target).matrix_world.translation).length < 1e-3, (number, effector)
            posed = model.forward(np.array(rig["reachpose_q"]))["right_tip"]
            x, y, z = posed
            tip = rig.matrix_world @ rig.pose.bones[tagged["right_tip"].name].tail
            assert (tip - rig.matrix_world @ Vector((x, -z, y))).length < 1e-5
            assert rig.pose.bones["root"].matrix_basis == rig.pose.bones["root"].matrix_basis.Identity(4)
        # The legs (skinned to the root bone) have not moved.
        evaluated = body.evaluated_get(bpy.context.evaluated_depsgraph_get())
        groups = {g.index: g.name for g in body.vertex_groups}
        for vertex, rest in zip(evaluated.data.vertices, legs_rest):
            if groups[body.data.vertices[vertex.index].groups[0].group] == "root":
                assert (body.matrix_world @ vertex.co - Vector(rest)).length < 1e-6
        """
    )


def test_a_target_or_rig_the_view_layer_does_not_evaluate_is_an_error(run_blender):
    """Blender updates matrix_world only for what the view layer evaluates. A target empty
    in an excluded collection, one disabled in viewports (itself or through its collection),
    or a rig disabled in viewports, moved by a script, kept its old world position, and the
    solve reached that (0.5 m off, reported 0.0 mm). Now it is an ERROR naming the object,
    for solve and bake, with nothing posed or keyed; a hidden (eye icon) empty still works."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        scene, view_layer = bpy.context.scene, bpy.context.view_layer
        rig = session.add_human()
        right = session.target(rig, "right_hand")
        targets = bpy.data.collections.new("Targets")
        scene.collection.children.link(targets)
        for collection in list(right.users_collection):
            collection.objects.unlink(right)
        targets.objects.link(right)
        layer_targets = view_layer.layer_collection.children["Targets"]

        def fails(name):
            before = session.pose_snapshot(rig)
            q_before = list(rig["reachpose_q"])
            for call in (lambda: bpy.ops.reachpose.solve(), lambda: bpy.ops.reachpose.bake(frame_start=1, frame_end=3)):
                try:
                    call()
                except RuntimeError as err:
                    assert f"'{name}' is not evaluated" in str(err), err
                else:
                    raise AssertionError(f"no error for {name}")
            assert session.pose_snapshot(rig) == before
            assert list(rig["reachpose_q"]) == q_before
            assert session.keys(rig) == {}

        switches = [
            (lambda on: setattr(layer_targets, "exclude", on), right.name),
            (lambda on: setattr(right, "hide_viewport", on), right.name),
            (lambda on: setattr(targets, "hide_viewport", on), right.name),
            (lambda on: setattr(rig, "hide_viewport", on), rig.name),
        ]
        for number, (switch, name) in enumerate(switches):
            switch(True)
            session.place_paper_set(rig, 1 + number % 3)  # moved by script while not evaluated
            fails(name)
            switch(False)
        right.hide_set(True)  # hidden with the eye icon: still evaluated
        session.place_paper_set(rig, 3)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged", rig.reachpose.status
        session.assert_reached(rig)
        """
    )


def test_a_rig_linked_from_a_library_is_refused_and_an_override_is_posed(run_blender):
    """Blender lets a script write the pose and keys of a linked rig (not saved: a reload
    drops them); solve, bake, reset and lock used to do so and report success. Now they
    are an ERROR naming the rig and the library, with nothing changed; exporting it works,
    a human added while its collection is active goes into the scene's collection, and a
    library override of its collection solves and keys as a local rig does."""
    run_blender(
        """
        import os
        import session
        bpy, addon = session.start_from_source()
        session.new_active_collection("People")
        session.add_human()
        collection = session.link_from_a_saved_library("People")
        bpy.context.scene.collection.children.link(collection)
        rig = bpy.data.objects["Human"]
        assert rig.library is not None
        bpy.context.view_layer.objects.active = rig
        q_before = list(rig["reachpose_q"])
        calls = {
            "solve": lambda: bpy.ops.reachpose.solve(),
            "bake": lambda: bpy.ops.reachpose.bake(frame_start=1, frame_end=2),
            "reset": lambda: bpy.ops.reachpose.reset_pose(key=True),
            "lock": lambda: bpy.ops.reachpose.lock_dofs(group='SPINE'),
        }
        for name, call in calls.items():
            try:
                call()
            except RuntimeError as err:
                assert "'Human' is linked from library" in str(err) and "library.blend" in str(err), (name, err)
            else:
                raise AssertionError(f"{name} on a linked rig did not fail")
        assert rig.animation_data is None
        assert list(rig["reachpose_q"]) == q_before
        assert not any(d.locked for d in rig.reachpose.dofs)
        assert bpy.ops.reachpose.export_gltf(filepath=os.path.abspath("linked.glb")) == {'FINISHED'}
        # Adding a human with the linked collection active: into the scene's collection (it
        # was a traceback from linking to the library's collection, and an orphan armature).
        bpy.context.view_layer.active_layer_collection = bpy.context.view_layer.layer_collection.children["People"]
        count = len(bpy.data.objects)
        assert bpy.ops.reachpose.add_human() == {'FINISHED'}
        added = bpy.context.view_layer.objects.active
        assert added.name == "Human.001" and added.users_collection[0] == bpy.context.scene.collection
        assert len(bpy.data.objects) == count + 4
        bpy.context.view_layer.active_layer_collection = bpy.context.view_layer.layer_collection
        override = collection.override_hierarchy_create(bpy.context.scene, bpy.context.view_layer)
        rig = next(o for o in override.objects if o.type == 'ARMATURE')
        assert rig.library is None and rig.is_editable
        bpy.context.view_layer.objects.active = rig
        bpy.context.scene.frame_set(4)
        for effector, p_cm in session.PAPER_SETS[1].items():
            empty = getattr(rig.reachpose, {"right_hand": "target_right", "left_hand": "target_left"}[effector])
            assert empty.is_editable, effector
            empty.location = session.model_to_world(rig, [v / 100.0 for v in p_cm])
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged", rig.reachpose.status
        session.assert_keyed_on(rig, 4)
        """
    )


def test_hands_naming_an_effector_the_model_lacks_is_an_error(run_blender):
    """A one-arm model (m50 without its left arm) with Hands set to Left: there is nothing
    to reach, and solve put the rig back to neutral, keyed it and reported 'converged'.
    Now it is an ERROR naming the missing end-effector, with nothing posed or keyed; Right
    (and Both, which means the hands the model has) solve."""
    run_blender(
        """
        import json
        import reachpose
        import session
        bpy, addon = session.start_from_source()
        doc = json.loads(reachpose.Model.default().to_json())
        left = {f["name"] for f in doc["frames"] if f["name"].startswith("left_")}
        left_dofs = {f["dof"] for f in doc["frames"] if f["name"] in left and f["dof"] is not None}
        keep = [i for i in range(len(doc["dofs"])) if i not in left_dofs]
        renumber = {old: new for new, old in enumerate(keep)}
        doc["dofs"] = [doc["dofs"][i] for i in keep]
        doc["frames"] = [dict(f, dof=None if f["dof"] is None else renumber[f["dof"]]) for f in doc["frames"] if f["name"] not in left]
        doc["end_effectors"] = [e for e in doc["end_effectors"] if e["name"] == "right_hand"]
        with open("one_arm.json", "w") as f:
            json.dump(doc, f)
        assert bpy.ops.reachpose.add_human(model='FILE', filepath="one_arm.json") == {'FINISHED'}
        rig = bpy.context.view_layer.objects.active
        right = session.target(rig, "right_hand")
        right.location = session.model_to_world(rig, (-0.3, 0.1, 0.35))
        assert bpy.ops.reachpose.solve() == {'FINISHED'}  # Both: the right hand
        assert rig.reachpose.status == "converged"
        rig.reachpose.hands = 'LEFT'
        before, q_before, keys_before = session.pose_snapshot(rig), list(rig["reachpose_q"]), session.keys(rig)
        for call in (lambda: bpy.ops.reachpose.solve(), lambda: bpy.ops.reachpose.bake(frame_start=1, frame_end=3)):
            try:
                call()
            except RuntimeError as err:
                assert "Hands is Left" in str(err) and "no left_hand end-effector" in str(err), err
            else:
                raise AssertionError("no error for Hands Left on a model without a left hand")
        assert session.pose_snapshot(rig) == before and list(rig["reachpose_q"]) == q_before
        assert session.keys(rig) == keys_before
        rig.reachpose.hands = 'RIGHT'
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged"
        """
    )


def test_a_scene_in_millimetres_gets_a_life_size_human(run_blender):
    """Unit Scale 0.001 (a CAD scene in millimetres): the human is built 1,000 units to the
    metre (it was 1.8 units, 1.8 mm, tall), reaches the paper's set, and reports its misses
    in metres (reachpose_errors, the warning's mm) and in scene units (the panel's Length
    properties)."""
    import re

    result, output = run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        bpy.context.scene.unit_settings.scale_length = 0.001
        rig = session.add_human()
        assert abs(rig.scale.x - 1000.0) < 1e-3, tuple(rig.scale)  # Unit Scale is single precision
        model = session.model_of(rig)
        for effector, p in model.forward(model.neutral).items():
            bone = next(pb for pb in rig.pose.bones if pb.bone.get("reachpose_effector") == effector)
            tail = rig.matrix_world @ bone.tail
            assert (tail - __import__("mathutils").Vector(session.model_to_world(rig, p))).length < 1e-2, effector
            assert (session.target(rig, effector).matrix_world.translation - tail).length < 1e-2
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged", rig.reachpose.status
        session.assert_reached(rig, scale=1000.0)  # 1 mm, in scene units
        assert max(rig["reachpose_errors"].values()) < 1e-5, dict(rig["reachpose_errors"])
        assert abs(rig.reachpose.miss_right - 1000.0 * rig["reachpose_errors"]["right_hand"]) < 1e-6
        session.target(rig, "right_hand").location = session.model_to_world(rig, (-2.0, 0.3, 0.3))
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        world_units = session.effector_tail_misses(rig)["right_hand"]  # = millimetres here
        assert abs(1000.0 * rig["reachpose_errors"]["right_hand"] - world_units) < 1e-2, world_units
        session.emit({"mm": world_units})
        """
    )
    reported = [float(m) for m in re.findall(r"miss right_hand ([0-9.]+) mm", output)]
    assert reported and abs(reported[-1] - result["mm"]) < 0.2, (reported, result)
    assert result["mm"] > 500.0, result


def test_a_rig_with_a_scaled_bone_is_refused_and_its_scale_kept(run_blender):
    """Posing reset every posed bone's scale to 1 without a word (the contract: nothing
    else changes). A bone scaled in its pose is refused by solve and reset, with an ERROR
    naming it and saying to clear its scale, and the scale, pose and keys stay as they
    were (scaled, the bone would carry the hands off their targets)."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        from mathutils import Vector
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        forearm = next(pb for pb in rig.pose.bones if pb.name.startswith("forearm") and pb.name.endswith(".R"))
        forearm.scale = (1.0, 1.2, 1.0)
        before = session.pose_snapshot(rig)
        for op in (bpy.ops.reachpose.solve, bpy.ops.reachpose.reset_pose, lambda: bpy.ops.reachpose.bake(frame_start=1, frame_end=2)):
            try:
                op()
            except RuntimeError as err:
                message = str(err)
            else:
                raise AssertionError("posed")
            assert f"bone '{forearm.name}' is scaled (1, 1.2, 1) in its pose" in message, message
            assert "clear its scale (Alt+S" in message, message
            assert (forearm.scale - Vector((1.0, 1.2, 1.0))).length < 1e-6, tuple(forearm.scale)
            assert session.pose_snapshot(rig) == before
            assert session.keys(rig) == {}
        forearm.scale = (1.0, 1.0, 1.0)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        session.assert_reached(rig)
        """
    )


def test_an_object_found_by_name_must_be_an_empty_as_the_pointers_picker_takes(run_blender):
    """The target pointers' picker takes empties only, but the lookup by name took any
    object: a mesh named like a target (with the rig's pointer cleared) was solved for.
    By name it is now no target, and the error says why."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        empty = session.target(rig, "right_hand")
        rig.reachpose.target_right = None
        empty.name = "the old target"
        mesh = bpy.data.objects.new("Human.target.right_hand", bpy.data.meshes.new("sphere"))
        bpy.context.scene.collection.objects.link(mesh)
        bpy.context.view_layer.objects.active = rig
        try:
            bpy.ops.reachpose.solve()
        except RuntimeError as err:
            message = str(err)
        else:
            raise AssertionError("solved for a mesh")
        assert "target empty of right_hand is missing (no pointer, and 'Human.target.right_hand' is a mesh object, not an empty)" in message, message
        rig.reachpose.target_right = empty
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        """
    )


def test_a_target_empty_is_its_own_humans_whoever_it_is_parented_to(run_blender):
    """One human's target empty parented to another human (a box one carries and the
    other reaches for): selecting it and solving solved the parent's human, reporting its
    misses, and left its own unposed (a first-time user's audit). And with the rig in an
    excluded collection, its active target gave "no active reachpose rig", not the rig's
    name."""
    run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        scene, view_layer = bpy.context.scene, bpy.context.view_layer
        carrier = session.add_human()
        scene.cursor.location = (1.0, 0.0, 0.0)
        reacher = session.add_human("f05")
        box = session.target(reacher, "right_hand")
        world = box.matrix_world.copy()
        box.parent = carrier
        box.matrix_world = world
        view_layer.update()
        box.matrix_world.translation = (0.75, -0.4, 1.2)
        view_layer.update()
        view_layer.objects.active = box
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert np.abs(np.array(carrier["reachpose_q"])).max() == 0.0  # still neutral
        assert np.abs(np.array(reacher["reachpose_q"])).max() > 0.05
        assert reacher.reachpose.status == "converged", reacher.reachpose.status
        session.assert_reached(reacher)

        # The reacher's rig in an excluded collection, its target active.
        hidden = bpy.data.collections.new("Hidden")
        scene.collection.children.link(hidden)
        for collection in list(reacher.users_collection):
            collection.objects.unlink(reacher)
        hidden.objects.link(reacher)
        view_layer.layer_collection.children["Hidden"].exclude = True
        view_layer.objects.active = session.target(reacher, "left_hand")
        try:
            bpy.ops.reachpose.solve()
        except RuntimeError as err:
            assert f"'{reacher.name}'" in str(err) and "not evaluated" in str(err), err
        else:
            raise AssertionError("solved a rig in an excluded collection")
        """
    )


def test_a_flattened_mirrored_or_sheared_rig_is_an_error_and_a_stretched_one_is_posed(run_blender):
    """A zero scale on one axis gave a bare "Singular matrix"; a mirrored rig (scale x -1)
    reached its right target with its right hand across the chest, and a sheared one (a
    parent scaled unevenly across a rotation) with a distorted body, both reported
    converged (a first-time user's audit). Each is now an ERROR naming the rig, with
    nothing posed; a scale along the rig's own axes is still posed, the hands reached."""
    run_blender(
        """
        import math
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        parent = bpy.data.objects.new("platform", None)
        scene.collection.objects.link(parent)

        def refused(says):
            before = session.pose_snapshot(rig)
            session.update()
            bpy.context.view_layer.objects.active = rig
            try:
                bpy.ops.reachpose.solve()
            except RuntimeError as err:
                assert f"rig '{rig.name}'" in str(err) and says in str(err), err
            else:
                raise AssertionError(f"posed a rig that is {says}")
            assert session.pose_snapshot(rig) == before

        rig.scale = (1.0, 0.0, 1.0)
        refused("zero scale")
        rig.scale = (-1.0, 1.0, 1.0)
        refused("mirrored")
        rig.scale = (1.0, 1.0, 1.0)
        rig.parent = parent
        parent.rotation_euler = (0.0, 0.0, math.radians(30))
        parent.scale = (1.0, 1.4, 0.8)
        rig.rotation_euler = (0.0, 0.0, math.radians(20))
        refused("sheared")
        parent.scale = (1.0, 1.0, 1.0)
        rig.scale = (1.0, 1.3, 0.9)  # along the rig's own axes: stretched, not sheared
        session.update()
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged", rig.reachpose.status
        session.assert_reached(rig, scale=1.3)
        """
    )


def test_a_library_override_keeps_the_rigs_settings_when_saved_and_reopened(run_blender):
    """The add-on's properties were not overridable: a library override of a linked human
    saved no change to them, so the reopened file had Live, Hands and the locked joints
    back at the library's values, the last posture too, and the target pointers at the
    linked empties (in no scene), which solve then refused."""
    run_blender(
        """
        import os
        import numpy as np
        import session
        bpy, addon = session.start_from_source()

        def right_miss(rig):  # by pointer: the overrides' empties are named '...right_hand.001'
            bpy.context.view_layer.update()
            bone = next(b for b in rig.pose.bones if b.bone.get("reachpose_effector") == "right_hand")
            return ((rig.matrix_world @ bone.tail) - rig.reachpose.target_right.matrix_world.translation).length

        session.new_active_collection("People")
        session.add_human()
        people = session.link_from_a_saved_library("People")
        scene = bpy.context.scene
        for i in range(2):  # the asset placed twice, each instance overridden
            instance = bpy.data.objects.new(f"People.{i}", None)
            instance.instance_type = 'COLLECTION'
            instance.instance_collection = people
            instance.location.x = 1.5 * i
            scene.collection.objects.link(instance)
            for obj in scene.objects:
                obj.select_set(False)
            instance.select_set(True)
            bpy.context.view_layer.objects.active = instance
            assert bpy.ops.object.make_override_library() == {'FINISHED'}
        first, second = (bpy.data.objects[name, None] for name in ("Human", "Human.001"))
        settings = second.reachpose
        settings.hands = 'RIGHT'
        settings.dofs[0].locked = True
        settings.live = True
        right = settings.target_right
        assert right.library is None and right.name in scene.objects
        right.location.z += 0.1
        bpy.context.view_layer.update()  # live mode solves
        assert right_miss(second) < session.TOLERANCE
        q = np.array(second["reachpose_q"])
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath("overridden.blend"))
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath("overridden.blend"))

        scene = bpy.context.scene
        first, second = (bpy.data.objects[name, None] for name in ("Human", "Human.001"))
        settings = second.reachpose
        right = settings.target_right
        assert right.library is None and right.name in scene.objects, right
        assert settings.target_left.library is None
        assert (settings.live, settings.hands, settings.dofs[0].locked) == (True, 'RIGHT', True)
        assert settings.status == "converged", settings.status
        # Blender keeps an overridden ID property in single precision.
        assert np.allclose(second["reachpose_q"], q, atol=1e-6)
        other = first.reachpose
        assert (other.live, other.hands, other.dofs[0].locked) == (False, 'BOTH', False)
        assert other.target_right.library is None and other.target_right != right

        right.location.x += 0.05  # live mode follows in the reopened file
        bpy.context.view_layer.update()
        assert right_miss(second) < session.TOLERANCE
        assert settings.status == "converged", settings.status
        assert abs(second["reachpose_q"][0] - q[0]) < 1e-6  # held where it was locked
        assert abs(second["reachpose_q"][3] - q[3]) > 1e-3  # while the rest moved
        bpy.context.view_layer.objects.active = second
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        session.assert_keyed_on(second, scene.frame_current)
        """
    )


def test_add_human_in_a_scene_other_than_the_windows(run_blender):
    """Add Human under a temp_override naming another scene and its view layer: mode_set
    acted on the window's active object, not the new rig, so building the bones was a
    KeyError traceback that left a boneless armature in the other scene."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        from addon import rig as rigmod
        first = session.add_human()
        first_pose = session.pose_snapshot(first)
        other = bpy.data.scenes.new("Other")
        layer = other.view_layers[0]
        with bpy.context.temp_override(scene=other, view_layer=layer, collection=other.collection):
            assert bpy.ops.reachpose.add_human(model="f05") == {'FINISHED'}
        rig = layer.objects.active
        assert rig.name == "Human.001" and set(other.objects) == {rig, *rig.children, rig.reachpose.target_right, rig.reachpose.target_left}
        assert sorted(b.name for b in rig.data.bones) == sorted(s.name for s in rigmod.compiled(rig).specs)
        assert bpy.context.view_layer.objects.active == first and first.mode == 'OBJECT'
        assert session.pose_snapshot(first) == first_pose
        with bpy.context.temp_override(scene=other, view_layer=layer):
            layer.update()
            session.place_paper_set(rig, 1)
            layer.update()
            assert bpy.ops.reachpose.solve() == {'FINISHED'}
            layer.update()
            misses = {e: (rig.matrix_world @ b.tail - session.target(rig, e).matrix_world.translation).length
                      for b in rig.pose.bones for e in [b.bone.get("reachpose_effector")] if e}
        assert set(misses) == {"right_hand", "left_hand"} and max(misses.values()) < session.TOLERANCE, misses

        # A build whose mode switch fails is an ERROR, with nothing left behind.
        counts = (len(bpy.data.objects), len(bpy.data.armatures), len(bpy.data.meshes))
        rigmod._acting_on = lambda context, obj: context.temp_override(active_object=None, object=None)
        with bpy.context.temp_override(scene=other, view_layer=layer, collection=other.collection):
            try:
                bpy.ops.reachpose.add_human()
            except RuntimeError as err:
                assert "could not make the bones of 'Human.002'" in str(err), err
            else:
                raise AssertionError("a failed build reported success")
        assert (len(bpy.data.objects), len(bpy.data.armatures), len(bpy.data.meshes)) == counts
        """
    )


def test_an_active_collection_instance_holding_a_human_names_its_rig(run_blender):
    """A linked asset's human placed by a collection instance: with the instance active,
    the operators said only 'no active reachpose rig'."""
    run_blender(
        """
        import os
        import session
        bpy, addon = session.start_from_source()
        session.new_active_collection("People")
        session.add_human()
        people = session.link_from_a_saved_library("People")
        scene = bpy.context.scene

        def error_with(instance):
            bpy.context.view_layer.objects.active = instance
            try:
                bpy.ops.reachpose.solve()
            except RuntimeError as err:
                return str(err)
            raise AssertionError("solve with a collection instance active did not fail")

        instance = bpy.data.objects.new("Crowd", None)
        instance.instance_type, instance.instance_collection = 'COLLECTION', people
        scene.collection.objects.link(instance)
        message = error_with(instance)
        assert "'Crowd' is an instance of collection 'People' linked from library" in message, message
        # The panel says so too (it said "Select a reachpose rig").
        labels = []

        class Layout:
            def __getattr__(self, name):
                return lambda *args, **kwargs: Layout()
            def label(self, text="", **kwargs):
                labels.append(text)

        class Panel:
            layout = Layout()

        addon.panel.REACHPOSE_PT_posture.draw(Panel(), bpy.context)
        assert "'Crowd' instances a human" in labels and "Make a library override" in labels, labels
        assert "library.blend" in message and "reachpose rig 'Human'" in message, message
        assert "make a library override" in message, message
        # A local collection's instance: its rig is in the file to be selected.
        local = bpy.data.collections.new("Locals")
        scene.collection.children.link(local)
        bpy.context.view_layer.active_layer_collection = bpy.context.view_layer.layer_collection.children["Locals"]
        session.add_human()
        copy = bpy.data.objects.new("Copy", None)
        copy.instance_type, copy.instance_collection = 'COLLECTION', local
        scene.collection.objects.link(copy)
        message = error_with(copy)
        assert "'Copy' is an instance of collection 'Locals', holding reachpose rig 'Human.001': select the rig itself" in message, message
        # Any other object: as before.
        empty = bpy.data.objects.new("Plain", None)
        scene.collection.objects.link(empty)
        assert "no active reachpose rig" in error_with(empty)
        """
    )
