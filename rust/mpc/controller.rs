//! The receding-horizon controller: model → prediction → tuning → solve → `u_k` (DESIGN §2).
//! It owns the model, the weights, the tuning state and every workspace, so that a step
//! allocates nothing, and a rejected step changes nothing.

use faer::{Mat, MatRef};

use crate::error::{check_finite, numerical, Error, Result};
use crate::linalg::kernels::{axpy, mat_vec};
use crate::linalg::scratch::{total, Count};
use crate::mpc::model::{check_finite_mat, check_shape, Model};
use crate::mpc::solve::qp::{QpStatus, QpWorkspace, Row};
use crate::mpc::solve::riccati::RiccatiWorkspace;
use crate::mpc::solve::sqrt::SqrtWorkspace;
use crate::mpc::targets::{Disturbance, TargetWorkspace};
use crate::mpc::tuning::{initial_covariance, CovarianceTuning, Penalisation};
use crate::mpc::weights::{sqrt_factor, Definiteness};

/// Which solver minimises the criterion.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Solver {
    /// The stacked least squares of §2.4 on square-root weights, solved stage by stage by a
    /// square-root (QR) recursion in O(N) ([`crate::mpc::solve::sqrt`]).
    Qr,
    /// Backward Riccati recursion (§2.5).
    Riccati,
}

impl Solver {
    /// Parses `"qr"` or `"riccati"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "qr" => Ok(Solver::Qr),
            "riccati" => Ok(Solver::Riccati),
            other => Err(Error::Invalid {
                name: "solver",
                reason: format!("expected \"qr\" or \"riccati\" but found {other:?}"),
            }),
        }
    }
    /// The name accepted by [`Solver::parse`].
    pub fn name(self) -> &'static str {
        match self {
            Solver::Qr => "qr",
            Solver::Riccati => "riccati",
        }
    }
}

/// What a step does with a measurement or reference that holds NaN/Inf.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OnInvalid {
    /// Reject the call with an error.
    Raise,
    /// Return the last input and leave the tuning state untouched.
    Hold,
}

impl OnInvalid {
    /// Parses `"raise"` or `"hold"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "raise" => Ok(OnInvalid::Raise),
            "hold" => Ok(OnInvalid::Hold),
            other => Err(Error::Invalid {
                name: "on_invalid",
                reason: format!("expected \"raise\" or \"hold\" but found {other:?}"),
            }),
        }
    }
    /// The name accepted by [`OnInvalid::parse`].
    pub fn name(self) -> &'static str {
        match self {
            OnInvalid::Raise => "raise",
            OnInvalid::Hold => "hold",
        }
    }
}

/// How input limits (`u_min`, `u_max`, `du_max`) enter a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Limits {
    /// The constrained criterion is minimised exactly over the whole horizon (§2.9).
    Exact,
    /// The unconstrained minimiser's first input is clipped into the limits.
    Clip,
}

impl Limits {
    /// Parses `"exact"` or `"clip"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "exact" => Ok(Limits::Exact),
            "clip" => Ok(Limits::Clip),
            other => Err(Error::Invalid {
                name: "limits",
                reason: format!("expected \"exact\" or \"clip\" but found {other:?}"),
            }),
        }
    }
    /// The name accepted by [`Limits::parse`].
    pub fn name(self) -> &'static str {
        match self {
            Limits::Exact => "exact",
            Limits::Clip => "clip",
        }
    }
}

/// Outcome of the last step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// The last step solved the criterion (exactly, with its limits if any).
    Ok,
    /// The last step met an invalid measurement and held the previous input.
    Held,
    /// The constrained solve stopped before its optimality conditions held (its cap); the
    /// returned input is the last iterate's first input clipped into the rate interval and then
    /// the box.
    MaxIter,
    /// The previous input lies so far outside `[u_min, u_max]` that the rate limit cannot bring
    /// it back in one step: the first input is the box's end nearest it (the rate limit gives
    /// way), and that criterion was solved exactly (§2.12).
    Relaxed,
    /// No input sequence meets the output and state bounds: the softened QP was solved
    /// (least weighted violation, §2.12); [`Controller::violation`] says by how much.
    Soft,
}

impl Status {
    /// `"ok"`, `"held"`, `"max_iter"`, `"relaxed"` or `"soft"`.
    pub fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Held => "held",
            Status::MaxIter => "max_iter",
            Status::Relaxed => "relaxed",
            Status::Soft => "soft",
        }
    }
    /// The status named `name`, as [`Status::name`] spells it.
    pub fn parse(name: &str) -> Option<Self> {
        [
            Status::Ok,
            Status::Held,
            Status::MaxIter,
            Status::Relaxed,
            Status::Soft,
        ]
        .into_iter()
        .find(|s| s.name() == name)
    }
}

/// Everything that configures a [`Controller`]; validated by [`Controller::new`].
#[derive(Clone, Debug)]
pub struct ControllerConfig {
    /// Horizon `N ≥ 1`.
    pub horizon: usize,
    /// Sample time `Ts > 0` [s].
    pub ts: f64,
    /// Untuned quadratic output weight `Qy` (ny × ny, symmetric PSD).
    pub qy: Mat<f64>,
    /// Quadratic input weight `Qu` on `u − u_s` (nu × nu, symmetric PD; PSD when `qdu` is PD).
    pub qu: Mat<f64>,
    /// Optional terminal state weight `Qf` on `x_{k+N}` (nx × nx, symmetric PSD); `None` = zero loss.
    pub qf: Option<Mat<f64>>,
    /// Optional rate weight `Qdu` on `Δu_{k+i} = u_{k+i} − u_{k+i−1}` (nu × nu, symmetric PSD),
    /// `u_{k−1}` the input applied at the previous step; `None` = no rate term.
    pub qdu: Option<Mat<f64>>,
    /// On-line tuning of `Qy`; `None` keeps `Qy` fixed.
    pub tuning: Option<CovarianceTuning>,
    /// Solver.
    pub solver: Solver,
    /// Lower input limits (nu), may be `-∞`.
    pub u_min: Option<Vec<f64>>,
    /// Upper input limits (nu), may be `+∞`.
    pub u_max: Option<Vec<f64>>,
    /// Rate limits `|u_{k+i} − u_{k+i−1}| ≤ du_max` (nu, ≥ 0, may be `+∞`).
    pub du_max: Option<Vec<f64>>,
    /// Exact constrained solve or clipping of the first input.
    pub limits: Limits,
    /// Policy for NaN/Inf measurements.
    pub on_invalid: OnInvalid,
    /// Integrating disturbance model (§2.11); `None` = none.
    pub disturbance: Option<Disturbance>,
    /// Steady-state targets (§2.11): `None` = on exactly when `disturbance` is given.
    pub targets: Option<bool>,
    /// Lower bounds on the predicted outputs `ŷ_{k+1..k+N}` (ny), may be `-∞` (§2.12).
    pub y_min: Option<Vec<f64>>,
    /// Upper bounds on the predicted outputs (ny), may be `+∞`.
    pub y_max: Option<Vec<f64>>,
    /// Lower bounds on the predicted states `x_{k+1..k+N}` (nx), may be `-∞`.
    pub x_min: Option<Vec<f64>>,
    /// Upper bounds on the predicted states (nx), may be `+∞`.
    pub x_max: Option<Vec<f64>>,
    /// Control horizon `Nc` (`1 ≤ Nc ≤ N`): inputs held after `Nc` steps; `None` = `N`.
    pub control_horizon: Option<usize>,
    /// Weight `ρ` of the squared bound violations `Σ σ_r²` in the softened QP (§2.12), `> 0`.
    pub soft_weight: f64,
}

impl ControllerConfig {
    /// The required parameters; every optional one at its default (as [`Default`] gives it):
    /// no tuning, `Solver::Qr`, no `Qf`, `Qdu` or limits, `Limits::Exact`, `OnInvalid::Raise`.
    /// Set the others by struct update: `ControllerConfig { solver, ..ControllerConfig::new(…) }`.
    pub fn new(horizon: usize, ts: f64, qy: Mat<f64>, qu: Mat<f64>) -> Self {
        Self {
            horizon,
            ts,
            qy,
            qu,
            ..Self::default()
        }
    }
}

/// The binding's defaults for the optional parameters; the required ones are placeholders
/// (`horizon = 1`, `ts = 1`, empty `Qy` and `Qu`, which [`Controller::new`] rejects for a model
/// with outputs and inputs), to be set by struct update or through [`ControllerConfig::new`].
impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            horizon: 1,
            ts: 1.0,
            qy: Mat::new(),
            qu: Mat::new(),
            qf: None,
            qdu: None,
            tuning: None,
            solver: Solver::Qr,
            u_min: None,
            u_max: None,
            du_max: None,
            limits: Limits::Exact,
            on_invalid: OnInvalid::Raise,
            disturbance: None,
            targets: None,
            y_min: None,
            y_max: None,
            x_min: None,
            x_max: None,
            control_horizon: None,
            soft_weight: SOFT_WEIGHT,
        }
    }
}

/// Default weight `ρ` of the squared bound violations in the softened QP (§2.12).
pub const SOFT_WEIGHT: f64 = 1e6;

