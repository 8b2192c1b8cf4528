//! The station's last measurements, kept for the shadow's prediction error and for online
//! re-identification: what an identification experiment records, tick by tick, with the state
//! observer's estimate beside each sample so that a segment can be replayed from it (multiple
//! shooting).

use std::collections::VecDeque;

use super::data::ExperimentData;
use crate::hydraulics::drive::MAX_DELAY_TICKS;
use crate::plant::Measurement;

/// One tick: the sensors, the command applied from them and the observer's estimate.
#[derive(Debug, Clone, Copy)]
struct Row {
    u_v: f64,
    ps_pa: f64,
    x_m: f64,
    p1_pa: f64,
    p2_pa: f64,
    us_v: f64,
    force_n: f64,
    state: [f64; 7],
}

/// A ring of the last `capacity` ticks, newest last.
#[derive(Debug, Clone)]
pub struct MeasurementWindow {
    capacity: usize,
    dt_s: f64,
    rows: VecDeque<Row>,
    /// The commands of the last ticks that left the ring, oldest first (at most
    /// [`MAX_DELAY_TICKS`]): the pending commands at the oldest tick's start.
    evicted_u_v: VecDeque<f64>,
    since_taken: usize,
}

impl MeasurementWindow {
    /// Keeps the last `capacity` ticks of period `dt_s`.
    pub fn new(capacity: usize, dt_s: f64) -> Self {
        Self {
            capacity,
            dt_s,
            rows: VecDeque::with_capacity(capacity + 1),
            evicted_u_v: VecDeque::with_capacity(MAX_DELAY_TICKS as usize + 1),
            since_taken: 0,
        }
    }

    /// Ticks held.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether no tick is held.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Ticks pushed since [`Self::mark_taken`] (or since the start).
    pub fn since_taken(&self) -> usize {
        self.since_taken
    }

    /// Marks the ticks held as used: [`Self::since_taken`] counts from zero again.
    pub fn mark_taken(&mut self) {
        self.since_taken = 0;
    }

    /// Forgets every tick (a gap in the data: a segment must not span it).
    pub fn clear(&mut self) {
        self.rows.clear();
        self.evicted_u_v.clear();
        self.since_taken = 0;
    }

    /// The measurement at a tick, the command applied from it and the observer's estimate of
    /// the state at it.
    pub fn push(&mut self, m: &Measurement, u_v: f64, state: [f64; 7]) {
        if self.rows.len() >= self.capacity
            && let Some(old) = self.rows.pop_front()
        {
            if self.evicted_u_v.len() >= MAX_DELAY_TICKS as usize {
                self.evicted_u_v.pop_front();
            }
            self.evicted_u_v.push_back(old.u_v);
        }
        self.rows.push_back(Row {
            u_v,
            ps_pa: m.ps_pa,
            x_m: m.x_m,
            p1_pa: m.p1_pa,
            p2_pa: m.p2_pa,
            us_v: m.us_v,
            force_n: m.force_n,
            state,
        });
        self.since_taken += 1;
    }

    /// The last `n` ticks as an experiment (no load known, tank pressure `pt_pa`), replayed
    /// from the observer's estimate at its first tick; `None` with fewer than `n` (or `n < 2`).
    pub fn last(&self, n: usize, pt_pa: f64) -> Option<ExperimentData> {
        let len = self.len();
        if n < 2 || len < n {
            return None;
        }
        Some(self.slice(len - n, n, pt_pa))
    }

    /// The last `n` ticks cut into `n / seg` whole segments of `seg` ticks, the last ending at
    /// the newest tick (a remainder is left at the old end), each replayed from the observer's
    /// estimate at its start (multiple shooting); `None` with fewer than `n` ticks or
    /// `seg` outside `2..=n`.
    pub fn segments(&self, n: usize, seg: usize, pt_pa: f64) -> Option<Vec<ExperimentData>> {
        let len = self.len();
        if seg < 2 || n < seg || len < n {
            return None;
        }
        let count = n / seg;
        let from = len - count * seg;
        Some(
            (0..count)
                .map(|i| self.slice(from + i * seg, seg, pt_pa))
                .collect(),
        )
    }

