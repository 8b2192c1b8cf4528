//! Many parameter sets integrated at once: the model of [`super::model`] over `L` lanes,
//! structure of arrays.
//!
//! Each lane is one [`HydraulicModel`] (its own parameters, derived constants copied from
//! it); the state is `[[f64; L]; 7]`, one row per state in [`ix`] order, one column per
//! lane. The equations are those of [`HydraulicModel::derivative`] with the same operations
//! in the same order, the branches turned into selects of values computed on both sides, so
//! that a lane's trajectory is bit-identical to the scalar model's (tested) and the lanes
//! advance together in vector registers: the scalar model's RK4 stage is one long
//! dependency chain, and `L` independent chains side by side fill the pipeline the single
//! one leaves idle.
//!
//! [`run_vectorised`] runs a [`VectorKernel`] compiled for the widest vector unit the CPU has (AVX2
//! on x86-64 when present, detected at run time), so one binary serves every machine.

// Every operation is a loop over the lanes by index, the same shape for each, which the
// vectoriser turns into one instruction per operation.
#![allow(clippy::needless_range_loop)]

use super::fastmath::{Exp2Table, LnTable};
use super::model::{HydraulicModel, ModelOptions, ix};

/// The lane count the identification and the tuner batch by: four `f64`, one AVX2 register.
pub const LANES: usize = 4;

/// Why a set of models cannot share a batch.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BatchError {
    /// No model, or more than the batch's lanes.
    #[error("a batch of {lanes} lanes takes 1 to {lanes} models, not {given}")]
    Count {
        /// The batch's lanes.
        lanes: usize,
        /// Models given.
        given: usize,
    },
    /// The models differ in which parts of the model act, or in RK4 substeps.
    #[error("the models of one batch must share their options and substeps")]
    Mixed,
}

/// The inputs of every lane over one interval (the scalar model's [`super::Inputs`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchInputs<const L: usize> {
    /// Valve command \[V\].
    pub u_v: [f64; L],
    /// Supply pressure \[Pa\].
    pub ps_pa: [f64; L],
    /// Extra load on the slider \[kg\].
    pub load_mass_kg: [f64; L],
    /// External force on the piston, held over the interval \[N\], positive against
    /// extension.
    pub fext_n: [f64; L],
}

impl<const L: usize> BatchInputs<L> {
    /// The same inputs in every lane, no external force.
    pub fn splat(u_v: f64, ps_pa: f64, load_mass_kg: f64) -> Self {
        Self {
            u_v: [u_v; L],
            ps_pa: [ps_pa; L],
            load_mass_kg: [load_mass_kg; L],
            fext_n: [0.0; L],
        }
    }
}

/// The state of every lane: `s[i][lane]` is state `i` ([`ix`]) of that lane.
pub type BatchState<const L: usize> = [[f64; L]; 7];

/// Declares the per-lane constants once: the struct of arrays and its filling from a model.
macro_rules! lane_constants {
    (|$m:ident| $($field:ident = $from:expr;)*) => {
        /// `L` hydraulic models side by side: each derived constant as an array over lanes.
        #[derive(Debug, Clone)]
        pub struct BatchModel<const L: usize> {
            $($field: [f64; L],)*
            friction: bool,
            substeps: u32,
            lanes_used: usize,
            ln: LnTable,
            exp2: Exp2Table,
        }

        impl<const L: usize> BatchModel<L> {
            fn set_lane(&mut self, lane: usize, $m: &HydraulicModel) {
                $(self.$field[lane] = $from;)*
            }

            fn zeroed(friction: bool, substeps: u32, lanes_used: usize, m: &HydraulicModel) -> Self {
                Self {
                    $($field: [0.0; L],)*
                    friction,
                    substeps,
                    lanes_used,
                    // The tables are the same in every model: copied, not rebuilt.
                    ln: m.ln,
                    exp2: m.friction.exp2,
                }
            }
        }
    };
}

