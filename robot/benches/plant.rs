//! Plant model speed: one derivative, one RK4 step, and one simulated second of the
//! closed loop (1000 ticks × 10 substeps, nominal model, single thread).
//!
//! Throughput is reported in ticks: the real-time factor is (ticks/s) / 1000.

#![allow(clippy::expect_used)] // a bench with a broken built-in scenario should stop loudly

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use teleop_robot::control::{Gains, Pid, PidConfig};
use teleop_robot::hydraulics::batch::{
    self, BatchInputs, BatchModel, BatchState, LANES, Steps, VectorKernel,
};
use teleop_robot::hydraulics::{FreeSpace, HydraulicModel, HydraulicParams};
use teleop_robot::plant::Scenario;
use teleop_robot::sim::{self, SimConfig};

fn model_bench(c: &mut Criterion) {
    let m = HydraulicModel::new(HydraulicParams::default());
    let s0 = m.rest_state(0.5);
    let inp = m.nominal_inputs(2.0);
    // A moving state: valve open, piston running.
    let mut moving = s0;
    m.advance(&mut moving, &inp, &FreeSpace, 0.05);

    let mut g = c.benchmark_group("model");
    g.throughput(Throughput::Elements(1));
    g.bench_function("derivative", |b| {
        b.iter(|| m.derivative(black_box(&moving.0), black_box(&inp), &FreeSpace))
    });
    g.bench_function("rk4_step", |b| {
        let mut s = moving;
        b.iter(|| {
            m.rk4_step(&mut s, black_box(&inp), &FreeSpace, 1e-4);
            if s.x_m() > 0.9 {
                s = moving;
            }
        })
    });
    g.finish();

    // The same step in LANES models at once (structure of arrays), per lane: against
    // `model/rk4_step`, the batch's gain per core.
    let mut g = c.benchmark_group("batch");
    g.throughput(Throughput::Elements(100 * LANES as u64));
    let models: Vec<HydraulicModel> = (0..LANES)
        .map(|i| {
            let mut p = HydraulicParams::default();
            p.cylinder.mass_kg *= 1.0 + 0.05 * i as f64;
            HydraulicModel::new(p)
        })
        .collect();
    let refs: Vec<&HydraulicModel> = models.iter().collect();
    let bm = BatchModel::<LANES>::new(&refs).expect("models of one kind");
    let mut start: BatchState<LANES> = [[0.0; LANES]; 7];
    for (j, row) in start.iter_mut().enumerate() {
        *row = [moving.0[j]; LANES];
    }
    let binp = BatchInputs::<LANES>::splat(inp.u_v, inp.ps_pa, 0.0);
    for (name, wide) in [("rk4_step_target", false), ("rk4_step_vector_unit", true)] {
        g.bench_function(name, |b| {
            let mut s = start;
            b.iter(|| {
                let k = Steps {
                    model: &bm,
                    state: &mut s,
                    inputs: black_box(&binp),
                    h_s: 1e-4,
                    steps: 100,
                };
                if wide {
                    batch::run_vectorised(k)
                } else {
                    k.run()
                }
                if s[2][0] > 0.9 {
                    s = start;
                }
            })
        });
    }
    g.finish();

    // One simulated second of the closed loop on the bare model (the shadow's hot path).
    let mut g = c.benchmark_group("closed_loop");
    g.throughput(Throughput::Elements(1000));
    g.bench_function("bare_model_1s_10_substeps", |b| {
        b.iter(|| {
            let mut s = m.rest_state(0.5);
            let mut pid = Pid::new(PidConfig::default());
            for k in 0..1000 {
                let t = f64::from(k) * 1e-3;
                let r = 0.5 + 0.1 * (std::f64::consts::TAU * 0.5 * t).sin();
                let u = pid.update(&Gains::PAPER_A, r - s.x_m(), 1e-3).u_v;
                m.advance(&mut s, &m.nominal_inputs(u), &FreeSpace, 1e-3);
            }
            black_box(s)
        })
    });
    // The same through `simulate` (rig wrapper, scenario, sensors, row assembly; no CSV).
    let mut cfg = SimConfig::new(Scenario::load("sine").expect("built-in scenario"));
    cfg.duration_s = 1.0;
    g.bench_function("simulate_1s_10_substeps", |b| {
        b.iter(|| {
            sim::run(&cfg, |r| {
                black_box(r);
                Ok(())
            })
        })
    });
    g.finish();
}

criterion_group!(benches, model_bench);
criterion_main!(benches);
