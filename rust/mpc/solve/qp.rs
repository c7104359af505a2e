//! Exact constraints (DESIGN §2.9, §2.12): the condensed criterion `½ uᵀH u − gᵀu` under rows
//! `lo ≤ aᵀu ≤ hi` on the input sequence, `a` with one or two non-zeros (`u_i`, `u_i − u_j`: the
//! input box, rate and hold rows) or dense (output and state bounds), minimised by a dual
//! active-set method in the spirit of Goldfarb–Idnani and DAQP.
//!
//! The method starts from the unconstrained minimiser `u* = H⁻¹g` (dual feasible with no
//! constraint active) and keeps the stationarity `H u − g + N_Wᵀλ = 0` of the working set `W`
//! exact at every iterate: `u = u* − Σ_k λ_k y_k` with `y_k = H⁻¹ n_k`. It only needs `H⁻¹`
//! applied to a constraint normal, which the solver's own factor provides
//! ([`HessianSolve`]). Each iteration either adds the most violated constraint (a
//! dual-feasible iterate that is not yet primal feasible) or, when the working set's
//! multipliers `λ*` (`G λ* = N_W u* − b_W`, `G = N_W H⁻¹ N_Wᵀ`) leave the cone `λ ≥ 0`, steps
//! towards `λ*` until the first multiplier reaches zero and drops that constraint. A
//! constraint whose normal depends linearly on the working set moves the dual iterate along
//! the null direction instead (DAQP's singular case); when no multiplier gives way there the
//! rows admit no point ([`QpStatus::Infeasible`]). The Cholesky factor of `G` is updated, not
//! recomputed: a row joins by one forward substitution, a row leaves by Givens rotations on
//! the trailing block, O(k²) either way. The dual objective grows at each step, so the method
//! terminates; an iteration cap reports [`QpStatus::MaxIter`].
//!
//! Softened rows (§2.12): [`QpWorkspace::solve_soft`] solves the same rows with a slack
//! `σ_r ≥ 0` per row marked soft (`s·aᵀu − σ_r ≤ s·b_s` on either side) and `½ρσ_r²` added to
//! the criterion: the least weighted violation when the hard rows admit no point. The slacks
//! are never formed: with the Hessian `diag(H, ρI)`, `y` of a soft row has the slack part
//! `−e_r/ρ`, so the Gram matrix gains `1/ρ` where two working-set entries share a soft row
//! (always positive definite on soft rows), and the slack of working-set entry `k` is `λ_k/ρ`.
//!
//! Everything is sized in [`QpWorkspace::new`]; a solve allocates nothing.

use crate::linalg::kernels::{axpy, dot};
use crate::linalg::scratch::{total, Count};

/// Marker for a [`Row`] with one input only, or without a dense normal.
pub const NONE: usize = usize::MAX;

/// Primal feasibility tolerance, relative to `1 + |bound| + ‖a‖₁·max|u*|` (the rounding of
/// `aᵀu` is relative to the size of the unconstrained minimiser `u*`).
pub const PRIMAL_TOL: f64 = 1e-11;

/// Every row holds to this, relative to `1 + |bound| + ‖a‖₁·max|u*|`, at an accepted optimum
/// (rows outside the working set hold to [`PRIMAL_TOL`] when no violated row is left; this
/// looser test accepts the iterate of a degenerate cycle or of the cap, and refuses a factor
/// spoilt by near-dependent rows).
pub const FACTOR_TOL: f64 = 1e-4;

/// A constraint `lo ≤ aᵀu ≤ hi` on the input sequence: `aᵀu = u[i] − u[j]` (`j == NONE`:
/// `u[i]`), or with `dense != NONE` the dense normal number `dense` of the workspace
/// ([`QpWorkspace::dense_mut`]). An infinite side is no constraint, both infinite is an absent
/// row. A `soft` row is relaxed by `ε` in [`QpWorkspace::solve_soft`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row {
    /// Index with coefficient +1 (sparse rows).
    pub i: usize,
    /// Index with coefficient −1, or [`NONE`].
    pub j: usize,
    /// Lower bound, may be `-∞`.
    pub lo: f64,
    /// Upper bound, may be `+∞`.
    pub hi: f64,
    /// Index of the dense normal, or [`NONE`].
    pub dense: usize,
    /// Relaxed by the soft phase.
    pub soft: bool,
}

impl Row {
    /// A row that constrains nothing.
    pub const ABSENT: Row = Row {
        i: 0,
        j: NONE,
        lo: f64::NEG_INFINITY,
        hi: f64::INFINITY,
        dense: NONE,
        soft: false,
    };

