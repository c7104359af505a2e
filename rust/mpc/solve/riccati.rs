//! LQ / dynamic-programming solve of DESIGN §2.5: the criterion of §2.3 minimised by a backward
//! Riccati recursion with affine tracking term, terminal `S_N = Qf` (default zero loss).
//!
//! With `P = CᵀQyC + S_{i+1}`, `p = CᵀQy w_{i+1} + s_{i+1}` and `H = Qu + BᵀPB`:
//! `u_i = −K_i x_i + k_i`, `K_i = H⁻¹BᵀPA`, `k_i = H⁻¹Bᵀp`,
//! `S_i = AᵀPA − (BᵀPA)ᵀK_i`, `s_i = Aᵀp − (BᵀPA)ᵀk_i`. Cost O(N).
//!
//! A rate weight `Qdu` on `Δu_i = u_i − u_{i−1}` (DESIGN §2.9) is a state augmentation:
//! `ξ_i = [x_i; u_{i−1}]`, `ξ_{i+1} = [A 0; 0 0] ξ_i + [B; I] u_i`, `ξ_0 = [x_k; u_{k−1}]`, with
//! the stage cost `(u_i − ξ_u)ᵀQdu(u_i − ξ_u)`: a state term `Q_ξ = diag(0, Qdu)`, a cross term
//! `Sᵀ = [0, −Qdu]` and `H = Qu + Qdu + BᵀPB`, `K_i = H⁻¹(BᵀPA + Sᵀ)`,
//! `S_i = AᵀPA + Q_ξ − (BᵀPA + Sᵀ)ᵀK_i`, `s_i = Aᵀp − (BᵀPA + Sᵀ)ᵀk_i` on the augmented
//! matrices (run-time sizes path).

use faer::{Mat, MatRef};

use crate::error::{numerical, Result};
use crate::linalg::kernels::{
    axpy, cholesky, cholesky_solve, copy_col_major, dot, gemm_nn, gemm_tn, madd, simd,
};
use crate::linalg::scratch::{total, Count};

/// Workspace of the backward recursion and the forward roll-out; sized once. Every buffer is a
/// contiguous column-major matrix for the kernels of [`crate::linalg::kernels`].
#[derive(Clone, Debug)]
pub struct RiccatiWorkspace {
    /// Copies of `A` (nx × nx), `B` (nx × nu), `C` (ny × nx) for this solve.
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    /// `Qy` (ny × ny), `CᵀQy` (nx × ny) and `CᵀQyC` (nx × nx).
    qy: Vec<f64>,
    cq: Vec<f64>,
    qcc: Vec<f64>,
    /// Cost-to-go `S_{i+1}` (nx × nx) and its linear term `s_{i+1}` (nx).
    s: Vec<f64>,
    sv: Vec<f64>,
    /// `P`, `p`, `PA`, `PB`.
    p: Vec<f64>,
    pv: Vec<f64>,
    pa: Vec<f64>,
    pb: Vec<f64>,
    /// `H = Qu + BᵀPB` (nu × nu), factored in place.
    h: Vec<f64>,
    /// `[BᵀPA, Bᵀp]` (nu × (nx + 1)).
    rhs: Vec<f64>,
    /// `[K_i, k_i]` for every stage, stage `i` at `i·nu·(nx+1)` (`K_iᵀ` in place of `K_i` after
    /// the fixed-size path: `gains_t`).
    gains: Vec<f64>,
    /// Cholesky factor of `H_i = Qu + BᵀP_iB` for every stage (nu × nu each, lower, as
    /// [`crate::linalg::kernels::cholesky`] leaves it), for [`RiccatiWorkspace::hessian_solve`].
    hs: Vec<f64>,
    /// Scratch of [`RiccatiWorkspace::hessian_solve`]: `p` (nx), `r` (nu), `s` (nx).
    lin: Vec<f64>,
    xi: Vec<f64>,
    /// With a rate weight: the augmented `A`, `B`, `C`, `Qf` and `ξ_0`, and `Qdu` (taken out of
    /// the workspace during a solve, so that nothing is allocated).
    aug: Option<Augmented>,
    /// Size of the plant state (`dims.0` is the augmented size with a rate weight).
    nx0: usize,
    dims: (usize, usize, usize, usize),
    /// Use the AVX2 + FMA instantiation of the fixed-size path.
    simd: bool,
    /// The gains were written by the fixed-size path, which stores `Kᵀ` (nx × nu column-major)
    /// in place of `K`, then `k`.
    gains_t: bool,
}

/// The augmented system of a rate weight (see the module documentation).
#[derive(Clone, Debug)]
struct Augmented {
    a: Mat<f64>,
    b: Mat<f64>,
    c: Mat<f64>,
    qf: Mat<f64>,
    x0: Vec<f64>,
    qdu: Vec<f64>,
}

/// The data of one solve, as [`RiccatiWorkspace::solve`] receives it.
#[derive(Clone, Copy)]
struct Problem<'a> {
    a: MatRef<'a, f64>,
    b: MatRef<'a, f64>,
    c: MatRef<'a, f64>,
    qy: MatRef<'a, f64>,
    qu: MatRef<'a, f64>,
    qf: Option<MatRef<'a, f64>>,
    w: &'a [f64],
    x: &'a [f64],
    /// `Qdu` (nu × nu, column-major) with the augmented matrices above; `None` without.
    qdu: Option<&'a [f64]>,
}

