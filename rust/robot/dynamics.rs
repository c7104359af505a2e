//! Dynamics of the Moving-Slide robot (DESIGN §3, paper eq. 24): mass matrix, acceleration
//! `ÿ = f(y, ẏ) + g(y) u`, the state-dependent factorisation `ẋ = A_c(x) x + B_c(x) u` and its
//! exact zero-order-hold discretisation (`discretize` lives here). Stack only.

use nalgebra::{
    Cholesky, Const, Matrix3, Matrix3x4, Matrix4x3, Matrix6, SMatrix, Vector3, Vector4, Vector6,
};

use super::expm::{zoh, zoh_structured};
use super::kinematics::{MovingSlide, REACH_TOL};
use super::params::BRANCH;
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

/// A row-major 3 × 3 block.
type Block3 = [[f64; 3]; 3];
/// A row-major 3 × 4 block.
type Block34 = [[f64; 4]; 3];

/// Every value finite (no early exit: a branch-free reduction).
#[inline(always)]
fn all_finite(v: &[f64]) -> bool {
    v.iter().fold(true, |ok, x| ok & x.is_finite())
}

/// Splits `x = [y; ẏ]`.
fn split(x: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>) {
    (
        x.fixed_rows::<3>(0).into_owned(),
        x.fixed_rows::<3>(3).into_owned(),
    )
}

/// The dynamics' terms at one state in closed form (the hot path of the plant and of
/// [`MovingSlide::continuous`]): columns 1, 2 of `J` (its column 0 is all ones), of `J̇` (its
/// column 0 is zero) and `M⁻¹` by cofactors (one division), straight-line code on stack arrays.
/// `ok` is false if a link is not reachable ([`MovingSlide::geometry`]'s test) or `M` did not
/// factor; the values are then meaningless and the caller falls back to the checked path,
/// which reports the error.
#[derive(Clone, Copy)]
pub(super) struct Closed {
    /// `J_i1 = −σ_i k_i`.
    pub j1: [f64; 4],
    /// `J_i2 = −r̃_iy − σ_i k_i r̃_ix`.
    pub j2: [f64; 4],
    /// `J̇_i1`.
    pub jd1: [f64; 4],
    /// `J̇_i2`.
    pub jd2: [f64; 4],
    /// `(J̇ẏ)_i` at the `ẏ` given (the plant's need, fewer operations than from `J̇`).
    pub jdv: [f64; 4],
    /// The adjugate of `M` (symmetric) as its entries `[00, 01, 02, 11, 12, 22]`.
    pub adj: [f64; 6],
    /// `1 / det M`.
    pub inv_det: f64,
    /// Every link reachable and `det M > 0`.
    pub ok: bool,
}

impl Closed {
    /// `M⁻¹ r = adj(M) r / det M`.
    #[inline(always)]
    pub fn solve(&self, r: [f64; 3]) -> [f64; 3] {
        let [a, b, c, d, e, f] = self.adj;
        [
            (a * r[0] + b * r[1] + c * r[2]) * self.inv_det,
            (b * r[0] + d * r[1] + e * r[2]) * self.inv_det,
            (c * r[0] + e * r[1] + f * r[2]) * self.inv_det,
        ]
    }
}

/// Largest `|ψ − ψ₀|` for which [`sin_cos_near`] uses its series.
const NEAR: f64 = 1.0 / 32.0;

/// `(sin ψ, cos ψ)` from those of a nearby `ψ₀` (`base = (ψ₀, sin ψ₀, cos ψ₀)`) by the angle
/// sum with the Taylor series of `sin δ`, `cos δ − 1` at `δ = ψ − ψ₀`, `|δ| ≤ 1/32` (truncation
/// below 3e-17, i.e. within an ulp or two of `sin_cos`); `ψ.sin_cos()` farther away. The
/// integrator's stages move `ψ` by `h ψ̇` only, and this keeps the library call off the
/// critical path of the RK4 chain.
#[inline(always)]
pub(super) fn sin_cos_near(psi: f64, base: (f64, f64, f64)) -> (f64, f64) {
    let (p0, s0, c0) = base;
    let d = psi - p0;
    if d.abs() <= NEAR {
        let z = d * d;
        let sd = d + d * z * (-1.0 / 6.0 + z * (1.0 / 120.0 - z * (1.0 / 5040.0)));
        let cm1 = z * (-0.5 + z * (1.0 / 24.0 - z * (1.0 / 720.0)));
        (s0 + (s0 * cm1 + c0 * sd), c0 + (c0 * cm1 - s0 * sd))
    } else {
        psi.sin_cos()
    }
}

