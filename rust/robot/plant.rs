//! The nonlinear plant: classic RK4 integration of `ẋ = [ẏ; f(y, ẏ) + g(y) u]` with the input
//! held constant over the step (zero-order hold). Stack only.

use nalgebra::{Vector4, Vector6};

use super::dynamics::sin_cos_near;
use super::kinematics::MovingSlide;

/// The RK4 stage state `x + c k`.
#[inline(always)]
fn stage(x: &[f64; 6], k: &[f64; 6], c: f64) -> [f64; 6] {
    std::array::from_fn(|i| x[i] + k[i] * c)
}
use crate::error::{check_finite, Error, Result};

impl MovingSlide {
    /// State derivative `ẋ = [ẏ; ÿ]` at a stage state (no argument checks besides the pose's).
    fn state_derivative(&self, x: &Vector6<f64>, u: &Vector4<f64>) -> Result<Vector6<f64>> {
        if !x.iter().all(|v| v.is_finite()) {
            return Err(crate::error::numerical(
                "plant",
                "RK4 stage state is not finite",
            ));
        }
        let pose = x.fixed_rows::<3>(0).into_owned();
        let vel = x.fixed_rows::<3>(3).into_owned();
        let acc = self.acceleration_unchecked(&pose, &vel, u)?;
        Ok(Vector6::new(vel[0], vel[1], vel[2], acc[0], acc[1], acc[2]))
    }

