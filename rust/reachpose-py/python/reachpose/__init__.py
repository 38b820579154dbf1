"""reachpose: optimization-based posture prediction for a dual-arm digital human.

Given target points for the hands (or any end-effector), find the joint angles of a
Denavit-Hartenberg body model that minimise displacement from a neutral posture while
each hand reaches its target and every joint stays within its limits.

    >>> import reachpose
    >>> m = reachpose.Model.default()
    >>> sol = m.solve(right=(-41.7, -4.3, 38.7), left=(39.1, -4.4, 40.1), unit="cm")
    >>> sol.status
    'converged'

Units: metres and radians, model frame x left, y up, z forward. Inputs may be given in
centimetres or millimetres with ``unit=``; results are always metres.

Errors: every bad input raises ``ValueError`` (more precisely ``ReachposeError`` or its
subclasses ``ModelError`` and ``SolveError``) with a message naming what is wrong.
"""

from reachpose._native import (
    DEFAULT_STARTS,
    DEFAULT_TOLERANCE,
    Model,
    ModelError,
    ReachposeError,
    Solution,
    SolveError,
    __version__,
    export_gltf,
    export_usd,
    solve_batch,
)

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
