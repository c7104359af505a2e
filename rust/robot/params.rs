//! Physical parameters of the Moving-Slide robot (DESIGN §3) and their validation.

use crate::error::{Error, Result};

/// Workspace half-widths `[x̄, ȳ, ψ̄] = [0.20 m, 0.15 m, 10°]`: `|x| ≤ x̄`, `|y| ≤ ȳ`, `|ψ| ≤ ψ̄` (DESIGN §3).
pub const WORKSPACE: [f64; 3] = [0.20, 0.15, 10.0 * std::f64::consts::PI / 180.0];

/// Reach margin μ: every link must satisfy `√(L² − (P_iy − Y_i)²) ≥ μ L` over the whole workspace.
pub const REACH_MARGIN: f64 = 0.1;

/// Branch signs `σ_i` (DESIGN §3): sliders 1, 3 outboard to the left (−1), sliders 2, 4 to the right (+1).
pub const BRANCH: [f64; 4] = [-1.0, 1.0, -1.0, 1.0];

/// Physical parameters of the Moving-Slide robot; `Default` gives the values of DESIGN §3.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MovingSlideParams {
    /// Rail offset `Y` (m): sliders 1, 2 run on `Y = +rail_y`, sliders 3, 4 on `Y = −rail_y`.
    pub rail_y: f64,
    /// Platform joints `r_i = (r_ix, r_iy)` in the platform frame (m), i = 1..4.
    pub joints: [[f64; 2]; 4],
    /// Link length `L` (m).
    pub link_length: f64,
    /// Platform mass `m` (kg).
    pub platform_mass: f64,
    /// Platform inertia `I` about its centre (kg m²).
    pub platform_inertia: f64,
    /// Slider mass `m_s` (kg) (each).
    pub slider_mass: f64,
    /// Slider viscous friction `b` (N s/m) (each).
    pub slider_friction: f64,
    /// Drive force limit `u_max` (N): `|u_i| ≤ u_max`.
    pub force_limit: f64,
}

impl Default for MovingSlideParams {
    fn default() -> Self {
        Self {
            rail_y: 0.45,
            joints: [[-0.15, 0.05], [0.15, 0.05], [-0.15, -0.05], [0.15, -0.05]],
            link_length: 0.60,
            platform_mass: 6.0,
            platform_inertia: 0.06,
            slider_mass: 2.0,
            slider_friction: 20.0,
            force_limit: 300.0,
        }
    }
}

/// Fails with [`Error::Invalid`] unless `0 < v < ∞`.
fn positive_finite(name: &'static str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Error::Invalid {
            name,
            reason: format!("must be positive and finite, found {v}"),
        })
    }
}

/// Largest length (m) accepted for the geometry: far beyond any planar robot, small enough that
/// squares of lengths stay far from overflow.
pub const MAX_LENGTH: f64 = 1e3;

fn length(name: &'static str, v: f64) -> Result<()> {
    positive_finite(name, v)?;
    if v > MAX_LENGTH {
        return Err(Error::Invalid {
            name,
            reason: format!("must be at most {MAX_LENGTH} m, found {v}"),
        });
    }
    Ok(())
}

impl MovingSlideParams {
    /// Rail ordinates `Y_i = [+Y, +Y, −Y, −Y]` of sliders 1..4.
    pub fn rails(&self) -> [f64; 4] {
        [self.rail_y, self.rail_y, -self.rail_y, -self.rail_y]
    }

