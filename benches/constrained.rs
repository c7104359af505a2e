//! Criterion benchmarks of the exactly constrained step (issue 13), release build, on the robot of
//! DESIGN §3 with the paper's weights (`Qy = I₃`, `Qu = 1e-8 I₄`, `Ts = 0.02 s`, untuned), at rest
//! in the centre pose with the reference `w = (0.05 m, 0.03 m, 0.1 rad)` held over the horizon.
//! The unconstrained first input there is about (175, 360, 136, −49) N.
//!
//! Groups, for N ∈ {10, 50, 100} and both solvers:
//! * `constrained/{solver}/N` — `reset()` then `step()`: a cold constrained solve (no warm
//!   start) with the box `|u| ≤ 100 N` on every stage (at N = 10, 8 of the 40 box bounds are
//!   active; the counts for every N are printed before the timings);
//! * `unconstrained/{solver}/N` — the same step without limits.
//!
//! `cargo bench --bench constrained`.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use faer::Mat;
use mpctune::mpc::controller::Limits;
use mpctune::{AnyModel, Controller, ControllerConfig, MovingSlide, MovingSlideParams, Solver};

/// The box of the constrained controllers [N].
const LIMIT: f64 = 100.0;
/// Horizons benchmarked.
const HORIZONS: [usize; 3] = [10, 50, 100];

fn diag(n: usize, v: f64) -> Mat<f64> {
    Mat::from_fn(n, n, |i, j| if i == j { v } else { 0.0 })
}

fn controller(solver: Solver, n: usize, limited: bool) -> Controller<AnyModel> {
    let lim = limited.then(|| vec![LIMIT; 4]);
    let cfg = ControllerConfig {
        solver,
        u_min: lim.as_ref().map(|v| v.iter().map(|x| -x).collect()),
        u_max: lim,
        limits: Limits::Exact,
        ..ControllerConfig::new(n, 0.02, diag(3, 1.0), diag(4, 1e-8))
    };
    let robot = MovingSlide::new(MovingSlideParams::default()).unwrap();
    Controller::new(AnyModel::MovingSlide(robot), cfg).unwrap()
}

fn bench(c: &mut Criterion) {
    let x = [0.0; 6];
    let w = [0.05, 0.03, 0.1];
    for solver in [Solver::Qr, Solver::Riccati] {
        for n in HORIZONS {
            let mut ctrl = controller(solver, n, true);
            ctrl.step(&x, &w, None, None).unwrap();
            println!(
                "{} N = {n}: {} of {} box bounds active, {} QP iterations, status {}",
                solver.name(),
                ctrl.active_constraints().count(),
                8 * n,
                ctrl.qp_iterations(),
                ctrl.status().name()
            );
        }
    }
    let mut g = c.benchmark_group("constrained");
    for solver in [Solver::Qr, Solver::Riccati] {
        for n in HORIZONS {
            let mut ctrl = controller(solver, n, true);
            g.bench_with_input(BenchmarkId::new(solver.name(), n), &n, |b, _| {
                b.iter(|| {
                    ctrl.reset();
                    ctrl.step(black_box(&x), black_box(&w), None, None).unwrap()[0]
                })
            });
        }
    }
    g.finish();
    let mut g = c.benchmark_group("unconstrained");
    for solver in [Solver::Qr, Solver::Riccati] {
        for n in HORIZONS {
            let mut ctrl = controller(solver, n, false);
            g.bench_with_input(BenchmarkId::new(solver.name(), n), &n, |b, _| {
                b.iter(|| {
                    ctrl.reset();
                    ctrl.step(black_box(&x), black_box(&w), None, None).unwrap()[0]
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
