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
use mpctune::{
    AnyModel, Disturbance, KalmanConfig, KalmanFilter, LinearModel, MovingSlide, MovingSlideParams,
};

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
    let cfg = KalmanConfig::new(
        0.02,
        diag(6, &[1e-10, 1e-10, 1e-10, 1e-6, 1e-6, 1e-6]),
        diag(3, &[4e-8; 3]),
    );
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
            steady,
            ..KalmanConfig::new(0.05, diag(2, &[1e-4, 1e-3]), diag(1, &[1e-2]))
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
    // A disturbance model: an input load on the servo (Bd = B re-read, with and without a
    // caller's (A, B), time-varying and steady) and a constant force model on the robot.
    let m = servo();
    let (a, b) = (m.a().to_owned(), m.b().to_owned());
    for steady in [false, true] {
        let mut kf = KalmanFilter::new(AnyModel::Linear(m.clone()), input_cfg(steady)).unwrap();
        kf.update(&[0.0], &[0.0], None).unwrap();
        let allocs = count(|| {
            for k in 0..1000 {
                let y = [(k as f64 * 0.1).sin()];
                let ab = (k % 2 == 0).then(|| (a.as_ref(), b.as_ref()));
                let x = kf.update(black_box(&y), &[0.1], ab).unwrap();
                black_box(x[0]);
            }
        });
        assert_eq!(
            allocs, 0,
            "1000 disturbance updates (steady: {steady}) allocated"
        );
        assert_eq!(kf.d().len(), 1);
    }
    let robot = MovingSlide::new(MovingSlideParams::default()).unwrap();
    let bd = Mat::from_fn(6, 3, |i, j| if i == j + 3 { 1.0 } else { 0.0 });
    let cfg = KalmanConfig {
        disturbance: Some(Disturbance::Matrices {
            bd,
            cd: Mat::zeros(3, 3),
        }),
        qd: Some(diag(3, &[1e-6; 3])),
        ..KalmanConfig::new(
            0.02,
            diag(6, &[1e-10, 1e-10, 1e-10, 1e-6, 1e-6, 1e-6]),
            diag(3, &[4e-8; 3]),
        )
    };
    let mut kf = KalmanFilter::new(AnyModel::MovingSlide(robot), cfg).unwrap();
    for k in 0..20 {
        kf.update(&y(k), &[1.0, -1.0, 0.5, -0.5], None).unwrap();
    }
    let allocs = count(|| {
        for k in 20..520 {
            let x = kf
                .update(black_box(&y(k)), black_box(&[1.0, -1.0, 0.5, -0.5]), None)
                .unwrap();
            black_box(x[0]);
        }
    });
    assert_eq!(
        allocs, 0,
        "500 robot updates with a disturbance model allocated"
    );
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
            p0,
            steady,
            ..KalmanConfig::new(0.05, diag(2, &[1e-8, 1e-6]), diag(1, &[1e-10]))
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

/// A DC servo (ts = 0.01) measured by its angle: `θ⁺ = θ + 0.0095 ω + 0.00048 u`,
/// `ω⁺ = 0.905 ω + 0.095 u` (an integrator, as the real one).
fn servo() -> LinearModel {
    let a = Mat::from_fn(2, 2, |i, j| [[1.0, 0.0095], [0.0, 0.905]][i][j]);
    let b = Mat::from_fn(2, 1, |i, _| [0.00048, 0.095][i]);
    let c = Mat::from_fn(1, 2, |_, j| [1.0, 0.0][j]);
    LinearModel::new(a, b, c).unwrap()
}

/// The servo's filter with an input disturbance (`Bd = B`), `d0 = 0.1`, a full `P₀`.
fn input_cfg(steady: bool) -> KalmanConfig {
    KalmanConfig {
        steady,
        disturbance: Some(Disturbance::Input),
        qd: Some(diag(1, &[1e-3])),
        d0: Some(vec![0.1]),
        x0: Some(vec![0.05, -0.2]),
        p0: (!steady).then(|| {
            Mat::from_fn(3, 3, |i, j| {
                [[2.0, 0.3, 0.1], [0.3, 1.0, -0.2], [0.1, -0.2, 0.5]][i][j]
            })
        }),
        ..KalmanConfig::new(0.01, diag(2, &[1e-6, 1e-5]), diag(1, &[1e-4]))
    }
}

