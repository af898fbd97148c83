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
//! The settings that shape the two publish-subscribe services (`capacity.max_points`, the
//! `[ipc]` queue sizes and port counts, `ipc.pose_output`) are their iceoryx2 attributes: a
//! process whose settings differ from the service's is refused with the setting named.
//!
//! A service that exists on the prefix with other message types (a process of another
//! houghlo wire version) makes [`Endpoints::open`] fail with an error that says so.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use super::ipc_err;
use super::messages::{PoseMsg, SweepHeader, sweep_slice_len};
use crate::{Config, RawPoint, Result};

/// The sweep service: point slices with a [`SweepHeader`] each.
pub type SweepService = publish_subscribe::PortFactory<ipc::Service, [RawPoint], SweepHeader>;
/// The pose stream service: one [`PoseMsg`] a sample.
pub type PoseService = publish_subscribe::PortFactory<ipc::Service, PoseMsg, ()>;
/// An event service (the wake-ups that go with sweeps and poses).
pub type EventService = event::PortFactory<ipc::Service>;
/// A publisher of sweeps.
pub type SweepPublisher = Publisher<ipc::Service, [RawPoint], SweepHeader>;
/// A subscriber to sweeps.
pub type SweepSubscriber = Subscriber<ipc::Service, [RawPoint], SweepHeader>;
/// A publisher of poses.
pub type PosePublisher = Publisher<ipc::Service, PoseMsg, ()>;
/// A subscriber to poses.
pub type PoseSubscriber = Subscriber<ipc::Service, PoseMsg, ()>;

/// Samples the tracker holds at once (it releases each before taking the next).
const SWEEP_BORROWED: usize = 1;

/// The four service names under a prefix.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    /// Sweep samples, `<prefix>/sweeps`.
    pub sweeps: String,
    /// Wake-ups that announce each sweep, `<prefix>/sweeps/event`.
    pub sweep_event: String,
    /// Pose stream, `<prefix>/poses`.
    pub poses: String,
    /// Wake-ups that announce each pose, `<prefix>/poses/event`.
    pub pose_event: String,
    /// Blackboard of the newest pose (`ipc.pose_output = "latest"` / `"both"`).
    pub pose_latest: String,
}

impl ServiceNames {
    /// The service names under `prefix`.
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
    /// The iceoryx2 node the services are opened on.
    pub node: Node<ipc::Service>,
    /// The services' names.
    pub names: ServiceNames,
    /// The sweep service.
    pub sweeps: SweepService,
    /// The sweep event service.
    pub sweep_event: EventService,
    /// The pose stream service.
    pub poses: PoseService,
    /// The pose event service.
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
        let prefix = cfg.ipc.prefix.as_str();
        let (sweep_set, pose_set) = (sweep_settings(cfg), pose_settings(cfg));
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
            .open_or_create_with_attributes(&verifier(&names.sweeps, &sweep_set)?)
            .map_err(|e| open_error(prefix, &names.sweeps, &sweep_set, e))?;
        let poses = node
            .service_builder(&service_name(&names.poses)?)
            .publish_subscribe::<PoseMsg>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(q.pose_buffer)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .max_subscribers(q.max_pose_subscribers)
            .max_publishers(q.max_publishers)
            .open_or_create_with_attributes(&verifier(&names.poses, &pose_set)?)
            .map_err(|e| open_error(prefix, &names.poses, &pose_set, e))?;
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

    /// Creates a sweep publisher sized for `max_points`, with static allocation; a full subscriber
    /// queue discards data rather than blocking.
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

    /// Creates a sweep subscriber with `ipc.subscriber_buffer` slots.
    pub fn sweep_subscriber(&self) -> Result<SweepSubscriber> {
        self.sweeps
            .subscriber_builder()
            .buffer_size(self.cfg.subscriber_buffer)
            .create()
            .map_err(|e| ipc_err(format!("create subscriber on `{}`", self.names.sweeps), e))
    }

