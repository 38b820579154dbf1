//! Forward kinematics over the frame tree and end-effector Jacobians.
//!
//! One pass over the frames in topological order, `world[i] = world[parent[i]] * local[i]`,
//! so a frame shared by several chains (the spine) is computed once per evaluation
//! (paper eq. 3). All scratch lives in a [`Workspace`] sized from the model once, so the
//! solve loop allocates nothing.
//!
//! These are the solve loop's kernels: like slice indexing, they panic when given a
//! posture of the wrong length or a workspace of another model (the message names
//! both sizes). [`check_posture`] says what is wrong with a posture without panicking.
//!
//! ```
//! use reachpose::{Model, Workspace, forward_kinematics, kinematics};
//!
//! let model = Model::default_model();
//! let q = model.neutral();
//! kinematics::check_posture(&model, &q).unwrap();
//! let mut ws = Workspace::new(&model);
//! forward_kinematics(&model, &mut ws, &q);
//! let right = model.effector_index("right_hand").unwrap();
//! // Standing, arms at the sides: the right hand hangs below and to the right of frame 0.
//! let hand = ws.effector_position(right);
//! assert!(hand.x < 0.0 && hand.y < 0.0);
//! assert!(kinematics::check_posture(&model, &q[..3]).is_err());
//! ```

use nalgebra::{IsometryMatrix3, Matrix3, Matrix3xX, Point3, Rotation3, Unit, Vector3};
use wide::f64x4;

use crate::model::Model;

/// What is wrong with a posture handed to the library (see [`check_posture`]).
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PostureError {
    /// The posture does not have one value per DOF.
    #[error("posture has {found} values; the model has {expected} dofs")]
    Length {
        /// The model's DOF count.
        expected: usize,
        /// The posture's length.
        found: usize,
    },
    /// A value is NaN or infinite.
    #[error("posture: dof {dof:?} is not a finite number ({value})")]
    NonFinite {
        /// The DOF's name.
        dof: String,
        /// Its value.
        value: f64,
    },
}

/// Checks that `q` is a posture of `model`: one finite value per DOF (values outside the
/// limits are postures too). The kinematics functions panic on a posture of the wrong
/// length; this says what is wrong instead.
pub fn check_posture(model: &Model, q: &[f64]) -> Result<(), PostureError> {
    if q.len() != model.dof_count() {
        return Err(PostureError::Length {
            expected: model.dof_count(),
            found: q.len(),
        });
    }
    match model.dofs().iter().zip(q).find(|(_, v)| !v.is_finite()) {
        Some((dof, value)) => Err(PostureError::NonFinite {
            dof: dof.name.clone(),
            value: *value,
        }),
        None => Ok(()),
    }
}

/// Panics with a message naming both sizes unless `q` has one value per DOF of `model`.
#[track_caller]
pub(crate) fn assert_posture_length(model: &Model, q: &[f64]) {
    assert!(
        q.len() == model.dof_count(),
        "posture has {} values; the model {:?} has {} dofs",
        q.len(),
        model.name(),
        model.dof_count()
    );
}

/// Scratch for kinematics of one model, owned by one thread.
#[derive(Debug, Clone)]
pub struct Workspace {
    world: Vec<IsometryMatrix3<f64>>,
    /// Per DOF: the world direction of its joint axis (z of `parent * fixed`).
    joint_axes: Vec<Vector3<f64>>,
    /// Per DOF: a world point on its joint axis.
    joint_origins: Vec<Vector3<f64>>,
    effector_positions: Vec<Vector3<f64>>,
    /// Per effector: d(position)/dq, 3 x dof_count.
    jacobians: Vec<Matrix3xX<f64>>,
    /// Per frame, padded to a multiple of four: its z angle (theta + q), then the angle's
    /// sine and cosine.
    angles: Vec<f64>,
    sines: Vec<f64>,
    cosines: Vec<f64>,
}

