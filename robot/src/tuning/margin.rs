//! The robustness of a candidate's loop: its stability and sensitivity peak on the plant
//! linearised where the window starts.
//!
//! The paper's cost is the ISE on the shadow, and the shadow's model rewards gains that only
//! it can be trusted with: a loop whose derivative term damps a hydraulic mode of its own
//! damping ratio about 0.02 tracks best on the model and is the first to ring on a rig whose
//! mode sits elsewhere. The classical guard is a bound on the peak of the sensitivity
//! function, `Ms = max_ω |1 / (1 + L(e^{jωT}))|`: `1 / Ms` is the shortest distance from the
//! Nyquist curve to −1, so `Ms ≤ 2` guarantees a gain margin of at least 2 (6 dB) and a phase
//! margin of at least 29°, whatever else the loop does (Åström & Hägglund, *Advanced PID
//! Control*, 2006, §4.4 and ch. 7, where PID design is the minimisation of an integrated
//! error subject to a bound on Ms, 1.4 to 2).
//!
//! What is linearised, once per window (the plant does not depend on the gains):
//! - the model's seven states at the window's initial estimated state, the valve input the
//!   command path holds there, the measured supply pressure and contact force (central
//!   differences; at the centred spool they average the two sides' flow gains);
//! - sampled exactly at the control period (zero-order hold, by the matrix exponential);
//! - the command path's delay in control periods (its D/A steps and clamp are not linear and
//!   are left out).
//!
//! Per candidate, the discrete controller of [`crate::control::Pid`] as it runs
//! (the integral added after the output is formed, the derivative a filtered backward
//! difference) closes the loop: the closed loop's eigenvalues give stability, and the
//! sensitivity on a logarithmic grid up to the Nyquist frequency, refined around its largest
//! value, gives Ms.
//!
//! Pure: no I/O, no clock.

use nalgebra::{Complex, DMatrix, SMatrix, SVector};

use crate::control::{Gains, PidConfig, TICK_S};
use crate::hydraulics::{ConstantForce, HydraulicModel, HydraulicState, Inputs};

/// Points of the frequency grid (logarithmic, from [`LOWEST_RAD_S`] to the Nyquist frequency).
pub const GRID_POINTS: usize = 800;

/// The grid's lowest angular frequency \[rad/s\]: far below any crossover of the loop, where
/// the integrators make the loop gain large and the sensitivity small.
pub const LOWEST_RAD_S: f64 = 0.1;

/// Golden-section steps that refine the peak between the grid's neighbours of its largest
/// value.
const REFINE_STEPS: usize = 16;

/// The states' scales (V, V/s, m, m/s, Pa, Pa, m): the linearisation is done in states divided
/// by these, so that the matrix exponential and the complex solves work on numbers of similar
/// size.
const SCALE: [f64; 7] = [1.0, 100.0, 1e-3, 1e-3, 1e5, 1e5, 1e-3];

/// How far past 1 the closed loop's spectral radius may lie and the loop still count as
/// stable. The model's bristle deflection and position both integrate the velocity when the
/// piston sticks, so their difference is a mode at exactly 1 that no input excites; rounding
/// puts it a few 1e-16 either side. A mode growing at 1e-4/s or less is not an instability
/// a window could show.
pub const RADIUS_TOLERANCE: f64 = 1e-7;

/// Central-difference step, as a fraction of each state's scale.
const STEP_FRAC: f64 = 1e-5;

/// The plant linearised at one operating point and sampled at the control period.
#[derive(Debug, Clone)]
pub struct LinearPlant {
    /// Sampled state matrix (scaled states).
    ad: SMatrix<f64, 7, 7>,
    /// Sampled input vector (scaled states per volt).
    bd: SVector<f64, 7>,
    /// Control periods between the samples a command is computed from and the valve.
    delay_ticks: usize,
    /// Control period \[s\].
    dt_s: f64,
    /// The grid's angular frequencies \[rad/s\].
    omega_rad_s: Vec<f64>,
    /// The plant's response from command to position on the grid, the delay included [m/V].
    response_m_per_v: Vec<Complex<f64>>,
}

/// A candidate's robustness on one [`LinearPlant`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margins {
    /// Every eigenvalue of the sampled closed loop lies inside the unit circle.
    pub stable: bool,
    /// The spectral radius of the sampled closed loop [-] (below 1: stable).
    pub spectral_radius: f64,
    /// The sensitivity's peak Ms [-] (meaningful when `stable`).
    pub peak_sensitivity: f64,
    /// Where the peak lies \[rad/s\].
    pub peak_rad_s: f64,
}

