"""Posing Rigify's meta-rig and the rig Rigify generates through the retarget presets,
with the model fitted to their bones: the hands' bone tails reach the paper's targets."""

from __future__ import annotations

import numpy as np
import pytest

# Measured (see addon/README.md); the bound has margin over the worst measured miss.
BOUND_MM = 10.0  # measured worst: 5.8 mm (meta-rig, set 3), from the curved Rigify spine

SESSION = """
import numpy as np
import session
bpy, addon = session.start_from_source()
from addon import retarget
human, target = session.add_human_and_metarig()
target.location = (1.5, 0.3, 0.0)   # anywhere: the targets follow its lumbosacral joint
if {generated}:
    bpy.ops.object.mode_set(mode='OBJECT')
    assert bpy.ops.pose.rigify_generate() == {{'FINISHED'}}
    target = bpy.context.view_layer.objects.active
bpy.context.view_layer.objects.active = human
preset_name = {preset!r}
assert bpy.ops.reachpose.fit_to_rig(rig=target.name, preset=preset_name) == {{'FINISHED'}}
assert retarget.FITTED_PROPERTY in target
preset = retarget.load_preset(preset_name)
fitted = retarget.fitted_model(target, preset, session.model_of(human))
result = {{"misses": {{}}, "fitted": fitted.name}}
for number, frame in ((1, 1), (2, 5), (3, 9)):
    bpy.context.scene.frame_set(frame)
    for effector, p_cm in session.PAPER_SETS[number].items():
        session.target(human, effector).location = retarget.target_model_to_world(target, preset, np.array(p_cm) / 100.0)
    before = session.pose_snapshot(human)
    assert bpy.ops.reachpose.solve(target_rig=target.name, preset=preset_name) == {{'FINISHED'}}
    assert session.pose_snapshot(human) == before   # the human rig is not touched
    session.update()
    tails = retarget.effector_points(target, preset)
    result["misses"][number] = {{e: float(1000 * np.linalg.norm(tails[e] - np.array(session.target(human, e).matrix_world.translation))) for e in tails}}
    result.setdefault("status", {{}})[number] = human.reachpose.status
keys = session.keys(target)
for bone in preset.posed_bones():
    assert any(f'pose.bones["{{bone}}"]' in path and set(k) >= {{1.0, 5.0, 9.0}} for path, k in keys.items()), bone
import render_helpers
if {generated}:
    # With the arms switched to FK, Rigify's deform hands follow the posed controls.
    bpy.context.scene.frame_set(9)
    render_helpers.switch_to_fk(target)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = target.evaluated_get(depsgraph)
    result["deform_misses"] = {{
        e: float(1000 * np.linalg.norm(np.array(evaluated.matrix_world @ evaluated.pose.bones[bone].tail)
                                       - np.array(session.target(human, e).matrix_world.translation)))
        for e, bone in (("right_hand", "DEF-hand.R"), ("left_hand", "DEF-hand.L"))
    }}
if {render!r}:
    bpy.context.scene.frame_set(9)
    render_helpers.render_rig(target, human, {render!r})
session.emit(result)
"""


def _run(run_blender, preset, generated, render=""):
    result, output = run_blender(SESSION.format(preset=preset, generated=generated, render=render), timeout=240)
    print(preset, result)
    return result


@pytest.mark.parametrize("preset,generated", [("rigify_metarig", False), ("rigify_fk", True)])
def test_rigify_reaches_the_paper_sets(run_blender, out_dir, preset, generated):
    render = str(out_dir / ("rigify_set3.png" if generated else "metarig_set3.png"))
    result = _run(run_blender, preset, generated, render)
    for number, misses in result["misses"].items():
        assert result["status"][number] == "converged", result
        assert max(misses.values()) < BOUND_MM, (number, misses)
    if generated:
        # Set 3's posture, on the deform bones the mesh follows.
        assert max(result["deform_misses"].values()) < BOUND_MM, result["deform_misses"]


MISSING_BONE_SESSION = """
import session
bpy, addon = session.start_from_source()
human, target = session.add_human_and_metarig()
bpy.ops.object.mode_set(mode='EDIT')
target.data.edit_bones["forearm.R"].name = "lower_arm.R"
bpy.ops.object.mode_set(mode='OBJECT')
bpy.context.view_layer.objects.active = human
result = {}
for call in ("fit", "solve"):
    before = [tuple(b.matrix_basis.col[3]) + tuple(b.rotation_quaternion) for b in target.pose.bones]
    try:
        if call == "fit":
            bpy.ops.reachpose.fit_to_rig(rig=target.name, preset="rigify_metarig")
        else:
            bpy.ops.reachpose.solve(target_rig=target.name, preset="rigify_metarig")
        result[call] = "no error"
    except RuntimeError as error:
        result[call] = str(error)
    after = [tuple(b.matrix_basis.col[3]) + tuple(b.rotation_quaternion) for b in target.pose.bones]
    result[call + "_unchanged"] = before == after
result["action"] = target.animation_data is not None and target.animation_data.action is not None
result["fitted"] = "reachpose_fitted_model" in target
session.emit(result)
"""


