//! The lateral tire laws against `docs/equations.md` §6: the Fiala brush model's slope,
//! bound, sliding limit and symmetry, its agreement with the textbook cubic, the static
//! axle loads, the linear tire's `friction` factor, and the bound on a vehicle's lateral
//! acceleration that the friction limit implies.

use crate::common::{G_MPS2, hold, options, oversteer, run, sedan};
use carpool_dynamics::simulate::Model;
use carpool_dynamics::tire::{fiala_force_n, fiala_sliding_tan, lateral_force_n, static_axle_loads_n};
use carpool_dynamics::{Integrator, TireModel};

/// A sedan front axle on a wet road: Cα = 160 kN/rad, Fz = 9.1 kN, μ = 0.6, so the axle
/// slides fully from tan α = 3μFz/Cα ≈ 0.10 (about 5.9°).
const C: f64 = 160_000.0;
const FZ: f64 = 9_100.0;
const MU: f64 = 0.6;

fn fiala(alpha_rad: f64) -> f64 {
    fiala_force_n(alpha_rad, C, FZ, MU)
}

/// dFy/dα = Cα at α = 0. The quadratic term −Cα²/(3μFz)·|t|·t is odd too, so no
/// difference quotient cancels it: F(ε)/ε = Cα·(1 − ε/t_sl + O((ε/t_sl)²)). The
/// normalized form computes 1 − (1 − z)³ with z = ε/t_sl, which rounds to about
/// 1e-16/z relative; at ε from 1e-6 to 1e-4 rad both that and the O(ε²) term stay far
/// below the first-order term the test checks.
#[test]
fn fiala_slope_at_zero_slip_is_the_cornering_stiffness() {
    let t_sl = fiala_sliding_tan(C, FZ, MU);
    for eps in [1e-6, 1e-5, 1e-4] {
        let quotient = fiala(eps) / eps / C;
        let expected = 1.0 - eps / t_sl;
        let tol = 2.0 * (eps / t_sl).powi(2) + 1e-15 * t_sl / eps;
        assert!((quotient - expected).abs() < tol, "ε = {eps}: F(ε)/(Cα·ε) = {quotient}, expected {expected}");
    }
}

/// |Fy| ≤ μ·Fz at every slip angle, up to and past 90°; exactly, since the force is
/// μFz·(1 − w³) with w in [0, 1].
#[test]
fn fiala_force_never_exceeds_the_grip() {
    let grip = MU * FZ;
    for i in -30_000..=30_000 {
        let alpha = i as f64 * 1e-4;
        let f = fiala(alpha);
        assert!(f.abs() <= grip, "α = {alpha}: |Fy| = {} > μFz = {grip}", f.abs());
        assert!(f.is_finite());
    }
}

/// At the sliding angle α_sl = atan(3μFz/Cα) the force reaches μ·Fz, and stays there
/// beyond. Below it the shortfall is μFz·(1 − z)³ with 1 − z ∝ (α_sl − α): it vanishes
/// to third order, so the force meets the plateau with zero slope (and zero curvature).
/// Hence halving the distance to α_sl divides the shortfall by 8, to within the O(η)
/// change of dz/dα over the interval (under 2 % at η = 1 mrad).
#[test]
fn fiala_reaches_the_grip_at_the_sliding_angle_with_zero_slope() {
    let grip = MU * FZ;
    let t_sl = fiala_sliding_tan(C, FZ, MU);
    assert!((t_sl - 3.0 * MU * FZ / C).abs() < 1e-15);
    let alpha_sl = t_sl.atan();
    assert!((fiala(alpha_sl) - grip).abs() < 1e-12 * grip);
    for alpha in [alpha_sl + 1e-9, alpha_sl + 0.1, 1.0, 1.5, 1.6, 3.0] {
        assert_eq!(fiala(alpha), grip, "α = {alpha} beyond sliding");
        assert_eq!(fiala(-alpha), -grip);
    }
    let shortfall = |eta: f64| grip - fiala(alpha_sl - eta);
    let (s1, s2) = (shortfall(1e-3), shortfall(5e-4));
    assert!(s1 > 0.0 && s2 > 0.0);
    let ratio = s1 / s2;
    assert!((ratio - 8.0).abs() < 0.16, "shortfall ratio {ratio} (shortfalls {s1:e}, {s2:e})");
    // The one-sided slope just below α_sl is tiny against Cα.
    assert!(s1 / 1e-3 < 1e-4 * C, "slope below the sliding angle {}", s1 / 1e-3);
}