impl LinearPlant {
    /// The plant of `model` linearised at `state` with the valve input `u_v`, supply pressure
    /// `ps_pa` and contact force `fext_n` held, sampled at `dt_s` with a command path of
    /// `delay_ticks`. `None` when the state or the linearisation is not finite.
    pub fn at(
        model: &HydraulicModel,
        state: &HydraulicState,
        u_v: f64,
        ps_pa: f64,
        fext_n: f64,
        delay_ticks: u32,
        dt_s: f64,
    ) -> Option<Self> {
        if !state.is_finite() || !u_v.is_finite() || !ps_pa.is_finite() || !fext_n.is_finite() {
            return None;
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return None;
        }
        let env = ConstantForce(fext_n);
        let inputs = |u: f64| Inputs {
            u_v: u,
            ps_pa,
            load_mass_kg: 0.0,
        };
        let s0 = state.0;
        let mut a = SMatrix::<f64, 7, 7>::zeros();
        for j in 0..7 {
            let h = STEP_FRAC * SCALE[j];
            let mut sp = s0;
            let mut sm = s0;
            sp[j] += h;
            sm[j] -= h;
            let d = (model.derivative(&sp, &inputs(u_v), &env)
                - model.derivative(&sm, &inputs(u_v), &env))
                / (2.0 * h);
            for i in 0..7 {
                // Scaled: a_ij · scale_j / scale_i.
                a[(i, j)] = d[i] * SCALE[j] / SCALE[i];
            }
        }
        let hu = STEP_FRAC;
        let du = (model.derivative(&s0, &inputs(u_v + hu), &env)
            - model.derivative(&s0, &inputs(u_v - hu), &env))
            / (2.0 * hu);
        let mut b = SVector::<f64, 7>::zeros();
        for i in 0..7 {
            b[i] = du[i] / SCALE[i];
        }
        if !(a.iter().all(|v| v.is_finite()) && b.iter().all(|v| v.is_finite())) {
            return None;
        }
        // Zero-order hold: exp([[A, B], [0, 0]]·T) = [[Ad, Bd], [0, 1]].
        let mut aug = SMatrix::<f64, 8, 8>::zeros();
        aug.fixed_view_mut::<7, 7>(0, 0).copy_from(&(a * dt_s));
        aug.fixed_view_mut::<7, 1>(0, 7).copy_from(&(b * dt_s));
        let e = aug.exp();
        let ad: SMatrix<f64, 7, 7> = e.fixed_view::<7, 7>(0, 0).into_owned();
        let bd: SVector<f64, 7> = e.fixed_view::<7, 1>(0, 7).into_owned();
        if !(ad.iter().all(|v| v.is_finite()) && bd.iter().all(|v| v.is_finite())) {
            return None;
        }
        let nyquist = std::f64::consts::PI / dt_s;
        let ratio = (nyquist / LOWEST_RAD_S).ln() / (GRID_POINTS - 1) as f64;
        let omega_rad_s: Vec<f64> = (0..GRID_POINTS)
            .map(|i| LOWEST_RAD_S * (ratio * i as f64).exp())
            .collect();
        let mut plant = Self {
            ad,
            bd,
            delay_ticks: delay_ticks as usize,
            dt_s,
            omega_rad_s: Vec::new(),
            response_m_per_v: Vec::new(),
        };
        let response = omega_rad_s.iter().map(|&w| plant.response(w)).collect();
        plant.omega_rad_s = omega_rad_s;
        plant.response_m_per_v = response;
        if plant
            .response_m_per_v
            .iter()
            .all(|g| g.re.is_finite() && g.im.is_finite())
        {
            Some(plant)
        } else {
            None
        }
    }

    /// The sampled plant's response from command to position at `omega_rad_s`, the delay
    /// included: `C·(zI − Ad)⁻¹·Bd·z^(−delay)`, `z = e^(jωT)` [m/V].
    fn response(&self, omega_rad_s: f64) -> Complex<f64> {
        let z = Complex::from_polar(1.0, omega_rad_s * self.dt_s);
        let mut m = SMatrix::<Complex<f64>, 7, 7>::zeros();
        for i in 0..7 {
            for j in 0..7 {
                m[(i, j)] = Complex::new(-self.ad[(i, j)], 0.0);
            }
            m[(i, i)] += z;
        }
        let rhs = self.bd.map(|v| Complex::new(v, 0.0));
        let Some(x) = m.lu().solve(&rhs) else {
            // z is an eigenvalue of Ad: a pole on the unit circle, an infinite response.
            return Complex::new(f64::INFINITY, 0.0);
        };
        // Position is state 2, scaled by SCALE[2].
        x[2] * SCALE[2] * z.powi(-(self.delay_ticks as i32))
    }

