//! Helper binary of the carpool-shm tests and benchmarks (not installed for users; the
//! user-facing server is `carpool serve`).
//!
//! ```text
//! carpool-shm-tool serve SERVICE N [same_step|next_step|disabled] [THREADS]
//! carpool-shm-tool serve-as-version SERVICE VERSION   # a server of another protocol version
//! carpool-shm-tool step-forever SERVICE          # connect, reset, step until killed
//! carpool-shm-tool bench SERVICE STEPS [WARMUP] [SPIN_US]  # round-trip latency, prints JSON
//! carpool-shm-tool floor NUM_ENVS STEPS [SPIN_US]  # bare iceoryx2 round trip, prints JSON
//! ```
//! `floor` is iceoryx2's own round trip under carpool's: a request and a reply of a step's
//! sizes at `NUM_ENVS` (publish-subscribe of [`Block64`] slices and a notify each, as the
//! protocol sends them) between this process and an echo child, no carpool code between.
//! `serve` uses the default task config with `max_episode_steps` 50 so tests see resets.

use std::sync::Arc;
use std::time::{Duration, Instant};

use carpool_batch::{AutoresetMode, Engine, EngineConfig, Seeds};
use carpool_env::{LaneKeeping, TaskConfig};
use carpool_shm::protocol::{ALIGN, Block64};
use carpool_shm::{Client, ConnectOptions, Server, ServerConfig};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

