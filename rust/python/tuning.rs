//! `mpctune.CovarianceTuning` and `mpctune.calibrate_phi`.

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyType};

use super::convert::{mat_any, to_py, MpctuneError};
use super::model::{opt_real_arg, read_only_mapping};
use super::pickle::{field, open, payload, restoring};
use crate::mpc::tuning::{
    calibrate_phi as core_calibrate_phi, forgetting_from_half_time, CovarianceTuning, Law,
    DEFAULT_POWER_EXPONENT,
};

/// Parameters of the on-line tuning of `Qy` (DESIGN §2.6, §2.8).
///
/// The filter `C̃_k = λ C̃_{k−1} + (1 − λ) φ e_k e_kᵀ` (`λ_a` instead of `λ` when
/// `φ‖e_k‖² > tr C̃_{k−1}`), started at `C̃_0 = d₀ I`, and the weight
/// `Qy = q₀ V clip(Λ, min_dispersion, max_dispersion)^{−p} Vᵀ` for `C̃ = V Λ Vᵀ`
/// (`p = 1, q₀ = 1`: the paper's `Qy = C̃⁻¹`). Immutable; `replace` gives a modified copy.
///
/// Choosing the numbers (tutorial "Choosing λ, φ and the initial dispersion"):
///
/// * `phi`: `ny / mean(eᵀe)` of nominal prediction errors (:func:`calibrate_phi`), so that
///   `C̃ ≈ I` in calm operation and `Qy` sits at `q₀`; about `1/σ²` for sensor noise σ.
/// * `forgetting` / `half_time`: a sample's weight in `C̃` halves every `ℓ½` steps
///   (`λ = 2^{−1/ℓ½}`). Short: `Qy` follows the errors within a few samples; long: smoother,
///   later. Paper: `λ = 0.93` (`ℓ½ ≈ 9.55`); recommended: `ℓ½ = 1`.
/// * `initial_dispersion` `d₀`: the start `C̃_0 = d₀ I`; `Qy` starts at `q₀ d₀^{−p}`
///   and rises, doubling (for `p = 1`) every half-time while the errors are small.
/// * `law`, `exponent`, `level`, `min_dispersion`: the recommended set-up
///   (:meth:`from_errors`) is `law="power"`, `p = 1/8`, `min_dispersion = 1` (the weight
///   only ever falls below `q₀`) and `q₀` at the knee of a fixed-weight front.
///
/// Every value left out (or ``None``) takes its default from ``CovarianceTuning.DEFAULTS``,
/// the core's ``CovarianceTuning::default()``.
///
/// Parameters
/// ----------
/// forgetting : float, optional
///     `λ` in (0, 1); default 0.93 unless `half_time` is given.
/// half_time : float, optional
///     `ℓ½ > 0` [steps], instead of `forgetting` (at most one of the two).
/// phi : float
///     `φ > 0`, the scale of the raw estimate `φ e eᵀ` (default 1).
/// initial_dispersion : float
///     `d₀ > 0` (default 100, the paper's).
/// law : {"precision", "factor", "power"}
///     `p = 1` (`Qy = C̃⁻¹`, eq. 17), `p = 2` (`C̃⁻¹` as the square-root weight) or
///     `p = exponent`.
/// min_dispersion, max_dispersion : float
///     Clamp of the eigenvalues of `C̃` when `Qy` is formed (the filter state is not
///     altered); defaults `1e-9` and `inf`.
/// exponent : float, optional
///     `p > 0` of the `"power"` law (default 0.5); the other laws fix it.
/// level : float
///     `q₀ > 0`: the tuned `Qy` at `C̃ = I` (default 1).
/// attack, attack_half_time : float, optional
///     `λ_a` or its half-time, used when a sample exceeds the estimate; default `λ`
///     (the paper's symmetric filter).
///
/// Raises
/// ------
/// ValueError
///     A value out of range, both `forgetting` and `half_time` (or both attack forms),
///     an unknown `law`, or `exponent` with a law other than `"power"`; the message
///     names the argument.
/// TypeError
///     A non-numeric value.
///
/// Examples
/// --------
/// >>> import mpctune as mt
/// >>> t = mt.CovarianceTuning(half_time=9.55, phi=1e4)
/// >>> round(t.forgetting, 4), t.law, t.exponent, t.initial_dispersion
/// (0.93, 'precision', 1.0, 100.0)
/// >>> t.replace(law="power", exponent=0.25, level=0.02).level
/// 0.02
/// >>> mt.CovarianceTuning(forgetting=0.9, half_time=3)
/// Traceback (most recent call last):
/// ...
/// mpctune.MpctuneError: forgetting: give forgetting or half_time, not both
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

