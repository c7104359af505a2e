//! Exact input constraints (DESIGN §2.9): the condensed criterion `½ uᵀH u − gᵀu` under
//! constraints `lo ≤ u_i − u_j ≤ hi` (or `lo ≤ u_i ≤ hi`) on the input sequence, minimised by a
//! dual active-set method in the spirit of Goldfarb–Idnani and DAQP.
//!
//! The method starts from the unconstrained minimiser `u* = H⁻¹g` (dual feasible with no
//! constraint active) and keeps the stationarity `H u − g + N_Wᵀλ = 0` of the working set `W`
//! exact at every iterate: `u = u* − Σ_k λ_k y_k` with `y_k = H⁻¹ n_k`. It only needs `H⁻¹`
//! applied to a constraint normal, which the solver's own factor provides
//! ([`HessianSolve`]); the Gram matrix `G = N_W H⁻¹ N_Wᵀ` of the working set has entries
//! `n_kᵀ y_l`, two look-ups each because a normal has one or two non-zeros. Each iteration
//! either adds the most violated constraint (a dual-feasible iterate that is not yet primal
//! feasible) or, when the working set's multipliers `λ*` (`G λ* = N_W u* − b_W`) leave the
//! cone `λ ≥ 0`, steps towards `λ*` until the first multiplier reaches zero and drops that
//! constraint. A constraint whose normal depends linearly on the working set moves the dual
//! iterate along the null direction instead (DAQP's singular case). The dual objective grows
//! at each step, so the method terminates; an iteration cap reports [`QpStatus::MaxIter`].
//!
//! Everything is sized in [`QpWorkspace::new`]; a solve allocates nothing.

use crate::linalg::kernels::{axpy, dot};
use crate::linalg::scratch::{total, Count};

/// Marker for a [`Row`] with one input only.
pub const NONE: usize = usize::MAX;

/// Primal feasibility tolerance, relative to `1 + |bound| + max|u*|` (the rounding of
/// `u = u* − Σλy` is relative to the size of the unconstrained minimiser `u*`).
pub const PRIMAL_TOL: f64 = 1e-11;

/// A constraint `lo ≤ u[i] − u[j] ≤ hi` (`j == NONE`: `lo ≤ u[i] ≤ hi`) on the input sequence;
/// an infinite side is no constraint, both infinite is an absent row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    /// Index with coefficient +1.
    pub i: usize,
    /// Index with coefficient −1, or [`NONE`].
    pub j: usize,
    /// Lower bound, may be `-∞`.
    pub lo: f64,
    /// Upper bound, may be `+∞`.
    pub hi: f64,
}

impl Row {
    /// A row that constrains nothing.
    pub const ABSENT: Row = Row {
        i: 0,
        j: NONE,
        lo: f64::NEG_INFINITY,
        hi: f64::INFINITY,
    };

    /// `aᵀu`.
    #[inline]
    pub fn value(&self, u: &[f64]) -> f64 {
        if self.j == NONE {
            u[self.i]
        } else {
            u[self.i] - u[self.j]
        }
    }

    /// The bound of side `sign` (+1 upper, −1 lower).
    #[inline]
    fn bound(&self, sign: f64) -> f64 {
        if sign > 0.0 {
            self.hi
        } else {
            self.lo
        }
    }

    /// `sign · aᵀv`.
    #[inline]
    fn normal_dot(&self, sign: f64, v: &[f64]) -> f64 {
        sign * self.value(v)
    }

    /// Violation of `u` and its side: `(aᵀu − hi, +1)` or `(lo − aᵀu, −1)`, and whether it
    /// exceeds the tolerance `PRIMAL_TOL · (1 + |bound| + scale)`.
    #[inline]
    fn violation(&self, u: &[f64], scale: f64) -> (f64, f64, bool) {
        let v = self.value(u);
        let up = v - self.hi;
        let down = self.lo - v;
        let tol = |b: f64| PRIMAL_TOL * (1.0 + b.abs() + scale);
        // An infinite bound gives −∞ here: never violated.
        if up >= down {
            (up, 1.0, up > tol(self.hi))
        } else {
            (down, -1.0, down > tol(self.lo))
        }
    }
}

/// What the factored criterion provides to the QP.
pub trait HessianSolve {
    /// `rhs ← H⁻¹ rhs`, with `H` the Hessian of the criterion in the inputs (time order).
    fn hessian_solve(&mut self, rhs: &mut [f64]);
}

