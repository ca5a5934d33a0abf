//! `carpool bench`: times the batch engine on the lane-keeping task.
//!
//! Per run: build an engine of N envs, reset, warm up, then step S times (and on until
//! `--min-seconds` have passed) with a fixed per-env steering command, and report
//! env-steps/s and vehicle sub-steps/s (env-steps × sub-steps per control period). The
//! timed loop allocates nothing: actions and output buffers are made before it.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use carpool_batch::{Engine, EngineConfig, Seeds, StepBuffers};
use carpool_dynamics::TireModel;
use carpool_dynamics::simd::SimdLevel;
use carpool_env::LaneKeeping;
use clap::ValueEnum;

use crate::CliError;
use crate::progress;
use crate::task::{build_task, load_config};

/// What the timed loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Mode {
    /// `Engine::step`: actions, physics, projection, observation, reward, resets.
    Full,
    /// `Engine::integrate_only`: the bare physics of one control period.
    Integrate,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Full => "full",
            Mode::Integrate => "integrate",
        }
    }
}

/// SIMD level to force (default: the widest the CPU has).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Simd {
    /// The build's baseline (SSE2 on x86-64).
    Baseline,
    /// AVX2.
    Avx2,
    /// AVX-512.
    Avx512,
}

impl From<Simd> for SimdLevel {
    fn from(s: Simd) -> Self {
        match s {
            Simd::Baseline => SimdLevel::Baseline,
            Simd::Avx2 => SimdLevel::Avx2,
            Simd::Avx512 => SimdLevel::Avx512,
        }
    }
}

/// Amplitude of the bench's steering command (fraction of full lock); env i steers
/// `STEER_AMPLITUDE · sin(STEER_PHASE · i)` at every step (`benches/numpy_lane_keeping.py`
/// uses the same).
pub const STEER_AMPLITUDE: f32 = 0.02;
/// Phase step between envs of the steering command, rad.
pub const STEER_PHASE: f32 = 0.37;

/// A tire model to bench (`--tires`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Tire {
    /// The linear tire (no grip limit).
    Linear,
    /// The Fiala brush tire (saturating at μ·Fz).
    Fiala,
}

impl From<Tire> for TireModel {
    fn from(t: Tire) -> Self {
        match t {
            Tire::Linear => TireModel::Linear,
            Tire::Fiala => TireModel::Fiala,
        }
    }
}

/// Arguments of `bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Numbers of envs N, comma-separated; each is run in turn (e.g. 1,64,1024).
    #[arg(long, value_delimiter = ',', required = true, num_args = 1..)]
    pub num_envs: Vec<usize>,
    /// Engine worker threads, comma-separated for several runs (default: one per core).
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub threads: Vec<usize>,
    /// Timed steps per run.
    #[arg(long, default_value_t = 1000)]
    pub steps: u64,
    /// Keep stepping past `--steps` until this many seconds have passed.
    #[arg(long, default_value_t = 0.0)]
    pub min_seconds: f64,
    /// Untimed full steps before timing.
    #[arg(long, default_value_t = 20)]
    pub warmup: u64,
    /// Task config (TOML file or built-in task id); default: the built-in default task.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Evaluation split of the task (train, nominal, extreme, or one the task file adds):
    /// its keys set on top of the task's. Default: the task as written.
    #[arg(long)]
    pub split: Option<String>,
    /// Seed of the reset.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// `full`: time `step`; `integrate`: time the bare physics (`integrate_only`).
    #[arg(long, value_enum, default_value_t = Mode::Full)]
    pub mode: Mode,
    /// Force a SIMD level (capped at what the CPU has).
    #[arg(long, value_enum)]
    pub simd: Option<Simd>,
    /// Envs per parallel task (engine default 512).
    #[arg(long)]
    pub chunk_envs: Option<usize>,
    /// Print one JSON object per run (and no progress bar).
    #[arg(long)]
    pub json: bool,
    /// Report the process's memory (VmRSS before the engine was built, VmRSS and VmHWM
    /// after the run, from /proc/self/status), KiB.
    #[arg(long)]
    pub report_memory: bool,
    /// Tire models to run the task with, comma-separated (default: the config's). With
    /// several, each (N, threads) runs every tire in turn, `--repeat` times
    /// interleaved, and a last line gives each tire's time per step relative to the
    /// first tire's (best runs compared).
    #[arg(long, value_enum, value_delimiter = ',', num_args = 1..)]
    pub tires: Vec<Tire>,
    /// Runs of each (N, threads, tire), interleaved.
    #[arg(long, default_value_t = 1)]
    pub repeat: u32,
}