lane_constants! {
    |m|
    k_wn2 = m.k_wn2;
    two_zeta_wn = m.two_zeta_wn;
    wn2 = m.wn2;
    cs = m.cs;
    u_max_v = m.u_max_v;
    a1 = m.a1;
    a2 = m.a2;
    stroke_m = m.stroke_m;
    v01 = m.v01;
    v02 = m.v02;
    pt = m.pt;
    p_relief = m.p_relief;
    li = m.li;
    l1 = m.l1;
    l2 = m.l2;
    beta_scale = m.beta_scale;
    beta_a2_over_pmax = m.beta_a2_over_pmax;
    beta_a3 = m.beta_a3;
    k_stop = m.k_stop;
    c_stop = m.c_stop;
    mass_kg = m.params.cylinder.mass_kg;
    dp_tr = m.orifice.dp_tr_pa;
    inv_dp_tr = m.orifice.inv_dp_tr;
    half_inv_sqrt_dp_tr = m.orifice.half_inv_sqrt_dp_tr;
    fc_n = m.friction.fc_n;
    dfs_n = m.friction.dfs_n;
    n128_per_v2 = m.friction.n128_per_v2;
    sigma0 = m.friction.sigma0;
    sigma1 = m.friction.sigma1;
    sigma1_plus_kv = m.friction.sigma1_plus_kv;
}

impl<const L: usize> BatchModel<L> {
    /// The models side by side, one per lane; with fewer than `L`, the last one fills the
    /// lanes left (their results are to be ignored: [`Self::lanes_used`]).
    pub fn new(models: &[&HydraulicModel]) -> Result<Self, BatchError> {
        let (Some(first), true) = (models.first(), models.len() <= L) else {
            return Err(BatchError::Count {
                lanes: L,
                given: models.len(),
            });
        };
        let opts: ModelOptions = first.options();
        let substeps = first.substeps();
        if models
            .iter()
            .any(|m| m.options() != opts || m.substeps() != substeps)
        {
            return Err(BatchError::Mixed);
        }
        let mut b = Self::zeroed(opts.friction, substeps, models.len(), first);
        for lane in 0..L {
            let m = models
                .get(lane)
                .copied()
                .unwrap_or(models[models.len() - 1]);
            b.set_lane(lane, m);
        }
        Ok(b)
    }

    /// How many lanes hold a model of their own (the rest repeat the last).
    pub fn lanes_used(&self) -> usize {
        self.lanes_used
    }

    /// RK4 substeps per [`Self::advance`].
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// The right-hand side of every lane into `out` (see [`HydraulicModel::derivative`]).
    #[inline(always)]
    pub fn derivative(&self, s: &BatchState<L>, inp: &BatchInputs<L>, out: &mut BatchState<L>) {
        let c = |a: &[f64; L]| Fx(*a);
        let u = Fx(inp.u_v).clamp(-c(&self.u_max_v), c(&self.u_max_v));
        let us = Fx(s[ix::US]);
        let us_dot = Fx(s[ix::US_DOT]);
        let x = Fx(s[ix::X]);
        let v = Fx(s[ix::V]);
        let p1 = Fx(s[ix::P1]);
        let p2 = Fx(s[ix::P2]);
        let z = Fx(s[ix::Z]);
        let pt = c(&self.pt);
        let ps = Fx(inp.ps_pa);
        let zero = Fx([0.0; L]);

        let us_ddot = c(&self.k_wn2) * u - c(&self.two_zeta_wn) * us_dot - c(&self.wn2) * us;

        // Valve flows: the orifice of each metering edge picked by the spool's sign.
        let k = c(&self.cs) * us;
        let open_p = us.ge(zero);
        let dp_a = Fx::select(open_p, ps - p1, p1 - pt);
        let dp_b = Fx::select(open_p, p2 - pt, ps - p2);
        let q1 = k * self.orifice(dp_a);
        let q2 = k * self.orifice(dp_b);
        let q_li = c(&self.li) * (p2 - p1);
        let q_l1 = c(&self.l1) * (p1 - pt);
        let q_l2 = c(&self.l2) * (p2 - pt);
        let net1 = q1 + (q_li - q_l1 - c(&self.a1) * v);
        let net2 = (c(&self.a2) * v - q_li - q_l2) - q2;

        let v1 = c(&self.a1) * x + c(&self.v01);
        let v2 = c(&self.a2) * (c(&self.stroke_m) - x) + c(&self.v02);
        let rate1 = c(&self.beta_scale) / v1 * net1;
        let rate2 = c(&self.beta_scale) / v2 * net2;
        let pr = c(&self.p_relief);
        let stop1 = (p1.le(zero) & rate1.lt(zero)) | (p1.ge(pr) & rate1.gt(zero));
        let stop2 = (p2.le(zero) & rate2.lt(zero)) | (p2.ge(pr) & rate2.gt(zero));
        let rate1 = Fx::select(stop1, zero, rate1);
        let rate2 = Fx::select(stop2, zero, rate2);
        let p1_dot = self.bulk_log(p1) * rate1;
        let p2_dot = self.bulk_log(p2) * rate2;

        let f_ext = Fx(inp.fext_n);
        let f_stop = self.end_stop_n(x, v);
        let inv_mass = Fx([1.0; L]) / (c(&self.mass_kg) + Fx(inp.load_mass_kg));
        let push = p1 * c(&self.a1) - p2 * c(&self.a2);
        let (v_dot, z_rate) = if self.friction {
            let linear = c(&self.sigma0) * z + c(&self.sigma1_plus_kv) * v;
            let bristle = v.abs() * z * c(&self.sigma0);
            let stribeck = c(&self.fc_n) + self.exp2(c(&self.dfs_n), v * v * c(&self.n128_per_v2));
            let a = (push - linear - f_ext - f_stop) * inv_mass;
            let q = bristle / stribeck;
            (a + c(&self.sigma1) * inv_mass * q, v - q)
        } else {
            ((push - f_ext - f_stop) * inv_mass, zero)
        };

        out[ix::US] = us_dot.0;
        out[ix::US_DOT] = us_ddot.0;
        out[ix::X] = v.0;
        out[ix::V] = v_dot.0;
        out[ix::P1] = p1_dot.0;
        out[ix::P2] = p2_dot.0;
        out[ix::Z] = z_rate.0;
    }

