//! The postures a solve has been through, for recognising a start that heads where an
//! earlier run went.

use super::{COLD_STARTS, DESIGNED_STARTS, SPREAD_STARTS};
use crate::model::Model;

/// Postures recorded during one solve, in storage kept across solves: the free DOFs
/// only, one posture after the other, widest range first: a search compares contiguous
/// values, and the DOFs most likely to tell two postures apart come first.
#[derive(Debug, Clone, Default)]
pub(super) struct PostureLog {
    postures: Vec<f64>,
    /// The DOFs recorded, in their order in a record, and the free DOFs it was sorted from.
    order: Vec<usize>,
    sorted_from: Vec<usize>,
    /// The posture searched for, gathered in that order.
    probe: Vec<f64>,
    capacity: usize,
    count: usize,
}

impl PostureLog {
    /// Most runs one solve makes: the designed and spread starts, the least-miss restart.
    pub(super) const RUNS: usize = DESIGNED_STARTS + COLD_STARTS + SPREAD_STARTS + 2;

    /// Empties the log for at most `capacity` postures of the DOFs `free`.
    pub(super) fn clear(&mut self, model: &Model, free: &[usize], capacity: usize) {
        // Sorted again only for other free DOFs (the order is a heuristic: any order of
        // the same DOFs gives the same answers).
        if self.sorted_from != free {
            let range = |i: usize| model.dofs()[i].upper - model.dofs()[i].lower;
            self.order.clear();
            self.order.extend_from_slice(free);
            self.order
                .sort_unstable_by(|&a, &b| range(b).total_cmp(&range(a)).then(a.cmp(&b)));
            self.sorted_from.clear();
            self.sorted_from.extend_from_slice(free);
        }
        self.postures.resize(capacity * free.len(), 0.0);
        self.probe.resize(free.len(), 0.0);
        self.capacity = capacity;
        self.count = 0;
    }

    /// How many postures are recorded.
    pub(super) fn len(&self) -> usize {
        self.count
    }

    /// Records `q` (ignored once the log is full).
    pub(super) fn push(&mut self, q: &[f64]) {
        let n = self.order.len();
        if self.count < self.capacity {
            let slot = &mut self.postures[self.count * n..(self.count + 1) * n];
            for (v, &i) in slot.iter_mut().zip(&self.order) {
                *v = q[i];
            }
            self.count += 1;
        }
    }

    /// Whether one of the first `first` recorded postures is within `distance` of `q` on
    /// every DOF recorded.
    pub(super) fn has_near_among(&mut self, first: usize, q: &[f64], distance: f64) -> bool {
        for (v, &i) in self.probe.iter_mut().zip(&self.order) {
            *v = q[i];
        }
        let probe = &self.probe;
        self.postures
            .chunks_exact(self.order.len().max(1))
            .take(self.count.min(first))
            .any(|other| {
                other
                    .iter()
                    .zip(probe)
                    .all(|(a, b)| (a - b).abs() <= distance)
            })
    }

    /// Whether any recorded posture is within `distance` of `q` on every DOF recorded.
    pub(super) fn has_near(&mut self, q: &[f64], distance: f64) -> bool {
        self.has_near_among(self.count, q, distance)
    }
}