impl RiccatiWorkspace {
    /// Lengths of the buffers `a, b, c, qy, cq, qcc, s, sv, p, pv, pa, pb, h, rhs, gains, hs, lin,
    /// xi` for the (augmented, with `rate`) state size `nx`, then of the augmented system
    /// `a, b, c, qf, x0, qdu` (zero without `rate`): the one place they are sized
    /// ([`RiccatiWorkspace::new`], [`RiccatiWorkspace::elements`]).
    fn lengths<T: Count>(nx: T, nu: T, ny: T, n: T, rate: bool) -> ([T; 18], [T; 6]) {
        let one = T::of(1);
        let two = T::of(2);
        let g = nu * (nx + one);
        let main = [
            nx * nx,
            nx * nu,
            ny * nx,
            ny * ny,
            nx * ny,
            nx * nx,
            nx * nx,
            nx,
            nx * nx,
            nx,
            nx * nx,
            nx * nu,
            nu * nu,
            g,
            n * g,
            n * nu * nu,
            two * nx + nu,
            two * nx,
        ];
        let aug = [nx * nx, nx * nu, ny * nx, nx * nx, nx, nu * nu].map(|l| T::when(rate, l));
        (main, aug)
    }

    /// `f64` elements [`RiccatiWorkspace::new`] allocates for these sizes (as `f64`: no
    /// overflow).
    pub fn elements(nx: usize, nu: usize, ny: usize, n: usize, rate: bool) -> f64 {
        let of = <f64 as Count>::of;
        let nx = of(nx) + f64::when(rate, of(nu));
        let (main, aug) = Self::lengths(nx, of(nu), of(ny), of(n), rate);
        total(&main) + total(&aug)
    }

    /// Allocates the workspace for `nx`, `nu`, `ny` and horizon `n`, with or without a rate
    /// weight.
    pub fn new(nx: usize, nu: usize, ny: usize, n: usize, rate: bool) -> Self {
        let nx0 = nx;
        let nx = if rate { nx + nu } else { nx };
        let (main, [_, _, _, _, x0, qdu]) = Self::lengths(nx, nu, ny, n, rate);
        let aug = rate.then(|| Augmented {
            a: Mat::zeros(nx, nx),
            b: Mat::zeros(nx, nu),
            c: Mat::zeros(ny, nx),
            qf: Mat::zeros(nx, nx),
            x0: vec![0.0; x0],
            qdu: vec![0.0; qdu],
        });
        let [a, b, c, qy, cq, qcc, s, sv, p, pv, pa, pb, h, rhs, gains, hs, lin, xi] =
            main.map(|len| vec![0.0; len]);
        Self {
            a,
            b,
            c,
            qy,
            cq,
            qcc,
            s,
            sv,
            p,
            pv,
            pa,
            pb,
            h,
            rhs,
            gains,
            hs,
            lin,
            xi,
            aug,
            nx0,
            dims: (nx, nu, ny, n),
            simd: simd::enabled(),
            gains_t: false,
        }
    }

    /// Selects the AVX2 + FMA code path (`true`, honoured only if the CPU has it) or the
    /// portable one; returns whether the SIMD path is now in use. The default follows
    /// [`simd::enabled`]. For comparing the two paths.
    pub fn set_simd(&mut self, on: bool) -> bool {
        self.simd = on && simd::detected();
        self.simd
    }

    /// Solves for the whole input sequence `u` (N·nu) given the frozen model, quadratic weights,
    /// reference `w` (N·ny, step-major) and current state `x`; with a rate weight, `rate` holds
    /// `Qdu` and the previous input `u_{k−1}`. The robot's sizes (nx, nu, ny) = (6, 4, 3)
    /// without a rate weight take a fixed-size (stack-allocated, unrolled) path; every other
    /// case the general one. Both follow the same recursion.
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &mut self,
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        c: MatRef<'_, f64>,
        qy: MatRef<'_, f64>,
        qu: MatRef<'_, f64>,
        qf: Option<MatRef<'_, f64>>,
        rate: Option<(MatRef<'_, f64>, &[f64])>,
        w: &[f64],
        x: &[f64],
        u: &mut [f64],
    ) -> Result<()> {
        if let Some(mut g) = self.aug.take() {
            let (nx, nu) = (self.nx0, self.dims.1);
            let (qdu, u_prev) =
                rate.ok_or_else(|| numerical("Riccati", "rate weight Qdu missing"))?;
            for j in 0..nx {
                for i in 0..nx {
                    g.a[(i, j)] = a[(i, j)];
                    g.qf[(i, j)] = qf.map_or(0.0, |q| q[(i, j)]);
                }
                for i in 0..c.nrows() {
                    g.c[(i, j)] = c[(i, j)];
                }
            }
            for j in 0..nu {
                for i in 0..nx {
                    g.b[(i, j)] = b[(i, j)];
                }
                g.b[(nx + j, j)] = 1.0;
                for i in 0..nu {
                    g.qdu[j * nu + i] = qdu[(i, j)];
                }
            }
            g.x0[..nx].copy_from_slice(x);
            g.x0[nx..].copy_from_slice(u_prev);
            let p = Problem {
                a: g.a.as_ref(),
                b: g.b.as_ref(),
                c: g.c.as_ref(),
                qy,
                qu,
                qf: Some(g.qf.as_ref()),
                w,
                x: &g.x0,
                qdu: Some(&g.qdu),
            };
            let res = self.solve_general(&p, u);
            self.aug = Some(g);
            return res;
        }
        let p = Problem {
            a,
            b,
            c,
            qy,
            qu,
            qf,
            w,
            x,
            qdu: None,
        };
        let (nx, nu, ny, _) = self.dims;
        if (nx, nu, ny) == (6, 4, 3) {
            self.solve_fixed::<6, 4, 3>(&p, u)
        } else {
            self.solve_general(&p, u)
        }
    }

