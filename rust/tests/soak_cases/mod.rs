//! Long-run cases of issue 16, shared by `rust/tests/soak.rs` and the `soak/` group of
//! `benches/step.rs`: a tuned controller (robot of DESIGN §3 or a small linear model, either
//! solver) on a plant that follows the controller's own model exactly, `x_k = A_{k-1} x_{k-1} +
//! B_{k-1} u_{k-1}` (same order of operations as the controller, so its prediction error is
//! exactly zero), with a prescribed prediction error `e_k` added through the `u_prev` argument:
//! `u_prev = u_{k-1} + Δ` with `C B_{k-1} Δ = −e_k` (minimum-norm `Δ`), so that the controller
//! sees `e_k = C B_{k-1} (u_{k-1} − u_prev)` while the state stays in the workspace.

#![allow(dead_code)]

use faer::Mat;
use mpctune::robot::{MovingSlide, MovingSlideParams};
use mpctune::{
    AnyModel, Controller, ControllerConfig, CovarianceTuning, Law, LinearModel, Model, OnInvalid,
    Solver, Status,
};
use nalgebra::{DMatrix, DVector};
use rand_chacha::rand_core::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Steps of one soak case.
pub const SOAK_STEPS: u64 = 1_000_000;

/// Which controller.
#[derive(Clone, Copy, Debug)]
pub enum Plant {
    /// The Moving-Slide robot, paper tuning, N = 10, Ts = 0.02 s.
    Robot,
    /// A stable 3-state, 2-input, 2-output linear model, N = 10.
    Linear,
}

/// The prescribed prediction error.
#[derive(Clone, Copy, Debug)]
pub enum Errors {
    /// `e_k = 0` forever (a robot at rest, a noise-free simulation).
    Zero,
    /// A constant bias.
    Bias,
    /// Gaussian, of size 1e-12 and 1e3 alternately, switching every 1000 steps.
    Alternating,
    /// Gaussian, its level a reflected random walk of `log10` over [−9, −1] (eight decades).
    RandomWalk,
    /// Gaussian of level 1e-3, and a NaN in the measurement of 10 % of the steps
    /// (`on_invalid = "hold"`).
    HoldNan,
}

/// The paper's calibrated `φ` (as in benches/step.rs).
const PHI: f64 = 11_604_356.314_703_478;

fn diag(n: usize, v: f64) -> Mat<f64> {
    Mat::from_fn(n, n, |i, j| if i == j { v } else { 0.0 })
}

/// A soak run in progress.
#[derive(Clone)]
pub struct Soak {
    /// The controller under test.
    pub ctrl: Controller<AnyModel>,
    errors: Errors,
    rng: ChaCha8Rng,
    k: u64,
    level: f64,
    x: Vec<f64>,
    w: Vec<f64>,
    u_prev: Vec<f64>,
    e: Vec<f64>,
}

