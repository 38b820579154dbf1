"""The naming grammar of the rig, in one place (as Rigify keeps its .L/.R rules).

Model frames are named with ``left_`` / ``right_`` prefixes (``right_shoulder_rotation``);
Blender mirrors by ``.L`` / ``.R`` suffixes (``shoulder_rotation.R``). Every bone, vertex
group and target-empty name the add-on creates or looks up goes through this module.
"""

from __future__ import annotations

ROOT_BONE = "root"
"""The bone standing for model frame 0 (pelvis and legs, never posed)."""

_SIDES = (("left_", ".L"), ("right_", ".R"))


def bone_name(frame_name: str) -> str:
    """The bone name of a model frame: ``right_palm`` -> ``palm.R``, ``spine_1_twist`` unchanged."""
    for prefix, suffix in _SIDES:
        if frame_name.startswith(prefix):
            return frame_name[len(prefix):] + suffix
    return frame_name


def frame_name(bone: str) -> str:
    """The inverse of :func:`bone_name`."""
    for prefix, suffix in _SIDES:
        if bone.endswith(suffix):
            return prefix + bone[: -len(suffix)]
    return bone


def target_name(rig_name: str, effector: str) -> str:
    """The target empty of an end-effector: ``Human.target.right_hand``."""
    return f"{rig_name}.target.{effector}"


def mesh_name(rig_name: str) -> str:
    return f"{rig_name}.body"
