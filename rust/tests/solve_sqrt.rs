//! The O(N) square-root solve (`SqrtWorkspace`, issue 14) against independent references:
//! the one-shot staircase QR of `QrWorkspace`, dense condensed Hessians built here from the
//! Markov parameters of `Prediction`, and a dense least-squares problem (faer's QR) with the
//! rate rows stacked here. Random data from a fixed-seed generator, so every run draws the same.
//!
//! `cargo test --release --test solve_sqrt`

use faer::prelude::*;
use faer::{Mat, MatRef};
use mpctune::mpc::predict::Prediction;
use mpctune::mpc::solve::riccati::RiccatiWorkspace;
use mpctune::mpc::solve::sqrt::SqrtWorkspace;
use mpctune::mpc::solve::staircase::QrWorkspace;
use mpctune::{Model, MovingSlide, MovingSlideParams};

/// SplitMix64: a small deterministic generator for the test data.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        // Uniform in [-1, 1).
        (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
    fn mat(&mut self, r: usize, c: usize) -> Mat<f64> {
        Mat::from_fn(r, c, |_, _| self.next())
    }
    fn vec(&mut self, n: usize) -> Vec<f64> {
        (0..n).map(|_| self.next()).collect()
    }
    /// Upper triangular with diagonal in [lo, 2·lo]: a well-defined square-root weight.
    fn weight(&mut self, n: usize, lo: f64) -> Mat<f64> {
        let mut m = Mat::zeros(n, n);
        for j in 0..n {
            for i in 0..j {
                m[(i, j)] = 0.3 * lo * self.next();
            }
            m[(j, j)] = lo * (1.5 + 0.5 * self.next());
        }
        m
    }
    /// `A = P T Pᵀ`, `T` upper triangular with the given eigenvalue range on its diagonal and
    /// `P` a Householder reflection: the spectrum is exactly the diagonal of `T`.
    fn plant(&mut self, nx: usize, eig: (f64, f64)) -> Mat<f64> {
        let mut t = Mat::zeros(nx, nx);
        for j in 0..nx {
            for i in 0..j {
                t[(i, j)] = 0.5 * self.next();
            }
            let s = 0.5 * (self.next() + 1.0);
            let mag = eig.0 + (eig.1 - eig.0) * s;
            t[(j, j)] = if self.next() < 0.0 { -mag } else { mag };
        }
        let v = self.vec(nx);
        let vv: f64 = v.iter().map(|x| x * x).sum();
        let p = Mat::from_fn(nx, nx, |i, j| {
            f64::from(u8::from(i == j)) - 2.0 * v[i] * v[j] / vv
        });
        &p * &t * p.transpose()
    }
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let diff = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    diff / scale
}

/// One random problem.
struct Case {
    a: Mat<f64>,
    b: Mat<f64>,
    c: Mat<f64>,
    sy: Mat<f64>,
    su: Mat<f64>,
    sf: Option<Mat<f64>>,
    x: Vec<f64>,
    w: Vec<f64>,
}

fn case(rng: &mut Rng, dims: (usize, usize, usize, usize), eig: (f64, f64), term: bool) -> Case {
    let (nx, nu, ny, n) = dims;
    Case {
        a: rng.plant(nx, eig),
        b: rng.mat(nx, nu),
        c: rng.mat(ny, nx),
        sy: rng.weight(ny, 1.0),
        su: rng.weight(nu, 0.05),
        sf: term.then(|| rng.weight(nx, 2.0)),
        x: rng.vec(nx),
        w: rng.vec(n * ny),
    }
}

fn qr_solution(cs: &Case, n: usize) -> Vec<f64> {
    let (nx, nu, ny) = (cs.a.nrows(), cs.b.ncols(), cs.c.nrows());
    let term = cs.sf.is_some();
    let mut pred = Prediction::new(nx, nu, ny, n, term);
    pred.build(cs.a.as_ref(), cs.b.as_ref(), cs.c.as_ref());
    let mut f = vec![0.0; n * ny];
    pred.free_response(&cs.x, &mut f);
    let mut qr = QrWorkspace::new(nx, nu, ny, n, term, false);
    let mut u = vec![0.0; n * nu];
    let terminal = cs.sf.as_ref().map(|sf| (sf.as_ref(), cs.x.as_slice()));
    qr.solve(
        &pred,
        &f,
        &cs.w,
        cs.sy.as_ref(),
        cs.su.as_ref(),
        None,
        terminal,
        &mut u,
    )
    .unwrap();
    u
}

