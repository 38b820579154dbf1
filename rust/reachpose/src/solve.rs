//! The posture-prediction NLP (paper eqs. 7-9) and its solver.
//!
//! find q minimising joint displacement f(q) (eq. 9) subject to each targeted
//! end-effector reaching its target and every joint within its limits.
//!
//! The reference solver is SLSQP (the `slsqp` crate, a translation of NLopt's SLSQP).
//! How the problem is stated to it matters (see `ConstraintForm`): the variables are
//! scaled by sqrt(w) so the objective's Hessian is near the identity BFGS starts from, and
//! by default each hand's reach is three pairs of component bounds |x_c - t_c| <= delta,
//! whose gradients do not vanish at the target as the paper's squared distance does.
//!
//! Unreachable targets: a least-miss phase finds the smallest sum of squared misses
//! within the limits; a last phase then minimises f among the postures that miss by no
//! more than that (INTERFACES.md section 2).

use std::cell::RefCell;
use std::time::Instant;

use nalgebra::{DMatrix, DVector, Vector3};
use thiserror::Error;

use crate::kinematics::{Workspace, effector_jacobians, forward_kinematics};
use crate::measure::{joint_displacement, joint_displacement_with_gradient};
use crate::model::Model;

/// Default reach tolerance: 0.01 mm.
pub const DEFAULT_TOLERANCE: f64 = 1e-5;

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
    #[default]
    Reference,
}

/// How a hand's reach is stated to the reference solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ConstraintForm {
    /// Three pairs of bounds per hand, |x_c - t_c| <= tol / (2 sqrt 3): full-rank,
    /// non-vanishing gradients.
    #[default]
    Components,
    /// The paper's eq. 8: ||x - t||^2 <= eps. Its gradient vanishes at the target, which
    /// slows SQP; kept to measure the difference.
    SquaredDistance,
}

/// Options of a solve. `Default` gives the documented values.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveOptions {
    /// Reach tolerance in metres (default 1e-5, 0.01 mm): a target counts as reached when
    /// the hand is within this distance of it.
    pub tolerance: f64,
    /// Budget of function evaluations per solver phase (default 3000).
    pub max_evaluations: usize,
    pub solver: SolverKind,
    pub constraint_form: ConstraintForm,
    /// Relative tolerance of the KKT check a `converged` answer passes (default 1e-4).
    pub kkt_tolerance: f64,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            tolerance: DEFAULT_TOLERANCE,
            max_evaluations: 3000,
            solver: SolverKind::Reference,
            constraint_form: ConstraintForm::Components,
            kkt_tolerance: 1e-4,
        }
    }
}

/// A target position for one end-effector, metres in frame 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub effector: usize,
    pub position: Vector3<f64>,
}

/// What to solve: targets, an optional warm start, DOFs held still.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Problem {
    pub targets: Vec<Target>,
    /// Start posture (warm start); the neutral posture when `None`. Values outside the
    /// limits are clamped into them.
    pub initial: Option<Vec<f64>>,
    /// DOFs held at their starting value (the initial posture's, or neutral).
    pub locked: Vec<usize>,
}

impl Problem {
    pub fn new() -> Problem {
        Problem::default()
    }
    /// Adds a target for end-effector `effector` (an index into `Model::effectors`).
    pub fn with_target(mut self, effector: usize, position: [f64; 3]) -> Problem {
        self.targets.push(Target {
            effector,
            position: Vector3::from(position),
        });
        self
    }
    pub fn with_initial(mut self, q: Vec<f64>) -> Problem {
        self.initial = Some(q);
        self
    }
    pub fn with_locked(mut self, dofs: Vec<usize>) -> Problem {
        self.locked = dofs;
        self
    }
}

/// Bad input to a solve. Every variant names what is at fault.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SolveError {
    #[error("end-effector index {index} is out of range (the model has {count})")]
    UnknownEffector { index: usize, count: usize },
    #[error("two targets for end-effector {effector:?}")]
    DuplicateTarget { effector: String },
    #[error("target for {effector:?}: {axis} is not a finite number ({value})")]
    NonFiniteTarget {
        effector: String,
        axis: &'static str,
        value: f64,
    },
    #[error("initial posture has {found} values; the model has {expected} dofs")]
    InitialLength { expected: usize, found: usize },
    #[error("initial posture: dof {dof:?} is not a finite number ({value})")]
    NonFiniteInitial { dof: String, value: f64 },
    #[error("locked dof index {index} is out of range (the model has {count} dofs)")]
    UnknownDof { index: usize, count: usize },
    #[error("tolerance must be a positive finite number of metres (got {0})")]
    BadTolerance(f64),
}

