//! The dense QP of one SQP iteration:
//!
//! ```text
//! minimise  1/2 d' H d + g' d   subject to   A d = b,   lower <= d <= upper
//! ```
//!
//! with n variables (the free DOFs, about 30) and m equality rows (three per hand, about
//! 6). The bounds are handled by a primal active set warm-started from the working set
//! the caller leaves in `Qp::working` (the SQP puts there the limits its point is on).
//!
//! Schur-complement method: K = H + sigma A'A (+ a shift if needed) is factorised once
//! per solve, K = L L'. A working set adds rows e_i' d = bound_i to the equality rows
//! C = [A; E_W]; with Y = L^-1 C' every working set's equality-constrained QP is solved
//! through the small matrix S = Y'Y (m + |W| square). A working-set change adds or
//! removes one column of Y and one row and column of S: O(n^2) work, never another
//! n x n factorisation.
//!
//! The working set is first corrected by a few primal-dual active-set rounds, each
//! changing every bound that is wrong at once; the primal method (one bound per solve,
//! monotone, finite) finishes what they leave.
//!
//! All scratch is sized once; matrices are flat row-major slices. nalgebra's
//! factorisations own (and resize) their storage and S changes size with the working
//! set, so the small factorisations here are written out in place.

/// Where a variable sits in the working set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Bound {
    Free,
    Lower,
    Upper,
}

/// How a QP solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum QpStatus {
    /// The working set's multipliers have the right signs: the QP's solution.
    Optimal,
    /// Working-set changes ran out, or S could not be factorised (data that is not
    /// finite): the step is bound-feasible but not optimal.
    IterationLimit,
}

/// The problem data of one QP (all slices of the sizes given).
pub(crate) struct QpData<'a> {
    pub n: usize,
    pub m: usize,
    /// n x n, symmetric, row-major.
    pub hessian: &'a [f64],
    pub gradient: &'a [f64],
    /// m x n, row-major.
    pub constraints: &'a [f64],
    pub rhs: &'a [f64],
    pub lower: &'a [f64],
    pub upper: &'a [f64],
    /// A positive diagonal that replaces H when H is too indefinite (the objective's own
    /// Hessian): the step is then a first-order one.
    pub fallback_diagonal: &'a [f64],
}

/// Scratch and the warm-started working set.
#[derive(Debug, Clone, Default)]
pub(crate) struct Qp {
    /// Per variable; kept between solves as the next solve's starting working set.
    pub working: Vec<Bound>,
    /// Capacity: variables and equality rows.
    n: usize,
    m: usize,
    /// L with L L' = H + sigma A'A + shift I, n x n row-major (lower triangle), and the
    /// reciprocals of its diagonal (the substitutions multiply by them).
    factor: Vec<f64>,
    factor_reciprocal: Vec<f64>,
    /// A'A (lower triangle), n x n.
    augmentation: Vec<f64>,
    sigma: f64,
    shift: f64,
    /// Whether K was built from the fallback diagonal instead of H.
    fallback_used: bool,
    /// Regularisation of the equality rows' block of S (see `solve`).
    delta: f64,
    /// The variables of the working set, in the order of their rows of C (after A's).
    fixed: Vec<usize>,
    /// Columns of Y = L^-1 C', n each: column c at [c n, (c + 1) n).
    lever: Vec<f64>,
    /// S = Y'Y (+ delta on A's block), (m + n) square with stride m + n.
    schur: Vec<f64>,
    /// Cholesky factor of S, stride m + n, and its diagonal's reciprocals; the first
    /// `factored` rows are valid.
    schur_factor: Vec<f64>,
    schur_reciprocal: Vec<f64>,
    factored: usize,
    /// z = L^-1 (g - sigma A'b).
    z: Vec<f64>,
    /// Multipliers of C's rows.
    mu: Vec<f64>,
    work: Vec<f64>,
    candidate: Vec<f64>,
    current: Vec<f64>,
    /// Extra curvature of the variables pinned at a zero bound (see `factorise`).
    pin: Vec<f64>,
    /// The working-set rows a primal-dual round frees (see `primal_dual_rounds`).
    removals: Vec<usize>,
}

/// The largest shift of the fallback diagonal (relative to its largest entry) that
/// `Qp::factorise` tries before it gives K up as not finite.
const MAX_SHIFT: f64 = 1e12;

