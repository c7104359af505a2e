//! Zero allocations per control step (issue 5): a counting global allocator shows that 1000
//! steps of the tuned robot controller, after warm-up, allocate nothing — for both solvers,
//! with and without input limits and a reported `u_prev`, and with a caller-supplied model;
//! and the square-root solve (`SqrtWorkspace`: factor, solve, hessian_solve) on the run's models.
//!
//! Counting is per thread (a thread-local flag set only inside [`count`]), so the test harness
//! and other tests running in parallel are never counted; windows are serialised by a mutex
//! because the counters are global. Set `MPCTUNE_ALLOC_BACKTRACE=1` to print a backtrace of
//! every allocation made inside a counting window.
//!
//! `cargo test --release --test no_alloc`

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

use faer::Mat;
use mpctune::mpc::solve::sqrt::SqrtWorkspace;
use mpctune::{AnyModel, Controller, Model, Solver};

// ------------------------------------------------------------------ the counting allocator

/// Allocations (`alloc`, `alloc_zeroed`) counted inside windows.
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
/// Reallocations counted inside windows.
static REALLOCS: AtomicUsize = AtomicUsize::new(0);
/// Bytes requested by the counted calls.
static BYTES: AtomicUsize = AtomicUsize::new(0);
/// Print a backtrace for every counted call (from `MPCTUNE_ALLOC_BACKTRACE`, read outside).
static BACKTRACE: AtomicBool = AtomicBool::new(false);
/// One counting window at a time (the counters are global).
static WINDOW: Mutex<()> = Mutex::new(());

thread_local! {
    /// Whether this thread is inside a counting window. Const-initialised without destructor, so
    /// reading it never allocates and never fails.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

struct Counting;

impl Counting {
    fn note(&self, realloc: bool, size: usize) {
        if !COUNTING.try_with(|c| c.get()).unwrap_or(false) {
            return;
        }
        if realloc {
            REALLOCS.fetch_add(1, Ordering::SeqCst);
        } else {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        BYTES.fetch_add(size, Ordering::SeqCst);
        if BACKTRACE.load(Ordering::Relaxed) {
            // The report allocates: leave the window while writing it.
            COUNTING.with(|c| c.set(false));
            let kind = if realloc { "realloc" } else { "alloc" };
            let bt = std::backtrace::Backtrace::force_capture();
            eprintln!("counted {kind} of {size} bytes at:\n{bt}");
            COUNTING.with(|c| c.set(true));
        }
    }
}

// SAFETY: every call is forwarded unchanged to `System`; the bookkeeping does not allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        self.note(false, layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        self.note(false, layout.size());
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        self.note(true, new_size);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// What a counting window saw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Counts {
    allocs: usize,
    reallocs: usize,
    bytes: usize,
}

impl Counts {
    /// Nothing allocated.
    const NONE: Counts = Counts {
        allocs: 0,
        reallocs: 0,
        bytes: 0,
    };
}

/// Leaves the window even if the body panics.
struct Open;
impl Drop for Open {
    fn drop(&mut self) {
        COUNTING.with(|c| c.set(false));
    }
}

/// Runs `body` with counting switched on for this thread and returns its result and the counts.
fn count<R>(body: impl FnOnce() -> R) -> (R, Counts) {
    let _lock = WINDOW.lock().unwrap_or_else(|e| e.into_inner());
    let trace = std::env::var_os("MPCTUNE_ALLOC_BACKTRACE").is_some_and(|v| v != "0");
    BACKTRACE.store(trace, Ordering::SeqCst);
    ALLOCS.store(0, Ordering::SeqCst);
    REALLOCS.store(0, Ordering::SeqCst);
    BYTES.store(0, Ordering::SeqCst);
    let r = {
        let _open = Open;
        COUNTING.with(|c| c.set(true));
        body()
    };
    let counts = Counts {
        allocs: ALLOCS.load(Ordering::SeqCst),
        reallocs: REALLOCS.load(Ordering::SeqCst),
        bytes: BYTES.load(Ordering::SeqCst),
    };
    (r, counts)
}

// ------------------------------------------------------------------ the paper run

#[path = "paper/mod.rs"]
mod paper;
use paper::{Run, HORIZON, TS};

const WARM_UP: usize = 50;

fn steps() -> usize {
    paper::steps()
}

/// The tuned controller of the paper (DESIGN §4), optionally with the ±300 N drive limits.
fn controller(run: &Run, solver: Solver, limits: bool) -> Controller<AnyModel> {
    paper::controller(HORIZON, solver, Some(run.phi), limits)
}

/// Measured states, applied inputs and reference of a 20 s closed-loop run with the noise
/// bursts of DESIGN §4 (so the tuning really moves `Qy`); recorded once per test binary.
fn paper_run() -> &'static Run {
    static RUN: std::sync::OnceLock<Run> = std::sync::OnceLock::new();
    RUN.get_or_init(|| paper::run(HORIZON))
}