/// `λ` from `forgetting` or `half_time` (at most one; `default` with neither).
fn forgetting_arg(
    forgetting: Option<f64>,
    half_time: Option<f64>,
    names: (&str, &str),
    default: f64,
) -> PyResult<f64> {
    match (forgetting, half_time) {
        (Some(_), Some(_)) => Err(MpctuneError::new_err(format!(
            "{}: give {} or {}, not both",
            names.0, names.0, names.1
        ))),
        (Some(f), None) => Ok(f),
        (None, Some(h)) => {
            let lam = forgetting_from_half_time(h).map_err(|e| match e {
                crate::Error::Invalid { reason, .. } => {
                    MpctuneError::new_err(format!("{}: {reason}", names.1))
                }
                other => to_py(other),
            })?;
            if lam > 0.0 && lam < 1.0 {
                Ok(lam)
            } else {
                // ℓ½ so small or large that λ rounds to 0 or 1
                Err(MpctuneError::new_err(format!(
                    "{}: gives forgetting {lam} outside (0, 1)",
                    names.1
                )))
            }
        }
        (None, None) => Ok(default),
    }
}

impl PyCovarianceTuning {
    /// The constructor's work on converted arguments (`None`: the core's default).
    fn build(
        forgetting: Option<f64>,
        half_time: Option<f64>,
        phi: Option<f64>,
        initial_dispersion: Option<f64>,
        law: Option<&str>,
        min_dispersion: Option<f64>,
        exponent: Option<f64>,
        level: Option<f64>,
        max_dispersion: Option<f64>,
        attack: Option<f64>,
        attack_half_time: Option<f64>,
    ) -> PyResult<Self> {
        // every value left out comes from the core's `CovarianceTuning::default()`
        let d = CovarianceTuning::default();
        let lam = forgetting_arg(
            forgetting,
            half_time,
            ("forgetting", "half_time"),
            d.forgetting,
        )?;
        let attack = match (attack, attack_half_time) {
            (None, None) => None,
            (a, h) => Some(forgetting_arg(a, h, ("attack", "attack_half_time"), lam)?),
        };
        let law = match law {
            Some(name) => Law::parse(name).map_err(to_py)?,
            None => d.law,
        };
        let exponent = match (exponent, law.fixed_exponent()) {
            (Some(p), _) => p,
            (None, Some(p)) => p,
            (None, None) => DEFAULT_POWER_EXPONENT,
        };
        let inner = CovarianceTuning {
            forgetting: lam,
            phi: phi.unwrap_or(d.phi),
            initial_dispersion: initial_dispersion.unwrap_or(d.initial_dispersion),
            law,
            min_dispersion: min_dispersion.unwrap_or(d.min_dispersion),
            exponent,
            level: level.unwrap_or(d.level),
            max_dispersion: max_dispersion.unwrap_or(d.max_dispersion),
            attack,
        }
        .validated()
        .map_err(to_py)?;
        Ok(Self { inner })
    }
}

/// The constructor's numeric keywords, in the order [`real_args`] takes and returns them.
const REAL_KEYWORDS: [&str; 10] = [
    "forgetting",
    "half_time",
    "phi",
    "initial_dispersion",
    "min_dispersion",
    "exponent",
    "level",
    "max_dispersion",
    "attack",
    "attack_half_time",
];

