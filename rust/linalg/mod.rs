//! Dense linear algebra the pipeline shares: hand-written small kernels with run-time SIMD
//! dispatch, the four-lane type their AVX2 + FMA copies are written on, owned scratch memory
//! for faer's in-place routines, a small Jacobi SVD (pseudo-inverse solves, null spaces), and the matrix exponential with the ZOH discretisation.

pub mod expm;
pub mod kernels;
pub(crate) mod lanes;
pub mod scratch;
pub mod svd;
