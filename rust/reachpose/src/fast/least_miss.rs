//! The least-miss phase (unreachable targets): the closest posture within the limits,
//! and among the equally close ones the least displaced.

use super::{
    Context, INTERNAL_TOLERANCE_FRACTION, LEAST_MISS_DISPLACEMENT_WEIGHT, LEAST_MISS_STARTS,
    MAX_LEAST_MISS_ITERATIONS, POLISH_DISPLACEMENT_WEIGHT, SETTLE_RADIUS, SqpEnd,
    TUNED_LARGEST_WEIGHT,
};
use crate::kinematics::effector_jacobians;
use crate::measure::{joint_displacement_with_gradient, weight_at};

/// How far a least-miss run goes (see `Context::least_miss`).
#[derive(Debug, Clone, Copy)]
pub(super) enum LeastMiss {
    /// Until the miss has settled: the predicted reduction is below 1e-6 of the value.
    /// Enough to compare starts (a tighter test cost hundreds of steps per start at a
    /// straight arm, where the miss converges slowly).
    Miss,
    /// Until the displacement has settled too (1e-16 of the value), with the larger
    /// `POLISH_DISPLACEMENT_WEIGHT`: for the one start kept.
    Displacement,
}

impl LeastMiss {
    fn displacement_weight(self) -> f64 {
        match self {
            LeastMiss::Miss => LEAST_MISS_DISPLACEMENT_WEIGHT,
            LeastMiss::Displacement => POLISH_DISPLACEMENT_WEIGHT,
        }
    }

    fn relative(self) -> f64 {
        match self {
            LeastMiss::Miss => 1e-6,
            LeastMiss::Displacement => 1e-16,
        }
    }
}

