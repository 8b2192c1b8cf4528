//! Time-domain passivity (Hannaford & Ryu, 2002) on the device's force–velocity port.
//!
//! The observer integrates the energy the operator's hand has put into everything behind the
//! device (station, link, robot, contact): `E = −Σ f·Δx`, where `f` is the force the device
//! applied to the hand during a tick and `Δx` the hand's displacement over it. A passive
//! teleoperator can never give back more than it took, so `E ≥ 0`; a delayed link makes the
//! contact look like an active spring (pushing in feels the old, smaller force; pulling out
//! the old, larger one) and drives `E` below zero. The controller then adds a variable
//! damper `α` in the next tick, just large enough to dissipate the deficit beyond a small
//! tolerated margin `E₀` ([`PassivityConfig::energy_margin_j`]):
//! `α = −(E + E₀) / (Δt · v²)`, `f ← f − α·v` (bounded by
//! [`PassivityConfig::max_damping_n_s_per_m`], ramped at [`PassivityConfig::rate_n_per_s`],
//! and, with the rest of the force, by the device limit). With `E₀ = 0` this is Hannaford &
//! Ryu's controller; with `E₀ > 0` the port is energy-bounded (it can give back at most `E₀`
//! more than it took), which is still stable.
//! Pure: time and inputs are arguments.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, non_negative, positive};

/// Passivity observer/controller settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PassivityConfig {
    /// On by default; off only for comparisons.
    pub enabled: bool,
    /// Deficit tolerated before the controller acts \[J\]: the port may give back at most this
    /// much more than it took (bounded energy, so still stable: 50 mJ is 7 N over 7 mm).
    /// The servo's lag behind the setpoint makes a contact look slightly active from the
    /// hand (the robot is shallower on the way in and deeper on the way out: a net deficit
    /// well inside the default margin over the paper's slow contact, see
    /// docs/MEASUREMENTS.md); tolerating that keeps the force in the hand the
    /// sensed force ÷ 35, while a delay-driven oscillation (joules within seconds) is still
    /// damped.
    pub energy_margin_j: f64,
    /// Largest damping the controller may add [N·s/m]. A damper rendered at sample time `T`
    /// on a moving mass `m` stays stable below about `2·m/T`: 800 N·s/m for the simulated
    /// hand (0.4 kg) at 1 kHz; set it to what the real device renders stably.
    pub max_damping_n_s_per_m: f64,
    /// Below this speed no damping is computed (α would be unbounded) [m/s].
    pub min_speed_mps: f64,
    /// Largest change of the commanded force (rendered force + damping) per second [N/s]:
    /// the damping ramps in and out instead of stepping (the renderer's own rate limit, 200
    /// N/s by default, still applies to the rendered part).
    pub rate_n_per_s: f64,
    /// Cut-off of the low-pass filter on the differentiated device position \[Hz\]. The
    /// damper must act on the velocity of the tick it damps: a filter's phase lag turns part
    /// of the damping into an active force (at 50 Hz the controller chattered against a
    /// delayed contact), so the default is barely filtered; the position's quantisation
    /// (0.007 mm: 7 mm/s per count and tick) is absorbed by the energy bookkeeping.
    pub velocity_cutoff_hz: f64,
}

impl Default for PassivityConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            energy_margin_j: 0.05,
            max_damping_n_s_per_m: 600.0,
            min_speed_mps: 1e-4,
            rate_n_per_s: 1000.0,
            velocity_cutoff_hz: 1000.0,
        }
    }
}

impl Validate for PassivityConfig {
    /// Checks the settings; the error names the key.
    fn validate(&self) -> Result<(), Invalid> {
        non_negative("energy_margin_j", self.energy_margin_j)?;
        positive("max_damping_n_s_per_m", self.max_damping_n_s_per_m)?;
        positive("min_speed_mps", self.min_speed_mps)?;
        positive("rate_n_per_s", self.rate_n_per_s)?;
        positive("velocity_cutoff_hz", self.velocity_cutoff_hz)
    }
}

/// One tick's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassivityOutput {
    /// Force to command along the mapped axis \[N\] (before the device's clamp).
    pub force_n: f64,
    /// Damping added this tick [N·s/m] (0 when passive or disabled).
    pub damping_n_s_per_m: f64,
    /// Observed energy after this tick's correction \[J\].
    pub energy_j: f64,
}

/// The observer's and controller's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Passivity {
    cfg: PassivityConfig,
    energy_j: f64,
    dissipated_j: f64,
    last_pos_m: Option<f64>,
    last_force_n: f64,
    vel_mps: f64,
    active_ticks: u64,
}

