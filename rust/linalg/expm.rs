//! Matrix exponential by scaling and squaring with the [m/m] Padé approximant, m ∈ {3, 5, 7,
//! 9, 13} (Higham 2005, as SciPy's `expm`), and the exact zero-order-hold discretisation built on
//! it. Written once, generic over the dimension: a fixed-size `SMatrix` (the robot's hot step)
//! stays on the stack and allocation-free, a `DMatrix` (`LinearModel::from_continuous` in
//! `mpc::model`, Python models with `continuous = True`) works for any size.

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, DimAdd, DimSum, OMatrix};

/// 1-norm thresholds `θ_m` for Padé degrees m = 3, 5, 7, 9, 13 (Higham 2005, Table 2.3).
pub(crate) const THETA: [f64; 5] = [
    1.495585217958292e-2,
    2.53939833006323e-1,
    9.504178996162932e-1,
    2.097847961257068e0,
    5.371920351148152e0,
];

/// Padé coefficients `b_j` of degree 3.
pub(crate) const B3: [f64; 4] = [120.0, 60.0, 12.0, 1.0];
/// Padé coefficients `b_j` of degree 5.
pub(crate) const B5: [f64; 6] = [30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0];
/// Padé coefficients `b_j` of degree 7.
pub(crate) const B7: [f64; 8] = [
    17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0,
];
/// Padé coefficients `b_j` of degree 9.
pub(crate) const B9: [f64; 10] = [
    17643225600.0,
    8821612800.0,
    2075673600.0,
    302702400.0,
    30270240.0,
    2162160.0,
    110880.0,
    3960.0,
    90.0,
    1.0,
];
/// Padé coefficients `b_j` of degree 13.
pub(crate) const B13: [f64; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];

/// A square matrix of dimension `D` (fixed or dynamic).
type Sq<D> = OMatrix<f64, D, D>;

/// Matrix 1-norm `‖A‖₁ = max_j Σ_i |a_ij|` (NaN-propagating).
fn one_norm<D: Dim>(a: &Sq<D>) -> f64
where
    DefaultAllocator: Allocator<D, D>,
{
    let mut best = 0.0f64;
    for j in 0..a.ncols() {
        let s: f64 = a.column(j).iter().map(|v| v.abs()).sum();
        if s.is_nan() {
            return f64::NAN;
        }
        best = best.max(s);
    }
    best
}

/// Solves `P X = Q` (both n × n) by Gaussian elimination with partial pivoting; `None` if `P`
/// is singular.
fn solve<D: Dim>(mut p: Sq<D>, mut q: Sq<D>) -> Option<Sq<D>>
where
    DefaultAllocator: Allocator<D, D>,
{
    let n = p.nrows();
    for k in 0..n {
        let mut piv = k;
        for i in k + 1..n {
            if p[(i, k)].abs() > p[(piv, k)].abs() {
                piv = i;
            }
        }
        let pivot = p[(piv, k)].abs();
        if pivot == 0.0 || pivot.is_nan() {
            return None;
        }
        if piv != k {
            p.swap_rows(k, piv);
            q.swap_rows(k, piv);
        }
        let d = p[(k, k)];
        for i in k + 1..n {
            let f = p[(i, k)] / d;
            if f != 0.0 {
                for j in k..n {
                    p[(i, j)] -= f * p[(k, j)];
                }
                for j in 0..n {
                    q[(i, j)] -= f * q[(k, j)];
                }
            }
        }
    }
    for k in (0..n).rev() {
        let d = p[(k, k)];
        for j in 0..n {
            let mut v = q[(k, j)];
            for i in k + 1..n {
                v -= p[(k, i)] * q[(i, j)];
            }
            q[(k, j)] = v / d;
        }
    }
    Some(q)
}

/// Low-degree Padé numerator/denominator parts `(U, V)` for m ∈ {3, 5, 7, 9} from `A` and `A²`.
fn pade_low<D: Dim>(a: &Sq<D>, a2: &Sq<D>, b: &[f64]) -> (Sq<D>, Sq<D>)
where
    DefaultAllocator: Allocator<D, D>,
{
    let (r, c) = a.shape_generic();
    let mut p = Sq::<D>::identity_generic(r, c);
    let mut u = &p * b[1];
    let mut v = &p * b[0];
    let mut j = 2;
    while j + 1 < b.len() {
        p = &p * a2;
        u += &p * b[j + 1];
        v += &p * b[j];
        j += 2;
    }
    (a * u, v)
}

