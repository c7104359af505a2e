//! The closed loop of DESIGN §4: plant (the robot by RK4, a linear model, or any [`Plant`]) →
//! noisy full-state measurement → controller step, logged every step. Seeded noise makes every
//! run bit-reproducible; seeds run in parallel without changing any result.
//!
//! With a [`KalmanFilter`] ([`closed_loop_with`]) the loop is the output-feedback one of
//! `mpctune.loop.feedback_loop`: the measurement is `y_k = C x_k + v_k` with `C` the
//! controller model's output matrix, `x̂_k = kf.update(y_k, u_{k−1})`, and the controller steps
//! with `x̂_k` (and `d = d̂_k` when it has a disturbance model) and, when tuned, the filter's
//! innovation as its prediction error. An
//! input load `load_k` is added to the applied input at the plant: `x_{k+1} = plant(x_k, u_k +
//! load_k)`.

mod plant;

use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::{check_finite, Error, Result};
use crate::mpc::controller::Controller;
use crate::mpc::estimate::KalmanFilter;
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
    /// The state the controller was given (T × nx): the measured `x_k + v_k`, or with an
    /// estimator its `x̂_k` (then equal to `x_hat`).
    pub x_meas: Vec<f64>,
    /// True outputs `C x_k` (T × ny; `C` the controller's, no noise), as
    /// `mpctune.loop.feedback_loop` logs them.
    pub y: Vec<f64>,
    /// The state fed back (T × nx): the filter's `x̂_k`, else the measured state.
    pub x_hat: Vec<f64>,
    /// The disturbance the controller was given, the filter's `d̂_k` (T × nd with `nd` the
    /// controller's: 0 without a disturbance model; zeros without an estimator).
    pub d_hat: Vec<f64>,
    /// Reference at `t_k` (T × ny).
    pub w: Vec<f64>,
    /// Applied input `u_k` (T × nu).
    pub u: Vec<f64>,
    /// `Qy` used by step k (T × ny × ny).
    pub qy: Vec<f64>,
    /// `C̃` after step k's update (T × ny × ny); zeros when untuned.
    pub covariance: Vec<f64>,
    /// Prediction error `e_k` (T × ny), zero at k = 0: the controller's, or with an estimator
    /// the filter's innovation (zeros before its first update, so from `k = 0` on it is the
    /// innovation of the prior).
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
    closed_loop_with::<P, M, M>(spec, ctrl, None, None, noise)
}

