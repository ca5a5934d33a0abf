//! Task configs from Python: a built-in id, a TOML file or text, or a dict, with overrides
//! (dotted keys or nested dicts) converted to TOML and merged (see
//! `BatchEngine.__init__`).

use std::path::PathBuf;

use carpool_env::config::{read_config_file, set_path};
use carpool_env::{EnvError, TaskConfig};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use crate::errors::{CoreError, call_detached};

pub(crate) fn describe(obj: &Bound<'_, PyAny>) -> String {
    let repr = obj.repr().map(|r| r.to_string()).unwrap_or_else(|_| "<unrepresentable>".to_owned());
    let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".to_owned());
    format!("{repr} (type {ty})")
}

/// A Python value as a TOML value; `key` names it in errors.
pub(crate) fn to_toml(obj: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    let py = obj.py();
    if obj.is_none() {
        return Err(CoreError::Config(format!("config key `{key}`: None is not a config value")).into());
    }
    if obj.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(obj.extract::<bool>()?));
    }
    if obj.is_instance_of::<PyInt>() {
        let v = obj.extract::<i64>().map_err(|_| {
            CoreError::Config(format!("config key `{key}`: integer {} does not fit in 64 bits", describe(obj)))
        })?;
        return Ok(toml::Value::Integer(v));
    }
    if obj.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(obj.extract::<f64>()?));
    }
    if let Ok(s) = obj.cast::<PyString>() {
        return Ok(toml::Value::String(s.to_string()));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut table = toml::Table::new();
        for (k, v) in d.iter() {
            let k = k.cast::<PyString>().map_err(|_| {
                CoreError::Config(format!("config key `{key}`: table keys must be str, got {}", describe(&k)))
            })?;
            let k = k.to_string();
            let v = to_toml(&v, &format!("{key}.{k}"))?;
            table.insert(k, v);
        }
        return Ok(toml::Value::Table(table));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let mut items = Vec::new();
        for (i, v) in obj.try_iter()?.enumerate() {
            items.push(to_toml(&v?, &format!("{key}[{i}]"))?);
        }
        return Ok(toml::Value::Array(items));
    }
    // numpy scalars and arrays, os.PathLike.
    let np = py.import("numpy")?;
    if obj.is_instance(&np.getattr("generic")?)? || obj.is_instance(&np.getattr("ndarray")?)? {
        return to_toml(&obj.call_method0("tolist")?, key);
    }
    if let Ok(p) = obj.extract::<PathBuf>() {
        return Ok(toml::Value::String(p.to_string_lossy().into_owned()));
    }
    Err(CoreError::Config(format!(
        "config key `{key}`: {} is not a config value (use bool, int, float, str, list or dict)",
        describe(obj)
    ))
    .into())
}

/// Applies one override; a dict value merges key by key (dotted paths below `key`),
/// except a dict with a `kind` key (a tagged table such as a road spec), which
/// replaces the table at `key` whole.
pub(crate) fn apply_override(table: &mut toml::Table, key: &str, value: &Bound<'_, PyAny>) -> PyResult<()> {
    if let Ok(d) = value.cast::<PyDict>()
        && !d.contains("kind")?
        && !d.is_empty()
    {
        for (k, v) in d.iter() {
            let k = k.cast::<PyString>().map_err(|_| {
                CoreError::Config(format!("config key `{key}`: table keys must be str, got {}", describe(&k)))
            })?;
            apply_override(table, &format!("{key}.{k}"), &v)?;
        }
        return Ok(());
    }
    let v = to_toml(value, key)?;
    set_path(table, key, v).map_err(CoreError::from)?;
    Ok(())
}

