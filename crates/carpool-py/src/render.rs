//! Rendering of one env of a `BatchEngine` (`BatchEngine.render`, `BatchEngine.vehicle_pose`):
//! reads the env's snapshot and road under the engine's lock, then draws with
//! `carpool_env::render` with the GIL released.

use carpool_batch::Engine;
use carpool_env::LaneKeeping;
use carpool_env::render::{RenderOptions, render, to_rgb};
use numpy::{PyArray1, PyArray3, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::{CoreError, call_detached};

fn check_index(engine: &Engine<LaneKeeping>, index: i64) -> Result<usize, CoreError> {
    let n = engine.num_envs();
    if index < 0 || index as usize >= n {
        return Err(CoreError::Input(format!("env index {index} is out of range for {n} envs")));
    }
    Ok(index as usize)
}

/// The recent path argument: None or a float64 (K, 2) array of (x, y) positions, m.
fn path_points(path: Option<&Bound<'_, PyAny>>) -> PyResult<Vec<(f64, f64)>> {
    let Some(p) = path.filter(|p| !p.is_none()) else { return Ok(Vec::new()) };
    let u = p
        .cast::<PyUntypedArray>()
        .map_err(|_| CoreError::InputType("`path` must be a float64 numpy array of shape (K, 2)".into()))?;
    let shape = u.shape().to_vec();
    if !(shape.len() == 2 && shape[1] == 2) {
        return Err(CoreError::Input(format!("`path` must have shape (K, 2), got {shape:?}")).into());
    }
    let a = p
        .cast::<numpy::PyArray2<f64>>()
        .map_err(|_| CoreError::InputType(format!("`path` must have dtype float64, got {}", u.dtype())))?;
    let r = a.try_readonly().map_err(|e| CoreError::Input(e.to_string()))?;
    let s = r.as_slice().map_err(|_| CoreError::Input("`path` must be C-contiguous".into()))?;
    Ok(s.chunks_exact(2).map(|c| (c[0], c[1])).collect())
}

/// Env `index`'s picture as a uint8 (height, width, 3) array.
pub(crate) fn render_env<'py>(
    py: Python<'py>,
    engine: &Engine<LaneKeeping>,
    index: i64,
    path: Option<&Bound<'py, PyAny>>,
    opts: RenderOptions,
) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let i = check_index(engine, index)?;
    let pts = path_points(path)?;
    opts.validate().map_err(|e| CoreError::Input(e.to_string()))?;
    let task = engine.task();
    let (block, lane_i, lane) = engine.env(i);
    let snap = task.snapshot(block, lane_i, lane);
    let road = task.roads()[snap.road as usize].clone();
    let rgb = call_detached(py, move || -> Result<Vec<u8>, CoreError> {
        let pm = render(&road, &snap, &pts, &opts).map_err(|e| CoreError::Input(e.to_string()))?;
        Ok(to_rgb(&pm))
    })?;
    let (h, w) = (opts.height_px as usize, opts.width_px as usize);
    PyArray1::from_vec(py, rgb).reshape([h, w, 3])
}

/// Env `index`'s pose: (x_m, y_m, yaw_rad, steer_rad, vx_mps, road_index, s_m, episode_step).
pub(crate) fn pose(engine: &Engine<LaneKeeping>, index: i64) -> PyResult<(f64, f64, f64, f64, f64, u32, f64, u32)> {
    let i = check_index(engine, index)?;
    let (block, lane_i, lane) = engine.env(i);
    let s = engine.task().snapshot(block, lane_i, lane);
    Ok((s.state.x_m, s.state.y_m, s.state.yaw_rad, s.steer_rad, s.vx_mps, s.road, s.s_m, engine.episode_steps()[i]))
}
