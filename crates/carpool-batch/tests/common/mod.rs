//! Helpers shared by the engine tests.
#![allow(dead_code)]

use std::sync::Arc;

use carpool_batch::{AutoresetMode, Engine, EngineConfig, Seeds, StepBuffers};
use carpool_env::{BlockTask, LaneKeeping, TaskConfig};

/// Everything one step returned, for comparisons.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    pub obs: Vec<f32>,
    pub reward: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub terms: Vec<f32>,
    pub status: Vec<u8>,
    pub final_obs: Vec<f32>,
}

impl Outputs {
    pub fn new(n: usize, od: usize, nt: usize) -> Self {
        Self {
            obs: vec![0.0; n * od],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            terms: vec![0.0; n * nt],
            status: vec![0; n],
            final_obs: vec![0.0; n * od],
        }
    }

    pub fn buffers(&mut self) -> StepBuffers<'_> {
        StepBuffers {
            obs: &mut self.obs,
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            terms: Some(&mut self.terms),
            status: Some(&mut self.status),
            final_obs: Some(&mut self.final_obs),
        }
    }

    /// The bits of every float, so NaN == NaN and -0 != +0.
    pub fn bits(&self) -> (Vec<u32>, Vec<u32>, Vec<bool>, Vec<bool>, Vec<u32>, Vec<u8>) {
        (
            self.obs.iter().map(|v| v.to_bits()).collect(),
            self.reward.iter().map(|v| v.to_bits()).collect(),
            self.terminated.clone(),
            self.truncated.clone(),
            self.terms.iter().map(|v| v.to_bits()).collect(),
            self.status.clone(),
        )
    }
}

pub fn task(cfg: TaskConfig) -> Arc<LaneKeeping> {
    Arc::new(LaneKeeping::new(cfg).expect("valid task"))
}

pub fn engine(task: &Arc<LaneKeeping>, n: usize, threads: usize, mode: AutoresetMode) -> Engine<LaneKeeping> {
    let mut cfg = EngineConfig::new(n);
    cfg.num_threads = Some(threads);
    cfg.autoreset = mode;
    Engine::new(task.clone(), &cfg).expect("valid engine")
}

/// A deterministic, varied action for env i at step t: some envs steer hard enough to
/// leave the lane, so episodes end and autoreset runs.
pub fn action(i: usize, t: usize) -> f32 {
    let phase = (i as f32) * 0.37 + (t as f32) * 0.05;
    let amp = if i.is_multiple_of(5) { 0.9 } else { 0.05 };
    amp * phase.sin()
}

pub fn actions(n: usize, ad: usize, t: usize) -> Vec<f32> {
    (0..n * ad).map(|k| action(k / ad, t)).collect()
}

/// Runs `steps` steps from `Seeds::Base(seed)` and returns every step's outputs.
pub fn rollout(e: &mut Engine<LaneKeeping>, seed: u64, steps: usize) -> Vec<Outputs> {
    let spec = e.task().spec().clone();
    let n = e.num_envs();
    let mut out = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    e.reset(Seeds::Base(seed), None, &mut out.obs).unwrap();
    let mut all = vec![out.clone()];
    for t in 0..steps {
        let a = actions(n, spec.action_dim(), t);
        e.step(&a, out.buffers()).unwrap();
        all.push(out.clone());
    }
    all
}