/// Degree-13 Padé parts `(U, V)` (Higham 2005, eq. 2.2 evaluation with A², A⁴, A⁶).
fn pade13<D: Dim>(a: &Sq<D>) -> (Sq<D>, Sq<D>)
where
    DefaultAllocator: Allocator<D, D>,
{
    let b = &B13;
    let (r, c) = a.shape_generic();
    let id = Sq::<D>::identity_generic(r, c);
    let a2 = a * a;
    let a4 = &a2 * &a2;
    let a6 = &a4 * &a2;
    let u_in = &a6 * (&a6 * b[13] + &a4 * b[11] + &a2 * b[9])
        + &a6 * b[7]
        + &a4 * b[5]
        + &a2 * b[3]
        + &id * b[1];
    let v = &a6 * (&a6 * b[12] + &a4 * b[10] + &a2 * b[8])
        + &a6 * b[6]
        + &a4 * b[4]
        + &a2 * b[2]
        + &id * b[0];
    (a * u_in, v)
}

/// The Padé approximant of Higham's (2005) scaling and squaring for `‖A‖₁ = norm` (finite):
/// the coefficients of degree m ∈ {3, 5, 7, 9, 13} and the number of squarings `s` (the
/// argument is scaled by `2^−s` first; `s > 0` only with degree 13). The one choice behind
/// [`expm`], [`zoh`] and the robot's structured ZOH, so that they evaluate the same
/// approximant.
pub(crate) fn pade_choice(norm: f64) -> (&'static [f64], i32) {
    if norm <= THETA[0] {
        (&B3, 0)
    } else if norm <= THETA[1] {
        (&B5, 0)
    } else if norm <= THETA[2] {
        (&B7, 0)
    } else if norm <= THETA[3] {
        (&B9, 0)
    } else {
        (&B13, (norm / THETA[4]).log2().ceil().max(0.0) as i32)
    }
}

/// Matrix exponential `e^A` of a square matrix, fixed-size (on the stack, no allocation) or
/// dynamic, by scaling and squaring with the [m/m] Padé approximant, m ∈ {3, 5, 7, 9, 13}
/// chosen from `‖A‖₁` (Higham 2005); an all-NaN matrix if `A` is not finite or the Padé
/// denominator is singular.
pub fn expm<D: Dim>(a: &Sq<D>) -> Sq<D>
where
    DefaultAllocator: Allocator<D, D>,
{
    let (r, c) = a.shape_generic();
    assert_eq!(r.value(), c.value(), "expm: the matrix must be square");
    let nan = Sq::<D>::from_element_generic(r, c, f64::NAN);
    let norm = one_norm(a);
    if !norm.is_finite() {
        return nan;
    }
    let (u, v, s) = match pade_choice(norm) {
        (b, 0) if b.len() < 14 => {
            let (u, v) = pade_low(a, &(a * a), b);
            (u, v, 0)
        }
        (_, s) => {
            let scaled = a * 2f64.powi(-s);
            let (u, v) = pade13(&scaled);
            (u, v, s)
        }
    };
    let Some(mut r) = solve(&v - &u, &v + &u) else {
        return nan;
    };
    for _ in 0..s {
        r = &r * &r;
    }
    r
}

/// The non-trivial block of a power (or polynomial without constant term) of the ZOH's
/// augmented matrix `M = [[A_c, B_c], [0, 0]] ts` (`n = nx + nu`). Every such matrix has zero
/// bottom `nu` rows (like `M`) and zero first `k` columns, where `k` counts the leading zero
/// columns of `A_c` (like `M`; e.g. the robot's `A_c = [[0, I], [0, F]]` has `k = 3`), so it is
/// stored as its `nx × w` block, `w = n − k`, rows `0..nx`, columns `k..n`, column-major with
/// leading dimension `nx`. The product of two of them needs only the `h = nx − k` columns of the
/// left factor that meet rows `k..nx` of the right one: `2·nx·h·w` flops instead of `2n³`.
#[derive(Clone, Copy)]
struct Blocks {
    /// Rows of a block (`nx`).
    nx: usize,
    /// Leading zero columns of `A_c`.
    k: usize,
    /// Inner dimension of a product, `nx − k`.
    h: usize,
    /// Columns of a block, `nx + nu − k`.
    w: usize,
}

