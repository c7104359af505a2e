//! The solvers of the stacked least-squares problem (DESIGN §2.4–2.5, §2.9): [`sqrt`] is the
//! O(N) square-root recursion behind `solver="qr"`, [`riccati`] the Riccati recursion behind
//! `solver="riccati"`, [`staircase`] the one-shot block-staircase QR (kept as an oracle and a
//! benchmark), and [`qp`] the dual active-set method for exact input and rate limits, which
//! works on either solver's factor through [`qp::HessianSolve`].

pub mod qp;
pub mod riccati;
pub mod sqrt;
pub mod staircase;
