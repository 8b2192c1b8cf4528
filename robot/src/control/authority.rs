//! Command authority, pure policy: which operator session may move the robot. Time is an
//! argument.

/// One operator session at a time moves the robot.
///
/// The first session heard takes authority; another session's commands are refused while
/// the holder has been heard within `timeout_s`; after that the next session heard takes
/// over (the safety supervisor still demands a deliberate re-arm).
#[derive(Debug, Clone, PartialEq)]
pub struct Authority {
    holder: Option<u64>,
    last_heard_s: f64,
    timeout_s: f64,
}

/// The authority's verdict on one command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// From the holder.
    Accepted,
    /// This session takes authority now.
    Granted,
    /// Another session holds authority: ignored.
    Refused,
}

impl Authority {
    /// No holder yet; a holder silent for `timeout_s` loses authority.
    pub fn new(timeout_s: f64) -> Self {
        Self {
            holder: None,
            last_heard_s: f64::NEG_INFINITY,
            timeout_s,
        }
    }

    /// The session holding authority (0: none).
    pub fn holder(&self) -> u64 {
        self.holder.unwrap_or(0)
    }

    /// Judges a command from `session_id` arriving at `now_s`.
    pub fn judge(&mut self, session_id: u64, now_s: f64) -> Verdict {
        match self.holder {
            Some(h) if h == session_id => {
                self.last_heard_s = now_s;
                Verdict::Accepted
            }
            Some(_) if now_s - self.last_heard_s <= self.timeout_s => Verdict::Refused,
            _ => {
                self.holder = Some(session_id);
                self.last_heard_s = now_s;
                Verdict::Granted
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_session_at_a_time() {
        let mut a = Authority::new(1.0);
        assert_eq!(a.judge(7, 0.0), Verdict::Granted);
        assert_eq!(a.judge(7, 0.5), Verdict::Accepted);
        assert_eq!(a.judge(9, 1.0), Verdict::Refused);
        assert_eq!(a.judge(9, 1.4), Verdict::Refused);
        assert_eq!(a.judge(9, 1.6), Verdict::Granted, "7 silent for 1.1 s");
        assert_eq!(a.judge(7, 1.7), Verdict::Refused);
        assert_eq!(a.holder(), 9);
    }
}
