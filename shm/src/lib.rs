//! The shared-memory data plane (`--transport shm`): trajectory chunks from
//! actors to the learner and parameter versions from the learner to actors,
//! over iceoryx2 publish–subscribe on one host. Registration, status and
//! checkpoints stay on gRPC (the control plane).
//!
//! **Services.** A learner instance owns four services, named after its run
//! and a random instance id so that two runs on one box, or a restarted
//! learner and the remains of a killed one, never see each other's data:
//!
//! | service | pattern | payload | who |
//! |---|---|---|---|
//! | `eeac/<run>/<instance>/trajectories` | publish–subscribe | [`ChunkHeader`] + `[f32]` | actors publish, the learner subscribes |
//! | `…/trajectories.ready` | event | – | actors notify after each send |
//! | `…/parameters` | publish–subscribe, history 1 | [`ParamsMessage`] | the learner publishes, actors subscribe |
//! | `…/parameters.ready` | event | – | the learner notifies after each version |
//!
//! The learner creates them (the first creator fixes the quality of service,
//! so every service is built by [`Services::build`] with one set of settings)
//! and actors open them. Receivers sleep on the event listener with a
//! timeout and drain their subscriber when woken; nothing busy-polls.
//!
//! **Nobody blocks on a dead peer.** Both publish–subscribe services use
//! safe overflow: a full subscriber buffer loses its oldest sample instead
//! of stalling the publisher, so a subscriber killed with `kill -9` never
//! freezes anyone. Parameters are "latest wins" anyway, and an actor sends
//! one chunk per version in sync mode, far below the buffer of
//! [`CHUNK_BUFFER`]. In async mode an actor never waits, so while the
//! learner is busy an actor's oldest unread chunks may be overwritten; every
//! chunk carries a per-publisher sequence number, and
//! [`LearnerPlane::receive`] counts the ones that never arrived (the
//! learner reports them as dropped; they would mostly be stale anyway).
//!
//! Dead nodes are found through each service's node list: the learner's
//! [`LearnerPlane::tend`] reports which actors' nodes are alive and which
//! are dead, and removes the stale resources of dead ones (an actor's node
//! is named after its id); an actor's [`ActorPlane::learner_alive`] does the
//! same for the learner. A listing that fails, or a node this process
//! cannot read, proves nothing: only a node listed dead, or missing from a
//! complete listing, counts as gone. Creating a node also removes dead
//! nodes' resources.
//!
//! **Trust.** iceoryx2 segments are readable and writable by the user that
//! runs the learner (mode 0600), so the plane trusts that user's processes
//! as the gRPC plane trusts a holder of the auth token; the learner still
//! checks every chunk as on the gRPC edge (registration, shapes, finite
//! values, size) before it is used.
//!
//! **Same host only.** Shared memory reaches only processes that share
//! `/dev/shm` (and iceoryx2's `/tmp/iceoryx2`). An actor proves it is on
//! the learner's host with the kernel's boot id ([`host_key`]) when it
//! registers, and opening a service that this host cannot see fails with
//! [`ShmError::Missing`] rather than waiting.

pub mod bench;
pub mod layout;

use std::collections::HashMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use eeac_common::rollout::{PolicySnapshot, TrajectoryChunk};
use eeac_proto::convert::WireError;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory;
use iceoryx2::service::port_factory::event::PortFactory as EventService;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubService;

pub use layout::{ChunkHeader, ParamsMessage};

/// The iceoryx2 service flavour: inter-process, with ports that may move
/// between threads (the learner receives on one thread and publishes on
/// another).
pub type Ipc = iceoryx2::service::ipc_threadsafe::Service;

/// Most actors one learner instance serves over shared memory.
pub const MAX_ACTORS: usize = 128;
/// Most parameter subscribers (actors, plus room for benchmarks and tools).
pub const MAX_PARAM_SUBSCRIBERS: usize = MAX_ACTORS + 16;
/// Chunks buffered per actor before the oldest is overwritten.
pub const CHUNK_BUFFER: usize = 4;
/// Most chunks one [`LearnerPlane::receive`] call hands over, so that the
/// caller's housekeeping keeps its schedule when chunks keep coming.
pub const MAX_RECEIVE: usize = 64;
/// Name of the learner's node.
pub const LEARNER_NODE: &str = "eeac-learner";

