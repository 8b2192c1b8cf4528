//! The command path between the controller and the valve (plant file `[drive]`): what a
//! dSPACE-style 1 kHz loop puts between the number the controller computes and the voltage
//! the valve's on-board electronics receive.
//!
//! In order, each control period:
//! 1. the D/A converter rounds the command to its step (`dac_resolution_v`);
//! 2. the amplifier's output range clamps it to ±`valve.u_max_v`;
//! 3. the command waits `delay_ticks` control periods: the controller computes from the
//!    samples taken at the start of a period and its output reaches the valve at the start of
//!    the next (computation and I/O);
//! 4. the amplifier's output follows it at no more than `slew_v_per_s`.
//!
//! The emulated rig runs its own path (the rig file's `[drive]`, by default the plant file's);
//! the shadow, its observer and identification run the plant file's, since the loop's
//! architecture and the amplifier's data sheet are known. Everything here depends only on the
//! sequence of commands, never on the plant's state, so an open-loop replay can pass its
//! recorded commands through [`CommandPath::apply_all`] once.
//!
//! Pure: no I/O, no clock.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range, non_negative};

/// The most control periods a command may wait ([`DriveParams::delay_ticks`]).
pub const MAX_DELAY_TICKS: u32 = 8;

/// The command path's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveParams {
    /// Control periods from the samples a command is computed from to the period in which
    /// the valve receives it: 0 is an instantaneous controller, 1 a loop that writes its
    /// output at the next sample (dSPACE DS1103 with the output written at the next
    /// interrupt). At most [`MAX_DELAY_TICKS`].
    pub delay_ticks: u32,
    /// The amplifier's output slew-rate limit [V/s]; 0 means none.
    pub slew_v_per_s: f64,
    /// The D/A converter's step \[V\]; 0 means none. 20 V / 2^16 for the DS1103's 16-bit
    /// ±10 V outputs.
    pub dac_resolution_v: f64,
}

impl Default for DriveParams {
    fn default() -> Self {
        Self {
            delay_ticks: 1,
            slew_v_per_s: 0.0,
            dac_resolution_v: 20.0 / 65_536.0,
        }
    }
}

impl DriveParams {
    /// A path that passes the command straight to the valve (no delay, slew or steps).
    pub fn ideal() -> Self {
        Self {
            delay_ticks: 0,
            slew_v_per_s: 0.0,
            dac_resolution_v: 0.0,
        }
    }
}

impl Validate for DriveParams {
    fn validate(&self) -> Result<(), Invalid> {
        if self.delay_ticks > MAX_DELAY_TICKS {
            return Err(Invalid::new(
                "delay_ticks",
                format!("must be at most {MAX_DELAY_TICKS} control periods"),
            ));
        }
        non_negative("slew_v_per_s", self.slew_v_per_s)?;
        in_range("dac_resolution_v", self.dac_resolution_v, 0.0, 1.0)
    }
}

/// The command path's state: the commands on their way and the amplifier's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandPath {
    params: DriveParams,
    u_max_v: f64,
    /// The commands waiting, oldest at `head`; only the first `delay_ticks` are used.
    pending_v: [f64; MAX_DELAY_TICKS as usize],
    head: usize,
    /// The amplifier's output now \[V\].
    out_v: f64,
}

impl CommandPath {
    /// A path at rest (nothing pending, output 0 V) with the amplifier range ±`u_max_v`.
    /// A `delay_ticks` above [`MAX_DELAY_TICKS`] (refused by [`Validate`]) is taken as the
    /// maximum.
    pub fn new(params: DriveParams, u_max_v: f64) -> Self {
        let params = DriveParams {
            delay_ticks: params.delay_ticks.min(MAX_DELAY_TICKS),
            ..params
        };
        Self {
            params,
            u_max_v,
            pending_v: [0.0; MAX_DELAY_TICKS as usize],
            head: 0,
            out_v: 0.0,
        }
    }

    /// A path whose pending commands (oldest first, as [`CommandPath::pending_v`] gives them)
    /// and output are these: a recorded window's start. Missing commands are 0 V; extra ones
    /// are dropped.
    pub fn with_state(params: DriveParams, u_max_v: f64, pending_v: &[f64], out_v: f64) -> Self {
        let mut p = Self::new(params, u_max_v);
        for (slot, v) in p.pending_v.iter_mut().zip(pending_v) {
            *slot = *v;
        }
        p.out_v = out_v;
        p
    }

    /// Back at rest: nothing pending, output 0 V (the amplifier centred at once).
    pub fn reset(&mut self) {
        *self = Self::new(self.params, self.u_max_v);
    }

    /// The parameters.
    pub fn params(&self) -> &DriveParams {
        &self.params
    }

    /// The commands on their way, oldest first \[V\].
    pub fn pending_v(&self) -> Vec<f64> {
        let n = self.params.delay_ticks as usize;
        (0..n)
            .map(|i| self.pending_v[(self.head + i) % n])
            .collect()
    }

