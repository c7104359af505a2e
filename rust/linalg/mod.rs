//! Dense linear algebra the pipeline shares: hand-written small kernels with run-time SIMD
//! dispatch, owned scratch memory for faer's in-place routines, and the matrix exponential.

pub mod expm;
pub mod kernels;
pub mod scratch;
