//! Square-root (QR) backward recursion for the criterion of DESIGN §2.3–2.4, in O(N).
//!
//! Minimises, with `A`, `B` frozen over the horizon and `x_{i+1} = A x_i + B u_i`,
//! `Σ_{i<N} ‖Sy(C x_{i+1} − w_{i+1})‖² + ‖Su u_i‖² [+ ‖Sdu(u_i − u_{i−1})‖²] [+ ‖Sf x_N‖²]`
//! with `u_{−1} = u_prev`. With the rate term the state is augmented, `z_i = [x_i; u_{i−1}]`,
//! `z_{i+1} = Ā z_i + B̄ u_i`, `Ā = [A 0; 0 0]`, `B̄ = [B; I]`; without it `z = x`.
//!
//! The cost-to-go is kept as a square root, `V_{i+1}(z) = ‖R_{i+1} z − r_{i+1}‖²`
//! (`R_N = [Sf 0]` or nothing). Stage `i` stacks, in the columns `[u_i, z_i | rhs]`,
//!
//! ```text
//! [ Su          0              | 0        ]
//! [ Sdu         [0  −Sdu]      | 0        ]   (rate only)
//! [ Sy C B      [Sy C A  0]    | Sy w_i+1 ]
//! [ R_{i+1} B̄   R_{i+1} Ā      | r_{i+1}  ]
//! ```
//!
//! and one Householder QR turns it into `[R_uu R_uz; 0 R_i]` with right-hand side `[ζ_i; r_i]`,
//! so that for *any* `u_i, z_i` the stage cost plus `V_{i+1}` equals
//! `‖R_uu u_i + R_uz z_i − ζ_i‖² + ‖R_i z_i − r_i‖² + const`. Nothing of `CᵀQyC` or a Riccati
//! difference is ever formed: the numerics are those of the one-shot QR of
//! [`crate::mpc::solve::staircase`], at O(N) cost.
//!
//! `R_i` need not be triangular: any matrix with the same `R_iᵀR_i` (and `r_i` to match) is a
//! square root of the same cost-to-go. So a stage whose rows below its u-pivots still fit the
//! next stage's `m` rows eliminates its u-columns only and hands those rows on as `R_i`
//! ([`SqrtWorkspace::plan`]); the next stage, with more rows, triangularises again. The
//! reflectors form one dependent chain over the whole sweep (each stage needs all of
//! `R_{i+1}`; each column the previous reflector), so this is what the sweep's time follows:
//! for the robot at N = 10 it has 58 reflectors instead of 100.
//!
//! Summing the identity over the stages gives the condensed criterion as
//! `J(u) = ‖L u − ζ(x, w, u_prev)‖² + const`, with `L` block lower triangular (diagonal blocks
//! `R_uu,i`, block `(i, j<i)` = `R_uz,i Ā^{i−1−j} B̄`). Hence the condensed Hessian is
//! `H = LᵀL = GᵀQ̄yG + Q̄u [+ DᵀQ̄duD] [+ ΓᵀQfΓ]` (the criterion is `uᵀHu + 2gᵀu + const`), and
//! `H⁻¹v` costs one backward (`L⁻ᵀ`) and one forward (`L⁻¹`) sweep over the stages:
//! [`SqrtWorkspace::hessian_solve`].
//!
//! [`SqrtWorkspace::factor`] does everything that depends on the model and the weights only;
//! [`SqrtWorkspace::solve`] applies the stored reflectors to the data (`x`, `w`, `u_prev`).
//! [`SqrtWorkspace::factor_solve`] (the control step's call) does both in one backward sweep:
//! the right-hand side column `[0; Sy w_{i+1}; r_{i+1}]` is appended to every stage matrix and
//! transformed by the QR's own trailing-column updates (the augmented least-squares QR), so
//! that `[ζ_i; r_i]` falls out of the factorisation, no reflector is applied afterwards and the
//! Gram entries of [`SqrtWorkspace::solve`]'s compact apply are only formed should a `solve`
//! follow. All buffers are sized in [`SqrtWorkspace::new`]; no call allocates.

use faer::MatRef;

use crate::error::{numerical, Error, Result};
use crate::linalg::kernels::{axpy8_with, axpy_with, dot_with, madd, simd};
use crate::linalg::lanes::V4;
use crate::linalg::scratch::{total, Count};

/// Smallest `min |R_uu,ii| / max |R_uu,ii|` over the stages that [`SqrtWorkspace::factor`]
/// accepts (as for the one-shot QR solve: below it the criterion is numerically singular in u).
const MIN_PIVOT_RATIO: f64 = 1e-14;

