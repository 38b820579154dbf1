"""Type stubs of the native module (rust/reachpose-py/src). Import from ``reachpose``."""

from collections.abc import Iterable, Mapping
from os import PathLike
from typing import Any, Final, Literal, TypeAlias, TypedDict, final

import numpy as np
import numpy.typing as npt

__version__: Final[str]
DEFAULT_TOLERANCE: Final[float]
"""Default reach tolerance in metres (1e-5, 0.01 mm)."""
DEFAULT_STARTS: Final[int]
"""Default of ``starts=``: the start postures a cold fast solve runs (8)."""

__all__ = [
    "DEFAULT_STARTS",
    "DEFAULT_TOLERANCE",
    "Model",
    "ModelError",
    "ReachposeError",
    "Solution",
    "SolveError",
    "__version__",
    "export_gltf",
    "export_usd",
    "solve_batch",
]

# Names with a leading underscore exist for type checkers only, not at run time.
# Anything numpy.asarray(x, dtype=float64) accepts: tuples, lists, arrays of any real dtype.
_ArrayLike: TypeAlias = npt.ArrayLike
_Unit: TypeAlias = Literal["m", "cm", "mm"]
_SolverName: TypeAlias = Literal["reference", "fast"]
_Status: TypeAlias = Literal["converged", "unreachable", "not_converged"]
_BodyPosture: TypeAlias = Literal["standing", "seated"]

class ReachposeError(ValueError):
    """Bad input to reachpose: the message names what is at fault."""

class ModelError(ReachposeError):
    """A model file or built-in model name the engine rejects."""

class SolveError(ReachposeError):
    """A solve request the engine rejects (targets, initial posture, locked dofs, tolerance)."""

@final
class Model:
    """A validated kinematic model (immutable; safe to share between threads)."""

    @staticmethod
    def default() -> Model:
        """The default built-in model (``m50``, a 50th-percentile adult male)."""
    @staticmethod
    def builtin(name: str) -> Model:
        """A built-in model by name; raises ``ModelError`` for an unknown name."""
    @staticmethod
    def builtin_names() -> list[str]:
        """The names of the built-in models; the first is the default."""
    @staticmethod
    def from_file(path: str | PathLike[str]) -> Model:
        """Reads a ``reachpose-model/1`` file; ``ModelError`` (with the path and the
        engine's message) if it is malformed, ``OSError`` if it cannot be read."""
    @staticmethod
    def from_json(text: str) -> Model:
        """Parses a ``reachpose-model/1`` document."""
    def to_json(self) -> str:
        """The model as pretty-printed ``reachpose-model/1`` JSON."""
    def __copy__(self) -> Model:
        """The model itself: it is immutable."""
    def __deepcopy__(self, _memo: object) -> Model:
        """The model itself: it is immutable."""
    @property
    def name(self) -> str: ...
    @property
    def description(self) -> str: ...
    @property
    def dof_count(self) -> int: ...
    @property
    def dof_names(self) -> list[str]: ...
    @property
    def dof_limits(self) -> npt.NDArray[np.float64]:
        """Joint limits in radians, shape (dof_count, 2): lower, upper."""
    @property
    def neutral(self) -> npt.NDArray[np.float64]:
        """The neutral posture in radians, shape (dof_count,)."""
    @property
    def effector_names(self) -> list[str]: ...
    @property
    def effector_frames(self) -> list[str]:
        """The frame each end-effector is fixed in (names from ``frame_names``)."""
    @property
    def effector_points(self) -> npt.NDArray[np.float64]:
        """Each end-effector's point in its frame, metres, shape (n_effectors, 3)."""
    @property
    def frame_names(self) -> list[str]: ...
    @property
    def frame_parents(self) -> list[int | None]:
        """Each frame's parent (index into ``frame_names``; None for the global frame).
        A parent always comes before its children."""
    @property
    def frame_dofs(self) -> list[int | None]:
        """The dof (index into ``dof_names``) each frame's joint is, or None."""
    def forward(self, q: _ArrayLike) -> dict[str, npt.NDArray[np.float64]]:
        """End-effector positions (metres, frame 0, shape (3,)) of posture ``q``
        (radians, shape (dof_count,)), by effector name; of postures ``q`` of shape
        (N, dof_count), shape (N, 3) each."""
    def frame_transforms(self, q: _ArrayLike) -> npt.NDArray[np.float64]:
        """World transforms of every frame for posture ``q``: shape (n_frames, 4, 4),
        in ``frame_names`` order, translations in metres; for postures ``q`` of shape
        (N, dof_count), shape (N, n_frames, 4, 4)."""
    def solve(
        self,
        right: _ArrayLike | None = None,
        left: _ArrayLike | None = None,
        targets: Mapping[str, _ArrayLike] | None = None,
        initial: _ArrayLike | None = None,
        unit: _Unit = "m",
        locked: Iterable[str | int] | None = None,
        tolerance: float | np.floating[Any] | None = None,
        solver: _SolverName | None = None,
        starts: int | np.integer[Any] | None = None,
    ) -> Solution:
        """Predicts the posture that reaches the targets.

        right, left: (x, y, z) targets of the ``right_hand`` / ``left_hand``
            end-effectors, in ``unit``; None leaves the hand free.
        targets: more targets by end-effector name, in ``unit``. An end-effector may
            be given only one target.
        initial: start posture (radians, shape (dof_count,)); neutral when None.
        unit: the unit of the targets ("m", "cm" or "mm"); results are metres.
        locked: dofs (names or indices) held at their start value.
        tolerance: reach tolerance in metres (default ``DEFAULT_TOLERANCE``).
        solver: "fast" (the default) or "reference" (SLSQP).
        starts: the most start postures a cold fast solve runs, keeping the lowest
            optimum (default ``DEFAULT_STARTS``); fewer is faster and more often a
            worse optimum.
        """
    def body_mesh(
        self, posture: _BodyPosture = "standing", q: _ArrayLike | None = None
    ) -> dict[str, Any]:
        """The engine's simple body mesh, built from this model in its neutral posture
        (the bind pose), legs standing or seated. Keys:

        positions: (V, 3) float64 vertex positions, metres, frame 0.
        normals: (V, 3) float64 unit outward normals.
        triangles: (T, 3) uint32 vertex indices, counter-clockwise seen from outside.
        vertex_frames: (V,) int64: the frame (index into ``frame_names``) each vertex
            moves with, weight 1; -1 for frame 0's parts (pelvis, legs), which never move.
        parts: list of dicts ``name``, ``frame`` (-1 as above), ``vertex_start``,
            ``vertex_stop``: the named pieces, each a contiguous vertex range.
        posed_positions: (V, 3), only when ``q`` is given: the vertices carried by their
            frames from the neutral posture to ``q``.
        """

