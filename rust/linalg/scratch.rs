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
