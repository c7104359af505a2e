//! The robot's exact zero-order hold: the fixed-size (6 states, 4 inputs, stack only) use of the
//! one generic [`crate::linalg::expm`], and its closed form for the robot's structure
//! `A_c = [[0, I], [0, F]]`, `B_c = [[0], [G]]` on 3 × 3 blocks.

use nalgebra::{Matrix6, SMatrix};

pub use crate::linalg::expm::expm;
use crate::linalg::expm::pade_choice;

/// A 3 × 3 block, row-major.
type M3 = [[f64; 3]; 3];
/// A 3 × 4 block, row-major.
type M34 = [[f64; 4]; 3];

#[inline(always)]
fn mul3(a: &M3, b: &M3) -> M3 {
    std::array::from_fn(|i| {
        std::array::from_fn(|j| a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j])
    })
}

#[inline(always)]
fn mul34(a: &M3, b: &M34) -> M34 {
    std::array::from_fn(|i| {
        std::array::from_fn(|j| a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j])
    })
}

/// `c I + x`.
#[inline(always)]
fn shift(c: f64, mut x: M3) -> M3 {
    for (i, r) in x.iter_mut().enumerate() {
        r[i] += c;
    }
    x
}

/// `Σ_j c_j X^j` by Horner's rule (`c` non-empty).
#[inline(always)]
fn horner(x: &M3, c: &[f64]) -> M3 {
    let n = c.len();
    if n == 1 {
        return shift(c[0], [[0.0; 3]; 3]);
    }
    let mut p: M3 = std::array::from_fn(|i| std::array::from_fn(|j| c[n - 1] * x[i][j]));
    p = shift(c[n - 2], p);
    for &cj in c[..n - 2].iter().rev() {
        p = shift(cj, mul3(x, &p));
    }
    p
}

/// Zero-order hold at `ts`: `[[A, B], [0, I]] = exp([[A_c, B_c], [0, 0]] ts)`, returns `(A, B)`.
/// `ts` must be positive and finite (checked by the caller, [`super::MovingSlide::discretize`]).
///
/// For the robot's structure (`A_c = [[0, I], [0, F]]`, `B_c = [[0], [G]]`, exactly) the same
/// Padé approximant of the same degree, with the same scaling and squaring, as the general
/// [`crate::linalg::expm::zoh`] (chosen from the same `‖M‖₁`), evaluated on 3 × 3 blocks (see
/// [`zoh_structured`]); any other input goes the general way.
pub fn zoh(
    ac: &Matrix6<f64>,
    bc: &SMatrix<f64, 6, 4>,
    ts: f64,
) -> (Matrix6<f64>, SMatrix<f64, 6, 4>) {
    let structured = (0..6).all(|i| (0..3).all(|j| ac[(i, j)] == 0.0))
        && (0..3).all(|i| (0..3).all(|j| ac[(i, 3 + j)] == if i == j { 1.0 } else { 0.0 }))
        && (0..3).all(|i| (0..4).all(|j| bc[(i, j)] == 0.0));
    if structured {
        let f: M3 = std::array::from_fn(|i| std::array::from_fn(|j| ac[(3 + i, 3 + j)]));
        let g: M34 = std::array::from_fn(|i| std::array::from_fn(|j| bc[(3 + i, j)]));
        zoh_structured(&f, &g, ts)
    } else {
        crate::linalg::expm::zoh(ac, bc, ts)
    }
}

