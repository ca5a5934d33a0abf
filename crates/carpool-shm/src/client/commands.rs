//! The client's commands: reset, step (all N envs, or a range with step-envs requests in
//! flight), get-params; each reply read in place.

use std::ops::Range;

use carpool_batch::{Seeds, check_step_actions};

use super::{Client, Current, InFlight};
use crate::error::ShmError;
use crate::protocol::*;

/// The outputs of one step, borrowed from the received sample (valid until the next
/// request of the client).
#[derive(Debug)]
pub struct StepView<'a> {
    /// `N × obs_dim`.
    pub obs: &'a [f32],
    /// `N`.
    pub reward: &'a [f32],
    /// `N`.
    pub terminated: &'a [bool],
    /// `N`.
    pub truncated: &'a [bool],
    /// `N × n_terms`.
    pub terms: &'a [f32],
    /// `N` task status bits.
    pub status: &'a [u8],
    /// SAME_STEP: `N × obs_dim`; only rows of envs that ended are meaningful.
    pub final_obs: Option<&'a [f32]>,
}

impl Client {
    /// Resets the envs of `mask` (all when `None`). Returns the observations, `N × obs_dim`;
    /// with a mask only the rows of reset envs are meaningful.
    pub fn reset(&mut self, seeds: Seeds<'_>, mask: Option<&[bool]>) -> Result<&[f32], ShmError> {
        let n = self.info.num_envs;
        if let Some(m) = mask
            && m.len() != n
        {
            return Err(ShmError::Protocol(format!("reset mask has {} entries, num_envs is {n}", m.len())));
        }
        if let Seeds::PerEnv(s) = seeds
            && s.len() != n
        {
            return Err(ShmError::Protocol(format!("{} per-env seeds, num_envs is {n}", s.len())));
        }
        let mut flags = 0;
        let mut seed = 0;
        match seeds {
            Seeds::Continue => {}
            Seeds::Base(s) => {
                flags |= FLAG_SEED;
                seed = s;
            }
            Seeds::PerEnv(_) => flags |= FLAG_PER_ENV_SEEDS,
        }
        if mask.is_some() {
            flags |= FLAG_MASK;
        }
        let mut hdr = self.header(Command::Reset, flags);
        hdr.seed = seed;
        let rl = ResetLayout::new(n);
        let blocks = if flags & (FLAG_PER_ENV_SEEDS | FLAG_MASK) != 0 { rl.total_bytes / ALIGN } else { 1 };
        self.roundtrip(hdr, blocks, |b| {
            if let Seeds::PerEnv(s) = seeds {
                // SAFETY: offset 0, aligned, n u64 within total_bytes.
                unsafe { view_mut::<u64>(b, rl.seeds, n) }.copy_from_slice(s);
            }
            if let Some(m) = mask {
                for (d, &v) in b[rl.mask..rl.mask + n].iter_mut().zip(m) {
                    *d = u8::from(v);
                }
            }
        })?;
        // SAFETY: obs at 0 of the reset reply, n·od f32.
        Ok(unsafe { view::<f32>(self.current_bytes(), self.layout.obs, n * self.layout.obs_dim) })
    }

