//! The Rust client: opens a server's services (it never creates them), one request at
//! a time (or up to [`limits::MAX_IN_FLIGHT`] step-envs requests, answered in order),
//! replies read in place from the received sample.
//!
//! Each connect picks a fresh random session id; a reply is taken only if it carries
//! this session and the seq of the request waited for. Any other (a reply to a client
//! that left with requests queued, or to an abandoned request of this one) is dropped and
//! counted ([`Client::dropped_replies`]).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

mod commands;

pub use commands::StepView;

use crate::error::{ShmError, ipc};
use crate::info::ServerInfo;
use crate::protocol::*;
use crate::reply::{Verdict, new_session_id, verdict};

type Ipc = ipc::Service;

/// How a client connects and waits.
#[derive(Debug, Clone)]
pub struct ConnectOptions {
    /// How long `connect` waits for a server to appear on the name.
    pub connect_timeout: Duration,
    /// How long one request waits for its reply.
    pub reply_timeout: Duration,
    /// Longest single block on the event; between blocks the client checks that the
    /// server node is still alive.
    pub poll_slice: Duration,
    /// Spin this long polling for the reply before blocking (0: block at once).
    pub spin: Duration,
}

impl Default for ConnectOptions {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(10),
            reply_timeout: Duration::from_secs(30),
            poll_slice: Duration::from_millis(50),
            spin: Duration::ZERO,
        }
    }
}

/// A connected client.
pub struct Client {
    service: String,
    node: Node<Ipc>,
    requests: Publisher<Ipc, [Block64], RequestHeader>,
    responses: Subscriber<Ipc, [Block64], ResponseHeader>,
    notifier: Notifier<Ipc>,
    listener: Listener<Ipc>,
    info: ServerInfo,
    layout: StepLayout,
    server_node: u128,
    session: u64,
    seq: u64,
    dropped: u64,
    last: Option<Sample<Ipc, [Block64], ResponseHeader>>,
    /// Step-envs requests sent and not yet received, oldest first.
    in_flight: VecDeque<RequestHeader>,
    opts: ConnectOptions,
    closed: bool,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client").field("service", &self.service).field("num_envs", &self.info.num_envs).finish()
    }
}

fn service_name(name: &str) -> Result<ServiceName, ShmError> {
    ServiceName::new(name).map_err(|e| ShmError::Protocol(format!("invalid service name `{name}`: {e:?}")))
}

