//! The structure-exploiting SQP solver (issue 3).
//!
//! The problem (paper eqs. 7-9) with each hand's reach stated as three equations,
//! x_e(q) = t_e: full-rank constraint gradients where the paper's squared distance has a
//! vanishing one. A reached answer meets the paper's tolerance semantics (every hand
//! within `options.tolerance`, KKT conditions checked by `crate::solve::kkt_residuals`).
//!
//! Each major iteration solves one dense QP over the free DOFs (`qp`): the exact
//! Lagrangian Hessian — diag(2 w), sign-dependent, plus the multiplier-weighted second
//! derivatives of forward kinematics (`kinematics::visit_weighted_position_hessian`) — the
//! linearised hand equations, and the joint limits by a warm-started active set. An l1
//! exact-penalty merit function with backtracking and a second-order correction (against
//! the Maratos effect) makes it converge from far away.
//!
//! Each SQP run starts with an approach phase (`Context::approach`): first-order steps —
//! the same QP with the objective's diagonal Hessian and the limits by clamping, in at
//! most `APPROACH_ROUNDS` m x m solves each, halved until the hands come closer — until the hands are within
//! 1 cm (5 cm for a warm start). Far from the targets the SQP's QPs cannot meet the
//! linearised hand equations within the limits, and each would cost many working-set
//! changes.
//!
//! At a converged point each hand is moved onto its tolerance ball (radius half the
//! tolerance, as the reference aims) at the point that lowers the objective most, by one
//! more QP step with the same factorisation: the answer then solves the paper's
//! ||x - t||^2 <= eps form, so objectives compare with the reference's at the same
//! tolerance.
//!
//! Several starts. A cold start (every free DOF at neutral) runs the SQP from
//! `DESIGNED_STARTS` designed postures — neutral with the DOFs that straighten their
//! chain at a limit (the elbows, found from the model's geometry) on that limit or bent
//! off it, hand by hand — and from `COLD_STARTS` fixed spread postures (at most
//! `SolveOptions::starts` runs in all, designed ones first), and keeps the lowest
//! objective among the converged runs: the problem has many local optima (which way the
//! spine twists, flexion or abduction of the shoulder, a straight or a bent elbow). The
//! first run approaches the targets as the reference solver does, by the paper's
//! squared distance linearised (`approach::ApproachForm`), which more often ends in the
//! reference's optimum; the others by the hand equations, whose paths from different
//! starts stay apart longer. An extra start is given up once it is seen
//! to head where an earlier run went (its approach comes near a posture an earlier
//! run's approach went through, or it comes near an optimum already found), or when its
//! approach stops short of the targets. A warm start (any other start posture) runs once
//! from it, to follow the local optimum nearest the previous frame; more starts only if
//! that run fails.
//!
//! If the SQP cannot reach the targets, a least-miss phase minimises
//! sum_e |x_e - t_e|^2 + eps f(q) within the limits by Levenberg-Marquardt steps (the
//! exact Hessian again, each step an active-set QP), from where the SQP stopped, neutral and fixed spread postures, and once more
//! from the closest of those with the DOFs left straight on their limit (the elbows)
//! bent off it: the least total miss and, among the postures achieving it, (nearly)
//! the least displacement. The starts are compared once their miss has settled; only the
//! one kept is run on until its displacement has settled too (`LeastMiss`). If that
//! reaches the targets after all, the SQP restarts from there; otherwise the answer is
//! `unreachable`.
//!
//! No allocation inside a solve: all scratch lives in a thread-local [`Scratch`] sized to
//! the model on first use; the final KKT check is computed here on that scratch (the same
//! test as `solve::kkt_residuals`, which it calls only when the normal equations are
//! singular). The returned posture and any message allocate.
//!
//! Layout: this file holds the tuning constants (each with what it was measured at), the
//! multi-start driver (`Context::run`) and the SQP iteration; `approach` the approach
//! phase, `starts` the start postures, `posture_log` the search for runs heading where an
//! earlier one went, `least_miss` the unreachable case, `ball` the move into the
//! tolerance balls, `kkt` the final check and `qp` the QP.

mod approach;
mod ball;
mod kkt;
mod least_miss;
mod posture_log;
mod qp;
mod starts;

use std::cell::RefCell;

use nalgebra::Vector3;

use crate::kinematics::{
    Workspace, effector_jacobians, forward_kinematics, visit_weighted_position_hessian,
};
use crate::measure::{joint_displacement_with_gradient, weight_at};
use crate::model::Model;
// The fraction of the tolerance both solvers aim inside.
use crate::solve::INTERNAL_TOLERANCE_FRACTION;
use crate::solve::{Outcome, SolveOptions, Status, Target};

use approach::ApproachForm;
use ball::BallAim;
use least_miss::LeastMiss;
use posture_log::PostureLog;
use qp::{Bound, Qp, QpData, QpStatus};

