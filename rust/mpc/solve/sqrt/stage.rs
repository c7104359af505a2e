//! The kernels of one stage of the square-root recursion, each in its two copies (`FMA = true`
//! for the AVX2 + FMA build, `false` for the portable one, see
//! [`crate::linalg::kernels::simd`]): the stage's Householder QR ([`stage_qr`], and
//! [`stage_qr_v`] on four-lane groups for the robot's row counts), its Gram entries
//! ([`stage_gram`]), the application of its stored reflectors to a vector ([`apply_stage`],
//! [`apply_stage_v`]) and the column build of the stage matrix ([`build_col`]).
//! [`super::SqrtWorkspace`] sequences them over the horizon.

use crate::linalg::kernels::{axpy8_with, dot8_with, madd};
use crate::linalg::lanes::{vdot, vload, vstore, V4};

/// Rows of a stage: the compile-time `MP` when non-zero (the robot's shapes, so that every
/// column operation is straight-line vector code), else the run-time `m`.
#[inline(always)]
pub(super) fn rows<const MP: usize>(m: usize) -> usize {
    if MP > 0 {
        MP
    } else {
        m
    }
}

/// The columns `cnt..c` of a stage that gets no reflector (a stage that eliminates its u-columns
/// only, see [`super::SqrtWorkspace::plan`]): `g_j = 0`, `u_j = 0` and their Gram entries zero, so
/// that every later application of the stage's reflectors leaves those rows as they are.
#[inline(always)]
pub(super) fn no_reflectors<const FUSED: bool>(
    m: usize,
    cnt: usize,
    c: usize,
    us: &mut [f64],
    g: &mut [f64],
    f: &mut [f64],
) {
    for j in cnt..c {
        g[j] = 0.0;
        us[j * m..(j + 1) * m].fill(0.0);
        if !FUSED {
            for l in 0..j {
                f[l * c + j] = 0.0;
            }
        }
    }
}

/// Householder QR of the first `cnt` columns of one stage, the column-major `m × c` matrix `st` (`m` a multiple of 8, rows
/// past the true row count zero): `R` on and above the diagonal, zeros below. The reflectors
/// `H_j = I − g_j u_j u_jᵀ` are kept unnormalised (`u_j` = the column below the diagonal with
/// `α − β` at row `j`, `g_j = 1/(β(β − α))`), as full-length columns of `us` (zero above row `j`),
/// so that no division sits between a column's norm and the update of the next column, and the
/// dots of column `j` with the trailing columns run beside its norm. `f` receives the scaled
/// Gram entries `f[l·c + j] = g_j u_jᵀ u_l` (`l < j`) that [`apply_stage`] needs; `d` is
/// scratch of length ≥ `c`. With `FUSED` the Gram entries are not formed (`f` untouched) and
/// the reflectors are applied to the extra column `rhs` (length `m`) as to the trailing
/// columns, so that it leaves as `Qᵀ rhs` (the augmented least-squares QR).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn stage_qr<const FMA: bool, const MP: usize, const FUSED: bool>(
    m: usize,
    c: usize,
    cnt: usize,
    st: &mut [f64],
    us: &mut [f64],
    g: &mut [f64],
    f: &mut [f64],
    d: &mut [f64],
    rhs: &mut [f64],
) {
    let m = rows::<MP>(m);
    no_reflectors::<FUSED>(m, cnt, c, us, g, f);
    for j in 0..cnt {
        let (done, rest) = us.split_at_mut(j * m);
        let u = &mut rest[..m];
        let (head, tail) = st.split_at_mut((j + 1) * m);
        let col = &mut head[j * m..];
        for r in 0..m {
            u[r] = if r > j { col[r] } else { 0.0 };
        }
        let sq = dot8_with::<FMA>(u, u);
        for (dk, ck) in d.iter_mut().zip(tail.chunks_exact(m)) {
            *dk = dot8_with::<FMA>(u, ck);
        }
        let db = if FUSED {
            dot8_with::<FMA>(u, &rhs[..m])
        } else {
            0.0
        };
        if sq == 0.0 {
            g[j] = 0.0;
            if !FUSED {
                for l in 0..j {
                    f[l * c + j] = 0.0;
                }
            }
            continue;
        }
        let alpha = col[j];
        let norm = (alpha * alpha + sq).sqrt();
        let beta = if alpha > 0.0 { -norm } else { norm };
        let uj = alpha - beta;
        let gj = -1.0 / (beta * uj);
        u[j] = uj;
        g[j] = gj;
        for r in 0..m {
            if r > j {
                col[r] = 0.0;
            }
        }
        col[j] = beta;
        let u: &[f64] = u;
        for (dk, ck) in d.iter().zip(tail.chunks_exact_mut(m)) {
            let s = gj * madd::<FMA>(uj, ck[j], *dk);
            axpy8_with::<FMA>(-s, u, ck);
        }
        if FUSED {
            let s = gj * madd::<FMA>(uj, rhs[j], db);
            axpy8_with::<FMA>(-s, u, &mut rhs[..m]);
        } else {
            for (l, ul) in done.chunks_exact(m).enumerate() {
                f[l * c + j] = gj * dot8_with::<FMA>(u, ul);
            }
        }
    }
}