/// What can go wrong on the shared-memory plane.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    /// iceoryx2 refused an operation.
    #[error("shared memory: cannot {action}: {detail}")]
    Iceoryx {
        /// What was attempted.
        action: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A service the learner should have created is not visible here.
    #[error(
        "shared-memory service `{service}` does not exist on this host: the learner runs on another host, \
         or this container does not share /dev/shm and /tmp/iceoryx2 with it; use --transport grpc"
    )]
    Missing {
        /// The service name.
        service: String,
    },
    /// A message did not decode. The decoding error is part of the message
    /// and deliberately not a `source`, so a printed chain names it once.
    #[error("bad shared-memory message: {0}")]
    Wire(WireError),
}

impl From<WireError> for ShmError {
    fn from(error: WireError) -> Self {
        ShmError::Wire(error)
    }
}

type Result<T> = std::result::Result<T, ShmError>;

fn failed<E: std::fmt::Debug>(action: impl Into<String>) -> impl FnOnce(E) -> ShmError {
    let action = action.into();
    move |e| ShmError::Iceoryx { action, detail: format!("{e:?}") }
}

/// This host's identity for the same-host check: the kernel's boot id
/// (`/proc/sys/kernel/random/boot_id`), shared by every process and
/// container under one kernel and different on every other machine; the
/// host name where there is no boot id; `None` where there is neither (such
/// a host cannot prove it is the learner's, so it cannot use shm).
pub fn host_key() -> Option<String> {
    let read = |p: &str| std::fs::read_to_string(p).ok().map(|s| s.trim().to_owned()).filter(|s| !s.is_empty());
    read("/proc/sys/kernel/random/boot_id")
        .map(|b| format!("boot:{b}"))
        .or_else(|| read("/proc/sys/kernel/hostname").map(|h| format!("host:{h}")))
}

/// A fresh random instance id (16 hex digits) for a learner's services.
pub fn new_instance() -> String {
    let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    let mixed = eeac_common::seed::derive(nanos, &[u64::from(std::process::id())]);
    format!("{mixed:016x}")
}

/// The names of one learner instance's services.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    /// Trajectory chunks.
    pub trajectories: String,
    /// Parameter versions.
    pub parameters: String,
}

impl ServiceNames {
    /// Names for `run_id` (characters outside `[A-Za-z0-9._-]` become `_`,
    /// at most 64 are kept) and `instance`.
    pub fn new(run_id: &str, instance: &str) -> ServiceNames {
        let run: String = run_id
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || "._-".contains(c) { c } else { '_' })
            .take(64)
            .collect();
        let base = format!("eeac/{run}/{instance}");
        ServiceNames { trajectories: format!("{base}/trajectories"), parameters: format!("{base}/parameters") }
    }
}

fn ready(name: &str) -> String {
    format!("{name}.ready")
}

/// The node name of actor `id`.
pub fn actor_node(id: u32) -> String {
    format!("eeac-actor-{id}")
}

fn node(name: &str) -> Result<Node<Ipc>> {
    let name = NodeName::new(name).map_err(failed("name a node"))?;
    NodeBuilder::new()
        .name(&name)
        // eeac handles Ctrl-C and SIGTERM itself.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(failed("create an iceoryx2 node"))
}

/// One instance's services, opened or created.
pub struct Services {
    names: ServiceNames,
    trajectories: PubSubService<Ipc, [f32], ChunkHeader>,
    trajectories_ready: EventService<Ipc>,
    parameters: PubSubService<Ipc, ParamsMessage, ()>,
    parameters_ready: EventService<Ipc>,
}

impl std::fmt::Debug for Services {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Services").field("names", &self.names).finish_non_exhaustive()
    }
}