impl Blocks {
    /// `out = x · y` for two blocks (both without an identity part).
    #[inline(always)]
    fn mul(&self, x: &[f64], y: &[f64], out: &mut [f64]) {
        let Blocks { nx, k, h, w } = *self;
        for j in 0..w {
            let oc = &mut out[j * nx..(j + 1) * nx];
            oc.fill(0.0);
            let yc = &y[j * nx + k..j * nx + k + h];
            for l in 0..h {
                let yv = yc[l];
                for (o, &xv) in oc.iter_mut().zip(&x[l * nx..(l + 1) * nx]) {
                    *o += xv * yv;
                }
            }
        }
    }

    /// `out += c · x` over the first `w` columns.
    #[inline(always)]
    fn axpy(&self, c: f64, x: &[f64], out: &mut [f64]) {
        let len = self.nx * self.w;
        for (o, &v) in out[..len].iter_mut().zip(&x[..len]) {
            *o += c * v;
        }
    }

    /// `out = c · x` over the first `w` columns.
    #[inline(always)]
    fn scale(&self, c: f64, x: &[f64], out: &mut [f64]) {
        let len = self.nx * self.w;
        for (o, &v) in out[..len].iter_mut().zip(&x[..len]) {
            *o = c * v;
        }
    }

    /// `‖M‖₁`: the largest column sum of `|x|` (NaN-propagating), as [`one_norm`] of the whole
    /// augmented matrix (its other entries are zeros).
    #[inline(always)]
    fn one_norm(&self, x: &[f64]) -> f64 {
        let mut best = 0.0f64;
        for c in x[..self.nx * self.w].chunks_exact(self.nx) {
            let s: f64 = c.iter().map(|v| v.abs()).sum();
            if s.is_nan() {
                return f64::NAN;
            }
            best = best.max(s);
        }
        best
    }

    /// `R = (V − U)⁻¹(V + U)` from `V = b₀I + sv` and `U = su` (both as blocks). `R` has
    /// the block structure with an identity part: its first `k` columns are those of `I` and
    /// its bottom `nu` rows are `[0, I]`; its block (columns `k..n` of the top `nx` rows, with
    /// the identity's ones, i.e. full values) is returned in `su`. `V − U` is block upper
    /// triangular, `[[b₀I, D₁], [0, b₀I + D₂]]` on the top `nx` rows and columns (split at `k`),
    /// so only the `h × h` block `b₀I + D₂` is factored (Gaussian elimination with partial
    /// pivoting) and the first `k` rows follow by substitution. `sv` is overwritten with
    /// `V − U`; `false` if `b₀I + D₂` is singular.
    #[inline(always)]
    fn pade_solve(&self, b0: f64, sv: &mut [f64], su: &mut [f64]) -> bool {
        let Blocks { nx, k, h, w } = *self;
        // Right-hand side: the top rows of V + U minus those of (V − U)·[0; I] on the input
        // columns, i.e. V + U (with its b₀ on the diagonal) on the state columns and 2U on the
        // input columns.
        for j in 0..w {
            for i in 0..nx {
                let (v, u) = (sv[j * nx + i], su[j * nx + i]);
                sv[j * nx + i] = v - u;
                su[j * nx + i] = if j < h { v + u } else { 2.0 * u };
            }
            if j < h {
                su[j * nx + k + j] += b0;
            }
        }
        // `b₀I + D₂` is rows k..nx of the block's columns 0..h with b₀ on the diagonal;
        // factored in place (row c of it at offset k + c of each column).
        for l in 0..h {
            sv[l * nx + k + l] += b0;
        }
        for c in 0..h {
            let mut p = c;
            for i in c + 1..h {
                if sv[c * nx + k + i].abs() > sv[c * nx + k + p].abs() {
                    p = i;
                }
            }
            let pivot = sv[c * nx + k + p].abs();
            if pivot == 0.0 || pivot.is_nan() {
                return false;
            }
            if p != c {
                for j in 0..h {
                    sv.swap(j * nx + k + c, j * nx + k + p);
                }
                for j in 0..w {
                    su.swap(j * nx + k + c, j * nx + k + p);
                }
            }
            let d = sv[c * nx + k + c];
            for i in c + 1..h {
                let f = sv[c * nx + k + i] / d;
                if f != 0.0 {
                    for j in c..h {
                        sv[j * nx + k + i] -= f * sv[j * nx + k + c];
                    }
                    for j in 0..w {
                        su[j * nx + k + i] -= f * su[j * nx + k + c];
                    }
                }
            }
        }
        for j in 0..w {
            let (top, low) = su[j * nx..(j + 1) * nx].split_at_mut(k);
            // Rows k..nx: back-substitution with the triangular factor.
            for c in (0..h).rev() {
                let mut v = low[c];
                for i in c + 1..h {
                    v -= sv[i * nx + k + c] * low[i];
                }
                low[c] = v / sv[c * nx + k + c];
            }
            // Rows 0..k: b₀ R₁ = N₁ − D₁ R₂.
            for (r, t) in top.iter_mut().enumerate() {
                let mut v = *t;
                for (l, &x) in low.iter().enumerate() {
                    v -= sv[l * nx + r] * x;
                }
                *t = v / b0;
            }
        }
        true
    }
}

