//! A sequence-locked cell of 64-bit words: one writer, any number of readers, neither ever
//! waits. Safe code: atomics and fences only.

#![deny(unsafe_code)]

use std::sync::atomic::{AtomicU64, Ordering, fence};

/// `N` 64-bit words behind a sequence lock: one writer, any number of readers, and neither
/// ever waits. A reader takes one look ([`try_load`](Self::try_load)) and gets `None` when the
/// writer was halfway through a store.
#[derive(Debug)]
pub(super) struct SeqCell<const N: usize> {
    /// Odd while a store is in progress.
    pub(super) seq: AtomicU64,
    words: [AtomicU64; N],
}

impl<const N: usize> SeqCell<N> {
    pub(super) fn new(words: [u64; N]) -> Self {
        SeqCell {
            seq: AtomicU64::new(0),
            words: words.map(AtomicU64::new),
        }
    }

    /// Stores `words`. Only one thread may store into a cell.
    pub(super) fn store(&self, words: [u64; N]) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        // Orders the odd sequence number before the data stores (seqlock writer, Boehm 2012).
        fence(Ordering::Release);
        for (cell, w) in self.words.iter().zip(words) {
            cell.store(w, Ordering::Relaxed);
        }
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The words of one complete store, or `None` if a store was in progress.
    pub(super) fn try_load(&self) -> Option<[u64; N]> {
        let s1 = self.seq.load(Ordering::Acquire);
        if s1 & 1 == 1 {
            return None;
        }
        let words: [u64; N] = std::array::from_fn(|i| self.words[i].load(Ordering::Relaxed));
        // Orders the data loads before the second sequence load (seqlock reader).
        fence(Ordering::Acquire);
        let s2 = self.seq.load(Ordering::Relaxed);
        (s1 == s2).then_some(words)
    }
}
