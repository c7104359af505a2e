//! Square-root weighting of DESIGN §2.4: factors `S` with `SᵀS = Q`, built from the symmetric
//! eigendecomposition `Q = V Λ Vᵀ` as `S = Λ^{1/2} Vᵀ` (valid for semidefinite `Q` too).

use crate::linalg::scratch::Scratch;
use faer::diag::Diag;
use faer::dyn_stack::StackReq;
use faer::linalg::evd::{self_adjoint_evd, self_adjoint_evd_scratch, ComputeEigenvectors};
use faer::{Mat, MatMut, MatRef, Par};

use crate::error::{numerical, Error, Result};
use crate::mpc::model::{check_finite_mat, check_shape};

/// Workspace for the eigendecomposition `A = V Λ Vᵀ` of a small symmetric matrix.
#[derive(Clone, Debug)]
pub struct SymEigen {
    vectors: Mat<f64>,
    values: Diag<f64>,
    mapped: Diag<f64>,
    sym: Mat<f64>,
    mem: Scratch,
    /// Jacobi sweeps of the last decomposition (0 for faer's).
    sweeps: usize,
}

impl SymEigen {
    /// faer's scratch for the decomposition of an `n × n` matrix.
    fn scratch(n: usize) -> StackReq {
        self_adjoint_evd_scratch::<f64>(n, ComputeEigenvectors::Yes, Par::Seq, Default::default())
    }

    /// `f64` elements [`SymEigen::new`] allocates for `n × n` matrices (`vectors`, `sym`, two
    /// diagonals and faer's scratch), as `f64`.
    pub fn elements(n: usize) -> f64 {
        let n = n as f64;
        2.0 * n * n + 2.0 * n + (Self::scratch_bytes(n) / 8.0).ceil()
    }

    /// Bytes of [`SymEigen::scratch`] (a size beyond `usize` counted as infinite).
    fn scratch_bytes(n: f64) -> f64 {
        if n > (u32::MAX as f64) {
            return f64::INFINITY;
        }
        Self::scratch(n as usize).size_bytes() as f64
    }

    /// Allocates the workspace for `n × n` matrices.
    pub fn new(n: usize) -> Self {
        Self {
            vectors: Mat::zeros(n, n),
            values: Diag::zeros(n),
            mapped: Diag::zeros(n),
            sym: Mat::zeros(n, n),
            mem: Scratch::new(Self::scratch(n)),
            sweeps: 0,
        }
    }

    /// Decomposes the symmetric part `(A + Aᵀ)/2` of `a`; eigenvalues ascending. Up to
    /// [`JACOBI_MAX_N`] rows by cyclic Jacobi in at most [`JACOBI_SWEEPS`] sweeps (a fixed bound
    /// on the work, and high relative accuracy for definite matrices), larger ones by faer's
    /// tridiagonal QR algorithm.
    pub fn decompose(&mut self, a: MatRef<'_, f64>) -> Result<()> {
        let n = a.nrows();
        if n <= JACOBI_MAX_N {
            self.decompose_jacobi(a);
            return Ok(());
        }
        self.sweeps = 0;
        for j in 0..n {
            for i in 0..n {
                self.sym[(i, j)] = 0.5 * a[(i, j)] + 0.5 * a[(j, i)];
            }
        }
        let stack = self.mem.stack();
        self_adjoint_evd(
            self.sym.as_ref(),
            self.values.as_mut(),
            Some(self.vectors.as_mut()),
            Par::Seq,
            stack,
            Default::default(),
        )
        .map_err(|_| {
            numerical(
                "eigendecomposition",
                format!("the symmetric {n}×{n} eigendecomposition did not converge"),
            )
        })
    }

    /// [`SymEigen::decompose`] for `n ≤ JACOBI_MAX_N` on fixed-size arrays: cyclic Jacobi
    /// (Golub & Van Loan, Algorithm 8.5.3 with the threshold of Demmel & Veselić), then the
    /// eigenpairs sorted ascending (ties in their order on the diagonal).
    fn decompose_jacobi(&mut self, a: MatRef<'_, f64>) {
        const M: usize = JACOBI_MAX_N;
        let n = a.nrows();
        let mut s = [[0.0f64; M]; M];
        let mut v = [[0.0f64; M]; M];
        for i in 0..n {
            for j in 0..n {
                s[i][j] = 0.5 * a[(i, j)] + 0.5 * a[(j, i)];
            }
            v[i][i] = 1.0;
        }
        self.sweeps = jacobi_sweeps(&mut s, &mut v, n);
        let mut order = [0usize, 1, 2, 3];
        // Insertion sort of at most four indices by eigenvalue (stable).
        for k in 1..n {
            let mut m = k;
            while m > 0 && s[order[m]][order[m]] < s[order[m - 1]][order[m - 1]] {
                order.swap(m, m - 1);
                m -= 1;
            }
        }
        let mut values = self.values.column_vector_mut();
        for (k, &o) in order[..n].iter().enumerate() {
            values[k] = s[o][o];
            for i in 0..n {
                self.vectors[(i, k)] = v[i][o];
            }
        }
    }

