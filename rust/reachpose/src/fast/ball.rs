//! The move of a converged answer into the paper's tolerance balls
//! (`Context::settle_into_ball`, one QP step for the default tolerance) and, for a wide
//! tolerance, the rounds of SQP runs aimed at points of the balls
//! (`Context::widen_into_ball`, each hand's aim a [`BallAim`], and the descent after them,
//! `Context::descend_in_ball`).

use nalgebra::Vector3;

use super::qp;
use super::{
    BALL_DESCENT_ROUNDS, BALL_REFUSALS, BALL_ROUNDS, Context, INTERNAL_TOLERANCE_FRACTION,
    SETTLE_RADIUS, SETTLE_SLACK, SqpEnd, hand_vector, objective_curvature,
};
use crate::kinematics::{effector_jacobians, forward_kinematics};

/// One hand's aim in [`Context::widen_into_ball`]: a point at distance `at` from its
/// target along `direction` (where the hand is), and the next round's; then its state in
/// the descent after those rounds (`hand`, `moving`, `across`).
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
    /// Where the hand is held in `Context::descend_in_ball`, and where the pulls move it.
    hand: Vector3<f64>,
    moving: Vector3<f64>,
    /// The ball's outward normal at the hand when it is on its ball, pulled outward.
    across: Option<Vector3<f64>>,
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
            hand: Vector3::zeros(),
            moving: Vector3::zeros(),
            across: None,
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

    /// `v` without its component along the radius, when the hand moves along its ball.
    fn across_radius(&self, v: Vector3<f64>) -> Vector3<f64> {
        match self.across {
            Some(normal) => v - normal * v.dot(&normal),
            None => v,
        }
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
    /// by one more QP step with the same matrices, and a second-order correction when
    /// that leaves a hand off its aim. Keeps the step if it still passes the KKT check and
    /// lowers the objective; the goals go back to the targets either way.
    pub(super) fn settle_into_ball(&mut self, q: &mut [f64]) {
        let nf = self.free.len();
        let m = 3 * self.targets.len();
        let radius = INTERNAL_TOLERANCE_FRACTION * self.options.tolerance;
        let objective = crate::measure::joint_displacement(self.model, q);
        {
            let s = &mut *self.scratch;
            for (t, target) in self.targets.iter().enumerate() {
                let mu = hand_vector(&s.next_multipliers, t);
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
            let (data, out) = s.qp_parts(nf, m);
            out.qp.resolve(&data, out.step, out.ball_multipliers);
        }
        let mut trial = std::mem::take(&mut self.scratch.trial);
        self.trial_point(q, 1.0, &mut trial);
        // The step also goes on along flat directions of the objective (milliradians),
        // and its second order then took hands up to twice as far as the aim (10 um for
        // a 5 um aim): a second-order correction puts them back on it.
        self.evaluate_trial(&trial);
        let off_aim = self
            .scratch
            .trial_residual
            .iter()
            .fold(0.0f64, |a, r| a.max(r.abs()));
        if off_aim > SETTLE_SLACK * radius {
            self.second_order_correction(&mut trial);
        }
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
    /// half as far. On a ball of decimetres these rounds can stop well short (the
    /// direction turns far, and distance and direction are bisected apart), so a
    /// projected descent on the aims goes on from where they end (`descend_in_ball`;
    /// alone, it missed the reference's answer for a target beyond reach within its
    /// ball).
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
                let mu = hand_vector(&s.multipliers_kkt, t);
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
            if let Some(lower) = self.round_holds(q, &mut start, objective) {
                objective = lower;
                aims.iter_mut().for_each(BallAim::hold);
            } else {
                if turn < 0.05 {
                    break;
                }
                aims.iter_mut().for_each(BallAim::shorten);
                turn *= 0.5;
            }
        }
        self.scratch.ball_aims = aims;
        self.descend_in_ball(q, &mut start, objective, radius);
        self.aim_at_targets();
        self.scratch.spare = start;
    }

    /// One round of the rounds above and of the descent: the SQP from q aimed at
    /// `scratch.goals` (q saved in `start`). Returns the new objective if the round holds
    /// (it converged, lowered `objective` and keeps every hand within the tolerance);
    /// otherwise q is back at `start`.
    fn round_holds(&mut self, q: &mut [f64], start: &mut [f64], objective: f64) -> Option<f64> {
        start.copy_from_slice(q);
        self.settle = false;
        let converged = matches!(self.sqp_run(q), SqpEnd::Converged);
        self.settle = true;
        let lower = crate::measure::joint_displacement(self.model, q);
        forward_kinematics(self.model, self.ws, q);
        let within = self.largest_target_miss() <= self.options.tolerance;
        if converged && lower < objective && within {
            Some(lower)
        } else {
            q.copy_from_slice(start);
            None
        }
    }

    /// Projected gradient steps on the aims, from where the rounds above left them (on a
    /// wide ball those can stop far from the optimum: each aim's direction and distance
    /// are bisected apart). The objective's least value with the hands held at given
    /// points is a smooth function of the points, its gradient minus the hands' pulls.
    /// Each round moves every aim where a steepest-descent step of the posture under those
    /// pulls would move its hand, J D^-1 J' pull (D the objective's diagonal Hessian, the
    /// DOFs on a limit held; in the joints' metric, since a plain gradient step zig-zags
    /// between stiff and soft directions of the arm), times `stride`, back onto its ball,
    /// and runs the SQP there. A hand on its ball and pulled outward moves along the
    /// ball: its pull and its move are taken across the radius. A round that holds
    /// doubles the stride, one taken back quarters it.
    fn descend_in_ball(
        &mut self,
        q: &mut [f64],
        start: &mut [f64],
        mut objective: f64,
        radius: f64,
    ) {
        let nf = self.free.len();
        forward_kinematics(self.model, self.ws, q);
        let mut aims = std::mem::take(&mut self.scratch.ball_aims);
        for (aim, t) in aims.iter_mut().zip(self.targets) {
            aim.hand = *self.ws.effector_position(t.effector);
        }
        let mut stride = 0.0;
        let mut refused = 0;
        for _ in 0..BALL_DESCENT_ROUNDS {
            self.evaluate(q);
            effector_jacobians(self.model, self.ws);
            // The pulls, the Jacobian rows (`kkt_rows`) and those over the DOFs off their
            // limits (`scaled_rows`).
            if !self.kkt_holds_within(q, self.options.kkt_tolerance, false) {
                break;
            }
            let s = &mut *self.scratch;
            // A hand on its ball and pulled outward moves along the ball only: its pull and
            // its move are taken across the radius (then the move is a descent direction
            // on the ball, T P T pull with T those projections).
            for ((t, target), aim) in self.targets.iter().enumerate().zip(aims.iter_mut()) {
                let pull = hand_vector(&s.multipliers_kkt, t);
                let offset = aim.hand - target.position;
                let distance = offset.norm();
                aim.across = None;
                if distance >= (1.0 - 1e-6) * radius {
                    let normal = offset / distance;
                    if pull.dot(&normal) > 0.0 {
                        aim.across = Some(normal);
                    }
                }
                aim.moving = aim.across_radius(pull);
            }
            // The posture's step D^-1 J_F' pull, into `correction`.
            for (a, &i) in self.free.iter().enumerate() {
                let mut value = 0.0;
                for (t, aim) in aims.iter().enumerate() {
                    for axis in 0..3 {
                        value += s.scaled_rows[(3 * t + axis) * nf + a] * aim.moving[axis];
                    }
                }
                s.correction[a] = value / objective_curvature(&self.model.dofs()[i], q[i]);
            }
            let mut largest: f64 = 0.0;
            for (t, aim) in aims.iter_mut().enumerate() {
                let mut moving = Vector3::zeros();
                for axis in 0..3 {
                    let row = &s.scaled_rows[(3 * t + axis) * nf..(3 * t + axis + 1) * nf];
                    moving[axis] = qp::dot(row, &s.correction[..nf]);
                }
                aim.moving = aim.across_radius(moving);
                largest = largest.max(aim.moving.norm());
            }
            if !(largest > 1e-12 && largest.is_finite()) {
                break;
            }
            if stride == 0.0 {
                stride = 2.0 * SETTLE_RADIUS / largest;
            }
            let mut moved: f64 = 0.0;
            for ((t, target), aim) in self.targets.iter().enumerate().zip(&aims) {
                let offset = aim.hand + stride * aim.moving - target.position;
                let distance = offset.norm();
                s.goals[t] = if distance > radius {
                    target.position + offset * (radius / distance)
                } else {
                    target.position + offset
                };
                moved = moved.max((s.goals[t] - aim.hand).norm());
            }
            if moved <= 1e-4 * radius {
                break;
            }
            if let Some(lower) = self.round_holds(q, start, objective) {
                objective = lower;
                for (aim, goal) in aims.iter_mut().zip(&self.scratch.goals) {
                    aim.hand = *goal;
                }
                stride *= 2.0;
                refused = 0;
            } else {
                refused += 1;
                if refused > BALL_REFUSALS {
                    break;
                }
                stride *= 0.25;
            }
        }
        self.scratch.ball_aims = aims;
    }
}
