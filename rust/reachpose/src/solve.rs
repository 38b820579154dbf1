//! The posture-prediction NLP (paper eqs. 7-9) and its solver.
//!
//! find q minimising joint displacement f(q) (eq. 9) subject to each targeted
//! end-effector reaching its target and every joint within its limits.
//!
//! The reference solver is SLSQP (the `slsqp` crate, a translation of NLopt's SLSQP).
//! How the problem is stated to it matters (see `ConstraintForm`): the variables are
//! scaled by sqrt(w) so the objective's Hessian is near the identity BFGS starts from, and
//! each hand's reach is the paper's squared distance by default; two other statements
//! (component bounds, plain distance) are there to measure against it.
//!
//! Unreachable targets: a least-miss phase finds the smallest sum of squared misses
//! within the limits; a last phase then minimises f among the postures that miss by no
//! more than that (INTERFACES.md section 2).

use std::borrow::Borrow;
use std::cell::RefCell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use nalgebra::{DMatrix, DVector, Vector3};
use thiserror::Error;

use crate::kinematics::{Workspace, effector_jacobians, forward_kinematics};
use crate::measure::{joint_displacement, joint_displacement_with_gradient};
use crate::model::Model;

/// Default reach tolerance: 0.01 mm.
pub const DEFAULT_TOLERANCE: f64 = 1e-5;

/// The finest reach tolerance a solve accepts (metres): three orders above the rounding
/// of forward kinematics at body scale. Below about 1e-15 m reachable targets could not
/// be met and were answered `unreachable`.
pub const MIN_TOLERANCE: f64 = 1e-12;

/// The coarsest reach tolerance a solve accepts (metres), the bound on target coordinates:
/// a ball wider than any reach. Above about 1e154 m its square overflowed, and the reference
/// solver spent its whole budget.
pub const MAX_TOLERANCE: f64 = MAX_TARGET_COORDINATE;

/// Default of [`SolveOptions::starts`]: the fast solver's 4 designed start postures and
/// 4 of its 6 spread ones; 10 runs them all. (docs/solvers.md, "Fewer starts": since the first run
/// approaches as the reference does, 8 starts agree with the reference at least as
/// often as 10 did before on nearly every set measured, for 8 % fewer instructions; 6
/// would save 19 %, but one-hand problems fell below 99 %.)
pub const DEFAULT_STARTS: usize = 8;

/// The answer's kind (INTERFACES.md section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Status {
    /// Every target within tolerance and a local optimum found (KKT conditions hold).
    Converged,
    /// Some target cannot be reached within the limits: the closest posture is returned.
    Unreachable,
    /// The solver stopped early; `Solution::message` says why.
    NotConverged,
}

impl Status {
    /// The name used in `reachpose-solution/1`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Converged => "converged",
            Status::Unreachable => "unreachable",
            Status::NotConverged => "not_converged",
        }
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which solver answers.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolverKind {
    /// SLSQP from the `slsqp` crate: the established general-purpose solver.
    Reference,
    /// The structure-exploiting SQP of `crate::fast`.
    #[default]
    Fast,
}

impl SolverKind {
    /// The name used on the command line and in provenance records.
    pub fn as_str(&self) -> &'static str {
        match self {
            SolverKind::Reference => "reference",
            SolverKind::Fast => "fast",
        }
    }
}

/// How a hand's reach is stated to the reference solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ConstraintForm {
    /// The paper's eq. 8: ||x - t||^2 <= eps (eps = (tol / 2)^2). Measured the most
    /// reliable with SLSQP despite its vanishing gradient at the target (README).
    #[default]
    SquaredDistance,
    /// Three pairs of bounds per hand, |x_c - t_c| <= tol / (2 sqrt 3): full-rank,
    /// non-vanishing gradients; the near-opposite pairs leave SLSQP roundoff-limited.
    Components,
    /// ||x - t|| <= r: the paper's constraint with its square root taken, so the gradient
    /// has unit size at the boundary.
    Distance,
}

/// Options of a solve. `Default` gives the documented values.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveOptions {
    /// Reach tolerance in metres (default 1e-5, 0.01 mm): a target counts as reached when
    /// the hand is within this distance of it.
    pub tolerance: f64,
    /// The reference solver's budget of function evaluations per SLSQP run (default 3000,
    /// at least 1; a solve runs several: its phases, constraint forms and least-miss
    /// starts). A solve whose budget runs out before it has an answer is `not_converged`,
    /// with a message saying so. The fast solver has limits of its own (150 SQP iterations
    /// a run, 1,000 least-miss steps) and does not read it.
    pub max_evaluations: usize,
    /// Which solver answers (default [`SolverKind::Fast`]).
    pub solver: SolverKind,
    /// How the reference solver states a hand's reach (default
    /// [`ConstraintForm::SquaredDistance`], the paper's); the fast solver ignores it.
    pub constraint_form: ConstraintForm,
    /// Relative tolerance of the KKT check a `converged` answer passes (default 1e-3; a
    /// positive number, infinity accepting any posture that reaches the targets).
    pub kkt_tolerance: f64,
    /// The most start postures a cold solve of the fast solver runs, keeping the lowest
    /// local optimum (default [`DEFAULT_STARTS`], at least 1). Fewer is faster and finds
    /// a worse optimum more often (docs/solvers.md, "Fewer starts"); a start that fails is still
    /// followed by more until one converges. A warm start runs once; the reference
    /// solver runs once from its start.
    pub starts: usize,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            tolerance: DEFAULT_TOLERANCE,
            max_evaluations: 3000,
            solver: SolverKind::default(),
            constraint_form: ConstraintForm::SquaredDistance,
            kkt_tolerance: 1e-3,
            starts: DEFAULT_STARTS,
        }
    }
}

/// A target position for one end-effector, metres in frame 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Index into [`Model::effectors`].
    pub effector: usize,
    /// Where the end-effector should be, metres in frame 0.
    pub position: Vector3<f64>,
}

/// What to solve: targets, an optional warm start, DOFs held still.
///
/// An end-effector without a target is free (a hand left to hang). What the builders
/// are given is checked when the problem is solved ([`check_problem`]): an effector
/// index out of range, two targets for one effector, a NaN, infinite or too distant
/// coordinate, a start posture of the wrong length or with a NaN, a locked index out of
/// range are each a [`SolveError`] naming what is wrong.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Problem {
    /// One target per constrained end-effector, in any order.
    pub targets: Vec<Target>,
    /// Start posture (warm start); the neutral posture when `None`. Values outside the
    /// limits are clamped into them.
    pub initial: Option<Vec<f64>>,
    /// DOFs held at their starting value (the initial posture's, or neutral).
    pub locked: Vec<usize>,
}

