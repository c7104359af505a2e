//! `mpctune.closed_loop`, `mpctune.closed_loop_many` and `mpctune.measurement_noise`.

use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{PyArray1, PyArray2, PyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::controller::PyController;
use super::convert::{
    as_f64, fmt_shape, int_arg, opt_int_arg, read_vec, to_py, MpctuneError, ShapeError,
    MAX_SUBSTEPS, MAX_THREADS,
};
use super::estimator::PyKalmanFilter;
use super::model::{PyLinearModel, PyMovingSlide, DEFAULT_SUBSTEPS};
use crate::error::ExternalError;
use crate::models::AnyModel;
use crate::mpc::estimate::KalmanFilter;
use crate::sim::{
    closed_loop_many_with as core_many, closed_loop_with as core_loop,
    measurement_noise as core_noise, Log, LoopSpec, Plant,
};

/// Which method of a Python plant advances it.
#[derive(Clone, Copy)]
enum Method {
    /// `step(x, u, ts) -> x_next`.
    Step,
    /// `simulate_step(x, u, ts, substeps) -> x_next` (the twin robot's, and the robot's).
    SimulateStep,
}

/// A Python object as the closed loop's [`Plant`]: each sample attaches to the interpreter and
/// calls its `step(x, u, ts)` (or `simulate_step(x, u, ts, substeps)`); the result must be a
/// finite `(nx,)` array. Its sizes are the controller's.
struct PyPlant {
    obj: Py<PyAny>,
    method: Method,
    nx: usize,
    nu: usize,
}

impl PyPlant {
    fn call(
        &self,
        py: Python<'_>,
        x: &[f64],
        u: &[f64],
        ts: f64,
        substeps: usize,
        next: &mut [f64],
    ) -> PyResult<()> {
        let (xs, us) = (PyArray1::from_slice(py, x), PyArray1::from_slice(py, u));
        let obj = self.obj.bind(py);
        let out = match self.method {
            Method::Step => obj.call_method1("step", (xs, us, ts))?,
            Method::SimulateStep => obj.call_method1("simulate_step", (xs, us, ts, substeps))?,
        };
        read_vec(&out, self.name(), next)
    }

    fn name(&self) -> &'static str {
        match self.method {
            Method::Step => "plant.step()",
            Method::SimulateStep => "plant.simulate_step()",
        }
    }
}

impl Plant for PyPlant {
    fn nx(&self) -> usize {
        self.nx
    }
    fn nu(&self) -> usize {
        self.nu
    }
    fn step(
        &self,
        x: &[f64],
        u: &[f64],
        ts: f64,
        substeps: usize,
        next: &mut [f64],
    ) -> crate::Result<()> {
        Python::attach(|py| self.call(py, x, u, ts, substeps, next))
            .map_err(|e| crate::Error::External(ExternalError::new(e)))?;
        crate::error::check_finite(self.name(), next)
    }
}

/// The core plant of a `plant` argument: `MovingSlide` (RK4) and `LinearModel` (exact) natively,
/// any other object with `step(x, u, ts)` or `simulate_step(x, u, ts, substeps)` through Python.
fn plant_of(
    plant: &Bound<'_, PyAny>,
    nx: usize,
    nu: usize,
) -> PyResult<Box<dyn Plant + Send + Sync>> {
    if let Ok(p) = plant.cast::<PyMovingSlide>() {
        return Ok(Box::new(p.get().inner.clone()));
    }
    if let Ok(p) = plant.cast::<PyLinearModel>() {
        return Ok(Box::new(p.get().inner.clone()));
    }
    let method = if plant.hasattr("step")? {
        Method::Step
    } else if plant.hasattr("simulate_step")? {
        Method::SimulateStep
    } else {
        return Err(PyTypeError::new_err(format!(
            "plant: expected mpctune.MovingSlide, mpctune.LinearModel or an object with step(x, u, ts); {} has no \"step\"",
            plant.get_type().name().map(|s| s.to_string()).unwrap_or_default()
        )));
    };
    Ok(Box::new(PyPlant {
        obj: plant.clone().unbind(),
        method,
        nx,
        nu,
    }))
}