/// Fy is odd in α, exactly (the magnitude is computed from |tan α|).
#[test]
fn fiala_force_is_odd() {
    for i in 0..=2000 {
        let alpha = i as f64 * 1e-3;
        assert_eq!(fiala(-alpha), -fiala(alpha), "α = {alpha}");
    }
}

/// The normalized form μFz·(1 − (1 − min(z, 1))³)·sign(t) is Fiala's cubic
/// Cα·t − Cα²/(3μFz)·|t|·t + Cα³/(27μ²Fz²)·t³ below the sliding angle. The two differ by
/// rounding only: a few ulps of the terms, which are at most 3μFz, so 1e-12·μFz.
#[test]
fn fiala_normalized_form_equals_the_textbook_cubic() {
    let (grip, t_sl) = (MU * FZ, fiala_sliding_tan(C, FZ, MU));
    for i in -999..=999 {
        let t = t_sl * i as f64 / 1000.0;
        let cubic = C * t - C * C / (3.0 * grip) * t.abs() * t + C.powi(3) / (27.0 * grip * grip) * t.powi(3);
        let f = fiala(t.atan());
        assert!((f - cubic).abs() < 1e-12 * grip, "tan α = {t}: {f} vs cubic {cubic}");
    }
}

/// Below the limit the Fiala tire is the linear one to first order: Fy/(Cα·α) → 1, with
/// the gap −|t|/t_sl + O(α²) from the quadratic term.
#[test]
fn fiala_matches_the_linear_tire_at_small_slip() {
    let t_sl = fiala_sliding_tan(C, FZ, MU);
    for alpha in [1e-5, 1e-4, 1e-3] {
        let ratio = fiala(alpha) / lateral_force_n(TireModel::Linear, alpha, C, FZ, 1.0);
        let expected = 1.0 - alpha / t_sl;
        let tol = 2.0 * (alpha / t_sl).powi(2) + 1e-15 * t_sl / alpha;
        assert!((ratio - expected).abs() < tol, "α = {alpha}: ratio {ratio}");
    }
}

/// For the linear tire `friction` is a stiffness factor: Fy = friction·Cα·α, with no
/// limit and no use of the load.
#[test]
fn linear_tire_friction_scales_the_stiffness() {
    for (alpha, friction) in [(0.01, 1.0), (0.3, 0.5), (-0.2, 1.3)] {
        let f = lateral_force_n(TireModel::Linear, alpha, C, FZ, friction);
        assert!((f - friction * C * alpha).abs() < 1e-9, "α = {alpha}, friction {friction}: {f}");
        assert_eq!(f, lateral_force_n(TireModel::Linear, alpha, C, 1.0, friction));
    }
    assert_eq!(lateral_force_n(TireModel::Fiala, 0.3, C, FZ, MU), fiala(0.3));
}

/// The static loads carry the weight and balance about the CG: Fzf + Fzr = m·g and
/// lf·Fzf = lr·Fzr.
#[test]
fn static_axle_loads_carry_the_weight_and_balance_about_the_cg() {
    for p in [sedan(), oversteer()] {
        let (front, rear) = static_axle_loads_n(&p);
        let weight = p.mass_kg * G_MPS2;
        assert!((front + rear - weight).abs() < 1e-9 * weight);
        assert!((p.lf_m * front - p.lr_m * rear).abs() < 1e-9 * weight);
    }
}