fn sqrt_solution(cs: &Case, n: usize) -> Vec<f64> {
    let (nx, nu, ny) = (cs.a.nrows(), cs.b.ncols(), cs.c.nrows());
    let mut ws = SqrtWorkspace::new(nx, nu, ny, n, cs.sf.is_some(), false);
    ws.factor(
        cs.a.as_ref(),
        cs.b.as_ref(),
        cs.c.as_ref(),
        cs.sy.as_ref(),
        cs.su.as_ref(),
        cs.sf.as_ref().map(|m| m.as_ref()),
        None,
    )
    .unwrap();
    let mut u = vec![0.0; n * nu];
    ws.solve(&cs.x, &cs.w, &[], &mut u).unwrap();
    u
}

const DIMS: [(usize, usize, usize); 6] = [
    (6, 4, 3),
    (3, 1, 2),
    (4, 2, 2),
    (5, 3, 1),
    (2, 3, 2),
    (1, 1, 1),
];
const STABLE: (f64, f64) = (0.2, 0.9);
const UNSTABLE: (f64, f64) = (1.02, 1.25);

#[test]
fn equals_the_one_shot_qr_on_random_plants() {
    let mut rng = Rng(14);
    let mut worst = 0.0f64;
    for (nx, nu, ny) in DIMS {
        for eig in [STABLE, UNSTABLE] {
            for term in [false, true] {
                for n in [1, 2, 7, 15] {
                    let cs = case(&mut rng, (nx, nu, ny, n), eig, term);
                    let (uq, us) = (qr_solution(&cs, n), sqrt_solution(&cs, n));
                    let e = rel_err(&us, &uq);
                    worst = worst.max(e);
                    assert!(
                        e <= 1e-10,
                        "dims {:?} eig {eig:?} terminal {term} N {n}: relative difference {e:e}",
                        (nx, nu, ny)
                    );
                }
            }
        }
    }
    println!("worst relative difference to QrWorkspace: {worst:e}");
}

/// The robot model at a moving pose of the paper run, as faer matrices.
fn robot_model() -> (Mat<f64>, Mat<f64>, Mat<f64>, Vec<f64>) {
    let robot = MovingSlide::new(MovingSlideParams::default()).unwrap();
    let x = vec![0.02, -0.01, 0.01, 0.03, 0.02, -0.05];
    let (mut a, mut b) = (Mat::zeros(6, 6), Mat::zeros(6, 4));
    Model::discretize(&robot, &x, 0.02, a.as_mut(), b.as_mut()).unwrap();
    (a, b, Model::c(&robot), x)
}

fn diag(n: usize, v: f64) -> Mat<f64> {
    Mat::from_fn(n, n, |i, j| if i == j { v } else { 0.0 })
}

/// Dense `H = GᵀQ̄yG + Q̄u [+ DᵀQ̄duD] [+ ΓᵀQfΓ]` and gradient data, from the Markov parameters.
struct Dense {
    /// The stacked least-squares matrix M (J = ‖M u − d‖²) and its right-hand side d.
    m: Mat<f64>,
    d: Mat<f64>,
}

/// The dense `G` (N·ny × N·nu) from the Markov parameters of `pred`: block `(i, j) = C A^{i-j} B`
/// for `i ≥ j`, zero above (the oracle's prediction matrix; the solvers never form it).
fn dense_g(pred: &Prediction, n: usize) -> Mat<f64> {
    let nu = pred.markov.ncols();
    let ny = pred.markov.nrows() / n;
    Mat::from_fn(n * ny, n * nu, |r, c| {
        let (i, j) = (r / ny, c / nu);
        if i >= j {
            pred.markov[((i - j) * ny + r % ny, c % nu)]
        } else {
            0.0
        }
    })
}

