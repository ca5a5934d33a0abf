//! The stepping thread of asynchronous steps (Python's `VectorEnv.send` / `recv`): a
//! plain thread that steps ranges of envs handed to it, in the order they were
//! submitted, and keeps each one's outputs until they are collected.
//!
//! It holds no lock of its caller while it steps, so a front end that submits a step and
//! then runs other work (a policy in Python, which holds the GIL between its native
//! calls) cannot hold the step up, and a step starts the moment it is submitted. Each job
//! writes buffers of its own ([`JobOutputs`]), which the front end copies out to its
//! caller's arrays (no array the caller holds is ever written while the caller runs) and
//! then hands back ([`Stepper::recycle`]) for later jobs: once warm, a step allocates
//! nothing.

use std::collections::{HashMap, VecDeque};
use std::ops::Range;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

use carpool_env::BlockTask;

use crate::{BatchError, Engine, StepBuffers};

/// The engine, shared by a front end's calls and the stepping thread; `None` once closed.
pub type SharedEngine<T> = Arc<Mutex<Option<Engine<T>>>>;

/// Why a submitted step has no outputs to collect.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StepperError {
    /// The engine refused the step or panicked in it ([`BatchError::Panicked`], also for
    /// a panic on the stepping thread outside the engine's parallel work).
    #[error(transparent)]
    Batch(#[from] BatchError),
    /// No step with this ticket is queued, running or waiting to be collected: it was
    /// collected (or discarded) already, or never issued.
    #[error("no step with ticket {ticket} is in flight or waiting")]
    UnknownTicket {
        /// The ticket asked for.
        ticket: u64,
    },
    /// The engine was closed (its [`SharedEngine`] set to `None`) before the step ran.
    #[error("the engine was closed with this step in flight")]
    Closed,
    /// The step was submitted after [`Stepper::shutdown`]: it never ran.
    #[error("the stepping thread was shut down before this step was submitted")]
    ShutDown,
}

/// One job's outputs, a row per env of its range (as [`Engine::step_envs`] writes them).
#[derive(Debug)]
pub struct JobOutputs {
    /// Observations, `rows × obs_dim`.
    pub obs: Vec<f32>,
    /// Rewards, one per row.
    pub reward: Vec<f32>,
    /// Whether each env's episode terminated.
    pub terminated: Vec<bool>,
    /// Whether each env's episode was truncated.
    pub truncated: Vec<bool>,
    /// Reward terms, `rows × n_terms`.
    pub terms: Vec<f32>,
    /// Status bits, one per row.
    pub status: Vec<u8>,
    /// Final observations (`rows × obs_dim`; only the rows of envs that ended are
    /// written), same_step autoreset only.
    pub final_obs: Option<Vec<f32>>,
}

impl JobOutputs {
    /// Rows (envs) of the job.
    pub fn rows(&self) -> usize {
        self.reward.len()
    }

    fn new(n: usize, od: usize, nt: usize, same_step: bool) -> Self {
        Self {
            obs: vec![0.0; n * od],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            terms: vec![0.0; n * nt],
            status: vec![0; n],
            final_obs: same_step.then(|| vec![0.0; n * od]),
        }
    }

    fn buffers(&mut self) -> StepBuffers<'_> {
        StepBuffers {
            obs: &mut self.obs,
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            terms: Some(&mut self.terms),
            status: Some(&mut self.status),
            final_obs: self.final_obs.as_deref_mut(),
        }
    }
}

struct Job {
    ticket: u64,
    envs: Range<usize>,
    actions: Vec<f32>,
}

#[derive(Default)]
struct Queue {
    jobs: VecDeque<Job>,
    /// The ticket of the job being stepped.
    running: Option<u64>,
    done: HashMap<u64, Result<JobOutputs, StepperError>>,
    next_ticket: u64,
    stop: bool,
    /// Buffers of collected jobs and their actions, for the next jobs (at most
    /// [`SPARES`] each: two groups in flight need two).
    spare_outputs: Vec<JobOutputs>,
    spare_actions: Vec<Vec<f32>>,
}

/// Spare buffers kept of each kind.
const SPARES: usize = 4;

struct Shared {
    queue: Mutex<Queue>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Queue> {
        // The queue holds plain data, consistent at every unlock: a poisoned lock (a
        // panic while held, which no code here can raise) still holds a usable queue.
        self.queue.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The stepping thread (named `carpool-step`) and its queue, shared (`Arc`) by the calls
/// that wait on it. [`Stepper::shutdown`] (or dropping it) stops the thread after the
/// jobs submitted so far and joins it.
pub struct Stepper {
    shared: Arc<Shared>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl std::fmt::Debug for Stepper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let q = self.shared.lock();
        f.debug_struct("Stepper")
            .field("queued", &q.jobs.len())
            .field("running", &q.running)
            .field("done", &q.done.len())
            .finish_non_exhaustive()
    }
}

impl Stepper {
    /// Starts the thread for `engine`, whose steps have `obs_dim` observations and
    /// `n_terms` reward terms (and final observations when `same_step`: the engine's
    /// autoreset is [`crate::AutoresetMode::SameStep`]). The engine is not locked here
    /// (a caller may hold it). Fails with [`BatchError::ThreadPool`] when the thread
    /// cannot be started.
    pub fn start<T: BlockTask + 'static>(
        engine: SharedEngine<T>,
        obs_dim: usize,
        n_terms: usize,
        same_step: bool,
    ) -> Result<Self, BatchError> {
        let shared = Arc::new(Shared { queue: Mutex::new(Queue::default()), changed: Condvar::new() });
        let for_thread = shared.clone();
        let thread = std::thread::Builder::new()
            .name("carpool-step".into())
            .spawn(move || run(&for_thread, &engine, obs_dim, n_terms, same_step))
            .map_err(|e| BatchError::ThreadPool(e.to_string()))?;
        Ok(Self { shared, thread: Mutex::new(Some(thread)) })
    }