    /// `lo ≤ u[i] ≤ hi`.
    pub fn single(i: usize, lo: f64, hi: f64) -> Row {
        Row {
            i,
            lo,
            hi,
            ..Row::ABSENT
        }
    }

    /// `lo ≤ u[i] − u[j] ≤ hi`.
    pub fn diff(i: usize, j: usize, lo: f64, hi: f64) -> Row {
        Row {
            i,
            j,
            lo,
            hi,
            ..Row::ABSENT
        }
    }

    /// `lo ≤ aᵀu ≤ hi` with the dense normal number `k`, softened in the soft phase.
    pub fn dense(k: usize, lo: f64, hi: f64) -> Row {
        Row {
            lo,
            hi,
            dense: k,
            soft: true,
            ..Row::ABSENT
        }
    }

    /// Whether a side is finite.
    pub fn present(&self) -> bool {
        self.lo.is_finite() || self.hi.is_finite()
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
}

/// What the factored criterion provides to the QP.
pub trait HessianSolve {
    /// `rhs ← H⁻¹ rhs`, with `H` the Hessian of the criterion in the inputs (time order).
    fn hessian_solve(&mut self, rhs: &mut [f64]);
}

/// Outcome of [`QpWorkspace::solve`] and [`QpWorkspace::solve_soft`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpStatus {
    /// The KKT conditions hold: primal feasible to [`PRIMAL_TOL`], `λ ≥ 0`, stationarity exact.
    Optimal,
    /// The iteration cap was reached; the iterate is stationary and dual feasible but may
    /// violate constraints.
    MaxIter,
    /// A violated row depends on the working set and no multiplier gives way: the rows admit
    /// no point (to rounding). The iterate is that of `MaxIter`.
    Infeasible,
}

/// Workspace of the dual active-set method; sized once for `n` variables, `m` rows of which
/// `md` have dense normals.
#[derive(Clone, Debug)]
pub struct QpWorkspace {
    n: usize,
    rows: Vec<Row>,
    /// Dense normals, `md × n`, row-major.
    dense: Vec<f64>,
    /// Soft phase: `1/ρ` (0 in the hard phase, where no row is relaxed).
    inv_rho: f64,
    /// Working set: row index and side of each entry, in the order of `y`, `chol`, `lam`.
    work: Vec<(usize, f64)>,
    /// Whether a row is in the working set (m).
    in_work: Vec<bool>,
    /// Tolerances of every row's sides, `PRIMAL_TOL · (1 + |bound| + ‖a‖₁·max|u*|)`, lower at
    /// `2r`, upper at `2r + 1` (2m), and the rows with a finite side (`live`), set at the start
    /// of a solve.
    tol: Vec<f64>,
    live: Vec<usize>,
    /// `y_k = H⁻¹ n_k` (the input part), column k at `k·n`.
    y: Vec<f64>,
    /// Lower Cholesky factor of the working set's Gram matrix, `cap × cap`, row-major.
    chol: Vec<f64>,
    lam: Vec<f64>,
    lam_star: Vec<f64>,
    dir: Vec<f64>,
    row_g: Vec<f64>,
    rhs: Vec<f64>,
    /// The unconstrained minimiser and the iterate (n).
    z_unc: Vec<f64>,
    z: Vec<f64>,
    /// The working set at the end of the last solve (the next solve's warm start).
    last: Vec<(usize, f64)>,
    /// The warm start the current step began with (the soft phase starts from it too).
    warm: Vec<(usize, f64)>,
    cap: usize,
    max_iter: usize,
    iterations: usize,
}

impl QpWorkspace {
    /// Lengths of `rows`, `dense`, `work`, `in_work`, `y`, `chol`, `lam`, `lam_star`, `dir`,
    /// `row_g`, `rhs`, `z_unc`, `z`, `last`, `warm` for `n` variables, `m` rows and `md` dense
    /// ones, counted in `f64` elements (a [`Row`] as 6, a working-set entry as 2): the one place
    /// they are sized ([`QpWorkspace::new`], [`QpWorkspace::elements`]).
    fn lengths<T: Count>(n: T, m: T, md: T) -> [T; 15] {
        // Hard rows: at most n independent ones; soft rows are independent in the soft phase.
        let cap = (n + md).least(m);
        let stride = n;
        let (two, six) = (T::of(2), T::of(6));
        [
            six * m,
            md * n,
            two * cap,
            T::of(4) * m,
            stride * cap,
            cap * cap,
            cap,
            cap,
            cap,
            cap,
            stride,
            stride,
            stride,
            two * cap,
            two * cap,
        ]
    }

