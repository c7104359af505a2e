//! `mpctune.closed_loop`, `mpctune.closed_loop_many` and `mpctune.measurement_noise`.

use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{PyArray1, PyArray2, PyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::controller::PyController;
use super::convert::{
    as_f64, fmt_shape, int_arg, opt_int_arg, to_py, MpctuneError, ShapeError, MAX_SUBSTEPS,
    MAX_THREADS,
};
use super::model::PyMovingSlide;
use crate::simulate::{
    closed_loop as core_loop, closed_loop_many as core_many, measurement_noise as core_noise, Log,
    LoopSpec,
};

/// A `(rows, cols)` float64 argument as `(rows, flat row-major Vec)`; `rows` must equal
/// `steps` when given. Any other shape is a `ValueError` naming `name`.
fn table(
    obj: &Bound<'_, PyAny>,
    name: &str,
    steps: Option<usize>,
    cols: usize,
) -> PyResult<(usize, Vec<f64>)> {
    let arr = as_f64(obj, name)?;
    let v = arr.as_array();
    match v.shape() {
        [r, c] if *c == cols && steps.is_none_or(|t| t == *r) => {
            Ok((*r, v.iter().copied().collect()))
        }
        s => Err(ShapeError::new_err(format!(
            "{name}: expected ({}, {cols}) but found {}",
            steps.map_or("T".to_string(), |t| t.to_string()),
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
    Ok(d)
}

struct Prepared {
    reference: Vec<f64>,
    x0: Vec<f64>,
    steps: usize,
}

fn prepare(
    ctrl: &PyController,
    reference: &Bound<'_, PyAny>,
    x0: Option<&Bound<'_, PyAny>>,
    steps: Option<usize>,
) -> PyResult<Prepared> {
    let ny = ctrl.inner.ny();
    let n = ctrl.inner.horizon();
    let (rows, reference) = table(reference, "reference", None, ny)?;
    let steps = match steps {
        Some(s) => s,
        None => rows.checked_sub(n + 1).ok_or_else(|| {
            ShapeError::new_err(format!(
                "reference: needs at least N + 1 = {} rows but found {rows}",
                n + 1
            ))
        })?,
    };
    let nx = ctrl.inner.nx();
    let x0 = match x0.filter(|o| !o.is_none()) {
        Some(x) => super::convert::vec_of(x, "x0", nx)?,
        None => {
            let mut v = vec![0.0; nx];
            v[..ny.min(nx)].copy_from_slice(&reference[..ny.min(nx)]);
            v
        }
    };
    Ok(Prepared {
        reference,
        x0,
        steps,
    })
}

/// One closed-loop run on `plant`; noise given as `noise` (T, nx) or drawn from `noise_std` and `seed`.
#[pyfunction]
#[pyo3(signature = (plant, controller, reference, noise=None, *, noise_std=None, seed=None, x0=None, substeps=None))]
pub fn closed_loop<'py>(
    py: Python<'py>,
    plant: &Bound<'py, PyMovingSlide>,
    controller: &Bound<'py, PyController>,
    reference: &Bound<'py, PyAny>,
    noise: Option<&Bound<'py, PyAny>>,
    noise_std: Option<&Bound<'py, PyAny>>,
    seed: Option<&Bound<'py, PyAny>>,
    x0: Option<&Bound<'py, PyAny>>,
    substeps: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let seed = opt_int_arg(seed, "seed", 0, u64::MAX)?;
    let substeps = opt_int_arg(substeps, "substeps", 1, MAX_SUBSTEPS)?.unwrap_or(10) as usize;
    let mut ctrl = controller.borrow().inner.clone();
    let p = prepare(&controller.borrow(), reference, x0, None)?;
    let (nx, nu, ny) = (ctrl.nx(), ctrl.nu(), ctrl.ny());
    let noise = match (
        noise.filter(|o| !o.is_none()),
        noise_std.filter(|o| !o.is_none()),
        seed,
    ) {
        (Some(n), None, None) => table(n, "noise", Some(p.steps), nx)?.1,
        (None, Some(s), Some(seed)) => {
            let (_, v) = table(s, "noise_std", Some(p.steps), nx)?;
            core_noise(&v, seed).map_err(to_py)?
        }
        _ => {
            return Err(MpctuneError::new_err(
                "noise: give either noise, or noise_std and seed",
            ))
        }
    };
    let plant = plant.get().inner.clone();
    let log = py
        .detach(|| {
            let spec = LoopSpec {
                plant: &plant,
                reference: &p.reference,
                steps: p.steps,
                x0: &p.x0,
                substeps,
            };
            core_loop(&spec, &mut ctrl, &noise)
        })
        .map_err(to_py)?;
    log_to_dict(py, log, nx, nu, ny)
}

/// One closed-loop run per seed, in parallel with the GIL released; result `i` equals
/// `closed_loop(..., noise_std=noise_std, seed=seeds[i])` bit for bit, whatever `threads` is.
#[pyfunction]
#[pyo3(signature = (plant, controller, reference, noise_std, seeds, *, x0=None, substeps=None, threads=None))]
pub fn closed_loop_many<'py>(
    py: Python<'py>,
    plant: &Bound<'py, PyMovingSlide>,
    controller: &Bound<'py, PyController>,
    reference: &Bound<'py, PyAny>,
    noise_std: &Bound<'py, PyAny>,
    seeds: &Bound<'py, PyAny>,
    x0: Option<&Bound<'py, PyAny>>,
    substeps: Option<&Bound<'py, PyAny>>,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let seeds = seeds
        .try_iter()
        .map_err(|_| PyTypeError::new_err("seeds: expected an iterable of integers"))?
        .map(|s| int_arg(&s?, "seeds", 0, u64::MAX))
        .collect::<PyResult<Vec<u64>>>()?;
    let substeps = opt_int_arg(substeps, "substeps", 1, MAX_SUBSTEPS)?.unwrap_or(10) as usize;
    let threads = opt_int_arg(threads, "threads", 1, MAX_THREADS)?.map(|t| t as usize);
    let ctrl = controller.borrow().inner.clone();
    let p = prepare(&controller.borrow(), reference, x0, None)?;
    let (nx, nu, ny) = (ctrl.nx(), ctrl.nu(), ctrl.ny());
    let (_, std) = table(noise_std, "noise_std", Some(p.steps), nx)?;
    let plant = plant.get().inner.clone();
    let logs = py
        .detach(|| {
            let spec = LoopSpec {
                plant: &plant,
                reference: &p.reference,
                steps: p.steps,
                x0: &p.x0,
                substeps,
            };
            match threads {
                None => core_many(&spec, &ctrl, &std, &seeds),
                Some(k) => match rayon::ThreadPoolBuilder::new().num_threads(k).build() {
                    Ok(pool) => pool.install(|| core_many(&spec, &ctrl, &std, &seeds)),
                    Err(_) => Err(crate::Error::Invalid {
                        name: "threads",
                        reason: "could not start the thread pool".into(),
                    }),
                },
            }
        })
        .map_err(to_py)?;
    logs.into_iter()
        .map(|l| log_to_dict(py, l, nx, nu, ny))
        .collect()
}

/// The exact measurement noise (T, nx) that `closed_loop` draws for `noise_std` (T, nx) and `seed`.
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
