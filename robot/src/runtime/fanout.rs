//! The one state observer, between the loop and its two background consumers: the
//! publisher thread hands it every state sample it drains; it estimates the full model state
//! ([`StateObserver`]) once per tick and pushes the tick as a [`LoopSample`] to the tuner's
//! and the re-identifier's wait-free queues (a full queue drops the sample and counts it).
//! New shadow parameters from re-identification reach it through a channel and are put in
//! at once, keeping the spool's and the bristles' estimates.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;

use super::msg::{LoopCounters, StateSample};
use crate::hydraulics::{HydraulicModel, ModelOptions};
use crate::plant::observer::StateObserver;
use crate::tuning::core::ModelSwap;
use crate::tuning::sample::LoopSample;

/// The observer and the queues it feeds.
#[derive(Debug)]
pub struct Fanout {
    observer: StateObserver,
    tuner: Option<rtrb::Producer<LoopSample>>,
    reident: Option<rtrb::Producer<LoopSample>>,
    swaps: Option<mpsc::Receiver<ModelSwap>>,
    counters: Arc<LoopCounters>,
}

impl Fanout {
    /// Feeds `tuner` and `reident` (either may be absent) through `observer`; a model swap
    /// arrives on `swaps`.
    pub fn new(
        observer: StateObserver,
        tuner: Option<rtrb::Producer<LoopSample>>,
        reident: Option<rtrb::Producer<LoopSample>>,
        swaps: Option<mpsc::Receiver<ModelSwap>>,
        counters: Arc<LoopCounters>,
    ) -> Self {
        Self {
            observer,
            tuner,
            reident,
            swaps,
            counters,
        }
    }

    /// Whether anything consumes the samples.
    pub fn is_active(&self) -> bool {
        self.tuner.is_some() || self.reident.is_some()
    }

    /// Puts in the newest model that re-identification sent, if any.
    pub fn take_swap(&mut self) {
        if let Some(swap) = self.swaps.as_ref().and_then(|rx| rx.try_iter().last()) {
            self.observer.set_model(HydraulicModel::with_options(
                swap.params,
                ModelOptions::default(),
            ));
        }
    }

    /// One tick of the loop, in tick order.
    pub fn push(&mut self, s: &StateSample) {
        if !self.is_active() {
            return;
        }
        let sample = LoopSample {
            t_s: s.t_s,
            ref_m: s.setpoint_m,
            meas: s.meas,
            u_v: s.u_v,
            pid: s.pid_before,
            tracking: s.tracking,
            gains: s.gains,
            estimate: self.observer.estimate(&s.meas),
            drive: *self.observer.drive(),
        };
        self.observer.update(&s.meas, s.u_v);
        let c = &self.counters;
        push(self.tuner.as_mut(), sample, &c.tuner_drops);
        push(self.reident.as_mut(), sample, &c.reident_drops);
    }
}

fn push(tx: Option<&mut rtrb::Producer<LoopSample>>, s: LoopSample, drops: &AtomicU64) {
    if let Some(tx) = tx
        && tx.push(s).is_err()
    {
        drops.fetch_add(1, Ordering::Relaxed);
    }
}
