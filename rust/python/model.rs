//! `mpctune.LinearModel` and `mpctune.MovingSlide`: the models a `Controller` uses natively.

use faer::{Mat, MatMut};
use nalgebra::{SMatrix, Vector3, Vector4, Vector6};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyTuple, PyType};

use super::convert::{
    as_f64, fmt_shape, int_arg, mat_any, mat_to_py, opt_int_arg, read_mat, to_py, vec_of,
    NumericalError, MAX_MODEL_DIM, MAX_SUBSTEPS,
};
use super::pickle::{field, open, payload, restoring};
use crate::error::ExternalError;
use crate::models::AnyModel;
use crate::mpc::model::{check_finite_mat, LinearModel, Model};
use crate::robot::{MovingSlide, MovingSlideParams};

/// The core model of a Python model argument: the native `MovingSlide` and `LinearModel` by
/// value, any other object with `nx`, `nu`, `c` and `linearize(x, ts)` as a [`PyModel`]
/// behind [`AnyModel::Custom`]: the rules of `Controller(model, ...)`, shared by every class
/// that takes a model.
pub(crate) fn any_model_of(model: &Bound<'_, PyAny>) -> PyResult<AnyModel> {
    if let Ok(m) = model.cast::<PyMovingSlide>() {
        return Ok(AnyModel::MovingSlide(m.get().inner.clone()));
    }
    if let Ok(m) = model.cast::<PyLinearModel>() {
        return Ok(AnyModel::Linear(m.get().inner.clone()));
    }
    AnyModel::custom(PyModel::new(model)?).map_err(to_py)
}

/// A Python object with the model protocol (`nx`, `nu`, `c`, `linearize(x, ts)`, optional
/// `continuous = True`) as a core [`Model`]: `discretize` attaches to the interpreter, calls
/// `linearize`, checks what it returns and, for a continuous model, applies the zero-order
/// hold. A Python exception reaches the caller unchanged ([`crate::Error::External`]).
pub(crate) struct PyModel {
    obj: Py<PyAny>,
    nx: usize,
    nu: usize,
    c: Mat<f64>,
    /// `continuous is True`, read once at construction.
    continuous: bool,
}

impl PyModel {
    /// Reads the sizes, `C` and the `continuous` flag of `model`; a missing attribute is a
    /// `TypeError`.
    pub(crate) fn new(model: &Bound<'_, PyAny>) -> PyResult<Self> {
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
        // The bool `True` only: the robot classes have a method of that name (their
        // continuous-time linearisation), which must not count.
        let continuous = match model.getattr("continuous") {
            Ok(v) => v.is_instance_of::<PyBool>() && v.is_truthy()?,
            Err(_) => false,
        };
        Ok(Self {
            obj: model.clone().unbind(),
            nx,
            nu,
            c,
            continuous,
        })
    }

    /// `linearize(x, ts)` into `a`, `b`, discretised when continuous; errors as `PyErr`.
    fn linearize(
        &self,
        py: Python<'_>,
        x: &[f64],
        ts: f64,
        mut a: MatMut<'_, f64>,
        mut b: MatMut<'_, f64>,
    ) -> PyResult<()> {
        let pair = self
            .obj
            .bind(py)
            .call_method1("linearize", (PyArray1::from_slice(py, x), ts))?;
        let (pa, pb): (Bound<'_, PyAny>, Bound<'_, PyAny>) = pair.extract()?;
        read_mat(&pa, "model.linearize()[0]", a.as_mut())?;
        read_mat(&pb, "model.linearize()[1]", b.as_mut())?;
        if self.continuous {
            let ac = nalgebra::DMatrix::from_fn(a.nrows(), a.ncols(), |i, j| a[(i, j)]);
            let bc = nalgebra::DMatrix::from_fn(b.nrows(), b.ncols(), |i, j| b[(i, j)]);
            let (ad, bd) = crate::linalg::expm::zoh(&ac, &bc, ts);
            if !(ad.iter().all(|v| v.is_finite()) && bd.iter().all(|v| v.is_finite())) {
                return Err(NumericalError::new_err(
                    "model.linearize: the zero-order hold of the continuous (A_c, B_c) overflows at ts",
                ));
            }
            a.copy_from(faer::MatRef::from_column_major_slice(
                ad.as_slice(),
                ad.nrows(),
                ad.ncols(),
            ));
            b.copy_from(faer::MatRef::from_column_major_slice(
                bd.as_slice(),
                bd.nrows(),
                bd.ncols(),
            ));
        }
        Ok(())
    }
}