impl Passivity {
    /// At rest, no energy stored.
    pub fn new(cfg: PassivityConfig) -> Self {
        Self {
            cfg,
            energy_j: 0.0,
            dissipated_j: 0.0,
            last_pos_m: None,
            last_force_n: 0.0,
            vel_mps: 0.0,
            active_ticks: 0,
        }
    }

    /// The observed energy \[J\] (negative: the port has been active).
    pub fn energy_j(&self) -> f64 {
        self.energy_j
    }

    /// Energy the controller has dissipated so far \[J\].
    pub fn dissipated_j(&self) -> f64 {
        self.dissipated_j
    }

    /// Ticks in which the controller added damping.
    pub fn active_ticks(&self) -> u64 {
        self.active_ticks
    }

    /// The filtered device velocity [m/s].
    pub fn vel_mps(&self) -> f64 {
        self.vel_mps
    }

    /// One tick of `dt_s`: `pos_m` is the device's position along the mapped axis, `force_n`
    /// the force the renderer wants along it; `limit_n` the device's limit (the output's
    /// magnitude never exceeds it). The output changes by at most
    /// [`PassivityConfig::rate_n_per_s`] per second (the damping comes in and goes out as a
    /// ramp, never a step; the observer books the force actually applied, so a deficit not
    /// yet dissipated stays booked). Returns the force to command this tick.
    pub fn step(&mut self, dt_s: f64, pos_m: f64, force_n: f64, limit_n: f64) -> PassivityOutput {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s.min(0.1)
        } else {
            0.0
        };
        let force_n = if force_n.is_finite() { force_n } else { 0.0 };
        let limit_n = if limit_n.is_finite() {
            limit_n.abs()
        } else {
            0.0
        };
        // Observer: the work the hand did against the force of the last tick.
        if let (Some(p), true) = (self.last_pos_m, pos_m.is_finite()) {
            let dx = pos_m - p;
            self.energy_j -= self.last_force_n * dx;
            if dt > 0.0 {
                let a = 1.0 - (-std::f64::consts::TAU * self.cfg.velocity_cutoff_hz * dt).exp();
                self.vel_mps += a * (dx / dt - self.vel_mps);
            }
        }
        if pos_m.is_finite() {
            self.last_pos_m = Some(pos_m);
        }
        // Controller: dissipate a deficit over the next tick.
        let v = self.vel_mps;
        let mut alpha = 0.0;
        let mut out = force_n;
        let deficit_j = -(self.energy_j + self.cfg.energy_margin_j);
        if self.cfg.enabled && deficit_j > 0.0 && v.abs() >= self.cfg.min_speed_mps && dt > 0.0 {
            alpha = (deficit_j / (dt * v * v)).min(self.cfg.max_damping_n_s_per_m);
            out = force_n - alpha * v;
            self.active_ticks += 1;
        }
        let max_step_n = self.cfg.rate_n_per_s * dt;
        out = (self.last_force_n + (out - self.last_force_n).clamp(-max_step_n, max_step_n))
            .clamp(-limit_n, limit_n);
        // Book what the damper will dissipate at the current speed (the observer measures
        // the real work next tick; this only keeps the figure for reports).
        if alpha > 0.0 {
            self.dissipated_j += (force_n - out) * v * dt;
        }
        self.last_force_n = out;
        PassivityOutput {
            force_n: out,
            damping_n_s_per_m: alpha,
            energy_j: self.energy_j,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand (mass–spring–damper on a moving intent) against a virtual wall whose force
    /// reaches the hand `delay_ticks` late: the delayed spring is active, the observer must
    /// see it, and the controller must keep the contact from growing into an oscillation.
    /// Returns the peak-to-peak position and force over the last 5 s of 20 and the observed
    /// energy at the end.
    fn delayed_wall(enabled: bool, delay_ticks: usize) -> (f64, f64, f64) {
        delayed_wall_with(
            PassivityConfig {
                enabled,
                ..PassivityConfig::default()
            },
            delay_ticks,
        )
    }

    fn delayed_wall_with(cfg: PassivityConfig, delay_ticks: usize) -> (f64, f64, f64) {
        let dt = 1e-3;
        let (m, k_h, b_h) = (0.4, 600.0, 20.0);
        let (k_w, wall_m) = (10000.0, 0.0);
        let mut pc = Passivity::new(cfg);
        let (mut x, mut v) = (-0.01f64, 0.0f64);
        let mut queue = std::collections::VecDeque::from(vec![0.0; delay_ticks]);
        let (mut x_lo, mut x_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut f_lo, mut f_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for n in 0..20_000 {
            // Into the wall over 2 s, then press: rest at x ≈ 0.45 mm, 4.5 N.
            let intent = if n < 2000 {
                0.018 * n as f64 / 2000.0 - 0.01
            } else {
                0.008
            };
            let wall = if x > wall_m { -k_w * (x - wall_m) } else { 0.0 };
            queue.push_back(wall);
            let delayed = queue.pop_front().unwrap_or(0.0);
            let out = pc.step(dt, x, delayed, 7.0);
            let f_cmd = out.force_n;
            let a = (k_h * (intent - x) - b_h * v + f_cmd) / m;
            v += a * dt;
            x += v * dt;
            if n >= 15_000 {
                (x_lo, x_hi) = (x_lo.min(x), x_hi.max(x));
                (f_lo, f_hi) = (f_lo.min(f_cmd), f_hi.max(f_cmd));
            }
        }
        (x_hi - x_lo, f_hi - f_lo, pc.energy_j())
    }

    #[test]
    fn the_controller_stabilises_a_delayed_stiff_contact() {
        let (x_on, f_on, e_on) = delayed_wall(true, 100);
        let (x_off, f_off, e_off) = delayed_wall(false, 100);
        eprintln!(
            "delayed wall, 100 ms: with PC last 5 s peak-to-peak x {:.3} mm, f {f_on:.3} N, E {e_on:.4} J; \
             without: {:.3} mm, {f_off:.3} N, E {e_off:.4} J",
            x_on * 1e3,
            x_off * 1e3
        );
        // Without the controller the delayed wall pumps energy in: a sustained oscillation
        // (limit cycle against the 7 N clamp), and the observer sees the deficit grow.
        assert!(f_off > 5.0 && x_off > 5e-3, "{f_off} N, {x_off} m");
        assert!(e_off < -1.0, "{e_off}");
        // With it the deficit stays near the tolerated margin and the contact settles.
        assert!(e_on > -0.05 - 0.05, "{e_on}");
        assert!(f_on < 0.5 && x_on < 1e-3, "{f_on} N, {x_on} m");
    }

    #[test]
    fn a_passive_port_is_left_alone() {
        // No delay, a damped wall (b above the sampled spring's K·T/2, Colgate's bound):
        // passive, so even the strict controller (no margin) never acts.
        let mut pc = Passivity::new(PassivityConfig {
            energy_margin_j: 0.0,
            ..PassivityConfig::default()
        });
        for n in 0..5000 {
            let t = n as f64 * 1e-3;
            let x = 0.01 * (t * 6.0).sin();
            let v = 0.06 * (t * 6.0).cos();
            let f = if x > 0.0 { -1000.0 * x - 5.0 * v } else { 0.0 };
            let o = pc.step(1e-3, x, f, 7.0);
            assert_eq!(o.damping_n_s_per_m, 0.0);
        }
        assert!(
            pc.energy_j() >= -1e-4 && pc.active_ticks() == 0,
            "{}",
            pc.energy_j()
        );
    }

    #[test]
    fn a_deficit_beyond_the_margin_is_dissipated() {
        // Moving at 0.1 m/s while the device pushes along the motion: the port gives energy
        // (0.5 N · 0.1 mm = 50 µJ per tick). Margin 1 mJ: about 20 ticks free, then damping.
        let mut pc = Passivity::new(PassivityConfig {
            energy_margin_j: 1e-3,
            velocity_cutoff_hz: 1e4,
            ..PassivityConfig::default()
        });
        let mut first_active = None;
        for n in 0..60 {
            let o = pc.step(1e-3, n as f64 * 1e-4, 0.5, 7.0);
            if o.damping_n_s_per_m > 0.0 && first_active.is_none() {
                first_active = Some(n);
            }
            assert!(o.force_n <= 0.5 + 1e-12);
        }
        let n = first_active.unwrap();
        assert!((19..=23).contains(&n), "damping from tick {n}");
        assert!(pc.energy_j() > -1e-3 - 1e-4, "{}", pc.energy_j());
    }

    #[test]
    fn bounded_and_finite_for_any_input() {
        let mut pc = Passivity::new(PassivityConfig::default());
        let mut prev = 0.0;
        for (x, f) in [
            (0.0, 1.0),
            (f64::NAN, 5.0),
            (0.1, f64::INFINITY),
            (-0.1, -100.0),
            (0.2, 3.0),
        ] {
            let o = pc.step(1e-3, x, f, 7.0);
            assert!(o.force_n.is_finite() && o.force_n.abs() <= 7.0);
            assert!(o.energy_j.is_finite());
            assert!((o.force_n - prev).abs() <= 1.0 + 1e-12, "rate-limited");
            prev = o.force_n;
        }
    }

    #[test]
    fn bad_settings_are_named() {
        let c = PassivityConfig {
            max_damping_n_s_per_m: -1.0,
            ..PassivityConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "max_damping_n_s_per_m");
    }
}
