//! Tail latency of one control step (issue 14): 10⁵ steps of the paper run (DESIGN §4, the
//! scenario of `rust/tests/paper`), each timed on its own, on a thread pinned to one CPU when the
//! OS allows it. Prints p50 / p99 / p99.9 / max per solver and the ratio p99.9 / p50.
//!
//! Rows:
//! * `step/qr`, `step/riccati` — the full tuned `Controller::step` (N = 10), replaying the
//!   measured states and reference windows of the recorded 20 s run, cycled (1000 steps); `qr`
//!   is the square-root recursion (`SqrtWorkspace`);
//! * `solve/sqrt` — the model and solver part of a `qr` step without the controller: robot
//!   `discretize` at the replayed state + `SqrtWorkspace::factor` + `solve` (`Sy = I`, `Su` of
//!   the paper), so that the controller's own share of the tail can be told apart.
//!
//! `cargo bench --bench latency` (release `bench` profile). Environment: `MPCTUNE_LATENCY_STEPS`
//! (default 100000), `MPCTUNE_PIN_CPU` (CPU index, default the last CPU the process may use;
//! `none` to leave the thread unpinned), `MPCTUNE_NO_SIMD=1` for the portable code paths.

use std::hint::black_box;
use std::time::Instant;

use faer::Mat;
use mpctune::mpc::solve::sqrt::SqrtWorkspace;
use mpctune::{Model, Solver};

#[path = "../rust/tests/paper/mod.rs"]
mod paper;

/// Pins the calling thread to one CPU; returns the CPU or why not.
#[cfg(target_os = "linux")]
fn pin(cpu: Option<usize>) -> Result<usize, String> {
    // glibc's `sched_getaffinity` / `sched_setaffinity` (std links libc on Linux): a mask of
    // 1024 CPUs, as `cpu_set_t`.
    extern "C" {
        fn sched_getaffinity(pid: i32, size: usize, mask: *mut u64) -> i32;
        fn sched_setaffinity(pid: i32, size: usize, mask: *const u64) -> i32;
    }
    let mut mask = [0u64; 16];
    // SAFETY: `mask` is a writable buffer of the size passed.
    if unsafe { sched_getaffinity(0, std::mem::size_of_val(&mask), mask.as_mut_ptr()) } != 0 {
        return Err("sched_getaffinity failed".into());
    }
    let allowed: Vec<usize> = (0..1024)
        .filter(|&c| mask[c / 64] & (1 << (c % 64)) != 0)
        .collect();
    let cpu = match cpu {
        Some(c) if allowed.contains(&c) => c,
        Some(c) => return Err(format!("CPU {c} is not in the allowed set {allowed:?}")),
        None => *allowed.last().ok_or("no CPU allowed")?,
    };
    let mut one = [0u64; 16];
    one[cpu / 64] = 1 << (cpu % 64);
    // SAFETY: `one` is a readable buffer of the size passed.
    if unsafe { sched_setaffinity(0, std::mem::size_of_val(&one), one.as_ptr()) } != 0 {
        return Err(format!("sched_setaffinity({cpu}) failed"));
    }
    Ok(cpu)
}

#[cfg(not(target_os = "linux"))]
fn pin(_cpu: Option<usize>) -> Result<usize, String> {
    Err("pinning is implemented for Linux only".into())
}

/// p50, p99, p99.9 and max [µs] of per-step times in ns (sorted in place).
fn percentiles(ns: &mut [u32]) -> [f64; 4] {
    ns.sort_unstable();
    let at = |q: f64| ns[((ns.len() - 1) as f64 * q).round() as usize] as f64 / 1e3;
    [at(0.5), at(0.99), at(0.999), at(1.0)]
}

/// Runs `steps` timed calls of `f(k)` (k cycling over the run) after one untimed cycle.
fn measure(steps: usize, cycle: usize, mut f: impl FnMut(usize) -> f64) -> Vec<u32> {
    let mut sink = 0.0;
    for k in 0..cycle {
        sink += f(k);
    }
    let mut ns = Vec::with_capacity(steps);
    for i in 0..steps {
        let t = Instant::now();
        sink += f(i % cycle);
        ns.push(t.elapsed().as_nanos().min(u32::MAX as u128) as u32);
    }
    black_box(sink);
    ns
}

fn main() {
    let steps = std::env::var("MPCTUNE_LATENCY_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000usize);
    let pin_arg = std::env::var("MPCTUNE_PIN_CPU").ok();
    let pinned = match pin_arg.as_deref() {
        Some("none") => Err("not requested (MPCTUNE_PIN_CPU=none)".to_string()),
        Some(v) => v
            .parse()
            .map_err(|_| format!("MPCTUNE_PIN_CPU={v} is not a CPU index"))
            .and_then(|c| pin(Some(c))),
        None => pin(None),
    };
    let run = paper::run(paper::HORIZON);
    let (n, cycle) = (paper::HORIZON, paper::steps());
    let simd = mpctune::linalg::kernels::simd::enabled();
    match &pinned {
        Ok(cpu) => println!("thread pinned to CPU {cpu}; {steps} timed steps per row; SIMD {simd}"),
        Err(why) => println!("thread NOT pinned ({why}); {steps} timed steps per row; SIMD {simd}"),
    }
    // The timer's own cost, to read the figures against.
    let mut timer = measure(steps, cycle, |_| 0.0);
    let [t50, _, t999, _] = percentiles(&mut timer);
    println!("Instant::now() pair alone: p50 {t50:.3} µs, p99.9 {t999:.3} µs");
    println!();
    println!("| row | p50 µs | p99 µs | p99.9 µs | max µs | p99.9 / p50 |");
    println!("|---|---|---|---|---|---|");
    let report = |name: &str, mut ns: Vec<u32>| {
        let [p50, p99, p999, max] = percentiles(&mut ns);
        println!(
            "| {name} | {p50:.2} | {p99:.2} | {p999:.2} | {max:.1} | {:.2} |",
            p999 / p50
        );
    };
    for solver in [Solver::Qr, Solver::Riccati] {
        let mut ctrl = paper::controller(n, solver, Some(run.phi), false);
        let ns = measure(steps, cycle, |k| {
            let x = &run.x_meas[k * 6..(k + 1) * 6];
            let w = &run.reference[(k + 1) * 3..(k + 1 + n) * 3];
            ctrl.step(black_box(x), black_box(w), None, None).unwrap()[0]
        });
        report(&format!("step/{}", solver.name()), ns);
    }
    let robot = paper::robot();
    let c = Model::c(&robot);
    let sy = paper::diag(3, paper::QY.sqrt());
    let su = paper::diag(4, paper::QU.sqrt());
    let (mut a, mut b) = (Mat::zeros(6, 6), Mat::zeros(6, 4));
    let mut ws = SqrtWorkspace::new(6, 4, 3, n, false, false);
    let mut u = vec![0.0; n * 4];
    let ns = measure(steps, cycle, |k| {
        let x = &run.x_meas[k * 6..(k + 1) * 6];
        let w = &run.reference[(k + 1) * 3..(k + 1 + n) * 3];
        Model::discretize(&robot, black_box(x), paper::TS, a.as_mut(), b.as_mut()).unwrap();
        ws.factor(
            a.as_ref(),
            b.as_ref(),
            c.as_ref(),
            sy.as_ref(),
            su.as_ref(),
            None,
            None,
        )
        .unwrap();
        ws.solve(x, black_box(w), &[], &mut u).unwrap();
        u[0]
    });
    report("solve/sqrt (discretize + factor + solve)", ns);
}
