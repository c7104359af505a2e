//! Robustness of the Rust core under hostile input (issue 6), beyond `core_properties.rs`
//! (which covers random `LinearModel` controllers): the Moving-Slide robot — parameters,
//! kinematics, dynamics, discretisation, plant and the robot controller —, the closed loop of
//! `simulate.rs`, and the tuning module. Every call returns `Ok` with finite output or `Err`,
//! never panics; a rejected robot step leaves the controller bit-identical; closed-loop runs
//! are bit-reproducible whatever the thread count.
//!
//! `cargo test --release --test robustness`

use faer::Mat;
use mpctune::mpc::tuning::{forgetting_from_half_time, initial_covariance, Penalisation};
use mpctune::robot::expm::{expm, zoh};
use mpctune::sim::{closed_loop, closed_loop_many, measurement_noise, Log, LoopSpec};
use mpctune::*;
use nalgebra::{Matrix6, SMatrix, Vector3, Vector4, Vector6};
use proptest::prelude::*;

mod common;
use common::snapshot;

// ------------------------------------------------------------------ strategies and helpers

/// Mostly ordinary numbers, sometimes extreme, subnormal or non-finite.
fn wild() -> impl Strategy<Value = f64> {
    prop_oneof![
        12 => -1.0..1.0f64,
        1 => Just(0.0),
        1 => Just(-0.0),
        1 => Just(1e300),
        1 => Just(-1e300),
        1 => Just(1e-300),
        1 => Just(1e160),
        1 => Just(1e-160),
        1 => Just(f64::MAX),
        1 => Just(f64::MIN),
        1 => Just(f64::MIN_POSITIVE / 4.0),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
    ]
}

/// A finite number, often of extreme magnitude.
fn finite_wild() -> impl Strategy<Value = f64> {
    wild().prop_filter("finite", |v| v.is_finite())
}

/// `value · scale` with the scale of the robot's quantities.
fn scaled(scale: f64) -> impl Strategy<Value = f64> {
    prop_oneof![8 => (-1.0..1.0f64).prop_map(move |v| v * scale), 1 => wild()]
}

fn robot() -> MovingSlide {
    MovingSlide::new(MovingSlideParams::default()).unwrap()
}

/// A pose in or near the workspace, sometimes hostile.
fn pose() -> impl Strategy<Value = Vector3<f64>> {
    (scaled(0.3), scaled(0.25), scaled(0.4)).prop_map(|(x, y, p)| Vector3::new(x, y, p))
}

/// A velocity, sometimes hostile.
fn velocity() -> impl Strategy<Value = Vector3<f64>> {
    (scaled(2.0), scaled(2.0), scaled(5.0)).prop_map(|(a, b, c)| Vector3::new(a, b, c))
}

fn state() -> impl Strategy<Value = Vector6<f64>> {
    (pose(), velocity()).prop_map(|(p, v)| Vector6::new(p[0], p[1], p[2], v[0], v[1], v[2]))
}

fn force() -> impl Strategy<Value = Vector4<f64>> {
    (scaled(300.0), scaled(300.0), scaled(300.0), scaled(300.0))
        .prop_map(|(a, b, c, d)| Vector4::new(a, b, c, d))
}

fn sample_time() -> impl Strategy<Value = f64> {
    prop_oneof![8 => 1e-4..0.1f64, 1 => wild(), 1 => Just(1e3), 1 => Just(1e-300)]
}

fn finite<'a>(it: impl IntoIterator<Item = &'a f64>) -> bool {
    it.into_iter().all(|v| v.is_finite())
}

fn mat_finite(m: faer::MatRef<'_, f64>) -> bool {
    (0..m.ncols()).all(|j| (0..m.nrows()).all(|i| m[(i, j)].is_finite()))
}

fn eye(n: usize, s: f64) -> Mat<f64> {
    Mat::from_fn(n, n, |i, j| if i == j { s } else { 0.0 })
}

fn robot_config(
    n: usize,
    tuning: Option<CovarianceTuning>,
    solver: Solver,
    on_invalid: OnInvalid,
    limit: Option<f64>,
) -> ControllerConfig {
    ControllerConfig {
        tuning,
        solver,
        u_min: limit.map(|l| vec![-l; 4]),
        u_max: limit.map(|l| vec![l; 4]),
        limits: mpctune::mpc::controller::Limits::Clip,
        on_invalid,
        ..ControllerConfig::new(n, 0.02, eye(3, 1.0), eye(4, 1e-8))
    }
}

fn paper_tuning() -> CovarianceTuning {
    CovarianceTuning::new(0.93, 2e5, 100.0, Law::Precision, 1e-9).unwrap()
}

/// Everything a controller reports is finite.
fn controller_finite<M: Model>(ctrl: &Controller<M>) -> bool {
    mat_finite(ctrl.qy())
        && ctrl.covariance().is_none_or(mat_finite)
        && finite(ctrl.prediction())
        && finite(ctrl.prediction_error())
        && finite(ctrl.last_input())
}