@final
class Solution:
    """A predicted posture. Distances are metres, angles radians. Immutable: its arrays
    are read-only (``sol.q.copy()`` to change one) and its dicts are copies."""

    @property
    def status(self) -> _Status: ...
    @property
    def q(self) -> npt.NDArray[np.float64]:
        """Joint angles in radians, shape (dof_count,), read-only."""
    @property
    def objective(self) -> float:
        """Joint displacement (the paper's eq. 9) at ``q``."""
    @property
    def errors(self) -> dict[str, float]:
        """Miss distance in metres, per targeted end-effector (a copy)."""
    @property
    def reached(self) -> dict[str, npt.NDArray[np.float64]]:
        """Where each targeted end-effector is at ``q``, metres, shape (3,), read-only."""
    @property
    def targets(self) -> dict[str, npt.NDArray[np.float64]]:
        """Each targeted end-effector's target, metres, shape (3,), read-only."""
    @property
    def iterations(self) -> int: ...
    @property
    def evaluations(self) -> int:
        """Forward-kinematics evaluations."""
    @property
    def solve_time_us(self) -> float: ...
    @property
    def message(self) -> str | None:
        """Why the solver stopped early, or None."""

class _BatchResult(TypedDict):
    q: npt.NDArray[np.float64]
    """Shape (N, dof_count), radians."""
    status: npt.NDArray[np.object_]
    """Shape (N,), each a status string (see ``Solution.status``)."""
    objective: npt.NDArray[np.float64]
    """Shape (N,)."""
    errors: npt.NDArray[np.float64]
    """Shape (N, n_effectors) in ``effector_names`` order, metres; NaN where free."""
    iterations: npt.NDArray[np.int64]
    """Shape (N,)."""

def solve_batch(
    model: Model,
    right: _ArrayLike | None = None,
    left: _ArrayLike | None = None,
    threads: int | np.integer[Any] | None = None,
    unit: _Unit = "m",
    solver: _SolverName | None = None,
    tolerance: float | np.floating[Any] | None = None,
    starts: int | np.integer[Any] | None = None,
    follow: bool = False,
    targets: Mapping[str, _ArrayLike] | None = None,
) -> _BatchResult:
    """Solves one target set per row, in parallel, with the GIL released.

    right, left: shape (N, 3) targets in ``unit``; a row of all NaN leaves that hand
        free in that row; any other non-finite value is an error.
    targets: {end-effector name: (N, 3)}, the same for any end-effector of the model;
        at least one target array in all, each end-effector once.
    threads: worker threads (None: every core; at most four per core; pools are kept
        between calls, and one row is solved on the calling thread). Each row is solved from neutral, so the answers do not depend on
        the thread count.
    follow: solve the rows in order as the frames of one motion, each from the previous
        row's answer: the postures follow one local optimum without jumping between
        optima, several times faster, on one thread (threads must be None or 1); each
        answer then depends on the rows before it.
    unit, solver, tolerance, starts: as for ``Model.solve``.

    Every row is checked before any is solved: a bad one raises SolveError naming it
    ("row 3: ..."). Ctrl-C (KeyboardInterrupt) stops the batch within a row (rows begun
    end first).
    """

_Legs: TypeAlias = Literal["standing", "seated"]

def export_gltf(
    model: Model,
    q: _ArrayLike,
    path: str | PathLike[str],
    *,
    targets: Mapping[str, _ArrayLike] | None = None,
    unit: _Unit = "m",
    legs: _Legs = "standing",
    overwrite: bool = False,
) -> None:
    """Writes posture q (n,) -- or postures (N, n), an animation at 24 per second -- as a
    glTF binary: one joint node per model frame, ``<effector>_end`` nodes, the body mesh
    skinned with the neutral posture as bind pose, ``targets`` ({effector: (3,) or (N, 3)},
    in ``unit``) as markers. An existing ``path`` raises FileExistsError unless
    ``overwrite``.
    """

def export_usd(
    model: Model,
    q: _ArrayLike,
    path: str | PathLike[str],
    *,
    targets: Mapping[str, _ArrayLike] | None = None,
    unit: _Unit = "m",
    legs: _Legs = "standing",
    overwrite: bool = False,
) -> None:
    """Writes posture q (n,) -- or postures (N, n), time samples at 24 per second -- as USD
    text with UsdSkel (Skeleton, SkelAnimation, the bound body mesh); as ``export_gltf``."""