/// The evolving part of a controller: what the next step remembers of the last one.
/// [`Controller::state`] exports it and [`Controller::set_state`] imports it (checkpoints,
/// pickling); everything else a step reads is configuration or scratch.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerState {
    /// Whether the next step forms a prediction error from the previous sample below.
    pub has_prev: bool,
    /// Previous measured state `x_{k-1}` (nx).
    pub x_prev: Vec<f64>,
    /// The input returned by the last step, `u_{k-1}` (nu), also what a hold returns.
    pub u_last: Vec<f64>,
    /// Previous model `A_{k-1}` (nx × nx).
    pub a_prev: Mat<f64>,
    /// Previous model `B_{k-1}` (nx × nu).
    pub b_prev: Mat<f64>,
    /// Filtered covariance `C̃` (ny × ny; zeros when untuned).
    pub cov: Mat<f64>,
    /// `Qy` of the last solve (ny × ny).
    pub qy: Mat<f64>,
    /// Last prediction `ŷ` (N·ny, step-major).
    pub prediction: Vec<f64>,
    /// Last prediction error `e_k` (ny).
    pub prediction_error: Vec<f64>,
    /// Outcome of the last step.
    pub status: Status,
    /// Steps since construction or `reset`.
    pub steps: u64,
    /// Working set of the last constrained solve (the next one's warm start): `(row, side)`
    /// encoded as `±(row + 1)`, `+` for an upper bound; empty without exact limits.
    pub active: Vec<i64>,
    /// Iterations of the last constrained solve (0 without exact limits).
    pub qp_iterations: usize,
    /// The disturbance `d` of the last step (nd; empty without a disturbance model).
    pub d_prev: Vec<f64>,
    /// Steady-state targets `x_s` (nx) and `u_s` (nu) of the last step (zeros before the first
    /// step and without targets).
    pub x_target: Vec<f64>,
    /// See `x_target`.
    pub u_target: Vec<f64>,
    /// Largest violation of an output or state bound by the last plan's prediction (§2.12;
    /// 0 without bounds).
    pub violation: f64,
}

/// The sizes every buffer of a controller derives from.
#[derive(Clone, Copy, Debug)]
struct Dims {
    nx: usize,
    nu: usize,
    ny: usize,
    /// Horizon `N`.
    n: usize,
    solver: Solver,
    terminal: bool,
    rate: bool,
    /// The QP runs (exact input limits, bounds or a control horizon, §2.12).
    exact: bool,
    /// The QP's row layout.
    layout: Layout,
    /// Disturbances `nd` (0 without a disturbance model).
    nd: usize,
    /// Steady-state targets are computed (§2.11).
    targets: bool,
}

/// Scratch buffers of one step, by the stage that writes them; their content never outlives
/// the step (the commit swaps the results into the state).
#[derive(Clone, Debug)]
struct Workspace {
    /// Model: `A_k` (nx × nx), `B_k` (nx × nu).
    a: Mat<f64>,
    b: Mat<f64>,
    /// Prediction error `e_k` (ny); `xa`, `xb` (nx) are its and the roll-out's state scratch.
    e: Vec<f64>,
    xa: Vec<f64>,
    xb: Vec<f64>,
    /// Penalisation: the filtered `C̃`, `Qy`, `Sy` (ny × ny each) and the eigen workspace.
    cov: Mat<f64>,
    qy: Mat<f64>,
    sy: Mat<f64>,
    pen: Penalisation,
    /// Reference over the horizon (N·ny).
    w: Vec<f64>,
    /// Solve: the input sequence (N·nu) and the chosen solver's workspace (the other is empty).
    useq: Vec<f64>,
    sqrt: SqrtWorkspace,
    riccati: RiccatiWorkspace,
    /// Exact limits: the QP and the unconstrained minimiser it starts from (N·nu).
    qp: QpWorkspace,
    useq_unc: Vec<f64>,
    /// Bounds (§2.12): `A^l B` for `l = 0..N−1` (N·nx·nu, each row-major), `C A^l B`
    /// (N·ny·nu), the free response's state (nx, and its successor), and the bound violation of
    /// the last plan (empty vectors without bounds).
    pw: Vec<f64>,
    cpw: Vec<f64>,
    xf: Vec<f64>,
    xf2: Vec<f64>,
    violation: f64,
    /// Roll-out: `ŷ` (N·ny) and `u_k` (nu); `ab` is `[A_k B_k]` column-major with the column
    /// stride [`rows_stride`] (padding rows zero), copied once per step for the roll-out.
    yhat: Vec<f64>,
    u0: Vec<f64>,
    ab: Vec<f64>,
    /// Targets (§2.11): `x_s` (nx), `u_s` (nu), `y_s = C x_s + Cd d` (ny), the deviations
    /// `x̃ = x_k − x_s` (nx) and `ũ_{k−1} = u_{k−1} − u_s` (nu), and the target solve's buffers
    /// (empty vectors and an empty target workspace without targets).
    xs: Vec<f64>,
    us: Vec<f64>,
    ys: Vec<f64>,
    xt: Vec<f64>,
    upt: Vec<f64>,
    target: TargetWorkspace,
}

impl Workspace {
    /// Lengths of the vectors `e, xa, xb, w, useq, useq_unc, yhat, u0, ab, xs, us, ys, xt, upt,
    /// pw, cpw, xf, xf2`: the one place they are sized ([`Workspace::new`],
    /// [`Workspace::elements`]).
    fn lengths<T: Count>(d: Dims) -> [T; 18] {
        let [nx, nu, ny, n] = [d.nx, d.nu, d.ny, d.n].map(T::of);
        let bounds = d.layout.bounds();
        [
            ny,
            nx,
            nx,
            n * ny,
            n * nu,
            T::when(d.exact, n * nu),
            n * ny,
            nu,
            T::of(rows_stride(d.nx, d.ny)) * (nx + nu),
            T::when(d.targets, nx),
            T::when(d.targets, nu),
            T::when(d.targets, ny),
            T::when(d.targets, nx),
            T::when(d.targets, nu),
            T::when(bounds, n * nx * nu),
            T::when(bounds, n * ny * nu),
            T::when(bounds, nx),
            T::when(bounds, nx),
        ]
    }

    /// `(nx, nu, ny)` of the target workspace (zeros without targets).
    fn target_dims(d: Dims) -> (usize, usize, usize) {
        if d.targets {
            (d.nx, d.nu, d.ny)
        } else {
            (0, 0, 0)
        }
    }

    /// Shapes of the matrices `a, b, cov, qy, sy`.
    fn shapes(d: Dims) -> [(usize, usize); 5] {
        let (nx, nu, ny) = (d.nx, d.nu, d.ny);
        [(nx, nx), (nx, nu), (ny, ny), (ny, ny), (ny, ny)]
    }

    /// The sizes the chosen solver's workspace is built for (the other one gets `N = 0`).
    fn solver_horizons(d: Dims) -> (usize, usize) {
        match d.solver {
            Solver::Qr => (d.n, 0),
            Solver::Riccati => (0, d.n),
        }
    }

    /// QP sizes: `N·nu` variables, `N·(2nu + ny_b + nx_b)` rows of which `N·(ny_b + nx_b)`
    /// dense (zero without a QP, §2.12).
    fn qp_sizes<T: Count>(d: Dims) -> (T, T, T) {
        let l = d.layout;
        let n = T::when(d.exact, T::of(d.n));
        (
            n * T::of(d.nu),
            n * T::of(l.per_stage()),
            n * T::of(l.nyb + l.nxb),
        )
    }

    /// Elements of the evolving state ([`Controller::initial_state`]): `x_prev`, `u_last`,
    /// `a_prev`, `b_prev`, `cov`, `qy`, `prediction`, `prediction_error`, `active`, `d_prev`,
    /// `x_target`, `u_target`.
    fn state_elements(d: Dims) -> f64 {
        let [nx, nu, ny, n, nd] = [d.nx, d.nu, d.ny, d.n, d.nd].map(|v| v as f64);
        total(&[
            nx,
            nu,
            nx * nx,
            nx * nu,
            ny * ny,
            ny * ny,
            n * ny,
            ny,
            n * (d.layout.nu + d.layout.nyb + d.layout.nxb) as f64,
            nd,
            nx,
            nu,
        ])
    }

    /// `f64` elements of the workspace, stage by stage, and of the state, counted in `f64` so
    /// that no size overflows: the check [`Controller::new`] makes before allocating.
    fn elements(d: Dims) -> f64 {
        let (n_qr, n_ric) = Self::solver_horizons(d);
        let (qn, qm, qd) = Self::qp_sizes::<f64>(d);
        let (nx, nu, ny) = (d.nx, d.nu, d.ny);
        let matrices = Self::shapes(d).map(|(r, c)| r as f64 * c as f64);
        total(&Self::lengths::<f64>(d))
            + total(&matrices)
            + Penalisation::elements(ny)
            + SqrtWorkspace::elements(nx, nu, ny, n_qr, d.rate)
            + RiccatiWorkspace::elements(nx, nu, ny, n_ric, d.rate)
            + QpWorkspace::elements_f64(qn, qm, qd)
            + {
                let (tx, tu, ty) = Self::target_dims(d);
                TargetWorkspace::elements(tx, tu, ty)
            }
            + Self::state_elements(d)
    }

    /// Allocates every buffer for `d` (after [`Workspace::elements`] was checked).
    fn new(d: Dims) -> Self {
        let (nx, nu, ny) = (d.nx, d.nu, d.ny);
        let (n_qr, n_ric) = Self::solver_horizons(d);
        let (qn, qm, qd) = Self::qp_sizes::<usize>(d);
        let qiter = if d.exact {
            MAX_QP_ITER_PER_VARIABLE * qn + 50
        } else {
            0
        };
        let [e, xa, xb, w, useq, useq_unc, yhat, u0, ab, xs, us, ys, xt, upt, pw, cpw, xf, xf2] =
            Self::lengths::<usize>(d).map(|l| vec![0.0; l]);
        let (tx, tu, ty) = Self::target_dims(d);
        let [a, b, cov, qy, sy] = Self::shapes(d).map(|(r, c)| Mat::zeros(r, c));
        Self {
            a,
            b,
            e,
            xa,
            xb,
            cov,
            qy,
            sy,
            pen: Penalisation::new(ny),
            w,
            useq,
            sqrt: SqrtWorkspace::new(nx, nu, ny, n_qr, d.terminal, d.rate),
            riccati: RiccatiWorkspace::new(nx, nu, ny, n_ric, d.rate),
            qp: QpWorkspace::new(qn, qm, qd, qiter),
            useq_unc,
            pw,
            cpw,
            xf,
            xf2,
            violation: 0.0,
            yhat,
            u0,
            ab,
            xs,
            us,
            ys,
            xt,
            upt,
            target: TargetWorkspace::new(tx, tu, ty),
        }
    }
}

