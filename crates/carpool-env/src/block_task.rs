//! The interface between a task and the batch engine (which knows nothing of the task).
//!
//! Envs come in blocks of [`LANES`]: a block holds its envs' physics as structure of
//! arrays, so the task steps a whole block with vector instructions. Each env also
//! has its own bookkeeping (`Lane`) and random stream. The engine owns the storage,
//! splits blocks over threads, and handles time limits and autoreset; the task only
//! resets one env and steps one block, writing into the rows it is given.

use carpool_dynamics::LANES;
use carpool_dynamics::simd::SimdLevel;

use crate::config::NonFiniteAction;
use crate::rng::EnvRng;
use crate::spec::EnvSpec;

/// The output rows of one block (at most [`LANES`] envs; fewer in the last block).
#[derive(Debug)]
pub struct BlockOut<'a> {
    /// Observations, `rows × obs_dim`.
    pub obs: &'a mut [f32],
    /// Rewards, `rows`.
    pub reward: &'a mut [f32],
    /// Reward terms, `rows × n_terms`.
    pub terms: &'a mut [f32],
    /// Episode ended by the task (off lane, numerical failure), `rows`.
    pub terminated: &'a mut [bool],
    /// Episode cut short by the task (end of an open road), `rows`; the engine adds the
    /// time limit.
    pub truncated: &'a mut [bool],
    /// Task-defined status bits per env (see the task's docs), `rows`.
    pub status: &'a mut [u8],
}

/// A task the batch engine can run.
pub trait BlockTask: Send + Sync {
    /// Physics of [`LANES`] envs, structure of arrays.
    type Block: Send + Sync;
    /// One env's bookkeeping.
    type Lane: Send + Sync;

    /// Spaces and names.
    fn spec(&self) -> &EnvSpec;

    /// Names of the per-env physical parameters [`BlockTask::write_params`] reports.
    fn param_names(&self) -> &[&'static str];

    /// A block whose lanes hold a valid (finite) dummy state.
    fn new_block(&self) -> Self::Block;

    /// A lane before its first reset.
    fn new_lane(&self) -> Self::Lane;

    /// Starts a new episode for lane `index` of `block`: draws its parameters and start
    /// from `rng`, and writes its first observation to `obs` (`obs_dim` values).
    fn reset_lane(
        &self,
        block: &mut Self::Block,
        index: usize,
        lane: &mut Self::Lane,
        rng: &mut EnvRng,
        obs: &mut [f32],
    );

    /// Steps the first `lanes.len()` lanes of `block` with `actions`
    /// (`lanes.len() × action_dim`, already checked finite), with the vector code of
    /// level `simd` (the engine's, at most the CPU's). Lanes whose bit in `skip` is set
    /// must be left untouched and their rows unwritten (the engine resets them).
    ///
    /// Compile the level's code in the task's crate: implement this (not inlined) as
    /// `simd.run(kernel)` over a [`SimdKernel`](carpool_dynamics::simd::SimdKernel) whose
    /// `run` inlines the step. Every crate that runs the engine then calls that one copy;
    /// inlined into the engine instead, the whole step would be compiled again, per level,
    /// in every binary and test that uses it.
    fn step_block(
        &self,
        simd: SimdLevel,
        block: &mut Self::Block,
        lanes: &mut [Self::Lane],
        rngs: &mut [EnvRng],
        actions: &[f32],
        skip: u8,
        out: BlockOut<'_>,
    );

    /// The bare physics of one control period for every lane of `block`, with steering
    /// held (for benchmarks that separate physics from the task around it), at level
    /// `simd` (compiled as [`BlockTask::step_block`] is).
    fn integrate_block(&self, simd: SimdLevel, block: &mut Self::Block);

    /// What the engine does with a non-finite action (default: reject the step).
    fn non_finite_actions(&self) -> NonFiniteAction {
        NonFiniteAction::Error
    }

    /// Writes the current parameters of lane `index` of `block` (bookkeeping `lane`), in
    /// [`BlockTask::param_names`] order.
    fn write_params(&self, block: &Self::Block, index: usize, lane: &Self::Lane, out: &mut [f64]);

    /// Names of the per-env diagnostics of the current state that
    /// [`BlockTask::write_diagnostics`] reports (none by default).
    fn diagnostic_names(&self) -> &[&'static str] {
        &[]
    }

    /// Writes lane `index`'s diagnostics at its current state, in
    /// [`BlockTask::diagnostic_names`] order. Computed on demand, off the step path.
    fn write_diagnostics(&self, _block: &Self::Block, _index: usize, _lane: &Self::Lane, _out: &mut [f64]) {}

    /// Names of the model-state columns that [`BlockTask::write_model_state`] reports
    /// (none by default): what a model-based learner needs to differentiate a step.
    fn model_state_names(&self) -> &[&'static str] {
        &[]
    }

    /// Writes lane `index`'s physics state and held inputs, in
    /// [`BlockTask::model_state_names`] order. Off the step path.
    fn write_model_state(&self, _block: &Self::Block, _index: usize, _lane: &Self::Lane, _out: &mut [f64]) {}

    /// Names of the columns [`BlockTask::write_next_input`] reports (none by default).
    fn next_input_names(&self) -> &[&'static str] {
        &[]
    }

    /// Writes the model inputs lane `index`'s next step would hold for `action` (one
    /// env's `action_dim` values, finite), and what chains their derivatives to the
    /// action, in [`BlockTask::next_input_names`] order; changes nothing. With the same
    /// arithmetic as the step, so that a model-based learner differentiates the step the
    /// engine takes. Off the step path.
    fn write_next_input(
        &self,
        _block: &Self::Block,
        _index: usize,
        _lane: &Self::Lane,
        _action: &[f32],
        _out: &mut [f64],
    ) {
    }
}

const _: () = assert!(LANES <= 8, "skip masks are u8");
