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
//! A second table separates the code's own step-to-step variation from the machine's
//! interruptions (on a shared VM every row gains tens of µs at p99.9 whatever its work). For
//! every step `k` of the run (the 1000 states the `step/*` rows cycle through) it keeps the
//! *minimum* of R timings of that same step, so that an interruption must hit all R to show;
//! the distribution of these per-`k` minima over `k` is the code's own latency on the run
//! (each `k` weighs the same in the cycled 10⁵ steps, so p99.9 of 1000 minima is the run's
//! second-slowest step). A live controller is advanced untimed through one cycle (as the
//! `step/*` rows), then through a second one recording before every `k` its `state()`, a full
//! clone, and the input it returns; then four kinds of pass over `k = 0..T`, alternated R
//! times in one run so that they share the machine's phases, each after one untimed warm-up
//! step (the previous pass left its controller cold in the caches):
//! * `loop min/*` — the live controller steps on through the run: plain loop steps, no restore
//!   (the states of step `k` in different cycles agree to rounding, not bit for bit: printed
//!   below the table as the relative difference of `C̃` after one and two cycles);
//! * `replay set_state/*` — a scratch controller restored before every step with
//!   `set_state(state_k)` (untimed; it keeps the scratch's workspace memory);
//! * `replay clone/*` — a scratch controller restored by `clone_from` of the snapshot (untimed;
//!   fresh heap copies of every buffer, no controller code run before the step);
//! * `replay evicted/*` — as `set_state`, then 4 MiB written (untimed) before the step, so that
//!   its data come from L3 instead of L1/L2: not a filter but a bound on what other work
//!   between two steps of a real loop costs, which the hot loops above never see.
//!
//! The replays are checked to return the recorded input bit for bit. `raw/*` repeats the
//! `step/*` row (all 10⁵ samples) for reading side by side. The last column counts the `k` (or
//! samples) above 1.5 × p50; below the table, the medians of all timings and of the minima per
//! kind (whether a restore makes a step faster or slower than a loop step), the timings hit by
//! interruptions, and the worst `k` of the `set_state` replay with its R timings.
//!
//! `cargo bench --bench latency` (release `bench` profile). Environment: `MPCTUNE_LATENCY_STEPS`
//! (default 100000), `MPCTUNE_REPLAY_REPS` (R, default 7), `MPCTUNE_PIN_CPU` (CPU index,
//! default the last CPU the process may use; `none` to leave the thread unpinned),
//! `MPCTUNE_NO_SIMD=1` for the portable code paths.

use std::hint::black_box;
use std::time::Instant;

use faer::Mat;
use mpctune::mpc::solve::sqrt::SqrtWorkspace;
use mpctune::{AnyModel, Controller, ControllerState, Model, Solver};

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

/// The per-`k` minimum over the first `reps` cycles of per-step timings (`ns[r * T + k]`).
fn seq_min(ns: &[u32], cycle: usize, reps: usize) -> Vec<u32> {
    (0..cycle)
        .map(|k| (0..reps).map(|r| ns[r * cycle + k]).min().unwrap())
        .collect()
}

/// Pearson correlation of two series of timings.
fn correlation(a: &[u32], b: &[u32]) -> f64 {
    let mean = |v: &[u32]| v.iter().map(|&t| t as f64).sum::<f64>() / v.len() as f64;
    let (ma, mb) = (mean(a), mean(b));
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (dx, dy) = (x as f64 - ma, y as f64 - mb);
        ab += dx * dy;
        aa += dx * dx;
        bb += dy * dy;
    }
    ab / (aa * bb).sqrt()
}

/// How a pass of [`alternated`] puts its controller into the state before step `k`.
#[derive(Clone, Copy, PartialEq)]
enum Restore {
    /// Not at all: the live controller steps on through the run (a plain loop).
    Loop,
    /// `set_state` of the recorded `ControllerState` (the scratch keeps its workspaces).
    SetState,
    /// `clone_from` of a full snapshot of the live controller.
    Clone,
    /// `SetState`, then [`EVICT_BYTES`] written, so that the step starts with its data evicted
    /// from L1 and L2 (what other work between two steps of a real loop does).
    Evicted,
}

/// Bytes written between the restore and the step of a [`Restore::Evicted`] pass: twice the
/// per-core L2 of the machine of BENCHMARKS.md (2 MiB).
const EVICT_BYTES: usize = 4 << 20;

/// One kind of pass: `times[r * T + k]` [ns] of pass `r`, step `k`, and how many steps did not
/// return the recorded run's input bit for bit.
struct Passes {
    times: Vec<u32>,
    mismatches: usize,
}

impl Passes {
    /// Per-`k` minimum over the passes.
    fn min(&self, cycle: usize) -> Vec<u32> {
        seq_min(&self.times, cycle, self.times.len() / cycle)
    }
}

