//! Road specifications (serde/TOML) and how each becomes a table.

use std::path::{Path, PathBuf};

use rand::Rng;

use super::error::{RoadError, finite, in_range, positive};
use super::generate::Generator;
use super::table::{Closure, Piece, Road, StartPose};
use carpool_dynamics::Num;

use crate::limits::{DS_M, LANE_WIDTH_M, MAX_ROAD_LENGTH_M, MAX_ROAD_PIECES};

/// Default lane width, m.
pub const DEFAULT_LANE_WIDTH_M: f64 = 3.5;
/// Default table spacing, m.
pub const DEFAULT_DS_M: f64 = 0.5;

/// Which way an arc turns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TurnDirection {
    /// Counter-clockwise: positive curvature.
    Left,
    /// Clockwise: negative curvature.
    Right,
}

/// One piece of a segment-list road. TOML: a table with `kind = "straight" | "arc" |
/// "clothoid"` (read by `super::spec_de`, so that an error names its key).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Segment {
    /// A straight line.
    Straight {
        /// Length, m (> 0).
        length_m: f64,
    },
    /// A constant-radius arc; give exactly one of `angle_rad`, `angle_deg`, `length_m`.
    Arc {
        /// Radius, m (> 0).
        radius_m: f64,
        /// Angle turned, rad (> 0).
        #[serde(skip_serializing_if = "Option::is_none")]
        angle_rad: Option<f64>,
        /// Angle turned, degrees (> 0).
        #[serde(skip_serializing_if = "Option::is_none")]
        angle_deg: Option<f64>,
        /// Arc length, m (> 0).
        #[serde(skip_serializing_if = "Option::is_none")]
        length_m: Option<f64>,
        /// Which way it turns.
        direction: TurnDirection,
    },
    /// A clothoid: curvature changes linearly in arc length.
    Clothoid {
        /// Length, m (> 0).
        length_m: f64,
        /// Signed curvature at the start, 1/m (left positive).
        curvature_start_1pm: f64,
        /// Signed curvature at the end, 1/m (left positive).
        curvature_end_1pm: f64,
    },
}

impl Segment {
    /// The curvature piece of this segment; `at` names it in errors (`segments[3]`).
    pub(crate) fn piece(&self, at: &str) -> Result<Piece, RoadError> {
        let f = |name: &str| format!("{at}.{name}");
        Ok(match *self {
            Segment::Straight { length_m } => {
                let l = positive(&f("length_m"), length_m)?;
                in_range(&f("length_m"), l, (0.0, MAX_ROAD_LENGTH_M), " m")?;
                Piece { length_m: l, kappa_start_1pm: 0.0, kappa_end_1pm: 0.0 }
            }
            Segment::Arc { radius_m, angle_rad, angle_deg, length_m, direction } => {
                let r = positive(&f("radius_m"), radius_m)?;
                let (given, v, l) = match (angle_rad, angle_deg, length_m) {
                    (Some(a), None, None) => ("angle_rad", a, r * positive(&f("angle_rad"), a)?),
                    (None, Some(a), None) => ("angle_deg", a, r * positive(&f("angle_deg"), a)?.to_radians()),
                    (None, None, Some(l)) => ("length_m", l, positive(&f("length_m"), l)?),
                    _ => {
                        return Err(RoadError::OutOfRange {
                            field: at.to_string(),
                            value: f64::NAN,
                            reason: "an arc needs exactly one of `angle_rad`, `angle_deg`, \
                                     `length_m`"
                                .into(),
                        });
                    }
                };
                if !l.is_finite() || l > MAX_ROAD_LENGTH_M {
                    return Err(RoadError::out_of_range(
                        f(given),
                        v,
                        format!(
                            "makes an arc {} m long (radius_m × angle); a road is at most {} m long",
                            Num(l),
                            Num(MAX_ROAD_LENGTH_M)
                        ),
                    ));
                }
                let k = match direction {
                    TurnDirection::Left => 1.0 / r,
                    TurnDirection::Right => -1.0 / r,
                };
                Piece { length_m: l, kappa_start_1pm: k, kappa_end_1pm: k }
            }
            Segment::Clothoid { length_m, curvature_start_1pm, curvature_end_1pm } => Piece {
                length_m: in_range(
                    &f("length_m"),
                    positive(&f("length_m"), length_m)?,
                    (0.0, MAX_ROAD_LENGTH_M),
                    " m",
                )?,
                kappa_start_1pm: finite(&f("curvature_start_1pm"), curvature_start_1pm)?,
                kappa_end_1pm: finite(&f("curvature_end_1pm"), curvature_end_1pm)?,
            },
        })
    }
}