impl Problem {
    /// A problem with no targets (its answer is the neutral posture).
    pub fn new() -> Problem {
        Problem::default()
    }
    /// `targets` with every DOF of `model` but `free` locked: the problem a solver's
    /// internal state (sorted targets, free DOFs) stands for, for the KKT check.
    pub(crate) fn over_free(model: &Model, targets: &[Target], free: &[usize]) -> Problem {
        Problem {
            targets: targets.to_vec(),
            initial: None,
            locked: (0..model.dof_count())
                .filter(|i| !free.contains(i))
                .collect(),
        }
    }
    /// Adds a target for end-effector `effector` (an index into `Model::effectors`).
    #[must_use = "with_target returns the problem with the target; the original is moved"]
    pub fn with_target(mut self, effector: usize, position: [f64; 3]) -> Problem {
        self.targets.push(Target {
            effector,
            position: Vector3::from(position),
        });
        self
    }
    /// Starts the solve from posture `q` (one value per DOF; clamped into the limits), a
    /// warm start: the answer is then the local optimum nearest `q`, as for the next
    /// frame of a motion (see also [`Solver::follow`]). A start whose free DOFs are all
    /// at neutral is the cold start itself: the fast solver then tries its several
    /// starts, as without one.
    #[must_use = "with_initial returns the problem with the start; the original is moved"]
    pub fn with_initial(mut self, q: Vec<f64>) -> Problem {
        self.initial = Some(q);
        self
    }
    /// Holds the DOFs with these indices at their starting value (the initial posture's,
    /// or neutral). Replaces any DOFs locked before; an index may repeat.
    #[must_use = "with_locked returns the problem with the locks; the original is moved"]
    pub fn with_locked(mut self, dofs: Vec<usize>) -> Problem {
        self.locked = dofs;
        self
    }
}

/// Bad input to a solve. Every variant names what is at fault.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SolveError {
    /// A target's effector index is not an index into [`Model::effectors`].
    #[error("end-effector index {index} is out of range (the model has {count})")]
    UnknownEffector {
        /// The index given.
        index: usize,
        /// How many end-effectors the model has.
        count: usize,
    },
    /// Two targets for one end-effector.
    #[error("two targets for end-effector {effector:?}")]
    DuplicateTarget {
        /// The end-effector's name.
        effector: String,
    },
    /// A target coordinate is NaN or infinite.
    #[error("target for {effector:?}: {axis} is not a finite number ({value})")]
    NonFiniteTarget {
        /// The end-effector's name.
        effector: String,
        /// `x`, `y` or `z`.
        axis: &'static str,
        /// The coordinate.
        value: f64,
    },
    /// A target coordinate beyond [`MAX_TARGET_COORDINATE`].
    #[error(
        "target for {effector:?}: {axis} = {value:e} m is farther out than any target can be \
         ({MAX_TARGET_COORDINATE:e} m)"
    )]
    TargetTooFar {
        /// The end-effector's name.
        effector: String,
        /// `x`, `y` or `z`.
        axis: &'static str,
        /// The coordinate, metres.
        value: f64,
    },
    /// The start posture does not have one value per DOF.
    #[error("initial posture has {found} values; the model has {expected} dofs")]
    InitialLength {
        /// The model's DOF count.
        expected: usize,
        /// The posture's length.
        found: usize,
    },
    /// A value of the start posture is NaN or infinite.
    #[error("initial posture: dof {dof:?} is not a finite number ({value})")]
    NonFiniteInitial {
        /// The DOF's name.
        dof: String,
        /// Its value.
        value: f64,
    },
    /// A locked index is not an index of the model's DOFs.
    #[error("locked dof index {index} is out of range (the model has {count} dofs)")]
    UnknownDof {
        /// The index given.
        index: usize,
        /// How many DOFs the model has.
        count: usize,
    },
    /// `SolveOptions::tolerance` is NaN, infinite, zero or negative.
    #[error("tolerance must be a positive finite number of metres (got {0})")]
    BadTolerance(f64),
    /// `SolveOptions::tolerance` is below [`MIN_TOLERANCE`].
    #[error(
        "tolerance {0:e} m is finer than double precision resolves at body scale (at least \
         {MIN_TOLERANCE:e} m)"
    )]
    ToleranceTooFine(f64),
    /// `SolveOptions::tolerance` is above [`MAX_TOLERANCE`].
    #[error("tolerance {0:e} m is wider than any reach (at most {MAX_TOLERANCE:e} m)")]
    ToleranceTooCoarse(f64),
    /// `SolveOptions::starts` is 0.
    #[error("starts must be at least 1 (got 0)")]
    NoStarts,
    /// `SolveOptions::max_evaluations` is 0.
    #[error("max_evaluations must be at least 1 (got 0)")]
    NoEvaluations,
    /// `SolveOptions::kkt_tolerance` is NaN, zero or negative: no posture could meet it.
    #[error("kkt_tolerance must be a positive number (got {0})")]
    BadKktTolerance(f64),
}

/// The answer for one targeted end-effector.
#[derive(Debug, Clone, PartialEq)]
pub struct EffectorResult {
    /// Index into [`Model::effectors`].
    pub effector: usize,
    /// The target, metres in frame 0.
    pub target: Vector3<f64>,
    /// Where the end-effector is in posture `Solution::q` (its forward kinematics).
    pub reached: Vector3<f64>,
    /// Distance from `reached` to `target`, metres.
    pub error: f64,
}

/// A predicted posture.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// What kind of answer this is.
    pub status: Status,
    /// The posture, one value per DOF (radians), within the limits; locked DOFs at their
    /// starting value. For `unreachable`, the closest posture.
    pub q: Vec<f64>,
    /// Joint displacement (eq. 9) at `q`.
    pub objective: f64,
    /// One entry per targeted end-effector, in model order.
    pub effectors: Vec<EffectorResult>,
    /// The solver's iterations; for the reference solver (which does not report its
    /// iterations) its count of evaluations at distinct postures, over all phases.
    pub iterations: usize,
    /// Forward-kinematics evaluations, over all phases.
    pub evaluations: usize,
    /// Wall-clock time of the solve, microseconds.
    pub solve_time_us: f64,
    /// Why the solver stopped early (`not_converged`), or what else happened.
    pub message: Option<String>,
}

impl Solution {
    /// The largest miss distance over the targeted end-effectors (0 without targets).
    pub fn max_error(&self) -> f64 {
        self.effectors.iter().map(|e| e.error).fold(0.0, f64::max)
    }
}

/// Residuals of the first-order optimality (KKT) conditions at a posture.
///
/// The hand constraints are taken in the form x_e(q) = t_e (the paper's
/// ||x_e - t_e||^2 <= eps as eps -> 0, and how the fast solver states them), so their
/// multipliers are free in sign; the joint limits are inequalities whose multipliers
/// must be >= 0 where the limit is active and are 0 elsewhere (complementarity by
/// construction: only DOFs at a limit get one).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KktReport {
    /// |grad f + J^T mu|_inf over the free DOFs off their limits, relative to
    /// max(1, |grad f|_inf); mu by least squares.
    pub stationarity: f64,
    /// The most negative limit multiplier, relative as above (>= 0 is right).
    pub min_limit_multiplier: f64,
    /// The largest miss distance, metres (feasibility).
    pub max_miss: f64,
    /// Number of free DOFs at a limit.
    pub active_limits: usize,
}

impl KktReport {
    /// Whether the conditions hold: stationarity and multiplier signs within
    /// `tolerance` (relative), every target within `reach_tolerance` metres.
    pub fn holds(&self, tolerance: f64, reach_tolerance: f64) -> bool {
        self.stationarity <= tolerance
            && self.min_limit_multiplier >= -tolerance
            && self.max_miss <= reach_tolerance
    }
}

