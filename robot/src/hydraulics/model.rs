//! The electro-hydraulic servo's equations (MODEL.md §1) and their fixed-step RK4 integration.

use nalgebra::SVector;

use super::fastmath::LnTable;
use super::lugre::LuGre;
use super::orifice::Orifice;
use super::params::HydraulicParams;

/// The 7 states: spool signal and rate, piston position and velocity, chamber pressures,
/// LuGre bristle deflection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HydraulicState(pub SVector<f64, 7>);

/// Index of each state in [`HydraulicState`].
pub mod ix {
    /// Spool signal `us` [V].
    pub const US: usize = 0;
    /// Spool rate `us'` [V/s].
    pub const US_DOT: usize = 1;
    /// Piston position `x` \[m\], 0 (retracted) .. L (extended).
    pub const X: usize = 2;
    /// Piston velocity `v` [m/s].
    pub const V: usize = 3;
    /// Chamber 1 (cap) pressure \[Pa\].
    pub const P1: usize = 4;
    /// Chamber 2 (rod) pressure \[Pa\].
    pub const P2: usize = 5;
    /// LuGre bristle deflection `z` \[m\].
    pub const Z: usize = 6;
}

impl HydraulicState {
    /// Spool signal \[V\].
    pub fn us_v(&self) -> f64 {
        self.0[ix::US]
    }
    /// Spool rate [V/s].
    pub fn us_rate_v_s(&self) -> f64 {
        self.0[ix::US_DOT]
    }
    /// Piston position \[m\].
    pub fn x_m(&self) -> f64 {
        self.0[ix::X]
    }
    /// Piston velocity [m/s].
    pub fn v_mps(&self) -> f64 {
        self.0[ix::V]
    }
    /// Chamber 1 pressure \[Pa\].
    pub fn p1_pa(&self) -> f64 {
        self.0[ix::P1]
    }
    /// Chamber 2 pressure \[Pa\].
    pub fn p2_pa(&self) -> f64 {
        self.0[ix::P2]
    }
    /// Bristle deflection \[m\].
    pub fn z_m(&self) -> f64 {
        self.0[ix::Z]
    }
    /// Whether every state is a finite number.
    pub fn is_finite(&self) -> bool {
        self.0.iter().all(|v| v.is_finite())
    }

    /// A state from its components.
    pub fn new(
        us_v: f64,
        us_rate_v_s: f64,
        x_m: f64,
        v_mps: f64,
        p1_pa: f64,
        p2_pa: f64,
        z_m: f64,
    ) -> Self {
        Self(SVector::<f64, 7>::from([
            us_v,
            us_rate_v_s,
            x_m,
            v_mps,
            p1_pa,
            p2_pa,
            z_m,
        ]))
    }
}

/// Inputs held constant over one integration interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inputs {
    /// Valve command \[V\]; clamped to ±u_max by the model.
    pub u_v: f64,
    /// Supply pressure now \[Pa\] (the parameter file's `ps_pa` unless a disturbance lowers it).
    pub ps_pa: f64,
    /// Mass carried on top of the moving mass (a person on the slider) \[kg\].
    pub load_mass_kg: f64,
}

/// The environment touching the piston: a force depending on position and velocity,
/// positive against extension (e.g. a contact). Evaluated at every RK4 stage.
pub trait Environment {
    /// External force on the piston \[N\], positive against extension.
    fn force_n(&self, x_m: f64, v_mps: f64) -> f64;
}

/// No contact: free motion.
#[derive(Debug, Clone, Copy, Default)]
pub struct FreeSpace;

impl Environment for FreeSpace {
    #[inline(always)]
    fn force_n(&self, _x_m: f64, _v_mps: f64) -> f64 {
        0.0
    }
}

/// A constant external force (e.g. a measured contact force held over a tick).
#[derive(Debug, Clone, Copy, Default)]
pub struct ConstantForce(pub f64);

impl Environment for ConstantForce {
    #[inline(always)]
    fn force_n(&self, _x_m: f64, _v_mps: f64) -> f64 {
        self.0
    }
}

