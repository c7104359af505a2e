//! `mpctune.KalmanFilter`: a thin skin over [`crate::mpc::estimate::KalmanFilter`]. Input arrays are
//! read into buffers the object owns, so an update allocates only the returned array.

use faer::Mat;
use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyType};
use pyo3::IntoPyObjectExt;

use super::controller::{disturbance_of, disturbance_to_py};
use super::convert::{
    as_f64, flat_of, fmt_shape, int_arg, mat_any, mat_to_py, read_mat, read_vec, to_py,
    MpctuneError, ShapeError,
};
use super::model::{any_model_of, real_arg};
use super::params::IfAbsent;
use super::pickle::{corrupt, field, open, payload, restoring};
use crate::models::AnyModel;
use crate::mpc::estimate::{KalmanConfig, KalmanFilter, KalmanState};

/// Kalman filter on the controller's model: the estimate `x̂_k` from outputs `y = C x + v`.
///
/// The model is `x_{k+1} = A_k x_k + B_k u_k + w_k`, `y_k = C x_k + v_k` with
/// `w ~ N(0, q)`, `v ~ N(0, r)`, `C` the model's output matrix and `(A_k, B_k)` the model's
/// discretisation at the previous estimate `x̂_{k−1}` (the same `(A_k, B_k)` a `Controller` on
/// this model uses; fixed for a `LinearModel`). Each `update(y, u_prev)` predicts
/// `x̂⁻ = A x̂_{k−1} + B u_prev`, `P⁻ = A P Aᵀ + q`, then corrects with the innovation
/// `e_k = y − C x̂⁻` (the paper's prediction error `e_k = y_k − f(u_{k−1}, x_{k−1})`):
/// `K = P⁻Cᵀ(C P⁻ Cᵀ + r)⁻¹`, `x̂_k = x̂⁻ + K e_k`, and the Joseph form
/// `P = (I − K C) P⁻ (I − K C)ᵀ + K r Kᵀ`, so that `P` stays symmetric PSD. The **first**
/// update after construction or `reset()` corrects the prior `x0`, `p0` only (no prediction:
/// `u_prev` is checked but not used).
///
/// Output feedback: ``x_hat = kf.update(y, u_prev); u = ctrl.step(x_hat, w)``.
///
/// With a disturbance model (`disturbance=`, DESIGN §2.11) the filter runs on `ξ = (x, d)`,
/// `d` (nd) integrating (`d⁺ = d`): `A_ξ = [A_k Bd; 0 I]`, `B_ξ = [B_k; 0]`, `C_ξ = [C Cd]`,
/// process covariance `diag(q, qd)`, prior `(x0, d0)` and `p0` of size `(nx+nd, nx+nd)`; every
/// formula above holds with `ξ` for `x`. `x` stays `x̂`, `d` is `d̂`, `p` and `gain` are the
/// augmented ones. Without one, the filter is the plain one, bit for bit.
///
/// Parameters
/// ----------
/// model : LinearModel, MovingSlide or model protocol object
///     As for `Controller`: a Python object with `nx`, `nu`, `c` and `linearize(x, ts)` is
///     called at every update (from the second on) with `x̂_{k−1}`.
/// ts : float
///     Sample time [s], positive and finite.
/// q : array_like, shape (nx, nx)
///     Process covariance, symmetric positive semi-definite.
/// r : array_like, shape (ny, ny)
///     Measurement covariance, symmetric positive definite.
/// x0 : array_like, shape (nx,), optional
///     Prior mean (default zeros).
/// p0 : array_like, shape (nx+nd, nx+nd), optional
///     Prior covariance of `(x, d)`, symmetric PSD (default the identity); not with
///     `steady=True`.
/// steady : bool, optional
///     Use the fixed gain `K∞ = X Cᵀ(C X Cᵀ + r)⁻¹` of the stabilising DARE solution `X`
///     (a-priori covariance; structured doubling to a relative step of 1e-13, residual checked);
///     `p` is then the constant a-posteriori covariance. `LinearModel` only (with a
///     disturbance model: the DARE of the augmented pair `(A_ξ, C_ξ)`).
/// disturbance : None, "input", "output" or tuple (bd, cd), optional
///     The disturbance model: `"input"` is `Bd = B_k` (re-read at every update, the same
///     `B_k` as the prediction's, or the `b` given to `update`), `Cd = 0`, `nd = nu` (a load
///     on the inputs); `"output"` is `Bd = 0`, `Cd = I`, `nd = ny` (a step on the outputs);
///     `(bd, cd)` are constant arrays of shapes `(nx, nd)` and `(ny, nd)`, `nd >= 1`. Refused
///     unless the outputs see it: `rank [A − I, Bd; C, Cd] = nx + nd` on the model's
///     discretisation at `x0` (singular values `<= 1e-10 σ_max` count as zero), so `nd <= ny`.
/// qd : array_like, shape (nd, nd), optional
///     Process covariance of `d`, symmetric PSD; required with a disturbance model, refused
///     without.
/// d0 : array_like, shape (nd,), optional
///     Prior mean of `d` (default zeros); only with a disturbance model.
///
/// Attributes
/// ----------
/// x : ndarray, shape (nx,)
///     Estimate `x̂_k` (`x0` before the first update).
/// d : ndarray, shape (nd,)
///     Disturbance estimate `d̂_k` (`d0` before the first update; empty without a
///     disturbance model).
/// p : ndarray, shape (nx+nd, nx+nd)
///     Covariance of `(x̂_k, d̂_k)`.
/// innovation : ndarray, shape (ny,)
///     `e_k = y_k − C x̂⁻_k − Cd d̂⁻_k` of the last update (zeros before the first).
/// gain : ndarray, shape (nx+nd, ny)
///     `K_k` of the last update (zeros before the first; `K∞` when steady).
/// steps : int
///     Updates since construction or `reset()`.
///
/// Raises
/// ------
/// ValueError
///     Naming the argument: a wrong shape (`ShapeError`), NaN/Inf, `q`/`qd`/`p0` not symmetric
///     PSD, `r` not symmetric PD, `ts` not positive; `steady=True` with a state-dependent model
///     or a DARE without stabilising solution (`(A, C)` not detectable); an unknown
///     `disturbance` string, `nd = 0`, `nd > ny` or a disturbance the outputs cannot see
///     (naming `disturbance`, or `bd`/`cd` for a pair of arrays of a wrong shape); `qd`
///     missing with a disturbance model, `qd` or `d0` given without one.
/// TypeError
///     A model without the protocol, a non-numeric argument, or a `disturbance` of no kind
///     above (as `Controller`'s).
///
/// Notes
/// -----
/// A rejected call changes nothing. Picklable and copyable (a restored filter continues
/// bit-identically). Not thread-safe, like `Controller`.
///
/// Examples
/// --------
/// A double integrator measured by its position:
///
/// >>> import numpy as np
/// >>> import mpctune as mt
/// >>> m = mt.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
/// >>> kf = mt.KalmanFilter(m, 0.1, 1e-4 * np.eye(2), [[1e-2]])
/// >>> kf.update([0.5], [0.0]).round(4).tolist()  # corrects the prior x0 = 0, p0 = I
/// [0.495, 0.0]
/// >>> x_hat = kf.update([0.52], [0.0])  # predicts with u_prev, then corrects
/// >>> kf.steps, kf.innovation.round(4).tolist()
/// (2, [0.025])
/// >>> mt.KalmanFilter(m, 0.1, 1e-4 * np.eye(2), [[1e-2]], steady=True).gain.round(4).tolist()
/// [[0.159], [0.0917]]
///
/// An input load estimated as the disturbance `d` (a constant force on the double integrator):
///
/// >>> kf = mt.KalmanFilter(m, 0.1, 1e-8 * np.eye(2), [[1e-6]], disturbance="input", qd=[[1e-4]])
/// >>> x = np.zeros(2)
/// >>> for k in range(300):
/// ...     _ = kf.update(x[:1], [0.0])
/// ...     x = np.array([[1, 0.1], [0, 1]]) @ x + np.array([0.005, 0.1]) * 0.2  # load 0.2
/// >>> kf.nd, kf.d.round(6).tolist(), kf.p.shape
/// (1, [0.2], (3, 3))
#[pyclass(name = "KalmanFilter", module = "mpctune")]
pub struct PyKalmanFilter {
    pub(crate) inner: KalmanFilter<AnyModel>,
    model: Py<PyAny>,
    y: Vec<f64>,
    u: Vec<f64>,
    a: Mat<f64>,
    b: Mat<f64>,
}