/// The scaled Gram entries `f[l·c + j] = g_j u_jᵀ u_l` (`l < j`) of one stage from its stored
/// reflectors, exactly as [`stage_qr`] forms them (same dots, so the same bits): for a
/// [`SqrtWorkspace::solve`] after a [`SqrtWorkspace::factor_solve`].
#[inline(always)]
pub(super) fn stage_gram<const FMA: bool, const MP: usize>(
    m: usize,
    c: usize,
    us: &[f64],
    g: &[f64],
    f: &mut [f64],
) {
    let m = rows::<MP>(m);
    for j in 0..c {
        let (done, rest) = us.split_at(j * m);
        let u = &rest[..m];
        for (l, ul) in done.chunks_exact(m).enumerate() {
            f[l * c + j] = if g[j] == 0.0 {
                0.0
            } else {
                match m {
                    16 => g[j] * vdot::<FMA, 4>(&vload(u), &vload(ul)),
                    24 => g[j] * vdot::<FMA, 6>(&vload(u), &vload(ul)),
                    _ => g[j] * dot8_with::<FMA>(u, ul),
                }
            };
        }
    }
}

/// `col = top + Σ_k b_k r_k` on `NV` lane groups (`r_k` the m-row columns of `r`), the
/// groups `..LO` of every `r_k` zero (`R_{i+1}` lives in rows `m0..`): there `col = top`.
#[inline(always)]
pub(super) fn build_col<const FMA: bool, const NV: usize, const LO: usize>(
    top: &[f64],
    b: &[f64],
    r: &[f64],
    col: &mut [f64],
) {
    let m = 4 * NV;
    let mut acc: [V4; NV] = vload(top);
    for (&bk, rk) in b.iter().zip(r.chunks_exact(m)) {
        for (v, av) in acc.iter_mut().enumerate().skip(LO) {
            *av = V4::fms::<FMA>(bk, V4::load(&rk[4 * v..4 * v + 4]), *av);
        }
    }
    vstore(&acc, col);
}

/// The serial part of column `j` of [`stage_qr_v`], from the column `cv` (its row `j` is
/// `alpha`): `β`, `u_j = α − β` and `g_j = −1/(β u_j) = 1/(‖col[j..]‖² + |α| ‖col[j..]‖)`.
/// [`stage_qr_v`] calls it as soon as column `j` is updated, ahead of the previous column's
/// other trailing work, which the out-of-order core overlaps with its square root and division.
#[inline(always)]
pub(super) fn pivot<const FMA: bool, const NV: usize>(
    cv: &[V4; NV],
    alpha: f64,
    j: usize,
) -> [f64; 3] {
    let mut w = *cv;
    for (v, wv) in w.iter_mut().enumerate() {
        *wv = wv.rows_from::<FMA>(4 * v, j);
    }
    let n2 = vdot::<FMA, NV>(&w, &w);
    let norm = n2.sqrt();
    let beta = if alpha > 0.0 { -norm } else { norm };
    let uj = alpha - beta;
    let gj = 1.0 / madd::<FMA>(alpha.abs(), norm, n2);
    [beta, uj, gj]
}

