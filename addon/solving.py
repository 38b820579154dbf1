"""One solve of a rig: targets from the scene -> engine -> pose. Shared by the solve and
bake operators and live mode, so they cannot drift apart."""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np

from . import frames, retarget
from . import rig as rigmod

OBJECTIVE_PROPERTY = "reachpose_objective"
"""Custom property on the rig object: the last solve's objective (NaN after a reset)."""
ERRORS_PROPERTY = "reachpose_errors"
"""Custom property on the rig object: the last solve's miss distance per effector (world
distance in the scene, in metres whatever the scene's Unit Scale, double)."""
MESSAGE_PROPERTY = "reachpose_message"
"""Custom property on the rig object: the last solve's message (why it did not converge,
that the posed hands are off its answer; empty when there is none): the operators return
only {'FINISHED'}."""
OFF_TARGET_PROPERTY = "reachpose_off_target"
"""Custom property on the rig object: whether the last solve's posed hands are off its
answer (a bone constraint, a retargeted rig's bones)."""
SOLVE_ERRORS = (rigmod.RigError, retarget.RetargetError, ValueError)
"""What preparing or running a solve raises for bad input: the rig's or the empties' state,
a retarget preset that does not fit the rig posed (or a bone deleted mid-bake), a solve the
engine refuses. The operators and live mode report these, never as a traceback."""
RETARGET_WARNING_MISS = 0.01
"""World distance (m) of a life-size retargeted rig's hand from its empty above which a
converged solve is reported as a warning (scaled with the rig's body): what the preset maps
differs from that rig's bones (a rest pose other than the preset's, constraints). The
presets' measured misses on Rigify's own rigs are below 6 mm."""


@dataclass
class Outcome:
    """What one solve did, as the operators report it and record() stores it."""

    status: str
    q: np.ndarray
    errors: dict[str, float] = field(default_factory=dict)
    """Per effector: the world distance (m) from the hand to its target (see posed_misses)."""
    message: str | None = None
    objective: float = float("nan")
    off_target: bool = False
    """The posed rig's hands are not where the solve's answer puts them (a retargeted rig
    whose bones differ from its preset, a bone constraint, an empty moving with the rig)."""

    @property
    def miss(self) -> float:
        """The largest miss distance, metres in world space."""
        return max(self.errors.values(), default=0.0)

    @property
    def reached(self) -> bool:
        return self.status == "converged" and not self.off_target

    def describe(self) -> str:
        per_hand = ", ".join(f"{name} {1000.0 * err:.1f} mm" for name, err in self.errors.items())
        text = f"{self.status}; miss {per_hand}" if per_hand else self.status
        return f"{text} ({self.message})" if self.message else text


def locked_dofs(rig) -> list[str]:
    return [dof.name for dof in rig.reachpose.dofs if dof.locked]


OFF_POSTURE = 1e-4
"""Model-frame distance (m) of a posed hand bone's tail from where the solved posture puts
the hand, above which the rig is reported off its targets: something moves the bones
after they are posed (a constraint) or the targets move with them (an empty parented to
the rig's own bones). Single-precision bone matrices stay below 1e-5."""


