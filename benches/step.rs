//! Criterion benchmarks of one control step (issue 5), release build, on the robot of DESIGN §3
//! in the paper setup of DESIGN §4 (`Ts = 0.02 s`, `Qy = I₃`, `Qu = 1e-8 I₄`, tuned with
//! `λ = 0.93`, `d₀ = 100`, `φ` calibrated in Rust as `calibrate_phi(PaperScenario())`); the
//! scenario lives in `rust/tests/paper/mod.rs`, shared with the tests.
//!
//! Groups:
//! * `stage/*` — each stage of a step at N = 10 on one sample of the paper run (t = 2.5 s):
//!   linearisation + ZOH discretisation (and its two parts: `continuous`, the model `A_c`, `B_c`,
//!   and `zoh`, the matrix exponential), prediction build (Φ, Markov parameters, `f = Φx`),
//!   weighting + staircase QR solve, Riccati solve, tuning update (filter + `Qy`, `Sy`);
//! * `stage/plant_step` — one sample time of the nonlinear plant (RK4, `SUBSTEPS` = 10
//!   sub-steps, 40 evaluations of the dynamics) at the same sample;
//! * `step/*` — the full tuned `Controller::step` at N = 10 for both solvers, replaying the
//!   measured states and reference windows of a 20 s closed-loop run (1000 steps, cycled);
//! * `loop/{qr,riccati}` — the whole 20 s paper run in Rust (`sim::closed_loop`: 1000 tuned
//!   steps, RK4 plant, noise with bursts, the log), the Rust side of compare.py's loop row;
//! * `scaling/{qr,riccati}/N` — the same full step for N ∈ {5, 10, 20, 50, 100, 200};
//! * `riccati_solve/N` — the Riccati solve alone for the same N (the O(N) claim);
//! * `solve/{qr,riccati,sqrt,sqrt_rate}/N` — the solver stage alone, from the same frozen
//!   `A`, `B`, weights, `x` and `w` (sample t = 2.5 s, untuned `Qy`), N ∈ {10, 50, 100, 200}:
//!   `qr` = `Prediction::build` + `free_response` + `QrWorkspace::solve`, `riccati` =
//!   `RiccatiWorkspace::solve`, `sqrt` = `SqrtWorkspace::factor` + `solve`, `sqrt_rate` the
//!   same with a rate weight `Sdu = 1e-3 I` (state augmented to 10);
//! * `soak/{qr,riccati}/{zero,alternating}/{1e3,1e6}` — one robot step (N = 10, tuned) after
//!   10³ and after 10⁶ steps of two soak cases of issue 16 (`rust/tests/soak_cases`): zero
//!   prediction error forever (C̃ decays to `DISPERSION_FLOOR`), and errors alternating between
//!   1e-12 and 1e3 every 1000 steps. The 10⁶ steps of the advance are timed one by one too, and
//!   their median, 99.9th percentile and maximum printed (the "no step slower than 2× the
//!   median" check of issue 16). Runs only without a filter or with one matching `soak`;
//! * `peak/*` — independent multiply-add chains to measure this CPU's attainable FLOP rate
//!   with the portable baseline (x86-64: SSE2, no FMA) and with AVX2+FMA when the CPU has it
//!   (detected at run time). AVX-512 intrinsics need Rust 1.89, above this crate's MSRV 1.85.
//!
//! `cargo bench --bench step`; a filter such as `cargo bench --bench step -- stage/` runs a subset.

use std::hint::black_box;
use std::time::Duration;

use criterion::{
    criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode, Throughput,
};
use faer::Mat;
use mpctune::mpc::predict::Prediction;
use mpctune::mpc::solve::riccati::RiccatiWorkspace;
use mpctune::mpc::solve::sqrt::SqrtWorkspace;
use mpctune::mpc::solve::staircase::QrWorkspace;
use mpctune::mpc::tuning::Penalisation;
use mpctune::robot::expm::zoh;
use mpctune::sim::{closed_loop, measurement_noise, LoopSpec};
use mpctune::{AnyModel, Controller, CovarianceTuning, Law, Model, Solver};
use nalgebra::{Vector4, Vector6};

