//! The sequence statistics of a [`LinkMonitor`](super::LinkMonitor): loss over a sliding
//! window of expected sequence numbers, duplicates, reordering and restarts of the peer's
//! numbering (the rules are in the [module docs](super)). Pure.

use super::config::MAX_LOSS_WINDOW;

/// The counts of every arrival's sequence number, and the window the loss is judged over.
#[derive(Debug, Clone)]
pub(super) struct SeqStats {
    tracker: SeqTracker,
    /// Messages seen, duplicates and reordered ones included.
    pub(super) received: u64,
    /// Messages currently counted lost (late arrivals inside the window are subtracted).
    pub(super) lost: u64,
    /// Repeats of a sequence number already received.
    pub(super) duplicates: u64,
    /// Late arrivals (sequence number below the highest seen, not a duplicate).
    pub(super) reordered: u64,
    /// Times the tracking restarted (peer restart, huge jump).
    pub(super) seq_resets: u64,
}

impl SeqStats {
    /// Nothing received; loss judged over `window` expected numbers (clamped to
    /// 1..=[`MAX_LOSS_WINDOW`]).
    pub(super) fn new(window: usize) -> Self {
        Self {
            tracker: SeqTracker::new(window),
            received: 0,
            lost: 0,
            duplicates: 0,
            reordered: 0,
            seq_resets: 0,
        }
    }

    /// One arrival with the peer's sequence number `seq`.
    pub(super) fn on_seq(&mut self, seq: u64) {
        self.received = self.received.saturating_add(1);
        let (event, lost_delta) = self.tracker.on_seq(seq);
        match event {
            SeqEvent::InOrder => {}
            SeqEvent::Duplicate => self.duplicates = self.duplicates.saturating_add(1),
            SeqEvent::Reordered => self.reordered = self.reordered.saturating_add(1),
            SeqEvent::Reset => self.seq_resets = self.seq_resets.saturating_add(1),
        }
        if lost_delta >= 0 {
            self.lost = self.lost.saturating_add(lost_delta.unsigned_abs());
        } else {
            self.lost = self.lost.saturating_sub(lost_delta.unsigned_abs());
        }
    }

    /// Fraction of the window's expected numbers not received (0..1).
    pub(super) fn loss_frac(&self) -> f64 {
        self.tracker.loss_frac()
    }
}

/// Sliding-window sequence tracker (ring of "received" flags indexed by `seq % window`).
#[derive(Debug, Clone)]
struct SeqTracker {
    window: u64,
    /// `got[seq % window]` for seq in the window.
    got: Vec<bool>,
    /// (first seq since the last reset, highest seq seen); None before the first message.
    range: Option<(u64, u64)>,
    /// Missing sequence numbers inside the window.
    missing: u64,
}

enum SeqEvent {
    InOrder,
    Duplicate,
    Reordered,
    Reset,
}

impl SeqTracker {
    fn new(window: usize) -> Self {
        let w = window.clamp(1, MAX_LOSS_WINDOW);
        Self {
            window: w as u64,
            got: vec![false; w],
            range: None,
            missing: 0,
        }
    }

    fn slot(&self, seq: u64) -> usize {
        // window >= 1 and <= MAX_LOSS_WINDOW, so the remainder fits in usize.
        (seq % self.window) as usize
    }

    fn restart(&mut self, seq: u64) {
        self.got.iter_mut().for_each(|g| *g = false);
        let s = self.slot(seq);
        if let Some(g) = self.got.get_mut(s) {
            *g = true;
        }
        self.range = Some((seq, seq));
        self.missing = 0;
    }

    /// Number of expected sequence numbers currently in the window.
    fn expected(&self) -> u64 {
        match self.range {
            None => 0,
            Some((base, high)) => (high - base).saturating_add(1).min(self.window),
        }
    }

    fn loss_frac(&self) -> f64 {
        let n = self.expected();
        if n == 0 {
            0.0
        } else {
            self.missing as f64 / n as f64
        }
    }

    /// Registers `seq`; returns what it was and how many messages became newly lost
    /// (`+n`) or un-lost (`-1`).
    fn on_seq(&mut self, seq: u64) -> (SeqEvent, i64) {
        let Some((base, high)) = self.range else {
            self.restart(seq);
            return (SeqEvent::Reset, 0);
        };
        if seq > high {
            let jump = seq - high;
            if jump > self.window {
                self.restart(seq);
                return (SeqEvent::Reset, 0);
            }
            let mut newly_lost = 0i64;
            for s in (high + 1)..=seq {
                let slot = self.slot(s);
                // The sequence number leaving the window through this slot is s - window.
                let leaving_tracked = s >= base.saturating_add(self.window);
                if let Some(g) = self.got.get_mut(slot) {
                    if leaving_tracked && !*g {
                        self.missing = self.missing.saturating_sub(1);
                    }
                    *g = s == seq;
                }
                if s != seq {
                    self.missing += 1;
                    newly_lost += 1;
                }
            }
            self.range = Some((base, seq));
            return (SeqEvent::InOrder, newly_lost);
        }
        if seq == high {
            return (SeqEvent::Duplicate, 0);
        }
        let back = high - seq;
        if back >= self.window || (seq == 0 && high > 0) {
            self.restart(seq);
            return (SeqEvent::Reset, 0);
        }
        if seq < base {
            return (SeqEvent::Reordered, 0);
        }
        let slot = self.slot(seq);
        match self.got.get_mut(slot) {
            Some(g) if !*g => {
                *g = true;
                self.missing = self.missing.saturating_sub(1);
                (SeqEvent::Reordered, -1)
            }
            _ => (SeqEvent::Duplicate, 0),
        }
    }
}
