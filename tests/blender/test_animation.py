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
        session.key_paper_sets(rig, {1: 1, 10: 3})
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


def test_a_bakes_curves_are_those_keyframe_insert_makes(run_blender):
    """A bake inserts its keys without Blender recalculating each curve on every key (that
    made a bake's time grow with the square of its frames) and makes the curves whole at
    its end: its keys, handles and interpolation are those of the same bake keyed by
    keyframe_insert, over a finished bake, one stopped by Esc, one ended by an exception or
    by Blender (cancel), each over an earlier take."""
    run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        from addon import solving
        scene = bpy.context.scene
        rigs = [session.add_human(), session.add_human()]
        for rig in rigs:
            session.key_paper_sets(rig, {1: 1, 40: 3})
        fast_key = solving.key

        real_solve = solving.solve

        def failing_solve(calls):
            def solve(*args, **kwargs):
                calls.append(1)
                if len(calls) > 12:
                    raise ZeroDivisionError("a bug on the 13th frame")
                return real_solve(*args, **kwargs)
            return solve

        def bake_both(frame_start, frame_end, steps=None, end="esc"):
            for rig, fast in zip(rigs, (True, False)):
                solving.key = fast_key if fast else (lambda r, j, f, fast=False: fast_key(r, j, f, fast=False))
                bpy.context.view_layer.objects.active = rig
                if end == "bug":
                    solving.solve = failing_solve([])
                    try:
                        bpy.ops.reachpose.bake(frame_start=frame_start, frame_end=frame_end)
                        raise AssertionError("the bake did not fail")
                    except RuntimeError as err:
                        assert "a bug on the 13th frame" in str(err), err
                    solving.solve = real_solve
                elif steps is None:
                    assert bpy.ops.reachpose.bake(frame_start=frame_start, frame_end=frame_end) == {'FINISHED'}
                else:
                    bake, c = session.bake_stand_in(frame_start, frame_end), session.bake_context()
                    assert bake.invoke(c, None) == {'RUNNING_MODAL'}
                    for _ in range(steps):
                        assert bake.modal(c, session.event('TIMER')) == {'RUNNING_MODAL'}
                    if end == "esc":
                        assert bake.modal(c, session.event('ESC')) == {'FINISHED'}
                    else:  # Blender ends it (a file opened, the window closed)
                        bake.cancel(c)
            solving.key = fast_key

        def curves(rig):
            out = {}
            for fc in session.channelbag(rig).fcurves:
                n = len(fc.keyframe_points)
                parts = []
                for attribute in ("co", "handle_left", "handle_right"):
                    values = np.empty(2 * n)
                    fc.keyframe_points.foreach_get(attribute, values)
                    parts.append(values)
                kinds = [(k.interpolation, k.handle_left_type, k.handle_right_type, k.type) for k in fc.keyframe_points]
                out[(fc.data_path, fc.array_index)] = (np.concatenate(parts), kinds)
            return out

        def assert_same():
            fast, slow = curves(rigs[0]), curves(rigs[1])
            assert fast.keys() == slow.keys() and fast
            for channel in fast:
                assert np.array_equal(fast[channel][0], slow[channel][0]), channel
                assert fast[channel][1] == slow[channel][1], channel

        bake_both(1, 40)
        assert_same()
        bake_both(5, 30, steps=12)   # over the first take, stopped after frame 16
        assert_same()
        bake_both(3, 36, end="bug")  # an exception, not a solve error, on frame 15
        assert_same()
        bake_both(2, 38, steps=9, end="cancel")
        assert_same()
        """,
        timeout=240,
    )


def test_a_file_saved_during_a_modal_bake_has_whole_curves(run_blender, tmp_path):
    """A modal bake keys without handle updates until it ends; a save meanwhile (Ctrl+S)
    wrote the frames keyed so far with handles never computed. The saved curves are those
    Blender makes whole, and the bake goes on to the same end."""
    saved = tmp_path / "midway.blend"
    run_blender(
        f"""
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        session.key_paper_sets(rig, {{1: 1, 20: 3}})
        bake, c = session.bake_stand_in(1, 20), session.bake_context()
        assert bake.invoke(c, None) == {{'RUNNING_MODAL'}}
        for _ in range(8):
            assert bake.modal(c, session.event('TIMER')) == {{'RUNNING_MODAL'}}
        bpy.ops.wm.save_as_mainfile(filepath={str(saved)!r}, copy=True)
        while bake.modal(c, session.event('TIMER')) == {{'RUNNING_MODAL'}}:
            pass
        assert addon.operators._running_bakes == []  # an ended bake is not settled again
        for frame in range(1, 21):
            session.assert_keyed_on(rig, frame)

        def handles(fc):
            parts = []
            for attribute in ("handle_left", "handle_right"):
                part = np.empty(2 * len(fc.keyframe_points))
                fc.keyframe_points.foreach_get(attribute, part)
                parts.append(part)
            return np.concatenate(parts)

        name = rig.name
        bpy.ops.wm.open_mainfile(filepath={str(saved)!r})
        rig = bpy.data.objects[name]
        fcurves = list(session.channelbag(rig).fcurves)
        assert fcurves and all(len(fc.keyframe_points) == 8 for fc in fcurves), [len(fc.keyframe_points) for fc in fcurves]
        for fc in fcurves:
            as_saved = handles(fc)
            fc.update()
            assert np.array_equal(as_saved, handles(fc)), (fc.data_path, fc.array_index)
        """
    )


def test_a_bake_reports_where_the_posture_jumps(run_blender):
    """Each baked frame starts from the last, so the posture follows one local optimum until
    that optimum ends: a right target on an arc from in front over the head to behind the
    shoulder turned the shoulder by 1.46 rad from frame 42 to 43, with no word (found by an
    outside review of renders). The bake says on which frames, and by how much; a smooth
    bake says nothing of jumps."""
    _, output = run_blender(
        """
        import math
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        right, left = session.target(rig, "right_hand"), session.target(rig, "left_hand")
        for frame in range(1, 61):
            a = math.radians(-30 + 200 * (frame - 1) / 59)
            right.location = session.model_to_world(rig, np.array([-0.25, 0.5 + 0.6 * math.sin(a), 0.6 * math.cos(a)]))
            left.location = session.model_to_world(rig, np.array([0.391, -0.044, 0.401]))
            for empty in (right, left):
                empty.keyframe_insert("location", frame=frame)
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=60) == {'FINISHED'}
        print("SMOOTH:")
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=40) == {'FINISHED'}
        """
    )
    jumped, smooth = output.split("SMOOTH:")
    assert "the posture jumps on frames 43 (by up to 1.46 rad, right_shoulder_flexion on frame 43)" in jumped, jumped[-2000:]
    assert "baked frames 1..40" in smooth and "jumps" not in smooth, smooth[-2000:]


def test_a_bake_into_an_action_blended_over_the_nla_reaches_the_targets(run_blender):
    """A bake's fast keys stored the posed values as they are; an active action blended
    over an NLA take (Combine, or Replace at influence 0.5) needs the values that make the
    blend come out at the pose, which keyframe_insert keys: frames after the first missed
    the targets by 0.2 to 1.2 m (found by an outside audit of animation data)."""
    run_blender(
        """
        import bpy
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        session.baked_take_in_the_nla(rig)
        anim = rig.animation_data
        for blend, influence in (('COMBINE', 1.0), ('REPLACE', 0.5)):
            anim.action = bpy.data.actions.new(f"layer_{blend}")
            anim.action_blend_type, anim.action_influence = blend, influence
            session.key_paper_sets(rig, {1: 2, 20: 1})
            assert bpy.ops.reachpose.bake(frame_start=1, frame_end=20) == {'FINISHED'}
            for frame in (1, 10, 20):
                scene.frame_set(frame)
                misses = session.effector_tail_misses(rig)
                # Combine blends quaternions: within 0.2 mm, not the solve's 0.01 mm.
                assert max(misses.values()) < 2e-4, (blend, influence, frame, misses)
            anim.action = None
        """
    )


def test_a_bake_in_nla_tweak_mode_keeps_the_keys_outside_its_range(run_blender):
    """In the NLA's tweak mode the action plays through its strip: with the strip at scene
    frame 11, an earlier take's subframe keys were told apart in action time against scene
    frames, so the one outside the bake was removed and the one inside kept (found by an
    outside audit of animation data)."""
    run_blender(
        """
        import bpy
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        take, track, strip = session.baked_take_in_the_nla(rig)
        anim = rig.animation_data
        strip.frame_start_ui = 11  # action frames 1..20 play at scene frames 11..30
        fcurve = next(f for f in session.channelbag_of(rig, take).fcurves
                      if f.data_path.endswith('rotation_quaternion') and f.array_index == 0)
        fcurve.keyframe_points.insert(15.5, 0.5)  # scene 25.5: outside the bake below
        fcurve.keyframe_points.insert(4.5, 0.5)   # scene 14.5: inside it
        fcurve.update()
        track.select = strip.select = True
        anim.use_tweak_mode = True
        for effector in ("right_hand", "left_hand"):
            session.target(rig, effector).animation_data.action = None
        session.place_paper_set(rig, 2)
        assert bpy.ops.reachpose.bake(frame_start=11, frame_end=20) == {'FINISHED'}
        times = [k.co[0] for k in fcurve.keyframe_points]
        assert 15.5 in times and 4.5 not in times, times
        """
    )


def test_a_bake_with_no_range_given_takes_the_preview_range_when_it_is_on(run_blender):
    """Bake Reach's default range is the one the timeline plays: the preview range when it
    is on (as Blender's Bake Action), else the scene's (found by an outside audit)."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        session.key_paper_sets(rig, {1: 1, 10: 3})
        scene.frame_start, scene.frame_end = 1, 10
        scene.use_preview_range = True
        scene.frame_preview_start, scene.frame_preview_end = 3, 6
        assert bpy.ops.reachpose.bake() == {'FINISHED'}
        keyed = sorted({f for k in session.keys(rig).values() for f in k})
        assert keyed == [3.0, 4.0, 5.0, 6.0], keyed
        scene.use_preview_range = False
        assert bpy.ops.reachpose.bake() == {'FINISHED'}
        keyed = sorted({f for k in session.keys(rig).values() for f in k})
        assert keyed == [float(f) for f in range(1, 11)], keyed
        """
    )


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


def test_live_mode_follows_in_a_file_opened_before_the_add_on_and_after_an_append(run_blender):
    """The live handler was installed only when Live was switched or a file loaded: a rig
    saved live, in a file open before the add-on was enabled (or it was re-enabled, as an
    update does), or appended from another file, showed Live on and did not follow."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        rig.reachpose.live = True
        bpy.ops.wm.save_as_mainfile(filepath="live.blend")
        addon.unregister()
        bpy.ops.wm.open_mainfile(filepath="live.blend")
        addon.register()
        rig = bpy.data.objects["Human"]
        session.place_paper_set(rig, 1)
        session.update()
        session.assert_reached(rig)
        # Appended into a new file: rig, body and empties.
        bpy.ops.wm.read_factory_settings(use_empty=True)  # the add-on stays registered
        with bpy.data.libraries.load("live.blend") as (source, into):
            into.objects = [name for name in source.objects if name.startswith("Human")]
        for obj in into.objects:
            bpy.context.scene.collection.objects.link(obj)
        rig = bpy.data.objects["Human"]
        assert rig.reachpose.live
        session.update()  # the appended rig's world matrix, which the targets are placed by
        session.place_paper_set(rig, 3)
        session.update()
        session.assert_reached(rig)
        """
    )


def test_a_modal_bake_that_ends_early_lets_live_mode_follow_again(run_blender):
    """A bake pauses live mode. A modal bake (driven on a stand-in: bpy has no window here)
    that raised an unexpected error (now an ERROR report), or was ended by a file opened
    meanwhile, left it paused for good: every live rig stopped following."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()

        def follows(rig):
            rig.reachpose.live = True
            session.update()
            q = list(rig["reachpose_q"])
            session.target(rig, "right_hand").location.x += 0.05
            session.update()
            rig.reachpose.live = False
            return list(rig["reachpose_q"]) != q

        rig = session.add_human()
        session.update()
        assert follows(rig)
        bake, c = session.bake_stand_in(), session.bake_context()
        assert bake.invoke(c, None) == {'RUNNING_MODAL'}
        assert not follows(rig)  # paused while it runs
        def broken_step(_context):
            raise KeyError("a bug")
        bake._step = broken_step
        assert bake.modal(c, session.event('TIMER')) == {'CANCELLED'}
        assert "internal error: KeyError" in bake.reports[-1][1]
        assert follows(rig)
        bake = session.bake_stand_in()
        assert bake.invoke(session.bake_context(), None) == {'RUNNING_MODAL'}
        bpy.ops.wm.save_as_mainfile(filepath="mid_bake.blend")
        bpy.ops.wm.open_mainfile(filepath="mid_bake.blend")  # Blender calls cancel(): here the load does
        assert follows(bpy.data.objects["Human"])
        """
    )


def test_a_bakes_summary_tells_held_hands_from_unreachable_targets(run_blender):
    """Frames that converged but whose posed hand a constraint holds elsewhere were summed
    up as 'out of reach'."""
    _, output = run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        pull = bpy.data.objects.new("pull", None)
        bpy.context.scene.collection.objects.link(pull)
        pull.location = (-2.0, 0.0, 0.0)
        forearm = next(b for b in rig.pose.bones if b.name.startswith("forearm") and b.name.endswith(".R"))
        forearm.constraints.new('DAMPED_TRACK').target = pull
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=3) == {'FINISHED'}
        """
    )
    summary = next(line for line in output.splitlines() if line.startswith("Warning: baked frames"))
    assert "3 frames whose posed hands are not where the solve put them" in summary, summary
    assert "out of reach" not in summary, summary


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