/// How a replayed step is called.
#[derive(Clone, Copy, Debug)]
struct Mode {
    /// Pass the run's applied `u_{k-1}` as `u_prev`.
    u_prev: bool,
    /// Pass `(A_k, B_k)` (computed before the window) instead of letting the model discretise.
    given_model: bool,
    /// The disturbance `d` passed every step (a controller with a disturbance model).
    d: Option<&'static [f64]>,
}

/// `(A_k, B_k)` of every step of the run, as faer matrices (allocated outside any window).
fn models(run: &Run) -> Vec<(Mat<f64>, Mat<f64>)> {
    let r = paper::robot();
    (0..steps())
        .map(|k| {
            let x = nalgebra::Vector6::from_column_slice(&run.x_meas[k * 6..(k + 1) * 6]);
            let (a, b) = r.discretize(&x, TS).unwrap();
            (
                Mat::from_fn(6, 6, |i, j| a[(i, j)]),
                Mat::from_fn(6, 4, |i, j| b[(i, j)]),
            )
        })
        .collect()
}

/// Steps `k = first..first+count` of the run (index taken modulo the run length).
fn replay(
    ctrl: &mut Controller<AnyModel>,
    run: &Run,
    ab: &[(Mat<f64>, Mat<f64>)],
    mode: Mode,
    first: usize,
    count: usize,
) -> f64 {
    let mut sum = 0.0;
    for i in first..first + count {
        let k = i % steps();
        let x = &run.x_meas[k * 6..(k + 1) * 6];
        let w = &run.reference[(k + 1) * 3..(k + 1 + HORIZON) * 3];
        let up = (mode.u_prev && k > 0).then(|| &run.u[(k - 1) * 4..k * 4]);
        let model = mode
            .given_model
            .then(|| (ab[k].0.as_ref(), ab[k].1.as_ref()));
        match ctrl.step_with_error(black_box(x), black_box(w), model, up, None, mode.d) {
            Ok(u) => sum += u.iter().sum::<f64>(),
            // The test only needs to know the step failed; formatting the error would allocate.
            Err(_) => return f64::NAN,
        }
    }
    sum
}

fn assert_steps_allocate_nothing(solver: Solver, limits: bool, mode: Mode) {
    let run = paper_run();
    let ab = if mode.given_model {
        models(run)
    } else {
        Vec::new()
    };
    let mut ctrl = controller(run, solver, limits);
    let warm = replay(&mut ctrl, run, &ab, mode, 0, WARM_UP);
    assert!(warm.is_finite(), "warm-up step failed");
    // From step WARM_UP on, wrapping around the end of the run (the path starts and ends at rest
    // at the centre, so the wrap is an ordinary step).
    let (sum, counts) = count(|| replay(&mut ctrl, run, &ab, mode, WARM_UP, steps()));
    assert!(
        sum.is_finite(),
        "a counted step failed ({solver:?}, {mode:?})"
    );
    assert_eq!(ctrl.steps(), (WARM_UP + steps()) as u64);
    assert_eq!(
        counts,
        Counts::NONE,
        "{} steps of the tuned {} controller (limits: {limits}, {mode:?}) allocated; \
         rerun with MPCTUNE_ALLOC_BACKTRACE=1 to see where",
        steps(),
        solver.name()
    );
    // The tuning was active: Qy is not the untuned identity.
    assert!(ctrl.covariance().is_some());
    assert!((ctrl.qy()[(0, 0)] - 1.0).abs() > 1e-6, "Qy did not move");
}

