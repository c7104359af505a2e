//! Offset-free tracking (DESIGN §2.11): the disturbance model `d⁺ = d`,
//! `x⁺ = A_k x + B_k u + Bd d`, `y = C x + Cd d`, and the steady-state targets `(x_s, u_s)` a step
//! computes from `A_k, B_k`, `d` and the reference, around which the criterion is solved in
//! deviation variables.

use faer::{Mat, MatRef};

use crate::error::{Error, Result};
use crate::linalg::kernels::{axpy, mat_vec};
use crate::mpc::model::{check_finite_mat, check_shape};

/// Rank cut of the targets' pseudo-inverses: singular values `≤ TARGET_RANK_TOL · σ_max` count
/// as zero (§2.11).
pub const TARGET_RANK_TOL: f64 = 1e-10;

/// How an integrating disturbance `d` enters the model (§2.11).
#[derive(Clone, Debug, PartialEq)]
pub enum Disturbance {
    /// `Bd = B_k` (re-read every step), `Cd = 0`, `nd = nu`: an unmodelled input force or load.
    Input,
    /// `Bd = 0`, `Cd = I`, `nd = ny`: a step on the measured outputs (output integrators).
    Output,
    /// Constant `Bd` (nx × nd) and `Cd` (ny × nd), `nd ≥ 1`.
    Matrices {
        /// `Bd` (nx × nd).
        bd: Mat<f64>,
        /// `Cd` (ny × nd).
        cd: Mat<f64>,
    },
}

impl Disturbance {
    /// Parses `"input"` or `"output"` (the matrix form has no name).
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "input" => Ok(Disturbance::Input),
            "output" => Ok(Disturbance::Output),
            other => Err(Error::Invalid {
                name: "disturbance",
                reason: format!(
                    "expected \"input\", \"output\" or a pair (bd, cd) but found {other:?}"
                ),
            }),
        }
    }

    /// `"input"`, `"output"` or `"matrices"`.
    pub fn name(&self) -> &'static str {
        match self {
            Disturbance::Input => "input",
            Disturbance::Output => "output",
            Disturbance::Matrices { .. } => "matrices",
        }
    }

    /// `nd` for a model of `nx` states, `nu` inputs and `ny` outputs.
    pub fn nd(&self, nu: usize, ny: usize) -> usize {
        match self {
            Disturbance::Input => nu,
            Disturbance::Output => ny,
            Disturbance::Matrices { bd, .. } => bd.ncols(),
        }
    }

    /// Checks the matrix form's shapes (nx × nd and ny × nd, `nd ≥ 1`) and entries.
    pub fn check(&self, nx: usize, ny: usize) -> Result<()> {
        if let Disturbance::Matrices { bd, cd } = self {
            let nd = bd.ncols();
            if nd == 0 {
                return Err(Error::Invalid {
                    name: "disturbance",
                    reason: "bd and cd need at least one column (nd >= 1)".into(),
                });
            }
            check_shape("bd", bd.as_ref(), nx, nd)?;
            check_shape("cd", cd.as_ref(), ny, nd)?;
            check_finite_mat("bd", bd.as_ref())?;
            check_finite_mat("cd", cd.as_ref())?;
        }
        Ok(())
    }

    /// `out += α Bd d` with `b` the step's `B_k` (for [`Disturbance::Input`]).
    pub fn add_bd(&self, alpha: f64, b: MatRef<'_, f64>, d: &[f64], out: &mut [f64]) {
        match self {
            Disturbance::Input => acc(alpha, b, d, out),
            Disturbance::Output => {}
            Disturbance::Matrices { bd, .. } => acc(alpha, bd.as_ref(), d, out),
        }
    }

    /// `out += α Cd d`.
    pub fn add_cd(&self, alpha: f64, d: &[f64], out: &mut [f64]) {
        match self {
            Disturbance::Input => {}
            Disturbance::Output => axpy(alpha, d, out),
            Disturbance::Matrices { cd, .. } => acc(alpha, cd.as_ref(), d, out),
        }
    }
}

