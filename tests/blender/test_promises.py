"""Promises of the add-on's operators that no other test held: each was seen to pass with
the behaviour broken (an outside mutation audit), and each test fails on that break."""
from __future__ import annotations


def test_bake_warm_starts_each_frame_from_the_one_before(run_blender):
    """Bake Reach warm-starts each frame from the one before (solving every frame cold
    passed every other test)."""
    run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        model = session.model_of(rig)
        session.key_paper_sets(rig, {1: 1, 6: 3})
        qs, targets = {}, {}
        real = addon.solving.solve_rig
        def recording(rig_, **kwargs):
            outcome = real(rig_, **kwargs)
            qs[scene.frame_current] = np.array(outcome.q)
            targets[scene.frame_current] = addon.rig.read_targets(rig_, model)
            return outcome
        addon.solving.solve_rig = recording
        assert bpy.ops.reachpose.bake(frame_start=1, frame_end=6) == {'FINISHED'}
        cold_differs = False
        for frame in range(2, 7):
            warm = model.solve(targets=targets[frame], initial=qs[frame - 1])
            assert np.abs(qs[frame] - warm.q).max() < 1e-9, frame
            cold = model.solve(targets=targets[frame])
            cold_differs |= np.abs(cold.q - warm.q).max() > 1e-9
        assert cold_differs  # the test tells warm from cold
        """
    )


def test_solve_with_warm_start_off_is_the_cold_solve(run_blender):
    """Solve(warm_start=False) is the cold solve (the batch drops the stored posture first,
    so its cold solves start at neutral either way)."""
    run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        model = session.model_of(rig)
        session.place_paper_set(rig, 3)
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        q3 = np.array(rig["reachpose_q"])
        session.place_paper_set(rig, 1)
        session.update()
        targets = addon.rig.read_targets(rig, model)
        assert bpy.ops.reachpose.solve(warm_start=False) == {'FINISHED'}
        cold = model.solve(targets=targets)
        warm = model.solve(targets=targets, initial=q3)
        assert np.abs(cold.q - warm.q).max() > 1e-9
        assert np.abs(np.array(rig["reachpose_q"]) - cold.q).max() < 1e-9
        """
    )


def test_a_constraint_moving_a_hand_by_a_millimetre_is_reported(run_blender):
    """A bone constraint that moves a hand by a millimetre is reported as off target (a
    threshold of 1 cm passed: the other tests' constraints move the hands by centimetres)."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        session.place_paper_set(rig, 1)
        spine = next(pb for pb in rig.pose.bones if pb.name.startswith("spine_") and pb.children)
        tilt = bpy.data.objects.new("tilt", None)
        scene.collection.objects.link(tilt)
        tilt.rotation_euler = (0.5, 0.0, 0.3)
        turn = spine.constraints.new('COPY_ROTATION')
        turn.target = tilt
        turn.influence = 0.004
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        measured = session.effector_tail_misses(rig)
        assert 5e-4 < max(measured.values()) < 5e-3, measured
        assert rig["reachpose_off_target"], measured
        """
    )


def test_the_panels_left_miss_is_the_left_hands(run_blender):
    """The panel's misses are each hand's own."""
    run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        rig = session.add_human()
        model = session.model_of(rig)
        session.place_paper_set(rig, 1)
        session.target(rig, "left_hand").location.x += 2.0  # out of reach
        assert bpy.ops.reachpose.solve() == {'FINISHED'}
        errors = rig["reachpose_errors"]
        assert errors["left_hand"] > 0.5 and errors["right_hand"] < 1e-3, dict(errors)
        assert abs(rig.reachpose.miss_left - errors["left_hand"]) < 1e-6
        assert abs(rig.reachpose.miss_right - errors["right_hand"]) < 1e-6
        """
    )


def test_fit_to_rig_leaves_the_rigs_pose_as_it_was(run_blender):
    """Fitting to another rig leaves that rig's pose as it was."""
    run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        bpy.ops.preferences.addon_enable(module='rigify')
        human = session.add_human()
        bpy.ops.object.armature_human_metarig_add()
        target = bpy.context.view_layer.objects.active
        for name in ("upper_arm.R", "forearm.L", "spine.003"):
            pb = target.pose.bones[name]
            pb.rotation_mode = 'QUATERNION'
            pb.rotation_quaternion = (0.9, 0.3, 0.2, 0.1)
        before = {pb.name: tuple(pb.rotation_quaternion) for pb in target.pose.bones}
        bpy.context.view_layer.objects.active = human
        assert bpy.ops.reachpose.fit_to_rig(rig=target.name, preset="rigify_metarig") == {'FINISHED'}
        after = {pb.name: tuple(pb.rotation_quaternion) for pb in target.pose.bones}
        changed = [n for n in before if max(abs(a - b) for a, b in zip(before[n], after[n])) > 1e-6]
        assert not changed, changed
        """
    )


def test_gltf_keeps_every_keyed_frame_of_a_channel_that_holds_still(run_blender, tmp_path):
    """The glTF keeps every keyed frame, also of channels that hold still (in the other
    tests every channel moves)."""
    path = tmp_path / "still.glb"
    result, _ = run_blender(
        f"""
        import json
        import session
        bpy, addon = session.start_from_source()
        scene = bpy.context.scene
        rig = session.add_human()
        assert bpy.ops.reachpose.lock_dofs(group='SPINE', lock=True) == {{'FINISHED'}}
        for frame, number in ((1, 1), (5, 2), (9, 1)):
            scene.frame_set(frame)
            session.place_paper_set(rig, number)
            assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
        assert bpy.ops.reachpose.export_gltf(filepath={str(path)!r}) == {{'FINISHED'}}
        """
    )
    import pygltflib

    gltf = pygltflib.GLTF2().load(str(path))
    spine = {i for i, n in enumerate(gltf.nodes) if n.name and n.name.startswith("spine_")}
    counts = {
        gltf.nodes[c.target.node].name: gltf.accessors[a.samplers[c.sampler].input].count
        for a in gltf.animations
        for c in a.channels
        if c.target.node in spine and c.target.path == "rotation"
    }
    assert counts and min(counts.values()) >= 3, counts
