//! reachpose: optimization-based posture prediction for a dual-arm digital human.
//!
//! Given target points for end-effectors (the hands), find the joint angles of a
//! Denavit-Hartenberg model that minimise weighted displacement from a neutral posture
//! (joint displacement, Farrell, Marler & Abdel-Malek, SAE 2005-01-2686, eq. 9) subject
//! to each hand reaching its target and every joint staying within its limits.
//!
//! ```
//! use reachpose::{Model, Problem, SolveOptions, Status, solve};
//!
//! let model = Model::default_model();
//! let right = model.effector_index("right_hand").unwrap();
//! let problem = Problem::new().with_target(right, [-0.30, 0.10, 0.35]);
//! let solution = solve(&model, &problem, &SolveOptions::default()).unwrap();
//! assert_eq!(solution.status, Status::Converged);
//! assert!(solution.effectors[0].error < 1e-5);
//! ```
//!
//! The data flows one way: model file -> [`Model`] -> [`Problem`] -> [`solve()`] ->
//! [`Solution`]. A [`Model`] is immutable and shared; scratch lives in a
//! [`kinematics::Workspace`] (or a [`Solver`]) owned by one thread.

pub mod anthropometry;
pub mod body;
mod fast;
pub mod kinematics;
pub mod measure;
pub mod model;
pub mod paper;
pub mod sampling;
pub mod solve;

pub use kinematics::{Workspace, effector_jacobians, forward_kinematics};
pub use model::{Model, ModelError, ModelFile};
pub use solve::{
    EffectorResult, Follow, Problem, Solution, SolveError, SolveOptions, Solver, SolverKind,
    Status, solve,
};
