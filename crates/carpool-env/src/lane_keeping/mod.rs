//! The lane-keeping task: keep a randomized vehicle on the centreline of a curved road.
//!
//! Action: steering command in [−1, 1] (× max steer), optionally a second component of
//! longitudinal acceleration in [−1, 1] (× max acceleration). The command passes an
//! optional rate limit and first-order lag; the resulting road-wheel angle is held over
//! the control period. Observation: see [`observation`]. Reward: see [`reward`].
//! Terminated when the CG leaves the lane or the state fails numerically; truncated at
//! the end of an open road (the engine adds the time limit).

pub mod lane_block;
pub mod observation;
pub mod reward;
mod step;
pub mod vehicle_block;

pub use step::held_steer;

use std::sync::Arc;

use carpool_dynamics::dynamic::{DynamicState, HeldInput, Steer, derivative_of, tire_forces_of};
use carpool_dynamics::params::VEHICLE_FIELDS;
use carpool_dynamics::simd::SimdLevel;
use carpool_dynamics::{F64x8, Real, TireModel, VehicleParams, preset};
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};

use crate::EnvError;
use crate::block_task::{BlockOut, BlockTask};
use crate::config::{MAX_PREVIEW_DISTANCES, TaskConfig};
use crate::history::FrameHistory;
use crate::randomization::{EpisodeParams, Nominal, RandomizationConfig};
use crate::rng::EnvRng;
use crate::road::{Lookahead, Road, RoadCursor, RoadPool, RoadPoolSpec, wrap_angle};
use crate::spec::EnvSpec;
use carpool_dynamics::tire::GRAVITY_MPS2;
use lane_block::LaneBlock;
use observation::{E_PSI, E_Y, FIRST_PREVIEW, ObsLayout, SPEED, STEER, VY, YAW_RATE};
use reward::TERM_NAMES;
use vehicle_block::PeriodIntegrator;

/// Above these |Vy| (m/s) or |r| (rad/s) a vehicle counts as numerically failed.
const ABSURD_VY_MPS: f64 = 1e3;
const ABSURD_YAW_RATE_RADPS: f64 = 1e3;

/// Per-episode quantities reported after the vehicle's fields.
const EPISODE_FIELDS: [&str; 6] =
    ["speed_mps", "friction", "obs_noise", "actuator_lag_s", "preset_index", "road_index"];

/// Names of the per-env parameters, in [`BlockTask::write_params`] order: the vehicle's
/// fields (as in a vehicle dict), then [`EPISODE_FIELDS`].
pub const PARAM_NAMES: [&str; VEHICLE_FIELDS.len() + EPISODE_FIELDS.len()] = {
    let mut out = [""; VEHICLE_FIELDS.len() + EPISODE_FIELDS.len()];
    let mut i = 0;
    while i < out.len() {
        out[i] = if i < VEHICLE_FIELDS.len() { VEHICLE_FIELDS[i] } else { EPISODE_FIELDS[i - VEHICLE_FIELDS.len()] };
        i += 1;
    }
    out
};

/// The columns of [`BlockTask::write_model_state`]: the dynamic model's state (X, Y, ψ
/// [m, m, rad], Vy [m/s], r [rad/s]), the speed Vx [m/s] and road-wheel angle δ [rad]
/// held over the last period, and the actuator lag's per-period blend factor α ∈ (0, 1]
/// (next δ = δ + α·(target − δ)).
pub const MODEL_STATE_NAMES: [&str; 8] =
    ["x_m", "y_m", "yaw_rad", "vy_mps", "yaw_rate_radps", "vx_mps", "steer_rad", "lag_alpha"];

/// The columns of [`BlockTask::write_next_input`]: the dynamic model's inputs the next
/// step holds, Vx [m/s] and the road-wheel angle δ [rad] after the actuator (scale, rate
/// limit, lag), and `dsteer_daction` = ∂δ/∂action[0] [rad] (α·max_steer_rad inside the
/// limits, 0 where the command or the rate limit clips it).
pub const NEXT_INPUT_NAMES: [&str; 3] = ["vx_mps", "steer_rad", "dsteer_daction"];

