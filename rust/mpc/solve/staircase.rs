//! One-shot solve of DESIGN §2.4: minimise
//! `‖[(I_N⊗Sy) G; I_N⊗Su; (I_N⊗Sdu) D; Sf Γ] u − [(I_N⊗Sy)(w − f); 0; Sdu u_prev e₁; −Sf A^N x]‖²`
//! by Householder QR and a triangular back-substitution (`D` the difference operator of
//! `Δu_i = u_i − u_{i−1}`, rows present only with a rate weight `Qdu`).
//!
//! The stacked matrix is sparse in a way a dense QR cannot see: `G` is block lower-triangular
//! and `I⊗Su` block-diagonal. Ordering the columns backwards in time (`u_{N-1}` first) and the
//! rows as `[Su; Sy G]` per step, from the last step to the first, gives a staircase profile
//! whose last non-zero row never decreases from one column to the next. Householder reflectors
//! restricted to that profile (plus the dense terminal rows) are therefore exact and cost about
//! a fifth of a dense QR at N = 10. The layout is kept in one column-major faer matrix owned by
//! the workspace; nothing is allocated per step.

use faer::prelude::ReborrowMut;
use faer::{Mat, MatRef};

use crate::error::{numerical, Result};
use crate::linalg::kernels::mat_mul as mul;
use crate::linalg::kernels::{axpy, dot};
use crate::mpc::predict::Prediction;

/// Workspace of the stacked least-squares problem; sized once, reused every step.
#[derive(Clone, Debug)]
pub struct QrWorkspace {
    /// The stacked matrix with the right-hand side as its last column (rows × (N·nu + 1)).
    stacked: Mat<f64>,
    sy_markov: Mat<f64>,
    sf_gamma: Mat<f64>,
    /// Last non-zero row (exclusive) of each column's staircase.
    profile: Vec<usize>,
    /// Scratch of [`QrWorkspace::hessian_solve`].
    tmp: Vec<f64>,
    /// Rows of one step: `nu` (Su), `nu` more with a rate weight (Sdu), `ny` (Sy G).
    group: usize,
    dims: (usize, usize, usize, usize, bool),
}

impl QrWorkspace {
    /// Allocates the workspace for `nx`, `nu`, `ny`, horizon `n`, with or without terminal rows
    /// and rate-weight rows.
    pub fn new(nx: usize, nu: usize, ny: usize, n: usize, terminal: bool, rate: bool) -> Self {
        let group = nu + ny + if rate { nu } else { 0 };
        let stair = n * group;
        let rows = stair + if terminal { nx } else { 0 };
        let cols = n * nu;
        // Column block m (u_{N-1-m}) reaches down to the end of row group m.
        // (A rate row of step jb also touches u_{jb−1}, column block g+1: inside the profile.)
        let profile = (0..cols).map(|c| (c / nu + 1) * group).collect();
        Self {
            stacked: Mat::zeros(rows, cols + 1),
            sy_markov: Mat::zeros(n * ny, nu),
            sf_gamma: Mat::zeros(if terminal { nx } else { 0 }, cols),
            profile,
            tmp: vec![0.0; cols],
            group,
            dims: (nx, nu, ny, n, terminal),
        }
    }

    /// Rows of the stacked system (the workspace's dominant size).
    pub fn rows(&self) -> usize {
        self.stacked.nrows()
    }

