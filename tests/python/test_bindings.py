"""Tests of the `reachpose` Python bindings (rust/reachpose-py), against the built wheel.

Set up with tests/python/setup_env.sh, then run `.venv/bin/python -m pytest tests/python`.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
import reachpose

# The paper's three target sets (rust/reachpose/src/paper.rs), centimetres, frame 0.
PAPER_TARGETS_CM: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = [
    ((-41.7, -4.3, 38.7), (39.1, -4.4, 40.1)),
    ((-65.3, 44.7, -41.0), (39.4, -5.2, 40.6)),
    ((-41.3, 44.5, 60.9), (-36.4, 44.4, 63.8)),
]
REACH_TOLERANCE_M = 1e-5
RIGHT_CM, LEFT_CM = PAPER_TARGETS_CM[0]
RIGHT_M = tuple(v / 100 for v in RIGHT_CM)
LEFT_M = tuple(v / 100 for v in LEFT_CM)


@pytest.fixture(scope="module")
def model() -> reachpose.Model:
    return reachpose.Model.default()


@pytest.fixture(scope="module")
def paper_solution(model: reachpose.Model) -> reachpose.Solution:
    return model.solve(right=RIGHT_CM, left=LEFT_CM, unit="cm")


def default_model_file() -> dict[str, Any]:
    document: dict[str, Any] = json.loads(reachpose.Model.default().to_json())
    return document


def within_limits(model: reachpose.Model, q: npt.NDArray[np.float64]) -> bool:
    limits = model.dof_limits
    return bool(np.all(q >= limits[:, 0]) and np.all(q <= limits[:, 1]))


# ---------------------------------------------------------------------------------------
# The package and its models
# ---------------------------------------------------------------------------------------


def test_package_exports_and_error_hierarchy() -> None:
    assert isinstance(reachpose.__version__, str) and reachpose.__version__
    assert reachpose.DEFAULT_TOLERANCE == pytest.approx(1e-5)
    assert issubclass(reachpose.ReachposeError, ValueError)
    assert issubclass(reachpose.ModelError, reachpose.ReachposeError)
    assert issubclass(reachpose.SolveError, reachpose.ReachposeError)


def test_native_module_is_the_stable_abi_build() -> None:
    native_file = Path(reachpose._native.__file__)
    assert native_file.name.endswith(".abi3.so"), native_file.name


def test_default_model_properties(model: reachpose.Model) -> None:
    assert model.name == "santos30_m50"
    assert model.dof_count == 30 == len(model.dof_names)
    assert len(set(model.dof_names)) == model.dof_count
    assert model.effector_names == ["right_hand", "left_hand"]
    limits = model.dof_limits
    assert limits.shape == (model.dof_count, 2) and limits.dtype == np.float64
    assert np.all(limits[:, 0] <= limits[:, 1])
    neutral = model.neutral
    assert neutral.shape == (model.dof_count,) and neutral.dtype == np.float64
    assert within_limits(model, neutral)
    parents = model.frame_parents
    assert len(parents) == len(model.frame_names) == len(model.frame_dofs)
    assert parents[0] is None
    assert all(p is not None and p < i for i, p in enumerate(parents) if i > 0)
    driven = sorted(d for d in model.frame_dofs if d is not None)
    assert driven == list(range(model.dof_count))
    assert all(f in model.frame_names for f in model.effector_frames)
    assert model.effector_points.shape == (2, 3)
    assert "santos30_m50" in repr(model) and "30" in repr(model)


def test_builtin_models(model: reachpose.Model) -> None:
    names = reachpose.Model.builtin_names()
    assert names[0] == "m50" and set(names) >= {"m50", "f05", "m95"}
    assert reachpose.Model.builtin("m50").to_json() == model.to_json()
    for name in names:
        other = reachpose.Model.builtin(name)
        assert other.dof_count == 30
        assert other.effector_names == model.effector_names


def test_unknown_builtin_raises_with_the_engine_message() -> None:
    with pytest.raises(reachpose.ModelError) as raised:
        reachpose.Model.builtin("m51")
    assert str(raised.value) == 'unknown built-in model "m51"; built-in models are m50, f05, m95'


def test_model_file_round_trip(tmp_path: Path, model: reachpose.Model) -> None:
    path = tmp_path / "model.json"
    path.write_text(model.to_json())
    from_path = reachpose.Model.from_file(path)
    from_str = reachpose.Model.from_file(str(path))
    from_text = reachpose.Model.from_json(model.to_json())
    for loaded in (from_path, from_str, from_text):
        assert loaded.to_json() == model.to_json()
        assert loaded.dof_names == model.dof_names


def test_malformed_model_file_raises_with_path_and_engine_message(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{"format": "reachpose-model/1", "name": ')
    with pytest.raises(ValueError) as raised:
        reachpose.Model.from_file(path)
    message = str(raised.value)
    assert isinstance(raised.value, reachpose.ModelError)
    assert message.startswith(f"{path}: model file is not valid reachpose-model/1 JSON:")


def test_invalid_model_raises_the_engine_validation_message(tmp_path: Path) -> None:
    document = default_model_file()
    first_dof = document["dofs"][0]
    first_dof["lower"], first_dof["upper"] = 1.0, -1.0
    path = tmp_path / "reversed.json"
    path.write_text(json.dumps(document))
    expected = f'dof "{first_dof["name"]}": lower limit 1 is above upper limit -1'
    with pytest.raises(reachpose.ModelError) as from_file:
        reachpose.Model.from_file(path)
    assert str(from_file.value) == f"{path}: {expected}"
    with pytest.raises(reachpose.ModelError) as from_json:
        reachpose.Model.from_json(json.dumps(document))
    assert str(from_json.value) == expected


def test_wrong_model_format_raises() -> None:
    document = default_model_file()
    document["format"] = "reachpose-model/0"
    with pytest.raises(ValueError, match=r'model format is "reachpose-model/0"'):
        reachpose.Model.from_json(json.dumps(document))


def test_missing_model_file_is_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="cannot read model file"):
        reachpose.Model.from_file(tmp_path / "absent.json")


# ---------------------------------------------------------------------------------------
# Solving one target set
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("target_set", range(3), ids=["set1", "set2", "set3"])
def test_paper_target_sets_are_reached_within_limits(
    model: reachpose.Model, target_set: int
) -> None:
    right_cm, left_cm = PAPER_TARGETS_CM[target_set]
    solution = model.solve(right=right_cm, left=left_cm, unit="cm")
    assert solution.status == "converged", solution
    assert solution.message is None
    assert set(solution.errors) == {"right_hand", "left_hand"}
    for name, target_cm in (("right_hand", right_cm), ("left_hand", left_cm)):
        target = np.array(target_cm) / 100
        np.testing.assert_array_equal(solution.targets[name], target)
        miss = np.linalg.norm(solution.reached[name] - target)
        assert miss <= REACH_TOLERANCE_M
        assert solution.errors[name] == pytest.approx(miss, abs=1e-12)
    assert solution.q.shape == (model.dof_count,) and solution.q.dtype == np.float64
    assert within_limits(model, solution.q)
    assert solution.objective > 0
    assert solution.iterations > 0 and solution.evaluations > 0
    assert solution.solve_time_us > 0


def test_solution_repr_is_readable(paper_solution: reachpose.Solution) -> None:
    text = repr(paper_solution)
    assert text.startswith("Solution(status='converged', objective=")
    assert "'right_hand': " in text and "'left_hand': " in text


def test_forward_of_solution_equals_reached(
    model: reachpose.Model, paper_solution: reachpose.Solution
) -> None:
    positions = model.forward(paper_solution.q)
    assert set(positions) == set(model.effector_names)
    for name, reached in paper_solution.reached.items():
        assert positions[name].shape == (3,)
        np.testing.assert_allclose(positions[name], reached, rtol=0, atol=1e-12)


def test_unit_cm_and_mm_equal_metres(model: reachpose.Model) -> None:
    in_metres = model.solve(right=RIGHT_M, left=LEFT_M)
    # Centimetres are divided by 100, exactly as RIGHT_M was made: the same solve.
    in_cm = model.solve(right=RIGHT_CM, left=LEFT_CM, unit="cm")
    np.testing.assert_array_equal(in_cm.q, in_metres.q)
    assert in_cm.errors == in_metres.errors and in_cm.status == in_metres.status
    # Millimetres may differ from metres in the last bit of a target, so the solver's
    # path (not its answer) may differ.
    in_mm = model.solve(
        right=tuple(v * 10 for v in RIGHT_CM), left=tuple(v * 10 for v in LEFT_CM), unit="mm"
    )
    for name in in_metres.targets:
        np.testing.assert_allclose(in_mm.targets[name], in_metres.targets[name], atol=1e-15)
    assert in_mm.status == "converged"
    np.testing.assert_allclose(in_mm.q, in_metres.q, atol=1e-6)
    assert in_mm.objective == pytest.approx(in_metres.objective, rel=1e-6)
    # The errors are metres whatever the input unit.
    assert max(in_mm.errors.values()) <= REACH_TOLERANCE_M


def test_unknown_unit_raises(model: reachpose.Model) -> None:
    with pytest.raises(ValueError, match=r'unit must be "m", "cm" or "mm"; got "inch"'):
        model.solve(right=RIGHT_M, unit="inch")  # type: ignore[arg-type]


def test_one_hand_leaves_the_other_free(model: reachpose.Model) -> None:
    solution = model.solve(right=RIGHT_M)
    assert solution.status == "converged"
    assert set(solution.errors) == {"right_hand"}
    assert set(solution.reached) == {"right_hand"} == set(solution.targets)


def test_no_targets_gives_the_neutral_posture(model: reachpose.Model) -> None:
    solution = model.solve()
    assert solution.status == "converged"
    np.testing.assert_array_equal(solution.q, model.neutral)
    assert solution.errors == {} and solution.objective == pytest.approx(0.0, abs=1e-12)


def test_targets_dict_is_the_same_as_the_shorthands(model: reachpose.Model) -> None:
    shorthand = model.solve(right=RIGHT_M, left=LEFT_M)
    by_name = model.solve(targets={"right_hand": RIGHT_M, "left_hand": LEFT_M})
    mixed = model.solve(right=RIGHT_M, targets={"left_hand": LEFT_M})
    for other in (by_name, mixed):
        np.testing.assert_array_equal(other.q, shorthand.q)
        assert other.errors == shorthand.errors


def test_array_likes_of_any_real_dtype_are_accepted(model: reachpose.Model) -> None:
    reference = model.solve(right=RIGHT_M)
    for right in (list(RIGHT_M), np.array(RIGHT_M), np.array(RIGHT_M, dtype=np.float32)):
        solution = model.solve(right=right)
        assert solution.status == "converged"
        np.testing.assert_allclose(
            solution.targets["right_hand"], reference.targets["right_hand"], atol=1e-7
        )
    integer_cm = model.solve(right=np.array([-40, 0, 40], dtype=np.int32), unit="cm")
    np.testing.assert_array_equal(integer_cm.targets["right_hand"], [-0.4, 0.0, 0.4])


def test_same_effector_twice_raises(model: reachpose.Model) -> None:
    with pytest.raises(ValueError, match=r'end-effector "right_hand" is given two targets'):
        model.solve(right=RIGHT_M, targets={"right_hand": RIGHT_M})


def test_unknown_target_effector_raises(model: reachpose.Model) -> None:
    with pytest.raises(
        ValueError,
        match=r'has no end-effector "head"; its end-effectors are "right_hand", "left_hand"',
    ):
        model.solve(targets={"head": (0.0, 0.5, 0.2)})


def test_shorthand_on_a_model_without_that_hand_raises() -> None:
    document = default_model_file()
    for effector in document["end_effectors"]:
        effector["name"] = {"right_hand": "r_grip", "left_hand": "l_grip"}[effector["name"]]
    renamed = reachpose.Model.from_json(json.dumps(document))
    with pytest.raises(
        ValueError, match=r'right: model "santos30_m50" has no end-effector "right_hand"'
    ):
        renamed.solve(right=RIGHT_M)
    with pytest.raises(ValueError, match=r'left: .* has no end-effector "left_hand"'):
        reachpose.solve_batch(renamed, left=np.array([LEFT_M]))
    solution = renamed.solve(targets={"r_grip": RIGHT_M})
    assert solution.status == "converged" and set(solution.errors) == {"r_grip"}


def test_nan_target_raises_the_engine_message(model: reachpose.Model) -> None:
    with pytest.raises(reachpose.SolveError) as raised:
        model.solve(right=(np.nan, 0.0, 0.3))
    assert str(raised.value) == 'target for "right_hand": x is not a finite number (NaN)'
    with pytest.raises(ValueError, match=r'"left_hand": z is not a finite number \(inf\)'):
        model.solve(left=(0.3, 0.0, np.inf))
    # Finite but absurd: every squared miss would overflow.
    with pytest.raises(ValueError, match=r'"right_hand": y = 1e300 m is farther out'):
        model.solve(right=(0.3, 1e300, 0.3))
    far_row = r'^row 1: target for "right_hand": y = 1e300 m is farther out'
    with pytest.raises(ValueError, match=far_row):
        reachpose.solve_batch(model, right=np.array([RIGHT_M, (0.3, 1e300, 0.3)]))


@pytest.mark.parametrize(
    ("right", "expected"),
    [
        ((0.1, 0.2), r"right must be one point \(x, y, z\) of shape \(3,\); got shape \(2,\)"),
        ([[0.1, 0.2, 0.3]], r"of shape \(3,\); got shape \(1, 3\)"),
        (0.3, r"of shape \(3,\); got shape \(\)"),
        ("abc", r"right must be an array of real numbers"),
        (("a", "b", "c"), r"right must be an array of real numbers"),
        ({"x": 1}, r"right must be an array of real numbers"),
        ([0.1, [0.2], 0.3], r"right must be an array of real numbers"),
    ],
)
def test_malformed_point_raises(model: reachpose.Model, right: Any, expected: str) -> None:
    with pytest.raises(ValueError, match=expected):
        model.solve(right=right)


def test_malformed_targets_argument_raises(model: reachpose.Model) -> None:
    with pytest.raises(ValueError, match="targets must be a dict"):
        model.solve(targets=[("right_hand", RIGHT_M)])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="targets must be a dict of end-effector name"):
        model.solve(targets={1: RIGHT_M})  # type: ignore[dict-item]
    with pytest.raises(ValueError, match=r'targets\["left_hand"\] must be one point'):
        model.solve(targets={"left_hand": (1.0, 2.0)})


def test_initial_posture_warm_start_and_wrong_length(
    model: reachpose.Model, paper_solution: reachpose.Solution
) -> None:
    warm = model.solve(right=RIGHT_CM, left=LEFT_CM, unit="cm", initial=paper_solution.q)
    assert warm.status == "converged"
    assert warm.objective == pytest.approx(paper_solution.objective, rel=1e-3)
    with pytest.raises(reachpose.SolveError) as raised:
        model.solve(right=RIGHT_M, initial=np.zeros(5))
    assert str(raised.value) == "initial posture has 5 values; the model has 30 dofs"
    bad = model.neutral.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match=r"initial posture: dof .* is not a finite number"):
        model.solve(right=RIGHT_M, initial=bad)
    with pytest.raises(ValueError, match=r"initial must be one-dimensional; got shape \(2, 30\)"):
        model.solve(right=RIGHT_M, initial=np.zeros((2, 30)))


def test_locked_dofs_stay_at_their_start(model: reachpose.Model) -> None:
    free = model.solve(right=RIGHT_M)
    # Lock the dofs that moved most when free: the answer must change and hold them.
    moved = np.argsort(-np.abs(free.q - model.neutral))[:2]
    names = [model.dof_names[i] for i in moved]
    by_name = model.solve(right=RIGHT_M, locked=names)
    by_index = model.solve(right=RIGHT_M, locked=[int(i) for i in moved])
    for solution in (by_name, by_index):
        np.testing.assert_array_equal(solution.q[moved], model.neutral[moved])
        assert solution.objective >= free.objective - 1e-9
    np.testing.assert_array_equal(by_name.q, by_index.q)


@pytest.mark.parametrize(
    ("locked", "expected"),
    [
        ([99], r"locked dof index 99 is out of range \(the model has 30 dofs\)"),
        ([-1], r"locked: dof index -1 is negative"),
        (["no_such_dof"], r'locked: the model has no dof "no_such_dof"'),
        ("spine_1", r"locked must be a list of dof names"),
        ([1.5], r"locked must be a list of dof names"),
        ([False, True], r"locked: False is a bool; give dof names or indices"),
    ],
)
def test_bad_locked_raises(model: reachpose.Model, locked: Any, expected: str) -> None:
    with pytest.raises(ValueError, match=expected):
        model.solve(right=RIGHT_M, locked=locked)


def test_tolerance(model: reachpose.Model) -> None:
    loose = model.solve(right=RIGHT_M, left=LEFT_M, tolerance=1e-3)
    assert loose.status == "converged" and max(loose.errors.values()) <= 1e-3
    with pytest.raises(
        reachpose.SolveError,
        match=r"tolerance must be a positive finite number of metres \(got -1\)",
    ):
        model.solve(right=RIGHT_M, tolerance=-1.0)


def test_fast_solver_agrees_with_the_reference(
    model: reachpose.Model, paper_solution: reachpose.Solution
) -> None:
    fast = model.solve(right=RIGHT_CM, left=LEFT_CM, unit="cm", solver="fast")
    assert fast.status == "converged"
    assert max(fast.errors.values()) <= REACH_TOLERANCE_M
    assert fast.objective == pytest.approx(paper_solution.objective, rel=1e-4)
    with pytest.raises(ValueError, match=r'unknown solver "slow"; solvers are "reference", "fast"'):
        model.solve(right=RIGHT_M, solver="slow")  # type: ignore[arg-type]


def test_fewer_starts_answer_sooner_and_never_lower(model: reachpose.Model) -> None:
    default = model.solve(right=RIGHT_CM, left=LEFT_CM, unit="cm")
    single = model.solve(right=RIGHT_CM, left=LEFT_CM, unit="cm", starts=1)
    assert reachpose.DEFAULT_STARTS == 8
    assert single.status == "converged"
    assert max(single.errors.values()) <= REACH_TOLERANCE_M
    assert default.objective <= single.objective * (1 + 1e-12)
    assert single.iterations < default.iterations
    batch = reachpose.solve_batch(
        model, right=[RIGHT_M, RIGHT_M], left=[LEFT_M, LEFT_M], starts=1
    )
    assert list(batch["iterations"]) == [single.iterations] * 2
    for starts in (0, -3):
        with pytest.raises(ValueError, match=rf"starts must be at least 1 \(got {starts}\)"):
            model.solve(right=RIGHT_M, starts=starts)
        with pytest.raises(ValueError, match=rf"starts must be at least 1 \(got {starts}\)"):
            reachpose.solve_batch(model, right=[RIGHT_M], starts=starts)


# ---------------------------------------------------------------------------------------
# Kinematics
# ---------------------------------------------------------------------------------------


def test_forward_rejects_bad_postures(model: reachpose.Model) -> None:
    with pytest.raises(ValueError, match=r'q has 29 values; model "santos30_m50" has 30 dofs'):
        model.forward(np.zeros(29))
    with pytest.raises(ValueError, match=r"q must be one posture \(n,\) or postures \(N, n\); got 3 dimensions"):
        model.forward(np.zeros((1, 1, 30)))
    q = model.neutral.copy()
    q[7] = np.inf
    with pytest.raises(
        ValueError, match=rf'q\[7\] \(dof "{model.dof_names[7]}"\) is not a finite number \(inf\)'
    ):
        model.forward(q)
    with pytest.raises(ValueError, match=r"q has 3 values"):
        model.frame_transforms([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="q must be an array of real numbers"):
        model.forward(["a"] * 30)


def test_forward_accepts_lists(model: reachpose.Model) -> None:
    from_list = model.forward(list(model.neutral))
    from_array = model.forward(model.neutral)
    for name in model.effector_names:
        np.testing.assert_array_equal(from_list[name], from_array[name])


def test_frame_transforms_are_rigid_and_carry_the_effectors(
    model: reachpose.Model, paper_solution: reachpose.Solution
) -> None:
    q = paper_solution.q
    transforms = model.frame_transforms(q)
    assert transforms.shape == (len(model.frame_names), 4, 4)
    assert transforms.dtype == np.float64
    rotations = transforms[:, :3, :3]
    identity = np.broadcast_to(np.eye(3), rotations.shape)
    np.testing.assert_allclose(rotations @ rotations.transpose(0, 2, 1), identity, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rotations), 1.0, atol=1e-12)
    np.testing.assert_array_equal(
        transforms[:, 3, :], np.tile([0.0, 0.0, 0.0, 1.0], (len(transforms), 1))
    )
    # Each end-effector is a point fixed in its frame; the hands' frames are the last
    # ones of their chains.
    positions = model.forward(q)
    for name, frame, point in zip(
        model.effector_names, model.effector_frames, model.effector_points
    ):
        index = model.frame_names.index(frame)
        assert index not in model.frame_parents, f"{frame} should end its chain"
        carried = transforms[index] @ np.append(point, 1.0)
        np.testing.assert_allclose(carried[:3], positions[name], rtol=0, atol=1e-12)
    # A parent's transform times the child's local transform is the child's: rebuilt
    # from the neutral posture, a frame whose joint did not move keeps its local offset.
    neutral = model.frame_transforms(model.neutral)
    for child, parent in enumerate(model.frame_parents):
        if parent is not None and model.frame_dofs[child] is None:
            local_neutral = np.linalg.inv(neutral[parent]) @ neutral[child]
            local_now = np.linalg.inv(transforms[parent]) @ transforms[child]
            np.testing.assert_allclose(local_now, local_neutral, atol=1e-9)


# ---------------------------------------------------------------------------------------
# Batches
# ---------------------------------------------------------------------------------------


def paper_batch_m() -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The paper's sets plus rows with a free hand (all NaN) each way."""
    right = np.array([r for r, _ in PAPER_TARGETS_CM] + [RIGHT_CM, [np.nan] * 3]) / 100
    left = np.array([l for _, l in PAPER_TARGETS_CM] + [[np.nan] * 3, LEFT_CM]) / 100
    return right, left


