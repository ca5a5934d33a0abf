//! Engine step and bare integration, per N and thread count (criterion).
//! Throughput is reported in env-steps (elements) per second.

use std::sync::Arc;

use carpool_batch::{Engine, EngineConfig, Seeds, StepBuffers};
use carpool_env::{BlockTask, LaneKeeping, TaskConfig};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let task = Arc::new(LaneKeeping::new(TaskConfig::default()).unwrap());
    let od = task.spec().obs_dim();
    let mut g = c.benchmark_group("lane_keeping");
    for &n in &[1usize, 64, 1024, 4096, 65536] {
        for threads in [1usize, 2] {
            let mut cfg = EngineConfig::new(n);
            cfg.num_threads = Some(threads);
            let mut e = Engine::new(task.clone(), &cfg).unwrap();
            let (mut obs, mut rew) = (vec![0.0f32; n * od], vec![0.0f32; n]);
            let (mut term, mut trunc) = (vec![false; n], vec![false; n]);
            e.reset(Seeds::Base(0), None, &mut obs).unwrap();
            let actions = vec![0.01f32; n];
            g.throughput(Throughput::Elements(n as u64));
            g.bench_with_input(BenchmarkId::new(format!("step/threads={threads}"), n), &n, |b, _| {
                b.iter(|| e.step(&actions, StepBuffers::new(&mut obs, &mut rew, &mut term, &mut trunc)).unwrap())
            });
            g.bench_with_input(BenchmarkId::new(format!("integrate_only/threads={threads}"), n), &n, |b, _| {
                b.iter(|| e.integrate_only().unwrap())
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
