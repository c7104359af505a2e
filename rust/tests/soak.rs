//! Soak tests of issue 16: 10⁶ steps of a tuned controller — robot and linear model, QR and
//! Riccati — under zero error forever, a constant bias, errors alternating between 1e-12 and
//! 1e3 every 1000 steps, a random walk of the error level over eight decades, and
//! `on_invalid = "hold"` with 10 % NaN measurements (cases in `soak_cases/mod.rs`). Every step
//! succeeds (or is held, for the NaN samples only); `C̃` stays finite with its diagonal at or
//! above `DISPERSION_FLOOR` and, every 64 steps, symmetric PSD (to rounding); `Qy` stays
//! finite and, every 64 steps, symmetric positive definite.
//!
//! Step-time stability (10³ against 10⁶ steps) is the `soak/` group of benches/step.rs, not a
//! timed test. In a debug build the cases are ignored (they take minutes there); `cargo test
//! --release` (in .ci/run) runs them, the harness spreading them over the available threads.
//!
//! `cargo test --release --test soak -- --nocapture` prints the wall time of each case.

use std::time::Instant;

use faer::MatRef;
use mpctune::mpc::tuning::DISPERSION_FLOOR;
use mpctune::mpc::weights::SymEigen;
use mpctune::{Solver, Status};

mod soak_cases;
use soak_cases::{Errors, Plant, Soak, SOAK_STEPS};

fn max_abs(m: MatRef<'_, f64>) -> f64 {
    let mut s = 0.0f64;
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            s = s.max(m[(i, j)].abs());
        }
    }
    s
}

fn asymmetry(m: MatRef<'_, f64>) -> f64 {
    let mut s = 0.0f64;
    for j in 0..m.ncols() {
        for i in 0..j {
            s = s.max((m[(i, j)] - m[(j, i)]).abs());
        }
    }
    s
}

fn all_finite(m: MatRef<'_, f64>) -> bool {
    m.col_iter().all(|c| c.iter().all(|v| v.is_finite()))
}

fn run(plant: Plant, solver: Solver, errors: Errors) {
    let t0 = Instant::now();
    let mut soak = Soak::new(plant, solver, errors, 16);
    let ny = soak.ctrl.ny();
    let mut eig = SymEigen::new(ny);
    let mut held = 0u64;
    for k in 0..SOAK_STEPS {
        let status = soak
            .step()
            .unwrap_or_else(|e| panic!("{plant:?}/{solver:?}/{errors:?}: step {k} failed: {e}"));
        if status == Status::Held {
            assert!(matches!(errors, Errors::HoldNan), "step {k} held");
            held += 1;
        }
        let (cov, qy) = (soak.ctrl.covariance().unwrap(), soak.ctrl.qy());
        assert!(all_finite(cov) && all_finite(qy), "step {k}: not finite");
        assert!(
            (0..ny).all(|i| cov[(i, i)] >= DISPERSION_FLOOR),
            "step {k}: diagonal of C̃ below the floor"
        );
        if k % 64 == 0 || k == SOAK_STEPS - 1 {
            let scale = max_abs(cov);
            assert!(asymmetry(cov) <= 1e-12 * scale, "step {k}: C̃ not symmetric");
            eig.decompose(cov).unwrap();
            let (lo, _) = eig.extremes();
            assert!(lo >= -1e-12 * scale, "step {k}: C̃ not PSD ({lo:e})");
            assert_eq!(asymmetry(qy), 0.0, "step {k}: Qy not symmetric");
            eig.decompose(qy).unwrap();
            let (lo, hi) = eig.extremes();
            assert!(lo > 0.0 && hi.is_finite(), "step {k}: Qy not PD ({lo:e})");
        }
    }
    assert_eq!(soak.ctrl.steps(), SOAK_STEPS);
    match errors {
        Errors::Zero => {
            let cov = soak.ctrl.covariance().unwrap();
            for j in 0..ny {
                for i in 0..ny {
                    let expected = if i == j { DISPERSION_FLOOR } else { 0.0 };
                    assert_eq!(cov[(i, j)], expected, "C̃ = DISPERSION_FLOOR I at the end");
                }
            }
        }
        Errors::HoldNan => {
            let frac = held as f64 / SOAK_STEPS as f64;
            assert!((0.09..0.11).contains(&frac), "held fraction {frac}");
        }
        _ => assert_eq!(held, 0),
    }
    println!(
        "soak {plant:?}/{solver:?}/{errors:?}: {SOAK_STEPS} steps in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
}

macro_rules! soak {
    ($($name:ident: $plant:ident, $solver:ident, $errors:ident;)*) => {$(
        #[test]
        #[cfg_attr(debug_assertions, ignore = "10^6 steps: run by `cargo test --release`")]
        fn $name() {
            run(Plant::$plant, Solver::$solver, Errors::$errors);
        }
    )*};
}

soak! {
    robot_qr_zero: Robot, Qr, Zero;
    robot_qr_bias: Robot, Qr, Bias;
    robot_qr_alternating: Robot, Qr, Alternating;
    robot_qr_random_walk: Robot, Qr, RandomWalk;
    robot_qr_hold_nan: Robot, Qr, HoldNan;
    robot_riccati_zero: Robot, Riccati, Zero;
    robot_riccati_bias: Robot, Riccati, Bias;
    robot_riccati_alternating: Robot, Riccati, Alternating;
    robot_riccati_random_walk: Robot, Riccati, RandomWalk;
    robot_riccati_hold_nan: Robot, Riccati, HoldNan;
    linear_qr_zero: Linear, Qr, Zero;
    linear_qr_bias: Linear, Qr, Bias;
    linear_qr_alternating: Linear, Qr, Alternating;
    linear_qr_random_walk: Linear, Qr, RandomWalk;
    linear_qr_hold_nan: Linear, Qr, HoldNan;
    linear_riccati_zero: Linear, Riccati, Zero;
    linear_riccati_bias: Linear, Riccati, Bias;
    linear_riccati_alternating: Linear, Riccati, Alternating;
    linear_riccati_random_walk: Linear, Riccati, RandomWalk;
    linear_riccati_hold_nan: Linear, Riccati, HoldNan;
}