/// A `(rows, cols)` float64 argument as `(rows, flat row-major Vec)`; any other shape is a
/// `ShapeError` naming `name`.
fn table(obj: &Bound<'_, PyAny>, name: &str, cols: usize) -> PyResult<(usize, Vec<f64>)> {
    let arr = as_f64(obj, name)?;
    let v = arr.as_array();
    match v.shape() {
        [r, c] if *c == cols => Ok((*r, v.iter().copied().collect())),
        s => Err(ShapeError::new_err(format!(
            "{name}: expected (T, {cols}) but found {}",
            fmt_shape(s)
        ))),
    }
}

fn log_to_dict<'py>(
    py: Python<'py>,
    log: Log,
    nx: usize,
    nu: usize,
    ny: usize,
    nd: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let t = log.steps;
    let d = PyDict::new(py);
    let a2 = |v: Vec<f64>, r: usize, c: usize| -> PyResult<Bound<'py, PyArray2<f64>>> {
        Ok(PyArray2::from_owned_array(
            py,
            Array2::from_shape_vec((r, c), v).map_err(|e| PyValueError::new_err(e.to_string()))?,
        ))
    };
    let a3 = |v: Vec<f64>| -> PyResult<Bound<'py, PyArray3<f64>>> {
        Ok(PyArray3::from_owned_array(
            py,
            Array3::from_shape_vec((t, ny, ny), v)
                .map_err(|e| PyValueError::new_err(e.to_string()))?,
        ))
    };
    d.set_item("t", PyArray1::from_owned_array(py, Array1::from(log.t)))?;
    d.set_item("x", a2(log.x, t + 1, nx)?)?;
    d.set_item("x_meas", a2(log.x_meas, t, nx)?)?;
    d.set_item("w", a2(log.w, t, ny)?)?;
    d.set_item("u", a2(log.u, t, nu)?)?;
    d.set_item("qy", a3(log.qy)?)?;
    d.set_item("covariance", a3(log.covariance)?)?;
    d.set_item("prediction_error", a2(log.prediction_error, t, ny)?)?;
    d.set_item("y", a2(log.y, t, ny)?)?;
    d.set_item("x_hat", a2(log.x_hat, t, nx)?)?;
    d.set_item("d_hat", a2(log.d_hat, t, nd)?)?;
    Ok(d)
}

