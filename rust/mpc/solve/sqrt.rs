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
//! Summing the identity over the stages gives the condensed criterion as
//! `J(u) = ‖L u − ζ(x, w, u_prev)‖² + const`, with `L` block lower triangular (diagonal blocks
//! `R_uu,i`, block `(i, j<i)` = `R_uz,i Ā^{i−1−j} B̄`). Hence the condensed Hessian is
//! `H = LᵀL = GᵀQ̄yG + Q̄u [+ DᵀQ̄duD] [+ ΓᵀQfΓ]` (the criterion is `uᵀHu + 2gᵀu + const`), and
//! `H⁻¹v` costs one backward (`L⁻ᵀ`) and one forward (`L⁻¹`) sweep over the stages:
//! [`SqrtWorkspace::hessian_solve`].
//!
//! [`SqrtWorkspace::factor`] does everything that depends on the model and the weights only;
//! [`SqrtWorkspace::solve`] applies the stored reflectors to the data (`x`, `w`, `u_prev`).
//! All buffers are sized in [`SqrtWorkspace::new`]; neither call allocates.

use faer::MatRef;

use crate::error::{numerical, Error, Result};
use crate::linalg::kernels::{
    axpy8_with, axpy_with, copy_col_major, dot8_with, dot_with, madd, simd,
};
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
    /// The fixed rows of every stage (m0 × c).
    top: Vec<f64>,
    /// `[B̄ Ā]` (nz × c).
    bz: Vec<f64>,
    /// `R_{i+1}` during the backward sweep (nz × nz, column stride `nzp`).
    rnext: Vec<f64>,
    /// Column stride of `rnext` (`nz` rounded up to a multiple of 8, padding zero).
    nzp: usize,
    /// Every stage's `R` (on and above the diagonal, zero below), stage `i` at `i·m·c`,
    /// column-major m × c; its Householder vectors (same layout) and factors (stage `i` at `i·c`).
    stages: Vec<f64>,
    vs: Vec<f64>,
    taus: Vec<f64>,
    /// Right-hand side of a stage (m), the carried vector (nz) and a second one (nz).
    rhs: Vec<f64>,
    zv: Vec<f64>,
    zt: Vec<f64>,
    factored: bool,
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

fn check_len(name: &'static str, v: &[f64], len: usize) -> Result<()> {
    if v.len() == len {
        Ok(())
    } else {
        Err(shape(name, (len, 1), (v.len(), 1)))
    }
}

/// Householder QR of the column-major `mp × c` matrix `st` (`mp` a multiple of 8; rows past the
/// true row count are zero): `R` on and above the diagonal, zeros below; the reflectors
/// `H_j = I − τ_j v_j v_jᵀ` as full-length columns of `vs` (zero above row `j`, 1 at row `j`), so
/// that every update is one fixed-length, fully vectorised dot and axpy.
#[inline(always)]
fn householder_qr<const FMA: bool>(
    mp: usize,
    c: usize,
    st: &mut [f64],
    vs: &mut [f64],
    tau: &mut [f64],
) {
    for j in 0..c {
        let v = &mut vs[j * mp..(j + 1) * mp];
        let col = &mut st[j * mp..(j + 1) * mp];
        v[..=j].fill(0.0);
        v[j + 1..].copy_from_slice(&col[j + 1..]);
        let sq = dot8_with::<FMA>(v, v);
        if sq == 0.0 {
            tau[j] = 0.0;
            continue;
        }
        let alpha = col[j];
        let norm = (alpha * alpha + sq).sqrt();
        let beta = if alpha > 0.0 { -norm } else { norm };
        let t = (beta - alpha) / beta;
        tau[j] = t;
        let scale = 1.0 / (alpha - beta);
        v.iter_mut().for_each(|x| *x *= scale);
        v[j] = 1.0;
        col[j] = beta;
        col[j + 1..].fill(0.0);
        let v: &[f64] = v;
        for ck in st[(j + 1) * mp..c * mp].chunks_exact_mut(mp) {
            let s = t * dot8_with::<FMA>(v, ck);
            axpy8_with::<FMA>(-s, v, ck);
        }
    }
}

