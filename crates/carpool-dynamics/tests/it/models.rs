//! The vehicle models against their closed-form properties (`docs/equations.md` §1, §3,
//! §4, §7): the kinematic circle, the linear steady state, RK4's order, mirror symmetry,
//! and straight running without steer. Each tolerance is derived in its test from the
//! size of the error the scheme is allowed to make; a wrong sign or term in a model
//! misses it by orders of magnitude.

use crate::common::{hold, max_abs_diff, options, oversteer, rk4, run, sedan, understeer_gradient};
use carpool_dynamics::simulate::Model;
use carpool_dynamics::{Integrator, TireModel};

/// §1: with constant steer the kinematic model turns at the constant rate
/// ψ̇ = V·cos β·(tan δf − tan δr)/L, its CG on a circle of radius R = V/ψ̇ about the
/// centre that lies R to the left of the CG's velocity (direction ψ + β); with front
/// steer only, the rear axle runs on the circle of radius L/tan δf about that centre.
///
/// Tolerance: ψ̇ is constant, so RK4 integrates ψ exactly, and X, Y are then quadratures
/// of V·cos, V·sin of a linear function of time, for which RK4 is Simpson's rule with an
/// error of V·ψ̇⁴·h⁴·T/2880 over a time T: at V = 10 m/s, ψ̇ ≤ 0.6 rad/s, h = 0.01 s,
/// T = 20 s that is below 1e-10 m. Rounding over 2000 steps of a 30 m circle adds
/// about 1e-11 m. A model error (β with lf for lr, a sign in the rear steer) moves the
/// radius by centimetres.
#[test]
fn kinematic_constant_steer_runs_on_the_exact_circle() {
    let p = sedan();
    let (l, lr) = (p.lf_m + p.lr_m, p.lr_m);
    let (speed, dt, steps) = (10.0, 0.01, 2000);
    for (front, rear) in [(0.1, 0.0), (-0.2, 0.0), (0.15, -0.05), (0.0, 0.1), (0.05, 0.05 + 0.1)] {
        let (tf, tr): (f64, f64) = (f64::tan(front), f64::tan(rear));
        let beta = ((p.lf_m * tr + lr * tf) / l).atan();
        let yaw_rate = speed * beta.cos() * (tf - tr) / l;
        let radius = speed / yaw_rate; // signed: > 0 turning left
        let x0 = [3.0, -2.0, 0.7];
        let states = run(Model::Kinematic, &p, &x0, &hold(&[speed, front, rear], steps), &rk4(dt));
        let course = x0[2] + beta;
        let centre = (x0[0] - radius * course.sin(), x0[1] + radius * course.cos());
        for (k, s) in states.iter().enumerate() {
            let t = k as f64 * dt;
            assert!((s[2] - (x0[2] + yaw_rate * t)).abs() < 1e-10, "δ=({front},{rear}) t={t}: ψ {}", s[2]);
            let r_cg = (s[0] - centre.0).hypot(s[1] - centre.1);
            assert!((r_cg - radius.abs()).abs() < 1e-9, "δ=({front},{rear}) t={t}: CG at {r_cg} m, R = {radius}");
            if rear == 0.0 {
                let axle = (s[0] - lr * s[2].cos(), s[1] - lr * s[2].sin());
                let r_axle = (axle.0 - centre.0).hypot(axle.1 - centre.1);
                assert!((r_axle - (l / tf).abs()).abs() < 1e-9, "δ={front} t={t}: rear axle at {r_axle} m");
            }
        }
        // The library's own radius is the same number.
        let lib = carpool_dynamics::kinematic::turn_radius_m(&p, front, rear);
        assert!((lib - radius).abs() < 1e-12 * radius.abs(), "turn_radius_m {lib} vs {radius}");
    }
}

/// §4: under constant δ the linear model settles at r_ss = Vx·δ/(L + K·Vx²), with K
/// computed here from its definition, for an understeering and an oversteering
/// vehicle below its critical speed.
///
/// Tolerance: the slowest eigenvalue of A is below −1/s for these speeds, so after 20 s
/// the transient is e⁻²⁰ ≈ 2e-9 of its start at most; the fixed point itself is exact
/// for RK4 (a zero derivative stays zero) up to rounding. Hence 1e-7 relative. A wrong
/// entry of A or B moves r_ss by percent.
#[test]
fn linear_model_settles_at_the_steady_state_yaw_rate() {
    for (p, speeds) in [(sedan(), [5.0, 15.0, 30.0, 45.0]), (oversteer(), [5.0, 10.0, 15.0, 20.0])] {
        let k = understeer_gradient(&p);
        if k < 0.0 {
            assert!(20.0 < (p.wheelbase_m() / -k).sqrt(), "oversteer speeds must stay below the critical speed");
        }
        for vx in speeds {
            let delta = 0.02;
            let r_ss = vx * delta / (p.wheelbase_m() + k * vx * vx);
            let states = run(Model::Linear, &p, &[0.0; 5], &hold(&[vx, delta], 2000), &rk4(0.01));
            let r = states.last().unwrap()[4];
            assert!((r - r_ss).abs() < 1e-7 * r_ss.abs(), "K={k:e} Vx={vx}: r={r} r_ss={r_ss}");
            let lib = carpool_dynamics::linear::LinearModel::steady_state_yaw_rate(&p, vx, delta);
            assert!((lib - r_ss).abs() < 1e-12 * r_ss.abs(), "steady_state_yaw_rate {lib} vs {r_ss}");
        }
    }
}