/// The `estimator=` argument: `None`, or a copy of a `KalmanFilter` (the run resets it; the
/// caller's filter is left untouched).
fn estimator_of(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<KalmanFilter<AnyModel>>> {
    match obj.filter(|o| !o.is_none()) {
        None => Ok(None),
        Some(o) => match o.cast::<PyKalmanFilter>() {
            Ok(kf) => Ok(Some(
                kf.try_borrow()
                    .map_err(|_| {
                        MpctuneError::new_err("estimator: the filter is in use by another thread")
                    })?
                    .inner
                    .clone(),
            )),
            Err(_) => Err(PyTypeError::new_err(format!(
                "estimator: expected mpctune.KalmanFilter or None but found {}",
                o.get_type()
                    .name()
                    .map(|s| s.to_string())
                    .unwrap_or_default()
            ))),
        },
    }
}

/// The `load=` argument: `None`, or a `(T, nu)` array (flat, row-major).
fn load_of(obj: Option<&Bound<'_, PyAny>>, steps: usize, nu: usize) -> PyResult<Option<Vec<f64>>> {
    match obj.filter(|o| !o.is_none()) {
        None => Ok(None),
        Some(o) => {
            let (rows, v) = table(o, "load", nu)?;
            if rows != steps {
                return Err(ShapeError::new_err(format!(
                    "load: expected (T, nu) = ({steps}, {nu}) but found ({rows}, {nu})"
                )));
            }
            Ok(Some(v))
        }
    }
}

/// The reference (flat) and `x0` of a run of `steps` steps, checked against the controller.
struct Prepared {
    reference: Vec<f64>,
    x0: Vec<f64>,
}

/// The shape rules shared with the twin: `T` is the number of rows of `noise` (or
/// `noise_std`); the reference needs at least `T + N` rows (the last step previews
/// `reference[T : T+N]`; further rows are not read); `x0` defaults to `[reference[0], 0, …]`,
/// which needs `nx >= ny`.
fn prepare(
    ctrl: &PyController,
    reference: &Bound<'_, PyAny>,
    x0: Option<&Bound<'_, PyAny>>,
    steps: usize,
) -> PyResult<Prepared> {
    let (nx, ny, n) = (ctrl.inner.nx(), ctrl.inner.ny(), ctrl.inner.horizon());
    let (rows, reference) = table(reference, "reference", ny)?;
    if rows < steps + n {
        return Err(ShapeError::new_err(format!(
            "reference: expected at least T+N = {} rows but found {rows}",
            steps + n
        )));
    }
    let x0 = match x0.filter(|o| !o.is_none()) {
        Some(x) => super::convert::vec_of(x, "x0", nx)?,
        None if nx < ny => return Err(MpctuneError::new_err("x0: required when nx < ny")),
        None => {
            let mut v = vec![0.0; nx];
            v[..ny].copy_from_slice(&reference[..ny]);
            v
        }
    };
    Ok(Prepared { reference, x0 })
}

/// One closed-loop run of a copy of `controller` on `plant`, with measurement noise.
///
/// The copy is reset first; `controller` itself is left untouched (its `steps`,
/// `covariance` and so on are as before the call; a Python model is shared by the copy, not
/// copied). For `k = 0..T−1`::
///
///     x_meas[k] = x[k] + noise[k]
///     u[k]      = copy.step(x_meas[k], reference[k+1 : k+1+N])
///     x[k+1]    = plant step from x[k] under u[k] + load[k] held over ts
///
/// With an `estimator` (output feedback; a reset copy of it is driven, like the
/// controller's), the measurement is the outputs, with `C` the controller model's output
/// matrix and `u[−1] = 0`::
///
///     y_meas[k] = C x[k] + noise[k]
///     x_hat[k]  = kf.update(y_meas[k], u[k−1])
///     u[k]      = copy.step(x_hat[k], reference[k+1 : k+1+N],
///                           prediction_error=kf.innovation, d=kf.d)
///
/// (the innovation passed to a tuned controller only; `d=` only when the controller has a
/// disturbance model, and the filter must then have one of the same `nd`; a filter's `d̂` is
/// otherwise not used: the same loop as :func:`mpctune.loop.feedback_loop`).
///
/// with `ts = controller.ts` and `N = controller.horizon`. The plant step is RK4 with
/// `substeps` steps for a `MovingSlide`, the exact `A x + B u` for a `LinearModel`, and
/// `plant.step(x, u, ts)` for any other object (or, when it has no `step`,
/// `plant.simulate_step(x, u, ts, substeps)`, as the twin robot).
/// :func:`mpctune.reference.closed_loop` is the same loop in NumPy.
///
/// Parameters
/// ----------
/// plant : MovingSlide, LinearModel or plant object
///     The simulated plant (may differ from the controller's model: model mismatch), with
///     the controller's `nx` states and `nu` inputs. A Python plant costs one call per step
///     and must return a finite `(nx,)` array.
/// controller : Controller
///     Copied; the copy is driven.
/// reference : array_like, shape (>= T+N, ny)
///     `reference[k]` is the output reference at `t_k = k·ts`; rows after `T+N` are not
///     read.
/// noise : array_like, shape (T, nx) or (T, ny), optional
///     The measurement noise, of the state or, with an `estimator`, of the outputs; its rows
///     set the number of steps `T`. Or give `noise_std` and `seed`.
/// estimator : KalmanFilter, optional
///     Output feedback through a copy of this filter (its `nx`, `nu`, `ny` the
///     controller's, and its `nd` when the controller has a disturbance model), reset first;
///     `estimator` itself is untouched.
/// load : array_like, shape (T, nu), optional
///     Input disturbance added to `u[k]` at the plant (not seen by the controller or the
///     filter).
/// noise_std : array_like, shape (T, nx) or (T, ny), optional
///     Standard deviation of Gaussian noise drawn with `seed` (ChaCha8; the same draws as
///     :func:`measurement_noise`); `(T, ny)` with an `estimator`.
/// seed : int, optional
///     Seed of the noise drawn from `noise_std`.
/// x0 : array_like, shape (nx,), optional
///     Initial true state; default `[reference[0], 0, …]` (needs `nx >= ny`).
/// substeps : int, optional
///     Integrator sub-steps of a continuous-time plant per sample (default 10).
///
/// Returns
/// -------
/// dict of ndarray
///     `"t"` (T,), `"x"` (T+1, nx) true states, `"x_meas"` (T, nx) the state given to the
///     controller (with an estimator `x_hat`), `"w"` (T, ny), `"u"` (T, nu) the
///     controller's input (without the load), `"qy"` (T, ny, ny) the `Qy` of each step,
///     `"covariance"` (T, ny, ny) `C̃` after each step (zeros untuned),
///     `"prediction_error"` (T, ny) (with an estimator its innovation), `"y"` (T, ny) the
///     true outputs `C x[k]` (no noise), `"x_hat"` (T, nx) the state fed back (the
///     estimate, else `x_meas`), `"d_hat"` (T, nd) the disturbance the controller was given
///     (`nd` the controller's: 0 without a disturbance model, zeros without an estimator).
///     :func:`mpctune.plots.plot_run` draws it.
///
/// Raises
/// ------
/// ValueError
///     Naming the argument: shapes that do not fit the controller (a plant or an estimator
///     of other sizes or `nd`, a reference shorter than `T+N` rows, a load not `(T, nu)`), both or
///     neither of `noise` and `noise_std`, a missing `seed`; or a run that fails at step
///     `k`, of the failure's class (e.g. :class:`NumericalError`), its message prefixed by
///     `"controller: step k failed: "`, `"estimator: step k failed: "` or
///     `"plant: step k failed: "`. Any other exception of a Python model or plant
///     propagates as it is (that context added as a note).
/// TypeError
///     `plant` of no kind above, `controller` not a `Controller`, `estimator` not a
///     `KalmanFilter`.
///
/// Examples
/// --------
/// >>> import numpy as np
/// >>> import mpctune as mt
/// >>> robot = mt.MovingSlide()
/// >>> ctrl = mt.Controller(robot, 10, 0.02, np.eye(3), 1e-8 * np.eye(4))
/// >>> std = np.full((50, 6), 1e-4)
/// >>> log = mt.closed_loop(robot, ctrl, np.zeros((60, 3)), noise_std=std, seed=0)  # T + N
/// >>> sorted(log)[:5], log["x"].shape, log["u"].shape, log["d_hat"].shape, ctrl.steps
/// (['covariance', 'd_hat', 'prediction_error', 'qy', 't'], (51, 6), (50, 4), (50, 0), 0)
///
/// A linear plant, stepped exactly:
///
/// >>> m = mt.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
/// >>> c = mt.Controller(m, 10, 0.1, np.eye(1), 1e-2 * np.eye(1))
/// >>> log = mt.closed_loop(m, c, np.ones((60, 1)), np.zeros((50, 2)), x0=np.zeros(2))
/// >>> round(float(log["x"][-1, 0]), 3)
/// 1.0
///
/// Output feedback on the position only, with an input load that the filter estimates and
/// the controller's disturbance model removes (offset-free):
///
/// >>> kf = mt.KalmanFilter(m, 0.1, 1e-6 * np.eye(2), [[1e-4]], disturbance="input", qd=[[1e-3]])
/// >>> c = mt.Controller(m, 10, 0.1, np.eye(1), 1e-2 * np.eye(1), disturbance="input")
/// >>> load = np.full((80, 1), 0.2)
/// >>> log = mt.closed_loop(m, c, np.ones((90, 1)), np.zeros((80, 1)), estimator=kf, load=load,
/// ...                      x0=np.zeros(2))
/// >>> log["x_hat"].shape, round(float(log["d_hat"][-1, 0]), 3), round(float(log["y"][-1, 0]), 3)
/// ((80, 2), 0.2, 1.0)
#[pyfunction]
#[pyo3(signature = (plant, controller, reference, noise=None, *, estimator=None, load=None, noise_std=None, seed=None, x0=None, substeps=None))]
pub fn closed_loop<'py>(
    py: Python<'py>,
    plant: &Bound<'py, PyAny>,
    controller: &Bound<'py, PyController>,
    reference: &Bound<'py, PyAny>,
    noise: Option<&Bound<'py, PyAny>>,
    estimator: Option<&Bound<'py, PyAny>>,
    load: Option<&Bound<'py, PyAny>>,
    noise_std: Option<&Bound<'py, PyAny>>,
    seed: Option<&Bound<'py, PyAny>>,
    x0: Option<&Bound<'py, PyAny>>,
    substeps: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let seed = opt_int_arg(seed, "seed", 0, u64::MAX)?;
    let substeps =
        opt_int_arg(substeps, "substeps", 1, MAX_SUBSTEPS)?.unwrap_or(DEFAULT_SUBSTEPS) as usize;
    let mut ctrl = controller.borrow().inner.clone();
    let (nx, nu, ny) = (ctrl.nx(), ctrl.nu(), ctrl.ny());
    let plant = plant_of(plant, nx, nu)?;
    let mut kf = estimator_of(estimator)?;
    let nd = ctrl.nd();
    let n_meas = if kf.is_some() { ny } else { nx };
    let (steps, noise) = match (
        noise.filter(|o| !o.is_none()),
        noise_std.filter(|o| !o.is_none()),
        seed,
    ) {
        (Some(n), None, None) => table(n, "noise", n_meas)?,
        (None, Some(s), Some(seed)) => {
            let (rows, v) = table(s, "noise_std", n_meas)?;
            (rows, core_noise(&v, seed).map_err(to_py)?)
        }
        _ => {
            return Err(MpctuneError::new_err(
                "noise: give either noise, or noise_std and seed",
            ))
        }
    };
    let load = load_of(load, steps, nu)?;
    let p = prepare(&controller.borrow(), reference, x0, steps)?;
    let log = py
        .detach(|| {
            let spec = LoopSpec {
                plant: &*plant,
                reference: &p.reference,
                steps,
                x0: &p.x0,
                substeps,
            };
            core_loop(&spec, &mut ctrl, kf.as_mut(), load.as_deref(), &noise)
        })
        .map_err(to_py)?;
    log_to_dict(py, log, nx, nu, ny, nd)
}