/// `[A B; 0 I]`, `[B; 0]`, `[C 0]`: the servo with its input disturbance as a state.
fn augmented_servo(a: &Mat<f64>, b: &Mat<f64>) -> (Mat<f64>, Mat<f64>) {
    let aa = Mat::from_fn(3, 3, |i, j| match (i < 2, j < 2) {
        (true, true) => a[(i, j)],
        (true, false) => b[(i, 0)],
        (false, true) => 0.0,
        (false, false) => 1.0,
    });
    let ba = Mat::from_fn(3, 1, |i, _| if i < 2 { b[(i, 0)] } else { 0.0 });
    (aa, ba)
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-12 * b.abs().max(1e-12),
        "{what}: {a:e} vs {b:e}"
    );
}

#[test]
fn the_augmented_filter_is_a_plain_filter_on_the_augmented_model() {
    let m = servo();
    let (a, b) = (m.a().to_owned(), m.b().to_owned());
    let (aa, ba) = augmented_servo(&a, &b);
    let ca = Mat::from_fn(1, 3, |_, j| [1.0, 0.0, 0.0][j]);
    let plain_model = LinearModel::new(aa.clone(), ba.clone(), ca).unwrap();
    // A caller's (A, B) for some updates: B doubled, so Bd = B follows it.
    let b2 = Mat::from_fn(2, 1, |i, _| 2.0 * b[(i, 0)]);
    let (aa2, ba2) = augmented_servo(&a, &b2);
    for steady in [false, true] {
        let mut kf = KalmanFilter::new(m.clone(), input_cfg(steady)).unwrap();
        let cfg = input_cfg(steady);
        let plain_cfg = KalmanConfig {
            steady,
            x0: Some(vec![0.05, -0.2, 0.1]),
            p0: cfg.p0.clone(),
            ..KalmanConfig::new(0.01, diag(3, &[1e-6, 1e-5, 1e-3]), diag(1, &[1e-4]))
        };
        let mut plain = KalmanFilter::new(plain_model.clone(), plain_cfg).unwrap();
        assert_eq!((kf.nd(), kf.p().nrows(), kf.gain().nrows()), (1, 3, 3));
        for k in 0..300 {
            let t = k as f64 * 0.01;
            let (y, u) = (
                [0.4 * (1.3 * t).sin() + 0.01 * (17.0 * t).cos()],
                [(2.0 * t).cos()],
            );
            let given = k % 7 == 3;
            let ab = given.then(|| (a.as_ref(), b2.as_ref()));
            let ab_plain = given.then(|| (aa2.as_ref(), ba2.as_ref()));
            kf.update(&y, &u, ab).unwrap();
            plain.update(&y, &u, ab_plain).unwrap();
            let what = format!("steady {steady}, update {k}");
            for i in 0..2 {
                close(kf.x()[i], plain.x()[i], &format!("x[{i}], {what}"));
            }
            close(kf.d()[0], plain.x()[2], &format!("d, {what}"));
            close(
                kf.innovation()[0],
                plain.innovation()[0],
                &format!("e, {what}"),
            );
            for i in 0..3 {
                close(
                    kf.gain()[(i, 0)],
                    plain.gain()[(i, 0)],
                    &format!("K[{i}], {what}"),
                );
                for j in 0..3 {
                    close(
                        kf.p()[(i, j)],
                        plain.p()[(i, j)],
                        &format!("P[{i},{j}], {what}"),
                    );
                }
            }
        }
    }
    // A constant (Bd, Cd) on a two-output model likewise.
    let a = Mat::from_fn(2, 2, |i, j| [[0.99, 0.05], [-0.4, 0.98]][i][j]);
    let b = Mat::from_fn(2, 1, |i, _| [0.001, 0.05][i]);
    let c = Mat::from_fn(2, 2, |i, j| [[1.0, 0.0], [0.3, 1.0]][i][j]);
    let bd = Mat::from_fn(2, 1, |i, _| [0.0, 0.2][i]);
    let cd = Mat::from_fn(2, 1, |i, _| [0.5, 0.0][i]);
    let m = LinearModel::new(a.clone(), b.clone(), c.clone()).unwrap();
    let aa = Mat::from_fn(3, 3, |i, j| match (i < 2, j < 2) {
        (true, true) => a[(i, j)],
        (true, false) => bd[(i, 0)],
        (false, true) => 0.0,
        (false, false) => 1.0,
    });
    let ba = Mat::from_fn(3, 1, |i, _| if i < 2 { b[(i, 0)] } else { 0.0 });
    let ca = Mat::from_fn(2, 3, |i, j| if j < 2 { c[(i, j)] } else { cd[(i, 0)] });
    let plain_model = LinearModel::new(aa, ba, ca).unwrap();
    for steady in [false, true] {
        let cfg = KalmanConfig {
            steady,
            disturbance: Some(Disturbance::Matrices {
                bd: bd.clone(),
                cd: cd.clone(),
            }),
            qd: Some(diag(1, &[1e-4])),
            ..KalmanConfig::new(0.05, diag(2, &[1e-4, 1e-3]), diag(2, &[1e-2, 2e-2]))
        };
        let mut kf = KalmanFilter::new(m.clone(), cfg).unwrap();
        let plain_cfg = KalmanConfig {
            steady,
            ..KalmanConfig::new(0.05, diag(3, &[1e-4, 1e-3, 1e-4]), diag(2, &[1e-2, 2e-2]))
        };
        let mut plain = KalmanFilter::new(plain_model.clone(), plain_cfg).unwrap();
        for k in 0..200 {
            let t = k as f64 * 0.05;
            let y = [t.sin(), 0.5 * (0.7 * t).cos()];
            kf.update(&y, &[0.3 * t.cos()], None).unwrap();
            plain.update(&y, &[0.3 * t.cos()], None).unwrap();
            let what = format!("constant, steady {steady}, update {k}");
            close(kf.d()[0], plain.x()[2], &what);
            for i in 0..2 {
                close(kf.x()[i], plain.x()[i], &what);
                close(kf.innovation()[i], plain.innovation()[i], &what);
            }
            for i in 0..3 {
                for j in 0..3 {
                    close(kf.p()[(i, j)], plain.p()[(i, j)], &what);
                }
            }
        }
    }
}

