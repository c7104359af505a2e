//! Kinematics of the Moving-Slide robot (DESIGN §3): inverse kinematics `s(y)`, Jacobian
//! `J = ∂s/∂y` and its time derivative `J̇` along `ẏ`, all analytic and stack-only.

use nalgebra::{Matrix3, Matrix4x3, Vector3, Vector4};

use super::params::{MovingSlideParams, BRANCH};
use crate::error::{check_finite, Error, Result};

/// Relative reach tolerance τ: link i is unreachable when `L² − (P_iy − Y_i)² ≤ τ L²`.
pub(super) const REACH_TOL: f64 = 1e-12;

/// The Moving-Slide robot: validated parameters plus precomputed constants `Y_i`, `σ_i`, `r_i`, `M_p`.
#[derive(Clone, Debug)]
pub struct MovingSlide {
    /// The validated parameters.
    pub(super) params: MovingSlideParams,
    /// Rail ordinates `Y_i`.
    pub(super) rail: [f64; 4],
    /// Branch signs `σ_i`.
    pub(super) sigma: [f64; 4],
    /// Platform-frame joints `r_i`.
    pub(super) joints: [[f64; 2]; 4],
    /// `L²`.
    pub(super) link_sq: f64,
    /// Platform mass matrix `M_p = diag(m, m, I)`.
    pub(super) mp: Matrix3<f64>,
}

/// Per-link geometry at one pose: rotated joint `R(ψ) r_i`, joint abscissa `P_ix`,
/// height above the rail `d_i = P_iy − Y_i` and horizontal link extent `w_i = √(L² − d_i²)`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Geometry {
    /// `(R(ψ) r_i)_x`.
    pub rx: [f64; 4],
    /// `(R(ψ) r_i)_y`.
    pub ry: [f64; 4],
    /// `P_ix`.
    pub px: [f64; 4],
    /// `d_i = P_iy − Y_i`.
    pub d: [f64; 4],
    /// `w_i = √(L² − d_i²) > 0`.
    pub w: [f64; 4],
}

impl MovingSlide {
    /// Builds the robot from validated parameters `p` (see [`MovingSlideParams::validate`]).
    pub fn new(p: MovingSlideParams) -> Result<Self> {
        p.validate()?;
        Ok(Self {
            params: p,
            rail: p.rails(),
            sigma: BRANCH,
            joints: p.joints,
            link_sq: p.link_length * p.link_length,
            mp: Matrix3::from_diagonal(&Vector3::new(
                p.platform_mass,
                p.platform_mass,
                p.platform_inertia,
            )),
        })
    }

    /// The parameters the robot was built from.
    pub fn params(&self) -> &MovingSlideParams {
        &self.params
    }

    /// Link geometry at pose `y = (x, y, ψ)`; [`Error::Unreachable`] if `L² − d_i² ≤ τ L²`.
    pub(super) fn geometry(&self, pose: &Vector3<f64>) -> Result<Geometry> {
        check_finite("pose", pose.as_slice())?;
        let (s, c) = pose[2].sin_cos();
        let mut g = Geometry {
            rx: [0.0; 4],
            ry: [0.0; 4],
            px: [0.0; 4],
            d: [0.0; 4],
            w: [0.0; 4],
        };
        for i in 0..4 {
            let [a, b] = self.joints[i];
            let rx = c * a - s * b;
            let ry = s * a + c * b;
            let px = pose[0] + rx;
            let py = pose[1] + ry;
            let d = py - self.rail[i];
            let w2 = self.link_sq - d * d;
            if w2.is_nan() || w2 <= REACH_TOL * self.link_sq {
                return Err(Error::Unreachable {
                    link: i + 1,
                    reason: format!(
                        "joint {} at ({:.6}, {:.6}) m is {:.6} m from its rail Y = {} m, \
                         link length {} m",
                        i + 1,
                        px,
                        py,
                        d.abs(),
                        self.rail[i],
                        self.params.link_length
                    ),
                });
            }
            g.rx[i] = rx;
            g.ry[i] = ry;
            g.px[i] = px;
            g.d[i] = d;
            g.w[i] = w2.sqrt();
        }
        Ok(g)
    }

    /// Inverse kinematics `s_i = P_ix + σ_i √(L² − (P_iy − Y_i)²)` with `P_i = p + R(ψ) r_i`.
    pub fn inverse_kinematics(&self, pose: &Vector3<f64>) -> Result<Vector4<f64>> {
        let g = self.geometry(pose)?;
        Ok(Vector4::from_fn(|i, _| g.px[i] + self.sigma[i] * g.w[i]))
    }