/// Zero-order hold at `ts` of `ẋ = A_c x + B_c u`: `[[A, B], [0, I]] = exp(M)`,
/// `M = [[A_c, B_c], [0, 0]] ts`, returns `(A, B)`; fixed-size (stack only, no allocation) or
/// dynamic. The caller checks shapes, finiteness and `ts > 0`.
///
/// The same scaling and squaring with the same Padé degree as [`expm`] of `M` (chosen from
/// the same `‖M‖₁`), evaluated on the non-trivial block only (see [`Blocks`]): the bottom `nu`
/// rows of every power of `M` are zero, and so are its first `k` columns when `A_c` starts
/// with `k` zero columns. For the robot (`nx = 6`, `nu = 4`, `k = 3`) a product costs 252
/// flops instead of 2000 and the Padé solve factors a 3 × 3 matrix instead of a 10 × 10 one.
/// The work is bounded: at most 6 products, one solve and `⌈log₂(‖M‖₁/θ₁₃)⌉` squarings
/// (none for `‖M‖₁ ≤ θ₁₃`). All-NaN matrices if `A_c`, `B_c` or `ts` are not finite or the
/// Padé denominator is singular.
pub fn zoh<R, C>(
    ac: &OMatrix<f64, R, R>,
    bc: &OMatrix<f64, R, C>,
    ts: f64,
) -> (OMatrix<f64, R, R>, OMatrix<f64, R, C>)
where
    R: DimAdd<C>,
    C: Dim,
    DefaultAllocator: Allocator<R, R> + Allocator<R, C> + Allocator<R, DimSum<R, C>>,
{
    let (rx, cu) = (ac.shape_generic().0, bc.shape_generic().1);
    let (nx, nu) = (rx.value(), cu.value());
    let k = (0..nx)
        .take_while(|&j| ac.column(j).iter().all(|&v| v == 0.0))
        .count();
    let bl = Blocks {
        nx,
        k,
        h: nx - k,
        w: nx + nu - k,
    };
    let blk = || OMatrix::<f64, R, DimSum<R, C>>::zeros_generic(rx, rx.add(cu));
    let nan = (
        OMatrix::<f64, R, R>::from_element_generic(rx, rx, f64::NAN),
        OMatrix::<f64, R, C>::from_element_generic(rx, cu, f64::NAN),
    );
    // S: columns k..nx of A_c ts, then B_c ts.
    let mut sm = blk();
    {
        let s = sm.as_mut_slice();
        for c in 0..bl.h {
            for (o, &v) in s[c * nx..(c + 1) * nx]
                .iter_mut()
                .zip(ac.column(k + c).iter())
            {
                *o = v * ts;
            }
        }
        for c in 0..nu {
            let o = &mut s[(bl.h + c) * nx..(bl.h + c + 1) * nx];
            for (o, &v) in o.iter_mut().zip(bc.column(c).iter()) {
                *o = v * ts;
            }
        }
    }
    let norm = bl.one_norm(sm.as_slice());
    if !norm.is_finite() {
        return nan;
    }
    let (coef, sq) = pade_choice(norm);
    if sq > 0 {
        let f = 2f64.powi(-sq);
        for v in sm.as_mut_slice() {
            *v *= f;
        }
    }
    let s = sm.as_slice();
    let (mut s2, mut p, mut t) = (blk(), blk(), blk());
    let (mut su, mut sv) = (blk(), blk());
    bl.mul(s, s, s2.as_mut_slice());
    if coef.len() < 14 {
        // u = b₁I + Σ b₂ᵢ₊₁ S²ⁱ, v = b₀I + Σ b₂ᵢ S²ⁱ (the identity parts kept apart).
        bl.scale(coef[3], s2.as_slice(), t.as_mut_slice());
        bl.scale(coef[2], s2.as_slice(), sv.as_mut_slice());
        p.copy_from(&s2);
        let mut j = 4;
        while j + 1 < coef.len() {
            bl.mul(p.as_slice(), s2.as_slice(), su.as_mut_slice());
            std::mem::swap(&mut p, &mut su);
            bl.axpy(coef[j + 1], p.as_slice(), t.as_mut_slice());
            bl.axpy(coef[j], p.as_slice(), sv.as_mut_slice());
            j += 2;
        }
    } else {
        // Higham 2005, eq. 2.2 with S², S⁴, S⁶.
        let b = &B13;
        let (mut s4, mut s6) = (blk(), blk());
        bl.mul(s2.as_slice(), s2.as_slice(), s4.as_mut_slice());
        bl.mul(s4.as_slice(), s2.as_slice(), s6.as_mut_slice());
        let (s2, s4, s6) = (s2.as_slice(), s4.as_slice(), s6.as_slice());
        // out = S⁶(c₀S⁶ + c₁S⁴ + c₂S²) + c₃S⁶ + c₄S⁴ + c₅S², p as scratch.
        let mut half = |c: [f64; 6], out: &mut [f64]| {
            bl.scale(c[0], s6, p.as_mut_slice());
            bl.axpy(c[1], s4, p.as_mut_slice());
            bl.axpy(c[2], s2, p.as_mut_slice());
            bl.mul(s6, p.as_slice(), out);
            bl.axpy(c[3], s6, out);
            bl.axpy(c[4], s4, out);
            bl.axpy(c[5], s2, out);
        };
        half([b[13], b[11], b[9], b[7], b[5], b[3]], t.as_mut_slice());
        half([b[12], b[10], b[8], b[6], b[4], b[2]], sv.as_mut_slice());
    }
    // U = M u = b₁ S + S · (u − b₁I).
    bl.mul(s, t.as_slice(), su.as_mut_slice());
    bl.axpy(coef[1], s, su.as_mut_slice());
    if !bl.pade_solve(coef[0], sv.as_mut_slice(), su.as_mut_slice()) {
        return nan;
    }
    // R² from R's block Z: Z·Z over the h inner columns, plus the identity columns of R
    // (rows 0..k of Z) and, on the input columns, Z itself (the bottom-right I of R).
    for _ in 0..sq {
        let (z, zz) = (su.as_slice(), t.as_mut_slice());
        bl.mul(z, z, zz);
        for j in 0..bl.w {
            for i in 0..k {
                zz[j * nx + i] += z[j * nx + i];
            }
            if j >= bl.h {
                for i in 0..nx {
                    zz[j * nx + i] += z[j * nx + i];
                }
            }
        }
        std::mem::swap(&mut su, &mut t);
    }
    let r = su.as_slice();
    let mut ad = OMatrix::<f64, R, R>::identity_generic(rx, rx);
    for c in 0..bl.h {
        ad.column_mut(k + c)
            .copy_from_slice(&r[c * nx..(c + 1) * nx]);
    }
    let bd = OMatrix::<f64, R, C>::from_fn_generic(rx, cu, |i, j| r[(bl.h + j) * nx + i]);
    (ad, bd)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, Matrix2, Matrix3, Matrix6, SMatrix};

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

    /// Reference `e^A`: Taylor series (40 terms) of `A / 2^j` with ‖A/2^j‖₁ ≤ 1/8, then j squarings.
    fn taylor(a: &DMatrix<f64>) -> DMatrix<f64> {
        let norm = one_norm(a);
        let j = if norm > 0.125 {
            (norm / 0.125).log2().ceil() as i32
        } else {
            0
        };
        let x = a * 2f64.powi(-j);
        let n = a.nrows();
        let mut term = DMatrix::<f64>::identity(n, n);
        let mut sum = term.clone();
        for k in 1..40 {
            term = &term * &x / k as f64;
            sum += &term;
        }
        for _ in 0..j {
            sum = &sum * &sum;
        }
        sum
    }

    fn rel(x: &DMatrix<f64>, y: &DMatrix<f64>) -> f64 {
        (x - y).amax() / y.amax()
    }

    /// Relative max-norm difference `max|X − Y| / max|Y|` of fixed-size matrices.
    fn rel_s<const N: usize, const M: usize>(
        x: &SMatrix<f64, N, M>,
        y: &SMatrix<f64, N, M>,
    ) -> f64 {
        (x - y).amax() / y.amax()
    }

    /// The dynamic-size copy of a fixed-size matrix.
    fn dyn_of<const N: usize, const M: usize>(a: &SMatrix<f64, N, M>) -> DMatrix<f64> {
        DMatrix::from_fn(N, M, |i, j| a[(i, j)])
    }

    #[test]
    fn random_sizes_against_taylor_at_every_pade_degree() {
        let mut rng = Lcg(11);
        for n in [1usize, 2, 3, 5, 8, 13] {
            for &scale in &[1e-3, 1e-2, 0.2, 0.8, 1.8, 4.0, 12.0, 40.0] {
                let mut a = DMatrix::from_fn(n, n, |_, _| rng.next());
                a *= scale / one_norm(&a);
                let r = rel(&expm(&a), &taylor(&a));
                assert!(r <= 1e-12, "n = {n}, norm {scale}: rel err {r:e}");
            }
        }
    }

    #[test]
    fn fixed_and_dynamic_sizes_agree() {
        // The same code instantiated twice: nalgebra multiplies fixed sizes column by column and
        // dynamic ones above 5 × 5 with `matrixmultiply`, so they agree to rounding only.
        let mut rng = Lcg(5);
        for &scale in &[1e-3, 0.2, 1.8, 40.0] {
            let a = SMatrix::<f64, 10, 10>::from_fn(|_, _| rng.next() * scale);
            let r = rel(&expm(&dyn_of(&a)), &dyn_of(&expm(&a)));
            assert!(r <= 1e-13, "scale {scale}: {r:e}");
        }
    }

    #[test]
    fn fixed_size_rotation_generator_gives_cos_sin() {
        for t in [1e-3, 0.01, 0.2, 0.9, 2.0, 5.0, 10.0, 100.0] {
            let a = Matrix2::new(0.0, -t, t, 0.0);
            let e = expm(&a);
            let (s, c) = f64::sin_cos(t);
            let want = Matrix2::new(c, -s, s, c);
            assert!((e - want).amax() < 1e-13 * t.max(1.0), "t = {t}: {e}");
        }
    }

    #[test]
    fn fixed_size_nilpotent_and_diagonal_closed_forms() {
        let n = Matrix3::new(0.0, 2.0, -3.0, 0.0, 0.0, 5.0, 0.0, 0.0, 0.0);
        for t in [0.001, 0.1, 1.0, 3.0, 30.0] {
            let a = n * t;
            let want = Matrix3::identity() + a + a * a / 2.0;
            assert!(rel_s(&expm(&a), &want) < 1e-13, "t = {t}");
        }
        for d in [[0.001, -0.002, 0.003], [1.0, -2.0, 0.5], [10.0, -20.0, 3.0]] {
            let a = Matrix3::from_diagonal(&d.into());
            let e = expm(&a);
            for i in 0..3 {
                assert!((e[(i, i)] / d[i].exp() - 1.0).abs() < 1e-13, "{d:?}");
            }
            assert_eq!(e[(0, 1)], 0.0);
        }
        assert_eq!(expm(&Matrix3::zeros()), Matrix3::identity());
    }

    #[test]
    fn fixed_size_10x10_against_taylor_at_every_pade_degree() {
        let mut rng = Lcg(42);
        for &scale in &[1e-3, 1e-2, 0.2, 0.8, 1.8, 4.0, 12.0, 40.0] {
            for _ in 0..5 {
                let mut a = SMatrix::<f64, 10, 10>::from_fn(|_, _| rng.next());
                a *= scale / one_norm(&a);
                let r = rel(&dyn_of(&expm(&a)), &taylor(&dyn_of(&a)));
                assert!(r <= 1e-12, "norm {scale}: rel err {r:e}");
            }
        }
    }

    #[test]
    fn fixed_size_exp_a_times_exp_minus_a_is_identity() {
        let mut rng = Lcg(7);
        let a = Matrix6::from_fn(|_, _| rng.next());
        let p = expm(&a) * expm(&(-a));
        assert!((p - Matrix6::identity()).amax() < 1e-13);
        let mut bad = Matrix2::zeros();
        bad[(0, 1)] = f64::NAN;
        assert!(expm(&bad).iter().all(|v| v.is_nan()));
    }

    /// `exp([[A_c, B_c], [0, 0]] ts)` in full, by [`expm`] and by the Taylor reference.
    fn augmented(ac: &DMatrix<f64>, bc: &DMatrix<f64>, ts: f64) -> DMatrix<f64> {
        let (nx, nu) = (ac.nrows(), bc.ncols());
        let mut m = DMatrix::zeros(nx + nu, nx + nu);
        m.view_mut((0, 0), (nx, nx)).copy_from(&(ac * ts));
        m.view_mut((0, nx), (nx, nu)).copy_from(&(bc * ts));
        m
    }

    #[test]
    fn block_zoh_equals_the_full_exponential_at_every_degree_and_zero_column_count() {
        // Random A_c with its first k columns zero (k = 0: general; k = nx: A_c = 0), the
        // augmented 1-norm set to hit each Padé degree and the squaring branch.
        let mut rng = Lcg(23);
        for (nx, nu) in [(1usize, 1usize), (2, 1), (3, 2), (6, 4), (5, 7), (9, 3)] {
            for k in [0, 1, nx / 2, nx] {
                for &norm in &[1e-3, 1e-2, 0.2, 0.8, 1.8, 4.0, 12.0, 40.0] {
                    let ac = DMatrix::from_fn(nx, nx, |_, j| if j < k { 0.0 } else { rng.next() });
                    let bc = DMatrix::from_fn(nx, nu, |_, _| rng.next());
                    let ts = norm / one_norm(&augmented(&ac, &bc, 1.0));
                    let full = expm(&augmented(&ac, &bc, ts));
                    let want = taylor(&augmented(&ac, &bc, ts));
                    let (ad, bd) = zoh(&ac, &bc, ts);
                    let mut got = DMatrix::identity(nx + nu, nx + nu);
                    got.view_mut((0, 0), (nx, nx)).copy_from(&ad);
                    got.view_mut((0, nx), (nx, nu)).copy_from(&bd);
                    let case = format!("nx {nx}, nu {nu}, k {k}, norm {norm}");
                    assert!(rel(&got, &full) <= 1e-13, "{case}: {:e}", rel(&got, &full));
                    assert!(rel(&got, &want) <= 1e-12, "{case}: {:e}", rel(&got, &want));
                }
            }
        }
    }

    #[test]
    fn block_zoh_keeps_the_relative_accuracy_of_fast_decaying_modes() {
        // ‖M‖₁ up to 40: degree 13 with 3 squarings; e^{λ ts} down to 4e-18 keeps its relative
        // accuracy (the squarings work on R itself, not on R − I).
        let lam = [-0.5, -7.5, -20.0, -40.0];
        let ac = SMatrix::<f64, 4, 4>::from_diagonal(&lam.into());
        let bc = SMatrix::<f64, 4, 1>::from_element(1.0);
        let (ad, bd) = zoh(&ac, &bc, 1.0);
        for (i, &l) in lam.iter().enumerate() {
            let e = l.exp();
            assert!(
                (ad[(i, i)] - e).abs() <= 1e-13 * e,
                "{l}: {:e}",
                ad[(i, i)] / e - 1.0
            );
            let b = (e - 1.0) / l;
            assert!((bd[i] - b).abs() <= 1e-14 * b.abs(), "{l}");
        }
    }

    #[test]
    fn block_zoh_of_non_finite_input_is_nan() {
        let ac = Matrix2::new(0.0, 1.0, 0.0, f64::INFINITY);
        let bc = SMatrix::<f64, 2, 1>::new(0.0, 1.0);
        let (ad, bd) = zoh(&ac, &bc, 0.1);
        assert!(ad.iter().chain(bd.iter()).all(|v| v.is_nan()));
        let (ad, bd) = zoh(&Matrix2::zeros(), &bc, f64::NAN);
        assert!(ad.iter().chain(bd.iter()).all(|v| v.is_nan()));
        // A_c = 0: e^M = I + M exactly.
        let (ad, bd) = zoh(&Matrix2::zeros(), &bc, 0.5);
        assert_eq!(ad, Matrix2::identity());
        assert_eq!(bd, bc * 0.5);
    }

    #[test]
    fn zoh_fixed_and_dynamic_agree() {
        let mut rng = Lcg(9);
        let ac = Matrix6::from_fn(|_, _| rng.next() * 3.0);
        let bc = SMatrix::<f64, 6, 4>::from_fn(|_, _| rng.next());
        for ts in [1e-3, 0.02, 0.5, 3.0] {
            let (ad, bd) = zoh(&ac, &bc, ts);
            let (add, bdd) = zoh(&dyn_of(&ac), &dyn_of(&bc), ts);
            assert!(rel(&add, &dyn_of(&ad)) <= 1e-13, "ts = {ts}");
            assert!(rel(&bdd, &dyn_of(&bd)) <= 1e-13, "ts = {ts}");
        }
    }

    #[test]
    fn rotation_and_non_finite() {
        let t = 3.0;
        let a = DMatrix::from_row_slice(2, 2, &[0.0, -t, t, 0.0]);
        let e = expm(&a);
        let (s, c) = f64::sin_cos(t);
        let want = DMatrix::from_row_slice(2, 2, &[c, -s, s, c]);
        assert!((e - want).amax() < 1e-13);
        let mut bad = DMatrix::<f64>::zeros(3, 3);
        bad[(1, 2)] = f64::INFINITY;
        assert!(expm(&bad).iter().all(|v| v.is_nan()));
        assert_eq!(expm(&DMatrix::zeros(4, 4)), DMatrix::identity(4, 4));
    }

    #[test]
    fn zoh_of_double_integrators() {
        let mut ac = Matrix6::zeros();
        ac.fixed_view_mut::<3, 3>(0, 3).fill_with_identity();
        let mut rng = Lcg(3);
        let g = SMatrix::<f64, 3, 4>::from_fn(|_, _| rng.next());
        let mut bc = SMatrix::<f64, 6, 4>::zeros();
        bc.fixed_view_mut::<3, 4>(3, 0).copy_from(&g);
        let ts = 0.02;
        let (ad, bd) = zoh(&ac, &bc, ts);
        let mut ad_want = Matrix6::identity();
        ad_want.fixed_view_mut::<3, 3>(0, 3).fill_diagonal(ts);
        assert!((ad - ad_want).amax() < 1e-15);
        assert!((bd.fixed_view::<3, 4>(0, 0) - g * (ts * ts / 2.0)).amax() < 1e-16);
        assert!((bd.fixed_view::<3, 4>(3, 0) - g * ts).amax() < 1e-16);
    }

    #[test]
    fn zoh_of_first_order_lags() {
        // ẋ_i = a_i x_i + u: A = e^{a ts}, B = (e^{a ts} − 1) / a.
        let a = [-3.0, -0.5, 0.0, 1.0, -20.0, 2.0];
        let ac = Matrix6::from_diagonal(&a.into());
        let mut bc = SMatrix::<f64, 6, 4>::zeros();
        for i in 0..6 {
            bc[(i, i % 4)] = 1.0;
        }
        let ts = 0.3;
        let (ad, bd) = zoh(&ac, &bc, ts);
        for i in 0..6 {
            let e = (a[i] * ts).exp();
            let b = if a[i] == 0.0 { ts } else { (e - 1.0) / a[i] };
            assert!((ad[(i, i)] - e).abs() < 1e-14 * e);
            assert!((bd[(i, i % 4)] - b).abs() < 1e-14);
        }
    }
}