    /// Jacobi sweeps that rotated in the last decomposition (at most [`JACOBI_SWEEPS`]; 0 for
    /// a matrix above [`JACOBI_MAX_N`] rows, decomposed by faer).
    pub fn sweeps(&self) -> usize {
        self.sweeps
    }

    /// Eigenvalue `i` (ascending order) of the last decomposition.
    pub fn value(&self, i: usize) -> f64 {
        self.values.column_vector()[i]
    }

    /// Smallest and largest eigenvalue of the last decomposition.
    pub fn extremes(&self) -> (f64, f64) {
        let n = self.vectors.nrows();
        (self.value(0), self.value(n - 1))
    }

    /// Writes `S = diag(σ(λ_i)) Vᵀ`, a square-root factor of `V diag(σ²) Vᵀ`.
    pub fn factor(&self, sigma: impl Fn(f64) -> f64, mut out: MatMut<'_, f64>) {
        let n = self.vectors.nrows();
        for i in 0..n {
            let s = sigma(self.value(i));
            for j in 0..n {
                out[(i, j)] = s * self.vectors[(j, i)];
            }
        }
    }

    /// Writes `V diag(h(λ_i)) Vᵀ`, exactly symmetric; `h` is evaluated once per eigenvalue.
    pub fn reconstruct(&mut self, h: impl Fn(f64) -> f64, mut out: MatMut<'_, f64>) {
        let n = self.vectors.nrows();
        for k in 0..n {
            self.mapped.column_vector_mut()[k] = h(self.value(k));
        }
        let hk = self.mapped.column_vector();
        for j in 0..n {
            for i in 0..=j {
                let mut acc = 0.0;
                for k in 0..n {
                    acc += self.vectors[(i, k)] * hk[k] * self.vectors[(j, k)];
                }
                out[(i, j)] = acc;
                out[(j, i)] = acc;
            }
        }
    }
}

/// Largest matrix [`SymEigen::decompose`] diagonalises by Jacobi rotations.
pub const JACOBI_MAX_N: usize = 4;

/// Most cyclic Jacobi sweeps of [`SymEigen::decompose`]: convergence is quadratic, so a
/// 3 × 3 matrix is diagonal to rounding after three or four; the bound caps the work of a step
/// whatever the data (a sweep without a rotation ends the loop earlier).
pub const JACOBI_SWEEPS: usize = 8;

/// Cyclic Jacobi on the leading `n × n` block of the symmetric `s`, accumulating the rotations
/// into `v` (`s_in = v s_out vᵀ`). The block is first scaled by a power of two (exact) so that
/// its largest entry lies in `[1, 2)`, and scaled back at the end. An off-diagonal entry is
/// annihilated unless it is below half an ulp of the geometric mean of its diagonal pair (then
/// it is set to zero: the eigenvalues move by less than their rounding). Returns the sweeps made.
fn jacobi_sweeps(
    s: &mut [[f64; JACOBI_MAX_N]; JACOBI_MAX_N],
    v: &mut [[f64; JACOBI_MAX_N]; JACOBI_MAX_N],
    n: usize,
) -> usize {
    let mut big = 0.0f64;
    for row in s.iter().take(n) {
        for x in row.iter().take(n) {
            big = big.max(x.abs());
        }
    }
    // 2^-e with 2^e ≤ big < 2^(e+1); none for zero, subnormal or non-finite blocks.
    let scale = if big.is_normal() {
        let e = (((big.to_bits() >> 52) & 0x7ff) as i64 - 1023).clamp(-1022, 1022);
        let pow2 = |k: i64| f64::from_bits(((1023 + k) as u64) << 52);
        (e != 0).then(|| (pow2(-e), pow2(e)))
    } else {
        None
    };
    if let Some((down, _)) = scale {
        for row in s.iter_mut().take(n) {
            for x in row.iter_mut().take(n) {
                *x *= down;
            }
        }
    }
    let tol2 = 0.25 * f64::EPSILON * f64::EPSILON;
    let mut sweeps = JACOBI_SWEEPS;
    for sweep in 0..JACOBI_SWEEPS {
        let mut rotated = false;
        for p in 0..n {
            for q in p + 1..n {
                let apq = s[p][q];
                if apq == 0.0 {
                    continue;
                }
                let (app, aqq) = (s[p][p], s[q][q]);
                if apq * apq <= tol2 * (app * aqq).abs() {
                    s[p][q] = 0.0;
                    s[q][p] = 0.0;
                    continue;
                }
                rotated = true;
                let (c, sn, t) = schur2(app, aqq, apq);
                s[p][p] = app - t * apq;
                s[q][q] = aqq + t * apq;
                s[p][q] = 0.0;
                s[q][p] = 0.0;
                for k in 0..n {
                    if k != p && k != q {
                        let (skp, skq) = (s[k][p], s[k][q]);
                        let np = c * skp - sn * skq;
                        let nq = sn * skp + c * skq;
                        s[k][p] = np;
                        s[p][k] = np;
                        s[k][q] = nq;
                        s[q][k] = nq;
                    }
                    let (vkp, vkq) = (v[k][p], v[k][q]);
                    v[k][p] = c * vkp - sn * vkq;
                    v[k][q] = sn * vkp + c * vkq;
                }
            }
        }
        if !rotated {
            sweeps = sweep;
            break;
        }
    }
    if let Some((_, up)) = scale {
        for i in 0..n {
            s[i][i] *= up;
        }
    }
    sweeps
}

