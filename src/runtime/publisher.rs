//! The iceoryx2 services of the daemon (docs/formats.md):
//! - `<prefix>/pose`: publish-subscribe of [`PosePayload`], one per IMU sample, exactly one
//!   publisher (a second daemon is refused), a short history so a late subscriber gets the
//!   latest pose at once;
//! - `<prefix>/pose` (event): one notification per pose, so consumers can wait instead of poll;
//! - `<prefix>/health`: publish-subscribe of [`HealthPayload`] at 1 Hz.
//!
//! Every service carries the attribute `version` = [`PAYLOAD_VERSION`].
//!
//! Ownership: the daemon cleans up what a dead daemon left (`try_cleanup_dead_nodes`), and
//! refuses, naming the service, a pose service another process holds: one created with more
//! than one publisher allowed, or one with a live publisher already.
//!
//! The iceoryx2 configuration (its `root-path`: where the service registry, node files and
//! event sockets live) is `[daemon] iceoryx2_config` when set, else iceoryx2's own lookup;
//! daemon and consumers must use the same (systemd/iceoryx2.toml, docs/formats.md).

use super::payload::{HealthPayload, PAYLOAD_VERSION, PosePayload};
use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::port_factory::PortFactory;
use std::path::Path;

/// Poses a late subscriber receives at once (the newest ones).
pub const POSE_HISTORY: usize = 16;
/// Poses a subscriber can hold unread before the oldest is overwritten (≈ 1 s at 1 kHz).
pub const POSE_BUFFER: usize = 1024;

pub const VERSION_ATTRIBUTE: &str = "version";

/// Service names under one prefix (`[daemon] service_prefix`, default "minenav").
pub fn pose_service(prefix: &str) -> String {
    format!("{prefix}/pose")
}
pub fn health_service(prefix: &str) -> String {
    format!("{prefix}/health")
}

fn service_name(s: &str) -> Result<ServiceName> {
    ServiceName::new(s).map_err(|e| anyhow!("invalid iceoryx2 service name {s:?}: {e:?}"))
}

/// The publishing ports; lives on the estimator thread (the ports are not `Send`).
pub struct PosePublisher {
    _node: Node<ipc::Service>,
    pose: Publisher<ipc::Service, PosePayload, ()>,
    event: Notifier<ipc::Service>,
    health: Publisher<ipc::Service, HealthPayload, ()>,
    /// Samples that could not be loaned or sent (counted, never fatal).
    pub send_failures: u64,
}

impl PosePublisher {
    /// Creates the services. Fails, naming the service, if another process publishes already.
    pub fn create(prefix: &str, iceoryx2_config: Option<&Path>) -> Result<Self> {
        // iceoryx2 warns on stderr that it runs on its built-in defaults (no iceoryx2 config
        // file): that is intended here. Its errors still show; `IOX2_LOG_LEVEL` overrides.
        set_log_level_from_env_or(LogLevel::Error);
        let node = node_builder(iceoryx2_config)?
            // The daemon handles its own signals (systemd stop → clean shutdown).
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| anyhow!("cannot create the iceoryx2 node: {e:?}"))?;
        // A daemon that was killed leaves its ports behind: free them before opening.
        let _ = node.try_cleanup_dead_nodes();
        let pose_name = pose_service(prefix);
        let pose_svc = node
            .service_builder(&service_name(&pose_name)?)
            .publish_subscribe::<PosePayload>()
            .max_publishers(1)
            .history_size(POSE_HISTORY)
            .subscriber_max_buffer_size(POSE_BUFFER)
            .open_or_create_with_attributes(&attrs_verifier()?)
            .map_err(|e| {
                anyhow!("cannot open or create the iceoryx2 service {pose_name:?}: {e:?}")
            })?;
        let max = pose_svc.static_config().max_publishers();
        if max != 1 {
            bail!(
                "the iceoryx2 service {pose_name:?} exists with max_publishers = {max}: another \
                 process created it, not a minenav daemon; refusing to publish there (stop it, \
                 or choose another [daemon] service_prefix)"
            );
        }
        let live = pose_svc.dynamic_config().number_of_publishers();
        if live > 0 {
            bail!(
                "the iceoryx2 service {pose_name:?} has a live publisher already: another minenav \
                 (or a squatter) publishes there; refusing (the pose service allows exactly one publisher)"
            );
        }
        let pose = pose_svc.publisher_builder().create().map_err(|e| {
            anyhow!(
                "cannot publish on {pose_name:?} ({e:?}): another minenav publishes there already \
                 (the pose service allows exactly one publisher)"
            )
        })?;
        let event_svc = node
            .service_builder(&service_name(&pose_name)?)
            .event()
            .open_or_create_with_attributes(&attrs_verifier()?)
            .map_err(|e| {
                anyhow!("cannot open or create the iceoryx2 event {pose_name:?}: {e:?}")
            })?;
        let event = event_svc
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("cannot notify on {pose_name:?}: {e:?}"))?;
        let health_name = health_service(prefix);
        let health_svc = node
            .service_builder(&service_name(&health_name)?)
            .publish_subscribe::<HealthPayload>()
            .max_publishers(1)
            .history_size(1)
            .open_or_create_with_attributes(&attrs_verifier()?)
            .map_err(|e| {
                anyhow!("cannot open or create the iceoryx2 service {health_name:?}: {e:?}")
            })?;
        let health = health_svc
            .publisher_builder()
            .create()
            .map_err(|e| anyhow!("cannot publish on {health_name:?}: {e:?}"))?;
        Ok(Self {
            _node: node,
            pose,
            event,
            health,
            send_failures: 0,
        })
    }

    /// Publishes one pose and wakes the waiting consumers. No allocation.
    pub fn pose(&mut self, p: &PosePayload) {
        let sent = self
            .pose
            .loan_uninit()
            .ok()
            .map(|s| s.write_payload(*p))
            .and_then(|s| s.send().ok());
        if sent.is_none() || self.event.notify().is_err() {
            self.send_failures += 1;
        }
    }

    pub fn health(&mut self, h: &HealthPayload) {
        if self.health.send_copy(*h).is_err() {
            self.send_failures += 1;
        }
    }
}