/// The answer for one targeted end-effector.
#[derive(Debug, Clone, PartialEq)]
pub struct EffectorResult {
    pub effector: usize,
    pub target: Vector3<f64>,
    pub reached: Vector3<f64>,
    /// Distance from `reached` to `target`, metres.
    pub error: f64,
}

/// A predicted posture.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    pub status: Status,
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
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KktReport {
    /// |grad f + sum lambda_j grad g_j| on the variables off their bounds, relative to
    /// max(1, |grad f|) (infinity norms).
    pub stationarity: f64,
    /// The most negative multiplier (hand constraints and active bounds), relative as
    /// above; >= 0 is right.
    pub min_multiplier: f64,
    /// max |lambda_j g_j| over the active hand constraints, relative as above.
    pub complementarity: f64,
    /// Number of active hand constraints.
    pub active_constraints: usize,
    /// Number of DOFs at a limit.
    pub active_bounds: usize,
}

impl KktReport {
    /// Whether every residual is within `tolerance`.
    pub fn holds(&self, tolerance: f64) -> bool {
        self.stationarity <= tolerance
            && self.min_multiplier >= -tolerance
            && self.complementarity <= tolerance
    }
}

/// Solves `problem` on `model` (allocates a [`Solver`]; keep one for repeated solves).
pub fn solve(
    model: &Model,
    problem: &Problem,
    options: &SolveOptions,
) -> Result<Solution, SolveError> {
    Solver::new(model).solve(problem, options)
}

/// A solver bound to a model, with its own scratch: one per thread.
#[derive(Debug, Clone)]
pub struct Solver<'m> {
    model: &'m Model,
    workspace: Workspace,
}

/// Per-DOF variable scale: z = s (q - neutral) with s = sqrt of the DOF's typical weight,
/// so the objective is close to |z|^2.
fn variable_scale(model: &Model, dof: usize) -> f64 {
    let d = &model.dofs()[dof];
    let typical = (d.weight_neg * d.weight_pos).sqrt();
    if typical > 1e-6 { typical.sqrt() } else { 1.0 }
}

/// Hand constraints are stated in centimetres: values of order one suit SLSQP's
/// least-squares subproblem better than metres.
const CONSTRAINT_SCALE: f64 = 100.0;

/// The fraction of the tolerance the solver aims inside, so a converged hand is within
/// tolerance with room for rounding.
const INTERNAL_TOLERANCE_FRACTION: f64 = 0.5;

impl<'m> Solver<'m> {
    pub fn new(model: &'m Model) -> Solver<'m> {
        Solver {
            model,
            workspace: Workspace::new(model),
        }
    }

    pub fn model(&self) -> &'m Model {
        self.model
    }

    /// Solves one problem.
    pub fn solve(
        &mut self,
        problem: &Problem,
        options: &SolveOptions,
    ) -> Result<Solution, SolveError> {
        let started = Instant::now();
        let model = self.model;
        validate(model, problem, options)?;
        let mut targets = problem.targets.clone();
        targets.sort_by_key(|t| t.effector);

        let mut start: Vec<f64> = match &problem.initial {
            Some(q) => q.clone(),
            None => model.neutral(),
        };
        for (v, d) in start.iter_mut().zip(model.dofs()) {
            *v = v.clamp(d.lower, d.upper);
        }
        let free: Vec<usize> = (0..model.dof_count())
            .filter(|i| !problem.locked.contains(i))
            .collect();

        let mut phases = Phases {
            evaluator: RefCell::new(Evaluator::new(
                model,
                &mut self.workspace,
                &targets,
                &free,
                &start,
            )),
            options,
        };
        let outcome = phases.run(&start);
        drop(phases);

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
            iterations: outcome.evaluations,
            evaluations: outcome.evaluations,
            solve_time_us: started.elapsed().as_secs_f64() * 1e6,
            message: outcome.message,
        })
    }

    /// The KKT residuals of `q` for `problem` as the reference solver states it.
    pub fn kkt(&mut self, problem: &Problem, q: &[f64], options: &SolveOptions) -> KktReport {
        let free: Vec<usize> = (0..self.model.dof_count())
            .filter(|i| !problem.locked.contains(i))
            .collect();
        let mut targets = problem.targets.clone();
        targets.sort_by_key(|t| t.effector);
        let mut evaluator = Evaluator::new(self.model, &mut self.workspace, &targets, &free, q);
        evaluator.kkt(q, options)
    }
}