/// [`closed_loop`] with output feedback through `estimator` and an input `load` (T × nu,
/// row-major, added to the applied input at the plant). With an estimator (reset first and
/// used as is, like the controller; its sizes must be the controller's) `noise` is the output
/// noise (T × ny): `y_k = C x_k + v_k` with `C` the controller's, `x̂_k = update(y_k, u_{k−1})`
/// (`u_{−1} = 0`, unused by the first update), then
/// `u_k = ctrl.step_with_error(x̂_k, w, e, d)` with `e` the innovation when the controller is
/// tuned (none otherwise) and `d = d̂_k` when the controller has a disturbance model (the
/// filter must then have the same `nd`; a filter's `d̂` is otherwise not used), as
/// `mpctune.loop.feedback_loop`. A failure of the filter at step `k` is an [`Error::AtStep`]
/// of stage `"estimator"`. Without either, this is [`closed_loop`] bit for bit.
pub fn closed_loop_with<P: Plant + ?Sized, M: Model, E: Model>(
    spec: &LoopSpec<'_, P>,
    ctrl: &mut Controller<M>,
    mut estimator: Option<&mut KalmanFilter<E>>,
    load: Option<&[f64]>,
    noise: &[f64],
) -> Result<Log> {
    spec.check(ctrl)?;
    let (nx, nu, ny, n, t_steps) = (ctrl.nx(), ctrl.nu(), ctrl.ny(), ctrl.horizon(), spec.steps);
    check_feedback(ctrl, estimator.as_deref(), load, t_steps)?;
    let n_meas = if estimator.is_some() { ny } else { nx };
    crate::error::check_len("noise", noise.len(), t_steps * n_meas)?;
    check_finite("noise", noise)?;
    let nd = ctrl.nd();
    let tuned = ctrl.config().tuning.is_some();
    let ts = ctrl.config().ts;
    ctrl.reset();
    if let Some(kf) = estimator.as_deref_mut() {
        kf.reset();
    }
    let mut log = Log {
        steps: t_steps,
        t: (0..t_steps).map(|k| k as f64 * ts).collect(),
        x: vec![0.0; (t_steps + 1) * nx],
        x_meas: vec![0.0; t_steps * nx],
        y: vec![0.0; t_steps * ny],
        x_hat: vec![0.0; t_steps * nx],
        d_hat: vec![0.0; t_steps * nd],
        w: spec.reference[..t_steps * ny].to_vec(),
        u: vec![0.0; t_steps * nu],
        qy: vec![0.0; t_steps * ny * ny],
        covariance: vec![0.0; t_steps * ny * ny],
        prediction_error: vec![0.0; t_steps * ny],
    };
    log.x[..nx].copy_from_slice(spec.x0);
    let c = ctrl.c().to_owned();
    let mut xm = vec![0.0; nx];
    let mut ym = vec![0.0; ny];
    let mut dk = vec![0.0; nd];
    let mut innov = vec![0.0; ny];
    let mut u_prev = vec![0.0; nu];
    let mut applied = vec![0.0; nu];
    for k in 0..t_steps {
        let xk = &log.x[k * nx..(k + 1) * nx];
        match estimator.as_deref_mut() {
            None => {
                for i in 0..nx {
                    xm[i] = xk[i] + noise[k * nx + i];
                }
                // Finite noise can still overflow the measured state (x = 1e300 plus noise
                // 1.8e308). That is a bad `noise` argument, as an infinite one is, not an
                // invalid sensor reading for `on_invalid` to hold over: reject it, so a log
                // never records an infinite x_meas.
                if xm.iter().any(|v| !v.is_finite()) {
                    return Err(Error::Invalid {
                        name: "noise",
                        reason: format!(
                            "too large: the measured state x + noise overflows at step {k}"
                        ),
                    });
                }
            }
            Some(kf) => {
                for i in 0..ny {
                    let mut acc = 0.0;
                    for j in 0..nx {
                        acc += c[(i, j)] * xk[j];
                    }
                    ym[i] = acc + noise[k * ny + i];
                }
                if ym.iter().any(|v| !v.is_finite()) {
                    return Err(Error::Invalid {
                        name: "noise",
                        reason: format!(
                            "too large: the measured output C x + noise overflows at step {k}"
                        ),
                    });
                }
                let x_hat = kf
                    .update(&ym, &u_prev, None)
                    .map_err(|e| e.at_step("estimator", k))?;
                xm.copy_from_slice(x_hat);
                innov.copy_from_slice(kf.innovation());
                if nd > 0 {
                    dk.copy_from_slice(kf.d());
                }
            }
        }
        let w = &spec.reference[(k + 1) * ny..(k + 1 + n) * ny];
        let u = if estimator.is_some() {
            let d = (nd > 0).then_some(&dk[..]);
            ctrl.step_with_error(&xm, w, None, None, tuned.then_some(&innov[..]), d)
        } else {
            ctrl.step(&xm, w, None, None)
        }
        .map_err(|e| e.at_step("controller", k))?;
        log.u[k * nu..(k + 1) * nu].copy_from_slice(u);
        log.x_meas[k * nx..(k + 1) * nx].copy_from_slice(&xm);
        log.x_hat[k * nx..(k + 1) * nx].copy_from_slice(&xm);
        log.d_hat[k * nd..(k + 1) * nd].copy_from_slice(&dk);
        let xk = &log.x[k * nx..(k + 1) * nx];
        for i in 0..ny {
            let mut acc = 0.0;
            for j in 0..nx {
                acc += c[(i, j)] * xk[j];
            }
            log.y[k * ny + i] = acc;
        }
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
        let pe = if estimator.is_some() {
            &innov[..]
        } else {
            ctrl.prediction_error()
        };
        log.prediction_error[k * ny..(k + 1) * ny].copy_from_slice(pe);
        u_prev.copy_from_slice(&log.u[k * nu..(k + 1) * nu]);
        let u_k = match load {
            None => &log.u[k * nu..(k + 1) * nu],
            Some(l) => {
                for i in 0..nu {
                    applied[i] = log.u[k * nu + i] + l[k * nu + i];
                }
                if applied.iter().any(|v| !v.is_finite()) {
                    return Err(Error::Invalid {
                        name: "load",
                        reason: format!("too large: u + load overflows at step {k}"),
                    });
                }
                &applied[..]
            }
        };
        let (past, next) = log.x.split_at_mut((k + 1) * nx);
        spec.plant
            .step(&past[k * nx..], u_k, ts, spec.substeps, &mut next[..nx])
            .map_err(|e| e.at_step("plant", k))?;
    }
    Ok(log)
}

