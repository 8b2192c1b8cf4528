//! The publisher's second step each wake-up: the link monitor polled, the tuner's and the
//! model's news noted, the link state's changes, the 10 Hz link report, the UI's view and the
//! status line when due.

use std::sync::atomic::Ordering;

use teleop_common::clock::Clock;
use teleop_common::link::monitor::LinkStats;
use teleop_common::msg::{LinkState, Message, Station, SwitchOutcome};
use teleop_common::schema::OperatorEvent;
use teleop_common::schema::operator::OperatorLinkEvent;
use teleop_common::telemetry::{RecItem, topics};

use super::Io;

impl Io {
    /// The link monitor, the tuner's reports, link reports, the UI's view and the status.
    pub(super) fn poll(&mut self) {
        let now_s = self.p.clock.now_s();
        let stats: Option<(LinkStats, u64)> = self.p.intake.lock().ok().map(|mut g| {
            g.monitor.poll(now_s);
            (g.monitor.stats(now_s), g.stats.errors())
        });
        let tuning_now = self.p.tuning.lock().ok().and_then(|g| g.clone());
        if let Some(t) = &tuning_now
            && self.last_tuning_window != Some(t.window)
        {
            self.last_tuning_window = Some(t.window);
            if !matches!(t.outcome, SwitchOutcome::Kept | SwitchOutcome::Rejected) {
                self.note(format!(
                    "{:.1} s tuner window {}: {:?}",
                    now_s, t.window, t.outcome
                ));
            }
        }
        let model_now = self.p.model.lock().ok().and_then(|g| g.clone());
        let tuner_now = self.p.tuner.lock().ok().and_then(|g| g.clone());
        if let Some((_, m)) = &model_now
            && m.version > self.last_model_version
        {
            self.last_model_version = m.version;
            self.note(format!(
                "{now_s:.1} s shadow re-identified: model v{}",
                m.version
            ));
        }
        let Some((st, decode_errors)) = stats else {
            return;
        };
        let alive = self.p.robot_alive.load(Ordering::Acquire);
        let ok = st.state != LinkState::Lost && alive;
        self.p.link_ok.store(ok, Ordering::Release);
        if self.last_link != Some(st.state) {
            self.event(&OperatorEvent::Link(OperatorLinkEvent {
                t_s: now_s,
                state: st.state,
                force_n: self.newest.map(|s| s.force_hand_n),
            }));
            self.note(format!("{now_s:.1} s link {:?}", st.state));
            tracing::info!(state = ?st.state, "operator-side link state");
            self.last_link = Some(st.state);
        }
        if now_s >= self.next_link_s {
            self.next_link_s = now_s + 0.1;
            let f = &self.p.figures;
            let lr = st.to_report(
                Station::Operator,
                self.p.clock.elapsed().as_nanos() as u64,
                decode_errors,
                f.overruns.load(Ordering::Relaxed),
                f.late_p99_us.load(Ordering::Relaxed) as f64,
                f.longest_late_us.load(Ordering::Relaxed) as f64,
            );
            if let Some(r) = self.p.rec.as_ref() {
                r.send(RecItem::Msg {
                    topic: topics::OPERATOR_LINK,
                    t_ns: lr.t_ns,
                    msg: Message::Link(lr),
                });
            }
            let _ = self.p.link_pub.send(&Message::Link(lr));
        }
        if !self.p.headless && now_s >= self.next_view_s {
            self.next_view_s = now_s + 0.05;
            self.fill_view(
                now_s,
                &st,
                alive,
                tuning_now.as_ref(),
                model_now.as_ref(),
                tuner_now.as_ref(),
            );
        }
        if now_s >= self.next_status_s {
            self.next_status_s = now_s + self.p.status_period_s;
            self.status(&st);
        }
    }
}