/// Names of the diagnostics [`BlockTask::write_diagnostics`] reports, at the state after
/// the last step with the steering held over it:
/// * `lateral_accel_mps2`: a_y = V̇y + Vx·r, the lateral acceleration of the CG in the
///   vehicle frame (left positive), m/s²;
/// * `front_utilization`, `rear_utilization`: |Fy| / (μ·Fz) of each axle, 1 when it
///   slides (the linear tire has no limit: there μ is taken as 1 and the value may
///   exceed 1);
/// * `sideslip_rad`: the body sideslip angle β = atan(Vy / Vx), rad;
/// * `lateral_error_m`, `heading_error_rad`: e_y and e_ψ of the vehicle on its road,
///   free of observation noise.
pub const DIAGNOSTIC_NAMES: [&str; 6] = [
    "lateral_accel_mps2",
    "front_utilization",
    "rear_utilization",
    "sideslip_rad",
    "lateral_error_m",
    "heading_error_rad",
];

/// One env's bookkeeping outside the physics (what a step's lane group reads is in
/// [`LaneBlock`]).
#[derive(Debug, Clone)]
pub struct LaneState {
    /// Parameters of the current episode.
    pub params: EpisodeParams,
    /// The past frames its observation carries (`observation.history_steps`).
    pub history: FrameHistory,
}

/// The lane-keeping task, shared read-only by every env of a batch.
#[derive(Debug)]
pub struct LaneKeeping {
    config: TaskConfig,
    spec: EnvSpec,
    layout: ObsLayout,
    nominal: Nominal,
    roads: Vec<Arc<Road>>,
    /// Each road's preview distances, split for [`Road::curvature_ahead`].
    lookahead: Vec<[Lookahead; MAX_PREVIEW_DISTANCES]>,
    period: PeriodIntegrator,
    /// Room an open road keeps after the start: one episode at top speed plus preview.
    start_reserve_m: f64,
    /// max_steer_rad × rate limit × dt per period; 0 = none.
    rate_limit_rad_per_period: f64,
    /// Distance a vehicle at the nominal speed covers in a period (progress unit), m.
    nominal_step_m: f64,
    /// Each road's sharpest |κ| (1/m) and index, gentlest first (for matching roads to
    /// speed and friction at reset).
    roads_by_curvature: Vec<(f64, u32)>,
}

/// The preset `name` of the config key `key`; the error names both.
fn load_vehicle(origin: &str, key: &str, name: &str) -> Result<VehicleParams, EnvError> {
    preset::load(name).map_err(|e| EnvError::preset(origin, key, name, e))
}

impl LaneKeeping {
    /// Builds the task: loads vehicles, builds the road pool, derives the spec. Errors name
    /// the origin `config`; [`LaneKeeping::with_origin`] names the file.
    pub fn new(config: TaskConfig) -> Result<Self, EnvError> {
        Self::with_origin("config", config)
    }