/// Workspace of the square-root recursion; sized once, reused every step.
#[derive(Clone, Debug)]
pub struct SqrtWorkspace {
    nx: usize,
    nu: usize,
    ny: usize,
    n: usize,
    terminal: bool,
    rate: bool,
    /// Augmented state size (`nx`, or `nx + nu` with the rate weight).
    nz: usize,
    /// Rows of the fixed part of a stage (`nu [+ nu] + ny`).
    m0: usize,
    /// Rows of a stage matrix (`m0 + nz` rounded up to a multiple of 8, the padding rows zero)
    /// and its columns (`nu + nz`).
    m: usize,
    c: usize,
    /// Copies of `A` (nx × nx), `B` (nx × nu), `Sy` (ny × ny), column-major.
    a: Vec<f64>,
    b: Vec<f64>,
    sy: Vec<f64>,
    /// `Sy C` (ny × nx).
    syc: Vec<f64>,
    /// The fixed rows of every stage, zero-padded to a full stage (m × c).
    top: Vec<f64>,
    /// `[B̄ Ā]` (nz × c).
    bz: Vec<f64>,
    /// `R_{i+1}` during the backward sweep, in rows `m0..m0 + nz` of m-row columns (m × nz,
    /// zero elsewhere), so that a stage column is `top + rnext · [B̄ Ā]` on full columns.
    rnext: Vec<f64>,
    /// Every stage's `R` (on and above the diagonal, zero below; after a u-only stage, see
    /// [`SqrtWorkspace::plan`], its z-columns below row `nu` hold the `R_i` handed on), stage
    /// `i` at `i·m·c`,
    /// column-major m × c; its unnormalised Householder vectors `u_j` (same layout), factors
    /// `g_j` (stage `i` at `i·c`) and scaled Gram entries `g_j u_jᵀ u_l` (stage `i` at `i·c·c`,
    /// see [`stage_qr`]).
    stages: Vec<f64>,
    vs: Vec<f64>,
    taus: Vec<f64>,
    gram: Vec<f64>,
    /// `1 / R_uu,pp` of every stage (stage `i` at `i·nu`).
    rinv: Vec<f64>,
    /// Right-hand side of a stage (m) and scratch (m).
    rhs: Vec<f64>,
    scratch: Vec<f64>,
    /// `z_i` (or `λ_i`) of the forward and Hessian sweeps (nz) and a second one (nz).
    zv: Vec<f64>,
    zt: Vec<f64>,
    /// The backward sweeps' carried right-hand side `r_{i+1}` (its first `h` of m entries).
    carry: Vec<f64>,
    factored: bool,
    /// `gram` holds the Gram entries of the current factor ([`SqrtWorkspace::factor`] forms
    /// them, [`SqrtWorkspace::factor_solve`] does not; [`SqrtWorkspace::solve`] forms them then).
    gram_ready: bool,
    /// Use the AVX2 + FMA instantiation.
    simd: bool,
}

/// Shape error for argument `name` (only built on failure).
fn shape(name: &'static str, expected: (usize, usize), found: (usize, usize)) -> Error {
    Error::Shape {
        name,
        expected: format!("({}, {})", expected.0, expected.1),
        found: format!("({}, {})", found.0, found.1),
    }
}

fn check(name: &'static str, m: MatRef<'_, f64>, rows: usize, cols: usize) -> Result<()> {
    if (m.nrows(), m.ncols()) == (rows, cols) {
        Ok(())
    } else {
        Err(shape(name, (rows, cols), (m.nrows(), m.ncols())))
    }
}

/// `m` (r × c) into `out[j·ld + off + i] = m[(i, j)]`: whole columns from a column-major view.
fn copy_block(m: MatRef<'_, f64>, out: &mut [f64], ld: usize, off: usize) {
    let r = m.nrows();
    if let Some(mc) = m.try_as_col_major() {
        for j in 0..m.ncols() {
            out[j * ld + off..j * ld + off + r].copy_from_slice(mc.col(j).as_slice());
        }
    } else {
        for j in 0..m.ncols() {
            for i in 0..r {
                out[j * ld + off + i] = m[(i, j)];
            }
        }
    }
}

fn check_len(name: &'static str, v: &[f64], len: usize) -> Result<()> {
    if v.len() == len {
        Ok(())
    } else {
        Err(shape(name, (len, 1), (v.len(), 1)))
    }
}

mod stage;

use stage::{apply_stage, apply_stage_v, build_col, rows, stage_gram, stage_qr, stage_qr_v};

impl SqrtWorkspace {
    /// The shape of a stage for these sizes: augmented state `nz`, fixed rows `m0`, padded rows
    /// `m`, columns `c`.
    fn shape<T: Count>(nx: T, nu: T, ny: T, rate: bool) -> [T; 4] {
        let nz = nx + T::when(rate, nu);
        let m0 = nu + T::when(rate, nu) + ny;
        [nz, m0, (m0 + nz).pad8(), nu + nz]
    }

    /// Lengths of the buffers `a, b, sy, syc, top, bz, rnext, stages, vs, taus, gram, rinv,
    /// rhs, scratch, zv, zt, carry`: the one place they are sized ([`SqrtWorkspace::new`],
    /// [`SqrtWorkspace::elements`]).
    fn lengths<T: Count>(nx: T, nu: T, ny: T, n: T, rate: bool) -> [T; 17] {
        let [nz, _, m, c] = Self::shape(nx, nu, ny, rate);
        [
            nx * nx,
            nx * nu,
            ny * ny,
            ny * nx,
            m * c,
            nz * c,
            m * nz,
            n * m * c,
            n * m * c,
            n * c,
            n * c * c,
            n * nu,
            m,
            m,
            nz,
            nz,
            m,
        ]
    }

    /// `f64` elements [`SqrtWorkspace::new`] allocates for these sizes (as `f64`: no overflow).
    pub fn elements(nx: usize, nu: usize, ny: usize, n: usize, rate: bool) -> f64 {
        let of = <f64 as Count>::of;
        total(&Self::lengths(of(nx), of(nu), of(ny), of(n), rate))
    }

