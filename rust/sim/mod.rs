//! The closed loop of DESIGN §4: plant (the robot by RK4, a linear model, or any [`Plant`]) →
//! noisy full-state measurement → controller step, logged every step. Seeded noise makes every
//! run bit-reproducible; seeds run in parallel without changing any result.

mod plant;

use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::{check_finite, Error, Result};
use crate::mpc::controller::Controller;
use crate::mpc::model::Model;

pub use plant::Plant;

/// Everything logged by one closed-loop run of `T` steps (flat, row-major arrays).
#[derive(Clone, Debug, PartialEq)]
pub struct Log {
    /// Steps `T`.
    pub steps: usize,
    /// `t_k = k Ts` (T).
    pub t: Vec<f64>,
    /// True states `x_0..x_T` ((T+1) × nx).
    pub x: Vec<f64>,
    /// Measured states `x_k + v_k` (T × nx).
    pub x_meas: Vec<f64>,
    /// Reference at `t_k` (T × ny).
    pub w: Vec<f64>,
    /// Applied input `u_k` (T × nu).
    pub u: Vec<f64>,
    /// `Qy` used by step k (T × ny × ny).
    pub qy: Vec<f64>,
    /// `C̃` after step k's update (T × ny × ny); zeros when untuned.
    pub covariance: Vec<f64>,
    /// Prediction error `e_k` (T × ny), zero at k = 0.
    pub prediction_error: Vec<f64>,
}

