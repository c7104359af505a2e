//! On-line covariance tuning of DESIGN §2.6 (paper §4): the filtered output covariance
//! `C̃_k = λ C̃_{k-1} + (1−λ) φ e_k e_kᵀ`, `C̃_0 = d₀ I`, and the penalisation derived from it.

use faer::prelude::{Reborrow, ReborrowMut};
use faer::{Mat, MatMut, MatRef};

use crate::error::{numerical, Error, Result};
use crate::mpc::weights::SymEigen;

/// How the tuned penalisation follows from `C̃` (eigenvalues floored at `min_dispersion`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Law {
    /// `Qy = C̃⁻¹` (paper eq. 17), square-root factor `Sy` with `SyᵀSy = C̃⁻¹`.
    Precision,
    /// `C̃⁻¹` used as the square-root penalisation `Sy` of eq. (4): quadratic `Qy = C̃⁻²`.
    Factor,
    /// `Qy = C̃^{-p}` with a free exponent `p > 0` ([`CovarianceTuning::exponent`]); ours, not
    /// the paper's: `p < 1` adapts more gently than the precision law (DESIGN §2.8).
    Power,
}

impl Law {
    /// Parses `"precision"`, `"factor"` or `"power"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "precision" => Ok(Law::Precision),
            "factor" => Ok(Law::Factor),
            "power" => Ok(Law::Power),
            other => Err(Error::Invalid {
                name: "law",
                reason: format!(
                    "expected \"precision\", \"factor\" or \"power\" but found {other:?}"
                ),
            }),
        }
    }

    /// The name accepted by [`Law::parse`].
    pub fn name(self) -> &'static str {
        match self {
            Law::Precision => "precision",
            Law::Factor => "factor",
            Law::Power => "power",
        }
    }

    /// The exponent `p` of `Qy = C̃^{-p}` this law fixes (1 or 2); `None` for [`Law::Power`].
    pub fn fixed_exponent(self) -> Option<f64> {
        match self {
            Law::Precision => Some(1.0),
            Law::Factor => Some(2.0),
            Law::Power => None,
        }
    }
}

/// Largest exponent `p` accepted: beyond it `C̃^{-p}` spans more decades than a weight can hold
/// for any realistic spread of the covariance (a ×100 burst would scale `Qy` by `1e-16`).
pub const MAX_EXPONENT: f64 = 8.0;

/// Default exponent of [`Law::Power`].
pub const DEFAULT_POWER_EXPONENT: f64 = 0.5;

/// Parameters of the on-line tuning: forgetting `λ`, map `φ`, initial dispersion `d₀`, law, floor,
/// and the extensions of DESIGN §2.8 (exponent `p`, level `q₀`, ceiling, attack forgetting).
///
/// The tuned weight is `Qy = q₀ · V diag(clamp(λ_i, min_dispersion, max_dispersion)^{-p}) Vᵀ`
/// for `C̃ = V Λ Vᵀ`; the paper's laws are `q₀ = 1`, no ceiling and `p = 1` or `2`.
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
    /// Exponent `p > 0` of `Qy = q₀ C̃^{-p}`: 1 (precision), 2 (factor), free for [`Law::Power`].
    pub exponent: f64,
    /// Level `q₀ > 0`: the tuned `Qy` when `C̃ = I` (1 in the paper's laws).
    pub level: f64,
    /// Ceiling `> min_dispersion` (may be `∞`) on the eigenvalues of `C̃` when `Qy` is formed,
    /// so that `Qy ⪰ q₀ · max_dispersion^{-p} I`.
    pub max_dispersion: f64,
    /// Forgetting `λ_a ∈ (0, 1)` used instead of `λ` when the new sample is larger than the
    /// estimate (`φ‖e‖² > tr C̃`): a fast attack with `λ_a < λ` (or a slow one, `λ_a > λ`);
    /// `None` is the paper's symmetric filter (`λ_a = λ`, following `λ`).
    pub attack: Option<f64>,
}

