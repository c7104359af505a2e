//! One-shot solve of DESIGN §2.4: minimise
//! `‖[(I_N⊗Sy) G; I_N⊗Su; Sf Γ] u − [(I_N⊗Sy)(w − f); 0; −Sf A^N x]‖²`
//! by an in-place Householder QR (faer) and a triangular back-substitution.

use faer::dyn_stack::StackReq;
use faer::linalg::qr::no_pivoting::{factor, solve};
use faer::prelude::ReborrowMut;
use faer::{Mat, MatRef, Par};

use crate::error::{Error, Result};
use crate::predict::{mul, Prediction};
use crate::scratch::Scratch;

/// Workspace of the stacked least-squares problem; sized once, reused every step.
#[derive(Clone, Debug)]
pub struct QrWorkspace {
    stacked: Mat<f64>,
    rhs: Mat<f64>,
    q_coeff: Mat<f64>,
    sy_markov: Mat<f64>,
    sf_gamma: Mat<f64>,
    mem: Scratch,
    dims: (usize, usize, usize, usize, bool),
}

impl QrWorkspace {
    /// Allocates the workspace for `nx`, `nu`, `ny`, horizon `n`, with or without terminal rows.
    pub fn new(nx: usize, nu: usize, ny: usize, n: usize, terminal: bool) -> Self {
        let rows = n * ny + n * nu + if terminal { nx } else { 0 };
        let cols = n * nu;
        let bs = factor::recommended_block_size::<f64>(rows, cols);
        let req = StackReq::any_of(&[
            factor::qr_in_place_scratch::<f64>(rows, cols, bs, Par::Seq, Default::default()),
            solve::solve_lstsq_in_place_scratch::<f64>(rows, cols, bs, 1, Par::Seq),
        ]);
        Self {
            stacked: Mat::zeros(rows, cols),
            rhs: Mat::zeros(rows, 1),
            q_coeff: Mat::zeros(bs, cols),
            sy_markov: Mat::zeros(n * ny, nu),
            sf_gamma: Mat::zeros(if terminal { nx } else { 0 }, cols),
            mem: Scratch::new(req),
            dims: (nx, nu, ny, n, terminal),
        }
    }

    /// Solves for the whole input sequence `u` (N·nu) from the built prediction, the free
    /// response `f`, the reference `w` (both N·ny, step-major), the factors `Sy`, `Su` and,
    /// with a terminal weight, `Sf` and the current state `x`.
    pub fn solve(
        &mut self,
        pred: &Prediction,
        f: &[f64],
        w: &[f64],
        sy: MatRef<'_, f64>,
        su: MatRef<'_, f64>,
        terminal: Option<(MatRef<'_, f64>, &[f64])>,
        u: &mut [f64],
    ) -> Result<()> {
        let (nx, nu, ny, n, has_terminal) = self.dims;
        let top = n * ny;
        let mid = n * nu;
        // (I⊗Sy) G: block (i, j) = Sy · C A^{i-j} B.
        for i in 0..n {
            mul(
                self.sy_markov.as_mut().subrows_mut(i * ny, ny),
                sy,
                pred.markov.as_ref().subrows(i * ny, ny),
            );
        }
        let mut m = self.stacked.as_mut();
        m.fill(0.0);
        for j in 0..n {
            for i in j..n {
                m.rb_mut()
                    .submatrix_mut(i * ny, j * nu, ny, nu)
                    .copy_from(self.sy_markov.as_ref().subrows((i - j) * ny, ny));
            }
            m.rb_mut()
                .submatrix_mut(top + j * nu, j * nu, nu, nu)
                .copy_from(su);
        }
        // rhs: (I⊗Sy)(w − f), then zeros.
        let mut rhs = self.rhs.as_mut();
        rhs.fill(0.0);
        for i in 0..n {
            for r in 0..ny {
                let mut acc = 0.0;
                for c in 0..ny {
                    acc += sy[(r, c)] * (w[i * ny + c] - f[i * ny + c]);
                }
                rhs[(i * ny + r, 0)] = acc;
            }
        }
        if has_terminal {
            let (sf, x) = terminal.ok_or(Error::Numerical("terminal weight missing"))?;
            mul(self.sf_gamma.as_mut(), sf, pred.gamma.as_ref());
            m.rb_mut()
                .submatrix_mut(top + mid, 0, nx, mid)
                .copy_from(self.sf_gamma.as_ref());
            // −Sf A^N x
            for r in 0..nx {
                let mut acc = 0.0;
                for c in 0..nx {
                    let mut anx = 0.0;
                    for k in 0..nx {
                        anx += pred.a_pow_n[(c, k)] * x[k];
                    }
                    acc += sf[(r, c)] * anx;
                }
                rhs[(top + mid + r, 0)] = -acc;
            }
        }
        let stack = self.mem.stack();
        factor::qr_in_place(
            self.stacked.as_mut(),
            self.q_coeff.as_mut(),
            Par::Seq,
            stack,
            Default::default(),
        );
        let r = self.stacked.as_ref();
        let mut rmax = 0.0f64;
        let mut rmin = f64::INFINITY;
        for i in 0..mid {
            let d = r[(i, i)].abs();
            rmax = rmax.max(d);
            rmin = rmin.min(d);
        }
        if rmin.is_nan() || rmin <= 1e-14 * rmax || !rmax.is_finite() {
            return Err(Error::Numerical(
                "stacked least-squares matrix is rank deficient; check qu",
            ));
        }
        let stack = self.mem.stack();
        solve::solve_lstsq_in_place(
            r,
            self.q_coeff.as_ref(),
            r,
            self.rhs.as_mut(),
            Par::Seq,
            stack,
        );
        for (i, ui) in u.iter_mut().enumerate() {
            *ui = self.rhs[(i, 0)];
        }
        if u.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(Error::Numerical("QR solve produced a non-finite input"))
        }
    }
}
