//! `carpool serve`: owns a batch engine and serves it over shared memory (iceoryx2) under
//! a service name, one client at a time, until SIGINT/SIGTERM.
//!
//! Prints one line starting with `carpool serve: ready` on stdout when clients can
//! connect. A second server on a name in use fails at once (exit 1) saying so. The
//! protocol: `docs/shm-protocol.md`.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use carpool_batch::{AutoresetMode, Engine, EngineConfig, Seeds, SpinBudget};
use carpool_shm::protocol::{ResetLayout, StepLayout, header_layout_json};
use carpool_shm::{Server, ServerConfig};

use crate::CliError;
use crate::task::{build_task, load_config};

/// Arguments of `serve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Task config (TOML file or built-in task id); the default task when omitted.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Evaluation split of the task (train, nominal, extreme, or one the task file adds):
    /// its keys set on top of the task's. Default: the task as written.
    #[arg(long)]
    split: Option<String>,
    /// Number of envs N.
    #[arg(long, default_value_t = 1024)]
    num_envs: usize,
    /// Engine worker threads (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
    /// Seed of the initial reset (clients normally reset with their own seed).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Service name; several servers run side by side under different names.
    #[arg(long, required_unless_present = "print_layout")]
    service: Option<String>,
    /// Autoreset mode: next_step, same_step or disabled.
    #[arg(long, default_value = "next_step")]
    autoreset: String,
    /// Spin this many microseconds polling for a request before blocking (0: block).
    #[arg(long, default_value_t = 0)]
    spin_us: u64,
    /// The engine's thread-pool spin budgets, µs: how long its helper threads watch for
    /// the next step, and the stepping thread for the helpers to finish one, before they
    /// sleep. One value for both, or HELPER,CALLER; each at most 10000 (default 200,50;
    /// 0 sleeps at once, kinder to other busy processes on the same cores).
    #[arg(long, value_delimiter = ',', num_args = 1..=2, value_name = "US")]
    pool_spin_us: Vec<u32>,
    /// Print the message layout for this config and N as JSON and exit.
    #[arg(long)]
    print_layout: bool,
    /// No per-session log lines on stderr.
    #[arg(long)]
    quiet: bool,
}

/// Runs `serve`.
pub fn run(args: Args) -> Result<(), CliError> {
    carpool_shm::init_logging();
    let autoreset = AutoresetMode::from_name(&args.autoreset).ok_or_else(|| CliError::Argument {
        name: "--autoreset",
        value: args.autoreset.clone(),
        reason: "must be next_step, same_step or disabled",
    })?;
    let pool_spin = pool_spin_budget(&args.pool_spin_us)?;
    let config = load_config(args.config.as_deref(), args.split.as_deref())?;
    let config_toml = config.to_toml_string();
    let task = build_task(config, args.config.as_deref())?;
    let spec = carpool_env::BlockTask::spec(&*task).clone();
    let n = args.num_envs;
    if args.print_layout {
        let l = StepLayout::new(n, spec.obs_dim(), spec.n_terms(), autoreset == AutoresetMode::SameStep);
        let json = serde_json::json!({
            "protocol_version": carpool_shm::PROTOCOL_VERSION,
            "layout": l.to_json(),
            "reset_layout": ResetLayout::new(n).to_json(),
            "headers": header_layout_json(),
        });
        println!("{json}");
        return Ok(());
    }
    let service = args.service.clone().unwrap_or_default();
    let mut ec = EngineConfig::new(n);
    ec.num_threads = args.threads;
    ec.autoreset = autoreset;
    ec.spin = pool_spin;
    let mut engine = Engine::new(task, &ec)?;
    let mut obs = vec![0.0f32; n * spec.obs_dim()];
    engine.reset(Seeds::Base(args.seed), None, &mut obs)?;
    drop(obs);
    let threads = engine.num_threads();
    let mut sc = ServerConfig::new(&service);
    sc.spin = Duration::from_micros(args.spin_us);
    sc.verbose = !args.quiet;
    sc.config_toml = config_toml;
    let mut server = Server::bind(engine, sc)?;
    println!(
        "carpool serve: ready on service `{service}` (num_envs={n}, obs_dim={}, action_dim={}, autoreset={}, threads={threads}, pid={})",
        spec.obs_dim(),
        spec.action_dim(),
        autoreset.name(),
        std::process::id()
    );
    let _ = std::io::stdout().flush();
    let stats = server.run()?;
    drop(server);
    if !args.quiet {
        eprintln!(
            "carpool serve: stopped `{service}` after {} requests ({} errors, {} undelivered replies, {} requests or replies of clients that had left) in {} sessions; services removed",
            stats.requests, stats.errors, stats.undelivered, stats.departed, stats.sessions
        );
    }
    Ok(())
}

/// `--pool-spin-us`: none (the defaults), one value (both sides) or HELPER,CALLER.
fn pool_spin_budget(values: &[u32]) -> Result<SpinBudget, CliError> {
    let value = || values.iter().map(u32::to_string).collect::<Vec<_>>().join(",");
    let spin = match *values {
        [] => SpinBudget::default(),
        [us] => SpinBudget::uniform(us),
        [helper_us, caller_us] => SpinBudget { helper_us, caller_us },
        // clap counts `1,2,3` as one occurrence, so its `num_args` does not catch it.
        _ => {
            return Err(CliError::Argument {
                name: "--pool-spin-us",
                value: value(),
                reason: "expected one budget (both sides) or HELPER,CALLER",
            });
        }
    };
    spin.validate().map_err(|_| CliError::Argument {
        name: "--pool-spin-us",
        value: value(),
        reason: "each budget must be at most 10000 µs",
    })?;
    Ok(spin)
}
