//! The small symmetric eigendecomposition of `SymEigen` (cyclic Jacobi for n ≤ 4, the path
//! of the per-step penalisation): matrices built from a known spectrum and a random orthogonal
//! basis, at several scales, spreads and clusters; the spectrum is recovered, `V Λ Vᵀ`
//! reproduces the matrix, the square-root factor squares back, and every case converges before
//! the sweep cap.

use faer::Mat;
use mpctune::mpc::weights::{SymEigen, JACOBI_MAX_N, JACOBI_SWEEPS};

/// xorshift64*: deterministic uniform numbers in [0, 1).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn sym(&mut self) -> f64 {
        2.0 * self.next() - 1.0
    }
}

/// A random orthogonal `n × n` matrix: the product of `n` Householder reflections.
fn orthogonal(rng: &mut Rng, n: usize) -> Mat<f64> {
    let mut q = Mat::<f64>::identity(n, n);
    for _ in 0..n {
        let v: Vec<f64> = (0..n).map(|_| rng.sym()).collect();
        let vv: f64 = v.iter().map(|x| x * x).sum();
        if vv == 0.0 {
            continue;
        }
        // q ← q (I − 2 v vᵀ / vᵀv)
        for i in 0..n {
            let qv: f64 = (0..n).map(|k| q[(i, k)] * v[k]).sum();
            for j in 0..n {
                q[(i, j)] -= 2.0 * qv * v[j] / vv;
            }
        }
    }
    q
}

/// `Q diag(l) Qᵀ`, exactly symmetric.
fn with_spectrum(q: &Mat<f64>, l: &[f64]) -> Mat<f64> {
    let n = l.len();
    let mut a = Mat::zeros(n, n);
    for i in 0..n {
        for j in 0..=i {
            let v: f64 = (0..n).map(|k| q[(i, k)] * l[k] * q[(j, k)]).sum();
            a[(i, j)] = v;
            a[(j, i)] = v;
        }
    }
    a
}

fn max_abs(m: &Mat<f64>) -> f64 {
    let mut s = 0.0f64;
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            s = s.max(m[(i, j)].abs());
        }
    }
    s
}

/// The spectra of the cases: mixed signs, graded positive (10⁻⁸…10⁴), clusters and exact ties.
fn spectrum(rng: &mut Rng, n: usize, kind: usize) -> Vec<f64> {
    match kind {
        0 => (0..n).map(|_| rng.sym()).collect(),
        1 => (0..n)
            .map(|_| 10f64.powf(12.0 * rng.next() - 8.0))
            .collect(),
        2 => {
            let base = 1.0 + rng.next();
            (0..n).map(|i| base * (1.0 + 1e-10 * i as f64)).collect()
        }
        _ => {
            let base = rng.sym();
            (0..n)
                .map(|i| if i % 2 == 0 { base } else { 2.0 * base })
                .collect()
        }
    }
}

#[test]
fn known_spectra_are_recovered_within_the_sweep_cap() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut worst_sweeps = 0;
    for n in 1..=JACOBI_MAX_N {
        let mut eig = SymEigen::new(n);
        for case in 0..2000 {
            let kind = case % 4;
            let scale = [1.0, 1e-150, 1e150, 3e-5][case / 4 % 4];
            let mut l: Vec<f64> = spectrum(&mut rng, n, kind)
                .iter()
                .map(|v| v * scale)
                .collect();
            let q = orthogonal(&mut rng, n);
            let a = with_spectrum(&q, &l);
            eig.decompose(a.as_ref()).unwrap();
            worst_sweeps = worst_sweeps.max(eig.sweeps());
            assert!(
                eig.sweeps() < JACOBI_SWEEPS,
                "n={n} case {case}: {} sweeps",
                eig.sweeps()
            );
            l.sort_by(|x, y| x.partial_cmp(y).unwrap());
            let norm = max_abs(&a).max(l.iter().fold(0.0f64, |m, v| m.max(v.abs())));
            for (i, want) in l.iter().enumerate() {
                let got = eig.value(i);
                assert!(
                    (got - want).abs() <= 1e-13 * norm,
                    "n={n} case {case}: eigenvalue {i} = {got:e}, expected {want:e}"
                );
                if i > 0 {
                    assert!(eig.value(i - 1) <= got, "n={n} case {case}: not ascending");
                }
            }
            let mut back = Mat::zeros(n, n);
            eig.reconstruct(|v| v, back.as_mut());
            for j in 0..n {
                for i in 0..n {
                    let d = (back[(i, j)] - a[(i, j)]).abs();
                    assert!(d <= 1e-14 * norm, "n={n} case {case}: V Λ Vᵀ off by {d:e}");
                }
            }
            if l[0] >= 0.0 {
                let mut s = Mat::zeros(n, n);
                eig.factor(|v| v.max(0.0).sqrt(), s.as_mut());
                for j in 0..n {
                    for i in 0..n {
                        let sts: f64 = (0..n).map(|k| s[(k, i)] * s[(k, j)]).sum();
                        let d = (sts - a[(i, j)]).abs();
                        assert!(d <= 1e-14 * norm, "n={n} case {case}: SᵀS off by {d:e}");
                    }
                }
            }
        }
    }
    println!("most sweeps: {worst_sweeps}");
}

#[test]
fn a_diagonal_matrix_needs_no_rotation() {
    let mut eig = SymEigen::new(3);
    let a = Mat::from_fn(3, 3, |i, j| if i == j { [5.0, -1.0, 5.0][i] } else { 0.0 });
    eig.decompose(a.as_ref()).unwrap();
    assert_eq!(eig.sweeps(), 0);
    assert_eq!([eig.value(0), eig.value(1), eig.value(2)], [-1.0, 5.0, 5.0]);
    let mut back = Mat::zeros(3, 3);
    eig.reconstruct(|v| v, back.as_mut());
    assert_eq!(back, a);
}

#[test]
fn an_asymmetric_input_is_decomposed_by_its_symmetric_part() {
    let mut eig = SymEigen::new(2);
    // (A + Aᵀ)/2 = [[2, 1], [1, 2]]: eigenvalues 1 and 3.
    let a = Mat::from_fn(2, 2, |i, j| [[2.0, 0.5], [1.5, 2.0]][i][j]);
    eig.decompose(a.as_ref()).unwrap();
    assert!((eig.value(0) - 1.0).abs() <= 4.0 * f64::EPSILON);
    assert!((eig.value(1) - 3.0).abs() <= 4.0 * f64::EPSILON);
}