    /// Allocates the workspace for `nx`, `nu`, `ny`, horizon `n` (≥ 1), with or without the
    /// terminal weight `Sf` and the rate weight `Sdu`.
    pub fn new(nx: usize, nu: usize, ny: usize, n: usize, terminal: bool, rate: bool) -> Self {
        let [nz, m0, m, c] = Self::shape(nx, nu, ny, rate);
        let [a, b, sy, syc, top, bz, rnext, stages, vs, taus, gram, rinv, rhs, scratch, zv, zt, carry] =
            Self::lengths(nx, nu, ny, n, rate).map(|len| vec![0.0; len]);
        // The constant part of [B̄ Ā]: the identity of B̄ (rate only); `prepare` writes the rest.
        let mut bz = bz;
        if rate {
            for q in 0..nu {
                bz[q * nz + nx + q] = 1.0;
            }
        }
        Self {
            nx,
            nu,
            ny,
            n,
            terminal,
            rate,
            nz,
            m0,
            m,
            c,
            a,
            b,
            sy,
            syc,
            top,
            bz,
            rnext,
            stages,
            vs,
            taus,
            gram,
            rinv,
            rhs,
            scratch,
            zv,
            zt,
            carry,
            factored: false,
            gram_ready: false,
            simd: simd::enabled(),
        }
    }

    /// Selects the AVX2 + FMA code path (`true`, honoured only if the CPU has it) or the
    /// portable one; returns whether the SIMD path is now in use. The default follows
    /// [`simd::enabled`]. For comparing the two paths.
    pub fn set_simd(&mut self, on: bool) -> bool {
        self.simd = on && simd::detected();
        self.simd
    }

    /// Horizon `N` the workspace was sized for.
    pub fn horizon(&self) -> usize {
        self.n
    }

    /// Factors the criterion for this step: `A` (nx × nx), `B` (nx × nu), `C` (ny × nx) and the
    /// square-root weights `Sy` (ny × ny), `Su` (nu × nu), `Sf` (nx × nx, exactly when built
    /// with `terminal`), `Sdu` (nu × nu, exactly when built with `rate`). Fails, leaving no
    /// usable factor, when the criterion is numerically singular in `u` (e.g. `Su = 0` with
    /// `nu > ny` and no rate weight).
    pub fn factor(
        &mut self,
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        c: MatRef<'_, f64>,
        sy: MatRef<'_, f64>,
        su: MatRef<'_, f64>,
        sf: Option<MatRef<'_, f64>>,
        sdu: Option<MatRef<'_, f64>>,
    ) -> Result<()> {
        self.factored = false;
        self.check_factor(a, b, c, sy, su, sf, sdu)?;
        self.prepare(a, b, c, sy, su, sf, sdu);
        let (dmin, dmax) = self.run_stages();
        Self::pivots(dmin, dmax)?;
        self.factored = true;
        self.gram_ready = true;
        Ok(())
    }