    /// The recursion on stack arrays of the fixed sizes, fully unrolled; the gains go to the
    /// workspace. The AVX2 + FMA copy when [`RiccatiWorkspace::set_simd`] allows it.
    fn solve_fixed<const NX: usize, const NU: usize, const NY: usize>(
        &mut self,
        p: &Problem<'_>,
        u: &mut [f64],
    ) -> Result<()> {
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is only set when AVX2 and FMA were detected on this CPU.
            return unsafe { self.solve_fixed_avx2::<NX, NU, NY>(p, u) };
        }
        riccati_fixed::<false, NX, NU, NY>(self, p, u)
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn solve_fixed_avx2<const NX: usize, const NU: usize, const NY: usize>(
        &mut self,
        p: &Problem<'_>,
        u: &mut [f64],
    ) -> Result<()> {
        riccati_fixed::<true, NX, NU, NY>(self, p, u)
    }

    /// The recursion on run-time sizes with the kernels of [`crate::linalg::kernels`].
    fn solve_general(&mut self, p: &Problem<'_>, u: &mut [f64]) -> Result<()> {
        let Problem {
            a,
            b,
            c,
            qy,
            qu,
            qf,
            w,
            x,
            qdu,
        } = *p;
        let (nx, nu, ny, n) = self.dims;
        let nx0 = self.nx0;
        self.gains_t = false;
        let g = nu * (nx + 1);
        copy_col_major(a, &mut self.a);
        copy_col_major(b, &mut self.b);
        copy_col_major(c, &mut self.c);
        // CᵀQy (nx × ny) and CᵀQyC, once per solve.
        copy_col_major(qy, &mut self.qy);
        gemm_tn(nx, ny, ny, 1.0, &self.c, &self.qy, &mut self.cq, false);
        // CᵀQyC = (CᵀQy) C: column j is CᵀQy · C[:, j].
        gemm_nn(nx, ny, nx, &self.cq, &self.c, &mut self.qcc, false);
        match qf {
            Some(qf) => copy_col_major(qf, &mut self.s),
            None => self.s.fill(0.0),
        }
        self.sv.fill(0.0);
        for i in (0..n).rev() {
            // P = CᵀQyC + S, p = CᵀQy w_{i+1} + s
            for (pij, (q, s)) in self.p.iter_mut().zip(self.qcc.iter().zip(&self.s)) {
                *pij = q + s;
            }
            self.pv.copy_from_slice(&self.sv);
            gemm_nn(
                nx,
                ny,
                1,
                &self.cq,
                &w[i * ny..(i + 1) * ny],
                &mut self.pv,
                true,
            );
            gemm_nn(nx, nx, nx, &self.p, &self.a, &mut self.pa, false);
            gemm_nn(nx, nx, nu, &self.p, &self.b, &mut self.pb, false);
            // H = Qu + BᵀPB (+ Qdu) (lower triangle is what the Cholesky reads).
            copy_col_major(qu, &mut self.h);
            gemm_tn(nu, nx, nu, 1.0, &self.b, &self.pb, &mut self.h, true);
            if let Some(qdu) = qdu {
                self.h.iter_mut().zip(qdu).for_each(|(h, q)| *h += q);
            }
            // rhs = [BᵀPA, Bᵀp]
            gemm_tn(
                nu,
                nx,
                nx,
                1.0,
                &self.b,
                &self.pa,
                &mut self.rhs[..nu * nx],
                false,
            );
            gemm_tn(
                nu,
                nx,
                1,
                1.0,
                &self.b,
                &self.pv,
                &mut self.rhs[nu * nx..],
                false,
            );
            if let Some(qdu) = qdu {
                // + Sᵀ = [0, −Qdu]: the cross term of the rate weight.
                for r in 0..nu {
                    for q in 0..nu {
                        self.rhs[(nx0 + r) * nu + q] -= qdu[r * nu + q];
                    }
                }
            }
            if !cholesky(nu, &mut self.h) {
                return Err(not_pd(&self.h, i, n));
            }
            check_conditioning((0..nu).map(|d| self.h[d * nu + d]), i, n)?;
            self.hs[i * nu * nu..(i + 1) * nu * nu].copy_from_slice(&self.h);
            let gi = &mut self.gains[i * g..(i + 1) * g];
            gi.copy_from_slice(&self.rhs);
            cholesky_solve(nu, &self.h, nx + 1, gi);
            // S_i = Aᵀ(PA) − (BᵀPA)ᵀK (upper triangle, mirrored: S is symmetric),
            // s_i = Aᵀp − (BᵀPA)ᵀk.
            let (r1, k) = (&self.rhs[..nu * nx], &*gi);
            for jj in 0..nx {
                let (paj, kj) = (&self.pa[jj * nx..(jj + 1) * nx], &k[jj * nu..(jj + 1) * nu]);
                for ii in 0..=jj {
                    let v = dot(&self.a[ii * nx..(ii + 1) * nx], paj)
                        - dot(&r1[ii * nu..(ii + 1) * nu], kj);
                    self.s[jj * nx + ii] = v;
                    self.s[ii * nx + jj] = v;
                }
            }
            if let Some(qdu) = qdu {
                // + Q_ξ = diag(0, Qdu).
                for c in 0..nu {
                    for r in 0..nu {
                        self.s[(nx0 + c) * nx + nx0 + r] += qdu[c * nu + r];
                    }
                }
            }
            let kv = &k[nx * nu..];
            for ii in 0..nx {
                self.sv[ii] = dot(&self.a[ii * nx..(ii + 1) * nx], &self.pv)
                    - dot(&r1[ii * nu..(ii + 1) * nu], kv);
            }
        }
        // Roll forward from x_k: u_i = −K_i x_i + k_i.
        for i in 0..n {
            u[i * nu..(i + 1) * nu].copy_from_slice(&self.gains[i * g + nx * nu..(i + 1) * g]);
        }
        let (xi, xn) = self.xi.split_at_mut(nx);
        xi.copy_from_slice(x);
        roll_forward(self.dims, &self.a, &self.b, &self.gains, xi, xn, u);
        finite(u)
    }
}

