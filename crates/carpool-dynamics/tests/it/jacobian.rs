//! `jacobian::step_jacobians` against central finite differences of `simulate`, for
//! every model, both integrators and both tires; its next state against `simulate`'s
//! bits; and its errors.

use crate::common::{options, oversteer, sedan};
use carpool_dynamics::jacobian::{Batch, PARAM_NAMES, StepJacobians, step, step_jacobians};
use carpool_dynamics::simulate::{Model, SimulateOptions, simulate};
use carpool_dynamics::{Integrator, SimulateError, TireModel, VehicleParams};

/// Rows of (vehicle, friction, state, input) for `model`: 11 rows (a partial lane
/// group), two vehicles, frictions and speeds that vary, slips of both signs but well
/// inside the Fiala tire's smooth region (none near 0 or full sliding within a period).
fn rows(model: Model, tire: TireModel) -> Vec<(VehicleParams, f64, Vec<f64>, Vec<f64>)> {
    (0..11)
        .map(|i| {
            let k = i as f64;
            let vehicle = if i % 2 == 0 { sedan() } else { oversteer() };
            let friction = 0.6 + 0.05 * k;
            let sign = if i % 3 == 0 { -1.0 } else { 1.0 };
            match model {
                Model::Kinematic => (
                    vehicle,
                    friction,
                    vec![3.0 + k, -2.0 + 0.5 * k, 0.3 * k - 1.5],
                    vec![2.0 + 2.0 * k, sign * (0.05 + 0.01 * k), 0.02 * (k - 5.0)],
                ),
                Model::Dynamic | Model::Linear => {
                    // Speeds inside and above the low-speed blend (3 m/s) for `dynamic`.
                    let vx = if model == Model::Dynamic && i < 3 { 1.0 + 0.8 * k } else { 8.0 + 2.5 * k };
                    let steer = sign * (0.02 + 0.004 * k);
                    let (vy, r) = if tire == TireModel::Fiala {
                        // A steady-ish turn in the direction of the steer: slips keep their sign.
                        (-sign * 0.02 * vx / 10.0, sign * 0.6 * vx * steer.abs() / 2.68)
                    } else {
                        (0.1 * sign * (k - 4.0) / 4.0, 0.05 * (k - 6.0))
                    };
                    (vehicle, friction, vec![10.0 * k, -3.0 + k, 0.4 * k - 2.0, vy, r], vec![vx, steer])
                }
            }
        })
        .collect()
}

fn jacobians(model: Model, rows: &[(VehicleParams, f64, Vec<f64>, Vec<f64>)], opts: &SimulateOptions) -> StepJacobians {
    let vehicles: Vec<VehicleParams> = rows.iter().map(|r| r.0).collect();
    let friction: Vec<f64> = rows.iter().map(|r| r.1).collect();
    let x: Vec<f64> = rows.iter().flat_map(|r| r.2.clone()).collect();
    let u: Vec<f64> = rows.iter().flat_map(|r| r.3.clone()).collect();
    step_jacobians(model, &Batch { x: &x, u: &u, vehicles: &vehicles, friction: &friction }, opts).unwrap()
}

/// One period of `simulate`, with parameter `k` of [`PARAM_NAMES`] moved by `dp`.
fn simulate_one(
    model: Model,
    p: &VehicleParams,
    friction: f64,
    x: &[f64],
    u: &[f64],
    opts: &SimulateOptions,
) -> Vec<f64> {
    let out = simulate(model, p, x, u, &SimulateOptions { friction, ..*opts }).unwrap();
    out[x.len()..].to_vec()
}

fn with_param(p: &VehicleParams, friction: f64, k: usize, dp: f64) -> (VehicleParams, f64) {
    let mut q = *p;
    let mut f = friction;
    match PARAM_NAMES[k] {
        "mass_kg" => q.mass_kg += dp,
        "yaw_inertia_kgm2" => q.yaw_inertia_kgm2 += dp,
        "c_alpha_front_n_per_rad" => q.c_alpha_front_n_per_rad += dp,
        "c_alpha_rear_n_per_rad" => q.c_alpha_rear_n_per_rad += dp,
        "friction" => f += dp,
        other => panic!("unknown parameter {other}"),
    }
    (q, f)
}

