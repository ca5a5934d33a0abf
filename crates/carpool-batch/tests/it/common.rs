//! Helpers shared by the engine tests.
#![allow(dead_code)]

use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use carpool_batch::{AutoresetMode, Engine, EngineConfig, Seeds, StepBuffers};
use carpool_dynamics::simd::SimdLevel;
use carpool_env::config::NonFiniteAction;
use carpool_env::rng::EnvRng;
use carpool_env::{BlockOut, BlockTask, EnvSpec, LaneKeeping, TaskConfig};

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
pub fn rollout<T: BlockTask>(e: &mut Engine<T>, seed: u64, steps: usize) -> Vec<Outputs> {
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

/// The action that makes [`PanicTask`] panic: a valid steering command no test uses
/// otherwise.
pub const PANIC_ACTION: f32 = 0.123_456_79;

/// The lane-keeping task, except that it panics (a stand-in for a bug in a task): in
/// `step_block`, after stepping a block whose actions contain [`PANIC_ACTION`] (so that
/// block is left half-updated: physics stepped, the engine's bookkeeping not), and in
/// `reset_lane` while `panic_on_reset` is set.
#[derive(Debug)]
pub struct PanicTask {
    pub inner: LaneKeeping,
    pub panic_on_reset: AtomicBool,
}

impl PanicTask {
    pub fn new(cfg: TaskConfig) -> Arc<Self> {
        Arc::new(Self { inner: LaneKeeping::new(cfg).expect("valid task"), panic_on_reset: AtomicBool::new(false) })
    }
}

impl BlockTask for PanicTask {
    type Block = <LaneKeeping as BlockTask>::Block;
    type Lane = <LaneKeeping as BlockTask>::Lane;

    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }
    fn param_names(&self) -> &[&'static str] {
        self.inner.param_names()
    }
    fn new_block(&self) -> Self::Block {
        self.inner.new_block()
    }
    fn new_lane(&self) -> Self::Lane {
        self.inner.new_lane()
    }
    fn reset_lane(
        &self,
        block: &mut Self::Block,
        index: usize,
        lane: &mut Self::Lane,
        rng: &mut EnvRng,
        obs: &mut [f32],
    ) {
        assert!(!self.panic_on_reset.load(Ordering::Relaxed), "injected panic in reset_lane");
        self.inner.reset_lane(block, index, lane, rng, obs);
    }
    fn step_block(
        &self,
        simd: SimdLevel,
        block: &mut Self::Block,
        lanes: &mut [Self::Lane],
        rngs: &mut [EnvRng],
        actions: &[f32],
        skip: u8,
        out: BlockOut<'_>,
    ) {
        self.inner.step_block(simd, block, lanes, rngs, actions, skip, out);
        assert!(!actions.contains(&PANIC_ACTION), "injected panic in step_block");
    }
    fn integrate_block(&self, simd: SimdLevel, block: &mut Self::Block) {
        self.inner.integrate_block(simd, block);
    }
    fn non_finite_actions(&self) -> NonFiniteAction {
        self.inner.non_finite_actions()
    }
    fn write_params(&self, block: &Self::Block, index: usize, lane: &Self::Lane, out: &mut [f64]) {
        self.inner.write_params(block, index, lane, out);
    }
}

/// The variable that tells a child process of this test binary which test it runs alone.
const ALONE_VAR: &str = "CARPOOL_TEST_ALONE";

/// Whether the calling test, `name` (its path in this binary: `module::function`), should
/// run its body here: true in a child process of this test binary that runs that test
/// alone (`--exact`, one test thread). Elsewhere this runs that child, fails unless it
/// ran exactly that test and it passed, and returns false.
///
/// For tests that observe the whole process (its threads in /proc/self/task, every
/// allocation of a counting global allocator): in this binary other tests run in
/// parallel threads and would disturb them, in the child nothing else runs.
pub fn run_alone(name: &str) -> bool {
    if std::env::var_os(ALONE_VAR).is_some_and(|v| v == name) {
        return true;
    }
    let exe = std::env::current_exe().expect("the test binary's path");
    let out = Command::new(exe)
        .args([name, "--exact", "--test-threads=1", "--nocapture"])
        .env(ALONE_VAR, name)
        .output()
        .expect("the test binary runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stdout.contains("test result: ok. 1 passed"),
        "{name}, run alone in a child process ({}):\n{stdout}\n{stderr}",
        out.status
    );
    false
}
