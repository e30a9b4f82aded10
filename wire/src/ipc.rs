//! iceoryx2 set-up in one place: the `Config` (prefix and root path per run, no config-file
//! lookup), the service names, and the QoS of every service (see ../shared/notes/iceoryx2-0.10.md).
//!
//! QoS, chosen for a real-time producer:
//! * Pub/sub services run with safe overflow OFF, so a publisher learns of every sample it could
//!   not deliver (`send()` returns fewer receivers than are connected) and counts it.
//! * In real-time mode a full subscriber buffer drops the new sample for that subscriber at once
//!   (`DiscardData`): a slow or dead consumer never blocks the producer.
//! * In backpressure mode (as fast as the consumers take it) the publisher waits for room, but
//!   only up to a timeout: a dead subscriber cannot stall it (it is dropped and counted), and
//!   every process cleans up dead nodes periodically.

use std::path::{Path, PathBuf};
use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

#[cfg(feature = "ground-truth")]
pub use crate::ports::truth_pubsub;
pub use crate::ports::{
    CommandClient, CommandServer, CommandService, EventService, IoxResultExt, IpcNode, Listener, Notifier,
    PubSubService, Publisher, Subscriber, WaitSet, command_client, command_server, command_service, listener, notifier,
    publisher, subscriber, subscriber_with_buffer, waitset,
};

/// Why the IPC layer could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("invalid iceoryx2 prefix `{0}`: use letters, digits, '-' or '_' (at most 32)")]
    Prefix(String),
    #[error("invalid iceoryx2 root path {0}")]
    RootPath(PathBuf),
    #[error("invalid service name `{0}`")]
    ServiceName(String),
    #[error("iceoryx2 prefix `{prefix}` is in use by {nodes}: stop them or choose another prefix")]
    PrefixInUse { prefix: String, nodes: String },
    #[error("iceoryx2: {what}: {detail}")]
    Iceoryx { what: &'static str, detail: String },
}

impl IpcError {
    pub fn iox(what: &'static str, e: impl std::fmt::Debug) -> IpcError {
        IpcError::Iceoryx {
            what,
            detail: format!("{e:?}"),
        }
    }
}

/// The default prefix of a plant installation (tests and `springwatch run` use private ones).
pub const DEFAULT_PREFIX: &str = "springwatch";

/// Which shared-memory universe a process joins: processes with the same prefix talk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcSettings {
    pub prefix: String,
    /// Directory for iceoryx2's node and service files.
    pub root: PathBuf,
}

impl IpcSettings {
    /// The settings for `prefix`, with a root path under the system temp directory (no root-only
    /// paths needed).
    pub fn new(prefix: &str) -> Result<IpcSettings, IpcError> {
        let ok = !prefix.is_empty()
            && prefix.len() <= 32
            && prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok {
            return Err(IpcError::Prefix(prefix.to_string()));
        }
        Ok(IpcSettings {
            prefix: prefix.to_string(),
            root: std::env::temp_dir().join("springwatch-iox2").join(prefix),
        })
    }

    /// The iceoryx2 config of this run. Built here and nowhere else.
    pub fn config(&self) -> Result<Config, IpcError> {
        let mut cfg = Config::default();
        // The shared-memory file names carry the prefix: it is what isolates runs.
        // "." cannot occur in a prefix, so no prefix is the start of another one.
        let p = format!("sw-{}.", self.prefix);
        cfg.global.prefix = FileName::new(p.as_bytes()).map_err(|_| IpcError::Prefix(self.prefix.clone()))?;
        let root = format!("{}/", self.root.display());
        let path = iceoryx2::prelude::Path::new(root.as_bytes()).map_err(|_| IpcError::RootPath(self.root.clone()))?;
        cfg.global.set_root_path(&path);
        Ok(cfg)
    }

    /// Creates a node of this run (no config-file lookup, so no warning about one).
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, IpcError> {
        let cfg = self.config()?;
        let node_name = NodeName::new(name).iox("node name")?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&cfg)
            // Processes handle SIGINT/SIGTERM themselves (signal-hook flags).
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .iox("create node")
            .inspect(|_| self.restrict_global_segment())
    }

    /// iceoryx2 creates the prefix's global management segment readable and writable by every
    /// user (`enable_global_access`); every other file of a prefix is owner-only, and so is our
    /// whole deployment (one user). Made owner-only here, so no other user can write the ids
    /// it hands out. A segment of another owner is left alone (we could not change it).
    fn restrict_global_segment(&self) {
        use std::os::unix::fs::{MetadataExt, PermissionsExt};
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        for name in shm_files(self).iter().filter(|n| n.ends_with("global_mgmt")) {
            let path = Path::new("/dev/shm").join(name);
            if let Ok(meta) = std::fs::metadata(&path)
                && meta.uid() == me
                && meta.mode() & 0o077 != 0
            {
                let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
            }
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }
}