/// The numeric keywords (in [`REAL_KEYWORDS`] order) through [`opt_real_arg`]: a bool or a
/// non-number is a `TypeError` naming the argument, as in the twin.
fn real_args(args: [Option<&Bound<'_, PyAny>>; 10]) -> PyResult<[Option<f64>; 10]> {
    let mut out = [None; 10];
    for ((slot, arg), name) in out.iter_mut().zip(args).zip(REAL_KEYWORDS) {
        *slot = opt_real_arg(arg, name)?;
    }
    Ok(out)
}

#[pymethods]
impl PyCovarianceTuning {
    #[new]
    #[pyo3(signature = (forgetting=None, *, half_time=None, phi=None, initial_dispersion=None, law=None, min_dispersion=None, exponent=None, level=None, max_dispersion=None, attack=None, attack_half_time=None))]
    fn new(
        forgetting: Option<&Bound<'_, PyAny>>,
        half_time: Option<&Bound<'_, PyAny>>,
        phi: Option<&Bound<'_, PyAny>>,
        initial_dispersion: Option<&Bound<'_, PyAny>>,
        law: Option<&str>,
        min_dispersion: Option<&Bound<'_, PyAny>>,
        exponent: Option<&Bound<'_, PyAny>>,
        level: Option<&Bound<'_, PyAny>>,
        max_dispersion: Option<&Bound<'_, PyAny>>,
        attack: Option<&Bound<'_, PyAny>>,
        attack_half_time: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let [forgetting, half_time, phi, initial_dispersion, min_dispersion, exponent, level, max_dispersion, attack, attack_half_time] =
            real_args([
                forgetting,
                half_time,
                phi,
                initial_dispersion,
                min_dispersion,
                exponent,
                level,
                max_dispersion,
                attack,
                attack_half_time,
            ])?;
        Self::build(
            forgetting,
            half_time,
            phi,
            initial_dispersion,
            law,
            min_dispersion,
            exponent,
            level,
            max_dispersion,
            attack,
            attack_half_time,
        )
    }

    /// The values a tuning takes when they are left out: `CovarianceTuning::default()` of the
    /// core (the paper's set-up), as a read-only mapping.
    #[classattr]
    #[allow(non_snake_case)]
    fn DEFAULTS(py: Python<'_>) -> PyResult<Py<PyAny>> {
        let t = CovarianceTuning::default();
        let d = PyDict::new(py);
        d.set_item("forgetting", t.forgetting)?;
        d.set_item("phi", t.phi)?;
        d.set_item("initial_dispersion", t.initial_dispersion)?;
        d.set_item("law", t.law.name())?;
        d.set_item("min_dispersion", t.min_dispersion)?;
        d.set_item("power_exponent", DEFAULT_POWER_EXPONENT)?;
        d.set_item("level", t.level)?;
        d.set_item("max_dispersion", t.max_dispersion)?;
        read_only_mapping(py, d)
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
    /// `"precision"`, `"factor"` or `"power"`.
    #[getter]
    fn law(&self) -> &'static str {
        self.inner.law.name()
    }
    /// Eigenvalue floor of `C̃` when `Qy` is formed.
    #[getter]
    fn min_dispersion(&self) -> f64 {
        self.inner.min_dispersion
    }
    /// Exponent `p` of `Qy = q₀ C̃^{-p}` (1 precision, 2 factor).
    #[getter]
    fn exponent(&self) -> f64 {
        self.inner.exponent
    }
    /// Level `q₀`: the tuned `Qy` at `C̃ = I`.
    #[getter]
    fn level(&self) -> f64 {
        self.inner.level
    }
    /// Eigenvalue ceiling of `C̃` when `Qy` is formed (`inf`: none).
    #[getter]
    fn max_dispersion(&self) -> f64 {
        self.inner.max_dispersion
    }
    /// Forgetting `λ_a` used when the new sample exceeds the estimate (`φ‖e‖² > tr C̃`);
    /// `λ` unless one was given.
    #[getter]
    fn attack(&self) -> f64 {
        self.inner.attack_forgetting()
    }
    /// Half-time of the attack, `−ln 2 / ln λ_a` [steps].
    #[getter]
    fn attack_half_time(&self) -> f64 {
        -std::f64::consts::LN_2 / self.inner.attack_forgetting().ln()
    }

    /// A copy with some fields replaced (same keywords as the constructor).
    #[pyo3(signature = (*, forgetting=None, half_time=None, phi=None, initial_dispersion=None, law=None, min_dispersion=None, exponent=None, level=None, max_dispersion=None, attack=None, attack_half_time=None))]
    fn replace(
        &self,
        forgetting: Option<&Bound<'_, PyAny>>,
        half_time: Option<&Bound<'_, PyAny>>,
        phi: Option<&Bound<'_, PyAny>>,
        initial_dispersion: Option<&Bound<'_, PyAny>>,
        law: Option<&str>,
        min_dispersion: Option<&Bound<'_, PyAny>>,
        exponent: Option<&Bound<'_, PyAny>>,
        level: Option<&Bound<'_, PyAny>>,
        max_dispersion: Option<&Bound<'_, PyAny>>,
        attack: Option<&Bound<'_, PyAny>>,
        attack_half_time: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let [forgetting, half_time, phi, initial_dispersion, min_dispersion, exponent, level, max_dispersion, attack, attack_half_time] =
            real_args([
                forgetting,
                half_time,
                phi,
                initial_dispersion,
                min_dispersion,
                exponent,
                level,
                max_dispersion,
                attack,
                attack_half_time,
            ])?;
        let t = &self.inner;
        let (f, h) = match (forgetting, half_time) {
            (None, None) => (Some(t.forgetting), None),
            other => other,
        };
        // No attack given follows a new λ; an explicit one is kept.
        let (a, ah) = match (attack, attack_half_time) {
            (None, None) => (t.attack, None),
            other => other,
        };
        let new_law = law.unwrap_or(t.law.name());
        // A law change resets the exponent to that law's unless one is given.
        let exponent = exponent.or((new_law == t.law.name()).then_some(t.exponent));
        Self::build(
            f,
            h,
            phi.or(Some(t.phi)),
            initial_dispersion.or(Some(t.initial_dispersion)),
            Some(new_law),
            min_dispersion.or(Some(t.min_dispersion)),
            exponent,
            level.or(Some(t.level)),
            max_dispersion.or(Some(t.max_dispersion)),
            a,
            ah,
        )
    }

    /// The recommended tuning from nominal prediction errors.
    ///
    /// `φ` from the errors, the level `q₀` from an internal fixed-weight sweep of the loop the
    /// user will run (about 24 weights × 3 seeds of closed loops of the `controller=` prototype,
    /// or the keyword form's, on its model as the plant, on `reference`, with `noise_std`, and
    /// through `estimator=` if given), and the power law `p = 1/8` with a one-step half-time
    /// around it. Give `level=` to skip the sweep. Parameters, returns and errors: see
    /// :func:`mpctune.autosetup.from_errors`.
    ///
    /// Examples
    /// --------
    /// >>> import numpy as np
    /// >>> import mpctune as mt
    /// >>> e = np.random.default_rng(0).normal(0, 1e-3, (500, 2))
    /// >>> t = mt.CovarianceTuning.from_errors(e, level=0.05)
    /// >>> t.law, t.exponent, t.half_time, t.level
    /// ('power', 0.125, 1.0, 0.05)
    #[staticmethod]
    #[pyo3(signature = (errors, **kwargs))]
    fn from_errors<'py>(
        py: Python<'py>,
        errors: &Bound<'py, PyAny>,
        kwargs: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        py.import("mpctune.autosetup")?
            .getattr("from_errors")?
            .call((errors,), kwargs)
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
        if t.law == Law::Power {
            d.set_item("exponent", t.exponent)?;
        }
        if t.level != 1.0 {
            d.set_item("level", t.level)?;
        }
        if t.max_dispersion.is_finite() {
            d.set_item("max_dispersion", t.max_dispersion)?;
        }
        if let Some(a) = t.attack {
            d.set_item("attack", a)?;
        }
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

/// The scale `φ = ny / mean_k(e_kᵀ e_k)` from nominal prediction errors.
///
/// With this `φ` the filtered covariance `C̃` has mean trace `ny` on errors like these, so
/// that the tuned `Qy` sits at its nominal level in calm operation (DESIGN §2.6). Record the
/// errors with a fixed weight and nominal noise only (e.g. a log's `"prediction_error"`, the
/// start-up dropped).
///
/// Parameters
/// ----------
/// errors : array_like, shape (M, ny)
///     One-step prediction errors `e_k`.
///
/// Returns
/// -------
/// float
///
/// Raises
/// ------
/// ValueError
///     `errors` empty, not 2-D, non-finite, or all zero, naming `errors`.
///
/// Examples
/// --------
/// >>> import numpy as np
/// >>> import mpctune as mt
/// >>> e = np.array([[0.01, 0.0], [0.0, 0.02], [0.01, 0.02]])
/// >>> mt.calibrate_phi(e)  # ny / mean(eᵀe) = 2 / mean(1e-4, 4e-4, 5e-4)
/// 6000.0
#[pyfunction]
pub fn calibrate_phi(errors: &Bound<'_, PyAny>) -> PyResult<f64> {
    let e = mat_any(errors, "errors")?;
    core_calibrate_phi(e.as_ref()).map_err(to_py)
}