def test_solve_after_a_far_move_of_another_rig_keeps_the_better_of_warm_and_cold(run_blender):
    """Solve through a preset reconsiders a far move as on the human's own rig: the rig
    posed keeps the cold answer when the warm start from its last posture ends higher (a
    pair of targets where it does, found among reachable ones of a fixed seed)."""
    run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        human, target = session.add_human_and_metarig()
        bpy.context.view_layer.objects.active = human
        assert bpy.ops.reachpose.fit_to_rig(rig=target.name, preset="rigify_metarig") == {'FINISHED'}
        preset = retarget.load_preset("rigify_metarig")
        fitted = retarget.fitted_model(target, preset, session.model_of(human))
        rng, limits = np.random.default_rng(5), fitted.dof_limits
        for _ in range(200):
            first, second = (fitted.forward(rng.uniform(limits[:, 0], limits[:, 1])) for _ in range(2))
            warm = fitted.solve(targets=second, initial=fitted.solve(targets=first).q)
            cold = fitted.solve(targets=second)
            if warm.status == cold.status == "converged" and warm.objective > 1.2 * cold.objective:
                break
        else:
            raise AssertionError("no pair of targets where the warm start ends higher")

        def solve_for(targets):
            for effector in ("right_hand", "left_hand"):
                session.target(human, effector).location = retarget.target_model_to_world(target, preset, targets[effector])
            session.update()
            assert bpy.ops.reachpose.solve(target_rig=target.name, preset="rigify_metarig") == {'FINISHED'}
            return np.array(target[retarget.TARGET_Q_PROPERTY])

        stored = solve_for(first)  # from neutral: the cold answer
        assert fitted.solve(targets=second, initial=stored).objective > 1.2 * cold.objective
        # The empties hold the targets in single precision: the cold answer to 1e-6 rad.
        assert np.abs(solve_for(second) - cold.q).max() < 1e-6
        """,
        timeout=240,
    )


def test_a_preset_bone_the_rig_lacks_is_an_error_naming_it(run_blender):
    result, _ = run_blender(MISSING_BONE_SESSION, timeout=240)
    for call in ("fit", "solve"):
        assert "forearm.R" in result[call], result
        assert result[call + "_unchanged"], result
    assert not result["action"], "nothing keyed on failure"
    assert not result["fitted"], "no fitted model stored on failure"


POSED_PARENT_SESSION = """
import numpy as np
import session
bpy, addon = session.start_from_source()
from addon import retarget
human, target = session.add_human_and_metarig()
target.location = (1.5, 0.3, 0.0)
preset_name, carrier = "rigify_metarig", "spine"
if {generated}:
    bpy.ops.object.mode_set(mode='OBJECT')
    assert bpy.ops.pose.rigify_generate() == {{'FINISHED'}}
    target = bpy.context.view_layer.objects.active
    preset_name, carrier = "rigify_fk", "torso"
bpy.context.view_layer.objects.active = human
preset = retarget.load_preset(preset_name)
# The animator moves and turns the pelvis (meta-rig) / torso (generated rig) first.
pose_bone = target.pose.bones[carrier]
pose_bone.location = (0.0, 0.1, -0.1)
pose_bone.rotation_mode = 'XYZ'
pose_bone.rotation_euler = (0.3, 0.2, 0.4)
bpy.context.view_layer.update()
assert bpy.ops.reachpose.fit_to_rig(rig=target.name, preset=preset_name) == {{'FINISHED'}}
result = {{}}
for number in (1, 3):
    for effector, p_cm in session.PAPER_SETS[number].items():
        session.target(human, effector).location = retarget.target_model_to_world(target, preset, np.array(p_cm) / 100.0)
    assert bpy.ops.reachpose.solve(target_rig=target.name, preset=preset_name) == {{'FINISHED'}}
    session.update()
    tails = retarget.effector_points(target, preset)
    misses = {{e: float(np.linalg.norm(tails[e] - np.array(session.target(human, e).matrix_world.translation))) for e in tails}}
    reported = dict(human["reachpose_errors"])
    result[number] = {{"misses_mm": {{e: 1000 * m for e, m in misses.items()}},
                       "reported_error": max(abs(reported[e] - misses[e]) for e in misses)}}