    /// The grid's angular frequencies \[rad/s\].
    pub fn omega_rad_s(&self) -> &[f64] {
        &self.omega_rad_s
    }

    /// The plant's response on the grid [m/V].
    pub fn response_m_per_v(&self) -> &[Complex<f64>] {
        &self.response_m_per_v
    }

    /// The discrete controller's response at `z` [V/m] (see [`crate::control::Pid::update`]):
    /// `K1 + K2·T·z⁻¹/(1 − z⁻¹) + K3·α/T·(1 − z⁻¹)/(1 − (1 − α)·z⁻¹)`, `α = T/(τ + T)`.
    fn controller(&self, gains: &Gains, pid: &PidConfig, z: Complex<f64>) -> Complex<f64> {
        let t = self.dt_s;
        let alpha = t / (pid.derivative_tau_s + t);
        let zi = z.inv();
        let one = Complex::new(1.0, 0.0);
        let integral = zi * (gains.k2 * t) / (one - zi);
        let derivative = (one - zi) * (gains.k3 * alpha / t) / (one - zi * (1.0 - alpha));
        Complex::new(gains.k1, 0.0) + integral + derivative
    }

    /// |S| at `omega_rad_s` for `gains`.
    fn sensitivity_at(&self, gains: &Gains, pid: &PidConfig, omega_rad_s: f64) -> f64 {
        let z = Complex::from_polar(1.0, omega_rad_s * self.dt_s);
        let l = self.controller(gains, pid, z) * self.response(omega_rad_s);
        1.0 / (Complex::new(1.0, 0.0) + l).norm()
    }

    /// The spectral radius of the sampled closed loop with `gains`: the plant, the command
    /// path's delay line, the integral, the derivative filter and the last error.
    pub fn spectral_radius(&self, gains: &Gains, pid: &PidConfig) -> f64 {
        let nd = self.delay_ticks;
        let n = 7 + nd + 3;
        let (ii, id, ie) = (7 + nd, 8 + nd, 9 + nd);
        let t = self.dt_s;
        let alpha = t / (pid.derivative_tau_s + t);
        // e_k = −x_k as a row over the closed loop's state (position is state 2, scaled).
        let mut e_row = vec![0.0; n];
        e_row[2] = -SCALE[2];
        // d_k = (1 − α)·d_{k−1} + α/T·(e_k − e_{k−1}).
        let mut d_row: Vec<f64> = e_row.iter().map(|v| v * alpha / t).collect();
        d_row[id] += 1.0 - alpha;
        d_row[ie] -= alpha / t;
        // u_k = K1·e_k + I_k + K3·d_k.
        let mut u_row: Vec<f64> = e_row
            .iter()
            .zip(&d_row)
            .map(|(e, d)| gains.k1 * e + gains.k3 * d)
            .collect();
        u_row[ii] += 1.0;
        // The valve's input over this period: the oldest command in the delay line, or u_k.
        let mut v_row = vec![0.0; n];
        if nd == 0 {
            v_row.copy_from_slice(&u_row);
        } else {
            v_row[7] = 1.0;
        }
        let mut m = DMatrix::<f64>::zeros(n, n);
        for i in 0..7 {
            for j in 0..7 {
                m[(i, j)] = self.ad[(i, j)];
            }
            for (j, v) in v_row.iter().enumerate() {
                m[(i, j)] += self.bd[i] * v;
            }
        }
        for k in 0..nd {
            if k + 1 < nd {
                m[(7 + k, 8 + k)] = 1.0;
            } else {
                for (j, v) in u_row.iter().enumerate() {
                    m[(7 + k, j)] = *v;
                }
            }
        }
        for (j, e) in e_row.iter().enumerate() {
            m[(ii, j)] = gains.k2 * t * e;
            m[(ie, j)] = *e;
        }
        m[(ii, ii)] += 1.0;
        for (j, d) in d_row.iter().enumerate() {
            m[(id, j)] = *d;
        }
        m.complex_eigenvalues()
            .iter()
            .map(|l| l.norm())
            .fold(0.0, f64::max)
    }

    /// Stability and the sensitivity peak of the loop closed with `gains`.
    pub fn margins(&self, gains: &Gains, pid: &PidConfig) -> Margins {
        let spectral_radius = self.spectral_radius(gains, pid);
        let (peak_sensitivity, peak_rad_s) = self.peak(gains, pid, f64::INFINITY);
        Margins {
            stable: spectral_radius < 1.0 + RADIUS_TOLERANCE,
            spectral_radius,
            peak_sensitivity,
            peak_rad_s,
        }
    }