impl crate::mpc::solve::qp::HessianSolve for RiccatiWorkspace {
    /// `H⁻¹ r` from the last [`RiccatiWorkspace::solve`]: the minimiser of `uᵀHu − 2rᵀu` is the
    /// LQ problem with zero state and reference and the linear input term `r`, whose gains are
    /// the stored `K_i` and `H_i`: backward `k_i = H_i⁻¹(Bᵀs_{i+1} + r_i)`,
    /// `s_i = Aᵀs_{i+1} − K_iᵀ(Bᵀs_{i+1} + r_i)`, `s_N = 0`; forward `u_i = −K_i x_i + k_i`
    /// from `x_0 = 0`. O(N), nothing allocated.
    fn hessian_solve(&mut self, rhs: &mut [f64]) {
        if self.gains_t {
            #[cfg(target_arch = "x86_64")]
            if self.simd {
                // SAFETY: `simd` is only set when AVX2 and FMA were detected on this CPU.
                return unsafe { self.hessian_fixed_avx2::<6, 4>(rhs) };
            }
            return hessian_fixed::<false, 6, 4>(self, rhs);
        }
        self.hessian_general(rhs);
    }
}

impl RiccatiWorkspace {
    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hessian_fixed_avx2<const NX: usize, const NU: usize>(&mut self, rhs: &mut [f64]) {
        hessian_fixed::<true, NX, NU>(self, rhs)
    }

    /// [`crate::mpc::solve::qp::HessianSolve::hessian_solve`] on run-time sizes.
    fn hessian_general(&mut self, rhs: &mut [f64]) {
        let (nx, nu, _, n) = self.dims;
        let g = nu * (nx + 1);
        let (sv, rest) = self.lin.split_at_mut(nx);
        let (sn, r) = rest.split_at_mut(nx);
        sv.fill(0.0);
        for i in (0..n).rev() {
            let gi = &mut self.gains[i * g..(i + 1) * g];
            let ri = &mut rhs[i * nu..(i + 1) * nu];
            for q in 0..nu {
                r[q] = ri[q] + dot(&self.b[q * nx..(q + 1) * nx], sv);
            }
            for c in 0..nx {
                sn[c] = dot(&self.a[c * nx..(c + 1) * nx], sv) - dot(&gi[c * nu..(c + 1) * nu], r);
            }
            sv.copy_from_slice(sn);
            ri.copy_from_slice(r);
            cholesky_solve(nu, &self.hs[i * nu * nu..(i + 1) * nu * nu], 1, ri);
        }
        // rhs now holds k_i per stage; roll forward from x_0 = 0 (sv, sn as x_i, x_{i+1}).
        sv.fill(0.0);
        roll_forward(self.dims, &self.a, &self.b, &self.gains, sv, sn, rhs);
    }
}

/// The forward pass of the recursion: from `x_0` (in `xi`), `u_i ← u_i − K_i x_i` (`u` holds the
/// `k_i` on entry) and `x_{i+1} = A x_i + B u_i`, with the gains `[K_i, k_i]` of every stage;
/// `xn` is scratch (nx).
fn roll_forward(
    (nx, nu, _, n): (usize, usize, usize, usize),
    a: &[f64],
    b: &[f64],
    gains: &[f64],
    xi: &mut [f64],
    xn: &mut [f64],
    u: &mut [f64],
) {
    let g = nu * (nx + 1);
    for i in 0..n {
        let gi = &gains[i * g..(i + 1) * g];
        let ui = &mut u[i * nu..(i + 1) * nu];
        for (r, &xr) in xi.iter().enumerate() {
            axpy(-xr, &gi[r * nu..(r + 1) * nu], ui);
        }
        if i + 1 < n {
            gemm_nn(nx, nx, 1, a, xi, xn, false);
            gemm_nn(nx, nu, 1, b, ui, xn, true);
            xi.copy_from_slice(xn);
        }
    }
}

/// A fixed-size column-major matrix of `R` rows and `C` columns: `m[j][i]` is entry `(i, j)`.
type Fx<const R: usize, const C: usize> = [[f64; R]; C];

/// `m` copied out of a faer matrix of (checked by the caller) `R × C`.
#[inline(always)]
fn load<const R: usize, const C: usize>(m: MatRef<'_, f64>) -> Fx<R, C> {
    let mut out = [[0.0; R]; C];
    if let Some(mc) = m.try_as_col_major() {
        if (mc.nrows(), mc.ncols()) == (R, C) {
            for (j, col) in out.iter_mut().enumerate() {
                col.copy_from_slice(mc.col(j).as_slice());
            }
            return out;
        }
    }
    for (j, col) in out.iter_mut().enumerate() {
        for (i, v) in col.iter_mut().enumerate() {
            *v = m[(i, j)];
        }
    }
    out
}

/// `mᵀ`.
#[inline(always)]
fn transpose<const R: usize, const C: usize>(m: &Fx<R, C>) -> Fx<C, R> {
    let mut out = [[0.0; C]; R];
    for (j, col) in m.iter().enumerate() {
        for (i, &v) in col.iter().enumerate() {
            out[i][j] = v;
        }
    }
    out
}

/// `y + M x` for `M` (`R × K`, as columns) and `x` (`K`): one axpy per column.
#[inline(always)]
fn gemv_acc<const FMA: bool, const R: usize, const K: usize>(
    m: &Fx<R, K>,
    x: &[f64; K],
    mut y: [f64; R],
) -> [f64; R] {
    for (col, &xk) in m.iter().zip(x) {
        for (yi, &mik) in y.iter_mut().zip(col) {
            *yi = madd::<FMA>(mik, xk, *yi);
        }
    }
    y
}

/// `M X` for `M` (`R × K`) and `X` (`K × C`).
#[inline(always)]
fn gemm<const FMA: bool, const R: usize, const K: usize, const C: usize>(
    m: &Fx<R, K>,
    x: &Fx<K, C>,
) -> Fx<R, C> {
    let mut out = [[0.0; R]; C];
    for (o, xj) in out.iter_mut().zip(x) {
        *o = gemv_acc::<FMA, R, K>(m, xj, [0.0; R]);
    }
    out
}

