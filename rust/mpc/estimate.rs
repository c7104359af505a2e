//! Output feedback (issue 15): a Kalman filter on the controller's own model, so that a plant
//! that measures only `y = C x + v` is controlled with `x̂_k` in place of the state.
//!
//! Model `x_{k+1} = A_k x_k + B_k u_k + w_k`, `y_k = C x_k + v_k`, `w ~ N(0, Q)`,
//! `v ~ N(0, R)`, with `(A_k, B_k)` the model's discretisation at the previous estimate
//! `x̂_{k−1}` (the same `(A_k, B_k)` a [`crate::Controller`] uses). One [`KalmanFilter::update`]:
//!
//! * predict: `x̂⁻ = A x̂_{k−1} + B u_{k−1}`, `P⁻ = A P Aᵀ + Q` (skipped on the first update,
//!   which corrects the prior `x̂⁻ = x₀`, `P⁻ = P₀`);
//! * correct: `e_k = y_k − C x̂⁻` (the innovation, the paper's prediction error),
//!   `S = C P⁻ Cᵀ + R`, `K = P⁻ Cᵀ S⁻¹`, `x̂_k = x̂⁻ + K e_k`, and the Joseph form
//!   `P = (I − K C) P⁻ (I − K C)ᵀ + K R Kᵀ`, symmetrised, so `P` stays symmetric PSD.
//!
//! With `steady` (a [`LinearModel`] only) the gain is the fixed `K∞ = X Cᵀ (C X Cᵀ + R)⁻¹` of
//! the stabilising solution `X` (the a-priori covariance) of the filter DARE
//! `X = A X Aᵀ − A X Cᵀ (C X Cᵀ + R)⁻¹ C X Aᵀ + Q`, solved by the structured doubling
//! algorithm ([`solve_filter_dare`]); `P` is then the constant a-posteriori covariance.
//!
//! With a disturbance model (DESIGN §2.11, [`Disturbance`], `KalmanConfig::disturbance`) the filter runs on `ξ = (x, d)`:
//! `A_ξ = [A_k Bd; 0 I]`, `B_ξ = [B_k; 0]`, `C_ξ = [C Cd]`, process covariance
//! `diag(Q, Qd)`, prior `(x₀, d₀)` and `P₀` of size `(nx + nd)²`; every formula above holds
//! with `ξ` for `x`. Without one (`nd = 0`) the arithmetic is the plain filter's, bit for bit.
//!
//! Matrices are contiguous column-major slices (`m × n`: column `j` at `j·m..(j+1)·m`); an
//! update allocates nothing, and a rejected update changes nothing.

use faer::{Mat, MatRef};
use nalgebra::DMatrix;

use crate::error::{check_finite, check_len, Error, Result};
use crate::linalg::kernels::{cholesky, cholesky_solve};
use crate::mpc::model::{check_finite_mat, check_shape, shape_str, LinearModel, Model};
use crate::mpc::targets::Disturbance;

/// Relative tolerance of the symmetry and semi-definiteness checks of `q`, `r`, `p0`: entries
/// may differ from their transpose by `SYMMETRY_TOL · max|m_ij|`, and the eigenvalues of a PSD
/// argument may reach `−SYMMETRY_TOL · max|m_ij|` (those of `r` must be positive). Relative to
/// the matrix alone (unlike the weights' `max(1, max|Q|)`), since covariances are often tiny.
pub const SYMMETRY_TOL: f64 = 1e-10;
/// Convergence tolerance of the doubling iteration: `‖X_{j+1} − X_j‖_F ≤ DARE_TOL ‖X_{j+1}‖_F`.
pub const DARE_TOL: f64 = 1e-13;
/// Most doubling steps (each doubles the horizon of the Riccati recursion it sums).
pub const DARE_MAX_ITER: usize = 100;
/// Largest accepted DARE residual `‖X − ric(X)‖_F / (1 + ‖X‖_F)`.
pub const DARE_RESIDUAL: f64 = 1e-8;

/// Relative rank tolerance of the observability check of a disturbance model: a singular
/// value of `[A − I, Bd; C, Cd]` counts when it exceeds `DISTURBANCE_RANK_TOL · σ_max`
/// (SVD by nalgebra, at construction only).
pub const DISTURBANCE_RANK_TOL: f64 = 1e-10;

/// The message of an update whose prediction or correction overflowed.
const OVERFLOW: &str = "the filter's estimate or covariance overflowed";

/// Constructor arguments of a [`KalmanFilter`].
#[derive(Clone, Debug)]
pub struct KalmanConfig {
    /// Sample time `Ts` [s] passed to the model's discretisation.
    pub ts: f64,
    /// Process covariance `Q` (nx × nx, symmetric PSD).
    pub q: Mat<f64>,
    /// Measurement covariance `R` (ny × ny, symmetric PD).
    pub r: Mat<f64>,
    /// Prior mean `x₀` (nx); default zeros.
    pub x0: Option<Vec<f64>>,
    /// Prior covariance `P₀` ((nx + nd) × (nx + nd), symmetric PSD); default the identity.
    /// Not with `steady`.
    pub p0: Option<Mat<f64>>,
    /// Use the fixed DARE gain `K∞` (linear models only).
    pub steady: bool,
    /// The disturbance model (§2.11, the [`Disturbance`] a `Controller` takes too); `None`:
    /// none. With [`Disturbance::Input`], `Bd = B_k` is re-read at every update (the `B_k` of
    /// the prediction, the model's or the caller's).
    pub disturbance: Option<Disturbance>,
    /// Process covariance `Qd` of the disturbance (nd × nd, symmetric PSD); required with a
    /// disturbance model, refused without.
    pub qd: Option<Mat<f64>>,
    /// Prior mean `d₀` of the disturbance (nd); default zeros; refused without a disturbance
    /// model.
    pub d0: Option<Vec<f64>>,
}

