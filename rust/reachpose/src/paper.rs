//! The source paper's experiments as data (PAPER.md, "The experiments").
//! Targets are in centimetres in frame 0, as printed in the paper.

use crate::solve::Problem;

/// One of the paper's target sets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetSet {
    /// The set's number in the paper (1-3).
    pub number: usize,
    /// Right-hand target, centimetres.
    pub right_cm: [f64; 3],
    /// Left-hand target, centimetres.
    pub left_cm: [f64; 3],
}

impl TargetSet {
    /// Right-hand target in metres.
    pub fn right(&self) -> [f64; 3] {
        self.right_cm.map(|v| v / 100.0)
    }
    /// Left-hand target in metres.
    pub fn left(&self) -> [f64; 3] {
        self.left_cm.map(|v| v / 100.0)
    }
    /// The dual-arm problem: both hands at this set's targets (`right` and `left` are the
    /// hands' effector indices).
    pub fn problem(&self, right: usize, left: usize) -> Problem {
        self.problem_with_right_moved(right, left, [0.0; 3])
    }
    /// [`Self::problem`] with the right-hand target moved by `offset` (m); the warm-start
    /// case the benchmarks and tests time is 1 cm forward (+z), `[0.0, 0.0, 0.01]`.
    pub fn problem_with_right_moved(&self, right: usize, left: usize, offset: [f64; 3]) -> Problem {
        let mut target = self.right();
        for (t, o) in target.iter_mut().zip(offset) {
            *t += o;
        }
        Problem::new()
            .with_target(right, target)
            .with_target(left, self.left())
    }
}

/// The paper's three target sets.
pub const TARGET_SETS: [TargetSet; 3] = [
    TargetSet {
        number: 1,
        right_cm: [-41.7, -4.3, 38.7],
        left_cm: [39.1, -4.4, 40.1],
    },
    TargetSet {
        number: 2,
        right_cm: [-65.3, 44.7, -41.0],
        left_cm: [39.4, -5.2, 40.6],
    },
    TargetSet {
        number: 3,
        right_cm: [-41.3, 44.5, 60.9],
        left_cm: [-36.4, 44.4, 63.8],
    },
];

/// The paper's reported solve time of a dual-arm target set (30 DOFs, 2.6 GHz
/// Pentium 4), seconds.
pub const PAPER_DUAL_ARM_SECONDS: f64 = 0.15;
/// The paper's reported solve time of a single-arm target (21 DOFs), seconds.
pub const PAPER_SINGLE_ARM_SECONDS: f64 = 0.10;
