//! Reading [`RoadSpec`] and [`Segment`] from TOML so that every error names its key.
//!
//! Both are tables tagged by `kind`. serde's derived internally tagged enums buffer the
//! table before they look at the tag, and an error inside the buffer loses its key (a
//! wrong type in `[road.spec]` read `invalid type: sequence, expected f64`, naming no
//! key). These visitors read each value straight from the map, typed by its key, so the
//! deserializer's own key tracking (and a TOML parser's line) points at the value. The
//! fields of all kinds are read into one set of slots (their types agree across kinds),
//! then the kind says which are allowed and which are required.

use std::fmt;
use std::path::PathBuf;

use serde::de::{self, DeserializeSeed, MapAccess, Visitor};
use serde::{Deserialize, Deserializer};

use super::spec::{DEFAULT_DS_M, DEFAULT_LANE_WIDTH_M, RoadSpec, Segment, TurnDirection};
use super::table::StartPose;

/// A map key, checked against the keys allowed so far (an unknown key fails while its
/// key is read, so the error's path ends at it).
struct Key(&'static [&'static str]);

impl<'de> DeserializeSeed<'de> for Key {
    type Value = &'static str;
    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        d.deserialize_identifier(self)
    }
}

impl<'de> Visitor<'de> for Key {
    type Value = &'static str;
    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a field name")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<Self::Value, E> {
        self.0.iter().find(|k| **k == v).copied().ok_or_else(|| E::unknown_field(v, self.0))
    }
}

/// Stores `value` in `slot`, failing on a repeated key.
fn put<T, E: de::Error>(slot: &mut Option<T>, key: &'static str, value: T) -> Result<(), E> {
    if slot.is_some() {
        return Err(E::duplicate_field(key));
    }
    *slot = Some(value);
    Ok(())
}

fn required<T, E: de::Error>(slot: Option<T>, key: &'static str) -> Result<T, E> {
    slot.ok_or_else(|| E::missing_field(key))
}

/// Fails naming the first key in `present` that `kind` does not allow.
fn only<E: de::Error>(kind: &str, present: &[(&'static str, bool)], allowed: &[&'static str]) -> Result<(), E> {
    match present.iter().find(|(k, set)| *set && !allowed.contains(k)) {
        None => Ok(()),
        Some((k, _)) => Err(E::custom(format_args!(
            "unknown field `{k}` for kind = \"{kind}\", expected one of {}",
            allowed.iter().map(|a| format!("`{a}`")).collect::<Vec<_>>().join(", ")
        ))),
    }
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
enum RoadKind {
    Segments,
    Csv,
    Generated,
}

const ROAD_FIELDS: &[&str] = &[
    "kind",
    "segments",
    "closed",
    "start",
    "path",
    "length_m",
    "max_curvature_1pm",
    "max_curvature_rate_1pm2",
    "min_segment_length_m",
    "max_segment_length_m",
    "straight_probability",
    "lane_width_m",
    "ds_m",
];
const SEGMENTS_FIELDS: &[&str] = &["kind", "segments", "closed", "start", "lane_width_m", "ds_m"];
const CSV_FIELDS: &[&str] = &["kind", "path", "closed", "lane_width_m", "ds_m"];
const GENERATED_FIELDS: &[&str] = &[
    "kind",
    "length_m",
    "max_curvature_1pm",
    "max_curvature_rate_1pm2",
    "min_segment_length_m",
    "max_segment_length_m",
    "straight_probability",
    "lane_width_m",
    "ds_m",
];

impl RoadKind {
    fn fields(self) -> &'static [&'static str] {
        match self {
            Self::Segments => SEGMENTS_FIELDS,
            Self::Csv => CSV_FIELDS,
            Self::Generated => GENERATED_FIELDS,
        }
    }
    fn name(self) -> &'static str {
        match self {
            Self::Segments => "segments",
            Self::Csv => "csv",
            Self::Generated => "generated",
        }
    }
}