/// The sizes of an estimator (the controller's `(nx, nu, ny)`) and a load (T × nu, finite).
fn check_feedback<M: Model, E: Model>(
    ctrl: &Controller<M>,
    estimator: Option<&KalmanFilter<E>>,
    load: Option<&[f64]>,
    steps: usize,
) -> Result<()> {
    let dims = (ctrl.nx(), ctrl.nu(), ctrl.ny());
    if let Some(kf) = estimator {
        if kf.dims() != dims {
            let (a, b, c) = kf.dims();
            return Err(Error::Invalid {
                name: "estimator",
                reason: format!(
                    "has nx, nu, ny = {a}, {b}, {c} but the controller {}, {}, {}",
                    dims.0, dims.1, dims.2
                ),
            });
        }
        let nd = ctrl.nd();
        if nd > 0 && kf.nd() != nd {
            return Err(Error::Invalid {
                name: "estimator",
                reason: format!(
                    "the controller has a disturbance model with nd = {nd}, the filter nd = {} \
                     (give both the same disturbance=)",
                    kf.nd()
                ),
            });
        }
    }
    if let Some(l) = load {
        if l.len() != steps * dims.1 {
            return Err(Error::Shape {
                name: "load",
                expected: format!("({steps}, {})", dims.1),
                found: format!("{} elements", l.len()),
            });
        }
        check_finite("load", l)?;
    }
    Ok(())
}

/// Runs one closed loop per seed in parallel, each with its own copy of `template` and the noise
/// `measurement_noise(noise_std, seed)`; result `i` does not depend on the thread count.
pub fn closed_loop_many<P: Plant + Sync + ?Sized, M: Model + Clone + Send + Sync>(
    spec: &LoopSpec<'_, P>,
    template: &Controller<M>,
    noise_std: &[f64],
    seeds: &[u64],
) -> Result<Vec<Log>> {
    closed_loop_many_with::<P, M, M>(spec, template, None, None, noise_std, seeds)
}

/// [`closed_loop_many`] with output feedback and a load ([`closed_loop_with`]): each run
/// drives its own copies of `template` and `estimator`; `noise_std` is then T × ny (the
/// output noise). Run `i` equals `closed_loop_with` on fresh copies with
/// `measurement_noise(noise_std, seeds[i])`, bit for bit.
pub fn closed_loop_many_with<
    P: Plant + Sync + ?Sized,
    M: Model + Clone + Send + Sync,
    E: Model + Clone + Send + Sync,