impl Services {
    /// Creates (`create`: the learner) or opens (the actors) the services of
    /// `names`. This is the one place their quality of service is set, so
    /// the creator's settings and every opener's requirements agree.
    pub fn build(node: &Node<Ipc>, names: &ServiceNames, create: bool) -> Result<Services> {
        use iceoryx2::service::builder::event::EventOpenError;
        use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
        let name = |n: &str| ServiceName::new(n).map_err(failed(format!("name the service {n}")));
        let pubsub_missing = |e: &PublishSubscribeOpenError| matches!(e, PublishSubscribeOpenError::DoesNotExist);
        let nodes = MAX_PARAM_SUBSCRIBERS + 2;

        let t = name(&names.trajectories)?;
        let b = node
            .service_builder(&t)
            .publish_subscribe::<[f32]>()
            .user_header::<ChunkHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(CHUNK_BUFFER)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_publishers(MAX_ACTORS)
            .max_subscribers(1)
            .max_nodes(nodes);
        let trajectories = if create {
            b.create().map_err(failed(format!("create {t}")))?
        } else {
            opened(b.open(), pubsub_missing, &names.trajectories)?
        };

        let p = name(&names.parameters)?;
        let b = node
            .service_builder(&p)
            .publish_subscribe::<ParamsMessage>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .history_size(1)
            .max_publishers(1)
            .max_subscribers(MAX_PARAM_SUBSCRIBERS)
            .max_nodes(nodes);
        let parameters = if create {
            b.create().map_err(failed(format!("create {p}")))?
        } else {
            opened(b.open(), pubsub_missing, &names.parameters)?
        };

        let event = |n: &str, notifiers: usize, listeners: usize| -> Result<EventService<Ipc>> {
            let e = name(n)?;
            let b = node.service_builder(&e).event().max_notifiers(notifiers).max_listeners(listeners).max_nodes(nodes);
            if create {
                b.create().map_err(failed(format!("create {e}")))
            } else {
                opened(b.open(), |err| matches!(err, EventOpenError::DoesNotExist), n)
            }
        };
        let trajectories_ready = event(&ready(&names.trajectories), MAX_ACTORS, 1)?;
        let parameters_ready = event(&ready(&names.parameters), 1, MAX_PARAM_SUBSCRIBERS)?;
        Ok(Services { names: names.clone(), trajectories, trajectories_ready, parameters, parameters_ready })
    }

    /// The names.
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }
}

/// Runs `drain`; if it `found` nothing, waits on `listener` for at most
/// `timeout` and drains again. A zero timeout only takes what is pending:
/// iceoryx2 turns the timeout into the socket's receive timeout, where zero
/// means "wait forever".
///
/// A wait cut short by a signal counts as an early wake-up, not an error:
/// the receive fails with `EINTR` when any handled signal arrives, and
/// after `SIGSTOP` and `SIGCONT` even with no handler (signal(7),
/// "Interruption of system calls and library functions by stop signals").
/// A stopped and continued process must keep its session; callers that
/// stop on a signal check their own flag between waits.
fn drain_or_wait<T>(
    listener: &Listener<Ipc>,
    timeout: Duration,
    what: &str,
    mut drain: impl FnMut() -> Result<T>,
    found: impl Fn(&T) -> bool,
) -> Result<T> {
    let first = drain()?;
    if found(&first) {
        return Ok(first);
    }
    let waited = if timeout.is_zero() { listener.try_wait(|_| {}) } else { listener.timed_wait(|_| {}, timeout) };
    match waited {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => drain(),
        Err(e) => Err(failed(what)(e)),
    }
}

/// The result of opening `service`, with "it does not exist" (`missing`
/// says which error means that) reported as [`ShmError::Missing`].
fn opened<T, E: std::fmt::Debug>(
    result: std::result::Result<T, E>,
    missing: impl FnOnce(&E) -> bool,
    service: &str,
) -> Result<T> {
    result.map_err(|e| {
        if missing(&e) {
            ShmError::Missing { service: service.to_owned() }
        } else {
            failed(format!("open {service}"))(e)
        }
    })
}