    /// [`SqrtWorkspace::factor`] followed by [`SqrtWorkspace::solve`] on the same data, in one
    /// backward sweep: the right-hand side `[0; Sy w_{i+1}; r_{i+1}]` rides along as one more
    /// column of every stage QR, so that `[ζ_i; r_i]` falls out of the factorisation (the
    /// augmented least-squares QR) and no reflector is applied afterwards. The same arguments,
    /// checks (all of them before any work) and errors as the two calls; on success the factor
    /// serves later [`SqrtWorkspace::solve`] and [`SqrtWorkspace::hessian_solve`] calls as one
    /// from `factor` would. On error `u` is unspecified.
    #[allow(clippy::too_many_arguments)]
    pub fn factor_solve(
        &mut self,
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        c: MatRef<'_, f64>,
        sy: MatRef<'_, f64>,
        su: MatRef<'_, f64>,
        sf: Option<MatRef<'_, f64>>,
        sdu: Option<MatRef<'_, f64>>,
        x: &[f64],
        w: &[f64],
        u_prev: &[f64],
        u: &mut [f64],
    ) -> Result<()> {
        self.factored = false;
        self.check_factor(a, b, c, sy, su, sf, sdu)?;
        self.check_solve(x, w, u_prev, u)?;
        self.prepare(a, b, c, sy, su, sf, sdu);
        #[cfg(target_arch = "x86_64")]
        let (dmin, dmax) = if self.simd {
            // SAFETY: `simd` is only set when AVX2 and FMA were detected on this CPU.
            unsafe { self.fused_avx2(x, w, u_prev, u) }
        } else {
            self.fused_impl::<false>(x, w, u_prev, u)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let (dmin, dmax) = self.fused_impl::<false>(x, w, u_prev, u);
        Self::pivots(dmin, dmax)?;
        self.factored = true;
        self.gram_ready = false;
        Self::finite(u)
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn fused_avx2(
        &mut self,
        x: &[f64],
        w: &[f64],
        u_prev: &[f64],
        u: &mut [f64],
    ) -> (f64, f64) {
        self.fused_impl::<true>(x, w, u_prev, u)
    }

    /// The fused backward sweep, then (with acceptable pivots) the forward sweep of
    /// [`SqrtWorkspace::solve`]; returns the smallest and largest `|R_uu,ii|`.
    #[inline(always)]
    fn fused_impl<const FMA: bool>(
        &mut self,
        x: &[f64],
        w: &[f64],
        u_prev: &[f64],
        u: &mut [f64],
    ) -> (f64, f64) {
        let (dmin, dmax) = match self.m {
            16 => self.stages::<FMA, 16, true>(w, u),
            24 => self.stages::<FMA, 24, true>(w, u),
            _ => self.stages::<FMA, 0, true>(w, u),
        };
        if Self::pivots(dmin, dmax).is_ok() {
            self.start(x, u_prev);
            self.forward::<FMA>(u);
        }
        (dmin, dmax)
    }

    /// `z_0 = [x; u_prev]` into `zv`.
    fn start(&mut self, x: &[f64], u_prev: &[f64]) {
        let nx = self.nx;
        self.zv[..nx].copy_from_slice(x);
        if self.rate {
            self.zv[nx..].copy_from_slice(u_prev);
        }
    }

    /// The singularity test of [`SqrtWorkspace::factor`] on the pivot range.
    fn pivots(dmin: f64, dmax: f64) -> Result<()> {
        if dmin.is_nan() || !dmax.is_finite() {
            return Err(numerical(
                "square-root solve",
                format!(
                    "the criterion overflows (|R_uu,ii| up to {dmax:.1e}, smallest {dmin:.1e}: \
                     model or weights out of range)"
                ),
            ));
        }
        if dmin <= MIN_PIVOT_RATIO * dmax {
            return Err(numerical(
                "square-root solve",
                format!(
                    "the criterion is singular in u (min/max |R_uu,ii| = {dmin:.1e}/{dmax:.1e} \
                     ≤ {MIN_PIVOT_RATIO:.0e}); check qu"
                ),
            ));
        }
        Ok(())
    }

    /// The non-finite test of [`SqrtWorkspace::solve`] on its result.
    fn finite(u: &[f64]) -> Result<()> {
        if u.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            let i = u.iter().position(|v| !v.is_finite()).unwrap_or(0);
            Err(numerical(
                "square-root solve",
                format!("the solve produced a non-finite input u[{i}] = {}", u[i]),
            ))
        }
    }

    /// The argument checks of [`SqrtWorkspace::solve`].
    fn check_solve(&self, x: &[f64], w: &[f64], u_prev: &[f64], u: &[f64]) -> Result<()> {
        check_len("x", x, self.nx)?;
        check_len("w", w, self.n * self.ny)?;
        check_len("u", u, self.n * self.nu)?;
        if self.rate {
            check_len("u_prev", u_prev, self.nu)?;
        }
        Ok(())
    }

    /// The argument checks of [`SqrtWorkspace::factor`].
    #[allow(clippy::too_many_arguments)]
    fn check_factor(
        &self,
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        c: MatRef<'_, f64>,
        sy: MatRef<'_, f64>,
        su: MatRef<'_, f64>,
        sf: Option<MatRef<'_, f64>>,
        sdu: Option<MatRef<'_, f64>>,
    ) -> Result<()> {
        let (nx, nu, ny) = (self.nx, self.nu, self.ny);
        check("a", a, nx, nx)?;
        check("b", b, nx, nu)?;
        check("c", c, ny, nx)?;
        check("sy", sy, ny, ny)?;
        check("su", su, nu, nu)?;
        match (self.terminal, sf) {
            (true, Some(sf)) => check("sf", sf, nx, nx)?,
            (false, None) => {}
            (true, None) => {
                return Err(numerical("square-root solve", "terminal weight Sf missing"))
            }
            (false, Some(_)) => {
                return Err(numerical(
                    "square-root solve",
                    "Sf given to a workspace built without terminal weight",
                ))
            }
        }
        match (self.rate, sdu) {
            (true, Some(sdu)) => check("sdu", sdu, nu, nu)?,
            (false, None) => {}
            (true, None) => return Err(numerical("square-root solve", "rate weight Sdu missing")),
            (false, Some(_)) => {
                return Err(numerical(
                    "square-root solve",
                    "Sdu given to a workspace built without rate weight",
                ))
            }
        }
        Ok(())
    }

    /// Sets up, from checked arguments of [`SqrtWorkspace::factor`], everything its backward
    /// sweep starts from: the copies of `A`, `B`, `Sy`, the fixed rows, `[B̄ Ā]`, `R_N`.
    ///
    /// Only the entries that depend on the arguments are written: the zeros of `top`, `bz`
    /// and `rnext` outside their blocks (and the identity of `B̄`) are those of
    /// [`SqrtWorkspace::new`], and no stage writes there. `Sy C` skips the exact zeros of `C`
    /// and `Sy C [B A]` the all-zero columns of `Sy C` (a selection `C = [I 0]` halves it):
    /// a skipped term is an exact `+ 0` of the generic loop, so the entries are the same.
    #[allow(clippy::too_many_arguments)]
    fn prepare(
        &mut self,
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
        c: MatRef<'_, f64>,
        sy: MatRef<'_, f64>,
        su: MatRef<'_, f64>,
        sf: Option<MatRef<'_, f64>>,
        sdu: Option<MatRef<'_, f64>>,
    ) {
        let (nx, nu, ny, nz, m0, m) = (self.nx, self.nu, self.ny, self.nz, self.m0, self.m);
        copy_block(a, &mut self.a, nx, 0);
        copy_block(b, &mut self.b, nx, 0);
        copy_block(sy, &mut self.sy, ny, 0);

        // Fixed rows: [Su 0], [Sdu 0 −Sdu], [Sy C B̄, Sy C Ā].
        let ry = m0 - ny;
        copy_block(su, &mut self.top, m, 0);
        if let Some(sdu) = sdu {
            copy_block(sdu, &mut self.top, m, nu);
            let neg = &mut self.top[(nu + nx) * m..];
            copy_block(sdu, neg, m, nu);
            for q in 0..nu {
                for v in &mut neg[q * m + nu..q * m + 2 * nu] {
                    *v = -*v;
                }
            }
        }
        // Sy C (ny × nx), the columns of Sy summed in the order r = 0, 1, … over the non-zero
        // C[r, k]; the columns of Sy C that are not all zero go to `live[..nlive]` (with more
        // than 64 columns, `every`: all of them are used).
        let (mut live, mut nlive, every) = ([0usize; 64], 0, nx > 64);
        for k in 0..nx {
            let mut any = false;
            for p in 0..ny {
                let mut acc = 0.0;
                for r in 0..ny {
                    let crk = c[(r, k)];
                    if crk != 0.0 {
                        acc += self.sy[r * ny + p] * crk;
                    }
                }
                self.syc[k * ny + p] = acc;
                any |= acc != 0.0;
            }
            if any && !every {
                live[nlive] = k;
                nlive += 1;
            }
        }
        // Sy C [B A] column by column, each entry summed in a register in the order
        // k = 0, 1, … of an axpy per column of Sy C.
        for q in 0..nu + nx {
            let src = if q < nu {
                &self.b[q * nx..(q + 1) * nx]
            } else {
                &self.a[(q - nu) * nx..(q - nu + 1) * nx]
            };
            for p in 0..ny {
                let mut acc = 0.0;
                if every {
                    for (k, &sk) in src.iter().enumerate() {
                        acc = madd::<false>(sk, self.syc[k * ny + p], acc);
                    }
                } else {
                    for &k in &live[..nlive] {
                        acc = madd::<false>(src[k], self.syc[k * ny + p], acc);
                    }
                }
                self.top[q * m + ry + p] = acc;
            }
        }
        // [B̄ Ā] = [[B, A, 0]; [I, 0, 0]]: the B and A blocks.
        for q in 0..nu {
            self.bz[q * nz..q * nz + nx].copy_from_slice(&self.b[q * nx..(q + 1) * nx]);
        }
        for q in 0..nx {
            self.bz[(nu + q) * nz..(nu + q) * nz + nx]
                .copy_from_slice(&self.a[q * nx..(q + 1) * nx]);
        }
        // R_N = [Sf 0] (full; see `plan` for the later ones), in rows m0..m0 + nz; zeros below.
        for rk in self.rnext.chunks_exact_mut(m) {
            rk[m0..].fill(0.0);
        }
        if let Some(sf) = sf {
            copy_block(sf, &mut self.rnext, m, m0);
        }
    }

    /// The backward sweep of [`SqrtWorkspace::factor`] over the stages, from `R_N` in `rnext`;
    /// returns the smallest and largest `|R_uu,ii|`. With `FUSED` (for
    /// [`SqrtWorkspace::factor_solve`]) the right-hand side `[0; Sy w_{i+1}; r_{i+1}]` is the
    /// extra column of every stage QR, `ζ_i` goes into `u` (N·nu) and `r_i` is carried in
    /// `carry` (from `r_N = 0`); the Gram entries are not formed. Without it `w`, `u` are not
    /// read.
    #[inline(always)]
    fn stages<const FMA: bool, const MP: usize, const FUSED: bool>(
        &mut self,
        w: &[f64],
        u: &mut [f64],
    ) -> (f64, f64) {
        let (nu, ny, nz, m0, cc) = (self.nu, self.ny, self.nz, self.m0, self.c);
        let m = rows::<MP>(self.m);
        let ry = m0 - ny;
        let (mut dmin, mut dmax) = (f64::INFINITY, 0.0f64);
        let mut h = self.rows_n();
        if FUSED {
            self.carry.fill(0.0);
        }
        for i in (0..self.n).rev() {
            let (cnt, hi) = self.plan(i, h);
            let rhs = &mut self.rhs[..m];
            if FUSED {
                rhs.fill(0.0);
                let wi = &w[i * ny..(i + 1) * ny];
                for k in 0..ny {
                    axpy_with::<FMA>(wi[k], &self.sy[k * ny..(k + 1) * ny], &mut rhs[ry..m0]);
                }
                rhs[m0..m0 + h].copy_from_slice(&self.carry[..h]);
            }
            let st = &mut self.stages[i * m * cc..(i + 1) * m * cc];
            // Column q = top[:, q] + Σ_k bz[k, q] R_{i+1}[:, k] (R_{i+1} already in rows m0..).
            for ((col, tq), bq) in st
                .chunks_exact_mut(m)
                .zip(self.top.chunks_exact(m))
                .zip(self.bz.chunks_exact(nz))
            {
                match (MP, m0 / 4) {
                    (16, 0) => build_col::<FMA, 4, 0>(tq, bq, &self.rnext, col),
                    (16, 1) => build_col::<FMA, 4, 1>(tq, bq, &self.rnext, col),
                    (16, _) => build_col::<FMA, 4, 2>(tq, bq, &self.rnext, col),
                    (24, 0) => build_col::<FMA, 6, 0>(tq, bq, &self.rnext, col),
                    (24, 1) => build_col::<FMA, 6, 1>(tq, bq, &self.rnext, col),
                    (24, _) => build_col::<FMA, 6, 2>(tq, bq, &self.rnext, col),
                    _ => {
                        col.copy_from_slice(tq);
                        for (&bkq, rk) in bq.iter().zip(self.rnext.chunks_exact(m)) {
                            axpy8_with::<FMA>(bkq, rk, col);
                        }
                    }
                }
            }
            let us = &mut self.vs[i * m * cc..(i + 1) * m * cc];
            let g = &mut self.taus[i * cc..(i + 1) * cc];
            let f = &mut self.gram[i * cc * cc..(i + 1) * cc * cc];
            let d = &mut self.scratch;
            match MP {
                16 => stage_qr_v::<FMA, 4, FUSED>(cc, cnt, st, us, g, f, d, rhs),
                24 => stage_qr_v::<FMA, 6, FUSED>(cc, cnt, st, us, g, f, d, rhs),
                _ => stage_qr::<FMA, MP, FUSED>(m, cc, cnt, st, us, g, f, d, rhs),
            }
            if FUSED {
                u[i * nu..(i + 1) * nu].copy_from_slice(&rhs[..nu]);
                self.carry[..hi].copy_from_slice(&rhs[nu..nu + hi]);
            }
            for d in 0..nu {
                let v = st[d * m + d];
                self.rinv[i * nu + d] = 1.0 / v;
                // A NaN pivot sticks (`f64::min`/`max` would drop it): `pivots` reports it.
                let a = v.abs();
                dmin = if a < dmin || a.is_nan() { a } else { dmin };
                dmax = if a > dmax || a.is_nan() { a } else { dmax };
            }
            // R_i, the `hi` rows below the u-pivots of the z-columns (the triangle after a
            // full stage), into rows m0.. of `rnext`: all m − m0 rows, the ones past `hi` being
            // zero in both (below the triangle, or padding), by lane groups (no call).
            let len = m - m0;
            for (k, rk) in self.rnext.chunks_exact_mut(m).enumerate() {
                let src = &st[(nu + k) * m + nu..(nu + k) * m + nu + len];
                let dst = &mut rk[m0..];
                let mut r = 0;
                while r + 4 <= len {
                    V4::load(&src[r..r + 4]).store(&mut dst[r..r + 4]);
                    r += 4;
                }
                for (d, &v) in dst[r..len].iter_mut().zip(&src[r..len]) {
                    *d = v;
                }
            }
            h = hi;
        }
        (dmin, dmax)
    }

    /// Rows of `R_N` the first stage receives: `nz` with the terminal weight, else none.
    fn rows_n(&self) -> usize {
        if self.terminal {
            self.nz
        } else {
            0
        }
    }

    /// Stage `i` of the backward sweeps, handed `R_{i+1}` as `h_next` rows: `(cnt, h)`, the
    /// number of its columns that get a reflector and the rows of the `R_i` it hands on. The
    /// cost-to-go needs a square root of `R_iᵀR_i`, not a triangular one, so a stage whose
    /// rows below its u-pivots (`h = m0 + h_next − nu`) still fit the next stage (`m0 + h ≤ m`),
    /// or the last one (`i = 0`: nothing follows), eliminates its `nu` u-columns only and hands
    /// those rows on as they are; otherwise it triangularises its z-columns too (`cnt = c`,
    /// `h = nz`). For the robot (`m0 = 7`, `nz = 6`, `m = 16`) every other stage is
    /// u-only, and the chain of dependent reflectors shrinks by ≈ 40 %.
    fn plan(&self, i: usize, h_next: usize) -> (usize, usize) {
        let h = self.m0 + h_next - self.nu;
        if i == 0 || self.m0 + h <= self.m {
            (self.nu, h)
        } else {
            (self.c, self.nz)
        }
    }

    /// [`SqrtWorkspace::stages`] with the row count fixed at compile time where it is common.
    #[inline(always)]
    fn stages_any<const FMA: bool>(&mut self) -> (f64, f64) {
        match self.m {
            16 => self.stages::<FMA, 16, false>(&[], &mut []),
            24 => self.stages::<FMA, 24, false>(&[], &mut []),
            _ => self.stages::<FMA, 0, false>(&[], &mut []),
        }
    }

    fn run_stages(&mut self) -> (f64, f64) {
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is only set when AVX2 and FMA were detected on this CPU.
            return unsafe { self.stages_avx2() };
        }
        self.stages_any::<false>()
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn stages_avx2(&mut self) -> (f64, f64) {
        self.stages_any::<true>()
    }

    /// The unconstrained minimiser `u` (N·nu, time order `u_0..u_{N−1}`) for the state `x`
    /// (nx), the reference `w` (N·ny, step-major, `w_1..w_N`) and the previous input `u_prev`
    /// (nu; read only with the rate weight, may be empty otherwise), from the last successful
    /// [`SqrtWorkspace::factor`].
    pub fn solve(&mut self, x: &[f64], w: &[f64], u_prev: &[f64], u: &mut [f64]) -> Result<()> {
        if !self.factored {
            return Err(numerical("square-root solve", "no valid factor"));
        }
        self.check_solve(x, w, u_prev, u)?;
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is only set when AVX2 and FMA were detected on this CPU.
            unsafe { self.solve_avx2(x, w, u_prev, u) };
        } else {
            self.solve_impl::<false>(x, w, u_prev, u);
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.solve_impl::<false>(x, w, u_prev, u);
        Self::finite(u)
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn solve_avx2(&mut self, x: &[f64], w: &[f64], u_prev: &[f64], u: &mut [f64]) {
        self.solve_impl::<true>(x, w, u_prev, u)
    }

    /// The sweeps of [`SqrtWorkspace::solve`] on checked arguments.
    #[inline(always)]
    fn solve_impl<const FMA: bool>(&mut self, x: &[f64], w: &[f64], u_prev: &[f64], u: &mut [f64]) {
        if !self.gram_ready {
            self.grams::<FMA>();
            self.gram_ready = true;
        }
        match self.m {
            16 => self.backward::<FMA, 16>(w, u),
            24 => self.backward::<FMA, 24>(w, u),
            _ => self.backward::<FMA, 0>(w, u),
        }
        // Forward from z_0 = [x; u_prev].
        self.start(x, u_prev);
        self.forward::<FMA>(u);
    }

    /// Every stage's Gram entries from its stored reflectors ([`stage_gram`]).
    #[inline(always)]
    fn grams<const FMA: bool>(&mut self) {
        let (m, cc) = (self.m, self.c);
        for i in 0..self.n {
            let us = &self.vs[i * m * cc..(i + 1) * m * cc];
            let g = &self.taus[i * cc..(i + 1) * cc];
            let f = &mut self.gram[i * cc * cc..(i + 1) * cc * cc];
            match m {
                16 => stage_gram::<FMA, 16>(m, cc, us, g, f),
                24 => stage_gram::<FMA, 24>(m, cc, us, g, f),
                _ => stage_gram::<FMA, 0>(m, cc, us, g, f),
            }
        }
    }

    /// The backward sweep of [`SqrtWorkspace::solve`]: per stage
    /// `[0; Sy w_{i+1}; r_{i+1}] → Qᵀ(·) = [ζ_i; r_i; ·]`, `ζ_i` into `u`, from `r_N = 0`.
    #[inline(always)]
    fn backward<const FMA: bool, const MP: usize>(&mut self, w: &[f64], u: &mut [f64]) {
        let (nu, ny, n, m0, cc) = (self.nu, self.ny, self.n, self.m0, self.c);
        let m = rows::<MP>(self.m);
        let ry = m0 - ny;
        self.carry.fill(0.0);
        let mut h = self.rows_n();
        for i in (0..n).rev() {
            let (_, hi) = self.plan(i, h);
            let rhs = &mut self.rhs[..m];
            rhs.fill(0.0);
            let wi = &w[i * ny..(i + 1) * ny];
            for k in 0..ny {
                axpy_with::<FMA>(wi[k], &self.sy[k * ny..(k + 1) * ny], &mut rhs[ry..m0]);
            }
            rhs[m0..m0 + h].copy_from_slice(&self.carry[..h]);
            let us = &self.vs[i * m * cc..(i + 1) * m * cc];
            let g = &self.taus[i * cc..(i + 1) * cc];
            let f = &self.gram[i * cc * cc..(i + 1) * cc * cc];
            match MP {
                16 => apply_stage_v::<FMA, 4>(cc, us, g, f, rhs, &mut self.scratch),
                24 => apply_stage_v::<FMA, 6>(cc, us, g, f, rhs, &mut self.scratch),
                _ => apply_stage::<FMA, MP>(m, cc, us, g, f, rhs, &mut self.scratch),
            }
            u[i * nu..(i + 1) * nu].copy_from_slice(&rhs[..nu]);
            self.carry[..hi].copy_from_slice(&rhs[nu..nu + hi]);
            h = hi;
        }
    }

    /// `u ← L⁻¹ u` from `z_0` in `self.zv`: per stage `u_i = R_uu⁻¹ (u_i − R_uz z_i)`, then
    /// `z_{i+1} = Ā z_i + B̄ u_i`.
    #[inline(always)]
    fn forward<const FMA: bool>(&mut self, u: &mut [f64]) {
        let (nu, n, nz, m, cc) = (self.nu, self.n, self.nz, self.m, self.c);
        for i in 0..n {
            let st = &self.stages[i * m * cc..(i + 1) * m * cc];
            let rinv = &self.rinv[i * nu..(i + 1) * nu];
            let ui = &mut u[i * nu..(i + 1) * nu];
            let (zv, zt) = (&self.zv[..nz], &mut self.zt[..nz]);
            // Ā z_i first (it does not wait for u_i), then B̄ u_i: z_{i+1} = [B̄ Ā] [u_i; z_i].
            zt.fill(0.0);
            for (k, &zk) in zv.iter().enumerate() {
                let col = &self.bz[(nu + k) * nz..(nu + k + 1) * nz];
                for (t, &a) in zt.iter_mut().zip(col) {
                    *t = madd::<FMA>(zk, a, *t);
                }
            }
            for (k, &zk) in zv.iter().enumerate() {
                let col = &st[(nu + k) * m..(nu + k) * m + nu];
                for (x, &r) in ui.iter_mut().zip(col) {
                    *x = madd::<FMA>(-zk, r, *x);
                }
            }
            for p in (0..nu).rev() {
                let v = ui[p] * rinv[p];
                ui[p] = v;
                for (x, &r) in ui[..p].iter_mut().zip(&st[p * m..p * m + p]) {
                    *x = madd::<FMA>(-v, r, *x);
                }
            }
            for (q, &uq) in ui.iter().enumerate() {
                let col = &self.bz[q * nz..(q + 1) * nz];
                for (t, &b) in zt.iter_mut().zip(col) {
                    *t = madd::<FMA>(uq, b, *t);
                }
            }
            std::mem::swap(&mut self.zv, &mut self.zt);
        }
    }

    /// `rhs ← H⁻¹ rhs` (N·nu, time order), `H = LᵀL` the condensed Hessian of the criterion in
    /// `u` from the last [`SqrtWorkspace::factor`] (`J(u) = uᵀHu + 2gᵀu + const`, so the
    /// unconstrained minimiser is `−H⁻¹g`). O(N): one backward and one forward sweep. Without a
    /// valid factor `rhs` is filled with NaN.
    ///
    /// # Panics
    /// If `rhs.len() != N·nu`.
    pub fn hessian_solve(&mut self, rhs: &mut [f64]) {
        assert_eq!(
            rhs.len(),
            self.n * self.nu,
            "hessian_solve: rhs must hold N·nu values"
        );
        if !self.factored {
            rhs.fill(f64::NAN);
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is only set when AVX2 and FMA were detected on this CPU.
            unsafe { self.hessian_avx2(rhs) };
            return;
        }
        self.hessian_impl::<false>(rhs);
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hessian_avx2(&mut self, rhs: &mut [f64]) {
        self.hessian_impl::<true>(rhs)
    }

    #[inline(always)]
    fn hessian_impl<const FMA: bool>(&mut self, rhs: &mut [f64]) {
        let (nx, nu, n, nz, m, cc) = (self.nx, self.nu, self.n, self.nz, self.m, self.c);
        // y = L⁻ᵀ rhs: λ_N = 0; y_j = R_uu,j⁻ᵀ (rhs_j − B̄ᵀλ_{j+1}); λ_j = R_uz,jᵀ y_j + Āᵀλ_{j+1}.
        self.zv.fill(0.0);
        for j in (0..n).rev() {
            let st = &self.stages[j * m * cc..(j + 1) * m * cc];
            let rinv = &self.rinv[j * nu..(j + 1) * nu];
            let yj = &mut rhs[j * nu..(j + 1) * nu];
            let lam = &self.zv;
            for q in 0..nu {
                let mut t = dot_with::<FMA>(&self.b[q * nx..(q + 1) * nx], &lam[..nx]);
                if self.rate {
                    t += lam[nx + q];
                }
                yj[q] -= t;
            }
            for p in 0..nu {
                let v = (yj[p] - dot_with::<FMA>(&st[p * m..p * m + p], &yj[..p])) * rinv[p];
                yj[p] = v;
            }
            // λ_j: Aᵀλ_x into zt (zeros in the u part), plus R_uzᵀ y_j.
            self.zt.fill(0.0);
            for k in 0..nx {
                self.zt[k] = dot_with::<FMA>(&self.a[k * nx..(k + 1) * nx], &lam[..nx]);
            }
            for k in 0..nz {
                self.zt[k] += dot_with::<FMA>(&st[(nu + k) * m..(nu + k) * m + nu], yj);
            }
            std::mem::swap(&mut self.zv, &mut self.zt);
        }
        // v = L⁻¹ y from z_0 = 0.
        self.zv.fill(0.0);
        self.forward::<FMA>(rhs);
    }
}

impl crate::mpc::solve::qp::HessianSolve for SqrtWorkspace {
    /// [`SqrtWorkspace::hessian_solve`]: O(N) per constrained-QP normal.
    fn hessian_solve(&mut self, rhs: &mut [f64]) {
        SqrtWorkspace::hessian_solve(self, rhs);
    }
}

#[cfg(test)]
mod tests {
    use super::SqrtWorkspace;

    /// Reflector count and rows handed on per stage, from `i = n − 1` down to 0.
    fn schedule(ws: &SqrtWorkspace) -> Vec<(usize, usize)> {
        let mut h = ws.rows_n();
        (0..ws.n)
            .rev()
            .map(|i| {
                let (cnt, hi) = ws.plan(i, h);
                h = hi;
                (cnt, hi)
            })
            .collect()
    }

    #[test]
    fn the_robot_triangularises_every_other_stage() {
        // Robot, no terminal weight (the paper): R_N is empty, rows 7 + h ≤ 16.
        let ws = SqrtWorkspace::new(6, 4, 3, 10, false, false);
        let s = schedule(&ws);
        let full: Vec<usize> = (0..10).rev().filter(|&i| s[9 - i].0 == 10).collect();
        assert_eq!(full, [6, 4, 2], "{s:?}");
        assert_eq!(s.iter().map(|&(c, _)| c).sum::<usize>(), 58);
        assert_eq!(&s[..4], &[(4, 3), (4, 6), (4, 9), (10, 6)]);
        // With Sf, R_N has nz = 6 rows: u-only, full, u-only, ...; stage 0 always u-only.
        let s = schedule(&SqrtWorkspace::new(6, 4, 3, 10, true, false));
        assert_eq!(s.iter().map(|&(c, _)| c).sum::<usize>(), 64, "{s:?}");
        // Every block handed on fits the next stage's rows (stage 0 hands nothing on).
        for ws in [
            SqrtWorkspace::new(6, 4, 3, 33, true, true),
            SqrtWorkspace::new(5, 3, 1, 33, false, true),
            SqrtWorkspace::new(2, 1, 1, 33, false, false),
        ] {
            let s = schedule(&ws);
            for &(cnt, h) in &s[..s.len() - 1] {
                assert!(ws.m0 + h <= ws.m, "{s:?}");
                assert!(cnt == ws.nu || cnt == ws.c, "{s:?}");
            }
            assert_eq!(s[s.len() - 1].0, ws.nu, "{s:?}");
        }
    }
}
