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
        }
    }

    /// Decomposes the symmetric part `(A + Aᵀ)/2` of `a`; eigenvalues ascending.
    pub fn decompose(&mut self, a: MatRef<'_, f64>) -> Result<()> {
        let n = a.nrows();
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
