//! Service names, QoS and port construction. Every process opens the same four services
//! with the same QoS (from `[ipc]` + `capacity.max_points`), so whichever starts first
//! creates them and the others open them; a QoS mismatch is an error naming the service.
//!
//! Shared-memory sizing: iceoryx2 preallocates, per sweep publisher, about
//! `max_subscribers * (subscriber_buffer + borrowed) + history + loans` chunks of the
//! largest sweep sample: `capacity.max_points` points of 16 B and their times, 4 B each
//! ([`sweep_slice_len`] elements). iceoryx2's own defaults (8 subscribers, buffer 2,
//! borrowed 2, loans 2) would preallocate several times what the tracker needs, so every
//! knob is set explicitly here from `[ipc]` (the sizes: BENCHMARKS.md, memory section).
//!
//! A service that exists on the prefix with other message types (a process of another
//! houghlo wire version) makes [`Endpoints::open`] fail with an error that says so.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use super::ipc_err;
use super::messages::{PoseMsg, SweepHeader, sweep_slice_len};
use crate::{Config, RawPoint, Result};

pub type SweepService = publish_subscribe::PortFactory<ipc::Service, [RawPoint], SweepHeader>;
pub type PoseService = publish_subscribe::PortFactory<ipc::Service, PoseMsg, ()>;
pub type EventService = event::PortFactory<ipc::Service>;
pub type SweepPublisher = Publisher<ipc::Service, [RawPoint], SweepHeader>;
pub type SweepSubscriber = Subscriber<ipc::Service, [RawPoint], SweepHeader>;
pub type PosePublisher = Publisher<ipc::Service, PoseMsg, ()>;
pub type PoseSubscriber = Subscriber<ipc::Service, PoseMsg, ()>;

/// Samples the tracker holds at once (it releases each before taking the next).
const SWEEP_BORROWED: usize = 1;

/// The four service names under a prefix.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    pub sweeps: String,
    pub sweep_event: String,
    pub poses: String,
    pub pose_event: String,
    /// Blackboard of the newest pose (`ipc.pose_output = "latest"` / `"both"`).
    pub pose_latest: String,
}

impl ServiceNames {
    pub fn new(prefix: &str) -> ServiceNames {
        ServiceNames {
            sweeps: format!("{prefix}/sweeps"),
            sweep_event: format!("{prefix}/sweeps/event"),
            poses: format!("{prefix}/poses"),
            pose_event: format!("{prefix}/poses/event"),
            pose_latest: format!("{prefix}/poses/latest"),
        }
    }
}

/// A node with the four services opened (no ports yet: each process creates the ports of
/// its role with the methods below).
pub struct Endpoints {
    pub node: Node<ipc::Service>,
    pub names: ServiceNames,
    pub sweeps: SweepService,
    pub sweep_event: EventService,
    pub poses: PoseService,
    pub pose_event: EventService,
    /// Largest sweep (points) = `capacity.max_points`.
    pub max_points: usize,
    cfg: crate::config::Ipc,
}

fn service_name(s: &str) -> Result<ServiceName> {
    ServiceName::new(s).map_err(|e| ipc_err(format!("service name `{s}`"), e))
}

impl Endpoints {
    /// Creates a node called `node_name` and opens (or creates) the services of
    /// `cfg.ipc.prefix`.
    pub fn open(node_name: &str, cfg: &Config) -> Result<Endpoints> {
        let names = ServiceNames::new(&cfg.ipc.prefix);
        let node_name_v =
            NodeName::new(node_name).map_err(|e| ipc_err(format!("node name `{node_name}`"), e))?;
        // An explicit iceoryx2 config (its defaults): no search for a global config file,
        // no warning about a missing one in every process.
        let node = NodeBuilder::new()
            .config(&iceoryx2::config::Config::default())
            .name(&node_name_v)
            .create::<ipc::Service>()
            .map_err(|e| ipc_err("create iceoryx2 node", e))?;
        let q = &cfg.ipc;
        let sweeps = node
            .service_builder(&service_name(&names.sweeps)?)
            .publish_subscribe::<[RawPoint]>()
            .user_header::<SweepHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(q.subscriber_buffer)
            .subscriber_max_borrowed_samples(SWEEP_BORROWED)
            .history_size(0)
            .max_subscribers(q.max_subscribers)
            .max_publishers(q.max_publishers)
            .open_or_create()
            .map_err(|e| open_error(&names.sweeps, e))?;
        let poses = node
            .service_builder(&service_name(&names.poses)?)
            .publish_subscribe::<PoseMsg>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(q.pose_buffer)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_subscribers(q.max_pose_subscribers)
            .max_publishers(q.max_publishers)
            .open_or_create()
            .map_err(|e| open_error(&names.poses, e))?;
        let sweep_event = open_event(&node, &names.sweep_event)?;
        let pose_event = open_event(&node, &names.pose_event)?;
        Ok(Endpoints {
            node,
            names,
            sweeps,
            sweep_event,
            poses,
            pose_event,
            max_points: cfg.capacity.max_points,
            cfg: q.clone(),
        })
    }

