//! The publisher's first step each wake-up: every sample the loop queued is stamped, sent
//! (the newest few of a backlog), recorded and traced.

use teleop_common::msg::Message;
use teleop_common::telemetry::{RecItem, topics};

use super::super::trace::trace_row;
use super::{Io, MAX_BURST};

impl Io {
    /// Sends, traces and records every sample the loop queued.
    pub(super) fn take_samples(&mut self) {
        while let Ok(mut s) = self.p.rx.pop() {
            // The send time is stamped at the hand-off to Zenoh, and the time since the loop
            // built the command (the rest of its tick, this thread's wake-up) is added to the
            // echoed hold: it is this station's own latency, like the robot's hold time, not
            // the link's. (The trace keeps the loop's time.)
            let now_ns = self.p.clock.elapsed().as_nanos() as u64;
            let built_ns = s.cmd.sent_ns;
            let queued_ns = now_ns.saturating_sub(built_ns);
            s.cmd.sent_ns = now_ns;
            if let Some(h) = self.handoff_us.as_mut() {
                let _ = h.record((queued_ns / 1000).max(1));
            }
            if s.cmd.echo_seq != 0 {
                s.cmd.echo_hold_ns = s.cmd.echo_hold_ns.saturating_add(queued_ns);
            }
            self.setpoints[(s.cmd.seq % 4096) as usize] = (s.cmd.seq, s.cmd.setpoint_pos_m);
            // After a stall of this thread the queue holds a backlog: the robot keeps only
            // the newest command, so send the last few and skip the rest (still traced and
            // recorded) instead of bursting stale setpoints onto the link.
            if self.p.rx.slots() >= MAX_BURST {
                self.superseded += 1;
            } else {
                match self.p.cmd_pub.send(&Message::Command(s.cmd)) {
                    Ok(()) => self.sent += 1,
                    Err(e) => {
                        self.errors += 1;
                        if self.errors == 1 {
                            tracing::warn!("publishing a command: {e}");
                        }
                    }
                }
            }
            if let Some(r) = self.p.rec.as_ref() {
                r.send(RecItem::Msg {
                    topic: topics::OPERATOR_CMD,
                    t_ns: s.cmd.sent_ns,
                    msg: Message::Command(s.cmd),
                });
            }
            if s.farewell {
                continue;
            }
            if let Some(t) = self.p.trace.as_mut() {
                t.row(&s);
            }
            if let Some(r) = self.p.rec.as_ref() {
                match serde_json::to_value(trace_row(&s)) {
                    Ok(value) => r.send(RecItem::Json {
                        topic: topics::OPERATOR_TRACE,
                        t_ns: built_ns,
                        value,
                    }),
                    Err(e) => tracing::warn!("trace row not recorded: {e}"),
                }
            }
            self.max_force = self.max_force.max(s.force_hand_n.abs());
            if s.pc.damping_n_s_per_m > 0.0 {
                self.pc_active_ticks += 1;
            }
            if let Some((st, rx_s)) = s.state
                && st.seq != self.last_state_seq
            {
                self.on_state(&s, &st, rx_s);
            }
            self.newest = Some(s);
        }
    }
}