    /// [`LaneKeeping::new`] for a config read from `origin` (a file path), which every
    /// error names with the key and the value.
    pub fn with_origin(origin: &str, config: TaskConfig) -> Result<Self, EnvError> {
        config.validate(origin)?;
        let vehicle = load_vehicle(origin, "vehicle", &config.vehicle)?;
        let mut presets = Vec::new();
        let mut cum = 0.0;
        for (i, p) in config.randomization.presets.iter().enumerate() {
            cum += p.weight;
            presets.push((load_vehicle(origin, &format!("randomization.presets[{i}].name"), &p.name)?, cum));
        }
        if presets.is_empty() {
            presets.push((vehicle, 1.0));
        }
        let nominal = Nominal {
            vehicle,
            presets,
            speed_mps: config.speed_mps,
            actuator_lag_s: config.action.actuator_lag_s,
            friction: config.friction,
            friction_is_grip: config.tire.saturates(),
        };
        if config.randomization.enabled {
            config.randomization.check_vehicles(origin, &nominal)?;
        }

        let road_spec = &config.road.spec;
        let pool = RoadPool::build(
            &RoadPoolSpec {
                count: config.road.pool_size,
                road: road_spec.clone(),
                min_max_curvature_1pm: config.road.min_max_curvature_1pm,
            },
            config.road.seed,
        )
        .map_err(|e| EnvError::road(origin, e))?;
        let roads = pool.roads().to_vec();

        let max_steer = nominal.presets.iter().map(|p| p.0.max_steer_rad).fold(vehicle.max_steer_rad, f64::max);
        let half_lane = 0.5 * road_spec.lane_width_m();
        let mut action_names = vec!["steer".to_owned()];
        if config.action.longitudinal {
            action_names.push("accel".to_owned());
        }
        let adim = action_names.len();
        let layout = ObsLayout::new(
            &config.observation.preview_distances_m,
            config.observation.normalize,
            half_lane,
            max_steer,
            config.speed_mps,
            config.observation.history_steps as usize,
            &action_names,
        );
        let (obs_low, obs_high) = layout.bounds(max_steer);
        let spec = EnvSpec {
            id: config.id.clone(),
            obs_names: layout.names.clone(),
            obs_low,
            obs_high,
            obs_gain: layout.out_gain.clone(),
            action_names,
            action_low: vec![-1.0; adim],
            action_high: vec![1.0; adim],
            reward_terms: TERM_NAMES.iter().map(|s| (*s).to_owned()).collect(),
            max_episode_steps: config.max_episode_steps,
            dt_s: config.dt_s,
        };
        let top_speed = if config.action.longitudinal { config.action.max_speed_mps } else { config.speed_mps };
        let top_speed = match &config.randomization.speed {
            Some(d) if config.randomization.enabled => {
                top_speed.max(if d.relative { d.high * config.speed_mps } else { d.high })
            }
            _ => top_speed,
        };
        let max_preview = config.observation.preview_distances_m.iter().copied().fold(0.0, f64::max);
        let reserve_steps = config.road.start_reserve_steps.unwrap_or(config.max_episode_steps);
        let start_reserve_m = f64::from(reserve_steps) * config.dt_s * top_speed + max_preview + 5.0;
        let period = PeriodIntegrator {
            integrator: config.integrator,
            substeps: config.substeps,
            h_s: config.dt_s / f64::from(config.substeps),
            inv_blend_speed: config.low_speed_blend.inv_blend_speed(),
            inv_relaxation: 1.0 / config.low_speed_blend.relaxation_s,
            max_speed_mps: config.action.max_speed_mps.max(top_speed),
            tire: config.tire,
        };
        let lookahead = roads
            .iter()
            .map(|road| {
                let mut row = [Lookahead::default(); MAX_PREVIEW_DISTANCES];
                for (l, d) in row.iter_mut().zip(&config.observation.preview_distances_m) {
                    *l = road.lookahead(*d);
                }
                row
            })
            .collect();
        let mut roads_by_curvature: Vec<(f64, u32)> = roads
            .iter()
            .enumerate()
            .map(|(k, road)| (road.table().iter().map(|p| p.curvature_1pm.abs()).fold(0.0, f64::max), k as u32))
            .collect();
        roads_by_curvature.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        Ok(Self {
            roads_by_curvature,
            lookahead,
            rate_limit_rad_per_period: config.action.steer_rate_limit_radps * config.dt_s,
            nominal_step_m: config.speed_mps.max(1.0) * config.dt_s,
            config,
            spec,
            layout,
            nominal,
            roads,
            period,
            start_reserve_m,
        })
    }

    /// The resolved configuration.
    pub fn config(&self) -> &TaskConfig {
        &self.config
    }

    /// The road pool.
    pub fn roads(&self) -> &[Arc<Road>] {
        &self.roads
    }

    /// The observation layout (scales, names).
    pub fn layout(&self) -> &ObsLayout {
        &self.layout
    }

    /// The nominal values randomization starts from (the task's vehicle, speed, friction,
    /// actuator lag).
    pub fn nominal(&self) -> &Nominal {
        &self.nominal
    }

    /// How every env integrates a control period (integrator, sub-steps, blend, tire).
    pub fn period(&self) -> &PeriodIntegrator {
        &self.period
    }

    /// The actuator's steering rate limit per control period, rad (0: none).
    pub fn rate_limit_rad_per_period(&self) -> f64 {
        self.rate_limit_rad_per_period
    }

    /// Lane `i`'s vehicle as it is now (for rendering and controllers).
    pub fn snapshot(&self, block: &LaneBlock, i: usize, lane: &LaneState) -> VehicleSnapshot {
        let v = &block.vehicles;
        VehicleSnapshot {
            state: v.lane_state(i),
            vx_mps: v.vx_mps.lane(i),
            steer_rad: v.steer_rad.lane(i),
            road: block.road[i],
            s_m: block.s_m.lane(i),
            vehicle: lane.params.vehicle,
        }
    }