    /// Checks the physical parameters and that every link reaches its rail with margin
    /// `√(L² − (P_iy − Y_i)²) ≥ μ L` ([`REACH_MARGIN`]) over the whole [`WORKSPACE`].
    pub fn validate(&self) -> Result<()> {
        length("rail_y", self.rail_y)?;
        if !self
            .joints
            .iter()
            .flatten()
            .all(|v| v.is_finite() && v.abs() <= MAX_LENGTH)
        {
            return Err(Error::Invalid {
                name: "joints",
                reason: format!(
                    "must be finite and within ±{MAX_LENGTH} m, found {:?}",
                    self.joints
                ),
            });
        }
        length("link_length", self.link_length)?;
        positive_finite("platform_mass", self.platform_mass)?;
        positive_finite("platform_inertia", self.platform_inertia)?;
        positive_finite("slider_mass", self.slider_mass)?;
        if !(self.slider_friction.is_finite() && self.slider_friction >= 0.0) {
            return Err(Error::Invalid {
                name: "slider_friction",
                reason: format!("must be finite and >= 0, found {}", self.slider_friction),
            });
        }
        // +inf is accepted and means "no force limit"; NaN, 0 and negatives are not.
        if self.force_limit.is_nan() || self.force_limit <= 0.0 {
            return Err(Error::Invalid {
                name: "force_limit",
                reason: format!("must be positive, found {}", self.force_limit),
            });
        }
        self.check_reach()
    }

