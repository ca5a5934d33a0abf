//! The lane-keeping step of one block of envs, compiled once per SIMD level here, in
//! the task's crate: [`BlockTask::step_block`](crate::block_task::BlockTask::step_block)
//! of [`LaneKeeping`] runs [`StepKernel`] at the engine's level, so that the crates which
//! run the engine (the CLI, the Python module, the shared-memory server, tests) call this
//! code instead of each compiling a copy of it.

use carpool_dynamics::simd::SimdKernel;
use carpool_dynamics::{F64x8, LANES, Mask8, Real};

use super::lane_block::LaneBlock;
use super::observation::{STATUS_NUMERICAL_FAILURE, STATUS_OFF_LANE, STATUS_ROAD_END};
use super::reward::{StepOutcome, TERM_NAMES};
use super::vehicle_block::{PeriodIntegrator, VehicleBlock};
use super::{ABSURD_VY_MPS, ABSURD_YAW_RATE_RADPS, FixedObs, LaneKeeping, LaneState, RoadPoint};
use crate::block_task::BlockOut;
use crate::rng::EnvRng;
use crate::road::{Road, RoadExtent, project_lanes, wrap_angle};

/// One block's step: [`LaneKeeping::step_lanes`] with its arguments.
pub(super) struct StepKernel<'a> {
    pub task: &'a LaneKeeping,
    pub block: &'a mut LaneBlock,
    pub lanes: &'a mut [LaneState],
    pub rngs: &'a mut [EnvRng],
    pub actions: &'a [f32],
    pub skip: u8,
    pub out: BlockOut<'a>,
}

impl SimdKernel for StepKernel<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        self.task.step_lanes(self.block, self.lanes, self.rngs, self.actions, self.skip, self.out);
    }
}

/// One block's bare physics over a control period (steering held).
pub(super) struct IntegrateKernel<'a> {
    pub period: &'a PeriodIntegrator,
    pub vehicles: &'a mut VehicleBlock,
}

impl SimdKernel for IntegrateKernel<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        self.period.advance(self.vehicles);
    }
}

impl LaneKeeping {
    /// Steps the first `lanes.len()` lanes of `block` (see
    /// [`BlockTask::step_block`](crate::block_task::BlockTask::step_block)), inlined
    /// into each SIMD level's kernel.
    #[inline(always)]
    pub(super) fn step_lanes(
        &self,
        block: &mut LaneBlock,
        lanes: &mut [LaneState],
        rngs: &mut [EnvRng],
        actions: &[f32],
        skip: u8,
        out: BlockOut<'_>,
    ) {
        let adim = self.spec.action_dim();
        let n = lanes.len();
        // Lanes beyond the batch and lanes to be reset keep their input.
        let keep = Mask8::from_bits(skip | !((1u16 << n) - 1) as u8);
        let b = &mut block.vehicles;
        let prev_steer = b.steer_rad;
        let steer = held_steer(
            command(actions, adim, n, 0),
            prev_steer,
            block.max_steer_rad,
            block.lag_alpha,
            self.rate_limit_rad_per_period,
        );
        b.steer_rad = F64x8::select(keep, prev_steer, steer);
        if adim > 1 {
            let accel = command(actions, adim, n, 1) * F64x8::splat(self.config.action.max_accel_mps2);
            b.accel_mps2 = F64x8::select(keep, b.accel_mps2, accel);
        }

        self.period.advance(b);

        // The road frame of the whole group: the walk lane by lane, the geometry, heading
        // error and reward on the lane group (the same bits as one lane at a time).
        let st = &b.state;
        let absurd = |v: F64x8, limit: f64| !v.abs().lt(F64x8::splat(limit));
        let insane = !(st.x_m.is_finite() & st.y_m.is_finite() & st.yaw_rad.is_finite() & b.vx_mps.is_finite())
            | absurd(st.vy_mps, ABSURD_VY_MPS)
            | absurd(st.yaw_rate_radps, ABSURD_YAW_RATE_RADPS);
        let mut active = 0u8;
        let mut half_lane = F64x8::splat(1.0);
        let roads: [&Road; LANES] = std::array::from_fn(|i| &*self.roads[block.road[i] as usize]);
        for i in 0..n {
            if skip & (1 << i) != 0 || insane.lane(i) {
                continue;
            }
            active |= 1 << i;
            half_lane.set_lane(i, 0.5 * roads[i].lane_width_m());
        }
        let prev_s = block.s_m;
        let extent = RoadExtent::of_lanes(&roads, active);
        let p = project_lanes(&roads, &extent, st.x_m, st.y_m, &mut block.cursor, active);
        block.s_m = F64x8::select(Mask8::from_bits(active), p.s_m, prev_s);
        let e_psi = wrap_angle(st.yaw_rad - p.heading_rad);
        let off_lane = p.e_y_m.abs().gt(half_lane);
        let terms = self.config.reward.terms(&StepOutcome {
            lateral_frac: p.e_y_m / half_lane,
            e_psi_rad: e_psi,
            steer_change_frac: (b.steer_rad - prev_steer) / block.max_steer_rad,
            progress_frac: progress_m(p.s_m, prev_s, extent) / F64x8::splat(self.nominal_step_m),
            failed: off_lane,
        });

        let odim = self.spec.obs_dim();
        let nterms = TERM_NAMES.len();
        for i in 0..n {
            if skip & (1 << i) != 0 {
                continue;
            }
            let obs = &mut out.obs[i * odim..(i + 1) * odim];
            let out_terms = &mut out.terms[i * nterms..(i + 1) * nterms];
            let action = &actions[i * adim..(i + 1) * adim];
            if insane.lane(i) {
                obs[..self.layout.obs_dim()].fill(0.0);
                lanes[i].history.push(&self.layout.history, action, obs);
                let t = self.config.reward.terms(&StepOutcome {
                    lateral_frac: 0.0,
                    e_psi_rad: 0.0,
                    steer_change_frac: 0.0,
                    progress_frac: 0.0,
                    failed: true,
                });
                write_terms(out_terms, &t, &mut out.reward[i]);
                out.terminated[i] = true;
                out.truncated[i] = false;
                out.status[i] = STATUS_NUMERICAL_FAILURE;
                continue;
            }
            let (beyond_end, off) = (p.beyond_end.lane(i), off_lane.lane(i));
            let at = RoadPoint::new(block.cursor[i], p.s_local_m.lane(i));
            let fixed = FixedObs {
                e_y_m: p.e_y_m.lane(i),
                e_psi_rad: e_psi.lane(i),
                vy_mps: st.vy_mps.lane(i),
                yaw_rate_radps: st.yaw_rate_radps.lane(i),
                steer_rad: b.steer_rad.lane(i),
                speed_mps: b.vx_mps.lane(i),
            };
            self.write_observation(block.road[i] as usize, at, &fixed, block.obs_noise.lane(i), &mut rngs[i], obs);
            lanes[i].history.push(&self.layout.history, action, obs);
            write_terms(out_terms, &std::array::from_fn(|k| terms[k].lane(i)), &mut out.reward[i]);
            out.terminated[i] = off;
            out.truncated[i] = !off && beyond_end;
            out.status[i] = if off {
                STATUS_OFF_LANE
            } else if beyond_end {
                STATUS_ROAD_END
            } else {
                0
            };
        }
    }
}