struct RoadSpecVisitor;

impl<'de> Visitor<'de> for RoadSpecVisitor {
    type Value = RoadSpec;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a road table with `kind` = \"segments\", \"csv\" or \"generated\"")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<RoadSpec, A::Error> {
        let mut kind: Option<RoadKind> = None;
        let mut segments: Option<Vec<Segment>> = None;
        let mut closed: Option<bool> = None;
        let mut start: Option<StartPose> = None;
        let mut path: Option<PathBuf> = None;
        let (mut length_m, mut kmax, mut rate) = (None, None, None);
        let (mut min_seg, mut max_seg, mut p_straight) = (None, None, None);
        let (mut lane_width_m, mut ds_m): (Option<f64>, Option<f64>) = (None, None);
        loop {
            let allowed = kind.map_or(ROAD_FIELDS, RoadKind::fields);
            let Some(key) = map.next_key_seed(Key(allowed))? else { break };
            match key {
                "kind" => put(&mut kind, key, map.next_value()?)?,
                "segments" => put(&mut segments, key, map.next_value()?)?,
                "closed" => put(&mut closed, key, map.next_value()?)?,
                "start" => put(&mut start, key, map.next_value()?)?,
                "path" => put(&mut path, key, map.next_value()?)?,
                "length_m" => put(&mut length_m, key, map.next_value()?)?,
                "max_curvature_1pm" => put(&mut kmax, key, map.next_value()?)?,
                "max_curvature_rate_1pm2" => put(&mut rate, key, map.next_value()?)?,
                "min_segment_length_m" => put(&mut min_seg, key, map.next_value()?)?,
                "max_segment_length_m" => put(&mut max_seg, key, map.next_value()?)?,
                "straight_probability" => put(&mut p_straight, key, map.next_value()?)?,
                "lane_width_m" => put(&mut lane_width_m, key, map.next_value()?)?,
                "ds_m" => put(&mut ds_m, key, map.next_value()?)?,
                _ => unreachable!("Key admits only the listed fields"),
            }
        }
        let kind = required(kind, "kind")?;
        // Keys read before `kind` were checked against every kind's fields only.
        let present = [
            ("segments", segments.is_some()),
            ("closed", closed.is_some()),
            ("start", start.is_some()),
            ("path", path.is_some()),
            ("length_m", length_m.is_some()),
            ("max_curvature_1pm", kmax.is_some()),
            ("max_curvature_rate_1pm2", rate.is_some()),
            ("min_segment_length_m", min_seg.is_some()),
            ("max_segment_length_m", max_seg.is_some()),
            ("straight_probability", p_straight.is_some()),
        ];
        only(kind.name(), &present, kind.fields())?;
        let lane_width_m = lane_width_m.unwrap_or(DEFAULT_LANE_WIDTH_M);
        let ds_m = ds_m.unwrap_or(DEFAULT_DS_M);
        let closed = closed.unwrap_or(false);
        Ok(match kind {
            RoadKind::Segments => {
                RoadSpec::Segments { segments: required(segments, "segments")?, closed, start, lane_width_m, ds_m }
            }
            RoadKind::Csv => RoadSpec::Csv { path: required(path, "path")?, closed, lane_width_m, ds_m },
            RoadKind::Generated => RoadSpec::Generated {
                length_m: required(length_m, "length_m")?,
                max_curvature_1pm: required(kmax, "max_curvature_1pm")?,
                max_curvature_rate_1pm2: required(rate, "max_curvature_rate_1pm2")?,
                min_segment_length_m: min_seg.unwrap_or_else(super::generate::default_min_segment_length_m),
                max_segment_length_m: max_seg.unwrap_or_else(super::generate::default_max_segment_length_m),
                straight_probability: p_straight.unwrap_or_else(super::generate::default_straight_probability),
                lane_width_m,
                ds_m,
            },
        })
    }
}

