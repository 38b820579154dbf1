//! Deterministic sampling of postures and of reachable targets, for tests, benchmarks
//! and population studies: the same seed gives the same postures on every machine.

use crate::kinematics;
use crate::model::Model;
use crate::solve::Problem;

/// A 64-bit linear congruential generator (Knuth's MMIX constants), read from its high
/// bits: tiny, fast and reproducible; not for cryptography.
#[derive(Debug, Clone)]
pub struct Lcg(pub u64);

impl Lcg {
    /// A uniform number in [0, 1).
    pub fn next_unit(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A posture drawn uniformly within every DOF's limits.
    pub fn posture(&mut self, model: &Model) -> Vec<f64> {
        model
            .dofs()
            .iter()
            .map(|d| d.lower + self.next_unit() * (d.upper - d.lower))
            .collect()
    }
}

/// Targets reachable by construction: the positions `effectors` have in posture `q`.
pub fn reachable_problem(model: &Model, q: &[f64], effectors: &[usize]) -> Problem {
    let positions = kinematics::effector_positions(model, q);
    effectors.iter().fold(Problem::new(), |p, &e| {
        p.with_target(e, positions[e].into())
    })
}

/// The frames of a smooth dual-arm motion: both hands moving once around closed loops
/// that start at `right` and `left` (m), the right hand up to 15 cm from its start and
/// the left up to 10 cm (`frames` to the loop; see `Solver::follow`).
pub fn hand_loops(model: &Model, right: [f64; 3], left: [f64; 3], frames: usize) -> Vec<Problem> {
    let right_hand = model.effector_index("right_hand");
    let left_hand = model.effector_index("left_hand");
    (0..frames)
        .map(|k| {
            let t = k as f64 / frames as f64 * std::f64::consts::TAU;
            let mut problem = Problem::new();
            if let Some(effector) = right_hand {
                problem = problem.with_target(
                    effector,
                    [
                        right[0] + 0.15 * t.sin(),
                        right[1] + 0.1 * (2.0 * t).sin(),
                        right[2] + 0.15 * (1.0 - t.cos()),
                    ],
                );
            }
            if let Some(effector) = left_hand {
                problem = problem.with_target(
                    effector,
                    [
                        left[0] - 0.1 * t.sin(),
                        left[1] + 0.1 * (1.0 - t.cos()),
                        left[2] - 0.1 * t.sin(),
                    ],
                );
            }
            problem
        })
        .collect()
}