/// `Σ a_i b_i` on fixed-length columns (`L` a multiple of 8): fully unrolled.
#[inline(always)]
fn dot_fixed<const FMA: bool, const L: usize>(a: &[f64; L], b: &[f64; L]) -> f64 {
    let mut acc = [0.0f64; 8];
    for i in 0..L / 8 {
        for l in 0..8 {
            acc[l] = madd::<FMA>(a[i * 8 + l], b[i * 8 + l], acc[l]);
        }
    }
    ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]))
}

/// `y += alpha x` on fixed-length columns.
#[inline(always)]
fn axpy_fixed<const FMA: bool, const L: usize>(alpha: f64, x: &[f64; L], y: &mut [f64; L]) {
    for i in 0..L {
        y[i] = madd::<FMA>(alpha, x[i], y[i]);
    }
}

/// [`householder_qr`] with the row count `MP` known at compile time (the robot's stages), so
/// that every column operation is straight-line vector code.
#[inline(always)]
fn householder_fixed<const FMA: bool, const MP: usize>(
    c: usize,
    st: &mut [f64],
    vs: &mut [f64],
    tau: &mut [f64],
) {
    for j in 0..c {
        let v: &mut [f64; MP] = (&mut vs[j * MP..(j + 1) * MP]).try_into().unwrap();
        let col: &mut [f64; MP] = (&mut st[j * MP..(j + 1) * MP]).try_into().unwrap();
        for r in 0..MP {
            v[r] = if r > j { col[r] } else { 0.0 };
        }
        let sq = dot_fixed::<FMA, MP>(v, v);
        if sq == 0.0 {
            tau[j] = 0.0;
            continue;
        }
        let alpha = col[j];
        let norm = (alpha * alpha + sq).sqrt();
        let beta = if alpha > 0.0 { -norm } else { norm };
        let t = (beta - alpha) / beta;
        tau[j] = t;
        let scale = 1.0 / (alpha - beta);
        for x in v.iter_mut() {
            *x *= scale;
        }
        v[j] = 1.0;
        for r in 0..MP {
            if r > j {
                col[r] = 0.0;
            }
        }
        col[j] = beta;
        let v: &[f64; MP] = v;
        for ck in st[(j + 1) * MP..c * MP].chunks_exact_mut(MP) {
            let ck: &mut [f64; MP] = ck.try_into().unwrap();
            let s = t * dot_fixed::<FMA, MP>(v, ck);
            axpy_fixed::<FMA, MP>(-s, v, ck);
        }
    }
}

/// [`apply_qt`] with `MP` known at compile time.
#[inline(always)]
fn apply_qt_fixed<const FMA: bool, const MP: usize>(vs: &[f64], tau: &[f64], b: &mut [f64]) {
    let b: &mut [f64; MP] = b.try_into().unwrap();
    for (v, &t) in vs.chunks_exact(MP).zip(tau) {
        if t == 0.0 {
            continue;
        }
        let v: &[f64; MP] = v.try_into().unwrap();
        let s = t * dot_fixed::<FMA, MP>(v, b);
        axpy_fixed::<FMA, MP>(-s, v, b);
    }
}

/// `b ← Qᵀ b` (`b` of length `mp`, zero-padded) with the reflectors of [`householder_qr`].
#[inline(always)]
fn apply_qt<const FMA: bool>(mp: usize, vs: &[f64], tau: &[f64], b: &mut [f64]) {
    for (v, &t) in vs.chunks_exact(mp).zip(tau) {
        if t == 0.0 {
            continue;
        }
        let s = t * dot8_with::<FMA>(v, b);
        axpy8_with::<FMA>(-s, v, b);
    }
}