const PLAIN: Mode = Mode {
    u_prev: false,
    given_model: false,
    d: None,
};
const WITH_U_PREV: Mode = Mode {
    u_prev: true,
    given_model: false,
    d: None,
};
const GIVEN_MODEL: Mode = Mode {
    u_prev: true,
    given_model: true,
    d: None,
};

// ------------------------------------------------------------------ the tests

#[test]
fn counter_sees_allocations_and_reallocations() {
    let ((), counts) = count(|| {
        let mut v: Vec<u64> = Vec::with_capacity(black_box(4));
        for i in 0..black_box(64) {
            v.push(i);
        }
        black_box(&v);
        let b = Box::new(black_box(7u32));
        black_box(&b);
    });
    assert!(counts.allocs >= 2, "{counts:?}");
    assert!(counts.reallocs >= 1, "{counts:?}");
    assert!(counts.bytes >= 64 * 8, "{counts:?}");
}

#[test]
fn counter_is_zero_for_an_allocation_free_body() {
    let (s, counts) = count(|| (0..black_box(1000u64)).map(|i| i * i).sum::<u64>());
    black_box(s);
    assert_eq!(counts, Counts::NONE);
}

#[test]
fn counter_ignores_other_threads() {
    let ((), counts) = count(|| {
        std::thread::scope(|s| {
            // Spawning allocates on this thread; what the child allocates is not counted.
            let h = s.spawn(|| {
                let v = vec![0u8; black_box(1 << 20)];
                black_box(v.len())
            });
            black_box(h.join().unwrap());
        });
    });
    assert!(counts.bytes < 1 << 20, "{counts:?}");
}

#[test]
fn qr_tuned_steps_allocate_nothing() {
    assert_steps_allocate_nothing(Solver::Qr, false, PLAIN);
}

#[test]
fn riccati_tuned_steps_allocate_nothing() {
    assert_steps_allocate_nothing(Solver::Riccati, false, PLAIN);
}

#[test]
fn qr_tuned_steps_with_limits_and_u_prev_allocate_nothing() {
    assert_steps_allocate_nothing(Solver::Qr, true, WITH_U_PREV);
}

#[test]
fn riccati_tuned_steps_with_limits_and_u_prev_allocate_nothing() {
    assert_steps_allocate_nothing(Solver::Riccati, true, WITH_U_PREV);
}

#[test]
fn steps_with_a_given_model_allocate_nothing() {
    for solver in [Solver::Qr, Solver::Riccati] {
        assert_steps_allocate_nothing(solver, true, GIVEN_MODEL);
    }
}

#[test]
fn square_root_factor_solve_and_hessian_solve_allocate_nothing() {
    let run = paper_run();
    let ab = models(run);
    let c = Model::c(&paper::robot());
    let sy = paper::diag(3, 1.0);
    let su = paper::diag(4, paper::QU.sqrt());
    let sf = paper::diag(6, 10.0);
    let sdu = paper::diag(4, 1e-3);
    for (terminal, rate) in [(false, false), (true, true)] {
        let mut ws = SqrtWorkspace::new(6, 4, 3, HORIZON, terminal, rate);
        let mut u = vec![0.0; HORIZON * 4];
        let mut v = vec![0.0; HORIZON * 4];
        let u_prev = [0.0; 4];
        let (sum, counts) = count(|| {
            let mut sum = 0.0;
            for k in 0..steps() {
                let x = &run.x_meas[k * 6..(k + 1) * 6];
                let w = &run.reference[(k + 1) * 3..(k + 1 + HORIZON) * 3];
                let (a, b) = (ab[k].0.as_ref(), ab[k].1.as_ref());
                let sf = terminal.then(|| sf.as_ref());
                let sdu = rate.then(|| sdu.as_ref());
                if ws
                    .factor(a, b, c.as_ref(), sy.as_ref(), su.as_ref(), sf, sdu)
                    .is_err()
                    || ws
                        .solve(black_box(x), black_box(w), &u_prev, &mut u)
                        .is_err()
                {
                    return f64::NAN;
                }
                v.copy_from_slice(&u);
                ws.hessian_solve(&mut v);
                sum += u[0] + v[0];
            }
            sum
        });
        assert!(
            sum.is_finite(),
            "a square-root solve failed (terminal {terminal}, rate {rate})"
        );
        assert_eq!(
            counts,
            Counts::NONE,
            "the square-root solve allocated (terminal {terminal}, rate {rate})"
        );
    }
}