impl KalmanConfig {
    /// The time-varying filter without a disturbance model: prior `x₀ = 0`, `P₀ = I`.
    pub fn new(ts: f64, q: Mat<f64>, r: Mat<f64>) -> Self {
        Self {
            ts,
            q,
            r,
            x0: None,
            p0: None,
            steady: false,
            disturbance: None,
            qd: None,
            d0: None,
        }
    }
}

/// The evolving state of a filter (what a checkpoint restores).
#[derive(Clone, Debug, PartialEq)]
pub struct KalmanState {
    /// Estimate `x̂_k` (nx).
    pub x: Vec<f64>,
    /// Disturbance estimate `d̂_k` (nd; empty without a disturbance model).
    pub d: Vec<f64>,
    /// Covariance `P_k` of `(x̂_k, d̂_k)` ((nx + nd) × (nx + nd), column-major).
    pub p: Vec<f64>,
    /// Innovation `e_k = y_k − C_ξ ξ̂⁻_k` (ny).
    pub innovation: Vec<f64>,
    /// Gain `K_k` of the last update ((nx + nd) × ny, column-major).
    pub gain: Vec<f64>,
    /// Updates since construction or reset.
    pub steps: u64,
}

/// A time-varying (or steady-state) Kalman filter on a model's `(A_k, B_k, C)`.
#[derive(Clone, Debug)]
pub struct KalmanFilter<M: Model> {
    model: M,
    cfg: KalmanConfig,
    dims: (usize, usize, usize),
    /// `nd` (0 without a disturbance model).
    nd: usize,
    /// `Bd = B_k` re-read every update (`Disturbance::Input`).
    input_bd: bool,
    /// The constant `Bd` (nx × nd, column-major) otherwise (zeros for `Output`).
    bd: Vec<f64>,
    /// `diag(Q, Qd)`, `R`, `C_ξ = [C Cd]` (symmetrised, column-major).
    q: Vec<f64>,
    r: Vec<f64>,
    c: Vec<f64>,
    /// State right after construction (`P₀`, or `P∞` when steady; gain zero or `K∞`).
    initial: KalmanState,
    state: KalmanState,
    ws: Workspace,
}

/// Buffers of one update, sized once.
#[derive(Clone, Debug)]
struct Workspace {
    /// `A_k` (nx × nx) and `B_k` (nx × nu) of the prediction.
    ak: Vec<f64>,
    bk: Vec<f64>,
    /// `A_ξ`, `B_ξ` ((nx + nd) × (nx + nd), (nx + nd) × nu) and `ξ̂_{k−1}` (nx + nd).
    a: Vec<f64>,
    b: Vec<f64>,
    xi: Vec<f64>,
    xp: Vec<f64>,
    pp: Vec<f64>,
    t1: Vec<f64>,
    ikc: Vec<f64>,
    pct: Vec<f64>,
    s: Vec<f64>,
    kt: Vec<f64>,
    e: Vec<f64>,
    k: Vec<f64>,
    xn: Vec<f64>,
    pn: Vec<f64>,
}

/// `C = α op(A) op(B) + β C` on column-major slices; `op(A)` is m × k, `op(B)` k × n.
/// `ta`/`tb`: the operand is stored transposed (`A` as k × m, `B` as n × k).
/// Kept beside [`crate::linalg::kernels`] on purpose: its `β = 1` form adds `C` after the dot
/// (`α·Σ + β·C`) where `gemm_nn(add = true)` accumulates into `C` from the start, a different
/// rounding, and the `A Bᵀ` form has no kernel there; swapping it would change the filter's bits.
#[allow(clippy::too_many_arguments)]
fn gemm(
    m: usize,
    n: usize,
    k: usize,
    alpha: f64,
    a: &[f64],
    ta: bool,
    b: &[f64],
    tb: bool,
    beta: f64,
    c: &mut [f64],
) {
    for j in 0..n {
        for i in 0..m {
            let mut acc = 0.0;
            for p in 0..k {
                let aip = if ta { a[i * k + p] } else { a[p * m + i] };
                let bpj = if tb { b[p * n + j] } else { b[j * k + p] };
                acc += aip * bpj;
            }
            let cij = &mut c[j * m + i];
            *cij = if beta == 0.0 {
                alpha * acc
            } else {
                alpha * acc + beta * *cij
            };
        }
    }
}

/// `M ← (M + Mᵀ)/2` for the n × n `m`.
fn symmetrise(n: usize, m: &mut [f64]) {
    for j in 0..n {
        for i in j + 1..n {
            let v = 0.5 * (m[j * n + i] + m[i * n + j]);
            m[j * n + i] = v;
            m[i * n + j] = v;
        }
    }
}

/// A column-major copy of `m`.
fn to_cm(m: MatRef<'_, f64>) -> Vec<f64> {
    let r = m.nrows();
    let mut out = vec![0.0; r * m.ncols()];
    for j in 0..m.ncols() {
        for i in 0..r {
            out[j * r + i] = m[(i, j)];
        }
    }
    out
}

fn to_na(n: usize, m: usize, v: &[f64]) -> DMatrix<f64> {
    DMatrix::from_column_slice(n, m, v)
}