/// §3 → §4: for small δ the nonlinear model's steady state tends to the linear one. Its
/// velocity angles are atan(v) = v − v³/3 + …, with v of the order of δ, so the relative
/// gap is O(δ²): below 1e-4 at δ = 2 mrad, and it shrinks about fourfold when δ halves.
#[test]
fn nonlinear_steady_state_tends_to_the_linear_one_for_small_steer() {
    for p in [sedan(), oversteer()] {
        let k = understeer_gradient(&p);
        let vx = 20.0;
        let gap = |delta: f64| {
            let r_ss = vx * delta / (p.wheelbase_m() + k * vx * vx);
            let states = run(Model::Dynamic, &p, &[0.0; 5], &hold(&[vx, delta], 2000), &rk4(0.01));
            (states.last().unwrap()[4] - r_ss).abs() / r_ss
        };
        let (g1, g2) = (gap(0.002), gap(0.001));
        assert!(g1 < 1e-4, "K={k:e}: relative gap {g1:e} at δ = 2 mrad");
        assert!(g1 / g2 > 3.0 && g1 / g2 < 5.0, "K={k:e}: gap ratio {} (gaps {g1:e}, {g2:e})", g1 / g2);
    }
}

/// The error at the end of a 2 s manoeuvre with `substeps` sub-steps per 0.05 s period,
/// against a reference with 512 sub-steps, for the model, integrator and tire given. The
/// manoeuvre weaves (δ = 0.03 ± 0.005 rad at 20 m/s) from the steady turn at 0.03 rad, so
/// neither slip angle changes sign: the Fiala force is only C¹ at zero slip (its |t|·t
/// term, `docs/equations.md` §6), and a step across a sign change would lose order there.
fn end_error(model: Model, integrator: Integrator, tire: TireModel, substeps: u32) -> f64 {
    let p = sedan();
    let opts = |n| options(0.05, integrator, n, tire, 0.8);
    let x0 = run(model, &p, &[0.0; 5], &hold(&[20.0, 0.03], 200), &opts(16)).pop().unwrap();
    let inputs: Vec<Vec<f64>> = (0..40).map(|k| vec![20.0, 0.03 + 0.005 * (0.3 * k as f64).sin()]).collect();
    let at = |n| run(model, &p, &x0, &inputs, &opts(n)).pop().unwrap();
    max_abs_diff(&at(substeps), &at(512))
}

/// §7: RK4's global error scales as h⁴, so halving h divides it by 16 (Euler's by 2).
/// The ratio is 16·(1 + O(h)); at h = 6.25 and 3.125 ms, about a twentieth of the fastest
/// time constant of the sedan at 20 m/s, it is within 7.5 % of 16 (measured 16.3–16.6).
/// The errors compared (1e-10 to 1e-8 m) are far above rounding, and the reference's
/// (512 sub-steps) is 16³ times below the finer one. A model evaluated at the wrong
/// stage, or a stage weight off, leaves a lower order.
#[test]
fn rk4_is_fourth_order_and_euler_first() {
    for (model, tire) in
        [(Model::Dynamic, TireModel::Linear), (Model::Dynamic, TireModel::Fiala), (Model::Linear, TireModel::Linear)]
    {
        let (e1, e2) = (end_error(model, Integrator::Rk4, tire, 8), end_error(model, Integrator::Rk4, tire, 16));
        assert!(e2 > 1e-11, "{model:?}/{tire:?}: error {e2:e} too close to rounding to measure the order");
        let ratio = e1 / e2;
        assert!((14.8..17.2).contains(&ratio), "{model:?}/{tire:?} RK4: error ratio {ratio} ({e1:e} → {e2:e})");
        let (e1, e2) = (end_error(model, Integrator::Euler, tire, 16), end_error(model, Integrator::Euler, tire, 32));
        let ratio = e1 / e2;
        assert!((1.8..2.2).contains(&ratio), "{model:?}/{tire:?} Euler: error ratio {ratio}");
    }
}

