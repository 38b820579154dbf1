"""A pose bone's rotation written and keyed in the bone's own rotation mode, so posing
keeps what the animator chose (their Euler keys go on working)."""

from __future__ import annotations

import numpy as np


def set_rotation(pose_bone, mode: str, basis: np.ndarray) -> None:
    """Sets the rotation of the 4x4 (or 3x3) `basis` in `mode`; an Euler is the one
    nearest the bone's current angles (no flips between frames)."""
    from mathutils import Matrix

    rotation = Matrix(np.asarray(basis)[:3, :3].tolist())
    pose_bone.rotation_mode = mode
    if mode == 'QUATERNION':
        pose_bone.rotation_quaternion = rotation.to_quaternion()
    elif mode == 'AXIS_ANGLE':
        axis, angle = rotation.to_quaternion().to_axis_angle()
        pose_bone.rotation_axis_angle = (angle, *axis)
    else:
        pose_bone.rotation_euler = rotation.to_euler(mode, pose_bone.rotation_euler)


def data_path(mode: str) -> str:
    """The pose bone property a rotation in `mode` is keyed on."""
    return {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")


def bone_path(bone: str, prop: str) -> str:
    """The F-curve data path of pose bone `bone`'s property `prop`."""
    from bpy.utils import escape_identifier

    return f'pose.bones["{escape_identifier(bone)}"].{prop}'