/// Relative regularisation of the equality rows in S: the QP's hand equations become a
/// stiff quadratic penalty (A d - b = delta lambda), so the QP stays solvable when they
/// cannot be met within the bounds (rank-deficient A_F, or a target out of reach);
/// otherwise the relative change in d is of order delta.
const SCHUR_REGULARISATION: f64 = 1e-10;

/// Primal-dual active-set rounds before the primal method takes over.
const PRIMAL_DUAL_ROUNDS: usize = 4;

impl Qp {
    /// Sizes the scratch for n variables and m rows (allocates only when they change).
    pub fn resize(&mut self, n: usize, m: usize) {
        if self.working.len() != n {
            self.working.clear();
            self.working.resize(n, Bound::Free);
        }
        if self.n == n && self.m == m {
            return;
        }
        self.n = n;
        self.m = m;
        let k = m + n;
        self.factor.resize(n * n, 0.0);
        self.factor_reciprocal.resize(n, 0.0);
        self.augmentation.resize(n * n, 0.0);
        // `reserve` counts from the current length: empty first, so that a resize never
        // allocates again for a size it has held.
        self.fixed.clear();
        self.fixed.reserve(n);
        self.lever.resize(k * n, 0.0);
        self.schur.resize(k * k, 0.0);
        self.schur_factor.resize(k * k, 0.0);
        self.schur_reciprocal.resize(k, 0.0);
        self.z.resize(n, 0.0);
        self.mu.resize(k, 0.0);
        self.work.resize(k.max(n), 0.0);
        self.candidate.resize(n, 0.0);
        self.current.resize(n, 0.0);
        self.pin.resize(n, 0.0);
        self.removals.clear();
        self.removals.reserve(n);
    }

    /// Whether the last solve replaced H by the fallback diagonal (H + sigma A'A was not
    /// positive definite).
    pub fn used_fallback(&self) -> bool {
        self.fallback_used
    }

    /// Forgets the working set (a cold start).
    pub fn reset_working_set(&mut self) {
        self.working.iter_mut().for_each(|b| *b = Bound::Free);
    }

    /// Solves the QP, writing the step into `step` (n) and the equality multipliers into
    /// `multipliers` (m), with the convention `H d + g + A' multipliers - nu_lower +
    /// nu_upper = 0`. Bounds must satisfy lower <= 0 <= upper (d = 0 is bound-feasible).
    pub fn solve(&mut self, data: &QpData, step: &mut [f64], multipliers: &mut [f64]) -> QpStatus {
        let (n, m) = (data.n, data.m);
        self.resize(n, m);
        self.factorise(data);
        self.prepare_rows(data);
        self.active_set(data, step, multipliers)
    }

    /// As [`Self::solve`] for the same H and A as the last solve but new g, b and bounds
    /// (the factorisations are reused; the active set starts from `Qp::working`).
    pub fn resolve(
        &mut self,
        data: &QpData,
        step: &mut [f64],
        multipliers: &mut [f64],
    ) -> QpStatus {
        self.active_set(data, step, multipliers)
    }

    /// Y's columns for A's rows and S's A block, after [`Self::factorise`].
    fn prepare_rows(&mut self, data: &QpData) {
        let (n, m) = (data.n, data.m);
        // Y's columns for A's rows, and S's A block.
        self.lever[..m * n].copy_from_slice(&data.constraints[..m * n]);
        forward_substitute_columns(
            &self.factor,
            n,
            &self.factor_reciprocal,
            &mut self.lever[..m * n],
        );
        let stride = m + n;
        let mut largest: f64 = 0.0;
        for r in 0..m {
            for s in 0..=r {
                let value = dot(
                    &self.lever[r * n..(r + 1) * n],
                    &self.lever[s * n..(s + 1) * n],
                );
                self.schur[r * stride + s] = value;
                self.schur[s * stride + r] = value;
            }
            largest = largest.max(self.schur[r * stride + r]);
        }
        self.delta = SCHUR_REGULARISATION * largest + f64::MIN_POSITIVE;
        for r in 0..m {
            self.schur[r * stride + r] += self.delta;
        }
        self.factored = 0;
    }