/// Intermediate quantities at one state, for logging and validation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outputs {
    /// Flow into chamber 1 through the valve [m³/s].
    pub q1_m3_s: f64,
    /// Flow out of chamber 2 through the valve [m³/s].
    pub q2_m3_s: f64,
    /// LuGre friction force \[N\].
    pub friction_n: f64,
    /// External (environment) force \[N\], positive against extension.
    pub fext_n: f64,
    /// End-stop force \[N\], positive against extension.
    pub stop_n: f64,
}

/// Which parts of the model act (validation runs turn friction or leakage off).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelOptions {
    /// LuGre friction on.
    pub friction: bool,
    /// Leakage on.
    pub leakage: bool,
}

impl Default for ModelOptions {
    fn default() -> Self {
        Self {
            friction: true,
            leakage: true,
        }
    }
}

/// The hydraulic model: parameters with their derived constants precomputed.
#[derive(Debug, Clone)]
pub struct HydraulicModel {
    pub(super) params: HydraulicParams,
    pub(super) opts: ModelOptions,
    pub(super) orifice: Orifice,
    pub(super) friction: LuGre,
    // Derived constants.
    pub(super) k_wn2: f64,
    pub(super) two_zeta_wn: f64,
    pub(super) wn2: f64,
    pub(super) cs: f64,
    pub(super) u_max_v: f64,
    pub(super) a1: f64,
    pub(super) a2: f64,
    pub(super) stroke_m: f64,
    pub(super) v01: f64,
    pub(super) v02: f64,
    pub(super) pt: f64,
    pub(super) p_relief: f64,
    pub(super) li: f64,
    pub(super) l1: f64,
    pub(super) l2: f64,
    pub(super) beta_scale: f64,
    pub(super) beta_a2_over_pmax: f64,
    pub(super) beta_a3: f64,
    pub(super) ln: LnTable,
    pub(super) k_stop: f64,
    pub(super) c_stop: f64,
    pub(super) substeps: u32,
}

impl HydraulicModel {
    /// A model with every part active.
    pub fn new(params: HydraulicParams) -> Self {
        Self::with_options(params, ModelOptions::default())
    }

    /// A model with friction and/or leakage switched off.
    pub fn with_options(params: HydraulicParams, opts: ModelOptions) -> Self {
        let mut m = Self {
            orifice: Orifice::new(params.valve.dp_tr_pa),
            friction: LuGre::new(&params.friction, opts.friction),
            opts,
            k_wn2: 0.0,
            two_zeta_wn: 0.0,
            wn2: 0.0,
            cs: 0.0,
            u_max_v: 0.0,
            a1: 0.0,
            a2: 0.0,
            stroke_m: 0.0,
            v01: 0.0,
            v02: 0.0,
            pt: 0.0,
            p_relief: 0.0,
            li: 0.0,
            l1: 0.0,
            l2: 0.0,
            beta_scale: 0.0,
            beta_a2_over_pmax: 0.0,
            beta_a3: 0.0,
            ln: LnTable::new(),
            k_stop: 0.0,
            c_stop: 0.0,
            substeps: 1,
            params,
        };
        m.derive();
        m
    }

    /// Changes parameters in place (`f` edits them) and recomputes what derives from them,
    /// without allocating: the emulated rig's drifting parameters go through here each tick.
    /// The caller keeps the parameters physical (a drift between validated end points).
    pub fn update_params(&mut self, f: impl FnOnce(&mut HydraulicParams)) {
        f(&mut self.params);
        self.derive();
    }