def posed_misses(rig, rig_data, solution, targets: dict, context) -> tuple[dict[str, float], str | None]:
    """Each hand's miss in metres: the world distance the user sees (on a scaled rig, the
    scaled distance; in a scene of another Unit Scale, converted from its units),
    and why, if the posed hand bones' tails are not where the solved posture puts them
    (None when they are). Where they are, the misses are the solve's own, carried to
    world in double precision (the bones' matrices are single precision: 3e-7 m of
    noise on a 5e-6 m miss); where not, the tails' own distances to the empties."""
    context.view_layer.update()
    tails = rigmod.effector_tails(rig, rig_data.specs)
    matrix = rigmod.model_frame_matrix(rig)
    per_metre = rigmod.units_per_metre(context.scene)
    solved, measured, off, moved = {}, {}, [], []
    for name, target in targets.items():
        reached = np.asarray(solution.reached[name], dtype=np.float64)
        miss = reached - np.asarray(target, dtype=np.float64)
        solved[name] = float(np.linalg.norm(frames.model_vector_to_world(matrix, miss))) / per_metre
        empty = np.array(rigmod.target_empty(rig, name, context.view_layer).matrix_world.translation)
        measured[name] = float(np.linalg.norm(tails[name] - empty)) / per_metre
        if np.linalg.norm(frames.world_point_to_model(matrix, tails[name]) - reached) > OFF_POSTURE:
            off.append(name)
        if np.linalg.norm(frames.world_point_to_model(matrix, empty) - target) > OFF_POSTURE:
            moved.append(name)
    if not off and not moved:
        return solved, None
    causes = []
    if off:
        constrained = ", ".join(rigmod.constrained_bones(rig)) or "none found"
        causes.append(f"the posed {' and '.join(off)} are not where the solve put them (bone constraints: {constrained})")
    if moved:
        causes.append(f"the target empties of {' and '.join(moved)} moved when the rig was posed (parented to its bones?)")
    return measured, f"'{rig.name}': {'; '.join(causes)}"


def prepare(rig, context=None, targets: dict | None = None):
    """Everything a solve needs from the scene, checked before anything changes.
    `targets`: read_targets' answer for this rig and view layer just before (live mode's),
    not read again."""
    view_layer = (context or bpy.context).view_layer
    rig_data = rigmod.compiled(rig)
    rigmod.check_bones(rig, rig_data.specs)
    rigmod.check_unscaled(rig, rig_data.specs)
    rigmod.check_evaluated(rig, "rig", view_layer=view_layer)  # its matrix_world places the model frame
    rigmod.check_placement(rig)
    if targets is None:
        targets = rigmod.read_targets(rig, rig_data.model, view_layer)
    return rig_data, targets


FAR_MOVE = 0.05
"""How far (metres, in the model) a target may lie from where the last posture holds its
hand for a solve asked to `reconsider` to keep a warm start's answer alone: beyond it the
targets are also solved from neutral, and the better answer kept. A warm start follows the
local optimum it starts in; from paper set 2's posture, set 3's warm answer raised the right
elbow at twice the objective of the cold one."""


def _reconsidered(model, targets: dict, initial, locked, solution):
    """`solution`, or the cold solve's answer when a target moved beyond FAR_MOVE from the
    warm start `initial` and that answer is better: converged where `solution` is not, or
    converged lower. Locked joints need the warm start (they are held at its angles)."""
    if initial is None or locked:
        return solution
    held = model.forward(initial)
    if max(float(np.linalg.norm(np.asarray(t) - held[e])) for e, t in targets.items()) <= FAR_MOVE:
        return solution
    cold = model.solve(targets=targets)
    if cold.status != "converged":
        return solution
    if solution.status != "converged" or cold.objective < solution.objective:
        return cold
    return solution


def _solve_model(model, targets: dict, initial, locked, reconsider: bool):
    """The engine's answer for `targets` from `initial` with `locked` held, reconsidered
    after a far move if asked (see _reconsidered)."""
    solution = model.solve(targets=targets, initial=initial, locked=locked or None)
    return _reconsidered(model, targets, initial, locked, solution) if reconsider else solution