def test_solve_batch_equals_individual_solves(model: reachpose.Model) -> None:
    right, left = paper_batch_m()
    batch = reachpose.solve_batch(model, right=right, left=left)
    rows = len(right)
    assert set(batch) == {"q", "status", "objective", "errors", "iterations"}
    assert batch["q"].shape == (rows, model.dof_count) and batch["q"].dtype == np.float64
    assert batch["status"].shape == (rows,)
    assert batch["objective"].shape == (rows,)
    assert batch["errors"].shape == (rows, len(model.effector_names))
    assert batch["iterations"].shape == (rows,)
    right_column = model.effector_names.index("right_hand")
    left_column = model.effector_names.index("left_hand")
    for row in range(rows):
        free_right = bool(np.isnan(right[row]).all())
        free_left = bool(np.isnan(left[row]).all())
        single = model.solve(
            right=None if free_right else right[row], left=None if free_left else left[row]
        )
        status = batch["status"][row]
        assert isinstance(status, str) and status == single.status == "converged"
        np.testing.assert_array_equal(batch["q"][row], single.q)
        assert batch["objective"][row] == single.objective
        assert batch["iterations"][row] == single.iterations
        for column, free, name in (
            (right_column, free_right, "right_hand"),
            (left_column, free_left, "left_hand"),
        ):
            if free:
                assert np.isnan(batch["errors"][row, column])
            else:
                assert batch["errors"][row, column] == single.errors[name]
                assert batch["errors"][row, column] <= REACH_TOLERANCE_M
        assert within_limits(model, batch["q"][row])
    assert (batch["status"] == "converged").all()


