"""Authors addon/presets/rigify_metarig.json and rigify_fk.json from Rigify's own rigs, and
mixamo.json from a Mixamo-style armature as Blender's FBX importer brings one in
(tests/blender/mixamo_like.py: no Mixamo file ships here).

    .venv/bin/python tests/blender/make_retarget_presets.py [FOLDER]

(FOLDER: where to write them instead; the tests compare such a copy with the shipped ones.)

Which bone each DOF drives is written here by hand; everything else is derived: the axis
and sign from the model's joint axis at the neutral posture (body space: X left, Y back,
Z up, which retarget.body_axes finds in the rig's armature space), and the offsets (the model's neutral posture on the
rig: arms hanging straight down, elbow and wrist straight, the elbow bending in the
sagittal plane) from the rig's rest pose by addon.retarget.solve_offsets.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]

SPINE = {
    "rigify_metarig": {"spine_1": "spine.001", "spine_2": "spine.002", "spine_3": "spine.003", "spine_4": "spine.003"},
    "rigify_fk": {"spine_1": "spine_fk.002", "spine_2": "spine_fk.002", "spine_3": "spine_fk.003", "spine_4": "spine_fk.003"},
    "mixamo": {"spine_1": "mixamorig:Spine", "spine_2": "mixamorig:Spine1", "spine_3": "mixamorig:Spine2", "spine_4": "mixamorig:Spine2"},
}
ARM = {
    "rigify_metarig": {"clavicle": "shoulder", "shoulder": "upper_arm", "elbow": "forearm", "forearm": "forearm", "wrist": "hand"},
    "rigify_fk": {"clavicle": "shoulder", "shoulder": "upper_arm_fk", "elbow": "forearm_fk", "forearm": "forearm_fk", "wrist": "hand_fk"},
    "mixamo": {"clavicle": "Shoulder", "shoulder": "Arm", "elbow": "ForeArm", "forearm": "ForeArm", "wrist": "Hand"},
}
ORIGIN = {"rigify_metarig": "spine.001", "rigify_fk": "spine_fk.002", "mixamo": "mixamorig:Spine"}
DESCRIPTION = {
    "rigify_metarig": "Blender's Rigify human meta-rig (bpy.ops.object.armature_human_metarig_add()). "
    "The lumbosacral joint is the head of spine.001; spine_1 and spine_2 drive spine.001 and spine.002, "
    "spine_3 and spine_4 both drive spine.003.",
    "rigify_fk": "The rig Rigify generates from its human meta-rig: its FK controls (spine_fk.002/.003, "
    "shoulder, upper_arm_fk, forearm_fk, hand_fk; set the arms' IK_FK to 1 to see the deform bones follow). "
    "The lumbosacral joint is the torso pivot, the head of spine_fk.002; spine_1 and spine_2 drive "
    "spine_fk.002, spine_3 and spine_4 spine_fk.003 (below the pivot Rigify's FK bones move the hips).",
    "mixamo": "A character rigged by Mixamo's auto-rigger in its T-pose (mixamorig: bone names), as "
    "Blender's FBX importer brings it in or Z-up. The lumbosacral joint is the head of mixamorig:Spine; "
    "spine_1 drives Spine, spine_2 Spine1, spine_3 and spine_4 Spine2; the arms Shoulder, Arm, ForeArm "
    "and Hand, the hand being the Hand bone's tail.",
}


def arm_bone(preset: str, part: str, side: str) -> str:
    """The bone of an arm part ('shoulder', 'wrist', ...) on side 'right' or 'left'."""
    if preset == "mixamo":
        return f"mixamorig:{side.capitalize()}{ARM[preset][part]}"
    return f"{ARM[preset][part]}.{'R' if side == 'right' else 'L'}"


def bone_for(preset: str, dof: str) -> str:
    if dof.startswith("spine_"):
        return SPINE[preset]["_".join(dof.split("_")[:2])]
    side, part = dof.split("_")[0], dof.split("_")[1]
    return arm_bone(preset, part, side)


def joint_axes(model) -> dict[str, np.ndarray]:
    """Each dof's joint axis at the neutral posture, armature space (its joint frame's z)."""
    from addon import frames, skeleton

    joints = skeleton.joint_frames(model)
    return {
        model.dof_names[d]: frames.point_model_to_rig(joints[i, :3, 2])
        for i, d in enumerate(model.frame_dofs)
        if d is not None
    }


def make(preset: str, target, model) -> dict:
    from addon import retarget

    axes = joint_axes(model)
    entries = {}
    for dof in model.dof_names:
        a = axes[dof]
        k = int(np.argmax(np.abs(a)))
        assert abs(abs(a[k]) - 1.0) < 1e-6, (dof, a)  # the model's axes are the body's at neutral
        bone = bone_for(preset, dof)
        entries[dof] = {
            "bone": bone,
            "axis": "XYZ"[k],
            "sign": int(np.sign(a[k])),
            "offset": 0.0,
        }
    data = {
        "format": retarget.FORMAT,
        "model": "santos30",
        "description": DESCRIPTION[preset],
        "origin": {"bone": ORIGIN[preset], "at": "head"},
        "dofs": entries,
        "effectors": {
            "right_hand": {"bone": arm_bone(preset, "wrist", "right"), "tail": True},
            "left_hand": {"bone": arm_bone(preset, "wrist", "left"), "tail": True},
        },
    }
    parsed = retarget.parse_preset(data, preset)
    chain = retarget.bone_chain(parsed, model)
    rests = retarget.rest_rotations(target, chain, retarget.body_axes(target, parsed, model))
    # The offsets as a fit would find them on this rig, from a grid of starts.
    for dof, angle in retarget.neutral_offsets(parsed, model, rests, from_preset=False).items():
        entries[dof]["offset"] = round(float(np.degrees(angle)), 4) + 0.0  # no -0.0
    written = retarget.parse_preset(data, preset)

    def turn(bone):
        r = np.eye(3)
        for m in written.dofs:  # in the model's DOF order
            if m.bone == bone:
                r = r @ retarget.axis_rotation(m.axis, m.offset)
        return r

    def down_residual(bone):
        """Degrees from straight down of the bone at the model's neutral, offsets applied."""
        carried = np.eye(3)
        for a in chain[bone]:
            carried = turn(a) @ carried
        direction = (turn(bone) @ carried @ rests[bone])[:, 1]
        return float(np.degrees(np.arccos(np.clip(-direction[2], -1, 1))))

    residuals = {}
    for side in ("right", "left"):
        for part in ("shoulder", "elbow", "wrist"):
            bone = arm_bone(preset, part, side)
            residuals[bone] = down_residual(bone)
    print(preset, "neutral direction residuals (deg):", {b: round(v, 3) for b, v in residuals.items()})
    return data


def main(folder: Path = REPO / "addon" / "presets") -> None:
    import bpy

    sys.path.insert(0, str(REPO))
    import reachpose

    model = reachpose.Model.builtin("m50")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_enable(module="rigify")
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.view_layer.objects.active
    out = {"rigify_metarig": make("rigify_metarig", meta, model)}
    bpy.ops.pose.rigify_generate()
    out["rigify_fk"] = make("rigify_fk", bpy.context.view_layer.objects.active, model)
    sys.path.insert(0, str(REPO / "tests" / "blender"))
    import mixamo_like

    out["mixamo"] = make("mixamo", mixamo_like.add(bpy.context), model)
    for name, data in out.items():
        path = folder / f"{name}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1) + "\n")
        print("wrote", path)


if __name__ == "__main__":
    main(*(Path(arg) for arg in sys.argv[1:2]))