fn log_finite(log: &Log) -> bool {
    finite(&log.t)
        && finite(&log.x)
        && finite(&log.x_meas)
        && finite(&log.w)
        && finite(&log.u)
        && finite(&log.qy)
        && finite(&log.covariance)
        && finite(&log.prediction_error)
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn log_bits(log: &Log) -> Vec<Vec<u64>> {
    vec![
        bits(&log.t),
        bits(&log.x),
        bits(&log.x_meas),
        bits(&log.w),
        bits(&log.u),
        bits(&log.qy),
        bits(&log.covariance),
        bits(&log.prediction_error),
    ]
}

// ------------------------------------------------------------------ robot

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, failure_persistence: None, ..common::proptest_config() })]

    /// Any parameters: a valid robot, or an error; a valid robot works at its centre.
    #[test]
    fn robot_parameters_never_panic(
        rail_y in scaled(1.0),
        link in scaled(1.2),
        masses in (scaled(10.0), scaled(0.1), scaled(3.0)),
        friction in scaled(50.0),
        limit in scaled(500.0),
        joints in prop::collection::vec(scaled(0.3), 8),
    ) {
        let p = MovingSlideParams {
            rail_y,
            joints: [
                [joints[0], joints[1]],
                [joints[2], joints[3]],
                [joints[4], joints[5]],
                [joints[6], joints[7]],
            ],
            link_length: link,
            platform_mass: masses.0,
            platform_inertia: masses.1,
            slider_mass: masses.2,
            slider_friction: friction,
            force_limit: limit,
        };
        let Ok(r) = MovingSlide::new(p) else { return Ok(()) };
        prop_assert!(p.validate().is_ok());
        // Validated parameters: the whole workspace is reachable, so the centre is.
        let centre = Vector3::zeros();
        let s = r.inverse_kinematics(&centre);
        prop_assert!(s.is_ok(), "centre unreachable for validated {p:?}: {s:?}");
        prop_assert!(finite(s.unwrap().iter()));
        if let Ok((a, b)) = r.discretize(&Vector6::zeros(), 0.02) {
            prop_assert!(finite(a.iter()) && finite(b.iter()));
        }
        if let Ok(x) = r.simulate_step(&Vector6::zeros(), &Vector4::repeat(1.0), 0.02, 4) {
            prop_assert!(finite(x.iter()));
        }
    }

    /// Kinematics and dynamics at any pose, velocity and force: finite or `Err`.
    #[test]
    fn robot_methods_never_panic(
        p in pose(), v in velocity(), u in force(), ts in sample_time(), sub in 1..12usize,
    ) {
        let r = robot();
        let x = Vector6::new(p[0], p[1], p[2], v[0], v[1], v[2]);
        if let Ok(s) = r.inverse_kinematics(&p) { prop_assert!(finite(s.iter()), "ik {s}"); }
        if let Ok(j) = r.jacobian(&p) { prop_assert!(finite(j.iter()), "jacobian {j}"); }
        if let Ok(m) = r.mass_matrix(&p) { prop_assert!(finite(m.iter()), "mass {m}"); }
        if let Ok(g) = r.input_gain(&p) { prop_assert!(finite(g.iter()), "gain {g}"); }
        if let Ok(a) = r.acceleration(&x, &u) { prop_assert!(finite(a.iter()), "acc {a}"); }
        if let Ok(d) = r.drift(&x) { prop_assert!(finite(d.iter()), "drift {d}"); }
        if let Ok((a, b)) = r.continuous(&x) {
            prop_assert!(finite(a.iter()) && finite(b.iter()), "continuous");
        }
        if let Ok((a, b)) = r.discretize(&x, ts) {
            prop_assert!(finite(a.iter()) && finite(b.iter()), "discretize");
        }
        if let Ok(next) = r.simulate_step(&x, &u, ts, sub) {
            prop_assert!(finite(next.iter()), "simulate_step {next}");
        }
    }

    /// `J̇` at any pose along any velocity: finite or `Err`.
    #[test]
    fn jacobian_dot_is_finite_or_err(p in pose(), v in velocity()) {
        if let Ok(j) = robot().jacobian_dot(&p, &v) {
            prop_assert!(finite(j.iter()), "jacobian_dot at {p:?} along {v:?}: {j:?}");
        }
    }

    /// Inside the workspace everything is defined: no `Err`, and the exact ZOH of a state
    /// at rest maps the pose to itself (A_k [y; 0] = [y; 0]).
    #[test]
    fn robot_is_total_inside_the_workspace(
        p in (-0.2..0.2f64, -0.15..0.15f64, -0.17..0.17f64),
        v in (-0.5..0.5f64, -0.5..0.5f64, -1.0..1.0f64),
        u in (-300.0..300.0f64, -300.0..300.0f64, -300.0..300.0f64, -300.0..300.0f64),
    ) {
        let r = robot();
        let pose = Vector3::new(p.0, p.1, p.2);
        let x = Vector6::new(p.0, p.1, p.2, v.0, v.1, v.2);
        let u = Vector4::new(u.0, u.1, u.2, u.3);
        prop_assert!(r.inverse_kinematics(&pose).is_ok());
        prop_assert!(r.acceleration(&x, &u).is_ok());
        let (a, _) = r.discretize(&x, 0.02).unwrap();
        let rest = Vector6::new(p.0, p.1, p.2, 0.0, 0.0, 0.0);
        prop_assert!((a * rest - rest).amax() < 1e-12);
        let next = r.simulate_step(&x, &u, 0.02, 10).unwrap();
        prop_assert!(finite(next.iter()));
    }

    /// The matrix exponential and the ZOH never panic; a finite small argument gives a finite
    /// result, and `e^0 = I`.
    #[test]
    fn expm_and_zoh_never_panic(
        a in prop::collection::vec(wild(), 36),
        b in prop::collection::vec(wild(), 24),
        ts in sample_time(),
    ) {
        let am = Matrix6::from_column_slice(&a);
        let bm = SMatrix::<f64, 6, 4>::from_column_slice(&b);
        let _ = expm(&am);
        let _ = zoh(&am, &bm, ts.abs().max(1e-12));
        let small = am.map(|v| if v.is_finite() { v.clamp(-1.0, 1.0) / 6.0 } else { 0.0 });
        prop_assert!(finite(expm(&small).iter()));
        prop_assert_eq!(expm(&Matrix6::zeros()), Matrix6::identity());
    }
}