    /// Whether the loop closed with `gains` is stable with a sensitivity peak of at most
    /// `max_sensitivity`: [`LinearPlant::margins`] with early exits (an unstable loop is not
    /// swept, and a sweep stops at the first grid point above the bound).
    pub fn holds(&self, gains: &Gains, pid: &PidConfig, max_sensitivity: f64) -> bool {
        self.spectral_radius(gains, pid) < 1.0 + RADIUS_TOLERANCE
            && self.peak(gains, pid, max_sensitivity).0 <= max_sensitivity
    }

    /// The sensitivity's peak and where it lies: the grid's largest value refined by
    /// golden-section steps between its neighbours. Stops at the first grid value above
    /// `stop_above` and returns it.
    fn peak(&self, gains: &Gains, pid: &PidConfig, stop_above: f64) -> (f64, f64) {
        let mut best = (0usize, 0.0f64);
        for (i, (&w, &g)) in self
            .omega_rad_s
            .iter()
            .zip(&self.response_m_per_v)
            .enumerate()
        {
            let z = Complex::from_polar(1.0, w * self.dt_s);
            let l = self.controller(gains, pid, z) * g;
            let s = 1.0 / (Complex::new(1.0, 0.0) + l).norm();
            if s > best.1 || !s.is_finite() {
                best = (i, s);
            }
            if s.is_nan() || s > stop_above {
                return (s, w);
            }
        }
        let last = self.omega_rad_s.len() - 1;
        let mut lo = self.omega_rad_s[best.0.saturating_sub(1)];
        let mut hi = self.omega_rad_s[(best.0 + 1).min(last)];
        let mut peak = (best.1, self.omega_rad_s[best.0]);
        let phi = 0.5 * (5f64.sqrt() - 1.0);
        for _ in 0..REFINE_STEPS {
            let a = hi - phi * (hi - lo);
            let b = lo + phi * (hi - lo);
            let (sa, sb) = (
                self.sensitivity_at(gains, pid, a),
                self.sensitivity_at(gains, pid, b),
            );
            if sa > peak.0 {
                peak = (sa, a);
            }
            if sb > peak.0 {
                peak = (sb, b);
            }
            if sa > sb {
                hi = b;
            } else {
                lo = a;
            }
        }
        peak
    }
}

/// The loops a candidate must hold where a window's operator may stop: the plant linearised
/// at rest (valve centred, the piston still, the chamber pressures holding it) at the two ends
/// and the middle of the window's reference range.
///
/// - At the supply pressure the window ended with (the supply the gains will meet next), every
///   loop must be stable with a sensitivity peak of at most `max_sensitivity`.
/// - At the highest supply the window saw, if higher (a supply that fell may come back), every
///   loop must still be stable.
///
/// At rest the valve's flow does not depend on the chamber pressures (an ideal critically
/// lapped spool at null), so the hydraulic mode has the least damping it ever has: gains the
/// switch puts in while the operator moves stay in the loop when they stop. The contact force
/// is left out (the shadow replays it as measured, not as a stiffness).
#[derive(Debug, Clone)]
pub struct RestLoops {
    /// At the window's last supply: stable within the bound.
    bounded: Vec<LinearPlant>,
    /// At the window's highest supply, when higher: stable.
    stable_only: Vec<LinearPlant>,
    pid: PidConfig,
    max_sensitivity: f64,
}

/// A supply this much above the window's last one (relative) is linearised on its own.
const SUPPLY_REL_TOL: f64 = 0.01;

impl RestLoops {
    /// The loops for window `w` on `model`; `None` when `max_sensitivity` is 0 (the check is
    /// off). Positions where the linearisation is not finite are left out.
    pub fn for_window(
        model: &HydraulicModel,
        w: &super::window::WindowData,
        max_sensitivity: f64,
    ) -> Option<Self> {
        if max_sensitivity <= 0.0 {
            return None;
        }
        let nominal_pa = model.params().supply.ps_pa;
        let finite = || {
            w.ps_pa
                .iter()
                .copied()
                .filter(|p| p.is_finite() && *p > 0.0)
        };
        let last_pa = finite().next_back().unwrap_or(nominal_pa);
        let highest_pa = finite().fold(last_pa, f64::max);
        let at = |ps_pa: f64| -> Vec<LinearPlant> {
            let stroke_m = model.params().cylinder.stroke_m;
            let (lo, hi) = w.reference_range_m();
            let delay = w.drive.params().delay_ticks;
            [lo, 0.5 * (lo + hi), hi]
                .iter()
                .filter(|x| x.is_finite())
                .filter_map(|&x| {
                    let s = model.rest_state_at_supply(x.clamp(0.0, stroke_m), ps_pa);
                    LinearPlant::at(model, &s, 0.0, ps_pa, 0.0, delay, TICK_S)
                })
                .collect()
        };
        let bounded = at(last_pa);
        let stable_only = if highest_pa > last_pa * (1.0 + SUPPLY_REL_TOL) {
            at(highest_pa)
        } else {
            Vec::new()
        };
        Some(Self {
            bounded,
            stable_only,
            pid: *w.pid.config(),
            max_sensitivity,
        })
    }

