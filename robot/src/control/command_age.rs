//! The age of the newest command that the safety supervisor judges (pure): its wall-clock
//! age minus the robot loop's own stalls since it arrived.
//!
//! A stale command means the link or the operator went silent. When the robot's own loop is
//! not scheduled (a descheduled vCPU, a virtual machine paused by its host), the wall-clock
//! age of the newest command grows although the link is fine, and on resuming the loop would
//! see a command older than `stale_ms` before its I/O thread has handed over the commands
//! waiting in the socket: a stop caused by the robot's own stall, blamed on the link. So the
//! age counts the time the loop ran:
//!
//! * a wake-up more than `period + STALL_MIN_S` after the previous one is a **stall**
//!   ([`StallDetector`], [`teleop_common::clock::STALL_MIN_S`]), from
//!   one period after the previous wake-up to this one;
//! * the part of a stall after the command's arrival is not counted in its age, up to
//!   `max_discount_s` per command in all. A stall longer than that is judged in full (the
//!   robot stops unless a fresh command is already there), so a long freeze still stops it.
//!
//! Silence of the link while the loop runs is detected exactly as before (age > `stale_ms`
//! within one tick); the stall itself is the loop's overrun, counted and reported. Times are
//! arguments (seconds on the station's monotonic clock); no clock is read here.

use teleop_common::clock::StallDetector;

/// Tracks the loop's wake-ups and the newest command's arrival; see the [module docs](self).
#[derive(Debug, Clone)]
pub struct CommandAge {
    wakes: StallDetector,
    max_discount_s: f64,
    /// Arrival of the command the discount belongs to (NaN: none yet).
    arrival_s: f64,
    discount_s: f64,
}

impl CommandAge {
    /// A tracker for a loop of period `period_s` that discounts at most `max_discount_s` of
    /// its own stalls from a command's age (0: none; non-finite or negative count as 0).
    pub fn new(period_s: f64, max_discount_s: f64) -> CommandAge {
        CommandAge {
            wakes: StallDetector::new(period_s),
            max_discount_s: if max_discount_s.is_finite() && max_discount_s > 0.0 {
                max_discount_s
            } else {
                0.0
            },
            arrival_s: f64::NAN,
            discount_s: 0.0,
        }
    }

    /// One tick woken at `now_s` with the newest command's arrival time (`None`: no command
    /// yet). Returns the command's age \[s\] in the loop's running time: ∞ without a command
    /// or with a non-finite `now_s` (the supervisor then stops), never negative.
    pub fn step(&mut self, now_s: f64, arrival_s: Option<f64>) -> f64 {
        if !now_s.is_finite() {
            return f64::INFINITY;
        }
        let stall = self.wakes.wake(now_s);
        let Some(a) = arrival_s.filter(|a| a.is_finite()) else {
            return f64::INFINITY;
        };
        if a != self.arrival_s {
            self.arrival_s = a;
            self.discount_s = 0.0;
        }
        if let Some((from_s, _)) = stall {
            self.discount_s += (now_s - from_s.max(a)).max(0.0);
        }
        let age_s = (now_s - a).max(0.0);
        (age_s - self.discount_s.min(self.max_discount_s)).max(0.0)
    }

    /// Stalls seen so far.
    pub fn stalls(&self) -> u64 {
        self.wakes.stalls()
    }