/// Why the stages of a step stopped before the commit: a measurement the `on_invalid` policy
/// handles (raise or hold), or a failure that is returned as it is.
enum Stop {
    Invalid(Error),
    Fail(Error),
}

impl From<Error> for Stop {
    fn from(e: Error) -> Self {
        Stop::Fail(e)
    }
}

/// The invalid measurement of a prediction error that overflows (`e_k` or `e_k e_kᵀ`).
fn overflow() -> Stop {
    Stop::Invalid(Error::Invalid {
        name: "x",
        reason: "the prediction error overflows: this or the previous measurement is out of \
                 range (reset() restarts the tuning; on_invalid=\"hold\" skips the sample)"
            .into(),
    })
}

/// `y = M z` (`add = false`) or `y += M z` for `M` contiguous column-major with `y.len()` rows:
/// [`mat_vec`]'s arithmetic (`y_r` sums `M_rj z_j` in the order `j = 0, 1, …`), on slices
/// whose layout is known, so that it inlines into the roll-out.
#[inline(always)]
fn cols_mul(m: &[f64], z: &[f64], y: &mut [f64], add: bool) {
    if !add {
        y.fill(0.0);
    }
    for (col, &zj) in m.chunks_exact(y.len()).zip(z) {
        for (yi, mij) in y.iter_mut().zip(col) {
            *yi += zj * mij;
        }
    }
}

/// Rows of the roll-out's register-sized path: `A_k`, `B_k` and `C` stored with this column
/// stride when `nx ≤ PAD` and `ny ≤ PAD`.
const PAD: usize = 8;

/// The column stride of `ab` and of `C` in the roll-out: [`PAD`] for `nx, ny ≤ PAD` (zero
/// padding rows), else `nx` for `ab` (`C` then has its `ny` rows).
fn rows_stride(nx: usize, ny: usize) -> usize {
    if nx <= PAD && ny <= PAD {
        PAD
    } else {
        nx
    }
}

/// Copies `[a b]` into `out`, columns `stride` apart (the padding rows are left as they are:
/// zero); whether every entry is finite.
fn fill_ab(a: MatRef<'_, f64>, b: MatRef<'_, f64>, stride: usize, out: &mut [f64]) -> bool {
    let mut finite = true;
    for (o, col) in out
        .chunks_exact_mut(stride)
        .zip(a.col_iter().chain(b.col_iter()))
    {
        for (o, &v) in o.iter_mut().zip(col.iter()) {
            *o = v;
            finite &= v.is_finite();
        }
    }
    finite
}

/// `y += M z` for `M` of [`PAD`]-row columns (one per entry of `z`): [`cols_mul`]'s arithmetic.
#[inline(always)]
fn padded_acc(m: &[f64], z: &[f64], y: &mut [f64; PAD]) {
    for (col, &zj) in m.chunks_exact(PAD).zip(z) {
        for l in 0..PAD {
            y[l] += zj * col[l];
        }
    }
}

/// The roll-out `x_{i+1} = A x_i + B u_i`, `ŷ_{i+1} = C x_{i+1}` on `PAD`-row columns (`a`:
/// nx, `b`: nu, `c`: nx columns of [`PAD`] rows, zero below `nx` resp. `ny`), the state in
/// registers: [`cols_mul`]'s arithmetic, entry by entry, so the same values.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn roll_out_padded(
    a: &[f64],
    b: &[f64],
    c: &[f64],
    x: &[f64],
    useq: &[f64],
    yhat: &mut [f64],
    nu: usize,
    ny: usize,
) {
    let nx = x.len();
    let mut xs = [0.0f64; PAD];
    xs[..nx].copy_from_slice(x);
    for (ui, yi) in useq.chunks_exact(nu).zip(yhat.chunks_exact_mut(ny)) {
        let mut acc = [0.0f64; PAD];
        padded_acc(a, &xs[..nx], &mut acc);
        padded_acc(b, ui, &mut acc);
        xs = acc;
        let mut y = [0.0f64; PAD];
        padded_acc(c, &xs[..nx], &mut y);
        yi.copy_from_slice(&y[..ny]);
    }
}

/// The first non-finite entry of `m`, as `(row, column, value)`.
fn first_non_finite(m: MatRef<'_, f64>) -> Option<(usize, usize, f64)> {
    (0..m.ncols())
        .flat_map(|j| (0..m.nrows()).map(move |i| (i, j)))
        .map(|(i, j)| (i, j, m[(i, j)]))
        .find(|(_, _, v)| !v.is_finite())
}

/// MPC with on-line tuning of `Qy` (DESIGN §2): `step(x, w)` returns `u_k`.
#[derive(Clone, Debug)]
pub struct Controller<M: Model> {
    model: M,
    cfg: ControllerConfig,
    c: Mat<f64>,
    /// `C` column-major with the roll-out's column stride (`PAD` or `ny`, see [`rows_stride`]).
    c_cols: Vec<f64>,
    /// `[A_{k−1} B_{k−1}]` of the state (`a_prev`, `b_prev`) in the layout of `Workspace::ab`,
    /// for the prediction error: swapped in by the commit, rebuilt by `set_state` and `reset`.
    ab_prev: Vec<f64>,
    sy_fixed: Mat<f64>,
    su: Mat<f64>,
    sf: Option<Mat<f64>>,
    sdu: Option<Mat<f64>>,
    /// The QP runs (exact input limits, bounds or a control horizon, §2.12).
    exact: bool,
    /// Exact input limits are in force (limits given and `limits = Exact`).
    input_exact: bool,
    /// The QP's rows.
    layout: Layout,
    /// Steady-state targets are computed (§2.11).
    targets: bool,
    /// `nd` zeros: the disturbance of a step without `d=`.
    d_zero: Vec<f64>,
    state: ControllerState,
    ws: Workspace,
}

/// The most `f64` elements a controller may allocate for its workspaces (1 GiB); a larger
/// horizon is an [`Error::Invalid`] naming `horizon`, not an allocation failure.
pub const MAX_WORKSPACE_ELEMENTS: usize = 1 << 27;

/// The constrained solve's iteration cap is this many iterations per input variable (plus 50).
pub const MAX_QP_ITER_PER_VARIABLE: usize = 5;

/// Input `j` of value `v` clipped into `[u_min_j, u_max_j]`.
#[inline]
fn clip(cfg: &ControllerConfig, j: usize, mut v: f64) -> f64 {
    if let Some(lo) = &cfg.u_min {
        v = v.max(lo[j]);
    }
    if let Some(hi) = &cfg.u_max {
        v = v.min(hi[j]);
    }
    v
}

/// Input `j` of value `v` clipped into the rate interval `u_prev_j ± du_max_j`, then into
/// `[u_min_j, u_max_j]`: the box last, so that it holds whatever the status (§2.12).
#[inline]
fn clip_rate(cfg: &ControllerConfig, j: usize, v: f64, u_prev: &[f64]) -> f64 {
    let v = match &cfg.du_max {
        Some(du) if du[j].is_finite() => v.clamp(u_prev[j] - du[j], u_prev[j] + du[j]),
        _ => v,
    };
    clip(cfg, j, v)
}

/// The QP's row layout (§2.12): stage `i = 0..N−1` owns `2·nu + ny_b + nx_b` rows, the box of
/// `u_{k+i}`, the rate or hold row, the output bounds and the state bounds of stage `i + 1`.
#[derive(Clone, Copy, Debug)]
struct Layout {
    nu: usize,
    /// Control horizon `Nc`.
    nc: usize,
    /// Output bound rows per stage (`ny` with output bounds, else 0).
    nyb: usize,
    /// State bound rows per stage (`nx` with state bounds, else 0).
    nxb: usize,
    /// The input box and rate rows are in the QP (`limits = Exact` with input limits).
    input_rows: bool,
}

impl Layout {
    /// Rows per stage.
    fn per_stage(&self) -> usize {
        2 * self.nu + self.nyb + self.nxb
    }

    /// The most entries a working set holds over horizon `n`: one per input for hard rows,
    /// plus every bound row in the soft phase (softened rows are always independent), at most
    /// every row ([`QpWorkspace::new`]'s capacity).
    fn most_active(&self, n: usize) -> usize {
        (n * (self.nu + self.nyb + self.nxb)).min(n * self.per_stage())
    }

    /// Output or state bounds are given.
    fn bounds(&self) -> bool {
        self.nyb + self.nxb > 0
    }

    /// `(stage, index, kind)` of row `r` on side `upper`, as [`Controller::active_constraints`]
    /// names it.
    fn describe(&self, r: usize, upper: bool) -> (usize, usize, &'static str) {
        let (stage, o) = (r / self.per_stage(), r % self.per_stage());
        let nu = self.nu;
        let pick = |a, b| if upper { a } else { b };
        if o < nu {
            (stage, o, pick("upper", "lower"))
        } else if o < 2 * nu {
            let kind = if stage >= self.nc {
                "hold"
            } else {
                pick("rate_up", "rate_down")
            };
            (stage, o - nu, kind)
        } else if o < 2 * nu + self.nyb {
            (stage, o - 2 * nu, pick("y_max", "y_min"))
        } else {
            (stage, o - 2 * nu - self.nyb, pick("x_max", "x_min"))
        }
    }
}