impl<'de> Deserialize<'de> for RoadSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_map(RoadSpecVisitor)
    }
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
enum SegmentKind {
    Straight,
    Arc,
    Clothoid,
}

const SEGMENT_FIELDS: &[&str] = &[
    "kind",
    "length_m",
    "radius_m",
    "angle_rad",
    "angle_deg",
    "direction",
    "curvature_start_1pm",
    "curvature_end_1pm",
];
const STRAIGHT_FIELDS: &[&str] = &["kind", "length_m"];
const ARC_FIELDS: &[&str] = &["kind", "radius_m", "angle_rad", "angle_deg", "length_m", "direction"];
const CLOTHOID_FIELDS: &[&str] = &["kind", "length_m", "curvature_start_1pm", "curvature_end_1pm"];

impl SegmentKind {
    fn fields(self) -> &'static [&'static str] {
        match self {
            Self::Straight => STRAIGHT_FIELDS,
            Self::Arc => ARC_FIELDS,
            Self::Clothoid => CLOTHOID_FIELDS,
        }
    }
    fn name(self) -> &'static str {
        match self {
            Self::Straight => "straight",
            Self::Arc => "arc",
            Self::Clothoid => "clothoid",
        }
    }
}

struct SegmentVisitor;

impl<'de> Visitor<'de> for SegmentVisitor {
    type Value = Segment;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a segment table with `kind` = \"straight\", \"arc\" or \"clothoid\"")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Segment, A::Error> {
        let mut kind: Option<SegmentKind> = None;
        let (mut length_m, mut radius_m, mut angle_rad, mut angle_deg) = (None, None, None, None);
        let mut direction: Option<TurnDirection> = None;
        let (mut k0, mut k1): (Option<f64>, Option<f64>) = (None, None);
        loop {
            let allowed = kind.map_or(SEGMENT_FIELDS, SegmentKind::fields);
            let Some(key) = map.next_key_seed(Key(allowed))? else { break };
            match key {
                "kind" => put(&mut kind, key, map.next_value()?)?,
                "length_m" => put(&mut length_m, key, map.next_value()?)?,
                "radius_m" => put(&mut radius_m, key, map.next_value()?)?,
                "angle_rad" => put(&mut angle_rad, key, map.next_value()?)?,
                "angle_deg" => put(&mut angle_deg, key, map.next_value()?)?,
                "direction" => put(&mut direction, key, map.next_value()?)?,
                "curvature_start_1pm" => put(&mut k0, key, map.next_value()?)?,
                "curvature_end_1pm" => put(&mut k1, key, map.next_value()?)?,
                _ => unreachable!("Key admits only the listed fields"),
            }
        }
        let kind = required(kind, "kind")?;
        let present = [
            ("length_m", length_m.is_some()),
            ("radius_m", radius_m.is_some()),
            ("angle_rad", angle_rad.is_some()),
            ("angle_deg", angle_deg.is_some()),
            ("direction", direction.is_some()),
            ("curvature_start_1pm", k0.is_some()),
            ("curvature_end_1pm", k1.is_some()),
        ];
        only(kind.name(), &present, kind.fields())?;
        Ok(match kind {
            SegmentKind::Straight => Segment::Straight { length_m: required(length_m, "length_m")? },
            SegmentKind::Arc => Segment::Arc {
                radius_m: required(radius_m, "radius_m")?,
                angle_rad,
                angle_deg,
                length_m,
                direction: required(direction, "direction")?,
            },
            SegmentKind::Clothoid => Segment::Clothoid {
                length_m: required(length_m, "length_m")?,
                curvature_start_1pm: required(k0, "curvature_start_1pm")?,
                curvature_end_1pm: required(k1, "curvature_end_1pm")?,
            },
        })
    }
}

impl<'de> Deserialize<'de> for Segment {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_map(SegmentVisitor)
    }
}