# The human rig itself may be disabled in viewports while it poses another rig: its own
# matrix plays no part (its empties and the rig posed do).
human.hide_viewport = True
assert bpy.ops.reachpose.solve(target_rig=target.name, preset=preset_name) == {{'FINISHED'}}
assert bpy.ops.reachpose.bake(frame_start=1, frame_end=2, target_rig=target.name, preset=preset_name) == {{'FINISHED'}}
session.emit(result)
"""


@pytest.mark.parametrize("generated", [False, True])
def test_a_posed_pelvis_or_torso_carries_the_retarget_frame(run_blender, generated):
    """The pelvis above the mapped spine (the meta-rig's 'spine', the generated rig's
    'torso') moved and turned: the mapped chain hangs from it, so the targets are read in
    the frame it carries (the hands missed by 0.1-0.46 m, reported as 0.0 mm). The misses
    reported are the rig's own hand tails' (they were the fitted model's)."""
    result, _ = run_blender(POSED_PARENT_SESSION.format(generated=generated), timeout=240)
    print(result)
    for number, entry in result.items():
        assert max(entry["misses_mm"].values()) < BOUND_MM, (number, entry)
        assert entry["reported_error"] < 1e-6, (number, entry)


def test_a_rest_pose_other_than_the_presets_is_fitted_and_a_constraint_warns(run_blender):
    """A meta-rig whose right arm rests 29 degrees lower (an A-pose arm): the preset's
    offsets, fixed angles for Rigify's own rest pose, left that hand 0.2-0.4 m off its
    empty; the fit now finds the offsets for the rig's rest pose. A constraint that pulls
    the forearm elsewhere still lands the hand off: the solve reports that miss in a
    WARNING, not a converged 0.0 mm."""
    result, output = run_blender(
        """
        import numpy as np
        from mathutils import Matrix
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        human, target = session.add_human_and_metarig()
        bpy.ops.object.mode_set(mode='EDIT')
        bones = target.data.edit_bones
        pivot = bones["upper_arm.R"].head.copy()
        turn = Matrix.Rotation(-0.5, 4, 'Y')
        for name in ("upper_arm.R", "forearm.R", "hand.R"):
            bone = bones[name]
            bone.head, bone.tail = pivot + turn @ (bone.head - pivot), pivot + turn @ (bone.tail - pivot)
        bpy.ops.object.mode_set(mode='OBJECT')
        bpy.context.view_layer.objects.active = human
        preset = retarget.load_preset("rigify_metarig")
        assert bpy.ops.reachpose.fit_to_rig(rig=target.name, preset="rigify_metarig") == {'FINISHED'}

        def pose(number):
            return session.pose_other_rig_for_paper_set(human, target, "rigify_metarig", number)

        fitted = {number: pose(number) for number in (1, 2, 3)}
        pull = bpy.data.objects.new("pull", None)
        bpy.context.scene.collection.objects.link(pull)
        pull.location = (-2.0, 0.0, 0.0)
        constraint = target.pose.bones["forearm.R"].constraints.new('DAMPED_TRACK')
        constraint.target = pull
        misses = pose(1)
        session.emit({"fitted": fitted, "misses": misses, "reported": dict(human["reachpose_errors"]), "status": human.reachpose.status})
        """,
        timeout=240,
    )
    for number, misses in result["fitted"].items():
        assert max(misses.values()) < BOUND_MM / 1000, (number, misses)
    assert result["misses"]["right_hand"] > 0.1, result
    for effector, miss in result["misses"].items():
        assert abs(result["reported"][effector] - miss) < 1e-6, result
    warning = [line for line in output.splitlines() if line.startswith("Warning:")][-1]
    assert f"right_hand {1000 * result['misses']['right_hand']:.1f} mm" in warning, warning
    assert "differ from what the preset maps" in warning, warning


def test_live_mode_poses_the_other_rig(run_blender):
    # With "Pose another rig" set, live mode poses that rig as Solve and Bake do (it
    # posed the human rig instead), and keys nothing.
    result, _ = run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        human, target = session.add_human_and_metarig()
        target.location = (1.5, 0.3, 0.0)
        bpy.context.view_layer.objects.active = human
        human.reachpose.retarget_rig = target
        human.reachpose.retarget_preset = "rigify_metarig"
        preset = retarget.load_preset("rigify_metarig")
        human_before = session.pose_snapshot(human)
        target_before = session.pose_snapshot(target)
        human.reachpose.live = True
        session.update()  # fits the model to the meta-rig on the first solve
        for effector, p_cm in session.PAPER_SETS[1].items():
            session.target(human, effector).location = retarget.target_model_to_world(
                target, preset, np.array(p_cm) / 100.0)
        session.update()
        session.update()
        tails = retarget.effector_points(target, preset)
        misses = {e: float(1000 * np.linalg.norm(tails[e] - np.array(session.target(human, e).matrix_world.translation)))
                  for e in tails}
        session.emit({"misses": misses, "status": human.reachpose.status,
                      "human_posed": session.pose_snapshot(human) != human_before,
                      "target_posed": session.pose_snapshot(target) != target_before,
                      "keys": len(session.keys(target)) + len(session.keys(human))})
        """,
        timeout=240,
    )
    assert result["status"] == "converged", result
    assert result["target_posed"] and not result["human_posed"], result
    assert max(result["misses"].values()) < BOUND_MM, result
    assert result["keys"] == 0, result


def test_the_wrong_preset_for_a_rig_names_the_one_that_fits(run_blender):
    """'Pose another rig' set to a meta-rig leaves the preset at its first item, the
    generated rig's: the ERROR names the missing bone and the shipped preset whose bones
    the rig has."""
    result, _ = run_blender(
        """
        import session
        bpy, addon = session.start_from_source()
        human, metarig = session.add_human_and_metarig()
        bpy.context.view_layer.objects.active = human
        human.reachpose.retarget_rig = metarig
        human.reachpose.retarget_preset = "rigify_fk"
        try:
            bpy.ops.reachpose.solve()
        except RuntimeError as err:
            session.emit({"error": str(err), "keyed": metarig.animation_data is not None})
        else:
            raise AssertionError("the generated rig's preset posed the meta-rig")
        """
    )
    assert "spine_fk" in result["error"] and "preset rigify_metarig names this rig's bones" in result["error"], result
    assert not result["keyed"]


def test_posing_keeps_each_bones_rotation_mode_and_its_keys(run_blender):
    """An animator's meta-rig arm in Euler, keyed on frames 1 and 20: a solve on frame 10
    switched those bones to the preset's quaternions, so their Euler keys stopped acting
    and frame 20's hand moved 0.65 m. Now the bones stay Euler, keyed in Euler on frame 10,
    and on frame 20 they turn as the animator keyed them."""
    run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        human, target = session.add_human_and_metarig()
        bpy.ops.object.mode_set(mode='POSE')
        euler = ("upper_arm.R", "forearm.R", "hand.R")
        for frame, angles in ((1, (0.3, 0.1, 0.2)), (20, (-0.4, 0.2, 0.5))):
            bpy.context.scene.frame_set(frame)
            for name in euler:
                pose_bone = target.pose.bones[name]
                pose_bone.rotation_mode = 'XYZ'
                pose_bone.rotation_euler = angles
                pose_bone.keyframe_insert("rotation_euler", frame=frame)
        bpy.ops.object.mode_set(mode='OBJECT')
        bpy.context.scene.frame_set(20)
        keyed = {name: np.array(target.pose.bones[name].matrix_basis) for name in euler}
        bpy.context.view_layer.objects.active = human
        bpy.context.scene.frame_set(10)
        preset = retarget.load_preset("rigify_metarig")
        for effector, p_cm in session.PAPER_SETS[1].items():
            session.target(human, effector).location = retarget.target_model_to_world(target, preset, np.array(p_cm) / 100.0)
        assert bpy.ops.reachpose.solve(target_rig=target.name, preset="rigify_metarig") == {'FINISHED'}
        assert all(target.pose.bones[name].rotation_mode == 'XYZ' for name in euler)
        session.update()
        tails = retarget.effector_points(target, preset)
        miss = np.linalg.norm(tails["right_hand"] - np.array(session.target(human, "right_hand").matrix_world.translation))
        assert miss < 1e-2, miss
        keys = session.keys(target)
        for name in euler:
            assert set(keys[f'pose.bones["{name}"].rotation_euler[0]']) == {1.0, 10.0, 20.0}, name
            assert not any(path.startswith(f'pose.bones["{name}"].rotation_quaternion') for path in keys), name
        bpy.context.scene.frame_set(20)
        for name in euler:
            assert np.abs(np.array(target.pose.bones[name].matrix_basis) - keyed[name]).max() < 1e-5, name
        """,
        timeout=240,
    )


