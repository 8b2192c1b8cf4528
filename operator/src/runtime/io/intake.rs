//! The receive side of the robot's state stream, on Zenoh's callback: decode counts, the
//! link monitor's arrivals (with the RTT from the echo), the latest-value slot.

use teleop_common::codec::{DecodeError, DecodeStats};
use teleop_common::link::monitor::LinkMonitor;
use teleop_common::link::ratelog::RateLimitedLog;
use teleop_common::link::slot::SlotWriter;
use teleop_common::msg::{Message, RobotState};

/// The receive side of the robot's state stream (Zenoh's callback).
#[derive(Debug)]
pub(in crate::runtime) struct StateIntake {
    pub(in crate::runtime) slot: SlotWriter<RobotState>,
    pub(in crate::runtime) monitor: LinkMonitor,
    pub(in crate::runtime) stats: DecodeStats,
    pub(in crate::runtime) log: RateLimitedLog,
    pub(in crate::runtime) session_id: u64,
    /// Round trips including both stations' hold times [µs].
    pub(in crate::runtime) rtt_total: Option<hdrhistogram::Histogram<u64>>,
}

impl StateIntake {
    /// One payload on the state key, arrived at `now_s` / `now_ns`.
    pub(in crate::runtime) fn on_payload(
        &mut self,
        decoded: Result<Message, DecodeError>,
        now_s: f64,
        now_ns: u64,
    ) {
        self.stats.record(&decoded);
        match decoded {
            Ok(Message::State(st)) => {
                let echo_ok = st.echo_session_id == self.session_id
                    && st.echo_seq != 0
                    && now_ns >= st.echo_sent_ns;
                let rtt_s = echo_ok.then(|| {
                    let total = now_ns - st.echo_sent_ns;
                    if let Some(h) = self.rtt_total.as_mut() {
                        let _ = h.record((total / 1000).max(1));
                    }
                    total.saturating_sub(st.hold_ns) as f64 * 1e-9
                });
                self.monitor.on_receive(now_s, st.seq, rtt_s);
                self.slot.write(st, now_s);
            }
            Ok(_) => {}
            Err(e) => {
                if self.log.should_log(e.kind(), now_s) {
                    tracing::warn!(
                        kind = e.kind().name(),
                        "undecodable robot state (dropped; logged once per second)"
                    );
                }
            }
        }
    }
}
