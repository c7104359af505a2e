//! The pyo3 skin (feature `python`): `mpctune._core`. Every core error becomes a `ValueError`
//! subclass of its kind (`convert::to_py`); wrong argument types become `TypeError`.

#[macro_use]
mod params;
mod controller;
mod convert;
mod estimator;
mod model;
mod pickle;
mod simulate;
mod tuning;

use pyo3::prelude::*;

/// An empty function with `Controller.step`'s signature, so that `benches/compare.py` can
/// measure the binding's call overhead against it in the same run (issue 14). Hidden.
#[pyfunction]
#[pyo3(signature = (x, w, *, a=None, b=None, u_prev=None, prediction_error=None))]
fn _noop(
    x: &Bound<'_, PyAny>,
    w: &Bound<'_, PyAny>,
    a: Option<&Bound<'_, PyAny>>,
    b: Option<&Bound<'_, PyAny>>,
    u_prev: Option<&Bound<'_, PyAny>>,
    prediction_error: Option<&Bound<'_, PyAny>>,
) {
    let _ = (x, w, a, b, u_prev, prediction_error);
}

/// The compiled core of mpctune.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<controller::PyController>()?;
    m.add_class::<estimator::PyKalmanFilter>()?;
    m.add_class::<model::PyLinearModel>()?;
    m.add_class::<model::PyMovingSlide>()?;
    m.add_class::<tuning::PyCovarianceTuning>()?;
    m.add_function(wrap_pyfunction!(tuning::calibrate_phi, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::closed_loop, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::closed_loop_many, m)?)?;
    m.add_function(wrap_pyfunction!(simulate::measurement_noise, m)?)?;
    m.add_function(wrap_pyfunction!(_noop, m)?)?;
    m.add("MpctuneError", m.py().get_type::<convert::MpctuneError>())?;
    m.add("ShapeError", m.py().get_type::<convert::ShapeError>())?;
    m.add(
        "NumericalError",
        m.py().get_type::<convert::NumericalError>(),
    )?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("DISPERSION_FLOOR", crate::mpc::tuning::DISPERSION_FLOOR)?;
    m.add("MAX_EXPONENT", crate::mpc::tuning::MAX_EXPONENT)?;
    m.add(
        "DEFAULT_POWER_EXPONENT",
        crate::mpc::tuning::DEFAULT_POWER_EXPONENT,
    )?;
    m.add("SYM_TOL", crate::mpc::weights::SYM_TOL)?;
    m.add(
        "MAX_STAGE_CONDITION",
        crate::mpc::solve::riccati::MAX_STAGE_CONDITION,
    )?;
    m.add(
        "MAX_QP_ITER_PER_VARIABLE",
        crate::mpc::controller::MAX_QP_ITER_PER_VARIABLE,
    )?;
    m.add("SYMMETRY_TOL", crate::mpc::estimate::SYMMETRY_TOL)?;
    m.add("TARGET_RANK_TOL", crate::mpc::targets::TARGET_RANK_TOL)?;
    m.add("SOFT_WEIGHT", crate::mpc::controller::SOFT_WEIGHT)?;
    m.add(
        "DISTURBANCE_RANK_TOL",
        crate::mpc::estimate::DISTURBANCE_RANK_TOL,
    )?;
    let [x, y, psi] = crate::robot::params::WORKSPACE;
    m.add("WORKSPACE", (x, y, psi))?;
    m.add("REACH_MARGIN", crate::robot::params::REACH_MARGIN)?;
    m.add("MAX_LENGTH", crate::robot::params::MAX_LENGTH)?;
    let [s1, s2, s3, s4] = crate::robot::params::BRANCH;
    m.add("BRANCH", (s1, s2, s3, s4))?;
    m.add(
        "MAX_WORKSPACE_ELEMENTS",
        crate::mpc::controller::MAX_WORKSPACE_ELEMENTS,
    )?;
    m.add("MAX_MODEL_DIM", convert::MAX_MODEL_DIM)?;
    m.add("MAX_SUBSTEPS", convert::MAX_SUBSTEPS)?;
    m.add("DEFAULT_SUBSTEPS", model::DEFAULT_SUBSTEPS)?;
    m.add("MAX_THREADS", convert::MAX_THREADS)?;
    m.add("FORMAT_VERSION", pickle::FORMAT_VERSION)?;
    Ok(())
}
