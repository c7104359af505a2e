//! `mpctune.CovarianceTuning` and `mpctune.calibrate_phi`.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyType};

use super::convert::{mat_any, to_py};
use super::pickle::{field, open, payload, restoring};
use crate::tuning::{
    calibrate_phi as core_calibrate_phi, forgetting_from_half_time, CovarianceTuning, Law,
};

/// Parameters of the on-line tuning of `Qy` (DESIGN §2.6).
#[pyclass(
    name = "CovarianceTuning",
    module = "mpctune",
    frozen,
    eq,
    from_py_object
)]
#[derive(Clone, PartialEq)]
pub struct PyCovarianceTuning {
    pub(crate) inner: CovarianceTuning,
}

#[pymethods]
impl PyCovarianceTuning {
    #[new]
    #[pyo3(signature = (forgetting=None, *, half_time=None, phi=1.0, initial_dispersion=100.0, law="precision", min_dispersion=1e-9))]
    fn new(
        forgetting: Option<f64>,
        half_time: Option<f64>,
        phi: f64,
        initial_dispersion: f64,
        law: &str,
        min_dispersion: f64,
    ) -> PyResult<Self> {
        let lam = match (forgetting, half_time) {
            (Some(_), Some(_)) => {
                return Err(PyValueError::new_err(
                    "forgetting: give forgetting or half_time, not both",
                ))
            }
            (Some(f), None) => f,
            (None, Some(h)) => forgetting_from_half_time(h).map_err(to_py)?,
            (None, None) => 0.93,
        };
        let law = Law::parse(law).map_err(to_py)?;
        let inner = CovarianceTuning::new(lam, phi, initial_dispersion, law, min_dispersion)
            .map_err(to_py)?;
        Ok(Self { inner })
    }

    /// Forgetting factor `λ`.
    #[getter]
    fn forgetting(&self) -> f64 {
        self.inner.forgetting
    }
    /// Half-time `ℓ½ = −ln 2 / ln λ` [steps].
    #[getter]
    fn half_time(&self) -> f64 {
        self.inner.half_time()
    }
    /// Scale `φ` of the raw estimate.
    #[getter]
    fn phi(&self) -> f64 {
        self.inner.phi
    }
    /// Initial dispersion `d₀` of `C̃_0 = d₀ I`.
    #[getter]
    fn initial_dispersion(&self) -> f64 {
        self.inner.initial_dispersion
    }
    /// `"precision"` or `"factor"`.
    #[getter]
    fn law(&self) -> &'static str {
        self.inner.law.name()
    }
    /// Eigenvalue floor of `C̃` when `Qy` is formed.
    #[getter]
    fn min_dispersion(&self) -> f64 {
        self.inner.min_dispersion
    }

    /// A copy with some fields replaced (same keywords as the constructor).
    #[pyo3(signature = (*, forgetting=None, half_time=None, phi=None, initial_dispersion=None, law=None, min_dispersion=None))]
    fn replace(
        &self,
        forgetting: Option<f64>,
        half_time: Option<f64>,
        phi: Option<f64>,
        initial_dispersion: Option<f64>,
        law: Option<&str>,
        min_dispersion: Option<f64>,
    ) -> PyResult<Self> {
        let (f, h) = match (forgetting, half_time) {
            (None, None) => (Some(self.inner.forgetting), None),
            other => other,
        };
        Self::new(
            f,
            h,
            phi.unwrap_or(self.inner.phi),
            initial_dispersion.unwrap_or(self.inner.initial_dispersion),
            law.unwrap_or(self.inner.law.name()),
            min_dispersion.unwrap_or(self.inner.min_dispersion),
        )
    }

    /// The constructor's keyword arguments that rebuild these parameters: the one list used by
    /// pickling and `repr` (a new constructor argument is added here only).
    fn _params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let t = &self.inner;
        let d = PyDict::new(py);
        d.set_item("forgetting", t.forgetting)?;
        d.set_item("phi", t.phi)?;
        d.set_item("initial_dispersion", t.initial_dispersion)?;
        d.set_item("law", t.law.name())?;
        d.set_item("min_dispersion", t.min_dispersion)?;
        Ok(d)
    }

    /// Pickle support: `(CovarianceTuning._from_state, ({"format", "version", "params"},))`.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let d = payload(py, FORMAT)?;
        d.set_item("params", slf.get()._params(py)?)?;
        Ok((slf.get_type().getattr("_from_state")?, (d,)))
    }

    /// Parameters from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`.
    #[classmethod]
    fn _from_state<'py>(
        cls: &Bound<'py, PyType>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let d = open(state, FORMAT)?;
        restoring(cls.py(), FORMAT, || {
            let params = field(&d, FORMAT, "params")?;
            cls.call((), Some(params.cast::<PyDict>()?))
        })
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let mut parts = Vec::new();
        for (k, v) in self._params(py)?.iter() {
            parts.push(format!("{}={}", k.str()?, v.repr()?));
        }
        Ok(format!("CovarianceTuning({})", parts.join(", ")))
    }
}

/// The `format` of pickled `CovarianceTuning` parameters.
const FORMAT: &str = "mpctune.CovarianceTuning";

/// `φ = ny / mean_k(e_kᵀ e_k)` from a record of nominal prediction errors `errors` (M, ny).
#[pyfunction]
pub fn calibrate_phi(errors: &Bound<'_, PyAny>) -> PyResult<f64> {
    let e = mat_any(errors, "errors")?;
    core_calibrate_phi(e.as_ref()).map_err(to_py)
}
