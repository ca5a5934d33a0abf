//! Vehicle parameters, validated on construction.

use crate::DynamicsError;

/// Physical parameters of one vehicle (single-track model).
///
/// Build it with [`VehicleParams::new`] (or deserialize it and call
/// [`VehicleParams::validate`]): every field must be finite, positive and within its
/// [`VEHICLE_RANGES`].
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct VehicleParams {
    /// Total mass m, kg.
    pub mass_kg: f64,
    /// Yaw moment of inertia Iz about the CG, kg·m².
    pub yaw_inertia_kgm2: f64,
    /// Distance from the CG to the front axle lf, m.
    pub lf_m: f64,
    /// Distance from the CG to the rear axle lr, m.
    pub lr_m: f64,
    /// Cornering stiffness Cαf of the whole front axle, N/rad.
    pub c_alpha_front_n_per_rad: f64,
    /// Cornering stiffness Cαr of the whole rear axle, N/rad.
    pub c_alpha_rear_n_per_rad: f64,
    /// Track width lw (used by the Ackermann geometry and drawing), m.
    pub track_width_m: f64,
    /// Largest road-wheel steering angle; commands beyond it are clipped, rad.
    pub max_steer_rad: f64,
}

/// The field names of [`VehicleParams`], in declaration order (the Python dict keys).
pub const VEHICLE_FIELDS: [&str; 8] = [
    "mass_kg",
    "yaw_inertia_kgm2",
    "lf_m",
    "lr_m",
    "c_alpha_front_n_per_rad",
    "c_alpha_rear_n_per_rad",
    "track_width_m",
    "max_steer_rad",
];

/// The physical range `(min, max, unit)` of each field, in [`VEHICLE_FIELDS`] order
/// (`max_steer_rad` must also be below π/2). Far beyond any road vehicle, from a 100 g
/// model car to a 1000 t mining truck, so that only an absurd value (a typo, a unit
/// slip) is rejected; within them every derived quantity of the models stays finite.
pub const VEHICLE_RANGES: [(f64, f64, &str); 8] = [
    (0.1, 1e6, " kg"),
    (1e-4, 1e8, " kg·m²"),
    (0.01, 50.0, " m"),
    (0.01, 50.0, " m"),
    (1.0, 1e8, " N/rad"),
    (1.0, 1e8, " N/rad"),
    (0.01, 20.0, " m"),
    (1e-4, core::f64::consts::FRAC_PI_2, " rad"),
];

/// The range `(min, max)` of the field `name` of [`VEHICLE_FIELDS`].
pub fn vehicle_range(name: &str) -> Option<(f64, f64)> {
    VEHICLE_FIELDS.iter().position(|f| *f == name).map(|i| (VEHICLE_RANGES[i].0, VEHICLE_RANGES[i].1))
}

impl VehicleParams {
    /// Validated parameters.
    pub fn new(
        mass_kg: f64,
        yaw_inertia_kgm2: f64,
        lf_m: f64,
        lr_m: f64,
        c_alpha_front_n_per_rad: f64,
        c_alpha_rear_n_per_rad: f64,
        track_width_m: f64,
        max_steer_rad: f64,
    ) -> Result<Self, DynamicsError> {
        let p = Self {
            mass_kg,
            yaw_inertia_kgm2,
            lf_m,
            lr_m,
            c_alpha_front_n_per_rad,
            c_alpha_rear_n_per_rad,
            track_width_m,
            max_steer_rad,
        };
        p.validate()?;
        Ok(p)
    }

    /// Checks every field; the error names the first bad field and its value.
    pub fn validate(&self) -> Result<(), DynamicsError> {
        for ((field, value), (min, max, unit)) in self.fields().into_iter().zip(VEHICLE_RANGES) {
            if !(value.is_finite() && value > 0.0) {
                return Err(DynamicsError::NotPositive { field, value });
            }
            if field == "max_steer_rad" && value >= core::f64::consts::FRAC_PI_2 {
                return Err(DynamicsError::OutOfRange { field, value, reason: "must be below π/2" });
            }
            if !(min..=max).contains(&value) {
                return Err(DynamicsError::Range { field, value, min, max, unit });
            }
        }
        Ok(())
    }

    /// `(name, value)` for every field, in [`VEHICLE_FIELDS`] order.
    pub fn fields(&self) -> [(&'static str, f64); 8] {
        [
            ("mass_kg", self.mass_kg),
            ("yaw_inertia_kgm2", self.yaw_inertia_kgm2),
            ("lf_m", self.lf_m),
            ("lr_m", self.lr_m),
            ("c_alpha_front_n_per_rad", self.c_alpha_front_n_per_rad),
            ("c_alpha_rear_n_per_rad", self.c_alpha_rear_n_per_rad),
            ("track_width_m", self.track_width_m),
            ("max_steer_rad", self.max_steer_rad),
        ]
    }

    /// Wheelbase L = lf + lr, m.
    pub fn wheelbase_m(&self) -> f64 {
        self.lf_m + self.lr_m
    }

    /// Understeer gradient K = m·(lr·Cαr − lf·Cαf) / (L·Cαf·Cαr), rad per m/s².
    /// Positive: understeer.
    pub fn understeer_gradient(&self) -> f64 {
        let (cf, cr) = (self.c_alpha_front_n_per_rad, self.c_alpha_rear_n_per_rad);
        self.mass_kg * (self.lr_m * cr - self.lf_m * cf) / (self.wheelbase_m() * cf * cr)
    }

    /// Clips a steering angle to ±`max_steer_rad`.
    pub fn clip_steer(&self, delta_rad: f64) -> f64 {
        delta_rad.clamp(-self.max_steer_rad, self.max_steer_rad)
    }
}
