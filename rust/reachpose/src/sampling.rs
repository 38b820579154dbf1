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
///
/// # Panics
///
/// If `q` is not a posture of `model` or an index in `effectors` is out of range.
pub fn reachable_problem(model: &Model, q: &[f64], effectors: &[usize]) -> Problem {
    let positions = kinematics::effector_positions(model, q);
    effectors.iter().fold(Problem::new(), |p, &e| {
        p.with_target(e, positions[e].into())
    })
}

/// Targets drawn uniformly in a box in front of each shoulder (m, frame 0: x -0.7..0.2
/// for the right hand, -0.2..0.7 for the left, y -0.3..0.7, z 0..0.7), `right` and `left`
/// the hands' effector indices: not all of them reachable, unlike
/// [`reachable_problem`]'s.
pub fn shoulder_box_problem(rng: &mut Lcg, right: usize, left: usize) -> Problem {
    let mut point = |x0: f64| {
        let x = x0 + 0.9 * rng.next_unit();
        let y = -0.3 + rng.next_unit();
        let z = 0.7 * rng.next_unit();
        [x, y, z]
    };
    let (r, l) = (point(-0.7), point(-0.2));
    Problem::new().with_target(right, r).with_target(left, l)
}

/// The frames of a smooth dual-arm motion: both hands moving once around closed loops
/// from where they start, `right` and `left` as (effector index, start in m), the right
/// hand up to 30 cm from its start and the left up to 20 cm, `frames` to the loop (see
/// `Solver::follow`).
pub fn hand_loops(
    right: (usize, [f64; 3]),
    left: (usize, [f64; 3]),
    frames: usize,
) -> Vec<Problem> {
    let ((right_hand, r), (left_hand, l)) = (right, left);
    (0..frames)
        .map(|k| {
            let t = k as f64 / frames as f64 * std::f64::consts::TAU;
            Problem::new()
                .with_target(
                    right_hand,
                    [
                        r[0] + 0.15 * t.sin(),
                        r[1] + 0.1 * (2.0 * t).sin(),
                        r[2] + 0.15 * (1.0 - t.cos()),
                    ],
                )
                .with_target(
                    left_hand,
                    [
                        l[0] - 0.1 * t.sin(),
                        l[1] + 0.1 * (1.0 - t.cos()),
                        l[2] - 0.1 * t.sin(),
                    ],
                )
        })
        .collect()
}