/// Central difference of `f` at `v` with a relative step h ∝ max(|v|, 1), and the
/// round-off it carries: a few ulp of each output over 2h.
fn central(v: f64, f: impl Fn(f64) -> Vec<f64>) -> (Vec<f64>, Vec<f64>) {
    let h = 1e-6 * v.abs().max(1.0);
    let (plus, minus) = (f(v + h), f(v - h));
    let fd = plus.iter().zip(&minus).map(|(a, b)| (a - b) / (2.0 * h)).collect();
    let noise = plus.iter().map(|a| 8.0 * f64::EPSILON * a.abs().max(1e-300) / (2.0 * h)).collect();
    (fd, noise)
}

/// Largest error of `exact` against the finite difference `(fd, noise)`, less that
/// difference's round-off, relative to the larger of 1e-3 and the column's largest entry
/// (so that tiny entries beside large ones are judged on the scale of the column).
fn column_error(exact: &[f64], (fd, noise): &(Vec<f64>, Vec<f64>)) -> f64 {
    let scale = fd.iter().fold(1e-3_f64, |m, v| m.max(v.abs()));
    exact.iter().zip(fd).zip(noise).map(|((a, b), n)| ((a - b).abs() - n).max(0.0) / scale).fold(0.0, f64::max)
}

fn check_against_finite_differences(model: Model, tire: TireModel, integrator: Integrator, substeps: u32) {
    let opts = options(0.05, integrator, substeps, tire, 1.0);
    let rows = rows(model, tire);
    let j = jacobians(model, &rows, &opts);
    let (ns, ni) = (j.n_states, j.n_inputs);
    let mut worst = 0.0_f64;
    for (i, (p, friction, x, u)) in rows.iter().enumerate() {
        let base = simulate_one(model, p, *friction, x, u, &opts);
        for r in 0..ns {
            assert_eq!(
                j.x_next[i * ns + r].to_bits(),
                base[r].to_bits(),
                "{model:?} {tire:?} {integrator:?}: x_next[{i}, {r}] is not simulate's"
            );
        }
        let row_of = |d: &[f64], cols: usize, c: usize| (0..ns).map(|r| d[(i * ns + r) * cols + c]).collect::<Vec<_>>();
        for c in 0..ns {
            let fd = central(x[c], |v| {
                let mut xs = x.clone();
                xs[c] = v;
                simulate_one(model, p, *friction, &xs, u, &opts)
            });
            let e = column_error(&row_of(&j.dx, ns, c), &fd);
            assert!(e < 1e-6, "{model:?} {tire:?} {integrator:?} row {i}: dx[:, {c}] off by {e:e}");
            worst = worst.max(e);
        }
        for c in 0..ni {
            let fd = central(u[c], |v| {
                let mut us = u.clone();
                us[c] = v;
                simulate_one(model, p, *friction, x, &us, &opts)
            });
            let e = column_error(&row_of(&j.du, ni, c), &fd);
            assert!(e < 1e-6, "{model:?} {tire:?} {integrator:?} row {i}: du[:, {c}] off by {e:e}");
            worst = worst.max(e);
        }
        for (k, name) in PARAM_NAMES.iter().enumerate() {
            let value = with_param(p, *friction, k, 0.0);
            let v0 = if *name == "friction" { value.1 } else { p.fields().iter().find(|f| f.0 == *name).unwrap().1 };
            let fd = central(v0, |v| {
                let (q, f) = with_param(p, *friction, k, v - v0);
                simulate_one(model, &q, f, x, u, &opts)
            });
            let exact: Vec<f64> = (0..ns).map(|r| j.dparams[k][i * ns + r]).collect();
            let e = column_error(&exact, &fd);
            assert!(e < 1e-6, "{model:?} {tire:?} {integrator:?} row {i}: d/d{name} off by {e:e}: {exact:?} vs {fd:?}");
            worst = worst.max(e);
        }
    }
    eprintln!("{model:?} {tire:?} {integrator:?} substeps {substeps}: worst relative error {worst:e}");
}

