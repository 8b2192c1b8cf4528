//! The link monitor's rules, through its public interface.

use super::*;
use crate::config::Validate;

const MS: f64 = 0.001;

/// Feeds seq `first..first+n` at 1 kHz from `t0_s`, polling every tick, with a fixed
/// RTT; `drop` decides which seqs are not delivered. Returns the time after the last.
fn stream(
    m: &mut LinkMonitor,
    t0_s: f64,
    first: u64,
    n: u64,
    rtt_s: f64,
    drop: impl Fn(u64) -> bool,
) -> f64 {
    for i in 0..n {
        let t = t0_s + i as f64 * MS;
        let s = first + i;
        if !drop(s) {
            m.on_receive(t, s, Some(rtt_s));
        }
        m.poll(t);
    }
    t0_s + n as f64 * MS
}

#[test]
fn default_config_is_valid_and_validate_names_field() {
    assert_eq!(MonitorConfig::default().validate(), Ok(()));
    let c = MonitorConfig {
        hysteresis_frac: 1.5,
        ..Default::default()
    };
    assert_eq!(c.validate().unwrap_err().key, "hysteresis_frac");
    let c = MonitorConfig {
        loss_window: 0,
        ..Default::default()
    };
    assert_eq!(c.validate().unwrap_err().key, "loss_window");
    let c = MonitorConfig {
        lost_stale_ms: f64::NAN,
        ..Default::default()
    };
    assert_eq!(c.validate().unwrap_err().key, "lost_stale_ms");
    // Invalid configs are sanitized, not panicked on.
    let m = LinkMonitor::new(MonitorConfig {
        loss_window: 0,
        recover_ms: f64::NAN,
        ..Default::default()
    });
    assert_eq!(m.config().validate(), Ok(()));
}

#[test]
fn starts_lost_and_steady_stream_becomes_healthy_after_recover() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    assert_eq!(m.state(), LinkState::Lost);
    assert_eq!(m.poll(0.0), LinkState::Lost);
    assert_eq!(m.last_receive_s(), None);
    let mut became_healthy = None;
    for i in 0..2000u64 {
        let t = i as f64 * MS;
        m.on_receive(t, i, Some(0.001));
        let s = m.poll(t);
        if s == LinkState::Healthy && became_healthy.is_none() {
            became_healthy = Some(i);
        }
        if i < 500 {
            assert_eq!(s, LinkState::Lost, "tick {i}");
        }
        if i >= 500 {
            assert_eq!(s, LinkState::Healthy, "tick {i}");
        }
    }
    assert_eq!(became_healthy, Some(500));
    let st = m.stats(1.999);
    assert_eq!(st.loss_frac, 0.0);
    assert_eq!(st.jitter_us, 0.0);
    assert!((st.rtt_p50_us - 1000.0).abs() <= 1.0);
    assert_eq!(st.received, 2000);
    assert_eq!(st.lost, 0);
}

#[test]
fn percentiles_of_known_set() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    for us in 1..=1000u64 {
        m.on_receive(0.0, us, Some(us as f64 * 1e-6));
    }
    let st = m.stats(0.0);
    assert!((st.rtt_p50_us - 500.0).abs() <= 1.0, "{}", st.rtt_p50_us);
    assert!((st.rtt_p99_us - 990.0).abs() <= 1.0, "{}", st.rtt_p99_us);
    assert!((st.rtt_p999_us - 999.0).abs() <= 1.0, "{}", st.rtt_p999_us);
    assert_eq!(st.rtt_last_us, 1000.0);
    m.reset_histogram();
    let st = m.stats(0.0);
    assert_eq!(st.rtt_p50_us, 0.0);
    // Resetting the histogram keeps the smoothed metrics.
    assert_eq!(st.rtt_last_us, 1000.0);
    assert!(st.jitter_us > 0.0);
}

#[test]
fn loss_five_percent() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    stream(&mut m, 0.0, 0, 5000, 0.001, |s| s % 20 == 7);
    let st = m.stats(5.0);
    assert!((st.loss_frac - 0.05).abs() < 0.002, "{}", st.loss_frac);
    assert_eq!(st.lost, 250);
    // 5% < 8% (hysteresis threshold): Healthy.
    assert_eq!(m.state(), LinkState::Healthy);
}

