//! The server loop: owns an [`Engine`], answers one client at a time.
//!
//! * The engine writes its outputs straight into the loaned response sample (no copy).
//! * Waits on the `to-server` event with a timeout slice (optionally after a short spin);
//!   between slices it checks for SIGINT/SIGTERM and cleans up dead nodes, so a client
//!   killed mid-step frees its place for the next one.
//! * Every request it reads gets exactly one reply, in order, echoing the request's
//!   `session` and `seq`: the result, or an error reply. Requests are checked before they
//!   reach the engine ([`crate::check`]); a rejected one changes nothing. Requests of a
//!   session other than the open one (a client that left with requests queued) get
//!   [`Status::SessionMismatch`] and change nothing.
//! * A panic in the engine is caught: it is logged, the reply is [`Status::Internal`], and
//!   the server refuses further reset/step/get-params (the engine's state is unknown) until
//!   it is restarted; get-spec and close still work.
//! * It never blocks on a client: replies to a client whose queue is full are not
//!   delivered (counted in [`ServeStats::undelivered`] and logged), never waited for.
//! * No reply is ever sent for a client that has left (its ports are gone: it exited, or
//!   was killed and cleaned up), even to a request it sent before it left
//!   ([`ServeStats::departed`]): the next client's queue holds its own replies only. (The
//!   request itself may have run; the next session starts un-reset anyway.)
//! * A session starts un-reset ([`Engine::require_reset`]): its steps are refused with
//!   [`Status::NotReset`] until it resets every env, as a new in-process env.

use std::mem::MaybeUninit;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use carpool_batch::{AutoresetMode, Engine, Seeds, StepBuffers};
use carpool_env::BlockTask;
use iceoryx2::identifiers::{UniqueNodeId, UniquePublisherId};
use iceoryx2::port::listener::{Listener, ListenerCreateError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::check::{Expect, Reject, check, reset_request, step_range};
use crate::error::{ShmError, ipc};
use crate::info::ServerInfo;
use crate::protocol::*;

/// How a server runs.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// The service name (`NAME`; the services are `NAME/request`, ...).
    pub service: String,
    /// Spin this long checking for a request before blocking (0: block at once).
    pub spin: Duration,
    /// Longest single block on the event; between blocks the server checks for
    /// termination and dead nodes.
    pub poll_slice: Duration,
    /// Log one line per client close/death to stderr.
    pub verbose: bool,
    /// The resolved task config as TOML, passed on in get-spec (may be empty).
    pub config_toml: String,
    /// Tests only: answer every request as a server of this other protocol version
    /// would (a version-mismatch reply with that version), to test clients against a
    /// server of another release.
    #[doc(hidden)]
    pub pretend_version: Option<u32>,
}

impl ServerConfig {
    /// Defaults for `service`.
    pub fn new(service: &str) -> Self {
        Self {
            service: service.to_owned(),
            spin: Duration::ZERO,
            poll_slice: Duration::from_millis(100),
            verbose: true,
            config_toml: String::new(),
            pretend_version: None,
        }
    }
}

/// Counters of one [`Server::run`].
#[derive(Debug, Clone, Default)]
pub struct ServeStats {
    /// Requests answered (errors included).
    pub requests: u64,
    /// Error replies.
    pub errors: u64,
    /// Sessions closed with a close command.
    pub closes: u64,
    /// Sessions opened (a get-spec with a session id other than the open one's).
    pub sessions: u64,
    /// Replies iceoryx2 could not deliver (the client's queue was full or it was gone).
    pub undelivered: u64,
    /// Requests dropped unanswered, or replies not sent, because their client had left.
    pub departed: u64,
}

type Ipc = ipc::Service;