def test_solve_batch_thread_count_does_not_change_answers(model: reachpose.Model) -> None:
    right, left = paper_batch_m()
    one = reachpose.solve_batch(model, right=right, left=left, threads=1)
    two = reachpose.solve_batch(model, right=right, left=left, threads=2)
    every_core = reachpose.solve_batch(model, right=right, left=left)
    # Pools are kept between calls, a few sizes: sizes in turn, and one again after the
    # first was let go, answer as one thread does.
    kept = [reachpose.solve_batch(model, right=right, left=left, threads=n) for n in (3, 4, 5, 6, 2)]
    for other in (two, every_core, *kept):
        for key in ("q", "objective", "errors", "iterations"):
            np.testing.assert_array_equal(other[key], one[key])
        assert list(other["status"]) == list(one["status"])


def test_solve_batch_follow_solves_each_row_from_the_answer_before(
    model: reachpose.Model,
) -> None:
    # The right hand moving 1 cm a row, the left one still: frames of one motion.
    steps = np.arange(20)[:, None] * np.array([0.0, 0.01, 0.0])
    right = np.array(RIGHT_M) + steps
    left = np.tile(LEFT_M, (len(right), 1))
    followed = reachpose.solve_batch(model, right=right, left=left, follow=True)
    assert (followed["status"] == "converged").all()
    previous = None
    for row in range(len(right)):
        single = model.solve(right=right[row], left=left[row], initial=previous)
        np.testing.assert_array_equal(followed["q"][row], single.q)
        assert followed["iterations"][row] == single.iterations
        previous = single.q
    # One thread is the only choice; without follow the later rows are solved cold.
    same = reachpose.solve_batch(model, right=right, left=left, follow=True, threads=1)
    np.testing.assert_array_equal(same["q"], followed["q"])
    with pytest.raises(ValueError, match=r"follow=True solves the rows in order on one thread"):
        reachpose.solve_batch(model, right=right, left=left, follow=True, threads=2)
    cold = reachpose.solve_batch(model, right=right, left=left)
    np.testing.assert_array_equal(cold["q"][0], followed["q"][0])
    assert (cold["iterations"][1:] > followed["iterations"][1:]).all()