impl Model for PyModel {
    fn nx(&self) -> usize {
        self.nx
    }
    fn nu(&self) -> usize {
        self.nu
    }
    fn ny(&self) -> usize {
        self.c.nrows()
    }
    fn c(&self) -> Mat<f64> {
        self.c.clone()
    }
    fn discretize(
        &self,
        x: &[f64],
        ts: f64,
        mut a: MatMut<'_, f64>,
        mut b: MatMut<'_, f64>,
    ) -> crate::Result<()> {
        Python::attach(|py| self.linearize(py, x, ts, a.as_mut(), b.as_mut()))
            .map_err(|e| crate::Error::External(ExternalError::new(e)))?;
        // The messages of a caller's `a=`/`b=`: the matrices enter the step as those would.
        check_finite_mat("a", a.as_ref())?;
        check_finite_mat("b", b.as_ref())
    }
}

/// A fixed discrete model `x_{k+1} = A x_k + B u_k`, `y_k = C x_k`.
///
/// For a continuous model use :meth:`from_continuous` (exact zero-order hold) or, for a
/// python-control system, :meth:`from_control`. Any model works in :class:`Controller`; this
/// one is linearised for free (`linearize` returns `(A, B)`).
///
/// Parameters
/// ----------
/// a : array_like, shape (nx, nx)
///     `A`.
/// b : array_like, shape (nx, nu)
///     `B`.
/// c : array_like, shape (ny, nx)
///     `C` (no feedthrough: `D = 0`).
///
/// Raises
/// ------
/// ValueError
///     Shapes that do not fit together, or non-finite entries (:class:`ShapeError` for a
///     shape), naming `a`, `b` or `c`.
///
/// Examples
/// --------
/// >>> import mpctune as mt
/// >>> m = mt.LinearModel([[1, 0.1], [0, 1]], [[0.005], [0.1]], [[1, 0]])
/// >>> m, m.nx, m.nu, m.ny
/// (LinearModel(nx=2, nu=1, ny=1), 2, 1, 1)
/// >>> a, b = m.linearize()
/// >>> a.tolist()
/// [[1.0, 0.1], [0.0, 1.0]]
#[pyclass(name = "LinearModel", module = "mpctune", frozen, from_py_object)]
#[derive(Clone)]
pub struct PyLinearModel {
    pub(crate) inner: LinearModel,
}