    /// The derived constants from `self.params` and `self.opts`.
    fn derive(&mut self) {
        let params = &self.params;
        let v = &params.valve;
        let c = &params.cylinder;
        let l = &params.leakage;
        let f = &params.fluid;
        let (li, l1, l2) = if self.opts.leakage {
            (l.li_m3_per_s_pa, l.l1_m3_per_s_pa, l.l2_m3_per_s_pa)
        } else {
            (0.0, 0.0, 0.0)
        };
        self.orifice = Orifice::new(v.dp_tr_pa);
        self.friction = LuGre::new(&params.friction, self.opts.friction);
        self.k_wn2 = v.gain * v.wn_rad_s * v.wn_rad_s;
        self.two_zeta_wn = 2.0 * v.zeta * v.wn_rad_s;
        self.wn2 = v.wn_rad_s * v.wn_rad_s;
        self.cs = v.cs_m3_per_s_v_sqrt_pa;
        self.u_max_v = v.u_max_v;
        self.a1 = c.a1_m2;
        self.a2 = c.a2_m2;
        self.stroke_m = c.stroke_m;
        self.v01 = c.v01_m3;
        self.v02 = c.v02_m3;
        self.pt = params.supply.pt_pa;
        self.p_relief = params.supply.p_relief_pa;
        self.li = li;
        self.l1 = l1;
        self.l2 = l2;
        self.beta_scale = f.a1 * f.emax_pa;
        self.beta_a2_over_pmax = f.a2 / f.pmax_pa;
        self.beta_a3 = f.a3;
        self.k_stop = params.end_stop.stiffness_n_per_m;
        self.c_stop = params.end_stop.damping_n_s_per_m;
        self.substeps = params.integrator.substeps;
    }

    /// Which parts of the model act.
    pub fn options(&self) -> ModelOptions {
        self.opts
    }

    /// The parameters this model was built from.
    pub fn params(&self) -> &HydraulicParams {
        &self.params
    }

    /// The friction model.
    pub fn friction(&self) -> &LuGre {
        &self.friction
    }

    /// RK4 substeps per control tick.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// Inputs for command `u_v` at the nominal supply pressure and no extra load.
    pub fn nominal_inputs(&self, u_v: f64) -> Inputs {
        Inputs {
            u_v,
            ps_pa: self.params.supply.ps_pa,
            load_mass_kg: 0.0,
        }
    }

    /// Bulk modulus β(p) \[Pa\], evaluated at max(p, 0) (eq. 15).
    #[inline(always)]
    pub fn bulk_modulus_pa(&self, p_pa: f64) -> f64 {
        self.beta_scale * self.bulk_log(p_pa)
    }

    /// `ln(a2·max(p, 0)/pmax + a3)`, the bulk modulus over a1·Emax.
    #[inline(always)]
    fn bulk_log(&self, p_pa: f64) -> f64 {
        self.ln
            .ln(self.beta_a2_over_pmax * p_pa.max(0.0) + self.beta_a3)
    }

    /// Chamber volumes (V1, V2) at position `x_m` \[m³\] (eq. 16).
    #[inline(always)]
    pub fn volumes_m3(&self, x_m: f64) -> (f64, f64) {
        (
            self.a1 * x_m + self.v01,
            self.a2 * (self.stroke_m - x_m) + self.v02,
        )
    }

    /// Valve flows (Q1 into chamber 1, Q2 out of chamber 2) [m³/s] (eq. 11).
    #[inline(always)]
    pub fn valve_flows_m3_s(&self, us_v: f64, p1: f64, p2: f64, ps: f64) -> (f64, f64) {
        let k = self.cs * us_v;
        if us_v >= 0.0 {
            (
                k * self.orifice.q(ps - p1),
                k * self.orifice.q(p2 - self.pt),
            )
        } else {
            (
                k * self.orifice.q(p1 - self.pt),
                k * self.orifice.q(ps - p2),
            )
        }
    }

    /// End-stop force at (x, v) \[N\], positive against extension; one-sided (never pulls).
    #[inline(always)]
    pub fn end_stop_n(&self, x_m: f64, v_mps: f64) -> f64 {
        if x_m < 0.0 {
            (self.k_stop * x_m + self.c_stop * v_mps).min(0.0)
        } else if x_m > self.stroke_m {
            (self.k_stop * (x_m - self.stroke_m) + self.c_stop * v_mps).max(0.0)
        } else {
            0.0
        }
    }

