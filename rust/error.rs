//! The one error type of the core; the binding maps each kind to a `ValueError` subclass
//! (`MpctuneError`, `ShapeError`, `NumericalError`).

use thiserror::Error;

/// Everything that can go wrong in the core. A call that returns an error changes nothing.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Error {
    /// An array argument has the wrong shape.
    #[error("{name}: expected shape {expected} but found {found}")]
    Shape {
        /// Argument name, as the caller spells it.
        name: &'static str,
        /// The shape that was expected, e.g. `(6, 6)`.
        expected: String,
        /// The shape that was passed.
        found: String,
    },
    /// An array argument holds NaN or ±Inf.
    #[error("{name}: contains NaN or Inf")]
    NonFinite {
        /// Argument name.
        name: &'static str,
    },
    /// A scalar or matrix argument is out of its valid range.
    #[error("{name}: {reason}")]
    Invalid {
        /// Argument name.
        name: &'static str,
        /// What was expected and what was found.
        reason: String,
    },
    /// A robot pose the links cannot reach (or that lies off the assembly branch).
    #[error("pose: link {link} cannot reach its rail ({reason})")]
    Unreachable {
        /// 1-based link number, as in DESIGN §3.
        link: usize,
        /// Why, with numbers.
        reason: String,
    },
    /// A numerical failure (singular, ill-conditioned or non-finite intermediate result), with
    /// where it happened and what was found, e.g. `"numerical failure: Riccati: Qu + BᵀPB is not
    /// positive definite at stage 3 of 40"`.
    #[error("numerical failure: {stage}: {reason}")]
    Numerical {
        /// The part of the pipeline that failed, e.g. `"Riccati"`, `"tuning"`, `"model"`.
        stage: &'static str,
        /// What failed, with the quantity and its value where there is one.
        reason: String,
    },
    /// A failure at step `step` of a closed loop; it keeps the kind of `source` (see
    /// [`Error::root`]) and prefixes its message with `"{stage}: step {step} failed: "`.
    #[error("{stage}: step {step} failed: {source}")]
    AtStep {
        /// The part of the loop that failed: `"controller"` or `"plant"`.
        stage: &'static str,
        /// 0-based step index `k`.
        step: usize,
        /// The failure itself.
        source: Box<Error>,
    },
    /// A failure inside user code plugged into the core (a custom [`crate::Model`] or plant,
    /// e.g. a Python exception), kept whole so that the binding can raise it unchanged.
    #[error("{0}")]
    External(ExternalError),
}

/// A user error behind [`Error::External`]: shared, so that [`Error`] stays `Clone`; two are
/// equal when they are the same error.
#[derive(Clone, Debug)]
pub struct ExternalError(pub std::sync::Arc<dyn std::error::Error + Send + Sync>);

impl ExternalError {
    /// Wraps `err`.
    pub fn new(err: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self(std::sync::Arc::new(err))
    }
}

impl PartialEq for ExternalError {
    fn eq(&self, other: &Self) -> bool {
        std::sync::Arc::ptr_eq(&self.0, &other.0)
    }
}

impl std::fmt::Display for ExternalError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl Error {
    /// The failure behind any [`Error::AtStep`] context: the error whose kind the caller sees.
    pub fn root(&self) -> &Error {
        match self {
            Error::AtStep { source, .. } => source.root(),
            other => other,
        }
    }

    /// Wraps `self` as the failure of `stage` at closed-loop step `step`.
    pub fn at_step(self, stage: &'static str, step: usize) -> Error {
        Error::AtStep {
            stage,
            step,
            source: Box::new(self),
        }
    }
}

/// [`Error::Numerical`] of `stage` with `reason` (built only on failure).
pub fn numerical(stage: &'static str, reason: impl Into<String>) -> Error {
    Error::Numerical {
        stage,
        reason: reason.into(),
    }
}

/// Result alias of the core.
pub type Result<T> = std::result::Result<T, Error>;

/// Fails with [`Error::NonFinite`] if any element of `values` is NaN or ±Inf.
pub fn check_finite(name: &'static str, values: &[f64]) -> Result<()> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFinite { name })
    }
}

/// Fails with [`Error::Shape`] unless `found == expected`.
pub fn check_len(name: &'static str, found: usize, expected: usize) -> Result<()> {
    if found == expected {
        Ok(())
    } else {
        Err(Error::Shape {
            name,
            expected: format!("({expected},)"),
            found: format!("({found},)"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn at_step_keeps_the_kind_and_prefixes_the_message() {
        let e = numerical("Riccati", "x = 1e300").at_step("controller", 7);
        assert_eq!(
            e.to_string(),
            "controller: step 7 failed: numerical failure: Riccati: x = 1e300"
        );
        assert_eq!(e.root(), &numerical("Riccati", "x = 1e300"));
        let shape = check_len("u", 3, 4).unwrap_err();
        assert_eq!(shape.clone().at_step("plant", 0).root(), &shape);
    }
}
