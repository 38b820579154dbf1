"""A pose bone's rotation written and keyed in the bone's own rotation mode, so posing
keeps what the animator chose (their Euler keys go on working)."""

from __future__ import annotations

import math

import numpy as np


def set_rotation(pose_bone, mode: str, basis: np.ndarray) -> None:
    """Sets the rotation of the 4x4 (or 3x3) `basis` in `mode`, the one nearest the bone's
    current rotation (no flips between frames): an Euler nearest its angles, a quaternion
    (or axis-angle) of the sign of its current one. to_quaternion() always gives w >= 0,
    so a bone turning through 180 degrees between two keyed frames would get keys of
    opposite signs and be interpolated the long way round."""
    from mathutils import Matrix, Quaternion, Vector

    rotation = Matrix(np.asarray(basis)[:3, :3].tolist())
    pose_bone.rotation_mode = mode
    if mode == 'QUATERNION':
        quaternion = rotation.to_quaternion()
        quaternion.make_compatible(pose_bone.rotation_quaternion)
        pose_bone.rotation_quaternion = quaternion
    elif mode == 'AXIS_ANGLE':
        angle, *axis = pose_bone.rotation_axis_angle
        # By hand: Quaternion(axis, angle) wraps the angle into [-pi, pi], flipping the sign.
        previous = Quaternion((math.cos(angle / 2), *(math.sin(angle / 2) * Vector(axis).normalized())))
        quaternion = rotation.to_quaternion()
        quaternion.make_compatible(previous)
        axis, angle = quaternion.to_axis_angle()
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
