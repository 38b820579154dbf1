//! The approach phase of an SQP run (see [`Context::approach`]): cheap first-order steps
//! that bring the hands within reach of the SQP's linearisation.

use super::{
    APPROACH_HALVINGS, APPROACH_MAX_STEP, APPROACH_ROUNDS, APPROACH_STEPS, Context,
    DUPLICATE_DISTANCE, MAX_HAND_ROWS, objective_curvature, qp, snap_to_limits,
};
use crate::kinematics::effector_jacobians;
use crate::measure::joint_displacement_with_gradient;

/// How an approach step states the hands' reach (see [`Context::approach_step`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum ApproachForm {
    /// Three equations per hand, J d = -r: each step aims every hand at its target.
    Equations,
    /// The paper's squared distance |r|^2, linearised: one row per hand,
    /// 2 r' J d = -|r|^2, as SLSQP's steps state it. Each step brings a hand halfway
    /// along the line to its target and leaves it free across that line, so the path
    /// from a start bends as the reference solver's does, and ends more often where the
    /// reference's does. A cold solve's first run approaches so, until these steps stall
    /// (some decimetres out, where the objective's pull balances them), then by the
    /// equations.
    SquaredDistance,
}

impl Context<'_> {
    /// Cheap first-order steps toward the targets from q (updated in place) until every
    /// hand is within `approach_miss` (at most `APPROACH_STEPS`). Far from the targets
    /// the SQP's QPs cannot meet the linearised hand equations within the trust region
    /// and the limits: they meet many bounds, each a working-set change, and return a
    /// penalty's multipliers. These steps take the hands close for a fraction of that:
    /// each is the SQP's QP with the objective's own (diagonal) Hessian D and the limits
    /// by clamping (see [`Self::approach_step`]), scaled to at most `APPROACH_MAX_STEP`
    /// and halved until the sum of the squared misses comes down (the approach ends where
    /// no halving does).
    /// (Measured on 10,000 random reachable targets, cold: median solve 3.5 -> 2.0 ms,
    /// the answers within 1e-4 of the reference's objective or lower 99.35% -> 99.20%.)
    /// In `ApproachForm::SquaredDistance` the steps state each hand's reach as the
    /// paper's squared distance until they stall, then as the equations. (Measured on
    /// the same rows, the first run alone: 93.75 % within 1e-4 by the equations, 96.27 %
    /// so, 96.98 % by the squared distance all the way, which hands the SQP postures a
    /// few decimetres out and costs a fifth more instructions again.)
    ///
    /// Returns true when an optional start's approach comes within `DUPLICATE_DISTANCE`
    /// of a posture an earlier run's approach went through: from there it would follow
    /// that approach (each step depends on the posture alone), so the run is given up.
    /// Leaves the kinematics and residuals evaluated at q.
    pub(super) fn approach(&mut self, q: &mut [f64]) -> bool {
        self.evaluate(q);
        if 3 * self.targets.len() > MAX_HAND_ROWS {
            return false;
        }
        let earlier = self.scratch.approach_paths.len();
        // The trial posture starts as q: the steps below change only the free DOFs.
        let mut trial = std::mem::take(&mut self.scratch.trial);
        trial.copy_from_slice(q);
        let mut merit = self.squared_miss();
        let mut joined = false;
        let mut last_halvings: usize = 0;
        for _ in 0..APPROACH_STEPS {
            let paths = &mut self.scratch.approach_paths;
            if self.skip_duplicates && paths.has_near_among(earlier, q, DUPLICATE_DISTANCE) {
                joined = true;
                break;
            }
            paths.push(q);
            if self.largest_aim_miss() <= self.approach_miss {
                break;
            }
            self.iterations += 1;
            effector_jacobians(self.model, self.ws);
            joint_displacement_with_gradient(self.model, q, &mut self.scratch.full_gradient);
            self.gather_jacobians();
            if !self.approach_step(q) {
                break;
            }
            let size = self.scratch.step.iter().fold(0.0f64, |x, d| x.max(d.abs()));
            let longest = if size > APPROACH_MAX_STEP {
                APPROACH_MAX_STEP / size
            } else {
                1.0
            };
            // The full linearised step can overshoot and oscillate: shorten it until the
            // hands come closer. By the equations a step starts two halvings above the
            // last accepted one, not always at the full step: a step that needed all the
            // halvings mostly needs them again, and each refused trial is an evaluation
            // (2.3 % fewer instructions on random rows, the same agreement). The squared
            // distance's steps always start full: their path is what brings the first run
            // where the reference's ends.
            let first = match self.approach_form {
                ApproachForm::Equations => last_halvings.saturating_sub(2),
                ApproachForm::SquaredDistance => 0,
            };
            let mut accepted = false;
            for halvings in first..=APPROACH_HALVINGS {
                let scale = longest * 0.5f64.powi(halvings as i32);
                for (a, &i) in self.free.iter().enumerate() {
                    let dof = &self.model.dofs()[i];
                    let value = q[i] + scale * self.scratch.step[a];
                    trial[i] = snap_to_limits(dof, value.clamp(dof.lower, dof.upper));
                }
                self.evaluate(&trial);
                let trial_merit = self.squared_miss();
                if trial_merit < merit {
                    merit = trial_merit;
                    accepted = true;
                    last_halvings = halvings;
                    break;
                }
            }
            if !accepted {
                self.evaluate(q);
                // The squared distance's steps stall some decimetres out, where the
                // objective's pull balances their halfway moves: the equations take the
                // hands the rest of the way.
                if self.approach_form == ApproachForm::SquaredDistance {
                    self.approach_form = ApproachForm::Equations;
                    continue;
                }
                break;
            }
            q.copy_from_slice(&trial);
        }
        self.scratch.trial = trial;
        joined
    }

    /// One approach step into `scratch.step`: min 1/2 d'Dd + g'd subject to
    /// J_F d_F = -r - J_W d_W, with W the DOFs the step would push past a limit, put on
    /// it (found in rounds, each adding those the last one pushed past; after
    /// `APPROACH_ROUNDS` the DOFs still past a limit are put on it, and the hands miss
    /// the linearised targets by their share). The solution d_F = -D^-1 (g + J_F' lambda)
    /// needs only the m x m system (J_F D^-1 J_F' + mu I) lambda = r + J_W d_W -
    /// J_F D^-1 g_F. Its matrix and right side are built once over every DOF; a round
    /// takes the newly clamped DOFs' shares out (rank-one downdates), so a round costs one
    /// m x m factorisation, not a pass over the rows. Returns false if the system is
    /// singular. Uses the gathered Jacobian rows; in `ApproachForm::SquaredDistance`
    /// the rows (and right sides) are each hand's r'J (and |r|^2 / 2) instead.
    fn approach_step(&mut self, q: &[f64]) -> bool {
        let m = match self.approach_form {
            ApproachForm::Equations => 3 * self.targets.len(),
            ApproachForm::SquaredDistance => {
                self.squared_distance_rows();
                self.targets.len()
            }
        };
        // Scratch sized to the rows of one or two hands, so that the m x m work is
        // unrolled (a step 15 % faster than with one size for all).
        match m {
            1 => self.approach_step_sized::<1>(q, m),
            2 => self.approach_step_sized::<2>(q, m),
            3 => self.approach_step_sized::<3>(q, m),
            6 => self.approach_step_sized::<6>(q, m),
            _ => self.approach_step_sized::<MAX_HAND_ROWS>(q, m),
        }
    }

    /// Each hand's linearised squared distance, halved: the row r'J into
    /// `scratch.distance_rows` and |r|^2 / 2 into `scratch.distance_residual` (so that
    /// the step's "row d = -residual" is 2 r' J d = -|r|^2).
    fn squared_distance_rows(&mut self) {
        let nf = self.free.len();
        let s = &mut *self.scratch;
        for t in 0..self.targets.len() {
            let miss = &s.residual[3 * t..3 * t + 3];
            let (x, rest) = s.constraints[3 * t * nf..(3 * t + 3) * nf].split_at(nf);
            let (y, z) = rest.split_at(nf);
            let row = &mut s.distance_rows[t * nf..(t + 1) * nf];
            for (a, v) in row.iter_mut().enumerate() {
                *v = miss[0] * x[a] + miss[1] * y[a] + miss[2] * z[a];
            }
            s.distance_residual[t] =
                0.5 * (miss[0] * miss[0] + miss[1] * miss[1] + miss[2] * miss[2]);
        }
    }

    /// [`Self::approach_step`] with m <= `ROWS` hand rows.
    fn approach_step_sized<const ROWS: usize>(&mut self, q: &[f64], m: usize) -> bool {
        let nf = self.free.len();
        let s = &mut *self.scratch;
        let (rows, residual) = match self.approach_form {
            ApproachForm::Equations => (&s.constraints[..m * nf], &s.residual[..m]),
            ApproachForm::SquaredDistance => {
                (&s.distance_rows[..m * nf], &s.distance_residual[..m])
            }
        };
        // The diagonal's inverse (in `correction`, unused here) and the clamping state.
        for (a, &i) in self.free.iter().enumerate() {
            s.diagonal[a] = objective_curvature(&self.model.dofs()[i], q[i]);
            s.correction[a] = 1.0 / s.diagonal[a];
            s.gradient[a] = s.full_gradient[i];
            s.clamped[a] = false;
        }
        // normal = J D^-1 J' (lower triangle), pulled = J D^-1 g, pushed = J_W d_W.
        let normal = &mut s.approach_normal[..m * m];
        let mut pulled = [0.0; ROWS];
        let mut pushed = [0.0; ROWS];
        for r in 0..m {
            let row = &rows[r * nf..(r + 1) * nf];
            for (a, v) in s.scaled_rows[..nf].iter_mut().enumerate() {
                *v = row[a] * s.correction[a];
            }
            let scaled = &s.scaled_rows[..nf];
            for p in 0..=r {
                normal[r * m + p] = qp::dot(scaled, &rows[p * nf..(p + 1) * nf]);
            }
            pulled[r] = qp::dot(scaled, &s.gradient[..nf]);
        }
        for round in 0..APPROACH_ROUNDS {
            let mut lambda = [0.0; ROWS];
            let mut largest: f64 = 0.0;
            for r in 0..m {
                s.small[r * m..r * m + r + 1].copy_from_slice(&normal[r * m..r * m + r + 1]);
                largest = largest.max(normal[r * m + r]);
                lambda[r] = residual[r] + pushed[r] - pulled[r];
            }
            // A little damping: a straight arm makes J rank-deficient.
            let damping = 1e-6 * largest + 1e-12;
            for r in 0..m {
                s.small[r * m + r] += damping;
            }
            if !qp::cholesky_in_place(&mut s.small[..m * m], m, &mut s.small_reciprocal) {
                return false;
            }
            qp::cholesky_solve(&s.small[..m * m], m, &s.small_reciprocal, &mut lambda[..m]);
            // J' lambda, row by row (contiguous).
            let pull = &mut s.scaled_rows[..nf];
            pull.iter_mut().for_each(|p| *p = 0.0);
            for (row, l) in rows.chunks_exact(nf).zip(&lambda[..m]) {
                for (p, j) in pull.iter_mut().zip(row) {
                    *p += j * l;
                }
            }
            let mut newly_clamped = false;
            for (a, &i) in self.free.iter().enumerate() {
                if s.clamped[a] {
                    continue;
                }
                let d = -(s.gradient[a] + s.scaled_rows[a]) * s.correction[a];
                let dof = &self.model.dofs()[i];
                let limit = if q[i] + d < dof.lower {
                    dof.lower
                } else if q[i] + d > dof.upper {
                    dof.upper
                } else {
                    s.step[a] = d;
                    continue;
                };
                s.step[a] = limit - q[i];
                s.clamped[a] = true;
                newly_clamped = true;
                // DOF a leaves J_F D^-1 J_F' and J_F D^-1 g_F, and joins J_W d_W.
                let mut column = [0.0; ROWS];
                for (c, row) in column.iter_mut().zip(rows.chunks_exact(nf)) {
                    *c = row[a];
                }
                let (inverse, gradient, step) = (s.correction[a], s.gradient[a], s.step[a]);
                for (r, normal_row) in normal.chunks_exact_mut(m).enumerate() {
                    let scaled = column[r] * inverse;
                    for (v, c) in normal_row[..=r].iter_mut().zip(&column) {
                        *v -= scaled * c;
                    }
                    pulled[r] -= scaled * gradient;
                    pushed[r] += column[r] * step;
                }
            }
            if !newly_clamped || round + 1 == APPROACH_ROUNDS {
                return s.step.iter().all(|d| d.is_finite());
            }
        }
        false
    }
}
