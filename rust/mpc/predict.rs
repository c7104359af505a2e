//! Prediction matrices of DESIGN §2.2: `ŷ = f + G u` with `f = Φ x_k`,
//! `Φ = [CA; CA²; …; CA^N]` and `G` block lower-triangular, block `(i, j) = C A^{i-j} B`.

use faer::prelude::Reborrow;
use faer::{Mat, MatRef};

use crate::linalg::kernels::{mat_mul as mul, mat_vec};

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

    /// Fills `Φ` and the Markov parameters (and the terminal maps) from `A`, `B`, `C`; `G`
    /// itself is never formed (the solvers read the Markov parameters).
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
        mat_vec(self.phi.as_ref(), x, f, false);
    }
}