#[path = "../rust/tests/soak_cases/mod.rs"]
mod soak_cases;

#[path = "../rust/tests/paper/mod.rs"]
mod paper;
use paper::{diag, robot, Run, TS};

/// Longest horizon benchmarked (the reference is generated long enough for it).
const N_MAX: usize = 200;
/// Horizons of the scaling groups.
const HORIZONS: [usize; 6] = [5, 10, 20, 50, 100, 200];
/// Step of the paper run whose state the stage benches use (t = 2.5 s, moving).
const SAMPLE: usize = 125;

/// The tuning of the run (`φ` calibrated as `scenario.calibrate_phi(PaperScenario())`).
fn tuning(run: &Run) -> CovarianceTuning {
    CovarianceTuning::new(
        paper::FORGETTING,
        run.phi,
        paper::INITIAL_DISPERSION,
        Law::Precision,
        paper::MIN_DISPERSION,
    )
    .unwrap()
}

/// The tuned paper controller with horizon `n`.
fn controller(run: &Run, n: usize, solver: Solver) -> Controller<AnyModel> {
    paper::controller(n, solver, Some(run.phi), false)
}

/// Replays the run through `ctrl`, one step per call, cycling after `STEPS`.
struct Replay<'a> {
    run: &'a Run,
    k: usize,
}

impl Replay<'_> {
    fn step(&mut self, ctrl: &mut Controller<AnyModel>) -> f64 {
        let (k, n) = (self.k, ctrl.horizon());
        let x = &self.run.x_meas[k * 6..(k + 1) * 6];
        let w = &self.run.reference[(k + 1) * 3..(k + 1 + n) * 3];
        self.k = (k + 1) % paper::steps();
        ctrl.step(black_box(x), black_box(w), None, None).unwrap()[0]
    }
}

/// Fresh controller, replayed for one cycle so that the tuning state is in operation.
fn warm(run: &Run, n: usize, solver: Solver) -> (Controller<AnyModel>, Replay<'_>) {
    let mut ctrl = controller(run, n, solver);
    let mut rp = Replay { run, k: 0 };
    for _ in 0..paper::steps() {
        rp.step(&mut ctrl);
    }
    (ctrl, rp)
}