#[test]
fn jacobian_dot_at_the_largest_velocity_is_finite_or_err() {
    let r = robot();
    if let Ok(j) = r.jacobian_dot(&Vector3::zeros(), &Vector3::new(0.0, f64::MAX, 0.0)) {
        assert!(finite(j.iter()), "jacobian_dot returned {j}");
    }
}

// ------------------------------------------------------------------ the robot controller

#[derive(Debug, Clone)]
struct RobotStep {
    x: Vector6<f64>,
    w: Vec<f64>,
    u_prev: Option<Vec<f64>>,
    ab: bool,
}

fn robot_step(n: usize) -> impl Strategy<Value = RobotStep> {
    (
        state(),
        prop_oneof![
            prop::collection::vec(scaled(0.2), 3),
            prop::collection::vec(scaled(0.2), 3 * n)
        ],
        prop::option::of(prop::collection::vec(scaled(300.0), 4)),
        prop::bool::weighted(0.2),
    )
        .prop_map(|(x, w, u_prev, ab)| RobotStep { x, w, u_prev, ab })
}

fn robot_case() -> impl Strategy<Value = (usize, u8, Vec<RobotStep>)> {
    (1..=12usize, any::<u8>()).prop_flat_map(|(n, flags)| {
        (
            Just(n),
            Just(flags),
            prop::collection::vec(robot_step(n), 1..6),
        )
    })
}