/// The input rows of the QP over the horizon (§2.9, §2.12), stage `i`, kind `k`, input `j` at
/// `i·R + k·nu + j` (`R` = [`Layout::per_stage`]): kind 0 the box of `u_{k+i}` (at stage 0
/// intersected with the rate interval `u_{k−1} ± du_max`; where the two do not meet, the box's
/// end nearest `u_{k−1}`: the box wins), kind 1 the rate `u_{k+i} − u_{k+i−1}` (stages ≥ 1),
/// or the hold `u_{k+i} − u_{k+i−1} = 0` beyond the control horizon (whose stages have no box
/// row). Returns whether the rate limit gave way. With `shift` (the input target `u_s`) the
/// box is that of the deviation `u − u_s` (and `u_prev` is the deviation `u_{k−1} − u_s`).
fn limit_rows(
    cfg: &ControllerConfig,
    l: &Layout,
    n: usize,
    u_prev: &[f64],
    shift: Option<&[f64]>,
    rows: &mut [Row],
) -> bool {
    let (nu, per) = (l.nu, l.per_stage());
    let mut relaxed = false;
    for i in 0..n {
        for j in 0..nu {
            let t = i * nu + j;
            let (mut box_row, mut rate) = (Row::ABSENT, Row::ABSENT);
            if i >= l.nc {
                rate = Row::diff(t, t - nu, 0.0, 0.0);
            } else if l.input_rows {
                let sj = shift.map_or(0.0, |s| s[j]);
                let mut lo = cfg.u_min.as_ref().map_or(f64::NEG_INFINITY, |v| v[j] - sj);
                let mut hi = cfg.u_max.as_ref().map_or(f64::INFINITY, |v| v[j] - sj);
                let du = cfg.du_max.as_ref().map_or(f64::INFINITY, |v| v[j]);
                if du.is_finite() {
                    if i == 0 {
                        let (rlo, rhi) = (u_prev[j] - du, u_prev[j] + du);
                        // A gap of rounding size is no relaxation (the point is the box end).
                        let slack = 1e-12 * (1.0 + u_prev[j].abs() + du);
                        if rhi < lo {
                            relaxed |= rhi < lo - slack * (1.0 + lo.abs());
                            hi = lo;
                        } else if rlo > hi {
                            relaxed |= rlo > hi + slack * (1.0 + hi.abs());
                            lo = hi;
                        } else {
                            lo = lo.max(rlo);
                            hi = hi.min(rhi);
                        }
                    } else {
                        rate = Row::diff(t, t - nu, -du, du);
                    }
                }
                box_row = Row::single(t, lo, hi);
            }
            rows[i * per + j] = box_row;
            rows[i * per + nu + j] = rate;
        }
    }
    relaxed
}

/// `u_min` (`lower`) or `u_max` limits: one per input, no NaN, and no infinity on the wrong side
/// (−inf as a lower or +inf as an upper limit means "no limit"; the other way round would leave
/// no admissible input).
fn check_limits(name: &'static str, v: &Option<Vec<f64>>, nu: usize, lower: bool) -> Result<()> {
    if let Some(v) = v {
        crate::error::check_len(name, v.len(), nu)?;
        if v.iter().any(|x| x.is_nan()) {
            return Err(Error::NonFinite { name });
        }
        let wrong = if lower {
            f64::INFINITY
        } else {
            f64::NEG_INFINITY
        };
        if let Some(i) = v.iter().position(|&x| x == wrong) {
            return Err(Error::Invalid {
                name,
                reason: format!("{name}[{i}] = {wrong} admits no input"),
            });
        }
    }
    Ok(())
}

/// `lo ≤ hi` entry by entry where both are given (`ValueError` naming `lo_name`).
fn check_order(
    lo_name: &'static str,
    hi_name: &'static str,
    lo: &Option<Vec<f64>>,
    hi: &Option<Vec<f64>>,
) -> Result<()> {
    if let (Some(lo), Some(hi)) = (lo, hi) {
        if let Some(i) = (0..lo.len().min(hi.len())).find(|&i| lo[i] > hi[i]) {
            return Err(Error::Invalid {
                name: lo_name,
                reason: format!(
                    "{lo_name}[{i}] = {} exceeds {hi_name}[{i}] = {}",
                    lo[i], hi[i]
                ),
            });
        }
    }
    Ok(())
}

impl<M: Model> Controller<M> {
    /// Validates the configuration against the model and allocates all workspaces.
    pub fn new(model: M, mut cfg: ControllerConfig) -> Result<Self> {
        let (nx, nu, ny) = (model.nx(), model.nu(), model.ny());
        let n = cfg.horizon;
        if n == 0 {
            return Err(Error::Invalid {
                name: "horizon",
                reason: "must be >= 1 but found 0".into(),
            });
        }
        let terminal = cfg.qf.is_some();
        let rate = cfg.qdu.is_some();
        let limited = cfg.u_min.is_some() || cfg.u_max.is_some() || cfg.du_max.is_some();
        let input_exact = limited && cfg.limits == Limits::Exact;
        let layout = Layout {
            nu,
            nc: cfg.control_horizon.unwrap_or(n).clamp(1, n),
            nyb: if cfg.y_min.is_some() || cfg.y_max.is_some() {
                ny
            } else {
                0
            },
            nxb: if cfg.x_min.is_some() || cfg.x_max.is_some() {
                nx
            } else {
                0
            },
            input_rows: input_exact,
        };
        let exact = input_exact || layout.bounds() || layout.nc < n;
        if let Some(dist) = &cfg.disturbance {
            dist.check(nx, ny)?;
        }
        let nd = cfg.disturbance.as_ref().map_or(0, |d| d.nd(nu, ny));
        let targets = match (cfg.targets, &cfg.disturbance) {
            (Some(false), Some(_)) => {
                return Err(Error::Invalid {
                    name: "targets",
                    reason: "a disturbance model needs the steady-state targets (targets=True \
                             or None)"
                        .into(),
                })
            }
            (Some(t), _) => t,
            (None, dist) => dist.is_some(),
        };
        let dims = Dims {
            nx,
            nu,
            ny,
            n,
            solver: cfg.solver,
            terminal,
            rate,
            exact,
            layout,
            nd,
            targets,
        };
        if Workspace::elements(dims) > MAX_WORKSPACE_ELEMENTS as f64 {
            return Err(Error::Invalid {
                name: "horizon",
                reason: format!(
                    "{n} needs more than {MAX_WORKSPACE_ELEMENTS} workspace elements with the {} \
                     solver (nx={nx}, nu={nu}, ny={ny})",
                    cfg.solver.name()
                ),
            });
        }
        if !(cfg.ts.is_finite() && cfg.ts > 0.0) {
            return Err(Error::Invalid {
                name: "ts",
                reason: format!("must be a finite number > 0 but found {}", cfg.ts),
            });
        }
        let (qy, sy_fixed) = sqrt_factor("qy", cfg.qy.as_ref(), ny, Definiteness::SemiPositive)?;
        // Δu-only cost: `qu` may be semi-definite (zero) when `qdu` is definite (§2.11).
        let qdu_definite = cfg
            .qdu
            .as_ref()
            .is_some_and(|q| sqrt_factor("qdu", q.as_ref(), nu, Definiteness::Positive).is_ok());
        let (qu, su) = if qdu_definite {
            sqrt_factor("qu", cfg.qu.as_ref(), nu, Definiteness::SemiPositive)?
        } else {
            sqrt_factor("qu", cfg.qu.as_ref(), nu, Definiteness::Positive).map_err(|e| match e {
                Error::Invalid { name, reason } => Error::Invalid {
                    name,
                    reason: format!(
                        "{reason} (positive semi-definite is enough with a positive definite qdu)"
                    ),
                },
                e => e,
            })?
        };
        let (qf, sf) = match &cfg.qf {
            Some(qf) => {
                let (q, s) = sqrt_factor("qf", qf.as_ref(), nx, Definiteness::SemiPositive)?;
                (Some(q), Some(s))
            }
            None => (None, None),
        };
        let (qdu, sdu) = match &cfg.qdu {
            Some(qdu) => {
                let (q, s) = sqrt_factor("qdu", qdu.as_ref(), nu, Definiteness::SemiPositive)?;
                (Some(q), Some(s))
            }
            None => (None, None),
        };
        check_limits("u_min", &cfg.u_min, nu, true)?;
        check_limits("u_max", &cfg.u_max, nu, false)?;
        if let Some(du) = &cfg.du_max {
            crate::error::check_len("du_max", du.len(), nu)?;
            if let Some(i) = du.iter().position(|x| x.is_nan() || *x < 0.0) {
                return Err(Error::Invalid {
                    name: "du_max",
                    reason: format!("du_max[{i}] = {} must be >= 0 (+inf: no limit)", du[i]),
                });
            }
        }

        check_order("u_min", "u_max", &cfg.u_min, &cfg.u_max)?;
        check_limits("y_min", &cfg.y_min, ny, true)?;
        check_limits("y_max", &cfg.y_max, ny, false)?;
        check_order("y_min", "y_max", &cfg.y_min, &cfg.y_max)?;
        check_limits("x_min", &cfg.x_min, nx, true)?;
        check_limits("x_max", &cfg.x_max, nx, false)?;
        check_order("x_min", "x_max", &cfg.x_min, &cfg.x_max)?;
        if let Some(nc) = cfg.control_horizon {
            if nc == 0 || nc > n {
                return Err(Error::Invalid {
                    name: "control_horizon",
                    reason: format!("must be in 1..={n} (the horizon) but found {nc}"),
                });
            }
        }
        if !(cfg.soft_weight.is_finite() && cfg.soft_weight > 0.0) {
            return Err(Error::Invalid {
                name: "soft_weight",
                reason: format!("must be a finite number > 0 but found {}", cfg.soft_weight),
            });
        }
        let c = model.c();
        check_shape("c", c.as_ref(), ny, nx)?;
        (cfg.qy, cfg.qu, cfg.qf, cfg.qdu) = (qy, qu, qf, qdu);
        let ws = Workspace::new(dims);
        let state = Self::initial_state(&cfg, &layout, nx, nu, ny, nd);
        let c_stride = if rows_stride(nx, ny) == PAD { PAD } else { ny };
        let mut c_cols = vec![0.0; c_stride * nx];
        for (out, col) in c_cols.chunks_exact_mut(c_stride).zip(c.col_iter()) {
            for (o, &v) in out.iter_mut().zip(col.iter()) {
                *o = v;
            }
        }
        let ab_prev = vec![0.0; ws.ab.len()];
        Ok(Self {
            model,
            cfg,
            c,
            c_cols,
            ab_prev,
            sy_fixed,
            su,
            sf,
            sdu,
            exact,
            input_exact,
            layout,
            targets,
            d_zero: vec![0.0; nd],
            state,
            ws,
        })
    }

