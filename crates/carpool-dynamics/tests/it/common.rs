//! Helpers shared by the model tests: vehicles with known handling, and `simulate` with
//! its rows split into states.

#![allow(dead_code)]

use carpool_dynamics::simulate::{Model, SimulateOptions, simulate};
use carpool_dynamics::{Integrator, TireModel, VehicleParams};

/// Gravitational acceleration the tire model uses, m/s².
pub const G_MPS2: f64 = 9.81;

/// The example sedan of Rajamani, *Vehicle Dynamics and Control*, ch. 3 (as in
/// `configs/vehicles/sedan.toml`), written out so that a changed preset file cannot
/// move these tests: m = 1573 kg, Iz = 2873 kg·m², lf = 1.10 m, lr = 1.58 m, 80 kN/rad
/// per tire. Understeer gradient K = +1.76e-3 rad/(m/s²).
pub fn sedan() -> VehicleParams {
    VehicleParams::new(1573.0, 2873.0, 1.10, 1.58, 160_000.0, 160_000.0, 1.55, 0.61).unwrap()
}

/// The sedan with its CG moved back (lf = 1.58 m, lr = 1.10 m) and a softer rear axle:
/// K = m·(lr·Cαr − lf·Cαf)/(L·Cαf·Cαr) = −2.59e-3 rad/(m/s²) (oversteer), critical speed
/// √(L/−K) ≈ 32 m/s.
pub fn oversteer() -> VehicleParams {
    VehicleParams::new(1573.0, 2873.0, 1.58, 1.10, 160_000.0, 140_000.0, 1.55, 0.61).unwrap()
}

/// K computed here from its definition (`docs/equations.md` §4), independent of
/// [`VehicleParams::understeer_gradient`].
pub fn understeer_gradient(p: &VehicleParams) -> f64 {
    let (cf, cr) = (p.c_alpha_front_n_per_rad, p.c_alpha_rear_n_per_rad);
    p.mass_kg * (p.lr_m * cr - p.lf_m * cf) / ((p.lf_m + p.lr_m) * cf * cr)
}

/// Options: `dt_s`, `integrator`, `substeps`, the default blend, `tire` with μ = `friction`.
pub fn options(dt_s: f64, integrator: Integrator, substeps: u32, tire: TireModel, friction: f64) -> SimulateOptions {
    SimulateOptions { integrator, substeps, tire, friction, ..SimulateOptions::new(dt_s) }
}

/// RK4, one sub-step, linear tires.
pub fn rk4(dt_s: f64) -> SimulateOptions {
    options(dt_s, Integrator::Rk4, 1, TireModel::Linear, 1.0)
}

/// `simulate` with the rows of `inputs`; returns every state row (the first is `x0`).
pub fn run(model: Model, p: &VehicleParams, x0: &[f64], inputs: &[Vec<f64>], opts: &SimulateOptions) -> Vec<Vec<f64>> {
    let flat: Vec<f64> = inputs.iter().flatten().copied().collect();
    let out = simulate(model, p, x0, &flat, opts).unwrap();
    out.chunks_exact(x0.len()).map(<[f64]>::to_vec).collect()
}

/// The same input row `row`, `n` times.
pub fn hold(row: &[f64], n: usize) -> Vec<Vec<f64>> {
    vec![row.to_vec(); n]
}

/// Largest |a_i − b_i| over two state rows.
pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}
