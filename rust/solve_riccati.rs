//! LQ / dynamic-programming solve of DESIGN §2.5: the criterion of §2.3 minimised by a backward
//! Riccati recursion with affine tracking term, terminal `S_N = Qf` (default zero loss).
//!
//! With `P = CᵀQyC + S_{i+1}`, `p = CᵀQy w_{i+1} + s_{i+1}` and `H = Qu + BᵀPB`:
//! `u_i = −K_i x_i + k_i`, `K_i = H⁻¹BᵀPA`, `k_i = H⁻¹Bᵀp`,
//! `S_i = AᵀPA − (BᵀPA)ᵀK_i`, `s_i = Aᵀp − (BᵀPA)ᵀk_i`. Cost O(N).

use faer::dyn_stack::StackReq;
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::linalg::cholesky::llt::{factor as llt_factor, solve as llt_solve};
use faer::prelude::ReborrowMut;
use faer::{Mat, MatRef, Par};

use crate::error::{Error, Result};
use crate::predict::{mul, mul_add};
use crate::scratch::Scratch;

/// Workspace of the backward recursion and the forward roll-out; sized once.
#[derive(Clone, Debug)]
pub struct RiccatiWorkspace {
    qcc: Mat<f64>,
    cq: Mat<f64>,
    s: Mat<f64>,
    sv: Mat<f64>,
    p: Mat<f64>,
    pv: Mat<f64>,
    pa: Mat<f64>,
    pb: Mat<f64>,
    h: Mat<f64>,
    rhs: Mat<f64>,
    gains: Mat<f64>,
    xi: Mat<f64>,
    xn: Mat<f64>,
    mem: Scratch,
    dims: (usize, usize, usize, usize),
}

impl RiccatiWorkspace {
    /// Allocates the workspace for `nx`, `nu`, `ny` and horizon `n`.
    pub fn new(nx: usize, nu: usize, ny: usize, n: usize) -> Self {
        let req = StackReq::any_of(&[
            llt_factor::cholesky_in_place_scratch::<f64>(nu, Par::Seq, Default::default()),
            llt_solve::solve_in_place_scratch::<f64>(nu, nx + 1, Par::Seq),
        ]);
        Self {
            qcc: Mat::zeros(nx, nx),
            cq: Mat::zeros(nx, ny),
            s: Mat::zeros(nx, nx),
            sv: Mat::zeros(nx, 1),
            p: Mat::zeros(nx, nx),
            pv: Mat::zeros(nx, 1),
            pa: Mat::zeros(nx, nx),
            pb: Mat::zeros(nx, nu),
            h: Mat::zeros(nu, nu),
            rhs: Mat::zeros(nu, nx + 1),
            gains: Mat::zeros(n * nu, nx + 1),
            xi: Mat::zeros(nx, 1),
            xn: Mat::zeros(nx, 1),
            mem: Scratch::new(req),
            dims: (nx, nu, ny, n),
        }
    }

    /// Solves for the whole input sequence `u` (N·nu) given the frozen model, quadratic weights,
    /// reference `w` (N·ny, step-major) and current state `x`.
    pub fn solve(
        &mut self,
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        c: MatRef<'_, f64>,
        qy: MatRef<'_, f64>,
        qu: MatRef<'_, f64>,
        qf: Option<MatRef<'_, f64>>,
        w: &[f64],
        x: &[f64],
        u: &mut [f64],
    ) -> Result<()> {
        let (nx, nu, ny, n) = self.dims;
        // CᵀQy and CᵀQyC, once per solve.
        mul(self.cq.as_mut(), c.transpose(), qy);
        mul(self.qcc.as_mut(), self.cq.as_ref(), c);
        match qf {
            Some(qf) => self.s.copy_from(qf),
            None => self.s.fill(0.0),
        }
        self.sv.fill(0.0);
        for i in (0..n).rev() {
            // P = CᵀQyC + S, p = CᵀQy w_{i+1} + s
            for jj in 0..nx {
                for ii in 0..nx {
                    self.p[(ii, jj)] = self.qcc[(ii, jj)] + self.s[(ii, jj)];
                }
            }
            for ii in 0..nx {
                let mut acc = self.sv[(ii, 0)];
                for r in 0..ny {
                    acc += self.cq[(ii, r)] * w[i * ny + r];
                }
                self.pv[(ii, 0)] = acc;
            }
            mul(self.pa.as_mut(), self.p.as_ref(), a);
            mul(self.pb.as_mut(), self.p.as_ref(), b);
            // H = Qu + BᵀPB
            self.h.copy_from(qu);
            mul_add(self.h.as_mut(), b.transpose(), self.pb.as_ref(), 1.0);
            // rhs = [BᵀPA, Bᵀp]
            mul(
                self.rhs.as_mut().subcols_mut(0, nx),
                b.transpose(),
                self.pa.as_ref(),
            );
            mul(
                self.rhs.as_mut().subcols_mut(nx, 1),
                b.transpose(),
                self.pv.as_ref(),
            );
            // S_i and s_i need BᵀPA before it is overwritten by K: Aᵀ(PA) first.
            mul(self.s.as_mut(), a.transpose(), self.pa.as_ref());
            mul(self.sv.as_mut(), a.transpose(), self.pv.as_ref());
            let mut gi = self.gains.as_mut().subrows_mut(i * nu, nu);
            gi.copy_from(self.rhs.as_ref());
            let stack = self.mem.stack();
            llt_factor::cholesky_in_place(
                self.h.as_mut(),
                LltRegularization::default(),
                Par::Seq,
                stack,
                Default::default(),
            )
            .map_err(|_| Error::Numerical("Riccati: Qu + BᵀPB is not positive definite"))?;
            let stack = self.mem.stack();
            llt_solve::solve_in_place(self.h.as_ref(), gi.rb_mut(), Par::Seq, stack);
            // S -= (BᵀPA)ᵀ K, s -= (BᵀPA)ᵀ k
            let gi = self.gains.as_ref().subrows(i * nu, nu);
            mul_add(
                self.s.as_mut(),
                self.rhs.as_ref().subcols(0, nx).transpose(),
                gi.subcols(0, nx),
                -1.0,
            );
            mul_add(
                self.sv.as_mut(),
                self.rhs.as_ref().subcols(0, nx).transpose(),
                gi.subcols(nx, 1),
                -1.0,
            );
            // keep S exactly symmetric
            for jj in 0..nx {
                for ii in 0..jj {
                    let v = 0.5 * (self.s[(ii, jj)] + self.s[(jj, ii)]);
                    self.s[(ii, jj)] = v;
                    self.s[(jj, ii)] = v;
                }
            }
        }
        // Roll forward: u_i = −K_i x_i + k_i, x_{i+1} = A x_i + B u_i.
        for r in 0..nx {
            self.xi[(r, 0)] = x[r];
        }
        for i in 0..n {
            for q in 0..nu {
                let row = i * nu + q;
                let mut acc = self.gains[(row, nx)];
                for r in 0..nx {
                    acc -= self.gains[(row, r)] * self.xi[(r, 0)];
                }
                u[row] = acc;
            }
            if i + 1 < n {
                mul(self.xn.as_mut(), a, self.xi.as_ref());
                for r in 0..nx {
                    let mut acc = self.xn[(r, 0)];
                    for q in 0..nu {
                        acc += b[(r, q)] * u[i * nu + q];
                    }
                    self.xi[(r, 0)] = acc;
                }
            }
        }
        if u.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(Error::Numerical(
                "Riccati solve produced a non-finite input",
            ))
        }
    }
}
