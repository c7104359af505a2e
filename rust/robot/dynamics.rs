//! Dynamics of the Moving-Slide robot (DESIGN §3, paper eq. 24): mass matrix, acceleration
//! `ÿ = f(y, ẏ) + g(y) u`, the state-dependent factorisation `ẋ = A_c(x) x + B_c(x) u` and its
//! exact zero-order-hold discretisation (`discretize` lives here). Stack only.

use nalgebra::{
    Cholesky, Const, Matrix3, Matrix3x4, Matrix4x3, Matrix6, SMatrix, Vector3, Vector4, Vector6,
};

use super::expm::zoh;
use super::kinematics::MovingSlide;
use crate::error::{check_finite, Error, Result};

/// Everything the dynamics need at one state: `J`, `J̇`, the Cholesky factor of `M` and `ẏ`.
struct Terms {
    /// `J(y)`.
    j: Matrix4x3<f64>,
    /// `J̇(y, ẏ)`.
    jd: Matrix4x3<f64>,
    /// `M = L Lᵀ`.
    chol: Cholesky<f64, Const<3>>,
    /// `ẏ`.
    vel: Vector3<f64>,
}

/// Splits `x = [y; ẏ]`.
fn split(x: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (
        x.fixed_rows::<3>(0).into_owned(),
        x.fixed_rows::<3>(3).into_owned(),
    )
}

impl MovingSlide {
    /// `M(y) = M_p + m_s JᵀJ` as its Cholesky factor; [`Error::Numerical`] if not SPD.
    fn factor_mass(&self, j: &Matrix4x3<f64>) -> Result<Cholesky<f64, Const<3>>> {
        let m = self.mp + j.transpose() * j * self.params.slider_mass;
        Cholesky::new(m).ok_or_else(|| {
            crate::error::numerical("robot", "mass matrix M is not positive definite")
        })
    }

    /// `J`, `J̇`, `chol(M)` at `x = [y; ẏ]` (the pose and velocity are checked, not `x` as a whole).
    fn terms(&self, pose: &Vector3<f64>, vel: &Vector3<f64>) -> Result<Terms> {
        let g = self.geometry(pose)?;
        let j = self.jacobian_of(&g);
        let jd = self.jacobian_dot_of(&g, vel);
        let chol = self.factor_mass(&j)?;
        Ok(Terms {
            j,
            jd,
            chol,
            vel: *vel,
        })
    }

    /// Slider-side force-to-velocity map `bJ + m_s J̇` (4×3).
    fn slider_damping(&self, t: &Terms) -> Matrix4x3<f64> {
        t.j * self.params.slider_friction + t.jd * self.params.slider_mass
    }

    /// Mass matrix `M(y) = M_p + m_s JᵀJ` with `M_p = diag(m, m, I)`.
    pub fn mass_matrix(&self, pose: &Vector3<f64>) -> Result<Matrix3<f64>> {
        let j = self.jacobian(pose)?;
        Ok(self.mp + j.transpose() * j * self.params.slider_mass)
    }

    /// Acceleration without checking `x`, `u` (used by the integrator on its stage states).
    pub(super) fn acceleration_unchecked(
        &self,
        pose: &Vector3<f64>,
        vel: &Vector3<f64>,
        u: &Vector4<f64>,
    ) -> Result<Vector3<f64>> {
        let t = self.terms(pose, vel)?;
        let rhs = t.j.transpose() * (u - self.slider_damping(&t) * t.vel);
        let acc = t.chol.solve(&rhs);
        if acc.iter().all(|v| v.is_finite()) {
            Ok(acc)
        } else {
            Err(crate::error::numerical(
                "robot",
                "acceleration is not finite",
            ))
        }
    }

    /// Acceleration `ÿ = M⁻¹(Jᵀu − Jᵀ(bJ + m_s J̇)ẏ) = f(y, ẏ) + g(y) u` at `x = [y; ẏ]`.
    pub fn acceleration(&self, x: &Vector6<f64>, u: &Vector4<f64>) -> Result<Vector3<f64>> {
        check_finite("x", x.as_slice())?;
        check_finite("u", u.as_slice())?;
        let (pose, vel) = split(x);
        self.acceleration_unchecked(&pose, &vel, u)
    }

    /// Drift `f(y, ẏ) = −M⁻¹Jᵀ(bJ + m_s J̇)ẏ` (the acceleration at `u = 0`).
    pub fn drift(&self, x: &Vector6<f64>) -> Result<Vector3<f64>> {
        self.acceleration(x, &Vector4::zeros())
    }

