//! The paper scenario of DESIGN §4 in Rust, shared by the integration tests and the benches
//! (`#[path = "../rust/tests/paper/mod.rs"] mod paper;`): the defaults of
//! `mpctune.scenario.PaperScenario`, the figure-eight reference, the noise with its bursts, the
//! `φ` calibration and one recorded 20 s closed-loop run. Every number is derived here from the
//! scenario parameters, exactly as `mpctune/scenario.py` derives it.
#![allow(dead_code)]

use faer::Mat;
use mpctune::sim::{closed_loop, measurement_noise, LoopSpec};
use mpctune::{
    calibrate_phi, AnyModel, Controller, ControllerConfig, CovarianceTuning, Law, MovingSlide,
    MovingSlideParams, Solver,
};

/// Simulated time [s].
pub const DURATION: f64 = 20.0;
/// Sample time [s].
pub const TS: f64 = 0.02;
/// Horizon of the paper.
pub const HORIZON: usize = 10;
/// One pass around the path [s], and the number of passes.
pub const CYCLE: f64 = 10.0;
pub const CYCLES: usize = 2;
/// Peak tangential speed of the reference [m/s] and the figure-eight's height/width ratio.
pub const PEAK_SPEED: f64 = 0.06;
pub const PATH_ASPECT: f64 = 0.5;
/// Nominal measurement-noise σ of `[x, y, ψ, ẋ, ẏ, ψ̇]`.
pub const NOISE_SIGMA: [f64; 6] = [2e-4, 2e-4, 2e-4, 1e-3, 1e-3, 1e-3];
/// Noise bursts: gain, start times [s] and length [s].
pub const BURST_GAIN: f64 = 10.0;
pub const BURST_STARTS: [f64; 4] = [4.0, 6.0, 14.0, 16.0];
pub const BURST_LENGTH: f64 = 0.4;
/// Untuned `Qy = QY I₃` and `Qu = QU I₄` (quadratic).
pub const QY: f64 = 1.0;
pub const QU: f64 = 1e-8;
/// Tuning: forgetting factor λ, `d₀`, eigenvalue floor.
pub const FORGETTING: f64 = 0.93;
pub const INITIAL_DISPERSION: f64 = 100.0;
pub const MIN_DISPERSION: f64 = 1e-9;
/// RK4 sub-steps of the plant per `Ts`.
pub const SUBSTEPS: usize = 10;
/// Noise seed of the `φ` calibration run, and its start-up steps dropped.
pub const CALIBRATION_SEED: u64 = 12345;
pub const CALIBRATION_SKIP: usize = 25;

/// Steps `T` of the run.
pub fn steps() -> usize {
    (DURATION / TS).round() as usize
}

/// The robot of DESIGN §3.
pub fn robot() -> MovingSlide {
    MovingSlide::new(MovingSlideParams::default()).unwrap()
}

/// `v I_n`.
pub fn diag(n: usize, v: f64) -> Mat<f64> {
    Mat::from_fn(n, n, |i, j| if i == j { v } else { 0.0 })
}

/// Septic smoothstep `σ(τ)` of `scenario.time_law` and its derivative.
fn time_law(tau: f64) -> (f64, f64) {
    let t = tau.clamp(0.0, 1.0);
    let s = t.powi(4) * (35.0 + t * (-84.0 + t * (70.0 - 20.0 * t)));
    (s, 140.0 * t.powi(3) * (1.0 - t).powi(3))
}

/// `scenario.path_amplitude`: the half-width giving peak speed `PEAK_SPEED`. The speed of the
/// unit path, `‖dp/dθ‖ σ'(τ) / CYCLE`, peaks at mid-cycle (`σ' = 35/16`, `θ = ½`).
pub fn amplitude() -> f64 {
    let tau2 = std::f64::consts::TAU;
    let (theta, dsig) = time_law(0.5);
    let dp = (
        tau2 * (tau2 * theta).cos(),
        PATH_ASPECT * 2.0 * tau2 * (2.0 * tau2 * theta).cos(),
    );
    PEAK_SPEED * CYCLE / (dp.0.hypot(dp.1) * dsig)
}

/// `scenario.reference_path` extended to `rows` rows (row-major `[x, y, ψ]`): the figure-eight
/// driven `CYCLES` times, then held at the centre.
pub fn reference(rows: usize) -> Vec<f64> {
    let amp = amplitude();
    let tau2 = std::f64::consts::TAU;
    let cycles = CYCLES as f64;
    let mut out = Vec::with_capacity(rows * 3);
    for k in 0..rows {
        let tc = (k as f64 * TS).clamp(0.0, cycles * CYCLE);
        let n_cyc = (tc / CYCLE).floor().min(cycles - 1.0);
        let theta = n_cyc + time_law(tc / CYCLE - n_cyc).0;
        out.push(amp * (tau2 * theta).sin());
        out.push(PATH_ASPECT * amp * (2.0 * tau2 * theta).sin());
        out.push(0.0);
    }
    out
}