/// One run's result.
#[derive(Debug)]
struct Report {
    mode: Mode,
    tire: TireModel,
    num_envs: usize,
    threads: usize,
    simd: SimdLevel,
    substeps: u32,
    steps: u64,
    seconds: f64,
    memory: Option<Memory>,
}

#[derive(Debug, Clone, Copy)]
struct Memory {
    rss_before_kib: u64,
    rss_after_kib: u64,
    hwm_kib: u64,
}

impl Report {
    fn env_steps_per_s(&self) -> f64 {
        self.steps as f64 * self.num_envs as f64 / self.seconds
    }

    fn json(&self) -> serde_json::Value {
        let mut v = serde_json::json!({
            "command": "bench",
            "mode": self.mode.name(),
            "tire": self.tire.name(),
            "num_envs": self.num_envs,
            "threads": self.threads,
            "simd": self.simd.name(),
            "substeps": self.substeps,
            "steps": self.steps,
            "seconds": self.seconds,
            "env_steps_per_s": self.env_steps_per_s(),
            "substeps_per_s": self.env_steps_per_s() * f64::from(self.substeps),
        });
        if let Some(m) = self.memory {
            v["rss_before_engine_kib"] = m.rss_before_kib.into();
            v["rss_after_kib"] = m.rss_after_kib.into();
            v["hwm_kib"] = m.hwm_kib.into();
        }
        v
    }

    fn line(&self) -> String {
        let mut s = format!(
            "N={:<7} threads={} mode={:<9} tire={:<6} simd={:<8} {:>12.4e} env-steps/s {:>12.4e} sub-steps/s  ({} steps in {:.3} s)",
            self.num_envs,
            self.threads,
            self.mode.name(),
            self.tire.name(),
            self.simd.name(),
            self.env_steps_per_s(),
            self.env_steps_per_s() * f64::from(self.substeps),
            self.steps,
            self.seconds,
        );
        if let Some(m) = self.memory {
            s += &format!("  rss {} -> {} KiB, hwm {} KiB", m.rss_before_kib, m.rss_after_kib, m.hwm_kib);
        }
        s
    }
}

/// A `/proc/self/status` field in KiB (0 where unavailable).
fn proc_status_kib(key: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| l.strip_prefix(key)?.strip_prefix(':')?.split_whitespace().next()?.parse().ok())
        })
        .unwrap_or(0)
}

