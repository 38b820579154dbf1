"""The one place where the model frame meets Blender's frame.

Model frame 0: x left, y up, z forward (as the paper and glTF). Blender: z up, the
figure facing -y. So model (x, y, z) is armature-space (x, -z, y); the rig object's
origin is model frame 0 and the rig object's matrix carries armature space to world.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

# Columns are the model axes expressed in armature space: a +90 degree turn about x.
MODEL_TO_RIG = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
RIG_TO_MODEL = MODEL_TO_RIG.T.copy()


def rigid_inverse(m: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The inverse of rigid 4x4 transform(s), shape (..., 4, 4): bones' rest matrices, the
    engine's frame transforms. By the transpose, not np.linalg.inv, whose LAPACK call in
    numpy's threaded OpenBLAS took 16-100 us for one 4x4 on a busy machine (against 3 us
    here), 30 of them on every solve, live update and baked frame."""
    m = np.asarray(m, dtype=np.float64)
    rotation_t = np.swapaxes(m[..., :3, :3], -1, -2)
    out = np.zeros(m.shape)
    out[..., :3, :3] = rotation_t
    out[..., :3, 3] = -(rotation_t @ m[..., :3, 3:])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def point_model_to_rig(p: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Model-frame point(s), shape (..., 3), to armature space."""
    return np.asarray(p, dtype=np.float64) @ MODEL_TO_RIG[:3, :3].T


def point_rig_to_model(p: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Armature-space point(s), shape (..., 3), to the model frame."""
    return np.asarray(p, dtype=np.float64) @ RIG_TO_MODEL[:3, :3].T


def transform_model_to_rig(t: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """A model-frame 4x4 transform (or a stack of them) seen in armature space."""
    return MODEL_TO_RIG @ np.asarray(t, dtype=np.float64) @ RIG_TO_MODEL


def world_point_to_model(rig_matrix_world: npt.ArrayLike, p_world: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """A world-space point to the model frame of a rig whose object matrix is given
    (any translation, rotation and scale: a scaled rig is a scaled human)."""
    m = np.asarray(rig_matrix_world, dtype=np.float64)
    p = np.linalg.solve(m, np.append(np.asarray(p_world, dtype=np.float64), 1.0))
    return point_rig_to_model(p[:3] / p[3])


def model_point_to_world(rig_matrix_world: npt.ArrayLike, p_model: npt.ArrayLike) -> npt.NDArray[np.float64]:
    m = np.asarray(rig_matrix_world, dtype=np.float64)
    p = m @ np.append(point_model_to_rig(p_model), 1.0)
    return p[:3] / p[3]


def model_vector_to_world(rig_matrix_world: npt.ArrayLike, v_model: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """A model-frame displacement (a miss vector) in world space: the linear part of the
    rig's matrix, so a scaled rig gives world lengths."""
    m = np.asarray(rig_matrix_world, dtype=np.float64)
    return m[:3, :3] @ point_model_to_rig(v_model)
