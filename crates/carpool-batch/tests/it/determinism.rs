//! Same seed ⇒ the same bits, whatever the thread count, chunking or SIMD level.

use crate::common::{Outputs, rollout, task};
use carpool_batch::{AutoresetMode, Engine, EngineConfig};
use carpool_dynamics::simd::SimdLevel;
use carpool_env::TaskConfig;

fn run(threads: usize, chunk: usize, simd: Option<SimdLevel>, mode: AutoresetMode, seed: u64) -> Vec<Outputs> {
    let mut cfg = TaskConfig::default();
    cfg.road.pool_size = 4;
    run_config(cfg, threads, chunk, simd, mode, seed)
}

fn run_config(
    cfg: TaskConfig,
    threads: usize,
    chunk: usize,
    simd: Option<SimdLevel>,
    mode: AutoresetMode,
    seed: u64,
) -> Vec<Outputs> {
    let t = task(cfg);
    let mut ec = EngineConfig::new(203); // not a multiple of the lane count
    ec.num_threads = Some(threads);
    ec.chunk_envs = chunk;
    ec.simd = simd;
    ec.autoreset = mode;
    let mut e = Engine::new(t, &ec).unwrap();
    rollout(&mut e, seed, 250)
}

fn assert_same(a: &[Outputs], b: &[Outputs], what: &str) {
    assert_eq!(a.len(), b.len());
    for (t, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(x.bits() == y.bits(), "{what}: outputs differ at step {t}");
    }
}

#[test]
fn threads_and_chunks_do_not_change_bits() {
    for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
        let reference = run(1, 512, None, mode, 7);
        // Episodes must actually end in this rollout for the test to cover autoreset.
        let dones: usize = reference.iter().map(|o| o.terminated.iter().filter(|d| **d).count()).sum();
        assert!(dones > 10, "only {dones} terminations: the rollout does not exercise resets");
        assert_same(&reference, &run(2, 512, None, mode, 7), "2 threads");
        assert_same(&reference, &run(2, 8, None, mode, 7), "2 threads, chunks of 8");
        assert_same(&reference, &run(1, 64, None, mode, 7), "chunks of 64");
    }
}

#[test]
fn simd_levels_give_the_scalar_bits() {
    let reference = run(1, 512, Some(SimdLevel::Baseline), AutoresetMode::NextStep, 3);
    assert_same(&reference, &run(2, 64, None, AutoresetMode::NextStep, 3), "dispatched SIMD level");
    assert_same(&reference, &run(1, 512, Some(SimdLevel::Avx2), AutoresetMode::NextStep, 3), "avx2 (or fallback)");
}

/// The saturating tire on a slippery road, with μ randomized: the lanes slide (the
/// sliding branch of the force is taken) and still every level and thread count gives
/// the scalar bits.
#[test]
fn saturating_tires_give_the_same_bits_on_every_level_and_thread_count() {
    let mut cfg = TaskConfig::default();
    cfg.road.pool_size = 4;
    cfg.tire = carpool_dynamics::TireModel::Fiala;
    cfg.friction = 0.4;
    cfg.randomization.friction = Some(carpool_env::randomization::ParamDist::uniform_factor(0.5, 1.5));
    let go = |threads, chunk, simd| run_config(cfg.clone(), threads, chunk, simd, AutoresetMode::NextStep, 5);
    let reference = go(1, 512, Some(SimdLevel::Baseline));
    assert_same(&reference, &go(2, 64, None), "dispatched SIMD level, 2 threads");
    assert_same(&reference, &go(1, 512, Some(SimdLevel::Avx2)), "avx2 (or fallback)");
    let linear = run(1, 512, Some(SimdLevel::Baseline), AutoresetMode::NextStep, 5);
    assert!(reference[50].obs != linear[50].obs, "the saturating tire changed nothing");
}

#[test]
fn different_seeds_differ_and_same_seed_repeats() {
    let a = run(2, 512, None, AutoresetMode::NextStep, 11);
    let b = run(2, 512, None, AutoresetMode::NextStep, 11);
    let c = run(2, 512, None, AutoresetMode::NextStep, 12);
    assert_same(&a, &b, "same seed");
    assert!(a[0].obs != c[0].obs, "different seeds gave the same first observations");
}