/// Node names of the springwatch processes: how they find each other in the node list (the
/// alarm process watches the producer's and the estimator's liveness by these names).
pub mod node_names {
    pub const PRODUCER: &str = "springwatch-producer";
    pub const ESTIMATOR: &str = "springwatch-estimator";
    pub const ALARM: &str = "springwatch-alarm";
    /// `springwatch ack|shelve|…` (one command, then gone).
    pub const OPERATOR: &str = "springwatch-operator";
    /// `springwatch record --live`.
    pub const RECORD: &str = "springwatch-record";
    /// `springwatch-hmi`, the web view.
    pub const HMI: &str = "springwatch-hmi";
    /// `springwatch-mqtt`, the Sparkplug B bridge.
    pub const MQTT: &str = "springwatch-mqtt";
    /// `springwatch run`, the launcher listening for its progress display.
    pub const RUN: &str = "springwatch-run";

    /// The node of a screen's own process (`PRODUCER`, `ESTIMATOR`, `ALARM`): several screens
    /// share one prefix on a plant PC, so the pipeline's nodes carry their screen, and each
    /// alarm process watches the liveness of its own screen's producer and estimator.
    pub fn of_screen(role: &str, screen: &str) -> String {
        format!("{role}/{screen}")
    }

    /// The role and the screen of a pipeline node's name, if it is one.
    pub fn screen_of(node: &str) -> Option<(&str, &str)> {
        node.split_once('/')
    }
}

/// Hierarchical service names, all under `springwatch/<screen>/`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    base: String,
}

impl ServiceNames {
    pub fn new(screen: &str) -> ServiceNames {
        ServiceNames {
            base: format!("springwatch/{screen}"),
        }
    }

    fn name(&self, leaf: &str) -> Result<ServiceName, IpcError> {
        let s = format!("{}/{leaf}", self.base);
        ServiceName::new(&s).map_err(|_| IpcError::ServiceName(s))
    }

    /// Sensor frames (pub/sub).
    pub fn frames(&self) -> Result<ServiceName, IpcError> {
        self.name("frames")
    }

    /// "A frame was sent" (event; wakes the estimator's WaitSet; tells of a dead producer).
    pub fn frames_ready(&self) -> Result<ServiceName, IpcError> {
        self.name("frames/ready")
    }

    /// Ground truth (pub/sub; tests and benchmarks only).
    pub fn truth(&self) -> Result<ServiceName, IpcError> {
        self.name("truth")
    }

    /// Stiffness estimates (pub/sub).
    pub fn estimates(&self) -> Result<ServiceName, IpcError> {
        self.name("estimates")
    }

    pub fn estimates_ready(&self) -> Result<ServiceName, IpcError> {
        self.name("estimates/ready")
    }

    /// Stream status heartbeats from the estimator (pub/sub).
    pub fn status(&self) -> Result<ServiceName, IpcError> {
        self.name("status")
    }

    /// Alarm events (pub/sub).
    pub fn alarms(&self) -> Result<ServiceName, IpcError> {
        self.name("alarms")
    }

    pub fn alarms_ready(&self) -> Result<ServiceName, IpcError> {
        self.name("alarms/ready")
    }

    /// Operator commands to the alarm process (request-response).
    pub fn commands(&self) -> Result<ServiceName, IpcError> {
        self.name("alarm/commands")
    }
}

/// Event ids on the `*/ready` services.
pub mod events {
    /// A sample was sent.
    pub const SENT: usize = 1;
    /// A notifier (the sender) was created.
    pub const SENDER_CREATED: usize = 250;
    /// A notifier was dropped cleanly.
    pub const SENDER_DROPPED: usize = 251;
    /// A dead sender's notifier was cleaned up: the sending process died.
    pub const SENDER_DEAD: usize = 252;
}

/// How a publisher behaves when a subscriber's buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Drop the sample for that subscriber at once (real-time: never block).
    RealTime,
    /// Wait for room, up to this long, then drop (as fast as the consumers take it).
    Backpressure(Duration),
}

