//! `mpctune.Controller`: a thin skin over [`crate::mpc::controller::Controller`]. Input arrays are read
//! into buffers the object owns, so a step allocates only the returned array.

use faer::Mat;
use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::{PyRuntimeError, PyTypeError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyType};
use pyo3::IntoPyObjectExt;

use super::convert::{
    as_f64, flat_of, flat_to_py, fmt_shape, int_arg, limit_of, mat_any, mat_to_py, read_mat,
    read_vec, to_py, with_c_f64, MpctuneError, ShapeError,
};
use super::model::{any_model_of, real_arg};
use super::params::IfAbsent;
use super::pickle::{corrupt, field, open, payload, restoring};
use super::tuning::PyCovarianceTuning;
use crate::models::AnyModel;
use crate::mpc::controller::{
    Controller, ControllerConfig, ControllerState, Limits, OnInvalid, Solver, Status, SOFT_WEIGHT,
};
use crate::mpc::targets::Disturbance;

/// MPC with on-line tuning of the output penalisation `Qy` (DESIGN §2, §5).
///
/// Every step minimises, over the horizon `N`,
///
///     J = Σ_{i=1..N} (ŷ_{k+i} − w_{k+i})ᵀ Qy (ŷ_{k+i} − w_{k+i})
///         + Σ_{i=0..N−1} u_{k+i}ᵀ Qu u_{k+i}
///         (+ Σ_{i=0..N−1} Δu_{k+i}ᵀ Qdu Δu_{k+i}) (+ x_{k+N}ᵀ Qf x_{k+N})
///
/// on the model's `A_k, B_k` (re-linearised at the measured state every step), under the
/// input limits if any, and applies the first input `u_k`. `qu` weights the input `u`
/// itself, not its increment `Δu` (that is `qdu`): a larger `qu` asks for smaller inputs,
/// and with a non-zero reference that needs a steady input it leaves an offset (`qu` small
/// against `qy`: e.g. `1e-2` for unit outputs and inputs, the robot's `1e-8` for outputs
/// in metres and forces in newtons). Both weights are quadratic: the paper's square-root
/// factors are their square roots (its `1e-4` is `qu = 1e-8` here).
///
/// With `tuning=` the output weight is not `qy` but tuned on line from the one-step
/// prediction errors `e_k = C x_k − C (A_{k−1} x_{k−1} + B_{k−1} u_{k−1})`: the filter
/// `C̃_k = λ C̃_{k−1} + (1 − λ) φ e_k e_kᵀ`, started at `C̃_0 = d₀ I`, gives `Qy = C̃⁻¹`
/// (precision law) or `q₀ C̃^{−p}` (power law); `qy` is then only the weight reported before
/// the first step. How to choose the tuning:
///
/// * `φ` scales the errors so that `C̃ ≈ I` in calm operation: `φ = ny / mean(eᵀe)` of
///   errors recorded with a fixed weight and nominal noise (:func:`calibrate_phi`); about
///   `1/σ²` when sensor noise of standard deviation σ dominates the errors.
/// * λ (or the half-time `ℓ½`, `λ = 2^{−1/ℓ½}`) sets how fast `Qy` follows the errors: a
///   short half-time backs off within a few samples of a disturbance and recovers as fast; the
///   paper's `λ = 0.93` is `ℓ½ ≈ 9.55` steps, the recommended set-up uses one step.
/// * `d₀`, the initial dispersion: `Qy` starts at `1/d₀` (precision law; `q₀ d₀^{−p}`
///   for the power law) and rises as the filter forgets the start, by `2^p` (precision law:
///   doubling) every half-time while the errors are small. The paper's `d₀ = 100` starts
///   cautiously; `d₀ = 1` starts at the nominal weight.
/// * Or let :meth:`CovarianceTuning.from_errors` choose all of them (and the level `q₀`).
///
/// Input limits hold on every stage `i = 0..N−1` of the horizon (DESIGN §2.9):
/// `u_min <= u_{k+i} <= u_max` and `|u_{k+i} − u_{k+i−1}| <= du_max`, where `u_{k−1}` is
/// the input applied at the previous step (`step(u_prev=)`, default `last_input`); `qdu`
/// weights the same increments `Δu_{k+i} = u_{k+i} − u_{k+i−1}`. With `limits="exact"` (the
/// default) a step minimises `J` under the limits: a dual active-set QP started at the
/// unconstrained minimiser, on the solver's own factor, warm-started from the last step's active
/// set one stage on (`qp_iterations`, `active_constraints` and `status` report it); when no
/// limit is active the input is the unconstrained one. `limits="clip"` solves unconstrained
/// and clips the first input into `u_prev ± du_max`, then into `[u_min, u_max]`: cheaper, but
/// it plans as if there were no limits. The box always holds: if `u_{k−1}` lies so far beyond it
/// that the rate limit cannot bring it back in one step, the first input is the box's end
/// nearest `u_{k−1}` (the rate limit gives way; `status == "relaxed"`).
///
/// Bounds and a control horizon (DESIGN §2.12): `y_min`, `y_max` (ny) and `x_min`, `x_max` (nx)
/// bound the predicted outputs and states over stages `1..N`; `control_horizon=Nc` holds the
/// input after `Nc` moves. Whenever an input sequence meets the bounds the step returns the
/// exact optimum; otherwise (`status == "soft"`) the criterion plus `soft_weight · Σ σ_r²`, one
/// slack per bound and stage, the input limits still hard (`violation` is the largest).
///
/// Offset-free tracking (DESIGN §2.11): with `disturbance=` the model carries an integrating
/// disturbance `d` (`x⁺ = A x + B u + Bd d`, `y = C x + Cd d`, `d⁺ = d`), estimated by a
/// :class:`KalmanFilter` with the same `disturbance` and passed as `step(d=kf.d)`. Every step
/// then computes steady-state targets `(x_s, u_s)`: the equilibrium whose output meets the
/// reference at the horizon's end (least squares when it cannot, least norm when many do), and
/// `qu` weighs `u − u_s`, `qf` weighs `x_{k+N} − x_s`. With `qdu` positive definite, `qu` may
/// be zero: the Δu-only cost of industrial MPC. MATLAB's default (an integrator on every
/// output) is `disturbance="output"` in the filter and the controller.
///
/// Parameters
/// ----------
/// model : LinearModel, MovingSlide or model object
///     The prediction model. Any object with `nx`, `nu`, `c` (ny, nx) and
///     `linearize(x, ts) -> (A_k, B_k)` (discrete matrices; continuous `(A_c, B_c)`, discretised by
///     zero-order hold, when the object has `continuous = True`) works; `MovingSlide` is re-
///     linearised in Rust, a Python model costs one Python call per step.
/// horizon : int
///     Prediction horizon `N >= 1` [steps].
/// ts : float
///     Sample time [s], positive and finite (passed to `model.linearize`).
/// qy : array_like, shape (ny, ny)
///     Quadratic output weight, symmetric positive semi-definite: the weight of an untuned
///     controller.
/// qu : array_like, shape (nu, nu)
///     Quadratic weight of the input `u` (of `u − u_s` with targets; not of `Δu`), symmetric
///     positive definite, or semi-definite (zero) with a positive definite `qdu`.
/// tuning : CovarianceTuning, optional
///     Tunes `Qy` on line (see above); default none (`Qy = qy` throughout).
/// solver : {"qr", "riccati"}
///     Stacked least squares on square-root weights (robust to `Qy/Qu` ratios far beyond
///     1e12) or the backward Riccati recursion (O(N), refuses stages whose `Qu + BᵀPB` is
///     too ill-conditioned); both give the same `u_k`.
/// qf : array_like, shape (nx, nx), optional
///     Quadratic terminal-state weight, symmetric positive semi-definite (default none).
/// u_min, u_max : float or array_like (nu,), optional
///     Bounds on every input of the horizon (a float: the same for every input; `±inf`:
///     none); `u_min <= u_max`.
/// du_max : float or array_like (nu,), optional
///     Rate limits `|u_{k+i} − u_{k+i−1}| <= du_max` on every stage, `>= 0` (`inf`:
///     none), with `u_{k−1}` the input applied at the previous step.
/// qdu : array_like, shape (nu, nu), optional
///     Quadratic weight of the increment `Δu_{k+i} = u_{k+i} − u_{k+i−1}`, symmetric
///     positive semi-definite (default none).
/// limits : {"exact", "clip"}
///     `"exact"` (default): minimise `J` under the limits over the whole horizon (both
///     solvers); `"clip"`: solve unconstrained and clip the first input into the box, then
///     into `u_prev ± du_max`.
/// on_invalid : {"raise", "hold"}
///     What :meth:`step` does with a non-finite `x` or `w` (or a prediction error that
///     overflows): raise `ValueError`, or return the last input unchanged with
///     `status == "held"`, leaving `C̃` and `Qy` as they were.
/// disturbance : {None, "input", "output"} or (bd, cd)
///     Integrating disturbance model: `"input"` (`Bd = B_k`, `Cd = 0`, `nd = nu`: a load on the
///     inputs), `"output"` (`Bd = 0`, `Cd = I`, `nd = ny`) or constant `bd` (nx, nd) and `cd`
///     (ny, nd); default none.
/// targets : bool, optional
///     Compute steady-state targets `(x_s, u_s)` every step (default: exactly when
///     `disturbance` is given; `False` with a disturbance model is a `ValueError`).
/// y_min, y_max : float or array_like (ny,), optional
///     Bounds on the predicted outputs `ŷ_{k+1..k+N}` (a float: the same for every output;
///     `±inf`: none), `y_min <= y_max` (DESIGN §2.12).
/// x_min, x_max : float or array_like (nx,), optional
///     Bounds on the predicted states `x_{k+1..k+N}`, likewise.
/// control_horizon : int, optional
///     `Nc` in `1..N`: the inputs are held after `Nc` steps (default `N`).
/// soft_weight : float
///     `ρ > 0`: the weight of the squared bound violations when no input sequence meets
///     the output and state bounds (default `SOFT_WEIGHT`, 1e6).
///
/// Raises
/// ------
/// ValueError
///     A weight of the wrong shape, not symmetric or not (semi-)definite, `horizon < 1`,
///     `ts` not positive and finite, an unknown `solver`/`on_invalid`/`limits`,
///     `u_min > u_max`, `du_max < 0`, a NaN limit, a NaN, crossed or wrong-side infinite
///     output or state bound, `control_horizon` outside `1..N`, `soft_weight <= 0`, or a
///     model whose sizes or `c` do not fit (the message names the argument). The
///     core's kinds are :class:`ShapeError` and :class:`NumericalError`.
/// TypeError
///     An argument of the wrong type (e.g. `tuning` that is not a `CovarianceTuning`).
///
/// Attributes
/// ----------
/// status : {"ok", "held", "max_iter", "relaxed", "soft"}
///     Outcome of the last step: solved (`"ok"`), held the previous input on NaN/Inf
///     (`"held"`), the constrained solve stopped unconverged (`"max_iter"`: its first input
///     clipped into the limits, the box last), solved with the rate limit giving way to the box
///     (`"relaxed"`, see above), or with the output and state bounds softened (`"soft"`).
/// limits : {"exact", "clip"}
///     How `u_min`, `u_max` and `du_max` enter a step.
/// qdu, du_max, u_min, u_max : ndarray or None
///     The rate weight (nu, nu) and the limits (nu,), `None` where not given.
/// qp_iterations : int
///     Iterations of the last exactly constrained solve (0 if no limit was active): its cost.
/// active_constraints : list of (int, int, str)
///     `(stage, input, kind)` of the limits active at the last exactly constrained solve,
///     `kind` one of `"upper"`, `"lower"` (the box) or `"rate_up"`, `"rate_down"`.
/// x_target, u_target : ndarray
///     The steady-state targets of the last step, (nx,) and (nu,).
/// y_min, y_max, x_min, x_max : ndarray or None
///     The output (ny,) and state (nx,) bounds, `None` where not given.
/// control_horizon : int
///     `Nc` (`N` when not given).
/// violation : float
///     The largest violation of an output or state bound by the last step's prediction.
///
/// See Also
/// --------
/// CovarianceTuning, closed_loop, mpctune.plots.plot_run
///
/// Notes
/// -----
/// Picklable and copyable (a restored controller continues bit-identically); `save`/`load`
/// write and read checkpoints. Not thread-safe: with a native model the GIL serialises calls
/// from several threads; while a step runs a Python model's `linearize`, a call from another
/// thread raises `RuntimeError`. A rejected call changes nothing.
///
/// Examples
/// --------
/// A double integrator driven to `y = 1` with sensor noise, the weight tuned on line:
///
/// >>> import numpy as np
/// >>> import mpctune as mt
/// >>> model = mt.LinearModel.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0.1)
/// >>> tuning = mt.CovarianceTuning(half_time=5, phi=1e4, initial_dispersion=100)
/// >>> ctrl = mt.Controller(model, 20, 0.1, np.eye(1), 1e-2 * np.eye(1), tuning=tuning)
/// >>> x, rng = np.zeros(2), np.random.default_rng(0)
/// >>> for k in range(100):
/// ...     u = ctrl.step(x + rng.normal(0, 0.01, 2), np.ones(1))
/// ...     x = model.a @ x + model.b @ u
/// >>> round(float(x[0]), 2), ctrl.steps, ctrl.covariance.shape, ctrl.status
/// (1.0, 100, (1, 1), 'ok')
///
/// The same plant asked for the step with `|u| <= 0.5`: the limit binds over most of the
/// horizon, and the returned input is the bound:
///
/// >>> ctrl = mt.Controller(model, 20, 0.1, np.eye(1), 1e-4 * np.eye(1), u_min=-0.5, u_max=0.5)
/// >>> u = ctrl.step(np.zeros(2), np.ones(1))
/// >>> float(u[0]), ctrl.status, ctrl.qp_iterations, len(ctrl.active_constraints)
/// (0.5, 'ok', 20, 19)
/// >>> sorted(ctrl.active_constraints)[:2]
/// [(0, 0, 'upper'), (1, 0, 'upper')]
///
/// A constant load of −0.2 on the input, known to the controller: the output still reaches the
/// reference, and the input target cancels the load:
///
/// >>> ctrl = mt.Controller(model, 20, 0.1, np.eye(1), 1e-2 * np.eye(1), disturbance="input")
/// >>> x, d = np.zeros(2), np.array([-0.2])
/// >>> for k in range(300):
/// ...     x = model.a @ x + model.b @ (ctrl.step(x, np.ones(1), d=d) + d)
/// >>> round(float(x[0]), 9), ctrl.u_target.round(9).tolist()
/// (1.0, [0.2])
#[pyclass(name = "Controller", module = "mpctune")]
pub struct PyController {
    pub(crate) inner: Controller<AnyModel>,
    model: Py<PyAny>,
    tuning: Option<PyCovarianceTuning>,
    x: Vec<f64>,
    w: Vec<f64>,
    up: Vec<f64>,
    e: Vec<f64>,
    a: Mat<f64>,
    b: Mat<f64>,
    d: Vec<f64>,
}