fn stages(c: &mut Criterion, run: &Run) {
    let robot = robot();
    let k = SAMPLE;
    let xs = Vector6::from_column_slice(&run.x_meas[k * 6..(k + 1) * 6]);
    let x = xs.as_slice().to_vec();
    let n = 10;
    let w = run.reference[(k + 1) * 3..(k + 1 + n) * 3].to_vec();
    let (ad, bd) = robot.discretize(&xs, TS).unwrap();
    let a = Mat::from_fn(6, 6, |i, j| ad[(i, j)]);
    let b = Mat::from_fn(6, 4, |i, j| bd[(i, j)]);
    let cm = Model::c(&robot);
    let tun = tuning(run);
    // Tuning state of the run: C̃ after step k−1 and the prediction error of step k.
    let cov_prev = Mat::from_fn(3, 3, |i, j| run.covariance[(k - 1) * 9 + i * 3 + j]);
    let e = run.prediction_error[k * 3..(k + 1) * 3].to_vec();
    let mut cov = Mat::zeros(3, 3);
    let mut qy = Mat::zeros(3, 3);
    let mut sy = Mat::zeros(3, 3);
    let mut pen = Penalisation::new(3);
    tun.filter(cov_prev.as_ref(), &e, cov.as_mut()).unwrap();
    pen.apply(&tun, cov.as_ref(), qy.as_mut(), sy.as_mut())
        .unwrap();
    let su = diag(4, paper::QU.sqrt());
    let qu = diag(4, paper::QU);
    let mut pred = Prediction::new(6, 4, 3, n, false);
    let mut f = vec![0.0; n * 3];
    pred.build(a.as_ref(), b.as_ref(), cm.as_ref());
    pred.free_response(&x, &mut f);
    let mut qr = QrWorkspace::new(6, 4, 3, n, false, false);
    let mut ric = RiccatiWorkspace::new(6, 4, 3, n, false);
    let mut u = vec![0.0; n * 4];

    let mut g = c.benchmark_group("stage");
    g.bench_function("discretize", |bch| {
        bch.iter(|| robot.discretize(black_box(&xs), black_box(TS)).unwrap())
    });
    // The two parts of `discretize`: the continuous model, and its ZOH (the expm).
    let (ac, bc) = robot.continuous(&xs).unwrap();
    g.bench_function("continuous", |bch| {
        bch.iter(|| robot.continuous(black_box(&xs)).unwrap())
    });
    g.bench_function("zoh", |bch| {
        bch.iter(|| zoh(black_box(&ac), black_box(&bc), black_box(TS)))
    });
    g.bench_function("prediction", |bch| {
        bch.iter(|| {
            pred.build(black_box(a.as_ref()), b.as_ref(), cm.as_ref());
            pred.free_response(black_box(&x), &mut f);
            f[0]
        })
    });
    // `build` once more so that the QR bench sees the prediction of the sample.
    pred.build(a.as_ref(), b.as_ref(), cm.as_ref());
    pred.free_response(&x, &mut f);
    g.bench_function("qr_solve", |bch| {
        bch.iter(|| {
            qr.solve(
                &pred,
                black_box(&f),
                black_box(&w),
                sy.as_ref(),
                su.as_ref(),
                None,
                None,
                &mut u,
            )
            .unwrap();
            u[0]
        })
    });
    g.bench_function("riccati_solve", |bch| {
        bch.iter(|| {
            ric.solve(
                black_box(a.as_ref()),
                b.as_ref(),
                cm.as_ref(),
                qy.as_ref(),
                qu.as_ref(),
                None,
                None,
                black_box(&w),
                black_box(&x),
                &mut u,
            )
            .unwrap();
            u[0]
        })
    });
    let uk = Vector4::from_column_slice(&run.u[k * 4..(k + 1) * 4]);
    g.bench_function("plant_step", |bch| {
        bch.iter(|| {
            robot
                .simulate_step(black_box(&xs), black_box(&uk), TS, paper::SUBSTEPS)
                .unwrap()
        })
    });
    g.bench_function("tuning_update", |bch| {
        bch.iter(|| {
            tun.filter(black_box(cov_prev.as_ref()), black_box(&e), cov.as_mut())
                .unwrap();
            pen.apply(&tun, cov.as_ref(), qy.as_mut(), sy.as_mut())
                .unwrap();
            qy[(0, 0)]
        })
    });
    g.finish();
}

fn full_step(c: &mut Criterion, run: &Run) {
    let mut g = c.benchmark_group("step");
    for solver in [Solver::Qr, Solver::Riccati] {
        // Warmed inside the closure: criterion only calls it when the id passes the filter.
        g.bench_function(solver.name(), |bch| {
            let (mut ctrl, mut rp) = warm(run, 10, solver);
            bch.iter(|| rp.step(&mut ctrl))
        });
    }
    g.finish();
}

/// The 20 s paper run (1000 steps) in Rust, as compare.py times `mpctune.closed_loop`.
fn closed_loops(c: &mut Criterion, run: &Run) {
    let mut g = c.benchmark_group("loop");
    g.sampling_mode(SamplingMode::Flat);
    g.sample_size(10);
    let plant = robot();
    let rows = paper::steps() + paper::HORIZON + 1;
    let noise = measurement_noise(&paper::noise_std(true), 0).unwrap();
    let spec = LoopSpec {
        plant: &plant,
        reference: &run.reference[..rows * 3],
        steps: paper::steps(),
        x0: &[0.0; 6],
        substeps: paper::SUBSTEPS,
    };
    for solver in [Solver::Qr, Solver::Riccati] {
        g.bench_function(solver.name(), |bch| {
            let mut ctrl = controller(run, paper::HORIZON, solver);
            bch.iter(|| closed_loop(&spec, &mut ctrl, black_box(&noise)).unwrap().u[0])
        });
    }
    g.finish();
}

