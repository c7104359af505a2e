//! Owned scratch memory for faer's in-place kernels, sized once by a `StackReq`.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};

/// A `MemBuffer` that remembers its size, so workspaces can be cloned and debug-printed.
pub struct Scratch {
    buf: MemBuffer,
    req: StackReq,
}

impl Scratch {
    /// Allocates memory for `req`.
    pub fn new(req: StackReq) -> Self {
        Self {
            buf: MemBuffer::new(req),
            req,
        }
    }

    /// The stack to hand to a faer kernel.
    pub fn stack(&mut self) -> &mut MemStack {
        MemStack::new(&mut self.buf)
    }
}

impl Clone for Scratch {
    fn clone(&self) -> Self {
        Self::new(self.req)
    }
}

impl std::fmt::Debug for Scratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Scratch({} bytes)", self.req.size_bytes())
    }
}

/// A number of `f64` elements, for sizing a workspace before allocating it (faer's
/// `*_scratch -> StackReq` pattern, counted in elements): each workspace writes the lengths of
/// its buffers once, generic over `Count`; `usize` sizes the allocation, `f64` checks the total
/// against a limit (it cannot overflow, and is exact below 2⁵³).
pub trait Count:
    Copy + PartialOrd + std::ops::Add<Output = Self> + std::ops::Mul<Output = Self>
{
    /// The count `n`.
    fn of(n: usize) -> Self;
    /// `self` rounded up to a multiple of 8 (padded SIMD columns).
    fn pad8(self) -> Self;
    /// The smaller of `self` and `other`.
    fn least(self, other: Self) -> Self;
    /// `n` if `on`, else zero (a buffer only some configurations have).
    fn when(on: bool, n: Self) -> Self {
        if on {
            n
        } else {
            Self::of(0)
        }
    }
}

impl Count for usize {
    fn of(n: usize) -> Self {
        n
    }
    fn pad8(self) -> Self {
        self.div_ceil(8) * 8
    }
    fn least(self, other: Self) -> Self {
        Ord::min(self, other)
    }
}

impl Count for f64 {
    fn of(n: usize) -> Self {
        n as f64
    }
    fn pad8(self) -> Self {
        (self / 8.0).ceil() * 8.0
    }
    fn least(self, other: Self) -> Self {
        f64::min(self, other)
    }
}

/// The sum of `lengths` (the total a workspace allocates).
pub fn total<T: Count>(lengths: &[T]) -> T {
    lengths.iter().fold(T::of(0), |acc, &l| acc + l)
}
