"""bake over an animated range, live mode, locked joints, one hand, reset."""

from __future__ import annotations


def test_bake_keys_every_frame_follows_the_targets_and_leaves_other_keys(run_blender):
    _, output = run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        # Keys outside the range, made by solve at the neutral targets.
        for frame in (0, 30):
            scene.frame_set(frame)
            assert bpy.ops.reachpose.solve() == {'FINISHED'}
        outside = {path: {f: v for f, v in k.items() if f in (0.0, 30.0)} for path, k in session.keys(rig).items()}
        # Targets animated over 10 frames: set 1 at frame 1 to set 3 at frame 10.
        for frame, number in ((1, 1), (10, 3)):
            scene.frame_set(frame)
            session.place_paper_set(rig, number)
            for effector in ("right_hand", "left_hand"):
                session.target(rig, effector).keyframe_insert("location", frame=frame)
        scene.frame_set(17)
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=10) == {'FINISHED'}
        assert scene.frame_current == 17  # the user's frame is restored
        for frame in range(1, 11):
            session.assert_keyed_on(rig, frame)
        after = session.keys(rig)
        for path, frames in outside.items():
            for f, v in frames.items():
                assert after[path][f] == v, (path, f)
        assert {f for k in after.values() for f in k} == {0.0, 30.0, *map(float, range(1, 11))}
        # Playing the keyed animation back, the hands follow the targets on every frame.
        for frame in range(1, 11):
            scene.frame_set(frame)
            session.assert_reached(rig)
        """
    )
    assert "reachpose bake: frame 10 (10/10)" in output


def test_a_retarget_error_mid_bake_is_an_error_naming_the_frame(run_blender):
    # A preset bone deleted while a bake runs makes the retarget raise RetargetError: it
    # escaped the bake as a traceback and left the scene on the failing frame.
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        real_solve, calls = addon.solving.solve, []
        def failing_solve(*args, **kwargs):
            calls.append(1)
            if len(calls) == 3:
                raise addon.retarget.RetargetError("preset rigify_fk: the rig has no bone 'hand.R'")
            return real_solve(*args, **kwargs)
        addon.solving.solve = failing_solve
        scene.frame_set(17)
        try:
            bpy.ops.reachpose.bake(frame_start=1, frame_end=10)
        except RuntimeError as err:
            message = str(err)
        else:
            raise AssertionError("the bake finished")
        assert "frame 3: preset rigify_fk: the rig has no bone 'hand.R'" in message, message
        assert "Traceback" not in message, message
        assert scene.frame_current == 17
        """
    )


def test_live_mode_re_poses_without_keying(run_blender):
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        before = session.pose_snapshot(rig)
        rig.reachpose.live = True
        session.place_paper_set(rig, 1)
        session.update()  # the depsgraph update runs the live handler
        session.assert_reached(rig)
        assert session.pose_snapshot(rig) != before
        session.place_paper_set(rig, 3)
        session.update()
        session.assert_reached(rig)
        assert session.keys(rig) == {}
        assert rig.reachpose.status == "converged"
        rig.reachpose.live = False
        session.place_paper_set(rig, 1)
        session.update()
        assert max(session.effector_tail_misses(rig).values()) > 0.05  # no longer following
        """
    )


def test_locked_joints_stay_put_one_hand_and_reset(run_blender):
    run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        model = session.model_of(rig)
        spine = [i for i, name in enumerate(model.dof_names) if name.startswith("spine_")]
        session.place_paper_set(rig, 3)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        q3 = np.array(rig["reachpose_q"])
        assert np.abs(q3[spine]).max() > 0.01  # the spine took part
        assert bpy.ops.reachpose.lock_dofs(group='SPINE', lock=True) == {'FINISHED'}
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        q1 = np.array(rig["reachpose_q"])
        assert np.array_equal(q1[spine], q3[spine]), (q1[spine], q3[spine])
        session.assert_reached(rig)
        assert bpy.ops.reachpose.lock_dofs(group='ALL', lock=False) == {'FINISHED'}

        # One hand only: the left target is far away and ignored.
        rig.reachpose.hands = 'RIGHT'
        session.target(rig, "left_hand").location = (5.0, 5.0, 5.0)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert rig.reachpose.status == "converged"
        assert session.effector_tail_misses(rig)["right_hand"] < 1e-3

        assert bpy.ops.reachpose.reset_pose() == {'FINISHED'}
        assert np.array_equal(np.array(rig["reachpose_q"]), model.neutral)
        session.update()
        hands = model.forward(model.neutral)
        from mathutils import Vector
        for pose_bone in rig.pose.bones:
            effector = pose_bone.bone.get("reachpose_effector")
            if effector:
                x, y, z = hands[effector]
                assert (rig.matrix_world @ pose_bone.tail - rig.matrix_world @ Vector((x, -z, y))).length < 1e-5
        """
    )
