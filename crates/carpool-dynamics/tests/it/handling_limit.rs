//! Vehicles at the handling limit with the saturating tire (`docs/equations.md` §6): a
//! slow ramp steer at constant speed (after ISO 4138), the limit behaviour of an
//! understeering and an oversteering car, agreement with the linear tire at small slip,
//! and the SIMD lanes' forces bit-equal to the scalar ones. The force curve itself is
//! tested in `tire.rs`.

use carpool_dynamics::dynamic::{Chassis, DynamicState, HeldInput, LowSpeedBlend, Steer, tire_forces_of};
use carpool_dynamics::simulate::{Model, SimulateOptions, simulate};
use carpool_dynamics::tire::{FialaAxle, GRAVITY_MPS2};
use carpool_dynamics::{Integrator, TireModel, VehicleParams, preset};

#[test]
fn lane_group_and_scalar_forces_are_the_same_bits() {
    use carpool_dynamics::{F64x8, LANES, Real};
    let axle = FialaAxle::new(160_000.0, 9_000.0, 0.7);
    let lanes = FialaAxle { grip_n: F64x8::splat(axle.grip_n), inv_slide_tan: F64x8::splat(axle.inv_slide_tan) };
    let mut t = F64x8::splat(0.0);
    let mut den = F64x8::splat(0.0);
    for i in 0..LANES {
        t.set_lane(i, -0.4 + 0.11 * i as f64);
        den.set_lane(i, -0.2 + 0.3 * i as f64);
    }
    let (f, g) = (lanes.force(t), lanes.force_at_ratio(t, den));
    for i in 0..LANES {
        assert_eq!(f.lane(i).to_bits(), axle.force(t.lane(i)).to_bits());
        assert_eq!(g.lane(i).to_bits(), axle.force_at_ratio(t.lane(i), den.lane(i)).to_bits());
    }
}

/// A constant-speed run of the dynamic model under a steering history: states, and per
/// period the true lateral acceleration a_y = V̇y + Vx·r = (Fyf + Fyr)/m and each axle's
/// grip use |Fy|/(μFz).
struct Run {
    states: Vec<DynamicState<f64>>,
    lateral_accel_mps2: Vec<f64>,
    front_use: Vec<f64>,
    rear_use: Vec<f64>,
}

fn run(vehicle: &VehicleParams, speed_mps: f64, steer_rad: &[f64], tire: TireModel, friction: f64, dt_s: f64) -> Run {
    let opts = SimulateOptions {
        dt_s,
        integrator: Integrator::Rk4,
        substeps: 1,
        blend: LowSpeedBlend::DISABLED,
        tire,
        friction,
    };
    let inputs: Vec<f64> = steer_rad.iter().flat_map(|&d| [speed_mps, d]).collect();
    let out = simulate(Model::Dynamic, vehicle, &[0.0; 5], &inputs, &opts).unwrap();
    let mut p = *vehicle;
    if tire == TireModel::Linear {
        p.c_alpha_front_n_per_rad *= friction;
        p.c_alpha_rear_n_per_rad *= friction;
    }
    let chassis = Chassis::with_friction(&p, friction);
    let blend = LowSpeedBlend::DISABLED;
    let mut r = Run { states: Vec::new(), lateral_accel_mps2: Vec::new(), front_use: Vec::new(), rear_use: Vec::new() };
    for (k, row) in out.chunks_exact(5).skip(1).enumerate() {
        let s = DynamicState { x_m: row[0], y_m: row[1], yaw_rad: row[2], vy_mps: row[3], yaw_rate_radps: row[4] };
        let held = HeldInput::new(&chassis, speed_mps, Steer::new(steer_rad[k]), blend.inv_blend_speed(), 20.0);
        let f = tire_forces_of(tire, &chassis, &held, &s);
        r.lateral_accel_mps2.push((f.fy_front_n + f.fy_rear_n) / p.mass_kg);
        r.front_use.push(f.front_utilization);
        r.rear_use.push(f.rear_utilization);
        r.states.push(s);
    }
    r
}

/// A slow steering ramp from 0 to `max_rad` over `duration_s`.
fn ramp(max_rad: f64, duration_s: f64, dt_s: f64) -> Vec<f64> {
    let n = (duration_s / dt_s) as usize;
    (0..n).map(|k| max_rad * k as f64 / (n - 1) as f64).collect()
}

fn sedan() -> VehicleParams {
    preset::load("sedan").unwrap()
}

fn first_at_least(values: &[f64], level: f64) -> Option<usize> {
    values.iter().position(|&v| v >= level)
}