/// `y += α M x` for a column-major `M`: [`mat_vec`]'s order, one [`axpy`] per column.
fn acc(alpha: f64, m: MatRef<'_, f64>, x: &[f64], y: &mut [f64]) {
    let m = m.try_as_col_major().expect("acc: M must be column-major");
    for (j, &xj) in x.iter().enumerate() {
        axpy(alpha * xj, m.col(j).as_slice(), y);
    }
}

/// Buffers of the target computation, sized once for `nx` states, `nu` inputs, `ny` outputs
/// (`n = nx + nu` unknowns `z = (x_s, u_s)`).
#[derive(Clone, Debug)]
pub struct TargetWorkspace {
    nx: usize,
    nu: usize,
    ny: usize,
    /// `E = [A − I, B]` (nx × n), overwritten by `E V`; `v`, `sigma` its SVD.
    e: Vec<f64>,
    v: Vec<f64>,
    sigma: Vec<f64>,
    /// The right-hand side `−Bd d` (nx) and `z_p = E⁺(−Bd d)` (n).
    b: Vec<f64>,
    zp: Vec<f64>,
    /// Orthonormal null-space basis of `E`, `k` columns of `n` (n × n allocated).
    null: Vec<f64>,
    /// `F = Sy₀ [C 0] Nz` (ny × k), its SVD (`v2`: k × k, `sigma2`: k), `g` (ny), `θ = F⁺ g`.
    f: Vec<f64>,
    v2: Vec<f64>,
    sigma2: Vec<f64>,
    g: Vec<f64>,
    cx: Vec<f64>,
    theta: Vec<f64>,
}

impl TargetWorkspace {
    /// `f64` elements [`TargetWorkspace::new`] allocates.
    pub fn elements(nx: usize, nu: usize, ny: usize) -> f64 {
        let (x, y, n) = (nx as f64, ny as f64, (nx + nu) as f64);
        x * n + 2.0 * n * n + n + x + n + y * n + n + 2.0 * y + n + n * n
    }

    /// Allocates the buffers (all zero).
    pub fn new(nx: usize, nu: usize, ny: usize) -> Self {
        let n = nx + nu;
        Self {
            nx,
            nu,
            ny,
            e: vec![0.0; nx * n],
            v: vec![0.0; n * n],
            sigma: vec![0.0; n],
            b: vec![0.0; nx],
            zp: vec![0.0; n],
            null: vec![0.0; n * n],
            f: vec![0.0; ny * n],
            v2: vec![0.0; n * n],
            sigma2: vec![0.0; n],
            g: vec![0.0; ny],
            cx: vec![0.0; ny],
            theta: vec![0.0; n],
        }
    }

