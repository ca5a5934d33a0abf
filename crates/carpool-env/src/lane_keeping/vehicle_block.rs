//! Eight vehicles' physics as structure of arrays, and their integration over one
//! control period: the part of a step that runs on SIMD lanes.

use carpool_dynamics::dynamic::{
    Chassis, DynamicState, FialaTire, HeldDynamics, HeldInput, LinearTire, Steer, TireLaw,
};
use carpool_dynamics::math::SinCos;
use carpool_dynamics::{F64x8, Integrator, Real, TireModel, VehicleParams};

/// The physics state of [`carpool_dynamics::LANES`] vehicles.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub struct VehicleBlock {
    /// Pose, lateral velocity and yaw rate.
    pub state: DynamicState<F64x8>,
    /// Longitudinal speed Vx, m/s.
    pub vx_mps: F64x8,
    /// Road-wheel steering angle held over the period, rad.
    pub steer_rad: F64x8,
    /// Longitudinal acceleration held over the period, m/s².
    pub accel_mps2: F64x8,
    /// Vehicle constants.
    pub chassis: Chassis<F64x8>,
}

impl VehicleBlock {
    /// Every lane parked at the origin with `vehicle`'s constants: finite forever.
    pub fn parked(vehicle: &VehicleParams) -> Self {
        let z = F64x8::splat(0.0);
        Self {
            state: DynamicState { x_m: z, y_m: z, yaw_rad: z, vy_mps: z, yaw_rate_radps: z },
            vx_mps: z,
            steer_rad: z,
            accel_mps2: z,
            chassis: Chassis::new(vehicle).splat(),
        }
    }

    /// Sets lane `i`'s vehicle constants, with tire–road friction coefficient `friction`
    /// (read by the saturating tire only).
    pub fn set_chassis(&mut self, i: usize, vehicle: &VehicleParams, friction: f64) {
        let c = Chassis::with_friction(vehicle, friction);
        let t = &mut self.chassis;
        t.lf_m.set_lane(i, c.lf_m);
        t.lr_m.set_lane(i, c.lr_m);
        t.c_front.set_lane(i, c.c_front);
        t.c_rear.set_lane(i, c.c_rear);
        t.inv_mass.set_lane(i, c.inv_mass);
        t.inv_yaw_inertia.set_lane(i, c.inv_yaw_inertia);
        t.inv_wheelbase.set_lane(i, c.inv_wheelbase);
        t.front_grip.grip_n.set_lane(i, c.front_grip.grip_n);
        t.front_grip.inv_slide_tan.set_lane(i, c.front_grip.inv_slide_tan);
        t.rear_grip.grip_n.set_lane(i, c.rear_grip.grip_n);
        t.rear_grip.inv_slide_tan.set_lane(i, c.rear_grip.inv_slide_tan);
    }

    /// Lane `i`'s vehicle constants.
    pub fn lane_chassis(&self, i: usize) -> Chassis<f64> {
        let t = &self.chassis;
        Chassis {
            lf_m: t.lf_m.lane(i),
            lr_m: t.lr_m.lane(i),
            c_front: t.c_front.lane(i),
            c_rear: t.c_rear.lane(i),
            inv_mass: t.inv_mass.lane(i),
            inv_yaw_inertia: t.inv_yaw_inertia.lane(i),
            inv_wheelbase: t.inv_wheelbase.lane(i),
            front_grip: carpool_dynamics::tire::FialaAxle {
                grip_n: t.front_grip.grip_n.lane(i),
                inv_slide_tan: t.front_grip.inv_slide_tan.lane(i),
            },
            rear_grip: carpool_dynamics::tire::FialaAxle {
                grip_n: t.rear_grip.grip_n.lane(i),
                inv_slide_tan: t.rear_grip.inv_slide_tan.lane(i),
            },
        }
    }

    /// Lane `i`'s dynamic state.
    pub fn lane_state(&self, i: usize) -> DynamicState<f64> {
        let s = &self.state;
        DynamicState {
            x_m: s.x_m.lane(i),
            y_m: s.y_m.lane(i),
            yaw_rad: s.yaw_rad.lane(i),
            vy_mps: s.vy_mps.lane(i),
            yaw_rate_radps: s.yaw_rate_radps.lane(i),
        }
    }

    /// Sets lane `i`'s dynamic state.
    pub fn set_lane_state(&mut self, i: usize, v: &DynamicState<f64>) {
        let s = &mut self.state;
        s.x_m.set_lane(i, v.x_m);
        s.y_m.set_lane(i, v.y_m);
        s.yaw_rad.set_lane(i, v.yaw_rad);
        s.vy_mps.set_lane(i, v.vy_mps);
        s.yaw_rate_radps.set_lane(i, v.yaw_rate_radps);
    }
}