/// The passes of the module doc for `solver`, the kinds of [`Restore`] in turn,
/// `reps` times, each timing every step of the run once. Also returns the largest relative
/// difference of the filtered covariance `C̃` before `k = 0` after two cycles against one (how
/// far apart the states are that the cycles of a plain loop run).
fn alternated(run: &paper::Run, solver: Solver, reps: usize) -> ([Passes; 4], f64) {
    let (n, cycle) = (paper::HORIZON, paper::steps());
    let x = |k: usize| &run.x_meas[k * 6..(k + 1) * 6];
    let w = |k: usize| &run.reference[(k + 1) * 3..(k + 1 + n) * 3];
    let mut live = paper::controller(n, solver, Some(run.phi), false);
    // One untimed cycle, as `measure` does for the `step/*` rows; then one recorded.
    for k in 0..cycle {
        live.step(x(k), w(k), None, None).unwrap();
    }
    let mut states: Vec<ControllerState> = Vec::with_capacity(cycle);
    let mut snaps: Vec<Controller<AnyModel>> = Vec::with_capacity(cycle);
    let mut u_live = Vec::with_capacity(cycle * 4);
    for k in 0..cycle {
        states.push(live.state().clone());
        snaps.push(live.clone());
        u_live.extend_from_slice(live.step(x(k), w(k), None, None).unwrap());
    }
    let (c1, c2) = (&states[0].cov, &live.state().cov);
    let drift = (0..c1.ncols())
        .flat_map(|j| (0..c1.nrows()).map(move |i| (i, j)))
        .map(|(i, j)| (c2[(i, j)] - c1[(i, j)]).abs() / c1[(i, j)].abs())
        .fold(0.0, f64::max);
    let mut scratch = [live.clone(), live.clone(), live.clone()];
    let mut evict = vec![0u8; EVICT_BYTES];
    let kinds = [
        Restore::Loop,
        Restore::SetState,
        Restore::Clone,
        Restore::Evicted,
    ];
    let mut out = kinds.map(|_| Passes {
        times: Vec::with_capacity(reps * cycle),
        mismatches: 0,
    });
    for _ in 0..reps {
        for (how, pass) in kinds.into_iter().zip(&mut out) {
            // Untimed warm-up: the previous pass (the clone pass streams ≈ 50 MB of snapshots)
            // left this pass's controller cold in the caches, which no loop step sees. The
            // restoring kinds step from the state before the run's last step (as the loop came
            // from it); the loop's controller takes that step and gets its state back. The
            // first step's inputs are read too (cold after the evicted pass: ≈ 0.7 µs).
            let last = cycle - 1;
            black_box(x(0).iter().chain(w(0)).sum::<f64>());
            match how {
                Restore::Loop => {
                    let keep = live.state().clone();
                    drop(live.step(x(last), w(last), None, None));
                    live.set_state(keep).unwrap();
                }
                Restore::SetState => {
                    scratch[0].set_state(states[last].clone()).unwrap();
                    drop(scratch[0].step(x(last), w(last), None, None));
                }
                Restore::Clone => {
                    scratch[1].clone_from(&snaps[last]);
                    drop(scratch[1].step(x(last), w(last), None, None));
                }
                Restore::Evicted => {
                    scratch[2].set_state(states[last].clone()).unwrap();
                    drop(scratch[2].step(x(last), w(last), None, None));
                }
            }
            for k in 0..cycle {
                let ctrl = match how {
                    Restore::Loop => &mut live,
                    Restore::SetState => {
                        scratch[0].set_state(states[k].clone()).unwrap();
                        &mut scratch[0]
                    }
                    Restore::Clone => {
                        scratch[1].clone_from(&snaps[k]);
                        &mut scratch[1]
                    }
                    Restore::Evicted => {
                        scratch[2].set_state(states[k].clone()).unwrap();
                        for line in evict.chunks_mut(64) {
                            line[0] = line[0].wrapping_add(1);
                        }
                        black_box(&mut evict);
                        &mut scratch[2]
                    }
                };
                let t = Instant::now();
                let u = ctrl
                    .step(black_box(x(k)), black_box(w(k)), None, None)
                    .unwrap();
                let dt = t.elapsed();
                let same = u
                    .iter()
                    .zip(&u_live[k * 4..(k + 1) * 4])
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                pass.mismatches += usize::from(!same);
                pass.times.push(dt.as_nanos().min(u32::MAX as u128) as u32);
            }
        }
    }
    (out, drift)
}

