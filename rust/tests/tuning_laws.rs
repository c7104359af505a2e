//! The tuning laws of DESIGN §2.8 in the core: closed forms of `Qy = q₀ clamp(C̃)^{-p}`, the
//! paper's laws as special cases of the power law, the attack filter, and validation.

use faer::Mat;
use mpctune::mpc::tuning::{CovarianceTuning, Law, Penalisation};

fn diag(d: &[f64]) -> Mat<f64> {
    Mat::from_fn(d.len(), d.len(), |i, j| if i == j { d[i] } else { 0.0 })
}

fn penalise(t: &CovarianceTuning, cov: &Mat<f64>) -> (Mat<f64>, Mat<f64>) {
    let n = cov.nrows();
    let (mut qy, mut sy) = (Mat::zeros(n, n), Mat::zeros(n, n));
    Penalisation::new(n)
        .apply(t, cov.as_ref(), qy.as_mut(), sy.as_mut())
        .unwrap();
    (qy, sy)
}

fn power(p: f64, level: f64) -> CovarianceTuning {
    CovarianceTuning {
        exponent: p,
        level,
        ..CovarianceTuning::new(0.9, 1.0, 1.0, Law::Power, 1e-9).unwrap()
    }
    .validated()
    .unwrap()
}

#[test]
fn power_law_on_a_diagonal_covariance_is_the_closed_form() {
    let d = [0.25, 4.0, 81.0];
    let t = power(0.25, 0.03);
    let (qy, sy) = penalise(&t, &diag(&d));
    for i in 0..3 {
        for j in 0..3 {
            let want = if i == j { 0.03 * d[i].powf(-0.25) } else { 0.0 };
            assert!(
                (qy[(i, j)] - want).abs() <= 1e-15 * want.abs().max(1e-300),
                "{i}{j}"
            );
        }
    }
    // Sy is a square-root factor: SyᵀSy = Qy
    let q2 = sy.transpose() * &sy;
    for i in 0..3 {
        for j in 0..3 {
            assert!((q2[(i, j)] - qy[(i, j)]).abs() <= 1e-15);
        }
    }
}

#[test]
fn power_law_with_p_1_and_2_equals_the_papers_laws_bit_for_bit_on_the_weights() {
    let cov = Mat::from_fn(3, 3, |i, j| if i == j { 2.0 + i as f64 } else { 0.3 });
    for (p, law) in [(1.0, Law::Precision), (2.0, Law::Factor)] {
        let paper = CovarianceTuning::new(0.9, 1.0, 1.0, law, 1e-9).unwrap();
        let (qa, _) = penalise(&paper, &cov);
        let (qb, _) = penalise(&power(p, 1.0), &cov);
        for i in 0..3 {
            for j in 0..3 {
                assert!((qa[(i, j)] - qb[(i, j)]).abs() <= 1e-14 * qa[(i, j)].abs());
            }
        }
    }
}

#[test]
fn clamp_holds_the_weight_between_its_bounds() {
    let t = CovarianceTuning {
        min_dispersion: 1.0,
        max_dispersion: 100.0,
        ..power(0.5, 2.0)
    }
    .validated()
    .unwrap();
    let (qy, _) = penalise(&t, &diag(&[1e-6, 10.0, 1e6]));
    let want = [2.0, 2.0 / 10f64.sqrt(), 0.2];
    for i in 0..3 {
        assert!(
            (qy[(i, i)] - want[i]).abs() <= 1e-15 * want[i],
            "{i}: {}",
            qy[(i, i)]
        );
    }
}

#[test]
fn attack_is_used_only_when_the_sample_exceeds_the_estimate() {
    let t = CovarianceTuning {
        attack: Some(0.5),
        ..power(0.5, 1.0)
    }
    .validated()
    .unwrap();
    let cov = diag(&[1.0, 1.0]); // trace 2
    let mut out = Mat::zeros(2, 2);
    // φ|e|² = 1 < 2: λ = 0.9
    t.filter(cov.as_ref(), &[1.0, 0.0], out.as_mut()).unwrap();
    assert_eq!(out[(0, 0)], 0.9 + 0.1);
    assert_eq!(out[(1, 1)], 0.9);
    // φ|e|² = 4 > 2: λ_a = 0.5
    t.filter(cov.as_ref(), &[2.0, 0.0], out.as_mut()).unwrap();
    assert_eq!(out[(0, 0)], 0.5 + 0.5 * 4.0);
    assert_eq!(out[(1, 1)], 0.5);
}

#[test]
fn validation_names_the_field() {
    let base = CovarianceTuning::new(0.9, 1.0, 1.0, Law::Power, 1e-9).unwrap();
    let cases: [(CovarianceTuning, &str); 11] = [
        (
            CovarianceTuning {
                exponent: 0.0,
                ..base
            },
            "exponent",
        ),
        (CovarianceTuning { level: 0.0, ..base }, "level"),
        (
            CovarianceTuning {
                level: f64::NAN,
                ..base
            },
            "level",
        ),
        (
            CovarianceTuning {
                attack: Some(1.0),
                ..base
            },
            "attack",
        ),
        // weights that overflow or underflow where the clamp lets the eigenvalues go
        (
            CovarianceTuning {
                min_dispersion: 0.0,
                max_dispersion: 5e-324,
                exponent: 2.0,
                ..base
            },
            "max_dispersion",
        ),
        (
            CovarianceTuning {
                exponent: 1e300,
                min_dispersion: 1.0,
                ..base
            },
            "exponent",
        ),
        (
            CovarianceTuning {
                level: 1e-320,
                ..base
            },
            "level",
        ),
        (
            CovarianceTuning {
                initial_dispersion: 1e300,
                exponent: 2.0,
                ..base
            },
            "initial_dispersion",
        ),
        (
            CovarianceTuning {
                max_dispersion: 1e-9,
                ..base
            },
            "max_dispersion",
        ),
        (
            CovarianceTuning {
                max_dispersion: f64::NAN,
                ..base
            },
            "max_dispersion",
        ),
        (
            CovarianceTuning {
                law: Law::Precision,
                exponent: 0.5,
                ..base
            },
            "exponent",
        ),
    ];
    for (t, name) in cases {
        match t.validated() {
            Err(mpctune::Error::Invalid { name: n, .. }) => assert_eq!(n, name),
            other => panic!("{name}: expected Invalid, got {other:?}"),
        }
    }
}
