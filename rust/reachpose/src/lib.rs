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
//!
//! Units are metres and radians; frame 0 has x to the body's left, y up, z forward, its
//! origin at the lowest spine joint. A model comes from a `reachpose-model/1` file
//! ([`Model::from_json`]), a built-in ([`Model::builtin`]) or code
//! ([`model::ModelFile`], then [`Model::compile`]). Bad input to a model or a solve is
//! an error ([`ModelError`], [`SolveError`]) naming the field at fault, never a status
//! and never a panic. The kernels below them (kinematics, the measure, the KKT check,
//! the body's posed vertices) panic, as slice indexing does, on a posture of the wrong
//! length or an index out of range, each under `# Panics`;
//! [`kinematics::check_posture`] checks a posture first.
//!
//! Many postures: one [`Model`] shared by every thread, one [`Solver`] per thread.
//!
//! ```
//! use reachpose::{Model, Problem, SolveOptions, Solver, Status};
//!
//! let model = Model::default_model();
//! let right = model.effector_index("right_hand").unwrap();
//! let left = model.effector_index("left_hand").unwrap();
//! let rows: Vec<Problem> = (0..4)
//!     .map(|k| {
//!         let y = -0.05 + 0.05 * k as f64;
//!         Problem::new()
//!             .with_target(right, [-0.40, y, 0.38])
//!             .with_target(left, [0.39, y, 0.40])
//!     })
//!     .collect();
//! let options = SolveOptions::default();
//! std::thread::scope(|scope| {
//!     for half in rows.chunks(2) {
//!         let (model, options) = (&model, &options);
//!         scope.spawn(move || {
//!             let mut solver = Solver::new(model);
//!             for problem in half {
//!                 let solution = solver.solve(problem, options).unwrap();
//!                 assert_eq!(solution.status, Status::Converged);
//!             }
//!         });
//!     }
//! });
//! ```
//!
//! The crate's [`nalgebra`] is re-exported, for the vectors of [`Solution`] and the
//! transforms of [`kinematics`].

#![warn(missing_docs)]

pub use nalgebra;

pub mod anthropometry;
pub mod body;
mod fast;
pub mod kinematics;
pub mod measure;
pub mod model;
pub mod paper;
pub mod sampling;
pub mod solve;

pub use kinematics::{PostureError, Workspace, effector_jacobians, forward_kinematics};
pub use model::{Model, ModelError, ModelFile};
pub use solve::{
    ConstraintForm, EffectorResult, Follow, KktReport, Problem, Solution, SolveError, SolveOptions,
    Solver, SolverKind, Status, Target, solve, solve_batch, solve_batch_until,
};
