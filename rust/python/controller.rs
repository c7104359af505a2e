//! `mpctune.Controller`: a thin skin over [`crate::controller::Controller`]. Input arrays are read
//! into buffers the object owns, so a step allocates only the returned array.

use faer::Mat;
use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use super::convert::{
    as_f64, flat_to_py, fmt_shape, int_arg, limit_of, mat_any, mat_to_py, read_mat, read_vec,
    to_py, MAX_MODEL_DIM,
};
use super::model::{PyLinearModel, PyMovingSlide};
use super::tuning::PyCovarianceTuning;
use crate::controller::{Controller, ControllerConfig, OnInvalid, Solver};
use crate::model::{AnyModel, ExternalModel};

/// MPC with on-line tuning of the output penalisation `Qy` (DESIGN §2, §5).
#[pyclass(name = "Controller", module = "mpctune")]
pub struct PyController {
    pub(crate) inner: Controller<AnyModel>,
    model: Py<PyAny>,
    external: bool,
    tuning: Option<PyCovarianceTuning>,
    x: Vec<f64>,
    w: Vec<f64>,
    up: Vec<f64>,
    a: Mat<f64>,
    b: Mat<f64>,
}

fn model_of(model: &Bound<'_, PyAny>) -> PyResult<(AnyModel, bool)> {
    if let Ok(m) = model.cast::<PyMovingSlide>() {
        return Ok((AnyModel::MovingSlide(m.get().inner.clone()), false));
    }
    if let Ok(m) = model.cast::<PyLinearModel>() {
        return Ok((AnyModel::Linear(m.get().inner.clone()), false));
    }
    // Any object with the model protocol: nx, nu, c and linearize(x, ts).
    let attr = |n: &str| {
        model.getattr(n).map_err(|_| {
            PyTypeError::new_err(format!(
                "model: expected mpctune.LinearModel, mpctune.MovingSlide or an object with nx, nu, ny, c and linearize(x, ts); {} has no {n:?}",
                model.get_type().name().map(|s| s.to_string()).unwrap_or_default()
            ))
        })
    };
    let nx = int_arg(&attr("nx")?, "model.nx", 1, MAX_MODEL_DIM)? as usize;
    let nu = int_arg(&attr("nu")?, "model.nu", 1, MAX_MODEL_DIM)? as usize;
    let c = mat_any(&attr("c")?, "model.c")?;
    attr("linearize")?;
    Ok((
        AnyModel::External(ExternalModel::new(nx, nu, c).map_err(to_py)?),
        true,
    ))
}

#[pymethods]
impl PyController {
    #[new]
    #[pyo3(signature = (model, horizon, ts, qy, qu, *, tuning=None, solver="qr", qf=None, u_min=None, u_max=None, on_invalid="raise"))]
    fn new(
        model: &Bound<'_, PyAny>,
        horizon: &Bound<'_, PyAny>,
        ts: f64,
        qy: &Bound<'_, PyAny>,
        qu: &Bound<'_, PyAny>,
        tuning: Option<&Bound<'_, PyAny>>,
        solver: &str,
        qf: Option<&Bound<'_, PyAny>>,
        u_min: Option<&Bound<'_, PyAny>>,
        u_max: Option<&Bound<'_, PyAny>>,
        on_invalid: &str,
    ) -> PyResult<Self> {
        let (m, external) = model_of(model)?;
        use crate::model::Model;
        let (nx, nu, ny) = (m.nx(), m.nu(), m.ny());
        let horizon = int_arg(horizon, "horizon", 1, usize::MAX as u64)? as usize;
        let tuning = match tuning {
            None => None,
            Some(t) if t.is_none() => None,
            Some(t) => Some(
                t.cast::<PyCovarianceTuning>()
                    .map_err(|_| {
                        PyTypeError::new_err("tuning: expected mpctune.CovarianceTuning or None")
                    })?
                    .get()
                    .clone(),
            ),
        };
        let qf = match qf {
            Some(q) if !q.is_none() => Some(mat_any(q, "qf")?),
            _ => None,
        };
        let cfg = ControllerConfig {
            horizon,
            ts,
            qy: mat_any(qy, "qy")?,
            qu: mat_any(qu, "qu")?,
            qf,
            tuning: tuning.as_ref().map(|t| t.inner),
            solver: Solver::parse(solver).map_err(to_py)?,
            u_min: limit_of(u_min, "u_min", nu)?,
            u_max: limit_of(u_max, "u_max", nu)?,
            on_invalid: OnInvalid::parse(on_invalid).map_err(to_py)?,
        };
        let inner = Controller::new(m, cfg).map_err(to_py)?;
        Ok(Self {
            inner,
            model: model.clone().unbind(),
            external,
            tuning,
            x: vec![0.0; nx],
            w: vec![0.0; horizon * ny],
            up: vec![0.0; nu],
            a: Mat::zeros(nx, nx),
            b: Mat::zeros(nx, nu),
        })
    }