/// A `tuning=` argument: `None` or a `CovarianceTuning` (else a `TypeError`).
fn tuning_of(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<PyCovarianceTuning>> {
    let Some(t) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    Ok(Some(
        t.cast::<PyCovarianceTuning>()
            .map_err(|_| PyTypeError::new_err("tuning: expected mpctune.CovarianceTuning or None"))?
            .get()
            .clone(),
    ))
}

/// An optional matrix argument: `None` (left out or passed as `None`) or [`mat_any`].
fn opt_mat(obj: Option<&Bound<'_, PyAny>>, name: &str) -> PyResult<Option<Mat<f64>>> {
    obj.filter(|o| !o.is_none())
        .map(|q| mat_any(q, name))
        .transpose()
}

/// An optional vector of the configuration as a fresh array, or `None`.
fn vec_to_py<'py>(py: Python<'py>, v: &Option<Vec<f64>>) -> Option<Bound<'py, PyArray1<f64>>> {
    v.as_ref().map(|v| PyArray1::from_slice(py, v))
}

/// The `soft_weight=` argument: a real number (a bool or a non-number is a `TypeError`).
fn soft_weight_arg(obj: &Bound<'_, PyAny>) -> PyResult<f64> {
    real_arg(obj, "soft_weight")
}

// pyo3's signature needs a literal: the table writes the default as `1e6`.
const _: () = assert!(SOFT_WEIGHT == 1e6);