    fn initial_state(
        cfg: &ControllerConfig,
        layout: &Layout,
        nx: usize,
        nu: usize,
        ny: usize,
        nd: usize,
    ) -> ControllerState {
        let n = cfg.horizon;
        let mut st = ControllerState {
            has_prev: false,
            x_prev: vec![0.0; nx],
            // What a hold before the first step returns: zero, clipped into the limits.
            u_last: (0..nu).map(|j| clip(cfg, j, 0.0)).collect(),
            a_prev: Mat::zeros(nx, nx),
            b_prev: Mat::zeros(nx, nu),
            cov: Mat::zeros(ny, ny),
            qy: cfg.qy.clone(),
            prediction: vec![0.0; n * ny],
            prediction_error: vec![0.0; ny],
            status: Status::Ok,
            steps: 0,
            active: Vec::with_capacity(layout.most_active(n)),
            qp_iterations: 0,
            d_prev: vec![0.0; nd],
            x_target: vec![0.0; nx],
            u_target: vec![0.0; nu],
            violation: 0.0,
        };
        if let Some(t) = &cfg.tuning {
            st.cov = initial_covariance(t, ny);
        }
        st
    }

    /// Back to the state right after construction (tuning restarts from `C̃_0 = d₀ I`).
    pub fn reset(&mut self) {
        let (nx, nu, ny, nd) = (self.nx(), self.nu(), self.ny(), self.nd());
        self.state = Self::initial_state(&self.cfg, &self.layout, nx, nu, ny, nd);
        self.ab_prev.fill(0.0);
    }

