//! Typed errors of the environment crate.
//!
//! Every config error names its origin (the file, or `config`/`toml` for a dict or text
//! from Python), the key as a dotted path (`road.spec.length_m`) and the value.

use carpool_dynamics::DynamicsError;
use carpool_dynamics::preset::PresetError;

use crate::road::RoadError;

/// Why a configuration or a call was rejected.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A config file or text did not parse (unknown key, wrong type, bad value). The
    /// message names the key path and the value (and the line, for a text).
    #[error("{origin}: {message}")]
    Config { origin: String, message: String },
    /// A config value parsed but is invalid.
    #[error("{origin}: invalid `{key}` = {value}: {reason}")]
    InvalidValue { origin: String, key: String, value: String, reason: String },
    /// A vehicle preset named by a config key (`vehicle`, `randomization.presets[0].name`)
    /// could not be loaded; the preset error names the preset file.
    #[error("{origin}: invalid `{key}` = {value:?}: {source}")]
    Preset { origin: String, key: String, value: String, source: Box<PresetError> },
    /// Invalid vehicle parameters.
    #[error(transparent)]
    Vehicle(#[from] DynamicsError),
    /// The task's road could not be built; field names in `source` are dotted paths of
    /// the task (`road.spec.segments[2].length_m`).
    #[error("{origin}: {}{source}", road_key(source))]
    Road { origin: String, source: RoadError },
}

/// The key an error without a field of its own is about, as a prefix of its message.
fn road_key(e: &RoadError) -> &'static str {
    match e {
        RoadError::Io { .. } | RoadError::Toml { .. } | RoadError::Csv { .. } | RoadError::TooFewPoints { .. } => {
            "invalid `road.spec.path`: "
        }
        RoadError::NotClosed { .. } => "invalid `road.spec.closed` = true: ",
        _ => "",
    }
}

impl EnvError {
    pub(crate) fn invalid(origin: &str, key: &str, value: impl std::fmt::Display, reason: &str) -> Self {
        Self::InvalidValue {
            origin: origin.to_owned(),
            key: key.to_owned(),
            value: value.to_string(),
            reason: reason.to_owned(),
        }
    }

    /// A road error of the task read from `origin`, its fields under `road.spec`.
    pub(crate) fn road(origin: &str, e: RoadError) -> Self {
        Self::Road { origin: origin.to_owned(), source: e.under("road.spec.") }
    }

    /// A preset error of the config key `key` = `value`.
    pub(crate) fn preset(origin: &str, key: &str, value: &str, e: PresetError) -> Self {
        Self::Preset { origin: origin.to_owned(), key: key.to_owned(), value: value.to_owned(), source: Box::new(e) }
    }

    /// This error of the task resolved to split `name`, its key named where the split
    /// sets it (`splits.<name>.set.randomization.speed`) when the split's `set` table
    /// sets that key or a table or value above it: that is where the value to edit is.
    /// Keys the split leaves to the task keep their task names.
    pub(crate) fn in_split(self, name: &str, set: &toml::Table) -> Self {
        let prefix = format!("splits.{name}.set.");
        let rename = |key: String| if sets_key(set, &key) { format!("{prefix}{key}") } else { key };
        match self {
            Self::InvalidValue { origin, key, value, reason } => {
                Self::InvalidValue { origin, key: rename(key), value, reason }
            }
            Self::Preset { origin, key, value, source } => Self::Preset { origin, key: rename(key), value, source },
            Self::Road { origin, source } if source.field().is_some_and(|f| sets_key(set, f)) => {
                Self::Road { origin, source: source.under(&prefix) }
            }
            // A deserialization message names its key as "invalid `key`".
            Self::Config { origin, message } => match message.split_once("invalid `") {
                Some((head, rest)) => match rest.split_once('`') {
                    Some((key, tail)) => {
                        Self::Config { origin, message: format!("{head}invalid `{}`{tail}", rename(key.to_owned())) }
                    }
                    None => Self::Config { origin, message },
                },
                None => Self::Config { origin, message },
            },
            other => other,
        }
    }
}

