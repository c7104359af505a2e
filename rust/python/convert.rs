//! NumPy ⇄ core conversion at the boundary: float64 arrays in any memory order, shapes checked,
//! errors naming the argument.

use faer::{Mat, MatMut};
use numpy::{PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;

use crate::error::Error;

pyo3::create_exception!(
    mpctune,
    MpctuneError,
    PyValueError,
    "Base class of the errors mpctune raises for a rejected call (a ``ValueError``)."
);
pyo3::create_exception!(
    mpctune,
    ShapeError,
    MpctuneError,
    "An array argument has the wrong shape."
);
pyo3::create_exception!(
    mpctune,
    NumericalError,
    MpctuneError,
    "A numerical failure: a singular, ill-conditioned or non-finite intermediate result."
);

/// Maps a core error to the Python class of its kind ([`Error::root`]), with the core's message:
/// `Shape` → `ShapeError`, `Numerical` → `NumericalError`, every other kind → `MpctuneError`.
/// A Python exception raised in a Python model or plant ([`Error::External`]) is raised again
/// as it was; inside a closed loop, one of mpctune's own classes gets the `"{stage}: step {k}
/// failed: "` prefix (same class, the original as `__cause__`), any other keeps its message
/// and gets that context as a note.
pub(crate) fn to_py(err: Error) -> PyErr {
    if let Error::External(ext) = err.root() {
        if let Some(py_err) = ext.0.downcast_ref::<PyErr>() {
            return Python::attach(|py| {
                let original = py_err.clone_ref(py);
                let Error::AtStep { stage, step, .. } = &err else {
                    return original;
                };
                let context = format!("{stage}: step {step} failed");
                if original.is_instance_of::<MpctuneError>(py) {
                    let text = format!("{context}: {}", original.value(py));
                    match original.get_type(py).call1((text,)) {
                        Ok(v) => {
                            let e = PyErr::from_value(v);
                            e.set_cause(py, Some(original));
                            e
                        }
                        Err(_) => original,
                    }
                } else {
                    add_note(py, &original, context);
                    original
                }
            });
        }
    }
    let msg = err.to_string();
    match err.root() {
        Error::Shape { .. } => ShapeError::new_err(msg),
        Error::Numerical { .. } => NumericalError::new_err(msg),
        _ => MpctuneError::new_err(msg),
    }
}

/// `exc.add_note(note)` (PEP 678). Called through the object: the stable ABI of CPython 3.10
/// (the wheel's `abi3-py310`) has no `PyErr::add_note`, and 3.10's exceptions no `add_note`
/// method; there the note is appended to `__notes__` by hand, which is what `add_note` does.
fn add_note(py: Python<'_>, err: &PyErr, note: String) {
    let value = err.value(py);
    if value.hasattr("add_note").unwrap_or(false) {
        let _ = value.call_method1("add_note", (note,));
        return;
    }
    let notes = match value.getattr("__notes__") {
        Ok(n) => n,
        Err(_) => pyo3::types::PyList::empty(py).into_any(),
    };
    if notes.call_method1("append", (note,)).is_ok() {
        let _ = value.setattr("__notes__", notes);
    }
}

/// `(3, 4)` / `(3,)` formatting of a shape.
pub(crate) fn fmt_shape(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn shape_error(name: &str, expected: &str, found: &[usize]) -> PyErr {
    ShapeError::new_err(format!(
        "{name}: expected {expected} but found {}",
        fmt_shape(found)
    ))
}

static ASARRAY: PyOnceLock<Py<PyAny>> = PyOnceLock::new();

/// Any real array-like as a read-only float64 NumPy array; other input is a `TypeError`.
pub(crate) fn as_f64<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        return Ok(a.readonly());
    }
    let py = obj.py();
    let asarray = ASARRAY.get_or_try_init(py, || -> PyResult<Py<PyAny>> {
        Ok(py.import("numpy")?.getattr("asarray")?.unbind())
    })?;
    let arr = asarray.bind(py).call1((obj,)).map_err(|_| {
        PyTypeError::new_err(format!(
            "{name}: expected a real array, found {}",
            type_name(obj)
        ))
    })?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "b" | "i" | "u" | "f") {
        let dt = arr.getattr("dtype")?.str()?.to_string();
        return Err(PyTypeError::new_err(format!(
            "{name}: expected a real (float64) array, found dtype {dt}"
        )));
    }
    let arr = arr.call_method1("astype", ("float64",))?;
    Ok(arr.cast_into::<PyArrayDyn<f64>>()?.readonly())
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into())
}