def test_bones_keep_their_rotation_mode_and_a_subframe_is_keyed_there(run_blender):
    """A posed bone the animator set to Euler XYZ (with an Euler key of their own) stays
    Euler: Solve writes and keys rotation_euler, the hands reach, and the animator's key
    on another frame still poses the bone (it was switched to quaternions, leaving the
    Euler F-curve dead). A solve at a subframe keys that subframe, where the targets were
    read (it keyed the whole frame)."""
    run_blender(
        """
        import math
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        forearm = next(pb for pb in rig.pose.bones if "forearm" in pb.name and "reachpose_frame" in pb.bone)
        forearm.rotation_mode = 'XYZ'
        scene.frame_set(70)
        forearm.rotation_euler = (0.0, 0.6, 0.0)
        forearm.keyframe_insert("rotation_euler", frame=70)
        scene.frame_set(10)
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        assert forearm.rotation_mode == 'XYZ'
        session.assert_reached(rig)
        keys = session.keys(rig)
        path = f'pose.bones["{forearm.name}"].rotation_euler'
        assert all(10.0 in keys[f"{path}[{i}]"] and 70.0 in keys[f"{path}[{i}]"] for i in range(3)), keys.keys()
        assert not any(k.startswith(f'pose.bones["{forearm.name}"].rotation_quaternion') for k in keys)
        scene.frame_set(70)
        assert abs(forearm.rotation_euler.y - 0.6) < 1e-6, tuple(forearm.rotation_euler)
        scene.frame_set(10)
        session.assert_reached(rig)

        scene.frame_set(20, subframe=0.5)
        session.place_paper_set(rig, 3)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        keys = session.keys(rig)
        elbow = next(k for k in keys if k.startswith('pose.bones["') and k.endswith(".location[0]"))
        assert 20.5 in keys[elbow] and 20.0 not in keys[elbow], sorted(keys[elbow])
        session.assert_reached(rig)
        """
    )


