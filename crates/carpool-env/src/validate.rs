//! Checks of a task config beyond its types: every size within [`crate::limits`], every
//! value within its physical range, every randomized parameter drawn within the range of
//! its fixed value. Each error names the origin, the key (dotted path) and the value.

use carpool_dynamics::Num;
use carpool_dynamics::params::{VEHICLE_FIELDS, VEHICLE_RANGES};
use carpool_dynamics::tire::{MAX_FRICTION, MIN_FRICTION};

use crate::EnvError;
use crate::config::TaskConfig;
use crate::controllers::{BASELINE_NAMES, ControllerKind};
use crate::limits::*;
use crate::randomization::{Nominal, ParamDist, RandomizationConfig};
use crate::road::RoadSpec;

/// Checks that name their origin.
struct Checker<'a> {
    origin: &'a str,
}

impl Checker<'_> {
    /// `v` finite and in [min, max].
    fn range(&self, key: &str, v: f64, (min, max): (f64, f64), unit: &str) -> Result<(), EnvError> {
        if v.is_finite() && v >= min && v <= max {
            Ok(())
        } else {
            let (v, min, max) = (Num(v), Num(min), Num(max));
            Err(EnvError::invalid(self.origin, key, v, &format!("must be a finite number in [{min}, {max}]{unit}")))
        }
    }

    /// `v` finite and in (0, max].
    fn positive(&self, key: &str, v: f64, max: f64, unit: &str) -> Result<(), EnvError> {
        if v.is_finite() && v > 0.0 && v <= max {
            Ok(())
        } else {
            let (v, max) = (Num(v), Num(max));
            Err(EnvError::invalid(self.origin, key, v, &format!("must be a finite number in (0, {max}]{unit}")))
        }
    }

    /// An integer in [min, max].
    fn count(&self, key: &str, v: u64, (min, max): (u64, u64), what: &str) -> Result<(), EnvError> {
        if (min..=max).contains(&v) {
            Ok(())
        } else {
            Err(EnvError::invalid(self.origin, key, v, &format!("must be in [{min}, {max}] {what}")))
        }
    }
}

/// The values a distribution draws for a nominal value `nominal` (≥ 0): its bounds, or
/// its bounds times the nominal when relative.
fn drawn(d: &ParamDist, nominal: f64) -> (f64, f64) {
    if d.relative { (d.low * nominal, d.high * nominal) } else { (d.low, d.high) }
}

/// Fails unless every value `d` draws around `nominal` lies in [min, max] (`what` names the
/// fixed value whose range it is).
fn draws_within(
    origin: &str,
    key: &str,
    d: &ParamDist,
    nominal: f64,
    (min, max): (f64, f64),
    unit: &str,
    what: &str,
) -> Result<(), EnvError> {
    let (lo, hi) = drawn(d, nominal);
    if lo >= min && hi <= max {
        return Ok(());
    }
    let (low, high, nominal) = (Num(d.low), Num(d.high), Num(nominal));
    let how =
        if d.relative { format!("factors [{low}, {high}] of {nominal}{unit}") } else { "relative = false".into() };
    let (lo, hi, min, max) = (Num(lo), Num(hi), Num(min), Num(max));
    Err(EnvError::invalid(
        origin,
        key,
        format!("[{low}, {high}]"),
        &format!("draws [{lo}, {hi}]{unit} ({how}); {what} must stay in [{min}, {max}]{unit}"),
    ))
}