def test_a_fit_is_remade_for_another_model_or_edited_bones(run_blender):
    """The fit stored on a rig is of one model to its bones as they were: a second human
    whose right elbow bends at most 0.1 rad posed the same rig with the first human's fit
    (the elbow bent 0.18 rad, 'converged'), and a forearm lengthened in edit mode kept the
    old fit (the hand 5 cm off). Each now fits again."""
    run_blender(
        """
        import json
        import numpy as np
        import reachpose
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        bpy.ops.preferences.addon_enable(module='rigify')
        bpy.ops.object.armature_human_metarig_add()
        target = bpy.context.view_layer.objects.active
        preset = retarget.load_preset("rigify_metarig")
        doc = json.loads(reachpose.Model.default().to_json())
        doc["name"] = "stiff_elbow"
        next(d for d in doc["dofs"] if d["name"] == "right_elbow_flexion")["upper"] = 0.1
        with open("stiff.json", "w") as f:
            json.dump(doc, f)
        first = session.add_human()
        assert bpy.ops.reachpose.add_human(model='FILE', filepath="stiff.json") == {'FINISHED'}
        second = bpy.context.view_layer.objects.active
        elbow = reachpose.Model.default().dof_names.index("right_elbow_flexion")

        def pose(human, number):
            return session.pose_other_rig_for_paper_set(human, target, "rigify_metarig", number)

        pose(first, 1)
        assert target[retarget.TARGET_Q_PROPERTY][elbow] > 0.15, target[retarget.TARGET_Q_PROPERTY][elbow]
        pose(second, 1)
        assert target[retarget.TARGET_Q_PROPERTY][elbow] <= 0.1 + 1e-9, target[retarget.TARGET_Q_PROPERTY][elbow]
        assert json.loads(target[retarget.FITTED_PROPERTY])["name"].startswith("stiff_elbow"), target[retarget.FITTED_PROPERTY][:80]
        bpy.context.view_layer.objects.active = target
        bpy.ops.object.mode_set(mode='EDIT')
        bones = target.data.edit_bones
        stretch = (bones["forearm.R"].tail - bones["forearm.R"].head).normalized() * 0.05
        for name in ("forearm.R", "hand.R"):
            if name == "hand.R":
                bones[name].head += stretch
            bones[name].tail += stretch
        bpy.ops.object.mode_set(mode='OBJECT')
        misses = pose(first, 2)
        assert max(misses.values()) < 1e-2, misses
        """,
        timeout=240,
    )