    /// The worst margins of the loops at the window's last supply for `gains`: an unstable
    /// loop first, else the largest sensitivity peak. `None` when no position could be
    /// linearised.
    pub fn worst(&self, gains: &Gains) -> Option<Margins> {
        self.bounded
            .iter()
            .map(|p| p.margins(gains, &self.pid))
            .max_by(|a, b| {
                (!a.stable, a.peak_sensitivity)
                    .partial_cmp(&(!b.stable, b.peak_sensitivity))
                    .unwrap_or(std::cmp::Ordering::Equal)
            })
    }

    /// How far `gains` are from passing ([`RestLoops::passes`]): 0 exactly when they pass,
    /// above 0 otherwise, the largest of the loops' violations:
    /// - a loop at the last supply that is stable with a sensitivity peak Ms above the bound
    ///   M: `1 − M / Ms`, the shortfall of the Nyquist curve's distance from −1 (`1 / Ms`)
    ///   below `1 / M`, relative to `1 / M`; in (0, 1), rising to 1 as the loop nears the
    ///   stability boundary (Ms → ∞);
    /// - an unstable loop (at either supply): its spectral radius ρ, at least 1, so the
    ///   violation goes on rising continuously through the stability boundary.
    ///
    /// Between infeasible gains, the smaller violation is the nearer to the margin: an
    /// optimiser that ranks by it walks into the region the margin admits. `+∞` when no
    /// position could be linearised (nothing passes).
    pub fn violation(&self, gains: &Gains) -> f64 {
        if self.bounded.is_empty() {
            return f64::INFINITY;
        }
        let bounded = self.bounded.iter().map(|p| {
            let radius = p.spectral_radius(gains, &self.pid);
            if radius >= 1.0 + RADIUS_TOLERANCE {
                return radius;
            }
            let ms = p.peak(gains, &self.pid, f64::INFINITY).0;
            if ms <= self.max_sensitivity {
                0.0
            } else if ms.is_finite() {
                1.0 - self.max_sensitivity / ms
            } else {
                // An infinite or undefined peak: the loop is on the stability boundary.
                1.0
            }
        });
        let stable_only = self.stable_only.iter().map(|p| {
            let radius = p.spectral_radius(gains, &self.pid);
            if radius >= 1.0 + RADIUS_TOLERANCE {
                radius
            } else {
                0.0
            }
        });
        bounded.chain(stable_only).fold(0.0, f64::max)
    }

    /// Whether `gains` hold every loop at the last supply stable within the sensitivity bound
    /// and every loop at a higher supply stable. A window where no position could be
    /// linearised passes nothing.
    pub fn passes(&self, gains: &Gains) -> bool {
        !self.bounded.is_empty()
            && self
                .bounded
                .iter()
                .all(|p| p.holds(gains, &self.pid, self.max_sensitivity))
            && self
                .stable_only
                .iter()
                .all(|p| p.spectral_radius(gains, &self.pid) < 1.0 + RADIUS_TOLERANCE)
    }
}