/// A node builder on the configured iceoryx2 config file (or iceoryx2's own lookup).
pub fn node_builder(iceoryx2_config: Option<&Path>) -> Result<NodeBuilder> {
    let b = NodeBuilder::new();
    let Some(path) = iceoryx2_config else {
        return Ok(b);
    };
    let text = path
        .to_str()
        .ok_or_else(|| anyhow!("`daemon.iceoryx2_config` {} is not UTF-8", path.display()))?;
    let file = FilePath::new(text.as_bytes())
        .map_err(|e| anyhow!("`daemon.iceoryx2_config` {text:?}: {e:?}"))?;
    let cfg = iceoryx2::config::Config::from_file(&file)
        .map_err(|e| anyhow!("`daemon.iceoryx2_config` {text:?}: {e:?}"))?;
    Ok(b.config(&cfg))
}

/// The attributes a service must have: created with them, or opened only if they match.
fn attrs_verifier() -> Result<AttributeVerifier> {
    AttributeVerifier::new()
        .require(
            &AttributeKey::try_from(VERSION_ATTRIBUTE).map_err(|e| anyhow!("{e:?}"))?,
            &AttributeValue::try_from(PAYLOAD_VERSION.to_string().as_str())
                .map_err(|e| anyhow!("{e:?}"))?,
        )
        .map_err(|e| anyhow!("{e:?}"))
}

/// Opens the pose service as a subscriber (consumers written in Rust: examples/, tests).
pub fn open_pose_subscriber(
    node: &Node<ipc::Service>,
    prefix: &str,
) -> Result<iceoryx2::port::subscriber::Subscriber<ipc::Service, PosePayload, ()>> {
    let name = pose_service(prefix);
    let svc = node
        .service_builder(&service_name(&name)?)
        .publish_subscribe::<PosePayload>()
        .open_with_attributes(&attrs_verifier()?)
        .map_err(|e| anyhow!("cannot open {name:?}: {e:?}"))?;
    svc.subscriber_builder()
        .create()
        .map_err(|e| anyhow!("cannot subscribe to {name:?}: {e:?}"))
        .context("pose subscriber")
}

/// Opens the health service as a subscriber (tests, monitoring tools).
pub fn open_health_subscriber(
    node: &Node<ipc::Service>,
    prefix: &str,
) -> Result<iceoryx2::port::subscriber::Subscriber<ipc::Service, HealthPayload, ()>> {
    let name = health_service(prefix);
    let svc = node
        .service_builder(&service_name(&name)?)
        .publish_subscribe::<HealthPayload>()
        .open_with_attributes(&attrs_verifier()?)
        .map_err(|e| anyhow!("cannot open {name:?}: {e:?}"))?;
    svc.subscriber_builder()
        .create()
        .map_err(|e| anyhow!("cannot subscribe to {name:?}: {e:?}"))
}