def test_a_bake_owns_its_range_on_the_channels_it_keys(run_blender):
    """Keys of the posed bones between two baked frames (a subframe key from an earlier
    take) are removed, so the motion between the bake's frames is its own; keys outside
    the range, and inside it on other channels, stay."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        bone = next(pb for pb in rig.pose.bones if "reachpose_frame" in pb.bone)
        bone.location = (0.0, 0.0, 0.05)
        for frame in (3.5, 15.5, 30.0):
            bone.keyframe_insert("location", frame=frame)
        bone.keyframe_insert("scale", frame=15.5)
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.bake(frame_start=10, frame_end=20) == {'FINISHED'}
        keys = session.keys(rig)
        frames = sorted(keys[f'pose.bones["{bone.name}"].location[2]'])
        assert frames == [3.5] + [float(f) for f in range(10, 21)] + [30.0], frames
        assert 15.5 in keys[f'pose.bones["{bone.name}"].scale[0]']
        scene.frame_set(15, subframe=0.5)
        session.assert_reached(rig)
        """
    )


def test_a_bake_removes_the_keys_between_its_frames_and_no_others(run_blender):
    """The subframe keys were removed through key objects taken before the first removal,
    which then pointed at the wrong keys: keys at 1.25, 1.5, 1.75, 50, 60 baked over 1..2
    came out 1, 1.5, 2, 50 (the key at 60, outside the range, deleted; 1.5 kept)."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        bones = [pb for pb in rig.pose.bones if "reachpose_frame" in pb.bone][1:4]
        inside = (1.25, 1.5, 1.75, 2.5, 2.75)
        for n, pose_bone in enumerate(bones):
            outside = (0.25 * (n + 1), 40.0 + n, 60.0)
            for frame in sorted((*inside, *outside)):
                pose_bone.keyframe_insert("rotation_quaternion", frame=frame)
                pose_bone.keyframe_insert("location", frame=frame)
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=3) == {'FINISHED'}
        keys = session.keys(rig)
        for n, pose_bone in enumerate(bones):
            for prop, size in (("rotation_quaternion", 4), ("location", 3)):
                for i in range(size):
                    frames = sorted(keys[f'pose.bones["{pose_bone.name}"].{prop}[{i}]'])
                    assert frames == [0.25 * (n + 1), 1.0, 2.0, 3.0, 40.0 + n, 60.0], (pose_bone.name, prop, i, frames)
        """
    )


