//! Prediction matrices of DESIGN §2.2: `ŷ = f + G u` with `f = Φ x_k`,
//! `Φ = [CA; CA²; …; CA^N]` and `G` block lower-triangular, block `(i, j) = C A^{i-j} B`.

use faer::linalg::matmul::matmul;
use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, MatMut, MatRef, Par};

/// `dst = lhs · rhs` for the small matrices of one step (plain loops: faer's dispatch costs more
/// than the arithmetic at these sizes).
#[inline]
pub(crate) fn mul(dst: MatMut<'_, f64>, lhs: MatRef<'_, f64>, rhs: MatRef<'_, f64>) {
    gemm(dst, lhs, rhs, 1.0, false);
}

/// `dst = [dst +] alpha · lhs · rhs` with column-slice kernels when `lhs` or `lhsᵀ` is
/// column-major (every matrix of a step is); faer's `matmul` for large or strided operands.
fn gemm(
    mut dst: MatMut<'_, f64>,
    lhs: MatRef<'_, f64>,
    rhs: MatRef<'_, f64>,
    alpha: f64,
    add: bool,
) {
    let (m, k, n) = (lhs.nrows(), lhs.ncols(), rhs.ncols());
    assert!(dst.nrows() == m && dst.ncols() == n && rhs.nrows() == k);
    let small = m * k * n <= 32 * 32 * 32;
    if let (true, Some(rhs), Some(mut dst)) = (
        small,
        rhs.try_as_col_major(),
        dst.rb_mut().try_as_col_major_mut(),
    ) {
        if let Some(lhs) = lhs.try_as_col_major() {
            // dst[:, j] (+)= Σ_p lhs[:, p] · alpha rhs[p, j]
            for j in 0..n {
                let r = rhs.col(j).as_slice();
                let d = dst.rb_mut().col_mut(j).as_slice_mut();
                if !add {
                    d.fill(0.0);
                }
                for (p, &rp) in r.iter().enumerate() {
                    let b = alpha * rp;
                    let l = lhs.col(p).as_slice();
                    for (di, li) in d.iter_mut().zip(l) {
                        *di += li * b;
                    }
                }
            }
            return;
        }
        if let Some(lt) = lhs.transpose().try_as_col_major() {
            // dst[i, j] (+)= alpha · lhsᵀ[:, i] · rhs[:, j]
            for j in 0..n {
                let r = rhs.col(j).as_slice();
                let d = dst.rb_mut().col_mut(j).as_slice_mut();
                for (i, di) in d.iter_mut().enumerate() {
                    let l = lt.col(i).as_slice();
                    let dot = crate::linalg::kernels::dot(l, r);
                    *di = if add { *di + alpha * dot } else { alpha * dot };
                }
            }
            return;
        }
    }
    let acc = if add { Accum::Add } else { Accum::Replace };
    matmul(dst, acc, lhs, rhs, alpha, Par::Seq);
}

/// Owned buffers for `Φ`, `G` and, with a terminal weight, `A^N` and `Γ = [A^{N-1}B, …, B]`.
#[derive(Clone, Debug)]
pub struct Prediction {
    /// `Φ` (N·ny × nx), so that `f = Φ x_k`.
    pub phi: Mat<f64>,
    /// Markov parameters `C A^j B`, j = 0..N-1, stacked (N·ny × nu).
    pub markov: Mat<f64>,
    /// `A^N` (nx × nx); built only when `terminal` is set.
    pub a_pow_n: Mat<f64>,
    /// `Γ` (nx × N·nu), `x_{k+N} = A^N x_k + Γ u`; built only when `terminal` is set.
    pub gamma: Mat<f64>,
    /// Whether the terminal maps are built.
    pub terminal: bool,
    horizon: usize,
    tmp: Mat<f64>,
}

impl Prediction {
    /// Allocates the buffers for the given sizes.
    pub fn new(nx: usize, nu: usize, ny: usize, horizon: usize, terminal: bool) -> Self {
        let (tn, tnu) = if terminal { (nx, horizon * nu) } else { (0, 0) };
        Self {
            phi: Mat::zeros(horizon * ny, nx),
            markov: Mat::zeros(horizon * ny, nu),
            a_pow_n: Mat::zeros(tn, tn),
            gamma: Mat::zeros(tn, tnu),
            terminal,
            horizon,
            tmp: Mat::zeros(tn, tn.max(nu)),
        }
    }

    /// Horizon `N` these buffers were sized for.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Fills `Φ` and the Markov parameters (and the terminal maps) from `A`, `B`, `C`;
    /// `G` itself only on request ([`Prediction::dense_g`]).
    pub fn build(&mut self, a: MatRef<'_, f64>, b: MatRef<'_, f64>, c: MatRef<'_, f64>) {
        let ny = c.nrows();
        let n = self.horizon();
        // Φ block i = C A^{i+1}; Markov block j = C A^j B.
        mul(self.phi.as_mut().subrows_mut(0, ny), c, a);
        mul(self.markov.as_mut().subrows_mut(0, ny), c, b);
        for i in 1..n {
            let (prev, next) = self.phi.as_mut().split_at_row_mut(i * ny);
            let prev = prev.rb().subrows(prev.nrows() - ny, ny);
            mul(next.subrows_mut(0, ny), prev, a);
            let prev_phi = self.phi.as_ref().subrows((i - 1) * ny, ny);
            mul(self.markov.as_mut().subrows_mut(i * ny, ny), prev_phi, b);
        }
        if self.terminal {
            self.build_terminal(a, b);
        }
    }

    /// The dense `G` (N·ny × N·nu) from the Markov parameters: block `(i, j) = C A^{i-j} B`
    /// for `i ≥ j`, zero above. The solvers read the Markov parameters directly, so the hot
    /// step never forms `G`; this allocates and is meant for inspection and tests.
    pub fn dense_g(&self) -> Mat<f64> {
        let n = self.horizon;
        let nu = self.markov.ncols();
        let ny = self.markov.nrows().checked_div(n).unwrap_or(0);
        Mat::from_fn(n * ny, n * nu, |r, c| {
            let (i, j) = (r / ny, c / nu);
            if i >= j {
                self.markov[((i - j) * ny + r % ny, c % nu)]
            } else {
                0.0
            }
        })
    }

    fn build_terminal(&mut self, a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
        let nx = a.nrows();
        let nu = b.ncols();
        let n = self.horizon();
        // Γ block j = A^{N-1-j} B, filled from the right: B, AB, A²B, …
        self.gamma
            .as_mut()
            .subcols_mut((n - 1) * nu, nu)
            .copy_from(b);
        for j in (0..n - 1).rev() {
            let (left, right) = self.gamma.as_mut().split_at_col_mut((j + 1) * nu);
            mul(left.subcols_mut(j * nu, nu), a, right.rb().subcols(0, nu));
        }
        self.a_pow_n.copy_from(a);
        for _ in 1..n {
            mul(
                self.tmp.as_mut().subcols_mut(0, nx),
                a,
                self.a_pow_n.as_ref(),
            );
            self.a_pow_n.copy_from(self.tmp.as_ref().subcols(0, nx));
        }
    }

    /// Writes the free response `f = Φ x` (N·ny).
    pub fn free_response(&self, x: &[f64], f: &mut [f64]) {
        let nx = self.phi.ncols();
        for (r, fr) in f.iter_mut().enumerate() {
            let mut acc = 0.0;
            for j in 0..nx {
                acc += self.phi[(r, j)] * x[j];
            }
            *fr = acc;
        }
    }
}