impl MovingSlide {
    /// [`Closed`] at pose `p` and velocity `v` (no argument checks).
    #[inline(always)]
    pub(super) fn closed(&self, p: &[f64; 3], v: &[f64; 3]) -> Closed {
        let (s, c) = p[2].sin_cos();
        self.closed_sc(p, v, s, c)
    }

    /// [`Closed`] at pose `p` and velocity `v` given `(s, c) = (sin ψ, cos ψ)`.
    #[inline(always)]
    pub(super) fn closed_sc(&self, p: &[f64; 3], v: &[f64; 3], s: f64, c: f64) -> Closed {
        let l2 = self.link_sq;
        let tol = REACH_TOL * l2;
        let mut ok = true;
        let (mut j1, mut j2, mut jd1, mut jd2) = ([0.0; 4], [0.0; 4], [0.0; 4], [0.0; 4]);
        let mut jdv = [0.0; 4];
        for i in 0..4 {
            let [a, b] = self.joints[i];
            // σ_i is always `BRANCH` (`MovingSlide::new`): a constant lets the compiler fold it.
            let sigma = BRANCH[i];
            let rx = c * a - s * b;
            let ry = s * a + c * b;
            let d = (p[1] + ry) - self.rail[i];
            let w2 = l2 - d * d;
            ok &= w2 > tol;
            let iw = 1.0 / w2.sqrt();
            let iw2 = iw * iw;
            let k = d * iw;
            let sk = sigma * k;
            j1[i] = -sk;
            j2[i] = -ry - sk * rx;
            // ḋ_i = ẏ + r̃_ix ψ̇, k̇_i = L² ḋ_i / w_i³ (see `jacobian_dot_of`).
            let dd = v[1] + rx * v[2];
            let kd = l2 * dd * (iw * iw2);
            jd1[i] = -sigma * kd;
            jd2[i] = -rx * v[2] - sigma * (kd * rx - k * ry * v[2]);
            // (J̇ẏ)_i = −σ k̇ ḋ − (r̃_x − σ k r̃_y) ψ̇².
            jdv[i] = -sigma * (kd * dd) - (rx - sk * ry) * (v[2] * v[2]);
        }
        // M = M_p + m_s JᵀJ with J_i0 = 1.
        let ms = self.params.slider_mass;
        // Pairwise sums (short dependency chains).
        let sum4 = |f: [f64; 4]| (f[0] + f[1]) + (f[2] + f[3]);
        let s1 = sum4(j1);
        let s2 = sum4(j2);
        let s11 = sum4(std::array::from_fn(|i| j1[i] * j1[i]));
        let s12 = sum4(std::array::from_fn(|i| j1[i] * j2[i]));
        let s22 = sum4(std::array::from_fn(|i| j2[i] * j2[i]));
        let m00 = self.mp[(0, 0)] + 4.0 * ms;
        let (m01, m02) = (ms * s1, ms * s2);
        let (m11, m12, m22) = (
            self.mp[(1, 1)] + ms * s11,
            ms * s12,
            self.mp[(2, 2)] + ms * s22,
        );
        let c00 = m11 * m22 - m12 * m12;
        let c01 = m02 * m12 - m01 * m22;
        let c02 = m01 * m12 - m11 * m02;
        let c11 = m00 * m22 - m02 * m02;
        let c12 = m01 * m02 - m00 * m12;
        let c22 = m00 * m11 - m01 * m01;
        let det = m00 * c00 + m01 * c01 + m02 * c02;
        ok &= det > 0.0;
        Closed {
            j1,
            j2,
            jd1,
            jd2,
            jdv,
            adj: [c00, c01, c02, c11, c12, c22],
            inv_det: 1.0 / det,
            ok,
        }
    }