def test_keys_are_removed_from_an_action_without_slots(run_blender):
    """Blender 4.2 and 4.3 have no slotted actions (no action_slot, no channelbag helper):
    the F-curves are the action's own. A stand-in animation data without action_slot,
    holding the real F-curves, takes that path."""
    run_blender(
        """
        import types
        import session
        bpy, addon = session.start_from_source()
        from addon import rig as rigmod
        rig = session.add_human()
        pose_bone = next(pb for pb in rig.pose.bones if "reachpose_frame" in pb.bone)
        for frame in (1.0, 1.5, 2.0, 5.0):
            pose_bone.keyframe_insert("location", frame=frame)
        path = f'pose.bones["{pose_bone.name}"].location'
        old_style = types.SimpleNamespace(
            animation_data=types.SimpleNamespace(action=types.SimpleNamespace(fcurves=session.channelbag(rig).fcurves))
        )
        rigmod.remove_keys_between(old_style, {path}, 1.0, 2.0)
        keys = session.keys(rig)
        assert all(sorted(keys[f"{path}[{i}]"]) == [1.0, 2.0, 5.0] for i in range(3)), keys
        """
    )


def test_a_bake_that_stops_after_keying_frames_finishes_so_its_keys_get_an_undo_step(run_blender):
    """A bake stopped early (Esc, an error on a frame, its rig gone) returned CANCELLED
    after keying frames: Blender pushed no undo step for those keys, so Ctrl+Z reverted
    them with the user's previous action. Stopped before its first frame, it is still
    CANCELLED. The modal bake held the rig object across events, which an undo replaces:
    it finds the rig by name on every step (a file reloaded mid-bake stands in for the
    undo, which bpy cannot run without a window), and takes no Ctrl+Z while it runs."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        session.place_paper_set(rig, 1)

        def keyed_frames():
            return sorted({f for k in session.keys(bpy.data.objects["Human"]).values() for f in k})

        # Esc after two frames, and before any.
        bake, c = session.bake_stand_in(1, 5), session.bake_context()
        assert bake.invoke(c, None) == {'RUNNING_MODAL'}
        for _ in range(2):
            assert bake.modal(c, session.event('TIMER')) == {'RUNNING_MODAL'}
        assert bake.modal(c, session.event('Z', ctrl=True)) == {'RUNNING_MODAL'}  # not passed on
        assert bake.modal(c, session.event('Z', ctrl=True, shift=True)) == {'RUNNING_MODAL'}
        assert bake.modal(c, session.event('Z')) == {'PASS_THROUGH'}
        assert bake.modal(c, session.event('ESC')) == {'FINISHED'}
        assert keyed_frames() == [1.0, 2.0]
        bake = session.bake_stand_in(1, 5)
        assert bake.invoke(c, None) == {'RUNNING_MODAL'}
        assert bake.modal(c, session.event('ESC')) == {'CANCELLED'}

        # An error on frame 3, synchronously and modally; on frame 1.
        real_solve = addon.solving.solve
        def failing_on(frame):
            def solve(*args, **kwargs):
                if bpy.context.scene.frame_current == frame:
                    raise addon.retarget.RetargetError("a bone went")
                return real_solve(*args, **kwargs)
            return solve
        addon.solving.solve = failing_on(13)
        bake = session.bake_stand_in(11, 15)
        assert bake.execute(c) == {'FINISHED'}
        assert ({'ERROR'}, "frame 13: a bone went") in bake.reports
        assert keyed_frames() == [1.0, 2.0, 11.0, 12.0]
        bake = session.bake_stand_in(21, 25)
        assert bake.invoke(c, None) == {'RUNNING_MODAL'}
        addon.solving.solve = failing_on(23)
        results = [bake.modal(c, session.event('TIMER')) for _ in range(3)]
        assert results == [{'RUNNING_MODAL'}, {'RUNNING_MODAL'}, {'FINISHED'}], results
        addon.solving.solve = failing_on(31)
        assert session.bake_stand_in(31, 35).execute(c) == {'CANCELLED'}
        addon.solving.solve = real_solve

        # The rig replaced by one of its name (a reload, as an undo does), then deleted.
        bake = session.bake_stand_in(41, 45)
        assert bake.invoke(c, None) == {'RUNNING_MODAL'}
        assert bake.modal(c, session.event('TIMER')) == {'RUNNING_MODAL'}
        bpy.ops.wm.save_as_mainfile(filepath="mid_bake.blend")
        bpy.ops.wm.open_mainfile(filepath="mid_bake.blend")
        c = session.bake_context()
        assert bake.modal(c, session.event('TIMER')) == {'RUNNING_MODAL'}, bake.reports
        assert 42.0 in keyed_frames()
        bpy.data.objects.remove(bpy.data.objects["Human"])
        assert bake.modal(c, session.event('TIMER')) == {'FINISHED'}
        assert ({'ERROR'}, "bake stopped after 2 frames: rig 'Human' is gone (deleted, or undone)") in bake.reports
        assert c.scene.frame_current == 1  # the user's frame, restored
        """
    )