#[test]
fn loss_twenty_percent_degrades_and_recovers_with_hysteresis() {
    let cfg = MonitorConfig::default();
    let mut m = LinkMonitor::new(cfg);
    // Clean start to Healthy.
    let t = stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
    assert_eq!(m.state(), LinkState::Healthy);
    // 20% loss.
    let t = stream(&mut m, t, 1000, 2000, 0.001, |s| s % 5 == 0);
    assert_eq!(m.state(), LinkState::Degraded);
    assert!((m.stats(t).loss_frac - 0.2).abs() < 0.002);
    // Clean again: loss decays 0.2 -> 0; it is "good" once < 0.08, Healthy only
    // 500 ms after that, and not before.
    let good_loss = cfg.degraded_loss_frac * (1.0 - cfg.hysteresis_frac); // ≈ 0.08
    let mut good_at = None;
    let mut healthy_at = None;
    for i in 0..3000u64 {
        let now = t + i as f64 * MS;
        m.on_receive(now, 3000 + i, Some(0.001));
        let s = m.poll(now);
        let loss = m.stats(now).loss_frac;
        if good_at.is_none() && loss < good_loss {
            good_at = Some(i);
        }
        if loss >= good_loss {
            // In the hysteresis band (and above) it stays Degraded.
            assert_eq!(s, LinkState::Degraded, "i {i} loss {loss}");
        }
        if healthy_at.is_none() && s == LinkState::Healthy {
            healthy_at = Some(i);
        }
    }
    let good_at = good_at.unwrap();
    let healthy_at = healthy_at.unwrap();
    assert!((590..=602).contains(&good_at), "{good_at}");
    // recover_ms after the metrics became good (one tick of float slack), not before.
    assert!(
        (good_at + 500..=good_at + 501).contains(&healthy_at),
        "good {good_at} healthy {healthy_at}"
    );
}

#[test]
fn high_rtt_degrades() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    let t = stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
    assert_eq!(m.state(), LinkState::Healthy);
    // A single 50 ms outlier does not degrade (smoothed RTT 1 + 49/8 ≈ 7 ms,
    // jitter 49/16 ≈ 3 ms)...
    m.on_receive(t, 1000, Some(0.050));
    assert_eq!(m.poll(t), LinkState::Healthy);
    // ...but a sustained 40 ms RTT does, within a few tens of samples.
    let mut degraded_after = None;
    for i in 0..200u64 {
        let now = t + (i + 1) as f64 * MS;
        m.on_receive(now, 1001 + i, Some(0.040));
        if m.poll(now) == LinkState::Degraded {
            degraded_after = Some(i);
            break;
        }
    }
    let n = degraded_after.unwrap();
    assert!(n < 30, "{n}");
}

#[test]
fn jitter_degrades() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    // RTT alternating 1 ms / 13 ms: |D| = 12 ms, jitter -> 12 ms > 5 ms; srtt ~7 ms.
    stream(&mut m, 0.0, 0, 2000, 0.001, |_| false);
    for i in 0..200u64 {
        let now = 2.0 + i as f64 * MS;
        let rtt = if i % 2 == 0 { 0.013 } else { 0.001 };
        m.on_receive(now, 2000 + i, Some(rtt));
        m.poll(now);
    }
    let st = m.stats(2.2);
    assert!(st.jitter_us > 5000.0, "{}", st.jitter_us);
    assert!(st.rtt_smoothed_us < 30_000.0);
    assert_eq!(m.state(), LinkState::Degraded);
}

#[test]
fn stream_stop_is_lost_exactly_after_lost_stale_ms() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
    let last = 0.999;
    assert_eq!(m.last_receive_s(), Some(last));
    assert_eq!(m.poll(last + 0.099), LinkState::Healthy);
    assert_eq!(m.poll(last + 0.101), LinkState::Lost);
    assert!((m.stats(last + 0.101).stale_ms - 101.0).abs() < 1e-6);
    // Resumes: stays Lost for recover_ms of flow, then Healthy.
    let t0 = 2.0;
    for i in 0..600u64 {
        let now = t0 + i as f64 * MS;
        m.on_receive(now, 1000 + i, Some(0.001));
        let s = m.poll(now);
        if i < 500 {
            assert_eq!(s, LinkState::Lost, "{i}");
        } else {
            assert_eq!(s, LinkState::Healthy, "{i}");
        }
    }
}

/// A healthy 1 kHz stream up to 0.999 s, then the polling thread stalls from 1.0 s to
/// `to_s` (the whole process frozen: no arrival either) and reports it at its wake-up.
fn frozen_until(discount_ms: f64, to_s: f64) -> LinkMonitor {
    let mut m = LinkMonitor::new(MonitorConfig::default()).with_stall_discount_ms(discount_ms);
    stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
    assert_eq!(m.poll(0.999), LinkState::Healthy);
    m.own_stall(1.0, to_s);
    m
}

