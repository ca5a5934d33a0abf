//! The Rust client, the one client of every language: Rust programs use it directly,
//! Python through the extension (`carpool._core.ShmClient`), C and C++ through
//! `carpool-capi`. It opens a server's services (it never creates them), sends one request
//! at a time or step-envs requests with up to [`limits::MAX_IN_FLIGHT`] on the wire, and
//! reads replies in place from the received sample.
//!
//! Each connect picks a fresh random session id; a reply is taken only if it carries
//! this session and the seq of the request waited for. Any other (a reply to a client
//! that left with requests queued, or to an abandoned request of this one) is dropped and
//! counted ([`Client::dropped_replies`]).
//!
//! Step-envs requests in flight (the protocol's one behaviour, docs/shm-protocol.md §8):
//! any other request, and a step-envs send beyond [`limits::MAX_IN_FLIGHT`] on the wire,
//! first receives the replies in the way (the oldest first) into copies of the client's
//! own, which [`Client::recv_step_envs`] then hands out in order: nothing is dropped and
//! no call is refused for it.
//!
//! Actions are checked here by the engine's own rule ([`carpool_batch::check_step_actions`]
//! with the server's `non_finite_actions` policy) before they are sent, so a bad action is
//! refused by the call that gives it, as in process.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;

mod commands;

pub use commands::StepView;

use crate::error::{ShmError, ipc};
use crate::info::ServerInfo;
use crate::protocol::*;
use crate::reply::{Verdict, new_session_id, verdict};

/// The client's service type: iceoryx2's inter-process services with thread-safe ports,
/// so that a client may be moved between threads (a Python object, a C handle).
type Ipc = ipc_threadsafe::Service;

/// A received reply, copied out of its sample (64-byte aligned, as in the segment).
type Copied = Vec<Block64>;

/// The reply the client's last views point into.
enum Current {
    None,
    /// Still in the shared-memory segment (zero copy).
    Sample(Sample<Ipc, [Block64], ResponseHeader>),
    /// A step-envs reply received early into a copy (see the module docs).
    Copy(Copied),
}