def test_solve_batch_units_and_one_hand(model: reachpose.Model) -> None:
    right, left = paper_batch_m()
    in_metres = reachpose.solve_batch(model, right=right[:3], left=left[:3])
    in_cm = reachpose.solve_batch(
        model, right=right[:3] * 100, left=(left[:3] * 100).tolist(), unit="cm"
    )
    np.testing.assert_allclose(in_cm["q"], in_metres["q"], atol=1e-9)
    right_only = reachpose.solve_batch(model, right=right[:3], solver="fast")
    assert (right_only["status"] == "converged").all()
    assert np.isnan(right_only["errors"][:, model.effector_names.index("left_hand")]).all()


def test_solve_batch_of_no_rows(model: reachpose.Model) -> None:
    empty = reachpose.solve_batch(model, right=np.zeros((0, 3)))
    assert empty["q"].shape == (0, model.dof_count)
    assert empty["status"].shape == (0,) and empty["errors"].shape == (0, 2)


@pytest.mark.parametrize(
    ("arguments", "expected"),
    [
        ({}, r"solve_batch needs right=, left= or targets="),
        (
            {"right": np.zeros((1, 3)), "targets": {"right_hand": np.zeros((1, 3))}},
            r'targets\["right_hand"\]: end-effector "right_hand" is also given by right=',
        ),
        ({"targets": {"nose": np.zeros((1, 3))}}, r"nose"),
        (
            {"right": np.zeros((4, 2))},
            r"right must have shape \(N, 3\), one target \(x, y, z\) per row; got shape \(4, 2\)",
        ),
        ({"left": np.zeros(3)}, r"left must have shape \(N, 3\).*got shape \(3,\)"),
        (
            {"right": np.zeros((2, 3)), "left": np.zeros((3, 3))},
            r"every target array must have the same number of rows; right has 2, left has 3",
        ),
        (
            {"right": [[0.1, np.nan, 0.3]]},
            r"right\[0\] = \[0.1, NaN, 0.3\] has a non-finite value; a row must be all finite, or all NaN",
        ),
        (
            {"right": np.zeros((2, 3)), "left": [[0, 0, 0], [np.inf, 0, 0]]},
            r"left\[1\] = \[inf, 0.0, 0.0\] has a non-finite value",
        ),
        ({"right": [["a", "b", "c"]]}, r"right must be an array of real numbers"),
        ({"right": np.zeros((1, 3)), "threads": 0}, r"threads must be at least 1 \(got 0\)"),
        ({"right": np.zeros((1, 3)), "unit": "km"}, r"unit must be"),
        ({"right": np.zeros((1, 3)), "solver": "nope"}, r"unknown solver"),
        (
            {"right": np.zeros((1, 3)), "tolerance": 0.0},
            r"tolerance must be a positive finite number",
        ),
    ],
)
def test_solve_batch_bad_input_raises(
    model: reachpose.Model, arguments: dict[str, Any], expected: str
) -> None:
    with pytest.raises(ValueError, match=expected):
        reachpose.solve_batch(model, **arguments)


def _ticks_in_the_middle(call: Callable[[int], Any]) -> tuple[int, float]:
    """How often another Python thread ran in the middle half of `call(size)`, its size
    grown until the call lasts 0.2 s (the code gets faster; the machine may be busy);
    returns the ticks and the call's duration. A call that held the GIL allows none: the
    interpreter could switch threads only before it began or after it ended."""
    size = 150
    while True:
        ticks: list[float] = []
        stop = threading.Event()

        def count_ticks() -> None:
            while not stop.is_set():
                ticks.append(time.perf_counter())
                time.sleep(0.001)

        counter = threading.Thread(target=count_ticks)
        counter.start()
        try:
            started = time.perf_counter()
            call(size)
            finished = time.perf_counter()
        finally:
            stop.set()
            counter.join()
        duration = finished - started
        if duration > 0.2 or size >= 150 * 4**4:
            break
        size *= 4
    middle = [t for t in ticks if started + duration / 4 < t < finished - duration / 4]
    assert duration > 0.05, f"a call of size {size} was too quick to tell"
    return len(middle), duration


def test_solve_batch_releases_the_gil(model: reachpose.Model) -> None:
    """A Python thread keeps running while a single-threaded batch solves."""
    target = np.array(PAPER_TARGETS_CM[2][0]) / 100

    def solve(count: int) -> None:
        batch = reachpose.solve_batch(model, right=np.tile(target, (count, 1)), threads=1)
        assert (batch["status"] == "converged").all()

    ticks, duration = _ticks_in_the_middle(solve)
    assert ticks >= 5, f"{ticks} ticks in the middle of a {duration:.3f} s batch"


@pytest.mark.parametrize("kinematics", ["forward", "frame_transforms"])
def test_kinematics_of_many_postures_release_the_gil(model: reachpose.Model, kinematics: str) -> None:
    """forward and frame_transforms of (N, n) postures held the GIL (200,000 postures: a
    second in which no other Python thread ran)."""
    call = getattr(model, kinematics)
    # Postures per unit of size, so that the largest call _ticks_in_the_middle may make
    # (size 38,400) stays near 300 MB: a frame_transforms posture is 4 KB of output.
    per_size = 10 if kinematics == "forward" else 2

    def run(count: int) -> None:
        assert len(call(np.tile(model.neutral, (count * per_size, 1)))) > 0

    ticks, duration = _ticks_in_the_middle(run)
    assert ticks >= 5, f"{ticks} ticks in the middle of a {duration:.3f} s call"