#[test]
fn kinematic_matches_finite_differences() {
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        check_against_finite_differences(Model::Kinematic, TireModel::Linear, integrator, 1);
    }
    check_against_finite_differences(Model::Kinematic, TireModel::Linear, Integrator::Rk4, 3);
}

#[test]
fn linear_model_matches_finite_differences() {
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        check_against_finite_differences(Model::Linear, TireModel::Linear, integrator, 1);
    }
    check_against_finite_differences(Model::Linear, TireModel::Linear, Integrator::Rk4, 3);
}

#[test]
fn dynamic_model_matches_finite_differences_with_both_tires() {
    for tire in [TireModel::Linear, TireModel::Fiala] {
        for integrator in [Integrator::Euler, Integrator::Rk4] {
            check_against_finite_differences(Model::Dynamic, tire, integrator, 1);
        }
        check_against_finite_differences(Model::Dynamic, tire, Integrator::Rk4, 4);
    }
}

/// Both axles fully sliding: the forces are μ·Fz, whatever the slip, so the lateral
/// states' derivatives with respect to Vy and r come from the centripetal term alone,
/// and the derivative with respect to μ is that of the saturated forces.
#[test]
fn fully_sliding_fiala_matches_finite_differences() {
    let opts = options(0.02, Integrator::Rk4, 2, TireModel::Fiala, 1.0);
    let p = sedan();
    let (x, u) = (vec![0.0, 0.0, 0.1, -4.0, 0.8], vec![20.0, 0.3]);
    let j = jacobians(Model::Dynamic, &[(p, 0.5, x.clone(), u.clone())], &opts);
    for c in 0..5 {
        let fd = central(x[c], |v| {
            let mut xs = x.clone();
            xs[c] = v;
            simulate_one(Model::Dynamic, &p, 0.5, &xs, &u, &opts)
        });
        let exact: Vec<f64> = (0..5).map(|r| j.dx[r * 5 + c]).collect();
        assert!(column_error(&exact, &fd) < 1e-6, "dx[:, {c}]: {exact:?} vs {fd:?}");
    }
    // Sliding: the steer no longer moves the lateral states.
    assert_eq!(j.du[3 * 2 + 1], 0.0);
    assert_eq!(j.du[4 * 2 + 1], 0.0);
    let fd = central(0.5, |f| simulate_one(Model::Dynamic, &p, f, &x, &u, &opts));
    let exact: Vec<f64> = (0..5).map(|r| j.dparams[4][r]).collect();
    assert!(column_error(&exact, &fd) < 1e-6, "d/dμ: {exact:?} vs {fd:?}");
}

/// At the steering limit the clipped steer is flat: its derivative is 0 there (one-sided,
/// from the clipped side), and the full derivative just inside.
#[test]
fn steer_derivative_at_the_clip_is_one_sided() {
    let opts = options(0.05, Integrator::Rk4, 1, TireModel::Linear, 1.0);
    let p = sedan();
    let x = vec![0.0, 0.0, 0.0, 0.0, 0.0];
    let at = jacobians(Model::Dynamic, &[(p, 1.0, x.clone(), vec![15.0, p.max_steer_rad])], &opts);
    let inside = jacobians(Model::Dynamic, &[(p, 1.0, x.clone(), vec![15.0, p.max_steer_rad - 1e-9])], &opts);
    let beyond = jacobians(Model::Dynamic, &[(p, 1.0, x, vec![15.0, p.max_steer_rad + 0.1])], &opts);
    for r in 0..5 {
        assert_eq!(at.du[r * 2 + 1], 0.0);
        assert_eq!(beyond.du[r * 2 + 1], 0.0);
    }
    assert!(inside.du[4 * 2 + 1] > 1.0, "inside the limit the steer turns the car: {:?}", inside.du);
}

