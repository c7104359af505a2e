//! One table of a class's constructor parameters drives its binding (issue 26): the `#[new]`
//! signature and defaults, the conversion of each argument into the core's configuration, the
//! getters of the configuration attributes, the pickled configuration written by `__reduce__` and
//! read back by `_from_state` (with what an older payload without a parameter means), and the
//! class attribute `_PARAMS` from which `tests/test_binding_table.py` checks (and rewrites) the
//! stub's `__new__` signature and attribute types. See [`params_class!`].

/// What a pickled configuration that lacks a parameter (or holds `None` for it) means.
#[derive(Clone, Copy)]
pub(crate) enum IfAbsent {
    /// The payload is corrupt.
    Required,
    /// `None` (the parameter's default).
    NoneValue,
    /// This string: what payloads written before the parameter existed meant.
    Str(&'static str),
    /// This number: what payloads written before the parameter existed meant.
    Float(f64),
}

impl IfAbsent {
    /// The keyword argument `_from_state` passes for `name`, given the payload's value `found`
    /// (`None` when the key is absent); a required parameter that is absent is corrupt.
    pub(crate) fn argument<'py>(
        self,
        py: pyo3::Python<'py>,
        format: &str,
        name: &str,
        found: Option<pyo3::Bound<'py, pyo3::PyAny>>,
    ) -> pyo3::PyResult<pyo3::Bound<'py, pyo3::PyAny>> {
        use pyo3::prelude::*;
        use pyo3::types::{PyFloat, PyString};
        use pyo3::IntoPyObjectExt;
        Ok(match (found, self) {
            (Some(v), IfAbsent::Required) => v,
            (None, IfAbsent::Required) => {
                return Err(super::pickle::corrupt(
                    format,
                    format!("the payload has no {name:?}"),
                ))
            }
            (Some(v), _) if !v.is_none() => v,
            (_, IfAbsent::Str(s)) => PyString::new(py, s).into_any(),
            (_, IfAbsent::Float(x)) => PyFloat::new(py, x).into_any(),
            (_, IfAbsent::NoneValue) => py.None().into_bound_py_any(py)?,
        })
    }
}

/// A default of the `#[new]` signature (Rust literal tokens, which pyo3 renders the same way in
/// the text signature) as Python source: `true`/`false` are `True`/`False`, the rest is alike.
pub(crate) fn python_literal(rust: &str) -> &str {
    match rust {
        "true" => "True",
        "false" => "False",
        other => other,
    }
}

/// Whether `v` is an array of 2 or more dimensions (left out of a `__repr__`).
pub(crate) fn is_matrix(v: &pyo3::Bound<'_, pyo3::PyAny>) -> pyo3::PyResult<bool> {
    Ok(v.cast::<numpy::PyUntypedArray>()
        .is_ok_and(|a| numpy::PyUntypedArrayMethods::ndim(a) >= 2))
}

/// `first_or!(a; b)` is `a`, `first_or!(; b)` is `b`: an optional override of a default.
macro_rules! first_or {
    (; $d:expr) => {
        $d
    };
    ($e:expr; $d:expr) => {
        $e
    };
}