    /// Acceleration `ÿ = M⁻¹Jᵀ(u − (bJ + m_s J̇)ẏ)` at `x = [y; ẏ]` in closed form, no checks;
    /// `(s, c) = (sin ψ, cos ψ)`; `ok` is cleared as [`Closed::ok`] says (see `simulate_step`).
    #[inline(always)]
    pub(super) fn acceleration_closed(
        &self,
        x: &[f64; 6],
        u: &[f64; 4],
        (s, c): (f64, f64),
        ok: &mut bool,
    ) -> [f64; 3] {
        let p = [x[0], x[1], x[2]];
        let v = [x[3], x[4], x[5]];
        let t = self.closed_sc(&p, &v, s, c);
        *ok &= t.ok;
        let (b, ms) = (self.params.slider_friction, self.params.slider_mass);
        // q = u − (bJ + m_s J̇) ẏ, with ṡ_i = (J ẏ)_i and (J̇ ẏ)_i.
        let q: [f64; 4] = std::array::from_fn(|i| {
            let sd = v[0] + (t.j1[i] * v[1] + t.j2[i] * v[2]);
            u[i] - (b * sd + ms * t.jdv[i])
        });
        let r = [
            (q[0] + q[1]) + (q[2] + q[3]),
            (t.j1[0] * q[0] + t.j1[1] * q[1]) + (t.j1[2] * q[2] + t.j1[3] * q[3]),
            (t.j2[0] * q[0] + t.j2[1] * q[1]) + (t.j2[2] * q[2] + t.j2[3] * q[3]),
        ];
        t.solve(r)
    }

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

    /// The blocks `F` (3×3) and `g` (3×4) of [`Self::continuous`] in closed form at a finite
    /// `x`, row-major; `None` if the closed form failed (the checked route then decides).
    #[inline(always)]
    fn continuous_closed(&self, x: &Vector6<f64>) -> Option<(Block3, Block34)> {
        let t = self.closed(&[x[0], x[1], x[2]], &[x[3], x[4], x[5]]);
        let (b, ms) = (self.params.slider_friction, self.params.slider_mass);
        // P = Jᵀ(bJ + m_s J̇) (3×3) with J_i0 = 1, J̇_i0 = 0.
        let mut p = [[0.0; 3]; 3];
        for i in 0..4 {
            let dr = [b, b * t.j1[i] + ms * t.jd1[i], b * t.j2[i] + ms * t.jd2[i]];
            for c in 0..3 {
                p[0][c] += dr[c];
                p[1][c] += t.j1[i] * dr[c];
                p[2][c] += t.j2[i] * dr[c];
            }
        }
        let mut f = [[0.0; 3]; 3];
        let mut g = [[0.0; 4]; 3];
        for c in 0..3 {
            let fc = t.solve([p[0][c], p[1][c], p[2][c]]);
            for r in 0..3 {
                f[r][c] = -fc[r];
            }
        }
        for c in 0..4 {
            let gc = t.solve([1.0, t.j1[c], t.j2[c]]);
            for r in 0..3 {
                g[r][c] = gc[r];
            }
        }
        (t.ok && all_finite(f.as_flattened()) && all_finite(g.as_flattened())).then_some((f, g))
    }

    /// State-dependent factorisation `A_c = [[0, I], [0, F]]`, `F = −M⁻¹Jᵀ(bJ + m_s J̇)`,
    /// `B_c = [[0], [g]]`, `g = M⁻¹Jᵀ`, so that `ẋ = A_c(x) x + B_c(x) u`.
    pub fn continuous(&self, x: &Vector6<f64>) -> Result<(Matrix6<f64>, SMatrix<f64, 6, 4>)> {
        check_finite("x", x.as_slice())?;
        match self.continuous_closed(x) {
            Some((f, g)) => {
                let mut ac = Matrix6::zeros();
                let mut bc = SMatrix::<f64, 6, 4>::zeros();
                for r in 0..3 {
                    ac[(r, 3 + r)] = 1.0;
                    for c in 0..3 {
                        ac[(3 + r, 3 + c)] = f[r][c];
                    }
                    for c in 0..4 {
                        bc[(3 + r, c)] = g[r][c];
                    }
                }
                Ok((ac, bc))
            }
            None => self.continuous_checked(x),
        }
    }