/// A bound server: its services exist and it is the one listener on `NAME/to-server`.
pub struct Server<T: BlockTask> {
    engine: Engine<T>,
    cfg: ServerConfig,
    info: ServerInfo,
    info_json: Vec<u8>,
    layout: StepLayout,
    node: Node<Ipc>,
    /// The services themselves: who is attached to them (a request's client, by node).
    request_service: PubSubFactory<Ipc, [Block64], RequestHeader>,
    response_service: PubSubFactory<Ipc, [Block64], ResponseHeader>,
    requests: Subscriber<Ipc, [Block64], RequestHeader>,
    responses: Publisher<Ipc, [Block64], ResponseHeader>,
    listener: Listener<Ipc>,
    notifier: Notifier<Ipc>,
    poisoned: Option<String>,
    session: Option<u64>,
    /// The publisher of the request being served and its client's node (None: that
    /// publisher is gone already), looked up once per publisher: its reply goes to that
    /// client only.
    publisher_node: Option<(UniquePublisherId, Option<UniqueNodeId>)>,
    stop: Arc<AtomicBool>,
    stats: ServeStats,
}

impl<T: BlockTask> std::fmt::Debug for Server<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Server").field("service", &self.cfg.service).field("engine", &self.engine).finish()
    }
}

fn service_name(name: &str) -> Result<ServiceName, ShmError> {
    ServiceName::new(name).map_err(|e| ShmError::Protocol(format!("invalid service name `{name}`: {e:?}")))
}

impl<T: BlockTask> Server<T> {
    /// Creates (or, after a crash, re-opens) the services of `cfg.service` and attaches to
    /// them. Fails with [`ShmError::ServiceInUse`] when another server holds the name.
    pub fn bind(engine: Engine<T>, cfg: ServerConfig) -> Result<Self, ShmError> {
        let names = ServiceNames::new(&cfg.service);
        let node_name = NodeName::new(&format!("carpool-serve:{}", cfg.service))
            .or_else(|_| NodeName::new("carpool-serve"))
            .map_err(ipc("node name"))?;
        // Creating a node removes the stale resources of dead nodes (iceoryx2's default),
        // among them those of a server or client that was killed on this name.
        let node = NodeBuilder::new().name(&node_name).create::<Ipc>().map_err(ipc("create node"))?;
        node.try_cleanup_dead_nodes();
        // Installs the SIGINT/SIGTERM handler now, not at the first wait.
        let _ = node.wait(Duration::ZERO);

        let to_server = node
            .service_builder(&service_name(&names.to_server)?)
            .event()
            .max_listeners(limits::PORTS)
            .max_notifiers(limits::PORTS)
            .max_nodes(limits::NODES)
            .event_id_max_value(8)
            .notifier_dead_event(EventId::new(EVENT_PEER_DIED))
            .open_or_create()
            .map_err(ipc(format!("open or create event service `{}`", names.to_server)))?;
        // The single listener is the lock on the name.
        let listener = match to_server.listener_builder().create() {
            Ok(l) => l,
            Err(ListenerCreateError::ExceedsMaxSupportedListeners) => {
                return Err(ShmError::ServiceInUse { service: cfg.service.clone() });
            }
            Err(e) => return Err(ShmError::Ipc(format!("create listener on `{}`: {e:?}", names.to_server))),
        };
        let to_client = node
            .service_builder(&service_name(&names.to_client)?)
            .event()
            .max_listeners(limits::PORTS)
            .max_notifiers(limits::PORTS)
            .max_nodes(limits::NODES)
            .event_id_max_value(8)
            .notifier_dead_event(EventId::new(EVENT_PEER_DIED))
            .open_or_create()
            .map_err(ipc(format!("open or create event service `{}`", names.to_client)))?;
        let notifier = to_client.notifier_builder().default_event_id(EventId::new(EVENT_MESSAGE)).create().map_err(
            |e| match e {
                iceoryx2::port::notifier::NotifierCreateError::ExceedsMaxSupportedNotifiers => {
                    ShmError::ServiceInUse { service: cfg.service.clone() }
                }
                e => ShmError::Ipc(format!("create notifier on `{}`: {e:?}", names.to_client)),
            },
        )?;

        let request_service = node
            .service_builder(&service_name(&names.request)?)
            .publish_subscribe::<[Block64]>()
            .user_header::<RequestHeader>()
            .max_publishers(limits::PORTS)
            .max_subscribers(limits::PORTS)
            .max_nodes(limits::NODES)
            .history_size(0)
            .subscriber_max_buffer_size(limits::BUFFER)
            .subscriber_max_borrowed_samples(limits::BORROWED)
            // A full queue refuses a sample (the sender sees 0 receivers); it never
            // overwrites an unread request.
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(ipc(format!("open or create service `{}`", names.request)))?;
        let response_service = node
            .service_builder(&service_name(&names.response)?)
            .publish_subscribe::<[Block64]>()
            .user_header::<ResponseHeader>()
            .max_publishers(limits::PORTS)
            .max_subscribers(limits::PORTS)
            .max_nodes(limits::NODES)
            .history_size(0)
            .subscriber_max_buffer_size(limits::BUFFER)
            .subscriber_max_borrowed_samples(limits::BORROWED)
            // Nor an unread reply: a reply to a full queue is counted as undelivered.
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(ipc(format!("open or create service `{}`", names.response)))?;

        let spec = engine.spec();
        let autoreset = engine.autoreset();
        let layout =
            StepLayout::new(engine.num_envs(), spec.obs_dim(), spec.n_terms(), autoreset == AutoresetMode::SameStep);
        let mut info = ServerInfo::new(
            &cfg.service,
            node.id().value(),
            spec,
            engine.num_envs(),
            engine.num_threads(),
            autoreset.name(),
            engine.non_finite_policy(),
            engine.task().param_names(),
        );
        info.config_toml = cfg.config_toml.clone();
        let info_json = serde_json::to_vec(&info).map_err(|e| ShmError::Protocol(format!("spec to JSON: {e}")))?;
        let initial_blocks = layout.total_blocks().max(blocks_for(info_json.len()));

        let requests = request_service
            .subscriber_builder()
            .create()
            .map_err(ipc(format!("create subscriber on `{}`", names.request)))?;
        let responses = response_service
            .publisher_builder()
            .initial_max_slice_len(initial_blocks)
            // get-params (f64 per parameter) may need more than a step; grow then.
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(limits::LOANED)
            // Never wait for a client that does not read its replies.
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(ipc(format!("create publisher on `{}`", names.response)))?;

        Ok(Self {
            engine,
            cfg,
            info,
            info_json,
            layout,
            node,
            request_service,
            response_service,
            requests,
            responses,
            listener,
            notifier,
            poisoned: None,
            session: None,
            publisher_node: None,
            stop: Arc::new(AtomicBool::new(false)),
            stats: ServeStats::default(),
        })
    }