/// A DOF within this many radians of a limit counts as at the limit.
pub const AT_LIMIT: f64 = 1e-7;

/// The KKT residuals of posture `q` for `problem` (see [`KktReport`]).
///
/// # Panics
///
/// If `q` is not a posture of `model` or a target's effector index is out of range
/// ([`check_posture`](crate::kinematics::check_posture) and [`check_problem`] say so
/// without panicking), or `ws` is not sized for `model`.
#[track_caller]
pub fn kkt_residuals(model: &Model, ws: &mut Workspace, problem: &Problem, q: &[f64]) -> KktReport {
    forward_kinematics(model, ws, q);
    effector_jacobians(model, ws);
    let n = model.dof_count();
    let mut grad_f = vec![0.0; n];
    joint_displacement_with_gradient(model, q, &mut grad_f);
    let reference = grad_f
        .iter()
        .fold(model.weight_unit(), |m, g| m.max(g.abs()));

    let mut off_limits = Vec::new();
    let mut at_lower = Vec::new();
    let mut at_upper = Vec::new();
    for (i, d) in model.dofs().iter().enumerate() {
        if problem.locked.contains(&i) || d.is_fixed() {
            // Held: its multiplier has either sign.
            continue;
        }
        if q[i] - d.lower <= AT_LIMIT {
            at_lower.push(i);
        } else if d.upper - q[i] <= AT_LIMIT {
            at_upper.push(i);
        } else {
            off_limits.push(i);
        }
    }
    // Constraint gradient rows: three per target (the rows of its Jacobian).
    let rows = 3 * problem.targets.len();
    let jacobian_row =
        |r: usize, i: usize| ws.jacobian(problem.targets[r / 3].effector)[(r % 3, i)];
    // The hand multipliers by least squares over the DOFs off their limits. When those
    // do not determine them (fewer such DOFs than hand rows, or a singular arm), the
    // limits' multipliers decide: see `bounded_kkt_fit`.
    let (mu, determined) = if rows == 0 {
        (DVector::zeros(0), true)
    } else if off_limits.is_empty() {
        (DVector::zeros(rows), false)
    } else {
        let a = DMatrix::from_fn(off_limits.len(), rows, |k, r| {
            jacobian_row(r, off_limits[k])
        });
        let rhs = DVector::from_fn(off_limits.len(), |k, _| -grad_f[off_limits[k]]);
        let svd = a.svd(true, true);
        let rank = svd.rank(1e-9 * svd.singular_values.max().max(f64::MIN_POSITIVE));
        let mu = svd
            .solve(&rhs, 1e-12)
            .unwrap_or_else(|_| DVector::zeros(rows));
        (mu, rank == rows)
    };
    let max_miss = problem
        .targets
        .iter()
        .map(|t| (ws.effector_position(t.effector) - t.position).norm())
        .fold(0.0, f64::max);
    let active_limits = at_lower.len() + at_upper.len();
    let lagrangian_gradient =
        |i: usize| grad_f[i] + (0..rows).map(|r| mu[r] * jacobian_row(r, i)).sum::<f64>();
    let stationarity = off_limits
        .iter()
        .map(|&i| lagrangian_gradient(i).abs())
        .fold(0.0, f64::max);
    // At a lower limit the multiplier is dL/dq (>= 0); at an upper limit, -dL/dq.
    let min_limit_multiplier = at_lower
        .iter()
        .map(|&i| lagrangian_gradient(i))
        .chain(at_upper.iter().map(|&i| -lagrangian_gradient(i)))
        .fold(0.0, f64::min);
    if !determined && active_limits > 0 {
        let limits: Vec<(usize, f64)> = at_lower
            .iter()
            .map(|&i| (i, 1.0))
            .chain(at_upper.iter().map(|&i| (i, -1.0)))
            .collect();
        let residual = bounded_kkt_fit(&grad_f, &off_limits, &limits, rows, jacobian_row);
        // Kept where it comes closer than the least-squares multipliers do.
        if residual < stationarity.max(-min_limit_multiplier) {
            return KktReport {
                stationarity: residual / reference,
                min_limit_multiplier: 0.0,
                max_miss,
                active_limits,
            };
        }
    }
    KktReport {
        stationarity: stationarity / reference,
        min_limit_multiplier: min_limit_multiplier / reference,
        max_miss,
        active_limits,
    }
}

