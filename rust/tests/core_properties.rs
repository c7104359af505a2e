//! Property tests of the controller core (issue 6): random models, weights and inputs give
//! `Ok` with finite outputs or `Err`, never a panic; QR and Riccati agree on well-conditioned
//! problems; a rejected step leaves the state bit-identical.

use faer::Mat;
use mpctune::*;
use proptest::prelude::*;

mod common;
use common::snapshot;

fn mat(r: usize, c: usize, v: &[f64]) -> Mat<f64> {
    Mat::from_fn(r, c, |i, j| v[i * c + j])
}

/// `S Sᵀ + shift I` for the row-major n × n `s`.
fn gram(n: usize, s: &[f64], shift: f64) -> Mat<f64> {
    Mat::from_fn(n, n, |i, j| {
        let dot: f64 = (0..n).map(|k| s[i * n + k] * s[j * n + k]).sum();
        dot + if i == j { shift } else { 0.0 }
    })
}

/// Mostly ordinary numbers, sometimes extreme or non-finite.
fn wild() -> impl Strategy<Value = f64> {
    prop_oneof![
        10 => -2.0..2.0f64,
        1 => Just(0.0),
        1 => Just(1e300),
        1 => Just(-1e300),
        1 => Just(1e-300),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
    ]
}

fn tame() -> impl Strategy<Value = f64> {
    -1.0..1.0f64
}

fn config(
    n: usize,
    qy: Mat<f64>,
    qu: Mat<f64>,
    tuning: Option<CovarianceTuning>,
    solver: Solver,
) -> ControllerConfig {
    ControllerConfig {
        tuning,
        solver,
        limits: mpctune::mpc::controller::Limits::Clip,
        ..ControllerConfig::new(n, 0.02, qy, qu)
    }
}

fn all_finite<M: Model>(ctrl: &Controller<M>, u: &[f64]) -> bool {
    let qy = ctrl.qy();
    let mut ok = u.iter().all(|v| v.is_finite())
        && ctrl.prediction().iter().all(|v| v.is_finite())
        && ctrl.prediction_error().iter().all(|v| v.is_finite());
    for i in 0..qy.nrows() {
        for j in 0..qy.ncols() {
            ok &= qy[(i, j)].is_finite();
        }
    }
    if let Some(c) = ctrl.covariance() {
        for i in 0..c.nrows() {
            for j in 0..c.ncols() {
                ok &= c[(i, j)].is_finite();
            }
        }
    }
    ok
}

#[derive(Debug, Clone)]
struct WildCase {
    nx: usize,
    nu: usize,
    ny: usize,
    n: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    qy: Vec<f64>,
    qu: Vec<f64>,
    xs: Vec<f64>,
    ws: Vec<f64>,
    tuning: (f64, f64, f64, f64),
    tuned: bool,
    riccati: bool,
}