/// `(c, s, t)` of the rotation `[[c, s], [−s, c]]` that diagonalises `[[app, apq], [apq, aqq]]`
/// (`apq ≠ 0`, entries at most 2 in magnitude), `t = s / c = tan θ`, `|θ| ≤ π/4` (Golub & Van
/// Loan's `sym.schur2`): with `d = aqq − app`, `h = 2 apq`, `r = √(d² + h²)`,
/// `t = ±h / (|d| + r)` and `c = √((|d| + r) / 2r)` (from `1 + t² = 2r / (|d| + r)`), so the two
/// square roots are not chained through a division.
/// `(h/d)²` below which `√(d² + h²)` is `|d|` to rounding (`ε/4`; then `1 + t² = 1` too).
const SMALL_ANGLE: f64 = 0.25 * f64::EPSILON;

#[inline(always)]
fn schur2(app: f64, aqq: f64, apq: f64) -> (f64, f64, f64) {
    let (d, h) = (aqq - app, 2.0 * apq);
    let (d2, h2) = (d * d, h * h);
    if h2 <= SMALL_ANGLE * d2 && d2 >= f64::MIN_POSITIVE {
        // r = |d| to rounding: t = ±h / 2|d| and c = 1 (the late rotations of a sweep).
        let t = h / (2.0 * d);
        return (1.0, t, t);
    }
    let r2 = d2 + h2;
    if r2 >= f64::MIN_POSITIVE {
        let r = r2.sqrt();
        let m = d.abs() + r;
        let t = if d >= 0.0 { h / m } else { -h / m };
        let c = (m / (2.0 * r)).sqrt();
        (c, t * c, t)
    } else {
        // Entries near the underflow threshold: the textbook form, without squares of them.
        let tau = d / h;
        let t = if tau.is_finite() {
            let r = 1.0 / (tau.abs() + (1.0 + tau * tau).sqrt());
            if tau >= 0.0 {
                r
            } else {
                -r
            }
        } else {
            0.0
        };
        let c = 1.0 / (1.0 + t * t).sqrt();
        (c, t * c, t)
    }
}

/// Whether a weight must be definite or may be semidefinite.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Definiteness {
    /// `Q ≻ 0`.
    Positive,
    /// `Q ⪰ 0`.
    SemiPositive,
}

/// Relative tolerance of the symmetry and semidefiniteness checks, scaled by `max(1, max|Q|)`.
pub const SYM_TOL: f64 = 1e-9;

/// Checks that `q` is an `n × n` finite symmetric (semi)definite weight (to [`SYM_TOL`]) and
/// returns its exact symmetric part `(Q + Qᵀ)/2` with a square-root factor `S`, `SᵀS = Q`.
pub fn sqrt_factor(
    name: &'static str,
    q: MatRef<'_, f64>,
    n: usize,
    kind: Definiteness,
) -> Result<(Mat<f64>, Mat<f64>)> {
    check_shape(name, q, n, n)?;
    check_finite_mat(name, q)?;
    let mut scale = 1.0f64;
    for j in 0..n {
        for i in 0..n {
            scale = scale.max(q[(i, j)].abs());
        }
    }
    for j in 0..n {
        for i in 0..j {
            if (q[(i, j)] - q[(j, i)]).abs() > SYM_TOL * scale {
                return Err(Error::Invalid {
                    name,
                    reason: format!(
                        "must be symmetric, but [{i}, {j}] = {} and [{j}, {i}] = {}",
                        q[(i, j)],
                        q[(j, i)]
                    ),
                });
            }
        }
    }
    let sym = Mat::from_fn(n, n, |i, j| 0.5 * q[(i, j)] + 0.5 * q[(j, i)]);
    let mut eig = SymEigen::new(n);
    eig.decompose(sym.as_ref())?;
    let (lo, _) = eig.extremes();
    match kind {
        Definiteness::Positive if lo.is_nan() || lo <= 0.0 => {
            return Err(Error::Invalid {
                name,
                reason: format!("must be positive definite, but its smallest eigenvalue is {lo:e}"),
            })
        }
        Definiteness::SemiPositive if lo.is_nan() || lo < -SYM_TOL * scale => {
            return Err(Error::Invalid {
                name,
                reason: format!(
                    "must be positive semidefinite, but its smallest eigenvalue is {lo:e}"
                ),
            })
        }
        _ => {}
    }
    let mut s = Mat::zeros(n, n);
    eig.factor(|l| l.max(0.0).sqrt(), s.as_mut());
    Ok((sym, s))
}