impl Workspace {
    /// A workspace sized for `model`.
    ///
    /// A workspace belongs to the model it was sized for: the functions of this module
    /// panic when given a workspace of another model's size.
    pub fn new(model: &Model) -> Workspace {
        let n = model.dof_count();
        Workspace {
            world: vec![IsometryMatrix3::identity(); model.frame_count()],
            joint_axes: vec![Vector3::zeros(); n],
            joint_origins: vec![Vector3::zeros(); n],
            effector_positions: vec![Vector3::zeros(); model.effector_count()],
            jacobians: vec![Matrix3xX::zeros(n); model.effector_count()],
            angles: vec![0.0; model.frame_count().next_multiple_of(4)],
            sines: vec![0.0; model.frame_count().next_multiple_of(4)],
            cosines: vec![0.0; model.frame_count().next_multiple_of(4)],
        }
    }

    /// Whether this workspace has the sizes of `model` (frames, DOFs, end-effectors).
    pub fn fits(&self, model: &Model) -> bool {
        self.world.len() == model.frame_count()
            && self.joint_axes.len() == model.dof_count()
            && self.effector_positions.len() == model.effector_count()
    }

    /// World transforms of every frame, in model frame order (after [`forward_kinematics`]).
    pub fn frame_transforms(&self) -> &[IsometryMatrix3<f64>] {
        &self.world
    }

    /// World position of end-effector `effector` (after [`forward_kinematics`]).
    ///
    /// # Panics
    ///
    /// If `effector` is not an index of the model's end-effectors.
    pub fn effector_position(&self, effector: usize) -> &Vector3<f64> {
        &self.effector_positions[effector]
    }

    /// World positions of all end-effectors, in model order.
    pub fn effector_positions(&self) -> &[Vector3<f64>] {
        &self.effector_positions
    }

    /// Jacobian of end-effector `effector`, 3 x dof_count (after [`effector_jacobians`]).
    ///
    /// # Panics
    ///
    /// If `effector` is not an index of the model's end-effectors.
    pub fn jacobian(&self, effector: usize) -> &Matrix3xX<f64> {
        &self.jacobians[effector]
    }

    /// World direction of DOF `dof`'s joint axis (after [`forward_kinematics`]).
    ///
    /// # Panics
    ///
    /// If `dof` is not an index of the model's DOFs.
    pub fn joint_axis(&self, dof: usize) -> &Vector3<f64> {
        &self.joint_axes[dof]
    }

    /// A world point on DOF `dof`'s joint axis (after [`forward_kinematics`]).
    ///
    /// # Panics
    ///
    /// If `dof` is not an index of the model's DOFs.
    pub fn joint_origin(&self, dof: usize) -> &Vector3<f64> {
        &self.joint_origins[dof]
    }
}

/// Computes every frame's world transform, every joint axis and every end-effector
/// position for posture `q` (length `model.dof_count()`).
///
/// Each frame is `parent * fixed * Rz(theta + q) * Tz(d) Tx(a) Rx(alpha)`. The z and x
/// rotations only mix two columns each, so they are applied as such (the general 3 x 3
/// products cost three times as much), and an identity `fixed` is skipped.
///
/// # Panics
///
/// If `q` does not have one value per DOF ([`check_posture`] says so without
/// panicking), or `ws` is not sized for `model` ([`Workspace::fits`]).
#[track_caller]
pub fn forward_kinematics(model: &Model, ws: &mut Workspace, q: &[f64]) {
    assert_posture_length(model, q);
    assert!(
        ws.fits(model),
        "the workspace was sized for another model than {:?}",
        model.name()
    );
    for (angle, frame) in ws.angles.iter_mut().zip(model.frames()) {
        *angle = frame.dh.theta + frame.dof.map_or(0.0, |dof| q[dof]);
    }
    sin_cos_all(&ws.angles, &mut ws.sines, &mut ws.cosines);
    for (i, frame) in model.frames().iter().enumerate() {
        let base = match frame.parent {
            Some(parent) if frame.fixed_is_identity => ws.world[parent],
            Some(parent) => ws.world[parent] * frame.fixed,
            None => frame.fixed,
        };
        let rotation = base.rotation.matrix();
        let (x, y, z) = (rotation.column(0), rotation.column(1), rotation.column(2));
        if let Some(dof) = frame.dof {
            ws.joint_axes[dof] = z.into_owned();
            ws.joint_origins[dof] = base.translation.vector;
        }
        let (sin, cos) = (ws.sines[i], ws.cosines[i]);
        // base * Rz: the x and y columns turn about z.
        let x_turned = x * cos + y * sin;
        let y_turned = y * cos - x * sin;
        // * Rx(alpha) (the tail's rotation, columns (1, 0, 0), (0, ca, sa), (0, -sa, ca)).
        let tail = frame.dh_tail.rotation.matrix();
        let (alpha_cos, alpha_sin) = (tail[(1, 1)], tail[(2, 1)]);
        let y_final = y_turned * alpha_cos + z * alpha_sin;
        let z_final = z * alpha_cos - y_turned * alpha_sin;
        // The tail's translation (a, 0, d) is in the turned frame.
        let translation = base.translation.vector
            + x_turned * frame.dh_tail.translation.vector.x
            + z * frame.dh_tail.translation.vector.z;
        ws.world[i] = IsometryMatrix3::from_parts(
            translation.into(),
            Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_turned, y_final, z_final])),
        );
    }
    for (e, effector) in model.effectors().iter().enumerate() {
        ws.effector_positions[e] = ws.world[effector.frame]
            .transform_point(&Point3::from(effector.point))
            .coords;
    }
}