fn solver_of(flags: u8) -> Solver {
    if flags & 1 == 0 {
        Solver::Qr
    } else {
        Solver::Riccati
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..common::proptest_config() })]

    /// The robot controller under hostile measurements, references, u_prev and caller models:
    /// an accepted step reports finite numbers within the limits, a rejected one changes nothing.
    #[test]
    fn robot_controller_never_panics(case in robot_case()) {
        let (n, flags, steps) = case;
        let tuning = (flags & 2 != 0).then(paper_tuning);
        let on_invalid = if flags & 4 != 0 { OnInvalid::Hold } else { OnInvalid::Raise };
        let limit = (flags & 8 != 0).then_some(300.0);
        let mut ctrl = Controller::new(robot(), robot_config(n, tuning, solver_of(flags), on_invalid, limit)).unwrap();
        let r = robot();
        for (k, s) in steps.iter().enumerate() {
            let ab = if s.ab {
                r.discretize(&Vector6::new(0.01, 0.0, 0.0, 0.0, 0.0, 0.0), 0.02).ok().map(|(a, b)| {
                    (Mat::from_fn(6, 6, |i, j| a[(i, j)]), Mat::from_fn(6, 4, |i, j| b[(i, j)]))
                })
            } else {
                None
            };
            let before = snapshot(&ctrl);
            let res = ctrl
                .step(
                    s.x.as_slice(),
                    &s.w,
                    ab.as_ref().map(|(a, b)| (a.as_ref(), b.as_ref())),
                    s.u_prev.as_deref(),
                )
                .map(|u| u.to_vec());
            match res {
                Ok(u) => {
                    prop_assert!(finite(&u), "step {k}: u = {u:?}");
                    prop_assert!(controller_finite(&ctrl), "step {k}: non-finite state");
                    if let Some(l) = limit {
                        prop_assert!(u.iter().all(|v| v.abs() <= l), "step {k}: {u:?}");
                    }
                }
                Err(_) => prop_assert_eq!(&before, &snapshot(&ctrl), "rejected step {} changed state", k),
            }
        }
    }

    /// A rejected robot step (any kind) leaves the state bit-identical: the next valid steps
    /// equal those of a clone that never saw it.
    #[test]
    fn rejected_robot_step_leaves_state_identical(
        kind in 0..10usize,
        k_before in 0..4usize,
        flags in any::<u8>(),
        walk in prop::collection::vec((-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64), 10),
    ) {
        let tuning = (flags & 2 != 0).then(paper_tuning);
        let on_invalid = if flags & 4 != 0 { OnInvalid::Hold } else { OnInvalid::Raise };
        let mut ctrl = Controller::new(
            robot(),
            robot_config(6, tuning, solver_of(flags), on_invalid, Some(300.0)),
        )
        .unwrap();
        let xs: Vec<[f64; 6]> = walk
            .iter()
            .map(|&(a, b, c)| [0.05 * a, 0.04 * b, 0.05 * c, 0.1 * b, 0.1 * c, 0.2 * a])
            .collect();
        let w = [0.01, -0.005, 0.0];
        for x in &xs[..k_before] {
            ctrl.step(x, &w, None, None).unwrap();
        }
        let mut twin = ctrl.clone();
        let before = snapshot(&ctrl);
        let x = xs[k_before];
        let unreachable = [0.0, 0.6, 0.0, 0.0, 0.0, 0.0];
        let far = [1e3, -1e3, 0.0, 0.0, 0.0, 0.0];
        let mut nan_x = x;
        nan_x[2] = f64::NAN;
        let huge_a = Mat::from_fn(6, 6, |_, _| 1e300);
        let huge_b = Mat::from_fn(6, 4, |_, _| 1e300);
        let short_a = Mat::<f64>::zeros(5, 6);
        let b = Mat::<f64>::zeros(6, 4);
        let w_long = [0.0; 4];
        let u_nan = [0.0, f64::NAN, 0.0, 0.0];
        let res = match kind {
            0 => ctrl.step(&unreachable, &w, None, None).map(|_| ()),
            1 => ctrl.step(&far, &w, None, None).map(|_| ()),
            2 => ctrl.step(&x[..5], &w, None, None).map(|_| ()),
            3 => ctrl.step(&x, &w_long, None, None).map(|_| ()),
            4 => ctrl.step(&x, &w, Some((short_a.as_ref(), b.as_ref())), None).map(|_| ()),
            5 => ctrl.step(&x, &w, Some((huge_a.as_ref(), huge_b.as_ref())), None).map(|_| ()),
            6 => ctrl.step(&x, &w, None, Some(&u_nan)).map(|_| ()),
            7 => ctrl.step(&x, &w, None, Some(&u_nan[..3])).map(|_| ()),
            8 if on_invalid == OnInvalid::Raise => ctrl.step(&nan_x, &w, None, None).map(|_| ()),
            _ => ctrl.step(&x, &[f64::NAN, 0.0, 0.0], None, None).map(|_| ()),
        };
        let held = on_invalid == OnInvalid::Hold && kind >= 8;
        if held {
            prop_assert!(res.is_ok());
            twin.step(&nan_x, &w, None, None).unwrap();
        } else {
            prop_assert!(res.is_err(), "bad call of kind {} was accepted", kind);
            prop_assert_eq!(&before, &snapshot(&ctrl));
        }
        for x in &xs[k_before..] {
            let a = ctrl.step(x, &w, None, None).map(bits);
            let b = twin.step(x, &w, None, None).map(bits);
            prop_assert_eq!(a, b);
            prop_assert_eq!(snapshot(&ctrl), snapshot(&twin));
        }
    }
}

/// One finite but absurd measurement (ẋ = 1e300) may be accepted; the prediction error of the
/// next steps against it overflows. That is never a silent infinite `C̃`: with `"raise"` the
/// steps fail loudly naming `x` until `reset()`, after which valid steps run again; with
/// `"hold"` one step is held and the valid steps after it run.
#[test]
fn one_finite_outlier_does_not_stick() {
    for solver in [Solver::Qr, Solver::Riccati] {
        let cfg = robot_config(
            8,
            Some(paper_tuning()),
            solver,
            OnInvalid::Raise,
            Some(300.0),
        );
        let mut ctrl = Controller::new(robot(), cfg).unwrap();
        let w = [0.0; 3];
        ctrl.step(&[0.0; 6], &w, None, None).unwrap();
        if ctrl
            .step(&[0.0, 0.0, 0.0, 1e300, 0.0, 0.0], &w, None, None)
            .is_err()
        {
            continue; // rejecting the outlier is fine
        }
        let mut hold = ctrl.clone();
        match ctrl.step(&[0.0; 6], &w, None, None) {
            Ok(u) => assert!(finite(u)),
            Err(e) => {
                assert!(e.to_string().starts_with("x:"), "{e}");
                ctrl.reset();
            }
        }
        for k in 0..5 {
            let res = ctrl.step(&[0.0; 6], &w, None, None).map(|u| u.to_vec());
            assert!(
                res.is_ok(),
                "{solver:?}: valid step {k} after reset: {res:?}"
            );
            assert!(controller_finite(&ctrl));
        }
        // The same controller in hold mode skips the bad sample by itself.
        let mut cfg = hold.config().clone();
        cfg.on_invalid = OnInvalid::Hold;
        let _ = &mut hold;
        let mut held = Controller::new(robot(), cfg).unwrap();
        held.step(&[0.0; 6], &w, None, None).unwrap();
        if held
            .step(&[0.0, 0.0, 0.0, 1e300, 0.0, 0.0], &w, None, None)
            .is_ok()
        {
            for k in 0..5 {
                let res = held.step(&[0.0; 6], &w, None, None).map(|u| u.to_vec());
                assert!(
                    res.is_ok(),
                    "{solver:?}: hold mode, valid step {k}: {res:?}"
                );
                assert!(controller_finite(&held));
            }
        }
    }
}