/// How to build a road. TOML: a table with `kind = "segments" | "csv" | "generated"` (read
/// by `super::spec_de`, so that an error names its key; unknown keys are errors).
///
/// Every kind carries `lane_width_m` (default 3.5, in [`LANE_WIDTH_M`](crate::limits::LANE_WIDTH_M))
/// and `ds_m`, the table spacing (default 0.5, in [`DS_M`](crate::limits::DS_M); the table
/// uses the largest spacing ≤ it that divides the length). A road is at most
/// [`MAX_ROAD_LENGTH_M`](crate::limits::MAX_ROAD_LENGTH_M) long, of at most
/// [`MAX_TABLE_SAMPLES`](crate::limits::MAX_TABLE_SAMPLES) samples and
/// [`MAX_ROAD_PIECES`](crate::limits::MAX_ROAD_PIECES) pieces, with |curvature| ≤
/// [`MAX_CURVATURE_1PM`](crate::limits::MAX_CURVATURE_1PM): checked before the table is
/// allocated.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RoadSpec {
    /// A list of straights, arcs and clothoids, joined end to end.
    Segments {
        /// The segments, in order along the road.
        segments: Vec<Segment>,
        /// Whether the road is a closed circuit. A closed list must end at its start (within
        /// 1e-6 × length in position and 1e-9 rad of heading mod 2π), else
        /// [`RoadError::NotClosed`].
        closed: bool,
        /// Pose of the start; default the origin, heading +x.
        #[serde(skip_serializing_if = "Option::is_none")]
        start: Option<StartPose>,
        /// Lane width, m.
        lane_width_m: f64,
        /// Requested table spacing, m.
        ds_m: f64,
    },
    /// A centreline given as points in a CSV file (see [`super::points`]).
    Csv {
        /// The file; relative paths in a TOML file are relative to that file's folder.
        path: PathBuf,
        /// Whether the last point joins back to the first.
        closed: bool,
        /// Lane width, m.
        lane_width_m: f64,
        /// Requested table spacing, m.
        ds_m: f64,
    },
    /// A random open road: a sequence of straights and arcs joined by clothoids, drawn from
    /// the caller's stream (see [`super::generate`]). Always open.
    Generated {
        /// Total length, m (> 0).
        length_m: f64,
        /// Largest |curvature|, 1/m (> 0).
        max_curvature_1pm: f64,
        /// Largest |dκ/ds|, 1/m² (> 0): curvature changes only along clothoids this steep or
        /// gentler.
        max_curvature_rate_1pm2: f64,
        /// Shortest straight or arc between transitions, m (> 0).
        min_segment_length_m: f64,
        /// Longest straight or arc between transitions, m (≥ the shortest).
        max_segment_length_m: f64,
        /// Probability that a constant-curvature stretch is a straight, in [0, 1].
        straight_probability: f64,
        /// Lane width, m.
        lane_width_m: f64,
        /// Requested table spacing, m.
        ds_m: f64,
    },
}

impl Default for RoadSpec {
    /// The default random road generator (the values of `configs/roads/generated.toml`):
    /// 1500 m, enough for 1000 steps at 20 m/s and 0.05 s plus preview; radius ≥ 60 m;
    /// curvature rate ≤ 1/(60·40) 1/m², i.e. a full 60 m turn-in over at least 40 m.
    fn default() -> Self {
        RoadSpec::Generated {
            length_m: 1500.0,
            max_curvature_1pm: 1.0 / 60.0,
            max_curvature_rate_1pm2: 1.0 / 2400.0,
            min_segment_length_m: super::generate::default_min_segment_length_m(),
            max_segment_length_m: super::generate::default_max_segment_length_m(),
            straight_probability: super::generate::default_straight_probability(),
            lane_width_m: DEFAULT_LANE_WIDTH_M,
            ds_m: DEFAULT_DS_M,
        }
    }
}

/// The lane width and requested spacing of every kind, in their ranges.
fn check_lane_and_spacing(lane_width_m: f64, ds_m: f64) -> Result<(), RoadError> {
    positive("lane_width_m", lane_width_m)?;
    positive("ds_m", ds_m)?;
    in_range("lane_width_m", lane_width_m, LANE_WIDTH_M, " m")?;
    in_range("ds_m", ds_m, DS_M, " m")?;
    Ok(())
}

impl RoadSpec {
    /// Reads a road spec from a TOML file. Errors name the file and, from the parser, the key
    /// and value. A relative CSV `path` is resolved against the TOML file's folder.
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<Self, RoadError> {
        let path = path.as_ref();
        let text = crate::limits::read_text_capped(path, crate::limits::MAX_TOML_BYTES)
            .map_err(|message| RoadError::Io { path: path.to_path_buf(), message })?;
        let mut spec = Self::from_toml_str(&text).map_err(|e| match e {
            RoadError::Toml { message, .. } => RoadError::Toml { path: path.to_path_buf(), message },
            other => other,
        })?;
        if let RoadSpec::Csv { path: csv, .. } = &mut spec {
            // `join` keeps an absolute path as it is.
            *csv = path.parent().unwrap_or(Path::new("")).join(&*csv);
        }
        Ok(spec)
    }