    /// The right-hand side `ds/dt` at state `s` under inputs `inp` and environment `env`.
    ///
    /// Written for a short dependency chain from the state to its rates (each RK4 stage waits
    /// on the previous one): what depends on position only (the volumes' reciprocals) or on
    /// the inputs only (1/m) is computed beside the logarithms, the exponential and the
    /// division, and the terms waiting on them are gathered so that each is followed by as
    /// few operations as possible. The same equations as MODEL.md §1, up to rounding.
    #[inline(always)]
    pub fn derivative<E: Environment + ?Sized>(
        &self,
        s: &SVector<f64, 7>,
        inp: &Inputs,
        env: &E,
    ) -> SVector<f64, 7> {
        let u = inp.u_v.clamp(-self.u_max_v, self.u_max_v);
        let us = s[ix::US];
        let us_dot = s[ix::US_DOT];
        let x = s[ix::X];
        let v = s[ix::V];
        let p1 = s[ix::P1];
        let p2 = s[ix::P2];
        let z = s[ix::Z];

        // Valve spool (eq. 6).
        let us_ddot = self.k_wn2 * u - self.two_zeta_wn * us_dot - self.wn2 * us;

        // Flows (eqs. 11–13); the leakage and piston terms are summed before the valve flow,
        // which waits on a square root.
        let (q1, q2) = self.valve_flows_m3_s(us, p1, p2, inp.ps_pa);
        let q_li = self.li * (p2 - p1);
        let q_l1 = self.l1 * (p1 - self.pt);
        let q_l2 = self.l2 * (p2 - self.pt);
        let net1_m3_s = q1 + (q_li - q_l1 - self.a1 * v);
        let net2_m3_s = (self.a2 * v - q_li - q_l2) - q2;

        // Pressures (eq. 14, corrected: +A2·v in chamber 2): p' = β(p)/V·Q_net, computed as
        // ln(a2·p/pmax + a3) · (a1·Emax/V · Q_net) so that the division by the volume and the
        // flows do not wait for the logarithm.
        let (v1, v2) = self.volumes_m3(x);
        let rate1 = self.beta_scale / v1 * net1_m3_s;
        let rate2 = self.beta_scale / v2 * net2_m3_s;
        // Cavitation below 0, relief above p_relief: the pressure stays in [0, p_relief].
        // The logarithm is positive (a3 > 1, validated), so p' has the sign of `rate`.
        let rate1 = if (p1 <= 0.0 && rate1 < 0.0) || (p1 >= self.p_relief && rate1 > 0.0) {
            0.0
        } else {
            rate1
        };
        let rate2 = if (p2 <= 0.0 && rate2 < 0.0) || (p2 >= self.p_relief && rate2 > 0.0) {
            0.0
        } else {
            rate2
        };
        let p1_dot = self.bulk_log(p1) * rate1;
        let p2_dot = self.bulk_log(p2) * rate2;

        // Motion (eq. 7) with friction (eqs. 8–10), environment and end stops:
        // m·v' = p1·A1 − p2·A2 − Ff − f_ext − f_stop. With q = |v|·z·σ0/(σ0·g(v)), LuGre gives
        // z' = v − q and Ff = σ0·z + (σ1 + kv)·v − σ1·q, so v' = a + σ1/m · |v|·z·σ0/(σ0·g(v))
        // where `a` does not wait on the Stribeck curve.
        let f_ext = env.force_n(x, v);
        let f_stop = self.end_stop_n(x, v);
        // 1/m depends on the inputs only: off the state's dependency chain.
        let inv_mass = 1.0 / (self.params.cylinder.mass_kg + inp.load_mass_kg);
        let (v_dot, z_rate) = match self.friction.split(v, z) {
            Some(fr) => {
                let a = (p1 * self.a1 - p2 * self.a2 - fr.linear_n - f_ext - f_stop) * inv_mass;
                // One division for both: q = |v|·z·σ0/g(v).
                let q = fr.bristle_n_mps / fr.stribeck_n;
                let v_dot = a + fr.sigma1_n_s_per_m * inv_mass * q;
                let z_rate = v - q;
                (v_dot, z_rate)
            }
            None => (
                (p1 * self.a1 - p2 * self.a2 - f_ext - f_stop) * inv_mass,
                0.0,
            ),
        };

        SVector::<f64, 7>::from([us_dot, us_ddot, v, v_dot, p1_dot, p2_dot, z_rate])
    }