fn wild_case() -> impl Strategy<Value = WildCase> {
    (1..=4usize, 1..=3usize, 1..=3usize, 1..=5usize).prop_flat_map(|(nx, nu, ny, n)| {
        let steps = 3;
        (
            (
                prop::collection::vec(wild(), nx * nx),
                prop::collection::vec(wild(), nx * nu),
                prop::collection::vec(wild(), ny * nx),
                prop::collection::vec(wild(), ny * ny),
                prop::collection::vec(wild(), nu * nu),
            ),
            (
                prop::collection::vec(wild(), steps * nx),
                prop::collection::vec(wild(), n * ny),
                (wild(), wild(), wild(), wild()),
                any::<bool>(),
                any::<bool>(),
            ),
        )
            .prop_map(
                move |((a, b, c, qy, qu), (xs, ws, tuning, tuned, riccati))| WildCase {
                    nx,
                    nu,
                    ny,
                    n,
                    a,
                    b,
                    c,
                    qy,
                    qu,
                    xs,
                    ws,
                    tuning,
                    tuned,
                    riccati,
                },
            )
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..common::proptest_config() })]

    /// Anything goes in; finite numbers or an error come out.
    #[test]
    fn wild_inputs_never_panic(case in wild_case()) {
        let WildCase { nx, nu, ny, n, .. } = case;
        let Ok(model) = LinearModel::new(
            mat(nx, nx, &case.a),
            mat(nx, nu, &case.b),
            mat(ny, nx, &case.c),
        ) else {
            return Ok(());
        };
        // Use the raw (possibly non-symmetric / indefinite / non-finite) weights half the time,
        // symmetrised PSD ones otherwise.
        let raw_qy = mat(ny, ny, &case.qy);
        let raw_qu = mat(nu, nu, &case.qu);
        let (qy, qu) = if case.tuned {
            (gram(ny, &case.qy, 0.0), gram(nu, &case.qu, 1.0))
        } else {
            (raw_qy, raw_qu)
        };
        let (lam, phi, d0, floor) = case.tuning;
        let tuning = CovarianceTuning::new(lam.abs().min(0.999), phi.abs(), d0.abs(), Law::Precision, floor.abs()).ok();
        let solver = if case.riccati { Solver::Riccati } else { Solver::Qr };
        let Ok(mut ctrl) = Controller::new(model, config(n, qy, qu, tuning, solver)) else {
            return Ok(());
        };
        for k in 0..3 {
            let x = &case.xs[k * nx..(k + 1) * nx];
            let before = snapshot(&ctrl);
            match ctrl.step(x, &case.ws, None, None) {
                Ok(u) => {
                    let u = u.to_vec();
                    prop_assert!(all_finite(&ctrl, &u), "non-finite output at step {k}: {u:?}");
                }
                Err(_) => prop_assert_eq!(before, snapshot(&ctrl), "rejected step {} changed state", k),
            }
        }
    }
}

#[derive(Debug, Clone)]
struct TameCase {
    nx: usize,
    nu: usize,
    ny: usize,
    n: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    sy: Vec<f64>,
    qu_diag: Vec<f64>,
    xs: Vec<f64>,
    ws: Vec<f64>,
    terminal: bool,
}

fn tame_case() -> impl Strategy<Value = TameCase> {
    (1..=4usize, 1..=3usize, 1..=3usize, 1..=8usize).prop_flat_map(|(nx, nu, ny, n)| {
        (
            (
                prop::collection::vec(tame(), nx * nx),
                prop::collection::vec(tame(), nx * nu),
                prop::collection::vec(tame(), ny * nx),
                prop::collection::vec(tame(), ny * ny),
                prop::collection::vec(0.05..2.0f64, nu),
            ),
            (
                prop::collection::vec(tame(), 4 * nx),
                prop::collection::vec(tame(), n * ny),
                any::<bool>(),
            ),
        )
            .prop_map(
                move |((a, b, c, sy, qu_diag), (xs, ws, terminal))| TameCase {
                    nx,
                    nu,
                    ny,
                    n,
                    a,
                    b,
                    c,
                    sy,
                    qu_diag,
                    xs,
                    ws,
                    terminal,
                },
            )
    })
}