impl TaskConfig {
    /// Checks every value the types do not (see [`crate::limits`]).
    pub(crate) fn check(&self, origin: &str) -> Result<(), EnvError> {
        let c = Checker { origin };
        if self.id.len() > MAX_ID_BYTES {
            return Err(EnvError::invalid(
                origin,
                "id",
                format!("{} bytes", self.id.len()),
                &format!("at most {MAX_ID_BYTES} bytes"),
            ));
        }
        c.range("dt_s", self.dt_s, DT_S, " s")?;
        c.count("substeps", self.substeps.into(), (1, MAX_SUBSTEPS.into()), "sub-steps")?;
        c.count("max_episode_steps", self.max_episode_steps.into(), (1, MAX_EPISODE_STEPS.into()), "steps")?;
        c.range("friction", self.friction, (MIN_FRICTION, MAX_FRICTION), "")?;
        c.range("speed_mps", self.speed_mps, (0.0, MAX_SPEED_MPS), " m/s")?;
        let blend = &self.low_speed_blend;
        c.range("low_speed_blend.blend_speed_mps", blend.blend_speed_mps, (0.0, MAX_BLEND_SPEED_MPS), " m/s")?;
        c.range("low_speed_blend.relaxation_s", blend.relaxation_s, RELAXATION_S, " s")?;
        if self.speed_mps <= 0.0 && !blend.enabled() {
            return Err(EnvError::invalid(
                origin,
                "speed_mps",
                Num(self.speed_mps),
                "must be > 0 when the low-speed blend is disabled (low_speed_blend.blend_speed_mps = 0)",
            ));
        }

        self.check_road(&c)?;
        let lane = self.road.spec.lane_width_m();
        let init = &self.init;
        let max_offset = MAX_LATERAL_OFFSET_LANES * lane;
        if !(init.lateral_offset_m.is_finite() && (0.0..=max_offset).contains(&init.lateral_offset_m)) {
            return Err(EnvError::invalid(
                origin,
                "init.lateral_offset_m",
                Num(init.lateral_offset_m),
                &format!(
                    "must be a finite number in [0, {max_offset}] m: at most the lane width (road.spec.lane_width_m = {lane})"
                ),
            ));
        }
        c.range("init.heading_offset_rad", init.heading_offset_rad, (0.0, MAX_HEADING_OFFSET_RAD), " rad (π)")?;

        let a = &self.action;
        c.range("action.steer_rate_limit_radps", a.steer_rate_limit_radps, (0.0, MAX_STEER_RATE_RADPS), " rad/s")?;
        c.range("action.actuator_lag_s", a.actuator_lag_s, (0.0, MAX_ACTUATOR_LAG_S), " s")?;
        c.positive("action.max_accel_mps2", a.max_accel_mps2, MAX_ACCEL_MPS2, " m/s²")?;
        c.positive("action.max_speed_mps", a.max_speed_mps, MAX_SPEED_MPS, " m/s")?;

        let previews = &self.observation.preview_distances_m;
        if previews.len() > MAX_PREVIEW_DISTANCES {
            return Err(EnvError::invalid(
                origin,
                "observation.preview_distances_m",
                format!("{} distances", previews.len()),
                &format!("at most {MAX_PREVIEW_DISTANCES} are supported"),
            ));
        }
        for (i, d) in previews.iter().enumerate() {
            c.range(&format!("observation.preview_distances_m[{i}]"), *d, (0.0, MAX_PREVIEW_DISTANCE_M), " m")?;
        }
        let history = self.observation.history_steps;
        c.count("observation.history_steps", history.into(), (0, MAX_HISTORY_STEPS.into()), "past frames")?;

        let r = &self.reward;
        let w = (-MAX_REWARD_WEIGHT, MAX_REWARD_WEIGHT);
        c.range("reward.lateral", r.lateral, w, "")?;
        c.range("reward.heading", r.heading, w, "")?;
        c.range("reward.steer_rate", r.steer_rate, w, "")?;
        c.range("reward.progress", r.progress, w, "")?;
        c.range("reward.off_lane_penalty", r.off_lane_penalty, (0.0, MAX_REWARD_WEIGHT), "")?;

        self.randomization.validate(origin)?;
        self.check_randomization(origin)?;
        self.check_controllers(origin)
    }

    /// `[controllers.<name>]`: known controllers by their canonical names, known gains in
    /// their bounds.
    fn check_controllers(&self, origin: &str) -> Result<(), EnvError> {
        for (name, gains) in &self.controllers {
            let key = format!("controllers.{name}");
            let kind = ControllerKind::from_name(name).ok().filter(|k| k.name() == name).ok_or_else(|| {
                EnvError::invalid(
                    origin,
                    &key,
                    name,
                    &format!("unknown controller; one of {}", BASELINE_NAMES.join(", ")),
                )
            })?;
            for (gain, &value) in gains {
                kind.check_gains(&[(gain.as_str(), value)])
                    .map_err(|e| EnvError::invalid(origin, &format!("{key}.{gain}"), Num(value), &e.to_string()))?;
            }
        }
        Ok(())
    }