fn dense(cs: &Case, sdu: Option<&Mat<f64>>, u_prev: &[f64], n: usize) -> Dense {
    let (nx, nu, ny) = (cs.a.nrows(), cs.b.ncols(), cs.c.nrows());
    let term = cs.sf.is_some();
    let mut pred = Prediction::new(nx, nu, ny, n, term);
    pred.build(cs.a.as_ref(), cs.b.as_ref(), cs.c.as_ref());
    let g = dense_g(&pred, n);
    let mut f = vec![0.0; n * ny];
    pred.free_response(&cs.x, &mut f);
    let rows = n * ny + n * nu + if sdu.is_some() { n * nu } else { 0 } + if term { nx } else { 0 };
    let mut m = Mat::<f64>::zeros(rows, n * nu);
    let mut d = Mat::<f64>::zeros(rows, 1);
    // Output rows: (I⊗Sy) G u − (I⊗Sy)(w − f).
    for i in 0..n {
        let gi = g.as_ref().subrows(i * ny, ny);
        m.as_mut().subrows_mut(i * ny, ny).copy_from(&cs.sy * gi);
        for p in 0..ny {
            d[(i * ny + p, 0)] = (0..ny)
                .map(|k| cs.sy[(p, k)] * (cs.w[i * ny + k] - f[i * ny + k]))
                .sum();
        }
    }
    let mut r0 = n * ny;
    for i in 0..n {
        m.as_mut()
            .submatrix_mut(r0 + i * nu, i * nu, nu, nu)
            .copy_from(&cs.su);
    }
    r0 += n * nu;
    if let Some(sdu) = sdu {
        // Δu_i = u_i − u_{i−1}, u_{−1} = u_prev: rows Sdu u_i − Sdu u_{i−1}, rhs Sdu u_prev at i = 0.
        for i in 0..n {
            m.as_mut()
                .submatrix_mut(r0 + i * nu, i * nu, nu, nu)
                .copy_from(sdu);
            if i > 0 {
                m.as_mut()
                    .submatrix_mut(r0 + i * nu, (i - 1) * nu, nu, nu)
                    .copy_from(-sdu);
            }
        }
        for p in 0..nu {
            d[(r0 + p, 0)] = (0..nu).map(|k| sdu[(p, k)] * u_prev[k]).sum();
        }
        r0 += n * nu;
    }
    if let Some(sf) = &cs.sf {
        m.as_mut().subrows_mut(r0, nx).copy_from(sf * &pred.gamma);
        let xn = &pred.a_pow_n * Mat::from_fn(nx, 1, |i, _| cs.x[i]);
        d.as_mut().subrows_mut(r0, nx).copy_from(-(sf * xn));
    }
    Dense { m, d }
}

#[test]
fn hessian_solve_inverts_the_dense_condensed_hessian() {
    let mut rng = Rng(2026);
    for (nx, nu, ny) in DIMS {
        for eig in [STABLE, UNSTABLE] {
            for (term, rate) in [(false, false), (true, false), (false, true), (true, true)] {
                for n in [1, 4, 12] {
                    let cs = case(&mut rng, (nx, nu, ny, n), eig, term);
                    let sdu = rate.then(|| rng.weight(nu, 0.3));
                    let dn = dense(&cs, sdu.as_ref(), &vec![0.0; nu], n);
                    let h = dn.m.transpose() * &dn.m;
                    let mut ws = SqrtWorkspace::new(nx, nu, ny, n, term, rate);
                    ws.factor(
                        cs.a.as_ref(),
                        cs.b.as_ref(),
                        cs.c.as_ref(),
                        cs.sy.as_ref(),
                        cs.su.as_ref(),
                        cs.sf.as_ref().map(|m| m.as_ref()),
                        sdu.as_ref().map(|m| m.as_ref()),
                    )
                    .unwrap();
                    let rhs = rng.vec(n * nu);
                    let mut v = rhs.clone();
                    ws.hessian_solve(&mut v);
                    // Backward error ‖H v − rhs‖ / (‖H‖ ‖v‖ + ‖rhs‖), and the forward error
                    // against faer's dense LU solve, bounded by the condition number of H.
                    let vm = Mat::from_fn(n * nu, 1, |i, _| v[i]);
                    let rm = Mat::from_fn(n * nu, 1, |i, _| rhs[i]);
                    let res = &h * &vm - &rm;
                    let backward = res.norm_l2() / (h.norm_l2() * vm.norm_l2() + rm.norm_l2());
                    let label = format!(
                        "dims {:?} eig {eig:?} terminal {term} rate {rate} N {n}",
                        (nx, nu, ny)
                    );
                    assert!(backward <= 1e-13, "{label}: backward error {backward:e}");
                    let want = h.partial_piv_lu().solve(&rm);
                    let want: Vec<f64> = (0..n * nu).map(|i| want[(i, 0)]).collect();
                    let s = h.singular_values().unwrap();
                    let kappa = s[0] / s[s.len() - 1];
                    let e = rel_err(&v, &want);
                    assert!(
                        e <= 1e-14 * kappa.max(1.0) * (n * nu) as f64,
                        "{label}: relative difference {e:e} with cond(H) = {kappa:e}"
                    );
                }
            }
        }
    }
}

