//! The move of a converged answer into the paper's tolerance balls
//! (`Context::settle_into_ball`, one QP step for the default tolerance) and, for a wide
//! tolerance, the rounds of SQP runs aimed at points of the balls
//! (`Context::widen_into_ball`, each hand's aim a [`BallAim`]).

use nalgebra::Vector3;

use super::{BALL_ROUNDS, Context, INTERNAL_TOLERANCE_FRACTION, SETTLE_RADIUS, SqpEnd, qp::QpData};
use crate::kinematics::{effector_jacobians, forward_kinematics};

/// One hand's aim in [`Context::widen_into_ball`]: a point at distance `at` from its
/// target along `direction` (where the hand is), and the next round's.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct BallAim {
    direction: Vector3<f64>,
    at: f64,
    next_direction: Vector3<f64>,
    reach: f64,
    /// The farthest distance the hand was seen pulled outward, and the nearest it was
    /// pulled inward (its optimum lies between).
    outward: f64,
    inward: Option<f64>,
}

impl BallAim {
    /// The aim of a hand `offset` from its target, on a ball of `radius`.
    fn from_offset(offset: Vector3<f64>, radius: f64) -> BallAim {
        let at = offset.norm();
        if at <= 1e-3 * radius {
            // At the target, as far as the ball goes.
            return BallAim::default();
        }
        let direction = offset / at;
        BallAim {
            direction,
            at,
            next_direction: direction,
            reach: at,
            outward: 0.0,
            inward: None,
        }
    }

    /// The next aim, the hand pulled along unit vector `pulled` where it is now.
    fn step(&mut self, pulled: Vector3<f64>, turn: f64, radius: f64) {
        if self.at == 0.0 {
            // At the target: straight along the pull, a little way out.
            self.next_direction = pulled;
            self.reach = self.reach.max(2.0 * SETTLE_RADIUS).min(radius);
            return;
        }
        // Pulled mostly outward or mostly inward: the distance moves (a pull mostly
        // across says the direction is still to turn, not where along it).
        let radial = pulled.dot(&self.direction);
        if radial > 0.5 {
            self.outward = self.outward.max(self.at);
        } else if radial < -0.5 {
            self.inward = Some(self.inward.map_or(self.at, |i| i.min(self.at)));
        }
        let tangential = pulled - radial * self.direction;
        self.next_direction = (self.direction + turn * tangential).normalize();
        self.reach = match self.inward {
            _ if radial.abs() <= 0.5 => self.at,
            Some(inward) => 0.5 * (self.outward + inward.max(self.outward)),
            None => (2.0 * self.at).max(2.0 * SETTLE_RADIUS).min(radius),
        };
    }

    /// The round held: the hand is at the aim.
    fn hold(&mut self) {
        self.direction = self.next_direction;
        self.at = self.reach;
    }

    /// The round was taken back: half the step next time.
    fn shorten(&mut self) {
        self.reach = 0.5 * (self.at + self.reach);
        if self.at > 0.0 {
            self.next_direction = (self.direction + self.next_direction).normalize();
        }
    }
}