/// `H = L̃ D L̃ᵀ` of the (lower triangle of the) `U × U` matrix `h`, `L̃` unit lower (its strict
/// lower part in `lt`), `D` positive; returns `lt`, `1/D`, `√D` and `1/√D`, or the first pivot
/// that is not positive (or NaN). The pivots come from the Cholesky factor `L = L̃ √D`, formed in
/// the order (and with the rounding) of nalgebra's `Cholesky::new`, which the fixed path used
/// before: a pivot that is rounding noise (a numerically singular `H`) keeps the verdict it had.
#[inline(always)]
#[allow(clippy::type_complexity)]
fn ldl_fixed<const FMA: bool, const U: usize>(
    h: &Fx<U, U>,
) -> std::result::Result<(Fx<U, U>, [f64; U], [f64; U], [f64; U]), f64> {
    // l: the Cholesky factor (strict lower part); lt: `L̃`.
    let mut l = [[0.0; U]; U];
    let mut lt = [[0.0; U]; U];
    let mut invd = [0.0; U];
    let (mut sd, mut rs) = ([0.0; U], [0.0; U]);
    for j in 0..U {
        let mut d = h[j][j];
        for p in 0..j {
            d = madd::<FMA>(-l[p][j], l[p][j], d);
        }
        if d.is_nan() || d <= 0.0 {
            return Err(d);
        }
        invd[j] = 1.0 / d;
        sd[j] = d.sqrt();
        rs[j] = 1.0 / sd[j];
        for i in j + 1..U {
            let mut v = h[j][i];
            for p in 0..j {
                v = madd::<FMA>(-l[p][j], l[p][i], v);
            }
            l[j][i] = v / sd[j];
            lt[j][i] = v * invd[j];
        }
    }
    Ok((lt, invd, sd, rs))
}

/// `L̃⁻¹ Z` for the unit lower `L̃` (strict lower part in `lt`), on the rows of `Z` (`U × C`),
/// given as the columns of `zt = Zᵀ` (`C × U`), in place.
#[inline(always)]
fn unit_lower_solve_rows<const FMA: bool, const U: usize, const C: usize>(
    lt: &Fx<U, U>,
    zt: &mut Fx<C, U>,
) {
    for q in 1..U {
        let mut row = zt[q];
        for p in 0..q {
            let lqp = lt[p][q];
            for (v, &y) in row.iter_mut().zip(&zt[p]) {
                *v = madd::<FMA>(-lqp, y, *v);
            }
        }
        zt[q] = row;
    }
}

/// `L̃⁻ᵀ (D⁻¹ Z)` on the rows of `Z`, given as the columns of `zt = Zᵀ`, in place.
#[inline(always)]
fn unit_upper_solve_rows<const FMA: bool, const U: usize, const C: usize>(
    lt: &Fx<U, U>,
    invd: &[f64; U],
    zt: &mut Fx<C, U>,
) {
    for q in (0..U).rev() {
        let mut row = zt[q].map(|v| v * invd[q]);
        for p in q + 1..U {
            let lpq = lt[q][p];
            for (v, &y) in row.iter_mut().zip(&zt[p]) {
                *v = madd::<FMA>(-lpq, y, *v);
            }
        }
        zt[q] = row;
    }
}

