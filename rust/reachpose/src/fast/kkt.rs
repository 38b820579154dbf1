//! The final KKT check of a reached posture, on the solve's scratch.

use super::{Context, RowsOf, qp};
use crate::kinematics::{effector_jacobians, forward_kinematics};
use crate::measure::joint_displacement_with_gradient;
use crate::solve::{AT_LIMIT, Problem, kkt_residuals};

impl Context<'_> {
    /// The final KKT check of a reached posture (INTERFACES.md section 2): the same
    /// test as `solve::kkt_residuals` (the oracle in tests/fast.rs), without allocating.
    /// Least-squares hand multipliers over the DOFs off their limits by the normal
    /// equations; when those are singular, `kkt_residuals` itself (its SVD) decides.
    /// Leaves kinematics and Jacobians at q.
    pub(super) fn kkt_holds(&mut self, q: &[f64]) -> bool {
        forward_kinematics(self.model, self.ws, q);
        effector_jacobians(self.model, self.ws);
        self.kkt_holds_within(q, self.options.kkt_tolerance, true)
    }

    /// [`Self::kkt_holds`] at relative tolerance `tolerance`, with the kinematics and
    /// Jacobians already at q; when the normal equations are singular, the oracle decides
    /// if `oracle`, else the answer is no. (Its own copy of the Jacobian rows: the QP's
    /// may be the last iterate's, which a move into the tolerance ball still uses.)
    /// Leaves the hands' multipliers at q in `multipliers_kkt`, zero where they are not
    /// known (a hand out of tolerance, singular normal equations).
    pub(super) fn kkt_holds_within(&mut self, q: &[f64], tolerance: f64, oracle: bool) -> bool {
        self.scratch.multipliers_kkt.fill(0.0);
        if self.largest_target_miss() > self.options.tolerance {
            return false;
        }
        let nf = self.free.len();
        let m = 3 * self.targets.len();
        let s = &mut *self.scratch;
        joint_displacement_with_gradient(self.model, q, &mut s.kkt_gradient);
        let reference = s
            .kkt_gradient
            .iter()
            .fold(self.model.weight_unit(), |a, g| a.max(g.abs()));
        // Limit state of each free DOF: 0 off its limits, -1 at the lower, 1 at the upper.
        let mut off_count = 0;
        for (a, &i) in self.free.iter().enumerate() {
            let d = &self.model.dofs()[i];
            s.kkt_side[a] = if q[i] - d.lower <= AT_LIMIT {
                -1
            } else if d.upper - q[i] <= AT_LIMIT {
                1
            } else {
                off_count += 1;
                0
            };
            s.kkt_free_gradient[a] = s.kkt_gradient[i];
        }
        // The Jacobian rows, and those rows over the DOFs off their limits only.
        self.copy_jacobian_rows_into(RowsOf::KktCheck);
        let s = &mut *self.scratch;
        for (masked, (value, a)) in s.scaled_rows[..m * nf]
            .iter_mut()
            .zip(s.kkt_rows.iter().zip((0..nf).cycle()))
        {
            *masked = if s.kkt_side[a] == 0 { *value } else { 0.0 };
        }
        // Fewer DOFs off their limits than hand rows (none at all included) leave the
        // multipliers to the limits: the oracle's bounded fit decides.
        if m > 0 {
            let mut largest: f64 = 0.0;
            for r in 0..m {
                let masked = &s.scaled_rows[r * nf..(r + 1) * nf];
                for p in 0..=r {
                    s.small[r * m + p] = qp::dot(masked, &s.kkt_rows[p * nf..(p + 1) * nf]);
                }
                largest = largest.max(s.small[r * m + r]);
                s.multipliers_kkt[r] = -qp::dot(masked, &s.kkt_free_gradient);
            }
            if off_count < m
                || !qp::cholesky_in_place(&mut s.small[..m * m], m, &mut s.small_reciprocal)
                || (0..m).any(|r| s.small[r * m + r].powi(2) < 1e-14 * largest)
            {
                s.multipliers_kkt.fill(0.0);
                return oracle && self.kkt_holds_by_oracle(q, tolerance);
            }
            qp::cholesky_solve(
                &s.small[..m * m],
                m,
                &s.small_reciprocal,
                &mut s.multipliers_kkt[..m],
            );
        }
        let mut stationarity: f64 = 0.0;
        let mut min_multiplier: f64 = 0.0;
        for a in 0..nf {
            let mut value = s.kkt_free_gradient[a];
            for r in 0..m {
                value += s.multipliers_kkt[r] * s.kkt_rows[r * nf + a];
            }
            match s.kkt_side[a] {
                0 => stationarity = stationarity.max(value.abs()),
                -1 => min_multiplier = min_multiplier.min(value),
                _ => min_multiplier = min_multiplier.min(-value),
            }
        }
        stationarity / reference <= tolerance && min_multiplier / reference >= -tolerance
    }

    /// `solve::kkt_residuals` (allocates) at relative tolerance `tolerance`: for the rare
    /// rank-deficient case.
    fn kkt_holds_by_oracle(&mut self, q: &[f64], tolerance: f64) -> bool {
        let problem = Problem::over_free(self.model, self.targets, self.free);
        let report = kkt_residuals(self.model, self.ws, &problem, q);
        report.holds(tolerance, self.options.tolerance)
    }
}