/// How one control period is integrated (the same for every env of a task).
#[derive(Debug, Clone, Copy)]
pub struct PeriodIntegrator {
    /// Scheme of each sub-step.
    pub integrator: Integrator,
    /// Sub-steps per period.
    pub substeps: u32,
    /// Sub-step length, s.
    pub h_s: f64,
    /// 1/blend speed (see `LowSpeedBlend`).
    pub inv_blend_speed: f64,
    /// 1/relaxation time of the low-speed blend.
    pub inv_relaxation: f64,
    /// Speed cap, m/s.
    pub max_speed_mps: f64,
    /// Tire model of every vehicle.
    pub tire: TireModel,
}

impl PeriodIntegrator {
    /// Advances every lane of `b` by one period: steering and acceleration are held,
    /// Vx changes between sub-steps (clamped to [0, max speed]); tiny lateral states are
    /// flushed to zero at the end ([`DynamicState::flush_tiny`]).
    #[inline(always)]
    pub fn advance(&self, b: &mut VehicleBlock) {
        match self.tire {
            TireModel::Linear => self.advance_with(LinearTire, b),
            TireModel::Fiala => self.advance_with(FialaTire, b),
        }
    }

    /// [`PeriodIntegrator::advance`] with tire law `tire`.
    #[inline(always)]
    fn advance_with<L: TireLaw>(&self, tire: L, b: &mut VehicleBlock) {
        let (state, vx) = self.period(tire, &b.chassis, b.state, b.vx_mps, b.steer_rad, b.accel_mps2);
        b.state = state.flush_tiny();
        b.vx_mps = vx;
    }

    /// One period of vehicles of type `T` (a lane group, one vehicle, or dual numbers for
    /// the derivatives of the period) with tire law `tire`: `steer_rad` and `accel_mps2`
    /// held, Vx changing between sub-steps (clamped to [0, max speed]). Returns the state
    /// and Vx after the period, before [`PeriodIntegrator::advance`] flushes tiny lateral
    /// states (a flush would zero the derivatives at a state at rest). The code of every
    /// env's step, and of the MPC's prediction (`crate::controllers::Mpc`).
    #[inline(always)]
    pub fn period<T: Real, L: TireLaw>(
        &self,
        tire: L,
        chassis: &Chassis<T>,
        mut state: DynamicState<T>,
        mut vx: T,
        steer_rad: T,
        accel_mps2: T,
    ) -> (DynamicState<T>, T) {
        let h = T::splat(self.h_s);
        let (ib, ir) = (T::splat(self.inv_blend_speed), T::splat(self.inv_relaxation));
        let (zero, vmax) = (T::splat(0.0), T::splat(self.max_speed_mps));
        let steer = Steer::new(steer_rad);
        let mut heading = SinCos::of(state.yaw_rad);
        for _ in 0..self.substeps {
            let held = HeldInput::new(chassis, vx, steer, ib, ir);
            (state, heading) = HeldDynamics { chassis, input: &held, tire }.step(self.integrator, state, heading, h);
            vx = (vx + accel_mps2 * h).clamp(zero, vmax);
        }
        (state, vx)
    }
}

#[cfg(test)]
mod tests {
    use carpool_dynamics::preset;

    use super::*;

    /// Vehicles with no steering decay to exactly zero, never through subnormal numbers.
    #[test]
    fn unsteered_vehicles_decay_to_exact_zero() {
        let vehicle = preset::load("sedan").unwrap();
        let mut b = VehicleBlock::parked(&vehicle);
        for i in 0..carpool_dynamics::LANES {
            b.set_lane_state(
                i,
                &DynamicState {
                    x_m: 0.0,
                    y_m: 0.0,
                    yaw_rad: 1e-3 * i as f64,
                    vy_mps: 0.1,
                    yaw_rate_radps: 0.05 * i as f64,
                },
            );
        }
        b.vx_mps = F64x8::splat(20.0);
        let period = PeriodIntegrator {
            integrator: Integrator::Rk4,
            substeps: 5,
            h_s: 0.01,
            inv_blend_speed: 1.0 / 3.0,
            inv_relaxation: 20.0,
            max_speed_mps: 40.0,
            tire: TireModel::Linear,
        };
        for _ in 0..4000 {
            period.advance(&mut b);
            for v in [b.state.vy_mps, b.state.yaw_rate_radps] {
                assert!(v.0.iter().all(|x| !x.is_subnormal()), "subnormal lateral state {v:?}");
            }
        }
        for v in [b.state.vy_mps, b.state.yaw_rate_radps] {
            assert_eq!(v, F64x8::splat(0.0));
        }
    }
}
