"""Posing another armature (Rigify's meta-rig, the rig Rigify generates, a Mixamo
character) through a mapping preset, and fitting the model's link lengths to that
armature's bones.

A preset (``presets/*.json``, format ``reachpose-retarget/1``, see addon/README.md) maps
every model DOF to a bone of the target, a rotation axis (X, Y or Z of the target's body
space, the armature's axes as ``body_axes`` finds them, carried by the bone's mapped
parents), a sign and a neutral offset
(degrees), and each end-effector to a bone whose tail it is. Several DOFs may drive one
bone: they compose in the model's DOF order (a product of exponentials, as the model's
own DH chain does), after the bone's neutral offsets:

    basis_b = Rest_b^-1 . C_b^-1 . R_motion_b(q) . R_offset_b . C_b . Rest_b

(rotations only; ``Rest_b`` the bone's rest matrix in body space, ``R_offset_b`` the product over the
bone's DOFs of ``rot(axis, offset)``, ``C_b = R_offset_parent ... R_offset_root`` its
mapped ancestors' offsets, ``R_motion_b`` the product of ``rot(axis, sign * q)``). So the
offsets build the model's neutral posture root to tip, each turning its bone about the
body axes once its parents are in their neutral; the DOFs then turn it about the body
axes as the parents' motion carries them. The model's joint
axes at q = 0 are the body's lateral, vertical and forward axes, so the mapping is exact
when the target's joints sit where the fitted model's do; what is left is stated and
measured in README.md.

The math is numpy on plain matrices; the few bpy touches (reading rest matrices,
writing rotations, keying) are at the end.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from . import frames, rotation, skeleton

FORMAT = "reachpose-retarget/1"
PRESET_DIR = Path(__file__).resolve().parent / "presets"
FITTED_PROPERTY = "reachpose_fitted_model"
"""Custom property on a target armature: the model fitted to its bones (JSON)."""
FITTED_FROM_PROPERTY = "reachpose_fitted_from"
"""Custom property on a target armature: a digest of what its fitted model was made from
(fit_source); a fit made from anything else is stale."""
BODY_AXES_PROPERTY = "reachpose_body_axes"
"""Custom property on a target armature, stored with its fit: body_axes, row-major."""
METRES_PER_UNIT_PROPERTY = "reachpose_metres_per_unit"
"""Custom property on a target armature, stored with its fit: metres_per_unit."""
FITTED_OFFSETS_PROPERTY = "reachpose_fitted_offsets"
"""Custom property on a target armature, stored with its fit: neutral_offsets (JSON)."""
TARGET_Q_PROPERTY = "reachpose_q"
"""Custom property on a target armature: the last posture applied through the preset (radians)."""
DEFAULT_PRESET = "rigify_fk"
"""The preset used when neither the operator nor the rig's setting names one."""
AXES = {"X": 0, "Y": 1, "Z": 2}


class RetargetError(Exception):
    """A preset or target armature that cannot be used; the message names the field or bone."""


# --- presets --------------------------------------------------------------------------

@dataclass(frozen=True)
class DofMap:
    dof: str
    bone: str
    axis: int
    sign: float
    offset: float  # radians


@dataclass(frozen=True)
class Preset:
    name: str
    model: str
    origin_bone: str
    dofs: tuple[DofMap, ...]
    effectors: dict[str, str]  # effector -> bone (its tail)
    description: str = ""

    def bones(self) -> list[str]:
        """Every bone the preset names, in first-use order."""
        seen: dict[str, None] = {self.origin_bone: None}
        for m in self.dofs:
            seen.setdefault(m.bone, None)
        for bone in self.effectors.values():
            seen.setdefault(bone, None)
        return list(seen)

    def posed_bones(self) -> list[str]:
        return list(dict.fromkeys(m.bone for m in self.dofs))


def user_preset_dir() -> Path | None:
    """The user's own presets: ``presets/`` in the extension's user folder (kept across
    updates of the extension), or None when the add-on runs from a source tree."""
    try:
        import bpy

        return Path(bpy.utils.extension_path_user(__package__, path="presets"))
    except (ImportError, ValueError, KeyError):
        return None


def preset_paths() -> dict[str, Path]:
    """Preset name -> file: the shipped ones, and the user's (which win on a shared name)."""
    paths = {p.stem: p for p in PRESET_DIR.glob("*.json")}
    user = user_preset_dir()
    if user is not None and user.is_dir():
        paths.update({p.stem: p for p in user.glob("*.json")})
    return paths


def preset_names() -> list[str]:
    return sorted(preset_paths())