/// Calls `f` with the shape and the values (row-major) of `obj` when it is an aligned,
/// C-contiguous float64 NumPy array, reading it in place without numpy's borrow tracking (the
/// common case of a step, and the cheapest read); `None` for anything else, which takes the
/// general path ([`as_f64`]) and gets its checks and errors there.
pub(crate) fn with_c_f64<R>(
    obj: &Bound<'_, PyAny>,
    f: impl FnOnce(&[usize], &[f64]) -> R,
) -> Option<R> {
    use numpy::PyUntypedArrayMethods;
    let arr = obj.cast::<PyArrayDyn<f64>>().ok()?;
    if !arr.is_c_contiguous() {
        return None;
    }
    // SAFETY: `as_slice` checks alignment and contiguity. The data is only read, by `f`, which
    // copies it out before anything else runs: the GIL is held and no Python code (nor any
    // other Rust borrow of the array) runs meanwhile, so nothing modifies or mutably aliases it.
    let data = unsafe { arr.as_slice() }.ok()?;
    Some(f(arr.shape(), data))
}

/// Copies a `(n,)` array into `out`.
pub(crate) fn read_vec(obj: &Bound<'_, PyAny>, name: &str, out: &mut [f64]) -> PyResult<()> {
    let fast = with_c_f64(obj, |shape, data| {
        let fits = shape == [out.len()];
        if fits {
            out.copy_from_slice(data);
        }
        fits
    });
    if fast == Some(true) {
        return Ok(());
    }
    let arr = as_f64(obj, name)?;
    let view = arr.as_array();
    if view.shape() != [out.len()] {
        return Err(shape_error(name, &fmt_shape(&[out.len()]), view.shape()));
    }
    for (o, v) in out.iter_mut().zip(view.iter()) {
        *o = *v;
    }
    Ok(())
}

/// A 1-D float array as a `Vec` of any length (the core checks it), a `ShapeError` naming
/// `name` otherwise.
pub(crate) fn flat_of(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    let arr = as_f64(obj, name)?;
    let v = arr.as_array();
    if v.ndim() != 1 {
        return Err(ShapeError::new_err(format!(
            "{name}: expected a 1-D array but found {}",
            fmt_shape(v.shape())
        )));
    }
    Ok(v.iter().copied().collect())
}

/// A `(n,)` array as a `Vec`.
pub(crate) fn vec_of(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<f64>> {
    let mut v = vec![0.0; n];
    read_vec(obj, name, &mut v)?;
    Ok(v)
}

/// Copies an `(r, c)` array into `out`.
pub(crate) fn read_mat(
    obj: &Bound<'_, PyAny>,
    name: &str,
    mut out: MatMut<'_, f64>,
) -> PyResult<()> {
    let arr = as_f64(obj, name)?;
    let view = arr.as_array();
    let (r, c) = (out.nrows(), out.ncols());
    if view.shape() != [r, c] {
        return Err(shape_error(name, &fmt_shape(&[r, c]), view.shape()));
    }
    for i in 0..r {
        for j in 0..c {
            out[(i, j)] = view[[i, j]];
        }
    }
    Ok(())
}

/// Any 2-D array as a `Mat`.
pub(crate) fn mat_any(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Mat<f64>> {
    let arr = as_f64(obj, name)?;
    let view = arr.as_array();
    if view.ndim() != 2 {
        return Err(shape_error(name, "a 2-D array", view.shape()));
    }
    let (r, c) = (view.shape()[0], view.shape()[1]);
    Ok(Mat::from_fn(r, c, |i, j| view[[i, j]]))
}

/// A core matrix as a new `(r, c)` NumPy array.
pub(crate) fn mat_to_py<'py>(
    py: Python<'py>,
    m: faer::MatRef<'_, f64>,
) -> Bound<'py, numpy::PyArray2<f64>> {
    let (r, c) = (m.nrows(), m.ncols());
    let arr = numpy::ndarray::Array2::from_shape_fn((r, c), |(i, j)| m[(i, j)]);
    numpy::PyArray2::from_owned_array(py, arr)
}