// ------------------------------------------------------------------ closed loop

#[derive(Debug, Clone)]
struct LoopCase {
    n: usize,
    steps: usize,
    flags: u8,
    reference: Vec<f64>,
    noise: Vec<f64>,
    x0: Vec<f64>,
    substeps: usize,
    seeds: Vec<u64>,
}

fn loop_case() -> impl Strategy<Value = LoopCase> {
    (1..=6usize, 1..=8usize, any::<u8>()).prop_flat_map(|(n, steps, flags)| {
        let rows = steps + n + 1;
        (
            prop::collection::vec(scaled(0.05), 0..=rows * 3 + 3),
            prop::collection::vec(scaled(1e-3), steps * 6),
            prop::collection::vec(scaled(0.05), 6),
            1..=12usize,
            prop::collection::vec(any::<u64>(), 1..4),
        )
            .prop_map(move |(reference, noise, x0, substeps, seeds)| LoopCase {
                n,
                steps,
                flags,
                reference,
                noise,
                x0,
                substeps,
                seeds,
            })
    })
}

fn loop_controller(case: &LoopCase) -> Controller<AnyModel> {
    let tuning = (case.flags & 2 != 0).then(paper_tuning);
    let limit = (case.flags & 8 != 0).then_some(300.0);
    let on_invalid = if case.flags & 4 != 0 {
        OnInvalid::Hold
    } else {
        OnInvalid::Raise
    };
    Controller::new(
        AnyModel::MovingSlide(robot()),
        robot_config(case.n, tuning, solver_of(case.flags), on_invalid, limit),
    )
    .unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 192, failure_persistence: None, ..common::proptest_config() })]

    /// The closed loop with any reference, noise, start state and sub-step count: a finite log
    /// of the right size, or an error; the caller's template controller is not touched by
    /// `closed_loop_many`.
    #[test]
    fn closed_loop_never_panics(case in loop_case()) {
        let plant = robot();
        let spec = LoopSpec {
            plant: &plant,
            reference: &case.reference,
            steps: case.steps,
            x0: &case.x0,
            substeps: case.substeps,
        };
        let mut ctrl = loop_controller(&case);
        if let Ok(log) = closed_loop(&spec, &mut ctrl, &case.noise) {
            prop_assert!(log_finite(&log), "non-finite log");
            prop_assert_eq!(log.x.len(), (case.steps + 1) * 6);
            prop_assert_eq!(log.u.len(), case.steps * 4);
            prop_assert_eq!(log.qy.len(), case.steps * 9);
            prop_assert_eq!(ctrl.steps(), case.steps as u64);
        }
        let template = loop_controller(&case);
        let before = snapshot(&template);
        let std: Vec<f64> = case.noise.iter().map(|v| v.abs()).collect();
        if let Ok(logs) = closed_loop_many(&spec, &template, &std, &case.seeds) {
            prop_assert_eq!(logs.len(), case.seeds.len());
            for log in &logs {
                prop_assert!(log_finite(log));
            }
        }
        prop_assert_eq!(before, snapshot(&template));
    }

}

proptest! {
    // Each case runs ~12 closed loops of 40 steps: few cases (the debug build is slow).
    #![proptest_config(ProptestConfig { cases: 24, failure_persistence: None, ..common::proptest_config() })]

    /// Seeded runs are bit-identical across rayon pools of 1 and 3 threads and equal the
    /// sequential `closed_loop` with `measurement_noise(std, seed)`.
    #[test]
    fn closed_loop_many_is_thread_count_independent(
        seeds in prop::collection::vec(any::<u64>(), 1..5),
        flags in any::<u8>(),
        gain in prop_oneof![Just(1.0), Just(10.0), Just(100.0)],
    ) {
        let steps = 40;
        let n = 5;
        let plant = robot();
        let reference: Vec<f64> = (0..steps + n + 1)
            .flat_map(|k| {
                let t = k as f64 * 0.02;
                [0.02 * (3.0 * t).sin(), 0.01 * (6.0 * t).sin(), 0.0]
            })
            .collect();
        let x0 = [0.0; 6];
        let spec = LoopSpec { plant: &plant, reference: &reference, steps, x0: &x0, substeps: 10 };
        let std: Vec<f64> = (0..steps)
            .flat_map(|k| {
                let g = if (10..20).contains(&k) { gain } else { 1.0 };
                [2e-4 * g, 2e-4 * g, 2e-4 * g, 1e-3 * g, 1e-3 * g, 1e-3 * g]
            })
            .collect();
        let case = LoopCase {
            n, steps, flags: flags & !4, reference: vec![], noise: vec![], x0: vec![], substeps: 10,
            seeds: vec![],
        };
        let template = loop_controller(&case);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| closed_loop_many(&spec, &template, &std, &seeds))
        };
        let one = run(1).unwrap();
        let three = run(3).unwrap();
        for (i, seed) in seeds.iter().enumerate() {
            prop_assert_eq!(log_bits(&one[i]), log_bits(&three[i]), "seed {}", seed);
            let noise = measurement_noise(&std, *seed).unwrap();
            let mut ctrl = template.clone();
            let single = closed_loop(&spec, &mut ctrl, &noise).unwrap();
            prop_assert_eq!(log_bits(&one[i]), log_bits(&single), "seed {}: many vs single", seed);
        }
    }

}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, failure_persistence: None, ..common::proptest_config() })]

    /// Measurement noise: finite for finite non-negative std, deterministic, else `Err`.
    #[test]
    fn measurement_noise_is_finite_or_err(
        std in prop::collection::vec(wild(), 0..40),
        seed in any::<u64>(),
    ) {
        match measurement_noise(&std, seed) {
            Ok(z) => {
                prop_assert_eq!(z.len(), std.len());
                prop_assert!(finite(&z), "std {:?} gave {:?}", std, z);
                prop_assert_eq!(bits(&z), bits(&measurement_noise(&std, seed).unwrap()));
            }
            // Invalid σ, or a σ so large that the scaled draw overflows.
            Err(e) => prop_assert!(
                std.iter().any(|s| !s.is_finite() || *s < 0.0)
                    || (e.to_string().contains("overflows") && std.iter().any(|s| *s > 1e300)),
                "std {:?}: {}", std, e
            ),
        }
    }
}