def load_preset(name_or_path: str) -> Preset:
    """A preset by its name (the shipped ones and the user's) or its file's path (``//``
    relative to the .blend, as Blender writes paths). Every problem with the file is a
    RetargetError naming it."""
    path = preset_paths().get(name_or_path) or Path(_absolute(name_or_path))
    if not path.is_file():
        raise RetargetError(f"no retarget preset '{name_or_path}' (known: {', '.join(preset_names())})")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise RetargetError(f"preset {path}: cannot be read: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise RetargetError(f"preset {path}: not UTF-8 text: {err}") from err
    except json.JSONDecodeError as err:
        raise RetargetError(f"preset {path}: not JSON: {err}") from err
    if not isinstance(data, dict):
        raise RetargetError(f"preset {path}: not a JSON object (the file holds {_json_kind(data)})")
    return parse_preset(data, path.stem)


def _json_kind(value) -> str:
    kinds = {list: "an array", str: "a string", bool: "a boolean", int: "a number", float: "a number"}
    return kinds.get(type(value), "null")


def _absolute(path: str) -> str:
    """Blender's ``//`` (relative to the .blend) resolved; any other path as it is."""
    try:
        import bpy
    except ImportError:
        return path
    return bpy.path.abspath(path)


def parse_preset(data: dict, name: str = "preset") -> Preset:
    def need(obj, key, where, kind=None):
        if not isinstance(obj, dict) or key not in obj:
            raise RetargetError(f"preset {name}: {where} has no '{key}'")
        value = obj[key]
        if kind is not None and not isinstance(value, kind):
            raise RetargetError(f"preset {name}: {where}.{key} must be {getattr(kind, '__name__', kind)}")
        return value

    if not isinstance(data, dict):
        raise RetargetError(f"preset {name}: not a JSON object")
    if data.get("format") != FORMAT:
        raise RetargetError(f"preset {name}: 'format' must be '{FORMAT}', not {data.get('format')!r}")
    model = need(data, "model", "the preset", str)
    origin = need(need(data, "origin", "the preset", dict), "bone", "origin", str)
    dofs = []
    for dof, entry in need(data, "dofs", "the preset", dict).items():
        where = f"dofs.{dof}"
        axis = need(entry, "axis", where, str)
        if axis not in AXES:
            raise RetargetError(f"preset {name}: {where}.axis must be X, Y or Z, not {axis!r}")
        sign = need(entry, "sign", where, (int, float))
        if sign not in (1, -1):
            raise RetargetError(f"preset {name}: {where}.sign must be 1 or -1")
        # A 'rotation_mode' (earlier presets carry one) is not read: a posed bone keeps
        # its own.
        dofs.append(
            DofMap(dof, need(entry, "bone", where, str), AXES[axis], float(sign),
                   np.radians(float(need(entry, "offset", where, (int, float)))))
        )
    effectors = {}
    for effector, entry in need(data, "effectors", "the preset", dict).items():
        if need(entry, "tail", f"effectors.{effector}") is not True:
            raise RetargetError(f"preset {name}: effectors.{effector}.tail must be true (the effector is the bone's tail)")
        effectors[effector] = need(entry, "bone", f"effectors.{effector}", str)
    return Preset(name, model, origin, tuple(dofs), effectors, data.get("description", ""))


def check_model(preset: Preset, model) -> None:
    """Every DOF and effector of the model is mapped, in the model's DOF order."""
    mapped = [m.dof for m in preset.dofs]
    missing = [d for d in model.dof_names if d not in mapped]
    if missing:
        raise RetargetError(f"preset {preset.name}: no mapping for dof '{missing[0]}' of model {model.name}")
    extra = [d for d in mapped if d not in model.dof_names]
    if extra:
        raise RetargetError(f"preset {preset.name}: dof '{extra[0]}' is not a dof of model {model.name}")
    for effector in model.effector_names:
        if effector not in preset.effectors:
            raise RetargetError(f"preset {preset.name}: no bone for end-effector '{effector}'")


def check_bones(preset: Preset, target) -> None:
    if target is None or target.type != 'ARMATURE':
        raise RetargetError(f"retarget: {getattr(target, 'name', None)!r} is not an armature")
    bone = _missing_bone(preset, target)
    if bone is not None:
        fitting = [name for name in preset_names() if name != preset.name and _fits(name, target)]
        hint = f"; preset {' or '.join(fitting)} names this rig's bones" if fitting else ""
        raise RetargetError(f"target rig '{target.name}' has no bone '{bone}' (named by preset {preset.name}){hint}")


def _missing_bone(preset: Preset, target) -> str | None:
    """The first bone `preset` names that `target` lacks, or None."""
    return next((bone for bone in preset.bones() if bone not in target.data.bones), None)


def _fits(preset_name: str, target) -> bool:
    """Whether `target` has every bone the shipped preset `preset_name` names."""
    try:
        return _missing_bone(load_preset(preset_name), target) is None
    except RetargetError:
        return False


# --- the mapping (numpy) ----------------------------------------------------------------

def axis_rotation(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _turned(axes, angles) -> np.ndarray:
    """prod_k axis_rotation(axes[k], angles[k])."""
    r = np.eye(3)
    for a, angle in zip(axes, angles):
        r = r @ axis_rotation(a, angle)
    return r


def _axis_generator(axis: int) -> np.ndarray:
    """d/da axis_rotation(axis, a) = G @ axis_rotation(axis, a): the cross-product matrix of the unit axis."""
    g = np.zeros((3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    g[i, j], g[j, i] = -1.0, 1.0
    return g


def _ordered(preset: Preset, model) -> list[DofMap]:
    order = {d: i for i, d in enumerate(model.dof_names)}
    return sorted(preset.dofs, key=lambda m: order[m.dof])


def bone_chain(preset: Preset, model) -> dict[str, list[str]]:
    """Each posed bone's mapped ancestors (root first), from the model's frame tree: bone
    a is an ancestor of b when a dof on a is a model ancestor of a dof on b."""
    frame_of_dof = {model.dof_names[d]: i for i, d in enumerate(model.frame_dofs) if d is not None}
    bone_of = {m.dof: m.bone for m in preset.dofs}
    chain: dict[str, list[str]] = {}
    for m in _ordered(preset, model):
        if m.bone in chain:
            continue
        ancestors: list[str] = []
        for d in skeleton.ancestor_dofs(model, frame_of_dof[m.dof]):
            b = bone_of[model.dof_names[d]]
            if b != m.bone and b not in ancestors:
                ancestors.append(b)
        chain[m.bone] = ancestors[::-1]
    return chain


def bone_bases(preset: Preset, model, rest: dict[str, np.ndarray], q) -> dict[str, np.ndarray]:
    """Each posed bone's local rotation (3x3, Blender's matrix_basis) for posture q.
    rest: each bone's armature-space rest rotation (bone.matrix_local 3x3)."""
    q = np.asarray(q, dtype=np.float64)
    index = {d: i for i, d in enumerate(model.dof_names)}
    motion: dict[str, np.ndarray] = {}
    offset: dict[str, np.ndarray] = {}
    for m in _ordered(preset, model):
        motion[m.bone] = motion.get(m.bone, np.eye(3)) @ axis_rotation(m.axis, m.sign * q[index[m.dof]])
        offset[m.bone] = offset.get(m.bone, np.eye(3)) @ axis_rotation(m.axis, m.offset)
    bases = {}
    for bone, ancestors in bone_chain(preset, model).items():
        carried = np.eye(3)  # the parents' neutral turn: offsets, root first, in armature axes
        for a in ancestors:
            carried = offset[a] @ carried
        r = np.asarray(rest[bone], dtype=np.float64)[:3, :3]
        bases[bone] = r.T @ carried.T @ motion[bone] @ offset[bone] @ carried @ r
    return bases


# --- fitting (numpy): the model's links to the target's bones ---------------------------

def _link_points(preset: Preset, model) -> dict[int, tuple[str, str]]:
    """For every frame whose origin differs from its parent's: the target point that frame's
    origin corresponds to, as (bone, 'head' | 'tail')."""
    names, parents, dofs = model.frame_names, model.frame_parents, model.frame_dofs
    world = model.frame_transforms(model.neutral)
    bone_of = {m.dof: m.bone for m in preset.dofs}
    effector_bone = {f: preset.effectors[e] for e, f in zip(model.effector_names, model.effector_frames)}
    children: dict[int, list[int]] = {}
    for i, p in enumerate(parents):
        if p is not None:
            children.setdefault(p, []).append(i)
    points = {}
    for i in range(len(names)):
        here = world[i, :3, 3]
        base = world[parents[i], :3, 3] if parents[i] is not None else np.zeros(3)
        if np.linalg.norm(here - base) < 1e-9:
            continue  # no link: the frame shares its parent's point
        # The first dof frame at the same point, walking down single-link descendants.
        point = None
        stack = list(children.get(i, []))
        while stack:
            j = stack.pop(0)
            if np.linalg.norm(world[j, :3, 3] - here) > 1e-9:
                continue
            if dofs[j] is not None:
                point = (bone_of[model.dof_names[dofs[j]]], "head")
                break
            stack.extend(children.get(j, []))
        if point is None and names[i] in effector_bone:
            point = (effector_bone[names[i]], "tail")
        if point is None and dofs[i] is not None:
            point = (bone_of[model.dof_names[dofs[i]]], "tail")
        if point is not None:
            points[i] = point
    return points


def fit_model_json(model, preset: Preset, neutral_points: dict[tuple[str, str], np.ndarray]) -> str:
    """The model with its links fitted to the target's bones.

    neutral_points: (bone, 'head'|'tail') -> the point in the target's model frame (metres,
    x left, y up, z forward, origin at the preset's origin bone head), the target posed at
    the model's neutral through the preset.

    A link that follows a joint's rotation (DH d and a of a dof frame: the spine, upper
    arm, forearm segments) is scaled to the target's length; a link of a frame without a
    dof (the clavicle, wrist to palm) and the fixed attachment of a frame (clavicle on the
    spine) is set to the target's vector, expressed in the parent frame. Effector points
    scale with their frame's link. The joint axes are the model's.
    """
    check_model(preset, model)
    doc = json.loads(model.to_json())
    world = model.frame_transforms(model.neutral)
    names, parents, dofs = model.frame_names, model.frame_parents, model.frame_dofs
    points = _link_points(preset, model)
    origin_point = np.zeros(3)

    def target_point(i):
        if i is None:
            return origin_point
        key = points.get(i)
        if key is None:  # a frame sharing its parent's origin
            return target_point(parents[i])
        return neutral_points[key]

    had_fixed = ["fixed" in frame for frame in doc["frames"]]  # before any is set below

    def scaled(i) -> bool:
        """Frame i's link follows its joint's rotation (DH d and a of a dof frame): it is
        scaled; any other link is set to the target's vector."""
        return dofs[i] is not None and not had_fixed[i]

    # Frames an end-effector hangs from; the others (a model's hand with no effector, as a
    # one-handed model's other arm) reach nothing and keep their links.
    carrying = set()
    for effector_frame in model.effector_frames:
        i = names.index(effector_frame)
        while i is not None and i not in carrying:
            carrying.add(i)
            i = parents[i]
    scale_of_frame = {}
    for i, frame in enumerate(doc["frames"]):
        p = parents[i]
        base = world[p] if p is not None else np.eye(4)
        v_model = world[i, :3, 3] - base[:3, 3]
        if np.linalg.norm(v_model) < 1e-9 or (i not in points and i not in carrying):
            continue
        if i not in points:
            raise RetargetError(f"preset {preset.name}: cannot find the target point of model frame '{names[i]}'")
        v_target = target_point(i) - target_point(p)
        if scaled(i):
            s = float(np.linalg.norm(v_target) / np.linalg.norm(v_model))
            frame["d"] = frame["d"] * s
            frame["a"] = frame["a"] * s
            scale_of_frame[names[i]] = s
        else:
            # The whole link becomes the fixed translation (the target vector in parent
            # coordinates, refined below); the DH part, with d = a = 0, is then a pure
            # rotation, so the frame's axes stay.
            fixed = np.array(frame.get("fixed", np.eye(4)), dtype=np.float64)
            fixed[:3, 3] = base[:3, :3].T @ v_target
            frame["d"], frame["a"] = 0.0, 0.0
            frame["fixed"] = fixed.tolist()
            scale_of_frame[names[i]] = float(np.linalg.norm(v_target) / np.linalg.norm(v_model))
    # A set vector is the target's point minus where the fitted model puts the parent
    # (not the target's parent point: the scaled spine need not end where the target's
    # does), so the fitted model's neutral clavicles and hands are the target's.
    import reachpose

    for _ in range(len(names)):
        fitted_world = reachpose.Model.from_json(json.dumps(doc)).frame_transforms(model.neutral)
        for i, frame in enumerate(doc["frames"]):
            p = parents[i]
            if i not in points or scaled(i):
                continue
            base = fitted_world[p] if p is not None else np.eye(4)
            fixed = np.array(frame["fixed"], dtype=np.float64)
            fixed[:3, 3] = base[:3, :3].T @ (target_point(i) - base[:3, 3])
            frame["fixed"] = fixed.tolist()
        if np.allclose(fitted_world, reachpose.Model.from_json(json.dumps(doc)).frame_transforms(model.neutral), atol=1e-12):
            break
    for effector in doc["end_effectors"]:
        s = scale_of_frame.get(effector["frame"], 1.0)
        effector["point"] = [float(c) * s for c in effector["point"]]
    doc["name"] = f"{doc['name']}_fitted_{preset.name}"
    doc["description"] = f"{doc.get('description', '')} Links fitted to a target rig through retarget preset {preset.name}."
    return json.dumps(doc)


# --- offsets: authoring helper (numpy) ---------------------------------------------------

def solve_offsets(axes: list[int], wanted: np.ndarray, rest: np.ndarray, weights=(1.0, 1.0, 1.0), iterations: int = 200, start=None) -> list[float]:
    """Angles o (radians) with prod_k rot(axes[k], o_k) @ rest closest to the bone frame
    ``wanted`` (column-weighted: weights (0, 1, 0) ask only for the bone's direction, Y).
    Gauss-Newton from `start` (a preset's own angles, when fitting them to a rig much like
    the one they were authored on) if that reaches ``wanted``, else from a grid of starts
    (authoring a preset)."""
    w = np.asarray(weights, dtype=np.float64)
    generators = [_axis_generator(a) for a in axes]

    def residual(o):
        return ((_turned(axes, o) @ rest - wanted) * w).ravel()

    def jacobian(o):
        """Exact: turning angle k turns all that follows it about its axis carried through
        the turns before it. (Finite differences put noise of about 1e-7 where a
        direction-only fit has a true zero singular value, and pinv's steps along it
        diverged, which sent every fit of a rig to the grid of starts: seconds a bone.)"""
        moved = _turned(axes, o) @ rest
        before = np.eye(3)
        columns = []
        for generator, a, angle in zip(generators, axes, o):
            columns.append(((before @ generator @ before.T @ moved) * w).ravel())
            before = before @ axis_rotation(a, angle)
        return np.stack(columns, axis=1)

    def wrap(o):
        return (np.asarray(o) + np.pi) % (2 * np.pi) - np.pi

    def descend(first, stay_near=None, rcond=1e-9):
        """Gauss-Newton from `first`; with `stay_near`, each step also moves within the
        directions the residual does not see toward it, so that the answer is the one
        nearest it (a direction leaves one angle of three free)."""
        o = np.array(first, dtype=np.float64)
        for _ in range(iterations):
            f = residual(o)
            jac = jacobian(o)
            pinv = np.linalg.pinv(jac, rcond=rcond)
            step = -pinv @ f
            if stay_near is not None:
                step -= (np.eye(len(o)) - pinv @ jac) @ (o - stay_near)
            o = o + step
            if np.linalg.norm(step) < 1e-12:
                break
        return o

    if start is not None:
        o = descend(start, stay_near=np.array(start, dtype=np.float64))
        if float(residual(o) @ residual(o)) < 1e-12:  # reached (1e-6 rad)
            return [float(a) for a in wrap(o)]
    found = []
    grid = [0.0, 0.6, -0.6, 1.5, -1.5, 2.6, -2.6]
    for first in itertools.product(grid, repeat=len(axes)):
        o = wrap(descend(first))
        found.append((float(residual(o) @ residual(o)), float(np.abs(o).sum()), tuple(o)))
    # The best fit; among fits as good (to rounding: a rest pose in gimbal lock has a line
    # of them) the smallest turn, so that no bone is flipped round.
    least = min(f[0] for f in found)
    best = min((f for f in found if f[0] <= least + 1e-12), key=lambda f: f[1])[2]
    # Along such a line, the point nearest no turn (its directions as the rig's float32
    # rest pose blurs them: singular values below 1e-6 of the largest).
    nearest = wrap(descend(best, stay_near=np.zeros(len(axes)), rcond=1e-6))
    if float(residual(nearest) @ residual(nearest)) <= least + 1e-12 and np.abs(nearest).sum() < np.abs(best).sum():
        best = nearest
    return [float(a) for a in best]


def neutral_frame(rest: np.ndarray) -> np.ndarray:
    """An arm bone of the model's neutral posture: hanging straight down (body -Z), its X
    along the body's X with the sign the swing down gives the rest pose's X."""
    y = np.array([0.0, 0.0, -1.0])
    x = np.array([1.0, 0.0, 0.0]) * np.sign(rest[0, 0] or 1.0)
    ry = rest[:, 1]
    axis = np.cross(ry, y)
    angle = np.arccos(np.clip(ry @ y, -1, 1))
    if np.linalg.norm(axis) > 1e-9:
        k = axis / np.linalg.norm(axis)
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        swing = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
        x = np.array([1.0, 0.0, 0.0]) * np.sign((swing @ rest[:, 0])[0])
    return np.stack([x, y, np.cross(x, y)], axis=1)


def neutral_offsets(preset: Preset, model, rests: dict[str, np.ndarray], from_preset: bool = True) -> dict[str, float]:
    """The offsets (radians by DOF) that put each arm's upper arm, forearm and hand of the
    target, from its rest pose (``rests``: body-space rest rotations), into the model's
    neutral: hanging straight down (authoring: the upper arm's whole frame as
    neutral_frame). The other bones keep the preset's offsets. Fitting computes them for the
    target at hand, so a rest pose a degree or an A-pose away from the one the preset was
    authored on is met (its offsets, the start from_preset, cost a centimetre per degree)."""
    chain = bone_chain(preset, model)
    dofs_of = {bone: [m for m in _ordered(preset, model) if m.bone == bone] for bone in chain}
    turn: dict[str, np.ndarray] = {}
    for bone, maps in dofs_of.items():
        turn[bone] = np.eye(3)
        for m in maps:
            turn[bone] = turn[bone] @ axis_rotation(m.axis, m.offset)
    offsets: dict[str, float] = {}

    def carried(bone):
        c = np.eye(3)
        for a in chain[bone]:
            c = turn[a] @ c
        return c

    def refit(bone, weights):
        maps = dofs_of[bone]
        start = [m.offset for m in maps] if from_preset else None
        angles = solve_offsets([m.axis for m in maps], neutral_frame(rests[bone]), carried(bone) @ rests[bone], weights, start=start)
        turn[bone] = np.eye(3)
        for m, angle in zip(maps, angles):
            offsets[m.dof] = angle
            turn[bone] = turn[bone] @ axis_rotation(m.axis, angle)

    for effector, hand in preset.effectors.items():
        if effector not in model.effector_names or hand not in chain or len(chain[hand]) < 2:
            continue
        upper, fore = chain[hand][-2], chain[hand][-1]
        # Authoring fixes the upper arm's turn about itself (its X along the body's); a fit
        # moves its direction only, from the preset's angles, so the arm keeps the twist
        # the preset gives it (a rig with other bone rolls is not twisted round).
        refit(upper, (0.0, 1.0, 0.0) if from_preset else (1.0, 1.0, 1.0))
        refit(fore, (0.0, 1.0, 0.0))
        refit(hand, (0.0, 1.0, 0.0))
    return offsets


# --- bpy: reading the target, posing, keying, measuring ---------------------------------

def body_axes(target, preset: Preset, model) -> np.ndarray:
    """The target's armature axes as the body's: the rotation (3x3) from its armature space
    to body space, X the body's left, Y its back, Z up (the reachpose rig's armature
    space), in which the axes a preset names lie. A signed permutation read from the rest
    pose: up from the origin bone's head to the mean head of the bones mapped on the two
    arms (those the hands hang from that are not both hands'), left from the right arm's
    mean to the left's (the model's neutral hands say which hand is which); with one hand,
    up along the origin bone and left toward (or away from) that arm. The identity for a
    rig built Z-up facing -Y (Rigify's); a rig as Blender's FBX importer brings Mixamo's
    is Y-up."""
    bones = target.data.bones
    neutral = model.forward(model.neutral)
    hands = sorted(((e, b) for e, b in preset.effectors.items() if e in neutral), key=lambda h: neutral[h[0]][0])
    if not hands:
        return np.eye(3)
    origin = np.array(bones[preset.origin_bone].head_local)
    mapped = set(preset.posed_bones()) | {bone for _, bone in hands}

    def chain(bone):
        out = []
        while bone is not None:
            out.append(bone.name)
            bone = bone.parent
        return out

    def arm_centre(own, other=()):
        return np.mean([np.array(bones[b].head_local) for b in own if b in mapped and b not in other], axis=0)

    if len(hands) >= 2:
        (_, right), (_, left) = hands[0], hands[-1]
        right_chain, left_chain = chain(bones[right]), chain(bones[left])
        right_centre, left_centre = arm_centre(right_chain, left_chain), arm_centre(left_chain, right_chain)
        up = (right_centre + left_centre) / 2 - origin
        leftward = left_centre - right_centre
    else:
        (effector, bone), = hands
        up = np.array(bones[preset.origin_bone].tail_local) - origin
        leftward = (arm_centre(chain(bones[bone])) - origin) * (1.0 if neutral[effector][0] > 0 else -1.0)

    def nearest_axis(v, what, taken=None):
        v = np.array(v, dtype=np.float64)
        if taken is not None:
            v[taken] = 0.0  # its part along up is not its own
        v = v / max(np.linalg.norm(v), 1e-12)
        k = max((k for k in range(3) if k != taken), key=lambda k: abs(v[k]))
        off = float(np.degrees(np.arccos(min(1.0, abs(v[k])))))
        if off > 35.0:
            raise RetargetError(
                f"target rig '{target.name}': its {what} is {off:.0f} degrees off every axis of "
                f"its armature space; the preset's axes need a rig standing along them"
            )
        return k, float(np.sign(v[k]))

    k_up, s_up = nearest_axis(up, "up (origin bone to the arms)")
    k_left, s_left = nearest_axis(leftward, "left (right arm to left arm)", taken=k_up)
    x, z = np.zeros(3), np.zeros(3)
    x[k_left], z[k_up] = s_left, s_up
    return np.stack([x, np.cross(z, x), z])


def metres_per_unit(target, scene=None) -> float:
    """Metres to a unit of the target's armature space: its object's scale over the scene's
    units to the metre. A rig as the FBX importer brings Mixamo's (bones in centimetres,
    the object scaled 0.01) is fitted and solved in metres, as the engine's thresholds are.
    A non-uniform scale counts by its mean (the cube root of its volume): the model frame
    is armature space times one number, so targets and fit stay consistent either way.
    `scene`: the context's by default."""
    from . import rig

    scale = abs(np.linalg.det(np.array(target.matrix_world)[:3, :3])) ** (1.0 / 3.0)
    return float(scale) / rig.units_per_metre(scene)


@dataclass(frozen=True)
class BodyFrame:
    """How the target's armature is the model's: body axes, units, and the neutral offsets
    fitted to its rest pose."""

    axes: np.ndarray
    metres_per_unit: float
    offsets: dict = field(default_factory=dict)
    """Radians by DOF name; the preset's own offset for a DOF not in it."""

    def posing(self, preset: Preset) -> Preset:
        """The preset with the offsets fitted to this target."""
        return replace(preset, dofs=tuple(replace(m, offset=self.offsets.get(m.dof, m.offset)) for m in preset.dofs))

    def to_model(self, target, preset: Preset, p_armature) -> np.ndarray:
        """An armature-space point in the target's model frame (metres; origin at the origin
        bone's rest head)."""
        body = self.axes @ (np.asarray(p_armature, dtype=np.float64) - origin_rest(target, preset))
        return frames.point_rig_to_model(body) * self.metres_per_unit

    def to_armature(self, target, preset: Preset, p_model) -> np.ndarray:
        body = frames.point_model_to_rig(np.asarray(p_model, dtype=np.float64) / self.metres_per_unit)
        return self.axes.T @ body + origin_rest(target, preset)


def body_frame(target, preset: Preset, model, scene=None) -> BodyFrame:
    """The target's body frame as its rest pose and scale (in `scene`) are now (fit stores it)."""
    axes = body_axes(target, preset, model)
    rests = rest_rotations(target, bone_chain(preset, model), axes)
    return BodyFrame(axes, metres_per_unit(target, scene), neutral_offsets(preset, model, rests))


def stored_frame(target) -> BodyFrame:
    """The body frame stored with the target's fit; before any fit, the armature's own axes
    and units and the preset's offsets."""
    axes = np.array(target.get(BODY_AXES_PROPERTY, np.eye(3).ravel().tolist()), dtype=np.float64).reshape(3, 3)
    offsets = json.loads(target.get(FITTED_OFFSETS_PROPERTY, "{}"))
    return BodyFrame(axes, float(target.get(METRES_PER_UNIT_PROPERTY, 1.0)), offsets)


def rest_rotations(target, bones, axes: np.ndarray) -> dict[str, np.ndarray]:
    """Each bone's rest rotation in body space (``axes`` from body_axes)."""
    return {b: axes @ np.array(target.data.bones[b].matrix_local)[:3, :3] for b in bones}


def origin_rest(target, preset: Preset) -> np.ndarray:
    """The target's lumbosacral equivalent (the origin bone's rest head), armature space."""
    return np.array(target.data.bones[preset.origin_bone].head_local)


def carrier_motion(target, preset: Preset) -> np.ndarray:
    """The armature-space motion (4x4, posed @ rest^-1) of the origin bone's parent: the
    pelvis or torso above the mapped chain that an animator poses (the meta-rig's spine,
    the generated rig's torso). The mapped bones hang from it, so the target's model frame
    moves with it, as the reachpose rig's model frame moves with its posed root. Identity
    for a parentless origin bone. Reads the evaluated pose (after a view-layer update)."""
    parent = target.pose.bones[preset.origin_bone].parent
    if parent is None:
        return np.eye(4)
    return np.array(parent.matrix) @ frames.rigid_inverse(np.array(parent.bone.matrix_local))


def model_frame_matrix(target, preset: Preset) -> np.ndarray:
    """Armature space as the posed origin parent carries it, to world (the target's
    matrix_world @ carrier_motion); its origin bone's rest head is the model origin."""
    return np.array(target.matrix_world) @ carrier_motion(target, preset)


def world_to_target_model(target, preset: Preset, p_world) -> np.ndarray:
    """A world point in the target's model frame: armature space as the posed origin parent
    carries it, origin at the origin bone's rest head, body axes as its fit found them,
    then model axes (frames.py)."""
    m = model_frame_matrix(target, preset)
    p = np.linalg.solve(m, np.append(np.asarray(p_world, dtype=np.float64), 1.0))
    return stored_frame(target).to_model(target, preset, p[:3] / p[3])


def target_model_to_world(target, preset: Preset, p_model) -> np.ndarray:
    p = stored_frame(target).to_armature(target, preset, p_model)
    m = model_frame_matrix(target, preset)
    out = m @ np.append(p, 1.0)
    return out[:3] / out[3]


def apply_pose(target, preset: Preset, model, q, frame: BodyFrame | None = None) -> None:
    """Poses the target's mapped bones to posture q (rotations only; nothing else touched),
    in the body frame of its fit (or `frame`)."""
    check_bones(preset, target)
    frame = stored_frame(target) if frame is None else frame
    rests = rest_rotations(target, preset.posed_bones(), frame.axes)
    bases = bone_bases(frame.posing(preset), model, rests, q)
    for bone, basis in bases.items():
        # In the bone's own rotation mode, as the human rig's bones: an animator's Euler
        # bone stays Euler, and its Euler keys on other frames keep working.
        pose_bone = target.pose.bones[bone]
        rotation.set_rotation(pose_bone, pose_bone.rotation_mode, basis)
    from .rig import store_posture

    store_posture(target, TARGET_Q_PROPERTY, q)


def keyed_channels(target, preset: Preset) -> list[tuple[str, str]]:
    """(posed bone, the rotation property a retargeted solve keys on it, in its rotation mode)."""
    return [(bone, rotation.data_path(target.pose.bones[bone].rotation_mode)) for bone in preset.posed_bones()]


def keyed_paths(target, preset: Preset) -> set[str]:
    """The F-curve data paths a retargeted solve keys on the target."""
    return {rotation.bone_path(bone, prop) for bone, prop in keyed_channels(target, preset)}


def effector_points(target, preset: Preset) -> dict[str, np.ndarray]:
    """World-space tails of the effector bones (the reach, as the target rig shows it)."""
    m = np.array(target.matrix_world)
    out = {}
    for effector, bone in preset.effectors.items():
        tail = m @ np.append(np.array(target.pose.bones[bone].tail), 1.0)
        out[effector] = tail[:3] / tail[3]
    return out


def _posed_points(target, preset: Preset, model, q, context, frame: BodyFrame) -> dict[tuple[str, str], np.ndarray]:
    """Heads and tails of the preset's bones with the target posed at q, target model frame."""
    apply_pose(target, preset, model, q, frame)
    context.view_layer.update()
    uncarry = np.linalg.inv(carrier_motion(target, preset))
    out = {}
    for bone in preset.bones():
        pb = target.pose.bones[bone]
        for end, point in (("head", pb.head), ("tail", pb.tail)):
            p = uncarry @ np.append(np.array(point), 1.0)
            out[(bone, end)] = frame.to_model(target, preset, p[:3])
    return out


def _snapshot(target, bones):
    pbs = [target.pose.bones[b] for b in bones]
    return [(tuple(pb.rotation_quaternion), tuple(pb.rotation_euler), tuple(pb.rotation_axis_angle)) for pb in pbs]


def _restore(target, bones, snap) -> None:
    for b, (quat, euler, aa) in zip(bones, snap):
        pb = target.pose.bones[b]
        pb.rotation_quaternion, pb.rotation_euler, pb.rotation_axis_angle = quat, euler, aa


def fit(context, target, preset: Preset, model) -> str:
    """Fits the model to the target's bones and stores it on the target; the target's pose
    is left as it was. Returns the fitted model JSON. RigError for a target the view layer
    does not evaluate (see rig.check_evaluated)."""
    import reachpose

    from . import rig

    check_model(preset, model)
    check_bones(preset, target)
    # The fit measures the target posed at neutral: a rig Blender does not evaluate keeps
    # its old pose and matrices, and would be fitted to those (nothing in fit_source shows it).
    rig.check_evaluated(target, "rig to fit", view_layer=context.view_layer)
    bones = preset.posed_bones()
    frame = body_frame(target, preset, model, context.scene)
    snap = _snapshot(target, bones)
    had_q = target.get(TARGET_Q_PROPERTY)
    try:
        points = _posed_points(target, preset, model, model.neutral, context, frame)
    finally:
        _restore(target, bones, snap)
        if had_q is None:
            target.pop(TARGET_Q_PROPERTY, None)
        else:
            target[TARGET_Q_PROPERTY] = had_q
        context.view_layer.update()
    fitted = fit_model_json(model, preset, points)
    try:
        reachpose.Model.from_json(fitted)
    except ValueError as err:
        raise RetargetError(f"the model fitted to '{target.name}' is invalid: {err}") from err
    target[FITTED_PROPERTY] = fitted
    target[BODY_AXES_PROPERTY] = frame.axes.ravel().tolist()
    target[METRES_PER_UNIT_PROPERTY] = frame.metres_per_unit
    target[FITTED_OFFSETS_PROPERTY] = json.dumps(frame.offsets)
    target[FITTED_FROM_PROPERTY] = fit_source(target, preset, model, context.scene)
    return fitted


def fit_source(target, preset: Preset, model, scene=None) -> str:
    """A digest of what fitting `model` to `target` through `preset` reads: the model, the
    preset, the target's scale in `scene` (the context's by default) and the rest pose of
    the bones the preset names (head, orientation, length)."""
    digest = hashlib.sha256()
    digest.update(model.to_json().encode())
    digest.update(repr(preset).encode())
    # The object scaled since (to 6 digits: a turn alone moves the float32 scale in the 8th).
    digest.update(f"{metres_per_unit(target, scene):.6g}".encode())
    for name in preset.bones():
        bone = target.data.bones[name]
        rest = np.append(np.array(bone.matrix_local, dtype=np.float64).ravel(), bone.length)
        digest.update(np.round(rest, 7).tobytes())
    return digest.hexdigest()


def fitted_model(target, preset: Preset, model, scene=None):
    """The model fit() stored on the target for `model` and this preset, or None when it
    has none or the one it has was made from another model, preset or rest pose (another
    human posed this rig, or its bones were edited since)."""
    import reachpose

    if FITTED_PROPERTY not in target or target.get(FITTED_FROM_PROPERTY) != fit_source(target, preset, model, scene):
        return None
    return reachpose.Model.from_json(target[FITTED_PROPERTY])