    /// The model.
    pub fn model(&self) -> &M {
        &self.model
    }
    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }
    /// `nx`.
    pub fn nx(&self) -> usize {
        self.c.ncols()
    }
    /// `nu`.
    pub fn nu(&self) -> usize {
        self.su.nrows()
    }
    /// `ny`.
    pub fn ny(&self) -> usize {
        self.c.nrows()
    }
    /// Horizon `N`.
    pub fn horizon(&self) -> usize {
        self.cfg.horizon
    }
    /// Disturbances `nd` (0 without a disturbance model).
    pub fn nd(&self) -> usize {
        self.state.d_prev.len()
    }
    /// Whether steps compute steady-state targets (§2.11).
    pub fn targets(&self) -> bool {
        self.targets
    }
    /// The state target `x_s` of the last step (zeros before the first and without targets).
    pub fn x_target(&self) -> &[f64] {
        &self.state.x_target
    }
    /// The input target `u_s` of the last step (zeros before the first and without targets).
    pub fn u_target(&self) -> &[f64] {
        &self.state.u_target
    }
    /// Output matrix `C`.
    pub fn c(&self) -> MatRef<'_, f64> {
        self.c.as_ref()
    }
    /// Quadratic `Qy` used by the last solve (the untuned `qy` before the first step).
    pub fn qy(&self) -> MatRef<'_, f64> {
        self.state.qy.as_ref()
    }
    /// Filtered covariance `C̃` (tuned controllers only).
    pub fn covariance(&self) -> Option<MatRef<'_, f64>> {
        self.cfg.tuning.as_ref().map(|_| self.state.cov.as_ref())
    }
    /// Last prediction `ŷ_{k+1..k+N}` (N·ny, step-major).
    pub fn prediction(&self) -> &[f64] {
        &self.state.prediction
    }
    /// Last prediction error `e_k` (zeros before the second step).
    pub fn prediction_error(&self) -> &[f64] {
        &self.state.prediction_error
    }
    /// The input returned by the last step (zeros before the first).
    pub fn last_input(&self) -> &[f64] {
        &self.state.u_last
    }
    /// Outcome of the last step.
    pub fn status(&self) -> Status {
        self.state.status
    }
    /// Number of steps taken since construction or `reset`.
    pub fn steps(&self) -> u64 {
        self.state.steps
    }
    /// Whether the limits are solved exactly (limits given with [`Limits::Exact`]).
    pub fn exact_limits(&self) -> bool {
        self.input_exact
    }
    /// Iterations of the last constrained solve (0 when unconstrained or nothing was active).
    pub fn qp_iterations(&self) -> usize {
        self.state.qp_iterations
    }

    /// Largest violation of an output or state bound by the last plan (§2.12).
    pub fn violation(&self) -> f64 {
        self.state.violation
    }

    /// The control horizon `Nc` in force (`N` unless configured).
    pub fn control_horizon(&self) -> usize {
        self.cfg.control_horizon.unwrap_or(self.cfg.horizon)
    }
    /// Rows active at the last constrained solve, as `(stage, index, kind)`: kind
    /// `"upper"`/`"lower"` of the box of input `index` at stage `stage` (stage 0: box or rate
    /// interval), `"rate_up"`/`"rate_down"`, `"hold"` (beyond the control horizon),
    /// `"y_max"`/`"y_min"` of output `index` and `"x_max"`/`"x_min"` of state `index` of the
    /// prediction `stage + 1` (§2.12).
    pub fn active_constraints(&self) -> impl Iterator<Item = (usize, usize, &'static str)> + '_ {
        let l = self.layout;
        self.state
            .active
            .iter()
            .map(move |&code| l.describe(code.unsigned_abs() as usize - 1, code > 0))
    }

    /// The evolving state (what the next `step` reads), e.g. for a checkpoint.
    pub fn state(&self) -> &ControllerState {
        &self.state
    }

    /// Replaces the evolving state with `state` (from [`Controller::state`] of a controller with
    /// the same configuration), after checking it: shapes, finite entries, `u_last` within the
    /// limits, `Qy` symmetric PSD, and, when tuned, `C̃` symmetric PSD with a positive diagonal
    /// from which a finite `Qy` can be formed. An `Err` naming the field leaves the controller
    /// unchanged.
    pub fn set_state(&mut self, state: ControllerState) -> Result<()> {
        let (nx, nu, ny, n) = (self.nx(), self.nu(), self.ny(), self.horizon());
        use crate::error::check_len;
        check_len("x_prev", state.x_prev.len(), nx)?;
        check_len("u_last", state.u_last.len(), nu)?;
        check_len("prediction", state.prediction.len(), n * ny)?;
        check_len("prediction_error", state.prediction_error.len(), ny)?;
        check_len("d_prev", state.d_prev.len(), self.nd())?;
        check_len("x_target", state.x_target.len(), nx)?;
        check_len("u_target", state.u_target.len(), nu)?;
        check_finite("d_prev", &state.d_prev)?;
        check_finite("x_target", &state.x_target)?;
        check_finite("u_target", &state.u_target)?;
        if !(state.violation.is_finite() && state.violation >= 0.0) {
            return Err(Error::Invalid {
                name: "violation",
                reason: format!("must be a finite number >= 0, found {}", state.violation),
            });
        }
        if !self.targets
            && state
                .x_target
                .iter()
                .chain(&state.u_target)
                .any(|&v| v != 0.0)
        {
            return Err(Error::Invalid {
                name: "x_target",
                reason: "a controller without targets has zero targets".into(),
            });
        }
        check_shape("a_prev", state.a_prev.as_ref(), nx, nx)?;
        check_shape("b_prev", state.b_prev.as_ref(), nx, nu)?;
        check_shape("covariance", state.cov.as_ref(), ny, ny)?;
        check_shape("qy", state.qy.as_ref(), ny, ny)?;
        check_finite("x_prev", &state.x_prev)?;
        check_finite("u_last", &state.u_last)?;
        check_finite("prediction", &state.prediction)?;
        check_finite("prediction_error", &state.prediction_error)?;
        check_finite_mat("a_prev", state.a_prev.as_ref())?;
        check_finite_mat("b_prev", state.b_prev.as_ref())?;
        check_finite_mat("covariance", state.cov.as_ref())?;
        let rows = if self.exact {
            n * self.layout.per_stage()
        } else {
            0
        };
        let most = self.layout.most_active(n);
        if state.active.len() > most
            || state
                .active
                .iter()
                .any(|&c| c == 0 || c.unsigned_abs() as usize > rows)
        {
            return Err(Error::Invalid {
                name: "active",
                reason: format!("expected at most {most} entries ±(row + 1) with row < {rows}"),
            });
        }
        if !self.exact && state.qp_iterations != 0 {
            return Err(Error::Invalid {
                name: "qp_iterations",
                reason: format!(
                    "expected 0 without exact limits, found {}",
                    state.qp_iterations
                ),
            });
        }
        // u_last lies in the box, except where a rate limit held it outside ("relaxed").
        let rate_limited = |j: usize| self.cfg.du_max.as_ref().is_some_and(|d| d[j].is_finite());
        if let Some(j) = (0..nu)
            .find(|&j| !rate_limited(j) && clip(&self.cfg, j, state.u_last[j]) != state.u_last[j])
        {
            return Err(Error::Invalid {
                name: "u_last",
                reason: format!(
                    "u_last[{j}] = {} lies outside the input limits",
                    state.u_last[j]
                ),
            });
        }
        sqrt_factor("qy", state.qy.as_ref(), ny, Definiteness::SemiPositive)?;
        if let Some(t) = &self.cfg.tuning {
            sqrt_factor(
                "covariance",
                state.cov.as_ref(),
                ny,
                Definiteness::SemiPositive,
            )?;
            if let Some(i) = (0..ny).find(|&i| state.cov[(i, i)] <= 0.0) {
                return Err(Error::Invalid {
                    name: "covariance",
                    reason: format!(
                        "diagonal entry [{i}, {i}] = {:e} must be > 0",
                        state.cov[(i, i)]
                    ),
                });
            }
            // Scratch only: the workspace content never outlives a step.
            let ws = &mut self.ws;
            ws.pen
                .apply(t, state.cov.as_ref(), ws.qy.as_mut(), ws.sy.as_mut())
                .map_err(|e| Error::Invalid {
                    name: "covariance",
                    reason: format!("no finite Qy can be formed from it ({e})"),
                })?;
        }
        let mut state = state;
        state.active.reserve(most - state.active.len());
        fill_ab(
            state.a_prev.as_ref(),
            state.b_prev.as_ref(),
            rows_stride(nx, ny),
            &mut self.ab_prev,
        );
        self.state = state;
        Ok(())
    }

    /// `on_invalid` for a step whose measurement is unusable: raise `err`, or hold the last
    /// input. The stored previous sample is then stale: the next valid step restarts the
    /// prediction error instead of comparing across the gap. `C̃` and `Qy` stay as they are.
    fn invalid_measurement(&mut self, err: Error) -> Result<&[f64]> {
        match self.cfg.on_invalid {
            OnInvalid::Raise => Err(err),
            OnInvalid::Hold => {
                self.state.has_prev = false;
                self.state.status = Status::Held;
                self.state.steps += 1;
                Ok(&self.state.u_last)
            }
        }
    }

    /// One control step at state `x` (nx) with reference `w` (N·ny step-major, or ny held over
    /// the horizon). `ab` overrides the model for this step; `u_prev` is the input actually
    /// applied at the previous step (default: the last returned one). Returns `u_k`.
    ///
    /// The data flow of one step, stage by stage; only the last writes the controller's state,
    /// so a step that stops anywhere before it changes nothing:
    /// 1. `check_step`: shapes of `x`, `w`, `ab`, `u_prev`, `error`; NaN/Inf → `on_invalid`;
    /// 2. `model`: `A_k`, `B_k` (given, or the model discretised at `x_k`);
    /// 3. `prediction_error`: `e_k = C (x_k − A_{k−1} x_{k−1} − B_{k−1} u_{k−1})` or the given one;
    /// 4. `penalise`: `C̃` filtered with `e_k`, then `Qy`, `Sy` from it (fixed when untuned);
    /// 5. `reference`: `w` over the horizon;
    /// 6. `solve`: the unconstrained minimiser `u` (square-root QR or Riccati);
    /// 7. `constrain`: with exact limits, the QP from `u`, warm-started with the last working set;
    /// 8. `roll_out`: `ŷ` of the frozen model under `u`, and `u_k = u_0` clipped into the limits;
    /// 9. `commit`: the results swapped into the state.
    pub fn step(
        &mut self,
        x: &[f64],
        w: &[f64],
        ab: Option<(MatRef<'_, f64>, MatRef<'_, f64>)>,
        u_prev: Option<&[f64]>,
    ) -> Result<&[f64]> {
        self.step_with_error(x, w, ab, u_prev, None, None)
    }

    /// [`Controller::step`] with the prediction error `e_k` (ny) given by the caller, e.g. the
    /// innovation `y_k − C x̂⁻_k` of a Kalman filter, instead of the one the controller forms
    /// from `x`; a given error enters the covariance filter at every step, the first included.
    /// A non-finite one is an invalid measurement (`on_invalid`). `d` (nd) is the disturbance
    /// estimate held over the horizon (§2.11; default zeros), e.g. a Kalman filter's `d̂`; giving
    /// one to a controller without a disturbance model is an error naming `d`.
    pub fn step_with_error(
        &mut self,
        x: &[f64],
        w: &[f64],
        ab: Option<(MatRef<'_, f64>, MatRef<'_, f64>)>,
        u_prev: Option<&[f64]>,
        error: Option<&[f64]>,
        d: Option<&[f64]>,
    ) -> Result<&[f64]> {
        self.check_step(x, w, ab, u_prev, error, d)?;
        match self.stages(x, w, ab, u_prev, error, d) {
            Ok(status) => {
                self.commit(x, d, status);
                Ok(&self.state.u_last)
            }
            Err(Stop::Invalid(err)) => self.invalid_measurement(err),
            Err(Stop::Fail(err)) => Err(err),
        }
    }

    /// Stage 1: the shapes of every argument and the finiteness of `ab` and `u_prev` (a
    /// non-finite measurement is left to [`Controller::stages`] and `on_invalid`).
    fn check_step(
        &self,
        x: &[f64],
        w: &[f64],
        ab: Option<(MatRef<'_, f64>, MatRef<'_, f64>)>,
        u_prev: Option<&[f64]>,
        error: Option<&[f64]>,
        d: Option<&[f64]>,
    ) -> Result<()> {
        let (nx, nu, ny, n) = (self.nx(), self.nu(), self.ny(), self.horizon());
        if let Some(d) = d {
            if self.cfg.disturbance.is_none() {
                return Err(Error::Invalid {
                    name: "d",
                    reason: "the controller has no disturbance model (disturbance=None)".into(),
                });
            }
            crate::error::check_len("d", d.len(), self.nd())?;
        }
        crate::error::check_len("x", x.len(), nx)?;
        if w.len() != n * ny && w.len() != ny {
            return Err(Error::Shape {
                name: "w",
                expected: format!("({n}, {ny}) or ({ny},)"),
                found: format!("{} elements", w.len()),
            });
        }
        if let Some((a, b)) = ab {
            check_shape("a", a, nx, nx)?;
            check_shape("b", b, nx, nu)?;
            check_finite_mat("a", a)?;
            check_finite_mat("b", b)?;
        }
        if let Some(up) = u_prev {
            crate::error::check_len("u_prev", up.len(), nu)?;
            check_finite("u_prev", up)?;
        }
        if let Some(e) = error {
            crate::error::check_len("prediction_error", e.len(), ny)?;
        }
        Ok(())
    }

    /// Stages 2–8 on scratch only (`self.ws`); returns the status the commit records.
    fn stages(
        &mut self,
        x: &[f64],
        w: &[f64],
        ab: Option<(MatRef<'_, f64>, MatRef<'_, f64>)>,
        u_prev: Option<&[f64]>,
        error: Option<&[f64]>,
        d: Option<&[f64]>,
    ) -> std::result::Result<Status, Stop> {
        check_finite("x", x)
            .and_then(|_| check_finite("w", w))
            .and_then(|_| error.map_or(Ok(()), |e| check_finite("prediction_error", e)))
            .and_then(|_| d.map_or(Ok(()), |d| check_finite("d", d)))
            .map_err(Stop::Invalid)?;
        let fixed = Fixed {
            cfg: &self.cfg,
            c: self.c.as_ref(),
            c_cols: &self.c_cols,
            su: self.su.as_ref(),
            sf: self.sf.as_ref().map(|m| m.as_ref()),
            sdu: self.sdu.as_ref().map(|m| m.as_ref()),
            exact: self.exact,
            layout: self.layout,
            active: &self.state.active,
        };
        let (ws, st, cfg) = (&mut self.ws, &self.state, &self.cfg);
        let u_prev = u_prev.unwrap_or(&st.u_last);
        // Without `d=`, zero (a buffer of nd zeros that no step writes).
        let dk: Option<&[f64]> = cfg.disturbance.as_ref().map(|_| d.unwrap_or(&self.d_zero));
        ws.model(&self.model, ab, x, cfg.ts)?;
        ws.prediction_error(
            st,
            self.c.as_ref(),
            &self.c_cols,
            &self.ab_prev,
            x,
            u_prev,
            error,
            cfg.disturbance.as_ref().zip(dk),
        )?;
        ws.penalise(cfg, &self.sy_fixed, st, st.has_prev || error.is_some())?;
        ws.reference(w);
        if !self.targets {
            return ws.solve_and_roll_out(&fixed, x, u_prev, None);
        }
        // Targets (§2.11): the problem in deviation variables around (x_s, u_s). The deviations
        // are taken out of the workspace for the solve (a swap with an empty vector: no
        // allocation) and put back after it.
        ws.targets(cfg, self.c.as_ref(), self.sy_fixed.as_ref(), dk, x, u_prev);
        let (xt, upt, us) = (
            std::mem::take(&mut ws.xt),
            std::mem::take(&mut ws.upt),
            std::mem::take(&mut ws.us),
        );
        let out = ws.solve_and_roll_out(&fixed, &xt, &upt, Some((&us, u_prev)));
        (ws.xt, ws.upt, ws.us) = (xt, upt, us);
        out
    }

    /// Stage 9, the only one that writes the state: swaps the step's results in (nothing here
    /// can fail).
    fn commit(&mut self, x: &[f64], d: Option<&[f64]>, status: Status) {
        let (st, ws) = (&mut self.state, &mut self.ws);
        match d {
            Some(d) => st.d_prev.copy_from_slice(d),
            None => st.d_prev.fill(0.0),
        }
        if self.targets {
            std::mem::swap(&mut st.x_target, &mut ws.xs);
            std::mem::swap(&mut st.u_target, &mut ws.us);
        }
        std::mem::swap(&mut self.ab_prev, &mut ws.ab);
        std::mem::swap(&mut st.cov, &mut ws.cov);
        std::mem::swap(&mut st.qy, &mut ws.qy);
        std::mem::swap(&mut st.a_prev, &mut ws.a);
        std::mem::swap(&mut st.b_prev, &mut ws.b);
        std::mem::swap(&mut st.prediction, &mut ws.yhat);
        st.prediction_error.copy_from_slice(&ws.e);
        st.x_prev.copy_from_slice(x);
        st.u_last.copy_from_slice(&ws.u0);
        st.has_prev = true;
        st.status = status;
        st.steps += 1;
        if self.exact {
            ws.qp.export_active(&mut st.active);
            st.qp_iterations = ws.qp.iterations();
        }
        st.violation = ws.violation;
    }
}