>(
    spec: &LoopSpec<'_, P>,
    template: &Controller<M>,
    estimator: Option<&KalmanFilter<E>>,
    load: Option<&[f64]>,
    noise_std: &[f64],
    seeds: &[u64],
) -> Result<Vec<Log>> {
    spec.check(template)?;
    check_feedback(template, estimator, load, spec.steps)?;
    let n_meas = if estimator.is_some() {
        template.ny()
    } else {
        template.nx()
    };
    crate::error::check_len("noise_std", noise_std.len(), spec.steps * n_meas)?;
    seeds
        .par_iter()
        .map(|&seed| {
            let noise = measurement_noise(noise_std, seed)?;
            let mut ctrl = template.clone();
            let mut kf = estimator.cloned();
            closed_loop_with(spec, &mut ctrl, kf.as_mut(), load, &noise)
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

    #[test]
    fn output_feedback_with_a_load_replays_by_hand() {
        use crate::mpc::estimate::KalmanConfig;
        use crate::mpc::targets::Disturbance;
        use crate::mpc::tuning::CovarianceTuning;
        let m = model();
        let (steps, reference) = (40, vec![1.0; 40 + 5]);
        let noise: Vec<f64> = (0..steps)
            .map(|i| 1e-3 * ((i * 7 % 5) as f64 - 2.0))
            .collect();
        let load: Vec<f64> = (0..steps)
            .map(|k| if k >= 10 { 0.3 } else { 0.0 })
            .collect();
        let diag =
            |v: &[f64]| Mat::from_fn(v.len(), v.len(), |i, j| if i == j { v[i] } else { 0.0 });
        let kf_cfg = KalmanConfig {
            disturbance: Some(Disturbance::Input),
            qd: Some(diag(&[1e-2])),
            ..KalmanConfig::new(0.1, diag(&[1e-6, 1e-5]), diag(&[1e-4]))
        };
        let kf0 = KalmanFilter::new(m.clone(), kf_cfg).unwrap();
        for (tuned, with_d) in [(false, false), (true, false), (false, true), (true, true)] {
            let mut cfg = cfg(5, 1e-2);
            if tuned {
                cfg.tuning = Some(CovarianceTuning::default());
            }
            if with_d {
                cfg.disturbance = Some(Disturbance::Input);
            }
            let ctrl0 = Controller::new(m.clone(), cfg).unwrap();
            let spec = LoopSpec {
                plant: &m,
                reference: &reference,
                steps,
                x0: &[0.2, 0.0],
                substeps: 1,
            };
            let (mut ctrl, mut kf) = (ctrl0.clone(), kf0.clone());
            let log =
                closed_loop_with(&spec, &mut ctrl, Some(&mut kf), Some(&load), &noise).unwrap();
            let (mut twin, mut tkf) = (ctrl0.clone(), kf0.clone());
            let mut x = [0.2, 0.0];
            let mut u_prev = [0.0];
            for k in 0..steps {
                let y = [x[0] + noise[k]];
                let xh = tkf.update(&y, &u_prev, None).unwrap().to_vec();
                let e = tkf.innovation().to_vec();
                let w = &reference[k + 1..k + 6];
                let d = with_d.then(|| tkf.d().to_vec());
                let u = twin
                    .step_with_error(&xh, w, None, None, tuned.then_some(&e[..]), d.as_deref())
                    .unwrap()[0];
                assert_eq!(log.u[k], u, "tuned {tuned}, d {with_d}, step {k}");
                assert_eq!(&log.x_hat[2 * k..2 * k + 2], &xh[..]);
                if let Some(d) = &d {
                    assert_eq!(log.d_hat[k], d[0]);
                }
                assert_eq!(log.y[k], x[0]);
                assert_eq!(log.prediction_error[k], e[0]);
                let a = u + load[k];
                x = [x[0] + 0.1 * x[1] + 0.005 * a, x[1] + 0.1 * a];
                assert_eq!(&log.x[2 * (k + 1)..2 * (k + 2)], &x, "step {k}");
                u_prev = [u];
            }
            // The load is estimated: d̂ near 0.3 at the end.
            assert!((kf.d()[0] - 0.3).abs() < 0.05, "{}", kf.d()[0]);
            if with_d {
                assert_eq!(log.d_hat.len(), steps);
            } else {
                assert!(log.d_hat.is_empty());
            }
            // Many seeds: each run equals a single one on fresh copies.
            let std = vec![1e-3; steps];
            let many = closed_loop_many_with(&spec, &ctrl0, Some(&kf0), Some(&load), &std, &[3, 4])
                .unwrap();
            for (i, seed) in [3u64, 4].into_iter().enumerate() {
                let noise = measurement_noise(&std, seed).unwrap();
                let (mut c, mut f) = (ctrl0.clone(), kf0.clone());
                let one = closed_loop_with(&spec, &mut c, Some(&mut f), Some(&load), &noise);
                assert_eq!(many[i], one.unwrap());
            }
        }
        // Sizes: noise is T × ny with an estimator, the load T × nu.
        let spec = LoopSpec {
            plant: &m,
            reference: &reference,
            steps,
            x0: &[0.2, 0.0],
            substeps: 1,
        };
        let mut ctrl = controller(&m);
        let mut kf = kf0.clone();
        let e = closed_loop_with(&spec, &mut ctrl, Some(&mut kf), None, &vec![0.0; 2 * steps]);
        assert!(
            matches!(e, Err(Error::Shape { name: "noise", .. })),
            "{e:?}"
        );
        let e = closed_loop_with(&spec, &mut ctrl, Some(&mut kf), Some(&[0.0; 3]), &noise);
        assert!(matches!(e, Err(Error::Shape { name: "load", .. })), "{e:?}");
        // A controller with a disturbance model needs a filter of the same nd.
        let dcfg = ControllerConfig {
            disturbance: Some(Disturbance::Input),
            ..cfg(5, 1e-2)
        };
        let mut dctrl = Controller::new(m.clone(), dcfg).unwrap();
        let mut plain = KalmanFilter::new(
            m.clone(),
            KalmanConfig::new(0.1, diag(&[1e-6, 1e-5]), diag(&[1e-4])),
        )
        .unwrap();
        let e = closed_loop_with(&spec, &mut dctrl, Some(&mut plain), None, &noise).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("estimator: the controller has a disturbance model with nd = 1"),
            "{e}"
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