    /// `x_{k+1}` from `x_k` under `u_k` held over `ts`: classic RK4 with `substeps` steps of `ts / substeps`.
    pub fn simulate_step(
        &self,
        x: &Vector6<f64>,
        u: &Vector4<f64>,
        ts: f64,
        substeps: usize,
    ) -> Result<Vector6<f64>> {
        check_finite("x", x.as_slice())?;
        check_finite("u", u.as_slice())?;
        if !(ts.is_finite() && ts > 0.0) {
            return Err(Error::Invalid {
                name: "ts",
                reason: format!("must be positive and finite, found {ts}"),
            });
        }
        if substeps == 0 {
            return Err(Error::Invalid {
                name: "substeps",
                reason: "must be at least 1, found 0".to_string(),
            });
        }
        // The closed-form dynamics without checks on the stage states: a link out of reach or a
        // mass matrix that did not factor clears `ok`, and a non-finite stage state or
        // acceleration makes every later state non-finite (no operation below turns an
        // infinity or a NaN back into a finite number), so one test at the end sees every
        // failure. Then the step is redone by the checked integrator, which names the failure
        // exactly as before.
        let h = ts / substeps as f64;
        let u4 = [u[0], u[1], u[2], u[3]];
        let mut s = [x[0], x[1], x[2], x[3], x[4], x[5]];
        // sin ψ, cos ψ of the stages from those of the sub-step's start (`sin_cos_near`), and
        // those of the start from the previous start's, anchored by `sin_cos` every
        // `ANCHOR` sub-steps (the error of the chain stays within a few ulps).
        const ANCHOR: usize = 16;
        let mut ok = true;
        let mut base = (s[2], 0.0, 0.0);
        for n in 0..substeps {
            let sc = if n % ANCHOR == 0 {
                s[2].sin_cos()
            } else {
                sin_cos_near(s[2], base)
            };
            base = (s[2], sc.0, sc.1);
            let k1 = self.rk4_rate(&s, &u4, sc, &mut ok);
            let x2 = stage(&s, &k1, 0.5 * h);
            let k2 = self.rk4_rate(&x2, &u4, sin_cos_near(x2[2], base), &mut ok);
            let x3 = stage(&s, &k2, 0.5 * h);
            let k3 = self.rk4_rate(&x3, &u4, sin_cos_near(x3[2], base), &mut ok);
            let x4 = stage(&s, &k3, h);
            let k4 = self.rk4_rate(&x4, &u4, sin_cos_near(x4[2], base), &mut ok);
            for i in 0..6 {
                s[i] += (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * (h / 6.0);
            }
            if !ok {
                break;
            }
        }
        if ok && s.iter().all(|v| v.is_finite()) {
            Ok(Vector6::from(s))
        } else {
            self.simulate_step_checked(x, u, ts, substeps)
        }
    }

    /// `ẋ = [ẏ; ÿ]` at a stage state in closed form, `sc = (sin ψ, cos ψ)` (no checks: see
    /// [`Self::simulate_step`]).
    #[inline(always)]
    fn rk4_rate(&self, x: &[f64; 6], u: &[f64; 4], sc: (f64, f64), ok: &mut bool) -> [f64; 6] {
        let a = self.acceleration_closed(x, u, sc, ok);
        [x[3], x[4], x[5], a[0], a[1], a[2]]
    }

    /// [`Self::simulate_step`] by the general route, every stage checked (the arguments are
    /// checked by the caller): the fallback that reports a failure, and the tests' reference.
    pub(super) fn simulate_step_checked(
        &self,
        x: &Vector6<f64>,
        u: &Vector4<f64>,
        ts: f64,
        substeps: usize,
    ) -> Result<Vector6<f64>> {
        let h = ts / substeps as f64;
        let mut x = *x;
        for _ in 0..substeps {
            let k1 = self.state_derivative(&x, u)?;
            let k2 = self.state_derivative(&(x + k1 * (0.5 * h)), u)?;
            let k3 = self.state_derivative(&(x + k2 * (0.5 * h)), u)?;
            let k4 = self.state_derivative(&(x + k3 * h), u)?;
            x += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
        }
        if x.iter().all(|v| v.is_finite()) {
            Ok(x)
        } else {
            Err(crate::error::numerical("plant", "RK4 state is not finite"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::params::MovingSlideParams;
    use super::*;

    fn robot() -> MovingSlide {
        MovingSlide::new(MovingSlideParams::default()).unwrap()
    }

    #[test]
    fn power_balance_along_trajectory() {
        // dT/dt = uᵀṡ − b ṡᵀṡ with T = ½ẏᵀMẏ, ṡ = Jẏ; T differenced (4th-order central) along a fine RK4 trajectory.
        let r = robot();
        let u = Vector4::new(30.0, -10.0, 20.0, 45.0);
        let h = 1e-4;
        let mut x = Vector6::new(0.02, -0.03, 0.05, 0.05, -0.04, 0.2);
        let energy = |x: &Vector6<f64>| {
            let pose = x.fixed_rows::<3>(0).into_owned();
            let vel = x.fixed_rows::<3>(3).into_owned();
            0.5 * (vel.transpose() * r.mass_matrix(&pose).unwrap() * vel)[0]
        };
        let power = |x: &Vector6<f64>| {
            let pose = x.fixed_rows::<3>(0).into_owned();
            let vel = x.fixed_rows::<3>(3).into_owned();
            let sd = r.jacobian(&pose).unwrap() * vel;
            u.dot(&sd) - 20.0 * sd.dot(&sd)
        };
        let mut traj = vec![x];
        for _ in 0..2000 {
            x = r.simulate_step(&x, &u, h, 1).unwrap();
            traj.push(x);
        }
        let mut worst = 0.0f64;
        let mut scale = 0.0f64;
        let t: Vec<f64> = traj.iter().map(energy).collect();
        for k in 2..traj.len() - 2 {
            // Fourth-order central difference.
            let dt = (t[k - 2] - 8.0 * t[k - 1] + 8.0 * t[k + 1] - t[k + 2]) / (12.0 * h);
            let p = power(&traj[k]);
            worst = worst.max((dt - p).abs());
            scale = scale.max(p.abs());
        }
        println!("power balance: max |dT/dt - P| = {worst:e}, max |P| = {scale:e}");
        assert!(scale > 1.0);
        assert!(worst < 1e-6 * scale, "{worst} vs {scale}");
        // The motion actually covered some of the workspace.
        assert!((traj.last().unwrap() - traj[0]).fixed_rows::<3>(0).amax() > 0.01);
    }

    #[test]
    fn rk4_is_fourth_order() {
        let r = robot();
        let x0 = Vector6::new(0.0, 0.0, 0.0, 0.1, -0.05, 0.5);
        let u = Vector4::new(10.0, -5.0, 8.0, 12.0);
        let ts = 0.1;
        let reference = r.simulate_step(&x0, &u, ts, 2560).unwrap();
        let errs: Vec<f64> = [2, 4, 8, 16]
            .iter()
            .map(|&n| (r.simulate_step(&x0, &u, ts, n).unwrap() - reference).amax())
            .collect();
        println!("RK4 errors for 2, 4, 8, 16 substeps: {errs:?}");
        for w in errs.windows(2) {
            let ratio = w[0] / w[1];
            println!("  ratio {ratio:.3}");
            assert!((13.0..19.0).contains(&ratio), "ratio {ratio}");
        }
    }

    #[test]
    fn substeps_compose() {
        // One call with 2n substeps of ts equals two calls with n substeps of ts/2.
        let r = robot();
        let x0 = Vector6::new(0.01, 0.02, -0.03, 0.02, 0.01, -0.1);
        let u = Vector4::new(5.0, 6.0, -7.0, 8.0);
        let a = r.simulate_step(&x0, &u, 0.02, 20).unwrap();
        let b = r
            .simulate_step(&r.simulate_step(&x0, &u, 0.01, 10).unwrap(), &u, 0.01, 10)
            .unwrap();
        assert!((a - b).amax() < 1e-15);
    }

    #[test]
    fn closed_form_step_equals_the_checked_integrator() {
        // The closed-form dynamics (LDLᵀ of M, no stage checks) against the general route
        // (nalgebra J, J̇, Cholesky, every stage checked) over states across the workspace.
        let r = robot();
        let [xw, yw, pw] = super::super::params::WORKSPACE;
        let mut worst = 0.0f64;
        for (n, sx) in [-1.0, -0.3, 0.0, 0.6, 1.0].iter().enumerate() {
            for sy in [-1.0, 0.2, 1.0] {
                for sp in [-1.0, 0.5, 1.0] {
                    let x = Vector6::new(sx * xw, sy * yw, sp * pw, 0.3 * sy, -0.2 * sx, 1.5 * sp);
                    let u = Vector4::new(80.0 * sx, -40.0, 120.0 * sy, 10.0 * n as f64);
                    for (ts, sub) in [(0.02, 10), (0.01, 1), (0.05, 3)] {
                        let fast = r.simulate_step(&x, &u, ts, sub).unwrap();
                        let slow = r.simulate_step_checked(&x, &u, ts, sub).unwrap();
                        let rel = (fast - slow).amax() / slow.amax();
                        worst = worst.max(rel);
                        assert!(rel <= 1e-13, "{x} {u}: {rel:e}");
                    }
                }
            }
        }
        println!("closed form vs checked RK4: worst relative {worst:e}");
    }

    #[test]
    fn a_stage_failure_is_the_checked_integrator_s_error() {
        // Failures found only at the end of the closed-form step are reported as the checked
        // integrator reports them, stage by stage.
        let r = robot();
        let u = Vector4::zeros();
        // A finite first acceleration (ẋ = 1e300 along x: friction 2e301 N) but an
        // overflowing first stage state (x + 1e300 · ts / 2 with ts = 1e300).
        let huge = Vector6::new(0.0, 0.0, 0.0, 1e300, 0.0, 0.0);
        let e = r.simulate_step(&huge, &u, 1e300, 1).unwrap_err();
        assert_eq!(
            e,
            crate::error::numerical("plant", "RK4 stage state is not finite"),
            "{e}"
        );
        // An overflowing first acceleration (friction 20 · 1e308 N).
        let huger = Vector6::new(0.0, 0.0, 0.0, 1e308, 0.0, 0.0);
        let e = r.simulate_step(&huger, &u, 0.02, 10).unwrap_err();
        assert_eq!(
            e,
            crate::error::numerical("robot", "acceleration is not finite"),
            "{e}"
        );
        // A later stage out of reach.
        let fast = Vector6::new(0.0, 0.0, 0.0, 0.0, 50.0, 0.0);
        let e = r.simulate_step(&fast, &u, 0.02, 10).unwrap_err();
        assert!(matches!(e, Error::Unreachable { link: 3, .. }), "{e:?}");
    }

    #[test]
    fn argument_errors() {
        let r = robot();
        let x = Vector6::zeros();
        let u = Vector4::zeros();
        let name = |e: Error| match e {
            Error::Invalid { name, .. } | Error::NonFinite { name } => name,
            e => panic!("{e:?}"),
        };
        assert_eq!(
            name(r.simulate_step(&x, &u, 0.02, 0).unwrap_err()),
            "substeps"
        );
        for ts in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(name(r.simulate_step(&x, &u, ts, 10).unwrap_err()), "ts");
        }
        let mut bad = x;
        bad[0] = f64::NAN;
        assert_eq!(name(r.simulate_step(&bad, &u, 0.02, 10).unwrap_err()), "x");
        let badu = Vector4::new(0.0, 0.0, f64::NEG_INFINITY, 0.0);
        assert_eq!(name(r.simulate_step(&x, &badu, 0.02, 10).unwrap_err()), "u");
    }

    #[test]
    fn unreachable_start_or_stage_is_reported() {
        let r = robot();
        let u = Vector4::zeros();
        let start = Vector6::new(0.0, 0.5, 0.0, 0.0, 0.0, 0.0);
        assert!(matches!(
            r.simulate_step(&start, &u, 0.02, 10),
            Err(Error::Unreachable { link: 3, .. })
        ));
        // Reachable start, but the first half-step stage flies off upwards: y = 0 + 0.005 · 50.
        let fast = Vector6::new(0.0, 0.0, 0.0, 0.0, 50.0, 0.0);
        assert!(matches!(
            r.simulate_step(&fast, &u, 0.01, 1),
            Err(Error::Unreachable { link: 3, .. })
        ));
    }
}