/// The fixed-size recursion (see [`RiccatiWorkspace::solve_fixed`]): per stage
/// `P = CᵀQyC + S`, `p = CᵀQy w + s`, `PA`, `PB`, then `AᵀPA`, `AᵀPB = (BᵀPA)ᵀ`,
/// `H = Qu + BᵀPB`, `Aᵀp`, `Bᵀp`; `H = LLᵀ`, `Y = L⁻¹[BᵀPA | Bᵀp]`, `S = AᵀPA − YᵀY`
/// (symmetrised), `s = Aᵀp − Yᵀy`, `[K k] = L⁻ᵀY`. Every matrix is a stack array.
#[inline(always)]
fn riccati_fixed<const FMA: bool, const NX: usize, const NU: usize, const NY: usize>(
    ws: &mut RiccatiWorkspace,
    pr: &Problem<'_>,
    u: &mut [f64],
) -> Result<()> {
    let n = ws.dims.3;
    let g = NU * (NX + 1);
    ws.gains_t = true;
    let am: Fx<NX, NX> = load(pr.a);
    let bm: Fx<NX, NU> = load(pr.b);
    let cm: Fx<NY, NX> = load(pr.c);
    let qy: Fx<NY, NY> = load(pr.qy);
    let qu: Fx<NU, NU> = load(pr.qu);
    for (dst, col) in ws.a.chunks_exact_mut(NX).zip(&am) {
        dst.copy_from_slice(col);
    }
    for (dst, col) in ws.b.chunks_exact_mut(NX).zip(&bm) {
        dst.copy_from_slice(col);
    }
    let at = transpose(&am);
    let bt = transpose(&bm);
    // CᵀQy (NX × NY) and CᵀQyC, once per solve.
    let cq = gemm::<FMA, NX, NY, NY>(&transpose(&cm), &qy);
    let qcc = gemm::<FMA, NX, NY, NX>(&cq, &cm);
    let mut s: Fx<NX, NX> = match pr.qf {
        Some(qf) => load(qf),
        None => [[0.0; NX]; NX],
    };
    let mut sv = [0.0; NX];
    for i in (0..n).rev() {
        let mut wi = [0.0; NY];
        wi.copy_from_slice(&pr.w[i * NY..(i + 1) * NY]);
        let mut p = s;
        for (pj, qj) in p.iter_mut().zip(&qcc) {
            for (v, &q) in pj.iter_mut().zip(qj) {
                *v += q;
            }
        }
        let pv = gemv_acc::<FMA, NX, NY>(&cq, &wi, sv);
        let pa = gemm::<FMA, NX, NX, NX>(&p, &am);
        let pb = gemm::<FMA, NX, NX, NU>(&p, &bm);
        let apa = gemm::<FMA, NX, NX, NX>(&at, &pa);
        // Yᵀ = (BᵀPA)ᵀ = AᵀPB, solved in place below.
        let mut yt = gemm::<FMA, NX, NX, NU>(&at, &pb);
        let mut h = gemm::<FMA, NU, NX, NU>(&bt, &pb);
        for (hj, qj) in h.iter_mut().zip(&qu) {
            for (v, &q) in hj.iter_mut().zip(qj) {
                *v += q;
            }
        }
        let apv = gemv_acc::<FMA, NX, NX>(&at, &pv, [0.0; NX]);
        let bpv = gemv_acc::<FMA, NU, NX>(&bt, &pv, [0.0; NU]);
        let (lt, invd, sd, rs) = ldl_fixed::<FMA, NU>(&h).map_err(|d| not_pd(&[d], i, n))?;
        check_conditioning(sd.into_iter(), i, n)?;
        // Z = L̃⁻¹[BᵀPA | Bᵀp] (rows, as the columns of Zᵀ); Y = D^{-1/2} Z = L⁻¹[BᵀPA | Bᵀp].
        let mut zv: Fx<1, NU> = bpv.map(|v| [v]);
        unit_lower_solve_rows::<FMA, NU, NX>(&lt, &mut yt);
        unit_lower_solve_rows::<FMA, NU, 1>(&lt, &mut zv);
        // S = AᵀPA − YᵀY (column j of YᵀY is Σ_q Y[q, :]ᵀ Y[q, j]; exactly symmetric),
        // symmetric by its lower triangle; s = Aᵀp − Yᵀy.
        let mut y = yt;
        for (yq, r) in y.iter_mut().zip(rs) {
            *yq = yq.map(|v| v * r);
        }
        for j in 0..NX {
            s[j] = apa[j];
            for yq in &y {
                let yqj = yq[j];
                for (v, &t) in s[j].iter_mut().zip(yq) {
                    *v = madd::<FMA>(-t, yqj, *v);
                }
            }
        }
        // The upper triangle from the lower one: S exactly symmetric.
        for j in 1..NX {
            for r in 0..j {
                s[j][r] = s[r][j];
            }
        }
        sv = apv;
        for (yq, (zq, r)) in y.iter().zip(zv.iter().zip(rs)) {
            let yvq = zq[0] * r;
            for (v, &t) in sv.iter_mut().zip(yq) {
                *v = madd::<FMA>(-t, yvq, *v);
            }
        }
        // [K k] = L⁻ᵀY = L̃⁻ᵀ D⁻¹ Z, stored as Kᵀ (NX × NU column-major: the rows of K), then k;
        // and the
        // Cholesky factor L = L̃ √D of H.
        unit_upper_solve_rows::<FMA, NU, NX>(&lt, &invd, &mut yt);
        unit_upper_solve_rows::<FMA, NU, 1>(&lt, &invd, &mut zv);
        let gi = &mut ws.gains[i * g..(i + 1) * g];
        for (dst, row) in gi[..NX * NU].chunks_exact_mut(NX).zip(&yt) {
            dst.copy_from_slice(row);
        }
        for (q, v) in zv.iter().enumerate() {
            gi[NX * NU + q] = v[0];
        }
        let hs = &mut ws.hs[i * NU * NU..(i + 1) * NU * NU];
        for (j, col) in hs.chunks_exact_mut(NU).enumerate() {
            for (r, v) in col.iter_mut().enumerate() {
                *v = match r.cmp(&j) {
                    std::cmp::Ordering::Less => 0.0,
                    std::cmp::Ordering::Equal => sd[j],
                    std::cmp::Ordering::Greater => lt[j][r] * sd[j],
                };
            }
        }
    }
    let mut xi = [0.0; NX];
    xi.copy_from_slice(pr.x);
    for i in 0..n {
        let gi = &ws.gains[i * g..(i + 1) * g];
        let mut ui = [0.0; NU];
        ui.copy_from_slice(&gi[NX * NU..]);
        for (q, v) in ui.iter_mut().enumerate() {
            for (&k, &xc) in gi[q * NX..(q + 1) * NX].iter().zip(&xi) {
                *v = madd::<FMA>(-k, xc, *v);
            }
        }
        u[i * NU..(i + 1) * NU].copy_from_slice(&ui);
        if i + 1 < n {
            xi = gemv_acc::<FMA, NX, NU>(&bm, &ui, gemv_acc::<FMA, NX, NX>(&am, &xi, [0.0; NX]));
        }
    }
    finite(u)
}