impl SqrtWorkspace {
    /// The shape of a stage for these sizes: augmented state `nz`, fixed rows `m0`, padded rows
    /// `m`, columns `c`, padded column stride `nzp` of `R_{i+1}`.
    fn shape<T: Count>(nx: T, nu: T, ny: T, rate: bool) -> [T; 5] {
        let nz = nx + T::when(rate, nu);
        let m0 = nu + T::when(rate, nu) + ny;
        [nz, m0, (m0 + nz).pad8(), nu + nz, nz.pad8()]
    }

    /// Lengths of the buffers `a, b, sy, syc, top, bz, rnext, stages, vs, taus, rhs, zv, zt`:
    /// the one place they are sized ([`SqrtWorkspace::new`], [`SqrtWorkspace::elements`]).
    fn lengths<T: Count>(nx: T, nu: T, ny: T, n: T, rate: bool) -> [T; 13] {
        let [nz, m0, m, c, nzp] = Self::shape(nx, nu, ny, rate);
        [
            nx * nx,
            nx * nu,
            ny * ny,
            ny * nx,
            m0 * c,
            nz * c,
            nz * nzp,
            n * m * c,
            n * m * c,
            n * c,
            m,
            nz,
            nz,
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
        let [nz, m0, m, c, nzp] = Self::shape(nx, nu, ny, rate);
        let [a, b, sy, syc, top, bz, rnext, stages, vs, taus, rhs, zv, zt] =
            Self::lengths(nx, nu, ny, n, rate).map(|len| vec![0.0; len]);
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
            nzp,
            stages,
            vs,
            taus,
            rhs,
            zv,
            zt,
            factored: false,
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
        let (nx, nu, ny, nz, m0) = (self.nx, self.nu, self.ny, self.nz, self.m0);

        self.factored = false;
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
        copy_col_major(a, &mut self.a);
        copy_col_major(b, &mut self.b);
        copy_col_major(sy, &mut self.sy);

        // Fixed rows: [Su 0], [Sdu 0 −Sdu], [Sy C B̄, Sy C Ā].
        self.top.fill(0.0);
        let ry = m0 - ny;
        for q in 0..nu {
            for p in 0..nu {
                self.top[q * m0 + p] = su[(p, q)];
            }
        }
        if let Some(sdu) = sdu {
            for q in 0..nu {
                for p in 0..nu {
                    self.top[q * m0 + nu + p] = sdu[(p, q)];
                    self.top[(nu + nx + q) * m0 + nu + p] = -sdu[(p, q)];
                }
            }
        }
        // Sy C (ny × nx), then Sy C [B A] column by column.
        for k in 0..nx {
            for p in 0..ny {
                let mut acc = 0.0;
                for r in 0..ny {
                    acc += sy[(p, r)] * c[(r, k)];
                }
                self.syc[k * ny + p] = acc;
            }
        }
        for q in 0..nu + nx {
            let src = if q < nu {
                &self.b[q * nx..(q + 1) * nx]
            } else {
                &self.a[(q - nu) * nx..(q - nu + 1) * nx]
            };
            let out = &mut self.top[q * m0 + ry..q * m0 + ry + ny];
            for (k, &sk) in src.iter().enumerate() {
                axpy_with::<false>(sk, &self.syc[k * ny..(k + 1) * ny], out);
            }
        }
        // [B̄ Ā] = [[B, A, 0]; [I, 0, 0]].
        self.bz.fill(0.0);
        for q in 0..nu {
            self.bz[q * nz..q * nz + nx].copy_from_slice(&self.b[q * nx..(q + 1) * nx]);
            if self.rate {
                self.bz[q * nz + nx + q] = 1.0;
            }
        }
        for q in 0..nx {
            self.bz[(nu + q) * nz..(nu + q) * nz + nx]
                .copy_from_slice(&self.a[q * nx..(q + 1) * nx]);
        }
        // R_N = [Sf 0] (full; the later R_i are triangular).
        self.rnext.fill(0.0);
        if let Some(sf) = sf {
            for q in 0..nx {
                for p in 0..nx {
                    self.rnext[q * self.nzp + p] = sf[(p, q)];
                }
            }
        }
        let (dmin, dmax) = self.run_stages();
        if dmin.is_nan() || !dmax.is_finite() || dmin <= MIN_PIVOT_RATIO * dmax {
            return Err(numerical(
                "square-root solve",
                format!(
                    "the criterion is singular in u (min/max |R_uu,ii| = {dmin:.1e}/{dmax:.1e} \
                     ≤ {MIN_PIVOT_RATIO:.0e}); check qu"
                ),
            ));
        }
        self.factored = true;
        Ok(())
    }

    /// The backward sweep of [`SqrtWorkspace::factor`] over the stages, from `R_N` in `rnext`;
    /// returns the smallest and largest
    /// `|R_uu,ii|`.
    #[inline(always)]
    fn stages<const FMA: bool>(&mut self) -> (f64, f64) {
        let (nu, nz, nzp, m0, m, cc) = (self.nu, self.nz, self.nzp, self.m0, self.m, self.c);
        let (mut dmin, mut dmax) = (f64::INFINITY, 0.0f64);
        for i in (0..self.n).rev() {
            let st = &mut self.stages[i * m * cc..(i + 1) * m * cc];
            for q in 0..cc {
                let col = &mut st[q * m..(q + 1) * m];
                col[..m0].copy_from_slice(&self.top[q * m0..(q + 1) * m0]);
                // R_{i+1} [B̄ Ā] column q = Σ_k bz[k, q] R_{i+1}[:, k], eight rows at a time
                // in registers.
                let bq = &self.bz[q * nz..(q + 1) * nz];
                for r0 in (0..nz).step_by(8) {
                    let mut acc = [0.0f64; 8];
                    for (k, &bkq) in bq.iter().enumerate() {
                        let rk = &self.rnext[k * nzp + r0..k * nzp + r0 + 8];
                        for l in 0..8 {
                            acc[l] = madd::<FMA>(bkq, rk[l], acc[l]);
                        }
                    }
                    let len = (nz - r0).min(8);
                    col[m0 + r0..m0 + r0 + len].copy_from_slice(&acc[..len]);
                }
            }
            let vs = &mut self.vs[i * m * cc..(i + 1) * m * cc];
            let tau = &mut self.taus[i * cc..(i + 1) * cc];
            match m {
                16 => householder_fixed::<FMA, 16>(cc, st, vs, tau),
                24 => householder_fixed::<FMA, 24>(cc, st, vs, tau),
                _ => householder_qr::<FMA>(m, cc, st, vs, tau),
            }
            for d in 0..nu {
                let v = st[d * m + d].abs();
                dmin = dmin.min(v);
                dmax = dmax.max(v);
            }
            // R_i = the trailing nz × nz triangle.
            for k in 0..nz {
                for p in 0..nz {
                    self.rnext[k * nzp + p] = if p <= k {
                        st[(nu + k) * m + nu + p]
                    } else {
                        0.0
                    };
                }
            }
        }
        (dmin, dmax)
    }

    fn run_stages(&mut self) -> (f64, f64) {
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is only set when AVX2 and FMA were detected on this CPU.
            return unsafe { self.stages_avx2() };
        }
        self.stages::<false>()
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn stages_avx2(&mut self) -> (f64, f64) {
        self.stages::<true>()
    }

    /// The unconstrained minimiser `u` (N·nu, time order `u_0..u_{N−1}`) for the state `x`
    /// (nx), the reference `w` (N·ny, step-major, `w_1..w_N`) and the previous input `u_prev`
    /// (nu; read only with the rate weight, may be empty otherwise), from the last successful
    /// [`SqrtWorkspace::factor`].
    pub fn solve(&mut self, x: &[f64], w: &[f64], u_prev: &[f64], u: &mut [f64]) -> Result<()> {
        if !self.factored {
            return Err(numerical("square-root solve", "no valid factor"));
        }
        check_len("x", x, self.nx)?;
        check_len("w", w, self.n * self.ny)?;
        check_len("u", u, self.n * self.nu)?;
        if self.rate {
            check_len("u_prev", u_prev, self.nu)?;
        }
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is only set when AVX2 and FMA were detected on this CPU.
            unsafe { self.solve_avx2(x, w, u_prev, u) };
        } else {
            self.solve_impl::<false>(x, w, u_prev, u);
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.solve_impl::<false>(x, w, u_prev, u);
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
        let (nx, nu, ny, n, nz, m0, m, cc) = (
            self.nx, self.nu, self.ny, self.n, self.nz, self.m0, self.m, self.c,
        );
        // Backward: rhs_i = [0; Sy w_{i+1}; r_{i+1}] → [ζ_i; r_i; ·].
        self.zv.fill(0.0);
        let ry = m0 - ny;
        for i in (0..n).rev() {
            let rhs = &mut self.rhs;
            rhs[..ry].fill(0.0);
            let wi = &w[i * ny..(i + 1) * ny];
            rhs[ry..m0].fill(0.0);
            for k in 0..ny {
                axpy_with::<FMA>(wi[k], &self.sy[k * ny..(k + 1) * ny], &mut rhs[ry..m0]);
            }
            rhs[m0..m0 + nz].copy_from_slice(&self.zv);
            let vs = &self.vs[i * m * cc..(i + 1) * m * cc];
            let tau = &self.taus[i * cc..(i + 1) * cc];
            match m {
                16 => apply_qt_fixed::<FMA, 16>(vs, tau, rhs),
                24 => apply_qt_fixed::<FMA, 24>(vs, tau, rhs),
                _ => apply_qt::<FMA>(m, vs, tau, rhs),
            }
            u[i * nu..(i + 1) * nu].copy_from_slice(&rhs[..nu]);
            self.zv.copy_from_slice(&rhs[nu..nu + nz]);
        }
        // Forward from z_0 = [x; u_prev].
        self.zv[..nx].copy_from_slice(x);
        if self.rate {
            self.zv[nx..].copy_from_slice(u_prev);
        }
        self.forward::<FMA>(u);
    }

    /// `u ← L⁻¹ u` from `z_0` in `self.zv`: per stage `u_i = R_uu⁻¹ (u_i − R_uz z_i)`, then
    /// `z_{i+1} = Ā z_i + B̄ u_i`.
    #[inline(always)]
    fn forward<const FMA: bool>(&mut self, u: &mut [f64]) {
        let (nx, nu, n, nz, m, cc) = (self.nx, self.nu, self.n, self.nz, self.m, self.c);
        for i in 0..n {
            let st = &self.stages[i * m * cc..(i + 1) * m * cc];
            let ui = &mut u[i * nu..(i + 1) * nu];
            for k in 0..nz {
                let zk = self.zv[k];
                let col = &st[(nu + k) * m..(nu + k) * m + nu];
                axpy_with::<FMA>(-zk, col, ui);
            }
            for p in (0..nu).rev() {
                let v = ui[p] / st[p * m + p];
                ui[p] = v;
                axpy_with::<FMA>(-v, &st[p * m..p * m + p], &mut ui[..p]);
            }
            // z_{i+1} = [A x_i + B u_i; u_i].
            let xt = &mut self.zt[..nx];
            xt.fill(0.0);
            for k in 0..nx {
                axpy_with::<FMA>(self.zv[k], &self.a[k * nx..(k + 1) * nx], xt);
            }
            for q in 0..nu {
                axpy_with::<FMA>(ui[q], &self.b[q * nx..(q + 1) * nx], xt);
            }
            self.zv[..nx].copy_from_slice(xt);
            if self.rate {
                self.zv[nx..].copy_from_slice(ui);
            }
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
                let v = (yj[p] - dot_with::<FMA>(&st[p * m..p * m + p], &yj[..p])) / st[p * m + p];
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