/// One :func:`closed_loop` per seed, in parallel (rayon threads, GIL released).
///
/// Result `i` equals `closed_loop(plant, controller, reference, noise_std=noise_std,
/// seed=seeds[i], ...)` bit for bit, whatever `threads` is. Each run uses its own copy of
/// the controller: `controller` is left untouched. A Python model or plant is shared by the
/// runs (each call holds the GIL), so only a stateless one keeps the runs independent.
///
/// Parameters
/// ----------
/// plant, controller, reference, x0, substeps, estimator, load
///     As :func:`closed_loop` (each run drives its own copies of `controller` and
///     `estimator`; the `load` is the same in every run).
/// noise_std : array_like, shape (T, nx) or (T, ny)
///     Noise standard deviation per step (of the outputs, `(T, ny)`, with an `estimator`);
///     its rows set `T`.
/// seeds : list of int
///     One run per seed.
/// threads : int, optional
///     Worker threads (default: rayon's, the CPUs available).
///
/// Returns
/// -------
/// list of dict
///     The logs, in the order of `seeds`.
///
/// Raises
/// ------
/// ValueError, TypeError
///     As :func:`closed_loop`.
///
/// Examples
/// --------
/// >>> import numpy as np
/// >>> import mpctune as mt
/// >>> robot = mt.MovingSlide()
/// >>> ctrl = mt.Controller(robot, 10, 0.02, np.eye(3), 1e-8 * np.eye(4))
/// >>> std, w = np.full((20, 6), 1e-4), np.zeros((30, 3))
/// >>> logs = mt.closed_loop_many(robot, ctrl, w, std, [0, 1], threads=2)
/// >>> one = mt.closed_loop(robot, ctrl, w, noise_std=std, seed=1)
/// >>> len(logs), bool(np.array_equal(logs[1]["u"], one["u"]))
/// (2, True)
#[pyfunction]
#[pyo3(signature = (plant, controller, reference, noise_std, seeds, *, estimator=None, load=None, x0=None, substeps=None, threads=None))]
pub fn closed_loop_many<'py>(
    py: Python<'py>,
    plant: &Bound<'py, PyAny>,
    controller: &Bound<'py, PyController>,
    reference: &Bound<'py, PyAny>,
    noise_std: &Bound<'py, PyAny>,
    seeds: &Bound<'py, PyAny>,
    estimator: Option<&Bound<'py, PyAny>>,
    load: Option<&Bound<'py, PyAny>>,
    x0: Option<&Bound<'py, PyAny>>,
    substeps: Option<&Bound<'py, PyAny>>,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let seeds = seeds
        .try_iter()
        .map_err(|_| PyTypeError::new_err("seeds: expected an iterable of integers"))?
        .map(|s| int_arg(&s?, "seeds", 0, u64::MAX))
        .collect::<PyResult<Vec<u64>>>()?;
    let substeps =
        opt_int_arg(substeps, "substeps", 1, MAX_SUBSTEPS)?.unwrap_or(DEFAULT_SUBSTEPS) as usize;
    let threads = opt_int_arg(threads, "threads", 1, MAX_THREADS)?.map(|t| t as usize);
    let ctrl = controller.borrow().inner.clone();
    let (nx, nu, ny) = (ctrl.nx(), ctrl.nu(), ctrl.ny());
    let plant = plant_of(plant, nx, nu)?;
    let kf = estimator_of(estimator)?;
    let nd = ctrl.nd();
    let n_meas = if kf.is_some() { ny } else { nx };
    let (steps, std) = table(noise_std, "noise_std", n_meas)?;
    let load = load_of(load, steps, nu)?;
    let p = prepare(&controller.borrow(), reference, x0, steps)?;
    let logs = py
        .detach(|| {
            let spec = LoopSpec {
                plant: &*plant,
                reference: &p.reference,
                steps,
                x0: &p.x0,
                substeps,
            };
            let (kf, load) = (kf.as_ref(), load.as_deref());
            match threads {
                None => core_many(&spec, &ctrl, kf, load, &std, &seeds),
                Some(k) => match rayon::ThreadPoolBuilder::new().num_threads(k).build() {
                    Ok(pool) => pool.install(|| core_many(&spec, &ctrl, kf, load, &std, &seeds)),
                    Err(_) => Err(crate::Error::Invalid {
                        name: "threads",
                        reason: "could not start the thread pool".into(),
                    }),
                },
            }
        })
        .map_err(to_py)?;
    logs.into_iter()
        .map(|l| log_to_dict(py, l, nx, nu, ny, nd))
        .collect()
}