    /// The primal active-set iterations from the stored working set.
    fn active_set(&mut self, data: &QpData, step: &mut [f64], multipliers: &mut [f64]) -> QpStatus {
        let (n, m) = (data.n, data.m);
        // z = L^-1 (g - sigma A'b): the sigma A'A term of K comes with this linear term,
        // so K's QP has H's solution and multipliers on {A d = b}.
        for i in 0..n {
            let mut value = data.gradient[i];
            for r in 0..m {
                value -= self.sigma * data.constraints[r * n + i] * data.rhs[r];
            }
            self.z[i] = value;
        }
        forward_substitute(&self.factor, n, &self.factor_reciprocal, &mut self.z, 0);
        // The warm working set's rows; d starts at 0 with those variables on their bounds
        // (a bound-feasible point, and every step below keeps bound feasibility).
        self.fixed.clear();
        self.factored = self.factored.min(m);
        for i in 0..n {
            self.current[i] = match self.working[i] {
                Bound::Free => 0.0,
                Bound::Lower => data.lower[i],
                Bound::Upper => data.upper[i],
            };
            if self.working[i] != Bound::Free {
                self.add_fixed(i, m);
            }
        }

        let scale = data.gradient.iter().fold(1.0f64, |s, g| s.max(g.abs()));
        let multiplier_tolerance = 1e-12 * scale;
        if self.primal_dual_rounds(data, multiplier_tolerance) {
            step[..n].copy_from_slice(&self.current[..n]);
            multipliers[..m].copy_from_slice(&self.mu[..m]);
            return QpStatus::Optimal;
        }
        let max_changes = 4 * n + 10;
        let mut changes = 0;
        let mut status = QpStatus::IterationLimit;
        while changes <= max_changes {
            if !self.solve_working_set(data) {
                break;
            }
            // Walk from the current point toward the candidate until a bound blocks.
            let mut alpha = 1.0;
            let mut blocking = None;
            for i in 0..n {
                if self.working[i] != Bound::Free {
                    continue;
                }
                let p = self.candidate[i] - self.current[i];
                if self.candidate[i] < data.lower[i] && p < 0.0 {
                    let a = (data.lower[i] - self.current[i]) / p;
                    if a < alpha {
                        alpha = a;
                        blocking = Some((i, Bound::Lower));
                    }
                } else if self.candidate[i] > data.upper[i] && p > 0.0 {
                    let a = (data.upper[i] - self.current[i]) / p;
                    if a < alpha {
                        alpha = a;
                        blocking = Some((i, Bound::Upper));
                    }
                }
            }
            let alpha = alpha.max(0.0);
            for i in 0..n {
                if self.working[i] == Bound::Free {
                    self.current[i] += alpha * (self.candidate[i] - self.current[i]);
                }
            }
            if let Some((i, side)) = blocking {
                self.working[i] = side;
                self.current[i] = if side == Bound::Lower {
                    data.lower[i]
                } else {
                    data.upper[i]
                };
                self.add_fixed(i, m);
                changes += 1;
                continue;
            }
            // At the working set's minimiser: the bound multipliers must be >= 0. With
            // K d + g~ + A' lambda + E' nu = 0, a variable on its lower bound has
            // multiplier -nu_i, one on its upper bound nu_i.
            let mut worst: Option<(usize, f64)> = None;
            for (k, &i) in self.fixed.iter().enumerate() {
                let nu = self.mu[m + k];
                let multiplier = if self.working[i] == Bound::Lower {
                    -nu
                } else {
                    nu
                };
                if multiplier < -multiplier_tolerance && worst.is_none_or(|(_, w)| multiplier < w) {
                    worst = Some((k, multiplier));
                }
            }
            if let Some((k, _)) = worst {
                let i = self.fixed[k];
                self.working[i] = Bound::Free;
                self.remove_fixed(k, m);
                changes += 1;
                continue;
            }
            status = QpStatus::Optimal;
            break;
        }
        step[..n].copy_from_slice(&self.current[..n]);
        multipliers[..m].copy_from_slice(&self.mu[..m]);
        status
    }