/// A flat step-major buffer as a new `(rows, cols)` NumPy array.
pub(crate) fn flat_to_py<'py>(
    py: Python<'py>,
    v: &[f64],
    rows: usize,
    cols: usize,
) -> Bound<'py, numpy::PyArray2<f64>> {
    let arr = numpy::ndarray::Array2::from_shape_fn((rows, cols), |(i, j)| v[i * cols + j]);
    numpy::PyArray2::from_owned_array(py, arr)
}

/// Reads an optional limit: `None`, a scalar (broadcast) or an `(n,)` array.
pub(crate) fn limit_of(
    obj: Option<&Bound<'_, PyAny>>,
    name: &str,
    n: usize,
) -> PyResult<Option<Vec<f64>>> {
    let Some(obj) = obj else { return Ok(None) };
    if obj.is_none() {
        return Ok(None);
    }
    let arr = as_f64(obj, name)?;
    let view = arr.as_array();
    if view.ndim() == 0 {
        let v = *view.iter().next().unwrap_or(&f64::NAN);
        return Ok(Some(vec![v; n]));
    }
    if view.shape() != [n] {
        return Err(shape_error(
            name,
            &format!("a scalar or {}", fmt_shape(&[n])),
            view.shape(),
        ));
    }
    Ok(Some(view.iter().copied().collect()))
}

/// Largest `substeps` accepted for one RK4 sample.
pub(crate) const MAX_SUBSTEPS: u64 = 1 << 20;
/// Largest `nx` or `nu` accepted from a Python-protocol model (the workspace limit of the
/// core rejects most sizes near it anyway).
pub(crate) const MAX_MODEL_DIM: u64 = 1 << 16;
/// Largest thread count accepted by `closed_loop_many`.
pub(crate) const MAX_THREADS: u64 = 1024;

/// A Python integer (anything with `__index__`, not `bool`) in `min..=max`: `TypeError` for
/// other types, `MpctuneError` naming `name` when out of range, however large the integer.
pub(crate) fn int_arg(obj: &Bound<'_, PyAny>, name: &str, min: u64, max: u64) -> PyResult<u64> {
    use pyo3::types::{PyBool, PyInt};
    let not_int = || {
        PyTypeError::new_err(format!(
            "{name}: expected an integer, found {}",
            type_name(obj)
        ))
    };
    if obj.is_instance_of::<PyBool>() {
        return Err(not_int());
    }
    let index = if obj.is_instance_of::<PyInt>() {
        obj.clone()
    } else {
        obj.call_method0("__index__").map_err(|_| not_int())?
    };
    let out_of_range = || {
        MpctuneError::new_err(format!(
            "{name}: must be an integer in [{min}, {max}] but found {index}"
        ))
    };
    let v: i128 = index.extract().map_err(|_| out_of_range())?;
    if v < i128::from(min) || v > i128::from(max) {
        return Err(out_of_range());
    }
    Ok(v as u64)
}

/// [`int_arg`] for an optional argument: `None` stays `None`.
pub(crate) fn opt_int_arg(
    obj: Option<&Bound<'_, PyAny>>,
    name: &str,
    min: u64,
    max: u64,
) -> PyResult<Option<u64>> {
    match obj {
        Some(o) if !o.is_none() => int_arg(o, name, min, max).map(Some),
        _ => Ok(None),
    }
}