/// Runs every (N, threads) combination in turn.
pub fn run(args: Args) -> Result<(), CliError> {
    if args.num_envs.contains(&0) {
        return Err(CliError::Argument { name: "--num-envs", value: "0".into(), reason: "must be >= 1" });
    }
    if args.threads.contains(&0) {
        return Err(CliError::Argument { name: "--threads", value: "0".into(), reason: "must be >= 1" });
    }
    if !(args.min_seconds.is_finite() && args.min_seconds >= 0.0) {
        return Err(CliError::Argument {
            name: "--min-seconds",
            value: args.min_seconds.to_string(),
            reason: "must be a finite number >= 0",
        });
    }
    if args.steps == 0 {
        return Err(CliError::Argument { name: "--steps", value: "0".into(), reason: "must be >= 1" });
    }
    if args.repeat == 0 {
        return Err(CliError::Argument { name: "--repeat", value: "0".into(), reason: "must be >= 1" });
    }
    let config = load_config(args.config.as_deref(), args.split.as_deref())?;
    let tires: Vec<TireModel> =
        if args.tires.is_empty() { vec![config.tire] } else { args.tires.iter().map(|&t| t.into()).collect() };
    let mut tasks = Vec::new();
    for &tire in &tires {
        let mut c = config.clone();
        c.tire = tire;
        tasks.push(build_task(c, args.config.as_deref())?);
    }
    let threads: Vec<Option<usize>> =
        if args.threads.is_empty() { vec![None] } else { args.threads.iter().map(|t| Some(*t)).collect() };
    for &n in &args.num_envs {
        for &t in &threads {
            // Best env-steps/s of each tire over the interleaved repeats.
            let mut best = vec![0.0f64; tires.len()];
            let mut threads_used = 0;
            for _ in 0..args.repeat {
                for (k, task) in tasks.iter().enumerate() {
                    let report = run_one(task, &args, n, t)?;
                    best[k] = best[k].max(report.env_steps_per_s());
                    threads_used = report.threads;
                    if args.json {
                        println!("{}", report.json());
                    } else {
                        println!("{}", report.line());
                    }
                }
            }
            if tires.len() > 1 {
                let ratios: Vec<String> = tires
                    .iter()
                    .zip(&best)
                    .skip(1)
                    .map(|(tire, b)| format!("{}/{} = {:.3}", tire.name(), tires[0].name(), best[0] / b))
                    .collect();
                if args.json {
                    let v = serde_json::json!({
                        "command": "bench-tires",
                        "num_envs": n,
                        "threads": threads_used,
                        "best_env_steps_per_s": tires.iter().zip(&best).map(|(t, b)| (t.name().to_owned(), serde_json::Value::from(*b))).collect::<serde_json::Map<_, _>>(),
                    });
                    println!("{v}");
                } else {
                    println!(
                        "N={n:<7} threads={threads_used} time per step, best of {}: {}",
                        args.repeat,
                        ratios.join(", ")
                    );
                }
            }
        }
    }
    Ok(())
}

fn run_one(task: &Arc<LaneKeeping>, args: &Args, n: usize, threads: Option<usize>) -> Result<Report, CliError> {
    let rss_before_kib = proc_status_kib("VmRSS");
    let mut cfg = EngineConfig::new(n);
    cfg.num_threads = threads;
    cfg.simd = args.simd.map(SimdLevel::from);
    // The engine does not read the task's policy for non-finite actions by itself.
    if let Some(c) = args.chunk_envs {
        cfg.chunk_envs = c;
    }
    let mut engine = Engine::new(task.clone(), &cfg)?;
    let spec = engine.spec();
    let (od, ad) = (spec.obs_dim(), spec.action_dim());
    let mut actions = vec![0.0f32; n * ad];
    for (i, row) in actions.chunks_exact_mut(ad).enumerate() {
        row[0] = STEER_AMPLITUDE * (STEER_PHASE * i as f32).sin();
    }
    let mut obs = vec![0.0f32; n * od];
    let mut reward = vec![0.0f32; n];
    let mut terminated = vec![false; n];
    let mut truncated = vec![false; n];
    engine.reset(Seeds::Base(args.seed), None, &mut obs)?;

    macro_rules! step {
        () => {
            engine.step(&actions, StepBuffers::new(&mut obs, &mut reward, &mut terminated, &mut truncated))?
        };
    }
    for _ in 0..args.warmup {
        step!();
    }

    let label = format!("N={n} t={} {}", engine.num_threads(), args.mode.name());
    let pb = progress::bar(args.steps, label, args.json);
    let tick = (args.steps / 200).max(1);
    let min = Duration::from_secs_f64(args.min_seconds);
    let mut done = 0u64;
    let t0 = Instant::now();
    let elapsed = loop {
        match args.mode {
            Mode::Full => step!(),
            Mode::Integrate => engine.integrate_only()?,
        }
        done += 1;
        if done.is_multiple_of(tick) {
            if done > pb.length().unwrap_or(0) {
                pb.set_length(done * 2);
            }
            pb.set_position(done);
        }
        if done >= args.steps {
            let e = t0.elapsed();
            if e >= min {
                break e;
            }
        }
    };
    pb.finish_and_clear();
    let memory = args.report_memory.then(|| Memory {
        rss_before_kib,
        rss_after_kib: proc_status_kib("VmRSS"),
        hwm_kib: proc_status_kib("VmHWM"),
    });
    Ok(Report {
        mode: args.mode,
        tire: task.config().tire,
        num_envs: n,
        threads: engine.num_threads(),
        simd: engine.simd_level(),
        substeps: task.config().substeps,
        steps: done,
        seconds: elapsed.as_secs_f64(),
        memory,
    })
}