/// Distance gained along the road from `s_old_m` to `s_new_m`, m: on a closed road the
/// shorter way round the wrap.
#[inline(always)]
fn progress_m<T: Real>(s_new_m: T, s_old_m: T, road: RoadExtent<T>) -> T {
    let ds = s_new_m - s_old_m;
    let half = T::splat(0.5) * road.length_m;
    let wrapped = T::select(ds.lt(-half), ds + road.length_m, T::select(ds.gt(half), ds - road.length_m, ds));
    T::select(road.closed, wrapped, ds)
}

/// Component `c` of the first `n` rows of `actions` (`adim` per row), clamped to [−1, 1];
/// 0 in the lanes beyond. A function, not a closure: a closure may be compiled outside
/// the SIMD level's target and called (the profile showed one).
#[inline(always)]
fn command(actions: &[f32], adim: usize, n: usize, c: usize) -> F64x8 {
    let mut v = F64x8::splat(0.0);
    for i in 0..n {
        v.set_lane(i, f64::from(actions[i * adim + c]));
    }
    v.clamp(F64x8::splat(-1.0), F64x8::splat(1.0))
}

#[inline(always)]
fn write_terms(out: &mut [f32], terms: &[f64; 5], reward: &mut f32) {
    let mut sum = 0.0;
    for (o, t) in out.iter_mut().zip(terms) {
        *o = *t as f32;
        sum += *t;
    }
    *reward = sum as f32;
}

/// The actuator: the road-wheel angle held over the next period for the steering
/// command `command` (in [−1, 1]), from the angle `prev` held over the last one: scaled
/// by `max_steer`, limited to ±`rate_limit` (rad per period, when positive) around
/// `prev`, then blended by the first-order lag (`lag_alpha` = 1 − exp(−dt/lag)). One
/// code for a step's lane group and for one env's next input
/// ([`BlockTask::write_next_input`](crate::block_task::BlockTask::write_next_input)), so
/// both give the same bits; the MPC predicts with it too (`crate::controllers::Mpc`).
#[inline(always)]
pub fn held_steer<T: Real>(command: T, prev: T, max_steer: T, lag_alpha: T, rate_limit: f64) -> T {
    let mut target = command * max_steer;
    if rate_limit > 0.0 {
        let r = T::splat(rate_limit);
        target = target.clamp(prev - r, prev + r);
    }
    prev + lag_alpha * (target - prev)
}
