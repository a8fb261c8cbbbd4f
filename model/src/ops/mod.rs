//! Ops on NHWC tensors. Each has a naive reference (`*_reference`, direct loops, f64 accumulation: the
//! ground truth of the tests) beside its fast path (GEMMs on faer, fused epilogues, threads).
//!
//! Threads: every fast path takes a faer [`Par`]. `Par::Seq` runs on the calling thread;
//! `Par::Rayon(n)` splits the work into at most `n` tasks on the current rayon pool (the global one
//! unless the caller `install`s its own). [`par_threads`] makes one from a thread count.

pub mod batch_norm;
pub mod conv;
mod direct;
pub mod gemm;
pub mod linear;
pub mod pool;
#[cfg(test)]
mod test_support;
pub mod winograd;

pub use conv::{conv2d_reference, BatchNorm, Conv2d, Conv2dParams, ConvAlgo, Epilogue};
pub use linear::Linear;
pub use pool::{
    global_max_pool, global_max_pool_reference, global_mean_pool, global_mean_pool_reference,
    max_pool2d, max_pool2d_reference, Pool2dParams,
};

use faer::Par;
use std::sync::atomic::{AtomicUsize, Ordering};

/// `Par` for `threads` threads: 1 → sequential, 0 → all cores of the current rayon pool.
pub fn par_threads(threads: usize) -> Par {
    match threads {
        1 => Par::Seq,
        n => Par::rayon(n),
    }
}

/// Runs `body(block)` for every block in `0..blocks` on up to `par.degree()` tasks that pull blocks
/// from a shared counter, so a slow (shared, noisy) core does not hold the rest back.
pub(crate) fn for_each_block(blocks: usize, par: Par, body: impl Fn(usize) + Sync) {
    let tasks = par.degree().min(blocks);
    if tasks <= 1 {
        (0..blocks).for_each(body);
        return;
    }
    let next = AtomicUsize::new(0);
    let work = || loop {
        let b = next.fetch_add(1, Ordering::Relaxed);
        if b >= blocks {
            break;
        }
        body(b);
    };
    rayon::scope(|s| {
        for _ in 1..tasks {
            s.spawn(|_| work());
        }
        work();
    });
}

/// A raw pointer that may cross threads; users guarantee that tasks touch disjoint ranges.
#[derive(Clone, Copy)]
pub(crate) struct SyncPtr(pub *mut f32);
// SAFETY: only used by `for_each_block` bodies that write disjoint, in-bounds ranges.
unsafe impl Send for SyncPtr {}
// SAFETY: as above.
unsafe impl Sync for SyncPtr {}

impl SyncPtr {
    /// The pointer `n` floats on.
    ///
    /// # Safety
    /// As `pointer::add`: the result must stay within the original allocation.
    pub(crate) unsafe fn offset(self, n: usize) -> Self {
        // SAFETY: guaranteed by the caller.
        Self(unsafe { self.0.add(n) })
    }

    /// The sub-slice `start..start + len`.
    ///
    /// # Safety
    /// The range must be in bounds of the original slice and no other live reference may overlap it.
    #[allow(clippy::mut_from_ref)]
    pub(crate) unsafe fn slice(&self, start: usize, len: usize) -> &mut [f32] {
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(start), len) }
    }
}