/// What the solve stages read of the controller besides the workspace.
struct Fixed<'a> {
    cfg: &'a ControllerConfig,
    c: MatRef<'a, f64>,
    c_cols: &'a [f64],
    su: MatRef<'a, f64>,
    sf: Option<MatRef<'a, f64>>,
    sdu: Option<MatRef<'a, f64>>,
    exact: bool,
    layout: Layout,
    active: &'a [i64],
}

impl Workspace {
    /// Stages 6–8 at the state `x` with the previous input `u_prev`: the deviations `x̃`, `ũ_{k−1}`
    /// when `shift = (u_s, u_{k−1})` gives the input target and the absolute previous input.
    fn solve_and_roll_out(
        &mut self,
        f: &Fixed<'_>,
        x: &[f64],
        u_prev: &[f64],
        shift: Option<(&[f64], &[f64])>,
    ) -> std::result::Result<Status, Stop> {
        match f.cfg.solver {
            Solver::Qr => self.solve_qr(f.c, f.su, f.sf, f.sdu, x, u_prev)?,
            Solver::Riccati => self.solve_riccati(f.cfg, f.c, x, u_prev)?,
        }
        let status = if f.exact {
            self.constrain(f, x, u_prev, shift.map(|s| s.0))
        } else {
            Status::Ok
        };
        self.roll_out(f.cfg, f.c_cols, x, u_prev, shift)?;
        Ok(status)
    }

    /// Stage 5b (targets only, §2.11): `(x_s, u_s)` from `A_k, B_k`, `d` and the reference's last
    /// stage, `y_s = C x_s + Cd d`, the deviations `x̃ = x − x_s`, `ũ_{k−1} = u_{k−1} − u_s`, and
    /// the reference `w̃ = w − y_s` in place of `w`.
    fn targets(
        &mut self,
        cfg: &ControllerConfig,
        c: MatRef<'_, f64>,
        sy0: MatRef<'_, f64>,
        d: Option<&[f64]>,
        x: &[f64],
        u_prev: &[f64],
    ) {
        let ny = self.ys.len();
        let wbar_at = self.w.len() - ny;
        let dist = cfg.disturbance.as_ref();
        let d = d.unwrap_or(&[]);
        {
            let wbar = &self.w[wbar_at..];
            self.target.solve(
                self.a.as_ref(),
                self.b.as_ref(),
                c,
                sy0,
                dist,
                d,
                wbar,
                &mut self.xs,
                &mut self.us,
            );
        }
        mat_vec(c, &self.xs, &mut self.ys, false);
        if let Some(dist) = dist {
            dist.add_cd(1.0, d, &mut self.ys);
        }
        for wi in self.w.chunks_exact_mut(ny) {
            for (w, y) in wi.iter_mut().zip(&self.ys) {
                *w -= y;
            }
        }
        for ((t, v), s) in self.xt.iter_mut().zip(x).zip(&self.xs) {
            *t = v - s;
        }
        for ((t, v), s) in self.upt.iter_mut().zip(u_prev).zip(&self.us) {
            *t = v - s;
        }
    }