#[test]
fn measurement_noise_at_the_largest_std_is_finite_or_err() {
    if let Ok(z) = measurement_noise(&[f64::MAX; 24], 0) {
        assert!(finite(&z), "{z:?}");
    }
}

#[test]
fn closed_loop_rejects_a_controller_of_the_wrong_size() {
    let model = LinearModel::new(
        eye(2, 1.0),
        Mat::zeros(2, 1),
        Mat::from_fn(1, 2, |_, j| j as f64),
    )
    .unwrap();
    let cfg = ControllerConfig {
        qy: eye(1, 1.0),
        qu: eye(1, 1.0),
        ..robot_config(2, None, Solver::Qr, OnInvalid::Raise, None)
    };
    let mut ctrl = Controller::new(AnyModel::Linear(model), cfg).unwrap();
    let plant = robot();
    let reference = vec![0.0; 10];
    let spec = LoopSpec {
        plant: &plant,
        reference: &reference,
        steps: 3,
        x0: &[0.0; 2],
        substeps: 2,
    };
    assert!(closed_loop(&spec, &mut ctrl, &[0.0; 6]).is_err());
    assert!(closed_loop_many(&spec, &ctrl, &[0.0; 6], &[1]).is_err());
}

// ------------------------------------------------------------------ tuning

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, failure_persistence: None, ..common::proptest_config() })]

    /// Parameters: valid ones are stored as given, with a finite half-time; others are `Err`.
    #[test]
    fn tuning_parameters_never_panic(
        lam in wild(), phi in wild(), d0 in wild(), floor in wild(), factor in any::<bool>(),
        half in wild(),
    ) {
        let law = if factor { Law::Factor } else { Law::Precision };
        if let Ok(t) = CovarianceTuning::new(lam, phi, d0, law, floor) {
            prop_assert!(lam > 0.0 && lam < 1.0 && phi > 0.0 && d0 > 0.0 && floor >= 0.0);
            prop_assert!(t.half_time().is_finite() && t.half_time() > 0.0);
            prop_assert!(mat_finite(initial_covariance(&t, 3).as_ref()));
        }
        if let Ok(l) = forgetting_from_half_time(half) {
            prop_assert!((0.0..=1.0).contains(&l), "half-time {half} gave λ = {l}");
        }
    }

    /// The penalisation from any symmetric covariance (SPD at any scale, singular, or with
    /// extreme entries): `Ok` gives finite `Qy`, `Sy` with `SyᵀSy = Qy`; otherwise `Err`.
    #[test]
    fn penalisation_is_finite_or_err(
        ny in 1..=4usize,
        s in prop::collection::vec(wild(), 16),
        scale in prop_oneof![Just(1.0), Just(1e-300), Just(1e-160), Just(1e-20), Just(1e20), Just(1e160), Just(1e300)],
        floor in prop_oneof![Just(0.0), Just(1e-9), Just(1e-300), Just(1.0)],
        factor in any::<bool>(),
    ) {
        let law = if factor { Law::Factor } else { Law::Precision };
        // A floor whose weight overflows is rejected at construction.
        let Ok(t) = CovarianceTuning::new(0.9, 1.0, 1.0, law, floor) else {
            prop_assert!(law == Law::Factor && floor > 0.0 && floor < 1e-154);
            return Ok(());
        };
        // S Sᵀ · scale: symmetric PSD when the entries are finite.
        let cov = Mat::from_fn(ny, ny, |i, j| {
            (0..ny).map(|k| s[i * 4 + k] * s[j * 4 + k]).sum::<f64>() * scale
        });
        let mut pen = Penalisation::new(ny);
        let mut qy = Mat::zeros(ny, ny);
        let mut sy = Mat::zeros(ny, ny);
        if pen.apply(&t, cov.as_ref(), qy.as_mut(), sy.as_mut()).is_ok() {
            prop_assert!(mat_finite(qy.as_ref()), "Qy {qy:?} from C̃ {cov:?} ({law:?}, floor {floor})");
            prop_assert!(mat_finite(sy.as_ref()), "Sy {sy:?}");
            let sts = sy.as_ref().transpose() * sy.as_ref();
            let big = (0..ny).map(|i| qy[(i, i)].abs()).fold(0.0, f64::max);
            for i in 0..ny {
                for j in 0..ny {
                    prop_assert!((sts[(i, j)] - qy[(i, j)]).abs() <= 1e-9 * big + 1e-300);
                }
            }
        }
    }

    /// The filter `λ C̃ + (1−λ) φ e eᵀ` of finite inputs stays finite (or the caller must be
    /// told): a huge but finite prediction error must not silently make C̃ infinite.
    #[test]
    fn covariance_filter_stays_finite(
        e in prop::collection::vec(finite_wild(), 3),
        phi in prop_oneof![Just(1.0), Just(2e5), Just(1e7)],
    ) {
        let t = CovarianceTuning::new(0.93, phi, 100.0, Law::Precision, 1e-9).unwrap();
        let c0 = initial_covariance(&t, 3);
        let mut out = Mat::zeros(3, 3);
        if t.filter(c0.as_ref(), &e, out.as_mut()).is_ok() {
            prop_assert!(mat_finite(out.as_ref()), "e = {e:?} gave C̃ = {out:?}");
        }
    }

    /// φ from any record of errors: finite and > 0, or `Err`.
    #[test]
    fn calibrate_phi_is_finite_or_err(
        rows in 0..20usize,
        cols in 0..4usize,
        v in prop::collection::vec(wild(), 80),
        scale in prop_oneof![Just(1e-3), Just(1.0), Just(1e-160), Just(1e-300), Just(1e160)],
    ) {
        let e = Mat::from_fn(rows, cols, |i, j| v[i * 4 + j] * scale);
        if let Ok(phi) = calibrate_phi(e.as_ref()) {
            prop_assert!(phi.is_finite() && phi > 0.0, "phi = {phi} from {e:?}");
        }
    }
}