/// The KKT residual where the DOFs off their limits leave the hand multipliers mu free:
/// min |grad f + J' mu - s lambda| over mu and lambda >= 0 (s_k = 1 at a lower limit,
/// -1 at an upper; `limits` are (DOF, s)), over the free DOFs, by Lawson and Hanson's
/// active-set NNLS with mu unconstrained. Returns the largest residual. (With the
/// multipliers fitted over no rows, a posture with every DOF on a limit, the only one
/// that reaches, had failed the check: found by an outside review on a two-link arm.)
fn bounded_kkt_fit(
    grad_f: &[f64],
    off_limits: &[usize],
    limits: &[(usize, f64)],
    rows: usize,
    jacobian_row: impl Fn(usize, usize) -> f64,
) -> f64 {
    // Equations: one per free DOF; unknowns: mu (rows), then one lambda per limit.
    let dofs: Vec<usize> = off_limits
        .iter()
        .copied()
        .chain(limits.iter().map(|l| l.0))
        .collect();
    let unknowns = rows + limits.len();
    let a = DMatrix::from_fn(dofs.len(), unknowns, |e, u| {
        if u < rows {
            jacobian_row(u, dofs[e])
        } else if dofs[e] == limits[u - rows].0 {
            -limits[u - rows].1
        } else {
            0.0
        }
    });
    let b = DVector::from_fn(dofs.len(), |e, _| -grad_f[dofs[e]]);
    let scale = b.amax().max(a.amax()).max(f64::MIN_POSITIVE);
    // Least squares over the unknowns in `passive` (the rest are 0).
    let fit = |passive: &[bool]| {
        let columns: Vec<usize> = (0..unknowns).filter(|&u| passive[u]).collect();
        let sub = DMatrix::from_fn(dofs.len(), columns.len(), |e, c| a[(e, columns[c])]);
        let solved = sub
            .svd(true, true)
            .solve(&b, 1e-12)
            .unwrap_or_else(|_| DVector::zeros(columns.len()));
        let mut x = DVector::zeros(unknowns);
        for (c, &u) in columns.iter().enumerate() {
            x[u] = solved[c];
        }
        x
    };
    let mut passive: Vec<bool> = (0..unknowns).map(|u| u < rows).collect();
    let mut x = fit(&passive);
    for _ in 0..3 * unknowns {
        // The lambda at 0 whose increase lowers the residual most.
        let gradient = a.transpose() * (&b - &a * &x);
        let entering = (rows..unknowns)
            .filter(|&u| !passive[u])
            .max_by(|&u, &v| gradient[u].total_cmp(&gradient[v]));
        match entering {
            Some(u) if gradient[u] > 1e-12 * scale * scale => passive[u] = true,
            _ => break,
        }
        // Fit the passive set; while a lambda would go negative, step back to where the
        // first reaches 0 and drop it.
        loop {
            let trial = fit(&passive);
            let negative: Vec<usize> = (rows..unknowns)
                .filter(|&u| passive[u] && trial[u] <= 0.0)
                .collect();
            if negative.is_empty() {
                x = trial;
                break;
            }
            // The first to reach 0 leaves (set to 0 outright, whatever the rounding, so
            // that every round drops one and the loop ends), with any others at 0.
            let (first, step) = negative
                .iter()
                .map(|&u| {
                    // x >= 0 >= trial: the fraction of the way from x to trial where it is 0.
                    let gap = x[u] - trial[u];
                    (
                        u,
                        if gap > 0.0 {
                            (x[u] / gap).min(1.0)
                        } else {
                            0.0
                        },
                    )
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("negative is not empty");
            x += (trial - &x) * step;
            x[first] = 0.0;
            passive[first] = false;
            for u in rows..unknowns {
                if passive[u] && x[u] <= 1e-15 * scale {
                    passive[u] = false;
                    x[u] = 0.0;
                }
            }
        }
    }
    (&a * &x - &b).amax()
}

/// Solves `problem` on `model` (allocates a [`Solver`]; keep one for repeated solves).
///
/// Bad input (see [`check_problem`]) is an error, never a status: `Ok` is an answer,
/// `converged`, `unreachable` (the closest posture) or `not_converged` (with a message).
///
/// ```
/// use reachpose::{Model, Problem, SolveOptions, Status, solve};
///
/// let model = Model::default_model();
/// let right = model.effector_index("right_hand").unwrap();
/// // Two metres out: the closest posture, and how far the hand misses.
/// let far = Problem::new().with_target(right, [-2.0, 0.0, 0.0]);
/// let solution = solve(&model, &far, &SolveOptions::default())?;
/// assert_eq!(solution.status, Status::Unreachable);
/// assert!(solution.effectors[0].error > 1.0);
/// // A NaN is bad input, an error naming it.
/// let bad = Problem::new().with_target(right, [f64::NAN, 0.0, 0.0]);
/// let error = solve(&model, &bad, &SolveOptions::default()).unwrap_err();
/// assert!(error.to_string().contains("right_hand"));
/// # Ok::<(), reachpose::SolveError>(())
/// ```
pub fn solve(
    model: &Model,
    problem: &Problem,
    options: &SolveOptions,
) -> Result<Solution, SolveError> {
    Solver::new(model).solve(problem, options)
}

/// Solves every problem of `problems` as [`solve`] does, each independently (from its own
/// start or neutral, so an answer depends on its problem only), in parallel on rayon's
/// current thread pool (run it inside `ThreadPool::install` to choose the threads), each
/// worker with a [`Solver`] of its own; the answers in input order.
#[must_use = "the answers, and any problem's error, are in the returned rows"]
pub fn solve_batch(
    model: &Model,
    problems: &[Problem],
    options: &SolveOptions,
) -> Vec<Result<Solution, SolveError>> {
    solve_batch_until(model, problems, options, &AtomicBool::new(false))
        .unwrap_or_else(|| unreachable!("nothing sets the stop flag"))
}

/// As [`solve_batch`], unless `stop` is set meanwhile (by another thread: an interrupt):
/// then the rows not yet begun are not solved, and the answer is None, once those begun
/// have ended.
#[must_use = "the answers, and any problem's error, are in the returned rows"]
pub fn solve_batch_until(
    model: &Model,
    problems: &[Problem],
    options: &SolveOptions,
    stop: &AtomicBool,
) -> Option<Vec<Result<Solution, SolveError>>> {
    use rayon::prelude::*;
    problems
        .par_iter()
        .map_init(
            || Solver::new(model),
            |solver, problem| {
                (!stop.load(Ordering::Relaxed)).then(|| solver.solve(problem, options))
            },
        )
        .collect()
}

/// A solver bound to a model, with its own scratch: one per thread.
#[derive(Debug, Clone)]
pub struct Solver<'m> {
    model: &'m Model,
    workspace: Workspace,
}

/// The answers of [`Solver::follow`], one per frame, in order.
#[derive(Debug)]
#[must_use = "iterators are lazy: nothing is solved until the answers are taken"]
pub struct Follow<'a, 'm, I> {
    solver: &'a mut Solver<'m>,
    frames: I,
    options: &'a SolveOptions,
    /// The last answer's posture, where the next frame starts.
    last: Option<Vec<f64>>,
}

impl<I> Iterator for Follow<'_, '_, I>
where
    I: Iterator,
    I::Item: Borrow<Problem>,
{
    type Item = Result<Solution, SolveError>;

    fn next(&mut self) -> Option<Self::Item> {
        let frame = self.frames.next()?;
        let frame: &Problem = frame.borrow();
        let start = self.last.as_deref().or(frame.initial.as_deref());
        let answer = self.solver.solve_from(frame, start, self.options);
        if let Ok(solution) = &answer {
            self.last = Some(solution.q.clone());
        }
        Some(answer)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        self.frames.size_hint()
    }
}

/// Per-DOF variable scale: z = s (q - neutral) with s = sqrt of the DOF's typical weight
/// in the model's [`Model::weight_unit`], so the objective SLSQP sees (f in that unit,
/// see `Evaluator::objective`) is close to |z|^2 whatever the weights' scale (with
/// weights times 1e-4 it had answered `unreachable` for a target m50 reaches).
fn variable_scale(model: &Model, dof: usize) -> f64 {
    let d = &model.dofs()[dof];
    // The geometric mean of the two weights, as a product of square roots: the product
    // itself overflows for weights above 1e154.
    let typical = d.weight_neg.sqrt() * d.weight_pos.sqrt() / model.weight_unit();
    if typical > 1e-6 { typical.sqrt() } else { 1.0 }
}

/// Hand constraints are stated in centimetres: values of order one suit SLSQP's
/// least-squares subproblem better than metres.
const CONSTRAINT_SCALE: f64 = 100.0;

/// The fraction of the tolerance the solvers aim inside, so a converged hand is within
/// tolerance with room for rounding.
pub(crate) const INTERNAL_TOLERANCE_FRACTION: f64 = 0.5;

impl<'m> Solver<'m> {
    /// A solver for `model`, with scratch sized for it. A solver answers for its model
    /// only; solves on another model need a solver of their own.
    pub fn new(model: &'m Model) -> Solver<'m> {
        Solver {
            model,
            workspace: Workspace::new(model),
        }
    }

    /// The model this solver answers for.
    pub fn model(&self) -> &'m Model {
        self.model
    }

    /// Solves one problem (see [`solve()`]); the scratch is reused from solve to solve.
    pub fn solve(
        &mut self,
        problem: &Problem,
        options: &SolveOptions,
    ) -> Result<Solution, SolveError> {
        self.solve_from(problem, problem.initial.as_deref(), options)
    }

    /// Solves `frames` in order as the frames of one motion, lazily: each frame after the
    /// first starts from the previous frame's answer (a warm start), so the postures
    /// follow one local optimum continuously, until it ends (a fold, where the posture
    /// jumps to another however finely the path is sampled). Solved cold, neighbouring
    /// frames may each find a different local optimum and the pose jumps between them
    /// (docs/solvers.md, "Following a path"); warm solves are also several times
    /// cheaper. The first frame
    /// starts as it says (neutral unless it has an `initial`); the later frames' own
    /// `initial` is replaced by the previous answer. A frame that is bad input yields its
    /// error, and the next starts from the last answer before it.
    ///
    /// ```
    /// use reachpose::{Model, Problem, SolveOptions, Solver, Status};
    ///
    /// let model = Model::default_model();
    /// let right = model.effector_index("right_hand").unwrap();
    /// let frames: Vec<Problem> = (0..10)
    ///     .map(|k| Problem::new().with_target(right, [-0.30, 0.10 + 0.01 * k as f64, 0.35]))
    ///     .collect();
    /// let mut solver = Solver::new(&model);
    /// for answer in solver.follow(&frames, &SolveOptions::default()) {
    ///     assert_eq!(answer.unwrap().status, Status::Converged);
    /// }
    /// ```
    pub fn follow<'a, I>(
        &'a mut self,
        frames: I,
        options: &'a SolveOptions,
    ) -> Follow<'a, 'm, I::IntoIter>
    where
        I: IntoIterator,
        I::Item: Borrow<Problem>,
    {
        Follow {
            solver: self,
            frames: frames.into_iter(),
            options,
            last: None,
        }
    }

    /// [`Self::solve`] from the posture `initial` (neutral when `None`) instead of the
    /// problem's own (which is still validated).
    fn solve_from(
        &mut self,
        problem: &Problem,
        initial: Option<&[f64]>,
        options: &SolveOptions,
    ) -> Result<Solution, SolveError> {
        let started = Instant::now();
        let model = self.model;
        check_problem(model, problem, options)?;
        let mut targets = problem.targets.clone();
        targets.sort_by_key(|t| t.effector);

        let mut start: Vec<f64> = match initial {
            Some(q) => q.to_vec(),
            None => model.neutral(),
        };
        for (v, d) in start.iter_mut().zip(model.dofs()) {
            *v = v.clamp(d.lower, d.upper);
        }
        // A DOF whose limits meet has one value (the start is clamped to it): a fixed
        // joint, no variable.
        let free: Vec<usize> = (0..model.dof_count())
            .filter(|&i| !problem.locked.contains(&i) && !model.dofs()[i].is_fixed())
            .collect();

        let outcome = match options.solver {
            SolverKind::Reference => {
                let mut phases = Phases {
                    evaluator: RefCell::new(Evaluator::new(
                        model,
                        &mut self.workspace,
                        &targets,
                        &free,
                        &start,
                    )),
                    options: options.clone(),
                    budget_spent: std::cell::Cell::new(false),
                };
                phases.run_with_fallback(&start)
            }
            SolverKind::Fast => {
                crate::fast::solve(model, &mut self.workspace, &targets, &free, &start, options)
            }
        };

        // The final answer, evaluated once more so every figure refers to the same q.
        forward_kinematics(model, &mut self.workspace, &outcome.q);
        let effectors: Vec<EffectorResult> = targets
            .iter()
            .map(|t| {
                let reached = *self.workspace.effector_position(t.effector);
                EffectorResult {
                    effector: t.effector,
                    target: t.position,
                    reached,
                    error: (reached - t.position).norm(),
                }
            })
            .collect();
        Ok(Solution {
            status: outcome.status,
            objective: joint_displacement(model, &outcome.q),
            q: outcome.q,
            effectors,
            iterations: outcome.iterations,
            evaluations: outcome.evaluations,
            solve_time_us: started.elapsed().as_secs_f64() * 1e6,
            message: outcome.message,
        })
    }

    /// The KKT residuals of `q` for `problem` (see [`kkt_residuals`]).
    ///
    /// # Panics
    ///
    /// As [`kkt_residuals`].
    pub fn kkt(&mut self, problem: &Problem, q: &[f64]) -> KktReport {
        kkt_residuals(self.model, &mut self.workspace, problem, q)
    }
}