/// Major-iteration budget of one SQP run.
const MAX_SQP_ITERATIONS: usize = 150;
/// Iteration budget of one least-miss run.
const MAX_LEAST_MISS_ITERATIONS: usize = 1000;
/// The SQP's own stationarity test, relative to `options.kkt_tolerance`: tighter than
/// the final check so that the final check passes the first time.
const STATIONARITY_FRACTION: f64 = 1e-2;
/// Weight of the displacement in the least-miss phase (m^2 per unit of f): small enough
/// that the miss is minimised first, large enough to pick the least-displacement posture
/// among the equally close ones.
const LEAST_MISS_DISPLACEMENT_WEIGHT: f64 = 1e-9;
/// The same weight for the run that settles the displacement of the least-miss posture
/// kept (`LeastMiss::Displacement`). Larger, so that the steps along the valley of
/// equally close postures are not lost in the damping the miss needs (one hand out of
/// reach: 1e-9 stopped at its 1,000-step budget 0.6 % above the least displacement, 1e-8
/// settled in 450 to 800 steps; the reachable hand then misses by 0.1 µm, against 1 µm at
/// 1e-7 and 9 µm at 1e-6).
const POLISH_DISPLACEMENT_WEIGHT: f64 = 1e-8;
/// The largest DOF weight of the bodies those two weights were measured on (the
/// built-ins'). A model with heavier DOFs gets them scaled down by as much: a weight of
/// 1e7 had its displacement outweigh the miss, and the arm stopped short of the closest
/// posture.
const TUNED_LARGEST_WEIGHT: f64 = 1000.0;
/// Trust-region radius (radians, per DOF) of the first SQP step, its bounds. The first
/// radius is wide: the approach phase has brought the hands close, and a box the QP's
/// step meets costs a working-set change per DOF (0.5 measured 15 % slower, with the same
/// answers).
const INITIAL_TRUST_RADIUS: f64 = 4.0;
const MAX_TRUST_RADIUS: f64 = 4.0;
const MIN_TRUST_RADIUS: f64 = 1e-3;
/// A DOF this close to a limit (radians) is put on it: the rounding of q + d must not
/// leave a DOF the QP put on its limit a hair off it.
const SNAP: f64 = 1e-12;
/// The widest aim (m; half the tolerance) the one step of `Context::settle_into_ball`
/// crosses alone: beyond it (a tolerance of a few millimetres) that step's linearised
/// hands leave the ball and it is refused, so `Context::widen_into_ball` takes rounds.
const SETTLE_RADIUS: f64 = 1e-3;
/// How far (a fraction of the aim's radius, per coordinate) that step may leave a hand
/// from its aim before a second-order correction puts it back.
const SETTLE_SLACK: f64 = 0.1;
/// At most this many rounds of `Context::widen_into_ball`, of the descent after them,
/// and rounds of that descent taken back in a row (the descent ends at the one after).
const BALL_ROUNDS: usize = 30;
const BALL_DESCENT_ROUNDS: usize = 30;
const BALL_REFUSALS: usize = 4;
/// Designed cold starts (see `Context::designed_start`): every combination of the first
/// two targeted chains with their straightening DOFs (elbows) straight or bent.
const DESIGNED_STARTS: usize = 4;
/// How far a designed start bends a DOF off the limit where it straightens its chain (a
/// fraction of the range; measured on 10,000 random reachable targets, single start: 0.3
/// 94.5%, 0.45 94.8%, 0.6 94.9% of answers within 1e-4 of the reference's or lower, against
/// 88.9% from neutral itself).
const DESIGNED_START_INWARD: f64 = 0.45;
/// Extra SQP starts (fixed spread postures) a cold start tries after the designed ones
/// (measured on 10,000 random reachable targets before the approach phase: the 4
/// designed starts alone put 99.06% of the answers within 1e-4 of the reference's
/// objective or lower, with 2 more 99.35%, 4 more 99.43%, where neutral and 8 spread
/// starts gave 99.37%; with the approach phase, 2 more 99.20%, 3 more 99.36%; with the
/// approach's halving and optional starts given up when it stops short, on seeds 12345
/// and 777: 3 more 99.12 / 99.25%, 4 more 99.26 / 99.32%, 5 more 99.30 / 99.35% at a
/// cold median 12% slower than 4; with `DUPLICATE_DISTANCE` 0.3, on seeds 12345 / 777 /
/// 4242: 4 more 99.21 / 99.27 / 99.14%, 5 more 99.26 / 99.28 / 99.22%, 6 more 99.37 /
/// 99.37 / 99.28% at a median 10% slower than 4, 8 more 99.39 / 99.43 / 99.36% at 24%:
/// 6 keeps a margin over the 99% of issue 3 on every seed tried). Since the first run
/// approaches by the squared distance, the default (`DEFAULT_STARTS`) runs 4 of them;
/// `SolveOptions::starts` 10 runs all 6.
const COLD_STARTS: usize = 6;
const _: () = assert!(crate::solve::DEFAULT_STARTS <= DESIGNED_STARTS + COLD_STARTS);
/// How far the cold starts spread from neutral: a fraction of the way to a uniform
/// random posture within the limits (0.3 and 0.5 measured alike, 1.0 worse; again with
/// the 4-round approach on five seeds: 0.3 as close in agreement, slower on two of them;
/// 0.2 0.2 % lower).
const COLD_SPREAD: f64 = 0.5;
/// Further spread postures tried when no run has converged: on a cold start the ones
/// after its own (uniform within the limits: these converge more often), on a warm
/// start the cold ones first.
const SPREAD_STARTS: usize = 8;
/// Spread postures the least-miss phase tries beyond where the SQP stopped and neutral
/// (the cold starts' own).
const LEAST_MISS_STARTS: usize = 6;

/// The approach phase (see `Context::approach`): it hands over to the SQP when every
/// hand is this close (m; 5 cm and 2 mm measured alike), or after this many steps, each
/// at most this long (radians, per DOF) and halved at most this many times until the
/// hands come closer. (A longest step of 1.0 against 0.5, measured on 10,000 random
/// reachable targets: cold median -4 %, answers within 1e-4 of the reference's or lower
/// 99.25 -> 99.29 %. Without the halving a fifth of the approaches oscillated for all
/// their steps and handed the SQP a posture decimetres away.)
const APPROACH_MISS: f64 = 1e-2;
/// A warm start hands over to the SQP sooner: from the last frame's optimum the hands
/// are close and the QPs meet few bounds (the approach step to 1 cm cost a tenth of a
/// warm solve; for cold starts 5 cm measured 20 % slower).
const WARM_APPROACH_MISS: f64 = 5e-2;
const APPROACH_STEPS: usize = 30;
const APPROACH_MAX_STEP: f64 = 1.0;
const APPROACH_HALVINGS: usize = 3;
/// Clamping rounds of one approach step (see `Context::approach_step`). (Measured on
/// 10,000 random reachable targets, seeds 12345 / 777 / 4242 (f05, 5,000): as many rounds
/// as it takes, 3.6 a step on average, put 99.37 / 99.37 / 99.28 % of the answers within
/// 1e-4 of the reference's objective or lower; 4 rounds 99.32 / 99.40 / 99.42 % at a cold
/// median 7 % lower; 3 rounds 99.20 / 99.32 / 99.08 %; 2 rounds 98.0 / 98.1 / 98.4 %, 22 %
/// lower. Before the approach halved its steps, 6 rounds left a fifth of the approaches
/// decimetres short.)
const APPROACH_ROUNDS: usize = 4;
/// An optional start whose approach stops farther than this from a target (m: no
/// shortened step brings the hands closer) is given up: its SQP would start far away,
/// where each QP meets many bounds and falls back to first-order steps.
const APPROACH_SHORTFALL: f64 = 5e-2;
/// Hand rows the fixed-size scratch of the approach and of the second-order correction
/// allows (16 targets). A problem with more targets goes to the SQP without an approach
/// and without those corrections: solved, more slowly (no model has so many hands).
const MAX_HAND_ROWS: usize = 48;
/// An SQP run that has not brought the hands closer in this many iterations in a row
/// stops: it is stuck (typically a trust region at its floor against limits and an
/// infeasible linearisation, each QP then costing many working-set changes).
const STALLED_ITERATIONS: usize = 10;
/// An optional start's approach that comes this close (radians, every DOF) to a posture
/// an earlier run's approach went through follows that approach to the same optimum
/// (see `Context::approach`; between endpoints only, measured on 10,000 random reachable
/// targets: 0.05, 0.2 and 0.4 cut the cold median by 5, 14 and 18 %, with 99.28, 99.28
/// and 99.26 % of the answers within 1e-4 of the reference's objective or lower; against
/// every posture of the earlier approaches, 0.2 cut it by 8 % more, for 99.25 / 99.29 %
/// on seeds 12345 / 777 against 99.26 / 99.32 %, and 0.3 by 15 % for 99.21 / 99.27 %;
/// spending that on more spread starts buys more agreement than a smaller distance does,
/// see `COLD_STARTS`; with 4 clamping rounds an approach step, on seeds 12345 / 777 /
/// 2024 / 4242 (f05): 0.3 99.32 / 99.39 / 99.49 / 99.42 %, 0.35 -5 % for 99.32 / 99.38 /
/// 99.48 / 99.42 %, 0.4 -7 % for 99.30 / 99.36 / 99.46 / 99.42 %, 0.5 -11 % for 99.22 /
/// 99.28 / 99.36 / 99.34 %).
const DUPLICATE_DISTANCE: f64 = 0.4;
/// An optional run whose hands are within `JOIN_MISS` (m) and whose posture is within
/// `JOIN_DISTANCE` (radians, every DOF) of an optimum already found is given up
/// (measured: cold median -9 %, agreement 99.28 -> 99.26 %; 0.3 rad gained 2 % more
/// and lost 0.04 %).
const JOIN_MISS: f64 = 1e-2;
const JOIN_DISTANCE: f64 = 0.1;
/// `Scratch::free_position` of a DOF that is not free.
const LOCKED: usize = usize::MAX;
/// Armijo sufficient-decrease fraction.
const ARMIJO: f64 = 1e-4;
/// Smallest step fraction of a line search.
const MIN_STEP: f64 = 1e-10;