impl Context<'_> {
    /// The least miss within the limits, for a first run that did not reach the
    /// targets: from where it stopped (`closest` on entry), from neutral and from fixed
    /// spread postures until one reaches, and once more from the closest with the DOFs
    /// left straight on their limit (the elbows) bent off it (a straight elbow can hold a
    /// hand short of a target it reaches bent). The closest posture goes into `closest`
    /// (`q` is scratch); returns whether it reaches every target.
    pub(super) fn closest_reaches(
        &mut self,
        start: &[f64],
        q: &mut [f64],
        closest: &mut [f64],
    ) -> bool {
        let goal = INTERNAL_TOLERANCE_FRACTION * self.options.tolerance;
        let mut closest_miss = self.least_miss(closest, LeastMiss::Miss);
        let mut k = 0;
        while self.largest_aim_miss_at(closest) > goal && k <= LEAST_MISS_STARTS {
            self.start_posture(k, start, q);
            k += 1;
            let miss = self.least_miss(q, LeastMiss::Miss);
            if miss < closest_miss {
                closest.copy_from_slice(q);
                closest_miss = miss;
            }
        }
        if self.largest_aim_miss_at(closest) > goal
            && self.bent_off_straight_limits(closest, q)
            && self.least_miss(q, LeastMiss::Miss) < closest_miss
        {
            closest.copy_from_slice(q);
        }
        self.largest_aim_miss_at(closest) <= goal
    }

    /// The SQP again from `closest`, a posture that reaches the targets (into `q`). When
    /// only a wide ball is reached there (the targets themselves out of reach), it aims at
    /// where `closest` holds the hands instead (`widen_into_ball` then moves them within
    /// the balls).
    pub(super) fn sqp_from_closest(&mut self, q: &mut [f64], closest: &[f64]) -> SqpEnd {
        q.copy_from_slice(closest);
        let end = self.sqp(q);
        let goal = INTERNAL_TOLERANCE_FRACTION * self.options.tolerance;
        if matches!(end, SqpEnd::Converged) || goal <= SETTLE_RADIUS {
            return end;
        }
        self.evaluate(closest);
        for (goal, target) in self.scratch.goals.iter_mut().zip(self.targets) {
            *goal = *self.ws.effector_position(target.effector);
        }
        q.copy_from_slice(closest);
        let end = self.sqp(q);
        self.aim_at_targets();
        end
    }

    /// Minimises sum_e |x_e - t_e|^2 + eps f(q) within the limits from q (updated in
    /// place): Levenberg-Marquardt steps with the exact Hessian (2 J'J + 2 sum_e r_e .
    /// d^2 x_e + eps diag(2 w)) plus mu I, each a bound-constrained QP solved by the same
    /// active-set QP as the SQP (no equality rows). Returns the root of the total squared
    /// miss at the end.
    pub(super) fn least_miss(&mut self, q: &mut [f64], until: LeastMiss) -> f64 {
        let nf = self.free.len();
        let m = 3 * self.targets.len();
        let eps = until.displacement_weight() * self.displacement_weight_scale();
        let budget = self.evaluations + self.options.max_evaluations;
        self.scratch.qp.reset_working_set();
        self.evaluate(q);
        effector_jacobians(self.model, self.ws);
        let mut value = self.least_miss_value(q, eps);
        let mut trial = std::mem::take(&mut self.scratch.trial);
        let mut damping = -1.0;
        let mut fresh = true;
        for _ in 0..MAX_LEAST_MISS_ITERATIONS {
            self.iterations += 1;
            if fresh {
                let mut weights = std::mem::take(&mut self.scratch.next_multipliers);
                for (w, r) in weights.iter_mut().zip(&self.scratch.residual) {
                    *w = 2.0 * r;
                }
                self.lagrangian_hessian(q, &weights);
                self.scratch.next_multipliers = weights;
                self.gather_jacobians();
                let s = &mut *self.scratch;
                joint_displacement_with_gradient(self.model, q, &mut s.full_gradient);
                for (a, &i) in self.free.iter().enumerate() {
                    // lagrangian_hessian put 2 w on the diagonal; the objective's share is eps.
                    let w2 = 2.0 * weight_at(&self.model.dofs()[i], q[i]);
                    s.hessian[a * nf + a] -= (1.0 - eps) * w2;
                    let mut g = eps * s.full_gradient[i];
                    for r in 0..m {
                        g += 2.0 * s.constraints[r * nf + a] * s.residual[r];
                    }
                    s.gradient[a] = g;
                }
                for a in 0..nf {
                    for b in 0..=a {
                        let h: f64 = (0..m)
                            .map(|r| s.constraints[r * nf + a] * s.constraints[r * nf + b])
                            .sum();
                        s.hessian[a * nf + b] += 2.0 * h;
                        if a != b {
                            s.hessian[b * nf + a] += 2.0 * h;
                        }
                    }
                }
                if damping < 0.0 {
                    let largest = (0..nf).fold(0.0f64, |x, a| x.max(s.hessian[a * nf + a]));
                    damping = 1e-6 * largest;
                }
            }
            let s = &mut *self.scratch;
            for (a, &i) in self.free.iter().enumerate() {
                let dof = &self.model.dofs()[i];
                s.lower[a] = dof.lower - q[i];
                s.upper[a] = dof.upper - q[i];
                s.hessian[a * nf + a] += damping;
                s.diagonal[a] = s.hessian[a * nf + a].abs().max(damping).max(1e-12);
            }
            let (data, out) = s.qp_parts(nf, 0);
            out.qp.solve(&data, out.step, out.next_multipliers);
            if s.qp.used_fallback() {
                // The damped Hessian is indefinite: more damping, same model.
                for a in 0..nf {
                    s.hessian[a * nf + a] -= damping;
                }
                damping = (damping * 8.0).max(1e-12);
                fresh = false;
                continue;
            }
            let mut predicted = 0.0;
            for a in 0..nf {
                let row = &s.hessian[a * nf..(a + 1) * nf];
                let hd: f64 = row.iter().zip(&s.step).map(|(h, d)| h * d).sum();
                predicted -= s.step[a] * (s.gradient[a] + 0.5 * hd);
            }
            // Undo the damping on the diagonal (the next attempt adds its own).
            for a in 0..nf {
                s.hessian[a * nf + a] -= damping;
            }
            let step_size = s.step.iter().fold(0.0f64, |x, d| x.max(d.abs()));
            if predicted.is_nan()
                || predicted <= 1e-22 + until.relative() * value
                || step_size <= 1e-13
            {
                break;
            }
            self.trial_point(q, 1.0, &mut trial);
            self.evaluate(&trial);
            let trial_value = self.least_miss_value(&trial, eps);
            let ratio = (value - trial_value) / predicted;
            if ratio > 1e-2 {
                q.copy_from_slice(&trial);
                value = trial_value;
                if self.largest_aim_miss() <= INTERNAL_TOLERANCE_FRACTION * self.options.tolerance {
                    // Every hand there: the targets are reachable, and the SQP takes over
                    // from here (the displacement term only picks among unreachable
                    // postures).
                    break;
                }
                effector_jacobians(self.model, self.ws);
                damping *= if ratio > 0.75 { 0.2 } else { 0.5 };
                fresh = true;
            } else {
                damping = (damping * 8.0).max(1e-12);
                fresh = false;
                self.evaluate(q);
            }
            if self.evaluations >= budget {
                break;
            }
        }
        self.scratch.trial = trial;
        self.evaluate(q);
        self.squared_miss().sqrt()
    }

    /// The factor on the displacement's weight: 1 in the model's weight unit, or less for
    /// free DOFs heavier than `TUNED_LARGEST_WEIGHT` units, so that the miss still comes
    /// first (1 for the built-ins). Never more: with the heavy DOFs locked, a larger factor
    /// pulled the reachable hand 70 µm off its target.
    fn displacement_weight_scale(&self) -> f64 {
        let heaviest = self
            .free
            .iter()
            .map(|&i| {
                let dof = &self.model.dofs()[i];
                dof.weight_neg.max(dof.weight_pos)
            })
            .fold(0.0, f64::max);
        let unit = self.model.weight_unit();
        if heaviest > 0.0 {
            (TUNED_LARGEST_WEIGHT / heaviest).min(1.0 / unit)
        } else {
            1.0 / unit
        }
    }

    /// sum |r|^2 + eps f at q (the residual of the last evaluation).
    fn least_miss_value(&self, q: &[f64], eps: f64) -> f64 {
        self.squared_miss() + eps * crate::measure::joint_displacement(self.model, q)
    }
}