    /// Primal-dual active-set rounds (Hintermueller, Ito and Kunisch 2002) from the
    /// working set: solve with it, then put every free variable past a bound on that
    /// bound and free every variable whose bound multiplier has the wrong sign, all at
    /// once. When a round changes nothing the candidate is the QP's solution (returns
    /// true, the step in `current`). The primal method changes one bound per solve; far
    /// from the answer a QP meets ten or more, and these rounds take most of them in two
    /// or three solves. They may cycle when H is far from diagonal: after
    /// `PRIMAL_DUAL_ROUNDS` the primal method goes on from the last working set, at the
    /// candidate moved into the bounds (returns false).
    fn primal_dual_rounds(&mut self, data: &QpData, multiplier_tolerance: f64) -> bool {
        let (n, m) = (data.n, data.m);
        for _ in 0..PRIMAL_DUAL_ROUNDS {
            if !self.solve_working_set(data) {
                return false;
            }
            self.removals.clear();
            for (k, &i) in self.fixed.iter().enumerate() {
                let nu = self.mu[m + k];
                let multiplier = if self.working[i] == Bound::Lower {
                    -nu
                } else {
                    nu
                };
                if multiplier < -multiplier_tolerance {
                    self.removals.push(k);
                }
            }
            let mut added = false;
            for i in 0..n {
                if self.working[i] != Bound::Free {
                    continue;
                }
                let side = if self.candidate[i] < data.lower[i] {
                    Bound::Lower
                } else if self.candidate[i] > data.upper[i] {
                    Bound::Upper
                } else {
                    continue;
                };
                self.working[i] = side;
                self.add_fixed(i, m);
                added = true;
            }
            if !added && self.removals.is_empty() {
                self.current[..n].copy_from_slice(&self.candidate[..n]);
                return true;
            }
            // Highest index first: `remove_fixed` moves the last row into the freed
            // place, which is then never one still to be removed.
            while let Some(k) = self.removals.pop() {
                let i = self.fixed[k];
                self.working[i] = Bound::Free;
                self.remove_fixed(k, m);
            }
        }
        for i in 0..n {
            self.current[i] = match self.working[i] {
                Bound::Free => self.candidate[i].clamp(data.lower[i], data.upper[i]),
                Bound::Lower => data.lower[i],
                Bound::Upper => data.upper[i],
            };
        }
        false
    }

    /// Factorises K = H + sigma A'A + shift I. A large sigma first: exact (the QP's
    /// solution does not change) and enough whenever the reduced Hessian is positive
    /// definite and A well conditioned; then the fallback diagonal for H (a modified
    /// Hessian: the reduced one is indefinite, as it may be far from a minimum), shifted
    /// only if that is singular.
    fn factorise(&mut self, data: &QpData) {
        let (n, m) = (data.n, data.m);
        let max_diagonal = (0..n).fold(1.0f64, |a, i| a.max(data.hessian[i * n + i].abs()));
        let max_row = (0..m).fold(0.0f64, |a, r| {
            a.max(dot(
                &data.constraints[r * n..(r + 1) * n],
                &data.constraints[r * n..(r + 1) * n],
            ))
        });
        let base_sigma = if max_row > 0.0 {
            max_diagonal / max_row
        } else {
            0.0
        };
        // A'A's lower triangle, once.
        for i in 0..n {
            self.augmentation[i * n..i * n + i + 1]
                .iter_mut()
                .for_each(|v| *v = 0.0);
        }
        for r in 0..m {
            let row = &data.constraints[r * n..(r + 1) * n];
            for i in 0..n {
                let scaled = row[i];
                for (v, a) in self.augmentation[i * n..i * n + i + 1].iter_mut().zip(row) {
                    *v += scaled * a;
                }
            }
        }
        // 1e4 sigma, with the pinned variables below; if K is not positive definite the
        // reduced Hessian is indefinite (far from a minimum): drop to the fallback
        // diagonal (the objective's own Hessian, positive definite), shifted only if that
        // is singular. (Trying sigma itself, unpinned, first failed on 80 % of the QPs of a
        // cold solve, for 0.66 factorisations more per QP and the same answers.)
        // Variables of the warm working set whose bound is d_i = 0 (a DOF on its limit)
        // get a large extra curvature: exact while they stay fixed (it adds only
        // rho d_i^2 / 2 = 0 to the objective and, with d_i = 0, nothing to their
        // multipliers), and it keeps the curvature of DOFs pressed against their limits
        // out of K, which then stays positive definite whenever the reduced Hessian over
        // the other DOFs is. A pinned variable the active set releases keeps the extra
        // curvature for this step: a proximal term, a modified Hessian like the fallback.
        for i in 0..n {
            let on_zero_bound = match self.working[i] {
                Bound::Free => false,
                Bound::Lower => data.lower[i] == 0.0,
                Bound::Upper => data.upper[i] == 0.0,
            };
            self.pin[i] = if on_zero_bound {
                let row: f64 = data.hessian[i * n..(i + 1) * n]
                    .iter()
                    .map(|h| h.abs())
                    .sum();
                10.0 * row + max_diagonal
            } else {
                0.0
            };
        }
        let mut sigma = 1e4 * base_sigma;
        let mut shift = 0.0;
        let mut use_fallback = false;
        loop {
            for i in 0..n {
                let row = &mut self.factor[i * n..i * n + i + 1];
                if use_fallback {
                    for (v, a) in row.iter_mut().zip(&self.augmentation[i * n..i * n + i + 1]) {
                        *v = sigma * a;
                    }
                    row[i] += data.fallback_diagonal[i];
                } else {
                    for ((v, h), a) in row
                        .iter_mut()
                        .zip(&data.hessian[i * n..i * n + i + 1])
                        .zip(&self.augmentation[i * n..i * n + i + 1])
                    {
                        *v = h + sigma * a;
                    }
                    row[i] += self.pin[i];
                }
                row[i] += shift;
            }
            if cholesky_in_place(&mut self.factor[..n * n], n, &mut self.factor_reciprocal) {
                break;
            }
            if !use_fallback {
                use_fallback = true;
                sigma = base_sigma;
                continue;
            }
            shift = if shift == 0.0 {
                1e-8 * max_diagonal
            } else {
                shift * 10.0
            };
            if !(shift.is_finite() && shift <= MAX_SHIFT * max_diagonal.max(1.0)) {
                // Only data that is not finite gets here: K = I keeps the solve finite
                // (its step is then NaN, and the SQP refuses a NaN step).
                sigma = 0.0;
                shift = 1.0;
                for i in 0..n {
                    let row = &mut self.factor[i * n..i * n + i + 1];
                    row.fill(0.0);
                    row[i] = 1.0;
                    self.factor_reciprocal[i] = 1.0;
                }
                break;
            }
        }
        self.fallback_used = use_fallback;
        self.sigma = sigma;
        self.shift = shift;
    }

