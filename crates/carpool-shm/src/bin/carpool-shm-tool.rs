//! Helper binary of the carpool-shm tests and benchmarks (not installed for users; the
//! user-facing server is `carpool serve`).
//!
//! ```text
//! carpool-shm-tool serve SERVICE N [same_step|next_step|disabled] [THREADS]
//! carpool-shm-tool step-forever SERVICE          # connect, reset, step until killed
//! carpool-shm-tool bench SERVICE STEPS [WARMUP]  # round-trip latency, prints JSON
//! ```
//! `serve` uses the default task config with `max_episode_steps` 50 so tests see resets.

use std::sync::Arc;
use std::time::{Duration, Instant};

use carpool_batch::{AutoresetMode, Engine, EngineConfig, Seeds};
use carpool_env::{LaneKeeping, TaskConfig};
use carpool_shm::{Client, ConnectOptions, Server, ServerConfig};

fn main() {
    carpool_shm::init_logging();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let a = |i: usize| args.get(i).map(String::as_str);
    let code = match a(0) {
        Some("serve") => serve(&args[1..]),
        Some("step-forever") => step_forever(a(1).unwrap_or("")),
        Some("bench") => bench(&args[1..]),
        _ => {
            eprintln!("usage: carpool-shm-tool serve|step-forever|bench ...");
            2
        }
    };
    std::process::exit(code);
}

fn serve(args: &[String]) -> i32 {
    let service = &args[0];
    let n: usize = args[1].parse().expect("N");
    let mode = args.get(2).and_then(|m| AutoresetMode::from_name(m)).unwrap_or_default();
    let threads = args.get(3).and_then(|t| t.parse().ok());
    let mut cfg = TaskConfig::default();
    cfg.max_episode_steps = 50;
    let toml = cfg.to_toml_string();
    let task = Arc::new(LaneKeeping::new(cfg).expect("task"));
    let mut ec = EngineConfig::new(n);
    ec.autoreset = mode;
    ec.num_threads = threads;
    let mut engine = Engine::new(task, &ec).expect("engine");
    let mut obs = vec![0.0; n * engine.spec().obs_dim()];
    engine.reset(Seeds::Base(0), None, &mut obs).expect("reset");
    let mut sc = ServerConfig::new(service);
    sc.config_toml = toml;
    let mut server = match Server::bind(engine, sc) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return 1;
        }
    };
    println!("ready service={service} num_envs={n} pid={}", std::process::id());
    match server.run() {
        Ok(_) => 0,
        Err(e) => {
            eprintln!("error: {e}");
            1
        }
    }
}

fn step_forever(service: &str) -> i32 {
    let mut c = Client::connect(service, ConnectOptions::default()).expect("connect");
    c.reset(Seeds::Base(1), None).expect("reset");
    let na = c.num_envs() * c.info().action_dim();
    let actions = vec![0.01f32; na];
    println!("stepping");
    loop {
        c.step(&actions).expect("step");
    }
}

fn bench(args: &[String]) -> i32 {
    let service = &args[0];
    let steps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1000);
    let warmup: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(steps / 10 + 10);
    let spin_us: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(0);
    let opts = ConnectOptions { spin: Duration::from_micros(spin_us), ..ConnectOptions::default() };
    let mut c = match Client::connect(service, opts) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            return 1;
        }
    };
    let n = c.num_envs();
    let na = n * c.info().action_dim();
    let actions: Vec<f32> = (0..na).map(|i| 0.02 * ((i % 7) as f32 - 3.0) / 3.0).collect();
    c.reset(Seeds::Base(0), None).expect("reset");
    for _ in 0..warmup {
        c.step(&actions).expect("step");
    }
    let mut lat = Vec::with_capacity(steps);
    let t0 = Instant::now();
    for _ in 0..steps {
        let t = Instant::now();
        let v = c.step(&actions).expect("step");
        std::hint::black_box(v.obs[0]);
        lat.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let total = t0.elapsed().as_secs_f64();
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| lat[((lat.len() as f64 - 1.0) * p).round() as usize];
    println!(
        "{{\"client\": \"rust\", \"num_envs\": {n}, \"steps\": {steps}, \"median_us\": {:.2}, \"p99_us\": {:.2}, \"env_steps_per_s\": {:.1}}}",
        q(0.5),
        q(0.99),
        (n * steps) as f64 / total
    );
    let _ = c.close();
    0
}
