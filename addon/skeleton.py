"""The rig's skeleton derived from a reachpose model, and its poses: numpy only, no bpy.

One bone per body segment, as ``Model.body_mesh()`` has one capsule per segment. A
frame's segment runs from its joint (the origin of ``T_world(parent) * fixed``, on the
joint's axis) to the frame's own origin; the Denavit-Hartenberg link between them is
rigid in the frame, so the bone moves exactly as the frame does. A jointed frame whose
``fixed`` offset moves its joint off the parent's origin (the sternoclavicular joint,
set off from the spine top) has a second segment, the offset from the parent's origin
to the joint, rigid in the parent: a bone of its own moving with the parent (one bone
for both would turn about the joint and swing its head off the parent's origin).
Frames whose link has zero length (the extra axes of a multi-axis joint) get no bone of
their own: their motion reaches the next segment's frame through forward kinematics.
All positions come from ``frame_transforms(neutral)``: the model is the one source of
the body.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from . import frames, naming

# Links shorter than this (metres) are joint axes sharing a centre, not segments.
_MIN_SEGMENT = 1e-6
# Length of a bone that must exist for a zero-length frame (skin or effector on it);
# an effector's stub ends at the effector point, a skin stub starts at the frame's origin.
_STUB_LENGTH = 0.03
# The root bone hangs below frame 0 so the first spine bone starts at its tail.
_ROOT_LENGTH = 0.1


@dataclass(frozen=True)
class BoneSpec:
    name: str
    frame: int | None
    """Model frame the bone moves with; None for the root bone (model frame 0)."""
    parent: str | None
    head: npt.NDArray[np.float64]
    """Armature space, rest (neutral) posture."""
    tail: npt.NDArray[np.float64]
    roll_axis: npt.NDArray[np.float64]
    """Armature-space direction the bone's z axis is turned towards."""
    effector: str | None
    offset_of: int | None = None
    """For an offset bone: the frame whose joint it leads to (it moves with that frame's
    parent, ``frame``)."""


def joint_frames(model, q=None) -> npt.NDArray[np.float64]:
    """Each frame's joint frame in posture q (neutral by default), shape (n_frames, 4, 4),
    model frame 0: ``T_world(parent) * fixed``, whose origin is the joint and whose z the
    joint's axis (the frame is that turned by its DH matrix)."""
    world = model.frame_transforms(model.neutral if q is None else q)
    docs = json.loads(model.to_json())["frames"]
    out = np.empty_like(world)
    for i, (parent, doc) in enumerate(zip(model.frame_parents, docs)):
        base = world[parent] if parent is not None else np.eye(4)
        out[i] = base @ np.array(doc.get("fixed", np.eye(4)), dtype=np.float64)
    return out


def bone_specs(model) -> list[BoneSpec]:
    """The bones of a model's rig, parents first."""
    world = model.frame_transforms(model.neutral)
    parents = model.frame_parents
    origins = world[:, :3, 3]
    # Each frame's effectors in model order, with their points in the model frame.
    effectors_of_frame: dict[int, list[tuple[str, npt.NDArray[np.float64]]]] = {}
    for name, frame, point in zip(model.effector_names, model.effector_frames, model.effector_points):
        i = model.frame_names.index(frame)
        effectors_of_frame.setdefault(i, []).append((name, (world[i] @ np.append(point, 1.0))[:3]))
    skinned = {int(f) for f in np.unique(model.body_mesh()["vertex_frames"]) if f >= 0}
    joints = joint_frames(model)[:, :3, 3]

    root_head = frames.point_model_to_rig([0.0, -_ROOT_LENGTH, 0.0])
    specs = [BoneSpec(naming.ROOT_BONE, None, None, root_head, np.zeros(3), np.array([0.0, -1.0, 0.0]), None)]
    bone_of_frame: dict[int, str] = {}

    def nearest_bone(frame: int | None) -> str:
        while frame is not None:
            if frame in bone_of_frame:
                return bone_of_frame[frame]
            frame = parents[frame]
        return naming.ROOT_BONE

    def taken() -> set[str]:
        return {spec.name for spec in specs}

    for i, name in enumerate(model.frame_names):
        parent = parents[i]
        parent_world = world[parent] if parent is not None else np.eye(4)
        start = parent_world[:3, 3]
        joint = joints[i]
        # A jointless frame is rigid in its parent: one bone from the parent's origin.
        head = joint if model.frame_dofs[i] is not None else start
        effectors = effectors_of_frame.get(i, [])
        effector = effectors[0] if effectors else None
        tail = effector[1] if effector else origins[i]
        has_segment = np.linalg.norm(tail - head) > _MIN_SEGMENT
        has_bone = has_segment or i in skinned or effector is not None
        parent_bone = nearest_bone(parent)
        if np.linalg.norm(head - start) > _MIN_SEGMENT:
            # A frame with no link of its own lends the offset its name (m50's clavicle
            # protraction), so rigs saved before offsets had bones of their own still pose.
            offset_bone = naming.free_bone_name(name + "_offset" if has_bone else name, taken())
            specs.append(
                BoneSpec(
                    name=offset_bone,
                    frame=parent,
                    parent=parent_bone,
                    head=frames.point_model_to_rig(start),
                    tail=frames.point_model_to_rig(joint),
                    roll_axis=frames.point_model_to_rig(parent_world[:3, 0]),
                    effector=None,
                    offset_of=i,
                )
            )
            # This frame's bone, or its children's if it has none, hangs from the offset.
            parent_bone = bone_of_frame[i] = offset_bone
        if not has_bone:
            continue
        if not has_segment and effector is not None:
            # An effector on a frame with no link of its own: the bone's tail is the
            # effector point (the contract), its head a stub length back along the
            # frame's y axis. The bone moves rigidly with its frame, so either end works.
            head = tail - _STUB_LENGTH * world[i, :3, 1]
        elif not has_segment:
            tail = head + _STUB_LENGTH * world[i, :3, 1]
        bone = naming.free_bone_name(name, taken())
        bone_of_frame[i] = bone
        specs.append(
            BoneSpec(
                name=bone,
                frame=i,
                parent=parent_bone,
                head=frames.point_model_to_rig(head),
                tail=frames.point_model_to_rig(tail),
                roll_axis=frames.point_model_to_rig(world[i, :3, 0]),
                effector=effector[0] if effector else None,
            )
        )
        # Every further effector on this frame gets a stub bone of its own, a child of
        # the frame's bone moving with the same frame, whose tail is its point.
        for extra, point in effectors[1:]:
            specs.append(
                BoneSpec(
                    name=naming.free_bone_name(extra, taken()),
                    frame=i,
                    parent=bone,
                    head=frames.point_model_to_rig(point - _STUB_LENGTH * world[i, :3, 1]),
                    tail=frames.point_model_to_rig(point),
                    roll_axis=frames.point_model_to_rig(world[i, :3, 0]),
                    effector=extra,
                )
            )
    return specs