#[test]
fn the_stations_own_stall_is_not_silence_of_the_link() {
    // Frozen 150 ms: 151 ms since the last arrival, 150 of them the station's own
    // stall, capped at 100 → 51 ms of silence: still Healthy.
    let mut m = frozen_until(100.0, 1.150);
    assert_eq!(m.poll(1.150), LinkState::Healthy);
    assert!((m.stats(1.150).stale_ms - 51.0).abs() < 1e-6);
    assert_eq!(m.own_stalls(), 1);
    // The commands queued in the socket arrive; the flow was not broken.
    let t = stream(&mut m, 1.151, 1000, 10, 0.001, |_| false);
    assert_eq!(m.poll(t), LinkState::Healthy);
    // Without the discount (the default) the same freeze is a lost link.
    let mut m = frozen_until(0.0, 1.150);
    assert_eq!(m.poll(1.150), LinkState::Lost);
}

#[test]
fn a_freeze_longer_than_the_discount_still_loses_the_link() {
    // 251 ms since the last arrival, 100 discounted: 151 > 100 → Lost.
    let mut m = frozen_until(100.0, 1.250);
    assert_eq!(m.poll(1.250), LinkState::Lost);
    assert!((m.stats(1.250).stale_ms - 151.0).abs() < 1e-6);
    // Exactly at the edge: 199 ms, 100 discounted = 99 ms; 1 ms later 101 → Lost (the
    // station is running again, so silence counts in full).
    let mut m = frozen_until(100.0, 1.198);
    assert_eq!(m.poll(1.198), LinkState::Healthy);
    assert_eq!(m.poll(1.200), LinkState::Lost);
}

#[test]
fn silence_while_the_station_runs_is_judged_as_before() {
    let mut m = LinkMonitor::new(MonitorConfig::default()).with_stall_discount_ms(100.0);
    stream(&mut m, 0.0, 0, 1000, 0.001, |_| false);
    // A stall that ended before the last arrival discounts nothing.
    m.own_stall(0.9, 0.95);
    assert_eq!(m.poll(0.999 + 0.099), LinkState::Healthy);
    assert_eq!(m.poll(0.999 + 0.101), LinkState::Lost);
    // A stall that began before the last arrival counts from the arrival on: arrival at
    // 2.0, stall 1.99..2.05 → 50 ms discounted; silence to 2.151 is 151 − 50 = 101 → Lost.
    let mut m = LinkMonitor::new(MonitorConfig::default()).with_stall_discount_ms(100.0);
    let t = stream(&mut m, 1.4, 0, 601, 0.001, |_| false);
    assert!((t - 2.001).abs() < 1e-9);
    m.own_stall(1.99, 2.05);
    assert_eq!(m.poll(2.149), LinkState::Healthy);
    assert_eq!(m.poll(2.151), LinkState::Lost);
}

#[test]
fn the_discount_belongs_to_one_silence() {
    // A discounted freeze, then arrivals: the next silence gets no credit from it.
    let mut m = frozen_until(100.0, 1.090);
    assert_eq!(m.poll(1.090), LinkState::Healthy);
    let t = stream(&mut m, 1.091, 1000, 10, 0.001, |_| false);
    let last = t - 0.001;
    assert_eq!(m.poll(last + 0.099), LinkState::Healthy);
    assert_eq!(m.poll(last + 0.101), LinkState::Lost);
    // Several stalls in one silence add up against the same cap: 4 × 40 ms = 160,
    // capped at 100; 251 ms of silence − 100 = 151 → Lost.
    let mut m = frozen_until(100.0, 1.040);
    for k in 1..4 {
        let from = 1.040 + f64::from(k) * 0.050;
        m.own_stall(from - 0.040, from);
    }
    assert_eq!(m.poll(1.190), LinkState::Healthy, "190 − 100 = 90 ms");
    assert_eq!(m.poll(1.250), LinkState::Lost);
    // Garbage intervals are ignored.
    let mut m = frozen_until(100.0, 1.0);
    m.own_stall(f64::NAN, 2.0);
    m.own_stall(1.0, f64::INFINITY);
    m.own_stall(1.05, 1.01);
    assert_eq!(m.poll(1.101), LinkState::Lost);
}

