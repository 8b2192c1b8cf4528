//! A latest-value slot: the writer (a Zenoh callback) overwrites, the reader (the 1 kHz loop)
//! takes the newest value without waiting. Built on a triple buffer: the reader side is
//! wait-free; writers serialise on a mutex that the reader never takes.

use std::sync::{Arc, Mutex};

/// A value with its arrival time and how many values have been written so far.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<T> {
    /// The value.
    pub value: T,
    /// Arrival time on the receiver's monotonic clock \[s\].
    pub arrival_s: f64,
    /// Number of values written up to and including this one.
    pub count: u64,
}

/// The writer's state: the triple buffer's input and the count written so far.
type WriterState<T> = (triple_buffer::Input<Option<Stamped<T>>>, u64);

/// The writing half (cloneable; `Send + Sync`).
#[derive(Debug)]
pub struct SlotWriter<T: Send> {
    inner: Arc<Mutex<WriterState<T>>>,
}

impl<T: Send> Clone for SlotWriter<T> {
    fn clone(&self) -> Self {
        Self {
            inner: Arc::clone(&self.inner),
        }
    }
}

/// The reading half (one owner).
#[derive(Debug)]
pub struct SlotReader<T: Send> {
    out: triple_buffer::Output<Option<Stamped<T>>>,
}

/// A new empty slot.
pub fn latest_slot<T: Clone + Send>() -> (SlotWriter<T>, SlotReader<T>) {
    let (input, out) = triple_buffer::triple_buffer(&None);
    (
        SlotWriter {
            inner: Arc::new(Mutex::new((input, 0))),
        },
        SlotReader { out },
    )
}

impl<T: Clone + Send> SlotWriter<T> {
    /// Publishes `value`, which arrived at `arrival_s`.
    pub fn write(&self, value: T, arrival_s: f64) {
        // A poisoned mutex only means another writer panicked mid-write; the triple
        // buffer itself is still consistent, so keep going.
        let mut g = match self.inner.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        g.1 += 1;
        let count = g.1;
        g.0.write(Some(Stamped {
            value,
            arrival_s,
            count,
        }));
    }
}

impl<T: Clone + Send> SlotReader<T> {
    /// The newest value, if any was ever written. Wait-free.
    pub fn latest(&mut self) -> Option<&Stamped<T>> {
        self.out.read().as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_wins() {
        let (w, mut r) = latest_slot::<u32>();
        assert!(r.latest().is_none());
        w.write(1, 0.1);
        w.write(2, 0.2);
        let s = *r.latest().unwrap();
        assert_eq!((s.value, s.arrival_s, s.count), (2, 0.2, 2));
        let w2 = w.clone();
        std::thread::spawn(move || w2.write(3, 0.3)).join().unwrap();
        assert_eq!(r.latest().unwrap().value, 3);
    }
}