MIXAMO_SESSION = """
import numpy as np
import session
bpy, addon = session.start_from_source()
from addon import retarget
import mixamo_like
human = session.add_human()
target = mixamo_like.add(bpy.context, y_up={y_up}, arm_scale={arm_scale}, spine_scale={spine_scale}, roll={roll}, arm_drop={arm_drop})
if {via_fbx}:
    # Written to FBX and read back by Blender's importer, whose bones point and roll as it
    # makes them.
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj == target)
    assert bpy.ops.export_scene.fbx(filepath="figure.fbx", use_selection=True, add_leaf_bones=False, bake_anim=False) == {{'FINISHED'}}
    bpy.data.objects.remove(target)
    assert bpy.ops.import_scene.fbx(filepath="figure.fbx") == {{'FINISHED'}}
    target = next(o for o in bpy.context.selected_objects if o.type == 'ARMATURE')
target.location = (1.2, 0.4, 0.0)
target.rotation_euler.z = 0.5   # turned about the world's vertical, on top of the FBX turn
bpy.context.view_layer.update()
bpy.context.view_layer.objects.active = human
preset = retarget.load_preset("mixamo")
# The bones the preset does not map (hips, legs, neck, head) keep their own pose.
unmapped = {{b.name: np.array(b.matrix_basis) for b in target.pose.bones if b.name not in preset.posed_bones()}}
result = {{"misses": {{}}, "status": {{}}, "axes": None}}
for number, frame in ((1, 1), (2, 5), (3, 9)):
    bpy.context.scene.frame_set(frame)
    for effector, p_cm in session.PAPER_SETS[number].items():
        # Fitted on the first solve; the targets sit where the paper puts them for this body.
        if result["axes"] is None:
            assert bpy.ops.reachpose.fit_to_rig(rig=target.name, preset="mixamo") == {{'FINISHED'}}
            result["axes"] = retarget.stored_frame(target).axes.tolist()
        world = retarget.target_model_to_world(target, preset, np.array(p_cm) / 100.0)
        if number == 1:  # metres from the lumbosacral joint (Spine's head), not armature units
            spine = np.array(target.matrix_world @ target.data.bones["mixamorig:Spine"].head_local)
            assert abs(np.linalg.norm(world - spine) - np.linalg.norm(p_cm) / 100.0) < 1e-6
        session.target(human, effector).location = world
    assert bpy.ops.reachpose.solve(target_rig=target.name, preset="mixamo") == {{'FINISHED'}}
    session.update()
    tails = retarget.effector_points(target, preset)
    result["misses"][number] = {{e: float(1000 * np.linalg.norm(tails[e] - np.array(session.target(human, e).matrix_world.translation))) for e in tails}}
    result["status"][number] = human.reachpose.status
for name, matrix in unmapped.items():
    assert np.abs(np.array(target.pose.bones[name].matrix_basis) - matrix).max() < 1e-9, name
keyed = {{path.split('"')[1] for path in session.keys(target)}}
assert keyed == set(preset.posed_bones()), keyed
if {render!r}:
    import math
    from mathutils import Matrix, Vector
    import render_helpers
    bpy.context.scene.frame_set(9)
    # The camera in the figure's own upright frame: its left is the body axes' X in world.
    left = target.matrix_world.to_3x3() @ Vector(retarget.stored_frame(target).axes[0])
    upright = Matrix.Translation(target.matrix_world.translation) @ Matrix.Rotation(math.atan2(left.y, left.x), 4, 'Z')
    render_helpers.render_rig(target, human, {render!r}, frame=upright)
session.emit(result)
"""


