//! Human performance measures. Joint displacement (paper eq. 9):
//! `f(q) = sum_i w_i (q_i - q_i_neutral)^2`, with `w_i` depending on the sign of the
//! displacement (`weight_neg` below neutral, `weight_pos` above).

use crate::model::{Dof, Model};

/// The weight that applies to `dof` at value `q`.
#[inline]
pub fn weight_at(dof: &Dof, q: f64) -> f64 {
    if q < dof.neutral {
        dof.weight_neg
    } else {
        dof.weight_pos
    }
}

/// Joint displacement of posture `q` (eq. 9).
///
/// ```
/// use reachpose::{Model, measure::joint_displacement};
///
/// let model = Model::default_model();
/// let mut q = model.neutral();
/// assert_eq!(joint_displacement(&model, &q), 0.0);
/// q[0] += 0.1; // spine_1_lateral, weight 100 either way
/// assert!((joint_displacement(&model, &q) - 100.0 * 0.1 * 0.1).abs() < 1e-12);
/// ```
///
/// # Panics
///
/// If `q` does not have one value per DOF
/// ([`check_posture`](crate::kinematics::check_posture) says so without panicking).
#[track_caller]
pub fn joint_displacement(model: &Model, q: &[f64]) -> f64 {
    crate::kinematics::assert_posture_length(model, q);
    model
        .dofs()
        .iter()
        .zip(q)
        .map(|(dof, &v)| weight_at(dof, v) * (v - dof.neutral).powi(2))
        .sum()
}

/// Joint displacement of posture `q` and its gradient, written into `gradient`.
/// The measure is continuously differentiable; its Hessian is diagonal, `2 w_i`.
///
/// # Panics
///
/// If `q` or `gradient` does not have one value per DOF.
#[track_caller]
pub fn joint_displacement_with_gradient(model: &Model, q: &[f64], gradient: &mut [f64]) -> f64 {
    crate::kinematics::assert_posture_length(model, q);
    crate::kinematics::assert_posture_length(model, gradient);
    let mut value = 0.0;
    for ((dof, &v), g) in model.dofs().iter().zip(q).zip(gradient.iter_mut()) {
        let w = weight_at(dof, v);
        let displacement = v - dof.neutral;
        value += w * displacement * displacement;
        *g = 2.0 * w * displacement;
    }
    value
}
