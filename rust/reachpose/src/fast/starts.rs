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
    model.straightening_limit(i).map(|limit| StraightLimit {
        limit,
        bent: if limit == d.lower {
            limit + inward
        } else {
            limit - inward
        },
    })
}

/// See [`straight_limit`].
struct StraightLimit {
    limit: f64,
    bent: f64,
}

impl Context<'_> {
    /// Designed cold start `k` into `q`: neutral, with the free DOFs that straighten their
    /// chain at a limit (the elbows: from a straight arm, a singular posture, the SQP
    /// tends to keep the arm straight, and the optimum often has it so) bent
    /// `DESIGNED_START_INWARD` of their range off it or put on it, chain by chain: bit e
    /// of k set puts those of effector e's chain (the first effector whose support holds
    /// the DOF) on their limit. k = 0 bends them all.
    pub(super) fn designed_start(&self, k: usize, start: &[f64], q: &mut [f64]) {
        q.copy_from_slice(start);
        for &i in self.free {
            q[i] = match straight_limit(self.model, i) {
                Some(straight) if (k >> self.chain_of(i)) & 1 == 0 => straight.bent,
                Some(straight) => straight.limit,
                None => self.model.dofs()[i].neutral,
            };
        }
    }

    /// `from` into `q` with the free DOFs that sit straight on their straightening limit
    /// bent off it (as [`Self::designed_start`] bends them). Returns whether any was.
    pub(super) fn bent_off_straight_limits(&self, from: &[f64], q: &mut [f64]) -> bool {
        q.copy_from_slice(from);
        let mut moved = false;
        for &i in self.free {
            // Still straight on that limit.
            if let Some(straight) = straight_limit(self.model, i)
                && q[i] == straight.limit
            {
                q[i] = straight.bent;
                moved = true;
            }
        }
        moved
    }

    /// The index of the first effector whose support holds DOF `i` (0 if none does).
    fn chain_of(&self, i: usize) -> usize {
        self.model
            .effectors()
            .iter()
            .position(|e| e.support.contains(&i))
            .unwrap_or(0)
    }

    /// Bit e set when effector e's chain has a free DOF that straightens it at a limit:
    /// the designed starts that differ from one another.
    pub(super) fn chains_with_straightening_dofs(&self) -> usize {
        let mut mask = 0;
        for &i in self.free {
            let chain = self.chain_of(i);
            if self.model.straightening_limit(i).is_some() && chain < usize::BITS as usize {
                mask |= 1 << chain;
            }
        }
        mask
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