    /// Logged quantities at state `s`.
    pub fn outputs<E: Environment + ?Sized>(
        &self,
        s: &HydraulicState,
        inp: &Inputs,
        env: &E,
    ) -> Outputs {
        let (q1, q2) = self.valve_flows_m3_s(s.us_v(), s.p1_pa(), s.p2_pa(), inp.ps_pa);
        Outputs {
            q1_m3_s: q1,
            q2_m3_s: q2,
            friction_n: self.friction.eval(s.v_mps(), s.z_m()).force_n,
            fext_n: env.force_n(s.x_m(), s.v_mps()),
            stop_n: self.end_stop_n(s.x_m(), s.v_mps()),
        }
    }

    /// One classical RK4 step of length `h_s`, then the pressures are kept in [0, p_relief].
    #[inline(always)]
    pub fn rk4_step<E: Environment + ?Sized>(
        &self,
        s: &mut HydraulicState,
        inp: &Inputs,
        env: &E,
        h_s: f64,
    ) {
        let y = s.0;
        let half = 0.5 * h_s;
        let k1 = self.derivative(&y, inp, env);
        let mut t = y;
        t.zip_apply(&k1, |a, k| *a += half * k);
        let k2 = self.derivative(&t, inp, env);
        t = y;
        t.zip_apply(&k2, |a, k| *a += half * k);
        let k3 = self.derivative(&t, inp, env);
        t = y;
        t.zip_apply(&k3, |a, k| *a += h_s * k);
        let k4 = self.derivative(&t, inp, env);
        let sixth = h_s / 6.0;
        let mut next = y;
        for i in 0..7 {
            next[i] += sixth * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
        }
        next[ix::P1] = next[ix::P1].clamp(0.0, self.p_relief);
        next[ix::P2] = next[ix::P2].clamp(0.0, self.p_relief);
        s.0 = next;
    }

    /// Advances `s` by `dt_s` with the configured number of RK4 substeps, inputs held.
    pub fn advance<E: Environment + ?Sized>(
        &self,
        s: &mut HydraulicState,
        inp: &Inputs,
        env: &E,
        dt_s: f64,
    ) {
        self.advance_substeps(s, inp, env, dt_s, self.substeps);
    }

    /// Advances `s` by `dt_s` in `substeps` RK4 steps, inputs held.
    pub fn advance_substeps<E: Environment + ?Sized>(
        &self,
        s: &mut HydraulicState,
        inp: &Inputs,
        env: &E,
        dt_s: f64,
        substeps: u32,
    ) {
        let n = substeps.max(1);
        let h = dt_s / f64::from(n);
        for _ in 0..n {
            self.rk4_step(s, inp, env, h);
        }
    }

    /// Piston at rest at `x_m`, spool centred, bristles relaxed, and the chamber pressures in
    /// balance (p1·A1 = p2·A2) at the null point of a critically lapped valve, where the two
    /// metering edges pass flows in the ratio A1 : A2: (ps − p1)/(p2 − pt) = (A1/A2)².
    pub fn rest_state(&self, x_m: f64) -> HydraulicState {
        self.rest_state_at_supply(x_m, self.params.supply.ps_pa)
    }

    /// [`Self::rest_state`] in the balance of supply pressure `ps_pa` instead of the
    /// parameters' own.
    pub fn rest_state_at_supply(&self, x_m: f64, ps_pa: f64) -> HydraulicState {
        let r = self.a2 / self.a1;
        let ps = ps_pa;
        let p2 = (ps + self.pt / (r * r)) / (r + 1.0 / (r * r));
        let p1 = r * p2;
        HydraulicState::new(0.0, 0.0, x_m, 0.0, p1, p2, 0.0)
    }
}