/// Lockstep with a producer at max speed (`--queue-bound`): each hop's subscriber buffer holds
/// this many inputs and its publisher waits for room instead of dropping, so no more than that
/// many inputs wait at any hop and none is lost (docs/latency.md "Queueing at max speed"). At
/// real time (none) the buffers are [`SUBSCRIBER_BUFFER`] deep, so a consumer's stall of a second
/// loses nothing, and a full one drops (counted) rather than holding the sender up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueueBound(usize);

impl QueueBound {
    /// The bound `springwatch run --max-speed` and the max-speed benchmark use: one input being
    /// taken while the next is made.
    pub const LOCKSTEP: QueueBound = QueueBound(2);

    /// A bound of `inputs` (1..=[`SUBSCRIBER_BUFFER`]).
    pub fn new(inputs: usize) -> Result<QueueBound, String> {
        if (1..=SUBSCRIBER_BUFFER).contains(&inputs) {
            Ok(QueueBound(inputs))
        } else {
            Err(format!(
                "queue bound {inputs} is out of range: 1..={SUBSCRIBER_BUFFER} inputs"
            ))
        }
    }

    pub fn inputs(self) -> usize {
        self.0
    }
}

/// How long a publisher bounded by a [`QueueBound`] waits for a consumer before it drops for
/// it (and counts the drop): the producer's at max speed.
pub const BOUNDED_WAIT: Duration = Duration::from_millis(200);

/// How long a subscriber that timed out is not waited for again.
pub const SLOW_HOLD: Duration = Duration::from_secs(5);

/// Buffer of each subscriber, samples.
pub const SUBSCRIBER_BUFFER: usize = 64;
/// Most subscribers of one service.
pub const MAX_SUBSCRIBERS: usize = 8;
/// Most publishers (one live, one dying being replaced).
pub const MAX_PUBLISHERS: usize = 2;
/// Most nodes on one service.
pub const MAX_NODES: usize = 16;

/// Opens (or creates) a pub/sub service with springwatch's QoS.
pub fn pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &ServiceName,
) -> Result<PubSubService<T>, IpcError> {
    node.service_builder(name)
        .publish_subscribe::<T>()
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
        .subscriber_max_borrowed_samples(4)
        .history_size(0)
        .enable_safe_overflow(false)
        .open_or_create()
        .iox("open pub/sub service")
}

/// Opens (or creates) an event service with the sender lifecycle events.
pub fn event(node: &Node<ipc::Service>, name: &ServiceName) -> Result<EventService, IpcError> {
    node.service_builder(name)
        .event()
        .max_notifiers(MAX_PUBLISHERS + 2)
        .max_listeners(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .notifier_created_event(EventId::new(events::SENDER_CREATED))
        .notifier_dropped_event(EventId::new(events::SENDER_DROPPED))
        .notifier_dead_event(EventId::new(events::SENDER_DEAD))
        .open_or_create()
        .iox("open event service")
}

/// Removes the stale resources of dead processes of this run; returns how many nodes.
pub fn cleanup_dead_nodes(settings: &IpcSettings) -> Result<u64, IpcError> {
    let cfg = settings.config()?;
    let mut cleaned = 0u64;
    Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    })
    .iox("list nodes")?;
    Ok(cleaned)
}

/// A live node of this run: its name and the process that created it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveNode {
    pub name: String,
    /// `None` if iceoryx2 cannot tell (it always can on Linux).
    pub pid: Option<u32>,
}

/// The live nodes of this run, and how many dead ones are left. A node iceoryx2 lists as alive
/// whose process is gone (its pid no longer exists) is counted dead: liveness is the process's,
/// not only a name.
pub fn node_census(settings: &IpcSettings) -> Result<(Vec<LiveNode>, usize), IpcError> {
    use iceoryx2::node::NodeView;
    let cfg = settings.config()?;
    let mut alive = Vec::new();
    let mut dead = 0usize;
    Node::<ipc::Service>::list(&cfg, |state| {
        match state {
            NodeState::Alive(v) => {
                let pid = v.id().pid::<ipc::Service>().ok().map(|p| p.value() as u32);
                if pid.is_some_and(|p| !process_exists(p)) {
                    dead += 1;
                } else if let Some(d) = v.details() {
                    alive.push(LiveNode {
                        name: d.name().to_string(),
                        pid,
                    });
                }
            }
            NodeState::Dead(_) => dead += 1,
            _ => {}
        }
        CallbackProgression::Continue
    })
    .iox("list nodes")?;
    Ok((alive, dead))
}