impl Context<'_> {
    /// At a converged q (kinematics there, the QP of the last iteration still factorised
    /// with its multipliers in `scratch.next_multipliers`): aims each hand at the point of
    /// its tolerance ball (radius INTERNAL_TOLERANCE_FRACTION * tolerance, as the
    /// reference's) that lowers the objective most to first order — along its multiplier —
    /// by one more QP step with the same matrices. Keeps the step if it still passes the
    /// KKT check and lowers the objective; the goals go back to the targets either way.
    pub(super) fn settle_into_ball(&mut self, q: &mut [f64]) {
        let nf = self.free.len();
        let m = 3 * self.targets.len();
        let radius = INTERNAL_TOLERANCE_FRACTION * self.options.tolerance;
        let objective = crate::measure::joint_displacement(self.model, q);
        {
            let s = &mut *self.scratch;
            for (t, target) in self.targets.iter().enumerate() {
                let mu = Vector3::new(
                    s.next_multipliers[3 * t],
                    s.next_multipliers[3 * t + 1],
                    s.next_multipliers[3 * t + 2],
                );
                let size = mu.norm();
                s.goals[t] = if size > 1e-12 && size.is_finite() {
                    target.position + mu * (radius / size)
                } else {
                    target.position
                };
                let miss = self.ws.effector_position(target.effector) - s.goals[t];
                for axis in 0..3 {
                    s.rhs[3 * t + axis] = -miss[axis];
                }
            }
            let data = QpData {
                n: nf,
                m,
                hessian: &s.hessian,
                gradient: &s.gradient,
                constraints: &s.constraints,
                rhs: &s.rhs,
                lower: &s.lower,
                upper: &s.upper,
                fallback_diagonal: &s.diagonal,
            };
            s.qp.resolve(&data, &mut s.step, &mut s.ball_multipliers);
        }
        let mut trial = std::mem::take(&mut self.scratch.trial);
        self.trial_point(q, 1.0, &mut trial);
        self.aim_at_targets();
        if crate::measure::joint_displacement(self.model, &trial) < objective
            && self.kkt_holds(&trial)
        {
            q.copy_from_slice(&trial);
        }
        self.scratch.trial = trial;
    }

    /// A tolerance ball wider than `SETTLE_RADIUS`: projected steps on the aims of the
    /// hands. At the optimum each hand is where its multiplier pulls it no farther: on
    /// its ball (radius INTERNAL_TOLERANCE_FRACTION * tolerance) along the multiplier, or
    /// inside it with no pull. Rounds of SQP runs aimed at points of the balls, each from
    /// the last answer with the multipliers there, turn each aim's direction halfway
    /// toward its multiplier's (which overshoots on a wide ball) and move its distance
    /// out (twice as far, up to the ball) or, once a hand was pulled inward, by
    /// bisection, until the aims stop moving. A round that does not converge, leaves the
    /// tolerance or does not lower the objective is taken back, and the next one steps
    /// half as far.
    /// (The hand equations x = t, the fast solver's statement, are the paper's squared
    /// distance as eps -> 0; a wide ball is the paper's constraint itself, and its centre
    /// is not its optimum.)
    pub(super) fn widen_into_ball(&mut self, q: &mut [f64]) {
        let radius = INTERNAL_TOLERANCE_FRACTION * self.options.tolerance;
        if radius <= SETTLE_RADIUS {
            return;
        }
        let mut start = std::mem::take(&mut self.scratch.spare);
        let mut objective = crate::measure::joint_displacement(self.model, q);
        // Each hand's aim starts where it is (at its target, or within its ball when the
        // target itself is out of reach).
        forward_kinematics(self.model, self.ws, q);
        let mut aims = std::mem::take(&mut self.scratch.ball_aims);
        for (aim, t) in aims.iter_mut().zip(self.targets) {
            *aim = BallAim::from_offset(self.ws.effector_position(t.effector) - t.position, radius);
        }
        let mut turn = 0.5;
        for _ in 0..BALL_ROUNDS {
            // The multipliers at q over the DOFs off their limits (the KKT check's).
            self.evaluate(q);
            effector_jacobians(self.model, self.ws);
            self.kkt_holds_within(q, self.options.kkt_tolerance, false);
            let mut moved: f64 = 0.0;
            let s = &mut *self.scratch;
            for ((t, target), aim) in self.targets.iter().enumerate().zip(&mut aims) {
                let mu = Vector3::new(
                    s.multipliers_kkt[3 * t],
                    s.multipliers_kkt[3 * t + 1],
                    s.multipliers_kkt[3 * t + 2],
                );
                let size = mu.norm();
                let before = target.position + aim.direction * aim.at;
                if size > 1e-12 && size.is_finite() {
                    aim.step(mu / size, turn, radius);
                }
                s.goals[t] = target.position + aim.next_direction * aim.reach;
                moved = moved.max((s.goals[t] - before).norm());
            }
            if moved <= 1e-3 * radius {
                break;
            }
            start.copy_from_slice(q);
            self.settle = false;
            let converged = matches!(self.sqp_run(q), SqpEnd::Converged);
            self.settle = true;
            let lower = crate::measure::joint_displacement(self.model, q);
            forward_kinematics(self.model, self.ws, q);
            let within = self.largest_target_miss() <= self.options.tolerance;
            if converged && lower < objective && within {
                objective = lower;
                aims.iter_mut().for_each(BallAim::hold);
            } else {
                q.copy_from_slice(&start);
                if turn < 0.05 {
                    break;
                }
                aims.iter_mut().for_each(BallAim::shorten);
                turn *= 0.5;
            }
        }
        self.aim_at_targets();
        self.scratch.spare = start;
        self.scratch.ball_aims = aims;
    }
}