/// Solves the problem stated by `targets` (sorted by effector) over the DOFs `free`
/// (the others held at `start`), from `start` (within the limits).
pub(crate) fn solve(
    model: &Model,
    workspace: &mut Workspace,
    targets: &[Target],
    free: &[usize],
    start: &[f64],
    options: &SolveOptions,
) -> Outcome {
    SCRATCH.with(|cell| {
        let mut scratch = cell.borrow_mut();
        scratch.resize(model, free, 3 * targets.len());
        let mut context = Context {
            model,
            ws: workspace,
            targets,
            free,
            options,
            scratch: &mut scratch,
            iterations: 0,
            evaluations: 0,
            skip_duplicates: false,
            settle: true,
            approach_miss: APPROACH_MISS,
            approach_form: ApproachForm::Equations,
        };
        context.run(start)
    })
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// The QP solver and the buffers it answers into (`Scratch::qp_parts`).
struct QpOutputs<'a> {
    qp: &'a mut Qp,
    step: &'a mut [f64],
    next_multipliers: &'a mut [f64],
    ball_multipliers: &'a mut [f64],
}

/// Every buffer of a solve, reused across solves on one thread.
#[derive(Debug, Clone, Default)]
struct Scratch {
    /// Full-length postures: the iterate, a trial point, a spare.
    q: Vec<f64>,
    trial: Vec<f64>,
    spare: Vec<f64>,
    /// The final KKT check's gradient (n), limit sides and multipliers (over the free
    /// DOFs and the hand rows).
    kkt_gradient: Vec<f64>,
    kkt_side: Vec<i8>,
    kkt_free_gradient: Vec<f64>,
    kkt_rows: Vec<f64>,
    multipliers_kkt: Vec<f64>,
    /// The lowest-objective converged posture so far.
    best: Vec<f64>,
    /// Per target: where the SQP aims (the target, or a point on its tolerance ball).
    goals: Vec<Vector3<f64>>,
    full_gradient: Vec<f64>,
    /// Per DOF: its index among the free DOFs, `LOCKED` if it is not free.
    free_position: Vec<usize>,
    // Over the free DOFs (nf) and the hand rows (m = 3 per target), row-major.
    hessian: Vec<f64>,
    gradient: Vec<f64>,
    constraints: Vec<f64>,
    residual: Vec<f64>,
    trial_residual: Vec<f64>,
    rhs: Vec<f64>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// The objective's Hessian diagonal, the QP's fallback.
    diagonal: Vec<f64>,
    step: Vec<f64>,
    /// H times the step.
    hessian_step: Vec<f64>,
    correction: Vec<f64>,
    multipliers: Vec<f64>,
    next_multipliers: Vec<f64>,
    /// The multipliers of the move into the tolerance ball's QP (unused, but m long:
    /// a model can have fewer free DOFs than hand rows).
    ball_multipliers: Vec<f64>,
    /// Per target: its aim in `Context::widen_into_ball`.
    ball_aims: Vec<BallAim>,
    small: Vec<f64>,
    /// The reciprocals of the diagonal of `small`'s Cholesky factor.
    small_reciprocal: Vec<f64>,
    /// The postures the approaches of this solve went through, and the optima its runs
    /// converged to.
    approach_paths: PostureLog,
    optima: PostureLog,
    /// The approach phase's clamped DOFs; rows (m x nf) for scratch: the approach's
    /// D^-1-scaled Jacobian row and J' lambda (the first nf), the KKT test's rows over
    /// the DOFs off their limits.
    clamped: Vec<bool>,
    scaled_rows: Vec<f64>,
    /// The hands' linearised squared distances for `ApproachForm::SquaredDistance`:
    /// a row (nf) and a right side per target.
    distance_rows: Vec<f64>,
    distance_residual: Vec<f64>,
    /// The approach step's m x m normal matrix, downdated as DOFs are clamped.
    approach_normal: Vec<f64>,
    qp: Qp,
}