fn main() {
    let steps = std::env::var("MPCTUNE_LATENCY_STEPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000usize);
    let reps = std::env::var("MPCTUNE_REPLAY_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&r: &usize| r >= 1)
        .unwrap_or(7);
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
    let mut raw = Vec::new();
    for solver in [Solver::Qr, Solver::Riccati] {
        let mut ctrl = paper::controller(n, solver, Some(run.phi), false);
        let ns = measure(steps, cycle, |k| {
            let x = &run.x_meas[k * 6..(k + 1) * 6];
            let w = &run.reference[(k + 1) * 3..(k + 1 + n) * 3];
            ctrl.step(black_box(x), black_box(w), None, None).unwrap()[0]
        });
        raw.push((solver, ns.clone()));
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

    // The code's own latency: per-`k` minima (module doc).
    if steps < cycle {
        println!();
        println!("(per-step minima need MPCTUNE_LATENCY_STEPS ≥ {cycle}: skipped)");
        return;
    }
    println!();
    println!(
        "Per-step minimum of R = {reps} timings of each of the run's {cycle} steps (loop, \
         set_state, clone, evicted passes alternated):"
    );
    println!();
    println!("| row | p50 µs | p99 µs | p99.9 µs | max µs | p99.9 / p50 | > 1.5 × p50 |");
    println!("|---|---|---|---|---|---|---|");
    let report_min = |name: &str, ns: &[u32]| {
        let mut sorted = ns.to_vec();
        let [p50, p99, p999, max] = percentiles(&mut sorted);
        let above = ns.iter().filter(|&&t| t as f64 / 1e3 > 1.5 * p50).count();
        println!(
            "| {name} | {p50:.2} | {p99:.2} | {p999:.2} | {max:.1} | {:.2} | {above} of {} |",
            p999 / p50,
            ns.len()
        );
        p50
    };
    let median = |ns: &[u32]| {
        let mut v = ns.to_vec();
        percentiles(&mut v)[0]
    };
    let us = |t: u32| t as f64 / 1e3;
    let mut notes = Vec::new();
    for (solver, ns) in &raw {
        let name = solver.name();
        let cycles = ns.len() / cycle;
        let row_min = seq_min(ns, cycle, cycles);
        let ([lp, set, cl, ev], drift) = alternated(&run, *solver, reps);
        let (lp_min, set_min, cl_min) = (lp.min(cycle), set.min(cycle), cl.min(cycle));
        report_min(&format!("raw/{name} (all samples)"), ns);
        report_min(&format!("loop min/{name}"), &lp_min);
        let p50 = report_min(&format!("replay set_state/{name}"), &set_min);
        report_min(&format!("replay clone/{name}"), &cl_min);
        report_min(&format!("replay evicted/{name}"), &ev.min(cycle));
        let mut worst: Vec<usize> = (0..cycle).collect();
        worst.sort_by_key(|&k| std::cmp::Reverse(set_min[k]));
        let interrupted = |p: &Passes| p.times.iter().filter(|&&t| us(t) > 1.5 * p50).count();
        let mut lines = vec![
            format!(
                "{name}: medians of all timings: step/{name} row {:.2} µs, loop passes {:.2}, \
                 set_state {:.2}, clone {:.2}, evicted {:.2}",
                median(ns),
                median(&lp.times),
                median(&set.times),
                median(&cl.times),
                median(&ev.times)
            ),
            format!(
                "{name}: medians of the per-k minima: loop {:.2} µs, set_state {p50:.2}, clone \
                 {:.2}; of the step/{name} row over all its {cycles} cycles {:.2}",
                median(&lp_min),
                median(&cl_min),
                median(&row_min)
            ),
            format!(
                "{name}: correlation over k of the per-k minima (1: the same data-dependent \
                 shape, 0: noise): set_state with loop {:.2}, with clone {:.2}; loop with the \
                 step/{name} row {:.2}",
                correlation(&set_min, &lp_min),
                correlation(&set_min, &cl_min),
                correlation(&lp_min, &row_min)
            ),
            format!(
                "{name}: timings above 1.5 × the set_state p50 (interrupted): loop {}, \
                 set_state {}, clone {} of {} each; replayed inputs not bit-identical to the \
                 recorded run: set_state {}, clone {}, evicted {} (loop {}); C̃ before k = 0 after two \
                 cycles against one: relative difference ≤ {drift:.0e}",
                interrupted(&lp),
                interrupted(&set),
                interrupted(&cl),
                set.times.len(),
                set.mismatches,
                cl.mismatches,
                ev.mismatches,
                lp.mismatches
            ),
            format!(
                "{name}: worst k of replay set_state (µs; burst = noise burst window; its R \
                 timings in pass order):"
            ),
        ];
        for &k in worst.iter().take(6) {
            let all: Vec<String> = (0..reps)
                .map(|r| format!("{:.1}", us(set.times[r * cycle + k])))
                .collect();
            lines.push(format!(
                "  k {k:4} (t {:5.2} s{}): set_state min {:.2} [{}] = {:.2} × p50; loop min \
                 {:.2}, clone min {:.2}, step/{name} row min {:.2}",
                k as f64 * paper::TS,
                if paper::in_burst(k) { ", burst" } else { "" },
                us(set_min[k]),
                all.join(" "),
                us(set_min[k]) / p50,
                us(lp_min[k]),
                us(cl_min[k]),
                us(row_min[k])
            ));
        }
        notes.push(lines);
    }
    for lines in notes {
        println!();
        for line in lines {
            println!("{line}");
        }
    }
}