    /// Reach check over the workspace corners `(±x̄, ±ȳ, ψ)` with ψ ∈ {−ψ̄, 0, +ψ̄} plus, per
    /// joint, the interior ψ where its height `sinψ r_ix + cosψ r_iy` is extremal; since
    /// `P_iy` is affine in `y` and independent of `x`, this covers the whole workspace. The
    /// first link that fails is named, with its worst pose and the shortest length that reaches.
    fn check_reach(&self) -> Result<()> {
        let [xw, yw, pw] = WORKSPACE;
        let l = self.link_length;
        let rails = self.rails();
        let need_factor = 1.0 / (1.0 - REACH_MARGIN * REACH_MARGIN).sqrt();
        for (i, (&[a, b], &rail)) in self.joints.iter().zip(rails.iter()).enumerate() {
            // Stationary points of sinψ a + cosψ b: tanψ = a / b.
            let crit = a.atan2(b);
            let crit2 = crit - crit.signum() * std::f64::consts::PI;
            let candidates = [-pw, 0.0, pw, crit, crit2];
            // The worst pose of this link: the largest |P_iy − Y_i| over the candidates.
            let (mut worst, mut at) = (-1.0_f64, (0.0, 0.0));
            for &y in &[-yw, yw] {
                for &psi in candidates.iter().filter(|p| p.abs() <= pw) {
                    let (s, c) = psi.sin_cos();
                    let d = (y + s * a + c * b - rail).abs();
                    if d > worst {
                        (worst, at) = (d, (y, psi));
                    }
                }
            }
            if l * l - worst * worst < (REACH_MARGIN * l).powi(2) {
                return Err(Error::Invalid {
                    name: "link_length",
                    reason: format!(
                        "link {} must be at least {:.6} m to reach its rail (Y = {:.6} m) \
                         with margin {} over the workspace (worst pose x = ±{}, y = {:.3}, \
                         psi = {:.3} deg), found {} m",
                        i + 1,
                        worst * need_factor,
                        rail,
                        REACH_MARGIN,
                        xw,
                        at.0,
                        at.1.to_degrees(),
                        l
                    ),
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn invalid_name(p: MovingSlideParams) -> &'static str {
        match p.validate() {
            Err(Error::Invalid { name, .. }) => name,
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[test]
    fn default_is_design_values_and_valid() {
        let p = MovingSlideParams::default();
        assert_eq!(p.rail_y, 0.45);
        assert_eq!(p.link_length, 0.60);
        assert_eq!(p.joints[2], [-0.15, -0.05]);
        assert_eq!(p.force_limit, 300.0);
        p.validate().unwrap();
        assert_eq!(p.rails(), [0.45, 0.45, -0.45, -0.45]);
    }

    #[test]
    fn scalar_parameters_are_checked_by_name() {
        let d = MovingSlideParams::default();
        let cases: Vec<(MovingSlideParams, &str)> = vec![
            (
                MovingSlideParams {
                    rail_y: f64::INFINITY,
                    ..d
                },
                "rail_y",
            ),
            (MovingSlideParams { rail_y: 0.0, ..d }, "rail_y"),
            (
                MovingSlideParams {
                    link_length: -0.6,
                    ..d
                },
                "link_length",
            ),
            (
                MovingSlideParams {
                    platform_mass: 0.0,
                    ..d
                },
                "platform_mass",
            ),
            (
                MovingSlideParams {
                    platform_mass: f64::NAN,
                    ..d
                },
                "platform_mass",
            ),
            (
                MovingSlideParams {
                    platform_inertia: -1.0,
                    ..d
                },
                "platform_inertia",
            ),
            (
                MovingSlideParams {
                    slider_mass: f64::INFINITY,
                    ..d
                },
                "slider_mass",
            ),
            (
                MovingSlideParams {
                    slider_friction: -0.1,
                    ..d
                },
                "slider_friction",
            ),
            (
                MovingSlideParams {
                    slider_friction: f64::NAN,
                    ..d
                },
                "slider_friction",
            ),
            (
                MovingSlideParams {
                    force_limit: 0.0,
                    ..d
                },
                "force_limit",
            ),
            (
                MovingSlideParams {
                    force_limit: f64::NAN,
                    ..d
                },
                "force_limit",
            ),
        ];
        for (p, name) in cases {
            assert_eq!(invalid_name(p), name, "{p:?}");
        }
        let mut p = d;
        p.joints[3][1] = f64::NAN;
        assert_eq!(invalid_name(p), "joints");
        // Zero friction and an infinite force limit are allowed.
        MovingSlideParams {
            slider_friction: 0.0,
            force_limit: f64::INFINITY,
            ..d
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn short_links_are_rejected() {
        let d = MovingSlideParams::default();
        // Worst default joint height is 0.5768 m from its rail: L must be ≥ 0.5797 m.
        MovingSlideParams {
            link_length: 0.58,
            ..d
        }
        .validate()
        .unwrap();
        for l in [0.579, 0.55, 0.3] {
            let err = MovingSlideParams {
                link_length: l,
                ..d
            }
            .validate()
            .unwrap_err();
            match err {
                Error::Invalid { name, reason } => {
                    assert_eq!(name, "link_length");
                    assert!(reason.contains("link "), "{reason}");
                }
                e => panic!("{e:?}"),
            }
        }
    }

    #[test]
    fn the_reported_length_is_the_shortest_that_reaches() {
        // The message names the worst pose of the failing link: its "at least" length passes,
        // a length a little shorter fails (whichever joint or rail made the link short).
        let d = MovingSlideParams::default();
        let mut crossed = d;
        crossed.joints = [[0.0, -0.05], [0.0, -0.05], [0.0, 0.05], [0.0, 0.05]];
        let mut shifted = d;
        shifted.joints[2] = [0.1, -0.2];
        for base in [d, crossed, shifted] {
            let p = MovingSlideParams {
                link_length: 0.3,
                ..base
            };
            let Err(Error::Invalid { name, reason }) = p.validate() else {
                panic!("0.3 m links must be refused")
            };
            assert_eq!(name, "link_length");
            let need: f64 = reason
                .split("at least ")
                .nth(1)
                .and_then(|r| r.split(' ').next())
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("no length in {reason}"));
            let ok = MovingSlideParams {
                link_length: need + 1e-6,
                ..base
            };
            ok.validate().unwrap();
            let short = MovingSlideParams {
                link_length: need - 1e-5,
                ..base
            };
            assert!(short.validate().is_err(), "{need}");
        }
    }

    #[test]
    fn interior_psi_extremum_is_checked() {
        // Crossed links: joints below the centre go to the upper rail and vice versa. Their
        // worst height is at ψ = 0, not at ψ = ±10°.
        let d = MovingSlideParams::default();
        let mut p = MovingSlideParams {
            joints: [[0.0, -0.05], [0.0, -0.05], [0.0, 0.05], [0.0, 0.05]],
            ..d
        };
        // Worst |d| = 0.15 + 0.05 + 0.45 = 0.65 at ψ = 0: L ≥ 0.65 / √0.99 = 0.653275;
        // the ±10° corners alone would only ask for 0.652508.
        p.link_length = 0.6534;
        p.validate().unwrap();
        p.link_length = 0.6530;
        assert_eq!(invalid_name(p), "link_length");
    }
}