/// Whether a process with this pid exists (a zombie counts as gone).
pub fn process_exists(pid: u32) -> bool {
    use std::io::Write;
    // Through fixed buffers, allocating nothing: the alarm process asks ten times a second.
    let mut path = [0u8; 32];
    let mut w = &mut path[..];
    if write!(w, "/proc/{pid}/stat\0").is_err() {
        return false;
    }
    // SAFETY: open(2) on a NUL-terminated path in our buffer.
    let fd = unsafe { libc::open(path.as_ptr().cast(), libc::O_RDONLY | libc::O_CLOEXEC) };
    if fd < 0 {
        return false;
    }
    let mut buf = [0u8; 512];
    // SAFETY: read(2) into our buffer of its length, then close(2) of the fd we opened.
    let n = unsafe { libc::read(fd, buf.as_mut_ptr().cast(), buf.len()) };
    unsafe { libc::close(fd) };
    let Ok(n) = usize::try_from(n) else { return false };
    let stat = &buf[..n];
    // The state follows the command name in parentheses: "pid (comm) S ...".
    match stat.iter().rposition(|&b| b == b')') {
        Some(i) => stat[i + 1..]
            .iter()
            .find(|b| !b.is_ascii_whitespace())
            .is_some_and(|&state| state != b'Z' && state != b'X'),
        None => false,
    }
}

/// Makes the prefix this process's: what dead processes of an earlier run left (a launcher
/// that was SIGKILLed, a machine that lost power) is removed; a prefix with live processes is
/// refused, naming them.
pub fn claim_prefix(settings: &IpcSettings) -> Result<(), IpcError> {
    cleanup_dead_nodes(settings)?;
    let (alive, _) = node_census(settings)?;
    if !alive.is_empty() {
        let who: Vec<String> = alive
            .iter()
            .map(|n| match n.pid {
                Some(p) => format!("{} (pid {p})", n.name),
                None => n.name.clone(),
            })
            .collect();
        return Err(IpcError::PrefixInUse {
            prefix: settings.prefix.clone(),
            nodes: who.join(", "),
        });
    }
    remove_run_resources(settings)
}

/// Removes everything a finished run left behind: dead nodes, the prefix's global management
/// segment and the root directory. Call only when no process of the run is alive.
pub fn remove_run_resources(settings: &IpcSettings) -> Result<(), IpcError> {
    cleanup_dead_nodes(settings)?;
    let cfg = settings.config()?;
    // SAFETY: iceoryx2's own teardown of the per-prefix management segment; the caller
    // guarantees no process of this prefix is alive (documented precondition).
    let _ = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&cfg) };
    match std::fs::remove_dir_all(&settings.root) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(IpcError::iox("remove root directory", e)),
    }
}

/// Files in /dev/shm that belong to this run (for leak checks).
pub fn shm_files(settings: &IpcSettings) -> Vec<String> {
    let p = format!("sw-{}.", settings.prefix);
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&p))
                .collect()
        })
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Liveness is the process's: the census names each live node's pid, and a pid whose
    /// process is gone (or a zombie) does not exist.
    #[test]
    fn the_census_gives_each_node_its_process_and_a_claimed_prefix_is_refused() {
        let settings = IpcSettings::new(&format!("census{}", std::process::id())).expect("prefix");
        let name = node_names::of_screen(node_names::PRODUCER, "s1");
        let node = settings.node(&name).expect("node");
        let (alive, _) = node_census(&settings).expect("census");
        assert_eq!(node_names::screen_of(&name), Some((node_names::PRODUCER, "s1")));
        assert_eq!(
            alive,
            vec![LiveNode {
                name: name.clone(),
                pid: Some(std::process::id())
            }]
        );
        let refused = claim_prefix(&settings).expect_err("in use");
        assert!(
            refused
                .to_string()
                .contains(&format!("springwatch-producer/s1 (pid {})", std::process::id())),
            "{refused}"
        );
        drop(node);
        claim_prefix(&settings).expect("free once the node is gone");
        assert!(process_exists(std::process::id()));
        let mut child = std::process::Command::new("true").spawn().expect("spawn true");
        let pid = child.id();
        // Exited but not reaped: a zombie is no live process.
        std::thread::sleep(std::time::Duration::from_millis(200));
        assert!(!process_exists(pid), "a zombie");
        let _ = child.wait();
        assert!(!process_exists(pid), "reaped");
        remove_run_resources(&settings).expect("clean up");
    }
}