#[pymethods]
impl PyLinearModel {
    #[new]
    fn new(a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>, c: &Bound<'_, PyAny>) -> PyResult<Self> {
        let inner = LinearModel::new(mat_any(a, "a")?, mat_any(b, "b")?, mat_any(c, "c")?)
            .map_err(to_py)?;
        Ok(Self { inner })
    }
    /// The exact zero-order-hold discretisation at `ts` of `ẋ = A_c x + B_c u`, `y = C x`.
    ///
    /// `[[A, B], [0, I]] = exp([[A_c, B_c], [0, 0]] ts)` by scaling and squaring (the
    /// robot's Padé `expm`, any size).
    ///
    /// Parameters
    /// ----------
    /// a : array_like, shape (nx, nx)
    ///     Continuous state matrix `A_c`.
    /// b : array_like, shape (nx, nu)
    ///     Continuous input matrix `B_c`.
    /// c : array_like, shape (ny, nx)
    ///     Output matrix `C`.
    /// ts : float
    ///     Sample time, positive and finite.
    ///
    /// Returns
    /// -------
    /// LinearModel
    ///     The discrete model `(A, B, C)`.
    ///
    /// Raises
    /// ------
    /// ValueError
    ///     Naming `a`, `b` or `c` on a wrong shape or non-finite entries; naming `ts` if it
    ///     is not positive and finite or the discrete matrices overflow.
    /// TypeError
    ///     If `ts` is not a real number.
    ///
    /// Examples
    /// --------
    /// A double integrator at `ts = 0.1`:
    ///
    /// >>> import mpctune as mt
    /// >>> m = mt.LinearModel.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0.1)
    /// >>> m.a.tolist(), m.b.round(6).tolist()
    /// ([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]])
    #[staticmethod]
    fn from_continuous(
        a: &Bound<'_, PyAny>,
        b: &Bound<'_, PyAny>,
        c: &Bound<'_, PyAny>,
        ts: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        let ts = real_arg(ts, "ts")?;
        let inner =
            LinearModel::from_continuous(mat_any(a, "a")?, mat_any(b, "b")?, mat_any(c, "c")?, ts)
                .map_err(to_py)?;
        Ok(Self { inner })
    }
    /// The model of a python-control `StateSpace`.
    ///
    /// A continuous system (`sys.dt == 0`) is discretised exactly at `ts` with
    /// `from_continuous`; a discrete one (`sys.dt > 0`) is taken as it is, and `dt=True`
    /// (sample time unspecified) needs `ts`. Implemented in `mpctune._control`.
    ///
    /// Parameters
    /// ----------
    /// sys : control.StateSpace
    ///     The system; `D` must be zero (the MPC model has no feedthrough: `y = C x`).
    /// ts : float, optional
    ///     Sample time: required for a continuous system or `dt=True`; for a discrete system
    ///     it must agree with `sys.dt`.
    ///
    /// Returns
    /// -------
    /// LinearModel
    ///     The discrete model.
    ///
    /// Raises
    /// ------
    /// TypeError
    ///     `sys` is not a `StateSpace` (a `TransferFunction`: convert it with
    ///     `control.ss(...)`), or `ts` is not a real number.
    /// ValueError
    ///     `D != 0`; `ts` missing, not positive and finite, or disagreeing with `sys.dt`.
    ///
    /// Examples
    /// --------
    /// >>> import control
    /// >>> import mpctune as mt
    /// >>> sys = control.ss([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], 0)
    /// >>> mt.LinearModel.from_control(sys, ts=0.1)
    /// LinearModel(nx=2, nu=1, ny=1)
    #[staticmethod]
    #[pyo3(signature = (sys, ts=None))]
    fn from_control<'py>(
        py: Python<'py>,
        sys: &Bound<'py, PyAny>,
        ts: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        py.import("mpctune._control")?
            .getattr("from_control")?
            .call1((sys, ts))
    }
    /// `A` (nx × nx).
    #[getter]
    fn a<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_to_py(py, self.inner.a())
    }
    /// `B` (nx × nu).
    #[getter]
    fn b<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_to_py(py, self.inner.b())
    }
    /// `C` (ny × nx).
    #[getter]
    fn c<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_to_py(py, self.inner.c().as_ref())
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
    /// `(A, B)`; `x` and `ts` are accepted for the model protocol and ignored.
    #[pyo3(signature = (x=None, ts=None))]
    fn linearize<'py>(
        &self,
        py: Python<'py>,
        x: Option<&Bound<'py, PyAny>>,
        ts: Option<f64>,
    ) -> (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>) {
        let _ = (x, ts);
        (mat_to_py(py, self.inner.a()), mat_to_py(py, self.inner.b()))
    }
    /// Pickle support: `(LinearModel._from_state, ({"format", "version", "a", "b", "c"},))`.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let me = slf.get();
        let d = payload(py, LINEAR)?;
        d.set_item("a", mat_to_py(py, me.inner.a()))?;
        d.set_item("b", mat_to_py(py, me.inner.b()))?;
        d.set_item("c", mat_to_py(py, me.inner.c().as_ref()))?;
        Ok((slf.get_type().getattr("_from_state")?, (d,)))
    }
    /// A model from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`.
    #[classmethod]
    fn _from_state<'py>(
        cls: &Bound<'py, PyType>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let d = open(state, LINEAR)?;
        restoring(cls.py(), LINEAR, || {
            cls.call1((
                field(&d, LINEAR, "a")?,
                field(&d, LINEAR, "b")?,
                field(&d, LINEAR, "c")?,
            ))
        })
    }
    fn __repr__(&self) -> String {
        format!(
            "LinearModel(nx={}, nu={}, ny={})",
            self.inner.nx(),
            self.inner.nu(),
            self.inner.ny()
        )
    }
}