@pytest.mark.parametrize("export", ["export_gltf", "export_usd"])
def test_exports_release_the_gil(model: reachpose.Model, tmp_path: Path, export: str) -> None:
    """A Python thread keeps running while an animation of many postures is written (the
    release had no test)."""
    suffix = ".glb" if export == "export_gltf" else ".usda"

    def write(count: int) -> None:
        path = tmp_path / f"poses_{count}{suffix}"
        getattr(reachpose, export)(model, np.tile(model.neutral, (count * 20, 1)), str(path))
        assert path.stat().st_size > 0

    ticks, duration = _ticks_in_the_middle(write)
    assert ticks >= 5, f"{ticks} ticks in the middle of a {duration:.3f} s export"


@pytest.mark.parametrize("export", ["export_gltf", "export_usd"])
def test_exports_to_one_path_from_several_threads(model: reachpose.Model, tmp_path: Path, export: str) -> None:
    """The temporary file beside the target was named by the process id alone: two threads
    writing one path shared it, and each removed the other's (OSError "File exists" and
    "No such file", and no file at all). With overwrite=True every call now writes a whole
    file; without it, on a new path, exactly one does and the others raise FileExistsError.
    No temporary file is left."""
    from concurrent.futures import ThreadPoolExecutor

    suffix = ".glb" if export == "export_gltf" else ".usda"
    write = getattr(reachpose, export)
    postures = np.tile(model.neutral, (300, 1))
    replaced = tmp_path / f"replaced{suffix}"

    def overwrite(_: int) -> str:
        write(model, postures, str(replaced), overwrite=True)
        return "written"

    with ThreadPoolExecutor(4) as pool:
        assert list(pool.map(overwrite, range(12))) == ["written"] * 12
    fresh = tmp_path / f"fresh{suffix}"

    def once(_: int) -> str:
        try:
            write(model, postures, str(fresh))
            return "written"
        except FileExistsError:
            return "exists"

    with ThreadPoolExecutor(4) as pool:
        outcomes = sorted(pool.map(once, range(8)))
    assert outcomes == ["exists"] * 7 + ["written"], outcomes
    assert fresh.read_bytes() == replaced.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == [fresh.name, replaced.name]


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX file modes")
def test_an_exported_file_has_the_mode_a_new_file_gets(model: reachpose.Model, tmp_path: Path) -> None:
    """A new export gets 0666 less the umask, as any new file (tempfile's temporaries are
    0600, which the rename would have left on it); a replaced one keeps its own mode."""
    umask = os.umask(0o022)
    os.umask(umask)
    new = tmp_path / "new.glb"
    reachpose.export_gltf(model, model.neutral, new)
    assert new.stat().st_mode & 0o777 == 0o666 & ~umask
    shared = tmp_path / "shared.usda"
    shared.write_text("old")
    shared.chmod(0o664)
    reachpose.export_usd(model, model.neutral, shared, overwrite=True)
    assert shared.stat().st_mode & 0o777 == 0o664


@pytest.mark.parametrize("export", ["export_gltf", "export_usd"])
def test_an_interrupted_export_leaves_the_file_as_it_was(model: reachpose.Model, tmp_path: Path, export: str) -> None:
    """Ctrl-C during an export of many postures was raised only once the file had been
    written over (seconds later): it now stops the call at once and writes nothing. A
    folder that does not exist is refused before the export is built."""
    import signal

    suffix = ".glb" if export == "export_gltf" else ".usda"
    write = getattr(reachpose, export)
    postures = np.tile(model.neutral, (40_000, 1))
    started = time.perf_counter()
    write(model, postures, str(tmp_path / f"timed{suffix}"))
    whole_time = time.perf_counter() - started
    (tmp_path / f"timed{suffix}").unlink()
    path = tmp_path / f"kept{suffix}"
    path.write_bytes(b"the user's file")
    # A tenth of the way in, whatever this machine's speed.
    sender = threading.Timer(0.1 * whole_time, lambda: signal.raise_signal(signal.SIGINT))
    sender.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            write(model, postures, str(path), overwrite=True)
    finally:
        sender.cancel()
    # The build goes on unwritten: wait it out (later tests time things), then look again.
    time.sleep(whole_time)
    assert path.read_bytes() == b"the user's file"
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    with pytest.raises(OSError, match="folder .*missing.* does not exist"):
        write(model, model.neutral, str(tmp_path / "missing" / f"a{suffix}"))


# ---------------------------------------------------------------------------------------
# Body mesh
# ---------------------------------------------------------------------------------------


def test_body_mesh_is_consistent(model: reachpose.Model) -> None:
    mesh = model.body_mesh()
    positions, normals, triangles = mesh["positions"], mesh["normals"], mesh["triangles"]
    vertex_count = len(positions)
    assert vertex_count > 0 and positions.shape == (vertex_count, 3) == normals.shape
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
    assert triangles.ndim == 2 and triangles.shape[1] == 3
    assert triangles.min() >= 0 and triangles.max() < vertex_count
    frames = mesh["vertex_frames"]
    assert frames.shape == (vertex_count,)
    assert frames.min() >= -1 and frames.max() < len(model.frame_names)
    covered = np.zeros(vertex_count, dtype=int)
    for part in mesh["parts"]:
        start, stop = part["vertex_start"], part["vertex_stop"]
        covered[start:stop] += 1
        assert (frames[start:stop] == part["frame"]).all(), part["name"]
    assert (covered == 1).all(), "every vertex belongs to exactly one part"
    seated = model.body_mesh("seated")
    assert not np.array_equal(seated["positions"], positions)
    with pytest.raises(ValueError, match=r'posture must be "standing" or "seated"; got "lying"'):
        model.body_mesh("lying")  # type: ignore[arg-type]


def test_body_mesh_follows_the_frames(
    model: reachpose.Model, paper_solution: reachpose.Solution
) -> None:
    at_neutral = model.body_mesh(q=model.neutral)
    np.testing.assert_allclose(at_neutral["posed_positions"], at_neutral["positions"], atol=1e-12)
    mesh = model.body_mesh(q=paper_solution.q)
    rest = model.frame_transforms(model.neutral)
    posed = model.frame_transforms(paper_solution.q)
    homogeneous = np.hstack([mesh["positions"], np.ones((len(mesh["positions"]), 1))])
    for vertex in range(0, len(homogeneous), 7):
        frame = mesh["vertex_frames"][vertex]
        carry = np.eye(4) if frame < 0 else posed[frame] @ np.linalg.inv(rest[frame])
        expected = (carry @ homogeneous[vertex])[:3]
        np.testing.assert_allclose(mesh["posed_positions"][vertex], expected, atol=1e-9)
    with pytest.raises(ValueError, match="q has 2 values"):
        model.body_mesh(q=[0.0, 0.0])


# ---------------------------------------------------------------------------------------
# Inputs found by an outside audit
# ---------------------------------------------------------------------------------------


def test_a_reversed_view_is_a_point(model: reachpose.Model) -> None:
    reversed_view = np.array(RIGHT_M[::-1])[::-1]  # stride -8
    assert reversed_view.strides == (-8,)
    by_view = model.solve(right=reversed_view)
    by_copy = model.solve(right=np.array(RIGHT_M))
    assert by_view.status == "converged"
    np.testing.assert_array_equal(by_view.q, by_copy.q)
    by_name = model.solve(targets={"right_hand": reversed_view})
    np.testing.assert_array_equal(by_name.q, by_copy.q)


def test_an_extension_that_names_another_format_is_refused(
    model: reachpose.Model, paper_solution: reachpose.Solution, tmp_path: Path
) -> None:
    # A glTF named .usda was written as glTF, and USD named .glb as USD text.
    for export, name in (
        (reachpose.export_usd, "pose.usdc"),
        (reachpose.export_gltf, "pose.gltf"),
        (reachpose.export_usd, "pose.glb"),
        (reachpose.export_gltf, "pose.usda"),
    ):
        with pytest.raises(ValueError, match=r"name the file"):
            export(model, paper_solution.q, tmp_path / name)
        assert not (tmp_path / name).exists()
    reachpose.export_usd(model, paper_solution.q, tmp_path / "pose.usd")
    assert (tmp_path / "pose.usd").read_text().startswith("#usda")