    /// Fills the permuted stacked system from the prediction and the weights.
    fn assemble(
        &mut self,
        pred: &Prediction,
        f: &[f64],
        w: &[f64],
        sy: MatRef<'_, f64>,
        su: MatRef<'_, f64>,
        rate: Option<(MatRef<'_, f64>, &[f64])>,
        terminal: Option<(MatRef<'_, f64>, &[f64])>,
    ) -> Result<()> {
        let (nx, nu, ny, n, has_terminal) = self.dims;
        let group = self.group;
        let dr = group - nu - ny;
        let cols = n * nu;
        // Sy · C A^j B, j = 0..N-1.
        for i in 0..n {
            mul(
                self.sy_markov.as_mut().subrows_mut(i * ny, ny),
                sy,
                pred.markov.as_ref().subrows(i * ny, ny),
            );
        }
        let m = &mut self.stacked;
        for c in 0..=cols {
            m.col_mut(c).fill(0.0);
        }
        for g in 0..n {
            // Row group g holds step jb = N-1-g: Su rows for u_jb, Sdu rows for u_jb − u_{jb−1}
            // (with a rate weight), then Sy G rows of ŷ_{jb+1}.
            let jb = n - 1 - g;
            let r0 = g * group;
            for q in 0..nu {
                for p in 0..nu {
                    m[(r0 + p, g * nu + q)] = su[(p, q)];
                }
            }
            if let Some((sdu, u_prev)) = rate {
                let rr = r0 + nu;
                for q in 0..nu {
                    for p in 0..nu {
                        m[(rr + p, g * nu + q)] = sdu[(p, q)];
                        if jb > 0 {
                            m[(rr + p, (g + 1) * nu + q)] = -sdu[(p, q)];
                        }
                    }
                }
                if jb == 0 {
                    for p in 0..nu {
                        m[(rr + p, cols)] = dot_row(sdu, p, u_prev);
                    }
                }
            }
            let r0 = r0 + dr;
            // G block (jb, j) = C A^{jb-j} B for j ≤ jb, placed at column block N-1-j.
            for j in 0..=jb {
                let cb = n - 1 - j;
                let src = (jb - j) * ny;
                for q in 0..nu {
                    for p in 0..ny {
                        m[(r0 + nu + p, cb * nu + q)] = self.sy_markov[(src + p, q)];
                    }
                }
            }
            for p in 0..ny {
                let mut acc = 0.0;
                for c in 0..ny {
                    acc += sy[(p, c)] * (w[jb * ny + c] - f[jb * ny + c]);
                }
                m[(r0 + nu + p, cols)] = acc;
            }
        }
        if has_terminal {
            let (sf, x) =
                terminal.ok_or_else(|| numerical("QR solve", "terminal weight missing"))?;
            let t0 = n * group;
            mul(self.sf_gamma.as_mut(), sf, pred.gamma.as_ref());
            for j in 0..n {
                let cb = n - 1 - j;
                for q in 0..nu {
                    for p in 0..nx {
                        m[(t0 + p, cb * nu + q)] = self.sf_gamma[(p, j * nu + q)];
                    }
                }
            }
            for r in 0..nx {
                let mut acc = 0.0;
                for c in 0..nx {
                    let mut anx = 0.0;
                    for k in 0..nx {
                        anx += pred.a_pow_n[(c, k)] * x[k];
                    }
                    acc += sf[(r, c)] * anx;
                }
                m[(t0 + r, cols)] = -acc;
            }
        }
        Ok(())
    }

    /// Householder QR restricted to the staircase (and terminal rows), applied to the
    /// right-hand side column too; leaves `R` in the upper triangle.
    fn factor(&mut self) -> Result<()> {
        let (_, _, _, n, _) = self.dims;
        let rows = self.stacked.nrows();
        let cols = self.stacked.ncols() - 1;
        let stair = n * self.group;
        let mut rmax = 0.0f64;
        for j in 0..cols {
            let end = self.profile[j];
            let (head, tail) = self.stacked.as_mut().split_at_col_mut(j + 1);
            let v = head
                .col_mut(j)
                .try_as_col_major_mut()
                .unwrap()
                .as_slice_mut();
            // Reflector H = I − τ [1; v] [1; v]ᵀ zeroing rows j+1..end and the terminal rows.
            let alpha = v[j];
            let sq = dot(&v[j + 1..end], &v[j + 1..end]) + dot(&v[stair..rows], &v[stair..rows]);
            if sq == 0.0 {
                rmax = rmax.max(alpha.abs());
                continue;
            }
            let norm = (alpha * alpha + sq).sqrt();
            let beta = if alpha > 0.0 { -norm } else { norm };
            let tau = (beta - alpha) / beta;
            let scale = 1.0 / (alpha - beta);
            v[j + 1..end].iter_mut().for_each(|x| *x *= scale);
            v[stair..rows].iter_mut().for_each(|x| *x *= scale);
            v[j] = beta;
            rmax = rmax.max(norm);
            let v: &[f64] = v;
            let mut tail = tail;
            for k in 0..tail.ncols() {
                let ck = tail
                    .rb_mut()
                    .col_mut(k)
                    .try_as_col_major_mut()
                    .unwrap()
                    .as_slice_mut();
                let t = tau
                    * (ck[j]
                        + dot(&v[j + 1..end], &ck[j + 1..end])
                        + dot(&v[stair..rows], &ck[stair..rows]));
                ck[j] -= t;
                axpy(-t, &v[j + 1..end], &mut ck[j + 1..end]);
                axpy(-t, &v[stair..rows], &mut ck[stair..rows]);
            }
        }
        let mut rmin = f64::INFINITY;
        for j in 0..cols {
            rmin = rmin.min(self.stacked[(j, j)].abs());
        }
        if rmin.is_nan() || rmin <= 1e-14 * rmax || !rmax.is_finite() {
            return Err(numerical(
                "QR solve",
                format!(
                    "the stacked least-squares matrix is rank deficient (min/max |R_ii| = \
                     {rmin:.1e}/{rmax:.1e}); check qu"
                ),
            ));
        }
        Ok(())
    }

    /// Solves for the whole input sequence `u` (N·nu, time order) from the built prediction, the
    /// free response `f`, the reference `w` (both N·ny, step-major), the factors `Sy`, `Su`,
    /// with a rate weight `Sdu` and the previous input `u_{k−1}`, and with a terminal weight
    /// `Sf` and the current state `x`. Leaves the factor for [`QrWorkspace::hessian_solve`].
    pub fn solve(
        &mut self,
        pred: &Prediction,
        f: &[f64],
        w: &[f64],
        sy: MatRef<'_, f64>,
        su: MatRef<'_, f64>,
        rate: Option<(MatRef<'_, f64>, &[f64])>,
        terminal: Option<(MatRef<'_, f64>, &[f64])>,
        u: &mut [f64],
    ) -> Result<()> {
        let (_, nu, _, n, _) = self.dims;
        let cols = n * nu;
        self.assemble(pred, f, w, sy, su, rate, terminal)?;
        self.factor()?;
        // Back-substitution R z = (Qᵀ rhs)[..cols], z in reversed time order.
        let r = &self.stacked;
        for i in (0..cols).rev() {
            let mut acc = r[(i, cols)];
            for k in i + 1..cols {
                acc -= r[(i, k)] * u[k];
            }
            u[i] = acc / r[(i, i)];
        }
        // Undo the column permutation in place: block m ↔ block N-1-m.
        for m in 0..n / 2 {
            let (a, b) = (m * nu, (n - 1 - m) * nu);
            for q in 0..nu {
                u.swap(a + q, b + q);
            }
        }
        if u.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(numerical(
                "QR solve",
                "the solve produced a non-finite input",
            ))
        }
    }
}

/// `Σ_c m[p, c] v[c]`.
fn dot_row(m: MatRef<'_, f64>, p: usize, v: &[f64]) -> f64 {
    (0..m.ncols()).map(|c| m[(p, c)] * v[c]).sum()
}

impl QrWorkspace {
    /// Block `m` of the permuted order holds `u_{N−1−m}`: the same map both ways.
    fn permute(&self, from: &[f64], to: &mut [f64]) {
        let (_, nu, _, n, _) = self.dims;
        for m in 0..n {
            let t = n - 1 - m;
            to[m * nu..(m + 1) * nu].copy_from_slice(&from[t * nu..(t + 1) * nu]);
        }
    }
}

impl crate::mpc::solve::qp::HessianSolve for QrWorkspace {
    /// `H = RᵀR` of the last [`QrWorkspace::solve`]: `Rᵀ` forward from the first non-zero of the
    /// (permuted) right-hand side, then `R` backward.
    fn hessian_solve(&mut self, rhs: &mut [f64]) {
        let cols = self.tmp.len();
        let mut z = std::mem::take(&mut self.tmp);
        self.permute(rhs, &mut z);
        let r = &self.stacked;
        let first = z.iter().position(|&v| v != 0.0).unwrap_or(cols);
        for i in first..cols {
            let col = r.col(i).try_as_col_major().unwrap().as_slice();
            let acc = z[i] - dot(&col[first..i], &z[first..i]);
            z[i] = acc / r[(i, i)];
        }
        for i in (0..cols).rev() {
            let mut acc = z[i];
            for k in i + 1..cols {
                acc -= r[(i, k)] * z[k];
            }
            z[i] = acc / r[(i, i)];
        }
        self.permute(&z, rhs);
        self.tmp = z;
    }
}