#[test]
fn rate_weight_matches_a_dense_least_squares_solution() {
    let mut rng = Rng(99);
    for (nx, nu, ny) in DIMS {
        for eig in [STABLE, UNSTABLE] {
            for term in [false, true] {
                for n in [1, 3, 10] {
                    let cs = case(&mut rng, (nx, nu, ny, n), eig, term);
                    let sdu = rng.weight(nu, 0.5);
                    let u_prev = rng.vec(nu);
                    let dn = dense(&cs, Some(&sdu), &u_prev, n);
                    let want = dn.m.qr().solve_lstsq(&dn.d);
                    let want: Vec<f64> = (0..n * nu).map(|i| want[(i, 0)]).collect();
                    let mut ws = SqrtWorkspace::new(nx, nu, ny, n, term, true);
                    ws.factor(
                        cs.a.as_ref(),
                        cs.b.as_ref(),
                        cs.c.as_ref(),
                        cs.sy.as_ref(),
                        cs.su.as_ref(),
                        cs.sf.as_ref().map(|m| m.as_ref()),
                        Some(sdu.as_ref()),
                    )
                    .unwrap();
                    let mut u = vec![0.0; n * nu];
                    ws.solve(&cs.x, &cs.w, &u_prev, &mut u).unwrap();
                    let e = rel_err(&u, &want);
                    assert!(
                        e <= 1e-10,
                        "dims {:?} eig {eig:?} terminal {term} N {n}: relative difference {e:e}",
                        (nx, nu, ny)
                    );
                }
            }
        }
    }
}

#[test]
fn solve_is_the_minimiser_hessian_solve_describes() {
    // u* = −H⁻¹ g with g = −Mᵀd: the two entry points agree with each other and with the data.
    let mut rng = Rng(5);
    let (nx, nu, ny, n) = (4, 2, 3, 8);
    let cs = case(&mut rng, (nx, nu, ny, n), STABLE, true);
    let sdu = rng.weight(nu, 0.2);
    let u_prev = rng.vec(nu);
    let dn = dense(&cs, Some(&sdu), &u_prev, n);
    let mtd = dn.m.transpose() * &dn.d;
    let mut ws = SqrtWorkspace::new(nx, nu, ny, n, true, true);
    ws.factor(
        cs.a.as_ref(),
        cs.b.as_ref(),
        cs.c.as_ref(),
        cs.sy.as_ref(),
        cs.su.as_ref(),
        cs.sf.as_ref().map(|m| m.as_ref()),
        Some(sdu.as_ref()),
    )
    .unwrap();
    let mut u = vec![0.0; n * nu];
    ws.solve(&cs.x, &cs.w, &u_prev, &mut u).unwrap();
    let mut v: Vec<f64> = (0..n * nu).map(|i| mtd[(i, 0)]).collect();
    ws.hessian_solve(&mut v);
    assert!(rel_err(&v, &u) <= 1e-10, "{}", rel_err(&v, &u));
}