/// Mirroring the world in the X axis (Y, ψ, Vy, r → −Y, −ψ, −Vy, −r) and the steer
/// (δ → −δ) maps every model onto itself, so the trajectories are mirror images. In exact
/// arithmetic the match is perfect; in floating point only rounding can differ (the
/// model's functions are odd or even up to an ulp), and the models are stable, so 1e-9
/// bounds it over 5 s. A sign error in any lateral term breaks it at order 1.
#[test]
fn negated_steer_gives_the_mirrored_trajectory() {
    let p = sedan();
    let steer: Vec<f64> = (0..100).map(|k| 0.08 * (0.2 * k as f64).sin() + 0.02).collect();
    let mirror = |s: &[f64]| -> Vec<f64> { s.iter().enumerate().map(|(i, v)| if i == 0 { *v } else { -v }).collect() };
    let x0 = [1.0, 0.5, 0.2, 0.4, -0.1];
    for (model, tire) in
        [(Model::Dynamic, TireModel::Linear), (Model::Dynamic, TireModel::Fiala), (Model::Linear, TireModel::Linear)]
    {
        for vx in [2.0, 25.0] {
            // 2 m/s runs inside the low-speed blend.
            let opts = options(0.05, Integrator::Rk4, 5, tire, 0.7);
            let left: Vec<Vec<f64>> = steer.iter().map(|d| vec![vx, *d]).collect();
            let right: Vec<Vec<f64>> = steer.iter().map(|d| vec![vx, -d]).collect();
            let a = run(model, &p, &x0, &left, &opts);
            let b = run(model, &p, &mirror(&x0), &right, &opts);
            for (k, (sa, sb)) in a.iter().zip(&b).enumerate() {
                let d = max_abs_diff(&mirror(sa), sb);
                assert!(d < 1e-9, "{model:?}/{tire:?} Vx={vx} step {k}: {sa:?} vs mirrored {sb:?}");
            }
            assert!(a.last().unwrap()[1].abs() > 0.1, "the manoeuvre must actually turn");
        }
    }
    let (front, rear) = (0.1, -0.03);
    let a = run(Model::Kinematic, &p, &[1.0, 0.5, 0.2], &hold(&[8.0, front, rear], 300), &rk4(0.02));
    let b = run(Model::Kinematic, &p, &[1.0, -0.5, -0.2], &hold(&[8.0, -front, -rear], 300), &rk4(0.02));
    for (sa, sb) in a.iter().zip(&b) {
        assert!(max_abs_diff(&mirror(sa), sb) < 1e-9, "kinematic: {sa:?} vs mirrored {sb:?}");
    }
}

/// Without steer a vehicle that starts at rest on the X axis pulling away stays on it:
/// every lateral term is a product with δ, Vy, r or ψ, all exactly zero, so Y, ψ, Vy and
/// r stay exactly 0 (through the low-speed blend and Vx = 0, where nothing may become
/// NaN), and X is the exact integral of the held speeds, Σ Vx·dt, up to rounding.
#[test]
fn zero_steer_from_rest_runs_straight() {
    let p = sedan();
    let dt = 0.05;
    let speeds: Vec<f64> = (0..200).map(|k| (0.1 * (k as f64 - 10.0)).clamp(0.0, 15.0)).collect();
    for (model, tire) in
        [(Model::Dynamic, TireModel::Linear), (Model::Dynamic, TireModel::Fiala), (Model::Kinematic, TireModel::Linear)]
    {
        let inputs: Vec<Vec<f64>> = match model {
            Model::Kinematic => speeds.iter().map(|v| vec![*v, 0.0, 0.0]).collect(),
            _ => speeds.iter().map(|v| vec![*v, 0.0]).collect(),
        };
        let x0 = if model == Model::Kinematic { vec![0.0; 3] } else { vec![0.0; 5] };
        let states = run(model, &p, &x0, &inputs, &options(dt, Integrator::Rk4, 4, tire, 1.0));
        let mut x_exact = 0.0;
        for (k, s) in states.iter().enumerate() {
            assert!(s[1..].iter().all(|v| *v == 0.0), "{model:?}/{tire:?} step {k}: {s:?}");
            assert!((s[0] - x_exact).abs() < 1e-12 * (1.0 + x_exact), "{model:?} step {k}: X {} vs {x_exact}", s[0]);
            if k < speeds.len() {
                x_exact += speeds[k] * dt;
            }
        }
    }
    // The linear model needs Vx > 0: from a slow start.
    let states = run(Model::Linear, &p, &[0.0; 5], &hold(&[0.5, 0.0], 100), &rk4(dt));
    assert!(states.iter().all(|s| s[1..].iter().all(|v| *v == 0.0)));
}