    /// The regularised orifice in every lane ([`super::orifice::Orifice::q`]).
    #[inline(always)]
    fn orifice(&self, dp_pa: Fx<L>) -> Fx<L> {
        let a = dp_pa.abs();
        let root = a.sqrt().copysign(dp_pa);
        let poly = dp_pa * (Fx([3.0; L]) - a * Fx(self.inv_dp_tr)) * Fx(self.half_inv_sqrt_dp_tr);
        Fx::select(a.ge(Fx(self.dp_tr)), root, poly)
    }

    /// `ln(a2·max(p, 0)/pmax + a3)` in every lane.
    #[inline(always)]
    fn bulk_log(&self, p_pa: Fx<L>) -> Fx<L> {
        let arg = Fx(self.beta_a2_over_pmax) * p_pa.max(Fx([0.0; L])) + Fx(self.beta_a3);
        Fx(self.ln.ln_lanes(arg.0))
    }

    /// `a·2^(n/128)` in every lane.
    #[inline(always)]
    fn exp2(&self, a: Fx<L>, n: Fx<L>) -> Fx<L> {
        Fx(self.exp2.mul_exp2_n128_lanes(a.0, n.0))
    }

    /// The end stops' force in every lane ([`HydraulicModel::end_stop_n`]).
    #[inline(always)]
    fn end_stop_n(&self, x_m: Fx<L>, v_mps: Fx<L>) -> Fx<L> {
        let zero = Fx([0.0; L]);
        let k = Fx(self.k_stop);
        let cd = Fx(self.c_stop);
        let stroke = Fx(self.stroke_m);
        let below = (k * x_m + cd * v_mps).min(zero);
        let above = (k * (x_m - stroke) + cd * v_mps).max(zero);
        Fx::select(x_m.lt(zero), below, Fx::select(x_m.gt(stroke), above, zero))
    }

    /// One RK4 step of length `h_s` in every lane ([`HydraulicModel::rk4_step`]).
    #[inline(always)]
    pub fn rk4_step(&self, s: &mut BatchState<L>, inp: &BatchInputs<L>, h_s: f64) {
        let y = *s;
        let half = 0.5 * h_s;
        let mut k1 = [[0.0; L]; 7];
        let mut k2 = [[0.0; L]; 7];
        let mut k3 = [[0.0; L]; 7];
        let mut k4 = [[0.0; L]; 7];
        let mut t = [[0.0; L]; 7];
        self.derivative(&y, inp, &mut k1);
        stage(&mut t, &y, &k1, half);
        self.derivative(&t, inp, &mut k2);
        stage(&mut t, &y, &k2, half);
        self.derivative(&t, inp, &mut k3);
        stage(&mut t, &y, &k3, h_s);
        self.derivative(&t, inp, &mut k4);
        let sixth = Fx([h_s / 6.0; L]);
        let two = Fx([2.0; L]);
        for j in 0..7 {
            let sum = Fx(k1[j]) + two * (Fx(k2[j]) + Fx(k3[j])) + Fx(k4[j]);
            s[j] = (Fx(y[j]) + sixth * sum).0;
        }
        let zero = Fx([0.0; L]);
        s[ix::P1] = Fx(s[ix::P1]).clamp(zero, Fx(self.p_relief)).0;
        s[ix::P2] = Fx(s[ix::P2]).clamp(zero, Fx(self.p_relief)).0;
    }