    /// [`Self::continuous`] by the general route (`J`, `J̇`, a Cholesky factor of `M`, every
    /// failure reported): the fallback of the closed form, and its reference in the tests.
    pub(super) fn continuous_checked(
        &self,
        x: &Vector6<f64>,
    ) -> Result<(Matrix6<f64>, SMatrix<f64, 6, 4>)> {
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
        check_finite("x", x.as_slice())?;
        // The closed form's blocks go straight to the structured ZOH (the same values `zoh`
        // would take out of `A_c`, `B_c`: the same bits).
        let (ad, bd) = match self.continuous_closed(x) {
            Some((f, g)) => zoh_structured(&f, &g, ts),
            None => {
                let (ac, bc) = self.continuous_checked(x)?;
                zoh(&ac, &bc, ts)
            }
        };
        if all_finite(ad.as_slice()) && all_finite(bd.as_slice()) {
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
    fn sin_cos_near_is_sin_cos_to_an_ulp_or_two() {
        // Bases over ±π, offsets up to the series' limit and beyond (the library call).
        let mut worst = 0.0f64;
        for i in -40..=40 {
            let p0 = i as f64 * 0.0785;
            let (s0, c0) = p0.sin_cos();
            for j in -50..=50 {
                let psi = p0 + j as f64 * (1.2 * NEAR / 50.0);
                let (s, c) = sin_cos_near(psi, (p0, s0, c0));
                let (sw, cw) = psi.sin_cos();
                worst = worst.max((s - sw).abs()).max((c - cw).abs());
            }
        }
        println!("sin_cos_near: worst absolute error {worst:e}");
        assert!(worst <= 4.5e-16, "{worst:e}");
        assert!(sin_cos_near(f64::NAN, (0.0, 0.0, 1.0)).0.is_nan());
    }

    #[test]
    fn closed_form_continuous_equals_the_checked_route() {
        // The closed form (LDLᵀ of M) against J, J̇ and a Cholesky factor by nalgebra.
        let r = robot();
        let [xw, yw, pw] = WORKSPACE;
        let mut worst = 0.0f64;
        for sx in [-1.0, -0.4, 0.0, 1.0] {
            for sy in [-1.0, 0.3, 1.0] {
                for sp in [-1.0, 0.0, 0.7, 1.0] {
                    let x = Vector6::new(sx * xw, sy * yw, sp * pw, -0.2 * sp, 0.25 * sx, 2.0 * sy);
                    let (ac, bc) = r.continuous(&x).unwrap();
                    let (ac0, bc0) = r.continuous_checked(&x).unwrap();
                    let ra = (ac - ac0).amax() / ac0.amax();
                    let rb = (bc - bc0).amax() / bc0.amax();
                    worst = worst.max(ra).max(rb);
                    assert!(ra <= 1e-13 && rb <= 1e-13, "{x}: {ra:e} {rb:e}");
                    assert_eq!(ac.fixed_view::<3, 6>(0, 0), ac0.fixed_view::<3, 6>(0, 0));
                    assert_eq!(
                        ac.fixed_view::<6, 3>(0, 0),
                        Matrix6::zeros().fixed_view::<6, 3>(0, 0)
                    );
                }
            }
        }
        println!("closed form vs checked continuous: worst relative {worst:e}");
    }

    #[test]
    fn discretize_is_the_zoh_of_continuous_bit_for_bit() {
        // discretize hands the closed form's blocks to the structured ZOH directly.
        let r = robot();
        for x in states() {
            let (ac, bc) = r.continuous(&x).unwrap();
            for ts in [1e-3, 0.02, 0.5] {
                assert_eq!(r.discretize(&x, ts).unwrap(), zoh(&ac, &bc, ts), "{x} {ts}");
            }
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