impl Soak {
    /// A fresh controller at `x = 0`.
    pub fn new(plant: Plant, solver: Solver, errors: Errors, seed: u64) -> Self {
        let on_invalid = match errors {
            Errors::HoldNan => OnInvalid::Hold,
            _ => OnInvalid::Raise,
        };
        let (model, qu, phi) = match plant {
            Plant::Robot => (
                AnyModel::MovingSlide(MovingSlide::new(MovingSlideParams::default()).unwrap()),
                1e-8,
                PHI,
            ),
            Plant::Linear => {
                let a = Mat::from_fn(3, 3, |i, j| {
                    [[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [0.1, 0.0, 0.7]][i][j]
                });
                let b = Mat::from_fn(3, 2, |i, j| [[1.0, 0.0], [0.5, 1.0], [0.0, 0.3]][i][j]);
                let c = Mat::from_fn(2, 3, |i, j| [[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]][i][j]);
                (
                    AnyModel::Linear(LinearModel::new(a, b, c).unwrap()),
                    1e-2,
                    1e4,
                )
            }
        };
        let (nx, nu, ny) = (model.nx(), model.nu(), model.ny());
        let cfg = ControllerConfig {
            tuning: Some(CovarianceTuning::new(0.93, phi, 100.0, Law::Precision, 1e-9).unwrap()),
            solver,
            limits: mpctune::mpc::controller::Limits::Clip,
            on_invalid,
            ..ControllerConfig::new(10, 0.02, diag(ny, 1.0), diag(nu, qu))
        };
        Self {
            ctrl: Controller::new(model, cfg).unwrap(),
            errors,
            rng: ChaCha8Rng::seed_from_u64(seed),
            k: 0,
            level: -5.0,
            x: vec![0.0; nx],
            w: vec![0.0; ny],
            u_prev: vec![0.0; nu],
            e: vec![0.0; ny],
        }
    }

    fn uniform(&mut self) -> f64 {
        ((self.rng.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
    }

    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// The prescribed `e_k` of this step into `self.e`; `false` for exactly zero.
    fn error(&mut self) -> bool {
        let ny = self.e.len();
        let scale = match self.errors {
            Errors::Zero => return false,
            Errors::Bias => {
                for (i, e) in self.e.iter_mut().enumerate() {
                    *e = [1e-3, -2e-3, 5e-4][i];
                }
                return true;
            }
            Errors::Alternating => {
                if (self.k / 1000) % 2 == 0 {
                    1e-12
                } else {
                    1e3
                }
            }
            Errors::RandomWalk => {
                self.level += 0.02 * self.normal();
                if self.level > -1.0 {
                    self.level = -2.0 - self.level;
                }
                if self.level < -9.0 {
                    self.level = -18.0 - self.level;
                }
                10f64.powf(self.level)
            }
            Errors::HoldNan => 1e-3,
        };
        for i in 0..ny {
            self.e[i] = scale * self.normal();
        }
        true
    }

    /// One step: the plant moves, the error is injected, the controller steps. `Ok(status)`.
    pub fn step(&mut self) -> mpctune::Result<Status> {
        let (nx, nu, ny) = (self.ctrl.nx(), self.ctrl.nu(), self.ctrl.ny());
        let inject = self.error();
        let nan = matches!(self.errors, Errors::HoldNan) && self.uniform() < 0.1;
        let phase = std::f64::consts::TAU * (self.k % 1000) as f64 / 1000.0;
        let amp = if nu == 4 { 0.03 } else { 0.5 };
        self.w[0] = amp * phase.sin();
        self.w[1] = 0.5 * amp * (2.0 * phase).sin();
        self.k += 1;
        let st = self.ctrl.state();
        if self.ctrl.steps() > 0 {
            // The plant is the controller's model, evaluated as the controller does.
            for r in 0..nx {
                let mut acc = 0.0;
                for j in 0..nx {
                    acc += st.a_prev[(r, j)] * st.x_prev[j];
                }
                for j in 0..nu {
                    acc += st.b_prev[(r, j)] * st.u_last[j];
                }
                self.x[r] = acc;
            }
        }
        let use_u_prev = inject && st.has_prev;
        if use_u_prev {
            // u_prev = u_last + Δ, (C B) Δ = −e, minimum norm.
            let c = self.ctrl.c();
            let m = DMatrix::from_fn(ny, nu, |i, j| {
                (0..nx).map(|l| c[(i, l)] * st.b_prev[(l, j)]).sum::<f64>()
            });
            let rhs = DVector::from_iterator(ny, self.e.iter().map(|v| -v));
            let y = (&m * m.transpose())
                .lu()
                .solve(&rhs)
                .expect("C B has full row rank");
            let delta = m.transpose() * y;
            for j in 0..nu {
                self.u_prev[j] = st.u_last[j] + delta[j];
            }
        }
        if nan {
            self.x[0] = f64::NAN; // recomputed from the controller's state next step
        }
        let u_prev = if use_u_prev {
            Some(self.u_prev.as_slice())
        } else {
            None
        };
        self.ctrl.step(&self.x, &self.w, None, u_prev)?;
        Ok(self.ctrl.status())
    }
}