    /// A road for an episode with `params`: uniform over the pool, or over the roads whose
    /// sharpest curve the episode's speed and friction can hold
    /// (`road.max_lateral_accel_fraction`).
    fn draw_road(&self, params: &EpisodeParams, rng: &mut EnvRng) -> u32 {
        let fraction = self.config.road.max_lateral_accel_fraction;
        if fraction <= 0.0 {
            return rng.random_range(0..self.roads.len() as u32);
        }
        let grip = grip_friction(self.config.tire, params.friction);
        let v2 = params.speed_mps * params.speed_mps;
        let max_curvature = if v2 > 0.0 { fraction * grip * GRAVITY_MPS2 / v2 } else { f64::INFINITY };
        let fitting = self.roads_by_curvature.partition_point(|(k, _)| *k <= max_curvature).max(1);
        self.roads_by_curvature[rng.random_range(0..fitting as u32) as usize].1
    }

    /// Projects lane `i` alone (after a reset) and writes its observation (the row's
    /// first [`ObsLayout::obs_dim`] values).
    fn observe_lane(&self, block: &mut LaneBlock, i: usize, rng: &mut EnvRng, obs: &mut [f32]) {
        let b = &block.vehicles;
        let s = b.lane_state(i);
        let road_index = block.road[i] as usize;
        let road = &self.roads[road_index];
        let p = road.project(s.x_m, s.y_m, &mut block.cursor[i]);
        let fixed = FixedObs {
            e_y_m: p.e_y_m,
            e_psi_rad: wrap_angle(s.yaw_rad - p.heading_rad),
            vy_mps: s.vy_mps,
            yaw_rate_radps: s.yaw_rate_radps,
            steer_rad: b.steer_rad.lane(i),
            speed_mps: b.vx_mps.lane(i),
        };
        let at = RoadPoint::new(block.cursor[i], p.s_local_m);
        self.write_observation(road_index, at, &fixed, block.obs_noise.lane(i), rng, obs);
        block.s_m.set_lane(i, p.s_m);
    }

    /// Writes one env's observation (the row's first [`ObsLayout::obs_dim`] values; its
    /// history is the caller's): the fixed components, then the curvature of road
    /// `road_index` at the preview distances ahead of the projected point `at`; with noise
    /// drawn from `rng` when the episode has any.
    #[inline(always)]
    fn write_observation(
        &self,
        road_index: usize,
        at: RoadPoint,
        fixed: &FixedObs,
        noise: f64,
        rng: &mut EnvRng,
        obs: &mut [f32],
    ) {
        let mut raw = [0.0f64; FIRST_PREVIEW + MAX_PREVIEW_DISTANCES];
        raw[E_Y] = fixed.e_y_m;
        raw[E_PSI] = fixed.e_psi_rad;
        raw[VY] = fixed.vy_mps;
        raw[YAW_RATE] = fixed.yaw_rate_radps;
        raw[STEER] = fixed.steer_rad;
        raw[SPEED] = fixed.speed_mps;
        let road = &self.roads[road_index];
        let previews = &self.lookahead[road_index][..self.layout.preview_m.len()];
        for (r, ahead) in raw[FIRST_PREVIEW..].iter_mut().zip(previews) {
            *r = road.curvature_ahead(at.interval, at.s_local_m, ahead);
        }
        let n = self.layout.obs_dim();
        let gain = &self.layout.out_gain[..n];
        if noise > 0.0 {
            for k in 0..n {
                let z: f64 = StandardNormal.sample(rng);
                obs[k] = ((raw[k] + noise * self.layout.scale[k] * z) * gain[k]) as f32;
            }
        } else {
            for k in 0..n {
                obs[k] = (raw[k] * gain[k]) as f32;
            }
        }
    }
}

/// The friction coefficient an episode's chassis is built with (`Chassis::with_friction`):
/// μ for a saturating tire; 1 for the linear tire, which has no grip limit (its friction
/// scales the stiffnesses at the draw instead, and its diagnostics measure grip use
/// against μ = 1).
pub fn grip_friction(tire: TireModel, friction: f64) -> f64 {
    if tire.saturates() { friction } else { 1.0 }
}

