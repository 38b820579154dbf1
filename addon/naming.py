"""The naming grammar of the rig, in one place (as Rigify keeps its .L/.R rules).

Model frames are named with ``left_`` / ``right_`` prefixes (``right_shoulder_rotation``);
Blender mirrors by ``.L`` / ``.R`` suffixes (``shoulder_rotation.R``). Every bone, vertex
group and target-empty name the add-on creates or looks up goes through this module.
"""

from __future__ import annotations

import hashlib

ROOT_BONE = "root"
"""The bone standing for model frame 0 (pelvis and legs, never posed)."""

_SIDES = (("left_", ".L"), ("right_", ".R"))


def bone_name(frame_name: str) -> str:
    """The bone name of a model frame: ``right_palm`` -> ``palm.R``, ``spine_1_twist`` unchanged."""
    for prefix, suffix in _SIDES:
        if frame_name.startswith(prefix):
            return frame_name[len(prefix):] + suffix
    return frame_name


MAX_NAME_BYTES = 63
"""Blender keeps at most 63 bytes of a name and silently cuts a longer one."""


def free_bone_name(frame_name: str, taken) -> str:
    """:func:`bone_name`, unless another bone already has it (the root bone's ``root``, for
    a model frame called ``root``) or Blender would cut it (over 63 bytes): then the stem
    is cut to fit and given a short hash of the frame name, the side suffix kept, so every
    frame's bone has a name of its own that Blender keeps as it is."""
    name = bone_name(frame_name)
    if name not in taken and len(name.encode()) <= MAX_NAME_BYTES:
        return name
    suffix = next((s for _p, s in _SIDES if name.endswith(s)), "")
    stem = name[: len(name) - len(suffix)]
    digest = hashlib.sha1(frame_name.encode()).hexdigest()
    for length in range(8, len(digest) + 1):
        tag = f"_{digest[:length]}{suffix}"
        room = MAX_NAME_BYTES - len(tag.encode())
        candidate = stem.encode()[:room].decode(errors="ignore") + tag
        if candidate not in taken:
            return candidate
    raise ValueError(f"no free bone name for model frame {frame_name!r}")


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