fn scaling(c: &mut Criterion, run: &Run) {
    let mut g = c.benchmark_group("scaling");
    g.sampling_mode(SamplingMode::Flat);
    for solver in [Solver::Qr, Solver::Riccati] {
        for n in HORIZONS {
            // Long QR steps (N = 200 takes milliseconds) get fewer samples, not more time.
            g.sample_size(if solver == Solver::Qr && n >= 100 {
                10
            } else {
                30
            });
            g.bench_with_input(BenchmarkId::new(solver.name(), n), &n, |bch, _| {
                let (mut ctrl, mut rp) = warm(run, n, solver);
                bch.iter(|| rp.step(&mut ctrl))
            });
        }
    }
    g.finish();

    let mut g = c.benchmark_group("riccati_solve");
    g.sampling_mode(SamplingMode::Flat);
    g.sample_size(30);
    let k = SAMPLE;
    let robot = robot();
    let xs = Vector6::from_column_slice(&run.x_meas[k * 6..(k + 1) * 6]);
    let (ad, bd) = robot.discretize(&xs, TS).unwrap();
    let a = Mat::from_fn(6, 6, |i, j| ad[(i, j)]);
    let b = Mat::from_fn(6, 4, |i, j| bd[(i, j)]);
    let cm = Model::c(&robot);
    let qy = diag(3, paper::QY);
    let qu = diag(4, paper::QU);
    for n in HORIZONS {
        let mut ric = RiccatiWorkspace::new(6, 4, 3, n, false);
        let w = run.reference[(k + 1) * 3..(k + 1 + n) * 3].to_vec();
        let mut u = vec![0.0; n * 4];
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |bch, _| {
            bch.iter(|| {
                ric.solve(
                    black_box(a.as_ref()),
                    b.as_ref(),
                    cm.as_ref(),
                    qy.as_ref(),
                    qu.as_ref(),
                    None,
                    None,
                    black_box(&w),
                    xs.as_slice(),
                    &mut u,
                )
                .unwrap();
                u[0]
            })
        });
    }
    g.finish();
}

/// Horizons of the solver comparison.
const SOLVE_HORIZONS: [usize; 4] = [10, 50, 100, 200];