/// The fraction α of the gap to the steering target that an actuator with time constant
/// `lag_s` closes over a control period `dt_s`: 1 − exp(−dt/lag), 1 without lag.
pub fn lag_alpha(dt_s: f64, lag_s: f64) -> f64 {
    if lag_s > 0.0 { 1.0 - (-dt_s / lag_s).exp() } else { 1.0 }
}

/// Where a projection put a vehicle on its road: the cursor's interval and
/// [`Projection::s_local_m`](crate::road::Projection::s_local_m).
#[derive(Clone, Copy)]
struct RoadPoint {
    interval: usize,
    s_local_m: f64,
}

impl RoadPoint {
    /// From the cursor a projection left. A projection of a finite point always sets it;
    /// an unset one gives an out-of-range interval, which [`Road::curvature_ahead`] does
    /// not index with.
    #[inline(always)]
    fn new(cursor: RoadCursor, s_local_m: f64) -> Self {
        Self { interval: cursor.index().unwrap_or(usize::MAX), s_local_m }
    }
}

/// The observation's components before the curvature previews, in their units.
struct FixedObs {
    e_y_m: f64,
    e_psi_rad: f64,
    vy_mps: f64,
    yaw_rate_radps: f64,
    steer_rad: f64,
    speed_mps: f64,
}

/// One env's vehicle at a moment (for rendering and controllers).
#[derive(Debug, Clone, Copy)]
pub struct VehicleSnapshot {
    /// Pose and lateral states.
    pub state: DynamicState<f64>,
    /// Longitudinal speed, m/s.
    pub vx_mps: f64,
    /// Road-wheel angle, rad.
    pub steer_rad: f64,
    /// Road index in the pool.
    pub road: u32,
    /// Arc length at the last projection, m.
    pub s_m: f64,
    /// The vehicle's parameters this episode.
    pub vehicle: VehicleParams,
}

impl BlockTask for LaneKeeping {
    type Block = LaneBlock;
    type Lane = LaneState;

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn param_names(&self) -> &[&'static str] {
        &PARAM_NAMES
    }

    fn new_block(&self) -> LaneBlock {
        LaneBlock::parked(&self.nominal.vehicle)
    }

    fn new_lane(&self) -> LaneState {
        LaneState {
            params: RandomizationConfig::nominal(&self.nominal),
            history: FrameHistory::new(&self.layout.history),
        }
    }

    fn reset_lane(&self, block: &mut LaneBlock, i: usize, lane: &mut LaneState, rng: &mut EnvRng, obs: &mut [f32]) {
        let params = self.config.randomization.draw(&self.nominal, rng);
        let road_index = self.draw_road(&params, rng);
        let road = &self.roads[road_index as usize];
        let s0 = road.random_start_s(rng, self.start_reserve_m);
        let init = &self.config.init;
        let e_y0 = init.lateral_offset_m * (2.0 * rng.random::<f64>() - 1.0);
        let e_psi0 = init.heading_offset_rad * (2.0 * rng.random::<f64>() - 1.0);
        let pose = road.pose_at(s0);
        let (x, y) = pose.offset(e_y0);
        let b = &mut block.vehicles;
        b.set_lane_state(
            i,
            &DynamicState {
                x_m: x,
                y_m: y,
                yaw_rad: pose.heading_rad + e_psi0,
                vy_mps: 0.0,
                yaw_rate_radps: params.speed_mps * pose.curvature_1pm,
            },
        );
        b.vx_mps.set_lane(i, params.speed_mps);
        b.steer_rad.set_lane(i, 0.0);
        b.accel_mps2.set_lane(i, 0.0);
        b.set_chassis(i, &params.vehicle, grip_friction(self.config.tire, params.friction));
        block.road[i] = road_index;
        block.cursor[i] = road.cursor_at(s0);
        block.s_m.set_lane(i, pose.s_m);
        block.max_steer_rad.set_lane(i, params.vehicle.max_steer_rad);
        block.lag_alpha.set_lane(i, lag_alpha(self.config.dt_s, params.actuator_lag_s));
        block.obs_noise.set_lane(i, params.obs_noise);
        lane.params = params;
        self.observe_lane(block, i, rng, obs);
        lane.history.reset(&self.layout.history, obs);
    }