/// The sines and cosines of `angles` (a multiple of four long), four at a time: `wide`'s
/// SIMD `sin_cos` is as accurate as `f64::sin_cos` (1 ulp) up to |angle| = 1e6 and a
/// third of its cost, and forward kinematics takes one per frame. Larger angles (not
/// joint angles, but not to be answered wrongly) go through `f64::sin_cos`.
fn sin_cos_all(angles: &[f64], sines: &mut [f64], cosines: &mut [f64]) {
    for ((angle, sine), cosine) in angles
        .chunks_exact(4)
        .zip(sines.chunks_exact_mut(4))
        .zip(cosines.chunks_exact_mut(4))
    {
        if angle.iter().all(|a| a.abs() <= 1e6) {
            let (sin, cos) = f64x4::from([angle[0], angle[1], angle[2], angle[3]]).sin_cos();
            sine.copy_from_slice(&sin.to_array());
            cosine.copy_from_slice(&cos.to_array());
        } else {
            for ((a, s), c) in angle.iter().zip(sine.iter_mut()).zip(cosine.iter_mut()) {
                (*s, *c) = a.sin_cos();
            }
        }
    }
}

/// Fills every end-effector's Jacobian from the joint axes of the last
/// [`forward_kinematics`]: column k is `axis_k x (p - origin_k)` for each DOF k that
/// moves the effector, zero otherwise.
///
/// # Panics
///
/// If `ws` is not sized for `model` ([`Workspace::fits`]).
#[track_caller]
pub fn effector_jacobians(model: &Model, ws: &mut Workspace) {
    assert!(
        ws.fits(model),
        "the workspace was sized for another model than {:?}",
        model.name()
    );
    for (e, effector) in model.effectors().iter().enumerate() {
        let p = ws.effector_positions[e];
        let jac = &mut ws.jacobians[e];
        for &k in &effector.support {
            let column = ws.joint_axes[k].cross(&(p - ws.joint_origins[k]));
            jac.set_column(k, &column);
        }
    }
}

/// End-effector positions for posture `q` (allocates a workspace: for one-off use).
///
/// # Panics
///
/// If `q` does not have one value per DOF ([`check_posture`] says so without panicking).
#[track_caller]
pub fn effector_positions(model: &Model, q: &[f64]) -> Vec<Vector3<f64>> {
    let mut ws = Workspace::new(model);
    forward_kinematics(model, &mut ws, q);
    ws.effector_positions
}

/// World transforms of every frame for posture `q` (allocates: for one-off use).
///
/// # Panics
///
/// If `q` does not have one value per DOF ([`check_posture`] says so without panicking).
#[track_caller]
pub fn frame_transforms(model: &Model, q: &[f64]) -> Vec<IsometryMatrix3<f64>> {
    let mut ws = Workspace::new(model);
    forward_kinematics(model, &mut ws, q);
    ws.world
}