    /// Appends the row e_i' d = bound_i to C: a column of Y and a row of S.
    fn add_fixed(&mut self, i: usize, m: usize) {
        let n = self.n;
        let stride = m + n;
        let c = m + self.fixed.len();
        self.fixed.push(i);
        let (before, column) = self.lever.split_at_mut(c * n);
        let column = &mut column[..n];
        column.iter_mut().for_each(|v| *v = 0.0);
        column[i] = 1.0;
        // L^-1 e_i is zero above i.
        forward_substitute(&self.factor, n, &self.factor_reciprocal, column, i);
        for other in 0..c {
            let value = dot(&before[other * n + i..(other + 1) * n], &column[i..]);
            self.schur[c * stride + other] = value;
            self.schur[other * stride + c] = value;
        }
        self.schur[c * stride + c] = dot(&column[i..], &column[i..]);
    }

    /// Removes the k-th working-set row (moving the last one into its place).
    fn remove_fixed(&mut self, k: usize, m: usize) {
        let n = self.n;
        let stride = m + n;
        let last = self.fixed.len() - 1;
        let (c, l) = (m + k, m + last);
        self.factored = self.factored.min(c);
        if k != last {
            self.fixed[k] = self.fixed[last];
            self.lever.copy_within(l * n..(l + 1) * n, c * n);
            for other in 0..=l {
                let value = self.schur[l * stride + other];
                self.schur[c * stride + other] = value;
                self.schur[other * stride + c] = value;
            }
            self.schur[c * stride + c] = self.schur[l * stride + l];
        }
        self.fixed.pop();
    }