    /// Queues a step of the envs `envs` with `actions` (`envs.len() × action_dim`,
    /// copied; checked by the caller, e.g. with [`crate::check_step_actions`], since a
    /// refusal is only reported at collect); its ticket. Tickets count up from 0. After
    /// [`Stepper::shutdown`] the step does not run: its collect is
    /// [`StepperError::ShutDown`].
    pub fn submit(&self, envs: Range<usize>, actions: &[f32]) -> u64 {
        let mut q = self.shared.lock();
        if q.stop {
            let ticket = q.next_ticket;
            q.next_ticket += 1;
            q.done.insert(ticket, Err(StepperError::ShutDown));
            return ticket;
        }
        let mut buf = q.spare_actions.pop().unwrap_or_default();
        buf.clear();
        buf.extend_from_slice(actions);
        let actions = buf;
        let ticket = q.next_ticket;
        q.next_ticket += 1;
        q.jobs.push_back(Job { ticket, envs, actions });
        self.shared.changed.notify_all();
        ticket
    }

    /// Waits for job `ticket` and takes its outputs (or the error its step raised).
    /// A ticket that is neither queued, running nor done (collected already, or never
    /// issued) is [`StepperError::UnknownTicket`] at once, never a wait.
    pub fn collect(&self, ticket: u64) -> Result<JobOutputs, StepperError> {
        let mut q = self.shared.lock();
        loop {
            if let Some(r) = q.done.remove(&ticket) {
                return r;
            }
            let pending = q.running == Some(ticket) || q.jobs.iter().any(|j| j.ticket == ticket);
            if !pending {
                return Err(StepperError::UnknownTicket { ticket });
            }
            q = self.shared.changed.wait(q).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// Waits until no job is queued or running (their outputs wait to be collected).
    pub fn wait_idle(&self) {
        let mut q = self.shared.lock();
        while !q.jobs.is_empty() || q.running.is_some() {
            q = self.shared.changed.wait(q).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// Hands a collected job's buffers back for later jobs of as many rows.
    pub fn recycle(&self, out: JobOutputs) {
        let mut q = self.shared.lock();
        if q.spare_outputs.len() < SPARES {
            q.spare_outputs.push(out);
        }
    }

    /// Drops every job's outputs not yet collected (call after [`Stepper::wait_idle`]:
    /// jobs still queued or running are kept).
    pub fn discard_done(&self) {
        self.shared.lock().done.clear();
    }

    /// Stops the thread once the jobs submitted so far are stepped (their outputs wait to
    /// be collected), and joins it; idempotent. Jobs submitted afterwards do not run.
    pub fn shutdown(&self) {
        self.shared.lock().stop = true;
        self.shared.changed.notify_all();
        let thread = self.thread.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(t) = thread {
            let _ = t.join(); // the thread catches every panic of a step; nothing to report
        }
    }
}

impl Drop for Stepper {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The thread: steps the queued jobs in order until stopped (the jobs queued before the
/// stop are still stepped, so every submitted ticket gets its outputs).
fn run<T: BlockTask>(shared: &Shared, engine: &SharedEngine<T>, od: usize, nt: usize, same_step: bool) {
    loop {
        let (job, spare) = {
            let mut q = shared.lock();
            loop {
                if let Some(job) = q.jobs.pop_front() {
                    q.running = Some(job.ticket);
                    let n = job.envs.len();
                    let spare =
                        q.spare_outputs.iter().position(|o| o.rows() == n).map(|i| q.spare_outputs.swap_remove(i));
                    break (job, spare);
                }
                if q.stop {
                    return;
                }
                q = shared.changed.wait(q).unwrap_or_else(|p| p.into_inner());
            }
        };
        // Every row of a spare is overwritten by the step (final_obs only where an env
        // ended, and only those rows are read).
        let mut out = spare.unwrap_or_else(|| JobOutputs::new(job.envs.len(), od, nt, same_step));
        // The engine catches panics in its parallel work (and poisons itself); a panic
        // anywhere else here must still answer the job, or its collector would wait
        // forever.
        let result = catch_unwind(AssertUnwindSafe(|| {
            let mut guard = engine.lock().unwrap_or_else(|p| p.into_inner());
            match guard.as_mut() {
                None => Err(StepperError::Closed),
                Some(e) => Ok(e.step_envs(job.envs.clone(), &job.actions, out.buffers())?),
            }
        }))
        .unwrap_or_else(|p| {
            Err(StepperError::Batch(BatchError::Panicked {
                op: "step",
                message: format!(
                    "a panic in the stepping thread, outside the engine's parallel work: {}",
                    crate::panic_message(&*p)
                ),
            }))
        });
        let mut q = shared.lock();
        q.running = None;
        q.done.insert(job.ticket, result.map(|()| out));
        if q.spare_actions.len() < SPARES {
            q.spare_actions.push(job.actions);
        }
        shared.changed.notify_all();
    }
}