    /// Input gain `g(y) = M⁻¹Jᵀ` (3×4).
    pub fn input_gain(&self, pose: &Vector3<f64>) -> Result<Matrix3x4<f64>> {
        let j = self.jacobian(pose)?;
        let chol = self.factor_mass(&j)?;
        Ok(chol.solve(&j.transpose()))
    }

    /// State-dependent factorisation `A_c = [[0, I], [0, F]]`, `F = −M⁻¹Jᵀ(bJ + m_s J̇)`,
    /// `B_c = [[0], [g]]`, `g = M⁻¹Jᵀ`, so that `ẋ = A_c(x) x + B_c(x) u`.
    pub fn continuous(&self, x: &Vector6<f64>) -> Result<(Matrix6<f64>, SMatrix<f64, 6, 4>)> {
        check_finite("x", x.as_slice())?;
        let (pose, vel) = split(x);
        let t = self.terms(&pose, &vel)?;
        let jt = t.j.transpose();
        let f = -t.chol.solve(&(jt * self.slider_damping(&t)));
        let g = t.chol.solve(&jt);
        let mut ac = Matrix6::zeros();
        ac.fixed_view_mut::<3, 3>(0, 3).fill_with_identity();
        ac.fixed_view_mut::<3, 3>(3, 3).copy_from(&f);
        let mut bc = SMatrix::<f64, 6, 4>::zeros();
        bc.fixed_view_mut::<3, 4>(3, 0).copy_from(&g);
        if ac.iter().chain(bc.iter()).all(|v| v.is_finite()) {
            Ok((ac, bc))
        } else {
            Err(crate::error::numerical(
                "robot",
                "continuous model is not finite",
            ))
        }
    }