fn solvers(c: &mut Criterion, run: &Run) {
    let mut g = c.benchmark_group("solve");
    g.sampling_mode(SamplingMode::Flat);
    let k = SAMPLE;
    let robot = robot();
    let xs = Vector6::from_column_slice(&run.x_meas[k * 6..(k + 1) * 6]);
    let x = xs.as_slice();
    let (ad, bd) = robot.discretize(&xs, TS).unwrap();
    let a = Mat::from_fn(6, 6, |i, j| ad[(i, j)]);
    let b = Mat::from_fn(6, 4, |i, j| bd[(i, j)]);
    let cm = Model::c(&robot);
    let (qy, qu) = (diag(3, paper::QY), diag(4, paper::QU));
    let (sy, su) = (diag(3, paper::QY.sqrt()), diag(4, paper::QU.sqrt()));
    let sdu = diag(4, 1e-3);
    for n in SOLVE_HORIZONS {
        g.sample_size(if n >= 100 { 10 } else { 30 });
        let w = run.reference[(k + 1) * 3..(k + 1 + n) * 3].to_vec();
        let mut u = vec![0.0; n * 4];
        let mut pred = Prediction::new(6, 4, 3, n, false);
        let mut f = vec![0.0; n * 3];
        let mut qr = QrWorkspace::new(6, 4, 3, n, false, false);
        g.bench_with_input(BenchmarkId::new("qr", n), &n, |bch, _| {
            bch.iter(|| {
                pred.build(black_box(a.as_ref()), b.as_ref(), cm.as_ref());
                pred.free_response(black_box(x), &mut f);
                qr.solve(
                    &pred,
                    &f,
                    black_box(&w),
                    sy.as_ref(),
                    su.as_ref(),
                    None,
                    None,
                    &mut u,
                )
                .unwrap();
                u[0]
            })
        });
        let mut ric = RiccatiWorkspace::new(6, 4, 3, n, false);
        g.bench_with_input(BenchmarkId::new("riccati", n), &n, |bch, _| {
            bch.iter(|| {
                ric.solve(
                    black_box(a.as_ref()),
                    b.as_ref(),
                    cm.as_ref(),
                    qy.as_ref(),
                    qu.as_ref(),
                    None,
                    None,
                    black_box(&w),
                    black_box(x),
                    &mut u,
                )
                .unwrap();
                u[0]
            })
        });
        for rate in [false, true] {
            let mut sq = SqrtWorkspace::new(6, 4, 3, n, false, rate);
            let id = if rate { "sqrt_rate" } else { "sqrt" };
            let sdu = rate.then(|| sdu.as_ref());
            g.bench_with_input(BenchmarkId::new(id, n), &n, |bch, _| {
                bch.iter(|| {
                    sq.factor(
                        black_box(a.as_ref()),
                        b.as_ref(),
                        cm.as_ref(),
                        sy.as_ref(),
                        su.as_ref(),
                        None,
                        sdu,
                    )
                    .unwrap();
                    sq.solve(black_box(x), black_box(&w), &[0.0; 4], &mut u)
                        .unwrap();
                    u[0]
                })
            });
        }
    }
    g.finish();
}

/// Iterations of the peak kernels: each does `acc ← acc·a + b` on every lane of every register.
const REPS: usize = 1000;

/// Portable baseline (x86-64 = SSE2, what a wheel built without `target-cpu` may use): 12
/// independent `mulpd` + `addpd` chains of 2 lanes, 2·2·12 FLOP per iteration.
#[cfg(target_arch = "x86_64")]
fn peak_sse2(a: f64, b: f64) -> f64 {
    use std::arch::x86_64::*;
    // SAFETY: SSE2 is part of the x86-64 baseline, so these intrinsics are always available.
    unsafe {
        let (va, vb) = (_mm_set1_pd(a), _mm_set1_pd(b));
        let mut acc = [_mm_set1_pd(1.0); 12];
        for _ in 0..REPS {
            for v in acc.iter_mut() {
                *v = _mm_add_pd(_mm_mul_pd(*v, va), vb);
            }
        }
        let mut s = _mm_setzero_pd();
        for v in acc {
            s = _mm_add_pd(s, v);
        }
        _mm_cvtsd_f64(_mm_add_pd(s, _mm_unpackhi_pd(s, s)))
    }
}

/// AVX2 + FMA: 12 independent `vfmadd` chains of 4 lanes, 2·4·12 FLOP per iteration.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn peak_avx2(a: f64, b: f64) -> f64 {
    use std::arch::x86_64::*;
    let (va, vb) = (_mm256_set1_pd(a), _mm256_set1_pd(b));
    let mut acc = [_mm256_set1_pd(1.0); 12];
    for _ in 0..REPS {
        for v in acc.iter_mut() {
            *v = _mm256_fmadd_pd(*v, va, vb);
        }
    }
    let mut s = _mm256_setzero_pd();
    for v in acc {
        s = _mm256_add_pd(s, v);
    }
    let mut out = [0.0; 4];
    // SAFETY: `out` holds 4 f64.
    unsafe { _mm256_storeu_pd(out.as_mut_ptr(), s) };
    out.iter().sum()
}