/// A step-envs request sent and not yet handed out by [`Client::recv_step_envs`].
struct InFlight {
    hdr: RequestHeader,
    /// Its reply, once received early (into a copy) because another request needed the
    /// wire: the outputs, or the error the server answered with.
    received: Option<Result<Copied, ShmError>>,
}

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
    current: Current,
    /// Step-envs requests sent and not yet handed out, oldest first.
    in_flight: VecDeque<InFlight>,
    /// Buffers of earlier copies, reused (no allocation per step once warm).
    spare: Vec<Copied>,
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
    let _ = Node::<ipc::Service>::list(Config::global_config(), |s| {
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
        let node_limit = || ShmError::NodeLimit { service: service.to_owned(), max_nodes: limits::NODES };
        // Wait for the server's services and its ports on them. A service that exists but
        // is full of nodes is not waited for: the limit is the server's, and named.
        let (request_service, response_service, to_server, to_client) = loop {
            let event = |name: &ServiceName| match node.service_builder(name).event().open() {
                Ok(s) => Ok(Some(s)),
                Err(EventOpenError::ExceedsMaxNumberOfNodes) => Err(node_limit()),
                Err(_) => Ok(None),
            };
            let pubsub_err = |e: PublishSubscribeOpenError| match e {
                PublishSubscribeOpenError::ExceedsMaxNumberOfNodes => Err(node_limit()),
                _ => Ok(None),
            };
            let opened = (|| -> Result<Option<_>, ShmError> {
                let Some(to_server) = event(&sn_to_server)? else { return Ok(None) };
                let Some(to_client) = event(&sn_to_client)? else { return Ok(None) };
                let req = match node
                    .service_builder(&sn_request)
                    .publish_subscribe::<[Block64]>()
                    .user_header::<RequestHeader>()
                    .open()
                {
                    Ok(s) => s,
                    Err(e) => return pubsub_err(e),
                };
                let resp = match node
                    .service_builder(&sn_response)
                    .publish_subscribe::<[Block64]>()
                    .user_header::<ResponseHeader>()
                    .open()
                {
                    Ok(s) => s,
                    Err(e) => return pubsub_err(e),
                };
                let ready = to_server.dynamic_config().number_of_listeners() >= 1
                    && req.dynamic_config().number_of_subscribers() >= 1
                    && resp.dynamic_config().number_of_publishers() >= 1;
                Ok(ready.then_some((req, resp, to_server, to_client)))
            })()?;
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
            current: Current::None,
            in_flight: VecDeque::new(),
            spare: Vec::new(),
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

    /// Releases the reply the last views pointed into (a copy's buffer is kept for reuse).
    fn release_current(&mut self) {
        if let Current::Copy(buf) = std::mem::replace(&mut self.current, Current::None) {
            self.spare.push(buf);
        }
    }

    /// The bytes of the current reply (empty when there is none).
    pub(crate) fn current_bytes(&self) -> &[u8] {
        match &self.current {
            Current::None => &[],
            Current::Sample(s) => as_bytes(s.payload()),
            Current::Copy(buf) => as_bytes(buf),
        }
    }

    /// The header of the current reply, if it is still the received sample.
    pub(crate) fn current_header(&self) -> Option<ResponseHeader> {
        match &self.current {
            Current::Sample(s) => Some(*s.user_header()),
            _ => None,
        }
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
        self.release_current();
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
    /// keeps its sample as the client's current one. Step-envs replies still due are
    /// received first, into copies (see the module docs).
    fn roundtrip(&mut self, hdr: RequestHeader, blocks: usize, fill: impl FnOnce(&mut [u8])) -> Result<(), ShmError> {
        self.receive_in_flight(0)?;
        self.send_request(hdr, blocks, fill)?;
        let s = self.wait_reply(&hdr)?;
        self.current = Current::Sample(s);
        Ok(())
    }

    /// Receives, oldest first, the replies of step-envs requests on the wire (sent, not
    /// received) into copies until at most `keep` are left on the wire. A reply the
    /// server answered with an error is kept as that error (for its `recv_step_envs`);
    /// a failure of the connection itself is returned.
    fn receive_in_flight(&mut self, keep: usize) -> Result<(), ShmError> {
        loop {
            let on_wire = self.in_flight.iter().filter(|f| f.received.is_none()).count();
            if on_wire <= keep {
                return Ok(());
            }
            let i = self.in_flight.iter().position(|f| f.received.is_none()).expect("counted above");
            let hdr = self.in_flight[i].hdr;
            let got = match self.wait_reply(&hdr) {
                Ok(s) => {
                    let mut buf = self.spare.pop().unwrap_or_default();
                    buf.clear();
                    buf.extend_from_slice(s.payload());
                    Ok(buf)
                }
                Err(e @ ShmError::Remote { .. }) => Err(e),
                Err(e) => return Err(e),
            };
            self.in_flight[i].received = Some(got);
        }
    }

    /// Receives every step-envs reply still on the wire into a copy (kept for
    /// [`Client::recv_step_envs`], in order): afterwards no request of this client is with
    /// the server.
    pub fn wait_step_envs(&mut self) -> Result<(), ShmError> {
        self.receive_in_flight(0)
    }

    /// Drops every step-envs request not yet handed out, receiving those still on the
    /// wire first (their replies, errors included, are discarded).
    pub fn discard_step_envs(&mut self) -> Result<(), ShmError> {
        let r = self.receive_in_flight(0);
        for f in self.in_flight.drain(..) {
            if let Some(Ok(buf)) = f.received {
                self.spare.push(buf);
            }
        }
        r
    }

    /// Waits for the reply of `hdr` (its session and seq), dropping any other.
    fn wait_reply(&mut self, hdr: &RequestHeader) -> Result<Sample<Ipc, [Block64], ResponseHeader>, ShmError> {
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
                return Ok(s);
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
        let rh = self.current_header().expect("roundtrip keeps its reply's sample");
        Ok((rh, self.current_bytes().to_vec()))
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
        self.current = Current::None;
    }

    /// Whether [`Client::close`] was called (or the connection was left).
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Ends the session; the server goes on serving the next client. Step-envs replies
    /// still due are received and dropped first. Closing a closed client does nothing.
    pub fn close(&mut self) -> Result<(), ShmError> {
        if self.closed {
            return Ok(());
        }
        // The replies still due are received (their errors ignored) before the close's
        // own wait could meet them; a broken connection ends the close at once.
        let due = self.receive_in_flight(0);
        self.in_flight.clear();
        let r = due.and_then(|()| {
            let hdr = self.header(Command::Close, 0);
            self.roundtrip(hdr, 1, |_| {})
        });
        self.closed = true;
        self.current = Current::None;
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