    /// Discrete model `(A_k, B_k)` = exact zero-order hold at `ts` of `(A_c(x), B_c(x))`
    /// (matrix exponential of the 10×10 augmented matrix, see [`zoh`]).
    pub fn discretize(
        &self,
        x: &Vector6<f64>,
        ts: f64,
    ) -> Result<(Matrix6<f64>, SMatrix<f64, 6, 4>)> {
        if !(ts.is_finite() && ts > 0.0) {
            return Err(Error::Invalid {
                name: "ts",
                reason: format!("must be positive and finite, found {ts}"),
            });
        }
        let (ac, bc) = self.continuous(x)?;
        let (ad, bd) = zoh(&ac, &bc, ts);
        if ad.iter().chain(bd.iter()).all(|v| v.is_finite()) {
            Ok((ad, bd))
        } else {
            Err(crate::error::numerical(
                "robot",
                "discrete model is not finite",
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::expm::expm;
    use super::super::params::{MovingSlideParams, WORKSPACE};
    use super::*;

    fn robot() -> MovingSlide {
        MovingSlide::new(MovingSlideParams::default()).unwrap()
    }

    fn states() -> Vec<Vector6<f64>> {
        let [xw, yw, pw] = WORKSPACE;
        vec![
            Vector6::zeros(),
            Vector6::new(0.0, 0.0, 0.0, 0.06, -0.02, 0.1),
            Vector6::new(xw, -yw, pw, -0.05, 0.04, -0.3),
            Vector6::new(-xw, yw, -pw, 0.1, 0.1, 0.5),
            Vector6::new(0.05, 0.1, 0.02, -0.2, 0.0, 1.0),
        ]
    }

    const U: [f64; 4] = [40.0, -25.0, 10.0, 70.0];

    #[test]
    fn mass_matrix_is_symmetric_positive_definite() {
        let r = robot();
        for x in states() {
            let (pose, _) = split(&x);
            let m = r.mass_matrix(&pose).unwrap();
            assert!((m - m.transpose()).amax() < 1e-15);
            assert!(m.symmetric_eigenvalues().min() >= 0.06 - 1e-12);
            // At the centre the x-direction mass is m + 4 m_s (all slider rows have J_i1 = 1).
            if x == Vector6::zeros() {
                assert!((m[(0, 0)] - 14.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn factorisation_reproduces_drift_and_acceleration() {
        let r = robot();
        let u = Vector4::from(U);
        for x in states() {
            let (pose, vel) = split(&x);
            let (ac, bc) = r.continuous(&x).unwrap();
            let f = ac.fixed_view::<3, 3>(3, 3) * vel;
            let drift = r.drift(&x).unwrap();
            assert!((f - drift).amax() < 1e-12 * (1.0 + drift.amax()), "{x}");
            let g = r.input_gain(&pose).unwrap();
            assert!((bc.fixed_view::<3, 4>(3, 0) - g).amax() < 1e-15);
            let acc = r.acceleration(&x, &u).unwrap();
            assert!((drift + g * u - acc).amax() < 1e-10 * acc.amax());
            let xdot = ac * x + bc * u;
            assert!((xdot.fixed_rows::<3>(0) - vel).amax() < 1e-15);
            assert!(
                (xdot.fixed_rows::<3>(3) - acc).amax() < 1e-10 * acc.amax(),
                "{x}"
            );
            // The structure: zero top-left/bottom-left blocks, identity top-right, zero top of B_c.
            assert_eq!(ac.fixed_view::<3, 3>(0, 0), Matrix3::zeros());
            assert_eq!(ac.fixed_view::<3, 3>(3, 0), Matrix3::zeros());
            assert_eq!(ac.fixed_view::<3, 3>(0, 3), Matrix3::identity());
            assert_eq!(bc.fixed_view::<3, 4>(0, 0), SMatrix::<f64, 3, 4>::zeros());
        }
    }

    #[test]
    fn acceleration_satisfies_virtual_power_equation() {
        // M ÿ = Jᵀu − Jᵀ(bJ + m_s J̇)ẏ, checked with independently assembled terms.
        let r = robot();
        let u = Vector4::from(U);
        for x in states() {
            let (pose, vel) = split(&x);
            let j = r.jacobian(&pose).unwrap();
            let jd = r.jacobian_dot(&pose, &vel).unwrap();
            let m = r.mass_matrix(&pose).unwrap();
            let acc = r.acceleration(&x, &u).unwrap();
            let lhs = m * acc;
            let rhs = j.transpose() * u - j.transpose() * (j * 20.0 + jd * 2.0) * vel;
            assert!((lhs - rhs).amax() < 1e-10 * rhs.amax());
        }
    }

    #[test]
    fn discretize_is_expm_of_augmented_matrix() {
        let r = robot();
        let ts = 0.02;
        for x in states() {
            let (ac, bc) = r.continuous(&x).unwrap();
            let (ad, bd) = r.discretize(&x, ts).unwrap();
            assert!((ad - expm(&(ac * ts))).amax() < 1e-14);
            // B = ∫₀^ts e^{A_c τ} dτ B_c by composite Simpson (fine grid).
            let n = 200;
            let h = ts / n as f64;
            let mut integral = Matrix6::zeros();
            for k in 0..=n {
                let w = if k == 0 || k == n {
                    1.0
                } else if k % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                integral += expm(&(ac * (k as f64 * h))) * w;
            }
            let bq = integral * (h / 3.0) * bc;
            assert!((bd - bq).amax() < 1e-12 * bd.amax(), "{}", (bd - bq).amax());
        }
    }

    #[test]
    fn argument_errors() {
        let r = robot();
        let x = Vector6::zeros();
        for ts in [0.0, -0.01, f64::NAN, f64::INFINITY] {
            match r.discretize(&x, ts) {
                Err(Error::Invalid { name: "ts", .. }) => {}
                other => panic!("ts = {ts}: {other:?}"),
            }
        }
        let mut bad = x;
        bad[4] = f64::NAN;
        assert_eq!(
            r.acceleration(&bad, &Vector4::zeros()).unwrap_err(),
            Error::NonFinite { name: "x" }
        );
        assert_eq!(
            r.continuous(&bad).unwrap_err(),
            Error::NonFinite { name: "x" }
        );
        assert_eq!(
            r.acceleration(&x, &Vector4::new(0.0, f64::INFINITY, 0.0, 0.0))
                .unwrap_err(),
            Error::NonFinite { name: "u" }
        );
        let far = Vector6::new(0.0, -0.5, 0.0, 0.0, 0.0, 0.0);
        for e in [
            r.acceleration(&far, &Vector4::zeros()).unwrap_err(),
            r.continuous(&far).unwrap_err(),
            r.discretize(&far, 0.02).unwrap_err(),
        ] {
            assert!(matches!(e, Error::Unreachable { link: 1, .. }), "{e:?}");
        }
    }
}