/// The nodes attached to a service.
#[derive(Debug, Default)]
struct Sweep {
    /// Names of live nodes.
    alive: Vec<String>,
    /// Names of dead nodes (their stale resources were removed, or will be
    /// on a later sweep).
    dead: Vec<String>,
    /// Nodes this process could not read (no permission, inconsistent, no
    /// readable details): they may be anything.
    unknown: usize,
}

/// Lists the nodes attached to a service and removes dead ones' stale
/// resources on the way.
fn sweep(service: &impl PortFactory<Service = Ipc>) -> Result<Sweep> {
    let mut s = Sweep::default();
    let name_of = |d: &Option<iceoryx2::node::NodeDetails>| d.as_ref().map(|d| d.name().as_str().to_owned());
    service
        .nodes(|state| {
            match state {
                NodeState::Alive(view) => match name_of(view.details()) {
                    Some(n) => s.alive.push(n),
                    None => s.unknown += 1,
                },
                NodeState::Dead(view) => {
                    match name_of(view.details()) {
                        Some(n) => s.dead.push(n),
                        None => s.unknown += 1,
                    }
                    if let Err(e) = view.try_remove_stale_resources() {
                        tracing::debug!("stale resources of a dead node stay for now: {e:?}");
                    }
                }
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => s.unknown += 1,
            }
            CallbackProgression::Continue
        })
        .map_err(failed("list the nodes of a service"))?;
    Ok(s)
}

/// Which actors' nodes are attached to the trajectory service.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Peers {
    /// Actors whose process is alive.
    pub alive: Vec<u32>,
    /// Actors whose process died (their resources were removed).
    pub dead: Vec<u32>,
    /// Whether every attached node could be identified: only then is an
    /// actor missing from `alive` known to be gone.
    pub complete: bool,
}

fn actor_ids(names: Vec<String>) -> Vec<u32> {
    let mut ids: Vec<u32> =
        names.iter().filter_map(|n| n.strip_prefix("eeac-actor-").and_then(|id| id.parse().ok())).collect();
    ids.sort_unstable();
    ids.dedup();
    ids
}

/// The learner's end: receives chunks, publishes parameters.
pub struct LearnerPlane {
    services: Services,
    chunks: Subscriber<Ipc, [f32], ChunkHeader>,
    chunks_ready: Listener<Ipc>,
    params: Publisher<Ipc, ParamsMessage, ()>,
    params_ready: Notifier<Ipc>,
    /// Parameter subscribers at the last [`LearnerPlane::tend`].
    subscribers: AtomicUsize,
    /// The last sequence number seen from each publisher.
    last_seq: Mutex<HashMap<UniquePublisherId, u64>>,
    // Declared last: ports are dropped before their node.
    _node: Node<Ipc>,
}

impl std::fmt::Debug for LearnerPlane {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnerPlane").field("services", &self.services).finish_non_exhaustive()
    }
}

impl LearnerPlane {
    /// Creates a new instance's services for `run_id`.
    pub fn create(run_id: &str) -> Result<LearnerPlane> {
        let node = node(LEARNER_NODE)?;
        let services = Services::build(&node, &ServiceNames::new(run_id, &new_instance()), true)?;
        let chunks = services.trajectories.subscriber_builder().create().map_err(failed("subscribe to chunks"))?;
        let chunks_ready =
            services.trajectories_ready.listener_builder().create().map_err(failed("listen for chunks"))?;
        let params = services.parameters.publisher_builder().create().map_err(failed("publish parameters"))?;
        let params_ready = services.parameters_ready.notifier_builder().create().map_err(failed("notify actors"))?;
        Ok(LearnerPlane {
            services,
            chunks,
            chunks_ready,
            params,
            params_ready,
            subscribers: AtomicUsize::new(0),
            last_seq: Mutex::new(HashMap::new()),
            _node: node,
        })
    }