@pytest.mark.parametrize(
    "y_up,arm_scale,spine_scale,roll,via_fbx,arm_drop",
    [
        (True, 0.95, 1.05, 0.7, False, 0.0),
        (False, 1.1, 1.0, -1.2, False, 0.0),
        (False, 1.05, 1.0, 0.3, True, 0.0),
        (True, 1.0, 1.0, 0.0, False, 1.2),
        (True, 1.0, 0.95, 0.4, False, 45.0),
    ],
    ids=["as-fbx-imports-mixamo", "z-up-metres", "through-blenders-fbx-importer", "arms-1.2-degrees-down", "a-pose"],
)
def test_a_mixamo_rig_reaches_the_paper_sets(run_blender, out_dir, y_up, arm_scale, spine_scale, roll, via_fbx, arm_drop):
    """The mixamo preset (authored on tests/blender/mixamo_like.py's default figure) on
    Mixamo-style figures of other proportions, bone rolls and rest poses: as Blender's FBX
    importer brings one from Mixamo in (a Y-up armature in centimetres, the object turned
    and scaled 0.01), built Z-up in metres, written to FBX and read back by the importer,
    and with the arms resting 1.2 and 45 degrees (an A-pose) below the T-pose. The first's
    axes used to be read as Z-up (a folded spine, the hands 0.12 m off); the preset's fixed
    offsets left the hands 1 cm off for the arms 1.2 degrees down and 0.2 m for an A-pose,
    where the fit now finds the offsets for the rig's own rest pose."""
    render = str(out_dir / ("mixamo_apose_set3.png" if arm_drop > 10 else "mixamo_set3.png")) if y_up and arm_drop in (0.0, 45.0) else ""
    result, _ = run_blender(
        MIXAMO_SESSION.format(y_up=y_up, arm_scale=arm_scale, spine_scale=spine_scale, roll=roll, via_fbx=via_fbx, arm_drop=arm_drop, render=render),
        timeout=240,
    )
    print(result)
    expected_axes = [[1, 0, 0], [0, 0, -1], [0, 1, 0]] if y_up else [[1, 0, 0], [0, 1, 0], [0, 0, 1]]  # the importer makes it Z-up
    assert np.allclose(result["axes"], expected_axes), result["axes"]
    for number, misses in result["misses"].items():
        assert result["status"][number] == "converged", result
        assert max(misses.values()) < BOUND_MM, (number, misses)


def test_a_rig_standing_off_its_armature_axes_is_an_error(run_blender):
    """The preset's axes are the body's, found among the armature's: a figure leaning 45
    degrees in its own armature space has none to find, and fitting says so."""
    _, output = run_blender(
        """
        import pytest
        from mathutils import Matrix
        import session
        bpy, addon = session.start_from_source()
        import mixamo_like
        human = session.add_human()
        target = mixamo_like.add(bpy.context, y_up=False)
        bpy.context.view_layer.objects.active = target
        bpy.ops.object.mode_set(mode='EDIT')
        lean = Matrix.Rotation(0.8, 4, 'Y')
        for bone in target.data.edit_bones:
            bone.head, bone.tail = lean @ bone.head, lean @ bone.tail
        bpy.ops.object.mode_set(mode='OBJECT')
        bpy.context.view_layer.objects.active = human
        with pytest.raises(RuntimeError, match="degrees off every axis"):
            bpy.ops.reachpose.fit_to_rig(rig=target.name, preset="mixamo")
        assert "reachpose_fitted_model" not in target
        """
    )
    assert "Error: target rig 'mixamo'" in output, output[-2000:]


def test_a_rig_scaled_up_is_held_to_its_own_size(run_blender):
    """The meta-rig scaled 2 (after its fit): its spine's 5.8 mm at life size (set 3) is
    11.6 mm, which was warned of as bones that differ from the preset. The bound scales
    with the body, and the fit is made again at the new size."""
    _, output = run_blender(
        """
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        human, target = session.add_human_and_metarig()
        bpy.context.view_layer.objects.active = human
        preset = retarget.load_preset("rigify_metarig")
        assert bpy.ops.reachpose.fit_to_rig(rig=target.name, preset="rigify_metarig") == {'FINISHED'}
        # Scaled after its fit: the solve fits again, at the new size.
        target.scale = (2.0, 2.0, 2.0)
        bpy.context.view_layer.update()
        from mathutils import Vector
        origin = target.data.bones["spine.001"].head_local
        for effector, (x, y, z) in session.PAPER_SETS[3].items():
            # The paper's targets on the meta-rig's body, scaled with it (its matrix_world).
            session.target(human, effector).location = target.matrix_world @ (origin + Vector((x, -z, y)) / 100.0)
        assert bpy.ops.reachpose.solve(target_rig=target.name, preset="rigify_metarig") == {'FINISHED'}
        assert human.reachpose.status == "converged", human.reachpose.status
        assert abs(target[retarget.METRES_PER_UNIT_PROPERTY] - 2.0) < 1e-6
        miss = max(dict(human["reachpose_errors"]).values())
        assert 0.008 < miss < 0.02, miss
        """,
        timeout=240,
    )
    assert "Warning:" not in output, output[-2000:]