fn tame_controller(case: &TameCase, solver: Solver, tuned: bool) -> Controller<LinearModel> {
    let TameCase { nx, nu, ny, n, .. } = *case;
    // Spectral radius ≤ 0.9·(‖A‖∞ / ‖A‖∞) keeps A^N moderate.
    let norm = (0..nx)
        .map(|i| (0..nx).map(|j| case.a[i * nx + j].abs()).sum::<f64>())
        .fold(1e-12, f64::max);
    let a = Mat::from_fn(nx, nx, |i, j| 0.9 * case.a[i * nx + j] / norm);
    let model = LinearModel::new(a, mat(nx, nu, &case.b), mat(ny, nx, &case.c)).unwrap();
    let qy = gram(ny, &case.sy, 0.1);
    let qu = Mat::from_fn(nu, nu, |i, j| if i == j { case.qu_diag[i] } else { 0.0 });
    let tuning = tuned.then(|| CovarianceTuning::new(0.9, 1.0, 1.0, Law::Precision, 1e-6).unwrap());
    let mut cfg = config(n, qy, qu, tuning, solver);
    if case.terminal {
        cfg.qf = Some(Mat::from_fn(nx, nx, |i, j| if i == j { 0.5 } else { 0.0 }));
    }
    Controller::new(model, cfg).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..common::proptest_config() })]

    /// §2.5: the Riccati recursion minimises the same criterion as the stacked QR solve.
    #[test]
    fn qr_and_riccati_agree(case in tame_case(), tuned in any::<bool>()) {
        let mut qr = tame_controller(&case, Solver::Qr, tuned);
        let mut ric = tame_controller(&case, Solver::Riccati, tuned);
        let nx = case.nx;
        for k in 0..4 {
            let x = &case.xs[k * nx..(k + 1) * nx];
            let u1 = qr.step(x, &case.ws, None, None).unwrap().to_vec();
            let u2 = ric.step(x, &case.ws, None, None).unwrap().to_vec();
            let scale = 1.0 + u1.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            for (p, q) in u1.iter().zip(&u2) {
                prop_assert!((p - q).abs() <= 1e-7 * scale, "step {k}: qr {u1:?} vs riccati {u2:?}");
            }
            for (p, q) in qr.prediction().iter().zip(ric.prediction()) {
                prop_assert!((p - q).abs() <= 1e-7 * (1.0 + p.abs()), "step {k}: predictions differ");
            }
        }
    }

    /// A rejected call changes nothing: the next steps are bit-identical to a clone's.
    #[test]
    fn rejected_step_leaves_state_identical(
        case in tame_case(),
        kind in 0..8usize,
        k_before in 0..3usize,
        riccati in any::<bool>(),
        tuned in any::<bool>(),
    ) {
        let solver = if riccati { Solver::Riccati } else { Solver::Qr };
        let mut ctrl = tame_controller(&case, solver, tuned);
        let TameCase { nx, nu, .. } = case;
        let x_at = |k: usize| case.xs[k * nx..(k + 1) * nx].to_vec();
        for k in 0..k_before {
            ctrl.step(&x_at(k), &case.ws, None, None).unwrap();
        }
        let mut twin = ctrl.clone();
        let before = snapshot(&ctrl);
        let x = x_at(k_before);
        let mut nan_x = x.clone();
        nan_x[0] = f64::NAN;
        let huge_a = Mat::from_fn(nx, nx, |_, _| 1e300);
        let huge_b = Mat::from_fn(nx, nu, |_, _| 1e300);
        let bad_a = Mat::<f64>::zeros(nx + 1, nx);
        let good_b = Mat::<f64>::zeros(nx, nu);
        let nan_u = vec![f64::NAN; nu];
        let short_u = vec![0.0; nu + 1];
        let res = match kind {
            0 => ctrl.step(&x[..nx - 1], &case.ws, None, None).map(|_| ()),
            1 => ctrl.step(&nan_x, &case.ws, None, None).map(|_| ()),
            2 => {
                let mut w = case.ws.clone();
                w.push(0.0);
                ctrl.step(&x, &w, None, None).map(|_| ())
            }
            3 => ctrl.step(&x, &case.ws, Some((bad_a.as_ref(), good_b.as_ref())), None).map(|_| ()),
            4 => ctrl.step(&x, &case.ws, None, Some(&nan_u)).map(|_| ()),
            5 => ctrl.step(&x, &case.ws, None, Some(&short_u)).map(|_| ()),
            6 => {
                let mut w = case.ws.clone();
                w[0] = f64::INFINITY;
                ctrl.step(&x, &w, None, None).map(|_| ())
            }
            _ => {
                // Finite but overflowing: rejected only if it really fails; then atomic.
                match ctrl.step(&x, &case.ws, Some((huge_a.as_ref(), huge_b.as_ref())), None) {
                    Ok(_) => {
                        // accepted: the twin must take the same step to stay comparable
                        twin.step(&x, &case.ws, Some((huge_a.as_ref(), huge_b.as_ref())), None).unwrap();
                        Ok(())
                    }
                    Err(e) => Err(e),
                }
            }
        };
        if kind < 7 {
            prop_assert!(res.is_err(), "bad call of kind {kind} was accepted");
            prop_assert_eq!(&before, &snapshot(&ctrl));
        }
        for k in k_before..4 {
            let x = x_at(k);
            let r1 = ctrl.step(&x, &case.ws, None, None).map(|u| u.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
            let r2 = twin.step(&x, &case.ws, None, None).map(|u| u.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
            prop_assert_eq!(r1, r2);
            prop_assert_eq!(snapshot(&ctrl), snapshot(&twin));
        }
    }

    /// Clipping: the returned input lies within the limits, and the clipped input is what enters
    /// the next prediction error (same as an unclipped twin told `u_prev` = clipped input).
    #[test]
    fn clipped_input_enters_prediction_error(case in tame_case(), lim in 0.0..0.5f64) {
        let mut clipped = tame_controller(&case, Solver::Qr, true);
        let mut cfg = clipped.config().clone();
        cfg.u_min = Some(vec![-lim; case.nu]);
        cfg.u_max = Some(vec![lim; case.nu]);
        clipped = Controller::new(clipped.model().clone(), cfg).unwrap();
        let mut free = tame_controller(&case, Solver::Qr, true);
        let nx = case.nx;
        let mut last: Option<Vec<f64>> = None;
        for k in 0..4 {
            let x = &case.xs[k * nx..(k + 1) * nx];
            let u1 = clipped.step(x, &case.ws, None, None).unwrap().to_vec();
            prop_assert!(u1.iter().all(|v| v.abs() <= lim));
            let u2 = free.step(x, &case.ws, None, last.as_deref()).unwrap().to_vec();
            let u2c: Vec<f64> = u2.iter().map(|v| v.clamp(-lim, lim)).collect();
            prop_assert_eq!(&u1, &u2c);
            prop_assert_eq!(clipped.prediction_error(), free.prediction_error());
            last = Some(u2c);
        }
    }
}

#[test]
fn horizon_one_and_large_horizon_agree_between_solvers() {
    let model = LinearModel::new(
        mat(2, 2, &[1.0, 0.02, 0.0, 0.98]),
        mat(2, 1, &[0.0, 0.02]),
        mat(1, 2, &[1.0, 0.0]),
    )
    .unwrap();
    for n in [1usize, 60] {
        let mk = |s| {
            Controller::new(
                model.clone(),
                config(n, mat(1, 1, &[1.0]), mat(1, 1, &[1e-4]), None, s),
            )
            .unwrap()
        };
        let (mut q, mut r) = (mk(Solver::Qr), mk(Solver::Riccati));
        let uq = q.step(&[0.1, 0.0], &[1.0], None, None).unwrap().to_vec();
        let ur = r.step(&[0.1, 0.0], &[1.0], None, None).unwrap().to_vec();
        assert!(
            (uq[0] - ur[0]).abs() <= 1e-8 * (1.0 + uq[0].abs()),
            "{uq:?} {ur:?}"
        );
    }
}

/// `cargo test` draws the same cases everywhere unless exploration is asked for (issue 9).
#[test]
fn property_tests_use_a_fixed_seed_unless_exploring() {
    assert_eq!(common::fixed_seed(None, false), Some(common::PROPTEST_SEED));
    assert_eq!(
        common::fixed_seed(Some("0"), false),
        Some(common::PROPTEST_SEED)
    );
    assert_eq!(
        common::fixed_seed(Some(""), false),
        Some(common::PROPTEST_SEED)
    );
    assert_eq!(common::fixed_seed(Some("1"), false), None);
    assert_eq!(common::fixed_seed(None, true), None);
    let cfg = common::proptest_config();
    let explore_var = std::env::var("MPCTUNE_EXPLORE").ok();
    let seed_set = std::env::var_os("PROPTEST_RNG_SEED").is_some();
    if let Some(seed) = common::fixed_seed(explore_var.as_deref(), seed_set) {
        assert_eq!(cfg.rng_seed, proptest::test_runner::RngSeed::Fixed(seed));
    }
}