#[test]
fn an_input_load_step_is_estimated() {
    // Noise-free servo, a load of 0.3 on its input from step 100: d̂ → 0.3.
    let m = servo();
    let (a, b) = (m.a().to_owned(), m.b().to_owned());
    for steady in [false, true] {
        let mut kf = KalmanFilter::new(
            m.clone(),
            KalmanConfig {
                disturbance: Some(Disturbance::Input),
                qd: Some(diag(1, &[1e-3])),
                steady,
                ..KalmanConfig::new(0.01, diag(2, &[1e-6, 1e-5]), diag(1, &[1e-4]))
            },
        )
        .unwrap();
        let mut x = [0.0, 0.0];
        let mut u_prev = [0.0];
        for k in 0..3000 {
            let load = if k >= 100 { 0.3 } else { 0.0 };
            kf.update(&[x[0]], &u_prev, None).unwrap();
            if k >= 2000 {
                assert!(
                    (kf.d()[0] - load).abs() <= 1e-6,
                    "steady {steady}, step {k}: d̂ = {}",
                    kf.d()[0]
                );
                assert!((kf.x()[0] - x[0]).abs() <= 1e-6 && (kf.x()[1] - x[1]).abs() <= 1e-6);
            }
            let u = [0.5 * (k as f64 * 0.01).sin() - kf.x()[0]];
            let applied = u[0] + load;
            x = [
                a[(0, 0)] * x[0] + a[(0, 1)] * x[1] + b[(0, 0)] * applied,
                a[(1, 0)] * x[0] + a[(1, 1)] * x[1] + b[(1, 0)] * applied,
            ];
            u_prev = u;
        }
    }
}