    /// Advances every lane by `dt_s` in the configured substeps, inputs held.
    #[inline(always)]
    pub fn advance(&self, s: &mut BatchState<L>, inp: &BatchInputs<L>, dt_s: f64) {
        let n = self.substeps.max(1);
        let h = dt_s / f64::from(n);
        for _ in 0..n {
            self.rk4_step(s, inp, h);
        }
    }
}

/// `t = y + h·k`, every state and lane.
#[inline(always)]
fn stage<const L: usize>(t: &mut BatchState<L>, y: &BatchState<L>, k: &BatchState<L>, h: f64) {
    let h = Fx([h; L]);
    for j in 0..7 {
        t[j] = (Fx(y[j]) + h * Fx(k[j])).0;
    }
}

/// `L` lanes of `f64`, each operation a loop over the lanes that the compiler turns into
/// vector instructions.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fx<const L: usize>([f64; L]);

/// One lane mask per comparison: all ones where true, as a vector compare gives.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Mask<const L: usize>([u64; L]);

macro_rules! lane_op {
    ($trait:ident, $method:ident, $op:tt) => {
        impl<const L: usize> std::ops::$trait for Fx<L> {
            type Output = Self;
            #[inline(always)]
            fn $method(self, rhs: Self) -> Self {
                let mut out = [0.0; L];
                for i in 0..L {
                    out[i] = self.0[i] $op rhs.0[i];
                }
                Fx(out)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

macro_rules! lane_cmp {
    ($($name:ident $op:tt),*) => {
        impl<const L: usize> Fx<L> {
            $(
                #[inline(always)]
                fn $name(self, rhs: Self) -> Mask<L> {
                    let mut out = [0u64; L];
                    for i in 0..L {
                        out[i] = if self.0[i] $op rhs.0[i] { u64::MAX } else { 0 };
                    }
                    Mask(out)
                }
            )*
        }
    };
}
lane_cmp!(lt <, le <=, gt >, ge >=);

impl<const L: usize> std::ops::Neg for Fx<L> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        self.map(|v| -v)
    }
}

impl<const L: usize> std::ops::BitAnd for Mask<L> {
    type Output = Self;
    #[inline(always)]
    fn bitand(self, rhs: Self) -> Self {
        let mut out = [0u64; L];
        for i in 0..L {
            out[i] = self.0[i] & rhs.0[i];
        }
        Mask(out)
    }
}

impl<const L: usize> std::ops::BitOr for Mask<L> {
    type Output = Self;
    #[inline(always)]
    fn bitor(self, rhs: Self) -> Self {
        let mut out = [0u64; L];
        for i in 0..L {
            out[i] = self.0[i] | rhs.0[i];
        }
        Mask(out)
    }
}

impl<const L: usize> Fx<L> {
    /// `a` where `m` holds, `b` elsewhere.
    #[inline(always)]
    fn select(m: Mask<L>, a: Self, b: Self) -> Self {
        let mut out = [0.0; L];
        for i in 0..L {
            out[i] = f64::from_bits((a.0[i].to_bits() & m.0[i]) | (b.0[i].to_bits() & !m.0[i]));
        }
        Fx(out)
    }

    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> Self {
        let mut out = [0.0; L];
        for i in 0..L {
            out[i] = f(self.0[i]);
        }
        Fx(out)
    }

    #[inline(always)]
    fn zip(self, rhs: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        let mut out = [0.0; L];
        for i in 0..L {
            out[i] = f(self.0[i], rhs.0[i]);
        }
        Fx(out)
    }

    #[inline(always)]
    fn abs(self) -> Self {
        self.map(f64::abs)
    }

    #[inline(always)]
    fn sqrt(self) -> Self {
        self.map(f64::sqrt)
    }

    #[inline(always)]
    fn copysign(self, sign: Self) -> Self {
        self.zip(sign, f64::copysign)
    }

    #[inline(always)]
    fn min(self, rhs: Self) -> Self {
        self.zip(rhs, f64::min)
    }

    #[inline(always)]
    fn max(self, rhs: Self) -> Self {
        self.zip(rhs, f64::max)
    }

    /// `f64::clamp` as selects (a NaN stays NaN, as there), without its `lo ≤ hi`
    /// assertion, which would keep the lanes from being vectorised; the callers' bounds are
    /// ordered.
    #[inline(always)]
    fn clamp(self, lo: Self, hi: Self) -> Self {
        let v = Self::select(self.lt(lo), lo, self);
        Self::select(v.gt(hi), hi, v)
    }
}

/// Whether every state of each lane is finite.
#[inline(always)]
pub fn finite_lanes<const L: usize>(s: &BatchState<L>) -> [bool; L] {
    let mut ok = [true; L];
    for row in s {
        for (o, v) in ok.iter_mut().zip(row) {
            *o &= v.is_finite();
        }
    }
    ok
}

/// Work to run compiled for the widest vector unit this CPU has ([`run_vectorised`]).
///
/// `run` is to be `#[inline(always)]`, as are the batch's methods it calls, so that all of it
/// is compiled inside the vector unit's instance (a closure would not do: once the batch's
/// methods are inlined into it, it is too large to be inlined in turn).
pub trait VectorKernel {
    /// What the work returns.
    type Output;
    /// Does the work.
    fn run(self) -> Self::Output;
}

/// Runs `k` compiled for the widest vector unit this CPU has: on x86-64 with AVX2 (detected
/// at run time) in four-wide `f64` registers; elsewhere as compiled for the target. The
/// results are the same either way (no fused multiply–add: Rust does not contract `a·b + c`).
#[inline]
pub fn run_vectorised<K: VectorKernel>(k: K) -> K::Output {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `avx2` differs from a plain call only by its AVX2 target feature, and
            // the CPU has AVX2 (checked just above).
            #[allow(unsafe_code)]
            return unsafe { avx2(k) };
        }
    }
    k.run()
}

