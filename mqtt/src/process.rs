//! The bridge process: each screen's estimates, alarm events and stream status in over
//! iceoryx2, Sparkplug B out to the broker (the PC an edge node, each screen a device), host
//! commands back to the screen's alarm process.
//!
//! Off every hot path: it is one more subscriber of services the estimator and the alarm
//! process publish anyway (their publishers never wait for it in real time), it takes only the
//! newest estimate each turn, and it does its own work in its own process.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use springwatch_alarm::process::from_event;
use springwatch_alarm::{AlarmConfig, AlarmCore, Transition, journal};
use springwatch_model::{ScreenModel, ScreenParams, spring_set_name};
use springwatch_wire::alarm::AlarmEvent;
use springwatch_wire::estimate::{STIFFNESS_ESTIMATE_VERSION, StiffnessEstimate, health};
use springwatch_wire::ipc::{
    self, CommandService, EventService, IpcError, IpcNode, IpcSettings, Listener, PubSubService, ServiceNames,
    Subscriber,
};
use springwatch_wire::status::{STREAM_STATUS_VERSION, StreamStatus};
use springwatch_wire::watchdog::Watchdog;

use crate::command::CommandRelay;
use crate::config::{Broker, MqttConfig};
use crate::follow::JournalFollower;
use crate::link::{Link, LinkEvent, LinkSettings};
use crate::metrics::{self, Deadbands, PROCESSES, Value, names};
use crate::session::{EdgeSession, HostCommand, Qos, Sample, SessionConfig};
use crate::spool::{Spool, SpoolError};
use crate::topic::{EdgeNodeId, IdError, host_state_topic};

/// Records in flight to the broker at once (historical data are sent at this pace).
const MAX_IN_FLIGHT: usize = 64;
/// How often process restarts are looked for.
const CENSUS_EVERY: Duration = Duration::from_secs(1);

/// One screen the bridge publishes, as a Sparkplug device of the node.
#[derive(Debug, Clone)]
pub struct BridgeScreen {
    pub screen: ScreenParams,
    /// The alarm journal: the alarms' states at start, and what the wire missed.
    pub journal: Option<PathBuf>,
}