/// A real Python number (not `bool`) as `f64`: `TypeError` naming the argument otherwise.
pub(crate) fn real_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    let not_real = || {
        PyTypeError::new_err(format!(
            "{name}: expected a real number but found {}",
            obj.get_type()
                .name()
                .map_or_else(|_| "?".to_string(), |n| n.to_string())
        ))
    };
    if obj.is_instance_of::<PyBool>() {
        return Err(not_real());
    }
    obj.extract::<f64>().map_err(|_| not_real())
}

/// An optional real argument: `None` (left out or passed as `None`), else [`real_arg`].
pub(crate) fn opt_real_arg(obj: Option<&Bound<'_, PyAny>>, name: &str) -> PyResult<Option<f64>> {
    match obj {
        Some(o) if !o.is_none() => real_arg(o, name).map(Some),
        _ => Ok(None),
    }
}

/// `d` as a read-only mapping (`types.MappingProxyType`), for the classes' `DEFAULTS`.
pub(crate) fn read_only_mapping(py: Python<'_>, d: Bound<'_, PyDict>) -> PyResult<Py<PyAny>> {
    let proxy = py
        .import("types")?
        .getattr("MappingProxyType")?
        .call1((d,))?;
    Ok(proxy.unbind())
}

/// RK4 sub-steps of `MovingSlide.simulate_step` when `substeps` is left out.
pub(crate) const DEFAULT_SUBSTEPS: u64 = 10;

/// The Moving-Slide planar parallel robot of DESIGN §3 (4 drives on two rails, 3 DOF).
///
/// State `x = (x, y, ψ, ẋ, ẏ, ψ̇)` of the platform, inputs the four slider forces [N],
/// outputs the pose `y = (x, y, ψ)` (`C = [I₃ 0]`). As a model it is re-linearised in Rust
/// every step (exact zero-order hold of the state-dependent `(A_c(x), B_c(x))`); as a plant
/// :meth:`simulate_step` integrates the nonlinear dynamics (RK4).
///
/// Every parameter left out (or `None`) takes its value from :attr:`MovingSlide.DEFAULTS`, the
/// core's `MovingSlideParams::default()` (the robot of DESIGN §3).
///
/// Parameters
/// ----------
/// rail_y : float, optional
///     Rail ordinate `Y` [m] (sliders 1, 2 at `+Y`, 3, 4 at `−Y`), in `(0, MAX_LENGTH]`.
/// joints : array_like, shape (4, 2), optional
///     Platform joints `r_i` in the platform frame [m], finite, within `±MAX_LENGTH`.
/// link_length : float, optional
///     Link length `L` [m], in `(0, MAX_LENGTH]`. Every link must reach its rail over the whole
///     `WORKSPACE` with the margin `√(L² − (P_iy − Y_i)²) ≥ REACH_MARGIN · L`.
/// platform_mass, platform_inertia : float, optional
///     [kg], [kg m²]; positive and finite.
/// slider_mass, slider_friction : float, optional
///     `m_s` [kg] (positive) and viscous friction `b` [N s/m] (`>= 0`) of each slider; finite.
/// force_limit : float, optional
///     Drive force limit [N], positive (`inf`: none). Used by the scenarios' saturation, not
///     by the dynamics.
///
/// Raises
/// ------
/// ValueError
///     A parameter out of range, or links too short to reach the rails (the message gives
///     the shortest length that works); the message names the argument.
/// TypeError
///     A parameter that is not a real number (``bool`` included).
///
/// Examples
/// --------
/// >>> import numpy as np
/// >>> import mpctune as mt
/// >>> robot = mt.MovingSlide()
/// >>> robot.nx, robot.nu, robot.ny, robot.inverse_kinematics(np.zeros(3)).shape
/// (6, 4, 3, (4,))
/// >>> a, b = robot.linearize(np.zeros(6), 0.02)
/// >>> a.shape, b.shape
/// ((6, 6), (6, 4))
/// >>> x1 = robot.simulate_step(np.zeros(6), np.zeros(4), 0.02)
/// >>> bool(np.allclose(x1, 0))  # at rest without force: stays at rest
/// True
#[pyclass(name = "MovingSlide", module = "mpctune", frozen, from_py_object)]
#[derive(Clone)]
pub struct PyMovingSlide {
    pub(crate) inner: MovingSlide,
}

