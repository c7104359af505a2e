//! The Kalman filter of `mpctune::mpc::estimate` (issue 15): zero allocations per update (a counting
//! global allocator, as in `no_alloc.rs`) and a soak of 10⁵ updates in which `P` stays
//! symmetric, finite and PSD and converges to the DARE's steady covariance.
//!
//! `cargo test --release --test kalman`

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::hint::black_box;
use std::sync::atomic::{AtomicUsize, Ordering};

use faer::Mat;
use mpctune::{AnyModel, KalmanConfig, KalmanFilter, LinearModel, MovingSlide, MovingSlideParams};

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

struct Counting;

// SAFETY: every call is forwarded unchanged to `System`; the bookkeeping does not allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.try_with(|c| c.get()).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::SeqCst);
        }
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

/// Allocations made by `body` on this thread (only this thread's are counted; one `#[test]`
/// uses the counter).
fn count(body: impl FnOnce()) -> usize {
    ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    body();
    COUNTING.with(|c| c.set(false));
    ALLOCS.load(Ordering::SeqCst)
}

fn diag(n: usize, v: &[f64]) -> Mat<f64> {
    Mat::from_fn(n, n, |i, j| if i == j { v[i] } else { 0.0 })
}

fn robot_filter() -> KalmanFilter<AnyModel> {
    let robot = MovingSlide::new(MovingSlideParams::default()).unwrap();
    let cfg = KalmanConfig {
        ts: 0.02,
        q: diag(6, &[1e-10, 1e-10, 1e-10, 1e-6, 1e-6, 1e-6]),
        r: diag(3, &[4e-8; 3]),
        x0: None,
        p0: None,
        steady: false,
    };
    KalmanFilter::new(AnyModel::MovingSlide(robot), cfg).unwrap()
}

/// Oscillator (ts = 0.05) measured by its position.
fn oscillator() -> LinearModel {
    let a = Mat::from_fn(2, 2, |i, j| [[0.99, 0.05], [-0.4, 0.98]][i][j]);
    let b = Mat::from_fn(2, 1, |i, _| [0.001, 0.05][i]);
    let c = Mat::from_fn(1, 2, |_, j| [1.0, 0.0][j]);
    LinearModel::new(a, b, c).unwrap()
}

#[test]
fn updates_allocate_nothing() {
    // The robot re-linearised at every estimate, the model discretised by the filter.
    let mut kf = robot_filter();
    let y = |k: usize| {
        let t = k as f64 * 0.02;
        [0.03 * t.sin(), 0.01 * (2.0 * t).sin(), 0.0]
    };
    for k in 0..20 {
        kf.update(&y(k), &[1.0, -1.0, 0.5, -0.5], None).unwrap();
    }
    let allocs = count(|| {
        for k in 20..1020 {
            let x = kf
                .update(black_box(&y(k)), black_box(&[1.0, -1.0, 0.5, -0.5]), None)
                .unwrap();
            black_box(x[0]);
        }
    });
    assert_eq!(allocs, 0, "1000 robot updates allocated");
    // A caller-supplied (A, B) and the steady filter.
    let m = oscillator();
    let (a, b) = (m.a().to_owned(), m.b().to_owned());
    for steady in [false, true] {
        let cfg = KalmanConfig {
            ts: 0.05,
            q: diag(2, &[1e-4, 1e-3]),
            r: diag(1, &[1e-2]),
            x0: None,
            p0: None,
            steady,
        };
        let mut kf = KalmanFilter::new(AnyModel::Linear(m.clone()), cfg).unwrap();
        kf.update(&[0.0], &[0.0], None).unwrap();
        let allocs = count(|| {
            for k in 0..1000 {
                let y = [(k as f64 * 0.1).sin()];
                let x = kf
                    .update(black_box(&y), &[0.1], Some((a.as_ref(), b.as_ref())))
                    .unwrap();
                black_box(x[0]);
            }
        });
        assert_eq!(allocs, 0, "1000 updates (steady: {steady}) allocated");
    }
    // The counter does see allocations.
    assert!(
        count(|| {
            black_box(vec![0u8; black_box(64)]);
        }) >= 1
    );
}

#[test]
fn soak_keeps_p_symmetric_psd_and_converges_to_the_dare() {
    // A badly scaled case: P₀ = 10⁶ I against R = 10⁻¹⁰, so the first gains are 1 − 10⁻¹⁶.
    let m = oscillator();
    let make = |steady: bool, p0: Option<Mat<f64>>| {
        let cfg = KalmanConfig {
            ts: 0.05,
            q: diag(2, &[1e-8, 1e-6]),
            r: diag(1, &[1e-10]),
            x0: None,
            p0,
            steady,
        };
        KalmanFilter::new(AnyModel::Linear(m.clone()), cfg).unwrap()
    };
    let mut kf = make(false, Some(diag(2, &[1e6, 1e6])));
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    for k in 0..100_000u32 {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let y = (k as f64 * 0.013).sin() + 1e-5 * ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5);
        kf.update(&[y], &[0.0], None).unwrap();
        if k % 1000 == 0 {
            let p = kf.p();
            assert!(p[(0, 0)].is_finite() && p[(1, 1)].is_finite() && p[(0, 1)].is_finite());
            assert_eq!(p[(0, 1)], p[(1, 0)], "P lost symmetry at update {k}");
            let det = p[(0, 0)] * p[(1, 1)] - p[(0, 1)] * p[(1, 0)];
            assert!(
                p[(0, 0)] >= 0.0 && p[(1, 1)] >= 0.0,
                "P lost PSD at update {k}"
            );
            assert!(
                det >= -1e-12 * p[(0, 0)] * p[(1, 1)],
                "P lost PSD at {k}: det {det:e}"
            );
        }
    }
    assert_eq!(kf.steps(), 100_000);
    let st = make(true, None);
    for i in 0..2 {
        for j in 0..2 {
            let (a, b) = (kf.p()[(i, j)], st.p()[(i, j)]);
            assert!(
                (a - b).abs() <= 1e-8 * b.abs().max(1e-30),
                "P[{i},{j}]: {a:e} vs {b:e}"
            );
        }
    }
}