    /// Stage 2: `A_k`, `B_k`, given (`ab`) or discretised by `model` at `x_k`; a model that
    /// returns a non-finite entry fails the step.
    fn model<M: Model>(
        &mut self,
        model: &M,
        ab: Option<(MatRef<'_, f64>, MatRef<'_, f64>)>,
        x: &[f64],
        ts: f64,
    ) -> Result<()> {
        if let Some((a, b)) = ab {
            self.a.copy_from(a);
            self.b.copy_from(b);
            self.copy_ab();
            return Ok(());
        }
        model.discretize(x, ts, self.a.as_mut(), self.b.as_mut())?;
        if !self.copy_ab() {
            for (name, m) in [("A_k", self.a.as_ref()), ("B_k", self.b.as_ref())] {
                if let Some((i, j, v)) = first_non_finite(m) {
                    return Err(numerical(
                        "model",
                        format!("discretize returned a non-finite {name}[{i}, {j}] = {v}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Copies `A_k`, `B_k` into `ab` (`[A_k B_k]`); whether every entry is finite.
    fn copy_ab(&mut self) -> bool {
        let stride = rows_stride(self.a.nrows(), self.e.len());
        fill_ab(self.a.as_ref(), self.b.as_ref(), stride, &mut self.ab)
    }

    /// Stage 3: `e_k = C (x_k − A_{k−1} x_{k−1} − B_{k−1} u_{k−1})` from the previous sample
    /// (zero without one), or the caller's `error`. One that overflows is an invalid
    /// measurement (this one or the stored previous one).
    #[allow(clippy::too_many_arguments)]
    fn prediction_error(
        &mut self,
        st: &ControllerState,
        c: MatRef<'_, f64>,
        c_cols: &[f64],
        ab_prev: &[f64],
        x: &[f64],
        u_prev: &[f64],
        error: Option<&[f64]>,
        dist: Option<(&Disturbance, &[f64])>,
    ) -> std::result::Result<(), Stop> {
        let nx = x.len();
        if let Some(e) = error {
            self.e.copy_from_slice(e);
        } else if let (true, Some((dist, d))) = (st.has_prev, dist) {
            // The augmented model's one-step output prediction (§2.11):
            // e = C (x − A x₋ − B u₋ − Bd d₋) + Cd (d − d₋).
            mat_vec(st.a_prev.as_ref(), &st.x_prev, &mut self.xb, false);
            mat_vec(st.b_prev.as_ref(), u_prev, &mut self.xb, true);
            dist.add_bd(1.0, st.b_prev.as_ref(), &st.d_prev, &mut self.xb);
            self.xa.copy_from_slice(x);
            axpy(-1.0, &self.xb, &mut self.xa);
            mat_vec(c, &self.xa, &mut self.e, false);
            dist.add_cd(1.0, d, &mut self.e);
            dist.add_cd(-1.0, &st.d_prev, &mut self.e);
        } else if st.has_prev && rows_stride(nx, self.e.len()) == PAD {
            // The arithmetic of the general branch below, on the padded copies.
            let (a, b) = ab_prev.split_at(PAD * nx);
            let mut xb = [0.0f64; PAD];
            padded_acc(a, &st.x_prev, &mut xb);
            padded_acc(b, u_prev, &mut xb);
            let mut xa = [0.0f64; PAD];
            for j in 0..nx {
                xa[j] = x[j] + -xb[j];
            }
            let mut e = [0.0f64; PAD];
            padded_acc(c_cols, &xa[..nx], &mut e);
            let ny = self.e.len();
            self.e.copy_from_slice(&e[..ny]);
        } else if st.has_prev {
            mat_vec(st.a_prev.as_ref(), &st.x_prev, &mut self.xb, false);
            mat_vec(st.b_prev.as_ref(), u_prev, &mut self.xb, true);
            self.xa.copy_from_slice(x);
            axpy(-1.0, &self.xb, &mut self.xa);
            mat_vec(c, &self.xa, &mut self.e, false);
        } else {
            self.e.fill(0.0);
        }
        if self.e.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(overflow())
        }
    }

    /// Stage 4: the covariance filter with `e_k` (when `filter`), then `Qy`, `Sy` from the new
    /// `C̃` (§2.6 order); the fixed `Qy`, `Sy` when untuned. A filter that overflows is an
    /// invalid measurement.
    fn penalise(
        &mut self,
        cfg: &ControllerConfig,
        sy_fixed: &Mat<f64>,
        st: &ControllerState,
        filter: bool,
    ) -> std::result::Result<(), Stop> {
        let Some(t) = &cfg.tuning else {
            self.qy.copy_from(&cfg.qy);
            self.sy.copy_from(sy_fixed);
            return Ok(());
        };
        if filter {
            t.filter(st.cov.as_ref(), &self.e, self.cov.as_mut())
                .map_err(|_| overflow())?;
        } else {
            self.cov.copy_from(&st.cov);
        }
        self.pen
            .apply(t, self.cov.as_ref(), self.qy.as_mut(), self.sy.as_mut())?;
        Ok(())
    }

    /// Stage 5: the reference over the horizon (`w` as given, or its ny values at every step).
    fn reference(&mut self, w: &[f64]) {
        if w.len() == self.w.len() {
            self.w.copy_from_slice(w);
        } else {
            // w.len() = ny ≥ 1 here (a length differing from N·ny).
            for wi in self.w.chunks_exact_mut(w.len()) {
                wi.copy_from_slice(w);
            }
        }
    }

    /// Stage 6 with the square-root recursion: factor the criterion with the square-root
    /// weights `Su`, `Sf`, `Sdu` and solve for `u` in the same backward sweep.
    fn solve_qr(
        &mut self,
        c: MatRef<'_, f64>,
        su: MatRef<'_, f64>,
        sf: Option<MatRef<'_, f64>>,
        sdu: Option<MatRef<'_, f64>>,
        x: &[f64],
        u_prev: &[f64],
    ) -> Result<()> {
        let (a, b, sy) = (self.a.as_ref(), self.b.as_ref(), self.sy.as_ref());
        self.sqrt
            .factor_solve(a, b, c, sy, su, sf, sdu, x, &self.w, u_prev, &mut self.useq)
    }

    /// Stage 6 with the backward Riccati recursion.
    fn solve_riccati(
        &mut self,
        cfg: &ControllerConfig,
        c: MatRef<'_, f64>,
        x: &[f64],
        u_prev: &[f64],
    ) -> Result<()> {
        self.riccati.solve(
            self.a.as_ref(),
            self.b.as_ref(),
            c,
            self.qy.as_ref(),
            cfg.qu.as_ref(),
            cfg.qf.as_ref().map(|q| q.as_ref()),
            cfg.qdu.as_ref().map(|q| (q.as_ref(), u_prev)),
            &self.w,
            x,
            &mut self.useq,
        )
    }

    /// Stage 7 (the QP, §2.9 and §2.12): the constrained minimiser from the unconstrained one,
    /// warm-started with the last working set `active` moved on by one stage; the hard problem
    /// first, the softened one when the bounds admit no input sequence.
    fn constrain(
        &mut self,
        f: &Fixed<'_>,
        x: &[f64],
        u_prev: &[f64],
        shift: Option<&[f64]>,
    ) -> Status {
        let (cfg, l, n) = (f.cfg, &f.layout, f.cfg.horizon);
        let relaxed = limit_rows(cfg, l, n, u_prev, shift, self.qp.rows_mut());
        if l.bounds() {
            self.bound_rows(cfg, f.c, l, n, x, shift.is_some());
        }
        self.useq_unc.copy_from_slice(&self.useq);
        self.qp.set_warm_start(f.active, l.per_stage());
        let hard = self.qp_solve(cfg.solver, None);
        let status = match hard {
            QpStatus::Optimal if relaxed => Status::Relaxed,
            QpStatus::Optimal => Status::Ok,
            _ if self.qp.has_soft() => match self.qp_solve(cfg.solver, Some(cfg.soft_weight)) {
                QpStatus::Optimal => Status::Soft,
                _ => Status::MaxIter,
            },
            _ => Status::MaxIter,
        };
        self.violation = if l.bounds() {
            self.qp.soft_violation(&self.useq)
        } else {
            0.0
        };
        status
    }

    /// One QP phase on the chosen solver's factor: hard (`soft = None`) or softened with the
    /// weight `ρ`, from `useq_unc` into `useq`.
    fn qp_solve(&mut self, solver: Solver, soft: Option<f64>) -> QpStatus {
        let (qp, unc, u) = (&mut self.qp, &self.useq_unc, &mut self.useq);
        match (solver, soft) {
            (Solver::Qr, None) => qp.solve(&mut self.sqrt, unc, u),
            (Solver::Riccati, None) => qp.solve(&mut self.riccati, unc, u),
            (Solver::Qr, Some(rho)) => qp.solve_soft(&mut self.sqrt, rho, unc, u),
            (Solver::Riccati, Some(rho)) => qp.solve_soft(&mut self.riccati, rho, unc, u),
        }
    }

    /// Stage 7a (bounds only, §2.12): the dense rows of the output and state bounds of stages
    /// `1..N` at the (deviation) state `x`: the normals from `A^l B` and `C A^l B`, the bounds
    /// less the free response (and the targets `y_s`, `x_s` when `targets`).
    fn bound_rows(
        &mut self,
        cfg: &ControllerConfig,
        c: MatRef<'_, f64>,
        l: &Layout,
        n: usize,
        x: &[f64],
        targets: bool,
    ) {
        let (nx, nu, ny) = (x.len(), l.nu, self.e.len());
        let (a, b) = (self.a.as_ref(), self.b.as_ref());
        let (bx, by) = (nx * nu, ny * nu);
        for q in 0..nx {
            for j in 0..nu {
                self.pw[q * nu + j] = b[(q, j)];
            }
        }
        for lag in 1..n {
            let (prev, cur) = self.pw.split_at_mut(lag * bx);
            let prev = &prev[(lag - 1) * bx..];
            for q in 0..nx {
                for j in 0..nu {
                    let mut acc = 0.0;
                    for r in 0..nx {
                        acc += a[(q, r)] * prev[r * nu + j];
                    }
                    cur[q * nu + j] = acc;
                }
            }
        }
        if l.nyb > 0 {
            for lag in 0..n {
                for p in 0..ny {
                    for j in 0..nu {
                        let mut acc = 0.0;
                        for r in 0..nx {
                            acc += c[(p, r)] * self.pw[lag * bx + r * nu + j];
                        }
                        self.cpw[lag * by + p * nu + j] = acc;
                    }
                }
            }
        }
        let (per, nb, nv) = (l.per_stage(), l.nyb + l.nxb, n * nu);
        let inf = f64::INFINITY;
        let side = |v: &Option<Vec<f64>>, k: usize, shift: f64, default: f64| {
            v.as_ref().map_or(default, |v| v[k] - shift)
        };
        self.xf.copy_from_slice(x);
        let (rows, dense) = self.qp.rows_dense_mut();
        for i in 0..n {
            mat_vec(a, &self.xf, &mut self.xf2, false);
            std::mem::swap(&mut self.xf, &mut self.xf2);
            for o in 0..nb {
                let k = i * nb + o;
                let row = &mut dense[k * nv..(k + 1) * nv];
                let output = o < l.nyb;
                let (src, w, p) = if output {
                    (&self.cpw, by, o)
                } else {
                    (&self.pw, bx, o - l.nyb)
                };
                for (j, blk) in row.chunks_exact_mut(nu).enumerate() {
                    if j <= i {
                        let at = (i - j) * w + p * nu;
                        blk.copy_from_slice(&src[at..at + nu]);
                    } else {
                        blk.fill(0.0);
                    }
                }
                let (lo, hi) = if output {
                    let f: f64 = (0..nx).map(|r| c[(p, r)] * self.xf[r]).sum();
                    let t = if targets { self.ys[p] } else { 0.0 } + f;
                    (side(&cfg.y_min, p, t, -inf), side(&cfg.y_max, p, t, inf))
                } else {
                    let t = if targets { self.xs[p] } else { 0.0 } + self.xf[p];
                    (side(&cfg.x_min, p, t, -inf), side(&cfg.x_max, p, t, inf))
                };
                rows[i * per + 2 * nu + o] = if lo.is_finite() || hi.is_finite() {
                    Row::dense(k, lo, hi)
                } else {
                    Row::ABSENT
                };
            }
        }
    }

    /// Stage 8: `ŷ` by roll-out of the frozen model from `x_k` under `u`, and `u_k = u_0`
    /// clipped into the limits (which leaves an exactly constrained input unchanged). A `ŷ`
    /// that overflows fails the step. With `shift = (u_s, u_{k−1})` (targets), `x`, `u` and the
    /// previous input are deviations: `ŷ` gains `y_s` and `u_k = u_0 + u_s`, clipped with the
    /// absolute `u_{k−1}`.
    fn roll_out(
        &mut self,
        cfg: &ControllerConfig,
        c: &[f64],
        x: &[f64],
        u_prev: &[f64],
        shift: Option<(&[f64], &[f64])>,
    ) -> Result<()> {
        let (nx, nu, ny) = (x.len(), u_prev.len(), self.e.len());
        let stride = rows_stride(nx, ny);
        let (a, b) = self.ab.split_at(stride * nx);
        if stride == PAD {
            roll_out_padded(a, b, c, x, &self.useq, &mut self.yhat, nu, ny);
        } else {
            self.xa.copy_from_slice(x);
            for (ui, yi) in self
                .useq
                .chunks_exact(nu)
                .zip(self.yhat.chunks_exact_mut(ny))
            {
                cols_mul(a, &self.xa, &mut self.xb, false);
                cols_mul(b, ui, &mut self.xb, true);
                std::mem::swap(&mut self.xa, &mut self.xb);
                cols_mul(c, &self.xa, yi, false);
            }
        }
        match shift {
            None => {
                for j in 0..nu {
                    self.u0[j] = clip_rate(cfg, j, self.useq[j], u_prev);
                }
            }
            Some((us, u_abs)) => {
                for j in 0..nu {
                    self.u0[j] = clip_rate(cfg, j, self.useq[j] + us[j], u_abs);
                }
                for yi in self.yhat.chunks_exact_mut(ny) {
                    for (y, s) in yi.iter_mut().zip(&self.ys) {
                        *y += s;
                    }
                }
            }
        }
        match self.yhat.iter().position(|v| !v.is_finite()) {
            None => Ok(()),
            Some(r) => Err(numerical(
                "roll-out",
                format!(
                    "the predicted output ŷ[{}, {}] = {} overflows (model or state out of range)",
                    r / ny,
                    r % ny,
                    self.yhat[r]
                ),
            )),
        }
    }
}