    /// The targets of §2.11 into `xs` (nx) and `us` (nu): of the equilibria
    /// `(A − I) x_s + B u_s = −Bd d` (least squares, minimum norm), those whose output
    /// `C x_s + Cd d` is nearest `wbar` in the norm of `sy0` (`sy0ᵀ sy0 = qy`), and of those the
    /// least `‖(x_s, u_s)‖₂`. Allocates nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &mut self,
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        c: MatRef<'_, f64>,
        sy0: MatRef<'_, f64>,
        dist: Option<&Disturbance>,
        d: &[f64],
        wbar: &[f64],
        xs: &mut [f64],
        us: &mut [f64],
    ) {
        use crate::linalg::svd::{in_rank, jacobi_svd, pinv_solve};
        let (nx, nu, ny) = (self.nx, self.nu, self.ny);
        let n = nx + nu;
        for j in 0..nx {
            for i in 0..nx {
                self.e[j * nx + i] = a[(i, j)] - if i == j { 1.0 } else { 0.0 };
            }
        }
        for j in 0..nu {
            for i in 0..nx {
                self.e[(nx + j) * nx + i] = b[(i, j)];
            }
        }
        self.b.fill(0.0);
        if let Some(dist) = dist {
            dist.add_bd(-1.0, b, d, &mut self.b);
        }
        jacobi_svd(nx, n, &mut self.e, &mut self.v, &mut self.sigma);
        pinv_solve(
            nx,
            n,
            &self.e,
            &self.v,
            &self.sigma,
            TARGET_RANK_TOL,
            &self.b,
            &mut self.zp,
        );
        let smax = self.sigma.iter().fold(0.0f64, |m, &s| m.max(s));
        let mut k = 0;
        for j in 0..n {
            if !in_rank(self.sigma[j], smax, TARGET_RANK_TOL) {
                self.null[k * n..(k + 1) * n].copy_from_slice(&self.v[j * n..(j + 1) * n]);
                k += 1;
            }
        }
        // g = Sy₀ (w̄ − Cd d − C x_p)
        self.cx.copy_from_slice(wbar);
        if let Some(dist) = dist {
            dist.add_cd(-1.0, d, &mut self.cx);
        }
        acc(-1.0, c, &self.zp[..nx], &mut self.cx);
        mat_vec(sy0, &self.cx, &mut self.g, false);
        xs.copy_from_slice(&self.zp[..nx]);
        us.copy_from_slice(&self.zp[nx..]);
        if k == 0 {
            return;
        }
        // F = Sy₀ C Nz[..nx], column by column.
        for col in 0..k {
            mat_vec(c, &self.null[col * n..col * n + nx], &mut self.cx, false);
            mat_vec(sy0, &self.cx, &mut self.f[col * ny..(col + 1) * ny], false);
        }
        let (f, v2, s2, th) = (
            &mut self.f[..ny * k],
            &mut self.v2[..k * k],
            &mut self.sigma2[..k],
            &mut self.theta[..k],
        );
        jacobi_svd(ny, k, f, v2, s2);
        pinv_solve(ny, k, f, v2, s2, TARGET_RANK_TOL, &self.g, th);
        for (col, &t) in th.iter().enumerate() {
            let nz = &self.null[col * n..(col + 1) * n];
            for (i, &z) in nz[..nx].iter().enumerate() {
                xs[i] += t * z;
            }
            for (i, &z) in nz[nx..].iter().enumerate() {
                us[i] += t * z;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A servo `x = (θ, ω)`: an integrator, so `A − I` is singular; one input, one output.
    fn servo() -> (Mat<f64>, Mat<f64>, Mat<f64>) {
        let a = Mat::from_fn(2, 2, |i, j| [[1.0, 0.09], [0.0, 0.8]][i][j]);
        let b = Mat::from_fn(2, 1, |i, _| [0.01, 0.2][i]);
        let c = Mat::from_fn(1, 2, |_, j| [1.0, 0.0][j]);
        (a, b, c)
    }

    #[test]
    fn servo_with_input_load_is_an_exact_equilibrium_on_the_reference() {
        let (a, b, c) = servo();
        let sy = Mat::from_fn(1, 1, |_, _| 1.0);
        let mut ws = TargetWorkspace::new(2, 1, 1);
        let (mut xs, mut us) = ([0.0; 2], [0.0; 1]);
        let d = [0.3];
        ws.solve(
            a.as_ref(),
            b.as_ref(),
            c.as_ref(),
            sy.as_ref(),
            Some(&Disturbance::Input),
            &d,
            &[1.5],
            &mut xs,
            &mut us,
        );
        // (θ, ω) = (1.5, 0) and u_s = −d (the input cancels the load).
        assert!((xs[0] - 1.5).abs() < 1e-14 && xs[1].abs() < 1e-14, "{xs:?}");
        assert!((us[0] + 0.3).abs() < 1e-14, "{us:?}");
    }

    #[test]
    fn output_disturbance_shifts_the_state_target() {
        let (a, b, c) = servo();
        let sy = Mat::from_fn(1, 1, |_, _| 2.0);
        let mut ws = TargetWorkspace::new(2, 1, 1);
        let (mut xs, mut us) = ([0.0; 2], [0.0; 1]);
        ws.solve(
            a.as_ref(),
            b.as_ref(),
            c.as_ref(),
            sy.as_ref(),
            Some(&Disturbance::Output),
            &[0.25],
            &[1.0],
            &mut xs,
            &mut us,
        );
        assert!((xs[0] - 0.75).abs() < 1e-14 && xs[1].abs() < 1e-14 && us[0].abs() < 1e-14);
    }
}