impl SolveOptions {
    /// The options' part of [`check_problem`]: a tolerance that [`check_tolerance`]
    /// accepts, `starts` and `max_evaluations` at least 1, a positive `kkt_tolerance` (for
    /// a caller that checks them once, before any problem).
    pub fn check(&self) -> Result<(), SolveError> {
        check_tolerance(self.tolerance)?;
        if self.starts == 0 {
            return Err(SolveError::NoStarts);
        }
        if self.max_evaluations == 0 {
            return Err(SolveError::NoEvaluations);
        }
        if self.kkt_tolerance.is_nan() || self.kkt_tolerance <= 0.0 {
            return Err(SolveError::BadKktTolerance(self.kkt_tolerance));
        }
        Ok(())
    }
}

/// Whether `tolerance` is a reach tolerance a solve accepts: positive and finite, from
/// [`MIN_TOLERANCE`] to [`MAX_TOLERANCE`] metres.
pub fn check_tolerance(tolerance: f64) -> Result<(), SolveError> {
    if !(tolerance.is_finite() && tolerance > 0.0) {
        Err(SolveError::BadTolerance(tolerance))
    } else if tolerance < MIN_TOLERANCE {
        Err(SolveError::ToleranceTooFine(tolerance))
    } else if tolerance > MAX_TOLERANCE {
        Err(SolveError::ToleranceTooCoarse(tolerance))
    } else {
        Ok(())
    }
}

/// The reference solver's least miss (m) beyond which its least-miss phase is scaled by
/// the miss (see `minimize_miss`); nearer misses are solved as they always were.
const FAR_MISS: f64 = 10.0;

/// The largest target coordinate (m) a solve accepts: far beyond any reach, and small
/// enough that squared distances cannot overflow (a target at 1e300 m made every miss
/// infinite, and the answer and its reported error meaningless).
pub const MAX_TARGET_COORDINATE: f64 = 1e6;

/// The checks a solve makes of its input before solving, on their own: a caller with many
/// problems (a batch) can refuse bad input before it solves or writes any answer.
///
/// The options: a tolerance from [`MIN_TOLERANCE`] to [`MAX_TOLERANCE`];
/// `starts` and `max_evaluations` at least 1; a positive `kkt_tolerance`. The problem:
/// effector indices in range, one target per effector, finite coordinates within
/// [`MAX_TARGET_COORDINATE`], a start posture of finite values, one per DOF, locked
/// indices in range.
pub fn check_problem(
    model: &Model,
    problem: &Problem,
    options: &SolveOptions,
) -> Result<(), SolveError> {
    options.check()?;
    let count = model.effector_count();
    for (i, t) in problem.targets.iter().enumerate() {
        let Some(effector) = model.effectors().get(t.effector) else {
            return Err(SolveError::UnknownEffector {
                index: t.effector,
                count,
            });
        };
        if problem.targets[..i]
            .iter()
            .any(|o| o.effector == t.effector)
        {
            return Err(SolveError::DuplicateTarget {
                effector: effector.name.clone(),
            });
        }
        for (axis, value) in ["x", "y", "z"].into_iter().zip(t.position.iter()) {
            if !value.is_finite() {
                return Err(SolveError::NonFiniteTarget {
                    effector: effector.name.clone(),
                    axis,
                    value: *value,
                });
            }
            if value.abs() > MAX_TARGET_COORDINATE {
                return Err(SolveError::TargetTooFar {
                    effector: effector.name.clone(),
                    axis,
                    value: *value,
                });
            }
        }
    }
    if let Some(q) = &problem.initial {
        if q.len() != model.dof_count() {
            return Err(SolveError::InitialLength {
                expected: model.dof_count(),
                found: q.len(),
            });
        }
        if let Some((dof, value)) = model.dofs().iter().zip(q).find(|(_, v)| !v.is_finite()) {
            return Err(SolveError::NonFiniteInitial {
                dof: dof.name.clone(),
                value: *value,
            });
        }
    }
    if let Some(&index) = problem.locked.iter().find(|&&i| i >= model.dof_count()) {
        return Err(SolveError::UnknownDof {
            index,
            count: model.dof_count(),
        });
    }
    Ok(())
}