#[derive(Debug, Clone)]
pub struct BridgeConfig {
    /// The node's devices, in order (one for a single screen; a plant PC's screens).
    pub screens: Vec<BridgeScreen>,
    pub ipc: IpcSettings,
    pub mqtt: MqttConfig,
    pub broker: Broker,
    pub node_id: String,
    pub password: Option<String>,
    pub spool: PathBuf,
}

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Spool(#[from] SpoolError),
    #[error(transparent)]
    Id(#[from] IdError),
    #[error("{0}")]
    Tls(String),
    #[error("alarm journal: {0}")]
    Journal(#[from] springwatch_alarm::journal::JournalError),
}

/// What the bridge did (printed as JSON at exit).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BridgeSummary {
    pub estimates: u64,
    pub alarm_events: u64,
    /// Inputs of another layout version, or with codes this build does not know: not published.
    pub refused_inputs: u64,
    pub connections: u64,
    pub births: u64,
    pub data_messages: u64,
    pub historical_messages: u64,
    pub host_commands: u64,
    pub refused_host_commands: u64,
    pub dropped_estimates: u64,
    pub spool_pending: u64,
    pub spool_write_failures: u64,
}

/// Stream time to wall clock: anchored at the first estimate (and again when the stream starts
/// over), so that at real time a value's timestamp is when the plant was in that state.
#[derive(Debug, Default)]
struct StreamClock {
    anchor: Option<(f64, u64)>,
}

impl StreamClock {
    fn unix_ms(&mut self, t_s: f64) -> u64 {
        let (t0, ms0) = match self.anchor {
            Some((t0, ms0)) if t_s >= t0 => (t0, ms0),
            _ => {
                let a = (t_s, wall_ms());
                self.anchor = Some(a);
                a
            }
        };
        ms0 + ((t_s - t0) * 1000.0).round() as u64
    }
}

pub fn wall_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// The bridge's ports. Fields drop in declaration order: ports, services, node.
struct Ports {
    estimates: Subscriber<StiffnessEstimate>,
    alarms: Subscriber<AlarmEvent>,
    status: Subscriber<StreamStatus>,
    listener: Listener,
    commands: CommandService,
    _estimates_ready: EventService,
    _estimates: PubSubService<StiffnessEstimate>,
    _alarms: PubSubService<AlarmEvent>,
    _status: PubSubService<StreamStatus>,
    _node: IpcNode,
}

impl Ports {
    fn open(ipc_settings: &IpcSettings, screen: &str) -> Result<Ports, IpcError> {
        let names = ServiceNames::new(screen);
        let node = ipc_settings.node(ipc::node_names::MQTT)?;
        let estimates_service = ipc::pubsub::<StiffnessEstimate>(&node, &names.estimates()?)?;
        let alarms_service = ipc::pubsub::<AlarmEvent>(&node, &names.alarms()?)?;
        let status_service = ipc::pubsub::<StreamStatus>(&node, &names.status()?)?;
        let estimates_ready = ipc::event(&node, &names.estimates_ready()?)?;
        let commands_service = ipc::command_service(&node, &names)?;
        Ok(Ports {
            estimates: ipc::subscriber(&estimates_service, "create estimate subscriber")?,
            alarms: ipc::subscriber(&alarms_service, "create alarm subscriber")?,
            status: ipc::subscriber(&status_service, "create status subscriber")?,
            listener: ipc::listener(&estimates_ready, "create listener")?,
            commands: commands_service,
            _estimates_ready: estimates_ready,
            _estimates: estimates_service,
            _alarms: alarms_service,
            _status: status_service,
            _node: node,
        })
    }
}

/// Where the connection to the broker stands.
enum LinkState {
    /// No connection; the next attempt at this time.
    Down { retry_at: Instant },
    /// Connecting, or connected and waiting for the primary host.
    Connecting(Link),
    /// Births sent: data flow. Spool records below `live_from` are late (historical).
    Online { link: Link, live_from: u64 },
}

/// Publishes in flight: which spool record each publish carries, matched to packet ids.
#[derive(Default)]
struct InFlight {
    /// One entry per publish handed to the link, in order (None: nothing to confirm).
    handed: VecDeque<Option<u64>>,
    by_packet: HashMap<u16, u64>,
    /// Spool records sent in this connection and not yet confirmed (each is sent once per
    /// connection).
    records: std::collections::HashSet<u64>,
}

/// A screen's process restarts seen in the node list.
#[derive(Default)]
struct RestartWatch {
    pids: [Option<u32>; 3],
    restarts: [u64; 3],
}

pub fn run(cfg: BridgeConfig, shutdown: &AtomicBool) -> Result<BridgeSummary, BridgeError> {
    let mut bridge = Bridge::new(&cfg)?;
    let mut ports = Vec::new();
    for s in &cfg.screens {
        ports.push(Ports::open(&cfg.ipc, &s.screen.name)?);
    }
    // Declared after the ports: the clients drop before their services.
    let mut relays = Vec::new();
    for p in &ports {
        relays.push(CommandRelay::new(ipc::command_client(&p.commands)?));
    }
    let mut watchdog = Watchdog::from_env();
    watchdog.ready();
    let devices: Vec<&str> = cfg.screens.iter().map(|s| s.screen.name.as_str()).collect();
    tracing::info!(broker = %format!("{}:{}", cfg.broker.host, cfg.broker.port), group = %cfg.mqtt.group,
        node = %cfg.node_id, devices = ?devices, pending = bridge.spool.pending().len(), "bridge started");
    while !shutdown.load(Ordering::Relaxed) {
        // One screen: woken by its estimates, or every 20 ms for the rest. Several: every 20 ms.
        match ports.as_slice() {
            [one] => {
                let _ = one.listener.timed_wait(|_| {}, Duration::from_millis(20));
            }
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
        for (d, p) in ports.iter().enumerate() {
            // The events only wake; what counts is in the subscribers.
            let _ = p.listener.try_wait(|_| {});
            bridge.take_inputs(d, p);
        }
        bridge.watch_restarts(&cfg.ipc);
        bridge.drive_link();
        for c in bridge.take_commands() {
            if let HostCommand::Alarm { device, .. } = &c
                && let Some(r) = relays.get_mut(*device)
            {
                r.send(c);
            }
        }
        relays.iter_mut().for_each(CommandRelay::poll);
        bridge.publish();
        watchdog.ping();
    }
    watchdog.stopping();
    bridge.stop();
    let mut s = bridge.summary;
    s.host_commands = relays.iter().map(CommandRelay::sent).sum();
    s.refused_host_commands += relays.iter().map(CommandRelay::refused).sum::<u64>();
    s.dropped_estimates = bridge.spool.dropped_estimates();
    s.spool_pending = bridge.spool.pending().len() as u64;
    s.spool_write_failures = bridge.spool.write_failures();
    Ok(s)
}

/// What the bridge keeps per device (screen).
struct DeviceFeed {
    /// The screen's name (the device id).
    name: String,
    follower: JournalFollower,
    clock: StreamClock,
    restarts: RestartWatch,
}

struct Bridge {
    session: EdgeSession,
    spool: Spool,
    devices: Vec<DeviceFeed>,
    link_settings: LinkSettings,
    state: LinkState,
    in_flight: InFlight,
    backoff: Duration,
    backoff_min: Duration,
    backoff_max: Duration,
    alarm_qos: Qos,
    primary_host: Option<String>,
    host_online: bool,
    node: EdgeNodeId,
    /// When the node list was last looked at for restarts.
    census_at: Option<Instant>,
    /// A birth the connection did not take: sent again.
    births_pending: bool,
    commands: Vec<HostCommand>,
    bd_seq_path: PathBuf,
    summary: BridgeSummary,
    refused_logged: u64,
}

impl Bridge {
    fn new(cfg: &BridgeConfig) -> Result<Bridge, BridgeError> {
        let node = EdgeNodeId::new(&cfg.mqtt.group, &cfg.node_id)?;
        let deadbands: Deadbands = cfg.mqtt.deadband;
        let mut catalogues = Vec::new();
        for s in &cfg.screens {
            crate::topic::check_id("device", &s.screen.name)?;
            let groups: Vec<String> = ScreenModel::new(&s.screen)
                .spring_combinations()
                .iter()
                .map(|m| spring_set_name(m))
                .collect();
            let sources = alarm_sources(&s.screen);
            catalogues.push((
                s.screen.name.clone(),
                metrics::device_catalogue(&groups, &sources, &deadbands),
            ));
        }
        let bd_seq_path = cfg.spool.with_extension("bdseq");
        let bd_seq = std::fs::read_to_string(&bd_seq_path)
            .ok()
            .and_then(|s| s.trim().parse::<u64>().ok())
            .unwrap_or(0);
        let mut session = EdgeSession::new(
            SessionConfig {
                node: node.clone(),
                max_interval_ms: (cfg.mqtt.max_interval_s * 1000.0) as u64,
                version: env!("CARGO_PKG_VERSION").into(),
            },
            catalogues,
            bd_seq,
        );
        let (mut spool, restored) = Spool::open(&cfg.spool, (cfg.mqtt.spool_max_mib * 1024.0 * 1024.0) as usize)?;
        if restored.pending > 0 || restored.torn_tail {
            tracing::info!(pending = restored.pending, torn_tail = restored.torn_tail, path = %cfg.spool.display(),
                "spool restored: sent as historical data after the next birth");
        }
        let start_ms = wall_ms();
        let mut devices = Vec::new();
        for (d, s) in cfg.screens.iter().enumerate() {
            for source in alarm_sources(&s.screen) {
                session.update(d, &stamped(metrics::alarm_defaults(&source), start_ms));
            }
            if let Some(path) = &s.journal
                && path.exists()
            {
                for t in journal::last_per_source(&journal::read(path)?.entries) {
                    session.update(d, &stamped(metrics::alarm_values(t), t.unix_ms));
                }
            }
            // One screen keeps the mark's old name (a bridge upgraded in place resumes where it was).
            let mark = if cfg.screens.len() == 1 {
                cfg.spool.with_extension("journal-seq")
            } else {
                cfg.spool.with_extension(format!("{}.journal-seq", s.screen.name))
            };
            let mut follower = JournalFollower::open(s.journal.clone(), mark, spool.journal_seq(&s.screen.name));
            let missed = follower.since_mark()?;
            if !missed.is_empty() {
                tracing::info!(
                    device = %s.screen.name,
                    transitions = missed.len(),
                    "alarm transitions journalled while the bridge was down: spooled"
                );
            }
            for t in &missed {
                spool.put_transition(&s.screen.name, t.seq, stamped(metrics::alarm_values(t), t.unix_ms));
                follower.taken(t.seq);
            }
            devices.push(DeviceFeed {
                name: s.screen.name.clone(),
                follower,
                clock: StreamClock::default(),
                restarts: RestartWatch::default(),
            });
        }
        let tls = if cfg.broker.tls {
            Some(crate::link::tls_config(cfg.mqtt.ca_file.as_deref()).map_err(BridgeError::Tls)?)
        } else {
            None
        };
        let client_id = if cfg.mqtt.client_id.is_empty() {
            format!("springwatch-{}", cfg.node_id)
        } else {
            cfg.mqtt.client_id.clone()
        };
        let backoff_min = Duration::from_secs_f64(cfg.mqtt.reconnect_min_s);
        Ok(Bridge {
            session,
            spool,
            devices,
            link_settings: LinkSettings {
                broker: cfg.broker.clone(),
                client_id,
                credentials: cfg.mqtt.user.clone().zip(cfg.password.clone()),
                tls,
                keep_alive: Duration::from_secs_f64(cfg.mqtt.keep_alive_s),
            },
            state: LinkState::Down {
                retry_at: Instant::now(),
            },
            in_flight: InFlight::default(),
            backoff: backoff_min,
            backoff_min,
            backoff_max: Duration::from_secs_f64(cfg.mqtt.reconnect_max_s),
            alarm_qos: if cfg.mqtt.alarm_qos == 0 {
                Qos::AtMostOnce
            } else {
                Qos::AtLeastOnce
            },
            primary_host: cfg.mqtt.primary_host.clone(),
            host_online: cfg.mqtt.primary_host.is_none(),
            node,
            census_at: None,
            births_pending: false,
            commands: Vec::new(),
            bd_seq_path,
            summary: BridgeSummary::default(),
            refused_logged: 0,
        })
    }

    /// A device's newest estimate and status, and every alarm event, into the session (and the
    /// alarm transitions into the spool, in order).
    fn take_inputs(&mut self, d: usize, ports: &Ports) {
        let mut newest: Option<StiffnessEstimate> = None;
        while let Ok(Some(e)) = ports.estimates.receive() {
            if e.version == STIFFNESS_ESTIMATE_VERSION && e.t_s.is_finite() {
                self.summary.estimates += 1;
                newest = Some(*e);
            } else {
                self.refused(format!("an estimate of layout version {}", e.version));
            }
        }
        if let Some(e) = newest {
            let ms = self.devices[d].clock.unix_ms(e.t_s);
            self.session.update(d, &stamped(metrics::estimate_values(&e), ms));
        }
        while let Ok(Some(a)) = ports.alarms.receive() {
            match from_event(&a) {
                Ok(t) => self.take_transition(d, &t),
                Err(e) => self.refused(format!("an alarm event: {e}")),
            }
        }
        let mut stale = None;
        while let Ok(Some(s)) = ports.status.receive() {
            if s.version == STREAM_STATUS_VERSION {
                stale = Some(s.health & health::STREAM_STALE != 0 && s.ended == 0);
            } else {
                self.refused(format!("a stream status of layout version {}", s.version));
            }
        }
        if let Some(stale) = stale {
            self.session
                .update(d, &stamped(metrics::status_values(stale), wall_ms()));
        }
    }

    /// An alarm transition from the wire into the spool, after those the journal holds and the
    /// wire skipped; one already taken (from the journal) is not taken again.
    fn take_transition(&mut self, d: usize, t: &Transition) {
        let dev = &mut self.devices[d];
        let skipped = match dev.follower.take(t) {
            Ok(Some(skipped)) => skipped,
            Ok(None) => return,
            Err(e) => {
                tracing::error!(device = %dev.name, error = %e, seq = t.seq, "a transition was skipped on the wire and the journal cannot be read: it is not sent");
                Vec::new()
            }
        };
        if !skipped.is_empty() {
            tracing::warn!(
                device = %dev.name,
                transitions = skipped.len(),
                "alarm events missed on the wire: taken from the journal"
            );
        }
        for j in &skipped {
            self.spool
                .put_transition(&dev.name, j.seq, stamped(metrics::alarm_values(j), j.unix_ms));
        }
        self.summary.alarm_events += 1;
        let samples = stamped(metrics::alarm_values(t), dev.clock.unix_ms(t.t_s));
        self.session.update(d, &samples);
        self.session.mark_sent(d, &samples, wall_ms());
        self.spool.put_transition(&dev.name, t.seq, samples);
        // Marked only now that the spool has it on disk (a kill before this finds it there).
        dev.follower.taken(t.seq);
    }

    fn refused(&mut self, what: String) {
        self.summary.refused_inputs += 1;
        self.refused_logged += 1;
        if self.refused_logged.is_power_of_two() {
            tracing::warn!(refused = self.summary.refused_inputs, "not published: {what}");
        }
    }

    /// `Health/Restarts/<process>` per device: a screen's pipeline node that came back with
    /// another pid.
    fn watch_restarts(&mut self, settings: &IpcSettings) {
        if self.census_at.is_some_and(|t| t.elapsed() < CENSUS_EVERY) {
            return;
        }
        self.census_at = Some(Instant::now());
        let Ok((alive, _)) = ipc::node_census(settings) else {
            return;
        };
        for (d, dev) in self.devices.iter_mut().enumerate() {
            let node_names = [
                ipc::node_names::PRODUCER,
                ipc::node_names::ESTIMATOR,
                ipc::node_names::ALARM,
            ]
            .map(|role| ipc::node_names::of_screen(role, &dev.name));
            let mut samples = Vec::new();
            for (i, name) in node_names.iter().enumerate() {
                let Some(pid) = alive.iter().find(|n| n.name == *name).and_then(|n| n.pid) else {
                    continue;
                };
                if dev.restarts.pids[i].is_some_and(|p| p != pid) {
                    dev.restarts.restarts[i] += 1;
                }
                samples.push(Sample {
                    name: names::restarts(PROCESSES[i]),
                    unix_ms: wall_ms(),
                    value: Value::UInt64(dev.restarts.restarts[i]),
                });
                dev.restarts.pids[i] = Some(pid);
            }
            self.session.update(d, &samples);
        }
    }

    /// Connection events; connects when it is time to.
    fn drive_link(&mut self) {
        let events: Vec<LinkEvent> = match &self.state {
            LinkState::Down { retry_at } => {
                if Instant::now() >= *retry_at {
                    self.connect();
                }
                return;
            }
            LinkState::Connecting(link) | LinkState::Online { link, .. } => link.events().try_iter().collect(),
        };
        for event in events {
            self.on_link_event(event);
        }
    }

    fn connect(&mut self) {
        // The next connection's bdSeq survives a restart of the bridge, so a host never sees a
        // birth that repeats the last one.
        let _ = std::fs::write(&self.bd_seq_path, format!("{}\n", (self.session.bd_seq() + 1) % 256));
        let will = self.session.death(wall_ms());
        self.summary.connections += 1;
        self.in_flight = InFlight::default();
        self.state = LinkState::Connecting(Link::open(&self.link_settings, Some(&will)));
    }

    fn on_link_event(&mut self, event: LinkEvent) {
        match event {
            LinkEvent::Connected => {
                let LinkState::Connecting(link) = &self.state else {
                    return;
                };
                tracing::info!(bd_seq = self.session.bd_seq(), "connected to the broker");
                self.backoff = self.backoff_min;
                for filter in self.node.command_filters() {
                    link.subscribe(&filter);
                }
                if let Some(h) = &self.primary_host {
                    link.subscribe(&host_state_topic(h));
                }
                self.go_online();
            }
            LinkEvent::Sent(_) | LinkEvent::Acked(_) => self.confirm(&event),
            LinkEvent::Message { topic, payload } => self.on_message(&topic, &payload),
            LinkEvent::Down { reason, refused } => {
                let wait = self.backoff;
                if refused {
                    tracing::error!(retry_in_s = wait.as_secs_f64(), "{reason}");
                } else {
                    tracing::warn!(retry_in_s = wait.as_secs_f64(), %reason, "broker connection lost: data are kept in the spool");
                }
                self.backoff = (self.backoff * 2).min(self.backoff_max);
                self.in_flight = InFlight::default();
                self.session.next_connection();
                self.state = LinkState::Down {
                    retry_at: Instant::now() + wait,
                };
            }
        }
    }

    /// Which spool record a publish carried, and the broker's acknowledgement of it.
    fn confirm(&mut self, event: &LinkEvent) {
        match *event {
            LinkEvent::Sent(packet) => match self.in_flight.handed.pop_front() {
                Some(Some(id)) if packet != 0 => {
                    self.in_flight.by_packet.insert(packet, id);
                }
                // QoS 0: written to the connection is all there is.
                Some(Some(id)) => self.delivered(id),
                _ => {}
            },
            LinkEvent::Acked(packet) => {
                if let Some(id) = self.in_flight.by_packet.remove(&packet) {
                    self.delivered(id);
                }
            }
            _ => {}
        }
    }

    fn delivered(&mut self, id: u64) {
        self.spool.done(id);
        self.in_flight.records.remove(&id);
    }

    /// Births (if the primary host, when configured, is online), then data flow.
    fn go_online(&mut self) {
        if !self.host_online {
            return;
        }
        let state = std::mem::replace(
            &mut self.state,
            LinkState::Down {
                retry_at: Instant::now(),
            },
        );
        let link = match state {
            LinkState::Connecting(link) | LinkState::Online { link, .. } => link,
            down => {
                self.state = down;
                return;
            }
        };
        self.birth(&link);
        self.state = LinkState::Online {
            link,
            live_from: self.spool.next_id(),
        };
    }

    fn birth(&mut self, link: &Link) {
        for m in self.session.births(wall_ms()) {
            if link.publish(m) {
                self.in_flight.handed.push_back(None);
            } else {
                // The connection's queue is full: the births are sent again, whole, next turn
                // (a partial birth would leave a device undeclared; the NBIRTH starts seq over).
                self.births_pending = true;
                return;
            }
        }
        self.births_pending = false;
        self.summary.births += 1;
    }

    fn on_message(&mut self, topic: &str, payload: &[u8]) {
        if let Some(h) = &self.primary_host
            && topic == host_state_topic(h)
        {
            let online = serde_json::from_slice::<serde_json::Value>(payload)
                .ok()
                .and_then(|v| v.get("online").and_then(|o| o.as_bool()))
                .unwrap_or(false);
            tracing::info!(host = %h, online, "primary host state");
            self.host_online = online;
            match (&self.state, online) {
                (LinkState::Connecting(_), true) => self.go_online(),
                (LinkState::Online { .. }, false) => {
                    // Data wait in the spool until the host is back; then births again.
                    if let LinkState::Online { link, .. } = std::mem::replace(
                        &mut self.state,
                        LinkState::Down {
                            retry_at: Instant::now(),
                        },
                    ) {
                        self.state = LinkState::Connecting(link);
                    }
                }
                _ => {}
            }
            return;
        }
        let Some(device) = self.node.parse_command(topic) else {
            return;
        };
        for c in self.session.command(device, payload) {
            match &c {
                HostCommand::Rebirth => {
                    tracing::info!("rebirth requested by a host");
                    self.rebirth();
                }
                HostCommand::Refused(why) => {
                    self.summary.refused_host_commands += 1;
                    tracing::warn!(%topic, "host command refused: {why}");
                }
                HostCommand::Alarm { .. } => self.commands.push(c),
            }
        }
    }

    fn rebirth(&mut self) {
        let state = std::mem::replace(
            &mut self.state,
            LinkState::Down {
                retry_at: Instant::now(),
            },
        );
        match state {
            LinkState::Online { link, live_from } => {
                self.birth(&link);
                self.state = LinkState::Online { link, live_from };
            }
            other => self.state = other,
        }
    }

    fn take_commands(&mut self) -> Vec<HostCommand> {
        std::mem::take(&mut self.commands)
    }

    /// What is due: births again if a new metric appeared, the spool's records in order (late
    /// ones flagged historical), and the metrics due by exception.
    fn publish(&mut self) {
        let now = wall_ms();
        if self.session.birth_is_stale() || self.births_pending {
            self.rebirth();
        }
        let due: Vec<Vec<Sample>> = (0..self.devices.len()).map(|d| self.session.due(d, now)).collect();
        let LinkState::Online { link, live_from } = &self.state else {
            for (d, samples) in due.into_iter().enumerate() {
                if !samples.is_empty() {
                    self.spool.put(&self.devices[d].name, false, samples);
                }
            }
            return;
        };
        let live_from = *live_from;
        let mut unknown = Vec::new();
        for record in self.spool.pending() {
            if self.in_flight.records.len() >= MAX_IN_FLIGHT {
                break;
            }
            if self.in_flight.records.contains(&record.id) {
                continue;
            }
            let historical = record.id < live_from;
            let qos = if historical || record.alarm {
                self.alarm_qos
            } else {
                Qos::AtMostOnce
            };
            // A record from before an upgrade carries no device: the first (then the only) one.
            let device = match record.device.as_str() {
                // A single-screen bridge's spool: its one device (a plant's first screen need
                // not be that screen, so then it is not guessed).
                "" if self.devices.len() == 1 => Some(0),
                name => self.session.device_index(name),
            };
            let Some(device) = device else {
                // The plant file no longer has that screen: no birth declares it, so it cannot
                // be published. Said, and let go of.
                tracing::error!(device = %record.device, id = record.id, alarm = record.alarm,
                    "a spooled record of a device this node no longer has: not sent");
                unknown.push(record.id);
                continue;
            };
            let m = self.session.device_data(device, &record.samples, historical, now, qos);
            if !link.publish(m) {
                // Not handed over: its seq goes to the next message (a host sees no gap).
                self.session.unsent();
                break;
            }
            self.in_flight.handed.push_back(Some(record.id));
            self.in_flight.records.insert(record.id);
            self.summary.data_messages += 1;
            self.summary.historical_messages += u64::from(historical);
        }
        for (d, samples) in due.into_iter().enumerate() {
            if samples.is_empty() {
                continue;
            }
            let m = self.session.device_data(d, &samples, false, now, Qos::AtMostOnce);
            if link.publish(m) {
                self.in_flight.handed.push_back(None);
                self.summary.data_messages += 1;
            } else {
                // The connection's queue is full: they wait in the spool, sent in order later.
                self.session.unsent();
                self.spool.put(&self.devices[d].name, false, samples);
            }
        }
        for id in unknown {
            self.summary.refused_inputs += 1;
            self.spool.done(id);
        }
    }

    /// A clean end: an NDEATH of our own, then DISCONNECT, after what is in flight was
    /// acknowledged (up to a second).
    fn stop(&mut self) {
        let link = match std::mem::replace(
            &mut self.state,
            LinkState::Down {
                retry_at: Instant::now(),
            },
        ) {
            LinkState::Online { link, .. } | LinkState::Connecting(link) => link,
            LinkState::Down { .. } => return,
        };
        let deadline = Instant::now() + Duration::from_secs(1);
        while !(self.in_flight.by_packet.is_empty() && self.in_flight.handed.iter().all(Option::is_none))
            && Instant::now() < deadline
        {
            match link.events().recv_timeout(Duration::from_millis(20)) {
                Ok(LinkEvent::Down { .. }) => return,
                Ok(e) => self.confirm(&e),
                Err(_) => {}
            }
        }
        link.publish(self.session.death(wall_ms()));
        std::thread::sleep(Duration::from_millis(100));
        link.disconnect();
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A screen's alarm sources, as its alarm process has them.
fn alarm_sources(screen: &ScreenParams) -> Vec<String> {
    AlarmCore::new(screen, AlarmConfig::default())
        .snapshot()
        .into_iter()
        .map(|a| a.source)
        .collect()
}

fn stamped(values: Vec<(String, Value)>, unix_ms: u64) -> Vec<Sample> {
    values
        .into_iter()
        .map(|(name, value)| Sample { name, unix_ms, value })
        .collect()
}