def test_a_one_hand_model_poses_a_mixamo_rig(run_blender):
    """m50 with its right hand only, on a Mixamo rig as the FBX importer brings it in: the
    body axes come from the spine and the one arm (fitting raised a KeyError)."""
    result, _ = run_blender(
        """
        import json
        import numpy as np
        import reachpose
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        import mixamo_like
        doc = json.loads(reachpose.Model.default().to_json())
        doc["end_effectors"] = [e for e in doc["end_effectors"] if e["name"] == "right_hand"]
        with open("right.json", "w") as f:
            json.dump(doc, f)
        assert bpy.ops.reachpose.add_human(model='FILE', filepath="right.json") == {'FINISHED'}
        human = bpy.context.view_layer.objects.active
        target = mixamo_like.add(bpy.context)
        bpy.context.view_layer.objects.active = human
        assert bpy.ops.reachpose.fit_to_rig(rig=target.name, preset="mixamo") == {'FINISHED'}
        preset = retarget.load_preset("mixamo")
        session.target(human, "right_hand").location = retarget.target_model_to_world(
            target, preset, np.array(session.PAPER_SETS[1]["right_hand"]) / 100.0)
        assert bpy.ops.reachpose.solve(target_rig=target.name, preset="mixamo") == {'FINISHED'}
        session.emit({"axes": retarget.stored_frame(target).axes.tolist(), "status": human.reachpose.status,
                      "miss": dict(human["reachpose_errors"])["right_hand"]})
        """,
        timeout=240,
    )
    assert np.allclose(result["axes"], [[1, 0, 0], [0, 0, -1], [0, 1, 0]]), result
    assert result["status"] == "converged" and result["miss"] < BOUND_MM / 1000, result


def test_fitting_a_rig_blender_does_not_evaluate_is_an_error(run_blender):
    """Fit to Rig measured a rig hidden in viewports (or in Edit Mode) on its stale pose:
    a fit 0.62 m off, stored and then reused by Solve (its digest does not see it). It is
    refused as Solve refuses such a rig, with nothing stored."""
    run_blender(
        """
        import json
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        import mixamo_like
        human = session.add_human()
        target = mixamo_like.add(bpy.context, "mixamo")
        session.update()

        def fit():
            bpy.context.view_layer.objects.active = human
            try:
                return bpy.ops.reachpose.fit_to_rig(rig=target.name, preset="mixamo")
            except RuntimeError as err:
                return str(err)

        target.hide_viewport = True
        message = fit()
        assert "rig to fit 'mixamo' is not evaluated in view layer" in message, message
        assert retarget.FITTED_PROPERTY not in target
        target.hide_viewport = False
        assert fit() == {'FINISHED'}
        good = target[retarget.FITTED_PROPERTY]
        bpy.context.view_layer.objects.active = target
        bpy.ops.object.mode_set(mode='EDIT')
        message = fit()
        assert "rig to fit 'mixamo' is in Edit Mode" in message, message
        assert target[retarget.FITTED_PROPERTY] == good
        """
    )


def test_every_preset_problem_is_an_error_naming_the_file(run_blender):
    """A preset file holding JSON that is no object raised AttributeError, one that could
    not be read raised OSError (caught by Fit to Rig only, a traceback from Solve and
    Bake), one that is not UTF-8 an error naming no file; and a '//' path, as Blender
    writes one relative to the .blend, was read from the root folder. Each problem is an
    ERROR naming the file, from fit, solve and bake; a '//' path is the .blend's."""
    run_blender(
        """
        import os
        import pathlib
        import shutil
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        import mixamo_like
        human = session.add_human()
        target = mixamo_like.add(bpy.context, "mixamo")
        session.update()
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath("scene.blend"))
        os.mkdir("mine")
        shutil.copy(retarget.PRESET_DIR / "mixamo.json", "mine/mixamo_copy.json")
        shutil.copy(retarget.PRESET_DIR / "mixamo.json", "unreadable.json")
        pathlib.Path("array.json").write_text("[1, 2]")
        pathlib.Path("latin1.json").write_bytes(b'{"format": "\\xe9"}')
        # Running as root, no file mode makes a file unreadable: its read fails here instead.
        read_text = pathlib.Path.read_text
        def failing_read_text(self, *args, **kwargs):
            if self.name == "unreadable.json":
                raise PermissionError(13, "Permission denied", str(self))
            return read_text(self, *args, **kwargs)
        pathlib.Path.read_text = failing_read_text

        def run(op, preset):
            bpy.context.view_layer.objects.active = human
            try:
                if op == "fit":
                    return bpy.ops.reachpose.fit_to_rig(rig=target.name, preset=preset)
                if op == "solve":
                    return bpy.ops.reachpose.solve(target_rig=target.name, preset=preset)
                return bpy.ops.reachpose.bake(frame_start=1, frame_end=2, target_rig=target.name, preset=preset)
            except RuntimeError as err:
                return str(err)

        for name, says in (("array.json", "not a JSON object (the file holds an array)"),
                           ("latin1.json", "not UTF-8 text"),
                           ("unreadable.json", "cannot be read: Permission denied")):
            for op in ("fit", "solve", "bake"):
                message = run(op, os.path.abspath(name))
                assert f"preset {os.path.abspath(name)}: {says}" in message, (op, message)
                assert "Traceback" not in message, message
        assert retarget.FITTED_PROPERTY not in target
        for op in ("fit", "solve", "bake"):
            assert run(op, "//mine/mixamo_copy.json") == {'FINISHED'}, op
        """
    )