/// The ZOH of `A_c = [[0, I], [0, F]]`, `B_c = [[0], [G]]` at `ts`.
///
/// With `T = ts`, `Φ = T F`, `Γ = T G`, every polynomial `p(M)` of the augmented matrix
/// `M = [[0, T I, 0], [0, Φ, Γ], [0, 0, 0]]` is `[[p₀ I, T q₁(Φ), T q₂(Φ) Γ], [0, p(Φ), q₁(Φ) Γ],
/// [0, 0, p₀ I]]` with `q₁ = (p − p₀)/Φ`, `q₂ = (q₁ − p₁)/Φ` (as polynomials). So for the
/// Padé parts `V = b₀I + Φ²V₀`, `U = Φ U₀`, `U₀ = b₁I + Φ²W₀` (even and odd coefficients by
/// Horner in `Φ²`), `R = (V − U)⁻¹(V + U)` is, block by block, `R₂₂ = (V − U)⁻¹(V + U)`,
/// `R₂₃ = (V − U)⁻¹ 2U₀Γ`, `R₁₂ = T(n₁ − a₁R₂₂)/b₀`, `R₁₃ = T(2ΦW₀Γ − a₁R₂₃)/b₀` with
/// `n₁ = ΦV₀ + U₀`, `a₁ = ΦV₀ − U₀`: one 3 × 3 solve (partial pivoting) and a dozen 3 × 3
/// products. The degree m ∈ {3, 5, 7, 9, 13} and the squarings `s = ⌈log₂(‖M‖₁/θ₁₃)⌉` (none
/// for `‖M‖₁ ≤ θ₁₃`) are those of the general `zoh`; the work is bounded by degree 13 and `s`.
/// All-NaN matrices if the input is not finite or `V − U` is singular.
pub(super) fn zoh_structured(f: &M3, g: &M34, ts: f64) -> (Matrix6<f64>, SMatrix<f64, 6, 4>) {
    let nan = (
        Matrix6::from_element(f64::NAN),
        SMatrix::<f64, 6, 4>::from_element(f64::NAN),
    );
    let mut t = ts;
    let mut phi: M3 = std::array::from_fn(|i| std::array::from_fn(|j| f[i][j] * ts));
    let mut gam: M34 = std::array::from_fn(|i| std::array::from_fn(|j| g[i][j] * ts));
    // ‖M‖₁: columns of [[T I], [Φ]] and of Γ.
    let mut norm = 0.0f64;
    for j in 0..3 {
        let s = t.abs() + phi[0][j].abs() + phi[1][j].abs() + phi[2][j].abs();
        if s.is_nan() {
            return nan;
        }
        norm = norm.max(s);
    }
    for j in 0..4 {
        let s = gam[0][j].abs() + gam[1][j].abs() + gam[2][j].abs();
        if s.is_nan() {
            return nan;
        }
        norm = norm.max(s);
    }
    if !norm.is_finite() {
        return nan;
    }
    let (b, sq) = pade_choice(norm);
    if sq > 0 {
        let c = 2f64.powi(-sq);
        t *= c;
        for r in phi.iter_mut() {
            for v in r.iter_mut() {
                *v *= c;
            }
        }
        for r in gam.iter_mut() {
            for v in r.iter_mut() {
                *v *= c;
            }
        }
    }
    let m = b.len();
    let even: [f64; 7] = std::array::from_fn(|j| if 2 * j + 2 < m { b[2 * j + 2] } else { 0.0 });
    let odd: [f64; 7] = std::array::from_fn(|j| if 2 * j + 3 < m { b[2 * j + 3] } else { 0.0 });
    let half = (m - 2) / 2;
    let phi2 = mul3(&phi, &phi);
    let v0 = horner(&phi2, &even[..half]);
    let w0 = horner(&phi2, &odd[..half]);
    let u0 = shift(b[1], mul3(&phi2, &w0));
    let v = shift(b[0], mul3(&phi2, &v0));
    let u = mul3(&phi, &u0);
    let ve = mul3(&phi, &v0);
    let w = mul3(&phi, &w0);
    let sub = |x: &M3, y: &M3| -> M3 {
        std::array::from_fn(|i| std::array::from_fn(|j| x[i][j] - y[i][j]))
    };
    let add = |x: &M3, y: &M3| -> M3 {
        std::array::from_fn(|i| std::array::from_fn(|j| x[i][j] + y[i][j]))
    };
    let mut a = sub(&v, &u);
    let a1 = sub(&ve, &u0);
    let n1 = add(&ve, &u0);
    // Right-hand sides [V + U | 2 U₀ Γ] (3 × 7).
    let p = add(&v, &u);
    let ug = mul34(&u0, &gam);
    let mut rhs: [[f64; 7]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| if j < 3 { p[i][j] } else { 2.0 * ug[i][j - 3] })
    });
    // Gaussian elimination with partial pivoting on A = V − U.
    for c in 0..3 {
        let mut piv = c;
        for i in c + 1..3 {
            if a[i][c].abs() > a[piv][c].abs() {
                piv = i;
            }
        }
        let pv = a[piv][c].abs();
        if pv == 0.0 || pv.is_nan() {
            return nan;
        }
        a.swap(c, piv);
        rhs.swap(c, piv);
        for i in c + 1..3 {
            let l = a[i][c] / a[c][c];
            for j in c..3 {
                a[i][j] -= l * a[c][j];
            }
            for j in 0..7 {
                rhs[i][j] -= l * rhs[c][j];
            }
        }
    }
    for c in (0..3).rev() {
        for j in 0..7 {
            let mut s = rhs[c][j];
            for i in c + 1..3 {
                s -= a[c][i] * rhs[i][j];
            }
            rhs[c][j] = s / a[c][c];
        }
    }
    let mut r22: M3 = std::array::from_fn(|i| std::array::from_fn(|j| rhs[i][j]));
    let mut r23: M34 = std::array::from_fn(|i| std::array::from_fn(|j| rhs[i][3 + j]));
    let tb = t / b[0];
    let ar22 = mul3(&a1, &r22);
    let mut r12: M3 =
        std::array::from_fn(|i| std::array::from_fn(|j| tb * (n1[i][j] - ar22[i][j])));
    let wg = mul34(&w, &gam);
    let ar23 = mul34(&a1, &r23);
    let mut r13: M34 =
        std::array::from_fn(|i| std::array::from_fn(|j| tb * (2.0 * wg[i][j] - ar23[i][j])));
    // R² of R = [[I, X, Y], [0, Z, W], [0, 0, I]] is [[I, X + XZ, 2Y + XW], [0, Z², ZW + W], [0, 0, I]].
    for _ in 0..sq {
        let xz = mul3(&r12, &r22);
        let xw = mul34(&r12, &r23);
        let zw = mul34(&r22, &r23);
        let zz = mul3(&r22, &r22);
        for i in 0..3 {
            for j in 0..3 {
                r12[i][j] += xz[i][j];
            }
            for j in 0..4 {
                r13[i][j] = 2.0 * r13[i][j] + xw[i][j];
                r23[i][j] += zw[i][j];
            }
        }
        r22 = zz;
    }
    let mut ad = Matrix6::identity();
    let mut bd = SMatrix::<f64, 6, 4>::zeros();
    for i in 0..3 {
        for j in 0..3 {
            ad[(i, 3 + j)] = r12[i][j];
            ad[(3 + i, 3 + j)] = r22[i][j];
        }
        for j in 0..4 {
            bd[(i, j)] = r13[i][j];
            bd[(3 + i, j)] = r23[i][j];
        }
    }
    (ad, bd)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::expm::THETA;

    /// Deterministic pseudo-random numbers in [−1, 1] (64-bit LCG).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    fn robot_shaped(rng: &mut Lcg, fs: f64, gs: f64) -> (Matrix6<f64>, SMatrix<f64, 6, 4>) {
        let mut ac = Matrix6::zeros();
        for i in 0..3 {
            ac[(i, 3 + i)] = 1.0;
            for j in 0..3 {
                ac[(3 + i, 3 + j)] = rng.next() * fs;
            }
        }
        let bc = SMatrix::<f64, 6, 4>::from_fn(|i, _| if i < 3 { 0.0 } else { rng.next() * gs });
        (ac, bc)
    }

    /// `‖[[A_c, B_c], [0, 0]] ts‖₁`.
    fn aug_norm(ac: &Matrix6<f64>, bc: &SMatrix<f64, 6, 4>, ts: f64) -> f64 {
        let a = (0..6).map(|j| ac.column(j).abs().sum() * ts);
        let b = (0..4).map(|j| bc.column(j).abs().sum() * ts);
        a.chain(b).fold(0.0, f64::max)
    }

    #[test]
    fn structured_zoh_equals_the_general_one_at_every_degree_and_squaring() {
        let mut rng = Lcg(77);
        let mut seen = [false; 5];
        let mut worst = 0.0f64;
        for &fs in &[0.01, 1.0, 7.0, 30.0, 200.0] {
            for &gs in &[0.05, 1.0, 20.0] {
                for &ts in &[1e-3, 0.02, 0.1, 0.5, 2.0] {
                    let (ac, bc) = robot_shaped(&mut rng, fs, gs);
                    let norm = aug_norm(&ac, &bc, ts);
                    let deg = THETA.iter().position(|&t| norm <= t).unwrap_or(4);
                    seen[deg] = true;
                    let (ad, bd) = zoh(&ac, &bc, ts);
                    let (ad0, bd0) = crate::linalg::expm::zoh(&ac, &bc, ts);
                    let ra = (ad - ad0).amax() / ad0.amax();
                    let rb = (bd - bd0).amax() / bd0.amax();
                    worst = worst.max(ra).max(rb);
                    let case = format!("fs {fs}, gs {gs}, ts {ts}, norm {norm}");
                    assert!(ra <= 1e-13 && rb <= 1e-13, "{case}: {ra:e} {rb:e}");
                    // The structure is exact: the identity and zero blocks.
                    for i in 0..6 {
                        for j in 0..3 {
                            assert_eq!(ad[(i, j)], if i == j { 1.0 } else { 0.0 });
                        }
                    }
                }
            }
        }
        println!("structured vs general zoh: worst relative {worst:e}");
        assert_eq!(seen, [true; 5], "every Padé degree exercised");
    }

    #[test]
    fn structured_zoh_of_non_finite_input_is_nan_and_other_shapes_go_the_general_way() {
        let mut rng = Lcg(5);
        let (mut ac, bc) = robot_shaped(&mut rng, 1.0, 1.0);
        ac[(4, 4)] = f64::INFINITY;
        let (ad, bd) = zoh(&ac, &bc, 0.02);
        assert!(ad.iter().chain(bd.iter()).all(|v| v.is_nan()));
        // A general A_c (top-left block non-zero): the general ZOH, bit for bit.
        let (mut ac, bc) = robot_shaped(&mut rng, 1.0, 1.0);
        ac[(0, 0)] = 0.5;
        assert_eq!(
            zoh(&ac, &bc, 0.02),
            crate::linalg::expm::zoh(&ac, &bc, 0.02)
        );
    }
}