/// How nearly in line (radians short of a straight angle) a joint, the joint before it
/// and an end-effector must be for the joint to count as straightening the chain, and
/// how nearly across the joint's axis the line must run.
const STRAIGHT_ANGLE: f64 = 0.1;
/// The shortest lever (m, from the joint axis) that makes a straight angle meaningful.
const MIN_LEVER: f64 = 0.02;

/// Per DOF, the limit at which it straightens the chain of an end-effector it moves, if
/// it has one, and which effectors' chains it straightens there (bit e for effector e;
/// effectors past the 64th are not looked at): an elbow at full extension, where the
/// joint before it, its axis and the hand are in a line across its axis with the other
/// DOFs at neutral. The joint before it is the nearest one up the chain whose axis point
/// is `MIN_LEVER` off this axis (for an elbow, the shoulder). From such a limit (a
/// singular posture) local solvers tend to keep the arm straight, and the optimum often
/// has it there: the fast solver starts both from it and from the joint bent into its
/// range, for the chains of the effectors that have targets.
pub(crate) fn straightening_limits(model: &Model) -> Vec<Option<Straightening>> {
    // One pass of forward kinematics at neutral: turning DOF i alone turns everything past
    // its joint about its axis, and moves nothing before it, so the hand at a limit is
    // the neutral hand turned by (limit - neutral). (A pass per DOF and limit made
    // compiling a 16,000-frame chain take 14 s.)
    let mut ws = Workspace::new(model);
    forward_kinematics(model, &mut ws, &model.neutral());
    let mut at_lower = vec![0u64; model.dof_count()];
    let mut at_upper = vec![0u64; model.dof_count()];
    for e in 0..model.effector_count().min(u64::BITS as usize) {
        for (at, &i) in model.effectors()[e].chain.iter().enumerate() {
            let dof = &model.dofs()[i];
            let (axis, origin) = (ws.joint_axes[i], ws.joint_origins[i]);
            let turned = |limit: f64| {
                let turn =
                    Rotation3::from_axis_angle(&Unit::new_unchecked(axis), limit - dof.neutral);
                origin + turn * (ws.effector_positions[e] - origin)
            };
            if straightens(model, &ws, e, at, turned(dof.lower)) {
                at_lower[i] |= 1 << e;
            }
            if straightens(model, &ws, e, at, turned(dof.upper)) {
                at_upper[i] |= 1 << e;
            }
        }
    }
    // The lower limit first, where both straighten some chain.
    (0..model.dof_count())
        .map(|i| {
            let dof = &model.dofs()[i];
            match (at_lower[i], at_upper[i]) {
                (0, 0) => None,
                (0, mask) => Some(Straightening {
                    limit: dof.upper,
                    effectors: mask,
                }),
                (mask, _) => Some(Straightening {
                    limit: dof.lower,
                    effectors: mask,
                }),
            }
        })
        .collect()
}

/// Where a DOF straightens effectors' chains (see [`straightening_limits`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Straightening {
    /// The DOF's limit at which the chains are straight.
    pub limit: f64,
    /// Bit e set when effector e's chain is straight there.
    pub effectors: u64,
}