/// `k.run()` with AVX2 enabled for it and what is inlined into it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn avx2<K: VectorKernel>(k: K) -> K::Output {
    k.run()
}

/// `steps` RK4 steps of `h_s` on every lane, inputs held: a kernel for benches and tests.
#[derive(Debug)]
pub struct Steps<'a, const L: usize> {
    /// The models.
    pub model: &'a BatchModel<L>,
    /// The state, advanced in place.
    pub state: &'a mut BatchState<L>,
    /// The inputs.
    pub inputs: &'a BatchInputs<L>,
    /// Step length \[s\].
    pub h_s: f64,
    /// Number of steps.
    pub steps: usize,
}

impl<const L: usize> VectorKernel for Steps<'_, L> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        for _ in 0..self.steps {
            self.model.rk4_step(self.state, self.inputs, self.h_s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hydraulics::{ConstantForce, HydraulicParams, HydraulicState, Inputs};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Parameters up to ±40 % off nominal, and a valve input that sweeps both directions
    /// and saturates, so every branch of the model is taken.
    fn random_params(rng: &mut ChaCha8Rng) -> HydraulicParams {
        let mut p = HydraulicParams::default();
        for key in crate::hydraulics::PARAM_KEYS {
            if key.starts_with("integrator") || key.starts_with("supply") {
                continue;
            }
            if let Some(v) = p.get_mut(key) {
                *v *= rng.random_range(0.6..1.4);
            }
        }
        // Keep a3 > 1 and the friction's Fs ≥ Fc, as validation requires.
        p.fluid.a3 = p.fluid.a3.max(1.05);
        p.friction.fs_n = p.friction.fs_n.max(p.friction.fc_n);
        p
    }

    fn lane_of(s: &BatchState<LANES>, lane: usize) -> HydraulicState {
        HydraulicState::new(
            s[0][lane], s[1][lane], s[2][lane], s[3][lane], s[4][lane], s[5][lane], s[6][lane],
        )
    }

    fn check_bit_identical(opts: ModelOptions, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let models: Vec<HydraulicModel> = (0..LANES)
            .map(|_| {
                let mut p = random_params(&mut rng);
                p.integrator.substeps = 2;
                HydraulicModel::with_options(p, opts)
            })
            .collect();
        let refs: Vec<&HydraulicModel> = models.iter().collect();
        let batch = BatchModel::<LANES>::new(&refs).unwrap();
        // Start each lane at a different place, one beyond each end stop.
        let starts = [0.5, 0.02, -0.001, 1.002, 0.3, 0.7, 0.9, 0.1];
        let mut scalar: Vec<HydraulicState> = models
            .iter()
            .zip(starts)
            .map(|(m, x)| m.rest_state(x))
            .collect();
        let mut s: BatchState<LANES> = [[0.0; LANES]; 7];
        for (lane, st) in scalar.iter().enumerate() {
            for j in 0..7 {
                s[j][lane] = st.0[j];
            }
        }
        for k in 0..3000 {
            let t = f64::from(k) * 1e-3;
            let mut inp = BatchInputs::<LANES>::splat(0.0, 14e6, 0.0);
            for lane in 0..LANES {
                inp.u_v[lane] =
                    12.0 * (std::f64::consts::TAU * (0.7 + 0.4 * lane as f64) * t).sin();
                inp.ps_pa[lane] = 14e6 - 4e6 * f64::from(u8::from(k > 1500));
                inp.load_mass_kg[lane] = 50.0 * lane as f64;
                inp.fext_n[lane] = if lane == 1 { 800.0 } else { 0.0 };
            }
            run_vectorised(Steps {
                model: &batch,
                state: &mut s,
                inputs: &inp,
                h_s: 5e-4,
                steps: 2,
            });
            for (lane, (m, st)) in models.iter().zip(scalar.iter_mut()).enumerate() {
                let i = Inputs {
                    u_v: inp.u_v[lane],
                    ps_pa: inp.ps_pa[lane],
                    load_mass_kg: inp.load_mass_kg[lane],
                };
                m.advance(st, &i, &ConstantForce(inp.fext_n[lane]), 1e-3);
                let b = lane_of(&s, lane);
                assert!(
                    b.0.iter()
                        .zip(st.0.iter())
                        .all(|(a, c)| a.to_bits() == c.to_bits()),
                    "lane {lane}, tick {k}: batch {:?} scalar {:?}",
                    b.0,
                    st.0
                );
            }
        }
        assert_eq!(finite_lanes(&s), [true; LANES]);
    }

    #[test]
    fn every_lane_is_bit_identical_to_the_scalar_model() {
        for seed in 0..4 {
            check_bit_identical(ModelOptions::default(), seed);
        }
        check_bit_identical(
            ModelOptions {
                friction: false,
                leakage: true,
            },
            9,
        );
        check_bit_identical(
            ModelOptions {
                friction: true,
                leakage: false,
            },
            10,
        );
    }

    #[test]
    fn batches_are_refused_when_empty_too_large_or_mixed() {
        let m = HydraulicModel::new(HydraulicParams::default());
        let off = HydraulicModel::with_options(
            HydraulicParams::default(),
            ModelOptions {
                friction: false,
                leakage: true,
            },
        );
        assert!(matches!(
            BatchModel::<2>::new(&[]),
            Err(BatchError::Count { lanes: 2, given: 0 })
        ));
        assert!(matches!(
            BatchModel::<2>::new(&[&m, &m, &m]),
            Err(BatchError::Count { lanes: 2, given: 3 })
        ));
        assert_eq!(
            BatchModel::<2>::new(&[&m, &off]).unwrap_err(),
            BatchError::Mixed
        );
        let one = BatchModel::<4>::new(&[&m]).unwrap();
        assert_eq!(one.lanes_used(), 1);
    }

    #[test]
    fn a_diverging_lane_does_not_touch_the_others() {
        let m = HydraulicModel::new(HydraulicParams::default());
        let b = BatchModel::<LANES>::new(&[&m, &m]).unwrap();
        let r = m.rest_state(0.5);
        let mut s: BatchState<LANES> = [[0.0; LANES]; 7];
        for j in 0..7 {
            s[j] = [r.0[j]; LANES];
        }
        s[ix::V][1] = f64::NAN;
        let inp = BatchInputs::splat(1.0, 14e6, 0.0);
        let mut scalar = r;
        for _ in 0..50 {
            b.advance(&mut s, &inp, 1e-3);
            m.advance(
                &mut scalar,
                &m.nominal_inputs(1.0),
                &ConstantForce(0.0),
                1e-3,
            );
        }
        let mut want = [true; LANES];
        want[1] = false;
        assert_eq!(finite_lanes(&s), want);
        assert_eq!(lane_of(&s, 0).0, scalar.0);
    }
}
