//! Reusable activation buffers for the inference forward pass of the U-Net.
//!
//! Sampling runs the same network 10-100 times in a row with the same batch and horizon, so every
//! forward asks for the same buffer sizes in the same order. A [`Scratch`] hands out buffers by exact
//! length from a free list and takes them back when they die, so that from the second forward on no
//! large buffer is allocated, zero-filled or page-faulted. Buffers come back with whatever values
//! they held: every user overwrites all of a buffer before reading it (or fills it first).
//!
//! [`ScratchPool`] keeps the scratches of one network between calls, one per concurrent caller (the
//! policy is shared by rollout threads); it is `Sync`, and a clone of it starts empty.

use std::sync::{Mutex, PoisonError};

/// Scratches a pool keeps at most; more concurrent callers allocate and drop their own.
const MAX_POOLED: usize = 64;

/// A free list of `f32` buffers by exact length.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    /// Free buffers and the generation (call) that last gave each back.
    free: Vec<(Vec<f32>, u64)>,
    generation: u64,
    /// Buffers allocated because none of the length was free, over the scratch's life.
    allocations: u64,
}

impl Scratch {
    /// Starts a call: buffers not used from here to [`Self::end`] are dropped there.
    pub(crate) fn begin(&mut self) {
        self.generation += 1;
    }

    /// Ends a call: drops the free buffers this call did not use (a batch or horizon change leaves
    /// the old sizes behind).
    pub(crate) fn end(&mut self) {
        let generation = self.generation;
        self.free.retain(|(_, g)| *g == generation);
    }

    /// A buffer of `len` values with unspecified (finite, stale) contents.
    pub(crate) fn take(&mut self, len: usize) -> Vec<f32> {
        if let Some(i) = self.free.iter().rposition(|(v, _)| v.len() == len) {
            self.free.swap_remove(i).0
        } else {
            self.allocations += 1;
            vec![0f32; len]
        }
    }

    /// A buffer of `len` zeros.
    pub(crate) fn take_zeroed(&mut self, len: usize) -> Vec<f32> {
        let mut v = self.take(len);
        v.fill(0.0);
        v
    }

    /// A copy of `x`.
    pub(crate) fn copy_of(&mut self, x: &[f32]) -> Vec<f32> {
        let mut v = self.take(x.len());
        v.copy_from_slice(x);
        v
    }

    /// Gives a dead buffer back for reuse.
    pub(crate) fn give(&mut self, v: Vec<f32>) {
        if !v.is_empty() {
            self.free.push((v, self.generation));
        }
    }

    /// Bytes held in free buffers.
    #[cfg(test)]
    pub(crate) fn free_bytes(&self) -> usize {
        self.free.iter().map(|(v, _)| v.len() * 4).sum()
    }

    /// Buffers allocated so far (misses of the free list).
    #[cfg(test)]
    pub(crate) fn allocations(&self) -> u64 {
        self.allocations
    }
}

/// The scratches of one network, lent out one per call (so concurrent callers never share one).
#[derive(Debug, Default)]
pub(crate) struct ScratchPool(Mutex<Vec<Scratch>>);

impl ScratchPool {
    /// Borrows a scratch (an empty one if none is free).
    pub(crate) fn lend(&self) -> Scratch {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop()
            .unwrap_or_default()
    }

    /// Returns a scratch lent by [`Self::lend`].
    pub(crate) fn restore(&self, scratch: Scratch) {
        let mut pool = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if pool.len() < MAX_POOLED {
            pool.push(scratch);
        }
    }

    /// (free bytes, allocations so far) of each scratch in the pool.
    #[cfg(test)]
    pub(crate) fn pooled(&self) -> Vec<(usize, u64)> {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .iter()
            .map(|s| (s.free_bytes(), s.allocations()))
            .collect()
    }
}

impl Clone for ScratchPool {
    /// A clone starts with no buffers.
    fn clone(&self) -> Self {
        Self::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_are_reused_by_length_and_stale_sizes_dropped() {
        let mut s = Scratch::default();
        s.begin();
        let a = s.take(8);
        let p = a.as_ptr();
        s.give(a);
        let b = s.take(8);
        assert_eq!(b.as_ptr(), p, "same length reuses the buffer");
        assert_eq!(s.allocations(), 1);
        s.give(b);
        s.end();
        s.begin();
        let c = s.take(4);
        s.give(c);
        s.end();
        assert_eq!(s.free_bytes(), 16, "the unused 8-value buffer is dropped");
        assert!(s.take_zeroed(4).iter().all(|&v| v == 0.0));
    }
}