/// Whether the node with id `id` is alive.
pub fn node_alive(id: u128) -> bool {
    let mut alive = false;
    let _ = Node::<Ipc>::list(Config::global_config(), |s| {
        if let NodeState::Alive(v) = &s
            && v.id().value() == id
        {
            alive = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    alive
}

impl Client {
    /// Connects to the server on `service`: waits up to `opts.connect_timeout` for it to
    /// appear, attaches, and fetches its spec.
    pub fn connect(service: &str, opts: ConnectOptions) -> Result<Self, ShmError> {
        let names = ServiceNames::new(service);
        let node = NodeBuilder::new()
            .name(&NodeName::new("carpool-client").map_err(ipc("node name"))?)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(ipc("create node"))?;
        let (sn_to_server, sn_to_client, sn_request, sn_response) = (
            service_name(&names.to_server)?,
            service_name(&names.to_client)?,
            service_name(&names.request)?,
            service_name(&names.response)?,
        );
        let t0 = Instant::now();
        // Wait for the server's services and its ports on them.
        let (request_service, response_service, to_server, to_client) = loop {
            let opened = (|| {
                let to_server = node.service_builder(&sn_to_server).event().open().ok()?;
                let to_client = node.service_builder(&sn_to_client).event().open().ok()?;
                let req = node
                    .service_builder(&sn_request)
                    .publish_subscribe::<[Block64]>()
                    .user_header::<RequestHeader>()
                    .open()
                    .ok()?;
                let resp = node
                    .service_builder(&sn_response)
                    .publish_subscribe::<[Block64]>()
                    .user_header::<ResponseHeader>()
                    .open()
                    .ok()?;
                let ready = to_server.dynamic_config().number_of_listeners() >= 1
                    && req.dynamic_config().number_of_subscribers() >= 1
                    && resp.dynamic_config().number_of_publishers() >= 1;
                ready.then_some((req, resp, to_server, to_client))
            })();
            if let Some(s) = opened {
                break s;
            }
            if t0.elapsed() >= opts.connect_timeout {
                return Err(ShmError::NoServer { service: service.to_owned(), waited_s: t0.elapsed().as_secs_f64() });
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let busy = || ShmError::ServerBusy { service: service.to_owned() };
        let step_blocks = 1usize; // grown below once the spec is known
        let requests = request_service
            .publisher_builder()
            .initial_max_slice_len(step_blocks)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(limits::LOANED)
            // A full server queue refuses the request at once (send reports 0 receivers).
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| match e {
                PublisherCreateError::ExceedsMaxSupportedPublishers => busy(),
                e => ShmError::Ipc(format!("create publisher on `{}`: {e:?}", names.request)),
            })?;
        let responses = response_service.subscriber_builder().create().map_err(|e| match e {
            SubscriberCreateError::ExceedsMaxSupportedSubscribers => busy(),
            e => ShmError::Ipc(format!("create subscriber on `{}`: {e:?}", names.response)),
        })?;
        let notifier = to_server.notifier_builder().default_event_id(EventId::new(EVENT_MESSAGE)).create().map_err(
            |e| match e {
                iceoryx2::port::notifier::NotifierCreateError::ExceedsMaxSupportedNotifiers => busy(),
                e => ShmError::Ipc(format!("create notifier on `{}`: {e:?}", names.to_server)),
            },
        )?;
        let listener = to_client.listener_builder().create().map_err(|e| match e {
            iceoryx2::port::listener::ListenerCreateError::ExceedsMaxSupportedListeners => busy(),
            e => ShmError::Ipc(format!("create listener on `{}`: {e:?}", names.to_client)),
        })?;
        let session = new_session_id(node.id().value());
        let mut client = Self {
            service: service.to_owned(),
            node,
            requests,
            responses,
            notifier,
            listener,
            info: ServerInfo::placeholder(),
            layout: StepLayout::new(0, 0, 0, false),
            server_node: 0,
            session,
            seq: 0,
            dropped: 0,
            last: None,
            in_flight: VecDeque::new(),
            opts,
            closed: false,
        };
        let hdr = client.header(Command::GetSpec, 0);
        let (rh, bytes) = match client.roundtrip_owned(hdr, 1, |_| {}) {
            Ok(r) => r,
            Err(e) => {
                // No session was opened: leave without a close.
                client.closed = true;
                return Err(e);
            }
        };
        let json = &bytes[..(rh.payload_bytes as usize).min(bytes.len())];
        let info: ServerInfo = serde_json::from_slice(json)
            .map_err(|e| ShmError::Protocol(format!("get-spec reply is not valid JSON: {e}")))?;
        if info.protocol_version != PROTOCOL_VERSION {
            return Err(ShmError::VersionMismatch {
                service: service.to_owned(),
                server_version: info.protocol_version,
                client_version: PROTOCOL_VERSION,
                message: String::new(),
            });
        }
        client.layout = info.step_layout();
        client.server_node = info.node_id().unwrap_or(0);
        client.info = info;
        Ok(client)
    }

    /// The server's spec, N and layouts.
    pub fn info(&self) -> &ServerInfo {
        &self.info
    }

    /// N.
    pub fn num_envs(&self) -> usize {
        self.info.num_envs
    }

    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// The iceoryx2 node of this client.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// This client's session id (nonzero, fresh per connect).
    pub fn session(&self) -> u64 {
        self.session
    }

    /// Replies received and dropped because they were not for this session or not for the
    /// request waited for.
    pub fn dropped_replies(&self) -> u64 {
        self.dropped
    }

    /// A request header for `command` with the next seq (the caller may alter it, e.g. in
    /// tests).
    pub fn header(&mut self, command: Command, flags: u32) -> RequestHeader {
        self.seq += 1;
        RequestHeader {
            magic: MAGIC,
            version: PROTOCOL_VERSION,
            command: command as u32,
            flags,
            seq: self.seq,
            num_envs: self.info.num_envs as u64,
            seed: 0,
            n_values: 0,
            session: self.session,
            first_env: 0,
            env_count: 0,
        }
    }

    fn command_name(hdr: &RequestHeader) -> &'static str {
        Command::from_u32(hdr.command).map_or("an unknown command", Command::name)
    }

    /// Sends `hdr` with a payload of `blocks` written by `fill` (the previous reply is
    /// released first). Fails with [`ShmError::NotDelivered`] when iceoryx2 did not
    /// deliver it.
    fn send_request(
        &mut self,
        hdr: RequestHeader,
        blocks: usize,
        fill: impl FnOnce(&mut [u8]),
    ) -> Result<(), ShmError> {
        if self.closed {
            return Err(ShmError::Closed { service: self.service.clone() });
        }
        self.last = None;
        let command = Self::command_name(&hdr);
        let mut sample = self.requests.loan_slice_uninit(blocks).map_err(ipc(format!("loan a {command} request")))?;
        *sample.user_header_mut() = hdr;
        let p = sample.payload_mut();
        // SAFETY: plain bytes of shared memory (see server::uninit_bytes).
        let bytes = unsafe { std::slice::from_raw_parts_mut(p.as_mut_ptr().cast::<u8>(), p.len() * ALIGN) };
        fill(bytes);
        // SAFETY: the server reads only what the header says was written.
        let sample = unsafe { sample.assume_init() };
        let receivers = sample.send().map_err(ipc(format!("send {command}")))?;
        if receivers == 0 {
            if self.server_node != 0 && !node_alive(self.server_node) {
                return Err(ShmError::ServerDied { service: self.service.clone(), command });
            }
            return Err(ShmError::NotDelivered { service: self.service.clone(), command });
        }
        self.notifier.notify().map_err(ipc(format!("notify the server of {command}")))?;
        Ok(())
    }

    /// Sends `hdr` with a payload of `blocks` written by `fill`; waits for the reply and
    /// keeps its sample as the client's current one.
    fn roundtrip(&mut self, hdr: RequestHeader, blocks: usize, fill: impl FnOnce(&mut [u8])) -> Result<(), ShmError> {
        if !self.in_flight.is_empty() {
            // Its wait would take their replies for strays and drop them.
            return Err(ShmError::Protocol(format!(
                "{} while {} step-envs request(s) are in flight; receive them first (recv_step_envs)",
                Self::command_name(&hdr),
                self.in_flight.len()
            )));
        }
        self.send_request(hdr, blocks, fill)?;
        self.wait_reply(&hdr)
    }

    /// Waits for the reply of `hdr` (its session and seq), dropping any other.
    fn wait_reply(&mut self, hdr: &RequestHeader) -> Result<(), ShmError> {
        let command = Self::command_name(hdr);
        let t0 = Instant::now();
        loop {
            while let Some(s) = self.responses.receive().map_err(ipc("receive a reply"))? {
                let rh = *s.user_header();
                match verdict(&rh, hdr.session, hdr.seq) {
                    Verdict::Foreign => {
                        self.dropped += 1;
                        continue;
                    }
                    Verdict::OtherVersion => {
                        // `payload_bytes` keeps its offset in every version.
                        let message = if rh.status != 0 { error_text(&rh, &s) } else { String::new() };
                        return Err(ShmError::VersionMismatch {
                            service: self.service.clone(),
                            server_version: rh.version,
                            client_version: PROTOCOL_VERSION,
                            message,
                        });
                    }
                    Verdict::Mine => {}
                }
                if rh.status != Status::Ok as u32 {
                    let message = error_text(&rh, &s);
                    drop(s);
                    return Err(match Status::from_u32(rh.status) {
                        Some(status) => ShmError::Remote { command, status, message },
                        None => ShmError::Protocol(format!(
                            "the reply to {command} has status {}, unknown to protocol {PROTOCOL_VERSION}: {message}",
                            rh.status
                        )),
                    });
                }
                self.last = Some(s);
                return Ok(());
            }
            if !self.opts.spin.is_zero() {
                let ts = Instant::now();
                while ts.elapsed() < self.opts.spin && !self.responses.has_samples().unwrap_or(false) {
                    std::hint::spin_loop();
                }
                if self.responses.has_samples().unwrap_or(false) {
                    continue;
                }
            }
            let mut died = false;
            let woke = self
                .listener
                .timed_wait(|a| died |= a.id.as_value() == EVENT_PEER_DIED, self.opts.poll_slice)
                .unwrap_or(0);
            if died || (woke == 0 && self.server_node != 0 && !node_alive(self.server_node)) {
                if self.responses.has_samples().unwrap_or(false) {
                    continue;
                }
                return Err(ShmError::ServerDied { service: self.service.clone(), command });
            }
            if woke == 0 && t0.elapsed() >= self.opts.reply_timeout {
                return Err(ShmError::Timeout {
                    service: self.service.clone(),
                    command,
                    timeout_s: self.opts.reply_timeout.as_secs_f64(),
                });
            }
        }
    }

    fn roundtrip_owned(
        &mut self,
        hdr: RequestHeader,
        blocks: usize,
        fill: impl FnOnce(&mut [u8]),
    ) -> Result<(ResponseHeader, Vec<u8>), ShmError> {
        self.roundtrip(hdr, blocks, fill)?;
        let s = self.last.as_ref().expect("roundtrip keeps its reply");
        Ok((*s.user_header(), as_bytes(s.payload()).to_vec()))
    }

    /// Sends a raw request (any header, any payload bytes, padded to whole blocks) and
    /// returns its reply (the one with `hdr`'s session and seq): for tests of the
    /// protocol's checks.
    pub fn raw_request(&mut self, hdr: RequestHeader, payload: &[u8]) -> Result<(ResponseHeader, Vec<u8>), ShmError> {
        self.roundtrip_owned(hdr, blocks_for(payload.len()), |b| b[..payload.len()].copy_from_slice(payload))
    }

    /// Sends a raw request without waiting for its reply (for tests of queued requests);
    /// read the replies with [`Client::raw_receive`].
    pub fn raw_send(&mut self, hdr: RequestHeader, payload: &[u8]) -> Result<(), ShmError> {
        self.send_request(hdr, blocks_for(payload.len()), |b| b[..payload.len()].copy_from_slice(payload))
    }

    /// The next reply of any session, waiting at most `timeout` (`None`: none came).
    pub fn raw_receive(&mut self, timeout: Duration) -> Result<Option<(ResponseHeader, Vec<u8>)>, ShmError> {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.responses.receive().map_err(ipc("receive a reply"))? {
                return Ok(Some((*s.user_header(), as_bytes(s.payload()).to_vec())));
            }
            if t0.elapsed() >= timeout {
                return Ok(None);
            }
            let _ = self.listener.timed_wait(|_| {}, self.opts.poll_slice.min(timeout));
        }
    }

    /// Leaves without a close, as a killed client would (replies to requests still queued
    /// go to nobody): for tests of the next client's session.
    pub fn leave(mut self) {
        self.closed = true;
        self.last = None;
    }

    /// Ends the session; the server goes on serving the next client.
    pub fn close(&mut self) -> Result<(), ShmError> {
        if self.closed {
            return Ok(());
        }
        // Replies still due are received and dropped: the close's wait must not meet them.
        while !self.in_flight.is_empty() {
            if let Err(e) = self.recv_step_envs()
                && !matches!(e, ShmError::Remote { .. })
            {
                self.in_flight.clear();
                break;
            }
        }
        let hdr = self.header(Command::Close, 0);
        let r = self.roundtrip(hdr, 1, |_| {});
        self.closed = true;
        self.last = None;
        r
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        if !self.closed {
            self.opts.reply_timeout = self.opts.reply_timeout.min(Duration::from_secs(1));
            let _ = self.close();
        }
    }
}

/// The message of an error reply (at most `payload_bytes`, as UTF-8).
fn error_text(rh: &ResponseHeader, s: &Sample<Ipc, [Block64], ResponseHeader>) -> String {
    let n = (rh.payload_bytes as usize).min(s.payload().len() * ALIGN);
    String::from_utf8_lossy(&as_bytes(s.payload())[..n]).into_owned()
}