fn main() {
    carpool_shm::init_logging();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let a = |i: usize| args.get(i).map(String::as_str);
    let code = match a(0) {
        Some("serve") => serve(&args[1..]),
        Some("serve-as-version") => serve_as_version(&args[1..]),
        Some("step-forever") => step_forever(a(1).unwrap_or("")),
        Some("bench") => bench(&args[1..]),
        Some("floor") => floor(&args[1..]),
        Some("floor-echo") => floor_echo(&args[1..]),
        _ => {
            eprintln!("usage: carpool-shm-tool serve|step-forever|bench|floor ...");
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

/// A server of 4 envs that answers every request as one of protocol `VERSION` would.
fn serve_as_version(args: &[String]) -> i32 {
    let service = &args[0];
    let version: u32 = args[1].parse().expect("VERSION");
    let task = Arc::new(LaneKeeping::new(TaskConfig::default()).expect("task"));
    let engine = Engine::new(task, &EngineConfig::new(4)).expect("engine");
    let mut sc = ServerConfig::new(service);
    sc.pretend_version = Some(version);
    let mut server = match Server::bind(engine, sc) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return 1;
        }
    };
    println!("ready service={service} version={version} pid={}", std::process::id());
    i32::from(server.run().is_err())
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

type Ipc = ipc::Service;

/// Observation width of the default task, for the floor's reply size.
const FLOOR_OBS_DIM: usize = 10;

/// Blocks of a step request (the actions) and of its reply (obs, reward, flags) at `n` envs.
fn floor_blocks(n: usize) -> (usize, usize) {
    let request = (4 * n).div_ceil(ALIGN).max(1);
    let reply = (4 * n * FLOOR_OBS_DIM + 4 * n + 3 * n).div_ceil(ALIGN).max(1);
    (request, reply)
}

/// One side of the floor's echo: publishes on `send`, receives on `recv`, notifies the
/// other side's listener, waits on its own.
struct FloorSide {
    _node: Node<Ipc>,
    publisher: Publisher<Ipc, [Block64], ()>,
    subscriber: Subscriber<Ipc, [Block64], ()>,
    notifier: Notifier<Ipc>,
    listener: Listener<Ipc>,
    spin: Duration,
}

impl FloorSide {
    fn open(name: &str, send: &str, recv: &str, wake: &str, wait: &str, max_blocks: usize, spin: Duration) -> Self {
        let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<Ipc>().expect("node");
        let sn = |topic: &str| ServiceName::new(&format!("{name}/{topic}")).expect("service name");
        let pubsub = |topic: &str| {
            node.service_builder(&sn(topic)).publish_subscribe::<[Block64]>().open_or_create().expect("pub-sub")
        };
        let (tx, rx) = (pubsub(send), pubsub(recv));
        let wake = node.service_builder(&sn(wake)).event().open_or_create().expect("event");
        let wait = node.service_builder(&sn(wait)).event().open_or_create().expect("event");
        Self {
            publisher: tx.publisher_builder().initial_max_slice_len(max_blocks).create().expect("publisher"),
            subscriber: rx.subscriber_builder().create().expect("subscriber"),
            notifier: wake.notifier_builder().create().expect("notifier"),
            listener: wait.listener_builder().create().expect("listener"),
            _node: node,
            spin,
        }
    }

    fn send(&self, blocks: usize) {
        let sample = self.publisher.loan_slice_uninit(blocks).expect("loan");
        // SAFETY: the echo never reads the payload; only its size matters here.
        unsafe { sample.assume_init() }.send().expect("send");
        self.notifier.notify().expect("notify");
    }

    /// Waits up to `timeout` for the next message; false if none came.
    fn receive(&self, timeout: Duration) -> bool {
        let t0 = Instant::now();
        loop {
            if self.subscriber.receive().expect("receive").is_some() {
                return true;
            }
            if !self.spin.is_zero() {
                let ts = Instant::now();
                while ts.elapsed() < self.spin && !self.subscriber.has_samples().unwrap_or(false) {
                    std::hint::spin_loop();
                }
                if self.subscriber.has_samples().unwrap_or(false) {
                    continue;
                }
            }
            if t0.elapsed() >= timeout {
                return false;
            }
            let _ = self.listener.timed_wait(|_| {}, Duration::from_millis(50));
        }
    }
}

fn floor(args: &[String]) -> i32 {
    let n: usize = args.first().and_then(|s| s.parse().ok()).unwrap_or(1);
    let steps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5000);
    let spin_us: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let warmup = steps / 10 + 10;
    let name = format!("carpool-floor/rust/{}/{n}", std::process::id());
    let (request, reply) = floor_blocks(n);
    let exe = std::env::current_exe().expect("own path");
    let mut echo = std::process::Command::new(exe)
        .args(["floor-echo", &name, &n.to_string(), &(steps + warmup).to_string(), &spin_us.to_string()])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("spawn the echo side");
    let mut line = String::new();
    let _ = std::io::BufRead::read_line(&mut std::io::BufReader::new(echo.stdout.take().expect("stdout")), &mut line);
    if line.trim() != "ready" {
        eprintln!("error: the echo side did not start");
        let _ = echo.kill();
        let _ = echo.wait();
        return 1;
    }
    let side =
        FloorSide::open(&name, "request", "reply", "to-server", "to-client", request, Duration::from_micros(spin_us));
    std::thread::sleep(Duration::from_millis(200)); // the echo side's subscriber is connected
    let mut lat = Vec::with_capacity(steps);
    for k in 0..steps + warmup {
        let t = Instant::now();
        side.send(request);
        if !side.receive(Duration::from_secs(10)) {
            eprintln!("error: no echo to message {k}");
            let _ = echo.kill();
            let _ = echo.wait();
            return 1;
        }
        if k >= warmup {
            lat.push(t.elapsed().as_secs_f64() * 1e6);
        }
    }
    let _ = echo.wait();
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| lat[((lat.len() as f64 - 1.0) * p).round() as usize];
    println!(
        "{{\"client\": \"iceoryx2-floor-rust\", \"num_envs\": {n}, \"median_us\": {:.2}, \"p99_us\": {:.2}, \"request_blocks\": {request}, \"reply_blocks\": {reply}}}",
        q(0.5),
        q(0.99)
    );
    0
}

fn floor_echo(args: &[String]) -> i32 {
    let name = &args[0];
    let n: usize = args[1].parse().expect("NUM_ENVS");
    let steps: usize = args[2].parse().expect("STEPS");
    let spin_us: u64 = args[3].parse().expect("SPIN_US");
    let (_, reply) = floor_blocks(n);
    let side =
        FloorSide::open(name, "reply", "request", "to-client", "to-server", reply, Duration::from_micros(spin_us));
    println!("ready");
    for _ in 0..steps {
        if !side.receive(Duration::from_secs(10)) {
            return 1;
        }
        side.send(reply);
    }
    0
}