/// The measurement noise that :func:`closed_loop` draws for `noise_std` and `seed`.
///
/// Gaussian, ChaCha8 stream seeded with `seed`: the same samples on every platform, so that
/// another simulator (e.g. :func:`mpctune.reference.closed_loop`) can be fed the core's noise.
///
/// Parameters
/// ----------
/// noise_std : array_like, shape (T, nx)
///     Standard deviation per step and state, `>= 0`.
/// seed : int
///
/// Returns
/// -------
/// ndarray, shape (T, nx)
///
/// Raises
/// ------
/// ValueError
///     Negative or non-finite `noise_std`, naming it.
///
/// Examples
/// --------
/// >>> import numpy as np
/// >>> import mpctune as mt
/// >>> n = mt.measurement_noise(np.full((1000, 2), 0.01), 7)
/// >>> n.shape, bool(np.array_equal(n, mt.measurement_noise(np.full((1000, 2), 0.01), 7)))
/// ((1000, 2), True)
/// >>> bool(0.009 < n.std() < 0.011)
/// True
#[pyfunction]
pub fn measurement_noise<'py>(
    py: Python<'py>,
    noise_std: &Bound<'py, PyAny>,
    seed: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let seed = int_arg(seed, "seed", 0, u64::MAX)?;
    let arr = as_f64(noise_std, "noise_std")?;
    let shape = arr.shape().to_vec();
    if shape.len() != 2 {
        return Err(ShapeError::new_err(format!(
            "noise_std: expected (T, nx) but found {}",
            fmt_shape(&shape)
        )));
    }
    let v: Vec<f64> = arr.as_array().iter().copied().collect();
    let out = core_noise(&v, seed).map_err(to_py)?;
    Ok(PyArray2::from_owned_array(
        py,
        Array2::from_shape_vec((shape[0], shape[1]), out)
            .map_err(|e| PyValueError::new_err(e.to_string()))?,
    ))
}