    /// Creates a pose stream publisher; a full subscriber queue discards data rather than blocking.
    pub fn pose_publisher(&self) -> Result<PosePublisher> {
        self.poses
            .publisher_builder()
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| ipc_err(format!("create publisher on `{}`", self.names.poses), e))
    }

    /// Creates a pose stream subscriber with `ipc.pose_buffer` slots.
    pub fn pose_subscriber(&self) -> Result<PoseSubscriber> {
        self.poses
            .subscriber_builder()
            .buffer_size(self.cfg.pose_buffer)
            .create()
            .map_err(|e| ipc_err(format!("create subscriber on `{}`", self.names.poses), e))
    }

    /// Creates a notifier on the sweep event service.
    pub fn sweep_notifier(&self) -> Result<Notifier<ipc::Service>> {
        notifier(&self.sweep_event, &self.names.sweep_event)
    }

    /// Creates a listener on the sweep event service.
    pub fn sweep_listener(&self) -> Result<Listener<ipc::Service>> {
        listener(&self.sweep_event, &self.names.sweep_event)
    }

    /// Creates a notifier on the pose event service.
    pub fn pose_notifier(&self) -> Result<Notifier<ipc::Service>> {
        notifier(&self.pose_event, &self.names.pose_event)
    }

    /// Creates a listener on the pose event service.
    pub fn pose_listener(&self) -> Result<Listener<ipc::Service>> {
        listener(&self.pose_event, &self.names.pose_event)
    }

    /// Sweep subscribers currently connected (trackers, taps).
    pub fn sweep_subscribers(&self) -> usize {
        self.sweeps.dynamic_config().number_of_subscribers()
    }

    /// Whether a tracker is ready to read sweeps: a sweep subscriber and a listener on the
    /// sweep event. The tracker creates its listener after its subscriber and reads on
    /// notification only, so a sweep sent between the two would never be read.
    pub fn tracker_ready(&self) -> bool {
        self.sweep_subscribers() > 0 && self.sweep_event.dynamic_config().number_of_listeners() > 0
    }

    /// Sweep publishers currently registered (a dead one counts until it is reaped).
    pub fn sweep_publishers(&self) -> usize {
        self.sweeps.dynamic_config().number_of_publishers()
    }

    /// Refuses to start a second `role` on the prefix: a live process already holds the one
    /// port that role owns (dead ones are reaped first, so a restart after a crash is not
    /// refused). Two publishers would interleave their sweeps into one trajectory, two
    /// trackers would each answer every sweep. Two starting at the same instant can both
    /// pass; the counts they report then show it.
    pub fn ensure_sole(&self, role: Role) -> Result<()> {
        let live = |ep: &Endpoints| match role {
            Role::LidarPublisher => ep.sweep_publishers(),
            Role::Tracker => ep.poses.dynamic_config().number_of_publishers(),
        };
        if live(self) > 0 {
            self.reap_dead_nodes();
        }
        if live(self) == 0 {
            return Ok(());
        }
        let (what, service, why) = match role {
            Role::LidarPublisher => (
                "LiDAR publisher",
                &self.names.sweeps,
                "two would interleave their sweeps into one trajectory",
            ),
            Role::Tracker => (
                "tracker",
                &self.names.poses,
                "two would each answer every sweep",
            ),
        };
        Err(crate::Error::Ipc(format!(
            "another {what} is already running on prefix `{}` (`{service}` has a live \
             publisher): {why}; stop it or give this one another ipc.prefix",
            self.cfg.prefix
        )))
    }

    /// Reaps nodes of crashed processes (their ports and shared memory); returns how many.
    pub fn reap_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }
}

/// A process of which one at a time may run on a prefix ([`Endpoints::ensure_sole`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Publishes sweeps (`houghlo publish`, `demo --ipc`'s LiDAR side).
    LidarPublisher,
    /// Answers sweeps with poses (`houghlo track`).
    Tracker,
}

/// What a user reads when a publish-subscribe service cannot be opened. iceoryx2 compares
/// type name, size and alignment of payload and user header only, so incompatible types on
/// one of our names mean a process of another wire version (the type names carry it).
const OTHER_VERSION_HINT: &str = "a service of another houghlo wire version (older?) exists on \
    this prefix (its message types differ from houghlo::SweepHeaderV2 / houghlo::PoseV3): \
    use a different --prefix or upgrade the other process";