/// A `disturbance=` argument: `None`, `"input"`, `"output"` or a pair `(bd, cd)` of arrays.
pub(crate) fn disturbance_of(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Disturbance>> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(None);
    };
    if let Ok(name) = obj.extract::<String>() {
        return Disturbance::parse(&name).map(Some).map_err(to_py);
    }
    let pair = obj
        .cast::<pyo3::types::PyTuple>()
        .ok()
        .filter(|t| t.len() == 2)
        .ok_or_else(|| {
            PyTypeError::new_err(
                "disturbance: expected None, \"input\", \"output\" or a pair (bd, cd) of arrays",
            )
        })?;
    Ok(Some(Disturbance::Matrices {
        bd: mat_any(&pair.get_item(0)?, "bd")?,
        cd: mat_any(&pair.get_item(1)?, "cd")?,
    }))
}

/// The `disturbance` attribute: what [`disturbance_of`] read, the pair as fresh arrays.
pub(crate) fn disturbance_to_py<'py>(
    py: Python<'py>,
    d: Option<&Disturbance>,
) -> PyResult<Bound<'py, PyAny>> {
    Ok(match d {
        None => py.None().into_bound(py),
        Some(Disturbance::Matrices { bd, cd }) => {
            (mat_to_py(py, bd.as_ref()), mat_to_py(py, cd.as_ref()))
                .into_pyobject(py)?
                .into_any()
        }
        Some(other) => pyo3::types::PyString::new(py, other.name()).into_any(),
    })
}