/// Whether `set` sets the dotted key `key` (`road.spec.segments[2].length_m`): the key
/// itself, a table holding part of it, or a value above it (set whole).
fn sets_key(set: &toml::Table, key: &str) -> bool {
    let mut at = set;
    let mut segments = key.split('.').peekable();
    while let Some(segment) = segments.next() {
        let (name, indices) = segment.split_once('[').map_or((segment, ""), |(n, i)| (n, i));
        let Some(mut value) = at.get(name) else { return false };
        for index in indices.split('[').filter(|i| !i.is_empty()) {
            let Ok(i) = index.trim_end_matches(']').parse::<usize>() else { return true };
            match value {
                toml::Value::Array(a) => match a.get(i) {
                    Some(v) => value = v,
                    None => return false,
                },
                _ => return true,
            }
        }
        match value {
            toml::Value::Table(t) if segments.peek().is_some() => at = t,
            _ => return true,
        }
    }
    true
}

/// Longest value quoted in an error, characters.
const MAX_QUOTED_CHARS: usize = 120;

/// A value as written in TOML, cut to [`MAX_QUOTED_CHARS`].
pub(crate) fn quote(v: &toml::Value) -> String {
    let s = v.to_string();
    if s.chars().count() <= MAX_QUOTED_CHARS {
        s
    } else {
        format!("{}…", s.chars().take(MAX_QUOTED_CHARS).collect::<String>())
    }
}

/// The value at `path` in `table`, if there is one.
fn lookup<'a>(table: &'a toml::Table, path: &serde_path_to_error::Path) -> Option<&'a toml::Value> {
    use serde_path_to_error::Segment;
    let mut segments = path.iter();
    let mut at = match segments.next()? {
        Segment::Map { key } => table.get(key)?,
        _ => return None,
    };
    for s in segments {
        at = match (s, at) {
            (Segment::Map { key }, toml::Value::Table(t)) => t.get(key)?,
            (Segment::Seq { index }, toml::Value::Array(a)) => a.get(*index)?,
            _ => return None,
        };
    }
    Some(at)
}

/// 1-based line of byte offset `at` in `text`.
fn line_of(text: &str, at: usize) -> usize {
    text.as_bytes()[..at.min(text.len())].iter().filter(|b| **b == b'\n').count() + 1
}

/// A deserialization error of a config read from `origin`, as [`EnvError::Config`]: the
/// key path the deserializer was at, the value there (looked up in `table`, else the
/// text the parser pointed at), the line (when read from `text`) and the reason.
pub(crate) fn de_error(
    origin: &str,
    text: Option<&str>,
    table: Option<&toml::Table>,
    e: serde_path_to_error::Error<toml::de::Error>,
) -> EnvError {
    EnvError::Config { origin: origin.to_owned(), message: de_message(text, table, e) }
}

/// The message of [`de_error`].
pub(crate) fn de_message(
    text: Option<&str>,
    table: Option<&toml::Table>,
    e: serde_path_to_error::Error<toml::de::Error>,
) -> String {
    let path = e.path().clone();
    let inner = e.into_inner();
    let span = inner.span();
    let mut message = String::new();
    if let (Some(text), Some(span)) = (text, &span) {
        message.push_str(&format!("line {}: ", line_of(text, span.start)));
    }
    let value = table.and_then(|t| lookup(t, &path)).map(quote).or_else(|| {
        let (text, span) = (text?, span?);
        text.get(span).map(|s| s.trim().to_owned())
    });
    let key = path.to_string();
    if key != "." {
        message.push_str(&format!("invalid `{key}`"));
        if let Some(v) = value {
            message.push_str(&format!(" = {v}"));
        }
        message.push_str(": ");
    }
    message.push_str(inner.message());
    message
}

/// A TOML syntax error (before any key is read) of `origin`: the parser's message, which
/// quotes the line.
pub(crate) fn syntax_error(origin: &str, e: toml::de::Error) -> EnvError {
    EnvError::Config { origin: origin.to_owned(), message: e.to_string().trim_end().to_owned() }
}

#[cfg(test)]
mod tests {
    use super::sets_key;

    #[test]
    fn a_split_sets_a_key_itself_above_or_in_part() {
        let set: toml::Table = toml::from_str(
            "speed_mps = 30.0\n[randomization]\nspeed = { high = 1.0 }\n[road.spec]\nsegments = [{ length_m = 1.0 }, 2.0]\n",
        )
        .unwrap();
        for key in [
            "speed_mps",
            "randomization.speed",
            "randomization.speed.high",
            "road.spec.segments",
            "road.spec.segments[0].length_m",
            "road.spec.segments[1].radius_m",
        ] {
            assert!(sets_key(&set, key), "{key}");
        }
        for key in ["dt_s", "randomization.mass", "randomization.speed.low", "road.spec.segments[2]", "road.kind"] {
            assert!(!sets_key(&set, key), "{key}");
        }
    }
}