impl Default for CovarianceTuning {
    fn default() -> Self {
        Self {
            forgetting: 0.93,
            phi: 1.0,
            initial_dispersion: 100.0,
            law: Law::Precision,
            min_dispersion: 1e-9,
            exponent: 1.0,
            level: 1.0,
            max_dispersion: f64::INFINITY,
            attack: None,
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
    /// Validated parameters of the paper's form (`q₀ = 1`, no ceiling, symmetric filter); the
    /// exponent is the law's (1, 2, or [`DEFAULT_POWER_EXPONENT`] for [`Law::Power`]).
    pub fn new(
        forgetting: f64,
        phi: f64,
        initial_dispersion: f64,
        law: Law,
        min_dispersion: f64,
    ) -> Result<Self> {
        Self {
            forgetting,
            phi,
            initial_dispersion,
            law,
            min_dispersion,
            exponent: law.fixed_exponent().unwrap_or(DEFAULT_POWER_EXPONENT),
            level: 1.0,
            max_dispersion: f64::INFINITY,
            attack: None,
        }
        .validated()
    }

    /// Checks every field (an `Err` naming the first that is out of range) and returns `self`.
    /// Build extended settings as `CovarianceTuning { level: 0.03, ..CovarianceTuning::new(..)? }
    /// .validated()`.
    pub fn validated(self) -> Result<Self> {
        let unit = |name: &'static str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 && v < 1.0 {
                Ok(())
            } else {
                Err(Error::Invalid {
                    name,
                    reason: format!("must lie in (0, 1) but found {v}"),
                })
            }
        };
        let positive = |name: &'static str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::Invalid {
                    name,
                    reason: format!("must be a finite number > 0 but found {v}"),
                })
            }
        };
        unit("forgetting", self.forgetting)?;
        if let Some(a) = self.attack {
            unit("attack", a)?;
        }
        positive("phi", self.phi)?;
        positive("initial_dispersion", self.initial_dispersion)?;
        if !(self.min_dispersion.is_finite() && self.min_dispersion >= 0.0) {
            return Err(Error::Invalid {
                name: "min_dispersion",
                reason: format!(
                    "must be a finite number >= 0 but found {}",
                    self.min_dispersion
                ),
            });
        }
        positive("exponent", self.exponent)?;
        if self.exponent > MAX_EXPONENT {
            return Err(Error::Invalid {
                name: "exponent",
                reason: format!("must be <= {MAX_EXPONENT} but found {}", self.exponent),
            });
        }
        if let Some(p) = self.law.fixed_exponent() {
            if self.exponent != p {
                return Err(Error::Invalid {
                    name: "exponent",
                    reason: format!(
                        "the {} law fixes the exponent to {p}; use law=\"power\" for {}",
                        self.law.name(),
                        self.exponent
                    ),
                });
            }
        }
        positive("level", self.level)?;
        if self.max_dispersion.is_nan() || self.max_dispersion <= self.min_dispersion {
            return Err(Error::Invalid {
                name: "max_dispersion",
                reason: format!(
                    "must be > min_dispersion = {} but found {}",
                    self.min_dispersion, self.max_dispersion
                ),
            });
        }
        if self.level < f64::MIN_POSITIVE {
            return Err(Error::Invalid {
                name: "level",
                reason: format!("must be a normal number but found {:e}", self.level),
            });
        }
        // The weight Qy = q₀ d^{-p} and its square root must be normal, positive numbers
        // wherever the clamp lets the eigenvalues go: at the start d₀ (clamped), at the floor and
        // at the ceiling. Otherwise Qy overflows (every step fails) or underflows to 0 (the
        // controller silently stops tracking).
        let checks = [
            ("max_dispersion", self.max_dispersion),
            ("min_dispersion", self.min_dispersion),
            (
                "initial_dispersion",
                self.clamp_dispersion(self.initial_dispersion),
            ),
        ];
        for (name, d) in checks {
            if !(d > 0.0 && d.is_finite()) {
                continue; // a floor of 0 or no ceiling: nothing to check at that end
            }
            let (w, r) = (self.weight(d), self.sqrt_weight(d));
            let normal = |v: f64| v.is_finite() && v >= f64::MIN_POSITIVE;
            if !(normal(w) && normal(r)) {
                return Err(Error::Invalid {
                    name,
                    reason: format!(
                        "at {d:e} the {} law (level {:e}, exponent {}) gives Qy = {w:e}, which {}",
                        self.law.name(),
                        self.level,
                        self.exponent,
                        if w.is_finite() {
                            "underflows"
                        } else {
                            "overflows"
                        }
                    ),
                });
            }
        }
        Ok(self)
    }

    /// The quadratic weight the law makes of one dispersion `d` (no clamping):
    /// `q₀/d` (precision), `q₀/d²` (factor), `q₀ d^{-p}` (power).
    pub fn weight(&self, d: f64) -> f64 {
        match self.law {
            Law::Precision => self.level / d,
            Law::Factor => self.level / (d * d),
            Law::Power => self.level * d.powf(-self.exponent),
        }
    }

    /// The square root of [`CovarianceTuning::weight`], computed without squaring back.
    pub fn sqrt_weight(&self, d: f64) -> f64 {
        let s = self.level.sqrt();
        match self.law {
            Law::Precision => s / d.sqrt(),
            Law::Factor => s / d,
            Law::Power => s * d.powf(-0.5 * self.exponent),
        }
    }

    /// `d` clamped to `[min_dispersion, max_dispersion]`.
    pub fn clamp_dispersion(&self, d: f64) -> f64 {
        d.max(self.min_dispersion).min(self.max_dispersion)
    }

    /// `λ_a`: the attack forgetting if one is set, else `λ`.
    pub fn attack_forgetting(&self) -> f64 {
        self.attack.unwrap_or(self.forgetting)
    }

    /// Half-time `ℓ½ = −ln 2 / ln λ` in steps.
    pub fn half_time(&self) -> f64 {
        -std::f64::consts::LN_2 / self.forgetting.ln()
    }

    /// `C̃_new = λ C̃ + (1−λ) φ e eᵀ` (paper eq. 22), with `λ_a` ([`CovarianceTuning::attack`])
    /// in place of `λ` when `φ‖e‖² > tr C̃`; kept normal by [`DISPERSION_FLOOR`]: a diagonal
    /// entry below it is raised to it, an off-diagonal entry smaller in magnitude is set to zero.
    /// An `Err` naming `e` when the result overflows (a finite but absurd prediction error);
    /// `out` is then unspecified.
    pub fn filter(&self, cov: MatRef<'_, f64>, e: &[f64], mut out: MatMut<'_, f64>) -> Result<()> {
        let lam = self.forgetting_for(cov, e);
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

impl CovarianceTuning {
    /// The forgetting factor the filter uses for sample `e` on estimate `C̃`: `λ_a` when
    /// `φ‖e‖² > tr C̃` (the sample is larger than the estimate), otherwise `λ`.
    pub fn forgetting_for(&self, cov: MatRef<'_, f64>, e: &[f64]) -> f64 {
        let attack = match self.attack {
            Some(a) if a != self.forgetting => a,
            _ => return self.forgetting,
        };
        let sample: f64 = self.phi * e.iter().map(|v| v * v).sum::<f64>();
        let trace: f64 = (0..e.len()).map(|i| cov[(i, i)]).sum();
        if sample > trace {
            attack
        } else {
            self.forgetting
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
    crate::mpc::model::check_finite_mat("errors", errors)?;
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
    /// `f64` elements [`Penalisation::new`] allocates for `ny × ny` covariances, as `f64`.
    pub fn elements(ny: usize) -> f64 {
        SymEigen::elements(ny)
    }

    /// Workspace for `ny × ny` covariances.
    pub fn new(ny: usize) -> Self {
        Self {
            eig: SymEigen::new(ny),
        }
    }

    /// Writes `Qy` and `Sy` (`SyᵀSy = Qy`) from `C̃ = V Λ Vᵀ` with `Λ` clamped to
    /// `[min_dispersion, max_dispersion]`: `Qy = V w(Λ) Vᵀ`, `Sy = w(Λ)^{1/2} Vᵀ` with `w` the law's
    /// [`CovarianceTuning::weight`] (`Precision`: `Qy = V Λ⁻¹ Vᵀ`, `Sy = Λ^{-1/2} Vᵀ`; `Factor`:
    /// `Qy = V Λ⁻² Vᵀ`, `Sy = Λ⁻¹ Vᵀ`; `Power`: `Qy = q₀ V Λ^{-p} Vᵀ`).
    pub fn apply(
        &mut self,
        tuning: &CovarianceTuning,
        cov: MatRef<'_, f64>,
        mut qy: MatMut<'_, f64>,
        mut sy: MatMut<'_, f64>,
    ) -> Result<()> {
        if cov.col_iter().any(|c| c.iter().any(|v| !v.is_finite())) {
            return Err(numerical(
                "tuning",
                "covariance C̃ is not finite: the prediction error overflowed (measurement out of \
                 range?)",
            ));
        }
        self.eig.decompose(cov)?;
        let floor = tuning.min_dispersion;
        let (lo, _) = self.eig.extremes();
        if lo.is_nan() || lo.max(floor) <= 0.0 {
            return Err(numerical(
                "tuning",
                format!(
                    "covariance C̃ is singular (smallest eigenvalue {lo:e}) and min_dispersion is \
                     0; set min_dispersion > 0"
                ),
            ));
        }
        self.eig
            .reconstruct(|l| tuning.weight(tuning.clamp_dispersion(l)), qy.rb_mut());
        self.eig.factor(
            |l| tuning.sqrt_weight(tuning.clamp_dispersion(l)),
            sy.rb_mut(),
        );
        let finite = |m: MatRef<'_, f64>| m.col_iter().all(|c| c.iter().all(|v| v.is_finite()));
        if !(finite(qy.rb()) && finite(sy.rb())) {
            return Err(numerical(
                "tuning",
                format!(
                    "tuned Qy overflows: the covariance C̃ fell too far below 1 (smallest \
                     eigenvalue {lo:e}, min_dispersion {floor:e}); raise min_dispersion"
                ),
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