/// Rows of a `(d,)` or `(M, d)` argument, with `M = None` for a single point.
fn rows_of(obj: &Bound<'_, PyAny>, name: &str, d: usize) -> PyResult<(Option<usize>, Vec<f64>)> {
    let arr = as_f64(obj, name)?;
    let v = arr.as_array();
    match v.shape() {
        [n] if *n == d => Ok((None, v.iter().copied().collect())),
        [m, n] if *n == d => Ok((Some(*m), v.iter().copied().collect())),
        s => Err(super::convert::ShapeError::new_err(format!(
            "{name}: expected ({d},) or (M, {d}) but found {}",
            fmt_shape(s)
        ))),
    }
}

/// Adds the row of a batch to an error message; the class stays that of the error's kind.
fn at_row(m: Option<usize>, i: usize, e: crate::Error) -> PyErr {
    match m {
        Some(_) => {
            let msg = format!("{e} (row {i})");
            Python::attach(|py| PyErr::from_type(to_py(e).get_type(py), msg))
        }
        None => to_py(e),
    }
}

#[pymethods]
impl PyMovingSlide {
    #[new]
    #[pyo3(signature = (rail_y=None, joints=None, link_length=None, platform_mass=None, platform_inertia=None, slider_mass=None, slider_friction=None, force_limit=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        rail_y: Option<&Bound<'_, PyAny>>,
        joints: Option<&Bound<'_, PyAny>>,
        link_length: Option<&Bound<'_, PyAny>>,
        platform_mass: Option<&Bound<'_, PyAny>>,
        platform_inertia: Option<&Bound<'_, PyAny>>,
        slider_mass: Option<&Bound<'_, PyAny>>,
        slider_friction: Option<&Bound<'_, PyAny>>,
        force_limit: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let d = MovingSlideParams::default();
        // A real number given and not `None`, else the core's default.
        let real = |v: Option<&Bound<'_, PyAny>>, name: &str, default: f64| {
            opt_real_arg(v, name).map(|r| r.unwrap_or(default))
        };
        let mut p = MovingSlideParams {
            rail_y: real(rail_y, "rail_y", d.rail_y)?,
            link_length: real(link_length, "link_length", d.link_length)?,
            platform_mass: real(platform_mass, "platform_mass", d.platform_mass)?,
            platform_inertia: real(platform_inertia, "platform_inertia", d.platform_inertia)?,
            slider_mass: real(slider_mass, "slider_mass", d.slider_mass)?,
            slider_friction: real(slider_friction, "slider_friction", d.slider_friction)?,
            force_limit: real(force_limit, "force_limit", d.force_limit)?,
            ..d
        };
        if let Some(j) = joints.filter(|j| !j.is_none()) {
            let m = mat_any(j, "joints")?;
            if m.nrows() != 4 || m.ncols() != 2 {
                return Err(super::convert::ShapeError::new_err(format!(
                    "joints: expected (4, 2) but found ({}, {})",
                    m.nrows(),
                    m.ncols()
                )));
            }
            for i in 0..4 {
                p.joints[i] = [m[(i, 0)], m[(i, 1)]];
            }
        }
        Ok(Self {
            inner: MovingSlide::new(p).map_err(to_py)?,
        })
    }

    /// The parameters a robot takes when they are left out: `MovingSlideParams::default()`, the
    /// robot of DESIGN §3, as a read-only mapping (`joints` a tuple of four `(r_ix, r_iy)`).
    #[classattr]
    #[allow(non_snake_case)]
    fn DEFAULTS(py: Python<'_>) -> PyResult<Py<PyAny>> {
        let p = MovingSlideParams::default();
        let d = PyDict::new(py);
        d.set_item("rail_y", p.rail_y)?;
        let joints: Vec<(f64, f64)> = p.joints.iter().map(|&[a, b]| (a, b)).collect();
        d.set_item("joints", PyTuple::new(py, joints)?)?;
        d.set_item("link_length", p.link_length)?;
        d.set_item("platform_mass", p.platform_mass)?;
        d.set_item("platform_inertia", p.platform_inertia)?;
        d.set_item("slider_mass", p.slider_mass)?;
        d.set_item("slider_friction", p.slider_friction)?;
        d.set_item("force_limit", p.force_limit)?;
        read_only_mapping(py, d)
    }

    /// Rail ordinate `Y` [m] (sliders 1, 2 at +Y, sliders 3, 4 at −Y).
    #[getter]
    fn rail_y(&self) -> f64 {
        self.inner.params().rail_y
    }
    /// Platform joints `r_i` in the platform frame (4 × 2) [m].
    #[getter]
    fn joints<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let j = self.inner.params().joints;
        PyArray2::from_owned_array(py, Array2::from_shape_fn((4, 2), |(i, k)| j[i][k]))
    }
    /// Link length `L` [m].
    #[getter]
    fn link_length(&self) -> f64 {
        self.inner.params().link_length
    }
    /// Platform mass [kg].
    #[getter]
    fn platform_mass(&self) -> f64 {
        self.inner.params().platform_mass
    }
    /// Platform inertia about its centre [kg m²].
    #[getter]
    fn platform_inertia(&self) -> f64 {
        self.inner.params().platform_inertia
    }
    /// Slider mass `m_s` [kg].
    #[getter]
    fn slider_mass(&self) -> f64 {
        self.inner.params().slider_mass
    }
    /// Slider viscous friction `b` [N s/m].
    #[getter]
    fn slider_friction(&self) -> f64 {
        self.inner.params().slider_friction
    }
    /// Drive force limit [N] (`inf`: none).
    #[getter]
    fn force_limit(&self) -> f64 {
        self.inner.params().force_limit
    }
    /// Number of states (6).
    #[getter]
    fn nx(&self) -> usize {
        6
    }
    /// Number of inputs (4).
    #[getter]
    fn nu(&self) -> usize {
        4
    }
    /// Number of outputs (3).
    #[getter]
    fn ny(&self) -> usize {
        3
    }
    /// `C = [I₃ 0]` (3 × 6).
    #[getter]
    fn c<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        mat_to_py(py, Model::c(&self.inner).as_ref())
    }

    /// Slider positions `s` (4,) for a pose `(x, y, ψ)` (3,), or (M, 4) for (M, 3).
    fn inverse_kinematics<'py>(
        &self,
        py: Python<'py>,
        pose: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (m, v) = rows_of(pose, "pose", 3)?;
        let rows = m.unwrap_or(1);
        let mut out = Array2::<f64>::zeros((rows, 4));
        for i in 0..rows {
            let s = self
                .inner
                .inverse_kinematics(&Vector3::from_column_slice(&v[3 * i..3 * i + 3]))
                .map_err(|e| at_row(m, i, e))?;
            for k in 0..4 {
                out[[i, k]] = s[k];
            }
        }
        Ok(squeeze2(py, out, m))
    }

    /// Jacobian `J = ∂s/∂y` (4, 3) for a pose (3,), or (M, 4, 3) for (M, 3).
    fn jacobian<'py>(
        &self,
        py: Python<'py>,
        pose: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (m, v) = rows_of(pose, "pose", 3)?;
        stack3(py, m, |i| self.inner.jacobian(&row3(&v, i)))
    }

    /// Time derivative `J̇` along `velocity` (4, 3), or (M, 4, 3) for (M, 3) inputs.
    fn jacobian_dot<'py>(
        &self,
        py: Python<'py>,
        pose: &Bound<'py, PyAny>,
        velocity: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (m, p) = rows_of(pose, "pose", 3)?;
        let (mv, v) = rows_of(velocity, "velocity", 3)?;
        if m != mv {
            return Err(super::convert::ShapeError::new_err(
                "velocity: must have the same shape as pose",
            ));
        }
        stack3(py, m, |i| {
            self.inner.jacobian_dot(&row3(&p, i), &row3(&v, i))
        })
    }

    /// Mass matrix `M(y) = M_p + m_s JᵀJ` (3, 3), or (M, 3, 3) for (M, 3) poses.
    fn mass_matrix<'py>(
        &self,
        py: Python<'py>,
        pose: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (m, v) = rows_of(pose, "pose", 3)?;
        stack3(py, m, |i| self.inner.mass_matrix(&row3(&v, i)))
    }

    /// `ÿ = f(y, ẏ) + g(y) u` (3,) for x (6,), u (4,); or (M, 3) for (M, 6), (M, 4).
    fn acceleration<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (m, xs) = rows_of(x, "x", 6)?;
        let (mu, us) = rows_of(u, "u", 4)?;
        if m != mu {
            return Err(super::convert::ShapeError::new_err(
                "u: must have as many rows as x",
            ));
        }
        let rows = m.unwrap_or(1);
        let mut out = Array2::<f64>::zeros((rows, 3));
        for i in 0..rows {
            let a = self
                .inner
                .acceleration(
                    &Vector6::from_column_slice(&xs[6 * i..6 * i + 6]),
                    &Vector4::from_column_slice(&us[4 * i..4 * i + 4]),
                )
                .map_err(|e| at_row(m, i, e))?;
            for k in 0..3 {
                out[[i, k]] = a[k];
            }
        }
        Ok(squeeze2(py, out, m))
    }

    /// Continuous state-dependent factorisation `(A_c(x), B_c(x))`, (6, 6) and (6, 4).
    fn continuous<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let xs = Vector6::from_column_slice(&vec_of(x, "x", 6)?);
        let (a, b) = self.inner.continuous(&xs).map_err(to_py)?;
        pair(py, a.as_slice(), 6, b.as_slice(), 4)
    }

    /// Discrete `(A_k, B_k)` by exact zero-order hold of `(A_c(x), B_c(x))` at `ts`.
    fn linearize<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        ts: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let xs = Vector6::from_column_slice(&vec_of(x, "x", 6)?);
        let ts = real_arg(ts, "ts")?;
        let (a, b) = self.inner.discretize(&xs, ts).map_err(to_py)?;
        pair(py, a.as_slice(), 6, b.as_slice(), 4)
    }

    /// The nonlinear plant over one `ts`: RK4 with `substeps` sub-steps (default
    /// `DEFAULT_SUBSTEPS`), input held (ZOH).
    #[pyo3(signature = (x, u, ts, substeps=None))]
    fn simulate_step<'py>(
        &self,
        py: Python<'py>,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
        ts: &Bound<'py, PyAny>,
        substeps: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let xs = Vector6::from_column_slice(&vec_of(x, "x", 6)?);
        let us = Vector4::from_column_slice(&vec_of(u, "u", 4)?);
        let ts = real_arg(ts, "ts")?;
        let substeps = opt_int_arg(substeps, "substeps", 1, MAX_SUBSTEPS)?
            .unwrap_or(DEFAULT_SUBSTEPS) as usize;
        let next = self
            .inner
            .simulate_step(&xs, &us, ts, substeps)
            .map_err(to_py)?;
        Ok(PyArray1::from_slice(py, next.as_slice()))
    }

    /// The constructor's keyword arguments that rebuild this robot.
    fn _params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let p = self.inner.params();
        let d = PyDict::new(py);
        d.set_item("rail_y", p.rail_y)?;
        d.set_item("joints", self.joints(py))?;
        d.set_item("link_length", p.link_length)?;
        d.set_item("platform_mass", p.platform_mass)?;
        d.set_item("platform_inertia", p.platform_inertia)?;
        d.set_item("slider_mass", p.slider_mass)?;
        d.set_item("slider_friction", p.slider_friction)?;
        d.set_item("force_limit", p.force_limit)?;
        Ok(d)
    }
    /// Pickle support: `(MovingSlide._from_state, ({"format", "version", "params"},))`.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyDict>,))> {
        let py = slf.py();
        let d = payload(py, ROBOT)?;
        d.set_item("params", slf.get()._params(py)?)?;
        Ok((slf.get_type().getattr("_from_state")?, (d,)))
    }
    /// A robot from a `__reduce__` payload; a foreign or corrupt one is a `ValueError`.
    #[classmethod]
    fn _from_state<'py>(
        cls: &Bound<'py, PyType>,
        state: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let d = open(state, ROBOT)?;
        restoring(cls.py(), ROBOT, || {
            let params = field(&d, ROBOT, "params")?;
            cls.call((), Some(params.cast::<PyDict>()?))
        })
    }

    fn __repr__(&self) -> String {
        let p = self.inner.params();
        format!(
            "MovingSlide(rail_y={}, joints={:?}, link_length={}, platform_mass={}, platform_inertia={}, slider_mass={}, slider_friction={}, force_limit={})",
            p.rail_y, p.joints, p.link_length, p.platform_mass, p.platform_inertia, p.slider_mass, p.slider_friction, p.force_limit
        )
    }
}