impl Scratch {
    /// The QP the scratch holds over `nf` free DOFs and the first `m` hand rows (H,
    /// g, A, b, the step's bounds and the fallback diagonal), beside the solver and the
    /// buffers it answers into: the step and the two multiplier vectors.
    fn qp_parts(&mut self, nf: usize, m: usize) -> (QpData<'_>, QpOutputs<'_>) {
        let Scratch {
            hessian,
            gradient,
            constraints,
            rhs,
            lower,
            upper,
            diagonal,
            qp,
            step,
            next_multipliers,
            ball_multipliers,
            ..
        } = self;
        let data = QpData {
            n: nf,
            m,
            hessian,
            gradient,
            constraints: &constraints[..m * nf],
            rhs: &rhs[..m],
            lower,
            upper,
            fallback_diagonal: diagonal,
        };
        let outputs = QpOutputs {
            qp,
            step,
            next_multipliers,
            ball_multipliers,
        };
        (data, outputs)
    }

    /// The objective's change g'd + d'Hd / 2 that the last QP predicted for its step, in
    /// the model it solved (the fallback diagonal for H when H was too indefinite).
    fn qp_model_change(&self, nf: usize) -> f64 {
        let fallback = self.qp.used_fallback();
        (0..nf)
            .map(|a| {
                let hd = if fallback {
                    self.diagonal[a] * self.step[a]
                } else {
                    self.hessian_step[a]
                };
                self.step[a] * (self.gradient[a] + 0.5 * hd)
            })
            .sum()
    }

    /// Sizes every buffer for `model` with the DOFs `free` and `m` hand rows.
    fn resize(&mut self, model: &Model, free: &[usize], m: usize) {
        let n = model.dof_count();
        let nf = free.len();
        self.free_position.clear();
        self.free_position.resize(n, LOCKED);
        for (a, &i) in free.iter().enumerate() {
            self.free_position[i] = a;
        }
        for v in [
            &mut self.q,
            &mut self.trial,
            &mut self.spare,
            &mut self.best,
            &mut self.kkt_gradient,
            &mut self.full_gradient,
        ] {
            v.resize(n, 0.0);
        }
        self.goals.resize(m / 3, Vector3::zeros());
        self.ball_aims.resize(m / 3, BallAim::default());
        self.kkt_side.resize(nf, 0);
        self.kkt_free_gradient.resize(nf, 0.0);
        self.kkt_rows.resize(m * nf, 0.0);
        self.multipliers_kkt.resize(m, 0.0);
        self.hessian.resize(nf * nf, 0.0);
        self.constraints.resize(m * nf, 0.0);
        self.small.resize(m * m, 0.0);
        self.small_reciprocal.resize(m, 0.0);
        self.approach_normal.resize(m * m, 0.0);
        self.clamped.resize(nf, false);
        self.approach_paths
            .clear(model, free, PostureLog::RUNS * (APPROACH_STEPS + 1));
        self.optima.clear(model, free, PostureLog::RUNS);
        self.scaled_rows.resize(m * nf, 0.0);
        self.distance_rows.resize(m / 3 * nf, 0.0);
        self.distance_residual.resize(m / 3, 0.0);
        for (v, len) in [
            (&mut self.gradient, nf),
            (&mut self.lower, nf),
            (&mut self.upper, nf),
            (&mut self.diagonal, nf),
            (&mut self.step, nf),
            (&mut self.hessian_step, nf),
            (&mut self.correction, nf),
            (&mut self.residual, m),
            (&mut self.trial_residual, m),
            (&mut self.rhs, m),
            (&mut self.multipliers, m),
            (&mut self.next_multipliers, m),
            (&mut self.ball_multipliers, m),
        ] {
            v.resize(len, 0.0);
        }
        self.qp.resize(nf, m);
    }
}

/// Which scratch rows [`Context::copy_jacobian_rows_into`] fills: the QP's (the last
/// iterate's, which the move into the tolerance ball still uses) or the KKT check's.
#[derive(Debug, Clone, Copy)]
enum RowsOf {
    Constraints,
    KktCheck,
}

/// Adds end-effector `effector`'s position Hessian contracted with `weight` into
/// `hessian` (nf x nf over the free DOFs), DOF i at row and column `place(i)` (`LOCKED`
/// for a DOF that is not free: left out).
fn add_position_hessian(
    model: &Model,
    ws: &crate::kinematics::Workspace,
    effector: usize,
    weight: &Vector3<f64>,
    hessian: &mut [f64],
    nf: usize,
    place: impl Fn(usize) -> usize,
) {
    visit_weighted_position_hessian(model, ws, effector, weight, |i, j, entry| {
        let (a, b) = (place(i), place(j));
        if a != LOCKED && b != LOCKED {
            hessian[a * nf + b] += entry;
            if a != b {
                hessian[b * nf + a] += entry;
            }
        }
    });
}

/// Hand t's three entries of a vector over the hand rows (its multipliers, its pull).
fn hand_vector(values: &[f64], t: usize) -> Vector3<f64> {
    Vector3::new(values[3 * t], values[3 * t + 1], values[3 * t + 2])
}

/// How an SQP run ended.
enum SqpEnd {
    Converged,
    Stopped(&'static str),
}

/// The objective's curvature along `dof` at `value` (2 w, the weight of that side),
/// at least 2e-6: the diagonal of the first-order steps, positive for a DOF of weight 0.
fn objective_curvature(dof: &crate::model::Dof, value: f64) -> f64 {
    2.0 * weight_at(dof, value).max(1e-6)
}

/// `value` within the DOF's limits, on a limit if within `SNAP` of it.
fn snap_to_limits(dof: &crate::model::Dof, value: f64) -> f64 {
    if value <= dof.lower + SNAP {
        dof.lower
    } else if value >= dof.upper - SNAP {
        dof.upper
    } else {
        value
    }
}

struct Context<'a> {
    model: &'a Model,
    ws: &'a mut Workspace,
    targets: &'a [Target],
    free: &'a [usize],
    options: &'a SolveOptions,
    scratch: &'a mut Scratch,
    iterations: usize,
    evaluations: usize,
    /// Whether the SQP runs now are optional extra starts, given up when they join an
    /// earlier run (see `approach`).
    skip_duplicates: bool,
    /// Whether a converged SQP run moves the hands into the tolerance ball (not while
    /// `widen_into_ball` aims the runs at points of it).
    settle: bool,
    /// Where the approach hands over (m): `APPROACH_MISS`, or `WARM_APPROACH_MISS`.
    approach_miss: f64,
    /// How the approach steps state the hands' reach.
    approach_form: ApproachForm,
}