#[test]
fn rejects_singular_criteria_and_bad_shapes() {
    let (a, b, c, x) = robot_model();
    let n = 5;
    let mut ws = SqrtWorkspace::new(6, 4, 3, n, false, false);
    // nu = 4 > ny = 3 and Su = 0: one input direction is free, H is singular.
    let zero = Mat::<f64>::zeros(4, 4);
    let sy = diag(3, 1.0);
    let r = ws.factor(
        a.as_ref(),
        b.as_ref(),
        c.as_ref(),
        sy.as_ref(),
        zero.as_ref(),
        None,
        None,
    );
    assert!(r.is_err());
    let mut u = vec![0.0; n * 4];
    assert!(
        ws.solve(&x, &vec![0.0; n * 3], &[], &mut u).is_err(),
        "solve after a failed factor"
    );
    let mut v = vec![1.0; n * 4];
    ws.hessian_solve(&mut v);
    assert!(v.iter().all(|v| v.is_nan()));
    // The same with a rate weight is well posed.
    let mut wr = SqrtWorkspace::new(6, 4, 3, n, false, true);
    let sdu = diag(4, 1e-2);
    wr.factor(
        a.as_ref(),
        b.as_ref(),
        c.as_ref(),
        sy.as_ref(),
        zero.as_ref(),
        None,
        Some(sdu.as_ref()),
    )
    .unwrap();
    wr.solve(&x, &vec![0.0; n * 3], &[0.0; 4], &mut u).unwrap();
    // Shapes.
    let su = diag(4, 1e-4);
    let bad = ws.factor(
        a.as_ref(),
        c.as_ref(),
        c.as_ref(),
        sy.as_ref(),
        su.as_ref(),
        None,
        None,
    );
    assert!(
        matches!(bad, Err(mpctune::Error::Shape { name: "b", .. })),
        "{bad:?}"
    );
    let missing = ws.factor(
        a.as_ref(),
        b.as_ref(),
        c.as_ref(),
        sy.as_ref(),
        su.as_ref(),
        None,
        Some(su.as_ref()),
    );
    assert!(missing.is_err());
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
    let short = ws.solve(&x[..5], &vec![0.0; n * 3], &[], &mut u);
    assert!(
        matches!(short, Err(mpctune::Error::Shape { name: "x", .. })),
        "{short:?}"
    );
}

/// Normwise backward-error measure of a least-squares solution `u` of `min ‖M u − d‖`:
/// `‖Mᵀr‖ / (‖M‖ (‖r‖ + ‖M‖ ‖u‖))`, `r = d − M u`. A backward-stable solver keeps it at a
/// modest multiple of the unit roundoff whatever the conditioning of `M`.
fn lsq_backward_error(dn: &Dense, u: &[f64]) -> f64 {
    let um = Mat::from_fn(u.len(), 1, |i, _| u[i]);
    let r = &dn.d - &dn.m * &um;
    let g = dn.m.transpose() * &r;
    let nm = dn.m.norm_l2();
    g.norm_l2() / (nm * (r.norm_l2() + nm * um.norm_l2()))
}

#[test]
fn copes_with_weight_ratios_the_riccati_solver_refuses() {
    let (a, b, c, x) = robot_model();
    let n = 10;
    let mut rng = Rng(7);
    let w: Vec<f64> = (0..n * 3).map(|_| 0.01 * rng.next()).collect();
    let mut refused_any = false;
    for su_val in [1e-4, 1e-8, 1e-10, 1e-12, 1e-14] {
        let qu = diag(4, su_val * su_val);
        let mut ric = RiccatiWorkspace::new(6, 4, 3, n, false);
        let mut u_ric = vec![0.0; n * 4];
        let ric_ok = ric
            .solve(
                a.as_ref(),
                b.as_ref(),
                c.as_ref(),
                diag(3, 1.0).as_ref(),
                qu.as_ref(),
                None,
                None,
                &w,
                &x,
                &mut u_ric,
            )
            .is_ok();
        refused_any |= !ric_ok;
        let cs = Case {
            a: a.clone(),
            b: b.clone(),
            c: c.clone(),
            sy: diag(3, 1.0),
            su: diag(4, su_val),
            sf: None,
            x: x.clone(),
            w: w.clone(),
        };
        let dn = dense(&cs, None, &[], n);
        let (uq, us) = (qr_solution(&cs, n), sqrt_solution(&cs, n));
        let (eq, es) = (lsq_backward_error(&dn, &uq), lsq_backward_error(&dn, &us));
        let er = if ric_ok {
            lsq_backward_error(&dn, &u_ric)
        } else {
            f64::NAN
        };
        println!(
            "Su = {su_val:e}: Riccati {}, backward error sqrt {es:.1e}, qr {eq:.1e}, riccati {er:.1e}; \
             sqrt vs qr {:.1e}",
            if ric_ok { "accepts" } else { "refuses" },
            rel_err(&us, &uq)
        );
        assert!(es <= 1e-13, "Su = {su_val:e}: backward error {es:e}");
    }
    assert!(
        refused_any,
        "Riccati accepted every ratio; the test needs one it refuses"
    );
}