/// The binding of a pyclass from one table of its constructor parameters.
///
/// ```text
/// params_class! {
///     PyController;                       // the pyclass (a struct with the core object `inner`)
///     env (this, c, py);                  // names the rows' expressions use: `this` = &Self,
///                                         // `c` = the core's config (`self.inner.config()`),
///                                         // `py` = Python<'py>
///     positional {                        // after the first argument (`model`), no default
///         horizon: &Bound<'_, PyAny> {
///             stub: "int",                // the stub's annotation of the parameter
///             cfg: <config field value, from the argument `horizon` and the prelude's names>,
///             put: <the pickled value, from `this`, `c`, `py`>,
///             /// Docstring of the getter.       // optional: a getter, typed `attr` in the stub;
///             attr: "int", get: <getter value>   // `get` defaults to `put`
///         }
///     }
///     keyword {                           // keyword-only, `= default` (literal tokens: pyo3's
///         name: Type = default [, from f] { stub, cfg, put, old: IfAbsent::…, [attr, [get]] }
///     }                                   // `from f`: pyo3's `from_py_with = f` for the argument
///     new (model) { <prelude statements> } => |cfg| <Self from cfg>;
///     methods { <the class's other #[pymethods]> }
/// }
/// ```
///
/// It generates the `#[new]` constructor (the signature `(model, positional…, *, keyword…)`),
/// the config literal `Config { name: cfg, … }` (every row's field is named as the parameter,
/// and every field of the config is a row: a field without one does not compile), a getter per row with `attr`, `fn config_payload` (the pickled
/// configuration: every row's `put` under its name), `fn params_repr` (the rows with a getter as
/// `name=value` for `__repr__`), `const PARAMS` (every row's name and
/// [`IfAbsent`], positional rows `Required`) and the class attribute `_PARAMS`: a tuple of
/// `(name, stub annotation, stub default or None, attribute type or None)` rows.
macro_rules! params_class {
    (
        $cls:ident, $config:ident;
        env ($this:ident, $c:ident, $py:ident);
        positional {
            $( $pname:ident : $pty:ty {
                stub: $pstub:literal,
                cfg: $pcfg:expr,
                put: $pput:expr
                $(, $(#[doc = $pdoc:tt])* attr: $pattr:literal $(, get: $pget:expr)?)?
            } )*
        }
        keyword {
            $( $kname:ident : $kty:ty = $kdef:tt $(, from $kfrom:ident)? {
                stub: $kstub:literal,
                cfg: $kcfg:expr,
                put: $kput:expr,
                old: $kold:expr
                $(, $(#[doc = $kdoc:tt])* attr: $kattr:literal $(, get: $kget:expr)?)?
            } )*
        }
        new ($model:ident) { $($prelude:tt)* } => |$cfgv:ident| $finish:expr;
        methods { $($methods:tt)* }
    ) => {
        impl $cls {
            /// The constructor's work (the body of `#[new]`).
            #[allow(clippy::too_many_arguments)]
            fn build(
                $model: &Bound<'_, PyAny>,
                $($pname: $pty,)*
                $($kname: $kty,)*
            ) -> PyResult<Self> {
                $($prelude)*
                let $cfgv = $config {
                    $($pname: $pcfg,)*
                    $($kname: $kcfg,)*
                };
                $finish
            }

            /// The parameters for `__repr__`, `"name=value, …"` (Python reprs): those with a
            /// getter, the positional ones always, a keyword one when its pickled value is not its
            /// default; matrices (arrays of 2 or more dimensions) are left out.
            #[allow(unused_variables)]
            fn params_repr(&self, $py: Python<'_>) -> PyResult<String> {
                let $this = self;
                let $c = self.inner.config();
                let mut parts: Vec<String> = Vec::new();
                $($(
                    let _: &str = $pattr;
                    let v = ($pput).into_bound_py_any($py)?;
                    if !$crate::python::params::is_matrix(&v)? {
                        parts.push(format!("{}={}", stringify!($pname), v.repr()?));
                    }
                )?)*
                $($(
                    let _: &str = $kattr;
                    let v = ($kput).into_bound_py_any($py)?;
                    let default: $kty = $kdef;
                    let default = default.into_bound_py_any($py)?;
                    let given = if default.is_none() {
                        !v.is_none()
                    } else {
                        v.is_none() || v.ne(&default)?
                    };
                    if given && !$crate::python::params::is_matrix(&v)? {
                        parts.push(format!("{}={}", stringify!($kname), v.repr()?));
                    }
                )?)*
                Ok(parts.join(", "))
            }

            /// The pickled configuration: every parameter after the first under its name.
            #[allow(unused_variables)]
            fn config_payload<'py>(&self, $py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
                let $this = self;
                let $c = self.inner.config();
                let d = PyDict::new($py);
                $( d.set_item(stringify!($pname), $pput)?; )*
                $( d.set_item(stringify!($kname), $kput)?; )*
                Ok(d)
            }
        }

        /// The constructor's parameters after the first, in signature order: the keys of the
        /// pickled configuration (`config_payload` writes them) and the arguments `_from_state`
        /// passes back to the constructor by name, with what an old payload that lacks one means.
        const PARAMS: &[(&str, $crate::python::params::IfAbsent)] = &[
            $( (stringify!($pname), $crate::python::params::IfAbsent::Required), )*
            $( (stringify!($kname), $kold), )*
        ];

        #[pymethods]
        impl $cls {
            #[new]
            #[pyo3(signature = ($model, $($pname,)* *, $($kname = $kdef),*))]
            #[allow(clippy::too_many_arguments)]
            fn new(
                $model: &Bound<'_, PyAny>,
                $($pname: $pty,)*
                $( $(#[pyo3(from_py_with = $kfrom)])? $kname: $kty, )*
            ) -> PyResult<Self> {
                Self::build($model, $($pname,)* $($kname,)*)
            }

            /// The table of the constructor's parameters after the first:
            /// `(name, stub annotation, stub default or None, attribute type or None)`.
            #[classattr]
            #[allow(non_snake_case)]
            fn _PARAMS(py: Python<'_>) -> PyResult<Py<PyAny>> {
                let rows: Vec<(&str, &str, Option<&str>, Option<&str>)> = vec![
                    $( (stringify!($pname), $pstub, None, first_or!($(Some($pattr))?; None)), )*
                    $( (stringify!($kname), $kstub,
                        Some($crate::python::params::python_literal(stringify!($kdef))),
                        first_or!($(Some($kattr))?; None)), )*
                ];
                pyo3::types::PyTuple::new(py, rows)?.into_py_any(py)
            }

            $($(
                $(#[doc = $pdoc])*
                #[getter]
                #[allow(unused_variables)]
                fn $pname(&self, $py: Python<'_>) -> PyResult<Py<PyAny>> {
                    const _: &str = $pattr;
                    let $this = self;
                    let $c = self.inner.config();
                    first_or!($($pget)?; $pput).into_py_any($py)
                }
            )?)*

            $($(
                $(#[doc = $kdoc])*
                #[getter]
                #[allow(unused_variables)]
                fn $kname(&self, $py: Python<'_>) -> PyResult<Py<PyAny>> {
                    const _: &str = $kattr;
                    let $this = self;
                    let $c = self.inner.config();
                    first_or!($($kget)?; $kput).into_py_any($py)
                }
            )?)*

            $($methods)*
        }
    };
}