    /// The longest stall so far \[s\].
    pub fn longest_stall_s(&self) -> f64 {
        self.wakes.longest_stall_s()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: f64 = 1e-3;

    /// Runs ticks at `times` with `arrival(t)`; returns the ages.
    fn run(a: &mut CommandAge, times: &[f64], arrival: impl Fn(f64) -> Option<f64>) -> Vec<f64> {
        times.iter().map(|&t| a.step(t, arrival(t))).collect()
    }

    fn close(x: f64, y: f64) -> bool {
        (x - y).abs() < 1e-9
    }

    #[test]
    fn on_time_ticks_give_the_wall_clock_age() {
        let mut a = CommandAge::new(P, 0.1);
        // Commands stop at 10 ms; ticks every ms, each up to 0.3 ms late or early: the age is the plain
        // age, so the supervisor's 20 ms watchdog trips at the same tick as without this.
        let times: Vec<f64> = (0..60)
            .map(|k| k as f64 * P + if k % 2 == 0 { 0.0003 } else { -0.0003 })
            .collect();
        let ages = run(&mut a, &times, |t| Some((t * 1e3).floor().min(10.0) * 1e-3));
        for (t, age) in times.iter().zip(&ages) {
            let plain = t - (t * 1e3).floor().min(10.0) * 1e-3;
            assert!(close(*age, plain.max(0.0)), "t {t}: {age} vs {plain}");
        }
        assert_eq!(a.stalls(), 0);
    }

    #[test]
    fn the_loops_own_stall_is_not_counted_against_the_link() {
        let mut a = CommandAge::new(P, 0.1);
        // Commands every ms up to 50 ms; the loop stalls from 50 ms (last wake) to 115 ms,
        // as the whole VM does when the host deschedules it; the I/O thread was frozen too,
        // so the newest command is still the one from 50 ms.
        let mut times: Vec<f64> = (0..=50).map(|k| k as f64 * P).collect();
        times.push(0.115);
        let arrival = |t: f64| Some((t * 1e3).floor().min(50.0) * 1e-3);
        let ages = run(&mut a, &times, arrival);
        // 65 ms old on the wall clock, 1 ms in running time (the period after the last wake).
        assert!(close(*ages.last().unwrap(), P), "{ages:?}");
        assert_eq!(a.stalls(), 1);
        assert!(close(a.longest_stall_s(), 0.064));
        // The operator really went silent at the stall: the loop catches up (ticks back to
        // back, no stall) and the age grows with the time run since resuming ...
        for k in 1..=25 {
            let t = 0.115 + f64::from(k) * 1e-5;
            let g = a.step(t, Some(0.05));
            assert!(close(g, P + f64::from(k) * 1e-5), "t {t}: {g}");
        }
        // ... so the watchdog trips 20 ms after resuming (21 ms of running time without a
        // command: the period before the stall counts).
        let later: Vec<f64> = (1..=30).map(|k| 0.115 + k as f64 * P).collect();
        let ages = run(&mut a, &later, |_| Some(0.05));
        let first_stale = later
            .iter()
            .zip(&ages)
            .find(|(_, g)| **g > 0.020 + 1e-9)
            .map(|(t, _)| *t);
        assert!(close(first_stale.unwrap(), 0.115 + 0.020), "{ages:?}");
        // A fresh command resets the discount.
        assert!(close(a.step(0.146, Some(0.1455)), 0.0005));
    }

    #[test]
    fn a_command_that_arrived_during_the_stall_gets_only_the_part_after_it() {
        let mut a = CommandAge::new(P, 0.1);
        a.step(0.010, Some(0.010));
        // The I/O thread ran during the loop's stall and delivered a command at 40 ms.
        let age = a.step(0.075, Some(0.040));
        // Wall age 35 ms, stall after its arrival 35 ms: running age 0.
        assert!(close(age, 0.0), "{age}");
        let mut a = CommandAge::new(P, 0.1);
        a.step(0.010, Some(0.010));
        // Arrived before the stall began (at 11 ms): the whole stall is discounted.
        let age = a.step(0.075, Some(0.0105));
        assert!(close(age, 0.0645 - 0.064), "{age}");
    }

    #[test]
    fn a_long_freeze_is_judged_in_full_beyond_the_cap() {
        let mut a = CommandAge::new(P, 0.1);
        a.step(0.0, Some(0.0));
        // A 500 ms freeze: at most 100 ms is discounted, the age is 400 ms: stale.
        let age = a.step(0.501, Some(0.0));
        assert!(close(age, 0.401), "{age}");
        // Several stalls add up against the same cap.
        let mut a = CommandAge::new(P, 0.1);
        a.step(0.0, Some(0.0));
        let mut t = 0.0;
        let mut age = 0.0;
        for _ in 0..5 {
            t += 0.041;
            age = a.step(t, Some(0.0));
        }
        // 5 stalls of 40 ms = 200 ms, capped at 100: age 205 − 100 = 105 ms.
        assert!(close(age, 0.105), "{age}");
        assert_eq!(a.stalls(), 5);
        // No discount at all with a zero cap (the plain wall-clock watchdog).
        let mut a = CommandAge::new(P, 0.0);
        a.step(0.0, Some(0.0));
        assert!(close(a.step(0.065, Some(0.0)), 0.065));
    }

    #[test]
    fn no_command_or_bad_times_are_stale() {
        let mut a = CommandAge::new(P, 0.1);
        assert_eq!(a.step(0.0, None), f64::INFINITY);
        assert_eq!(a.step(f64::NAN, Some(0.0)), f64::INFINITY);
        assert_eq!(a.step(0.001, Some(f64::NAN)), f64::INFINITY);
        // A command from the future (clock skew between threads) has age 0, never negative.
        assert_eq!(a.step(0.002, Some(0.003)), 0.0);
        // Time going backwards is no stall.
        a.step(0.010, Some(0.010));
        a.step(0.005, Some(0.010));
        assert_eq!(a.stalls(), 1);
        // Bad settings count as 0 (no discount).
        let mut z = CommandAge::new(f64::NAN, -1.0);
        z.step(0.0, Some(0.0));
        assert!(close(z.step(0.050, Some(0.0)), 0.050));
    }
}