#[test]
fn simd_and_portable_paths_agree() {
    // The AVX2 + FMA instantiation (when this CPU has it) against the portable one, on the
    // same random problems: solve and hessian_solve to ≤ 1e-13 relative.
    let mut rng = Rng(31);
    let simd_here = mpctune::linalg::kernels::simd::detected();
    for (nx, nu, ny) in DIMS {
        for (term, rate) in [(false, false), (true, true)] {
            let n = 10;
            let cs = case(&mut rng, (nx, nu, ny, n), STABLE, term);
            let sdu = rate.then(|| rng.weight(nu, 0.3));
            let u_prev = rng.vec(nu);
            let rhs = rng.vec(n * nu);
            let mut out = Vec::new();
            for on in [false, true] {
                let mut ws = SqrtWorkspace::new(nx, nu, ny, n, term, rate);
                assert_eq!(ws.set_simd(on), on && simd_here);
                ws.factor(
                    cs.a.as_ref(),
                    cs.b.as_ref(),
                    cs.c.as_ref(),
                    cs.sy.as_ref(),
                    cs.su.as_ref(),
                    cs.sf.as_ref().map(|m| m.as_ref()),
                    sdu.as_ref().map(|m| m.as_ref()),
                )
                .unwrap();
                let mut u = vec![0.0; n * nu];
                ws.solve(&cs.x, &cs.w, &u_prev, &mut u).unwrap();
                let mut v = rhs.clone();
                ws.hessian_solve(&mut v);
                // The fused entry point on the same workspace (a fresh factor).
                let mut uf = vec![0.0; n * nu];
                fused(&mut ws, &cs, sdu.as_ref(), &u_prev, &mut uf).unwrap();
                out.push((u, v, uf));
            }
            let (eu, ev) = (rel_err(&out[1].0, &out[0].0), rel_err(&out[1].1, &out[0].1));
            let ef = rel_err(&out[1].2, &out[0].2);
            assert!(
                eu <= 1e-13 && ev <= 1e-13 && ef <= 1e-13,
                "dims {:?}: {eu:e} {ev:e} {ef:e}",
                (nx, nu, ny)
            );
        }
    }
}

/// `factor_solve` of the case on `ws`, with the rate weight `sdu` and `u_prev`.
fn fused(
    ws: &mut SqrtWorkspace,
    cs: &Case,
    sdu: Option<&Mat<f64>>,
    u_prev: &[f64],
    u: &mut [f64],
) -> mpctune::Result<()> {
    ws.factor_solve(
        cs.a.as_ref(),
        cs.b.as_ref(),
        cs.c.as_ref(),
        cs.sy.as_ref(),
        cs.su.as_ref(),
        cs.sf.as_ref().map(|m| m.as_ref()),
        sdu.map(|m| m.as_ref()),
        &cs.x,
        &cs.w,
        u_prev,
        u,
    )
}

/// `factor` + `solve` on a fresh workspace for the case (the reference for `factor_solve`).
fn factor_then_solve(
    cs: &Case,
    sdu: Option<&Mat<f64>>,
    u_prev: &[f64],
    n: usize,
) -> (SqrtWorkspace, Vec<f64>) {
    let (nx, nu, ny) = (cs.a.nrows(), cs.b.ncols(), cs.c.nrows());
    let mut ws = SqrtWorkspace::new(nx, nu, ny, n, cs.sf.is_some(), sdu.is_some());
    ws.factor(
        cs.a.as_ref(),
        cs.b.as_ref(),
        cs.c.as_ref(),
        cs.sy.as_ref(),
        cs.su.as_ref(),
        cs.sf.as_ref().map(|m| m.as_ref()),
        sdu.map(|m| m.as_ref()),
    )
    .unwrap();
    let mut u = vec![0.0; n * nu];
    ws.solve(&cs.x, &cs.w, u_prev, &mut u).unwrap();
    (ws, u)
}