    /// Jacobian `J = ∂s/∂y` (4×3), row i `[1, −σ_i k_i, −r̃_iy − σ_i k_i r̃_ix]` with `k_i = d_i / w_i`.
    pub fn jacobian(&self, pose: &Vector3<f64>) -> Result<Matrix4x3<f64>> {
        let g = self.geometry(pose)?;
        Ok(self.jacobian_of(&g))
    }

    /// `J` from precomputed link geometry.
    pub(super) fn jacobian_of(&self, g: &Geometry) -> Matrix4x3<f64> {
        let mut j = Matrix4x3::zeros();
        for i in 0..4 {
            let sk = self.sigma[i] * g.d[i] / g.w[i];
            j[(i, 0)] = 1.0;
            j[(i, 1)] = -sk;
            j[(i, 2)] = -g.ry[i] - sk * g.rx[i];
        }
        j
    }

    /// Time derivative `J̇ = d/dt J(y)` along `ẏ = vel` (4×3), with `k̇_i = L² ḋ_i / w_i³`.
    pub fn jacobian_dot(&self, pose: &Vector3<f64>, vel: &Vector3<f64>) -> Result<Matrix4x3<f64>> {
        check_finite("velocity", vel.as_slice())?;
        let g = self.geometry(pose)?;
        let jd = self.jacobian_dot_of(&g, vel);
        if jd.iter().all(|v| v.is_finite()) {
            Ok(jd)
        } else {
            Err(Error::Invalid {
                name: "velocity",
                reason: "too large: J̇ overflows".into(),
            })
        }
    }

    /// `J̇` from precomputed link geometry and `ẏ`.
    pub(super) fn jacobian_dot_of(&self, g: &Geometry, vel: &Vector3<f64>) -> Matrix4x3<f64> {
        let psid = vel[2];
        let mut jd = Matrix4x3::zeros();
        for i in 0..4 {
            let sigma = self.sigma[i];
            let (rx, ry, w) = (g.rx[i], g.ry[i], g.w[i]);
            let k = g.d[i] / w;
            // ḋ_i = ẏ + r̃_ix ψ̇ ; d/dt (r̃_x, r̃_y) = (−r̃_y, r̃_x) ψ̇.
            let dd = vel[1] + rx * psid;
            let kd = self.link_sq * dd / (w * w * w);
            jd[(i, 1)] = -sigma * kd;
            jd[(i, 2)] = -rx * psid - sigma * (kd * rx - k * ry * psid);
        }
        jd
    }
}

#[cfg(test)]
mod tests {
    use super::super::params::WORKSPACE;
    use super::*;

    fn robot() -> MovingSlide {
        MovingSlide::new(MovingSlideParams::default()).unwrap()
    }