def test_model_files_not_text_or_with_a_bom(tmp_path: Path) -> None:
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00{")
    with pytest.raises(reachpose.ModelError, match="not UTF-8"):
        reachpose.Model.from_file(binary)
    with_bom = tmp_path / "bom.json"
    with_bom.write_bytes(b"\xef\xbb\xbf" + reachpose.Model.default().to_json().encode())
    assert reachpose.Model.from_file(with_bom).dof_count == 30
    nan = re.sub(r'"lower": [-0-9.e]+', '"lower": NaN', reachpose.Model.default().to_json(), 1)
    assert "NaN" in nan
    with pytest.raises(reachpose.ModelError, match="finite"):
        reachpose.Model.from_json(nan)


def test_solve_batch_targets_any_end_effector(tmp_path: Path) -> None:
    # A model of its own: the test variant (three end-effectors, other names).
    variant = Path(__file__).resolve().parents[2] / "rust/reachpose/tests/data/variant.json"
    model = reachpose.Model.from_file(variant)
    rng = np.random.default_rng(5)
    limits = model.dof_limits
    postures = limits[:, 0] + rng.random((4, model.dof_count)) * (limits[:, 1] - limits[:, 0])
    names = model.effector_names
    columns = {name: np.array([model.forward(q)[name] for q in postures]) for name in names[:2]}
    columns[names[0]][1] = np.nan  # free in row 1
    batch = reachpose.solve_batch(model, targets=columns)
    assert batch["q"].shape == (4, model.dof_count)
    for row in range(4):
        targets = {n: c[row] for n, c in columns.items() if not np.isnan(c[row]).any()}
        single = model.solve(targets=targets)
        assert batch["status"][row] == single.status
        np.testing.assert_array_equal(batch["q"][row], single.q)
    assert np.isnan(batch["errors"][1, 0]) and not np.isnan(batch["errors"][0, 0])
    assert np.isnan(batch["errors"][:, 2]).all()  # the third effector is free throughout


def test_models_and_solutions_pickle_and_copy(model: reachpose.Model, paper_solution: reachpose.Solution) -> None:
    """Both raised TypeError ("cannot pickle"), so neither could go to or come back from
    another process (multiprocessing, concurrent.futures), nor be copied."""
    import copy
    import pickle

    three = reachpose.Model.from_file(Path(__file__).resolve().parents[2] / "rust/reachpose/tests/data/variant.json")
    for original in (model, three):
        restored = pickle.loads(pickle.dumps(original))
        assert isinstance(restored, reachpose.Model)
        assert restored.to_json() == original.to_json()
        q = original.neutral + 0.1
        np.testing.assert_array_equal(restored.frame_transforms(q), original.frame_transforms(q))
        assert copy.copy(original) is original and copy.deepcopy(original) is original
    for solution in (paper_solution, model.solve(right=(0.0, 0.0, 3.0))):
        for restored in (pickle.loads(pickle.dumps(solution)), copy.deepcopy(solution), copy.copy(solution)):
            assert isinstance(restored, reachpose.Solution)
            assert repr(restored) == repr(solution)
            for name in ("status", "objective", "iterations", "evaluations", "solve_time_us", "message"):
                assert getattr(restored, name) == getattr(solution, name), name
            np.testing.assert_array_equal(restored.q, solution.q)
            assert restored.errors == solution.errors
            for name in ("reached", "targets"):
                assert getattr(restored, name).keys() == getattr(solution, name).keys()
                for key, value in getattr(solution, name).items():
                    np.testing.assert_array_equal(getattr(restored, name)[key], value)
    deep = copy.deepcopy(paper_solution)
    assert deep.q is not paper_solution.q  # a deep copy's arrays are its own (read-only too)
    np.testing.assert_array_equal(deep.q, paper_solution.q)


def test_complex_arrays_are_refused_not_cut_to_their_real_part(model: reachpose.Model) -> None:
    """numpy casts a complex array to float64 by dropping the imaginary part with only a
    ComplexWarning: a complex point or posture was solved as its real part."""
    import warnings

    point = np.array(RIGHT_M, dtype=np.complex128) + 0.1j
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="complex"):
            model.solve(right=point)
        with pytest.raises(ValueError, match="complex"):
            model.forward(np.zeros(model.dof_count, dtype=np.complex64))
        with pytest.raises(ValueError, match="complex"):
            reachpose.solve_batch(model, right=point[None, :])
    # Real dtypes are still read as numbers.
    assert model.solve(right=np.array(RIGHT_M, dtype=np.float32)).status == "converged"


def test_targets_may_be_any_mapping(model: reachpose.Model, tmp_path: Path) -> None:
    """The stubs promise Mapping for solve_batch's and the exports' targets=, as Model.solve
    takes; anything but a dict raised TypeError."""
    from types import MappingProxyType

    rows = np.array([RIGHT_M, RIGHT_M])
    by_dict = reachpose.solve_batch(model, targets={"right_hand": rows})
    by_proxy = reachpose.solve_batch(model, targets=MappingProxyType({"right_hand": rows}))
    np.testing.assert_array_equal(by_proxy["q"], by_dict["q"])
    reachpose.export_gltf(model, by_dict["q"], tmp_path / "a.glb", targets=MappingProxyType({"right_hand": rows}))
    assert (tmp_path / "a.glb").stat().st_size > 0
    for call in (
        lambda: reachpose.solve_batch(model, targets=[("right_hand", rows)]),
        lambda: reachpose.export_usd(model, by_dict["q"], tmp_path / "b.usda", targets=[("right_hand", rows)]),
        lambda: reachpose.export_usd(model, by_dict["q"], tmp_path / "c.usda", targets={1: rows}),
    ):
        with pytest.raises(ValueError, match="targets"):
            call()


def test_counts_too_large_for_64_bits_are_counts_not_overflow_errors(model: reachpose.Model) -> None:
    """starts= and threads= of 2**64 raised OverflowError (not a ValueError, and 2**62 was
    accepted); a huge count is now read as the most the engine runs, a huge negative one is
    bad input like any count below 1, and a non-integer is a TypeError naming the argument."""
    huge = 2**64
    capped = model.solve(right=RIGHT_M, starts=huge)
    assert capped.status == "converged"
    np.testing.assert_array_equal(capped.q, model.solve(right=RIGHT_M, starts=2**62).q)
    batch = reachpose.solve_batch(model, right=[RIGHT_M], threads=huge, starts=huge)
    np.testing.assert_array_equal(batch["q"][0], capped.q)
    for call in (
        lambda: model.solve(right=RIGHT_M, starts=-huge),
        lambda: reachpose.solve_batch(model, right=[RIGHT_M], threads=-huge),
    ):
        with pytest.raises(ValueError, match="at least 1"):
            call()
    with pytest.raises(TypeError, match="starts must be an int"):
        model.solve(right=RIGHT_M, starts=2.5)
    with pytest.raises(TypeError, match="threads must be an int"):
        reachpose.solve_batch(model, right=[RIGHT_M], threads="2")