// The one table of the constructor's parameters (issue 26): signature, defaults, conversion into
// the core's `ControllerConfig` (which validates), getters, pickled configuration and the stub's
// `__new__` and attribute types (`tests/test_binding_table.py`). A new parameter is one row here
// (its `ControllerConfig` field has the row's name) and its stub lines, which
// `python tests/test_binding_table.py` writes. `old:` is what a payload written before the
// parameter existed (or holding `None` for it) means.
params_class! {
    PyController, ControllerConfig;
    env (this, c, py);
    positional {
        horizon: &Bound<'_, PyAny> {
            stub: "int",
            cfg: horizon,
            put: c.horizon,
            /// Horizon `N`.
            attr: "int"
        }
        ts: &Bound<'_, PyAny> {
            stub: "float",
            cfg: ts,
            put: c.ts,
            /// Sample time `Ts` [s].
            attr: "float"
        }
        qy: &Bound<'_, PyAny> {
            stub: "ArrayLike",
            cfg: mat_any(qy, "qy")?,
            put: mat_to_py(py, c.qy.as_ref())
        }
        qu: &Bound<'_, PyAny> {
            stub: "ArrayLike",
            cfg: mat_any(qu, "qu")?,
            put: mat_to_py(py, c.qu.as_ref())
        }
    }
    keyword {
        tuning: Option<&Bound<'_, PyAny>> = None {
            stub: "CovarianceTuning | None",
            cfg: tuning.as_ref().map(|t| t.inner),
            put: this.tuning.clone(),
            old: IfAbsent::Required,
            /// The tuning parameters, or `None`.
            attr: "CovarianceTuning | None"
        }
        solver: &str = "qr" {
            stub: "Literal[\"qr\", \"riccati\"] | str",
            cfg: Solver::parse(solver).map_err(to_py)?,
            put: c.solver.name(),
            old: IfAbsent::Required,
            /// `"qr"` or `"riccati"`.
            attr: "Literal[\"qr\", \"riccati\"]"
        }
        qf: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: opt_mat(qf, "qf")?,
            put: c.qf.as_ref().map(|q| mat_to_py(py, q.as_ref())),
            old: IfAbsent::Required
        }
        u_min: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: limit_of(u_min, "u_min", nu)?,
            put: vec_to_py(py, &c.u_min),
            old: IfAbsent::Required,
            /// Lower input limits `u_min` (nu,), or `None`.
            attr: "_Array | None"
        }
        u_max: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: limit_of(u_max, "u_max", nu)?,
            put: vec_to_py(py, &c.u_max),
            old: IfAbsent::Required,
            /// Upper input limits `u_max` (nu,), or `None`.
            attr: "_Array | None"
        }
        on_invalid: &str = "raise" {
            stub: "Literal[\"raise\", \"hold\"] | str",
            cfg: OnInvalid::parse(on_invalid).map_err(to_py)?,
            put: c.on_invalid.name(),
            old: IfAbsent::Required,
            /// `"raise"` or `"hold"`.
            attr: "Literal[\"raise\", \"hold\"]"
        }
        // Added with the constraints (0.2): older payloads meant no rate terms and clipping.
        qdu: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: opt_mat(qdu, "qdu")?,
            put: c.qdu.as_ref().map(|q| mat_to_py(py, q.as_ref())),
            old: IfAbsent::NoneValue,
            /// Rate weight `Qdu` (nu, nu), or `None`.
            attr: "_Array | None"
        }
        du_max: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: limit_of(du_max, "du_max", nu)?,
            put: vec_to_py(py, &c.du_max),
            old: IfAbsent::NoneValue,
            /// Rate limits `du_max` (nu,), or `None`.
            attr: "_Array | None"
        }
        limits: &str = "exact" {
            stub: "Literal[\"exact\", \"clip\"] | str",
            cfg: Limits::parse(limits).map_err(to_py)?,
            put: c.limits.name(),
            old: IfAbsent::Str("clip"),
            /// `"exact"` or `"clip"`: how `u_min`, `u_max` and `du_max` enter a step.
            attr: "Literal[\"exact\", \"clip\"]"
        }
        // Added with offset-free tracking (0.3): older payloads meant neither.
        disturbance: Option<&Bound<'_, PyAny>> = None {
            stub: "Literal[\"input\", \"output\"] | str | tuple[ArrayLike, ArrayLike] | None",
            cfg: disturbance_of(disturbance)?,
            put: disturbance_to_py(py, c.disturbance.as_ref())?,
            old: IfAbsent::NoneValue,
            /// The disturbance model: `None`, `"input"`, `"output"` or the pair `(bd, cd)`.
            attr: "str | tuple[_Array, _Array] | None"
        }
        targets: Option<bool> = None {
            stub: "bool | None",
            cfg: targets,
            put: c.targets,
            old: IfAbsent::NoneValue,
            /// Whether each step computes steady-state targets `(x_s, u_s)`.
            attr: "bool",
            get: this.inner.targets()
        }
        // Added with the output and state bounds (0.4, DESIGN §2.12): older payloads meant none.
        y_min: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: limit_of(y_min, "y_min", ny)?,
            put: vec_to_py(py, &c.y_min),
            old: IfAbsent::NoneValue,
            /// Lower output bounds `y_min` (ny,) on the prediction, or `None`.
            attr: "_Array | None"
        }
        y_max: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: limit_of(y_max, "y_max", ny)?,
            put: vec_to_py(py, &c.y_max),
            old: IfAbsent::NoneValue,
            /// Upper output bounds `y_max` (ny,) on the prediction, or `None`.
            attr: "_Array | None"
        }
        x_min: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: limit_of(x_min, "x_min", nx)?,
            put: vec_to_py(py, &c.x_min),
            old: IfAbsent::NoneValue,
            /// Lower state bounds `x_min` (nx,) on the prediction, or `None`.
            attr: "_Array | None"
        }
        x_max: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: limit_of(x_max, "x_max", nx)?,
            put: vec_to_py(py, &c.x_max),
            old: IfAbsent::NoneValue,
            /// Upper state bounds `x_max` (nx,) on the prediction, or `None`.
            attr: "_Array | None"
        }
        control_horizon: Option<&Bound<'_, PyAny>> = None {
            stub: "int | None",
            cfg: match control_horizon.filter(|o| !o.is_none()) {
                Some(n) => Some(int_arg(n, "control_horizon", 0, usize::MAX as u64)? as usize),
                None => None,
            },
            put: c.control_horizon,
            old: IfAbsent::NoneValue,
            /// Control horizon `Nc`: the inputs are held after `Nc` steps (`N` when not given).
            attr: "int",
            get: this.inner.control_horizon()
        }
        soft_weight: f64 = 1e6, from soft_weight_arg {
            stub: "float",
            cfg: soft_weight,
            put: c.soft_weight,
            old: IfAbsent::Float(SOFT_WEIGHT),
            /// Weight `ρ` of the squared bound violations (one slack each) in the soft QP.
            attr: "float"
        }
    }
    new (model) {
        let ts = real_arg(ts, "ts")?;
        let m = any_model_of(model)?;
        use crate::mpc::model::Model;
        let (nx, nu, ny) = (m.nx(), m.nu(), m.ny());
        let horizon = int_arg(horizon, "horizon", 1, usize::MAX as u64)? as usize;
        let tuning = tuning_of(tuning)?;
    } => |cfg| {
        let inner = Controller::new(m, cfg).map_err(to_py)?;
        let nd = inner.nd();
        Ok(Self {
            inner,
            model: model.clone().unbind(),
            tuning,
            x: vec![0.0; nx],
            w: vec![0.0; horizon * ny],
            up: vec![0.0; nu],
            e: vec![0.0; ny],
            a: Mat::zeros(nx, nx),
            b: Mat::zeros(nx, nu),
            d: vec![0.0; nd],
        })
    };
    methods {
    /// One control step: the input `u_k` for the measured state `x` and the reference `w`.
    ///
    /// Parameters
    /// ----------
    /// x : array_like, shape (nx,)
    ///     Measured (or estimated) state `x_k`.
    /// w : array_like, shape (N, ny) or (ny,)
    ///     Output reference `w_{k+1..k+N}` over the horizon, or one row held over it.
    /// a, b : array_like, optional
    ///     The model of this step, `A_k` (nx, nx) and `B_k` (nx, nu), instead of
    ///     `model.linearize(x, ts)` (a linear time-varying model supplied by the caller); both
    ///     or neither.
    /// u_prev : array_like, shape (nu,), optional
    ///     The input actually applied at the previous step, if it differs from the one returned
    ///     (saturated, overridden): the prediction error, the rate limit `du_max` and the rate
    ///     weight `qdu` then use it (default `last_input`).
    /// prediction_error : array_like, shape (ny,), optional
    ///     The prediction error `e_k` to tune with instead of the one formed from `x`, e.g. the
    ///     innovation of a Kalman filter (`kf.innovation`); a given error enters the covariance
    ///     filter at every step, the first included. NaN/Inf counts as an invalid measurement.
    /// d : array_like, shape (nd,), optional
    ///     The disturbance estimate held over the horizon (a Kalman filter's `kf.d`), for a
    ///     controller with a disturbance model only; default zeros.
    ///
    /// Returns
    /// -------
    /// ndarray, shape (nu,)
    ///     `u_k`: with `limits="exact"` the first input of the constrained optimum, with
    ///     `"clip"` the unconstrained one clipped into `[u_min, u_max]`, then into
    ///     `u_prev ± du_max`.
    ///
    /// Raises
    /// ------
    /// ValueError
    ///     A wrong shape or non-finite value (with `on_invalid="raise"`), naming the argument;
    ///     :class:`NumericalError` from the solve. The controller is then exactly as before.
    ///
    /// Examples
    /// --------
    /// >>> import numpy as np
    /// >>> import mpctune as mt
    /// >>> model = mt.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
    /// >>> ctrl = mt.Controller(model, 10, 0.1, np.eye(1), 1e-2 * np.eye(1))
    /// >>> u = ctrl.step(np.zeros(2), np.ones(1))
    /// >>> u.shape, bool(u[0] > 0), ctrl.prediction.shape
    /// ((1,), True, (10, 1))
    #[pyo3(signature = (x, w, *, a=None, b=None, u_prev=None, prediction_error=None, d=None))]
    #[allow(clippy::too_many_arguments)]
    fn step<'py>(
        slf: &Bound<'py, Self>,
        x: &Bound<'py, PyAny>,
        w: &Bound<'py, PyAny>,
        a: Option<&Bound<'py, PyAny>>,
        b: Option<&Bound<'py, PyAny>>,
        u_prev: Option<&Bound<'py, PyAny>>,
        prediction_error: Option<&Bound<'py, PyAny>>,
        d: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let py = slf.py();
        let mut guard = slf.try_borrow_mut().map_err(|_| busy("step"))?;
        let this = &mut *guard;
        let (n, ny) = (this.inner.horizon(), this.inner.ny());
        read_vec(x, "x", &mut this.x)?;
        let wlen_of = |shape: &[usize]| match shape {
            [m] if *m == ny => Ok(ny),
            [r, c] if *r == n && *c == ny => Ok(n * ny),
            s => Err(ShapeError::new_err(format!(
                "w: expected ({n}, {ny}) or ({ny},) but found {}",
                fmt_shape(s)
            ))),
        };
        // A C-contiguous float64 `w` is read in place (row-major = step-major), any other
        // array-like through `as_f64`.
        let fast = with_c_f64(w, |shape, data| {
            let len = wlen_of(shape)?;
            this.w[..len].copy_from_slice(data);
            Ok::<usize, PyErr>(len)
        });
        let wlen = match fast {
            Some(r) => r?,
            None => {
                let warr = as_f64(w, "w")?;
                let wv = warr.as_array();
                let len = wlen_of(wv.shape())?;
                for (o, v) in this.w.iter_mut().zip(wv.iter()) {
                    *o = *v;
                }
                len
            }
        };
        let a = a.filter(|o| !o.is_none());
        let b = b.filter(|o| !o.is_none());
        let have_ab = match (a, b) {
            (Some(a), Some(b)) => {
                read_mat(a, "a", this.a.as_mut())?;
                read_mat(b, "b", this.b.as_mut())?;
                true
            }
            (None, None) => false,
            _ => return Err(MpctuneError::new_err("a: give both a= and b=, or neither")),
        };
        let up = match u_prev.filter(|o| !o.is_none()) {
            Some(u) => {
                read_vec(u, "u_prev", &mut this.up)?;
                Some(this.up.as_slice())
            }
            None => None,
        };
        let e = match prediction_error.filter(|o| !o.is_none()) {
            Some(e) => {
                read_vec(e, "prediction_error", &mut this.e)?;
                Some(this.e.as_slice())
            }
            None => None,
        };
        let dv = match d.filter(|o| !o.is_none()) {
            Some(_) if this.d.is_empty() => {
                return Err(MpctuneError::new_err(
                    "d: the controller has no disturbance model (disturbance=None)",
                ))
            }
            Some(dv) => {
                read_vec(dv, "d", &mut this.d)?;
                Some(this.d.as_slice())
            }
            None => None,
        };
        let ab = if have_ab {
            Some((this.a.as_ref(), this.b.as_ref()))
        } else {
            None
        };
        let u = this
            .inner
            .step_with_error(&this.x, &this.w[..wlen], ab, up, e, dv)
            .map_err(to_py)?;
        Ok(PyArray1::from_slice(py, u))
    }

    /// Back to the state right after construction.
    fn reset(slf: &Bound<'_, Self>) -> PyResult<()> {
        slf.try_borrow_mut()
            .map_err(|_| busy("reset"))?
            .inner
            .reset();
        Ok(())
    }

    /// Quadratic `Qy` used by the last solve (the untuned `qy` before the first step).
    #[getter]
    fn qy<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_to_py(py, self.inner.qy())
    }
    /// Filtered output covariance `C̃` (ny, ny), or `None` when untuned.
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.inner.covariance().map(|c| mat_to_py(py, c))
    }
    /// Last prediction `ŷ_{k+1..k+N}` (N, ny).
    #[getter]
    fn prediction<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        flat_to_py(
            py,
            self.inner.prediction(),
            self.inner.horizon(),
            self.inner.ny(),
        )
    }
    /// Last prediction error `e_k` (ny,); zeros before the second step.
    #[getter]
    fn prediction_error<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.prediction_error())
    }
    /// The input returned by the last step (nu,); zeros before the first.
    #[getter]
    fn last_input<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.last_input())
    }
    /// Outcome of the last step.
    ///
    /// `"ok"` solved (with its limits, exactly); `"held"` met NaN/Inf and held the previous
    /// input; `"max_iter"` the constrained solve stopped before its optimality conditions held
    /// (its iteration cap `5·N·nu + 50` per phase) and the first input of its last iterate was
    /// clipped into the rate interval and then the box; `"relaxed"` the previous input lies
    /// beyond `[u_min, u_max]` by more than the rate limit recovers in one step, so the first
    /// input is the box's end nearest it and that problem was solved exactly; `"soft"` no input
    /// sequence met the output and state bounds, so the solve minimised the criterion plus
    /// `soft_weight` times the sum of the squared violations, one slack per bound and stage
    /// (`violation` is the largest), the input limits kept.
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status().name()
    }
    /// The model object.
    #[getter]
    fn model(&self, py: Python<'_>) -> Py<PyAny> {
        self.model.clone_ref(py)
    }
    /// Number of states.
    #[getter]
    fn nx(&self) -> usize {
        self.inner.nx()
    }
    /// Number of inputs.
    #[getter]
    fn nu(&self) -> usize {
        self.inner.nu()
    }
    /// Number of outputs.
    #[getter]
    fn ny(&self) -> usize {
        self.inner.ny()
    }





    /// Iterations of the last exactly constrained solve (0 if no limit was active).
    #[getter]
    fn qp_iterations(&self) -> usize {
        self.inner.qp_iterations()
    }

    /// Limits active at the last exactly constrained solve: a list of
    /// `(stage, input, kind)`, kind `"upper"`, `"lower"` (the box; at stage 0 the box met with
    /// the rate interval `u_prev ± du_max`) or `"rate_up"`, `"rate_down"` (stages >= 1).
    #[getter]
    fn active_constraints(&self) -> Vec<(usize, usize, &'static str)> {
        self.inner.active_constraints().collect()
    }

    /// Number of disturbances `nd` (0 without a disturbance model).
    #[getter]
    fn nd(&self) -> usize {
        self.inner.nd()
    }
    /// The state target `x_s` of the last step (nx,); zeros before the first step and
    /// without targets.
    #[getter]
    fn x_target<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.x_target())
    }
    /// The input target `u_s` of the last step (nu,); zeros before the first step and
    /// without targets.
    #[getter]
    fn u_target<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.u_target())
    }
    /// The largest violation of an output or state bound by the last step's prediction
    /// (0 without bounds; DESIGN §2.12).
    #[getter]
    fn violation(&self) -> f64 {
        self.inner.violation()
    }

    /// Steps since construction or `reset()`.
    #[getter]
    fn steps(&self) -> u64 {
        self.inner.steps()
    }

    /// Pickle support: `(Controller._from_state, (payload,))`, the payload a versioned dict of
    /// the constructor arguments (the model object itself included) and the evolving state.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let this = slf.try_borrow().map_err(|_| busy("__reduce__"))?;
        let ctor = slf.get_type().getattr("_from_state")?;
        Ok((ctor, (this.payload(py)?,)))
    }

    /// A controller from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`.
    #[classmethod]
    fn _from_state<'py>(
        cls: &Bound<'py, PyType>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let py = cls.py();
        let d = open(state, FORMAT)?;
        restoring(py, FORMAT, || {
            let model = field(&d, FORMAT, "model")?;
            let cfg = field(&d, FORMAT, "config")?;
            let cfg = cfg
                .cast::<PyDict>()
                .map_err(|_| corrupt(FORMAT, "\"config\" is not a dict"))?;
            // The constructor's arguments by name, from the one table of them.
            let kwargs = PyDict::new(py);
            for (name, absent) in PARAMS {
                kwargs.set_item(name, absent.argument(py, FORMAT, name, cfg.get_item(name)?)?)?;
            }
            let obj = cls.call((model,), Some(&kwargs))?;
            let mut ctrl = obj
                .cast::<PyController>()
                .map_err(|_| corrupt(FORMAT, "the class is not a Controller"))?
                .try_borrow_mut()
                .map_err(|_| busy("_from_state"))?;
            let st = field(&d, FORMAT, "state")?;
            let st = st
                .cast::<PyDict>()
                .map_err(|_| corrupt(FORMAT, "\"state\" is not a dict"))?;
            let s = |k: &str| field(st, FORMAT, k);
            let status = s("status")?.extract::<String>()?;
            let status = Status::parse(&status).ok_or_else(|| {
                corrupt(
                    FORMAT,
                    format!("status {status:?} is not a controller status"),
                )
            })?;
            let active: Vec<i64> = match st.get_item("active")? {
                Some(v) => v.extract()?,
                None => Vec::new(),
            };
            // Payloads written before the count was part of the state carry none: 0.
            let qp_iterations = match st.get_item("qp_iterations")? {
                Some(v) => int_arg(&v, "qp_iterations", 0, u32::MAX as u64)? as usize,
                None => 0,
            };
            // Payloads written before the disturbance model (0.3) carry none of these: zeros.
            let zeros_if_absent = |k: &str, n: usize| -> PyResult<Vec<f64>> {
                match st.get_item(k)? {
                    Some(v) => flat_of(&v, k),
                    None => Ok(vec![0.0; n]),
                }
            };
            let (nx, nu, nd) = (ctrl.inner.nx(), ctrl.inner.nu(), ctrl.inner.nd());
            let d_prev = zeros_if_absent("d_prev", nd)?;
            let x_target = zeros_if_absent("x_target", nx)?;
            let u_target = zeros_if_absent("u_target", nu)?;
            let has_prev = s("has_prev")?;
            if !has_prev.is_instance_of::<pyo3::types::PyBool>() {
                return Err(corrupt(FORMAT, "has_prev is not a bool"));
            }
            let state = ControllerState {
                has_prev: has_prev.extract()?,
                x_prev: flat_of(&s("x_prev")?, "x_prev")?,
                u_last: flat_of(&s("u_last")?, "u_last")?,
                a_prev: mat_any(&s("a_prev")?, "a_prev")?,
                b_prev: mat_any(&s("b_prev")?, "b_prev")?,
                cov: mat_any(&s("covariance")?, "covariance")?,
                qy: mat_any(&s("qy")?, "qy")?,
                prediction: flat_of(&s("prediction")?, "prediction")?,
                prediction_error: flat_of(&s("prediction_error")?, "prediction_error")?,
                status,
                steps: int_arg(&s("steps")?, "steps", 0, u64::MAX)?,
                active,
                qp_iterations,
                d_prev,
                x_target,
                u_target,
                // Payloads written before the bounds (0.4) had none: no violation.
                violation: match st.get_item("violation")? {
                    Some(v) => v.extract()?,
                    None => 0.0,
                },
            };
            ctrl.inner.set_state(state).map_err(to_py)?;
            drop(ctrl);
            Ok(obj)
        })
    }

    /// Write a checkpoint of this controller to `path`, atomically.
    ///
    /// The file is a header line and the pickle of the controller (configuration, model and
    /// tuning state); it is written to a temporary file in the same directory and renamed over
    /// `path`, so a crash never leaves a partial checkpoint.
    ///
    /// Parameters
    /// ----------
    /// path : str or os.PathLike
    fn save(slf: &Bound<'_, Self>, path: &Bound<'_, PyAny>) -> PyResult<()> {
        slf.py()
            .import("mpctune._checkpoint")?
            .call_method1("save", (slf, path))?;
        Ok(())
    }

    /// Read a checkpoint written by `save`; the controller continues bit-identically.
    ///
    /// A checkpoint is a pickle: load only files you trust.
    ///
    /// Parameters
    /// ----------
    /// path : str or os.PathLike
    ///
    /// Returns
    /// -------
    /// Controller
    ///
    /// Raises
    /// ------
    /// ValueError
    ///     If the file is not a checkpoint of this class, or is corrupt.
    #[classmethod]
    fn load<'py>(
        cls: &Bound<'py, PyType>,
        path: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        cls.py()
            .import("mpctune._checkpoint")?
            .call_method1("load", (cls, path))
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        Ok(format!(
            "Controller(nx={}, nu={}, ny={}, {})",
            self.inner.nx(),
            self.inner.nu(),
            self.inner.ny(),
            self.params_repr(py)?
        ))
    }
    }
}

