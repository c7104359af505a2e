//! Pickling support shared by the classes: every `__reduce__` payload is a dict with the keys
//! `"format"` (the class, e.g. `"mpctune.Controller"`) and `"version"` ([`FORMAT_VERSION`]),
//! and a foreign or corrupt payload is a `ValueError` naming the class, never a panic.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Version of every pickled payload and checkpoint written by this build.
pub(crate) const FORMAT_VERSION: u32 = 1;

/// A new payload `{"format": format, "version": FORMAT_VERSION}`.
pub(crate) fn payload<'py>(py: Python<'py>, format: &str) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("format", format)?;
    d.set_item("version", FORMAT_VERSION)?;
    Ok(d)
}

/// `ValueError("cannot restore <format>: <why>")`.
pub(crate) fn corrupt(format: &str, why: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("cannot restore {format}: {why}"))
}

/// Checks that `obj` is a payload of `format` in a version this build reads.
pub(crate) fn open<'py>(obj: &Bound<'py, PyAny>, format: &str) -> PyResult<Bound<'py, PyDict>> {
    let d = obj
        .cast::<PyDict>()
        .map_err(|_| corrupt(format, "the pickled state is not a dict"))?;
    let found: Option<String> = d
        .get_item("format")?
        .and_then(|f| f.extract::<String>().ok());
    match found {
        Some(f) if f == format => {}
        Some(f) => return Err(corrupt(format, format!("the payload holds a {f:?}"))),
        None => return Err(corrupt(format, "the payload has no \"format\" string")),
    }
    let version: Option<i64> = d.get_item("version")?.and_then(|v| v.extract().ok());
    match version {
        Some(v) if v == i64::from(FORMAT_VERSION) => Ok(d.clone()),
        Some(v) => Err(corrupt(
            format,
            format!("format version {v} is not {FORMAT_VERSION} (written by another mpctune?)"),
        )),
        None => Err(corrupt(format, "the payload has no integer \"version\"")),
    }
}

/// The value under `key`, or a `ValueError` naming it.
pub(crate) fn field<'py>(
    d: &Bound<'py, PyDict>,
    format: &str,
    key: &str,
) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .ok_or_else(|| corrupt(format, format!("the payload has no {key:?}")))
}

/// Runs `f` and turns any error it raises into a `ValueError` naming the format.
pub(crate) fn restoring<T>(
    py: Python<'_>,
    format: &str,
    f: impl FnOnce() -> PyResult<T>,
) -> PyResult<T> {
    f().map_err(|e| {
        let msg = e.value(py).to_string();
        if e.is_instance_of::<PyValueError>(py) && msg.starts_with("cannot restore") {
            e
        } else {
            corrupt(format, msg)
        }
    })
}