def frame_of_vertex_group(model, specs: list[BoneSpec]) -> dict[int, str]:
    """Body-mesh vertex frame (-1 = frame 0) -> the bone that skins it."""
    out = {-1: naming.ROOT_BONE}
    for spec in specs:
        if spec.frame is not None and spec.offset_of is None:
            out.setdefault(spec.frame, spec.name)  # the frame's own bone, not an effector's stub
    return out


def pose_bases(
    model,
    q: npt.ArrayLike,
    bones: list[tuple[str, int | None, str | None]],
    rest: dict[str, npt.NDArray[np.float64]],
) -> dict[str, npt.NDArray[np.float64]]:
    """Each bone's local pose matrix (Blender's ``matrix_basis``) for posture ``q``.

    bones: (name, frame, parent bone) parents first; rest: each bone's armature-space
    rest matrix (``bone.matrix_local``). The bone's posed armature-space matrix is its
    rest matrix carried by its frame's motion from neutral to q, computed by the
    engine's FK, so any valid model poses right whatever its joint axes.
    """
    neutral = model.frame_transforms(model.neutral)
    posed = model.frame_transforms(np.asarray(q, dtype=np.float64))
    motion = frames.transform_model_to_rig(posed @ frames.rigid_inverse(neutral))
    armature_pose: dict[str, npt.NDArray[np.float64]] = {}
    bases: dict[str, npt.NDArray[np.float64]] = {}
    for name, frame, parent in bones:
        rest_b = rest[name]
        pose_b = motion[frame] @ rest_b if frame is not None else rest_b
        armature_pose[name] = pose_b
        if parent is None:
            local = frames.rigid_inverse(rest_b) @ pose_b
        else:
            # Blender: pose_b = pose_parent @ (rest_parent^-1 @ rest_b) @ basis.
            local = frames.rigid_inverse(rest_b) @ rest[parent] @ frames.rigid_inverse(armature_pose[parent]) @ pose_b
        bases[name] = local
    return bases


def ancestor_dofs(model, frame: int) -> list[int]:
    """The DOFs of frame `frame`'s ancestors in the frame tree, nearest first."""
    dofs = []
    frame = model.frame_parents[frame]
    while frame is not None:
        if model.frame_dofs[frame] is not None:
            dofs.append(model.frame_dofs[frame])
        frame = model.frame_parents[frame]
    return dofs


def chain_dofs(model, effector: str) -> set[int]:
    """The DOFs that move end-effector `effector`: those of its frame and the frame's ancestors."""
    frame = model.frame_names.index(model.effector_frames[model.effector_names.index(effector)])
    own = model.frame_dofs[frame]
    return set(ancestor_dofs(model, frame)) | ({own} if own is not None else set())


def dof_groups(model) -> dict[str, set[str]]:
    """The lock groups' joints by name, from the frame tree whatever the names: the spine is
    what both hands' chains share, an arm the rest of its hand's chain. A model with one hand
    only has no shared part: its spine is the dofs named ``spine_*`` (as the built-ins')."""
    chains = {e: chain_dofs(model, e) for e in ("right_hand", "left_hand") if e in model.effector_names}
    if len(chains) == 2:
        spine = chains["right_hand"] & chains["left_hand"]
    else:
        spine = {i for i, name in enumerate(model.dof_names) if name.startswith("spine_")}
    names = model.dof_names
    return {
        'SPINE': {names[i] for i in spine},
        'RIGHT': {names[i] for i in chains.get("right_hand", set()) - spine},
        'LEFT': {names[i] for i in chains.get("left_hand", set()) - spine},
        'ALL': set(names),
    }