/// [`stage_qr`] on `NV = m/4` lane groups known at compile time, pipelined along the chain
/// of the columns: reflector `j` updates column `j + 1` first, and that column's [`pivot`]
/// (norm, square root, division) is issued right away, before the other trailing updates of
/// reflector `j` and the trailing dots of reflector `j + 1`, which overlap it.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn stage_qr_v<const FMA: bool, const NV: usize, const FUSED: bool>(
    c: usize,
    cnt: usize,
    st: &mut [f64],
    us: &mut [f64],
    g: &mut [f64],
    f: &mut [f64],
    d: &mut [f64],
    rhs: &mut [f64],
) {
    let m = 4 * NV;
    no_reflectors::<FUSED>(m, cnt, c, us, g, f);
    let [mut beta, mut uj, mut gj] = pivot::<FMA, NV>(&vload(&st[..m]), st[0], 0);
    for j in 0..cnt {
        let (done, rest) = us.split_at_mut(j * m);
        let (head, tail) = st.split_at_mut((j + 1) * m);
        let col = &mut head[j * m..];
        let cv: [V4; NV] = vload(col);
        let mut u = cv;
        for (v, uv) in u.iter_mut().enumerate() {
            *uv = uv.rows_from::<FMA>(4 * v, j + 1);
        }
        for (dk, ck) in d.iter_mut().zip(tail.chunks_exact(m)) {
            *dk = vdot::<FMA, NV>(&u, &vload(ck));
        }
        let db = if FUSED {
            vdot::<FMA, NV>(&u, &vload(rhs))
        } else {
            0.0
        };
        // No reflector where the part below the pivot is zero (in its squares, as stage_qr).
        if vdot::<FMA, NV>(&u, &u) == 0.0 {
            vstore(&u, &mut rest[..m]);
            g[j] = 0.0;
            if !FUSED {
                for l in 0..j {
                    f[l * c + j] = 0.0;
                }
            }
            if j + 1 < cnt {
                [beta, uj, gj] = pivot::<FMA, NV>(&vload(&tail[..m]), tail[j + 1], j + 1);
            }
            continue;
        }
        for (v, uv) in u.iter_mut().enumerate() {
            *uv = uv.put::<FMA>(4 * v, j, uj, false);
        }
        g[j] = gj;
        let mut upd = d.iter().zip(tail.chunks_exact_mut(m));
        let mut nextp = [beta, uj, gj];
        if let Some((dk, ck)) = upd.next() {
            let s = gj * madd::<FMA>(uj, ck[j], *dk);
            let mut x: [V4; NV] = vload(ck);
            for v in 0..NV {
                x[v] = V4::fnma::<FMA>(s, u[v], x[v]);
            }
            vstore(&x, ck);
            if j + 1 < cnt {
                nextp = pivot::<FMA, NV>(&x, ck[j + 1], j + 1);
            }
        }
        for (dk, ck) in upd {
            let s = gj * madd::<FMA>(uj, ck[j], *dk);
            let mut x: [V4; NV] = vload(ck);
            for v in 0..NV {
                x[v] = V4::fnma::<FMA>(s, u[v], x[v]);
            }
            vstore(&x, ck);
        }
        if FUSED {
            let s = gj * madd::<FMA>(uj, rhs[j], db);
            let mut bv: [V4; NV] = vload(rhs);
            for v in 0..NV {
                bv[v] = V4::fnma::<FMA>(s, u[v], bv[v]);
            }
            vstore(&bv, rhs);
        }
        vstore(&u, &mut rest[..m]);
        let mut rv = cv;
        for (v, x) in rv.iter_mut().enumerate() {
            *x = x.put::<FMA>(4 * v, j, beta, true);
        }
        vstore(&rv, col);
        if !FUSED {
            for (l, ul) in done.chunks_exact(m).enumerate() {
                f[l * c + j] = gj * vdot::<FMA, NV>(&u, &vload(ul));
            }
        }
        [beta, uj, gj] = nextp;
    }
}

/// The scalar middle of [`apply_stage`]: `s_j −= Σ_{l<j} f_lj s_l` in place, in order `l`, then
/// `j` (`f` the stage's c × c Gram block, row-major by `l`).
#[inline(always)]
pub(super) fn gram_recurrence<const FMA: bool>(c: usize, f: &[f64], s: &mut [f64]) {
    for l in 0..c {
        let sl = s[l];
        for j in l + 1..c {
            s[j] = madd::<FMA>(-f[l * c + j], sl, s[j]);
        }
    }
}

/// [`apply_stage`] on `NV = m/4` lane groups known at compile time.
#[inline(always)]
pub(super) fn apply_stage_v<const FMA: bool, const NV: usize>(
    c: usize,
    us: &[f64],
    g: &[f64],
    f: &[f64],
    b: &mut [f64],
    s: &mut [f64],
) {
    let m = 4 * NV;
    let s = &mut s[..c];
    let mut bv: [V4; NV] = vload(b);
    for ((sj, uj), &gj) in s.iter_mut().zip(us.chunks_exact(m)).zip(g) {
        *sj = gj * vdot::<FMA, NV>(&vload(uj), &bv);
    }
    gram_recurrence::<FMA>(c, f, s);
    for (&sl, ul) in s.iter().zip(us.chunks_exact(m)) {
        let uv: [V4; NV] = vload(ul);
        for v in 0..NV {
            bv[v] = V4::fms::<FMA>(-sl, uv[v], bv[v]);
        }
    }
    vstore(&bv, b);
}

/// `b ← Qᵀ b = H_{c−1} ⋯ H_0 b` (`b` of length `m`, zero-padded) with the reflectors of
/// [`stage_qr`], in the compact form: all `c` dots with `b` at once, then the short triangular
/// recurrence `s_j = g_j u_jᵀ b − Σ_{l<j} f_lj s_l` on scalars, then `b −= Σ s_j u_j`, instead of
/// `c` dependent dot → axpy pairs. `s` is scratch of length ≥ `c`.
#[inline(always)]
pub(super) fn apply_stage<const FMA: bool, const MP: usize>(
    m: usize,
    c: usize,
    us: &[f64],
    g: &[f64],
    f: &[f64],
    b: &mut [f64],
    s: &mut [f64],
) {
    let m = rows::<MP>(m);
    let b = &mut b[..m];
    let s = &mut s[..c];
    for ((sj, uj), &gj) in s.iter_mut().zip(us.chunks_exact(m)).zip(g) {
        *sj = gj * dot8_with::<FMA>(uj, b);
    }
    gram_recurrence::<FMA>(c, f, s);
    for (&sl, ul) in s.iter().zip(us.chunks_exact(m)) {
        axpy8_with::<FMA>(-sl, ul, b);
    }
}
