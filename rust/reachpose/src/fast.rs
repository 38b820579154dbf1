//! The structure-exploiting SQP solver (issue 3). Not yet written: answers
//! `not_converged` so that selecting it is never mistaken for an answer.

use nalgebra::Vector3;

use crate::kinematics::Workspace;
use crate::model::Model;
use crate::solve::{Outcome, SolveOptions, Status, Target};

/// Solves the problem stated by `targets` (sorted by effector) over the DOFs `free`
/// (the others held at `start`), from `start` (within the limits).
pub(crate) fn solve(
    _model: &Model,
    _workspace: &mut Workspace,
    _targets: &[Target],
    _free: &[usize],
    start: &[f64],
    _options: &SolveOptions,
) -> Outcome {
    let _ = Vector3::<f64>::zeros();
    Outcome {
        status: Status::NotConverged,
        q: start.to_vec(),
        iterations: 0,
        evaluations: 0,
        message: Some("the fast solver is not implemented yet".into()),
    }
}