    /// One control step: measured state `x` (nx,), reference `w` (N, ny) or (ny,) → `u_k` (nu,).
    #[pyo3(signature = (x, w, *, a=None, b=None, u_prev=None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        w: &Bound<'py, PyAny>,
        a: Option<&Bound<'py, PyAny>>,
        b: Option<&Bound<'py, PyAny>>,
        u_prev: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (n, ny) = (self.inner.horizon(), self.inner.ny());
        read_vec(x, "x", &mut self.x)?;
        let warr = as_f64(w, "w")?;
        let wv = warr.as_array();
        let wlen = match wv.shape() {
            [m] if *m == ny => ny,
            [r, c] if *r == n && *c == ny => n * ny,
            s => {
                return Err(PyValueError::new_err(format!(
                    "w: expected ({n}, {ny}) or ({ny},) but found {}",
                    fmt_shape(s)
                )))
            }
        };
        for (o, v) in self.w.iter_mut().zip(wv.iter()) {
            *o = *v;
        }
        let a = a.filter(|o| !o.is_none());
        let b = b.filter(|o| !o.is_none());
        let have_ab = match (a, b) {
            (Some(a), Some(b)) => {
                read_mat(a, "a", self.a.as_mut())?;
                read_mat(b, "b", self.b.as_mut())?;
                true
            }
            (None, None) => false,
            _ => return Err(PyValueError::new_err("a: give both a= and b=, or neither")),
        };
        if !have_ab && self.external && self.x.iter().all(|v| v.is_finite()) {
            let pair = self.model.bind(py).call_method1(
                "linearize",
                (PyArray1::from_slice(py, &self.x), self.inner.config().ts),
            )?;
            let (pa, pb): (Bound<'py, PyAny>, Bound<'py, PyAny>) = pair.extract()?;
            read_mat(&pa, "model.linearize()[0]", self.a.as_mut())?;
            read_mat(&pb, "model.linearize()[1]", self.b.as_mut())?;
        }
        let use_ab = have_ab || self.external;
        let up = match u_prev.filter(|o| !o.is_none()) {
            Some(u) => {
                read_vec(u, "u_prev", &mut self.up)?;
                Some(self.up.as_slice())
            }
            None => None,
        };
        let ab = if use_ab {
            Some((self.a.as_ref(), self.b.as_ref()))
        } else {
            None
        };
        let u = self
            .inner
            .step(&self.x, &self.w[..wlen], ab, up)
            .map_err(to_py)?;
        Ok(PyArray1::from_slice(py, u))
    }

    /// Back to the state right after construction.
    fn reset(&mut self) {
        self.inner.reset();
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
    /// `"ok"` or `"held"` (the last step met NaN/Inf and held the previous input).
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status().name()
    }
    /// The model object.
    #[getter]
    fn model(&self, py: Python<'_>) -> Py<PyAny> {
        self.model.clone_ref(py)
    }
    /// The tuning parameters, or `None`.
    #[getter]
    fn tuning(&self) -> Option<PyCovarianceTuning> {
        self.tuning.clone()
    }
    /// Horizon `N`.
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.horizon()
    }
    /// Sample time `Ts` [s].
    #[getter]
    fn ts(&self) -> f64 {
        self.inner.config().ts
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
    /// `"qr"` or `"riccati"`.
    #[getter]
    fn solver(&self) -> &'static str {
        self.inner.config().solver.name()
    }
    /// `"raise"` or `"hold"`.
    #[getter]
    fn on_invalid(&self) -> &'static str {
        self.inner.config().on_invalid.name()
    }
    /// Steps since construction or `reset()`.
    #[getter]
    fn steps(&self) -> u64 {
        self.inner.steps()
    }

    fn __repr__(&self) -> String {
        format!(
            "Controller(nx={}, nu={}, ny={}, horizon={}, ts={}, solver={:?}, tuned={})",
            self.inner.nx(),
            self.inner.nu(),
            self.inner.ny(),
            self.inner.horizon(),
            self.inner.config().ts,
            self.inner.config().solver.name(),
            self.tuning.is_some()
        )
    }
}