/// The task config and the overrides to set on top of it: `(origin, config table,
/// overrides table)`. The config is a built-in task id, a path, a dict, TOML text or the
/// default; the overrides, a dict of dotted keys or nested dicts, become one table
/// merged later by [`carpool_env::splits::merge_overrides`].
pub(crate) fn resolve_config(
    config: Option<&Bound<'_, PyAny>>,
    toml_text: Option<&str>,
    overrides: Option<&Bound<'_, PyAny>>,
) -> PyResult<(String, toml::Table, toml::Table)> {
    let (origin, table) = match (config, toml_text) {
        (Some(_), Some(_)) => {
            return Err(CoreError::Config("give `config` or `toml`, not both".into()).into());
        }
        (None, Some(text)) => {
            let t: toml::Table = toml::from_str(text)
                .map_err(|e| CoreError::from(EnvError::Config { origin: "toml".into(), message: e.to_string() }))?;
            ("toml".to_owned(), t)
        }
        (None, None) => ("config".to_owned(), toml::Table::new()),
        (Some(c), None) if c.is_none() => ("config".to_owned(), toml::Table::new()),
        (Some(c), None) => {
            let builtin = c.cast::<PyString>().ok().and_then(|s| carpool_env::tasks::builtin(&s.to_string()));
            if let Some(task) = builtin {
                let origin = format!("{} ({})", task.id, task.file);
                let t: toml::Table = toml::from_str(task.toml).map_err(|e| {
                    CoreError::from(EnvError::Config { origin: origin.clone(), message: e.to_string() })
                })?;
                (origin, t)
            } else if let Ok(d) = c.cast::<PyDict>() {
                match to_toml(d.as_any(), "config")? {
                    toml::Value::Table(t) => ("config".to_owned(), t),
                    _ => unreachable!("a dict converts to a table"),
                }
            } else if let Ok(p) = c.extract::<PathBuf>() {
                let origin = p.display().to_string();
                // Capped: `/dev/zero` or a huge file is an error, not an abort.
                let text = read_config_file(&p).map_err(CoreError::from)?;
                let t: toml::Table = toml::from_str(&text).map_err(|e| {
                    CoreError::from(EnvError::Config { origin: origin.clone(), message: e.to_string() })
                })?;
                (origin, t)
            } else {
                return Err(CoreError::InputType(format!(
                    "`config` must be None, a path to a TOML file or a dict, got {}",
                    describe(c)
                ))
                .into());
            }
        }
    };
    let mut over = toml::Table::new();
    let mut origin = origin;
    if let Some(o) = overrides.filter(|o| !o.is_none()) {
        let d = o.cast::<PyDict>().map_err(|_| {
            CoreError::InputType(format!("`overrides` must be a dict of config keys, got {}", describe(o)))
        })?;
        if !d.is_empty() {
            // A bad key may come from either: the errors say both.
            origin = format!("{origin} (with overrides)");
        }
        for (k, v) in d.iter() {
            let k = k
                .cast::<PyString>()
                .map_err(|_| CoreError::Config(format!("override keys must be str, got {}", describe(&k))))?
                .to_string();
            apply_override(&mut over, &k, &v)?;
        }
    }
    Ok((origin, table, over))
}

/// The task of `table` (from `origin`), resolved to `split` when one is named, with the
/// overrides set on top; and the splits of the task as written.
pub(crate) fn build_config(
    origin: &str,
    mut table: toml::Table,
    over: &toml::Table,
    split: Option<&str>,
) -> Result<(TaskConfig, std::collections::BTreeMap<String, carpool_env::splits::Split>), CoreError> {
    use carpool_env::splits::merge_overrides;
    match split {
        None => {
            merge_overrides(&mut table, over);
            let cfg = TaskConfig::from_table(origin, table)?;
            let splits = cfg.splits.clone();
            Ok((cfg, splits))
        }
        Some(name) => {
            let task = TaskConfig::from_table(origin, table)?;
            let mut resolved = task.with_split(origin, name)?.to_table();
            merge_overrides(&mut resolved, over);
            Ok((TaskConfig::from_table(&format!("{origin}, split {name}"), resolved)?, task.splits))
        }
    }
}

/// `resolve_task_config(config=None, toml=None, split=None, overrides=None)`: the task
/// config as the engine would run it, resolved TOML text (every key, its splits, the
/// split applied and the overrides on top), validated but not built (no road, no
/// vehicle presets loaded): cheap. The arguments are those of `BatchEngine`; errors are
/// the same `ConfigError`s.
#[pyfunction]
#[pyo3(signature = (config=None, toml=None, split=None, overrides=None))]
pub(crate) fn resolve_task_config(
    py: Python<'_>,
    config: Option<&Bound<'_, PyAny>>,
    toml: Option<&str>,
    split: Option<String>,
    overrides: Option<&Bound<'_, PyAny>>,
) -> PyResult<String> {
    let (origin, table, over) = resolve_config(config, toml, overrides)?;
    call_detached(py, move || -> Result<_, CoreError> {
        Ok(build_config(&origin, table, &over, split.as_deref())?.0.to_toml_string())
    })
}