    /// The road table's size, before any road is built (the spec's own values are checked
    /// again, with the rest of the road, when it is built).
    fn check_road(&self, c: &Checker<'_>) -> Result<(), EnvError> {
        let pool = self.road.pool_size;
        c.count("road.pool_size", pool as u64, (1, MAX_POOL_SIZE as u64), "roads")?;
        self.road.spec.check_sizes().map_err(|e| EnvError::road(c.origin, e))?;
        if let Some(per_road) = self.road.spec.samples_per_road() {
            let total = per_road * pool as f64;
            if total > MAX_TABLE_SAMPLES as f64 {
                return Err(EnvError::invalid(
                    c.origin,
                    "road.pool_size",
                    pool,
                    &format!(
                        "{pool} generated roads × {per_road} table samples each (road.spec.length_m / \
                         road.spec.ds_m) = {total}; a pool holds at most {MAX_TABLE_SAMPLES} samples"
                    ),
                ));
            }
        }
        if let Some(steps) = self.road.start_reserve_steps {
            c.count("road.start_reserve_steps", steps.into(), (1, MAX_EPISODE_STEPS.into()), "steps")?;
        }
        let fraction = self.road.max_lateral_accel_fraction;
        c.range("road.max_lateral_accel_fraction", fraction, (0.0, 2.0), " (0 = off; a fraction of μ·g)")?;
        if let Some(k_min) = self.road.min_max_curvature_1pm {
            let RoadSpec::Generated { max_curvature_1pm: k_max, .. } = &self.road.spec else {
                return Err(EnvError::invalid(
                    c.origin,
                    "road.min_max_curvature_1pm",
                    Num(k_min),
                    "needs a generated road (road.spec.kind = \"generated\")",
                ));
            };
            if !(k_min.is_finite() && k_min > 0.0 && k_min <= *k_max) {
                return Err(EnvError::invalid(
                    c.origin,
                    "road.min_max_curvature_1pm",
                    Num(k_min),
                    &format!("must be a curvature > 0 and <= road.spec.max_curvature_1pm = {}", Num(*k_max)),
                ));
            }
        }
        Ok(())
    }

    /// The randomized quantities whose nominal is part of the task (speed, friction, lag,
    /// noise): drawn within the range of their fixed value.
    fn check_randomization(&self, origin: &str) -> Result<(), EnvError> {
        let rnd = &self.randomization;
        if rnd.presets.len() > MAX_PRESETS {
            return Err(EnvError::invalid(
                origin,
                "randomization.presets",
                format!("{} presets", rnd.presets.len()),
                &format!("at most {MAX_PRESETS}"),
            ));
        }
        for (i, p) in rnd.presets.iter().enumerate() {
            if !(p.weight.is_finite() && p.weight > 0.0 && p.weight <= MAX_PRESET_WEIGHT) {
                return Err(EnvError::invalid(
                    origin,
                    &format!("randomization.presets[{i}].weight"),
                    Num(p.weight),
                    &format!("must be a finite number in (0, {}] (preset `{}`)", Num(MAX_PRESET_WEIGHT), p.name),
                ));
            }
        }
        if let Some(d) = &rnd.speed {
            let range = (0.0, MAX_SPEED_MPS);
            draws_within(origin, "randomization.speed", d, self.speed_mps, range, " m/s", "the speed (speed_mps)")?;
            let (lo, _) = drawn(d, self.speed_mps);
            if lo <= 0.0 && !self.low_speed_blend.enabled() {
                return Err(EnvError::invalid(
                    origin,
                    "randomization.speed",
                    format!("[{}, {}]", Num(d.low), Num(d.high)),
                    &format!(
                        "draws speeds down to {} m/s; with the low-speed blend off \
                         (low_speed_blend.blend_speed_mps = 0) the speed must stay above 0",
                        Num(lo)
                    ),
                ));
            }
        }
        if let Some(d) = &rnd.friction {
            let range = (MIN_FRICTION, MAX_FRICTION);
            draws_within(origin, "randomization.friction", d, self.friction, range, "", "friction")?;
        }
        if let Some(d) = &rnd.actuator_lag_s {
            let range = (0.0, MAX_ACTUATOR_LAG_S);
            let lag = self.action.actuator_lag_s;
            draws_within(origin, "randomization.actuator_lag_s", d, lag, range, " s", "action.actuator_lag_s")?;
        }
        if let Some(d) = &rnd.obs_noise {
            if d.relative {
                return Err(EnvError::invalid(
                    origin,
                    "randomization.obs_noise.relative",
                    true,
                    "the nominal noise is 0, so every relative draw is 0: set relative = false",
                ));
            }
            draws_within(origin, "randomization.obs_noise", d, 0.0, (0.0, MAX_OBS_NOISE), "", "the noise std")?;
        }
        Ok(())
    }
}

