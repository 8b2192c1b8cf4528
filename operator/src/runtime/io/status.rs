//! The periodic status line (an event: recorded, and on stdout when headless).

use teleop_common::link::monitor::LinkStats;
use teleop_common::schema::OperatorEvent;
use teleop_common::schema::operator::{
    OperatorLinkFigures, OperatorStatus, PassivityFigures, RobotSeen,
};

use super::super::trace::opt;
use super::Io;

impl Io {
    /// The periodic status line.
    pub(super) fn status(&self, st: &LinkStats) {
        let newest = self.newest;
        let rs = newest.and_then(|s| s.state);
        self.event(&OperatorEvent::Status(Box::new(OperatorStatus {
            t_s: newest.map(|s| s.t_s),
            link: OperatorLinkFigures {
                state: st.state,
                rtt_p50_us: st.rtt_p50_us,
                rtt_p99_us: st.rtt_p99_us,
                rtt_p999_us: st.rtt_p999_us,
                loss_frac: st.loss_frac,
                received: st.received,
                lost: st.lost,
                stale_ms: opt(st.stale_ms),
            },
            device_m: newest.map(|s| s.sp.device_m),
            setpoint_m: newest.map(|s| s.cmd.setpoint_pos_m),
            deadman: newest.map(|s| s.cmd.deadman),
            clutch: newest.map(|s| s.sp.clutch),
            device_fault: newest.map(|s| s.device_fault),
            robot: rs.map(|(s, _)| RobotSeen {
                pos_m: s.pos_m,
                safety: s.safety,
                reason: s.safety_reason,
                force_n: s.force_n,
                gains: s.gains,
            }),
            force_n: newest.map(|s| s.force_hand_n),
            force_status: newest.map(|s| format!("{:?}", s.force.status)),
            passivity: newest.map(|s| PassivityFigures {
                damping_n_s_per_m: s.pc.damping_n_s_per_m,
                energy_j: s.pc.energy_j,
            }),
        })));
        tracing::info!(
            link = ?st.state, rtt_p50_us = st.rtt_p50_us, rtt_p99_us = st.rtt_p99_us, loss = st.loss_frac,
            robot = ?rs.map(|(s, _)| s.safety), force_n = newest.map(|s| s.force_hand_n), "status"
        );
    }
}