    /// The amplifier's output now \[V\].
    pub fn out_v(&self) -> f64 {
        self.out_v
    }

    /// Takes the controller's command `u_cmd_v` for the period of `dt_s` starting now and
    /// returns the voltage the valve receives over it.
    pub fn apply(&mut self, u_cmd_v: f64, dt_s: f64) -> f64 {
        let p = &self.params;
        let stepped = if p.dac_resolution_v > 0.0 {
            (u_cmd_v / p.dac_resolution_v).round() * p.dac_resolution_v
        } else {
            u_cmd_v
        };
        let clamped = stepped.clamp(-self.u_max_v, self.u_max_v);
        let n = p.delay_ticks as usize;
        let target = if n == 0 {
            clamped
        } else {
            let oldest = std::mem::replace(&mut self.pending_v[self.head], clamped);
            self.head = (self.head + 1) % n;
            oldest
        };
        self.out_v = if p.slew_v_per_s > 0.0 {
            let step = p.slew_v_per_s * dt_s;
            self.out_v + (target - self.out_v).clamp(-step, step)
        } else {
            target
        };
        self.out_v
    }

    /// The voltages the valve receives for the commands `u_cmd_v`, one per period of `dt_s`,
    /// from this state (which is left unchanged).
    pub fn apply_all(&self, u_cmd_v: &[f64], dt_s: f64) -> Vec<f64> {
        let mut p = *self;
        u_cmd_v.iter().map(|&u| p.apply(u, dt_s)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path(delay_ticks: u32, slew_v_per_s: f64, dac_resolution_v: f64) -> CommandPath {
        CommandPath::new(
            DriveParams {
                delay_ticks,
                slew_v_per_s,
                dac_resolution_v,
            },
            10.0,
        )
    }

    #[test]
    fn ideal_path_passes_the_command_through() {
        let mut p = CommandPath::new(DriveParams::ideal(), 10.0);
        for u in [0.3, -2.0, 7.123456789] {
            assert_eq!(p.apply(u, 1e-3), u);
        }
        // The amplifier's range still clamps.
        assert_eq!(p.apply(25.0, 1e-3), 10.0);
        assert_eq!(p.apply(-25.0, 1e-3), -10.0);
    }

    #[test]
    fn delay_holds_each_command_for_its_periods() {
        for d in 0..=MAX_DELAY_TICKS {
            let mut p = path(d, 0.0, 0.0);
            let cmds: Vec<f64> = (1..=20).map(f64::from).map(|k| k * 0.1).collect();
            let out: Vec<f64> = cmds.iter().map(|&u| p.apply(u, 1e-3)).collect();
            let d = d as usize;
            assert!(out[..d].iter().all(|&v| v == 0.0), "delay {d}: {out:?}");
            assert_eq!(&out[d..], &cmds[..cmds.len() - d], "delay {d}");
            // The pending commands are the last `d`, oldest first.
            assert_eq!(p.pending_v(), cmds[cmds.len() - d..].to_vec());
        }
    }

    #[test]
    fn slew_limits_the_rate_and_reaches_the_target() {
        let mut p = path(0, 1000.0, 0.0);
        let out: Vec<f64> = (0..12).map(|_| p.apply(5.0, 1e-3)).collect();
        for (k, v) in out.iter().enumerate() {
            let want = (k as f64 + 1.0).min(5.0);
            assert!((v - want).abs() < 1e-12, "{k}: {v}");
        }
        let down = p.apply(-5.0, 1e-3);
        assert!((down - 4.0).abs() < 1e-12);
    }

    #[test]
    fn dac_rounds_to_its_step() {
        let step = 20.0 / 65_536.0;
        let mut p = path(0, 0.0, step);
        let v = p.apply(1.0001, 1e-3);
        assert!((v / step - (v / step).round()).abs() < 1e-9);
        assert!((v - 1.0001).abs() <= step / 2.0);
    }

    #[test]
    fn a_saved_state_resumes_the_same_sequence() {
        let mut a = path(3, 2000.0, 20.0 / 65_536.0);
        let cmds: Vec<f64> = (0..50).map(|k| (k as f64 * 0.37).sin() * 8.0).collect();
        for &u in &cmds[..20] {
            a.apply(u, 1e-3);
        }
        let b = CommandPath::with_state(*a.params(), 10.0, &a.pending_v(), a.out_v());
        assert_eq!(
            a.apply_all(&cmds[20..], 1e-3),
            b.apply_all(&cmds[20..], 1e-3)
        );
    }

    #[test]
    fn validation_names_the_key() {
        let bad = DriveParams {
            delay_ticks: MAX_DELAY_TICKS + 1,
            ..DriveParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "delay_ticks");
        let bad = DriveParams {
            slew_v_per_s: -1.0,
            ..DriveParams::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "slew_v_per_s");
        assert!(DriveParams::default().validate().is_ok());
    }
}