/// ISO 4138-style slow ramp steer at 20 m/s: the saturating tire's lateral acceleration
/// plateaus at μ·g, the linear tire's keeps growing.
#[test]
fn ramp_steer_plateaus_at_mu_g() {
    let dt = 0.01;
    // 0.2 rad over 60 s: the sedan on dry asphalt reaches its limit at about 0.11 rad.
    let steer = ramp(0.2, 60.0, dt);
    let n = steer.len();
    for mu in [1.0, 0.7, 0.4] {
        let fiala = run(&sedan(), 20.0, &steer, TireModel::Fiala, mu, dt);
        let limit = mu * GRAVITY_MPS2;
        let peak = fiala.lateral_accel_mps2.iter().copied().fold(f64::MIN, f64::max);
        assert!(peak <= limit * (1.0 + 1e-9), "a_y peak {peak} above μg {limit}");
        let last_quarter = &fiala.lateral_accel_mps2[3 * n / 4..];
        assert!(last_quarter.iter().all(|&a| a >= 0.99 * limit), "no plateau at μg = {limit}");
    }
    let linear = run(&sedan(), 20.0, &steer, TireModel::Linear, 1.0, dt);
    let a = &linear.lateral_accel_mps2;
    assert!(a[n - 1] > 2.0 * GRAVITY_MPS2, "linear tire a_y {} should pass the grip limit", a[n - 1]);
    assert!(a[n - 1] > a[3 * n / 4] * 1.25, "linear tire a_y should keep growing");
}

/// The sedan understeers (K > 0): past the limit its front axle saturates first, the yaw
/// rate stays at μg/V and the sideslip small, and it runs wide of the steered path.
#[test]
fn understeering_car_past_the_limit_runs_wide() {
    let v = sedan();
    assert!(v.understeer_gradient() > 0.0);
    let dt = 0.01;
    let steer = ramp(0.15, 60.0, dt);
    let speed = 20.0;
    for mu in [1.0, 0.5] {
        let r = run(&v, speed, &steer, TireModel::Fiala, mu, dt);
        let front = first_at_least(&r.front_use, 0.999).expect("front never saturates");
        let rear = first_at_least(&r.rear_use, 0.999).unwrap_or(usize::MAX);
        assert!(front < rear, "front saturated at {front}, rear at {rear}");
        let yaw_rate_limit = mu * GRAVITY_MPS2 / speed;
        let last = r.states.last().unwrap();
        assert!(
            last.yaw_rate_radps <= 1.05 * yaw_rate_limit,
            "yaw rate {} vs μg/V {yaw_rate_limit}",
            last.yaw_rate_radps
        );
        let max_slip_deg = r.states.iter().map(|s| (s.vy_mps / speed).atan().abs().to_degrees()).fold(0.0, f64::max);
        assert!(max_slip_deg < 15.0, "sideslip {max_slip_deg}° is a spin, not understeer");
        // The path's curvature is far below the one the steering asks for.
        let kinematic_curvature = steer[steer.len() - 1].tan() / v.wheelbase_m();
        assert!(last.yaw_rate_radps / speed < 0.6 * kinematic_curvature, "does not run wide");
    }
}

/// Moving the CG behind the middle makes the car oversteer (K < 0): past the limit the
/// rear axle slides and the car spins (sideslip beyond 40°) where the sedan stays below 15°.
#[test]
fn oversteering_car_past_the_limit_spins() {
    let mut v = sedan();
    (v.lf_m, v.lr_m) = (v.lr_m, v.lf_m);
    assert!(v.understeer_gradient() < 0.0);
    let dt = 0.01;
    let steer = ramp(0.15, 60.0, dt);
    for mu in [1.0, 0.5] {
        let r = run(&v, 20.0, &steer, TireModel::Fiala, mu, dt);
        assert!(first_at_least(&r.rear_use, 0.999).is_some(), "rear never slides");
        let last = r.states.last().unwrap();
        let slip_deg = (last.vy_mps / 20.0).atan().abs().to_degrees();
        assert!(slip_deg > 40.0, "sideslip only {slip_deg}°: no spin");
    }
}

/// At small slip (a 0.2° step steer at 20 m/s, a_y ≈ 0.4 m/s²) the saturating tire is
/// the linear one.
#[test]
fn at_small_slip_fiala_agrees_with_linear() {
    let dt = 0.01;
    let steer = vec![0.2f64.to_radians(); 500];
    for mu in [1.0, 0.5] {
        let lin = run(&sedan(), 20.0, &steer, TireModel::Linear, 1.0, dt);
        let fia = run(&sedan(), 20.0, &steer, TireModel::Fiala, mu, dt);
        let peak_use = fia.front_use.iter().chain(&fia.rear_use).copied().fold(0.0, f64::max);
        assert!(peak_use < 0.2 / mu, "not a small slip: use {peak_use}");
        let r_ss = lin.states.last().unwrap().yaw_rate_radps;
        for (a, b) in lin.states.iter().zip(&fia.states) {
            // Fiala's force is Cα·t·(1 − z + z²/3): a relative deficit of about z ≈ use/3.
            let tol = peak_use * r_ss.abs();
            assert!(
                (a.yaw_rate_radps - b.yaw_rate_radps).abs() < tol,
                "r {} vs {}",
                a.yaw_rate_radps,
                b.yaw_rate_radps
            );
        }
        let (a, b) = (lin.states.last().unwrap(), fia.states.last().unwrap());
        assert!((a.y_m - b.y_m).abs() < peak_use * a.y_m.abs(), "Y {} vs {}", a.y_m, b.y_m);
    }
}