def test_a_bone_turning_through_180_degrees_is_keyed_the_short_way(run_blender):
    """A quaternion was written as to_quaternion() gives it, w >= 0 always: a bone turning
    through 180 degrees between two baked frames got keys of opposite signs, and Blender
    interpolated between them the long way round (a near-full spin between two frames).
    Each key now has the sign nearest the bone's previous rotation, in quaternion and in
    axis-angle mode. The bake's solve is scripted here to turn the right upper arm
    (flexion 150, abduction 90 degrees) from -90 to 70 degrees of rotation, within the
    model's limits, which takes that bone's rotation through 180 degrees."""
    run_blender(
        """
        import math
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        from mathutils import Quaternion, Vector
        from addon import rig as rigmod, solving
        rig = session.add_human()
        model = session.model_of(rig)
        dof = {name: i for i, name in enumerate(model.dof_names)}
        path = {}
        for n, frame in enumerate(list(range(1, 18)) + list(range(101, 118))):
            q = np.array(model.neutral)
            q[dof["right_shoulder_flexion"]], q[dof["right_shoulder_abduction"]] = np.radians(150), np.radians(90)
            q[dof["right_shoulder_rotation"]] = np.radians(-90 + 10 * (n % 17))
            path[frame] = q

        def scripted_solve(rig, job, **_how):
            q = path[bpy.context.scene.frame_current]
            rigmod.apply_pose(rig, rigmod.compiled(rig), q)
            return solving.Outcome("converged", q)

        solving.solve = scripted_solve
        bone = rig.pose.bones["shoulder_rotation.R"]
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=17) == {'FINISHED'}
        # Played back, the bone passes 180 degrees the short way: between two frames it
        # is nearer each than they are to each other (the long way passes far from both).
        keys = session.keys(rig)

        def keyed(prop, frames):
            return [[keys[f'pose.bones["{bone.name}"].{prop}[{i}]'][float(f)] for i in range(4)] for f in frames]

        def turn(a, b):  # the angle between two rotations, whatever the quaternions' signs
            return 2 * math.acos(min(1.0, abs(a.normalized().dot(b.normalized()))))

        quaternions = [Quaternion(k) for k in keyed("rotation_quaternion", range(1, 18))]
        for k, frame in enumerate(range(1, 17)):
            bpy.context.scene.frame_set(frame, subframe=0.5)
            half = Quaternion(bone.rotation_quaternion)
            step = turn(quaternions[k], quaternions[k + 1])
            assert max(turn(quaternions[k + i], half) for i in (0, 1)) < step, (frame, step, tuple(half))

        bone.rotation_mode = 'AXIS_ANGLE'
        assert bpy.ops.reachpose.bake(frame_start=101, frame_end=117) == {'FINISHED'}
        keys = session.keys(rig)
        # (By hand: Quaternion(axis, angle) wraps the angle into [-pi, pi].)
        axis_angles = [
            Quaternion((math.cos(k[0] / 2), *(math.sin(k[0] / 2) * Vector(k[1:]).normalized())))
            for k in keyed("rotation_axis_angle", range(101, 118))
        ]
        for keyed_rotations in (quaternions, axis_angles):
            # The turn is there: the same rotations as to_quaternion gives them flip sign.
            canonical = [q if q.w >= 0 else -q for q in keyed_rotations]
            assert min(a.dot(b) for a, b in zip(canonical, canonical[1:])) < 0
            dots = [a.dot(b) for a, b in zip(keyed_rotations, keyed_rotations[1:])]
            assert min(dots) > 0.9, dots
        """
    )