/// The `format` of a pickled controller.
const FORMAT: &str = "mpctune.Controller";

/// The error of a call made while another thread is inside a call on the same controller.
fn busy(what: &str) -> PyErr {
    PyRuntimeError::new_err(format!(
        "Controller.{what}: the controller is in use by another thread (a call into a Python \
         model released the GIL); a Controller is not thread-safe: give each thread its own \
         (copy.deepcopy) or guard it with a lock"
    ))
}

impl PyController {
    /// The `__reduce__` payload: format, version, model, configuration and state.
    fn payload<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = payload(py, FORMAT)?;
        let cfg = self.config_payload(py)?;
        let s = self.inner.state();
        let st = PyDict::new(py);
        st.set_item("has_prev", s.has_prev)?;
        st.set_item("x_prev", PyArray1::from_slice(py, &s.x_prev))?;
        st.set_item("u_last", PyArray1::from_slice(py, &s.u_last))?;
        st.set_item("a_prev", mat_to_py(py, s.a_prev.as_ref()))?;
        st.set_item("b_prev", mat_to_py(py, s.b_prev.as_ref()))?;
        st.set_item("covariance", mat_to_py(py, s.cov.as_ref()))?;
        st.set_item("qy", mat_to_py(py, s.qy.as_ref()))?;
        st.set_item("prediction", PyArray1::from_slice(py, &s.prediction))?;
        st.set_item(
            "prediction_error",
            PyArray1::from_slice(py, &s.prediction_error),
        )?;
        st.set_item("status", s.status.name())?;
        st.set_item("steps", s.steps)?;
        st.set_item("active", s.active.clone())?;
        st.set_item("qp_iterations", s.qp_iterations)?;
        st.set_item("d_prev", PyArray1::from_slice(py, &s.d_prev))?;
        st.set_item("x_target", PyArray1::from_slice(py, &s.x_target))?;
        st.set_item("u_target", PyArray1::from_slice(py, &s.u_target))?;
        st.set_item("violation", s.violation)?;
        d.set_item("model", self.model.clone_ref(py))?;
        d.set_item("config", cfg)?;
        d.set_item("state", st)?;
        Ok(d)
    }
}