    /// The service names actors must open.
    pub fn names(&self) -> &ServiceNames {
        self.services.names()
    }

    /// Publishes a version (`finished`: the last one; actors then stop) and
    /// wakes every subscriber. Never blocks.
    pub fn publish(&self, snapshot: &PolicySnapshot, finished: bool) -> Result<()> {
        let sample = self.params.loan_uninit().map_err(failed("loan a parameter sample"))?;
        sample.write_payload(ParamsMessage::new(snapshot, finished)).send().map_err(failed("send parameters"))?;
        self.params_ready.notify().map_err(failed("notify actors"))?;
        Ok(())
    }

    /// Waits at most `timeout` for chunks and hands at most [`MAX_RECEIVE`]
    /// that arrived to `take`: a copy of the header (read once, so a sender
    /// that keeps writing cannot make it inconsistent) and the payload
    /// words, for the caller to check and [`layout::decode`]. Returns how
    /// many were handed over and how many earlier chunks of their senders
    /// never arrived (overwritten in a full buffer).
    pub fn receive(&self, timeout: Duration, take: &mut dyn FnMut(&ChunkHeader, &[f32])) -> Result<Received> {
        let drain = || -> Result<Received> {
            let mut r = Received::default();
            while r.chunks < MAX_RECEIVE {
                let Some(sample) = self.chunks.receive().map_err(failed("receive a chunk"))? else { break };
                let header = *sample.user_header();
                let mut seqs = self.last_seq.lock().expect("no panics while holding the sequence numbers");
                let last = seqs.insert(sample.origin(), header.seq);
                drop(seqs);
                let expected = last.map_or(0, |l| l.saturating_add(1));
                r.lost += header.seq.saturating_sub(expected);
                take(&header, sample.payload());
                r.chunks += 1;
            }
            Ok(r)
        };
        drain_or_wait(&self.chunks_ready, timeout, "wait for chunks", drain, |r| r.chunks > 0)
    }

    /// Parameter subscribers attached now (actors, benchmarks, tools).
    pub fn parameter_subscribers(&self) -> usize {
        self.services.parameters.dynamic_config().number_of_subscribers()
    }

    /// Housekeeping, to call every few hundred milliseconds: hands the
    /// current version to subscribers that joined since the last call
    /// (iceoryx2 delivers history when the publisher updates its
    /// connections) and wakes them, removes dead nodes' resources, and
    /// reports which actors are attached, alive or dead.
    ///
    /// The node list is read even when delivering to new subscribers fails
    /// (that failure is logged); an error here means the list could not be
    /// read, and then nothing is known about the actors.
    pub fn tend(&self) -> Result<Peers> {
        let delivered = self.params.update_connections().map_err(failed("connect new parameter subscribers"));
        let subscribers = self.services.parameters.dynamic_config().number_of_subscribers();
        let woken = if subscribers != self.subscribers.swap(subscribers, Ordering::Relaxed) {
            self.params_ready.notify().map(|_| ()).map_err(failed("notify actors"))
        } else {
            Ok(())
        };
        if let Err(e) = delivered.and(woken) {
            tracing::warn!("{e}");
        }
        let s = sweep(&self.services.trajectories)?;
        Ok(Peers { alive: actor_ids(s.alive), dead: actor_ids(s.dead), complete: s.unknown == 0 })
    }
}

/// An actor's end: sends chunks, receives parameters.
pub struct ActorPlane {
    services: Services,
    chunks: Publisher<Ipc, [f32], ChunkHeader>,
    chunks_ready: Notifier<Ipc>,
    params: Subscriber<Ipc, ParamsMessage, ()>,
    params_ready: Listener<Ipc>,
    /// Sequence number of the next chunk.
    seq: AtomicU64,
    // Declared last: ports are dropped before their node.
    _node: Node<Ipc>,
}

impl std::fmt::Debug for ActorPlane {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ActorPlane").field("services", &self.services).finish_non_exhaustive()
    }
}

