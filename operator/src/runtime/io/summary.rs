//! The publisher's end: the trace's last rows and the summary line.

use std::sync::atomic::Ordering;

use teleop_common::clock::Clock;
use teleop_common::schema::operator::{OperatorSummary, TrackingFigures};
use teleop_common::schema::{OperatorEvent, RecordingHealth, SCHEMA_VERSION};

use super::super::trace::opt;
use super::Io;

impl Io {
    /// The trace's end and the summary line.
    pub(super) fn finish(&mut self) {
        if let Some(t) = self.p.trace.as_mut() {
            t.finish();
        }
        let (st, rtt_total) = match self.p.intake.lock() {
            Ok(g) => (
                Some(g.monitor.stats(self.p.clock.now_s())),
                g.rtt_total
                    .as_ref()
                    .map(|h| (h.value_at_quantile(0.5), h.value_at_quantile(0.99))),
            ),
            Err(_) => (None, None),
        };
        let tracking = self.tracking;
        let rms = if tracking.n > 0 {
            (tracking.sum_sq / tracking.n as f64).sqrt()
        } else {
            f64::NAN
        };
        let f = &self.p.figures;
        let handoff = self.handoff_us.as_ref().filter(|h| !h.is_empty());
        let summary = OperatorEvent::Summary(Box::new(OperatorSummary {
            station: "operator".into(),
            schema_version: SCHEMA_VERSION,
            commands_sent: self.sent,
            commands_superseded: self.superseded,
            publish_errors: self.errors,
            rtt_p50_us: st.map(|s| s.rtt_p50_us),
            rtt_p99_us: st.map(|s| s.rtt_p99_us),
            rtt_p999_us: st.map(|s| s.rtt_p999_us),
            rtt_total_p50_us: rtt_total.map(|t| t.0),
            rtt_total_p99_us: rtt_total.map(|t| t.1),
            handoff_p50_us: handoff.map(|h| h.value_at_quantile(0.5)),
            handoff_p99_us: handoff.map(|h| h.value_at_quantile(0.99)),
            loss_frac: st.map(|s| s.loss_frac),
            received: st.map(|s| s.received),
            lost: st.map(|s| s.lost),
            link: st.map(|s| s.state),
            tracking: TrackingFigures {
                samples: tracking.n,
                rms_m: opt(rms),
                max_abs_m: tracking.max_abs,
            },
            force_n: self.newest.map(|s| s.force_hand_n),
            max_force_n: self.max_force,
            passivity_active_ticks: self.pc_active_ticks,
            passivity_energy_j: self.newest.map(|s| s.pc.energy_j),
            loop_overruns: f.overruns.load(Ordering::Acquire),
            loop_longest_late_ms: f.longest_late_us.load(Ordering::Acquire) as f64 * 1e-3,
            loop_realtime: f.realtime.load(Ordering::Acquire),
            recording: self.p.rec.as_ref().map(|r| RecordingHealth {
                failed: r.failed(),
                dropped: r.dropped(),
            }),
        }));
        if !self.p.headless {
            tracing::info!(?summary, "operator summary");
        }
        self.event(&summary);
    }
}