/// The settings that shape a service, as (config key, value): every process on a prefix
/// must agree on them. They are the service's iceoryx2 attributes: the process that
/// creates the service defines them, every later one requires them, so a process with
/// other settings is refused at start with the setting named ([`open_error`]) instead
/// of failing on a QoS detail or, for `capacity.max_points`, rejecting sweeps later.
type Settings = [(&'static str, String); 5];

fn sweep_settings(cfg: &Config) -> Settings {
    let q = &cfg.ipc;
    [
        ("capacity.max_points", cfg.capacity.max_points.to_string()),
        ("ipc.subscriber_buffer", q.subscriber_buffer.to_string()),
        ("ipc.max_subscribers", q.max_subscribers.to_string()),
        ("ipc.max_publishers", q.max_publishers.to_string()),
        (
            "ipc.pose_output",
            pose_output_name(q.pose_output).to_string(),
        ),
    ]
}

fn pose_settings(cfg: &Config) -> Settings {
    let q = &cfg.ipc;
    [
        ("capacity.max_points", cfg.capacity.max_points.to_string()),
        ("ipc.pose_buffer", q.pose_buffer.to_string()),
        (
            "ipc.max_pose_subscribers",
            q.max_pose_subscribers.to_string(),
        ),
        ("ipc.max_publishers", q.max_publishers.to_string()),
        (
            "ipc.pose_output",
            pose_output_name(q.pose_output).to_string(),
        ),
    ]
}

/// The value `ipc.pose_output` has in a config file.
fn pose_output_name(p: crate::config::PoseOutput) -> &'static str {
    use crate::config::PoseOutput;
    match p {
        PoseOutput::Stream => "stream",
        PoseOutput::Latest => "latest",
        PoseOutput::Both => "both",
    }
}

fn verifier(name: &str, settings: &Settings) -> Result<AttributeVerifier> {
    let bad = |e: &dyn std::fmt::Debug| ipc_err(format!("attributes of `{name}`"), e);
    let mut v = AttributeVerifier::new();
    for (key, value) in settings {
        let k = AttributeKey::try_from(*key).map_err(|e| bad(&e))?;
        let x = AttributeValue::try_from(value.as_str()).map_err(|e| bad(&e))?;
        v = v.require(&k, &x).map_err(|e| bad(&e))?;
    }
    Ok(v)
}

/// What a process with other settings than the service's is told.
const SAME_SETTINGS_HINT: &str =
    "every process on a prefix must use the same [ipc] settings and capacity.max_points";

/// The first of `settings` whose value differs from the one the existing service `name`
/// was created with, as a sentence; `None` when the service cannot be read.
fn differing_setting(name: &str, settings: &Settings) -> Option<String> {
    let sname = ServiceName::new(name).ok()?;
    let details = <ipc::Service as iceoryx2::service::Service>::details(
        &sname,
        &iceoryx2::config::Config::default(),
        iceoryx2::service::messaging_pattern::MessagingPattern::PublishSubscribe,
    )
    .ok()??;
    let attrs = details.static_details.attributes();
    settings.iter().find_map(|(key, ours)| {
        let k = AttributeKey::try_from(*key).ok()?;
        match attrs.key_value(&k, 0) {
            Some(theirs) if theirs.to_string() == *ours => None,
            Some(theirs) => Some(format!(
                "{key} is {ours} here but {theirs} in the process that created `{name}`"
            )),
            None => Some(format!(
                "`{name}` was created without {key} (an older houghlo?)"
            )),
        }
    })
}

fn open_error(
    prefix: &str,
    name: &str,
    settings: &Settings,
    e: PublishSubscribeOpenOrCreateError,
) -> crate::Error {
    use PublishSubscribeOpenError as O;
    let PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(open) = &e else {
        return ipc_err(format!("open service `{name}`"), e);
    };
    match open {
        O::IncompatibleTypes => ipc_err(format!("open service `{name}`: {OTHER_VERSION_HINT}"), e),
        O::IncompatibleAttributes => {
            let which = differing_setting(name, settings)
                .unwrap_or_else(|| "a setting differs from the other processes'".to_string());
            crate::Error::Ipc(format!(
                "prefix `{prefix}`: {which}: {SAME_SETTINGS_HINT} (or use another --prefix)"
            ))
        }
        O::DoesNotSupportRequestedMinBufferSize
        | O::DoesNotSupportRequestedMinHistorySize
        | O::DoesNotSupportRequestedMinSubscriberBorrowedSamples
        | O::DoesNotSupportRequestedAmountOfPublishers
        | O::DoesNotSupportRequestedAmountOfSubscribers
        | O::DoesNotSupportRequestedAmountOfNodes
        | O::IncompatibleOverflowBehavior => ipc_err(
            format!(
                "prefix `{prefix}`: service `{name}` was created with other settings than \
                 this process's: {SAME_SETTINGS_HINT} (or use another --prefix); iceoryx2 says"
            ),
            e,
        ),
        _ => ipc_err(format!("open service `{name}`"), e),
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