def solve_rig(
    rig,
    *,
    warm_start: bool = True,
    initial: np.ndarray | None = None,
    context=None,
    targets: dict | None = None,
    reconsider: bool = False,
) -> Outcome:
    """Solves the rig for its target empties and poses it (no keys). `targets`: see prepare.
    `reconsider`: after a warm start from the stored posture, see _reconsidered (a Solve
    click; not a bake's or live mode's frames, which follow their optimum).

    Raises RigError (missing empty or bone; nothing changed) or ValueError from the engine.
    """
    context = context or bpy.context
    rig_data, targets = prepare(rig, context, targets)
    model = rig_data.model
    locked = locked_dofs(rig)
    if initial is None and (warm_start or locked):
        # Locked joints are held at their current angle, so they need the current posture.
        initial = rigmod.stored_q(rig, model)
    solution = _solve_model(model, targets, initial, locked, reconsider)
    rigmod.apply_pose(rig, rig_data, solution.q, checked=True)  # prepare checked the bones
    errors, off_posture = posed_misses(rig, rig_data, solution, targets, context)
    outcome = Outcome(
        solution.status,
        np.array(solution.q),
        errors,
        off_posture or solution.message,
        float(solution.objective),
        off_target=off_posture is not None,
    )
    record(rig, outcome, context.scene)
    return outcome


def record(rig, outcome: Outcome, scene=None) -> None:
    """Stores the outcome on the rig: status and misses for the panel (in the units of
    `scene`, the context's by default), objective and per-effector misses as custom
    properties."""
    settings = rig.reachpose
    settings.status = outcome.status
    # Length properties hold scene units (Blender shows them by the Unit Scale).
    per_metre = rigmod.units_per_metre(scene)
    settings.miss_right = outcome.errors.get("right_hand", 0.0) * per_metre
    settings.miss_left = outcome.errors.get("left_hand", 0.0) * per_metre
    # Full precision for scripts (the FloatProperties above are single precision).
    rig[OBJECTIVE_PROPERTY] = outcome.objective
    rig[ERRORS_PROPERTY] = {name: float(err) for name, err in outcome.errors.items()}
    rig[MESSAGE_PROPERTY] = outcome.message or ""
    rig[OFF_TARGET_PROPERTY] = bool(outcome.off_target)


# --- posing another armature through a retarget preset ---------------------------------

@dataclass
class RetargetJob:
    """A solve for another armature: checked (bones, preset, fitted model) before anything changes."""

    rig: object  # the reachpose rig whose target empties are read
    target: object
    preset: object
    model: object


def prepare_retarget(context, rig, target_name: str | None = None, preset_name: str | None = None) -> RetargetJob | None:
    """The retarget job of a solve or bake: from the operator's names, else the rig's
    'Pose another rig' setting; None when neither asks for one. Fits (and stores) the
    rig's model on the target when the target has no fit of that model through this preset
    to its bones as they are now."""
    settings = rig.reachpose
    if target_name:
        target = bpy.data.objects.get(target_name)
        if target is None:
            raise rigmod.RigError(f"no object named '{target_name}' to pose")
    else:
        target = settings.retarget_rig
        if target is None:
            return None
    preset = retarget.load_preset(preset_name or settings.retarget_preset or retarget.DEFAULT_PRESET)
    retarget.check_bones(preset, target)
    rigmod.check_editable(target, "rig to pose")
    # Its matrix_world places its model frame.
    rigmod.check_evaluated(target, "rig to pose", view_layer=context.view_layer)
    human_model = rigmod.compiled(rig).model
    model = retarget.fitted_model(target, preset, human_model, context.scene)
    if model is None:
        retarget.fit(context, target, preset, human_model)
        model = retarget.fitted_model(target, preset, human_model, context.scene)
    retarget.check_model(preset, model)
    rigmod.read_targets(rig, rigmod.compiled(rig).model, context.view_layer)  # the empties exist
    return RetargetJob(rig, target, preset, model)