/// Outcome of [`QpWorkspace::solve`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpStatus {
    /// The KKT conditions hold: primal feasible to [`PRIMAL_TOL`], `λ ≥ 0`, stationarity exact.
    Optimal,
    /// The iteration cap was reached (or the dual moved without bound, which a feasible
    /// problem excludes up to rounding); the iterate is stationary and dual feasible but may
    /// violate constraints.
    MaxIter,
}

/// Workspace of the dual active-set method; sized once for `n` variables and `m` rows.
#[derive(Clone, Debug)]
pub struct QpWorkspace {
    n: usize,
    rows: Vec<Row>,
    /// Working set: row index and side of each entry, in the order of `y`, `gram`, `lam`.
    work: Vec<(usize, f64)>,
    /// `y_k = H⁻¹ n_k`, column k at `k·n`.
    y: Vec<f64>,
    /// Gram matrix of the working set, `cap × cap`, row-major.
    gram: Vec<f64>,
    /// Its lower Cholesky factor, same layout.
    chol: Vec<f64>,
    lam: Vec<f64>,
    lam_star: Vec<f64>,
    dir: Vec<f64>,
    row_g: Vec<f64>,
    rhs: Vec<f64>,
    /// The working set at the end of the last solve (the next solve's warm start).
    last: Vec<(usize, f64)>,
    cap: usize,
    max_iter: usize,
    iterations: usize,
}

impl QpWorkspace {
    /// Lengths of `rows`, `work`, `y`, `gram`, `chol`, `lam`, `lam_star`, `dir`, `row_g`, `rhs`,
    /// `last` for `n` variables and `m` rows, counted in `f64` elements (a [`Row`] as 4, a
    /// working-set entry as 2): the one place they are sized ([`QpWorkspace::new`],
    /// [`QpWorkspace::elements`]).
    fn lengths<T: Count>(n: T, m: T) -> [T; 11] {
        let cap = n.least(m);
        let (two, four) = (T::of(2), T::of(4));
        [
            four * m,
            two * cap,
            n * cap,
            cap * cap,
            cap * cap,
            cap,
            cap,
            cap,
            cap,
            n,
            two * cap,
        ]
    }

    /// `f64` elements (see [`QpWorkspace::lengths`]) [`QpWorkspace::new`] allocates for `n`
    /// variables and `m` rows (as `f64`: no overflow).
    pub fn elements(n: usize, m: usize) -> f64 {
        Self::elements_f64(n as f64, m as f64)
    }

    /// [`QpWorkspace::elements`] for sizes given as `f64` (sizes that may not fit a `usize`).
    pub fn elements_f64(n: f64, m: f64) -> f64 {
        total(&Self::lengths(n, m))
    }

    /// Allocates for `n` variables and `m` constraint rows, at most `max_iter` iterations.
    pub fn new(n: usize, m: usize, max_iter: usize) -> Self {
        let cap = n.min(m);
        let [_, _, y, gram, chol, lam, lam_star, dir, row_g, rhs, _] = Self::lengths(n, m);
        Self {
            n,
            rows: vec![Row::ABSENT; m],
            work: Vec::with_capacity(cap),
            y: vec![0.0; y],
            gram: vec![0.0; gram],
            chol: vec![0.0; chol],
            lam: vec![0.0; lam],
            lam_star: vec![0.0; lam_star],
            dir: vec![0.0; dir],
            row_g: vec![0.0; row_g],
            rhs: vec![0.0; rhs],
            last: Vec::with_capacity(cap),
            cap,
            max_iter,
            iterations: 0,
        }
    }

    /// The constraint rows, to be filled before [`QpWorkspace::solve`].
    pub fn rows_mut(&mut self) -> &mut [Row] {
        &mut self.rows
    }

    /// The constraint rows.
    pub fn rows(&self) -> &[Row] {
        &self.rows
    }

    /// Iterations of the last solve (0 when the unconstrained minimiser was feasible).
    pub fn iterations(&self) -> usize {
        self.iterations
    }

    /// The working set of the last solve: `(row, side)` with side +1 (upper) or −1 (lower).
    pub fn active(&self) -> &[(usize, f64)] {
        &self.last
    }

    /// The multipliers of the last solve's working set, in the order of [`QpWorkspace::active`].
    pub fn multipliers(&self) -> &[f64] {
        &self.lam[..self.last.len()]
    }

