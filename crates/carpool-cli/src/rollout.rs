//! `carpool rollout`: a zero-action rollout, per-step statistics to CSV.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

use carpool_batch::{Engine, EngineConfig, Seeds, StepBuffers};

use crate::CliError;
use crate::progress;
use crate::task::{build_task, load_config};

/// Arguments of `rollout`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Task config (TOML file or built-in task id).
    #[arg(long)]
    pub config: PathBuf,
    /// Evaluation split of the task (train, nominal, extreme, or one the task file adds):
    /// its keys set on top of the task's. Default: the task as written.
    #[arg(long)]
    pub split: Option<String>,
    /// Number of envs N.
    #[arg(long)]
    pub num_envs: usize,
    /// Steps to run.
    #[arg(long)]
    pub steps: u64,
    /// Seed of the reset.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Engine worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output CSV: step, mean_reward, frac_terminated, frac_truncated, frac_done.
    #[arg(long)]
    pub out: PathBuf,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Runs the rollout (next-step autoreset, all actions 0) and writes one CSV row per step.
pub fn run(args: Args) -> Result<(), CliError> {
    if args.num_envs == 0 {
        return Err(CliError::Argument { name: "--num-envs", value: "0".into(), reason: "must be >= 1" });
    }
    let config = load_config(Some(&args.config), args.split.as_deref())?;
    let task = build_task(config, Some(&args.config))?;
    let n = args.num_envs;
    let mut cfg = EngineConfig::new(n);
    cfg.num_threads = args.threads;
    // The engine does not read the task's policy for non-finite actions by itself.
    let mut engine = Engine::new(task, &cfg)?;
    let (od, ad) = (engine.spec().obs_dim(), engine.spec().action_dim());
    let actions = vec![0.0f32; n * ad];
    let mut obs = vec![0.0f32; n * od];
    let mut reward = vec![0.0f32; n];
    let mut terminated = vec![false; n];
    let mut truncated = vec![false; n];
    engine.reset(Seeds::Base(args.seed), None, &mut obs)?;

    let io = |source| CliError::Io { path: args.out.clone(), source };
    let mut w = BufWriter::new(File::create(&args.out).map_err(io)?);
    writeln!(w, "step,mean_reward,frac_terminated,frac_truncated,frac_done").map_err(io)?;
    let pb = progress::bar(args.steps, format!("rollout N={n}"), args.quiet);
    for step in 1..=args.steps {
        engine.step(&actions, StepBuffers::new(&mut obs, &mut reward, &mut terminated, &mut truncated))?;
        let mean_reward = reward.iter().map(|&r| f64::from(r)).sum::<f64>() / n as f64;
        let (mut term, mut trunc, mut done) = (0usize, 0usize, 0usize);
        for (a, b) in terminated.iter().zip(&truncated) {
            term += usize::from(*a);
            trunc += usize::from(*b);
            done += usize::from(*a || *b);
        }
        let f = |c: usize| c as f64 / n as f64;
        writeln!(w, "{step},{mean_reward},{},{},{}", f(term), f(trunc), f(done)).map_err(io)?;
        pb.inc(1);
    }
    w.flush().map_err(io)?;
    pb.finish_and_clear();
    Ok(())
}