/// What one [`LearnerPlane::receive`] call got.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Received {
    /// Chunks handed over.
    pub chunks: usize,
    /// Earlier chunks of their senders that were overwritten unread.
    pub lost: u64,
}

/// Whether the learner's node is there, as far as a node listing can tell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Liveness {
    /// Listed alive.
    Alive,
    /// Listed dead, or missing from a complete listing.
    Gone,
    /// The listing failed or holds nodes this process cannot read.
    Unknown,
}

/// What [`ActorPlane::next_params`] found.
#[derive(Clone, Debug, PartialEq)]
pub enum Params {
    /// The newest version.
    Version(PolicySnapshot),
    /// Training is over.
    Finished,
}

impl ActorPlane {
    /// Opens the services of `names` as actor `actor_id`, whose chunks have
    /// about `chunk_words` words (the publisher grows if one is larger).
    pub fn open(names: &ServiceNames, actor_id: u32, chunk_words: usize) -> Result<ActorPlane> {
        let node = node(&actor_node(actor_id))?;
        let services = Services::build(&node, names, false)?;
        let chunks = services
            .trajectories
            .publisher_builder()
            .initial_max_slice_len(chunk_words.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(failed("publish chunks"))?;
        let chunks_ready =
            services.trajectories_ready.notifier_builder().create().map_err(failed("notify the learner"))?;
        let params = services
            .parameters
            .subscriber_builder()
            .history_request(1)
            .create()
            .map_err(failed("subscribe to parameters"))?;
        let params_ready =
            services.parameters_ready.listener_builder().create().map_err(failed("listen for parameters"))?;
        Ok(ActorPlane { services, chunks, chunks_ready, params, params_ready, seq: AtomicU64::new(0), _node: node })
    }

    /// Sends `chunk` (laid out in `scratch`, reused between calls) and wakes
    /// the learner. Never blocks: if the learner has not taken the last
    /// [`CHUNK_BUFFER`] chunks, the oldest is lost.
    pub fn send(&self, chunk: &TrajectoryChunk, scratch: &mut Vec<f32>) -> Result<()> {
        let mut header = layout::encode(chunk, scratch);
        header.seq = self.seq.fetch_add(1, Ordering::Relaxed);
        let mut sample = self.chunks.loan_slice_uninit(scratch.len()).map_err(failed("loan a chunk sample"))?;
        *sample.user_header_mut() = header;
        sample.write_from_slice(scratch).send().map_err(failed("send a chunk"))?;
        self.chunks_ready.notify().map_err(failed("notify the learner"))?;
        Ok(())
    }

    /// The newest parameters that arrived, waiting at most `timeout` for
    /// some; `None` when nothing new came.
    pub fn next_params(&self, timeout: Duration) -> Result<Option<Params>> {
        let drain = || -> Result<Option<Params>> {
            let mut newest: Option<ParamsMessage> = None;
            while let Some(sample) = self.params.receive().map_err(failed("receive parameters"))? {
                newest = Some(*sample.payload());
            }
            match newest {
                None => Ok(None),
                Some(m) if m.finished == 1 => Ok(Some(Params::Finished)),
                Some(m) => Ok(Some(Params::Version(m.snapshot()?))),
            }
        };
        drain_or_wait(&self.params_ready, timeout, "wait for parameters", drain, Option::is_some)
    }

    /// Whether the learner's node is alive (a dead one's resources are
    /// removed on the way).
    pub fn learner_alive(&self) -> Liveness {
        match sweep(&self.services.parameters) {
            Ok(s) if s.alive.iter().any(|n| n == LEARNER_NODE) => Liveness::Alive,
            Ok(s) if s.unknown == 0 || s.dead.iter().any(|n| n == LEARNER_NODE) => Liveness::Gone,
            Ok(_) => Liveness::Unknown,
            Err(e) => {
                tracing::debug!("{e}");
                Liveness::Unknown
            }
        }
    }
}

#[cfg(test)]
mod tests;