    fn step_block(
        &self,
        simd: SimdLevel,
        block: &mut LaneBlock,
        lanes: &mut [LaneState],
        rngs: &mut [EnvRng],
        actions: &[f32],
        skip: u8,
        out: BlockOut<'_>,
    ) {
        simd.run(step::StepKernel { task: self, block, lanes, rngs, actions, skip, out });
    }

    fn integrate_block(&self, simd: SimdLevel, block: &mut LaneBlock) {
        simd.run(step::IntegrateKernel { period: &self.period, vehicles: &mut block.vehicles });
    }

    fn non_finite_actions(&self) -> crate::config::NonFiniteAction {
        self.config.action.non_finite
    }

    fn write_params(&self, block: &LaneBlock, i: usize, lane: &LaneState, out: &mut [f64]) {
        let p = &lane.params;
        let (vehicle, episode) = out.split_at_mut(VEHICLE_FIELDS.len());
        for (o, (_, v)) in vehicle.iter_mut().zip(p.vehicle.fields()) {
            *o = v;
        }
        let extra = [
            p.speed_mps,
            p.friction,
            p.obs_noise,
            p.actuator_lag_s,
            f64::from(p.preset_index),
            f64::from(block.road[i]),
        ];
        episode[..extra.len()].copy_from_slice(&extra);
    }

    fn diagnostic_names(&self) -> &[&'static str] {
        &DIAGNOSTIC_NAMES
    }

    fn model_state_names(&self) -> &[&'static str] {
        &MODEL_STATE_NAMES
    }

    fn write_model_state(&self, block: &LaneBlock, i: usize, _lane: &LaneState, out: &mut [f64]) {
        let v = &block.vehicles;
        let s = v.lane_state(i);
        out[..MODEL_STATE_NAMES.len()].copy_from_slice(&[
            s.x_m,
            s.y_m,
            s.yaw_rad,
            s.vy_mps,
            s.yaw_rate_radps,
            v.vx_mps.lane(i),
            v.steer_rad.lane(i),
            block.lag_alpha.lane(i),
        ]);
    }

    fn next_input_names(&self) -> &[&'static str] {
        &NEXT_INPUT_NAMES
    }

    fn write_next_input(&self, block: &LaneBlock, i: usize, _lane: &LaneState, action: &[f32], out: &mut [f64]) {
        let v = &block.vehicles;
        let (prev, max, alpha) = (v.steer_rad.lane(i), block.max_steer_rad.lane(i), block.lag_alpha.lane(i));
        let raw = f64::from(action[0]);
        let command = Real::clamp(raw, -1.0, 1.0);
        let rate = self.rate_limit_rad_per_period;
        let steer = step::held_steer(command, prev, max, alpha, rate);
        let target = command * max;
        let free = raw.abs() < 1.0 && (rate <= 0.0 || (prev - rate < target && target < prev + rate));
        out[..NEXT_INPUT_NAMES.len()].copy_from_slice(&[v.vx_mps.lane(i), steer, if free { alpha * max } else { 0.0 }]);
    }

    fn write_diagnostics(&self, block: &LaneBlock, i: usize, _lane: &LaneState, out: &mut [f64]) {
        let v = &block.vehicles;
        let s = v.lane_state(i);
        let chassis = v.lane_chassis(i);
        let vx = v.vx_mps.lane(i);
        let held = HeldInput::new(
            &chassis,
            vx,
            Steer::new(v.steer_rad.lane(i)),
            self.period.inv_blend_speed,
            self.period.inv_relaxation,
        );
        let tire = self.config.tire;
        let ds = derivative_of(tire, &chassis, &held, &s);
        let forces = tire_forces_of(tire, &chassis, &held, &s);
        // A copy of the cursor: the projection walks from it and the env's is untouched.
        let mut cursor = block.cursor[i];
        let p = self.roads[block.road[i] as usize].project(s.x_m, s.y_m, &mut cursor);
        let values = [
            ds.vy_mps + vx * s.yaw_rate_radps,
            forces.front_utilization,
            forces.rear_utilization,
            s.vy_mps.atan2(vx),
            p.e_y_m,
            wrap_angle(s.yaw_rad - p.heading_rad),
        ];
        out[..values.len()].copy_from_slice(&values);
    }
}

const _: () = assert!(std::mem::size_of::<F64x8>() == 64);