    /// Ticks `from .. from + n` as an experiment.
    fn slice(&self, from: usize, n: usize, pt_pa: f64) -> ExperimentData {
        let rows: Vec<&Row> = self.rows.iter().skip(from).take(n).collect();
        let col = |f: fn(&Row) -> f64| -> Vec<f64> { rows.iter().map(|r| f(r)).collect() };
        ExperimentData {
            name: "window".to_owned(),
            path: std::path::PathBuf::new(),
            dt_s: self.dt_s,
            t_s: (0..rows.len()).map(|k| k as f64 * self.dt_s).collect(),
            u_v: col(|r| r.u_v),
            ps_pa: col(|r| r.ps_pa),
            pt_pa: vec![pt_pa; rows.len()],
            load_kg: vec![0.0; rows.len()],
            x_m: col(|r| r.x_m),
            p1_pa: col(|r| r.p1_pa),
            p2_pa: col(|r| r.p2_pa),
            us_v: col(|r| r.us_v),
            force_n: col(|r| r.force_n),
            meta: Default::default(),
            initial_state: rows.first().map(|r| r.state),
            u_before_v: {
                let before: Vec<f64> = self
                    .evicted_u_v
                    .iter()
                    .copied()
                    .chain(self.rows.iter().take(from).map(|r| r.u_v))
                    .collect();
                before[before.len().saturating_sub(MAX_DELAY_TICKS as usize)..].to_vec()
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meas(x_m: f64) -> Measurement {
        Measurement {
            x_m,
            v_mps: 0.0,
            p1_pa: 1e6 + x_m,
            p2_pa: 2e6 - x_m,
            ps_pa: 7e6,
            us_v: x_m / 8.0,
            force_n: 0.0,
            force_saturated: false,
        }
    }

    #[test]
    fn keeps_the_newest_ticks_and_cuts_segments_from_the_end() {
        let mut w = MeasurementWindow::new(5, 1e-3);
        for k in 0..8 {
            let x = k as f64;
            w.push(&meas(x), -x, [x; 7]);
        }
        assert_eq!(w.len(), 5);
        assert_eq!(w.since_taken(), 8);
        let d = w.last(4, 1e5).unwrap();
        assert_eq!(d.x_m, vec![4.0, 5.0, 6.0, 7.0]);
        assert_eq!(d.u_v, vec![-4.0, -5.0, -6.0, -7.0]);
        assert_eq!(d.us_v, vec![0.5, 0.625, 0.75, 0.875]);
        assert_eq!(d.initial_state, Some([4.0; 7]));
        assert_eq!(d.t_s, vec![0.0, 1e-3, 2e-3, 3e-3]);
        // The commands before it, for the command path's delay: the ring's and those that
        // left it.
        assert_eq!(d.u_before_v, vec![-0.0, -1.0, -2.0, -3.0]);
        assert_eq!(w.last(5, 1e5).unwrap().u_before_v, vec![-0.0, -1.0, -2.0]);
        // 5 ticks in segments of 2: the newest 4, in two segments, each from its own estimate.
        let s = w.segments(5, 2, 1e5).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].x_m, vec![4.0, 5.0]);
        assert_eq!(s[1].x_m, vec![6.0, 7.0]);
        assert_eq!(s[1].initial_state, Some([6.0; 7]));
        assert_eq!(s[1].u_before_v, vec![-0.0, -1.0, -2.0, -3.0, -4.0, -5.0]);
        assert!(w.last(6, 1e5).is_none());
        assert!(w.segments(5, 1, 1e5).is_none());
        w.mark_taken();
        assert_eq!(w.since_taken(), 0);
        w.clear();
        assert!(w.is_empty() && w.last(2, 1e5).is_none());
    }
}
