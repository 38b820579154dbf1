//! The starting postures of the SQP runs: the designed ones (neutral with the elbows
//! straight or bent) and the fixed spread ones.

use super::{COLD_SPREAD, COLD_STARTS, Context, DESIGNED_START_INWARD};
use crate::model::Model;

/// The limit at which a DOF straightens its chain (an elbow, see
/// [`Model::straightening_limit`]) and the value `DESIGNED_START_INWARD` of its range
/// into it from there, if it has one.
fn straight_limit(model: &Model, i: usize) -> Option<StraightLimit> {
    let d = &model.dofs()[i];
    let inward = DESIGNED_START_INWARD * (d.upper - d.lower);
    model.straightening(i).map(|straightening| {
        let limit = straightening.limit;
        StraightLimit {
            limit,
            bent: if limit == d.lower {
                limit + inward
            } else {
                limit - inward
            },
            effectors: straightening.effectors,
        }
    })
}

/// See [`straight_limit`].
struct StraightLimit {
    limit: f64,
    bent: f64,
    /// Bit e set when the DOF straightens effector e's chain.
    effectors: u64,
}

impl Context<'_> {
    /// Designed cold start `k` into `q`: neutral, with the free DOFs that straighten the
    /// chain of an effector with a target at a limit (the elbows: from a straight arm, a
    /// singular posture, the SQP tends to keep the arm straight, and the optimum often
    /// has it so) bent `DESIGNED_START_INWARD` of their range off it or put on it, chain
    /// by chain. A DOF's chain is that of the first effector with a target it
    /// straightens; the chains are numbered in the model's order (see
    /// [`Self::varied_chains`]), and bit c of k set puts chain c's DOFs on their limit:
    /// k = 0 bends them all. Effectors without a target change nothing.
    pub(super) fn designed_start(&self, k: usize, start: &[f64], q: &mut [f64]) {
        q.copy_from_slice(start);
        let chains = self.straightened_targeted_effectors();
        for &i in self.free {
            q[i] = match self.targeted_straight_limit(i) {
                Some((straight, e)) => {
                    let chain = (chains & ((1u64 << e) - 1)).count_ones();
                    if (k >> chain) & 1 == 0 {
                        straight.bent
                    } else {
                        straight.limit
                    }
                }
                None => self.model.dofs()[i].neutral,
            };
        }
    }

    /// `from` into `q` with the free DOFs that sit straight on a limit where they
    /// straighten a targeted chain bent off it (as [`Self::designed_start`] bends them).
    /// Returns whether any was.
    pub(super) fn bent_off_straight_limits(&self, from: &[f64], q: &mut [f64]) -> bool {
        q.copy_from_slice(from);
        let mut moved = false;
        for &i in self.free {
            // Still straight on that limit.
            if let Some((straight, _)) = self.targeted_straight_limit(i)
                && q[i] == straight.limit
            {
                q[i] = straight.bent;
                moved = true;
            }
        }
        moved
    }

    /// DOF `i`'s straightening limit, if it straightens the chain of an effector with a
    /// target, and the first such effector.
    fn targeted_straight_limit(&self, i: usize) -> Option<(StraightLimit, usize)> {
        let straight = straight_limit(self.model, i)?;
        let e = self
            .targets
            .iter()
            .map(|t| t.effector)
            .filter(|&e| e < u64::BITS as usize && straight.effectors >> e & 1 == 1)
            .min()?;
        Some((straight, e))
    }

    /// Bit e set when effector e has a target and is the first such effector a free DOF
    /// straightens: the chains the designed starts vary.
    fn straightened_targeted_effectors(&self) -> u64 {
        self.free
            .iter()
            .filter_map(|&i| self.targeted_straight_limit(i))
            .fold(0, |mask, (_, e)| mask | 1 << e)
    }

    /// The designed starts that differ from one another: bit c set for each chain number
    /// c that [`Self::designed_start`] varies.
    pub(super) fn varied_chains(&self) -> usize {
        let count = self.straightened_targeted_effectors().count_ones();
        (1usize << count.min(usize::BITS - 1)) - 1
    }

    /// Start posture `k` into `q`: 0 is neutral, k >= 1 fixed pseudo-random postures
    /// (the same every time, so solves stay deterministic); locked DOFs as in `start`.
    pub(super) fn start_posture(&self, k: usize, start: &[f64], q: &mut [f64]) {
        q.copy_from_slice(start);
        let mut seed = 0x5EED_u64 ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        for &i in self.free {
            let d = &self.model.dofs()[i];
            if k == 0 {
                q[i] = d.neutral;
                continue;
            }
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (seed >> 11) as f64 / (1u64 << 53) as f64;
            let spread = if k <= COLD_STARTS { COLD_SPREAD } else { 1.0 };
            let value = d.lower + u * (d.upper - d.lower);
            q[i] = (d.neutral + spread * (value - d.neutral)).clamp(d.lower, d.upper);
        }
    }
}