/// A column-major nalgebra buffer pair as two NumPy matrices.
fn pair<'py>(
    py: Python<'py>,
    a: &[f64],
    acols: usize,
    b: &[f64],
    bcols: usize,
) -> PyResult<Bound<'py, PyTuple>> {
    let rows = a.len() / acols;
    let am = Array2::from_shape_fn((rows, acols), |(i, j)| a[j * rows + i]);
    let bm = Array2::from_shape_fn((rows, bcols), |(i, j)| b[j * rows + i]);
    PyTuple::new(
        py,
        [
            PyArray2::from_owned_array(py, am).into_any(),
            PyArray2::from_owned_array(py, bm).into_any(),
        ],
    )
}

fn squeeze2<'py>(py: Python<'py>, out: Array2<f64>, m: Option<usize>) -> Bound<'py, PyAny> {
    match m {
        Some(_) => PyArray2::from_owned_array(py, out).into_any(),
        None => {
            let row: Array1<f64> = out.row(0).to_owned();
            PyArray1::from_owned_array(py, row).into_any()
        }
    }
}

/// Row `i` of a flat (M, 3) buffer.
fn row3(v: &[f64], i: usize) -> Vector3<f64> {
    Vector3::from_column_slice(&v[3 * i..3 * i + 3])
}