def test_live_mode_follows_targets_their_animation_moves(run_blender):
    """Live mode re-solved on depsgraph updates only, which a frame change does not send:
    targets moved by their keys (or a driver, a constraint) were not followed. A frame
    change now re-solves too, but not in a render, and a bake's frames are solved once
    (the bake pauses live mode). The handlers are installed once, and removed."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        from addon import live, solving
        scene = bpy.context.scene
        rig = session.add_human()
        session.key_paper_sets(rig, {1: 1, 10: 3})
        scene.frame_set(1)
        rig.reachpose.live = True
        session.update()
        for frame in range(2, 11):
            scene.frame_set(frame)
            session.assert_reached(rig)
        assert session.keys(rig) == {}

        real_solve, calls = solving.solve, []
        def counting_solve(*args, **kwargs):
            calls.append(scene.frame_current)
            return real_solve(*args, **kwargs)
        solving.solve = counting_solve
        live._rendering = lambda: True
        scene.frame_set(3)
        assert calls == []  # a render's frames are left as keyed
        live._rendering = lambda: bpy.app.is_job_running('RENDER')
        assert bpy.ops.reachpose.bake(frame_start=4, frame_end=6) == {'FINISHED'}
        # Once per frame baked; then live mode follows on the frame restored after it.
        assert calls == [4, 5, 6, 3], calls
        solving.solve = real_solve

        live.register()  # again: nothing added
        addon.operators.register()
        app = bpy.app.handlers
        def installed():
            return [sum(h.__name__ == fn for h in handlers) for handlers, fn in
                    ((app.frame_change_post, "on_frame_change"), (app.depsgraph_update_post, "on_depsgraph_update"),
                     (app.save_pre, "_settle_running_bakes"))]
        assert installed() == [1, 1, 1], installed()
        addon.unregister()
        assert installed() == [0, 0, 0], installed()
        """
    )