def test_a_solution_cannot_be_changed_from_outside(model: reachpose.Model, paper_solution: reachpose.Solution) -> None:
    """Its q and reached points are read-only and its dicts are copies: `sol.q[:] = 0` or
    `sol.errors[...] = 9` changed the solution itself (and what it pickled), leaving a q
    that no longer belonged with its objective."""
    import pickle

    with pytest.raises(ValueError, match="read-only"):
        paper_solution.q[0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        paper_solution.reached["right_hand"][0] = 1.0
    errors = paper_solution.errors
    errors["right_hand"] = 9.0
    assert paper_solution.errors["right_hand"] < 1e-5
    paper_solution.reached["right_hand"] = np.zeros(3)
    assert np.linalg.norm(paper_solution.reached["right_hand"]) > 0.1
    copy = paper_solution.q.copy()
    copy[0] = 1.0  # a copy is the caller's to change
    again = pickle.loads(pickle.dumps(paper_solution))
    np.testing.assert_array_equal(again.q, paper_solution.q)
    with pytest.raises(ValueError, match="read-only"):
        again.q[0] = 1.0
    for array in (paper_solution.q, again.q, again.reached["right_hand"]):
        with pytest.raises(ValueError):  # nor made writeable again (an unpickled array could be)
            array.setflags(write=True)
    with pytest.raises(ValueError, match="read-only"):
        again.targets["left_hand"][0] = 1.0


def test_options_are_checked_once_and_bools_are_no_numbers(model: reachpose.Model) -> None:
    """A bad tolerance is the call's error even with no rows (it passed on zero rows, and
    blamed 'row 0' otherwise); True is no tolerance, thread count or start count (it was
    read as 1 m and as 1)."""
    no_rows = np.zeros((0, 3))
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(reachpose.SolveError, match="tolerance") as caught:
            reachpose.solve_batch(model, right=no_rows, tolerance=bad)
        assert "row" not in str(caught.value)
        with pytest.raises(reachpose.SolveError, match="tolerance"):
            reachpose.solve_batch(model, right=[[-0.3, 0.1, 0.35]], tolerance=bad)
    with pytest.raises(TypeError, match="tolerance"):
        model.solve(right=(-0.3, 0.1, 0.35), tolerance=True)
    with pytest.raises(TypeError, match="tolerance"):
        model.solve(right=(-0.3, 0.1, 0.35), tolerance="0.01")
    with pytest.raises(TypeError, match="starts"):
        model.solve(right=(-0.3, 0.1, 0.35), starts=True)
    with pytest.raises(TypeError, match="threads"):
        reachpose.solve_batch(model, right=no_rows, threads=True)
    assert model.solve(right=(-0.3, 0.1, 0.35), tolerance=1).status == "converged"  # an int is a number


def test_the_type_stubs_match_the_module():
    """mypy's stubtest: every name, signature and default in reachpose's .pyi is the
    runtime module's (a method the stubs lacked, __copy__, had gone unnoticed)."""
    proc = subprocess.run([sys.executable, "-m", "mypy.stubtest", "reachpose"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]


@pytest.mark.parametrize(
    ("right", "expected"),
    [
        (["-0.41", "-0.04", "0.38"], "got strings"),
        ([True, False, True], "got bools"),
        (np.array(["2020-01-01"] * 3, "datetime64[D]"), "got dtype datetime64"),
        (np.zeros(3, dtype=[("x", "f8")]), "got dtype"),
        (np.ma.masked_array(RIGHT_M, mask=[0, 1, 0]), "got a masked array"),
        ([None, -0.04, 0.38], "got None where a number belongs"),
    ],
)
def test_values_numpy_would_turn_into_numbers_are_refused(
    model: reachpose.Model, right: Any, expected: str
) -> None:
    """numpy.asarray(..., dtype=float64) reads '0.3' as 0.3, True as 1, a date as days
    since 1970, None as NaN and a masked array without its mask: each was solved (a date
    as a target 18 km away, a masked coordinate as its hidden value)."""
    with pytest.raises(ValueError, match=f"right must be an array of real numbers; {expected}"):
        model.solve(right=right)
    rows = np.array([RIGHT_M, RIGHT_M], dtype=object)
    rows[1, 0] = None
    with pytest.raises(ValueError, match="None where a number belongs"):
        reachpose.solve_batch(model, right=rows)
    # Numbers of other types still are numbers.
    assert model.solve(right=np.array(RIGHT_M, dtype=np.float32)).status == "converged"
    assert model.solve(right=np.array(RIGHT_M, dtype=object)).status == "converged"


def test_numpy_bools_and_overlarge_ints_are_named(model: reachpose.Model) -> None:
    """numpy.bool_(True) is no Python bool, and was read as a tolerance of 1 m and as one
    start; an int too large for a float was a TypeError saying it was no number."""
    with pytest.raises(TypeError, match="tolerance must be a number"):
        model.solve(right=RIGHT_M, tolerance=np.bool_(True))
    with pytest.raises(TypeError, match="starts must be an int"):
        model.solve(right=RIGHT_M, starts=np.bool_(True))
    with pytest.raises(ValueError, match="tolerance is an int too large"):
        model.solve(right=RIGHT_M, tolerance=10**400)
    with pytest.raises(ValueError, match=r"locked: dof index 10+ is out of range \(the model has 30 dofs\)"):
        model.solve(right=RIGHT_M, locked=[10**30])


def test_solve_batch_stops_at_ctrl_c_and_checks_every_row_first(model: reachpose.Model) -> None:
    """One call solved the whole batch with the GIL released: Ctrl-C raised
    KeyboardInterrupt only once every row was solved (after the call, on the next line).
    A bad row was found only after the rows before it were solved, and raised as a plain
    ReachposeError where Model.solve raises SolveError."""
    import signal
    import traceback

    rng = np.random.default_rng(7)
    rows = np.array(RIGHT_M) + rng.uniform(-0.05, 0.05, size=(20_000, 3))
    sender = threading.Timer(0.2, lambda: signal.raise_signal(signal.SIGINT))
    sender.start()
    try:
        result = reachpose.solve_batch(model, right=rows, threads=1)  # the line interrupted
        lines = len(result["q"])
    except KeyboardInterrupt as interrupt:
        here = sys._getframe().f_code.co_name
        frames = [f for f in traceback.extract_tb(interrupt.__traceback__) if f.name == here]
        assert frames and "the line interrupted" in (frames[-1].line or ""), frames
    else:
        pytest.fail(f"no KeyboardInterrupt ({lines} rows)")
    finally:
        sender.cancel()
    with pytest.raises(reachpose.SolveError, match=r"^row 3: target for \"right_hand\": y = 1e300 m"):
        reachpose.solve_batch(model, right=np.array([RIGHT_M] * 3 + [(0.3, 1e300, 0.3)]))


def test_ctrl_c_stops_a_parallel_batch_within_its_rows_not_at_its_end(model: reachpose.Model) -> None:
    """The batch looked at Ctrl-C between chunks of 256 rows per worker: a parallel batch
    of fewer rows ran to its end first, and with the reference solver (a few ms a row) or
    more threads a KeyboardInterrupt took seconds. It now stops the
    rows not begun: an interrupt a tenth of the way in ends the call well before the
    whole batch (timed in this test, on this machine) would."""
    import signal

    rows = np.array(RIGHT_M) + np.random.default_rng(5).uniform(-0.05, 0.05, size=(500, 3))
    started = time.perf_counter()
    whole = reachpose.solve_batch(model, right=rows, threads=2, solver="reference")
    whole_time = time.perf_counter() - started
    assert (whole["status"] == "converged").all()
    sender = threading.Timer(0.1 * whole_time, lambda: signal.raise_signal(signal.SIGINT))
    started = time.perf_counter()
    sender.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            reachpose.solve_batch(model, right=rows, threads=2, solver="reference")
    finally:
        sender.cancel()
    interrupted_time = time.perf_counter() - started
    assert interrupted_time < 0.5 * whole_time, (interrupted_time, whole_time)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork here")
def test_a_child_forked_after_a_batch_solves_its_own(model: reachpose.Model) -> None:
    """After the parent's solve_batch (threads=None used rayon's global pool, threads=N a
    cached one), a child forked from it (multiprocessing's default on Linux) waited for
    ever on pool threads that fork had not copied. The child now builds its own."""
    rows = np.array([RIGHT_M] * 8)
    expected = reachpose.solve_batch(model, right=rows)["q"]
    reachpose.solve_batch(model, right=rows, threads=2)
    child = os.fork()
    if child == 0:  # pragma: no cover - the child reports by its exit code
        try:
            ok = all(np.array_equal(reachpose.solve_batch(model, right=rows, threads=t)["q"], expected) for t in (None, 2))
            os._exit(0 if ok else 3)
        finally:
            os._exit(4)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        done, status = os.waitpid(child, os.WNOHANG)
        if done:
            assert os.waitstatus_to_exitcode(status) == 0, status
            return
        time.sleep(0.05)
    os.kill(child, 9)
    os.waitpid(child, 0)
    pytest.fail("the forked child's solve_batch did not return in 60 s")


def test_a_solution_cannot_be_changed_through_its_pickled_fields(paper_solution: reachpose.Solution) -> None:
    """__reduce__ handed out the solution's own dicts: changing them changed the solution."""
    before = paper_solution.errors
    fields = paper_solution.__reduce__()[1]
    fields[3]["right_hand"] = 123.0
    fields[4]["bogus"] = 1.0
    assert paper_solution.errors == before
    assert "bogus" not in paper_solution.reached
    # And the dict a restore is given stays the caller's.
    fields = paper_solution.__reduce__()[1]
    restored = type(paper_solution)._restore(*fields)
    fields[3]["right_hand"] = 5.0
    assert restored.errors == before


# ---------------------------------------------------------------------------------------
# Found by an outside mutation audit: behaviours no test had held
# ---------------------------------------------------------------------------------------


def test_a_bool_among_numbers_in_a_point_is_refused(model: reachpose.Model) -> None:
    """numpy reads (True, 0.1, 0.35) as float64 [1.0, 0.1, 0.35]: the bool check saw only
    all-bool lists and object arrays, and such a point was solved, True as 1 m."""
    for right in (
        (True, -0.043, 0.387),
        [-0.3, 0.1, np.True_],
        np.array([-0.417, True, 0.387], dtype=object),
    ):
        with pytest.raises(ValueError, match="bool"):
            model.solve(right=right)
    with pytest.raises(ValueError, match="bool"):
        reachpose.solve_batch(model, right=[RIGHT_M, (-0.3, False, 0.35)])


def test_an_object_array_holds_no_numpy_bool_bytes_or_masked_value(model: reachpose.Model) -> None:
    """An object array's items were checked for Python's bool and str only: numpy's bool
    was solved as 1 m, bytes as the number they spell, and numpy.ma.masked became NaN (in
    solve_batch, a free hand)."""
    for item, named in ((np.bool_(True), "bool"), (b"-0.41", "bytes"), (np.ma.masked, "masked")):
        right = np.array([item, -0.043, 0.387], dtype=object)
        with pytest.raises(ValueError, match=named):
            model.solve(right=right)
    with pytest.raises(ValueError, match="masked"):
        reachpose.solve_batch(model, right=np.array([[np.ma.masked] * 3, list(RIGHT_M)], dtype=object))


def test_a_scalar_option_is_no_array(model: reachpose.Model) -> None:
    """tolerance=np.array([1e-4]) was taken (numpy warns that a later numpy refuses it); a
    numpy scalar is a number."""
    with pytest.raises(TypeError, match="tolerance must be a number or None, not ndarray"):
        model.solve(right=RIGHT_M, tolerance=np.array([1e-4]))
    assert model.solve(right=RIGHT_M, tolerance=np.float64(1e-4), starts=np.int64(2)).status == "converged"
    assert model.solve(right=RIGHT_M, tolerance=np.array(1e-4)).status == "converged"  # 0-d


def test_solution_targets_are_read_only(model: reachpose.Model) -> None:
    """Solution.targets' arrays were writeable, and shared by every copy of the dict."""
    sol = model.solve(right=RIGHT_M)
    with pytest.raises(ValueError, match="read-only"):
        sol.targets["right_hand"][0] = 5.0
    assert sol.targets["right_hand"][0] == pytest.approx(RIGHT_M[0])


def test_export_marker_row_with_one_nan_is_refused(model: reachpose.Model, tmp_path: Path) -> None:
    """A marker row (0.1, NaN, 0.3) is bad input, not "no marker" (all-NaN is)."""
    postures = np.stack([model.neutral, model.neutral])
    rows = np.array([RIGHT_M, (0.1, np.nan, 0.3)])
    with pytest.raises(ValueError, match=r"non-finite"):
        reachpose.export_gltf(model, postures, tmp_path / "m.glb", targets={"right_hand": rows})
    assert not (tmp_path / "m.glb").exists()


def test_export_of_postures_with_a_nan_names_row_and_dof(model: reachpose.Model, tmp_path: Path) -> None:
    """The (N, n) postures' finiteness check (only the (n,) one was tested)."""
    bad = np.array(model.neutral, dtype=float)
    bad[3] = np.nan
    with pytest.raises(ValueError, match=r"q\[1, 3\] \(dof \"spine_2_lateral\"\)"):
        reachpose.export_usd(model, np.stack([model.neutral, bad]), tmp_path / "n.usda")
    assert not (tmp_path / "n.usda").exists()


# ---------------------------------------------------------------------------------------
# Found by a first-time user's audit
# ---------------------------------------------------------------------------------------


def test_export_targets_take_a_unit_as_solve_does(model: reachpose.Model, tmp_path: Path) -> None:
    """Targets in centimetres, as the README's solve example gives them, were taken as
    metres by the exports: the markers landed 100 times too far."""
    pygltflib = pytest.importorskip("pygltflib")
    sol = model.solve(right=RIGHT_CM, unit="cm")
    for unit, scale in (("cm", 100.0), ("mm", 1000.0), ("m", 1.0)):
        path = tmp_path / f"marker_{unit}.glb"
        target = np.array(RIGHT_M) * scale
        reachpose.export_gltf(model, sol.q, path, targets={"right_hand": target}, unit=unit)
        gltf = pygltflib.GLTF2().load(str(path))
        (marker,) = [n for n in gltf.nodes if n.name == "target_right_hand"]
        assert np.allclose(marker.translation, RIGHT_M, atol=1e-6), (unit, marker.translation)
    with pytest.raises(ValueError, match="unit"):
        reachpose.export_usd(model, sol.q, tmp_path / "x.usda", targets={"right_hand": RIGHT_M}, unit="inch")


def test_forward_and_frame_transforms_take_many_postures(model: reachpose.Model) -> None:
    """One posture at a time made checking a batch a loop; (N, n) postures give (N, 3)
    points and (N, n_frames, 4, 4) transforms, each row that posture's."""
    rng = np.random.default_rng(3)
    limits = np.array(model.dof_limits)
    postures = limits[:, 0] + rng.random((5, model.dof_count)) * (limits[:, 1] - limits[:, 0])
    many = model.forward(postures)
    transforms = model.frame_transforms(postures)
    assert transforms.shape == (5, len(model.frame_names), 4, 4)
    for k, q in enumerate(postures):
        for name, points in many.items():
            assert points.shape == (5, 3)
            assert np.array_equal(points[k], model.forward(q)[name])
        assert np.array_equal(transforms[k], model.frame_transforms(q))
    assert model.frame_transforms(postures[0]).shape == (len(model.frame_names), 4, 4)
    bad = postures.copy()
    bad[2, 4] = np.nan
    with pytest.raises(ValueError, match=r"q\[2, 4\]"):
        model.forward(bad)
    with pytest.raises(ValueError, match=r"q must have shape \(N, 30\); got shape \(5, 29\)"):
        model.frame_transforms(postures[:, :-1])
    # No postures: empty results, as numpy's own batch functions give; an export of none
    # is refused.
    none = np.zeros((0, model.dof_count))
    assert all(points.shape == (0, 3) for points in model.forward(none).values())
    assert model.frame_transforms(none).shape == (0, len(model.frame_names), 4, 4)
    with pytest.raises(ValueError, match="q has no postures"):
        reachpose.export_usd(model, none, "never.usda")


@pytest.mark.parametrize("readme", ["README.md", "rust/reachpose-py/README.md"])
def test_the_readmes_python_examples_run(readme: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The Python blocks of the READMEs, as a user pastes them (one had used names it
    never defined: right_path, other_model, tool_points)."""
    text = (Path(__file__).resolve().parents[2] / readme).read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, readme
    monkeypatch.chdir(tmp_path)  # the examples write their exports here
    for block in blocks:
        exec(compile(block, readme, "exec"), {})
