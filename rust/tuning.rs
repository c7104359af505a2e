//! On-line covariance tuning of DESIGN §2.6 (paper §4): the filtered output covariance
//! `C̃_k = λ C̃_{k-1} + (1−λ) φ e_k e_kᵀ`, `C̃_0 = d₀ I`, and the penalisation derived from it.

use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Mat, MatMut, MatRef};

use crate::error::{Error, Result};
use crate::weights::SymEigen;

/// How the tuned penalisation follows from `C̃` (eigenvalues floored at `min_dispersion`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Law {
    /// `Qy = C̃⁻¹` (paper eq. 17), square-root factor `Sy` with `SyᵀSy = C̃⁻¹`.
    Precision,
    /// `C̃⁻¹` used as the square-root penalisation `Sy` of eq. (4): quadratic `Qy = C̃⁻²`.
    Factor,
}

impl Law {
    /// Parses `"precision"` or `"factor"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "precision" => Ok(Law::Precision),
            "factor" => Ok(Law::Factor),
            other => Err(Error::Invalid {
                name: "law",
                reason: format!("expected \"precision\" or \"factor\" but found {other:?}"),
            }),
        }
    }

    /// The weight the law makes of a dispersion `d`: `1/d` (precision) or `1/d²` (factor).
    pub fn weight(self, d: f64) -> f64 {
        match self {
            Law::Precision => 1.0 / d,
            Law::Factor => 1.0 / (d * d),
        }
    }

    /// The name accepted by [`Law::parse`].
    pub fn name(self) -> &'static str {
        match self {
            Law::Precision => "precision",
            Law::Factor => "factor",
        }
    }
}

/// Parameters of the on-line tuning: forgetting `λ`, map `φ`, initial dispersion `d₀`, law, floor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CovarianceTuning {
    /// Exponential forgetting `λ ∈ (0, 1)`.
    pub forgetting: f64,
    /// Scale `φ > 0` of the raw estimate `e eᵀ`.
    pub phi: f64,
    /// `d₀ > 0` of `C̃_0 = d₀ I`.
    pub initial_dispersion: f64,
    /// Penalisation law.
    pub law: Law,
    /// Floor `≥ 0` on the eigenvalues of `C̃` when `Qy` is formed.
    pub min_dispersion: f64,
}

impl Default for CovarianceTuning {
    fn default() -> Self {
        Self {
            forgetting: 0.93,
            phi: 1.0,
            initial_dispersion: 100.0,
            law: Law::Precision,
            min_dispersion: 1e-9,
        }
    }
}

/// `λ = 2^{-1/ℓ½}` (paper eq. 23).
pub fn forgetting_from_half_time(half_time: f64) -> Result<f64> {
    if !(half_time.is_finite() && half_time > 0.0) {
        return Err(Error::Invalid {
            name: "half_time",
            reason: format!("must be a finite number > 0 but found {half_time}"),
        });
    }
    Ok((-std::f64::consts::LN_2 / half_time).exp())
}

impl CovarianceTuning {
    /// Validated parameters.
    pub fn new(
        forgetting: f64,
        phi: f64,
        initial_dispersion: f64,
        law: Law,
        min_dispersion: f64,
    ) -> Result<Self> {
        if !(forgetting.is_finite() && forgetting > 0.0 && forgetting < 1.0) {
            return Err(Error::Invalid {
                name: "forgetting",
                reason: format!("must lie in (0, 1) but found {forgetting}"),
            });
        }
        if !(phi.is_finite() && phi > 0.0) {
            return Err(Error::Invalid {
                name: "phi",
                reason: format!("must be a finite number > 0 but found {phi}"),
            });
        }
        if !(initial_dispersion.is_finite() && initial_dispersion > 0.0) {
            return Err(Error::Invalid {
                name: "initial_dispersion",
                reason: format!("must be a finite number > 0 but found {initial_dispersion}"),
            });
        }
        if !(min_dispersion.is_finite() && min_dispersion >= 0.0) {
            return Err(Error::Invalid {
                name: "min_dispersion",
                reason: format!("must be a finite number >= 0 but found {min_dispersion}"),
            });
        }
        // The weight the law makes of a dispersion must be representable: Qy = 1/d (precision)
        // or 1/d² (factor) overflows for d below about 1e-308 or 1e-154.
        for (name, d) in [
            ("initial_dispersion", initial_dispersion),
            ("min_dispersion", min_dispersion),
        ] {
            if d > 0.0 && !law.weight(d).is_finite() {
                return Err(Error::Invalid {
                    name,
                    reason: format!(
                        "{d:e} is too small for the {} law: its weight overflows",
                        law.name()
                    ),
                });
            }
        }
        Ok(Self {
            forgetting,
            phi,
            initial_dispersion,
            law,
            min_dispersion,
        })
    }

    /// Half-time `ℓ½ = −ln 2 / ln λ` in steps.
    pub fn half_time(&self) -> f64 {
        -std::f64::consts::LN_2 / self.forgetting.ln()
    }