/// `scenario.burst_mask`: step `k` lies in a burst, the windows mapped to whole steps,
/// `k ∈ [round(t0/Ts), round(t0/Ts) + round(BURST_LENGTH/Ts))`.
pub fn in_burst(k: usize) -> bool {
    let len = (BURST_LENGTH / TS).round() as usize;
    BURST_STARTS.iter().any(|&t0| {
        let k0 = (t0 / TS).round() as usize;
        (k0..k0 + len).contains(&k)
    })
}

/// `scenario.noise_std` (T × 6, row-major): σ, times `BURST_GAIN` inside the bursts if asked.
pub fn noise_std(bursts: bool) -> Vec<f64> {
    let mut out = Vec::with_capacity(steps() * 6);
    for k in 0..steps() {
        let gain = if bursts && in_burst(k) {
            BURST_GAIN
        } else {
            1.0
        };
        out.extend(NOISE_SIGMA.iter().map(|s| s * gain));
    }
    out
}

/// The paper's controller with horizon `n`: tuned with `phi` if given, else untuned; with the
/// drive force limits as input limits if `limits`.
pub fn controller(
    n: usize,
    solver: Solver,
    phi: Option<f64>,
    limits: bool,
) -> Controller<AnyModel> {
    let r = robot();
    let lim = limits.then(|| vec![r.params().force_limit; 4]);
    let tuning = phi.map(|phi| {
        CovarianceTuning::new(
            FORGETTING,
            phi,
            INITIAL_DISPERSION,
            Law::Precision,
            MIN_DISPERSION,
        )
        .unwrap()
    });
    let cfg = ControllerConfig {
        tuning,
        solver,
        u_min: lim.as_ref().map(|v| v.iter().map(|x| -x).collect()),
        u_max: lim,
        limits: mpctune::mpc::controller::Limits::Clip,
        ..ControllerConfig::new(n, TS, diag(3, QY), diag(4, QU))
    };
    Controller::new(AnyModel::MovingSlide(r), cfg).unwrap()
}

/// `scenario.calibrate_phi(PaperScenario())`: `φ = ny / mean(eᵀe)` over the prediction errors
/// of one untuned run on nominal noise (seed `CALIBRATION_SEED`, first `CALIBRATION_SKIP`
/// steps dropped).
pub fn phi() -> f64 {
    let plant = robot();
    let reference = reference(steps() + HORIZON + 1);
    let noise = measurement_noise(&noise_std(false), CALIBRATION_SEED).unwrap();
    let spec = LoopSpec {
        plant: &plant,
        reference: &reference,
        steps: steps(),
        x0: &[0.0; 6],
        substeps: SUBSTEPS,
    };
    let mut ctrl = controller(HORIZON, Solver::Qr, None, false);
    let log = closed_loop(&spec, &mut ctrl, &noise).unwrap();
    let e = &log.prediction_error[CALIBRATION_SKIP * 3..];
    let errors = Mat::from_fn(e.len() / 3, 3, |i, j| e[i * 3 + j]);
    calibrate_phi(errors.as_ref()).unwrap()
}

/// One 20 s tuned closed-loop run (QR solver, noise seed 0), as measured by the controller.
pub struct Run {
    /// `φ` the run was tuned with.
    pub phi: f64,
    /// Measured states (T × 6), applied inputs (T × 4), the reference (rows × 3), the filtered
    /// covariance (T × 9) and the prediction error (T × 3) after every step.
    pub x_meas: Vec<f64>,
    pub u: Vec<f64>,
    pub reference: Vec<f64>,
    pub covariance: Vec<f64>,
    pub prediction_error: Vec<f64>,
}

/// The recorded run; its reference is long enough for horizons up to `n_max`.
pub fn run(n_max: usize) -> Run {
    let phi = phi();
    let plant = robot();
    let reference = reference(steps() + n_max.max(HORIZON) + 1);
    let noise = measurement_noise(&noise_std(true), 0).unwrap();
    let spec = LoopSpec {
        plant: &plant,
        reference: &reference,
        steps: steps(),
        x0: &[0.0; 6],
        substeps: SUBSTEPS,
    };
    let mut ctrl = controller(HORIZON, Solver::Qr, Some(phi), false);
    let log = closed_loop(&spec, &mut ctrl, &noise).unwrap();
    Run {
        phi,
        x_meas: log.x_meas,
        u: log.u,
        reference,
        covariance: log.covariance,
        prediction_error: log.prediction_error,
    }
}