    /// Centre plus the 8 workspace corners (±x̄, ±ȳ, ±ψ̄).
    pub(crate) fn test_poses() -> Vec<Vector3<f64>> {
        let [xw, yw, pw] = WORKSPACE;
        let mut v = vec![Vector3::zeros()];
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for sp in [-1.0, 1.0] {
                    v.push(Vector3::new(sx * xw, sy * yw, sp * pw));
                }
            }
        }
        v.push(Vector3::new(0.07, -0.03, 0.05));
        v
    }

    #[test]
    fn robot_is_clone_debug_send_sync() {
        fn check<T: Clone + std::fmt::Debug + Send + Sync>() {}
        check::<MovingSlide>();
        let r = robot();
        assert_eq!(*r.clone().params(), MovingSlideParams::default());
        assert!(matches!(
            MovingSlide::new(MovingSlideParams {
                link_length: 0.5,
                ..Default::default()
            }),
            Err(Error::Invalid {
                name: "link_length",
                ..
            })
        ));
    }

    #[test]
    fn ik_at_centre_matches_hand_calculation() {
        let r = robot();
        let s = r.inverse_kinematics(&Vector3::zeros()).unwrap();
        let w = (0.36f64 - 0.4 * 0.4).sqrt();
        let expect = Vector4::new(-0.15 - w, 0.15 + w, -0.15 - w, 0.15 + w);
        assert!((s - expect).amax() < 1e-15, "{s}");
        // Closing the loop: every link has length L.
        let pose = Vector3::new(0.1, -0.12, 0.15);
        let s = r.inverse_kinematics(&pose).unwrap();
        let (sn, cs) = pose[2].sin_cos();
        for i in 0..4 {
            let [a, b] = r.joints[i];
            let px = pose[0] + cs * a - sn * b;
            let py = pose[1] + sn * a + cs * b;
            let len = ((s[i] - px).powi(2) + (r.rail[i] - py).powi(2)).sqrt();
            assert!((len - 0.6).abs() < 1e-14);
            assert_eq!((s[i] - px).signum(), BRANCH[i]);
        }
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let r = robot();
        let h = 1e-6;
        for pose in test_poses() {
            let j = r.jacobian(&pose).unwrap();
            for c in 0..3 {
                let mut e = Vector3::zeros();
                e[c] = h;
                let fd = (r.inverse_kinematics(&(pose + e)).unwrap()
                    - r.inverse_kinematics(&(pose - e)).unwrap())
                    / (2.0 * h);
                let err = (fd - j.column(c)).amax();
                assert!(err < 1e-8 * (1.0 + j.amax()), "pose {pose} col {c}: {err}");
            }
        }
    }

    #[test]
    fn jacobian_dot_matches_central_differences() {
        let r = robot();
        let h = 1e-6;
        let vels = [
            Vector3::new(0.05, -0.04, 0.3),
            Vector3::new(-0.2, 0.1, -1.0),
            Vector3::new(0.0, 0.0, 0.0),
        ];
        for pose in test_poses() {
            for vel in vels {
                let jd = r.jacobian_dot(&pose, &vel).unwrap();
                let fd = (r.jacobian(&(pose + vel * h)).unwrap()
                    - r.jacobian(&(pose - vel * h)).unwrap())
                    / (2.0 * h);
                let err = (fd - jd).amax();
                assert!(
                    err < 1e-7 * (1.0 + jd.amax()),
                    "pose {pose} vel {vel}: {err}"
                );
            }
        }
    }

    #[test]
    fn unreachable_poses_name_the_link() {
        let r = robot();
        let psi = 30f64.to_radians();
        let cases = [
            (Vector3::new(0.0, 0.5, 0.0), 3),
            (Vector3::new(0.0, -0.5, 0.0), 1),
            (Vector3::new(0.0, 0.2, psi), 4),
            (Vector3::new(0.0, -0.2, -psi), 2),
        ];
        for (pose, link) in cases {
            for res in [
                r.inverse_kinematics(&pose).map(|_| ()),
                r.jacobian(&pose).map(|_| ()),
                r.jacobian_dot(&pose, &Vector3::zeros()).map(|_| ()),
            ] {
                match res {
                    Err(Error::Unreachable { link: l, reason }) => {
                        assert_eq!(l, link, "{pose}: {reason}");
                        assert!(reason.contains("link length 0.6"), "{reason}");
                    }
                    other => panic!("{pose}: expected Unreachable, got {other:?}"),
                }
            }
        }
        // Exactly at full stretch (w = 0) is unreachable too, never a NaN.
        let pose = Vector3::new(0.0, 0.45 - 0.6 - 0.05, 0.0);
        assert!(matches!(
            r.jacobian(&pose),
            Err(Error::Unreachable { link: 1, .. })
        ));
    }

    #[test]
    fn non_finite_inputs_are_rejected() {
        let r = robot();
        let bad = Vector3::new(0.0, f64::NAN, 0.0);
        assert_eq!(
            r.inverse_kinematics(&bad).unwrap_err(),
            Error::NonFinite { name: "pose" }
        );
        assert_eq!(
            r.jacobian_dot(&Vector3::zeros(), &Vector3::new(f64::INFINITY, 0.0, 0.0))
                .unwrap_err(),
            Error::NonFinite { name: "velocity" }
        );
    }

    #[test]
    fn workspace_corners_are_reachable_and_print_singular_values() {
        let r = robot();
        println!("singular values of J (4x3) at centre and workspace corners:");
        for pose in test_poses().into_iter().take(9) {
            let j = r.jacobian(&pose).unwrap();
            let sv = j.svd(false, false).singular_values;
            println!(
                "  pose (x={:+.2}, y={:+.2}, psi={:+5.1} deg): sigma = [{:.6}, {:.6}, {:.6}], cond = {:.3}",
                pose[0],
                pose[1],
                pose[2].to_degrees(),
                sv[0],
                sv[1],
                sv[2],
                sv[0] / sv[2]
            );
            assert!(sv.min() > 0.1);
        }
    }
}
