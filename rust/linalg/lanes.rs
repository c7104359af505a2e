//! Four `f64` lanes, [`V4`], and the lane-group helpers on them ([`vdot`], [`vload`],
//! [`vstore`]): one source for the two copies of a kernel, AVX2 + FMA registers in the
//! `FMA = true` instantiation and plain lane loops in the portable one (dispatched at run time
//! by [`crate::linalg::kernels::simd`]). The square-root recursion's stage QR
//! ([`crate::mpc::solve::sqrt`]) is written on them.

use crate::linalg::kernels::madd;

/// Four lanes of `f64`: AVX2 registers in the `FMA` instantiation (its methods are only ever
/// inlined into the `#[target_feature(enable = "avx2,fma")]` wrappers), plain lane loops in the
/// portable one, with the same order of operations (so the two differ by FMA rounding only).
#[derive(Clone, Copy)]
pub(crate) struct V4(pub(crate) [f64; 4]);

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m256d, _mm256_add_pd, _mm256_and_pd, _mm256_blendv_pd, _mm256_castpd256_pd128, _mm256_cmp_pd,
    _mm256_extractf128_pd, _mm256_fmadd_pd, _mm256_fnmadd_pd, _mm256_loadu_pd, _mm256_mul_pd,
    _mm256_set1_pd, _mm256_storeu_pd, _mm_add_pd, _mm_add_sd, _mm_cvtsd_f64, _mm_unpackhi_pd,
    _CMP_EQ_OQ, _CMP_GE_OQ, _CMP_LT_OQ,
};

