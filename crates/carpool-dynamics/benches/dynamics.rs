//! ns per call of the nonlinear model's derivative and of one RK4 step.

use std::hint::black_box;

use carpool_dynamics::dynamic::{self, Chassis, DynamicState, FialaTire, HeldInput, LinearTire, LowSpeedBlend, Steer};
use carpool_dynamics::simd::{SimdKernel, SimdLevel};
use carpool_dynamics::{F64x8, Integrator, LANES, Real, preset};
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let p = preset::load("sedan").unwrap();
    let chassis = Chassis::new(&p);
    let blend = LowSpeedBlend::default();
    let (ib, ir) = (blend.inv_blend_speed(), 1.0 / blend.relaxation_s);
    let held = HeldInput::new(&chassis, 20.0, Steer::new(0.02), ib, ir);
    let s = DynamicState { x_m: 1.0, y_m: 2.0, yaw_rad: 0.3, vy_mps: 0.1, yaw_rate_radps: 0.05 };
    c.bench_function("dynamic_derivative_f64", |b| {
        b.iter(|| dynamic::derivative(LinearTire, black_box(&chassis), black_box(&held), black_box(&s)))
    });
    c.bench_function("dynamic_derivative_f64 (fiala)", |b| {
        b.iter(|| dynamic::derivative(FialaTire, black_box(&chassis), black_box(&held), black_box(&s)))
    });
    c.bench_function("dynamic_rk4_step_f64 (h = 0.01 s)", |b| {
        b.iter(|| Integrator::Rk4.step(black_box(s), 0.01, |x| dynamic::derivative(LinearTire, &chassis, &held, &x)))
    });
    // Eight vehicles per call; divide by LANES for per-vehicle cost (portable build).
    let cx: Chassis<F64x8> = chassis.splat();
    let hx =
        HeldInput::new(&cx, F64x8::splat(20.0), Steer::new(F64x8::splat(0.02)), F64x8::splat(ib), F64x8::splat(ir));
    let sx = DynamicState {
        x_m: F64x8::splat(1.0),
        y_m: F64x8::splat(2.0),
        yaw_rad: F64x8::splat(0.3),
        vy_mps: F64x8::splat(0.1),
        yaw_rate_radps: F64x8::splat(0.05),
    };
    c.bench_function(&format!("dynamic_rk4_step_x{LANES} (portable build)"), |b| {
        b.iter(|| {
            Integrator::Rk4.step(black_box(sx), F64x8::splat(0.01), |x| dynamic::derivative(LinearTire, &cx, &hx, &x))
        })
    });
    let level = SimdLevel::detect();
    c.bench_function(&format!("dynamic_rk4_step_x{LANES} ({}, 100 steps per iter)", level.name()), |b| {
        b.iter(|| level.run(Rk4Steps { chassis: &cx, input: &hx, state: black_box(sx), steps: 100 }))
    });
}

/// 100 RK4 steps of 8 vehicles, compiled for the dispatched SIMD level.
struct Rk4Steps<'a> {
    chassis: &'a Chassis<F64x8>,
    input: &'a HeldInput<F64x8>,
    state: DynamicState<F64x8>,
    steps: usize,
}

impl SimdKernel for Rk4Steps<'_> {
    type Output = DynamicState<F64x8>;
    #[inline(always)]
    fn run(self) -> Self::Output {
        let sys = dynamic::HeldDynamics { chassis: self.chassis, input: self.input, tire: LinearTire };
        let mut s = self.state;
        for _ in 0..self.steps {
            s = Integrator::Rk4.step_system(&sys, s, F64x8::splat(0.01));
        }
        s
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