    /// Parses a road spec from TOML text (a CSV `path` is kept as written). The error names
    /// the key path, the value and the line.
    pub fn from_toml_str(text: &str) -> Result<Self, RoadError> {
        let err = |message: String| RoadError::Toml { path: PathBuf::from("<string>"), message };
        let de = toml::Deserializer::parse(text).map_err(|e| err(e.to_string().trim_end().to_owned()))?;
        serde_path_to_error::deserialize(de).map_err(|e| {
            let table = toml::from_str::<toml::Table>(text).ok();
            err(crate::error::de_message(Some(text), table.as_ref(), e))
        })
    }

    /// Checks the values that size a road, before anything is read, drawn or allocated: the
    /// lane width and spacing of every kind, and a generated road's length and pieces.
    pub fn check_sizes(&self) -> Result<(), RoadError> {
        check_lane_and_spacing(self.lane_width_m(), self.ds_m())?;
        self.generator().map_or(Ok(()), |g| g.validate(self.ds_m()))
    }

    /// The generator of a generated road (None for a fixed one).
    fn generator(&self) -> Option<Generator> {
        match *self {
            RoadSpec::Generated {
                length_m,
                max_curvature_1pm,
                max_curvature_rate_1pm2,
                min_segment_length_m,
                max_segment_length_m,
                straight_probability,
                ..
            } => Some(Generator {
                length_m,
                max_curvature_1pm,
                max_curvature_rate_1pm2,
                min_segment_length_m,
                max_segment_length_m,
                straight_probability,
            }),
            _ => None,
        }
    }

    /// The requested table spacing of roads built from this spec, m.
    pub fn ds_m(&self) -> f64 {
        match self {
            RoadSpec::Segments { ds_m, .. } | RoadSpec::Csv { ds_m, .. } | RoadSpec::Generated { ds_m, .. } => *ds_m,
        }
    }

    /// Table samples of each road of this spec when it is known before building (a
    /// generated road: length / spacing), for the size check of a pool.
    pub fn samples_per_road(&self) -> Option<f64> {
        match self {
            RoadSpec::Generated { length_m, ds_m, .. } => {
                Some(super::build::table_intervals(*length_m, *ds_m, false) + 1.0)
            }
            _ => None,
        }
    }

    /// Whether building draws from the random stream (generated roads). Fixed roads build the
    /// same table whatever the stream.
    pub fn is_random(&self) -> bool {
        matches!(self, RoadSpec::Generated { .. })
    }

    /// The lane width of roads built from this spec, m.
    pub fn lane_width_m(&self) -> f64 {
        match self {
            RoadSpec::Segments { lane_width_m, .. }
            | RoadSpec::Csv { lane_width_m, .. }
            | RoadSpec::Generated { lane_width_m, .. } => *lane_width_m,
        }
    }

    /// Builds the road. Only [`RoadSpec::Generated`] draws from `rng`.
    pub fn build<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<Road, RoadError> {
        match self {
            RoadSpec::Segments { segments, closed, start, lane_width_m, ds_m } => {
                check_lane_and_spacing(*lane_width_m, *ds_m)?;
                if segments.len() > MAX_ROAD_PIECES {
                    return Err(RoadError::out_of_range(
                        "segments",
                        segments.len() as f64,
                        format!("a road has at most {MAX_ROAD_PIECES} segments"),
                    ));
                }
                let pieces = segments
                    .iter()
                    .enumerate()
                    .map(|(j, s)| s.piece(&format!("segments[{j}]")))
                    .collect::<Result<Vec<_>, _>>()?;
                let closure = if *closed { Closure::Strict } else { Closure::Open };
                Road::from_pieces(start.unwrap_or_default(), &pieces, *ds_m, *lane_width_m, closure, "segments")
            }
            RoadSpec::Csv { path, closed, lane_width_m, ds_m } => {
                check_lane_and_spacing(*lane_width_m, *ds_m)?;
                let points = super::points::read_points(path)?;
                let (start, pieces) = super::points::pieces_from_points(path, &points, *closed)?;
                let closure = if *closed { Closure::Spread } else { Closure::Open };
                Road::from_pieces(start, &pieces, *ds_m, *lane_width_m, closure, "point pieces")
            }
            RoadSpec::Generated { lane_width_m, ds_m, .. } => {
                self.check_sizes()?;
                let generator = self.generator().expect("a generated road has a generator");
                let pieces = generator.draw_pieces(rng);
                Road::from_pieces(
                    StartPose::default(),
                    &pieces,
                    *ds_m,
                    *lane_width_m,
                    Closure::Open,
                    "generated pieces",
                )
            }
        }
    }
}