    /// The minimiser of the QP with the working-set variables fixed at their bounds and
    /// the others free of bounds, into `self.candidate`; multipliers into `self.mu`.
    /// Returns false, with no candidate written and no multipliers in `self.mu`, when S
    /// cannot be factorised even regularised (rows that are not finite).
    fn solve_working_set(&mut self, data: &QpData) -> bool {
        let (n, m) = (data.n, data.m);
        let stride = m + n;
        let k = m + self.fixed.len();
        // S mu = -c - Y'z with c the rows' right-hand sides.
        for r in 0..k {
            let target = if r < m {
                data.rhs[r]
            } else {
                let i = self.fixed[r - m];
                if self.working[i] == Bound::Lower {
                    data.lower[i]
                } else {
                    data.upper[i]
                }
            };
            self.mu[r] = -target - dot(&self.lever[r * n..(r + 1) * n], &self.z);
        }
        // S's factor is kept row by row: rows before `factored` are valid (S's rows
        // only change at or after a removed row, and appended rows extend it), so a
        // working-set change costs one new factor row, not a refactorisation.
        if self.factored < k {
            for r in self.factored..k {
                self.schur_factor[r * stride..r * stride + r + 1]
                    .copy_from_slice(&self.schur[r * stride..r * stride + r + 1]);
            }
            let (factor, reciprocal) = (&mut self.schur_factor, &mut self.schur_reciprocal);
            if !cholesky_rows(factor, stride, reciprocal, self.factored, k) {
                // Rounding made S indefinite: regularise every row and refactor.
                for r in 0..k {
                    factor[r * stride..r * stride + r + 1]
                        .copy_from_slice(&self.schur[r * stride..r * stride + r + 1]);
                    factor[r * stride + r] += self.delta.max(1e-12);
                }
                if !cholesky_rows(factor, stride, reciprocal, 0, k) {
                    self.factored = 0;
                    return false;
                }
            }
            self.factored = k;
        }
        let (factor, reciprocal) = (&self.schur_factor, &self.schur_reciprocal);
        forward_substitute_strided(factor, stride, k, reciprocal, &mut self.mu[..k], 0);
        backward_substitute_strided(factor, stride, k, reciprocal, &mut self.mu[..k]);
        // d = -L^-T (z + Y mu).
        self.work[..n].copy_from_slice(&self.z);
        for r in 0..k {
            let mu = self.mu[r];
            for (w, y) in self.work[..n]
                .iter_mut()
                .zip(&self.lever[r * n..(r + 1) * n])
            {
                *w += y * mu;
            }
        }
        backward_substitute(
            &self.factor,
            n,
            &self.factor_reciprocal,
            &mut self.work[..n],
        );
        for i in 0..n {
            self.candidate[i] = -self.work[i];
        }
        // Exactly on the bounds (rounding aside) for the working set.
        for &i in &self.fixed {
            self.candidate[i] = if self.working[i] == Bound::Lower {
                data.lower[i]
            } else {
                data.upper[i]
            };
        }
        true
    }
}

/// Dot product with four independent partial sums: a plain `sum()` is one serial chain
/// of dependent additions (the compiler may not reassociate floating point), which made
/// the factorisations latency-bound.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len(), "dot of slices of different lengths");
    // (Slicing both to the shorter length lets the loops below go unchecked.)
    let len = a.len().min(b.len());
    let (a, b) = (&a[..len], &b[..len]);
    let mut partial = [0.0; 4];
    let mut chunks_a = a.chunks_exact(4);
    let mut chunks_b = b.chunks_exact(4);
    for (x, y) in (&mut chunks_a).zip(&mut chunks_b) {
        partial[0] += x[0] * y[0];
        partial[1] += x[1] * y[1];
        partial[2] += x[2] * y[2];
        partial[3] += x[3] * y[3];
    }
    let mut tail = 0.0;
    for (x, y) in chunks_a.remainder().iter().zip(chunks_b.remainder()) {
        tail += x * y;
    }
    (partial[0] + partial[1]) + (partial[2] + partial[3]) + tail
}