    /// Sets the warm start from working-set codes `±(row + 1)` (as [`QpWorkspace::export_active`]
    /// writes them), each row moved back by `shift` (rows below `shift` are dropped): with the
    /// stage-major layout of the controller, `shift` rows are one stage.
    pub fn set_warm_start(&mut self, codes: &[i64], shift: usize) {
        self.last.clear();
        for &c in codes {
            let r = c.unsigned_abs() as usize;
            if c != 0 && r > shift && r - 1 - shift < self.rows.len() && self.last.len() < self.cap
            {
                self.last
                    .push((r - 1 - shift, if c > 0 { 1.0 } else { -1.0 }));
            }
        }
    }

    /// Writes the last solve's working set as codes `±(row + 1)` (`+` an upper bound).
    pub fn export_active(&self, codes: &mut Vec<i64>) {
        codes.clear();
        codes.extend(self.last.iter().map(|&(r, s)| {
            if s > 0.0 {
                r as i64 + 1
            } else {
                -(r as i64 + 1)
            }
        }));
    }

    /// The most violated row for `u` outside the working set, beyond the tolerance, with its
    /// side. (A working-set row holds by construction, to rounding.)
    fn most_violated(&self, u: &[f64], scale: f64) -> Option<(usize, f64)> {
        let mut best = 0.0;
        let mut arg = None;
        for (r, row) in self.rows.iter().enumerate() {
            let (v, s, out) = row.violation(u, scale);
            if out && v > best && !self.work.iter().any(|&(w, _)| w == r) {
                best = v;
                arg = Some((r, s));
            }
        }
        arg
    }

    /// `G_{kl}` of rows `a` (side `sa`) and the column `y` of `b`.
    #[inline]
    fn gram_entry(&self, a: (usize, f64), l: usize) -> f64 {
        let n = self.n;
        self.rows[a.0].normal_dot(a.1, &self.y[l * n..(l + 1) * n])
    }

    /// Puts `y = H⁻¹ n` of `(row, side)` at column `k`.
    fn fill_y<F: HessianSolve>(&mut self, f: &mut F, entry: (usize, f64), k: usize) {
        let n = self.n;
        let row = self.rows[entry.0];
        self.rhs.fill(0.0);
        self.rhs[row.i] = entry.1;
        if row.j != NONE {
            self.rhs[row.j] = -entry.1;
        }
        f.hessian_solve(&mut self.rhs);
        self.y[k * n..(k + 1) * n].copy_from_slice(&self.rhs);
    }

    /// Appends `entry` to the working set if its normal is independent of the set's; `false`
    /// (and the set unchanged) otherwise. On `false`, `row_g` holds the Gram row of `entry`.
    fn try_add<F: HessianSolve>(&mut self, f: &mut F, entry: (usize, f64)) -> bool {
        let k = self.work.len();
        if k == self.cap {
            for l in 0..k {
                self.row_g[l] = self.gram_entry(entry, l);
            }
            return false;
        }
        self.fill_y(f, entry, k);
        let cap = self.cap;
        for l in 0..k {
            self.row_g[l] = self.gram_entry(entry, l);
        }
        let diag = self.gram_entry(entry, k);
        // Forward substitution L l = g for the new row of the factor.
        let mut sq = 0.0;
        for l in 0..k {
            let mut acc = self.row_g[l];
            for p in 0..l {
                acc -= self.chol[l * cap + p] * self.chol[k * cap + p];
            }
            let v = acc / self.chol[l * cap + l];
            self.chol[k * cap + l] = v;
            sq += v * v;
        }
        let d2 = diag - sq;
        if d2.is_nan() || d2 <= 1e-12 * diag {
            return false;
        }
        self.chol[k * cap + k] = d2.sqrt();
        for l in 0..k {
            self.gram[k * cap + l] = self.row_g[l];
            self.gram[l * cap + k] = self.row_g[l];
        }
        self.gram[k * cap + k] = diag;
        self.lam[k] = 0.0;
        self.work.push(entry);
        true
    }

    /// Drops working-set entry `k` (its multiplier must be zero) and refactors the Gram matrix.
    fn remove(&mut self, k: usize) {
        let (n, cap) = (self.n, self.cap);
        let last = self.work.len() - 1;
        if k != last {
            self.work.swap(k, last);
            self.lam.swap(k, last);
            let (head, tail) = self.y.split_at_mut(last * n);
            head[k * n..(k + 1) * n].copy_from_slice(&tail[..n]);
            for l in 0..=last {
                self.gram[k * cap + l] = self.gram[last * cap + l];
            }
            for l in 0..=last {
                self.gram[l * cap + k] = self.gram[l * cap + last];
            }
            self.gram[k * cap + k] = self.gram[last * cap + last];
        }
        self.work.pop();
        self.refactor();
    }

