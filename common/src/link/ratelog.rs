//! How often to log a decode error: at most once per kind per second, so that a peer sending
//! garbage at 1 kHz does not flood the log. Pure: time is an argument.

use crate::codec::DecodeErrorKind;

/// Answers whether to log a decode error now: at most once per kind per
/// [`RateLimitedLog::INTERVAL_S`]. Pure: time is an argument (seconds of any
/// monotonic clock, e.g. [`crate::clock::Clock::now_s`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RateLimitedLog {
    last_s: [Option<f64>; DecodeErrorKind::COUNT],
}

impl RateLimitedLog {
    /// Minimum interval between two logs of the same kind (s).
    pub const INTERVAL_S: f64 = 1.0;

    /// Nothing logged yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// `true` if an error of kind `kind` at time `now_s` should be logged
    /// (and records that it was): the first time, then once at least
    /// [`Self::INTERVAL_S`] has passed since the last `true` for that kind.
    /// If time goes backwards (another clock origin), it logs and restarts
    /// from `now_s`. A non-finite `now_s` answers `false` and changes nothing.
    pub fn should_log(&mut self, kind: DecodeErrorKind, now_s: f64) -> bool {
        if !now_s.is_finite() {
            return false;
        }
        let last = &mut self.last_s[kind.index()];
        let due = match *last {
            None => true,
            Some(t) => now_s < t || now_s - t >= Self::INTERVAL_S,
        };
        if due {
            *last = Some(now_s);
        }
        due
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_limited_log_once_per_kind_per_second() {
        let mut log = RateLimitedLog::new();
        let m = DecodeErrorKind::Malformed;
        let v = DecodeErrorKind::Version;
        assert!(log.should_log(m, 10.0));
        assert!(!log.should_log(m, 10.0));
        assert!(!log.should_log(m, 10.5));
        assert!(!log.should_log(m, 10.999));
        // Another kind has its own budget.
        assert!(log.should_log(v, 10.5));
        assert!(!log.should_log(v, 11.0));
        assert!(log.should_log(m, 11.0));
        assert!(!log.should_log(m, 11.9));
        assert!(log.should_log(v, 11.5));
        assert!(log.should_log(m, 100.0));
        // At 1 kHz for 3 s: 3 logs.
        let mut log = RateLimitedLog::new();
        let n = (0..3000)
            .filter(|&i| log.should_log(m, f64::from(i) * 1e-3))
            .count();
        assert_eq!(n, 3);
    }

    #[test]
    fn rate_limited_log_odd_times() {
        let mut log = RateLimitedLog::new();
        let k = DecodeErrorKind::NonFinite;
        assert!(!log.should_log(k, f64::NAN));
        assert!(log.should_log(k, 5.0));
        assert!(!log.should_log(k, f64::INFINITY));
        assert!(!log.should_log(k, 5.5));
        // Time went backwards: log and restart from there.
        assert!(log.should_log(k, 1.0));
        assert!(!log.should_log(k, 1.5));
        assert!(log.should_log(k, 2.0));
    }
}