/// Evaluates the problem's functions at scaled variables z, caching the last posture so
/// the objective and every constraint at one point share one kinematics pass.
struct Evaluator<'a> {
    model: &'a Model,
    ws: &'a mut Workspace,
    targets: &'a [Target],
    free: &'a [usize],
    scale: Vec<f64>,
    /// Full posture; locked DOFs keep their starting values.
    q: Vec<f64>,
    cached_z: Vec<f64>,
    gradient: Vec<f64>,
    evaluations: usize,
}

impl<'a> Evaluator<'a> {
    fn new(
        model: &'a Model,
        ws: &'a mut Workspace,
        targets: &'a [Target],
        free: &'a [usize],
        start: &[f64],
    ) -> Evaluator<'a> {
        Evaluator {
            model,
            ws,
            targets,
            free,
            scale: free.iter().map(|&i| variable_scale(model, i)).collect(),
            q: start.to_vec(),
            cached_z: vec![f64::NAN; free.len()],
            gradient: vec![0.0; model.dof_count()],
            evaluations: 0,
        }
    }

    fn to_z(&self, q: &[f64]) -> Vec<f64> {
        self.free
            .iter()
            .zip(&self.scale)
            .map(|(&i, s)| s * (q[i] - self.model.dofs()[i].neutral))
            .collect()
    }

    fn bounds(&self) -> Vec<(f64, f64)> {
        self.free
            .iter()
            .zip(&self.scale)
            .map(|(&i, s)| {
                let d = &self.model.dofs()[i];
                (s * (d.lower - d.neutral), s * (d.upper - d.neutral))
            })
            .collect()
    }

    /// Sets the posture from z and runs kinematics if z changed.
    fn update(&mut self, z: &[f64]) {
        if z == self.cached_z.as_slice() {
            return;
        }
        self.cached_z.copy_from_slice(z);
        for ((&i, s), zi) in self.free.iter().zip(&self.scale).zip(z) {
            self.q[i] = self.model.dofs()[i].neutral + zi / s;
        }
        forward_kinematics(self.model, self.ws, &self.q);
        effector_jacobians(self.model, self.ws);
        self.evaluations += 1;
    }

    /// Writes d(value)/dz given d(value)/dq.
    fn chain_to_z(&self, dq: impl Fn(usize) -> f64, out: &mut [f64]) {
        for ((o, &i), s) in out.iter_mut().zip(self.free).zip(&self.scale) {
            *o = dq(i) / s;
        }
    }

    /// The objective in the model's weight unit (see `variable_scale`).
    fn objective(&mut self, z: &[f64], grad: Option<&mut [f64]>) -> f64 {
        self.update(z);
        let unit = self.model.weight_unit();
        let value = joint_displacement_with_gradient(self.model, &self.q, &mut self.gradient);
        if let Some(g) = grad {
            let gradient = &self.gradient;
            self.chain_to_z(|i| gradient[i] / unit, g);
        }
        value / unit
    }

    fn miss(&self, target: usize) -> Vector3<f64> {
        let t = &self.targets[target];
        self.ws.effector_position(t.effector) - t.position
    }

    /// Component constraint j = 6 * target + 2 * axis + side:
    /// side 0: (x_c - t_c) - delta <= 0; side 1: -(x_c - t_c) - delta <= 0. Centimetres.
    fn component(&mut self, j: usize, delta: f64, z: &[f64], grad: Option<&mut [f64]>) -> f64 {
        self.update(z);
        let (target, axis, sign) = (
            j / 6,
            (j / 2) % 3,
            if j.is_multiple_of(2) { 1.0 } else { -1.0 },
        );
        let value = sign * self.miss(target)[axis] - delta;
        if let Some(g) = grad {
            let jac = self.ws.jacobian(self.targets[target].effector);
            self.chain_to_z(|i| CONSTRAINT_SCALE * sign * jac[(axis, i)], g);
        }
        CONSTRAINT_SCALE * value
    }

    /// Distance constraint of target `target`: ||x - t|| - radius <= 0, in cm.
    fn distance(&mut self, target: usize, radius: f64, z: &[f64], grad: Option<&mut [f64]>) -> f64 {
        self.update(z);
        let miss = self.miss(target);
        let distance = miss.norm();
        if let Some(g) = grad {
            let row = miss.transpose() * self.ws.jacobian(self.targets[target].effector);
            let scale = CONSTRAINT_SCALE / distance.max(1e-12);
            self.chain_to_z(|i| scale * row[i], g);
        }
        CONSTRAINT_SCALE * (distance - radius)
    }

    /// Squared-distance constraint of target `target`: ||x - t||^2 - eps <= 0, in cm^2.
    fn squared_distance(
        &mut self,
        target: usize,
        eps: f64,
        z: &[f64],
        grad: Option<&mut [f64]>,
    ) -> f64 {
        self.update(z);
        let miss = self.miss(target);
        let k = CONSTRAINT_SCALE * CONSTRAINT_SCALE;
        if let Some(g) = grad {
            let row = miss.transpose() * self.ws.jacobian(self.targets[target].effector);
            self.chain_to_z(|i| k * 2.0 * row[i], g);
        }
        k * (miss.norm_squared() - eps)
    }

    /// Sum of squared misses (cm^2) and its gradient: the least-miss phase's objective.
    fn total_miss_squared(&mut self, z: &[f64], grad: Option<&mut [f64]>) -> f64 {
        self.update(z);
        let k = CONSTRAINT_SCALE * CONSTRAINT_SCALE;
        let mut value = 0.0;
        self.gradient.iter_mut().for_each(|g| *g = 0.0);
        for (t, target) in self.targets.iter().enumerate() {
            let miss = self.miss(t);
            value += miss.norm_squared();
            let row = miss.transpose() * self.ws.jacobian(target.effector);
            for (g, r) in self.gradient.iter_mut().zip(row.iter()) {
                *g += 2.0 * r;
            }
        }
        if let Some(g) = grad {
            let gradient = &self.gradient;
            self.chain_to_z(|i| k * gradient[i], g);
        }
        k * value
    }

    /// sqrt(sum of squared misses) - limit <= 0, in cm: the last phase's constraint.
    fn total_miss_within(&mut self, limit: f64, z: &[f64], grad: Option<&mut [f64]>) -> f64 {
        // Leaves d(sum |miss|^2)/dq in self.gradient.
        let squared = self.total_miss_squared(z, None);
        let distance = (squared.max(0.0)).sqrt() / CONSTRAINT_SCALE;
        if let Some(g) = grad {
            let gradient = &self.gradient;
            let denominator = 2.0 * distance.max(1e-12);
            self.chain_to_z(|i| CONSTRAINT_SCALE * gradient[i] / denominator, g);
        }
        CONSTRAINT_SCALE * (distance - limit)
    }
}