/// The `R × C` results of `f(i)` for rows `i = 0..M` as (M, R, C), or (R, C) for one unbatched
/// input; an error names its row.
fn stack3<'py, const R: usize, const C: usize>(
    py: Python<'py>,
    m: Option<usize>,
    f: impl Fn(usize) -> crate::Result<SMatrix<f64, R, C>>,
) -> PyResult<Bound<'py, PyAny>> {
    let rows = m.unwrap_or(1);
    let mut out = Array3::<f64>::zeros((rows, R, C));
    for i in 0..rows {
        let j = f(i).map_err(|e| at_row(m, i, e))?;
        for r in 0..R {
            for c in 0..C {
                out[[i, r, c]] = j[(r, c)];
            }
        }
    }
    Ok(squeeze3(py, out, m))
}

fn squeeze3<'py>(py: Python<'py>, out: Array3<f64>, m: Option<usize>) -> Bound<'py, PyAny> {
    match m {
        Some(_) => numpy::PyArray3::from_owned_array(py, out).into_any(),
        None => {
            let first = out.index_axis(numpy::ndarray::Axis(0), 0).to_owned();
            PyArray2::from_owned_array(py, first).into_any()
        }
    }
}

/// The `format` of a pickled `LinearModel`.
const LINEAR: &str = "mpctune.LinearModel";
/// The `format` of a pickled `MovingSlide`.
const ROBOT: &str = "mpctune.MovingSlide";