#[cfg(test)]
/// Test helper: peak-to-peak position [m] over the last 0.2 s of 4 s holding a reference 1 mm from
/// rest at mid-stroke, on the nonlinear model.
pub(crate) fn holding_peak_to_peak_m(m: &HydraulicModel, gains: Gains) -> f64 {
    let ps = m.params().supply.ps_pa;
    let mut s = m.rest_state_at_supply(0.5, ps);
    let mut pid = crate::control::Pid::new(PidConfig::default());
    let mut drive = crate::hydraulics::CommandPath::new(
        crate::hydraulics::DriveParams::default(),
        m.params().valve.u_max_v,
    );
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for k in 0..4000 {
        let out = pid.update(&gains, 0.501 - s.x_m(), TICK_S);
        let inp = Inputs {
            u_v: drive.apply(out.u_v, TICK_S),
            ps_pa: ps,
            load_mass_kg: 0.0,
        };
        m.advance(&mut s, &inp, &ConstantForce(0.0), TICK_S);
        if k >= 3800 {
            lo = lo.min(s.x_m());
            hi = hi.max(s.x_m());
        }
    }
    hi - lo
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hydraulics::HydraulicParams;
    use crate::tuning::window::WindowData;

    fn model() -> HydraulicModel {
        HydraulicModel::new(HydraulicParams::default())
    }

    /// The plant at rest at mid-stroke, with the default command path (one period of delay).
    fn rest_plant(m: &HydraulicModel) -> LinearPlant {
        let ps = m.params().supply.ps_pa;
        let s = m.rest_state_at_supply(0.5, ps);
        LinearPlant::at(m, &s, 0.0, ps, 0.0, 1, TICK_S).expect("a finite linearisation")
    }

    fn g(k1: f64, k2: f64, k3: f64) -> Gains {
        Gains { k1, k2, k3 }
    }

    #[test]
    fn the_linear_verdict_is_what_the_nonlinear_model_does_holding_still() {
        let m = model();
        let lin = rest_plant(&m);
        let pid = PidConfig::default();
        // Stable on the linearisation: the nonlinear model settles.
        for gains in [g(33.0, 0.3, 0.03), g(80.0, 0.3, 0.0)] {
            let margins = lin.margins(&gains, &pid);
            assert!(margins.stable, "{gains:?}: {margins:?}");
            let pp = holding_peak_to_peak_m(&m, gains);
            assert!(pp < 1e-4, "{gains:?} settles: {pp} m peak to peak");
        }
        // Unstable on the linearisation (the paper's row G and the shipped box's optima
        // without the margin): the nonlinear model holds a limit cycle at the hydraulic mode.
        for gains in [
            g(126.4, 0.639, 0.118),
            g(200.0, 0.0, 0.5),
            g(646.0, 50.0, 4.07),
        ] {
            let margins = lin.margins(&gains, &pid);
            assert!(!margins.stable, "{gains:?}: {margins:?}");
            let pp = holding_peak_to_peak_m(&m, gains);
            assert!(pp > 1e-3, "{gains:?} rings: {pp} m peak to peak");
        }
    }

    #[test]
    fn the_sensitivity_peak_grows_without_bound_toward_the_stability_boundary() {
        let m = model();
        let lin = rest_plant(&m);
        let pid = PidConfig::default();
        // The proportional gain at the boundary, by bisection on the spectral radius.
        let (mut lo, mut hi) = (10.0, 300.0);
        assert!(lin.margins(&g(lo, 0.0, 0.0), &pid).stable);
        assert!(!lin.margins(&g(hi, 0.0, 0.0), &pid).stable);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if lin.margins(&g(mid, 0.0, 0.0), &pid).stable {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let mut last = 0.0;
        for frac in [0.2, 0.5, 0.8, 0.95, 0.99] {
            let ms = lin.margins(&g(frac * lo, 0.0, 0.0), &pid).peak_sensitivity;
            assert!(ms > last, "Ms rises with K1: {ms} after {last} at {frac}");
            last = ms;
        }
        assert!(last > 20.0, "1 % inside the boundary Ms is large: {last}");
        // Near the boundary the peak sits at the hydraulic mode (about 94 rad/s here).
        let peak = lin.margins(&g(0.99 * lo, 0.0, 0.0), &pid).peak_rad_s;
        assert!((70.0..130.0).contains(&peak), "peak at {peak} rad/s");
    }

    /// The highest proportional gain the loop at rest holds stable, by bisection.
    fn boundary_k1(lin: &LinearPlant) -> f64 {
        let pid = PidConfig::default();
        let (mut lo, mut hi) = (1.0, 1000.0);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if lin.margins(&g(mid, 0.0, 0.0), &pid).stable {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// Merritt's bound for a position loop on a valve-controlled cylinder, proportional gain
    /// and no delay: the loop's velocity gain Kv stays below 2·ζh·ωh (Merritt, *Hydraulic
    /// Control Systems*, 1967, §8.2).
    #[test]
    fn the_stable_gain_is_merritts_bound() {
        let m = model();
        let ps = m.params().supply.ps_pa;
        let s = m.rest_state_at_supply(0.5, ps);
        let lin = LinearPlant::at(&m, &s, 0.0, ps, 0.0, 0, TICK_S).expect("finite");
        // The hydraulic mode: the sampled plant's complex pair below the valve's.
        let (r, theta) = lin
            .ad
            .complex_eigenvalues()
            .iter()
            .filter(|l| l.im > 0.0)
            .map(|l| (l.norm(), l.arg()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("a complex pair");
        let (sigma, wd) = (-r.ln() / TICK_S, theta / TICK_S);
        let wh = (sigma * sigma + wd * wd).sqrt();
        let zeta = sigma / wh;
        // The velocity gain per volt a decade below the mode: |G(jω)|·ω.
        let kv_per_v = lin.response(wh / 10.0).norm() * wh / 10.0;
        let merritt_k1 = 2.0 * zeta * wh / kv_per_v;
        let k1 = boundary_k1(&lin);
        assert!(
            (0.8..1.25).contains(&(k1 / merritt_k1)),
            "stable up to K1 {k1}, Merritt {merritt_k1} (zeta {zeta}, wh {wh} rad/s, Kv {kv_per_v} m/s/V)"
        );
    }

    fn window_at_rest(m: &HydraulicModel, x_m: f64, n: usize) -> WindowData {
        let reference_m = (0..n).map(|k| x_m + 0.05 * (k as f64 / n as f64)).collect();
        WindowData::from_rest(m, x_m, reference_m)
    }

    #[test]
    fn the_paper_row_a_holds_still_and_the_old_corner_does_not() {
        let m = model();
        let w = window_at_rest(&m, 0.3, 2000);
        let loops = RestLoops::for_window(&m, &w, 2.0).expect("on");
        assert_eq!(loops.bounded.len(), 3, "the range's ends and middle");
        assert!(loops.stable_only.is_empty(), "one supply");
        assert!(loops.passes(&Gains::PAPER_A));
        let a = loops.worst(&Gains::PAPER_A).expect("linearised");
        assert!(a.stable && a.peak_sensitivity < 2.0, "{a:?}");
        assert!(!loops.passes(&g(200.0, 0.0, 0.5)));
        // A tighter bound rejects row A too; 0 turns the check off.
        let tight = RestLoops::for_window(&m, &w, 1.2).expect("on");
        assert!(!tight.passes(&Gains::PAPER_A));
        assert!(RestLoops::for_window(&m, &w, 0.0).is_none());
    }

    #[test]
    fn the_bound_applies_at_the_last_supply_and_stability_at_the_highest() {
        let m = model();
        let full = m.params().supply.ps_pa;
        let n = 2000;
        let mut falling = window_at_rest(&m, 0.5, n);
        falling.ps_pa = (0..n)
            .map(|k| if k < n / 2 { full } else { 0.5 * full })
            .collect();
        let mut low = window_at_rest(&m, 0.5, n);
        low.ps_pa = vec![0.5 * full; n];
        let full_w = window_at_rest(&m, 0.5, n);
        let first_failing = |w: &WindowData, bound: f64| {
            let loops = RestLoops::for_window(&m, w, bound).expect("on");
            (10..400)
                .map(|k| k as f64)
                .find(|&k1| !loops.passes(&g(k1, 0.0, 0.0)))
                .expect("a gain that fails")
        };
        // Ms <= 2: the falling window admits what the low supply admits, more than full supply.
        let (k_full, k_low, k_falling) = (
            first_failing(&full_w, 2.0),
            first_failing(&low, 2.0),
            first_failing(&falling, 2.0),
        );
        assert_eq!(k_falling, k_low);
        assert!(k_low > k_full + 5.0, "{k_low} vs {k_full}");
        // Ms <= 20: the low supply admits gains that are unstable at full supply; the falling
        // window, which saw full supply, does not.
        let (k_full, k_low, k_falling) = (
            first_failing(&full_w, 20.0),
            first_failing(&low, 20.0),
            first_failing(&falling, 20.0),
        );
        let unstable_full = RestLoops::for_window(&m, &full_w, 100.0)
            .expect("on")
            .worst(&g(k_low - 1.0, 0.0, 0.0))
            .expect("linearised");
        assert!(
            !unstable_full.stable,
            "K1 {} at full supply: {unstable_full:?}",
            k_low - 1.0
        );
        assert!(
            k_falling < k_low && k_falling > k_full,
            "{k_full} < {k_falling} < {k_low}"
        );
    }

    #[test]
    fn the_violation_is_zero_exactly_when_the_gains_pass() {
        let m = model();
        let full = m.params().supply.ps_pa;
        let n = 2000;
        // One supply, and a supply that fell (its higher supply judged for stability alone).
        let steady = window_at_rest(&m, 0.3, n);
        let mut falling = window_at_rest(&m, 0.5, n);
        falling.ps_pa = (0..n)
            .map(|k| if k < n / 2 { full } else { 0.5 * full })
            .collect();
        let mut both = [0usize; 2];
        for w in [&steady, &falling] {
            let loops = RestLoops::for_window(&m, w, 2.0).expect("on");
            for k1 in [0.0, 10.0, 30.0, 45.0, 50.0, 70.0, 99.0, 150.0, 300.0] {
                for k2 in [0.0, 2.0, 50.0] {
                    for k3 in [0.0, 0.1, 1.0, 5.0] {
                        let gains = g(k1, k2, k3);
                        let v = loops.violation(&gains);
                        assert!(v >= 0.0, "{gains:?}: {v}");
                        assert_eq!(v == 0.0, loops.passes(&gains), "{gains:?}: {v}");
                        both[usize::from(v == 0.0)] += 1;
                    }
                }
            }
        }
        assert!(both[0] > 0 && both[1] > 0, "both verdicts met: {both:?}");
        // A window where nothing could be linearised passes nothing, by the largest violation.
        let mut empty = RestLoops::for_window(&m, &steady, 2.0).expect("on");
        empty.bounded.clear();
        assert_eq!(empty.violation(&Gains::PAPER_A), f64::INFINITY);
    }

    #[test]
    fn the_violation_rises_continuously_through_the_stability_boundary() {
        let m = model();
        let w = window_at_rest(&m, 0.3, 2000);
        let loops = RestLoops::for_window(&m, &w, 2.0).expect("on");
        let p = |k1: f64| g(k1, 0.0, 0.0);
        // The proportional gains at the bound and at the stability boundary, by bisection.
        let boundary = |pass: &dyn Fn(f64) -> bool| {
            let (mut lo, mut hi) = (1.0, 1000.0);
            for _ in 0..50 {
                let mid = 0.5 * (lo + hi);
                if pass(mid) { lo = mid } else { hi = mid }
            }
            lo
        };
        let k_bound = boundary(&|k1| loops.passes(&p(k1)));
        let k_stable = boundary(&|k1| loops.violation(&p(k1)) < 1.0);
        assert!(k_stable > k_bound + 10.0, "{k_bound} < {k_stable}");
        // Below the bound nothing; between, in (0, 1), rising; past the boundary, the spectral
        // radius, still rising; close to 1 on both sides of the boundary.
        let mut last = 0.0;
        for frac in [0.5, 0.99] {
            assert_eq!(loops.violation(&p(frac * k_bound)), 0.0);
        }
        for k1 in [1.01 * k_bound, 0.5 * (k_bound + k_stable), 0.999 * k_stable] {
            let v = loops.violation(&p(k1));
            assert!(v > last && v < 1.0, "K1 {k1}: {v} after {last}");
            last = v;
        }
        assert!(last > 0.9, "just inside the boundary: {last}");
        let just_past = loops.violation(&p(1.001 * k_stable));
        assert!(
            (1.0..1.01).contains(&just_past),
            "just past the boundary: {just_past}"
        );
        last = just_past;
        for k1 in [1.5 * k_stable, 3.0 * k_stable] {
            let v = loops.violation(&p(k1));
            assert!(v > last, "K1 {k1}: {v} after {last}");
            last = v;
        }
    }

    #[test]
    fn the_early_exits_give_the_full_verdict() {
        let m = model();
        let lin = rest_plant(&m);
        let pid = PidConfig::default();
        let mut both = [0usize; 2];
        for k1 in [10.0, 30.0, 45.0, 50.0, 70.0, 99.0, 150.0] {
            for k2 in [0.0, 2.0, 50.0] {
                for k3 in [0.0, 0.1, 1.0] {
                    let gains = g(k1, k2, k3);
                    let full = lin.margins(&gains, &pid);
                    let want = full.stable && full.peak_sensitivity <= 2.0;
                    assert_eq!(lin.holds(&gains, &pid, 2.0), want, "{gains:?}: {full:?}");
                    both[usize::from(want)] += 1;
                }
            }
        }
        assert!(both[0] > 0 && both[1] > 0, "both verdicts met: {both:?}");
    }

    #[test]
    fn a_state_that_is_not_finite_is_not_linearised() {
        let m = model();
        let ps = m.params().supply.ps_pa;
        let mut s = m.rest_state_at_supply(0.5, ps);
        s.0[2] = f64::NAN;
        assert!(LinearPlant::at(&m, &s, 0.0, ps, 0.0, 1, TICK_S).is_none());
        let s = m.rest_state_at_supply(0.5, ps);
        assert!(LinearPlant::at(&m, &s, 0.0, ps, 0.0, 1, 0.0).is_none());
        assert!(LinearPlant::at(&m, &s, f64::INFINITY, ps, 0.0, 1, TICK_S).is_none());
    }
}