def solve_retarget(
    job: RetargetJob,
    *,
    warm_start: bool = True,
    initial: np.ndarray | None = None,
    context=None,
    reconsider: bool = False,
) -> Outcome:
    """Solves the fitted model for the rig's empties (in the target's frame), poses the
    target. `reconsider`: as solve_rig's."""
    context = context or bpy.context
    model = job.model
    targets, empties = {}, {}
    for effector in rigmod.wanted_effectors(job.rig, model):
        empties[effector] = rigmod.target_empty(job.rig, effector, context.view_layer)
        targets[effector] = retarget.world_to_target_model(job.target, job.preset, empties[effector].matrix_world.translation)
    locked = locked_dofs(job.rig)
    if initial is None and (warm_start or locked):
        stored = np.asarray(job.target.get(retarget.TARGET_Q_PROPERTY, []), dtype=np.float64)
        initial = stored if stored.shape == (model.dof_count,) else None
    solution = _solve_model(model, targets, initial, locked, reconsider)
    retarget.apply_pose(job.target, job.preset, model, solution.q)
    # The misses are the posed rig's own: its hand bones' tails to the empties, in the scene
    # (the fitted model's answer is exact only where the rig's bones do what the preset maps).
    context.view_layer.update()
    tails = retarget.effector_points(job.target, job.preset)
    per_metre = rigmod.units_per_metre(context.scene)
    errors = {
        e: float(np.linalg.norm(tails[e] - np.asarray(empties[e].matrix_world.translation))) / per_metre
        for e in targets
    }
    # A rig scaled up misses by as much more (Rigify's spine: 5.8 mm at life size).
    warning_miss = RETARGET_WARNING_MISS * _body_scale(job)
    off_target = solution.status == "converged" and max(errors.values(), default=0.0) > warning_miss
    message = solution.message
    if off_target:
        message = (
            f"'{job.target.name}' posed through preset {job.preset.name} misses by more than "
            f"{1000 * warning_miss:.0f} mm: its bones differ from what the preset maps "
            f"(a rest pose other than the one the preset was made for, constraints)"
        )
    outcome = Outcome(solution.status, np.array(solution.q), errors, message, off_target=off_target)
    record(job.rig, outcome, context.scene)
    return outcome


def _body_scale(job: RetargetJob) -> float:
    """The size of the body fitted to the target over the human's own (its neutral hands'
    distances from the origin): 2 for a rig scaled 2 in the scene."""
    human = rigmod.compiled(job.rig).model
    fitted_hands, own_hands = job.model.forward(job.model.neutral), human.forward(human.neutral)
    ratios = [
        np.linalg.norm(fitted_hands[e]) / np.linalg.norm(own_hands[e])
        for e in fitted_hands
        if e in own_hands and np.linalg.norm(own_hands[e]) > 0.0
    ]
    return float(np.mean(ratios)) if ratios else 1.0


# --- either kind -----------------------------------------------------------------------

def solve(
    rig,
    job: RetargetJob | None,
    *,
    warm_start: bool = True,
    initial: np.ndarray | None = None,
    context=None,
    targets: dict | None = None,
    reconsider: bool = False,
) -> Outcome:
    """The solve of a solve or bake step: of the retarget job when there is one (see
    prepare_retarget), else of the rig itself. `context`: anything with the `scene` and
    `view_layer` to read, check and update (bpy.context by default; live mode's handlers
    pass the scene they were called for). `targets`: the rig's own, as prepare takes them
    (a retarget job reads the empties itself). `reconsider`: see solve_rig."""
    if job is not None:
        return solve_retarget(job, warm_start=warm_start, initial=initial, context=context, reconsider=reconsider)
    return solve_rig(rig, warm_start=warm_start, initial=initial, context=context, targets=targets, reconsider=reconsider)


def keyed(rig, job: RetargetJob | None) -> tuple[object, set[str]]:
    """The object `key` keys and the F-curve data paths it keys there."""
    if job is not None:
        return job.target, retarget.keyed_paths(job.target, job.preset)
    return rig, rigmod.keyed_paths(rig, rigmod.compiled(rig).specs)


def key(rig, job: RetargetJob | None, frame: float, fast: bool = False) -> None:
    """Keys on `frame` what `solve` posed: the job's target bones, else the rig's (fast: a
    bake's, see rig.key_channels)."""
    if job is not None:
        rigmod.key_channels(job.target, retarget.keyed_channels(job.target, job.preset), frame, fast)
    else:
        rigmod.key_channels(rig, rigmod.keyed_channels(rig, rigmod.compiled(rig).specs), frame, fast)