    /// `f64` elements (see [`QpWorkspace::lengths`]) [`QpWorkspace::new`] allocates for `n`
    /// variables, `m` rows and `md` dense ones (as `f64`: no overflow).
    pub fn elements(n: usize, m: usize, md: usize) -> f64 {
        Self::elements_f64(n as f64, m as f64, md as f64)
    }

    /// [`QpWorkspace::elements`] for sizes given as `f64` (sizes that may not fit a `usize`).
    pub fn elements_f64(n: f64, m: f64, md: f64) -> f64 {
        total(&Self::lengths(n, m, md))
    }

    /// Allocates for `n` variables and `m` constraint rows of which `md` may be dense (and
    /// soft), at most `max_iter` iterations per phase.
    pub fn new(n: usize, m: usize, md: usize, max_iter: usize) -> Self {
        let [_, dense, _, _, y, chol, lam, lam_star, dir, row_g, rhs, z_unc, z, _, _] =
            Self::lengths(n, m, md);
        let cap = (n + md).min(m);
        Self {
            n,
            rows: vec![Row::ABSENT; m],
            dense: vec![0.0; dense],
            inv_rho: 0.0,
            work: Vec::with_capacity(cap),
            in_work: vec![false; m],
            tol: vec![0.0; 2 * m],
            live: Vec::with_capacity(m),
            y: vec![0.0; y],
            chol: vec![0.0; chol],
            lam: vec![0.0; lam],
            lam_star: vec![0.0; lam_star],
            dir: vec![0.0; dir],
            row_g: vec![0.0; row_g],
            rhs: vec![0.0; rhs],
            z_unc: vec![0.0; z_unc],
            z: vec![0.0; z],
            last: Vec::with_capacity(cap),
            warm: Vec::with_capacity(cap),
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

    /// The rows and the dense normals (`md × n`, row-major) together, to be filled.
    pub fn rows_dense_mut(&mut self) -> (&mut [Row], &mut [f64]) {
        (&mut self.rows, &mut self.dense)
    }

    /// Iterations of the last solve, both phases (0 when the unconstrained minimiser was
    /// feasible).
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

    /// `aᵀv` of row `r` (the first `n` entries of `v`).
    #[inline]
    fn value(&self, r: usize, v: &[f64]) -> f64 {
        let row = &self.rows[r];
        if row.dense != NONE {
            let n = self.n;
            dot(&self.dense[row.dense * n..(row.dense + 1) * n], &v[..n])
        } else if row.j == NONE {
            v[row.i]
        } else {
            v[row.i] - v[row.j]
        }
    }

    /// The sided normal of `(row, side)` applied to `v`: `s·aᵀv`.
    #[inline]
    fn normal_dot(&self, e: (usize, f64), v: &[f64]) -> f64 {
        e.1 * self.value(e.0, v)
    }

    /// How far row `r` exceeds each side at the iterate `z`, less its slack `sigma` (0 but for
    /// a soft row in the working set of the soft phase): `(lo − aᵀz − σ, aᵀz − σ − hi)`, `−∞`
    /// for an infinite side.
    #[inline]
    fn excess(&self, r: usize, z: &[f64], sigma: f64) -> (f64, f64) {
        let row = &self.rows[r];
        let v = self.value(r, z);
        (row.lo - v - sigma, v - sigma - row.hi)
    }

    /// The most violated row for `z` outside the working set, beyond its tolerance, with its
    /// side. (A working-set row holds by construction, to rounding.)
    fn most_violated(&self) -> Option<(usize, f64)> {
        let mut best = 0.0;
        let mut arg = None;
        for &r in &self.live {
            if self.in_work[r] {
                continue;
            }
            let (down, up) = self.excess(r, &self.z, 0.0);
            if up > self.tol[2 * r + 1] && up > best {
                best = up;
                arg = Some((r, 1.0));
            } else if down > self.tol[2 * r] && down > best {
                best = down;
                arg = Some((r, -1.0));
            }
        }
        arg
    }

    /// The status of an iterate the method cannot improve (no violated row, a degenerate
    /// cycle, or the cap): [`QpStatus::Optimal`] unless [`QpWorkspace::spoilt`].
    fn settle(&mut self) -> QpStatus {
        self.primal();
        if self.spoilt() {
            QpStatus::MaxIter
        } else {
            QpStatus::Optimal
        }
    }

    /// Whether row `r` is an equality (`lo = hi`): in the working set from the start of a
    /// solve, never dropped, its multiplier free in sign.
    #[inline]
    fn is_eq(&self, r: usize) -> bool {
        let row = &self.rows[r];
        row.lo == row.hi
    }

    /// Whether a row is violated at `z` (a working-set soft row less its slack) beyond
    /// [`FACTOR_TOL`] relative to `1 + |bound| + ‖a‖₁·max|u*|` (its tolerance scaled by
    /// `FACTOR_TOL / PRIMAL_TOL`).
    fn spoilt(&self) -> bool {
        let f = FACTOR_TOL / PRIMAL_TOL;
        let beyond = |r: usize, sigma: f64| {
            let (down, up) = self.excess(r, &self.z, sigma);
            up > f * self.tol[2 * r + 1] || down > f * self.tol[2 * r]
        };
        let outside = self
            .live
            .iter()
            .any(|&r| !self.in_work[r] && beyond(r, 0.0));
        outside
            || self.work.iter().enumerate().any(|(k, &(r, _))| {
                let soft = self.rows[r].soft && self.inv_rho > 0.0;
                beyond(
                    r,
                    if soft {
                        self.lam[k] * self.inv_rho
                    } else {
                        0.0
                    },
                )
            })
    }

    /// The largest violation `max(0, aᵀu − hi, lo − aᵀu)` of a soft row by `u` (n): the bound
    /// violation of the plan (0 without soft rows).
    pub fn soft_violation(&self, u: &[f64]) -> f64 {
        let mut worst = 0.0f64;
        for r in 0..self.rows.len() {
            let row = &self.rows[r];
            if row.soft && row.present() {
                let v = self.value(r, u);
                worst = worst.max(v - row.hi).max(row.lo - v);
            }
        }
        worst
    }

    /// Whether any row is soft and present.
    pub fn has_soft(&self) -> bool {
        self.rows.iter().any(|r| r.soft && r.present())
    }

    /// `G_{kl}` of `a` and working-set entry `l` (whose `y` is at column `l`): `nₐᵀ y_l`, plus
    /// `1/ρ` when both are the same soft row (the slack's part, soft phase only).
    #[inline]
    fn gram_entry(&self, a: (usize, f64), l: usize, row_l: usize) -> f64 {
        let n = self.n;
        let g = self.normal_dot(a, &self.y[l * n..(l + 1) * n]);
        if a.0 == row_l && self.rows[a.0].soft {
            g + self.inv_rho
        } else {
            g
        }
    }

    /// Puts `y = H⁻¹ n` of `(row, side)` at column `k`.
    fn fill_y<F: HessianSolve>(&mut self, f: &mut F, e: (usize, f64), k: usize) {
        let n = self.n;
        let row = self.rows[e.0];
        let rhs = &mut self.rhs[..n];
        rhs.fill(0.0);
        if row.dense != NONE {
            for (r, a) in rhs
                .iter_mut()
                .zip(&self.dense[row.dense * n..(row.dense + 1) * n])
            {
                *r = e.1 * a;
            }
        } else {
            rhs[row.i] = e.1;
            if row.j != NONE {
                rhs[row.j] = -e.1;
            }
        }
        f.hessian_solve(rhs);
        self.y[k * n..(k + 1) * n].copy_from_slice(rhs);
    }

    /// Appends `entry` to the working set if its normal is independent of the set's; `false`
    /// (and the set unchanged) otherwise. On `false`, `row_g` holds the Gram row of `entry`.
    fn try_add<F: HessianSolve>(&mut self, f: &mut F, entry: (usize, f64)) -> bool {
        let k = self.work.len();
        // More hard rows than variables cannot be independent (soft ones are, softened).
        let full = k == self.cap || (self.inv_rho == 0.0 && k == self.n);
        if full {
            for l in 0..k {
                self.row_g[l] = self.gram_entry(entry, l, self.work[l].0);
            }
            return false;
        }
        self.fill_y(f, entry, k);
        let cap = self.cap;
        for l in 0..k {
            self.row_g[l] = self.gram_entry(entry, l, self.work[l].0);
        }
        let diag = self.gram_entry(entry, k, entry.0);
        // Forward substitution L l = g for the new row of the factor.
        let mut sq = 0.0;
        for l in 0..k {
            let acc = self.row_g[l]
                - dot(
                    &self.chol[l * cap..l * cap + l],
                    &self.chol[k * cap..k * cap + l],
                );
            let v = acc / self.chol[l * cap + l];
            self.chol[k * cap + l] = v;
            sq += v * v;
        }
        let d2 = diag - sq;
        if d2.is_nan() || d2 <= 1e-12 * diag {
            return false;
        }
        self.chol[k * cap + k] = d2.sqrt();
        self.lam[k] = 0.0;
        self.work.push(entry);
        self.in_work[entry.0] = true;
        true
    }

    /// Drops working-set entry `k` (its multiplier must be zero): the later entries move up
    /// one place and the factor's trailing block is made triangular again by Givens rotations
    /// on column pairs `(c, c + 1)`, O((K − k)²).
    fn remove(&mut self, k: usize) {
        let (stride, cap) = (self.n, self.cap);
        let kk = self.work.len();
        self.in_work[self.work[k].0] = false;
        self.work.remove(k);
        for l in k..kk - 1 {
            self.lam[l] = self.lam[l + 1];
        }
        self.y
            .copy_within((k + 1) * stride..kk * stride, k * stride);
        // Rows k+1..K of L move up one; row r (new index) has entries 0..=r+1.
        for r in k..kk - 1 {
            let (dst, src) = (r * cap, (r + 1) * cap);
            self.chol.copy_within(src..src + r + 2, dst);
        }
        for c in k..kk - 1 {
            let a = self.chol[c * cap + c];
            let b = self.chol[c * cap + c + 1];
            let h = a.hypot(b);
            let (cs, sn) = if h > 0.0 { (a / h, b / h) } else { (1.0, 0.0) };
            self.chol[c * cap + c] = h;
            self.chol[c * cap + c + 1] = 0.0;
            for r in c + 1..kk - 1 {
                let x = self.chol[r * cap + c];
                let y = self.chol[r * cap + c + 1];
                self.chol[r * cap + c] = cs * x + sn * y;
                self.chol[r * cap + c + 1] = cs * y - sn * x;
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

    /// One step of iterative refinement of the optimum's multipliers: the working-set rows'
    /// residuals `r = N_W z − σ − b_W` (zero in exact arithmetic; `u = u* − Σλy` cancels large
    /// terms when the multipliers are large, as in the soft phase), `δλ = G⁻¹ r`, `λ ← λ + δλ`,
    /// `z ← z − Σ δλ_k y_k`; kept only where it shrinks the largest residual.
    fn refine(&mut self) {
        let (k, cap) = (self.work.len(), self.cap);
        if k == 0 {
            return;
        }
        let residuals = |qp: &Self, out: &mut [f64]| {
            let mut worst = 0.0f64;
            for (l, o) in out.iter_mut().enumerate().take(k) {
                let e = qp.work[l];
                let sigma = if qp.rows[e.0].soft {
                    qp.lam[l] * qp.inv_rho
                } else {
                    0.0
                };
                *o = qp.normal_dot(e, &qp.z) - sigma - e.1 * qp.rows[e.0].bound(e.1);
                worst = worst.max(o.abs());
            }
            worst
        };
        let mut r = std::mem::take(&mut self.lam_star);
        let before = residuals(self, &mut r);
        if before == 0.0 {
            self.lam_star = r;
            return;
        }
        Self::gram_solve(&self.chol, cap, k, &mut r);
        if !r[..k].iter().all(|v| v.is_finite()) {
            self.lam_star = r;
            return;
        }
        self.rhs.copy_from_slice(&self.z);
        // The correction is small: z − Σ δλ_k y_k adds no cancellation of its own.
        let n = self.n;
        for l in 0..k {
            self.lam[l] += r[l];
            axpy(-r[l], &self.y[l * n..(l + 1) * n], &mut self.z);
        }
        self.dir[..k].copy_from_slice(&r[..k]);
        let after = residuals(self, &mut r);
        // No gain (or a non-finite iterate, which `max` would hide): back to the optimum.
        if after >= before || !self.z.iter().all(|v| v.is_finite()) {
            for l in 0..k {
                self.lam[l] -= self.dir[l];
            }
            self.z.copy_from_slice(&self.rhs);
        }
        self.lam_star = r;
    }

    /// `z = z* − Σ λ_k y_k`.
    fn primal(&mut self) {
        let n = self.n;
        self.z.copy_from_slice(&self.z_unc);
        for k in 0..self.work.len() {
            axpy(-self.lam[k], &self.y[k * n..(k + 1) * n], &mut self.z);
        }
    }

    /// Minimises the criterion whose factor is `f` and unconstrained minimiser is `u_unc`
    /// under the rows set by [`QpWorkspace::rows_mut`], every row hard, warm-started from the
    /// last working set (see [`QpWorkspace::set_warm_start`]). Writes the minimiser to `u`.
    pub fn solve<F: HessianSolve>(&mut self, f: &mut F, u_unc: &[f64], u: &mut [f64]) -> QpStatus {
        self.iterations = 0;
        self.warm.clear();
        self.warm.extend_from_slice(&self.last);
        self.inv_rho = 0.0;
        self.z_unc.copy_from_slice(u_unc);
        let st = self.run(f);
        u.copy_from_slice(&self.z);
        st
    }

    /// The soft phase (§2.12): minimises `½uᵀHu − gᵀu + ½ρ Σ σ_r²` with every soft row `r`
    /// relaxed to `s·aᵀu − σ_r ≤ s·b_s` (the hard rows as they are), warm-started like the
    /// [`solve`] before it in the same step. Writes the minimiser's `u`.
    ///
    /// [`solve`]: QpWorkspace::solve
    pub fn solve_soft<F: HessianSolve>(
        &mut self,
        f: &mut F,
        rho: f64,
        u_unc: &[f64],
        u: &mut [f64],
    ) -> QpStatus {
        self.last.clear();
        self.last.extend_from_slice(&self.warm);
        self.inv_rho = 1.0 / rho;
        self.z_unc.copy_from_slice(u_unc);
        let st = self.run(f);
        u.copy_from_slice(&self.z);
        st
    }

    /// The dual active-set iteration of the current phase from `z_unc`; leaves the iterate in
    /// `z` and the working set in `last`.
    fn run<F: HessianSolve>(&mut self, f: &mut F) -> QpStatus {
        for &(r, _) in &self.work {
            self.in_work[r] = false;
        }
        self.work.clear();
        self.z.copy_from_slice(&self.z_unc);
        // Rows are met to a tolerance relative to the size of `u*` (the rounding of `aᵀu` is).
        let n = self.n;
        let scale = self.z_unc.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        self.live.clear();
        for (r, row) in self.rows.iter().enumerate() {
            if !row.present() {
                continue;
            }
            self.live.push(r);
            let an: f64 = if row.dense != NONE {
                self.dense[row.dense * n..(row.dense + 1) * n]
                    .iter()
                    .map(|v| v.abs())
                    .sum()
            } else if row.j == NONE {
                1.0
            } else {
                2.0
            };
            let tol = |b: f64| PRIMAL_TOL * (1.0 + b.abs() + an * scale);
            self.tol[2 * r] = tol(row.lo);
            self.tol[2 * r + 1] = tol(row.hi);
        }
        if self.most_violated().is_none() {
            self.last.clear();
            return QpStatus::Optimal;
        }
        // Equality rows (`lo = hi`: the hold rows, a stage-0 point) first, never dropped: their
        // multipliers are free in sign (the side is +1 by convention). Then the warm start: the
        // last working set, shifted, with zero multipliers (dual feasible).
        for idx in 0..self.live.len() {
            let r = self.live[idx];
            if self.is_eq(r) && !self.in_work[r] {
                self.try_add(f, (r, 1.0));
            }
        }
        for e in 0..self.last.len() {
            let (r, s) = self.last[e];
            if self.rows[r].bound(s).is_finite() && !self.in_work[r] && !self.is_eq(r) {
                self.try_add(f, (r, s));
            }
        }
        let cap = self.cap;
        let mut iters = 0;
        let mut last_swap = (NONE, NONE);
        let status = loop {
            if iters >= self.max_iter {
                break self.settle();
            }
            iters += 1;
            let k = self.work.len();
            for l in 0..k {
                let e = self.work[l];
                self.lam_star[l] =
                    self.normal_dot(e, &self.z_unc) - e.1 * self.rows[e.0].bound(e.1);
            }
            Self::gram_solve(&self.chol, cap, k, &mut self.lam_star);
            let dual_feasible =
                (0..k).all(|l| self.lam_star[l] >= 0.0 || self.is_eq(self.work[l].0));
            if dual_feasible {
                self.lam[..k].copy_from_slice(&self.lam_star[..k]);
                self.primal();
                let Some(entry) = self.most_violated() else {
                    // Met; but a factor spoilt by near-dependent rows leaves working-set rows
                    // violated: not an optimum.
                    break self.settle();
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
                    if p < 0.0 && !self.is_eq(self.work[l].0) {
                        let ratio = self.lam[l] / -p;
                        if ratio < t {
                            t = ratio;
                            block = Some(l);
                        }
                    }
                }
                let Some(b) = block else {
                    break QpStatus::Infeasible;
                };
                // Degenerate cycling: a swap that undoes the one before it (the row that just
                // left is violated to rounding only). The iterate is what it will stay.
                let swap = (entry.0, self.work[b].0);
                if swap == (last_swap.1, last_swap.0) {
                    break self.settle();
                }
                last_swap = swap;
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
                    if self.lam_star[l] < 0.0 && !self.is_eq(self.work[l].0) {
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
        self.iterations += iters;
        if status != QpStatus::Optimal {
            self.primal();
        } else {
            self.refine();
            // An active bound on one input holds exactly, not to rounding.
            for &(r, s) in &self.work {
                let row = self.rows[r];
                if row.j == NONE && row.dense == NONE {
                    self.z[row.i] = row.bound(s);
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
        let mut qp = QpWorkspace::new(n, n, 0, 50);
        for (i, r) in qp.rows_mut().iter_mut().enumerate() {
            *r = Row::single(i, -1.0, 1.0);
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
        let mut qp = QpWorkspace::new(n, 3, 0, 50);
        let rows = qp.rows_mut();
        let inf = f64::INFINITY;
        rows[0] = Row::single(0, -inf, 0.0);
        rows[1] = Row::single(1, -inf, 0.0);
        rows[2] = Row::diff(0, 1, 1.0, inf);
        let mut u = [0.0; 2];
        let st = qp.solve(&mut f, &u_unc, &mut u);
        assert_eq!(st, QpStatus::Optimal);
        assert!(u[0].abs() < 1e-12 && (u[1] + 1.0).abs() < 1e-12, "{u:?}");
        let mut act: Vec<_> = qp.active().iter().map(|a| a.0).collect();
        act.sort();
        assert_eq!(act, vec![0, 2]);
    }

    /// A small deterministic generator (no dependency): xorshift64*, uniform in (−1, 1).
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let v = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11;
            2.0 * (v as f64 / (1u64 << 53) as f64) - 1.0
        }
    }

    /// A random SPD `H = MᵀM + 0.1 I` (n × n, row-major).
    fn random_spd(rng: &mut Rng, n: usize) -> Vec<f64> {
        let m: Vec<f64> = (0..n * n).map(|_| rng.next()).collect();
        let mut h = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                h[i * n + j] = (0..n).map(|k| m[k * n + i] * m[k * n + j]).sum::<f64>();
            }
            h[i * n + i] += 0.1;
        }
        h
    }

    /// Random rows: a third single inputs, a third differences, a third dense (soft).
    fn random_rows(rng: &mut Rng, qp: &mut QpWorkspace, n: usize, centre: &[f64], width: f64) {
        let m = qp.rows().len();
        let (rows, dense) = qp.rows_dense_mut();
        let mut nd = 0;
        for (r, row) in rows.iter_mut().enumerate().take(m) {
            let pick = |v: f64| ((v + 1.0) * 0.5 * n as f64) as usize % n;
            let (i, j) = (pick(rng.next()), pick(rng.next()));
            *row = match r % 3 {
                0 => Row::single(i, 0.0, 0.0),
                1 if i != j => Row::diff(i, j, 0.0, 0.0),
                _ => {
                    for v in &mut dense[nd * n..(nd + 1) * n] {
                        *v = rng.next();
                    }
                    nd += 1;
                    Row::dense(nd - 1, 0.0, 0.0)
                }
            };
        }
        // Bounds around the value at `centre`, one side at a time (−width, +width) or both.
        for r in 0..m {
            let v = qp.value(r, centre);
            let (lo, hi) = (
                v - width * (0.1 + rng.next().abs()),
                v + width * (0.1 + rng.next().abs()),
            );
            let side = rng.next();
            let row = &mut qp.rows_mut()[r];
            row.lo = if side < 0.3 {
                lo
            } else if side < 0.6 {
                f64::NEG_INFINITY
            } else {
                lo
            };
            row.hi = if side > -0.3 && side < 0.3 {
                f64::INFINITY
            } else {
                hi
            };
            if r % 7 == 6 {
                // An equality through the feasible centre (a hold row, a stage-0 point).
                (row.lo, row.hi) = (v, v);
            }
        }
    }

    /// The KKT residuals of `(u, active, λ)` for `½uᵀHu − gᵀu`, slack `λ/ρ` on soft rows when
    /// `rho` is given: stationarity, the largest violation (less slack), the most negative λ.
    fn kkt(h: &[f64], g: &[f64], qp: &QpWorkspace, u: &[f64], rho: Option<f64>) -> (f64, f64, f64) {
        let n = g.len();
        let mut grad: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|j| h[i * n + j] * u[j]).sum::<f64>() - g[i])
            .collect();
        let mut slack = vec![0.0; qp.rows().len()];
        for (&(r, s), &l) in qp.active().iter().zip(qp.multipliers()) {
            let mut e = vec![0.0; n];
            e[0] = 0.0;
            for (i, ei) in e.iter_mut().enumerate() {
                let mut unit = vec![0.0; n];
                unit[i] = 1.0;
                *ei = qp.value(r, &unit);
            }
            for i in 0..n {
                grad[i] += l * s * e[i];
            }
            if let (Some(rho), true) = (rho, qp.rows()[r].soft) {
                slack[r] = l / rho;
            }
        }
        let stat = grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let viol = (0..qp.rows().len())
            .map(|r| {
                let v = qp.value(r, u);
                let row = qp.rows()[r];
                (v - row.hi - slack[r]).max(row.lo - v - slack[r])
            })
            .fold(0.0f64, f64::max);
        // Equalities (lo = hi) have multipliers free in sign.
        let neg = qp
            .active()
            .iter()
            .zip(qp.multipliers())
            .filter(|((r, _), _)| qp.rows()[*r].lo != qp.rows()[*r].hi)
            .fold(0.0f64, |m, (_, &l)| m.min(l));
        (stat, viol, neg)
    }

    #[test]
    fn random_feasible_problems_meet_the_kkt_conditions() {
        // Rows built around a known feasible point, so every problem is feasible; removals
        // (Givens downdates) happen along the way. The KKT conditions are the oracle.
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut removals = 0;
        for case in 0..300 {
            let n = 2 + case % 9;
            let m = 3 + (case * 7) % 25;
            let h = random_spd(&mut rng, n);
            let g: Vec<f64> = (0..n).map(|_| 3.0 * rng.next()).collect();
            let mut f = Dense(h.clone(), n);
            let mut u_unc = g.clone();
            f.hessian_solve(&mut u_unc);
            let centre: Vec<f64> = (0..n).map(|_| 0.3 * rng.next()).collect();
            let mut qp = QpWorkspace::new(n, m, m, 20 * n + 50);
            random_rows(&mut rng, &mut qp, n, &centre, 0.5);
            let mut u = vec![0.0; n];
            let st = qp.solve(&mut f, &u_unc, &mut u);
            assert_eq!(st, QpStatus::Optimal, "case {case}");
            let (stat, viol, neg) = kkt(&h, &g, &qp, &u, None);
            assert!(
                stat < 1e-9 && viol < 1e-9 && neg >= 0.0,
                "case {case}: {stat:e} {viol:e} {neg:e}"
            );
            removals += qp.iterations().saturating_sub(qp.active().len());
        }
        assert!(removals > 50, "too few removals exercised: {removals}");
    }

    #[test]
    fn contradictory_rows_are_infeasible_and_the_soft_phase_meets_its_kkt_conditions() {
        // Two dense rows with the same normal and disjoint intervals admit no point.
        let mut rng = Rng(0x1234_5678_9abc_def1);
        let mut detected = 0;
        for case in 0..100 {
            let n = 2 + case % 6;
            let h = random_spd(&mut rng, n);
            let g: Vec<f64> = (0..n).map(|_| rng.next()).collect();
            let mut f = Dense(h.clone(), n);
            let mut u_unc = g.clone();
            f.hessian_solve(&mut u_unc);
            let mut qp = QpWorkspace::new(n, 3, 2, 20 * n + 50);
            {
                let (rows, dense) = qp.rows_dense_mut();
                for v in dense[..n].iter_mut() {
                    *v = rng.next();
                }
                let (a0, a1) = dense.split_at_mut(n);
                a1.copy_from_slice(a0);
                rows[0] = Row::dense(0, 1.0, 2.0);
                rows[1] = Row::dense(1, -2.0, -1.0);
                rows[2] = Row::single(0, -0.5, 0.5);
            }
            let mut u = vec![0.0; n];
            // Never an optimum; mostly the unbounded dual direction, else a stop (either sends
            // the controller to the soft phase).
            let st = qp.solve(&mut f, &u_unc, &mut u);
            assert_ne!(st, QpStatus::Optimal, "case {case}");
            detected += usize::from(st == QpStatus::Infeasible);
            let rho = 10.0;
            assert_eq!(
                qp.solve_soft(&mut f, rho, &u_unc, &mut u),
                QpStatus::Optimal
            );
            let (stat, viol, neg) = kkt(&h, &g, &qp, &u, Some(rho));
            assert!(
                stat < 1e-9 && viol < 1e-9 && neg >= 0.0,
                "case {case}: {stat:e} {viol:e} {neg:e}"
            );
            // The two rows share the violation 1 (the gap between them is 2): by symmetry of
            // the squared slacks each gives way by at least part of it, and aᵀu lies between.
            let v = qp.value(0, &u);
            assert!((-1.0..=1.0).contains(&v), "case {case}: aᵀu = {v}");
            assert!(qp.soft_violation(&u) >= 1.0 - 1e-9);
        }
        assert!(
            detected >= 90,
            "infeasibility detected in {detected} of 100"
        );
    }
}