/// [`crate::mpc::solve::qp::HessianSolve::hessian_solve`] on stack arrays of the fixed sizes:
/// the same sweeps as the general path, on the gains and Cholesky factors of the last solve.
#[inline(always)]
fn hessian_fixed<const FMA: bool, const NX: usize, const NU: usize>(
    ws: &RiccatiWorkspace,
    rhs: &mut [f64],
) {
    let n = ws.dims.3;
    let g = NU * (NX + 1);
    let mut am = [[0.0; NX]; NX];
    for (col, src) in am.iter_mut().zip(ws.a.chunks_exact(NX)) {
        col.copy_from_slice(src);
    }
    let mut bm = [[0.0; NX]; NU];
    for (col, src) in bm.iter_mut().zip(ws.b.chunks_exact(NX)) {
        col.copy_from_slice(src);
    }
    let (at, bt) = (transpose(&am), transpose(&bm));
    let mut sv = [0.0; NX];
    for i in (0..n).rev() {
        let gi = &ws.gains[i * g..(i + 1) * g];
        let li = &ws.hs[i * NU * NU..(i + 1) * NU * NU];
        let ri = &mut rhs[i * NU..(i + 1) * NU];
        // r = r_i + Bᵀs, s ← Aᵀs − Kᵀr, r_i ← H⁻¹r.
        let mut r = [0.0; NU];
        r.copy_from_slice(ri);
        let r = gemv_acc::<FMA, NU, NX>(&bt, &sv, r);
        let mut sn = gemv_acc::<FMA, NX, NX>(&at, &sv, [0.0; NX]);
        for (kq, &rq) in gi[..NX * NU].chunks_exact(NX).zip(&r) {
            for (v, &k) in sn.iter_mut().zip(kq) {
                *v = madd::<FMA>(-k, rq, *v);
            }
        }
        sv = sn;
        let mut y = r;
        for q in 0..NU {
            let mut v = y[q];
            for p in 0..q {
                v = madd::<FMA>(-li[p * NU + q], y[p], v);
            }
            y[q] = v / li[q * NU + q];
        }
        for q in (0..NU).rev() {
            let mut v = y[q];
            for p in q + 1..NU {
                v = madd::<FMA>(-li[q * NU + p], y[p], v);
            }
            y[q] = v / li[q * NU + q];
        }
        ri.copy_from_slice(&y);
    }
    // rhs now holds k_i per stage; roll forward from x_0 = 0.
    let mut xi = [0.0; NX];
    for i in 0..n {
        let gi = &ws.gains[i * g..(i + 1) * g];
        let ui = &mut rhs[i * NU..(i + 1) * NU];
        let mut u = [0.0; NU];
        u.copy_from_slice(ui);
        for (q, v) in u.iter_mut().enumerate() {
            for (&k, &xc) in gi[q * NX..(q + 1) * NX].iter().zip(&xi) {
                *v = madd::<FMA>(-k, xc, *v);
            }
        }
        ui.copy_from_slice(&u);
        if i + 1 < n {
            xi = gemv_acc::<FMA, NX, NU>(&bm, &u, gemv_acc::<FMA, NX, NX>(&am, &xi, [0.0; NX]));
        }
    }
}

/// `H_i = Qu + BᵀP_iB` failed its Cholesky factorisation at stage `i` of `n`; `h` holds `H_i`,
/// the factorisation's partial result or its failing pivot. A finite `H` gives finite values up
/// to the failing pivot, so a non-finite one means the stage overflowed, which is said as such.
#[cold]
#[inline(never)]
fn not_pd(h: &[f64], i: usize, n: usize) -> crate::error::Error {
    if h.iter().any(|v| !v.is_finite()) {
        return numerical(
            "Riccati",
            format!(
                "the criterion overflows at stage {i} of {n} (Qu + BᵀPB is not finite: model, \
                 state or weights out of range)"
            ),
        );
    }
    numerical(
        "Riccati",
        format!("Qu + BᵀPB is not positive definite at stage {i} of {n}"),
    )
}

/// Largest `(max L_ii / min L_ii)²` of the Cholesky factor of `H = Qu + BᵀPB` the recursion
/// accepts. It bounds the condition number of `H` from below; beyond it the gains lose more
/// than 4 of their 16 digits, so the solve fails loudly instead of steering on noise. The QR
/// solver works on square roots (condition ~ its square root) and goes much further.
pub const MAX_STAGE_CONDITION: f64 = 1e12;

/// Fails unless `(max L_ii / min L_ii)²` over the Cholesky diagonal `diag` of stage `i` of `n`
/// is within [`MAX_STAGE_CONDITION`].
fn check_conditioning(diag: impl Iterator<Item = f64>, i: usize, n: usize) -> Result<()> {
    let (lo, hi) = diag.fold((f64::INFINITY, 0.0f64), |(lo, hi), d| {
        (lo.min(d), hi.max(d))
    });
    let condition = (hi / lo) * (hi / lo);
    if condition > MAX_STAGE_CONDITION {
        return Err(numerical(
            "Riccati",
            format!(
                "Qu + BᵀPB is too ill-conditioned at stage {i} of {n} (condition ≥ {condition:.1e} \
                 > {MAX_STAGE_CONDITION:.0e}: Qy and Qu too far apart); use the qr solver"
            ),
        ));
    }
    Ok(())
}