/// Whether the joint at position `at` of effector `e`'s chain, the joint before it and
/// the effector, at `hand`, are in a line across the joint's axis, the joints where the
/// last [`forward_kinematics`] put them (see [`straightening_limits`]).
fn straightens(model: &Model, ws: &Workspace, e: usize, at: usize, hand: Vector3<f64>) -> bool {
    let chain = &model.effectors()[e].chain;
    let i = chain[at];
    let (axis, origin) = (ws.joint_axes[i], ws.joint_origins[i]);
    // Seen along the axis: offsets from it, projected on its normal plane.
    let off_axis = |p: Vector3<f64>| {
        let offset = p - origin;
        offset - axis * axis.dot(&offset)
    };
    let before = chain[..at]
        .iter()
        .rev()
        .map(|&k| ws.joint_origins[k])
        .find(|&p| off_axis(p).norm() >= MIN_LEVER);
    let Some(before) = before else {
        return false;
    };
    if off_axis(hand).norm() < MIN_LEVER {
        return false;
    }
    // In line through the axis, and across it: the segment from the joint before to the
    // hand lies in the axis' normal plane (a hinge, not a turn about the limb's own line).
    let in_line = off_axis(before).angle(&off_axis(hand)) >= std::f64::consts::PI - STRAIGHT_ANGLE;
    let across = (off_axis(before) - off_axis(hand)).norm();
    in_line && across >= STRAIGHT_ANGLE.cos() * (before - hand).norm()
}

/// Adds `sum_k weight_k * d^2 x_k / (dq dq)` — the second derivatives of end-effector
/// `effector`'s position contracted with `weight` — into `hessian` (dof_count x
/// dof_count), using the joint axes and Jacobian of the last [`forward_kinematics`] and
/// [`effector_jacobians`] (its entries come from `visit_weighted_position_hessian`).
///
/// # Panics
///
/// If `effector` is not an index of the model's end-effectors, or `hessian` is smaller
/// than dof_count x dof_count.
pub fn add_weighted_position_hessian(
    model: &Model,
    ws: &Workspace,
    effector: usize,
    weight: &Vector3<f64>,
    hessian: &mut nalgebra::DMatrix<f64>,
) {
    visit_weighted_position_hessian(model, ws, effector, weight, |i, j, entry| {
        hessian[(i, j)] += entry;
        if i != j {
            hessian[(j, i)] += entry;
        }
    });
}

/// Calls `visit(i, j, entry)` once for every pair of DOFs i, j on end-effector
/// `effector`'s chain with i = j or i an ancestor of j, where `entry` is
/// `sum_k weight_k * d^2 x_k / (dq_i dq_j)` (the Hessian is symmetric; every other entry
/// is zero).
///
/// For revolute joints i and j on the effector's chain, i the ancestor (or i = j),
/// d^2 x / (dq_i dq_j) = axis_i x (axis_j x (x - origin_j)) = axis_i x J_j: turning joint
/// i rotates both joint j's axis and its lever arm. So the contracted entry is
/// weight . (axis_i x J_j) = J_j . (weight x axis_i), one dot product per pair.
pub(crate) fn visit_weighted_position_hessian(
    model: &Model,
    ws: &Workspace,
    effector: usize,
    weight: &Vector3<f64>,
    mut visit: impl FnMut(usize, usize, f64),
) {
    let chain = &model.effectors()[effector].chain;
    let jacobian = &ws.jacobians[effector];
    for (a, &i) in chain.iter().enumerate() {
        let lever = weight.cross(&ws.joint_axes[i]);
        for &j in &chain[a..] {
            visit(i, j, lever.dot(&jacobian.fixed_view::<3, 1>(0, j)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::sin_cos_all;

    #[test]
    fn sines_and_cosines_four_at_a_time_match_the_scalar_ones() {
        // Joint-like angles, a chunk with one huge angle (the scalar path) and a NaN.
        let mut angles: Vec<f64> = (0..4000).map(|k| -7.0 + 14.0 * k as f64 / 3999.0).collect();
        angles.extend([0.3, 1e300, -2.0, 5.0, f64::NAN, 0.0, -0.0, 1e6]);
        let (mut sines, mut cosines) = (vec![0.0; angles.len()], vec![0.0; angles.len()]);
        sin_cos_all(&angles, &mut sines, &mut cosines);
        for ((a, s), c) in angles.iter().zip(&sines).zip(&cosines) {
            let (sin, cos) = a.sin_cos();
            if a.is_nan() {
                assert!(s.is_nan() && c.is_nan());
                continue;
            }
            assert!((s - sin).abs() <= 2.3e-16, "sin({a}): {s} against {sin}");
            assert!((c - cos).abs() <= 2.3e-16, "cos({a}): {c} against {cos}");
        }
    }
}