/// The friction limit in the vehicle (§6). The lateral acceleration a_y = V̇y + Vx·r is
/// (Fyf + Fyr)/m, at most μ·g; over one period ∫a_y = ΔVy + Vx·Δψ exactly (ψ̇ = r), and
/// RK4 forms both increments from the same stages with positive weights, so per period
/// ΔVy + Vx·Δψ ≤ μ·g·dt holds to rounding, whatever the transient. Below the limit
/// (0.03 rad at 20 m/s, μ = 0.5) the sedan settles in a steady turn under μ·g. Far past
/// it (0.15 rad, where the linear tire with the same stiffness turns at about 3·μ·g) both
/// axles slide: a_y = μ·g exactly, their moments about the CG cancel (lf·μFzf = lr·μFzr
/// for static loads) so r stops changing, and with Vx held Vy grows without bound: there
/// is no steady turn, the car slides out of it.
#[test]
fn fiala_tires_bound_the_lateral_acceleration_by_mu_g() {
    let (vx, mu, dt) = (20.0, 0.5, 0.025);
    let mu_g = mu * G_MPS2;
    let drive = |p: &carpool_dynamics::VehicleParams, tire, delta| {
        run(Model::Dynamic, p, &[0.0; 5], &hold(&[vx, delta], 400), &options(dt, Integrator::Rk4, 4, tire, mu))
    };
    // Per period: the mean lateral acceleration, (ΔVy + Vx·Δψ)/dt.
    let a_y = |a: &[f64], b: &[f64]| ((b[3] - a[3]) + vx * (b[2] - a[2])) / dt;
    for p in [sedan(), oversteer()] {
        for delta in [0.01, 0.03, 0.15] {
            let states = drive(&p, TireModel::Fiala, delta);
            for (k, w) in states.windows(2).enumerate() {
                let a = a_y(&w[0], &w[1]);
                assert!(a <= mu_g * (1.0 + 1e-9), "δ = {delta}, period {k}: a_y = {a} > μg = {mu_g}");
            }
        }
    }
    // Below the limit: a steady turn (r no longer changes) under μ·g.
    let below = drive(&sedan(), TireModel::Fiala, 0.03);
    let (a, b) = (&below[398], &below[399]);
    assert!((b[4] - a[4]).abs() < 1e-9 && (b[3] - a[3]).abs() < 1e-9, "not steady: {a:?} → {b:?}");
    assert!(vx * b[4] < 0.8 * mu_g && vx * b[4] > 0.5 * mu_g, "steady Vx·r = {}", vx * b[4]);
    // Far past it: both axles slide.
    let past = drive(&sedan(), TireModel::Fiala, 0.15);
    for w in past[300..].windows(2) {
        assert!((a_y(&w[0], &w[1]) - mu_g).abs() < 1e-9 * mu_g, "a_y = {} at full sliding", a_y(&w[0], &w[1]));
        assert!((w[1][4] - w[0][4]).abs() < 1e-12, "r changes at full sliding: {} → {}", w[0][4], w[1][4]);
    }
    // Vy falls at the constant rate μ·g − Vx·r < 0: sliding sideways, faster and faster.
    let rate = (past[400][3] - past[300][3]) / (100.0 * dt);
    assert!((rate - (mu_g - vx * past[400][4])).abs() < 1e-9 * mu_g, "dVy/dt = {rate}");
    assert!(rate < -1.0 && past[400][3] < -0.5 * vx, "Vy = {} after 10 s, falling at {rate} m/s²", past[400][3]);
    // The linear tire (stiffness × μ) has no limit.
    let linear = drive(&sedan(), TireModel::Linear, 0.15);
    assert!(vx * linear[400][4] > 2.0 * mu_g, "linear tire: Vx·r = {}", vx * linear[400][4]);
}