impl V4 {
    #[inline(always)]
    pub(crate) fn load(s: &[f64]) -> Self {
        V4([s[0], s[1], s[2], s[3]])
    }
    #[inline(always)]
    pub(crate) fn store(self, s: &mut [f64]) {
        s[..4].copy_from_slice(&self.0);
    }
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn m(self) -> __m256d {
        // SAFETY: only reached from the AVX2 + FMA instantiation (see the type's doc).
        unsafe { _mm256_loadu_pd(self.0.as_ptr()) }
    }
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    fn of(v: __m256d) -> Self {
        let mut o = [0.0; 4];
        // SAFETY: as in `m`.
        unsafe { _mm256_storeu_pd(o.as_mut_ptr(), v) };
        V4(o)
    }
    /// `a · b + c`, lane by lane.
    #[inline(always)]
    pub(crate) fn fma<const FMA: bool>(a: Self, b: Self, c: Self) -> Self {
        #[cfg(target_arch = "x86_64")]
        if FMA {
            // SAFETY: as in `m`.
            return Self::of(unsafe { _mm256_fmadd_pd(a.m(), b.m(), c.m()) });
        }
        let mut o = c.0;
        for l in 0..4 {
            o[l] = madd::<FMA>(a.0[l], b.0[l], o[l]);
        }
        V4(o)
    }
    /// `s · b + c`.
    #[inline(always)]
    pub(crate) fn fms<const FMA: bool>(s: f64, b: Self, c: Self) -> Self {
        Self::fma::<FMA>(V4([s; 4]), b, c)
    }
    #[inline(always)]
    pub(crate) fn mul<const FMA: bool>(a: Self, b: Self) -> Self {
        #[cfg(target_arch = "x86_64")]
        if FMA {
            // SAFETY: as in `m`.
            return Self::of(unsafe { _mm256_mul_pd(a.m(), b.m()) });
        }
        let mut o = a.0;
        for l in 0..4 {
            o[l] *= b.0[l];
        }
        V4(o)
    }
    #[inline(always)]
    pub(crate) fn add<const FMA: bool>(a: Self, b: Self) -> Self {
        #[cfg(target_arch = "x86_64")]
        if FMA {
            // SAFETY: as in `m`.
            return Self::of(unsafe { _mm256_add_pd(a.m(), b.m()) });
        }
        let mut o = a.0;
        for l in 0..4 {
            o[l] += b.0[l];
        }
        V4(o)
    }
    /// `(a0 + a2) + (a1 + a3)`.
    #[inline(always)]
    pub(crate) fn sum<const FMA: bool>(self) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if FMA {
            // SAFETY: as in `m`.
            unsafe {
                let v = self.m();
                let h = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
                return _mm_cvtsd_f64(_mm_add_sd(h, _mm_unpackhi_pd(h, h)));
            }
        }
        let a = self.0;
        (a[0] + a[2]) + (a[1] + a[3])
    }
    /// `self` with the lane of row `j` (rows `base..base + 4`) replaced by `x` and, with `upper`,
    /// the lanes below row `j` zeroed: selects, no memory round trip on the critical path.
    #[inline(always)]
    pub(crate) fn put<const FMA: bool>(self, base: usize, j: usize, x: f64, upper: bool) -> Self {
        #[cfg(target_arch = "x86_64")]
        if FMA {
            let b = base as f64;
            // SAFETY: as in `m`.
            return Self::of(unsafe {
                let idx = V4([b, b + 1.0, b + 2.0, b + 3.0]).m();
                let jv = _mm256_set1_pd(j as f64);
                let mut v = self.m();
                if upper {
                    v = _mm256_and_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(idx, jv), v);
                }
                let eq = _mm256_cmp_pd::<_CMP_EQ_OQ>(idx, jv);
                _mm256_blendv_pd(v, _mm256_set1_pd(x), eq)
            });
        }
        let mut o = self.0;
        for (l, ol) in o.iter_mut().enumerate() {
            let r = base + l;
            if r == j {
                *ol = x;
            } else if upper && r > j {
                *ol = 0.0;
            }
        }
        V4(o)
    }
    /// `c − s · b` (the same bits as `fms(−s, b, c)`).
    #[inline(always)]
    pub(crate) fn fnma<const FMA: bool>(s: f64, b: Self, c: Self) -> Self {
        #[cfg(target_arch = "x86_64")]
        if FMA {
            // SAFETY: as in `m`.
            return Self::of(unsafe { _mm256_fnmadd_pd(_mm256_set1_pd(s), b.m(), c.m()) });
        }
        Self::fms::<FMA>(-s, b, c)
    }
    /// The lanes of `self` whose row `base + l` is `first` or later (at or below row `first`),
    /// zero elsewhere.
    #[inline(always)]
    pub(crate) fn rows_from<const FMA: bool>(self, base: usize, first: usize) -> Self {
        #[cfg(target_arch = "x86_64")]
        if FMA {
            let b = base as f64;
            // SAFETY: as in `m`.
            return Self::of(unsafe {
                let idx = V4([b, b + 1.0, b + 2.0, b + 3.0]).m();
                let mask = _mm256_cmp_pd::<_CMP_GE_OQ>(idx, _mm256_set1_pd(first as f64));
                _mm256_and_pd(mask, self.m())
            });
        }
        let mut o = self.0;
        for (l, ol) in o.iter_mut().enumerate() {
            if base + l < first {
                *ol = 0.0;
            }
        }
        V4(o)
    }
}

/// `Σ_v a_v · b_v` over `NV` lane groups, summed as a pairwise tree, then across lanes.
#[inline(always)]
pub(crate) fn vdot<const FMA: bool, const NV: usize>(a: &[V4; NV], b: &[V4; NV]) -> f64 {
    let mut p = V4::mul::<FMA>(a[0], b[0]);
    let mut q = V4::mul::<FMA>(a[1], b[1]);
    let mut v = 2;
    while v + 1 < NV {
        p = V4::fma::<FMA>(a[v], b[v], p);
        q = V4::fma::<FMA>(a[v + 1], b[v + 1], q);
        v += 2;
    }
    if v < NV {
        p = V4::fma::<FMA>(a[v], b[v], p);
    }
    V4::add::<FMA>(p, q).sum::<FMA>()
}

#[inline(always)]
pub(crate) fn vload<const NV: usize>(s: &[f64]) -> [V4; NV] {
    let mut o = [V4([0.0; 4]); NV];
    for (v, ov) in o.iter_mut().enumerate() {
        *ov = V4::load(&s[4 * v..4 * v + 4]);
    }
    o
}

#[inline(always)]
pub(crate) fn vstore<const NV: usize>(x: &[V4; NV], s: &mut [f64]) {
    for (v, xv) in x.iter().enumerate() {
        xv.store(&mut s[4 * v..4 * v + 4]);
    }
}