fn validate(model: &Model, problem: &Problem, options: &SolveOptions) -> Result<(), SolveError> {
    if !(options.tolerance.is_finite() && options.tolerance > 0.0) {
        return Err(SolveError::BadTolerance(options.tolerance));
    }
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

    /// Bounds on z; a DOF whose limits are not `enforced` is left unbounded (SLSQP
    /// then leaves its two rows out of every subproblem).
    fn bounds(&self, enforced: &[bool]) -> Vec<(f64, f64)> {
        self.free
            .iter()
            .zip(&self.scale)
            .zip(enforced)
            .map(|((&i, s), &enforced)| {
                let d = &self.model.dofs()[i];
                if enforced {
                    (s * (d.lower - d.neutral), s * (d.upper - d.neutral))
                } else {
                    (f64::NEG_INFINITY, f64::INFINITY)
                }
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

    fn objective(&mut self, z: &[f64], grad: Option<&mut [f64]>) -> f64 {
        self.update(z);
        let value = joint_displacement_with_gradient(self.model, &self.q, &mut self.gradient);
        if let Some(g) = grad {
            let gradient = &self.gradient;
            self.chain_to_z(|i| gradient[i], g);
        }
        value
    }

    fn miss(&self, target: usize) -> Vector3<f64> {
        let t = &self.targets[target];
        self.ws.effector_position(t.effector) - t.position
    }

    /// Component constraint j = 6 * target + 2 * axis + side:
    /// side 0: (x_c - t_c) - delta <= 0; side 1: -(x_c - t_c) - delta <= 0. Centimetres.
    fn component(&mut self, j: usize, delta: f64, z: &[f64], grad: Option<&mut [f64]>) -> f64 {
        self.update(z);
        let (target, axis, sign) = (j / 6, (j / 2) % 3, if j % 2 == 0 { 1.0 } else { -1.0 });
        let value = sign * self.miss(target)[axis] - delta;
        if let Some(g) = grad {
            let jac = self.ws.jacobian(self.targets[target].effector);
            self.chain_to_z(|i| CONSTRAINT_SCALE * sign * jac[(axis, i)], g);
        }
        CONSTRAINT_SCALE * value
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

    /// The hand constraints as stated to the solver, at the current posture: values and
    /// gradients with respect to q (metres).
    fn stated_constraints(&self, options: &SolveOptions) -> Vec<(f64, DVector<f64>)> {
        let n = self.model.dof_count();
        let mut out = Vec::new();
        let delta = component_delta(options);
        for (t, target) in self.targets.iter().enumerate() {
            let miss = self.miss(t);
            let jac = self.ws.jacobian(target.effector);
            match options.constraint_form {
                ConstraintForm::Components => {
                    for axis in 0..3 {
                        for sign in [1.0, -1.0] {
                            let grad = DVector::from_fn(n, |i, _| sign * jac[(axis, i)]);
                            out.push((sign * miss[axis] - delta, grad));
                        }
                    }
                }
                ConstraintForm::SquaredDistance => {
                    let row = miss.transpose() * jac;
                    let grad = DVector::from_fn(n, |i, _| 2.0 * row[i]);
                    out.push((miss.norm_squared() - squared_eps(options), grad));
                }
            }
        }
        out
    }

    /// KKT residuals at q (see [`KktReport`]).
    fn kkt(&mut self, q: &[f64], options: &SolveOptions) -> KktReport {
        let z = self.to_z(q);
        self.update(&z);
        let n = self.model.dof_count();
        let mut grad_f = vec![0.0; n];
        joint_displacement_with_gradient(self.model, &self.q, &mut grad_f);
        let grad_f = DVector::from_vec(grad_f);
        let reference = grad_f.amax().max(1.0);

        let activity = match options.constraint_form {
            ConstraintForm::Components => 0.1 * component_delta(options),
            ConstraintForm::SquaredDistance => 0.1 * squared_eps(options),
        };
        let active: Vec<(f64, DVector<f64>)> = self
            .stated_constraints(options)
            .into_iter()
            .filter(|(g, _)| *g > -activity)
            .collect();
        const AT_BOUND: f64 = 1e-7;
        let mut off_bounds = Vec::new();
        let mut at_lower = Vec::new();
        let mut at_upper = Vec::new();
        for &i in self.free {
            let d = &self.model.dofs()[i];
            if q[i] - d.lower <= AT_BOUND {
                at_lower.push(i);
            } else if d.upper - q[i] <= AT_BOUND {
                at_upper.push(i);
            } else {
                off_bounds.push(i);
            }
        }

        // Multipliers by least squares on the variables off their bounds.
        let lambda = if active.is_empty() || off_bounds.is_empty() {
            DVector::zeros(active.len())
        } else {
            let g = DMatrix::from_fn(off_bounds.len(), active.len(), |r, c| {
                active[c].1[off_bounds[r]]
            });
            let rhs = DVector::from_fn(off_bounds.len(), |r, _| -grad_f[off_bounds[r]]);
            g.svd(true, true)
                .solve(&rhs, 1e-12)
                .unwrap_or_else(|_| DVector::zeros(active.len()))
        };
        let mut lagrangian_gradient = grad_f.clone();
        for (l, (_, grad)) in lambda.iter().zip(&active) {
            lagrangian_gradient += grad * *l;
        }
        let stationarity = off_bounds
            .iter()
            .map(|&i| lagrangian_gradient[i].abs())
            .fold(0.0, f64::max);
        // Bound multipliers: at a lower bound dL/dq >= 0, at an upper bound <= 0.
        let bound_multipliers = at_lower
            .iter()
            .map(|&i| lagrangian_gradient[i])
            .chain(at_upper.iter().map(|&i| -lagrangian_gradient[i]));
        // Multipliers of hand constraints are compared in the units of grad f per unit
        // of constraint gradient; scale by the constraint gradient's size.
        let hand_multipliers = lambda
            .iter()
            .zip(&active)
            .map(|(l, (_, grad))| l * grad.amax());
        let min_multiplier = hand_multipliers
            .chain(bound_multipliers)
            .fold(0.0, f64::min);
        let complementarity = lambda
            .iter()
            .zip(&active)
            .map(|(l, (g, _))| (l * g).abs())
            .fold(0.0, f64::max);
        KktReport {
            stationarity: stationarity / reference,
            min_multiplier: min_multiplier / reference,
            complementarity: complementarity / reference,
            active_constraints: active.len(),
            active_bounds: at_lower.len() + at_upper.len(),
        }
    }
}

/// Half-width of each component bound: the box's corner lies at the internal tolerance.
fn component_delta(options: &SolveOptions) -> f64 {
    INTERNAL_TOLERANCE_FRACTION * options.tolerance / 3f64.sqrt()
}

fn squared_eps(options: &SolveOptions) -> f64 {
    (INTERNAL_TOLERANCE_FRACTION * options.tolerance).powi(2)
}

struct Outcome {
    status: Status,
    q: Vec<f64>,
    evaluations: usize,
    message: Option<String>,
}

/// The solve's phases over one evaluator.
struct Phases<'a, 'e> {
    evaluator: RefCell<Evaluator<'e>>,
    options: &'a SolveOptions,
}

type Func<'f, 'e> = dyn Fn(&[f64], Option<&mut [f64]>, &mut &RefCell<Evaluator<'e>>) -> f64 + 'f;

impl<'e> Phases<'_, 'e> {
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

        // Some hand misses: find the least total miss within the limits.
        let (closest, _) = self.minimize_miss(&q);
        if self.max_miss(&closest) <= tolerance * INTERNAL_TOLERANCE_FRACTION {
            // Reachable after all: the first phase lost its way. Start again from there.
            let (q, restart_stop) = self.minimize_displacement(&closest);
            if self.max_miss(&q) <= tolerance {
                return self.polish(q, restart_stop);
            }
            stop = restart_stop;
            let message =
                format!("the targets are reachable but the solver did not reach them ({stop})");
            return self.outcome(Status::NotConverged, closest, Some(message));
        }
        let least = {
            let mut ev = self.evaluator.borrow_mut();
            let z = ev.to_z(&closest);
            ev.total_miss_squared(&z, None).sqrt() / CONSTRAINT_SCALE
        };
        // Among postures missing by no more than that, the least displacement.
        let slack = 1e-7 + 1e-6 * least;
        let (best, _) = self.minimize_displacement_within_miss(&closest, least + slack);
        let q = if self.total_miss(&best) <= least + 2.0 * slack {
            best
        } else {
            closest
        };
        self.outcome(Status::Unreachable, q, None)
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
            let report = self.evaluator.borrow_mut().kkt(&q, self.options);
            if report.holds(self.options.kkt_tolerance) {
                return self.outcome(Status::Converged, q, None);
            }
            let (next, next_stop) = self.minimize_displacement(&q);
            if self.max_miss(&next) > self.options.tolerance {
                break;
            }
            q = next;
            stop = next_stop;
        }
        let report = self.evaluator.borrow_mut().kkt(&q, self.options);
        if report.holds(self.options.kkt_tolerance) {
            return self.outcome(Status::Converged, q, None);
        }
        let message = format!(
            "targets reached but the KKT conditions do not hold (stationarity {:.2e}, \
             multiplier {:.2e}); SLSQP stopped: {stop}",
            report.stationarity, report.min_multiplier
        );
        self.outcome(Status::NotConverged, q, Some(message))
    }

    fn outcome(&self, status: Status, q: Vec<f64>, message: Option<String>) -> Outcome {
        Outcome {
            status,
            q,
            evaluations: self.evaluator.borrow().evaluations,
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
    ///
    /// Joint limits are screened: SLSQP states every finite bound as two rows of each
    /// least-squares subproblem, which is where most of its time goes (60 of 72 rows on
    /// the 30-DOF model), yet few limits matter at the answer. So only the limits the
    /// start is near are enforced at first; a limit the answer crosses is enforced from
    /// then on and the solve resumed from the clamped answer. The final posture is within
    /// every limit and a KKT point of the fully bounded problem, since the limits left
    /// out are inactive there.
    fn slsqp(
        &self,
        objective: &Func<'_, 'e>,
        constraints: &[&Func<'_, 'e>],
        start: &[f64],
    ) -> (Vec<f64>, String) {
        const NEAR_LIMIT: f64 = 0.05;
        const ROUNDS: usize = 6;
        let model = self.evaluator.borrow().model;
        let free = self.evaluator.borrow().free.to_vec();
        let screen = std::env::var("RP_SCREEN").is_ok();
        let mut enforced: Vec<bool> = free
            .iter()
            .map(|&i| {
                if !screen {
                    return true;
                }
                let d = &model.dofs()[i];
                start[i] - d.lower < NEAR_LIMIT || d.upper - start[i] < NEAR_LIMIT
            })
            .collect();
        let mut start = start.to_vec();
        for round in 0..ROUNDS {
            if round + 1 == ROUNDS {
                enforced.iter_mut().for_each(|e| *e = true);
            }
            let (z0, bounds) = {
                let ev = self.evaluator.borrow();
                (ev.to_z(&start), ev.bounds(&enforced))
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
                Ok((status, z, _)) => (z, format!("{status:?}")),
                Err((status, z, _)) => (z, format!("{status:?}")),
            };
            let z = if z.iter().all(|v| v.is_finite()) {
                z
            } else {
                z0
            };
            let mut q = self.q_of(&z);
            let mut crossed = false;
            for (k, &i) in free.iter().enumerate() {
                let d = &model.dofs()[i];
                if q[i] < d.lower - 1e-9 || q[i] > d.upper + 1e-9 {
                    enforced[k] = true;
                    crossed = true;
                }
                // Rounding may leave an enforced limit crossed by a hair.
                q[i] = q[i].clamp(d.lower, d.upper);
            }
            if !crossed {
                return (q, stop);
            }
            start = q;
        }
        unreachable!("the last round enforces every limit")
    }

    fn minimize_displacement(&self, start: &[f64]) -> (Vec<f64>, String) {
        let objective = |z: &[f64], g: Option<&mut [f64]>, ev: &mut &RefCell<Evaluator<'e>>| {
            ev.borrow_mut().objective(z, g)
        };
        let targets = self.evaluator.borrow().targets.len();
        match self.options.constraint_form {
            ConstraintForm::Components => {
                let delta = component_delta(self.options);
                let closures: Vec<_> = (0..6 * targets)
                    .map(|j| {
                        move |z: &[f64], g: Option<&mut [f64]>, ev: &mut &RefCell<Evaluator<'e>>| {
                            ev.borrow_mut().component(j, delta, z, g)
                        }
                    })
                    .collect();
                let constraints: Vec<&Func<'_, 'e>> =
                    closures.iter().map(|c| c as &Func<'_, 'e>).collect();
                self.slsqp(&objective, &constraints, start)
            }
            ConstraintForm::SquaredDistance => {
                let eps = squared_eps(self.options);
                let closures: Vec<_> = (0..targets)
                    .map(|t| {
                        move |z: &[f64], g: Option<&mut [f64]>, ev: &mut &RefCell<Evaluator<'e>>| {
                            ev.borrow_mut().squared_distance(t, eps, z, g)
                        }
                    })
                    .collect();
                let constraints: Vec<&Func<'_, 'e>> =
                    closures.iter().map(|c| c as &Func<'_, 'e>).collect();
                self.slsqp(&objective, &constraints, start)
            }
        }
    }

    fn minimize_miss(&self, start: &[f64]) -> (Vec<f64>, String) {
        let objective = |z: &[f64], g: Option<&mut [f64]>, ev: &mut &RefCell<Evaluator<'e>>| {
            ev.borrow_mut().total_miss_squared(z, g)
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