impl RandomizationConfig {
    /// Checks that every vehicle parameter drawn from each base vehicle stays within its
    /// range ([`VEHICLE_RANGES`]); needs the loaded presets.
    pub(crate) fn check_vehicles(&self, origin: &str, nominal: &Nominal) -> Result<(), EnvError> {
        let range = |name: &str| {
            let i = VEHICLE_FIELDS.iter().position(|f| *f == name).expect("a vehicle field");
            (VEHICLE_RANGES[i].0, VEHICLE_RANGES[i].1, VEHICLE_RANGES[i].2)
        };
        for (k, (base, _)) in nominal.presets.iter().enumerate() {
            let name = if self.presets.is_empty() { "the task's vehicle".to_owned() } else { format!("preset {k}") };
            let check = |key: &str, d: &Option<ParamDist>, nominal: f64, field: &str| {
                let Some(d) = d else { return Ok(()) };
                let (min, max, unit) = range(field);
                draws_within(origin, key, d, nominal, (min, max), unit, &format!("{field} of {name}"))
            };
            check(
                "randomization.c_alpha_front",
                &self.c_alpha_front,
                base.c_alpha_front_n_per_rad,
                "c_alpha_front_n_per_rad",
            )?;
            check(
                "randomization.c_alpha_rear",
                &self.c_alpha_rear,
                base.c_alpha_rear_n_per_rad,
                "c_alpha_rear_n_per_rad",
            )?;
            check("randomization.mass", &self.mass, base.mass_kg, "mass_kg")?;
            // Iz follows the drawn mass first when it is told to.
            let mass = self.mass.as_ref().map_or((base.mass_kg, base.mass_kg), |d| drawn(d, base.mass_kg));
            let iz = if self.yaw_inertia_follows_mass {
                (base.yaw_inertia_kgm2 * mass.0 / base.mass_kg, base.yaw_inertia_kgm2 * mass.1 / base.mass_kg)
            } else {
                (base.yaw_inertia_kgm2, base.yaw_inertia_kgm2)
            };
            let (lo, hi) = match &self.yaw_inertia {
                Some(d) if d.relative => (d.low * iz.0, d.high * iz.1),
                Some(d) => (d.low, d.high),
                None => iz,
            };
            let (min, max, unit) = range("yaw_inertia_kgm2");
            if !(lo >= min && hi <= max) {
                return Err(EnvError::invalid(
                    origin,
                    "randomization.yaw_inertia",
                    self.yaw_inertia
                        .as_ref()
                        .map_or("(none)".to_owned(), |d| format!("[{}, {}]", Num(d.low), Num(d.high))),
                    &format!(
                        "with the mass draws, draws yaw_inertia_kgm2 of {name} in [{}, {}]{unit}; it must \
                         stay in [{}, {}]{unit}",
                        Num(lo),
                        Num(hi),
                        Num(min),
                        Num(max)
                    ),
                ));
            }
        }
        Ok(())
    }
}
