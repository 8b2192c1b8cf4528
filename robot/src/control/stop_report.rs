//! Measures each controlled stop, for the record and the tests: how long after the stop
//! began the piston stood still, and how far it went past the hold point. Pure.

pub use teleop_common::schema::StopFigures;

/// Watches one stop at a time.
#[derive(Debug, Clone, PartialEq)]
pub struct StopObserver {
    standstill_mps: f64,
    settle_s: f64,
    observe_s: f64,
    active: Option<Active>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Active {
    t0_s: f64,
    age_ms: f64,
    dir: f64,
    x0_m: f64,
    hold_m: Option<f64>,
    still_since_s: Option<f64>,
    standstill_at_s: Option<f64>,
    past_m: f64,
}

impl StopObserver {
    /// Standstill below `standstill_mps` held for `settle_s`; observe `observe_s` after the stop.
    pub fn new(standstill_mps: f64, settle_s: f64, observe_s: f64) -> Self {
        Self {
            standstill_mps,
            settle_s,
            observe_s,
            active: None,
        }
    }

    /// A stop began at `t_s` with the piston at `x_m` moving at `v_mps`; the newest command
    /// was `command_age_ms` old.
    pub fn start(&mut self, t_s: f64, x_m: f64, v_mps: f64, command_age_ms: f64) {
        self.active = Some(Active {
            t0_s: t_s,
            age_ms: command_age_ms,
            dir: if v_mps >= 0.0 { 1.0 } else { -1.0 },
            x0_m: x_m,
            hold_m: None,
            still_since_s: None,
            standstill_at_s: None,
            past_m: 0.0,
        });
    }

    /// Whether a stop is being observed.
    pub fn is_active(&self) -> bool {
        self.active.is_some()
    }

    /// The figures of the stop being observed, so far (the observation goes on).
    pub fn snapshot(&self) -> Option<StopFigures> {
        self.active.as_ref().map(Active::figures)
    }

    /// One tick: position, velocity, and the hold point once Holding began. Returns the
    /// figures when the observation ends.
    pub fn update(
        &mut self,
        t_s: f64,
        x_m: f64,
        v_mps: f64,
        hold_m: Option<f64>,
    ) -> Option<StopFigures> {
        let a = self.active.as_mut()?;
        if a.hold_m.is_none() {
            a.hold_m = hold_m;
        }
        if v_mps.abs() < self.standstill_mps {
            let since = *a.still_since_s.get_or_insert(t_s);
            if a.standstill_at_s.is_none() && t_s - since >= self.settle_s {
                a.standstill_at_s = Some(since);
            }
        } else {
            a.still_since_s = None;
        }
        if let Some(h) = a.hold_m {
            a.past_m = a.past_m.max((x_m - h) * a.dir);
        }
        if t_s - a.t0_s < self.observe_s {
            return None;
        }
        self.active.take().map(|a| a.figures())
    }
}

impl Active {
    fn figures(&self) -> StopFigures {
        StopFigures {
            t_stop_s: self.t0_s,
            command_age_ms: self.age_ms,
            standstill_ms: self
                .standstill_at_s
                .map_or(f64::NAN, |s| (s - self.t0_s) * 1e3),
            hold_m: self.hold_m.unwrap_or(self.x0_m),
            past_hold_m: self.past_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measures_standstill_and_excursion() {
        let mut o = StopObserver::new(0.002, 0.05, 1.0);
        o.start(1.0, 0.5, 0.2, 21.0);
        let mut fig = None;
        for k in 0..=1000 {
            let t = 1.0 + k as f64 * 1e-3;
            // Decelerates to rest in 100 ms, overshoots the hold point by 1 mm, settles back.
            let (x, v) = if t < 1.1 {
                (
                    0.5 + 0.2 * (t - 1.0) - (t - 1.0).powi(2),
                    0.2 - 2.0 * (t - 1.0),
                )
            } else if t < 1.2 {
                (
                    0.51 + 0.001 * ((t - 1.1) * 10.0 * std::f64::consts::PI).sin(),
                    0.0,
                )
            } else {
                (0.51, 0.0)
            };
            let hold = (t >= 1.1).then_some(0.51);
            if let Some(f) = o.update(t, x, v, hold) {
                fig = Some(f);
            }
            if k == 50 {
                // Half-way through the deceleration: no standstill yet, no excursion.
                let s = o.snapshot().unwrap();
                assert!(s.standstill_ms.is_nan() && s.past_hold_m == 0.0, "{s:?}");
                assert!(o.is_active());
            }
        }
        let f = fig.unwrap();
        assert!((f.standstill_ms - 99.0).abs() < 2.5, "{f:?}");
        assert!((f.past_hold_m - 0.001).abs() < 1e-5, "{f:?}");
        assert_eq!(f.command_age_ms, 21.0);
        assert!(!o.is_active());
    }
}
