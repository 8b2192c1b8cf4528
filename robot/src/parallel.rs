//! The one parallel-map abstraction: the shadow's candidate batches (tuning) and the
//! identification's replays go through [`ParallelMap`], so the library itself starts no thread
//! (`runtime::pool::ThreadedRunner` is the threaded implementation, [`Serial`] the calling
//! thread's).

use std::sync::OnceLock;

/// Runs independent jobs `0..n`, possibly on several threads.
pub trait ParallelMap: Sync + std::fmt::Debug {
    /// Calls `f(i)` exactly once for every `i` in `0..n`, in any order, on any thread; returns
    /// when every call has returned.
    fn for_each_index(&self, n: usize, f: &(dyn Fn(usize) + Sync));
}

/// Every job on the calling thread, in order.
#[derive(Debug, Clone, Copy, Default)]
pub struct Serial;

impl ParallelMap for Serial {
    fn for_each_index(&self, n: usize, f: &(dyn Fn(usize) + Sync)) {
        (0..n).for_each(f);
    }
}

/// `out[i] = f(i)` through any [`ParallelMap`] (a trait object included).
pub trait MapInto {
    /// Fills `out[i] = f(i)` for every `i`.
    fn map_into<T: Send + Sync>(&self, out: &mut [T], f: &(dyn Fn(usize) -> T + Sync));
}

impl<P: ParallelMap + ?Sized> MapInto for P {
    fn map_into<T: Send + Sync>(&self, out: &mut [T], f: &(dyn Fn(usize) -> T + Sync)) {
        if out.len() < 2 {
            for (i, o) in out.iter_mut().enumerate() {
                *o = f(i);
            }
            return;
        }
        // Each slot is written once, by whichever thread runs its index.
        let slots: Vec<OnceLock<T>> = out.iter().map(|_| OnceLock::new()).collect();
        self.for_each_index(out.len(), &|i| {
            if let Some(slot) = slots.get(i) {
                let _ = slot.set(f(i));
            }
        });
        for (o, slot) in out.iter_mut().zip(slots) {
            // Every index ran (the trait's contract); a slot left empty keeps its old value.
            if let Some(v) = slot.into_inner() {
                *o = v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fills_every_slot_in_order() {
        let mut out = vec![0usize; 9];
        Serial.map_into(&mut out, &|i| i * i);
        assert_eq!(out, (0..9).map(|i| i * i).collect::<Vec<_>>());
        let dynamic: &dyn ParallelMap = &Serial;
        let mut again = vec![0usize; 9];
        dynamic.map_into(&mut again, &|i| i * i);
        assert_eq!(again, out);
    }
}