/// Half-width of each component bound: the box's corner lies at the internal tolerance.
fn component_delta(options: &SolveOptions) -> f64 {
    INTERNAL_TOLERANCE_FRACTION * options.tolerance / 3f64.sqrt()
}

fn squared_eps(options: &SolveOptions) -> f64 {
    (INTERNAL_TOLERANCE_FRACTION * options.tolerance).powi(2)
}

/// What a solver returns to [`Solver::solve`], which adds the figures of the answer.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Outcome {
    pub status: Status,
    /// Within the limits; locked DOFs at their start values.
    pub q: Vec<f64>,
    pub iterations: usize,
    pub evaluations: usize,
    pub message: Option<String>,
}

/// The solve's phases over one evaluator.
struct Phases<'e> {
    evaluator: RefCell<Evaluator<'e>>,
    options: SolveOptions,
    /// Whether the last SLSQP run stopped because it spent `options.max_evaluations`.
    budget_spent: std::cell::Cell<bool>,
}

type Func<'f, 'e> = dyn Fn(&[f64], Option<&mut [f64]>, &mut &RefCell<Evaluator<'e>>) -> f64 + 'f;

impl<'e> Phases<'e> {
    /// Runs the phases with the chosen reach statement; if that ends `not_converged`,
    /// tries the other statements, whose failures are largely different ones (measured:
    /// README), from the same start.
    fn run_with_fallback(&mut self, start: &[f64]) -> Outcome {
        let chosen = self.options.constraint_form;
        let first = self.run(start);
        if first.status != Status::NotConverged {
            return first;
        }
        for form in [
            ConstraintForm::Distance,
            ConstraintForm::SquaredDistance,
            ConstraintForm::Components,
        ] {
            if form == chosen {
                continue;
            }
            self.options.constraint_form = form;
            let outcome = self.run(start);
            if outcome.status != Status::NotConverged {
                self.options.constraint_form = chosen;
                return outcome;
            }
        }
        self.options.constraint_form = chosen;
        // Report the last figures but the first answer: the chosen statement's.
        let evaluations = self.evaluator.borrow().evaluations;
        Outcome {
            iterations: evaluations,
            evaluations,
            ..first
        }
    }

    fn q_of(&self, z: &[f64]) -> Vec<f64> {
        let mut ev = self.evaluator.borrow_mut();
        ev.update(z);
        ev.q.clone()
    }

    fn max_miss(&self, q: &[f64]) -> f64 {
        let mut ev = self.evaluator.borrow_mut();
        let z = ev.to_z(q);
        ev.update(&z);
        (0..ev.targets.len())
            .map(|t| ev.miss(t).norm())
            .fold(0.0, f64::max)
    }

    fn run(&mut self, start: &[f64]) -> Outcome {
        let targets = self.evaluator.borrow().targets.len();
        if targets == 0 || self.evaluator.borrow().free.is_empty() {
            // Nothing to move toward: the neutral posture (or the start) is the answer.
            let q = if targets == 0 {
                let ev = self.evaluator.borrow();
                let mut q = start.to_vec();
                for &i in ev.free {
                    q[i] = ev.model.dofs()[i].neutral;
                }
                q
            } else {
                start.to_vec()
            };
            let status = if self.max_miss(&q) <= self.options.tolerance {
                Status::Converged
            } else {
                Status::Unreachable
            };
            return self.outcome(status, q, None);
        }

        let tolerance = self.options.tolerance;
        let (q, mut stop) = self.minimize_displacement(start);
        if self.max_miss(&q) <= tolerance {
            return self.polish(q, stop);
        }

        // Some hand misses: find the least total miss within the limits. The miss has
        // local minima against the limits, so start from where the first phase stopped,
        // from neutral, and from a few fixed spread-out postures, until one reaches.
        let mut closest = q.clone();
        let mut closest_miss = f64::INFINITY;
        let mut closest_budget_spent = false;
        for start in self.least_miss_starts(&q, start) {
            let (candidate, _) = self.minimize_miss(&start);
            let miss = self.total_miss(&candidate);
            if miss < closest_miss {
                closest = candidate;
                closest_miss = miss;
                closest_budget_spent = self.budget_spent.get();
            }
            if self.max_miss(&closest) <= tolerance * INTERNAL_TOLERANCE_FRACTION {
                break;
            }
        }
        // Within the tolerance, not only within the aim: `unreachable` says some target
        // cannot be reached (found by an outside review; no input seen to end there).
        if self.max_miss(&closest) <= tolerance {
            // Reachable after all: the first phase lost its way. Start again from there.
            let (q, restart_stop) = self.minimize_displacement(&closest);
            if self.max_miss(&q) <= tolerance {
                return self.polish(q, restart_stop);
            }
            stop = restart_stop;
            let message = format!(
                "the posture reaches the targets but the solver converged to no optimum ({stop})"
            );
            return self.outcome(Status::NotConverged, closest, Some(message));
        }
        let least = {
            let mut ev = self.evaluator.borrow_mut();
            let z = ev.to_z(&closest);
            ev.total_miss_squared(&z, None).sqrt() / CONSTRAINT_SCALE
        };
        if closest_budget_spent {
            // The least miss was still coming down: nothing says no posture reaches.
            let message = format!(
                "the evaluation budget (max_evaluations = {}) ran out while the miss was \
                 still coming down; q is the closest posture found (total miss {least:.3e} m)",
                self.options.max_evaluations
            );
            return self.outcome(Status::NotConverged, closest, Some(message));
        }
        // Among postures missing by no more than that, the least displacement.
        // Relative to a miss of at most FAR_MISS: 1e-6 of a miss of 1e6 m let the
        // displacement pull the hands a metre back, to neutral.
        let slack = 1e-7 + 1e-6 * least.min(FAR_MISS);
        let (best, _) = self.minimize_displacement_within_miss(&closest, least + slack);
        let q = if self.total_miss(&best) <= least + 2.0 * slack {
            best
        } else {
            closest
        };
        self.outcome(Status::Unreachable, q, None)
    }

    /// Starting postures for the least-miss phase: `stopped` (where the first phase
    /// ended), neutral, then fixed pseudo-random postures in the middle half of every
    /// range (the same ones every time, so solves stay deterministic).
    fn least_miss_starts(&self, stopped: &[f64], start: &[f64]) -> Vec<Vec<f64>> {
        const SPREAD_STARTS: usize = 6;
        let ev = self.evaluator.borrow();
        let mut neutral = start.to_vec();
        for &i in ev.free {
            neutral[i] = ev.model.dofs()[i].neutral;
        }
        let mut starts = vec![stopped.to_vec(), neutral];
        let mut rng = crate::sampling::Lcg(0x5EED);
        for _ in 0..SPREAD_STARTS {
            let mut q = start.to_vec();
            for &i in ev.free {
                let u = rng.next_unit();
                let d = &ev.model.dofs()[i];
                q[i] = d.lower + (0.25 + 0.5 * u) * (d.upper - d.lower);
            }
            starts.push(q);
        }
        starts
    }

    fn kkt(&self, q: &[f64]) -> KktReport {
        let mut ev = self.evaluator.borrow_mut();
        let problem = Problem::over_free(ev.model, ev.targets, ev.free);
        // The cached posture is about to change under the evaluator.
        ev.cached_z.iter_mut().for_each(|z| *z = f64::NAN);
        kkt_residuals(ev.model, ev.ws, &problem, q)
    }

    fn total_miss(&self, q: &[f64]) -> f64 {
        let mut ev = self.evaluator.borrow_mut();
        let z = ev.to_z(q);
        ev.total_miss_squared(&z, None).sqrt() / CONSTRAINT_SCALE
    }

    /// A reached posture: accept it if the KKT conditions hold, else restart SLSQP from
    /// it (a fresh quasi-Newton model) a few times.
    fn polish(&mut self, mut q: Vec<f64>, mut stop: String) -> Outcome {
        const RESTARTS: usize = 3;
        for _ in 0..=RESTARTS {
            let report = self.kkt(&q);
            if report.holds(self.options.kkt_tolerance, self.options.tolerance) {
                return self.outcome(Status::Converged, q, None);
            }
            let (next, next_stop) = self.minimize_displacement(&q);
            if self.max_miss(&next) > self.options.tolerance {
                break;
            }
            q = next;
            stop = next_stop;
        }
        let report = self.kkt(&q);
        if report.holds(self.options.kkt_tolerance, self.options.tolerance) {
            return self.outcome(Status::Converged, q, None);
        }
        let message = format!(
            "targets reached but the KKT conditions do not hold (stationarity {:.2e}, \
             limit multiplier {:.2e}); SLSQP stopped: {stop}",
            report.stationarity, report.min_limit_multiplier
        );
        self.outcome(Status::NotConverged, q, Some(message))
    }

    fn outcome(&self, status: Status, q: Vec<f64>, message: Option<String>) -> Outcome {
        let evaluations = self.evaluator.borrow().evaluations;
        Outcome {
            status,
            q,
            // SLSQP does not report its iterations: count evaluations instead.
            iterations: evaluations,
            evaluations,
            message,
        }
    }

    fn stop_tolerances(n: usize) -> slsqp::StopTols {
        slsqp::StopTols {
            ftol_rel: 1e-12,
            ftol_abs: 1e-14,
            xtol_rel: 0.0,
            xtol_abs: vec![1e-10; n],
        }
    }

    /// Runs SLSQP from posture `start`; returns the posture and how SLSQP stopped.
    fn slsqp(
        &self,
        objective: &Func<'_, 'e>,
        constraints: &[&Func<'_, 'e>],
        start: &[f64],
    ) -> (Vec<f64>, String) {
        let (z0, bounds) = {
            let ev = self.evaluator.borrow();
            (ev.to_z(start), ev.bounds())
        };
        let result = slsqp::minimize(
            objective,
            &z0,
            &bounds,
            constraints,
            &self.evaluator,
            self.options.max_evaluations,
            Some(Self::stop_tolerances(z0.len())),
        );
        let (z, stop) = match result {
            Ok((status, z, _)) => {
                self.budget_spent
                    .set(matches!(status, slsqp::SuccessStatus::MaxEvalReached));
                (z, format!("{status:?}"))
            }
            Err((status, z, _)) => {
                self.budget_spent.set(false);
                (z, format!("{status:?}"))
            }
        };
        let z = if z.iter().all(|v| v.is_finite()) {
            z
        } else {
            z0
        };
        let mut q = self.q_of(&z);
        // SLSQP may leave a bound crossed by a rounding error.
        let model = self.evaluator.borrow().model;
        for (v, d) in q.iter_mut().zip(model.dofs()) {
            *v = v.clamp(d.lower, d.upper);
        }
        (q, stop)
    }

    fn minimize_displacement(&self, start: &[f64]) -> (Vec<f64>, String) {
        let objective = |z: &[f64], g: Option<&mut [f64]>, ev: &mut &RefCell<Evaluator<'e>>| {
            ev.borrow_mut().objective(z, g)
        };
        let targets = self.evaluator.borrow().targets.len();
        let form = self.options.constraint_form;
        let delta = component_delta(&self.options);
        let radius = INTERNAL_TOLERANCE_FRACTION * self.options.tolerance;
        let eps = squared_eps(&self.options);
        let count = match form {
            ConstraintForm::Components => 6 * targets,
            ConstraintForm::Distance | ConstraintForm::SquaredDistance => targets,
        };
        let closures: Vec<_> = (0..count)
            .map(|j| {
                move |z: &[f64], g: Option<&mut [f64]>, ev: &mut &RefCell<Evaluator<'e>>| {
                    let mut ev = ev.borrow_mut();
                    match form {
                        ConstraintForm::Components => ev.component(j, delta, z, g),
                        ConstraintForm::Distance => ev.distance(j, radius, z, g),
                        ConstraintForm::SquaredDistance => ev.squared_distance(j, eps, z, g),
                    }
                }
            })
            .collect();
        let constraints: Vec<&Func<'_, 'e>> = closures.iter().map(|c| c as &Func<'_, 'e>).collect();
        self.slsqp(&objective, &constraints, start)
    }

    fn minimize_miss(&self, start: &[f64]) -> (Vec<f64>, String) {
        // From a start that misses by more than FAR_MISS, the objective is divided by that
        // miss (in m) for the whole run: with squared misses of 1e8 cm^2 and more, SLSQP's
        // first quasi-Newton steps were far too long, and a target 100 m away was answered
        // 0.22 m short of the closest posture. From nearer starts, as it was (dividing
        // there too changed which of the equally close postures the run ended at).
        let start_miss = self.total_miss(start);
        let scale = if start_miss > FAR_MISS {
            1.0 / start_miss
        } else {
            1.0
        };
        let objective =
            move |z: &[f64], g: Option<&mut [f64]>, ev: &mut &RefCell<Evaluator<'e>>| {
                let mut g = g;
                let value = ev.borrow_mut().total_miss_squared(z, g.as_deref_mut());
                if let Some(g) = g {
                    g.iter_mut().for_each(|x| *x *= scale);
                }
                value * scale
            };
        self.slsqp(&objective, &[], start)
    }

    fn minimize_displacement_within_miss(&self, start: &[f64], limit: f64) -> (Vec<f64>, String) {
        let objective = |z: &[f64], g: Option<&mut [f64]>, ev: &mut &RefCell<Evaluator<'e>>| {
            ev.borrow_mut().objective(z, g)
        };
        let within = move |z: &[f64], g: Option<&mut [f64]>, ev: &mut &RefCell<Evaluator<'e>>| {
            ev.borrow_mut().total_miss_within(limit, z, g)
        };
        self.slsqp(&objective, &[&within as &Func<'_, 'e>], start)
    }
}