/// The tuned controller with exact limits that bind on the paper run: a box at half the largest
/// force the unconstrained run asks for, a rate limit at half its largest step, a rate weight.
fn exact_controller(solver: Solver, run: &Run) -> Controller<AnyModel> {
    let mut ctrl = controller(run, solver, false);
    let peak = run.u.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let step = (4..run.u.len()).fold(0.0f64, |m, i| m.max((run.u[i] - run.u[i - 4]).abs()));
    let mut cfg = ctrl.config().clone();
    cfg.u_min = Some(vec![-0.5 * peak; 4]);
    cfg.u_max = Some(vec![0.5 * peak; 4]);
    cfg.du_max = Some(vec![0.5 * step; 4]);
    cfg.limits = mpctune::mpc::controller::Limits::Exact;
    cfg.qdu = Some(paper::diag(4, 1e-7));
    ctrl = Controller::new(ctrl.model().clone(), cfg).unwrap();
    ctrl
}

fn assert_exact_steps_allocate_nothing(solver: Solver) {
    let run = paper_run();
    let mut ctrl = exact_controller(solver, run);
    let warm = replay(&mut ctrl, run, &[], WITH_U_PREV, 0, WARM_UP);
    assert!(warm.is_finite(), "warm-up step failed");
    let (sum, counts) = count(|| replay(&mut ctrl, run, &[], WITH_U_PREV, WARM_UP, steps()));
    assert!(sum.is_finite(), "a counted step failed ({solver:?})");
    assert_eq!(
        counts,
        Counts::NONE,
        "{} exactly constrained steps ({solver:?}) allocated; rerun with \
         MPCTUNE_ALLOC_BACKTRACE=1 to see where",
        steps()
    );
    // The limits did bind: some of the steps ran the QP.
    let mut active = 0;
    for i in 0..steps() {
        replay(&mut ctrl, run, &[], WITH_U_PREV, i, 1);
        active = active.max(ctrl.active_constraints().count());
    }
    assert!(active > 0, "the limits never bound");
}

#[test]
fn qr_exactly_constrained_steps_allocate_nothing() {
    assert_exact_steps_allocate_nothing(Solver::Qr);
}

#[test]
fn riccati_exactly_constrained_steps_allocate_nothing() {
    assert_exact_steps_allocate_nothing(Solver::Riccati);
}

/// The exact controller of [`exact_controller`] with an input disturbance model (targets on),
/// the rest of its configuration changed by `edit`.
fn disturbed_controller(
    solver: Solver,
    edit: impl FnOnce(&mut mpctune::mpc::controller::ControllerConfig),
) -> Controller<AnyModel> {
    let exact = exact_controller(solver, paper_run());
    let mut cfg = exact.config().clone();
    cfg.disturbance = Some(mpctune::mpc::targets::Disturbance::Input);
    edit(&mut cfg);
    Controller::new(exact.model().clone(), cfg).unwrap()
}

/// Steps with `d` given every step.
const WITH_D: Mode = Mode {
    u_prev: true,
    given_model: false,
    d: Some(&[2.0, -1.0, 0.5, 1.5]),
};

/// Warm-up, then `steps()` counted steps of `ctrl` in `mode`: none allocates (`what` names them).
fn assert_counted_steps_allocate_nothing(ctrl: &mut Controller<AnyModel>, mode: Mode, what: &str) {
    let run = paper_run();
    let warm = replay(ctrl, run, &[], mode, 0, WARM_UP);
    assert!(warm.is_finite(), "warm-up step failed ({what})");
    let (sum, counts) = count(|| replay(ctrl, run, &[], mode, WARM_UP, steps()));
    assert!(sum.is_finite(), "a counted step failed ({what})");
    assert_eq!(
        counts,
        Counts::NONE,
        "{} {what} steps allocated; rerun with MPCTUNE_ALLOC_BACKTRACE=1",
        steps()
    );
}