fn finite(u: &[f64]) -> Result<()> {
    // Exponent all ones = infinite or NaN; an OR over the lanes (vectorised, no early exit).
    const EXP: u64 = 0x7ff0_0000_0000_0000;
    if u.iter()
        .fold(0u64, |m, v| m | u64::from(v.to_bits() & EXP == EXP))
        == 0
    {
        Ok(())
    } else {
        let i = u.iter().position(|v| !v.is_finite()).unwrap_or(0);
        Err(numerical(
            "Riccati",
            format!("the solve produced a non-finite input u[{i}] = {}", u[i]),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    fn rnd(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    fn spd(n: usize, st: &mut u64, shift: f64) -> Mat<f64> {
        let g = Mat::from_fn(n, n, |_, _| rnd(st));
        let mut m = &g * g.transpose();
        for i in 0..n {
            m[(i, i)] += shift;
        }
        m
    }

    /// The fixed-size path and the general path solve the same recursion.
    #[test]
    fn fixed_and_general_paths_agree() {
        let mut st = 7u64;
        for (trial, n) in [1usize, 2, 10, 30].into_iter().enumerate() {
            let a = Mat::from_fn(6, 6, |i, j| {
                0.3 * rnd(&mut st) + if i == j { 1.0 } else { 0.0 }
            });
            let b = Mat::from_fn(6, 4, |_, _| rnd(&mut st));
            let c = Mat::from_fn(3, 6, |_, _| rnd(&mut st));
            let (qy, qu) = (spd(3, &mut st, 0.1), spd(4, &mut st, 0.01));
            let qf = spd(6, &mut st, 0.0);
            let w: Vec<f64> = (0..n * 3).map(|_| rnd(&mut st)).collect();
            let x: Vec<f64> = (0..6).map(|_| rnd(&mut st)).collect();
            let qf = (trial % 2 == 1).then_some(qf.as_ref());
            let mut ws = RiccatiWorkspace::new(6, 4, 3, n, false);
            let (mut u1, mut u2) = (vec![0.0; 4 * n], vec![0.0; 4 * n]);
            let p = Problem {
                a: a.as_ref(),
                b: b.as_ref(),
                c: c.as_ref(),
                qy: qy.as_ref(),
                qu: qu.as_ref(),
                qf,
                w: &w,
                x: &x,
                qdu: None,
            };
            ws.solve_fixed::<6, 4, 3>(&p, &mut u1).unwrap();
            ws.solve_general(&p, &mut u2).unwrap();
            let scale = u2.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let err = u1
                .iter()
                .zip(&u2)
                .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
            assert!(err <= 1e-11 * scale, "n = {n}: {err:e} vs scale {scale:e}");
        }
    }

    /// The AVX2 + FMA copy of the fixed-size path and the portable one solve the same
    /// recursion, to rounding (and are the same code where the CPU has no AVX2 + FMA).
    #[test]
    fn simd_and_portable_fixed_paths_agree() {
        let mut st = 11u64;
        for (trial, n) in [1usize, 3, 10, 40].into_iter().enumerate() {
            let a = Mat::from_fn(6, 6, |i, j| {
                0.3 * rnd(&mut st) + if i == j { 1.0 } else { 0.0 }
            });
            let b = Mat::from_fn(6, 4, |_, _| rnd(&mut st));
            let c = Mat::from_fn(3, 6, |_, _| rnd(&mut st));
            let (qy, qu) = (spd(3, &mut st, 0.1), spd(4, &mut st, 0.01));
            let qf = spd(6, &mut st, 0.0);
            let w: Vec<f64> = (0..n * 3).map(|_| rnd(&mut st)).collect();
            let x: Vec<f64> = (0..6).map(|_| rnd(&mut st)).collect();
            let r: Vec<f64> = (0..4 * n).map(|_| rnd(&mut st)).collect();
            let qf = (trial % 2 == 0).then_some(qf.as_ref());
            let p = Problem {
                a: a.as_ref(),
                b: b.as_ref(),
                c: c.as_ref(),
                qy: qy.as_ref(),
                qu: qu.as_ref(),
                qf,
                w: &w,
                x: &x,
                qdu: None,
            };
            let mut ws = RiccatiWorkspace::new(6, 4, 3, n, false);
            let mut out = [vec![0.0; 4 * n], vec![0.0; 4 * n]];
            let mut hinv = [vec![0.0; 4 * n], vec![0.0; 4 * n]];
            for (k, on) in [false, true].into_iter().enumerate() {
                assert_eq!(ws.set_simd(on), on && simd::detected());
                ws.solve_fixed::<6, 4, 3>(&p, &mut out[k]).unwrap();
                hinv[k].copy_from_slice(&r);
                crate::mpc::solve::qp::HessianSolve::hessian_solve(&mut ws, &mut hinv[k]);
            }
            for (what, [p, q]) in [("u", &out), ("H⁻¹r", &hinv)] {
                let scale = q.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let err = p
                    .iter()
                    .zip(q)
                    .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
                assert!(
                    err <= 1e-13 * scale,
                    "{what}, n = {n}: {err:e} vs scale {scale:e}"
                );
            }
        }
    }

    /// Both paths on `A = I`, `B = 0`, `C = 0`, `Qy = I` over `n` stages, so that `H = Qu`.
    fn solve_both_with_h(qu: &Mat<f64>, n: usize) -> [Result<()>; 2] {
        let (a, b) = (Mat::<f64>::identity(6, 6), Mat::<f64>::zeros(6, 4));
        let (c, qy) = (Mat::<f64>::zeros(3, 6), Mat::<f64>::identity(3, 3));
        let (w, x, mut u) = (vec![0.0; 3 * n], vec![0.0; 6], vec![0.0; 4 * n]);
        let mut ws = RiccatiWorkspace::new(6, 4, 3, n, false);
        let p = Problem {
            a: a.as_ref(),
            b: b.as_ref(),
            c: c.as_ref(),
            qy: qy.as_ref(),
            qu: qu.as_ref(),
            qf: None,
            w: &w,
            x: &x,
            qdu: None,
        };
        [
            ws.solve_fixed::<6, 4, 3>(&p, &mut u),
            ws.solve_general(&p, &mut u),
        ]
    }

    #[test]
    fn indefinite_h_is_an_error_in_both_paths() {
        // The recursion runs backwards: the first stage it factors is the last, i = N − 1 = 2.
        let want = numerical(
            "Riccati",
            "Qu + BᵀPB is not positive definite at stage 2 of 3",
        );
        let got = solve_both_with_h(&-Mat::<f64>::identity(4, 4), 3);
        assert_eq!(got, [Err(want.clone()), Err(want)]);
    }

    /// `H = Qu = diag(1, 1, 1, 1e-14)`: condition 1e14 > 1e12 at the first stage factored.
    #[test]
    fn ill_conditioned_h_names_its_stage_and_condition() {
        let qu = Mat::from_fn(4, 4, |i, j| match (i == j, i) {
            (true, 3) => 1e-14,
            (true, _) => 1.0,
            _ => 0.0,
        });
        for got in solve_both_with_h(&qu, 2) {
            let msg = got.unwrap_err().to_string();
            assert!(
                msg.starts_with(
                    "numerical failure: Riccati: Qu + BᵀPB is too ill-conditioned at stage 1 of 2 \
                     (condition ≥ 1.0e14 > 1e12"
                ) && msg.ends_with("use the qr solver"),
                "{msg}"
            );
        }
    }
}