/// Scalar fallback on other architectures: 16 independent chains.
#[cfg(not(target_arch = "x86_64"))]
fn peak_scalar(a: f64, b: f64) -> f64 {
    let mut acc = [1.0f64; 16];
    for _ in 0..REPS {
        for v in acc.iter_mut() {
            *v = *v * a + b;
        }
    }
    acc.iter().sum()
}

fn peak(c: &mut Criterion) {
    let mut g = c.benchmark_group("peak");
    let (a, b) = (0.999_999_9, 1e-7);
    #[cfg(target_arch = "x86_64")]
    {
        g.throughput(Throughput::Elements((2 * 2 * 12 * REPS) as u64));
        g.bench_function("sse2_mul_add", |bch| {
            bch.iter(|| peak_sse2(black_box(a), black_box(b)))
        });
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            g.throughput(Throughput::Elements((2 * 4 * 12 * REPS) as u64));
            // SAFETY: AVX2 and FMA were detected at run time.
            g.bench_function("avx2_fma", |bch| {
                bch.iter(|| unsafe { peak_avx2(black_box(a), black_box(b)) })
            });
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        g.throughput(Throughput::Elements((2 * 16 * REPS) as u64));
        g.bench_function("scalar_mul_add", |bch| {
            bch.iter(|| peak_scalar(black_box(a), black_box(b)))
        });
    }
    g.finish();
}

/// Median, 99.9th percentile and maximum of per-step times [µs].
fn step_stats(ns: &mut [u32]) -> (f64, f64, f64) {
    ns.sort_unstable();
    let at = |q: f64| ns[((ns.len() - 1) as f64 * q) as usize] as f64 / 1e3;
    (at(0.5), at(0.999), at(1.0))
}

fn soak(c: &mut Criterion) {
    use soak_cases::{Errors, Plant, Soak};
    let wanted = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .all(|f| f.contains("soak"));
    if !wanted {
        return;
    }
    let mut g = c.benchmark_group("soak");
    for solver in [Solver::Qr, Solver::Riccati] {
        for (name, errors) in [("zero", Errors::Zero), ("alternating", Errors::Alternating)] {
            let mut s = Soak::new(Plant::Robot, solver, errors, 16);
            let mut ns = Vec::with_capacity(1_000_000);
            let mut advance = |s: &mut Soak, to: usize| {
                while s.ctrl.steps() < to as u64 {
                    let t = std::time::Instant::now();
                    s.step().unwrap();
                    ns.push(t.elapsed().as_nanos().min(u32::MAX as u128) as u32);
                }
            };
            for (label, to) in [("1e3", 1_000), ("1e6", 1_000_000)] {
                advance(&mut s, to);
                let id = format!("{}/{name}/{label}", solver.name());
                g.bench_function(id, |bch| {
                    bch.iter_batched(
                        || s.clone(),
                        |mut s| {
                            s.step().unwrap();
                            s
                        },
                        criterion::BatchSize::SmallInput,
                    )
                });
            }
            let (early, _, _) = step_stats(&mut ns[..2_000].to_vec());
            let (late, _, _) = step_stats(&mut ns[ns.len() - 2_000..].to_vec());
            let (med, p999, max) = step_stats(&mut ns);
            println!(
                "soak/{}/{name}: 10^6 steps one by one: median {med:.2} µs, p99.9 {p999:.2} µs, \
                 max {max:.1} µs; median of the first / last 2000 steps {early:.2} / {late:.2} µs",
                solver.name()
            );
        }
    }
    g.finish();
}

fn benches(c: &mut Criterion) {
    let run = paper::run(N_MAX);
    stages(c, &run);
    full_step(c, &run);
    closed_loops(c, &run);
    scaling(c, &run);
    solvers(c, &run);
    soak(c);
    peak(c);
}

criterion_group! {
    name = step;
    config = Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_millis(1500))
        .sample_size(50);
    targets = benches
}
criterion_main!(step);