    /// Steps with `actions` (`N × action_dim`, checked by the engine's rule: a non-finite
    /// one is refused here under the `error` policy), copied into the request sample.
    pub fn step(&mut self, actions: &[f32]) -> Result<StepView<'_>, ShmError> {
        let (n, ad) = (self.info.num_envs, self.info.action_dim());
        check_step_actions(n, ad, self.info.non_finite_actions, 0..n, actions)?;
        let mut hdr = self.header(Command::Step, 0);
        hdr.n_values = (n * ad) as u64;
        self.roundtrip(hdr, step_request_bytes(n, ad) / ALIGN, |b| {
            // SAFETY: offset 0, aligned, n·ad f32 within the payload.
            unsafe { view_mut::<f32>(b, 0, n * ad) }.copy_from_slice(actions)
        })?;
        self.step_view(&self.layout)
    }

    /// Sends a step of envs `first_env..first_env + k` alone, `actions` holding their
    /// `k × action_dim` values (checked by the engine's rule, as for [`Client::step`]),
    /// without waiting for it. The range must be whole SIMD blocks (start at a multiple of
    /// 8, end at one or at N), as for [`carpool_batch::Engine::step_envs`]. The server steps
    /// them in the order sent; receive the replies, oldest first, with
    /// [`Client::recv_step_envs`]. Any number may be outstanding: beyond
    /// [`limits::MAX_IN_FLIGHT`] on the wire, the oldest reply is first received into a
    /// copy (as any other request does with every reply due). Returns the request's seq.
    pub fn send_step_envs(&mut self, first_env: usize, actions: &[f32]) -> Result<u64, ShmError> {
        let (n, ad) = (self.info.num_envs, self.info.action_dim());
        if ad == 0 || actions.is_empty() || !actions.len().is_multiple_of(ad) {
            return Err(ShmError::Protocol(format!(
                "step-envs actions must be a positive whole number of rows of action_dim = {ad} values, got {}",
                actions.len()
            )));
        }
        let envs = first_env..first_env + actions.len() / ad;
        check_step_actions(n, ad, self.info.non_finite_actions, envs.clone(), actions)?;
        if self.closed {
            return Err(ShmError::Closed { service: self.service.clone() });
        }
        self.receive_in_flight(limits::MAX_IN_FLIGHT - 1)?;
        let mut hdr = self.header(Command::StepEnvs, 0);
        hdr.n_values = actions.len() as u64;
        // The range is within N, which is far below u32::MAX (the engine's memory).
        hdr.first_env = u32::try_from(envs.start).map_err(|_| ShmError::Protocol("first_env > u32::MAX".into()))?;
        hdr.env_count = u32::try_from(envs.len()).map_err(|_| ShmError::Protocol("env_count > u32::MAX".into()))?;
        self.send_request(hdr, step_request_bytes(envs.len(), ad) / ALIGN, |b| {
            // SAFETY: offset 0, aligned, k·ad f32 within the payload.
            unsafe { view_mut::<f32>(b, 0, actions.len()) }.copy_from_slice(actions)
        })?;
        self.in_flight.push_back(InFlight { hdr, received: None });
        Ok(hdr.seq)
    }

    /// Step-envs requests sent and not yet handed out by [`Client::recv_step_envs`].
    pub fn step_envs_in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// The seq of the oldest step-envs request not yet handed out (what the next
    /// [`Client::recv_step_envs`] returns), if any.
    pub fn next_step_envs_seq(&self) -> Option<u64> {
        self.in_flight.front().map(|f| f.hdr.seq)
    }

    /// The reply of the oldest step-envs request not yet handed out (waiting for it if it
    /// was not received early): its envs and their outputs (rows of those envs alone). A
    /// request the server rejected is handed out as its error; either way it is no longer
    /// outstanding.
    pub fn recv_step_envs(&mut self) -> Result<(Range<usize>, StepView<'_>), ShmError> {
        let Some(f) = self.in_flight.pop_front() else {
            return Err(ShmError::Protocol("recv_step_envs with no step-envs request in flight".into()));
        };
        self.release_current();
        let hdr = f.hdr;
        match f.received {
            Some(Ok(buf)) => self.current = Current::Copy(buf),
            Some(Err(e)) => return Err(e),
            None => {
                let s = self.wait_reply(&hdr)?;
                let rh = *s.user_header();
                self.current = Current::Sample(s);
                if (rh.first_env, rh.env_count) != (hdr.first_env, hdr.env_count) {
                    return Err(ShmError::Protocol(format!(
                        "the reply to step-envs seq {} is for envs {}+{}, the request for {}+{}",
                        hdr.seq, rh.first_env, rh.env_count, hdr.first_env, hdr.env_count
                    )));
                }
            }
        }
        let first = hdr.first_env as usize;
        let count = hdr.env_count as usize;
        let l = StepLayout::new(count, self.layout.obs_dim, self.layout.n_terms, self.layout.final_obs.is_some());
        Ok((first..first + count, self.step_view(&l)?))
    }

    /// One step of envs `first_env..` alone: [`Client::send_step_envs`] then
    /// [`Client::recv_step_envs`].
    pub fn step_envs(&mut self, first_env: usize, actions: &[f32]) -> Result<StepView<'_>, ShmError> {
        self.send_step_envs(first_env, actions)?;
        Ok(self.recv_step_envs()?.1)
    }

    /// The outputs of the last reply, a step reply of layout `l` (a protocol error if
    /// the reply is shorter than the layout).
    fn step_view(&self, l: &StepLayout) -> Result<StepView<'_>, ShmError> {
        let n = l.num_envs;
        let b = self.current_bytes();
        if b.len() < l.total_bytes {
            return Err(ShmError::Protocol(format!(
                "a step reply of {} bytes, its layout for {n} envs needs {}",
                b.len(),
                l.total_bytes
            )));
        }
        // SAFETY: the server wrote a step reply of this layout: aligned, in bounds
        // (checked); the flags hold 0/1 written as bool.
        Ok(unsafe {
            StepView {
                obs: view::<f32>(b, l.obs, n * l.obs_dim),
                reward: view::<f32>(b, l.reward, n),
                terminated: view::<bool>(b, l.terminated, n),
                truncated: view::<bool>(b, l.truncated, n),
                terms: view::<f32>(b, l.terms, n * l.n_terms),
                status: view::<u8>(b, l.status, n),
                final_obs: l.final_obs.map(|o| view::<f32>(b, o, n * l.obs_dim)),
            }
        })
    }

    /// Every env's current parameters, `N × param_names.len()`, row-major.
    pub fn params(&mut self) -> Result<Vec<f64>, ShmError> {
        let count = self.info.num_envs * self.info.param_names.len();
        let hdr = self.header(Command::GetParams, 0);
        self.roundtrip(hdr, 1, |_| {})?;
        let b = self.current_bytes();
        if b.len() < count * 8 {
            return Err(ShmError::Protocol(format!("a get-params reply of {} bytes, {count} f64 expected", b.len())));
        }
        // SAFETY: f64 × count at offset 0 of the reply (length checked).
        Ok(unsafe { view::<f64>(b, 0, count) }.to_vec())
    }
}
