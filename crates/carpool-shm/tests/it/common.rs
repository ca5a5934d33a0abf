//! Test helpers: a server (or client) child process killed on drop, unique names, the
//! in-process reference engine, client options, actions and bit views.

#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, mpsc};
use std::time::Duration;

use carpool_batch::Seeds;
use carpool_batch::{AutoresetMode, Engine, EngineConfig};
use carpool_env::{LaneKeeping, TaskConfig};
use carpool_shm::protocol::Status;
use carpool_shm::{Client, ConnectOptions, ShmError};

pub const TOOL: &str = env!("CARGO_BIN_EXE_carpool-shm-tool");

/// A unique service name for this test.
pub fn unique(tag: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static K: AtomicU32 = AtomicU32::new(0);
    format!("carpool-test/{tag}/{}-{}", std::process::id(), K.fetch_add(1, Ordering::Relaxed))
}

/// A child process, SIGKILLed on drop.
pub struct Proc {
    pub child: Child,
    pub stderr: Option<std::process::ChildStderr>,
}

impl Proc {
    /// Starts `carpool-shm-tool ARGS` and waits (at most `timeout`) for a stdout line
    /// containing `marker`.
    pub fn start(args: &[&str], marker: &str, timeout: Duration) -> Proc {
        let mut child = Command::new(TOOL)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn tool");
        let stdout = child.stdout.take().unwrap();
        let stderr = child.stderr.take();
        let (tx, rx) = mpsc::channel();
        let marker = marker.to_owned();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if line.contains(&marker) {
                    let _ = tx.send(());
                }
            }
        });
        let mut p = Proc { child, stderr };
        if rx.recv_timeout(timeout).is_err() {
            let _ = p.child.kill();
            let out = p.stderr_text();
            panic!("{args:?} did not print `{}` within {timeout:?}; stderr: {out}", "marker");
        }
        p
    }

    pub fn server(service: &str, n: usize, mode: &str) -> Proc {
        let ns = n.to_string();
        Proc::start(&["serve", service, &ns, mode, "2"], "ready", Duration::from_secs(20))
    }

    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    pub fn signal(&self, sig: &str) {
        let ok = Command::new("kill").args([&format!("-{sig}"), &self.pid().to_string()]).status().unwrap();
        assert!(ok.success());
    }

    /// Waits up to `timeout` for exit; its status code.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<i32> {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < timeout {
            if let Some(s) = self.child.try_wait().unwrap() {
                return Some(s.code().unwrap_or(-1));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    pub fn stderr_text(&mut self) -> String {
        use std::io::Read;
        let mut s = String::new();
        if let Some(mut e) = self.stderr.take() {
            let _ = e.read_to_string(&mut s);
        }
        s
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Client options with bounded waits (a reply later than 20 s fails the test).
pub fn opts() -> ConnectOptions {
    ConnectOptions {
        connect_timeout: Duration::from_secs(10),
        reply_timeout: Duration::from_secs(20),
        ..ConnectOptions::default()
    }
}

/// The in-process engine the tool's server runs (max_episode_steps 50), on one thread.
pub fn reference(n: usize, mode: AutoresetMode) -> Engine<LaneKeeping> {
    let mut cfg = TaskConfig::default();
    cfg.max_episode_steps = 50;
    let task = Arc::new(LaneKeeping::new(cfg).unwrap());
    let mut ec = EngineConfig::new(n);
    ec.autoreset = mode;
    ec.num_threads = Some(1);
    Engine::new(task, &ec).unwrap()
}

/// Actions of step `t`: every env its own, in [-0.3, 0.3].
pub fn actions(n: usize, t: usize) -> Vec<f32> {
    (0..n).map(|i| 0.3 * (((i * 7 + t * 3) % 11) as f32 / 5.0 - 1.0)).collect()
}

/// The bits of `x`, for exact comparisons.
pub fn bits(x: &[f32]) -> Vec<u32> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// A tool server of `n` next_step envs on a fresh service named after `tag`, a client of
/// it and the reference engine, both reset with `seed`.
pub struct Connected {
    /// The service's name.
    pub service: String,
    /// The server process, killed when this is dropped.
    pub server: Proc,
    pub client: Client,
    pub reference: Engine<LaneKeeping>,
    /// The reference's observations after the reset (N × obs_dim).
    pub obs: Vec<f32>,
}

pub fn connected(tag: &str, n: usize, seed: u64) -> Connected {
    let service = unique(tag);
    let server = Proc::server(&service, n, "next_step");
    let mut client = Client::connect(&service, opts()).unwrap();
    let mut reference = reference(n, AutoresetMode::NextStep);
    let mut obs = vec![0.0f32; n * reference.spec().obs_dim()];
    reference.reset(Seeds::Base(seed), None, &mut obs).unwrap();
    client.reset(Seeds::Base(seed), None).unwrap();
    Connected { service, server, client, reference, obs }
}

/// The status and message of the server's error reply `r` (panics on anything else).
pub fn remote<T: std::fmt::Debug>(r: Result<T, ShmError>) -> (Status, String) {
    match r {
        Err(ShmError::Remote { status, message, .. }) => (status, message),
        other => panic!("expected an error reply, got {other:?}"),
    }
}