#[test]
fn calibrate_phi_of_subnormal_errors_is_finite_or_err() {
    let e = Mat::from_fn(3, 3, |_, _| 1e-160);
    if let Ok(phi) = calibrate_phi(e.as_ref()) {
        assert!(phi.is_finite(), "phi = {phi}");
    }
}

#[test]
fn factor_law_with_a_tiny_initial_dispersion_gives_finite_qy_or_err() {
    // Rejected at construction is fine (its weight 1e320 overflows); accepted must run finite.
    let Ok(t) = CovarianceTuning::new(0.5, 1.0, 1e-160, Law::Factor, 0.0) else {
        return;
    };
    let model = LinearModel::new(eye(1, 1.0), Mat::zeros(1, 1), eye(1, 1.0)).unwrap();
    let cfg = ControllerConfig {
        qy: eye(1, 1.0),
        qu: eye(1, 1.0),
        ..robot_config(3, Some(t), Solver::Qr, OnInvalid::Raise, None)
    };
    let mut ctrl = Controller::new(model, cfg).unwrap();
    if let Ok(u) = ctrl.step(&[0.0], &[0.0], None, None).map(|u| u.to_vec()) {
        assert!(
            finite(&u) && controller_finite(&ctrl),
            "Qy = {:?}",
            ctrl.qy()
        );
    }
}

// ------------------------------------------------------------------ issue 16: long runs, state