/// `step` is `simulate`'s one period for every row, bit for bit, on every SIMD lane.
#[test]
fn step_has_the_bits_of_simulate() {
    for model in [Model::Kinematic, Model::Dynamic, Model::Linear] {
        let tires: &[TireModel] =
            if model == Model::Dynamic { &[TireModel::Linear, TireModel::Fiala] } else { &[TireModel::Linear] };
        for &tire in tires {
            let opts = options(0.05, Integrator::Rk4, 2, tire, 1.0);
            let rows = rows(model, tire);
            let vehicles: Vec<VehicleParams> = rows.iter().map(|r| r.0).collect();
            let friction: Vec<f64> = rows.iter().map(|r| r.1).collect();
            let x: Vec<f64> = rows.iter().flat_map(|r| r.2.clone()).collect();
            let u: Vec<f64> = rows.iter().flat_map(|r| r.3.clone()).collect();
            let batch = Batch { x: &x, u: &u, vehicles: &vehicles, friction: &friction };
            let next = step(model, &batch, &opts).unwrap();
            let ns = model.state_names().len();
            for (i, (p, f, x, u)) in rows.iter().enumerate() {
                let base = simulate_one(model, p, *f, x, u, &opts);
                let got: Vec<u64> = next[i * ns..(i + 1) * ns].iter().map(|v| v.to_bits()).collect();
                let want: Vec<u64> = base.iter().map(|v| v.to_bits()).collect();
                assert_eq!(got, want, "{model:?} {tire:?} row {i}");
            }
        }
    }
}

#[test]
fn bad_batches_are_rejected_with_the_row() {
    let opts = SimulateOptions::new(0.05);
    let p = sedan();
    let mut bad = p;
    bad.mass_kg = -1.0;
    let x = [0.0; 10];
    let u = [10.0, 0.0, 10.0, 0.0];
    let vehicles = [p, bad];
    let err = step_jacobians(Model::Dynamic, &Batch { x: &x, u: &u, vehicles: &vehicles, friction: &[1.0] }, &opts)
        .unwrap_err();
    assert!(matches!(err, SimulateError::InRow { what: "vehicle", row: 1, .. }), "{err:?}");
    assert!(err.to_string().contains("mass_kg") && err.to_string().contains("-1"), "{err}");
    let err =
        step(Model::Dynamic, &Batch { x: &x, u: &u, vehicles: &[p], friction: &[1.0, f64::NAN] }, &opts).unwrap_err();
    assert!(matches!(err, SimulateError::InRow { what: "friction", row: 1, .. }), "{err:?}");
    let err = step(Model::Dynamic, &Batch { x: &x, u: &u[..3], vehicles: &[p], friction: &[1.0] }, &opts).unwrap_err();
    assert!(matches!(err, SimulateError::Shape { what: "u", .. }), "{err:?}");
    let mut xn = x;
    xn[7] = f64::NAN;
    let err = step(Model::Dynamic, &Batch { x: &xn, u: &u, vehicles: &[p], friction: &[1.0] }, &opts).unwrap_err();
    assert!(matches!(err, SimulateError::BadElement { what: "x", row: 1, col: 2, .. }), "{err:?}");
    let err = step(Model::Linear, &Batch { x: &x, u: &[10.0, 0.0, 0.0, 0.0], vehicles: &[p], friction: &[1.0] }, &opts)
        .unwrap_err();
    assert!(matches!(err, SimulateError::BadElement { what: "u", row: 1, col: 0, .. }), "{err:?}");
    let fiala = SimulateOptions { tire: TireModel::Fiala, ..opts };
    let err = step(Model::Linear, &Batch { x: &x, u: &u, vehicles: &[p], friction: &[1.0] }, &fiala).unwrap_err();
    assert!(err.to_string().contains("tire"), "{err}");
    let empty = step_jacobians(Model::Dynamic, &Batch { x: &[], u: &[], vehicles: &[p], friction: &[1.0] }, &opts);
    assert_eq!(empty.unwrap().n, 0);
}