    /// Cholesky factor of the working set's Gram matrix from scratch.
    fn refactor(&mut self) {
        let cap = self.cap;
        let k = self.work.len();
        for r in 0..k {
            for c in 0..=r {
                let mut acc = self.gram[r * cap + c];
                for p in 0..c {
                    acc -= self.chol[r * cap + p] * self.chol[c * cap + p];
                }
                if r == c {
                    // The set was independent when built; rounding cannot make it worse than
                    // this floor in the sizes used here.
                    self.chol[r * cap + r] = acc.max(f64::MIN_POSITIVE).sqrt();
                } else {
                    self.chol[r * cap + c] = acc / self.chol[c * cap + c];
                }
            }
        }
    }

    /// `out ← G⁻¹ out` over the first `k` entries, by the Cholesky factor.
    fn gram_solve(chol: &[f64], cap: usize, k: usize, out: &mut [f64]) {
        for r in 0..k {
            let acc = out[r] - dot(&chol[r * cap..r * cap + r], &out[..r]);
            out[r] = acc / chol[r * cap + r];
        }
        for r in (0..k).rev() {
            let mut acc = out[r];
            for c in r + 1..k {
                acc -= chol[c * cap + r] * out[c];
            }
            out[r] = acc / chol[r * cap + r];
        }
    }

    /// `u = u* − Σ λ_k y_k`.
    fn primal(&self, u_unc: &[f64], u: &mut [f64]) {
        let n = self.n;
        u.copy_from_slice(u_unc);
        for k in 0..self.work.len() {
            axpy(-self.lam[k], &self.y[k * n..(k + 1) * n], u);
        }
    }

