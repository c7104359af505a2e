//! The closed loop of DESIGN §4: nonlinear plant (RK4, ZOH input) → noisy full-state measurement
//! → controller step, logged every step. Seeded noise makes every run bit-reproducible; seeds run
//! in parallel without changing any result.

use nalgebra::{Vector4, Vector6};
use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::{check_finite, Error, Result};
use crate::mpc::controller::Controller;
use crate::mpc::model::AnyModel;
use crate::robot::MovingSlide;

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
pub struct LoopSpec<'a> {
    /// The "real robot".
    pub plant: &'a MovingSlide,
    /// Pose reference, `reference[k]` at `t_k` ((T+N+1) × ny or longer, row-major).
    pub reference: &'a [f64],
    /// Number of steps `T`.
    pub steps: usize,
    /// Initial true state `x_0` (nx).
    pub x0: &'a [f64],
    /// RK4 sub-steps per `Ts`.
    pub substeps: usize,
}

impl LoopSpec<'_> {
    fn check(&self, ctrl: &Controller<AnyModel>) -> Result<()> {
        let (nx, ny, n) = (ctrl.nx(), ctrl.ny(), ctrl.horizon());
        if nx != 6 || ctrl.nu() != 4 {
            return Err(Error::Invalid {
                name: "controller",
                reason: format!(
                    "must control the robot's 6 states and 4 inputs but has {nx} and {}",
                    ctrl.nu()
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
        check_finite("reference", self.reference)?;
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
/// is reset first and used as is (so the caller can read its final state). Noise that overflows
/// the measured state `x_k + v_k` is rejected as `noise`, whatever the controller's `on_invalid`.
/// A failure of the controller or the plant at step `k` is an [`Error::AtStep`] that keeps the
/// failure's kind (a numerical failure stays [`Error::Numerical`] under it).
pub fn closed_loop(
    spec: &LoopSpec<'_>,
    ctrl: &mut Controller<AnyModel>,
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
        let xk = Vector6::from_column_slice(&log.x[k * nx..(k + 1) * nx]);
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
        let uk = Vector4::from_column_slice(u);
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
        let next = spec
            .plant
            .simulate_step(&xk, &uk, ts, spec.substeps)
            .map_err(|e| e.at_step("plant", k))?;
        log.x[(k + 1) * nx..(k + 2) * nx].copy_from_slice(next.as_slice());
    }
    Ok(log)
}

/// Runs one closed loop per seed in parallel, each with its own copy of `template` and the noise
/// `measurement_noise(noise_std, seed)`; result `i` does not depend on the thread count.
pub fn closed_loop_many(
    spec: &LoopSpec<'_>,
    template: &Controller<AnyModel>,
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