impl Context<'_> {
    fn run(&mut self, start: &[f64]) -> Outcome {
        let n = self.model.dof_count();
        let tolerance = self.options.tolerance;
        self.aim_at_targets();
        if self.targets.is_empty() || self.free.is_empty() {
            // Nothing to move toward (or nothing to move): neutral, or the start.
            let mut q = start.to_vec();
            if self.targets.is_empty() {
                for &i in self.free {
                    q[i] = self.model.dofs()[i].neutral;
                }
            }
            self.evaluate(&q);
            let status = if self.largest_aim_miss() <= tolerance {
                Status::Converged
            } else {
                Status::Unreachable
            };
            return self.outcome(status, q, None);
        }
        // A cold start (from neutral) tries more starts for a lower local optimum; a warm
        // start follows the local optimum nearest the given posture.
        let cold = self
            .free
            .iter()
            .all(|&i| start[i] == self.model.dofs()[i].neutral);
        self.approach_miss = if cold {
            APPROACH_MISS
        } else {
            WARM_APPROACH_MISS
        };
        if cold && INTERNAL_TOLERANCE_FRACTION * tolerance > SETTLE_RADIUS {
            // Hands within a wide aim at neutral: nothing lowers the objective below
            // neutral's (and the runs would end on the balls, not inside them).
            self.evaluate(start);
            if self.largest_aim_miss() <= INTERNAL_TOLERANCE_FRACTION * tolerance {
                return self.outcome(Status::Converged, start.to_vec(), None);
            }
        }

        let mut q = std::mem::take(&mut self.scratch.q);
        let mut best = std::mem::take(&mut self.scratch.best);
        let mut closest = std::mem::take(&mut self.scratch.spare);
        q[..n].copy_from_slice(start);
        let designed = if cold { DESIGNED_STARTS } else { 0 };
        if designed > 0 {
            self.designed_start(0, start, &mut q);
        }
        let mut best_objective = f64::INFINITY;
        let mut first_stop = "";
        // The first cold run approaches as the reference solver does (the paper's squared
        // distance); the later runs, which are there to find other optima, by the
        // equations, whose paths from different starts stay apart longer.
        self.approach_form = if cold {
            ApproachForm::SquaredDistance
        } else {
            ApproachForm::Equations
        };
        let first_end = self.sqp(&mut q);
        self.approach_form = ApproachForm::Equations;
        match first_end {
            SqpEnd::Converged => {
                best_objective = crate::measure::joint_displacement(self.model, &q);
                best.copy_from_slice(&q);
            }
            SqpEnd::Stopped(stop) => first_stop = stop,
        }
        let mut reached = best_objective.is_finite();
        if !reached {
            // The SQP did not reach the targets: the least-miss phase tells whether they
            // are reachable after all (the first run lost its way) and from where.
            closest.copy_from_slice(&q);
            if self.closest_reaches(start, &mut q, &mut closest) {
                reached = true;
                if let SqpEnd::Converged = self.sqp_from_closest(&mut q, &closest) {
                    best_objective = crate::measure::joint_displacement(self.model, &q);
                    best.copy_from_slice(&q);
                }
            } else {
                // Unreachable: among the postures of (nearly) that least miss, the one of
                // least displacement.
                self.least_miss(&mut closest, LeastMiss::Displacement);
                q.copy_from_slice(&closest);
                self.scratch.best = best;
                self.scratch.spare = closest;
                return self.finish(Status::Unreachable, q, None);
            }
        }
        // More starts: on a cold start for a lower optimum, up to `options.starts` runs
        // (the first counts), the designed ones first; on any start while no run has
        // converged.
        // (Stopping once a few runs agree on the best objective was measured: it loses a
        // third of the gain, as several starts often share a poor optimum.)
        let mut runs = 1;
        let varied = self.varied_chains();
        self.skip_duplicates = true;
        for k in 1..designed {
            if k & !varied != 0 {
                // The same posture as a start already run.
                continue;
            }
            if runs >= self.options.starts && best_objective.is_finite() {
                break;
            }
            runs += 1;
            self.designed_start(k, start, &mut q);
            self.sqp_keeping_the_lowest(&mut q, &mut best, &mut best_objective);
        }
        let extra = if cold {
            COLD_STARTS.min(self.options.starts.saturating_sub(runs))
        } else {
            0
        };
        for k in 0..extra + SPREAD_STARTS {
            if best_objective.is_finite() && k >= extra {
                break;
            }
            // Starts past the extra ones are tried only while no run has converged: each
            // must run in full. A cold solve with fewer starts goes on with the postures a
            // full one would try after its own.
            self.skip_duplicates = k < extra;
            let posture = if cold && k >= extra {
                COLD_STARTS + 1 + k - extra
            } else {
                k + 1
            };
            self.start_posture(posture, start, &mut q);
            self.sqp_keeping_the_lowest(&mut q, &mut best, &mut best_objective);
        }
        self.scratch.spare = closest;
        if best_objective.is_finite() {
            q.copy_from_slice(&best);
            self.scratch.best = best;
            self.skip_duplicates = false;
            self.widen_into_ball(&mut q);
            return self.finish(Status::Converged, q, None);
        }
        self.scratch.best = best;
        debug_assert!(reached);
        q.copy_from_slice(&self.scratch.spare);
        let message = format!(
            "the posture reaches the targets but no run converged to an optimum (first run: {first_stop})"
        );
        self.finish(Status::NotConverged, q, Some(message))
    }

    /// The SQP from `q`; a converged answer with an objective below `best_objective`
    /// goes into `best`.
    fn sqp_keeping_the_lowest(
        &mut self,
        q: &mut [f64],
        best: &mut [f64],
        best_objective: &mut f64,
    ) {
        if let SqpEnd::Converged = self.sqp(q) {
            let objective = crate::measure::joint_displacement(self.model, q);
            if objective < *best_objective {
                *best_objective = objective;
                best.copy_from_slice(q);
            }
        }
    }

    /// Builds the outcome from the scratch posture `q` (which goes back to the scratch).
    fn finish(&mut self, status: Status, q: Vec<f64>, message: Option<String>) -> Outcome {
        let answer = q.clone();
        self.scratch.q = q;
        self.outcome(status, answer, message)
    }

    fn outcome(&self, status: Status, q: Vec<f64>, message: Option<String>) -> Outcome {
        Outcome {
            status,
            q,
            iterations: self.iterations,
            evaluations: self.evaluations,
            message,
        }
    }

    /// Forward kinematics at `q`, the hand residuals x_e - t_e into `scratch.residual`.
    fn evaluate(&mut self, q: &[f64]) {
        forward_kinematics(self.model, self.ws, q);
        self.evaluations += 1;
        for (t, target) in self.targets.iter().enumerate() {
            let miss = self.ws.effector_position(target.effector) - self.scratch.goals[t];
            self.scratch.residual[3 * t..3 * t + 3].copy_from_slice(miss.as_slice());
        }
    }

    /// As [`Self::evaluate`], into `scratch.trial_residual`.
    fn evaluate_trial(&mut self, q: &[f64]) {
        forward_kinematics(self.model, self.ws, q);
        self.evaluations += 1;
        for (t, target) in self.targets.iter().enumerate() {
            let miss = self.ws.effector_position(target.effector) - self.scratch.goals[t];
            self.scratch.trial_residual[3 * t..3 * t + 3].copy_from_slice(miss.as_slice());
        }
    }

    /// The largest distance from a hand to its aim (`scratch.goals`: its target, or a
    /// point of its tolerance ball) in the last [`Self::evaluate`].
    fn largest_aim_miss(&self) -> f64 {
        self.scratch
            .residual
            .chunks_exact(3)
            .map(|c| (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt())
            .fold(0.0, f64::max)
    }

    /// The hands aim at their targets (not at points of the tolerance balls).
    fn aim_at_targets(&mut self) {
        for (goal, target) in self.scratch.goals.iter_mut().zip(self.targets) {
            *goal = target.position;
        }
    }

    /// The largest distance from a hand to its target (not its aim) in the kinematics
    /// last computed.
    fn largest_target_miss(&self) -> f64 {
        self.targets
            .iter()
            .map(|t| (self.ws.effector_position(t.effector) - t.position).norm())
            .fold(0.0, f64::max)
    }

    /// The sum of the squared hand misses of the last [`Self::evaluate`].
    fn squared_miss(&self) -> f64 {
        self.scratch.residual.iter().map(|r| r * r).sum()
    }

    /// [`Self::largest_aim_miss`] at q (evaluated there).
    fn largest_aim_miss_at(&mut self, q: &[f64]) -> f64 {
        self.evaluate(q);
        self.largest_aim_miss()
    }

    /// Fills `scratch.hessian` (over the free DOFs) with diag(2 w(q)) +
    /// sum_e weights_e . d^2 x_e / dq^2, using the Jacobians at q.
    fn lagrangian_hessian(&mut self, q: &[f64], weights: &[f64]) {
        let nf = self.free.len();
        let s = &mut *self.scratch;
        let hessian = &mut s.hessian[..nf * nf];
        hessian.iter_mut().for_each(|h| *h = 0.0);
        for (a, &i) in self.free.iter().enumerate() {
            hessian[a * nf + a] = 2.0 * weight_at(&self.model.dofs()[i], q[i]);
        }
        let position = &s.free_position;
        // Every DOF free (the common case): a DOF's place is its index, no lookup.
        let all_free = nf == self.model.dof_count();
        for (t, target) in self.targets.iter().enumerate() {
            let weight = hand_vector(weights, t);
            if weight == Vector3::zeros() {
                continue;
            }
            let (model, ws, effector) = (self.model, &*self.ws, target.effector);
            if all_free {
                add_position_hessian(model, ws, effector, &weight, hessian, nf, |i| i);
            } else {
                add_position_hessian(model, ws, effector, &weight, hessian, nf, |i| position[i]);
            }
        }
    }

    /// Copies the hand Jacobians' free columns into the reduced constraint rows.
    fn gather_jacobians(&mut self) {
        self.copy_jacobian_rows_into(RowsOf::Constraints);
    }

    /// The hand Jacobians' free columns as rows (m x nf, row-major) into `rows`.
    fn copy_jacobian_rows_into(&mut self, rows: RowsOf) {
        let nf = self.free.len();
        let s = &mut *self.scratch;
        let rows = match rows {
            RowsOf::Constraints => &mut s.constraints,
            RowsOf::KktCheck => &mut s.kkt_rows,
        };
        for (t, target) in self.targets.iter().enumerate() {
            // Column-major 3 x n: DOF i's column is entries 3i..3i + 3.
            let jacobian = self.ws.jacobian(target.effector).as_slice();
            let (x, rest) = rows[3 * t * nf..(3 * t + 3) * nf].split_at_mut(nf);
            let (y, z) = rest.split_at_mut(nf);
            for (a, &i) in self.free.iter().enumerate() {
                let column = &jacobian[3 * i..3 * i + 3];
                (x[a], y[a], z[a]) = (column[0], column[1], column[2]);
            }
        }
    }

    /// The QP's working set: the limits `q` is on.
    fn start_working_set(&mut self, q: &[f64]) {
        for (a, &i) in self.free.iter().enumerate() {
            let dof = &self.model.dofs()[i];
            self.scratch.qp.working[a] = if q[i] <= dof.lower {
                Bound::Lower
            } else if q[i] >= dof.upper {
                Bound::Upper
            } else {
                Bound::Free
            };
        }
    }

    /// The SQP from posture `q` (updated in place). Returns with q the last iterate; a
    /// converged one is recorded for [`Self::joins_an_optimum`].
    fn sqp(&mut self, q: &mut [f64]) -> SqpEnd {
        let end = self.sqp_run(q);
        if let SqpEnd::Converged = end {
            self.scratch.optima.push(q);
        }
        end
    }

    /// Whether an optional run's nearly feasible iterate q is within `JOIN_DISTANCE` of
    /// an optimum an earlier run converged to (on every free DOF): it is heading there.
    fn joins_an_optimum(&mut self, q: &[f64]) -> bool {
        self.skip_duplicates
            && self.largest_aim_miss() <= JOIN_MISS
            && self.scratch.optima.has_near(q, JOIN_DISTANCE)
    }

    fn sqp_run(&mut self, q: &mut [f64]) -> SqpEnd {
        let nf = self.free.len();
        let m = 3 * self.targets.len();
        let tolerance = self.options.tolerance;
        let budget = self.evaluations + self.options.max_evaluations;
        if self.approach(q) {
            return SqpEnd::Stopped("it joined an earlier run");
        }
        if self.skip_duplicates && self.largest_aim_miss() > APPROACH_SHORTFALL {
            return SqpEnd::Stopped("its approach stopped short");
        }
        effector_jacobians(self.model, self.ws);
        let mut objective =
            joint_displacement_with_gradient(self.model, q, &mut self.scratch.full_gradient);
        let mut penalty: f64 = 0.0;
        // A box trust region on the step (radians): where the linearised hand equations
        // overshoot (a line search had to shorten the step) the next steps stay within
        // what the last one achieved.
        let mut radius = INITIAL_TRUST_RADIUS;

        // Whether the last QP met its linearised hand equations: only then are its
        // multipliers those of the problem (an elastic step's are a penalty's, huge).
        let mut qp_multipliers_valid = false;
        let mut qp_optimal;
        let mut qp_solved = false;
        // Iterations in a row that have not brought the hands closer (l1 violation down
        // by a percent from the least so far) while they are not yet there.
        let mut least_violation = f64::INFINITY;
        let mut stalled = 0;
        for _ in 0..MAX_SQP_ITERATIONS {
            self.iterations += 1;
            // The QP's working set starts from the limits q is on: the last QP's other
            // bounds (the trust region's, limits a shortened step did not reach) are
            // seldom this one's, and each wrong guess costs a working-set change.
            self.start_working_set(q);
            if self.joins_an_optimum(q) {
                return SqpEnd::Stopped("it joined an earlier run's optimum");
            }
            // Converged already? Tested before this iteration's QP, with least-squares
            // multipliers (the QP would only confirm it): saves the last iteration. The
            // move into the tolerance ball then uses the last QP's H and A, with the
            // gradient and bounds of this point.
            if qp_solved
                && self.largest_aim_miss() <= INTERNAL_TOLERANCE_FRACTION * tolerance
                && self.kkt_holds_within(
                    q,
                    STATIONARITY_FRACTION * self.options.kkt_tolerance,
                    false,
                )
            {
                let s = &mut *self.scratch;
                for (a, &i) in self.free.iter().enumerate() {
                    let dof = &self.model.dofs()[i];
                    s.gradient[a] = s.full_gradient[i];
                    s.lower[a] = (dof.lower - q[i]).max(-radius);
                    s.upper[a] = (dof.upper - q[i]).min(radius);
                }
                if self.settle {
                    // The settle aims along the hands' multipliers at q: the KKT check's,
                    // just computed (the last QP's were of the point before).
                    s.next_multipliers[..m].copy_from_slice(&s.multipliers_kkt[..m]);
                    self.settle_into_ball(q);
                }
                return SqpEnd::Converged;
            }
            self.gather_jacobians();
            if !qp_multipliers_valid {
                self.estimate_multipliers();
            }
            let multipliers = std::mem::take(&mut self.scratch.multipliers);
            self.lagrangian_hessian(q, &multipliers);
            self.scratch.multipliers = multipliers;
            {
                let s = &mut *self.scratch;
                for (a, &i) in self.free.iter().enumerate() {
                    let dof = &self.model.dofs()[i];
                    s.gradient[a] = s.full_gradient[i];
                    s.diagonal[a] = objective_curvature(dof, q[i]);
                    s.lower[a] = (dof.lower - q[i]).max(-radius);
                    s.upper[a] = (dof.upper - q[i]).min(radius);
                }
                for r in 0..m {
                    s.rhs[r] = -s.residual[r];
                }
                let (data, out) = s.qp_parts(nf, m);
                let report = out.qp.solve(&data, out.step, out.next_multipliers);
                qp_optimal = report == QpStatus::Optimal;
                qp_solved = true;
            }

            // Stationarity of the current point with the QP's multipliers is H d (D d when
            // the QP fell back to the diagonal): a cheap test before the KKT check.
            let s = &mut *self.scratch;
            for (a, hd) in s.hessian_step.iter_mut().enumerate() {
                *hd = qp::dot(&s.hessian[a * nf..(a + 1) * nf], &s.step);
            }
            let scale = s
                .full_gradient
                .iter()
                .fold(self.model.weight_unit(), |a, g| a.max(g.abs()));
            let stationarity = s.hessian_step.iter().fold(0.0f64, |a, hd| a.max(hd.abs()));
            let step_size = s.step.iter().fold(0.0f64, |a, d| a.max(d.abs()));
            let feasible = self.largest_aim_miss() <= INTERNAL_TOLERANCE_FRACTION * tolerance;
            if feasible
                && (stationarity <= STATIONARITY_FRACTION * self.options.kkt_tolerance * scale
                    || step_size <= 1e-13)
                && self.kkt_holds_within(q, self.options.kkt_tolerance, true)
            {
                if self.settle {
                    self.settle_into_ball(q);
                }
                return SqpEnd::Converged;
            }
            if self.evaluations >= budget {
                return SqpEnd::Stopped("evaluation budget spent");
            }

            let s = &mut *self.scratch;
            let violation: f64 = s.residual.iter().map(|c| c.abs()).sum();
            if !feasible {
                if violation < 0.99 * least_violation {
                    least_violation = violation;
                    stalled = 0;
                } else {
                    stalled += 1;
                    if stalled >= STALLED_ITERATIONS {
                        return SqpEnd::Stopped("the hands stopped coming closer");
                    }
                }
            }
            let mut linearised_violation = 0.0;
            for r in 0..m {
                let row = &s.constraints[r * nf..(r + 1) * nf];
                let change: f64 = row.iter().zip(&s.step).map(|(a, d)| a * d).sum();
                linearised_violation += (s.residual[r] + change).abs();
            }
            qp_multipliers_valid = qp_optimal && linearised_violation <= 1e-3 * violation + 1e-12;
            let mut needed: f64 = 1e-3;
            if qp_multipliers_valid {
                std::mem::swap(&mut s.multipliers, &mut s.next_multipliers);
                let largest = s.multipliers.iter().fold(0.0f64, |a, l| a.max(l.abs()));
                needed = needed.max(1.5 * largest);
            }
            // Also enough penalty that the step is a descent direction of the merit when
            // it reduces the linearised violation (an elastic step's case).
            let model_change = s.qp_model_change(nf);
            let reduction = violation - linearised_violation;
            if model_change > 0.0 && reduction > 0.0 {
                needed = needed.max(2.0 * model_change / reduction);
            }
            // The merit may also come down (halving at most per iteration) so that an
            // early large penalty does not freeze the steps later.
            penalty = needed.max(0.5 * penalty);
            let slope: f64 = s
                .gradient
                .iter()
                .zip(&s.step)
                .map(|(g, d)| g * d)
                .sum::<f64>()
                + penalty * (linearised_violation - violation);
            let merit = objective + penalty * violation;
            if slope.is_nan() || slope >= 0.0 {
                if step_size <= 1e-13 {
                    return SqpEnd::Stopped("the step vanished away from a KKT point");
                }
                return SqpEnd::Stopped("the QP step is not a descent direction");
            }

            let mut trial = std::mem::take(&mut self.scratch.trial);
            let Some(alpha) = self.line_search(q, &mut trial, merit, penalty, slope) else {
                self.scratch.trial = trial;
                self.evaluate(q);
                effector_jacobians(self.model, self.ws);
                return SqpEnd::Stopped("the line search failed");
            };
            radius = if alpha == 1.0 {
                (2.0 * radius).min(MAX_TRUST_RADIUS)
            } else {
                (alpha * step_size).max(MIN_TRUST_RADIUS)
            };
            q.copy_from_slice(&trial);
            self.scratch.trial = trial;
            let s = &mut *self.scratch;
            s.residual.copy_from_slice(&s.trial_residual);
            effector_jacobians(self.model, self.ws);
            objective = joint_displacement_with_gradient(self.model, q, &mut s.full_gradient);
        }
        SqpEnd::Stopped("the iteration budget ran out")
    }

    /// Backtracking from q along the QP step on the l1 merit (objective + penalty x
    /// violation, `merit` at q, `slope` its directional derivative), with a second-order
    /// correction of the full step (the l1 merit can reject a good full step near the
    /// solution). The accepted point goes into `trial`, evaluated; returns its step
    /// length, or None when no step down to `MIN_STEP` is accepted.
    fn line_search(
        &mut self,
        q: &[f64],
        trial: &mut [f64],
        merit: f64,
        penalty: f64,
        slope: f64,
    ) -> Option<f64> {
        let mut alpha = 1.0;
        while alpha >= MIN_STEP {
            self.trial_point(q, alpha, trial);
            self.evaluate_trial(trial);
            if self.trial_merit(trial, penalty) <= merit + ARMIJO * alpha * slope {
                return Some(alpha);
            }
            if alpha == 1.0 && self.second_order_correction(trial) {
                self.evaluate_trial(trial);
                if self.trial_merit(trial, penalty) <= merit + ARMIJO * slope {
                    return Some(alpha);
                }
            }
            alpha *= 0.5;
        }
        None
    }

    /// The l1 merit at the evaluated trial point.
    fn trial_merit(&self, trial: &[f64], penalty: f64) -> f64 {
        crate::measure::joint_displacement(self.model, trial) + penalty * self.trial_violation()
    }

    /// l1 norm of the trial residual.
    fn trial_violation(&self) -> f64 {
        self.scratch.trial_residual.iter().map(|c| c.abs()).sum()
    }

    /// q + alpha d on the free DOFs, within the limits; working-set DOFs land exactly on
    /// their limit with the full step.
    fn trial_point(&self, q: &[f64], alpha: f64, trial: &mut [f64]) {
        trial.copy_from_slice(q);
        let s = &*self.scratch;
        for (a, &i) in self.free.iter().enumerate() {
            trial[i] = snap_to_limits(&self.model.dofs()[i], q[i] + alpha * s.step[a]);
        }
    }

    /// Replaces `trial` (= q + d, rejected) by q + d + c with c the least-norm correction
    /// over the DOFs off their limits that cancels the linearised residual at the trial
    /// point: c = -A_F' (A_F A_F')^-1 r(q + d). Returns false if that is not possible.
    fn second_order_correction(&mut self, trial: &mut [f64]) -> bool {
        let nf = self.free.len();
        let m = 3 * self.targets.len();
        if m > MAX_HAND_ROWS {
            return false;
        }
        let s = &mut *self.scratch;
        let off = |a: usize| s.qp.working[a] == Bound::Free;
        let mut largest: f64 = 0.0;
        for r in 0..m {
            for p in 0..=r {
                let mut value = 0.0;
                for a in 0..nf {
                    if off(a) {
                        value += s.constraints[r * nf + a] * s.constraints[p * nf + a];
                    }
                }
                s.small[r * m + p] = value;
            }
            largest = largest.max(s.small[r * m + r]);
        }
        if !qp::cholesky_in_place(&mut s.small[..m * m], m, &mut s.small_reciprocal)
            || (0..m).any(|r| s.small[r * m + r].powi(2) < 1e-12 * largest)
        {
            return false;
        }
        let mut y = [0.0; MAX_HAND_ROWS];
        y[..m].copy_from_slice(&s.trial_residual[..m]);
        qp::cholesky_solve(&s.small[..m * m], m, &s.small_reciprocal, &mut y[..m]);
        for a in 0..nf {
            s.correction[a] = if off(a) {
                -(0..m)
                    .map(|r| s.constraints[r * nf + a] * y[r])
                    .sum::<f64>()
            } else {
                0.0
            };
        }
        for (a, &i) in self.free.iter().enumerate() {
            let dof = &self.model.dofs()[i];
            trial[i] = snap_to_limits(dof, trial[i] + s.correction[a]);
        }
        true
    }

    /// Least-squares multipliers at the current point, min |g + A' lambda| over every
    /// free DOF (zero when that is singular), for the first Hessian of a run. Uses the
    /// gathered Jacobian rows. (Over the DOFs off their limits only, as the KKT check
    /// takes them, measured alike: 99.51 / 99.56 / 99.47 % of the rows of seeds 12345 /
    /// 777 / 2024 within 1e-4 of the reference or lower, against 99.49 / 99.59 / 99.46 %.)
    fn estimate_multipliers(&mut self) {
        let nf = self.free.len();
        let m = 3 * self.targets.len();
        let s = &mut *self.scratch;
        s.multipliers.iter_mut().for_each(|l| *l = 0.0);
        let mut largest: f64 = 0.0;
        for r in 0..m {
            for p in 0..=r {
                let mut value = 0.0;
                for a in 0..nf {
                    value += s.constraints[r * nf + a] * s.constraints[p * nf + a];
                }
                s.small[r * m + p] = value;
            }
            largest = largest.max(s.small[r * m + r]);
            let mut value = 0.0;
            for (a, &i) in self.free.iter().enumerate() {
                value -= s.constraints[r * nf + a] * s.full_gradient[i];
            }
            s.multipliers[r] = value;
        }
        if !qp::cholesky_in_place(&mut s.small[..m * m], m, &mut s.small_reciprocal)
            || (0..m).any(|r| s.small[r * m + r].powi(2) < 1e-10 * largest)
        {
            s.multipliers.iter_mut().for_each(|l| *l = 0.0);
            return;
        }
        qp::cholesky_solve(
            &s.small[..m * m],
            m,
            &s.small_reciprocal,
            &mut s.multipliers[..m],
        );
    }
}