    /// `C̃_new = λ C̃ + (1−λ) φ e eᵀ` (paper eq. 22), kept normal by [`DISPERSION_FLOOR`]:
    /// a diagonal entry below it is raised to it, an off-diagonal entry smaller in magnitude
    /// is set to zero.
    /// An `Err` naming `e` when the result overflows (a finite but absurd prediction error);
    /// `out` is then unspecified.
    pub fn filter(&self, cov: MatRef<'_, f64>, e: &[f64], mut out: MatMut<'_, f64>) -> Result<()> {
        let lam = self.forgetting;
        let g = (1.0 - lam) * self.phi;
        let mut finite = true;
        for j in 0..e.len() {
            for i in 0..e.len() {
                let mut v = lam * cov[(i, j)] + g * e[i] * e[j];
                finite &= v.is_finite();
                // Without this, zero error forever (a robot at rest) makes C̃ = λᵏ d₀ I
                // subnormal, then zero, and the eigendecomposition fails (issue 16). A
                // changed entry moves C̃ by less than DISPERSION_FLOOR, so (Weyl) each
                // eigenvalue by less than ny·DISPERSION_FLOOR ≈ 1e-279: hundreds of decades
                // below half an ulp of any eigenvalue ≥ min_dispersion (ulp(1e-9) ≈ 2e-25),
                // while the eigenvalues below min_dispersion are replaced by it when Qy is
                // formed. So Qy is unchanged unless min_dispersion is itself near the floor
                // (< 1e-250, say); and while no entry falls below the floor, this is the
                // plain recurrence, bit for bit.
                if i == j {
                    if v < DISPERSION_FLOOR {
                        v = DISPERSION_FLOOR;
                    }
                } else if v.abs() < DISPERSION_FLOOR {
                    v = 0.0;
                }
                out[(i, j)] = v;
            }
        }
        if finite {
            Ok(())
        } else {
            Err(Error::Invalid {
                name: "e",
                reason: "the filtered covariance overflows".into(),
            })
        }
    }
}

/// `φ = ny / mean_k(e_kᵀ e_k)` over a record of nominal prediction errors (rows of `errors`).
pub fn calibrate_phi(errors: MatRef<'_, f64>) -> Result<f64> {
    let (m, ny) = (errors.nrows(), errors.ncols());
    if m == 0 || ny == 0 {
        return Err(Error::Invalid {
            name: "errors",
            reason: format!("needs at least one row and one column but found ({m}, {ny})"),
        });
    }
    crate::model::check_finite_mat("errors", errors)?;
    let mut sum = 0.0;
    for i in 0..m {
        for j in 0..ny {
            sum += errors[(i, j)] * errors[(i, j)];
        }
    }
    let mean = sum / m as f64;
    if mean.is_nan() || mean <= 0.0 || !mean.is_finite() {
        return Err(Error::Invalid {
            name: "errors",
            reason: format!("mean squared norm must be finite and > 0 but found {mean:e}"),
        });
    }
    let phi = ny as f64 / mean;
    if !phi.is_finite() {
        return Err(Error::Invalid {
            name: "errors",
            reason: format!("mean squared norm {mean:e} is too small: phi = ny / mean overflows"),
        });
    }
    Ok(phi)
}

/// Forms the tuned penalisation from `C̃`: the quadratic `Qy` and a square-root factor `Sy`.
#[derive(Clone, Debug)]
pub struct Penalisation {
    eig: SymEigen,
}

impl Penalisation {
    /// Workspace for `ny × ny` covariances.
    pub fn new(ny: usize) -> Self {
        Self {
            eig: SymEigen::new(ny),
        }
    }

    /// Writes `Qy` and `Sy` (`SyᵀSy = Qy`) from `C̃ = V Λ Vᵀ` with `Λ` floored at `min_dispersion`:
    /// `Precision`: `Qy = V Λ⁻¹ Vᵀ`, `Sy = Λ^{-1/2} Vᵀ`; `Factor`: `Qy = V Λ⁻² Vᵀ`, `Sy = Λ⁻¹ Vᵀ`.
    pub fn apply(
        &mut self,
        tuning: &CovarianceTuning,
        cov: MatRef<'_, f64>,
        mut qy: MatMut<'_, f64>,
        mut sy: MatMut<'_, f64>,
    ) -> Result<()> {
        if cov.col_iter().any(|c| c.iter().any(|v| !v.is_finite())) {
            return Err(Error::Numerical(
                "covariance is not finite: the prediction error overflowed (measurement out of range?)",
            ));
        }
        self.eig.decompose(cov)?;
        let floor = tuning.min_dispersion;
        let (lo, _) = self.eig.extremes();
        if lo.is_nan() || lo.max(floor) <= 0.0 {
            return Err(Error::Numerical(
                "covariance is singular and min_dispersion is 0; set min_dispersion > 0",
            ));
        }
        let fl = move |l: f64| l.max(floor);
        match tuning.law {
            Law::Precision => {
                self.eig.reconstruct(|l| 1.0 / fl(l), qy.rb_mut());
                self.eig.factor(|l| 1.0 / fl(l).sqrt(), sy.rb_mut());
            }
            Law::Factor => {
                self.eig.reconstruct(|l| 1.0 / (fl(l) * fl(l)), qy.rb_mut());
                self.eig.factor(|l| 1.0 / fl(l), sy.rb_mut());
            }
        }
        let finite = |m: MatRef<'_, f64>| m.col_iter().all(|c| c.iter().all(|v| v.is_finite()));
        if !(finite(qy.rb()) && finite(sy.rb())) {
            return Err(Error::Numerical(
                "tuned Qy overflows: the covariance fell too far below 1; raise min_dispersion",
            ));
        }
        Ok(())
    }
}

/// `d₀ I` of size `ny`.
pub fn initial_covariance(tuning: &CovarianceTuning, ny: usize) -> Mat<f64> {
    Mat::from_fn(ny, ny, |i, j| {
        if i == j {
            tuning.initial_dispersion
        } else {
            0.0
        }
    })
}

/// Smallest diagonal entry of the filtered covariance `C̃` ([`CovarianceTuning::filter`]):
/// `1e-280`, far above the subnormal range (< 2.2e-308), so `C̃` stays normal however long the
/// prediction error is zero, and far below any sensible `min_dispersion`.
pub const DISPERSION_FLOOR: f64 = 1e-280;