/// In-place Cholesky of the lower triangle of the k x k row-major `matrix` (L L'), with
/// the reciprocals of L's diagonal into `reciprocal` (k): the substitutions multiply by
/// them, since a division on their chain of dependent steps costs four multiplications.
/// Returns false when a pivot is not positive.
///
/// Column by column; the entries below a pivot are taken two rows at a time, so that each
/// load of the pivot row serves two dot products (22 % faster at k = 30).
pub(crate) fn cholesky_in_place(matrix: &mut [f64], k: usize, reciprocal: &mut [f64]) -> bool {
    for j in 0..k {
        let (_, rest) = matrix.split_at_mut(j * k);
        let (row_j, below) = rest.split_at_mut(k);
        let diagonal = row_j[j] - dot(&row_j[..j], &row_j[..j]);
        if diagonal.is_nan() || diagonal <= 0.0 || diagonal.is_infinite() {
            return false;
        }
        let pivot = diagonal.sqrt();
        let inverse = 1.0 / pivot;
        row_j[j] = pivot;
        reciprocal[j] = inverse;
        let row_j = &row_j[..j];
        let mut pairs = below[..(k - j - 1) * k].chunks_exact_mut(2 * k);
        for pair in &mut pairs {
            let (first, second) = pair.split_at_mut(k);
            let (a, b) = dot_pair(&first[..j], &second[..j], row_j);
            first[j] = (first[j] - a) * inverse;
            second[j] = (second[j] - b) * inverse;
        }
        let last = pairs.into_remainder();
        if !last.is_empty() {
            last[j] = (last[j] - dot(&last[..j], row_j)) * inverse;
        }
    }
    true
}

/// (a . c, b . c), with four partial sums each (see [`dot`]).
fn dot_pair(a: &[f64], b: &[f64], c: &[f64]) -> (f64, f64) {
    let len = c.len();
    let (a, b) = (&a[..len], &b[..len]);
    let mut partial_a = [0.0; 4];
    let mut partial_b = [0.0; 4];
    let mut chunks_a = a.chunks_exact(4);
    let mut chunks_b = b.chunks_exact(4);
    let mut chunks_c = c.chunks_exact(4);
    for ((x, y), z) in (&mut chunks_a).zip(&mut chunks_b).zip(&mut chunks_c) {
        for t in 0..4 {
            partial_a[t] += x[t] * z[t];
            partial_b[t] += y[t] * z[t];
        }
    }
    let (mut tail_a, mut tail_b) = (0.0, 0.0);
    for ((x, y), z) in chunks_a
        .remainder()
        .iter()
        .zip(chunks_b.remainder())
        .zip(chunks_c.remainder())
    {
        tail_a += x * z;
        tail_b += y * z;
    }
    (
        (partial_a[0] + partial_a[1]) + (partial_a[2] + partial_a[3]) + tail_a,
        (partial_b[0] + partial_b[1]) + (partial_b[2] + partial_b[3]) + tail_b,
    )
}

/// Solves L y = x in place (L lower triangular, row-major k x k, with its diagonal's
/// reciprocals), given that x is zero before index `first`.
fn forward_substitute(factor: &[f64], k: usize, reciprocal: &[f64], x: &mut [f64], first: usize) {
    forward_substitute_strided(factor, k, k, reciprocal, x, first);
}

/// Solves L L' y = x in place (L with its diagonal's reciprocals, as
/// [`cholesky_in_place`] leaves them).
pub(crate) fn cholesky_solve(factor: &[f64], k: usize, reciprocal: &[f64], x: &mut [f64]) {
    forward_substitute(factor, k, reciprocal, x, 0);
    backward_substitute(factor, k, reciprocal, x);
}

/// Solves L Y = X in place for the columns of X, each n long and stored one after the
/// other: row by row across all the columns, so that their substitutions (each a chain
/// of dependent steps) overlap.
fn forward_substitute_columns(factor: &[f64], n: usize, reciprocal: &[f64], columns: &mut [f64]) {
    for i in 0..n {
        let row = &factor[i * n..i * n + i];
        for column in columns.chunks_exact_mut(n) {
            let value = column[i] - dot(row, &column[..i]);
            column[i] = value * reciprocal[i];
        }
    }
}

/// As [`forward_substitute`] with rows `stride` apart.
fn forward_substitute_strided(
    factor: &[f64],
    stride: usize,
    k: usize,
    reciprocal: &[f64],
    x: &mut [f64],
    first: usize,
) {
    for i in first..k {
        let row = &factor[i * stride..i * stride + i];
        let value = x[i] - dot(&row[first..], &x[first..i]);
        x[i] = value * reciprocal[i];
    }
}

/// Solves L' y = x in place.
fn backward_substitute(factor: &[f64], k: usize, reciprocal: &[f64], x: &mut [f64]) {
    backward_substitute_strided(factor, k, k, reciprocal, x);
}