#[test]
fn duplicates_and_reordering() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    let t = stream(&mut m, 0.0, 0, 100, 0.001, |_| false);
    m.on_receive(t, 99, None); // duplicate of highest
    m.on_receive(t, 50, None); // duplicate inside window
    let st = m.stats(t);
    assert_eq!(st.duplicates, 2);
    assert_eq!(st.lost, 0);
    // Gap: 100, 101 missing, 102 arrives.
    m.on_receive(t, 102, None);
    assert_eq!(m.stats(t).lost, 2);
    // Late 100 arrives: un-lost, counted reordered.
    m.on_receive(t, 100, None);
    let st = m.stats(t);
    assert_eq!(st.lost, 1);
    assert_eq!(st.reordered, 1);
    assert!((st.loss_frac - 1.0 / 103.0).abs() < 1e-12);
    // Same late one again: duplicate now.
    m.on_receive(t, 100, None);
    assert_eq!(m.stats(t).duplicates, 3);
    assert_eq!(m.stats(t).lost, 1);
}

#[test]
fn loss_window_slides() {
    let cfg = MonitorConfig {
        loss_window: 10,
        ..Default::default()
    };
    let mut m = LinkMonitor::new(cfg);
    m.on_receive(0.0, 0, None);
    m.on_receive(0.0, 5, None); // 1..=4 lost
    assert!((m.stats(0.0).loss_frac - 4.0 / 6.0).abs() < 1e-12);
    for s in 6..=14 {
        m.on_receive(0.0, s, None);
    }
    // Window is 5..=14: all received.
    assert_eq!(m.stats(0.0).loss_frac, 0.0);
    assert_eq!(m.stats(0.0).lost, 4);
    // A late 3 is outside the window: reset? No: back = 11 >= 10 => restart.
    m.on_receive(0.0, 3, None);
    assert_eq!(m.stats(0.0).seq_resets, 2);
}

#[test]
fn restart_and_huge_jumps_reset_tracking() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    let t = stream(&mut m, 0.0, 0, 5000, 0.001, |_| false);
    assert_eq!(m.state(), LinkState::Healthy);
    // Peer restarts at 0.
    let t = stream(&mut m, t, 0, 100, 0.001, |_| false);
    let st = m.stats(t);
    assert_eq!(st.lost, 0);
    assert_eq!(st.loss_frac, 0.0);
    assert_eq!(st.seq_resets, 2);
    assert_eq!(m.state(), LinkState::Healthy);
    // Huge forward jump.
    m.on_receive(t, 1_000_000_000, None);
    m.on_receive(t, 1_000_000_001, None);
    let st = m.stats(t);
    assert_eq!(st.lost, 0);
    assert_eq!(st.seq_resets, 3);
    // u64 wrap.
    m.on_receive(t, u64::MAX - 1, None);
    m.on_receive(t, u64::MAX, None);
    m.on_receive(t, 0, None);
    m.on_receive(t, 1, None);
    let st = m.stats(t);
    assert_eq!(st.lost, 0);
    assert_eq!(st.seq_resets, 5);
}

#[test]
fn invalid_rtt_ignored_and_counted() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    m.on_receive(0.0, 0, Some(0.001));
    m.on_receive(0.001, 1, Some(f64::NAN));
    m.on_receive(0.002, 2, Some(-0.001));
    m.on_receive(0.003, 3, Some(f64::INFINITY));
    m.on_receive(0.004, 4, Some(1e9)); // valid, saturates in the histogram
    m.on_receive(0.005, 5, Some(0.0)); // valid: 0 us
    let st = m.stats(0.005);
    assert_eq!(st.rtt_invalid, 3);
    assert_eq!(st.received, 6);
    assert_eq!(st.rtt_last_us, 0.0);
    assert!(st.rtt_p999_us <= 60_100_000.0);
    assert!(st.rtt_smoothed_us.is_finite());
}

#[test]
fn nan_and_backward_times_do_not_panic() {
    let mut m = LinkMonitor::new(MonitorConfig::default());
    m.on_receive(f64::NAN, 0, Some(0.001));
    assert_eq!(m.last_receive_s(), None);
    assert_eq!(m.poll(f64::NAN), LinkState::Lost);
    m.on_receive(10.0, 1, Some(0.001));
    m.on_receive(5.0, 2, Some(0.001)); // time went backwards
    assert_eq!(m.last_receive_s(), Some(5.0));
    m.poll(4.0);
    m.poll(f64::NEG_INFINITY);
    m.poll(f64::INFINITY);
    let st = m.stats(f64::NAN);
    assert_eq!(st.received, 3);
    assert_eq!(st.stale_ms, f64::INFINITY);
    let _ = m.stats(-1e300);
    // Recovers normally once time is sane.
    let t = stream(&mut m, 20.0, 3, 1000, 0.001, |_| false);
    assert_eq!(m.poll(t), LinkState::Healthy);
}