    /// Minimises the criterion whose factor is `f` and unconstrained minimiser is `u_unc`
    /// under the rows set by [`QpWorkspace::rows_mut`], warm-started from the last working set
    /// (see [`QpWorkspace::set_warm_start`]). Writes the minimiser to `u`.
    pub fn solve<F: HessianSolve>(&mut self, f: &mut F, u_unc: &[f64], u: &mut [f64]) -> QpStatus {
        self.iterations = 0;
        self.work.clear();
        u.copy_from_slice(u_unc);
        let scale = u_unc.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if self.most_violated(u, scale).is_none() {
            self.last.clear();
            return QpStatus::Optimal;
        }
        // Warm start: last working set, shifted, with zero multipliers (dual feasible).
        for e in 0..self.last.len() {
            let (r, s) = self.last[e];
            if self.rows[r].bound(s).is_finite() {
                self.try_add(f, (r, s));
            }
        }
        let cap = self.cap;
        let status = loop {
            if self.iterations >= self.max_iter {
                break QpStatus::MaxIter;
            }
            self.iterations += 1;
            let k = self.work.len();
            for l in 0..k {
                let (r, s) = self.work[l];
                let row = self.rows[r];
                self.lam_star[l] = row.normal_dot(s, u_unc) - s * row.bound(s);
            }
            Self::gram_solve(&self.chol, cap, k, &mut self.lam_star);
            let dual_feasible = self.lam_star[..k].iter().all(|&l| l >= 0.0);
            if dual_feasible {
                self.lam[..k].copy_from_slice(&self.lam_star[..k]);
                self.primal(u_unc, u);
                let Some(entry) = self.most_violated(u, scale) else {
                    break QpStatus::Optimal;
                };
                if self.try_add(f, entry) {
                    continue;
                }
                // Dependent normal: move along λ ← λ + t (p, 1), p = −G⁻¹ g, which keeps u,
                // until a multiplier of the set reaches zero; that entry leaves for `entry`.
                self.dir[..k].copy_from_slice(&self.row_g[..k]);
                Self::gram_solve(&self.chol, cap, k, &mut self.dir);
                let mut t = f64::INFINITY;
                let mut block = None;
                for l in 0..k {
                    let p = -self.dir[l];
                    if p < 0.0 {
                        let ratio = self.lam[l] / -p;
                        if ratio < t {
                            t = ratio;
                            block = Some(l);
                        }
                    }
                }
                let Some(b) = block else {
                    break QpStatus::MaxIter;
                };
                for l in 0..k {
                    self.lam[l] -= t * self.dir[l];
                }
                self.lam[b] = 0.0;
                self.remove(b);
                if !self.try_add(f, entry) {
                    break QpStatus::MaxIter;
                }
                let last = self.work.len() - 1;
                self.lam[last] = t;
            } else {
                // Step towards λ* until the first multiplier that must turn negative is zero.
                let mut alpha = 1.0;
                let mut block = 0;
                for l in 0..k {
                    if self.lam_star[l] < 0.0 {
                        let ratio = self.lam[l] / (self.lam[l] - self.lam_star[l]);
                        if ratio < alpha {
                            alpha = ratio;
                            block = l;
                        }
                    }
                }
                for l in 0..k {
                    self.lam[l] += alpha * (self.lam_star[l] - self.lam[l]);
                }
                self.lam[block] = 0.0;
                self.remove(block);
            }
        };
        if status == QpStatus::MaxIter {
            self.primal(u_unc, u);
        } else {
            // An active bound on one input holds exactly, not to rounding.
            for &(r, s) in &self.work {
                let row = self.rows[r];
                if row.j == NONE {
                    u[row.i] = row.bound(s);
                }
            }
        }
        self.last.clear();
        self.last.extend_from_slice(&self.work);
        status
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `H` given densely, solved by Gaussian elimination (test oracle only).
    struct Dense(Vec<f64>, usize);

    impl HessianSolve for Dense {
        fn hessian_solve(&mut self, rhs: &mut [f64]) {
            let n = self.1;
            let mut a = self.0.clone();
            for c in 0..n {
                let p = (c..n)
                    .max_by(|&x, &y| a[x * n + c].abs().total_cmp(&a[y * n + c].abs()))
                    .unwrap();
                for k in 0..n {
                    a.swap(c * n + k, p * n + k);
                }
                rhs.swap(c, p);
                for r in c + 1..n {
                    let m = a[r * n + c] / a[c * n + c];
                    for k in c..n {
                        a[r * n + k] -= m * a[c * n + k];
                    }
                    rhs[r] -= m * rhs[c];
                }
            }
            for r in (0..n).rev() {
                let mut acc = rhs[r];
                for k in r + 1..n {
                    acc -= a[r * n + k] * rhs[k];
                }
                rhs[r] = acc / a[r * n + r];
            }
        }
    }

    #[test]
    fn box_on_a_diagonal_problem_is_the_clipped_minimiser() {
        // H = diag(1, 2, 4): separable, so the box solution is the clipped minimiser.
        let n = 3;
        let mut h = vec![0.0; 9];
        for (i, d) in [1.0, 2.0, 4.0].iter().enumerate() {
            h[i * n + i] = *d;
        }
        let mut f = Dense(h, n);
        let u_unc = [3.0, -5.0, 0.5];
        let mut qp = QpWorkspace::new(n, n, 50);
        for (i, r) in qp.rows_mut().iter_mut().enumerate() {
            *r = Row {
                i,
                j: NONE,
                lo: -1.0,
                hi: 1.0,
            };
        }
        let mut u = [0.0; 3];
        let st = qp.solve(&mut f, &u_unc, &mut u);
        assert_eq!(st, QpStatus::Optimal);
        assert_eq!(u, [1.0, -1.0, 0.5]);
        assert_eq!(qp.active().len(), 2);
    }

    #[test]
    fn a_violated_constraint_dependent_on_the_working_set_swaps_in() {
        // min ½‖u − (1, 1)‖² s.t. u0 ≤ 0, u1 ≤ 0, u0 − u1 ≥ 1. The first two rows enter first
        // and pin u = (0, 0); the third is then violated and dependent on them, so it must
        // replace u1 ≤ 0. Optimum (0, −1), λ = (3, 2) by hand.
        let n = 2;
        let mut f = Dense(vec![1.0, 0.0, 0.0, 1.0], n);
        let u_unc = [1.0, 1.0];
        let mut qp = QpWorkspace::new(n, 3, 50);
        let rows = qp.rows_mut();
        let inf = f64::INFINITY;
        rows[0] = Row {
            i: 0,
            j: NONE,
            lo: -inf,
            hi: 0.0,
        };
        rows[1] = Row {
            i: 1,
            j: NONE,
            lo: -inf,
            hi: 0.0,
        };
        rows[2] = Row {
            i: 0,
            j: 1,
            lo: 1.0,
            hi: inf,
        };
        let mut u = [0.0; 2];
        let st = qp.solve(&mut f, &u_unc, &mut u);
        assert_eq!(st, QpStatus::Optimal);
        assert!(u[0].abs() < 1e-12 && (u[1] + 1.0).abs() < 1e-12, "{u:?}");
        let mut act: Vec<_> = qp.active().iter().map(|a| a.0).collect();
        act.sort();
        assert_eq!(act, vec![0, 2]);
    }
}