/// As [`backward_substitute`] with rows `stride` apart.
fn backward_substitute_strided(
    factor: &[f64],
    stride: usize,
    k: usize,
    reciprocal: &[f64],
    x: &mut [f64],
) {
    // Column-oriented: once x_i is known, remove its share from the rows above.
    for i in (0..k).rev() {
        x[i] *= reciprocal[i];
        let value = x[i];
        let row = &factor[i * stride..i * stride + i];
        for (x, l) in x[..i].iter_mut().zip(row) {
            *x -= l * value;
        }
    }
}

/// Rows `from..to` of the Cholesky factor (lower triangle, rows `stride` apart) of the
/// matrix whose lower triangle those rows hold, given rows `0..from` already factored,
/// and their diagonal's reciprocals. Returns false when a pivot is not positive.
fn cholesky_rows(
    matrix: &mut [f64],
    stride: usize,
    reciprocal: &mut [f64],
    from: usize,
    to: usize,
) -> bool {
    for j in from..to {
        let (done, rest) = matrix.split_at_mut(j * stride);
        let row_j = &mut rest[..j + 1];
        for p in 0..j {
            let row_p = &done[p * stride..p * stride + p];
            let value = row_j[p] - dot(&row_j[..p], row_p);
            row_j[p] = value * reciprocal[p];
        }
        let diagonal = row_j[j] - dot(&row_j[..j], &row_j[..j]);
        if diagonal.is_nan() || diagonal <= 0.0 || diagonal.is_infinite() {
            return false;
        }
        row_j[j] = diagonal.sqrt();
        reciprocal[j] = 1.0 / row_j[j];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equality_and_bounds() {
        // min 1/2 |d|^2 - d.(1, 1, 1) s.t. d0 + d1 + d2 = 1, d <= (0.1, 1, 1).
        let n = 3;
        let hessian = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let gradient = [-1.0, -1.0, -1.0];
        let constraints = [1.0, 1.0, 1.0];
        let rhs = [1.0];
        let lower = [-10.0; 3];
        let upper = [0.1, 1.0, 1.0];
        let data = QpData {
            n,
            m: 1,
            hessian: &hessian,
            gradient: &gradient,
            constraints: &constraints,
            rhs: &rhs,
            lower: &lower,
            upper: &upper,
            fallback_diagonal: &[1.0; 3],
        };
        let mut qp = Qp::default();
        qp.resize(3, 1);
        let mut step = [0.0; 3];
        let mut lambda = [0.0];
        let report = qp.solve(&data, &mut step, &mut lambda);
        assert_eq!(report, QpStatus::Optimal);
        // Without the bound: d = 1/3 each. With d0 <= 0.1: d1 = d2 = 0.45.
        assert!((step[0] - 0.1).abs() < 1e-9, "{step:?}");
        assert!((step[1] - 0.45).abs() < 1e-9, "{step:?}");
        assert!((step[2] - 0.45).abs() < 1e-9, "{step:?}");
        assert_eq!(qp.working[0], Bound::Upper);
        // Stationarity of the free variables: d - 1 + lambda = 0.
        assert!((step[1] - 1.0 + lambda[0]).abs() < 1e-9, "{lambda:?}");

        // Warm start from that working set with the bound relaxed: it is released.
        let upper = [1.0, 1.0, 1.0];
        let data = QpData {
            upper: &upper,
            ..data
        };
        let report = qp.solve(&data, &mut step, &mut lambda);
        assert_eq!(report, QpStatus::Optimal);
        for v in step {
            assert!((v - 1.0 / 3.0).abs() < 1e-9, "{step:?}");
        }
    }

    #[test]
    fn a_hessian_that_is_not_finite_ends_the_solve() {
        // An infinite curvature (an overflowed multiplier) made every K, shifted ever more,
        // fail to factorise: the solve never returned.
        let hessian = [f64::INFINITY, 0.0, 0.0, 1.0];
        let data = QpData {
            n: 2,
            m: 1,
            hessian: &hessian,
            gradient: &[1.0, 1.0],
            constraints: &[1.0, 1.0],
            rhs: &[0.5],
            lower: &[-1.0; 2],
            upper: &[1.0; 2],
            fallback_diagonal: &[1.0; 2],
        };
        let mut qp = Qp::default();
        qp.resize(2, 1);
        let (mut step, mut lambda) = ([0.0; 2], [0.0]);
        qp.solve(&data, &mut step, &mut lambda);
        assert!(
            step.iter().all(|d| d.is_nan() || d.abs() <= 1.0),
            "{step:?}"
        );
    }
}