#[test]
fn a_disturbance_the_outputs_cannot_see_is_refused() {
    let m = servo();
    let q = diag(2, &[1e-6, 1e-5]);
    let r = diag(1, &[1e-4]);
    let make = |disturbance: Option<Disturbance>, qd: Option<Mat<f64>>| {
        KalmanFilter::new(
            m.clone(),
            KalmanConfig {
                disturbance,
                qd,
                ..KalmanConfig::new(0.01, q.clone(), r.clone())
            },
        )
        .map(|_| ())
        .unwrap_err()
        .to_string()
    };
    // An output step on an integrating plant: indistinguishable from an angle offset.
    let e = make(Some(Disturbance::Output), Some(diag(1, &[1e-3])));
    assert!(
        e.starts_with("disturbance: the disturbance is not observable: rank [A − I, Bd; C, Cd] = 2 < nx + nd = 3"),
        "{e}"
    );
    // Two disturbances, one output.
    let bd = Mat::from_fn(2, 2, |i, j| if i == j { 1.0 } else { 0.0 });
    let e = make(
        Some(Disturbance::Matrices {
            bd,
            cd: Mat::zeros(1, 2),
        }),
        Some(diag(2, &[1e-3, 1e-3])),
    );
    assert!(e.starts_with("disturbance: nd = 2 exceeds ny = 1"), "{e}");
    // nd = 0, shapes, qd and d0.
    let e = make(
        Some(Disturbance::Matrices {
            bd: Mat::zeros(2, 0),
            cd: Mat::zeros(1, 0),
        }),
        None,
    );
    assert!(e.starts_with("disturbance: nd = 0"), "{e}");
    let e = make(
        Some(Disturbance::Matrices {
            bd: Mat::zeros(3, 1),
            cd: Mat::zeros(1, 1),
        }),
        None,
    );
    assert!(
        e.starts_with("disturbance: expected shape Bd (2, nd)"),
        "{e}"
    );
    let e = make(
        Some(Disturbance::Matrices {
            bd: Mat::zeros(2, 1),
            cd: Mat::zeros(2, 1),
        }),
        None,
    );
    assert!(
        e.starts_with("disturbance: expected shape Cd (1, 1)"),
        "{e}"
    );
    let e = make(Some(Disturbance::Input), None);
    assert!(
        e.starts_with("qd: required with a disturbance model"),
        "{e}"
    );
    let e = make(None, Some(diag(1, &[1e-3])));
    assert!(e.starts_with("qd: only with a disturbance model"), "{e}");
    let e = make(Some(Disturbance::Input), Some(diag(1, &[-1.0])));
    assert!(
        e.starts_with("qd: must be symmetric positive semi-definite"),
        "{e}"
    );
    let e = make(Some(Disturbance::Input), Some(diag(2, &[1.0, 1.0])));
    assert!(e.starts_with("qd: expected shape (1, 1)"), "{e}");
    let base = |d0: Option<Vec<f64>>, p0: Option<Mat<f64>>, dist: Option<Disturbance>| {
        KalmanFilter::new(
            m.clone(),
            KalmanConfig {
                disturbance: dist,
                qd: None,
                d0,
                p0,
                ..KalmanConfig::new(0.01, q.clone(), r.clone())
            },
        )
        .map(|_| ())
        .unwrap_err()
        .to_string()
    };
    let e = base(Some(vec![1.0]), None, None);
    assert!(e.starts_with("d0: only with a disturbance model"), "{e}");
    let good = |d0: Option<Vec<f64>>, p0: Option<Mat<f64>>| {
        KalmanFilter::new(
            m.clone(),
            KalmanConfig {
                disturbance: Some(Disturbance::Input),
                qd: Some(diag(1, &[1e-3])),
                d0,
                p0,
                ..KalmanConfig::new(0.01, q.clone(), r.clone())
            },
        )
        .map(|_| ())
        .map_err(|e| e.to_string())
    };
    let e = good(Some(vec![1.0, 2.0]), None).unwrap_err();
    assert!(e.starts_with("d0: expected shape (1,)"), "{e}");
    let e = good(Some(vec![f64::NAN]), None).unwrap_err();
    assert!(e.starts_with("d0: contains NaN"), "{e}");
    let e = good(None, Some(diag(2, &[1.0, 1.0]))).unwrap_err();
    assert!(e.starts_with("p0: expected shape (3, 3)"), "{e}");
    assert!(good(Some(vec![0.2]), Some(diag(3, &[1.0, 1.0, 4.0]))).is_ok());
}