/// Checks that the square `m` (already finite) is symmetric and PSD (`definite`: PD) within
/// [`SYMMETRY_TOL`], and returns its symmetrised column-major copy.
pub fn check_covariance(
    name: &'static str,
    m: MatRef<'_, f64>,
    definite: bool,
) -> Result<Vec<f64>> {
    let n = m.nrows();
    let scale = (0..n)
        .flat_map(|j| (0..n).map(move |i| (i, j)))
        .fold(0.0f64, |s, (i, j)| s.max(m[(i, j)].abs()));
    for j in 0..n {
        for i in j + 1..n {
            if (m[(i, j)] - m[(j, i)]).abs() > SYMMETRY_TOL * scale {
                return Err(Error::Invalid {
                    name,
                    reason: format!(
                        "must be symmetric but entry ({i}, {j}) = {} differs from ({j}, {i}) = {}",
                        m[(i, j)],
                        m[(j, i)]
                    ),
                });
            }
        }
    }
    let mut v = to_cm(m);
    symmetrise(n, &mut v);
    let eig = nalgebra::SymmetricEigen::new(to_na(n, n, &v)).eigenvalues;
    let lo = eig.iter().copied().fold(f64::INFINITY, f64::min);
    let ok = if definite {
        lo > 0.0
    } else {
        lo >= -SYMMETRY_TOL * scale
    };
    if !ok {
        let what = if definite {
            "positive definite"
        } else {
            "positive semi-definite"
        };
        return Err(Error::Invalid {
            name,
            reason: format!("must be symmetric {what} but its smallest eigenvalue is {lo:e}"),
        });
    }
    Ok(v)
}