#[test]
fn factor_solve_equals_factor_then_solve() {
    // The fused sweep against the two calls, and the factor it leaves against factor's: a later
    // solve (new data) and hessian_solve. Both paths of the workspace's default SIMD choice.
    let mut rng = Rng(1415);
    let mut worst = 0.0f64;
    for (nx, nu, ny) in DIMS {
        for eig in [STABLE, UNSTABLE] {
            for (term, rate) in [(false, false), (true, false), (false, true), (true, true)] {
                for n in [1, 2, 10, 33] {
                    let cs = case(&mut rng, (nx, nu, ny, n), eig, term);
                    let sdu = rate.then(|| rng.weight(nu, 0.3));
                    let u_prev = rng.vec(nu);
                    let (mut wref, uref) = factor_then_solve(&cs, sdu.as_ref(), &u_prev, n);
                    let mut ws = SqrtWorkspace::new(nx, nu, ny, n, term, rate);
                    let mut u = vec![f64::NAN; n * nu];
                    let up: &[f64] = if rate { &u_prev } else { &[] };
                    fused(&mut ws, &cs, sdu.as_ref(), up, &mut u).unwrap();
                    let label = format!(
                        "dims {:?} eig {eig:?} terminal {term} rate {rate} N {n}",
                        (nx, nu, ny)
                    );
                    let e = rel_err(&u, &uref);
                    // Two backward-stable solves differ by about ε·cond(M): 1e-13 on the stable
                    // plants, on the unstable ones (cond(M) up to ~1e6 at N = 33) 1e-14·cond(M).
                    let tol = if eig == STABLE {
                        1e-13
                    } else {
                        let sv = dense(&cs, sdu.as_ref(), &u_prev, n)
                            .m
                            .singular_values()
                            .unwrap();
                        1e-13f64.max(1e-14 * sv[0] / sv[sv.len() - 1])
                    };
                    assert!(
                        e <= tol,
                        "{label}: factor_solve vs factor + solve {e:e} > {tol:e}"
                    );
                    // A later solve with other data from the fused factor.
                    let (x2, w2, up2) = (rng.vec(nx), rng.vec(n * ny), rng.vec(nu));
                    let (mut a2, mut b2) = (vec![0.0; n * nu], vec![0.0; n * nu]);
                    ws.solve(&x2, &w2, &up2, &mut a2).unwrap();
                    wref.solve(&x2, &w2, &up2, &mut b2).unwrap();
                    let es = rel_err(&a2, &b2);
                    assert!(es <= 1e-13, "{label}: solve after factor_solve {es:e}");
                    let rhs = rng.vec(n * nu);
                    let (mut h1, mut h2) = (rhs.clone(), rhs);
                    ws.hessian_solve(&mut h1);
                    wref.hessian_solve(&mut h2);
                    let eh = rel_err(&h1, &h2);
                    assert!(
                        eh <= 1e-13,
                        "{label}: hessian_solve after factor_solve {eh:e}"
                    );
                    worst = worst.max(e).max(es).max(eh);
                }
            }
        }
    }
    println!("worst relative difference {worst:e}");
}

type Mr<'a> = MatRef<'a, f64>;