    /// Bytes of shared memory one sweep publisher preallocates (estimate, see module docs):
    /// each chunk holds the largest sample, points and times.
    pub fn sweep_publisher_shm_bytes(&self) -> usize {
        let chunks = self.cfg.max_subscribers * (self.cfg.subscriber_buffer + SWEEP_BORROWED)
            + self.cfg.publisher_loans;
        chunks * (sweep_slice_len(self.max_points) * std::mem::size_of::<RawPoint>() + 128)
    }

    /// How the tracker publishes poses (`ipc.pose_output`).
    pub fn pose_output(&self) -> crate::config::PoseOutput {
        self.cfg.pose_output
    }

    /// Readers the pose blackboard accepts (`ipc.max_pose_subscribers`).
    pub fn max_pose_readers(&self) -> usize {
        self.cfg.max_pose_subscribers
    }

    pub fn sweep_publisher(&self) -> Result<SweepPublisher> {
        self.sweeps
            .publisher_builder()
            .initial_max_slice_len(sweep_slice_len(self.max_points))
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(self.cfg.publisher_loans)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ipc_err(format!("create publisher on `{}`", self.names.sweeps), e))
    }

    pub fn sweep_subscriber(&self) -> Result<SweepSubscriber> {
        self.sweeps
            .subscriber_builder()
            .buffer_size(self.cfg.subscriber_buffer)
            .create()
            .map_err(|e| ipc_err(format!("create subscriber on `{}`", self.names.sweeps), e))
    }

    pub fn pose_publisher(&self) -> Result<PosePublisher> {
        self.poses
            .publisher_builder()
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ipc_err(format!("create publisher on `{}`", self.names.poses), e))
    }

    pub fn pose_subscriber(&self) -> Result<PoseSubscriber> {
        self.poses
            .subscriber_builder()
            .buffer_size(self.cfg.pose_buffer)
            .create()
            .map_err(|e| ipc_err(format!("create subscriber on `{}`", self.names.poses), e))
    }

    pub fn sweep_notifier(&self) -> Result<Notifier<ipc::Service>> {
        notifier(&self.sweep_event, &self.names.sweep_event)
    }

    pub fn sweep_listener(&self) -> Result<Listener<ipc::Service>> {
        listener(&self.sweep_event, &self.names.sweep_event)
    }

    pub fn pose_notifier(&self) -> Result<Notifier<ipc::Service>> {
        notifier(&self.pose_event, &self.names.pose_event)
    }

    pub fn pose_listener(&self) -> Result<Listener<ipc::Service>> {
        listener(&self.pose_event, &self.names.pose_event)
    }

    /// Sweep subscribers currently connected (trackers, taps).
    pub fn sweep_subscribers(&self) -> usize {
        self.sweeps.dynamic_config().number_of_subscribers()
    }

    /// Sweep publishers currently registered (a dead one counts until it is reaped).
    pub fn sweep_publishers(&self) -> usize {
        self.sweeps.dynamic_config().number_of_publishers()
    }

    /// Reaps nodes of crashed processes (their ports and shared memory); returns how many.
    pub fn reap_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }
}

/// What a user reads when a publish-subscribe service cannot be opened. iceoryx2 compares
/// type name, size and alignment of payload and user header only, so incompatible types on
/// one of our names mean a process of another wire version (the type names carry it).
const OTHER_VERSION_HINT: &str = "a service of another houghlo wire version (older?) exists on \
    this prefix (its message types differ from houghlo::SweepHeaderV2 / houghlo::PoseV3): \
    use a different --prefix or upgrade the other process";

fn open_error(name: &str, e: PublishSubscribeOpenOrCreateError) -> crate::Error {
    let incompatible = matches!(
        e,
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleTypes
        )
    );
    match incompatible {
        true => ipc_err(format!("open service `{name}`: {OTHER_VERSION_HINT}"), e),
        false => ipc_err(format!("open service `{name}`"), e),
    }
}

fn open_event(node: &Node<ipc::Service>, name: &str) -> Result<EventService> {
    node.service_builder(&service_name(name)?)
        .event()
        .open_or_create()
        .map_err(|e| ipc_err(format!("open event service `{name}`"), e))
}

fn notifier(ev: &EventService, name: &str) -> Result<Notifier<ipc::Service>> {
    ev.notifier_builder()
        .create()
        .map_err(|e| ipc_err(format!("create notifier on `{name}`"), e))
}

fn listener(ev: &EventService, name: &str) -> Result<Listener<ipc::Service>> {
    ev.listener_builder()
        .create()
        .map_err(|e| ipc_err(format!("create listener on `{name}`"), e))
}