fn frob(m: &DMatrix<f64>) -> f64 {
    m.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// The stabilising solution `X` (nx × nx, the a-priori covariance) of the filter DARE
/// `X = A X Aᵀ − A X Cᵀ (C X Cᵀ + R)⁻¹ C X Aᵀ + Q`, by the structured doubling algorithm
/// (Chu, Fan, Lin 2005) on the dual control DARE: `A₀ = Aᵀ`, `G₀ = Cᵀ R⁻¹ C`, `H₀ = Q`,
/// `W = I + G H`, `A⁺ = A W⁻¹ A`, `G⁺ = G + A W⁻¹ G Aᵀ`, `H⁺ = H + Aᵀ H W⁻¹ A`, `H → X`.
/// Stops when `‖H⁺ − H‖_F ≤ DARE_TOL ‖H⁺‖_F` (at most [`DARE_MAX_ITER`] steps), then checks the
/// residual against [`DARE_RESIDUAL`]; failure (e.g. `(A, C)` not detectable) is an error
/// naming `steady`. `q`, `r` are column-major and symmetric, `r` PD.
pub fn solve_filter_dare(
    a: MatRef<'_, f64>,
    c: MatRef<'_, f64>,
    q: &[f64],
    r: &[f64],
) -> Result<Vec<f64>> {
    let (n, m) = (a.nrows(), c.nrows());
    let a = to_na(n, n, &to_cm(a));
    let c = to_na(m, n, &to_cm(c));
    let q = to_na(n, n, q);
    let r = to_na(m, m, r);
    let fail = |why: String| {
        Error::Invalid {
        name: "steady",
        reason: format!(
            "the filter DARE has no stabilising solution for this (A, C, q, r) ({why}); is (A, C) detectable?"
        ),
    }
    };
    let r_inv_c = r
        .clone()
        .cholesky()
        .ok_or_else(|| fail("r is not positive definite".into()))?
        .solve(&c);
    let mut ak = a.transpose();
    let mut gk = c.transpose() * r_inv_c;
    let mut hk = q.clone();
    let eye = DMatrix::<f64>::identity(n, n);
    let mut converged = false;
    for _ in 0..DARE_MAX_ITER {
        let w = &eye + &gk * &hk;
        let lu = w.lu();
        let wa = lu
            .solve(&ak)
            .ok_or_else(|| fail("I + G H is singular".into()))?;
        let wg = lu
            .solve(&gk)
            .ok_or_else(|| fail("I + G H is singular".into()))?;
        let h_next = &hk + ak.transpose() * &hk * &wa;
        let g_next = &gk + &ak * wg * ak.transpose();
        let a_next = &ak * wa;
        let mut h_next = (&h_next + h_next.transpose()) * 0.5;
        let delta = frob(&(&h_next - &hk));
        let size = frob(&h_next);
        if !size.is_finite() || !delta.is_finite() {
            return Err(fail("the doubling iteration diverged".into()));
        }
        gk = (&g_next + g_next.transpose()) * 0.5;
        ak = a_next;
        std::mem::swap(&mut hk, &mut h_next);
        if delta <= DARE_TOL * size {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(fail(format!(
            "no convergence in {DARE_MAX_ITER} doubling steps"
        )));
    }
    let x = hk;
    let s = &c * &x * c.transpose() + &r;
    let axc = &a * &x * c.transpose();
    let ric = &a * &x * a.transpose()
        - &axc
            * s.clone()
                .cholesky()
                .ok_or_else(|| fail("C X Cᵀ + R is not positive definite".into()))?
                .solve(&axc.transpose())
        + &q;
    let res = frob(&(&x - ric)) / (1.0 + frob(&x));
    if res.is_nan() || res > DARE_RESIDUAL {
        return Err(fail(format!("residual {res:e}")));
    }
    Ok(x.as_slice().to_vec())
}

/// The checked disturbance model of a configuration: `nd`, whether `Bd = B_k` is re-read,
/// the constant `Bd` (nx × nd; empty for `Input`) and `Cd` (ny × nd), column-major.
struct DisturbanceMats {
    nd: usize,
    input: bool,
    bd: Vec<f64>,
    cd: Vec<f64>,
}

/// `Err(Invalid)` naming `disturbance`.
fn bad_disturbance(reason: String) -> Error {
    Error::Invalid {
        name: "disturbance",
        reason,
    }
}

/// Checks `cfg.disturbance` against the model (sizes, `nd ≥ 1`, `nd ≤ ny`, and the rank
/// condition `rank [A − I, Bd; C, Cd] = nx + nd` on the model's discretisation at `x0`, by SVD
/// with [`DISTURBANCE_RANK_TOL`]); `None` without a disturbance model.
fn disturbance_matrices<M: Model>(
    model: &M,
    cfg: &KalmanConfig,
    x0: &[f64],
) -> Result<Option<DisturbanceMats>> {
    let (nx, nu, ny) = (model.nx(), model.nu(), model.ny());
    let (nd, input, bd, cd) = match &cfg.disturbance {
        None => return Ok(None),
        Some(Disturbance::Input) => (nu, true, Vec::new(), vec![0.0; ny * nu]),
        Some(Disturbance::Output) => {
            let eye = (0..ny * ny)
                .map(|i| if i % (ny + 1) == 0 { 1.0 } else { 0.0 })
                .collect();
            (ny, false, vec![0.0; nx * ny], eye)
        }
        Some(Disturbance::Matrices { bd, cd }) => {
            let nd = bd.ncols();
            if nd == 0 {
                return Err(bad_disturbance(
                    "nd = 0: Bd and Cd need at least one column (or give disturbance=None)".into(),
                ));
            }
            if bd.nrows() != nx {
                return Err(Error::Shape {
                    name: "disturbance",
                    expected: format!("Bd ({nx}, nd)"),
                    found: format!("Bd {}", shape_str(bd.nrows(), bd.ncols())),
                });
            }
            if (cd.nrows(), cd.ncols()) != (ny, nd) {
                return Err(Error::Shape {
                    name: "disturbance",
                    expected: format!("Cd ({ny}, {nd}) (ny, nd of Bd)"),
                    found: format!("Cd {}", shape_str(cd.nrows(), cd.ncols())),
                });
            }
            check_finite_mat("disturbance", bd.as_ref())?;
            check_finite_mat("disturbance", cd.as_ref())?;
            (nd, false, to_cm(bd.as_ref()), to_cm(cd.as_ref()))
        }
    };
    if nd > ny {
        return Err(bad_disturbance(format!(
            "nd = {nd} exceeds ny = {ny}: the outputs cannot tell that many disturbances apart \
             (rank [A − I, Bd; C, Cd] = nx + nd needs nd ≤ ny)"
        )));
    }
    let mut a = Mat::<f64>::zeros(nx, nx);
    let mut b = Mat::<f64>::zeros(nx, nu);
    model.discretize(x0, cfg.ts, a.as_mut(), b.as_mut())?;
    if check_finite_mat("a", a.as_ref()).is_err() || check_finite_mat("b", b.as_ref()).is_err() {
        return Err(bad_disturbance(
            "the model's discretisation at x0 is not finite, so observability cannot be checked"
                .into(),
        ));
    }
    let c = model.c();
    let mut m = DMatrix::<f64>::zeros(nx + ny, nx + nd);
    for j in 0..nx {
        for i in 0..nx {
            m[(i, j)] = a[(i, j)] - if i == j { 1.0 } else { 0.0 };
        }
        for i in 0..ny {
            m[(nx + i, j)] = c[(i, j)];
        }
    }
    for j in 0..nd {
        for i in 0..nx {
            m[(i, nx + j)] = if input { b[(i, j)] } else { bd[j * nx + i] };
        }
        for i in 0..ny {
            m[(nx + i, nx + j)] = cd[j * ny + i];
        }
    }
    let sv = m.singular_values();
    let top = sv.iter().copied().fold(0.0f64, f64::max);
    let rank = sv
        .iter()
        .filter(|s| **s > DISTURBANCE_RANK_TOL * top)
        .count();
    if rank < nx + nd {
        return Err(bad_disturbance(format!(
            "the disturbance is not observable: rank [A − I, Bd; C, Cd] = {rank} < nx + nd = {} \
             on the model at x0 (singular values ≤ {DISTURBANCE_RANK_TOL:e} σ_max count as \
             zero), so the outputs cannot tell d from x (e.g. an integrator in A that Bd d \
             drives, or Cd d that C x can mimic)",
            nx + nd
        )));
    }
    Ok(Some(DisturbanceMats { nd, input, bd, cd }))
}

/// `A_ξ = [A_k Bd; 0 I]` ((nx + nd)², with `Bd = B_k` when `input`, else `bd`) and
/// `B_ξ = [B_k; 0]` ((nx + nd) × nu), column-major; with `nd = 0` plain copies of `A_k`, `B_k`.
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn augment(
    nx: usize,
    nu: usize,
    nd: usize,
    ak: &[f64],
    bk: &[f64],
    input: bool,
    bd: &[f64],
    a: &mut [f64],
    b: &mut [f64],
) {
    let n = nx + nd;
    for j in 0..nx {
        a[j * n..j * n + nx].copy_from_slice(&ak[j * nx..(j + 1) * nx]);
        a[j * n + nx..(j + 1) * n].fill(0.0);
    }
    for j in 0..nd {
        let col = &mut a[(nx + j) * n..(nx + j + 1) * n];
        let src = if input { bk } else { bd };
        col[..nx].copy_from_slice(&src[j * nx..(j + 1) * nx]);
        col[nx..].fill(0.0);
        col[nx + j] = 1.0;
    }
    for j in 0..nu {
        b[j * n..j * n + nx].copy_from_slice(&bk[j * nx..(j + 1) * nx]);
        b[j * n + nx..(j + 1) * n].fill(0.0);
    }
}

impl<M: Model> KalmanFilter<M> {
    /// Builds the filter after checking `ts` (positive, finite), `q` (nx × nx symmetric PSD),
    /// `r` (ny × ny symmetric PD), `x0` (nx, finite), the disturbance model (shapes, `nd ≥ 1`,
    /// `nd ≤ ny` and `rank [A − I, Bd; C, Cd] = nx + nd` on the model's discretisation at
    /// `x0`, within [`DISTURBANCE_RANK_TOL`]), `qd` (nd × nd symmetric PSD, present exactly
    /// with a disturbance model), `d0` (nd, finite) and `p0` ((nx + nd)² symmetric PSD); with
    /// `steady`, also that the model is a [`LinearModel`] and that the DARE of the augmented
    /// pair `(A_ξ, C_ξ)` is solvable.
    pub fn new(model: M, cfg: KalmanConfig) -> Result<Self> {
        let (nx, nu, ny) = (model.nx(), model.nu(), model.ny());
        if !(cfg.ts > 0.0 && cfg.ts.is_finite()) {
            return Err(Error::Invalid {
                name: "ts",
                reason: format!("must be positive and finite but found {}", cfg.ts),
            });
        }
        check_shape("q", cfg.q.as_ref(), nx, nx)?;
        check_finite_mat("q", cfg.q.as_ref())?;
        let q = check_covariance("q", cfg.q.as_ref(), false)?;
        check_shape("r", cfg.r.as_ref(), ny, ny)?;
        check_finite_mat("r", cfg.r.as_ref())?;
        let r = check_covariance("r", cfg.r.as_ref(), true)?;
        let x0 = match &cfg.x0 {
            Some(v) => {
                check_len("x0", v.len(), nx)?;
                check_finite("x0", v)?;
                v.clone()
            }
            None => vec![0.0; nx],
        };
        let c0 = to_cm(model.c().as_ref());
        let dist = disturbance_matrices(&model, &cfg, &x0)?;
        let nd = dist.as_ref().map_or(0, |d| d.nd);
        let n = nx + nd;
        let (q, d0) = match (&dist, &cfg.qd) {
            (None, Some(_)) => {
                return Err(Error::Invalid {
                    name: "qd",
                    reason: "only with a disturbance model (disturbance=)".into(),
                })
            }
            (Some(_), None) => {
                return Err(Error::Invalid {
                    name: "qd",
                    reason: format!(
                        "required with a disturbance model: the {nd} × {nd} process covariance \
                         of d"
                    ),
                })
            }
            (None, None) => {
                if cfg.d0.is_some() {
                    return Err(Error::Invalid {
                        name: "d0",
                        reason: "only with a disturbance model (disturbance=)".into(),
                    });
                }
                (q, Vec::new())
            }
            (Some(_), Some(qd)) => {
                check_shape("qd", qd.as_ref(), nd, nd)?;
                check_finite_mat("qd", qd.as_ref())?;
                let qd = check_covariance("qd", qd.as_ref(), false)?;
                let d0 = match &cfg.d0 {
                    Some(v) => {
                        check_len("d0", v.len(), nd)?;
                        check_finite("d0", v)?;
                        v.clone()
                    }
                    None => vec![0.0; nd],
                };
                // diag(Q, Qd)
                let mut qa = vec![0.0; n * n];
                for j in 0..nx {
                    qa[j * n..j * n + nx].copy_from_slice(&q[j * nx..(j + 1) * nx]);
                }
                for j in 0..nd {
                    qa[(nx + j) * n + nx..(nx + j + 1) * n]
                        .copy_from_slice(&qd[j * nd..(j + 1) * nd]);
                }
                (qa, d0)
            }
        };
        // C_ξ = [C Cd] (column-major, so Cd's columns follow C's).
        let mut c = c0;
        if let Some(d) = &dist {
            c.extend_from_slice(&d.cd);
        }
        let (input_bd, bd) = match &dist {
            Some(d) => (d.input, d.bd.clone()),
            None => (false, Vec::new()),
        };
        let (p0, gain) = if cfg.steady {
            let lin: &LinearModel = match model.as_linear() {
                Some(m) => m,
                None => {
                    return Err(Error::Invalid {
                        name: "steady",
                        reason: "steady=True needs a time-invariant mpctune.LinearModel; this \
                                 model is re-linearised every step (use the time-varying \
                                 filter, steady=False)"
                            .into(),
                    })
                }
            };
            if cfg.p0.is_some() {
                return Err(Error::Invalid {
                    name: "p0",
                    reason: "not used with steady=True (P is the DARE's steady covariance)".into(),
                });
            }
            let x = if nd == 0 {
                solve_filter_dare(lin.a(), model.c().as_ref(), &q, &r)?
            } else {
                let (ak, bk) = (to_cm(lin.a()), to_cm(lin.b()));
                let mut a = vec![0.0; n * n];
                let mut b = vec![0.0; n * nu];
                augment(nx, nu, nd, &ak, &bk, input_bd, &bd, &mut a, &mut b);
                let a = MatRef::from_column_major_slice(&a, n, n);
                let cx = MatRef::from_column_major_slice(&c, ny, n);
                solve_filter_dare(a, cx, &q, &r)?
            };
            steady_gain(n, ny, &x, &c, &r)?
        } else {
            let p0 = match &cfg.p0 {
                Some(p) => {
                    check_shape("p0", p.as_ref(), n, n)?;
                    check_finite_mat("p0", p.as_ref())?;
                    check_covariance("p0", p.as_ref(), false)?
                }
                None => (0..n * n)
                    .map(|i| if i % (n + 1) == 0 { 1.0 } else { 0.0 })
                    .collect(),
            };
            (p0, vec![0.0; n * ny])
        };
        let initial = KalmanState {
            x: x0,
            d: d0,
            p: p0,
            innovation: vec![0.0; ny],
            gain,
            steps: 0,
        };
        let z = |len: usize| vec![0.0; len];
        let ws = Workspace {
            ak: z(nx * nx),
            bk: z(nx * nu),
            a: z(n * n),
            b: z(n * nu),
            xi: z(n),
            xp: z(n),
            pp: z(n * n),
            t1: z(n * n),
            ikc: z(n * n),
            pct: z(n * ny),
            s: z(ny * ny),
            kt: z(ny * n),
            e: z(ny),
            k: z(n * ny),
            xn: z(n),
            pn: z(n * n),
        };
        Ok(Self {
            model,
            cfg,
            dims: (nx, nu, ny),
            nd,
            input_bd,
            bd,
            q,
            r,
            c,
            state: initial.clone(),
            initial,
            ws,
        })
    }

    /// One update with the measurement `y` (ny) and the input `u_prev = u_{k−1}` (nu) applied
    /// since the previous update; returns `x̂_k`. `ab` gives `(A_{k−1}, B_{k−1})` for the
    /// prediction instead of the model's discretisation at `x̂_{k−1}` (a caller-supplied
    /// time-varying model; with [`Disturbance::Input`] its `B` is also `Bd`). The first update
    /// after construction or [`reset`] corrects the prior only: `u_prev` and `ab` are checked
    /// but not used. With a disturbance model the update runs on `ξ = (x, d)` (module doc) and
    /// [`KalmanFilter::d`] holds `d̂_k`.
    ///
    /// [`reset`]: KalmanFilter::reset
    pub fn update(
        &mut self,
        y: &[f64],
        u_prev: &[f64],
        ab: Option<(MatRef<'_, f64>, MatRef<'_, f64>)>,
    ) -> Result<&[f64]> {
        let (nx, nu, ny) = self.dims;
        check_len("y", y.len(), ny)?;
        check_finite("y", y)?;
        check_len("u_prev", u_prev.len(), nu)?;
        check_finite("u_prev", u_prev)?;
        if let Some((a, b)) = ab {
            check_shape("a", a, nx, nx)?;
            check_shape("b", b, nx, nu)?;
            check_finite_mat("a", a)?;
            check_finite_mat("b", b)?;
        }
        let (nd, n) = (self.nd, nx + self.nd);
        let ws = &mut self.ws;
        let st = &self.state;
        if st.steps > 0 {
            // (A_k, B_k): straight into (A_ξ, B_ξ) without a disturbance model (nd = 0, the
            // plain filter's path), else into their own buffers first.
            let (ak, bk) = if nd == 0 {
                (&mut ws.a, &mut ws.b)
            } else {
                (&mut ws.ak, &mut ws.bk)
            };
            match ab {
                Some((a, b)) => {
                    for j in 0..nx {
                        for i in 0..nx {
                            ak[j * nx + i] = a[(i, j)];
                        }
                    }
                    for j in 0..nu {
                        for i in 0..nx {
                            bk[j * nx + i] = b[(i, j)];
                        }
                    }
                }
                None => {
                    let a = faer::MatMut::from_column_major_slice_mut(ak, nx, nx);
                    let b = faer::MatMut::from_column_major_slice_mut(bk, nx, nu);
                    self.model.discretize(&st.x, self.cfg.ts, a, b)?;
                    check_finite("a", ak)?;
                    check_finite("b", bk)?;
                }
            }
            let xi: &[f64] = if nd == 0 {
                &st.x
            } else {
                // A_ξ = [A Bd; 0 I], B_ξ = [B; 0], ξ̂ = (x̂, d̂)
                augment(
                    nx,
                    nu,
                    nd,
                    &ws.ak,
                    &ws.bk,
                    self.input_bd,
                    &self.bd,
                    &mut ws.a,
                    &mut ws.b,
                );
                ws.xi[..nx].copy_from_slice(&st.x);
                ws.xi[nx..].copy_from_slice(&st.d);
                &ws.xi
            };
            // x̂⁻ = A x̂ + B u, P⁻ = A P Aᵀ + Q
            gemm(n, 1, n, 1.0, &ws.a, false, xi, false, 0.0, &mut ws.xp);
            gemm(n, 1, nu, 1.0, &ws.b, false, u_prev, false, 1.0, &mut ws.xp);
            gemm(n, n, n, 1.0, &ws.a, false, &st.p, false, 0.0, &mut ws.t1);
            ws.pp.copy_from_slice(&self.q);
            gemm(n, n, n, 1.0, &ws.t1, false, &ws.a, true, 1.0, &mut ws.pp);
            symmetrise(n, &mut ws.pp);
            if !(ws.xp.iter().all(|v| v.is_finite()) && ws.pp.iter().all(|v| v.is_finite())) {
                return Err(crate::error::numerical("Kalman filter", OVERFLOW));
            }
        } else {
            ws.xp[..nx].copy_from_slice(&st.x);
            ws.xp[nx..].copy_from_slice(&st.d);
            ws.pp.copy_from_slice(&st.p);
        }
        // e = y − C x̂⁻
        ws.e.copy_from_slice(y);
        gemm(
            ny, 1, n, -1.0, &self.c, false, &ws.xp, false, 1.0, &mut ws.e,
        );
        if self.cfg.steady {
            ws.k.copy_from_slice(&self.initial.gain);
            ws.pn.copy_from_slice(&self.initial.p);
        } else {
            // P⁻Cᵀ, S = C P⁻ Cᵀ + R, Kᵀ = S⁻¹ C P⁻
            gemm(
                n,
                ny,
                n,
                1.0,
                &ws.pp,
                false,
                &self.c,
                true,
                0.0,
                &mut ws.pct,
            );
            ws.s.copy_from_slice(&self.r);
            gemm(
                ny, ny, n, 1.0, &self.c, false, &ws.pct, false, 1.0, &mut ws.s,
            );
            symmetrise(ny, &mut ws.s);
            if !cholesky(ny, &mut ws.s) {
                return Err(crate::error::numerical(
                    "Kalman filter",
                    "the innovation covariance C P Cᵀ + R is not positive definite",
                ));
            }
            for i in 0..n {
                for j in 0..ny {
                    ws.kt[i * ny + j] = ws.pct[j * n + i];
                }
            }
            cholesky_solve(ny, &ws.s, n, &mut ws.kt);
            for j in 0..ny {
                for i in 0..n {
                    ws.k[j * n + i] = ws.kt[i * ny + j];
                }
            }
            // Joseph form: P = (I − K C) P⁻ (I − K C)ᵀ + K R Kᵀ
            gemm(
                n,
                n,
                ny,
                -1.0,
                &ws.k,
                false,
                &self.c,
                false,
                0.0,
                &mut ws.ikc,
            );
            for i in 0..n {
                ws.ikc[i * n + i] += 1.0;
            }
            gemm(n, n, n, 1.0, &ws.ikc, false, &ws.pp, false, 0.0, &mut ws.t1);
            gemm(n, n, n, 1.0, &ws.t1, false, &ws.ikc, true, 0.0, &mut ws.pn);
            gemm(
                n,
                ny,
                ny,
                1.0,
                &ws.k,
                false,
                &self.r,
                false,
                0.0,
                &mut ws.pct,
            );
            gemm(n, n, ny, 1.0, &ws.pct, false, &ws.k, true, 1.0, &mut ws.pn);
            symmetrise(n, &mut ws.pn);
        }
        // x̂ = x̂⁻ + K e
        ws.xn.copy_from_slice(&ws.xp);
        gemm(n, 1, ny, 1.0, &ws.k, false, &ws.e, false, 1.0, &mut ws.xn);
        if !(ws.xn.iter().all(|v| v.is_finite()) && ws.pn.iter().all(|v| v.is_finite())) {
            return Err(crate::error::numerical("Kalman filter", OVERFLOW));
        }
        let st = &mut self.state;
        if nd == 0 {
            std::mem::swap(&mut st.x, &mut ws.xn);
        } else {
            st.x.copy_from_slice(&ws.xn[..nx]);
            st.d.copy_from_slice(&ws.xn[nx..]);
        }
        std::mem::swap(&mut st.p, &mut ws.pn);
        st.innovation.copy_from_slice(&ws.e);
        st.gain.copy_from_slice(&ws.k);
        st.steps += 1;
        Ok(&self.state.x)
    }

    /// Back to the state right after construction.
    pub fn reset(&mut self) {
        self.state.clone_from(&self.initial);
    }

    /// The model.
    pub fn model(&self) -> &M {
        &self.model
    }
    /// The constructor arguments.
    pub fn config(&self) -> &KalmanConfig {
        &self.cfg
    }
    /// `(nx, nu, ny)`.
    pub fn dims(&self) -> (usize, usize, usize) {
        self.dims
    }
    /// The evolving state.
    pub fn state(&self) -> &KalmanState {
        &self.state
    }
    /// Estimate `x̂_k` (nx).
    pub fn x(&self) -> &[f64] {
        &self.state.x
    }
    /// Disturbance estimate `d̂_k` (nd; empty without a disturbance model).
    pub fn d(&self) -> &[f64] {
        &self.state.d
    }
    /// `nd`, the number of disturbances (0 without a disturbance model).
    pub fn nd(&self) -> usize {
        self.nd
    }
    /// Covariance `P_k` of `(x̂_k, d̂_k)` ((nx + nd) × (nx + nd)).
    pub fn p(&self) -> MatRef<'_, f64> {
        let n = self.dims.0 + self.nd;
        MatRef::from_column_major_slice(&self.state.p, n, n)
    }
    /// Innovation `e_k = y_k − C_ξ ξ̂⁻_k` (ny); zeros before the first update.
    pub fn innovation(&self) -> &[f64] {
        &self.state.innovation
    }
    /// Gain `K_k` ((nx + nd) × ny); zeros before the first update (`K∞` when steady).
    pub fn gain(&self) -> MatRef<'_, f64> {
        let (nx, _, ny) = self.dims;
        MatRef::from_column_major_slice(&self.state.gain, nx + self.nd, ny)
    }
    /// Updates since construction or reset.
    pub fn steps(&self) -> u64 {
        self.state.steps
    }

    /// Restores a state (from a checkpoint) after checking its sizes and finiteness; with
    /// `steady` the gain and covariance must be the filter's own.
    pub fn set_state(&mut self, s: KalmanState) -> Result<()> {
        let (nx, _, ny) = self.dims;
        let n = nx + self.nd;
        check_len("x", s.x.len(), nx)?;
        check_len("d", s.d.len(), self.nd)?;
        check_len("p", s.p.len(), n * n)?;
        check_len("innovation", s.innovation.len(), ny)?;
        check_len("gain", s.gain.len(), n * ny)?;
        check_finite("x", &s.x)?;
        check_finite("d", &s.d)?;
        check_finite("p", &s.p)?;
        check_finite("innovation", &s.innovation)?;
        check_finite("gain", &s.gain)?;
        if self.cfg.steady && (s.gain != self.initial.gain || s.p != self.initial.p) {
            return Err(Error::Invalid {
                name: "gain",
                reason: "a steady filter's gain and covariance are its DARE solution".into(),
            });
        }
        self.state = s;
        Ok(())
    }
}