    /// What get-spec answers.
    pub fn info(&self) -> &ServerInfo {
        &self.info
    }

    /// The engine.
    pub fn engine_mut(&mut self) -> &mut Engine<T> {
        &mut self.engine
    }

    /// Setting this flag ends [`Server::run`] within one poll slice (for servers run on a
    /// thread; a process uses SIGINT/SIGTERM).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    fn log(&self, msg: &str) {
        if self.cfg.verbose {
            eprintln!("carpool serve [{}]: {msg}", self.cfg.service);
        }
    }

    fn termination_requested(&self) -> bool {
        self.stop.load(Ordering::Relaxed) || self.node.wait(Duration::ZERO).is_err()
    }

    /// Serves until SIGINT/SIGTERM (or the stop flag). Dropping the server afterwards
    /// removes its ports; iceoryx2 removes each service when its last user is gone.
    pub fn run(&mut self) -> Result<ServeStats, ShmError> {
        let mut last_check = Instant::now();
        let mut last_cleanup = Instant::now();
        loop {
            // Drain every request that is there.
            loop {
                match self.requests.receive() {
                    Ok(Some(sample)) => self.handle(sample),
                    Ok(None) => break,
                    Err(e) => {
                        self.log(&format!("receive failed: {e:?}"));
                        break;
                    }
                }
            }
            if last_check.elapsed() >= self.cfg.poll_slice {
                last_check = Instant::now();
                if self.termination_requested() {
                    break;
                }
            }
            if !self.cfg.spin.is_zero() {
                let t0 = Instant::now();
                let mut got = false;
                while t0.elapsed() < self.cfg.spin {
                    if self.requests.has_samples().unwrap_or(false) {
                        got = true;
                        break;
                    }
                    std::hint::spin_loop();
                }
                if got {
                    // The wake-up event is left pending: draining it (a syscall) would
                    // also rearm the client's notify into a syscall of its own at every
                    // request, while a pending one makes the next notify an atomic
                    // store. The first blocking wait after the burst consumes it.
                    continue;
                }
            }
            let mut peer_died = false;
            let woke = self.listener.timed_wait(
                |a| {
                    if a.id.as_value() == EVENT_PEER_DIED {
                        peer_died = true;
                    }
                },
                self.cfg.poll_slice,
            );
            if peer_died {
                self.log("a client died; its resources were cleaned up, waiting for the next client");
            }
            match woke {
                Ok(0) | Err(_) => {
                    // Idle slice: termination, and dead nodes (a client killed mid-step).
                    last_check = Instant::now();
                    if self.termination_requested() {
                        break;
                    }
                    if last_cleanup.elapsed() >= Duration::from_millis(500) {
                        last_cleanup = Instant::now();
                        let state = self.node.try_cleanup_dead_nodes();
                        if state.cleanups > 0 {
                            self.log(&format!("cleaned up {} dead node(s)", state.cleanups));
                        }
                    }
                }
                Ok(_) => {}
            }
        }
        self.log("termination requested; shutting down");
        Ok(self.stats.clone())
    }

    fn header(&self, req: &RequestHeader, status: Status) -> ResponseHeader {
        let spec = self.engine.spec();
        ResponseHeader {
            magic: MAGIC,
            version: self.cfg.pretend_version.unwrap_or(PROTOCOL_VERSION),
            command: req.command,
            status: status as u32,
            seq: req.seq,
            num_envs: self.engine.num_envs() as u64,
            payload_bytes: 0,
            flags: if self.layout.final_obs.is_some() { FLAG_FINAL_OBS } else { 0 },
            obs_dim: spec.obs_dim() as u32,
            action_dim: spec.action_dim() as u32,
            n_terms: spec.n_terms() as u32,
            session: req.session,
            first_env: req.first_env,
            env_count: req.env_count,
        }
    }

    /// Notes `publisher` as the requester's (in [`Server::publisher_node`]), finding its
    /// node when the publisher is another than the last one's.
    fn note_requester(&mut self, publisher: UniquePublisherId) {
        if matches!(self.publisher_node, Some((p, _)) if p == publisher) {
            return;
        }
        let mut node = None;
        self.request_service.dynamic_config().list_publishers(|d| {
            if d.publisher_id == publisher {
                node = Some(d.node_id);
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        });
        self.publisher_node = Some((publisher, node));
    }

    /// Whether the client of `node` is still attached: it has the subscriber on
    /// `NAME/response` (one at a time; a client's ports come and go together).
    fn client_present(&self, node: Option<UniqueNodeId>) -> bool {
        let Some(node) = node else { return false };
        let mut present = false;
        self.response_service.dynamic_config().list_subscribers(|s| {
            present = s.node_id == node;
            if present { CallbackProgression::Stop } else { CallbackProgression::Continue }
        });
        present
    }

    /// Sends a filled reply to the client of the request being served; counts (and logs)
    /// one iceoryx2 could not deliver. A reply whose client has left is not sent: it would
    /// land in the next client's queue.
    fn send(&mut self, req: &RequestHeader, sample: SampleMut<Ipc, [Block64], ResponseHeader>) -> Result<(), Reject> {
        let requester = self.publisher_node.and_then(|(_, node)| node);
        if !self.client_present(requester) {
            self.stats.departed += 1;
            self.log(&format!("reply to seq {} of session {:#x} not sent: its client has left", req.seq, req.session));
            return Ok(());
        }
        match sample.send() {
            Ok(0) => {
                self.stats.undelivered += 1;
                self.log(&format!(
                    "reply to seq {} of session {:#x} not delivered: the client's queue is full (more than {} requests in flight) or it is gone",
                    req.seq,
                    req.session,
                    limits::MAX_IN_FLIGHT
                ));
                Ok(())
            }
            Ok(_) => Ok(()),
            Err(e) => Err(Reject(Status::Internal, format!("send failed: {e:?}"))),
        }
    }

    fn send_error(&mut self, req: &RequestHeader, status: Status, msg: &str) {
        self.stats.errors += 1;
        let text = msg.as_bytes();
        let mut hdr = self.header(req, status);
        hdr.payload_bytes = text.len() as u64;
        match self.responses.loan_slice_uninit(blocks_for(text.len())) {
            Ok(mut s) => {
                *s.user_header_mut() = hdr;
                let bytes = uninit_bytes(s.payload_mut());
                bytes[..text.len()].copy_from_slice(text);
                // SAFETY: the error reader reads only `payload_bytes` bytes, all written.
                let s = unsafe { s.assume_init() };
                if let Err(Reject(_, e)) = self.send(req, s) {
                    self.log(&format!("sending an error reply failed: {e}"));
                }
            }
            Err(e) => self.log(&format!("loan for an error reply failed: {e:?}")),
        }
    }

    /// Answers one request: exactly one reply (the result or an error), then a wake-up.
    fn handle(&mut self, sample: Sample<Ipc, [Block64], RequestHeader>) {
        self.stats.requests += 1;
        let req = *sample.user_header();
        // Its reply goes to its client alone (checked when it is sent): a client that left
        // with requests queued gets nothing, and its replies never reach the next one's.
        self.note_requester(sample.header().publisher_id());
        let payload = as_bytes(sample.payload());
        if let Some(v) = self.cfg.pretend_version {
            drop(sample);
            let msg = format!("protocol version {} is not this server's version {v}", req.version);
            self.send_error(&req, Status::VersionMismatch, &msg);
            let _ = self.notifier.notify();
            return;
        }
        let expect = Expect {
            num_envs: self.engine.num_envs(),
            action_dim: self.engine.spec().action_dim(),
            session: self.session,
        };
        let result = check(&req, payload, &expect).and_then(|command| self.dispatch(command, &req, payload));
        drop(sample);
        if let Err(Reject(status, msg)) = result {
            self.send_error(&req, status, &msg);
        }
        let _ = self.notifier.notify();
    }

    /// Runs a checked request and sends its reply.
    fn dispatch(&mut self, command: Command, req: &RequestHeader, payload: &[u8]) -> Result<(), Reject> {
        let n = self.engine.num_envs();
        if let (Some(why), Command::Reset | Command::Step | Command::StepEnvs | Command::GetParams) =
            (&self.poisoned, command)
        {
            return Err(Reject(Status::Internal, format!("the engine panicked earlier ({why}); restart the server")));
        }
        match command {
            Command::GetSpec => {
                if self.session != Some(req.session) {
                    match self.session {
                        Some(old) => self.log(&format!("session {:#x} opened; it ends session {old:#x}", req.session)),
                        None => self.log(&format!("session {:#x} opened", req.session)),
                    }
                    self.session = Some(req.session);
                    self.stats.sessions += 1;
                    // Each client starts its own episodes, as a new in-process env does.
                    self.engine.require_reset();
                }
                let json = std::mem::take(&mut self.info_json);
                let r = self.reply(req, blocks_for(json.len()), |bytes| {
                    bytes[..json.len()].copy_from_slice(&json);
                    Ok(json.len())
                });
                self.info_json = json;
                r
            }
            Command::Close => {
                self.stats.closes += 1;
                self.session = None;
                self.engine.require_reset();
                self.log(&format!("session {:#x} closed", req.session));
                self.reply(req, 1, |_| Ok(0))
            }
            Command::Step => self.step(req, payload, 0..n),
            Command::StepEnvs => self.step(req, payload, step_range(req)),
            Command::Reset => self.reset(req, payload),
            Command::GetParams => {
                let np = self.engine.task().param_names().len();
                let count = n * np;
                let mut params = vec![0.0f64; count];
                self.guarded("get-params", |e| e.params(&mut params))?;
                self.reply(req, blocks_for(count * 8), |bytes| {
                    // SAFETY: offset 0 of a 64-byte aligned payload; f64 accepts any bits.
                    unsafe { view_mut::<f64>(bytes, 0, count) }.copy_from_slice(&params);
                    Ok(count * 8)
                })
            }
        }
    }

    /// Runs an engine call, turning an error into InvalidInput and a panic into Internal.
    fn guarded<R>(
        &mut self,
        what: &str,
        f: impl FnOnce(&mut Engine<T>) -> Result<R, carpool_batch::BatchError>,
    ) -> Result<R, Reject> {
        match catch_unwind(AssertUnwindSafe(|| f(&mut self.engine))) {
            Ok(Ok(r)) => Ok(r),
            // The engine caught a panic in its parallel work itself: the same as one caught here.
            Ok(Err(e @ carpool_batch::BatchError::Panicked { .. })) => {
                let msg = e.to_string();
                self.log(&format!("{msg}; refusing reset/step/get-params until restarted"));
                self.poisoned = Some(msg.clone());
                Err(Reject(Status::Internal, msg))
            }
            Ok(Err(e @ carpool_batch::BatchError::NotReset { .. })) => Err(Reject(Status::NotReset, e.to_string())),
            Ok(Err(e)) => Err(Reject(Status::InvalidInput, e.to_string())),
            Err(p) => {
                let msg = format!("engine panicked in {what}: {}", carpool_batch::panic_message(&*p));
                self.log(&format!("{msg}; refusing reset/step/get-params until restarted"));
                self.poisoned = Some(msg.clone());
                Err(Reject(Status::Internal, msg))
            }
        }
    }

    /// Loans a response of `blocks`, lets `fill` write it (returns payload bytes), sends.
    fn reply(
        &mut self,
        req: &RequestHeader,
        blocks: usize,
        fill: impl FnOnce(&mut [u8]) -> Result<usize, Reject>,
    ) -> Result<(), Reject> {
        let mut sample = self
            .responses
            .loan_slice_uninit(blocks)
            .map_err(|e| Reject(Status::Internal, format!("cannot loan a reply of {blocks} blocks: {e:?}")))?;
        let n = fill(uninit_bytes(sample.payload_mut()))?;
        let mut hdr = self.header(req, Status::Ok);
        hdr.payload_bytes = n as u64;
        *sample.user_header_mut() = hdr;
        // SAFETY: the client reads only what `fill` wrote (see the layouts).
        let sample = unsafe { sample.assume_init() };
        self.send(req, sample)
    }

    /// A step of the envs of `envs` (all N for a step): the engine writes their outputs
    /// into the loaned reply, in the step layout for `envs.len()` rows.
    fn step(&mut self, req: &RequestHeader, payload: &[u8], envs: std::ops::Range<usize>) -> Result<(), Reject> {
        let n = envs.len();
        let ad = self.engine.spec().action_dim();
        // SAFETY: offset 0 of a 64-byte aligned payload holds n·ad f32 (checked: n_values
        // and the payload size).
        let actions = unsafe { view::<f32>(payload, 0, n * ad) };
        let l = if n == self.engine.num_envs() {
            self.layout
        } else {
            StepLayout::new(n, self.layout.obs_dim, self.layout.n_terms, self.layout.final_obs.is_some())
        };
        let (od, nt) = (l.obs_dim, l.n_terms);
        let mut sample = self
            .responses
            .loan_slice_uninit(l.total_blocks())
            .map_err(|e| Reject(Status::Internal, format!("cannot loan a step reply: {e:?}")))?;
        let bytes = uninit_bytes(sample.payload_mut());
        // The flags become `&mut [bool]`: give them valid bits first (2n bytes, no copy).
        bytes[l.terminated..l.terminated + n].fill(0);
        bytes[l.truncated..l.truncated + n].fill(0);
        let base = bytes.as_mut_ptr();
        // SAFETY: the layout's regions are disjoint, in bounds, 64-byte aligned; f32/u8
        // accept any bits and the bool regions were just zeroed.
        let out = unsafe {
            StepBuffers {
                obs: std::slice::from_raw_parts_mut(base.add(l.obs).cast::<f32>(), n * od),
                reward: std::slice::from_raw_parts_mut(base.add(l.reward).cast::<f32>(), n),
                terminated: std::slice::from_raw_parts_mut(base.add(l.terminated).cast::<bool>(), n),
                truncated: std::slice::from_raw_parts_mut(base.add(l.truncated).cast::<bool>(), n),
                terms: Some(std::slice::from_raw_parts_mut(base.add(l.terms).cast::<f32>(), n * nt)),
                status: Some(std::slice::from_raw_parts_mut(base.add(l.status), n)),
                final_obs: l.final_obs.map(|o| std::slice::from_raw_parts_mut(base.add(o).cast::<f32>(), n * od)),
            }
        };
        self.guarded("step", |e| e.step_envs(envs, actions, out))?;
        let mut hdr = self.header(req, Status::Ok);
        hdr.payload_bytes = l.total_bytes as u64;
        *sample.user_header_mut() = hdr;
        // SAFETY: the engine wrote obs, reward, flags, terms, status of every env of the
        // range; final_obs rows are read only for envs that ended (which the engine wrote).
        let sample = unsafe { sample.assume_init() };
        self.send(req, sample)
    }

    fn reset(&mut self, req: &RequestHeader, payload: &[u8]) -> Result<(), Reject> {
        let n = self.engine.num_envs();
        let rl = ResetLayout::new(n);
        // Checked: flags, payload size, mask bytes 0/1 with at least one 1.
        let r = reset_request(req);
        let mask: Option<Vec<bool>> = r.mask.then(|| payload[rl.mask..rl.mask + n].iter().map(|&b| b == 1).collect());
        // SAFETY: offset 0, 64-byte aligned, n u64 (payload size checked).
        let per_env: Option<&[u64]> = r.per_env_seeds.then(|| unsafe { view::<u64>(payload, rl.seeds, n) });
        let seeds = match (per_env, r.base_seed) {
            (Some(s), _) => Seeds::PerEnv(s),
            (None, true) => Seeds::Base(req.seed),
            (None, false) => Seeds::Continue,
        };
        let l = self.layout;
        let mut sample = self
            .responses
            .loan_slice_uninit(l.reset_bytes / ALIGN)
            .map_err(|e| Reject(Status::Internal, format!("cannot loan a reset reply: {e:?}")))?;
        let bytes = uninit_bytes(sample.payload_mut());
        // SAFETY: offset 0, aligned, n·od f32 within reset_bytes.
        let obs = unsafe { view_mut::<f32>(bytes, l.obs, n * l.obs_dim) };
        self.guarded("reset", |e| e.reset(seeds, mask.as_deref(), obs))?;
        let mut hdr = self.header(req, Status::Ok);
        hdr.payload_bytes = l.reset_bytes as u64;
        *sample.user_header_mut() = hdr;
        // SAFETY: rows of reset envs were written; the client keeps its own rows of others.
        let sample = unsafe { sample.assume_init() };
        self.send(req, sample)
    }
}

/// The bytes of a loaned, uninitialized payload.
///
/// The payload lives in a shared-memory segment that the OS zero-filled when it was
/// mapped and that only ever holds plain bytes afterwards, so reading it as `u8` is sound.
fn uninit_bytes(p: &mut [MaybeUninit<Block64>]) -> &mut [u8] {
    // SAFETY: see above; Block64 is 64 plain bytes with no padding.
    unsafe { std::slice::from_raw_parts_mut(p.as_mut_ptr().cast::<u8>(), p.len() * ALIGN) }
}