#[test]
fn factor_solve_rejects_what_factor_and_solve_reject() {
    let (a, b, c, x) = robot_model();
    let n = 5;
    let (sy, su, zero) = (diag(3, 1.0), diag(4, 1e-4), Mat::<f64>::zeros(4, 4));
    let w = vec![0.1; n * 3];
    let mut ws = SqrtWorkspace::new(6, 4, 3, n, false, false);
    let mut u = vec![0.0; n * 4];
    // Bad factor arguments: the error factor gives, word for word.
    // (B, Su, Sdu): B of the wrong shape, Su = 0 (singular), Sdu to a workspace without rate.
    let cases: [(Mr, Mr, Option<Mr>); 3] = [
        (c.as_ref(), su.as_ref(), None),
        (b.as_ref(), zero.as_ref(), None),
        (b.as_ref(), su.as_ref(), Some(su.as_ref())),
    ];
    for (bb, suu, sdu) in cases {
        let want = ws
            .factor(a.as_ref(), bb, c.as_ref(), sy.as_ref(), suu, None, sdu)
            .unwrap_err();
        let got = ws
            .factor_solve(
                a.as_ref(),
                bb,
                c.as_ref(),
                sy.as_ref(),
                suu,
                None,
                sdu,
                &x,
                &w,
                &[],
                &mut u,
            )
            .unwrap_err();
        assert_eq!(got.to_string(), want.to_string());
        // No usable factor is left behind.
        assert!(ws.solve(&x, &w, &[], &mut u).is_err());
        let mut v = vec![1.0; n * 4];
        ws.hessian_solve(&mut v);
        assert!(v.iter().all(|v| v.is_nan()));
    }
    // Bad data: the error solve gives.
    let mut call = |x: &[f64], w: &[f64], u: &mut [f64]| {
        ws.factor_solve(
            a.as_ref(),
            b.as_ref(),
            c.as_ref(),
            sy.as_ref(),
            su.as_ref(),
            None,
            None,
            x,
            w,
            &[],
            u,
        )
    };
    let short = call(&x[..5], &w, &mut u);
    assert!(
        matches!(short, Err(mpctune::Error::Shape { name: "x", .. })),
        "{short:?}"
    );
    let short = call(&x, &w[1..], &mut u);
    assert!(
        matches!(short, Err(mpctune::Error::Shape { name: "w", .. })),
        "{short:?}"
    );
    let short = call(&x, &w, &mut u[1..]);
    assert!(
        matches!(short, Err(mpctune::Error::Shape { name: "u", .. })),
        "{short:?}"
    );
    let mut wr = SqrtWorkspace::new(6, 4, 3, n, false, true);
    let sdu = diag(4, 1e-2);
    let short = wr.factor_solve(
        a.as_ref(),
        b.as_ref(),
        c.as_ref(),
        sy.as_ref(),
        su.as_ref(),
        None,
        Some(sdu.as_ref()),
        &x,
        &w,
        &[0.0; 3],
        &mut u,
    );
    assert!(
        matches!(short, Err(mpctune::Error::Shape { name: "u_prev", .. })),
        "{short:?}"
    );
    // A non-finite reference: the solve's message.
    let mut bad = w.clone();
    bad[4] = f64::INFINITY;
    let e = call(&x, &bad, &mut u).unwrap_err().to_string();
    assert!(e.contains("non-finite input"), "{e}");
}

#[test]
fn sparse_and_dense_c_on_one_reused_workspace() {
    // `prepare` skips C's zeros and the zero columns of Sy C and writes only the entries that
    // depend on the arguments: one workspace fed dense, selection ([I 0]), zero-row (ny > 1)
    // and zero-entry, and dense C
    // again (dense Sy, all weights changing) must give what a fresh workspace gives, and,
    // without the rate weight, what the one-shot QR gives.
    let mut rng = Rng(1416);
    for (nx, nu, ny) in [(6, 4, 3), (4, 2, 2), (5, 3, 1)] {
        for (term, rate) in [(false, false), (true, false), (false, true), (true, true)] {
            let n = 7;
            let mut ws = SqrtWorkspace::new(nx, nu, ny, n, term, rate);
            for kind in 0..4 {
                let mut cs = case(&mut rng, (nx, nu, ny, n), STABLE, term);
                match kind {
                    1 => cs.c = Mat::from_fn(ny, nx, |i, j| f64::from(u8::from(i == j))),
                    2 => cs.c[(ny - 1, 0)] = 0.0,
                    _ => {}
                }
                if kind == 2 && ny > 1 {
                    for j in 0..nx {
                        cs.c[(0, j)] = 0.0;
                    }
                }
                let sdu = rate.then(|| rng.weight(nu, 0.3));
                let u_prev = rng.vec(nu);
                let up: &[f64] = if rate { &u_prev } else { &[] };
                let mut u = vec![f64::NAN; n * nu];
                fused(&mut ws, &cs, sdu.as_ref(), up, &mut u).unwrap();
                let (_, uref) = factor_then_solve(&cs, sdu.as_ref(), up, n);
                let label = format!(
                    "dims {:?} terminal {term} rate {rate} C kind {kind}",
                    (nx, nu, ny)
                );
                let e = rel_err(&u, &uref);
                assert!(e <= 1e-13, "{label}: reused vs fresh workspace {e:e}");
                if !rate {
                    let eq = rel_err(&u, &qr_solution(&cs, n));
                    assert!(eq <= 1e-10, "{label}: vs the one-shot QR {eq:e}");
                }
            }
        }
    }
}