/// `(P∞, K∞)` from the a-priori DARE solution `X` (`nx` here the filter's full state size): `K = X Cᵀ (C X Cᵀ + R)⁻¹` and the Joseph
/// form `P = (I − K C) X (I − K C)ᵀ + K R Kᵀ` (column-major).
fn steady_gain(
    nx: usize,
    ny: usize,
    x: &[f64],
    c: &[f64],
    r: &[f64],
) -> Result<(Vec<f64>, Vec<f64>)> {
    let x = to_na(nx, nx, x);
    let c = to_na(ny, nx, c);
    let r = to_na(ny, ny, r);
    let s = &c * &x * c.transpose() + &r;
    let kt = s
        .cholesky()
        .ok_or_else(|| {
            crate::error::numerical(
                "Kalman filter",
                "the steady innovation covariance is not positive definite",
            )
        })?
        .solve(&(&c * &x));
    let k = kt.transpose();
    let ikc = DMatrix::<f64>::identity(nx, nx) - &k * &c;
    let p = &ikc * &x * ikc.transpose() + &k * &r * k.transpose();
    let p = (&p + p.transpose()) * 0.5;
    Ok((p.as_slice().to_vec(), k.as_slice().to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lin() -> LinearModel {
        let a = Mat::from_fn(2, 2, |i, j| [[1.0, 0.1], [0.0, 1.0]][i][j]);
        let b = Mat::from_fn(2, 1, |i, _| [0.005, 0.1][i]);
        let c = Mat::from_fn(1, 2, |_, j| [1.0, 0.0][j]);
        LinearModel::new(a, b, c).unwrap()
    }

    fn cfg(steady: bool) -> KalmanConfig {
        KalmanConfig {
            steady,
            ..KalmanConfig::new(
                0.1,
                Mat::from_fn(2, 2, |i, j| if i == j { 1e-3 } else { 0.0 }),
                Mat::from_fn(1, 1, |_, _| 1e-2),
            )
        }
    }

    #[test]
    fn scalar_dare_matches_its_closed_form() {
        // x = a² x − a² x² / (x + r) + q  ⇔  x² + (r − a² r − q) x − q r = 0
        let (a, q, r) = (0.9, 0.5, 2.0);
        let am = Mat::from_fn(1, 1, |_, _| a);
        let cm = Mat::from_fn(1, 1, |_, _| 1.0);
        let x = solve_filter_dare(am.as_ref(), cm.as_ref(), &[q], &[r]).unwrap()[0];
        let bq = r - a * a * r - q;
        let want = 0.5 * (-bq + (bq * bq + 4.0 * q * r).sqrt());
        assert!((x - want).abs() < 1e-13 * want, "{x} vs {want}");
    }

    #[test]
    fn undetectable_system_is_refused() {
        // An unstable mode the output does not see.
        let am = Mat::from_fn(2, 2, |i, j| if i == j { 1.5 } else { 0.0 });
        let cm = Mat::from_fn(1, 2, |_, j| if j == 0 { 1.0 } else { 0.0 });
        let q = [1.0, 0.0, 0.0, 1.0];
        let e = solve_filter_dare(am.as_ref(), cm.as_ref(), &q, &[1.0]).unwrap_err();
        assert!(e.to_string().starts_with("steady:"), "{e}");
    }

    #[test]
    fn rejected_update_changes_nothing() {
        let mut kf = KalmanFilter::new(lin(), cfg(false)).unwrap();
        kf.update(&[0.3], &[1.0], None).unwrap();
        let before = kf.state().clone();
        assert!(kf.update(&[f64::NAN], &[1.0], None).is_err());
        assert!(kf.update(&[0.1, 0.2], &[1.0], None).is_err());
        assert!(kf.update(&[0.1], &[f64::INFINITY], None).is_err());
        let bad_a = Mat::<f64>::zeros(3, 3);
        let b = Mat::<f64>::zeros(2, 1);
        assert!(kf
            .update(&[0.1], &[1.0], Some((bad_a.as_ref(), b.as_ref())))
            .is_err());
        assert_eq!(kf.state(), &before);
    }

    #[test]
    fn bad_covariances_name_their_argument() {
        let mut c = cfg(false);
        c.q = Mat::from_fn(2, 2, |i, j| if i == j { 1.0 } else { 0.5 * (i as f64) });
        let e = KalmanFilter::new(lin(), c).unwrap_err();
        assert!(e.to_string().starts_with("q: must be symmetric"), "{e}");
        let mut c = cfg(false);
        c.r = Mat::from_fn(1, 1, |_, _| 0.0);
        let e = KalmanFilter::new(lin(), c).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("r: must be symmetric positive definite"),
            "{e}"
        );
        let mut c = cfg(false);
        c.p0 = Some(Mat::from_fn(2, 2, |i, j| if i == j { -1.0 } else { 0.0 }));
        let e = KalmanFilter::new(lin(), c).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("p0: must be symmetric positive semi"),
            "{e}"
        );
    }

    #[test]
    fn steady_gain_is_a_fixed_point_of_the_time_varying_filter() {
        // The time-varying filter's gain converges to K∞ on this observable system.
        let st = KalmanFilter::new(lin(), cfg(true)).unwrap();
        let mut tv = KalmanFilter::new(lin(), cfg(false)).unwrap();
        for k in 0..2000 {
            tv.update(&[(k as f64 * 0.01).sin()], &[0.0], None).unwrap();
        }
        for i in 0..2 {
            let (a, b) = (tv.gain()[(i, 0)], st.gain()[(i, 0)]);
            assert!((a - b).abs() < 1e-10 * b.abs(), "{a} vs {b}");
        }
    }
}