def test_the_shipped_presets_are_what_their_authoring_script_writes(run_blender, tmp_path):
    """One source for the presets' numbers: tests/blender/make_retarget_presets.py, run
    again, writes the files shipped in addon/presets byte for byte."""
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    run_blender(
        f"""
        import sys
        from pathlib import Path
        import make_retarget_presets
        make_retarget_presets.main(Path({str(tmp_path / "written")!r}))
        """,
        timeout=240,
    )
    shipped = sorted((repo / "addon" / "presets").glob("*.json"))
    assert shipped, "no presets shipped"
    for path in shipped:
        assert (tmp_path / "written" / path.name).read_text() == path.read_text(), path.name


def test_a_fit_to_the_rig_a_preset_was_authored_on_keeps_its_offsets(run_blender):
    """Fitting starts from the preset's angles and keeps the nearest ones that hang the arm
    down: on the very rig the preset was authored on, those are its own (to its 4 decimals
    of a degree). A finite-difference Jacobian had sent each upper arm's fit to a grid of
    343 starts (about 6 s an arm), which turned it by up to 1 degree."""
    result, _ = run_blender(
        """
        import numpy as np
        import reachpose
        import session
        bpy, addon = session.start_from_source()
        from addon import retarget
        import mixamo_like
        model = reachpose.Model.default()
        bpy.ops.preferences.addon_enable(module='rigify')
        bpy.ops.object.armature_human_metarig_add()
        rigs = {"rigify_metarig": bpy.context.view_layer.objects.active, "mixamo": mixamo_like.add(bpy.context)}
        turned = {}
        for name, rig in rigs.items():
            preset = retarget.load_preset(name)
            offsets = retarget.body_frame(rig, preset, model).offsets
            assert offsets, name
            turned[name] = {dof: abs(angle - next(m.offset for m in preset.dofs if m.dof == dof))
                            for dof, angle in offsets.items()}
        session.emit(turned)
        """,
        timeout=240,
    )
    for name, turned in result.items():
        assert max(turned.values()) < np.radians(1e-4), (name, turned)


def test_a_library_override_of_a_posed_rig_keeps_its_posture_when_saved_and_reopened(run_blender):
    """The rig a human poses through a preset stores its posture (reachpose_q) unflagged
    for overrides: a reopened override of it had the library's posture back, and its locked
    joints were then held at the library's angles."""
    result, _ = run_blender(
        """
        import os
        import numpy as np
        import session
        bpy, addon = session.start_from_source()
        session.new_active_collection("People")
        human, meta = session.add_human_and_metarig()
        meta.name = "Meta"
        human.reachpose.retarget_rig = meta
        human.reachpose.retarget_preset = "rigify_metarig"
        bpy.context.view_layer.objects.active = human
        assert bpy.ops.reachpose.solve(key=False) == {'FINISHED'}
        in_library = list(meta["reachpose_q"])
        people = session.link_from_a_saved_library("People")
        instance = bpy.data.objects.new("People.0", None)
        instance.instance_type, instance.instance_collection = 'COLLECTION', people
        bpy.context.scene.collection.objects.link(instance)
        instance.select_set(True)
        bpy.context.view_layer.objects.active = instance
        assert bpy.ops.object.make_override_library() == {'FINISHED'}
        human, meta = bpy.data.objects["Human", None], bpy.data.objects["Meta", None]
        human.reachpose.target_right.location.z += 0.15
        bpy.context.view_layer.update()
        bpy.context.view_layer.objects.active = human
        assert bpy.ops.reachpose.solve(key=False) == {'FINISHED'}
        solved = list(meta["reachpose_q"])
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath("override.blend"))
        bpy.ops.wm.open_mainfile(filepath=os.path.abspath("override.blend"))
        session.emit({"library": in_library, "solved": solved,
                      "reopened": list(bpy.data.objects["Meta", None]["reachpose_q"])})
        """,
        timeout=240,
    )
    assert not np.allclose(result["solved"], result["library"], atol=1e-3), "the override's solve changed nothing"
    # Single precision: Blender saves an override's ID property as float.
    assert np.allclose(result["reopened"], result["solved"], atol=1e-6), result