/// Standard-normal draws by the Box–Muller transform of a ChaCha8 stream seeded with `seed`,
/// scaled elementwise by `noise_std` (T × nx, row-major).
pub fn measurement_noise(noise_std: &[f64], seed: u64) -> Result<Vec<f64>> {
    check_finite("noise_std", noise_std)?;
    if noise_std.iter().any(|s| *s < 0.0) {
        return Err(Error::Invalid {
            name: "noise_std",
            reason: "must be >= 0 everywhere".into(),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = vec![0.0; noise_std.len()];
    let unit =
        |r: &mut ChaCha8Rng| ((r.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64);
    let mut i = 0;
    while i < out.len() {
        let (u1, u2) = (unit(&mut rng), unit(&mut rng));
        let rad = (-2.0 * u1.ln()).sqrt();
        let ang = std::f64::consts::TAU * u2;
        out[i] = rad * ang.cos() * noise_std[i];
        if i + 1 < out.len() {
            out[i + 1] = rad * ang.sin() * noise_std[i + 1];
        }
        i += 2;
    }
    if out.iter().any(|v| !v.is_finite()) {
        return Err(Error::Invalid {
            name: "noise_std",
            reason: "too large: the scaled noise overflows".into(),
        });
    }
    Ok(out)
}

/// Inputs of a closed-loop run shared by every seed.
#[derive(Clone, Copy, Debug)]
pub struct LoopSpec<'a, P: Plant + ?Sized> {
    /// The "real" plant: the robot, a [`crate::LinearModel`] or any [`Plant`].
    pub plant: &'a P,
    /// Output reference, `reference[k]` at `t_k` (at least (T+N) × ny, row-major; further rows
    /// are not read).
    pub reference: &'a [f64],
    /// Number of steps `T`.
    pub steps: usize,
    /// Initial true state `x_0` (nx).
    pub x0: &'a [f64],
    /// Integrator sub-steps per `Ts` of a continuous-time plant (the robot's RK4).
    pub substeps: usize,
}

impl<P: Plant + ?Sized> LoopSpec<'_, P> {
    fn check<M: Model>(&self, ctrl: &Controller<M>) -> Result<()> {
        let (nx, nu, ny, n) = (ctrl.nx(), ctrl.nu(), ctrl.ny(), ctrl.horizon());
        let (pnx, pnu) = (self.plant.nx(), self.plant.nu());
        if (pnx, pnu) != (nx, nu) {
            return Err(Error::Invalid {
                name: "plant",
                reason: format!(
                    "has {pnx} states and {pnu} inputs but the controller {nx} and {nu}"
                ),
            });
        }
        let rows = self.steps + n;
        if self.reference.len() % ny != 0 || self.reference.len() / ny < rows {
            return Err(Error::Shape {
                name: "reference",
                expected: format!("(>= {rows}, {ny})"),
                found: format!("{} elements", self.reference.len()),
            });
        }
        check_finite("reference", &self.reference[..rows * ny])?;
        crate::error::check_len("x0", self.x0.len(), nx)?;
        check_finite("x0", self.x0)?;
        if self.substeps == 0 {
            return Err(Error::Invalid {
                name: "substeps",
                reason: "must be >= 1".into(),
            });
        }
        Ok(())
    }
}

/// Runs `spec.steps` steps with the given additive measurement noise (T × nx). The controller
/// is reset first and used as is (so the caller can read its final state; the Python
/// `closed_loop` passes a copy). Noise that overflows the measured state `x_k + v_k` is rejected
/// as `noise`, whatever the controller's `on_invalid`. A failure of the controller or the plant
/// at step `k` is an [`Error::AtStep`] that keeps the failure's kind (a numerical failure stays
/// [`Error::Numerical`] under it).
pub fn closed_loop<P: Plant + ?Sized, M: Model>(
    spec: &LoopSpec<'_, P>,
    ctrl: &mut Controller<M>,
    noise: &[f64],
) -> Result<Log> {
    spec.check(ctrl)?;
    let (nx, nu, ny, n, t_steps) = (ctrl.nx(), ctrl.nu(), ctrl.ny(), ctrl.horizon(), spec.steps);
    crate::error::check_len("noise", noise.len(), t_steps * nx)?;
    check_finite("noise", noise)?;
    let ts = ctrl.config().ts;
    ctrl.reset();
    let mut log = Log {
        steps: t_steps,
        t: (0..t_steps).map(|k| k as f64 * ts).collect(),
        x: vec![0.0; (t_steps + 1) * nx],
        x_meas: vec![0.0; t_steps * nx],
        w: spec.reference[..t_steps * ny].to_vec(),
        u: vec![0.0; t_steps * nu],
        qy: vec![0.0; t_steps * ny * ny],
        covariance: vec![0.0; t_steps * ny * ny],
        prediction_error: vec![0.0; t_steps * ny],
    };
    log.x[..nx].copy_from_slice(spec.x0);
    let mut xm = vec![0.0; nx];
    for k in 0..t_steps {
        let xk = &log.x[k * nx..(k + 1) * nx];
        for i in 0..nx {
            xm[i] = xk[i] + noise[k * nx + i];
        }
        // Finite noise can still overflow the measured state (x = 1e300 plus noise 1.8e308).
        // That is a bad `noise` argument, as an infinite one is, not an invalid sensor reading
        // for `on_invalid` to hold over: reject it, so a log never records an infinite x_meas.
        if xm.iter().any(|v| !v.is_finite()) {
            return Err(Error::Invalid {
                name: "noise",
                reason: format!("too large: the measured state x + noise overflows at step {k}"),
            });
        }
        let w = &spec.reference[(k + 1) * ny..(k + 1 + n) * ny];
        let u = ctrl
            .step(&xm, w, None, None)
            .map_err(|e| e.at_step("controller", k))?;
        log.u[k * nu..(k + 1) * nu].copy_from_slice(u);
        log.x_meas[k * nx..(k + 1) * nx].copy_from_slice(&xm);
        let qy = ctrl.qy();
        for i in 0..ny {
            for j in 0..ny {
                log.qy[k * ny * ny + i * ny + j] = qy[(i, j)];
            }
        }
        if let Some(cov) = ctrl.covariance() {
            for i in 0..ny {
                for j in 0..ny {
                    log.covariance[k * ny * ny + i * ny + j] = cov[(i, j)];
                }
            }
        }
        log.prediction_error[k * ny..(k + 1) * ny].copy_from_slice(ctrl.prediction_error());
        let (past, next) = log.x.split_at_mut((k + 1) * nx);
        spec.plant
            .step(
                &past[k * nx..],
                &log.u[k * nu..(k + 1) * nu],
                ts,
                spec.substeps,
                &mut next[..nx],
            )
            .map_err(|e| e.at_step("plant", k))?;
    }
    Ok(log)
}

/// Runs one closed loop per seed in parallel, each with its own copy of `template` and the noise
/// `measurement_noise(noise_std, seed)`; result `i` does not depend on the thread count.
pub fn closed_loop_many<P: Plant + Sync + ?Sized, M: Model + Clone + Send + Sync>(
    spec: &LoopSpec<'_, P>,
    template: &Controller<M>,
    noise_std: &[f64],
    seeds: &[u64],
) -> Result<Vec<Log>> {
    spec.check(template)?;
    crate::error::check_len("noise_std", noise_std.len(), spec.steps * template.nx())?;
    seeds
        .par_iter()
        .map(|&seed| {
            let noise = measurement_noise(noise_std, seed)?;
            let mut ctrl = template.clone();
            closed_loop(spec, &mut ctrl, &noise)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mpc::controller::{ControllerConfig, Limits};
    use crate::mpc::model::LinearModel;
    use faer::Mat;

    /// A double integrator at `Ts = 0.1`.
    fn model() -> LinearModel {
        let a = Mat::from_fn(2, 2, |i, j| [[1.0, 0.1], [0.0, 1.0]][i][j]);
        let b = Mat::from_fn(2, 1, |i, _| [0.005, 0.1][i]);
        let c = Mat::from_fn(1, 2, |_, j| [1.0, 0.0][j]);
        LinearModel::new(a, b, c).unwrap()
    }

    fn cfg(horizon: usize, qu: f64) -> ControllerConfig {
        ControllerConfig {
            limits: Limits::Clip,
            ..ControllerConfig::new(
                horizon,
                0.1,
                Mat::identity(1, 1),
                Mat::from_fn(1, 1, |_, _| qu),
            )
        }
    }

    fn controller(m: &LinearModel) -> Controller<LinearModel> {
        Controller::new(m.clone(), cfg(5, 1e-2)).unwrap()
    }

    /// The same plant as a user type whose step counts its calls.
    struct Counting(LinearModel, std::sync::atomic::AtomicUsize);

    impl Plant for Counting {
        fn nx(&self) -> usize {
            2
        }
        fn nu(&self) -> usize {
            1
        }
        fn step(&self, x: &[f64], u: &[f64], ts: f64, sub: usize, next: &mut [f64]) -> Result<()> {
            self.1.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            self.0.step(x, u, ts, sub, next)
        }
    }

    #[test]
    fn a_linear_plant_is_stepped_exactly_and_replays_by_hand() {
        let m = model();
        let (steps, reference) = (12, vec![1.0; 12 + 5]);
        let noise: Vec<f64> = (0..steps * 2)
            .map(|i| 1e-3 * ((i * 7 % 5) as f64 - 2.0))
            .collect();
        let spec = LoopSpec {
            plant: &m,
            reference: &reference,
            steps,
            x0: &[0.2, 0.0],
            substeps: 1,
        };
        let log = closed_loop(&spec, &mut controller(&m), &noise).unwrap();
        let mut twin = controller(&m);
        let mut x = [0.2, 0.0];
        for k in 0..steps {
            let xm = [x[0] + noise[2 * k], x[1] + noise[2 * k + 1]];
            let u = twin
                .step(&xm, &reference[k + 1..k + 6], None, None)
                .unwrap()[0];
            assert_eq!(log.u[k], u, "step {k}");
            x = [x[0] + 0.1 * x[1] + 0.005 * u, x[1] + 0.1 * u];
            assert_eq!(&log.x[2 * (k + 1)..2 * (k + 2)], &x, "step {k}");
        }
        // A user plant of the same dynamics gives the same log, one call per step.
        let user = Counting(m.clone(), Default::default());
        let plant: &(dyn Plant + Sync) = &user;
        let spec = LoopSpec {
            plant,
            reference: &reference,
            steps,
            x0: &[0.2, 0.0],
            substeps: 1,
        };
        let again = closed_loop(&spec, &mut controller(&m), &noise).unwrap();
        assert_eq!(again, log);
        assert_eq!(user.1.load(std::sync::atomic::Ordering::Relaxed), steps);
    }

    #[test]
    fn a_plant_of_other_sizes_or_a_short_reference_is_rejected() {
        let m = model();
        // A plant of 6 states and 4 inputs (the robot's sizes) for a controller of 2 and 1.
        let other =
            LinearModel::new(Mat::identity(6, 6), Mat::zeros(6, 4), Mat::zeros(1, 6)).unwrap();
        let reference = vec![0.0; 20];
        let spec = LoopSpec {
            plant: &other,
            reference: &reference,
            steps: 3,
            x0: &[0.0; 2],
            substeps: 1,
        };
        let e = closed_loop(&spec, &mut controller(&m), &[0.0; 6]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("plant: has 6 states and 4 inputs"),
            "{e}"
        );
        let short = vec![0.0; 7];
        let spec = LoopSpec {
            plant: &m,
            reference: &short,
            steps: 3,
            x0: &[0.0; 2],
            substeps: 1,
        };
        let e = closed_loop(&spec, &mut controller(&m), &[0.0; 6]).unwrap_err();
        assert!(
            matches!(
                e,
                Error::Shape {
                    name: "reference",
                    ..
                }
            ),
            "{e}"
        );
        // T + N rows are enough: the last step previews reference[T..T+N].
        let exact = vec![0.0; 8];
        let spec = LoopSpec {
            plant: &m,
            reference: &exact,
            steps: 3,
            x0: &[0.0; 2],
            substeps: 1,
        };
        assert!(closed_loop(&spec, &mut controller(&m), &[0.0; 6]).is_ok());
    }

    #[test]
    fn a_diverging_linear_plant_fails_at_its_step() {
        let a = Mat::from_fn(1, 1, |_, _| 1e200);
        let m = LinearModel::new(a, Mat::identity(1, 1), Mat::identity(1, 1)).unwrap();
        let mut ctrl = Controller::new(model_of_one(), cfg(2, 1.0)).unwrap();
        let reference = vec![0.0; 10];
        let spec = LoopSpec {
            plant: &m,
            reference: &reference,
            steps: 5,
            x0: &[1.0],
            substeps: 1,
        };
        let e = closed_loop(&spec, &mut ctrl, &[0.0; 5]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "plant: step 1 failed: numerical failure: linear plant: the state is not finite"
        );
    }

    fn model_of_one() -> LinearModel {
        LinearModel::new(
            Mat::identity(1, 1),
            Mat::identity(1, 1),
            Mat::identity(1, 1),
        )
        .unwrap()
    }
}