/// Offset-free steps (§2.11): the robot with an input disturbance model, targets, exact limits
/// and a rate weight, `d` given every step: the target solve (two Jacobi SVDs) and the deviation
/// variables allocate nothing either, on both solvers.
fn assert_offset_free_steps_allocate_nothing(solver: Solver) {
    let mut ctrl = disturbed_controller(solver, |_| {});
    assert_counted_steps_allocate_nothing(&mut ctrl, WITH_D, &format!("offset-free {solver:?}"));
    assert!(ctrl.targets() && ctrl.u_target().iter().any(|v| *v != 0.0));
}

#[test]
fn qr_offset_free_steps_allocate_nothing() {
    assert_offset_free_steps_allocate_nothing(Solver::Qr);
}

#[test]
fn riccati_offset_free_steps_allocate_nothing() {
    assert_offset_free_steps_allocate_nothing(Solver::Riccati);
}

/// Bounded steps (§2.12): the exact controller with the input disturbance model, tight bounds on
/// the robot's velocities (states 3..6), output bounds and a control horizon of 4: the bound rows,
/// the hold rows and the soft phase allocate nothing, on both solvers; some steps do bind.
fn assert_bounded_steps_allocate_nothing(solver: Solver) {
    let inf = f64::INFINITY;
    let mut ctrl = disturbed_controller(solver, |cfg| {
        cfg.x_min = Some(vec![-inf, -inf, -inf, -0.02, -0.02, -0.05]);
        cfg.x_max = Some(vec![inf, inf, inf, 0.02, 0.02, 0.05]);
        cfg.y_min = Some(vec![-10.0; 3]);
        cfg.y_max = Some(vec![10.0; 3]);
        cfg.control_horizon = Some(4);
    });
    assert_counted_steps_allocate_nothing(&mut ctrl, WITH_D, &format!("bounded {solver:?}"));
    // The state bounds did bind on some step (a bound row active, or the soft phase).
    let run = paper_run();
    let mut bound = false;
    for i in 0..steps() {
        replay(&mut ctrl, run, &[], WITH_D, i, 1);
        bound |= ctrl.status() == mpctune::mpc::controller::Status::Soft
            || ctrl
                .active_constraints()
                .any(|(_, _, k)| k.starts_with("x_"));
    }
    assert!(bound, "the state bounds never bound");
}

#[test]
fn qr_bounded_steps_allocate_nothing() {
    assert_bounded_steps_allocate_nothing(Solver::Qr);
}

#[test]
fn riccati_bounded_steps_allocate_nothing() {
    assert_bounded_steps_allocate_nothing(Solver::Riccati);
}

/// A soft phase with more active rows than inputs (a double integrator far beyond its state
/// bounds: 25 rows against N·nu = 10), after a first step inside the bounds: the working set
/// and its export into the state allocate nothing.
#[test]
fn a_large_soft_working_set_allocates_nothing() {
    use mpctune::mpc::controller::{ControllerConfig, Status};
    use mpctune::mpc::model::LinearModel;
    let a = Mat::from_fn(2, 2, |i, j| [[1.0, 0.1], [0.0, 1.0]][i][j]);
    let b = Mat::from_fn(2, 1, |i, _| [0.005, 0.1][i]);
    let c = Mat::from_fn(1, 2, |_, j| [1.0, 0.0][j]);
    let model = LinearModel::new(a, b, c).unwrap();
    let cfg = ControllerConfig {
        u_min: Some(vec![-0.5]),
        u_max: Some(vec![0.5]),
        x_min: Some(vec![-0.1, -0.3]),
        x_max: Some(vec![0.1, 0.3]),
        ..ControllerConfig::new(
            10,
            0.1,
            Mat::<f64>::identity(1, 1),
            Mat::from_fn(1, 1, |_, _| 1e-4),
        )
    };
    let mut ctrl = Controller::new(model, cfg).unwrap();
    let (x, w) = ([0.5, 0.6], [1.0]);
    // Warm up at rest, inside the bounds (a small working set): the soft steps come counted.
    ctrl.step(&[0.0, 0.0], &w, None, None).unwrap();
    assert_eq!(ctrl.status(), Status::Ok);
    let (_, counts) = count(|| {
        for _ in 0..20 {
            ctrl.step(&x, &w, None, None).unwrap();
        }
    });
    assert_eq!(ctrl.status(), Status::Soft);
    assert!(ctrl.active_constraints().count() > 10);
    assert_eq!(counts, Counts::NONE);
}