def test_live_mode_solves_in_its_own_scene_and_reports_any_error_once(run_blender):
    """Live mode's handler read and checked the context's view layer and scene, not the
    ones it was called for: a live rig in another scene than the window's was 'not
    evaluated' and never followed. An error other than the add-on's own (a bug) was a
    traceback on every update: it goes into the rig's status and is printed once."""
    _, output = run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        from addon import solving
        rig = session.add_human()
        other = bpy.data.scenes.new("Other")
        for obj in [rig, *rig.children, session.target(rig, "right_hand"), session.target(rig, "left_hand")]:
            other.collection.objects.link(obj)
            bpy.context.scene.collection.objects.unlink(obj)
        other.unit_settings.system, other.unit_settings.scale_length = 'METRIC', 0.5
        rig.reachpose.live = True
        layer = other.view_layers[0]
        layer.update()
        session.place_paper_set(rig, 1)
        layer.update()
        assert rig.reachpose.status == "converged", rig.reachpose.status
        misses = session.effector_tail_misses(rig)  # world distances, scene units
        assert max(misses.values()) < 1e-3, misses
        assert abs(rig.reachpose.miss_right - misses["right_hand"]) < 1e-6  # in the scene's units

        def buggy_solve(*args, **kwargs):
            raise KeyError("a bug")
        solving.solve = buggy_solve
        for step in range(3):
            session.target(rig, "right_hand").location.x += 0.01
            layer.update()
        assert rig.reachpose.status == "error: KeyError: 'a bug'", rig.reachpose.status
        """
    )
    assert output.count("reachpose live mode: 'Human': KeyError: 'a bug'") == 1, output
    assert output.count("Traceback") == 1, output


def test_a_bake_gives_back_the_users_subframe(run_blender):
    """A bake restored the frame it started on but not its subframe."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        scene.frame_set(17, subframe=0.25)
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=2) == {'FINISHED'}
        assert (scene.frame_current, scene.frame_subframe) == (17, 0.25), (scene.frame_current, scene.frame_subframe)
        """
    )


def test_live_mode_leaves_a_linked_rig_alone_and_says_why_once(run_blender):
    """Live mode posed a rig linked from a library, which Solve and Bake refuse (its pose
    is not saved): on every move of its targets, and on every frame its targets' keys
    moved them."""
    _, output = run_blender(
        """
        import os
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        right = session.target(rig, "right_hand")
        for frame, dz in ((1, 0.0), (20, 0.2)):
            right.location.z += dz
            right.keyframe_insert("location", frame=frame)
        scene.frame_set(1)
        rig.reachpose.live = True
        library = os.path.abspath("library.blend")
        bpy.ops.wm.save_as_mainfile(filepath=library)
        bpy.ops.wm.read_factory_settings(use_empty=True)
        names = ["Human", "Human.body", "Human.target.right_hand", "Human.target.left_hand"]
        with bpy.data.libraries.load(library, link=True) as (source, linked):
            linked.objects = names
        scene = bpy.context.scene
        for obj in linked.objects:
            scene.collection.objects.link(obj)
        rig = bpy.data.objects["Human"]
        assert rig.library is not None and rig.reachpose.live
        session.update()
        pose = session.pose_snapshot(rig)
        q, status = list(rig["reachpose_q"]), rig.reachpose.status
        for frame in (5, 10, 15):
            scene.frame_set(frame)
        assert session.effector_tail_misses(rig)["right_hand"] > 0.05  # its targets moved
        assert session.pose_snapshot(rig) == pose
        assert list(rig["reachpose_q"]) == q
        assert rig.reachpose.status == status, rig.reachpose.status  # the library's
        """
    )
    assert output.count("reachpose live mode: 'Human': rig 'Human' is linked from library") == 1, output


def test_live_mode_does_not_solve_during_a_headless_animation_render(run_blender):
    """A render shows the rig as it is: live mode skipped the frames of a render only when
    Blender ran it as a job, which a headless render (bpy in background) is not, so it
    solved every frame of it."""
    run_blender(
        """
        import os
        import session
        bpy, addon = session.start_from_source()
        from addon import solving
        scene = bpy.context.scene
        rig = session.add_human()
        right = session.target(rig, "right_hand")
        for frame, dz in ((1, 0.0), (3, 0.15)):
            right.location.z += dz
            right.keyframe_insert("location", frame=frame)
        scene.frame_set(1)
        rig.reachpose.live = True
        session.update()
        session.assert_reached(rig)
        before = session.pose_snapshot(rig)

        rendering, solved_while_rendering, rendered_poses = [False], [], []
        real_solve = solving.solve
        def counting_solve(*args, **kwargs):
            if rendering[0]:
                solved_while_rendering.append(scene.frame_current)
            return real_solve(*args, **kwargs)
        solving.solve = counting_solve
        def started(*_args):
            rendering[0] = True
        def ended(*_args):
            rendering[0] = False
        def frame_rendered(*_args):
            rendered_poses.append(session.pose_snapshot(rig))
        bpy.app.handlers.render_init.append(started)
        bpy.app.handlers.render_post.append(frame_rendered)
        bpy.app.handlers.render_complete.append(ended)
        camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
        scene.collection.objects.link(camera)
        scene.camera = camera
        scene.render.engine = 'BLENDER_WORKBENCH'
        scene.render.resolution_x = scene.render.resolution_y = 16
        scene.frame_start, scene.frame_end = 1, 3
        scene.render.filepath = os.path.abspath("frame_")
        bpy.ops.render.render(animation=True)
        assert solved_while_rendering == [], solved_while_rendering
        assert len(rendered_poses) == 3 and all(pose == before for pose in rendered_poses)
        # Live mode follows again after the render.
        scene.frame_set(3)
        session.assert_reached(rig)
        # A render that cannot start (a movie into a folder that is a file) sends
        # render_init alone: live mode had stopped following frames for good.
        open("not_a_folder", "w").close()
        scene.render.image_settings.media_type = 'VIDEO'
        scene.render.image_settings.file_format = 'FFMPEG'
        scene.render.filepath = os.path.abspath("not_a_folder/movie_")
        try:
            bpy.ops.render.render(animation=True)
        except RuntimeError:
            pass
        scene.frame_set(2)
        session.assert_reached(rig)
        """,
        timeout=180,
    )


def test_live_mode_solves_again_when_a_frame_change_puts_the_rigs_keys_back(run_blender):
    """A live rig with keys of its own: a frame change put its keyed pose back while its
    targets stayed where they were, so live mode saw nothing to follow, and the rig stood
    off its targets with the last solve's status and misses."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        right = session.target(rig, "right_hand")
        right.location.z += 0.1
        scene.frame_set(1)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}  # keyed on frame 1
        rig.reachpose.live = True
        right.location.z += 0.1
        session.update()
        session.assert_reached(rig)
        for frame in (2, 1, 5):
            scene.frame_set(frame)
            session.assert_reached(rig)
            assert rig.reachpose.status == "converged", rig.reachpose.status
            measured = session.effector_tail_misses(rig)
            recorded = rig["reachpose_errors"]
            assert all(abs(recorded[e] - measured[e]) < 1e-5 for e in measured), (dict(recorded), measured)
        assert set(session.keys(rig)["pose.bones[\\"palm.R\\"].location[0]"]) == {1.0}  # live mode keys nothing
        """
    )


def test_live_mode_follows_a_target_held_by_another_live_rig(run_blender):
    """A hand-over: one human's target hangs from the other's hand bone. Live mode solved
    the rigs in scene order, so the first read its target before the second was posed,
    and nothing solved it again: it stood 7 cm off with status 'converged'."""
    run_blender(
        """
        from mathutils import Vector
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        taker = session.add_human()  # first in the scene, so live mode solves it first
        scene.cursor.location = (0.0, -0.75, 0.0)
        giver = session.add_human()
        giver.rotation_euler.z = 3.14159265  # facing the taker
        session.update()
        held = session.target(giver, "left_hand")
        held.location = (-0.2, -0.38, taker.location.z + 0.05)
        session.target(giver, "right_hand").location = (0.25, -0.45, taker.location.z - 0.15)
        session.target(taker, "left_hand").location = (0.25, -0.3, taker.location.z - 0.15)
        bpy.context.view_layer.objects.active = giver
        assert bpy.ops.reachpose.solve(key=False) == {'FINISHED'}
        taken = session.target(taker, "right_hand")
        taken.parent, taken.parent_type, taken.parent_bone = giver, 'BONE', "palm.L"
        taken.matrix_parent_inverse.identity()
        taken.location = (0.0, 0.02, 0.0)  # just past the giver's palm
        taker.reachpose.live = giver.reachpose.live = True
        session.update()
        session.assert_reached(taker)
        session.assert_reached(giver)
        for step in (Vector((0.06, 0.0, 0.04)), Vector((-0.03, 0.05, 0.0))):
            held.location += step
            session.update()
            session.assert_reached(giver)
            session.assert_reached(taker)
            assert taker.reachpose.status == "converged", taker.reachpose.status
        """
    )