/// `None` or absent as `None`.
fn given<'a, 'py>(o: Option<&'a Bound<'py, PyAny>>) -> Option<&'a Bound<'py, PyAny>> {
    o.filter(|v| !v.is_none())
}

// The one table of the constructor's parameters (issue 26; see `params_class!` and the
// Controller's): signature, defaults, conversion into the core's `KalmanConfig` (which
// validates), getters and the pickled parameters (beside `"model"` and `"state"` in the payload).
params_class! {
    PyKalmanFilter, KalmanConfig;
    env (this, c, py);
    positional {
        ts: &Bound<'_, PyAny> {
            stub: "float",
            cfg: ts,
            put: c.ts,
            /// Sample time `Ts` [s].
            attr: "float"
        }
        q: &Bound<'_, PyAny> {
            stub: "ArrayLike",
            cfg: mat_any(q, "q")?,
            put: mat_to_py(py, c.q.as_ref()),
            /// Process covariance `q` (nx, nx).
            attr: "_Array"
        }
        r: &Bound<'_, PyAny> {
            stub: "ArrayLike",
            cfg: mat_any(r, "r")?,
            put: mat_to_py(py, c.r.as_ref()),
            /// Measurement covariance `r` (ny, ny).
            attr: "_Array"
        }
    }
    keyword {
        x0: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: given(x0).map(|v| vec_any(v, "x0", nx)).transpose()?,
            put: c.x0.as_ref().map(|v| PyArray1::from_slice(py, v)),
            old: IfAbsent::Required
        }
        p0: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: given(p0).map(|p| mat_any(p, "p0")).transpose()?,
            put: c.p0.as_ref().map(|p| mat_to_py(py, p.as_ref())),
            old: IfAbsent::Required
        }
        steady: bool = false {
            stub: "bool",
            cfg: steady,
            put: c.steady,
            old: IfAbsent::Required,
            /// Whether the gain is the fixed DARE gain `K∞`.
            attr: "bool"
        }
        // Added with the disturbance models: older payloads meant none.
        disturbance: Option<&Bound<'_, PyAny>> = None {
            stub: "Literal[\"input\", \"output\"] | tuple[ArrayLike, ArrayLike] | None",
            cfg: disturbance_of(disturbance)?,
            put: disturbance_to_py(py, c.disturbance.as_ref())?,
            old: IfAbsent::NoneValue,
            /// The disturbance model as given: `None`, `"input"`, `"output"` or `(bd, cd)` (copies).
            attr: "Literal[\"input\", \"output\"] | tuple[_Array, _Array] | None"
        }
        qd: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: given(qd).map(|p| mat_any(p, "qd")).transpose()?,
            put: c.qd.as_ref().map(|p| mat_to_py(py, p.as_ref())),
            old: IfAbsent::NoneValue
        }
        d0: Option<&Bound<'_, PyAny>> = None {
            stub: "ArrayLike | None",
            cfg: given(d0).map(|v| flat_of(v, "d0")).transpose()?,
            put: c.d0.as_ref().map(|v| PyArray1::from_slice(py, v)),
            old: IfAbsent::NoneValue
        }
    }
    new (model) {
        let m = any_model_of(model)?;
        use crate::mpc::model::Model;
        let (nx, nu) = (m.nx(), m.nu());
        let ts = real_arg(ts, "ts")?;
    } => |cfg| {
        let ny = m.ny();
        let inner = KalmanFilter::new(m, cfg).map_err(to_py)?;
        Ok(Self {
            inner,
            model: model.clone().unbind(),
            y: vec![0.0; ny],
            u: vec![0.0; nu],
            a: Mat::zeros(nx, nx),
            b: Mat::zeros(nx, nu),
        })
    };
    methods {
    /// One update: measurement `y` (ny,) and the input `u_prev` (nu,) applied since the last
    /// update → the estimate `x̂_k` (nx,) (and `d̂_k` in `self.d` with a disturbance model).
    ///
    /// Parameters
    /// ----------
    /// y : array_like, shape (ny,)
    ///     Measured outputs `y_k`.
    /// u_prev : array_like, shape (nu,)
    ///     The input `u_{k−1}` applied between the previous measurement and this one; checked
    ///     but not used by the first update (which corrects the prior only).
    /// a : array_like, shape (nx, nx), optional
    ///     `A` for the prediction, instead of the model's discretisation at `x̂_{k−1}`
    ///     (with `b`, or neither; checked, but not used by the first update).
    /// b : array_like, shape (nx, nu), optional
    ///     `B` for the prediction, with `a` (also `Bd` with `disturbance="input"`).
    ///
    /// Returns
    /// -------
    /// ndarray, shape (nx,)
    ///     The estimate `x̂_k` (also `self.x`).
    ///
    /// Raises
    /// ------
    /// ValueError
    ///     Naming the argument on a wrong shape or NaN/Inf; a failed model discretisation; a
    ///     numerical failure. The filter is left unchanged.
    ///
    /// Examples
    /// --------
    /// >>> import mpctune as mt
    /// >>> kf = mt.KalmanFilter(mt.LinearModel([[1.0]], [[1.0]], [[1.0]]), 1.0, [[1.0]], [[1.0]])
    /// >>> kf.update([2.0], [0.0]).round(12).tolist()  # prior N(0, 1), measurement 2 ± 1
    /// [1.0]
    #[pyo3(signature = (y, u_prev, *, a=None, b=None))]
    fn update<'py>(
        slf: &Bound<'py, Self>,
        y: &Bound<'py, PyAny>,
        u_prev: &Bound<'py, PyAny>,
        a: Option<&Bound<'py, PyAny>>,
        b: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let py = slf.py();
        let mut guard = slf.try_borrow_mut().map_err(|_| busy("update"))?;
        let this = &mut *guard;
        read_vec(y, "y", &mut this.y)?;
        read_vec(u_prev, "u_prev", &mut this.u)?;
        let have_ab = match (given(a), given(b)) {
            (Some(a), Some(b)) => {
                read_mat(a, "a", this.a.as_mut())?;
                read_mat(b, "b", this.b.as_mut())?;
                true
            }
            (None, None) => false,
            _ => return Err(MpctuneError::new_err("a: give both a= and b=, or neither")),
        };
        let ab = have_ab.then(|| (this.a.as_ref(), this.b.as_ref()));
        let x = this.inner.update(&this.y, &this.u, ab).map_err(to_py)?;
        Ok(PyArray1::from_slice(py, x))
    }

    /// Back to the state after construction (`x = x0`, `d = d0`, `p = p0`, `steps = 0`).
    fn reset(slf: &Bound<'_, Self>) -> PyResult<()> {
        slf.try_borrow_mut()
            .map_err(|_| busy("reset"))?
            .inner
            .reset();
        Ok(())
    }

    /// Estimate `x̂_k` (nx,); `x0` before the first update.
    #[getter]
    fn x<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.x())
    }
    /// Disturbance estimate `d̂_k` (nd,); `d0` before the first update, empty without a
    /// disturbance model.
    #[getter]
    fn d<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.d())
    }
    /// Covariance `P_k` of `(x̂_k, d̂_k)` (nx+nd, nx+nd).
    #[getter]
    fn p<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_to_py(py, self.inner.p())
    }
    /// Innovation `e_k = y_k − C x̂⁻_k` (ny,) of the last update; zeros before the first.
    #[getter]
    fn innovation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.innovation())
    }
    /// Gain `K_k` (nx+nd, ny) of the last update; zeros before the first (`K∞` when steady).
    #[getter]
    fn gain<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_to_py(py, self.inner.gain())
    }
    /// Updates since construction or `reset()`.
    #[getter]
    fn steps(&self) -> u64 {
        self.inner.steps()
    }
    /// The model object.
    #[getter]
    fn model(&self, py: Python<'_>) -> Py<PyAny> {
        self.model.clone_ref(py)
    }
    /// Number of disturbances `nd` (0 without a disturbance model).
    #[getter]
    fn nd(&self) -> usize {
        self.inner.nd()
    }
    /// Number of states.
    #[getter]
    fn nx(&self) -> usize {
        self.inner.dims().0
    }
    /// Number of inputs.
    #[getter]
    fn nu(&self) -> usize {
        self.inner.dims().1
    }
    /// Number of outputs.
    #[getter]
    fn ny(&self) -> usize {
        self.inner.dims().2
    }

    /// Pickle support: `(KalmanFilter._from_state, (payload,))`, a versioned dict of the
    /// constructor arguments (the model object included) and the evolving state.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let this = slf.try_borrow().map_err(|_| busy("__reduce__"))?;
        let d = payload(py, FORMAT)?;
        d.set_item("model", this.model.clone_ref(py))?;
        for (k, v) in this.config_payload(py)?.iter() {
            d.set_item(k, v)?;
        }
        let s = this.inner.state();
        let st = PyDict::new(py);
        st.set_item("x", PyArray1::from_slice(py, &s.x))?;
        st.set_item("d", PyArray1::from_slice(py, &s.d))?;
        st.set_item("p", PyArray1::from_slice(py, &s.p))?;
        st.set_item("innovation", PyArray1::from_slice(py, &s.innovation))?;
        st.set_item("gain", PyArray1::from_slice(py, &s.gain))?;
        st.set_item("steps", s.steps)?;
        d.set_item("state", st)?;
        let ctor = slf.get_type().getattr("_from_state")?;
        Ok((ctor, (d,)))
    }

    /// A filter from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`. A
    /// payload without `"disturbance"`, `"qd"`, `"d0"` (written before disturbance models)
    /// loads as a filter without one.
    #[classmethod]
    fn _from_state<'py>(
        cls: &Bound<'py, PyType>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let py = cls.py();
        let d = open(state, FORMAT)?;
        restoring(py, FORMAT, || {
            let get = |k: &str| field(&d, FORMAT, k);
            // The constructor's arguments by name, from the one table of them.
            let kwargs = PyDict::new(py);
            for (name, absent) in PARAMS {
                kwargs.set_item(name, absent.argument(py, FORMAT, name, d.get_item(name)?)?)?;
            }
            let obj = cls.call((get("model")?,), Some(&kwargs))?;
            let mut kf = obj
                .cast::<PyKalmanFilter>()
                .map_err(|_| corrupt(FORMAT, "the class is not a KalmanFilter"))?
                .try_borrow_mut()
                .map_err(|_| busy("_from_state"))?;
            let st = get("state")?;
            let st = st
                .cast::<PyDict>()
                .map_err(|_| corrupt(FORMAT, "\"state\" is not a dict"))?;
            let s = |k: &str| field(st, FORMAT, k);
            let (nx, _, ny) = kf.inner.dims();
            let nd = kf.inner.nd();
            let n = nx + nd;
            let d_state = match st.get_item("d")? {
                Some(v) => vec_any(&v, "d", nd)?,
                None if nd == 0 => Vec::new(),
                None => return Err(corrupt(FORMAT, "the payload has no \"d\"")),
            };
            let state = KalmanState {
                x: vec_any(&s("x")?, "x", nx)?,
                d: d_state,
                p: vec_any(&s("p")?, "p", n * n)?,
                innovation: vec_any(&s("innovation")?, "innovation", ny)?,
                gain: vec_any(&s("gain")?, "gain", n * ny)?,
                steps: int_arg(&s("steps")?, "steps", 0, u64::MAX)?,
            };
            kf.inner.set_state(state).map_err(to_py)?;
            drop(kf);
            Ok(obj)
        })
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let (nx, nu, ny) = self.inner.dims();
        let nd = match self.inner.nd() {
            0 => String::new(),
            nd => format!(", nd={nd}"),
        };
        Ok(format!(
            "KalmanFilter(nx={nx}, nu={nu}, ny={ny}{nd}, {}, steps={})",
            self.params_repr(py)?,
            self.inner.steps()
        ))
    }
    }
}

/// The `format` of a pickled filter.
const FORMAT: &str = "mpctune.KalmanFilter";

/// A `(n,)` array as a `Vec`, a `ShapeError` naming `name` otherwise.
fn vec_any(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<f64>> {
    let arr = as_f64(obj, name)?;
    let v = arr.as_array();
    if v.shape() != [n] {
        return Err(ShapeError::new_err(format!(
            "{name}: expected ({n},) but found {}",
            fmt_shape(v.shape())
        )));
    }
    Ok(v.iter().copied().collect())
}

/// The error of a call made while another thread is inside a call on the same filter.
fn busy(what: &str) -> PyErr {
    PyRuntimeError::new_err(format!(
        "KalmanFilter.{what}: the filter is in use by another thread (a call into a Python \
         model released the GIL); a KalmanFilter is not thread-safe: give each thread its own \
         (copy.deepcopy) or guard it with a lock"
    ))
}
