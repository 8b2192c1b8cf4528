//! A robot state the publisher sees for the first time: recorded, the tracking figure, the
//! robot's safety changes as events and notes.

use teleop_common::msg::{Message, RobotState, SafetyState};
use teleop_common::schema::OperatorEvent;
use teleop_common::schema::operator::RobotSafetyEvent;
use teleop_common::telemetry::{RecItem, topics};

use super::Io;
use crate::tick::OpSample;

impl Io {
    /// A robot state seen for the first time in sample `s`, arrived at `rx_s`.
    pub(super) fn on_state(&mut self, s: &OpSample, st: &RobotState, rx_s: f64) {
        self.last_state_seq = st.seq;
        if !self.p.headless {
            self.chart.push_state(st);
        }
        if let Some(r) = self.p.rec.as_ref() {
            // Logged at its arrival (the operator clock, like `echo_sent_ns`): the report
            // takes each state's round trip from it.
            r.send(RecItem::Msg {
                topic: topics::ROBOT_STATE,
                t_ns: (rx_s * 1e9) as u64,
                msg: Message::State(*st),
            });
        }
        let (seq, sp) = self.setpoints[(st.echo_seq % 4096) as usize];
        if seq == st.echo_seq && st.safety == SafetyState::Armed {
            let e = sp - st.pos_m;
            self.tracking.n += 1;
            self.tracking.sum_sq += e * e;
            self.tracking.max_abs = self.tracking.max_abs.max(e.abs());
        }
        if self.last_safety != Some(st.safety) {
            self.event(&OperatorEvent::RobotSafety(RobotSafetyEvent {
                t_s: s.t_s,
                state: st.safety,
                reason: st.safety_reason,
            }));
            self.note(format!(
                "{:.1} s robot {:?} ({:?})",
                s.t_s, st.safety, st.safety_reason
            ));
            tracing::info!(state = ?st.safety, reason = ?st.safety_reason, "robot safety state");
            self.last_safety = Some(st.safety);
        }
    }
}