/// What [`CovarianceTuning::filter`] specifies: the plain recurrence of eq. 22 with the
/// `DISPERSION_FLOOR` rule applied entry by entry (computed here independently).
fn plain_filter_floored(t: &CovarianceTuning, c: &Mat<f64>, e: &[f64]) -> Mat<f64> {
    use mpctune::mpc::tuning::DISPERSION_FLOOR;
    let g = (1.0 - t.forgetting) * t.phi;
    Mat::from_fn(e.len(), e.len(), |i, j| {
        let v = t.forgetting * c[(i, j)] + g * e[i] * e[j];
        match (i == j, v) {
            (true, v) if v < DISPERSION_FLOOR => DISPERSION_FLOOR,
            (false, v) if v.abs() < DISPERSION_FLOOR => 0.0,
            (_, v) => v,
        }
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Bit for bit the recurrence where the floor cannot trigger, the floor rule where it does.
    #[test]
    fn covariance_filter_is_the_recurrence_with_the_floor_rule(
        c in prop::collection::vec(-1.0..1.0f64, 9),
        e in prop::collection::vec(-1.0..1.0f64, 3),
        c_exp in prop_oneof![Just(0i32), Just(-150), Just(-279), Just(-281), Just(-300)],
        e_exp in prop_oneof![Just(0i32), Just(-70), Just(-141), Just(-160)],
    ) {
        let t = paper_tuning();
        let c = Mat::from_fn(3, 3, |i, j| c[3 * i.min(j) + i.max(j)] * 10f64.powi(c_exp));
        let e: Vec<f64> = e.iter().map(|v| v * 10f64.powi(e_exp)).collect();
        let mut out = Mat::zeros(3, 3);
        t.filter(c.as_ref(), &e, out.as_mut()).unwrap();
        let expected = plain_filter_floored(&t, &c, &e);
        for j in 0..3 {
            for i in 0..3 {
                prop_assert_eq!(out[(i, j)].to_bits(), expected[(i, j)].to_bits());
            }
        }
    }
}

#[test]
fn zero_error_forever_keeps_the_covariance_normal() {
    use mpctune::mpc::tuning::DISPERSION_FLOOR;
    let t = paper_tuning();
    let mut c = initial_covariance(&t, 3);
    let mut out = Mat::zeros(3, 3);
    let (mut qy, mut sy) = (Mat::zeros(3, 3), Mat::zeros(3, 3));
    let mut pen = Penalisation::new(3);
    let mut qy_before = None;
    for k in 0..20_000 {
        t.filter(c.as_ref(), &[0.0; 3], out.as_mut()).unwrap();
        std::mem::swap(&mut c, &mut out);
        assert!((0..3).all(|i| c[(i, i)].is_normal()), "step {k}: {c:?}");
        pen.apply(&t, c.as_ref(), qy.as_mut(), sy.as_mut()).unwrap();
        if k == 5_000 {
            qy_before = Some(qy.clone()); // C̃ ≈ 1e-156 I: the floor has not triggered yet
        }
    }
    assert_eq!(c, eye(3, DISPERSION_FLOOR));
    assert_eq!(Some(qy), qy_before);
}

fn robot_with_state(steps: usize, solver: Solver) -> Controller<MovingSlide> {
    let cfg = robot_config(
        8,
        Some(paper_tuning()),
        solver,
        OnInvalid::Hold,
        Some(300.0),
    );
    let mut ctrl = Controller::new(robot(), cfg).unwrap();
    for k in 0..steps {
        let s = (k as f64 * 0.37).sin() * 1e-3;
        let x = [s, -s, 0.5 * s, 0.0, s, 0.0];
        ctrl.step(&x, &[0.0; 3], None, None).unwrap();
    }
    ctrl
}

/// A controller given the state of another continues bit-identically.
#[test]
fn exported_state_continues_bit_identically() {
    for solver in [Solver::Qr, Solver::Riccati] {
        let mut a = robot_with_state(40, solver);
        let mut b = Controller::new(robot(), a.config().clone()).unwrap();
        b.set_state(a.state().clone()).unwrap();
        assert_eq!(snapshot(&a), snapshot(&b));
        for k in 0..40 {
            let s = (k as f64 * 0.11).cos() * 1e-3;
            let held = if k % 7 == 3 { f64::NAN } else { 0.0 };
            let x = [s, 0.0, -s, s, 0.0, held];
            let ua = a.step(&x, &[0.01, 0.0, 0.0], None, None).unwrap().to_vec();
            let ub = b.step(&x, &[0.01, 0.0, 0.0], None, None).unwrap().to_vec();
            assert_eq!(ua, ub);
            assert_eq!(snapshot(&a), snapshot(&b), "{solver:?} step {k}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// Any state, however corrupt: `set_state` is `Ok` or `Err` (never a panic), an `Err`
    /// changes nothing, and an accepted state steps without panicking.
    #[test]
    fn set_state_never_panics_and_a_rejected_state_changes_nothing(
        field in 0..9usize,
        v in prop::collection::vec(wild(), 48),
        resize in prop_oneof![Just(0usize), Just(1), Just(2)],
    ) {
        let mut ctrl = robot_with_state(5, Solver::Qr);
        let mut st = ctrl.state().clone();
        let fill = |m: &mut Mat<f64>| {
            let (r, c) = (m.nrows(), m.ncols());
            *m = Mat::from_fn(r + resize / 2, c, |i, j| v[(i * 7 + j) % v.len()]);
        };
        let fillv = |x: &mut Vec<f64>| {
            let n = x.len() + resize % 2;
            *x = (0..n).map(|i| v[i % v.len()]).collect();
        };
        match field {
            0 => fillv(&mut st.x_prev),
            1 => fillv(&mut st.u_last),
            2 => fill(&mut st.a_prev),
            3 => fill(&mut st.b_prev),
            4 => fill(&mut st.cov),
            5 => fill(&mut st.qy),
            6 => fillv(&mut st.prediction),
            7 => fillv(&mut st.prediction_error),
            _ => {
                // a symmetric C̃ with wild entries
                st.cov = Mat::from_fn(3, 3, |i, j| v[3 * i.min(j) + i.max(j)]);
            }
        }
        let before = snapshot(&ctrl);
        match ctrl.set_state(st) {
            Err(_) => prop_assert_eq!(snapshot(&ctrl), before),
            Ok(()) => {
                let _ = ctrl.step(&[0.0; 6], &[0.0; 3], None, None);
            }
        }
    }
}
