//! The alarm process: estimates, stream status and process liveness in, journalled and
//! published alarm events out, operator commands answered.
//!
//! Order of every state change: append to the journal and fsync, then publish. A crash between
//! the two loses nothing: the event is in the journal and the restarted process resumes from it.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::prelude::*;
use springwatch_model::ScreenParams;
use springwatch_wire::UnknownCode;
use springwatch_wire::alarm::{
    ALARM_EVENT_VERSION, AlarmEvent, CommandReply, OPERATOR_COMMAND_VERSION, OperatorAction, OperatorCommand, TEXT_LEN,
    flags as alarm_flags, get_str, put_str,
};
use springwatch_wire::clock::monotonic_ns;
use springwatch_wire::estimate::StiffnessEstimate;
use springwatch_wire::ipc::{
    self, CommandServer, CommandService, Delivery, EventService, IoxResultExt, IpcError, IpcNode, IpcSettings,
    Listener, Notifier, PubSubService, Publisher, QueueBound, ServiceNames, Subscriber,
};
use springwatch_wire::latency::LatencyHistogram;
use springwatch_wire::status::StreamStatus;
use springwatch_wire::wake::{Pacer, WakeCounts, WakeMode, WakeSettings, wait_for_input};
use springwatch_wire::watchdog::Watchdog;

use crate::config::AlarmConfig;
use crate::core::{AlarmCore, Command, Now, Transition};
use crate::journal::{Journal, JournalError};

#[derive(Debug, Clone)]
pub struct AlarmProcessConfig {
    pub screen: ScreenParams,
    pub alarm: AlarmConfig,
    pub ipc: IpcSettings,
    pub journal: PathBuf,
    /// How often process liveness is looked at and dead nodes cleaned up.
    pub liveness_every: Duration,
    /// Write the latency histograms (estimate hop, processing, frame-to-decision) here at exit.
    pub latency_json: Option<PathBuf>,
    /// How the process waits for estimates (`[wake]`).
    pub wake: WakeSettings,
    /// Lockstep with a producer at max speed: estimates through a buffer this deep
    /// (springwatch_wire::ipc::QueueBound; none: real time).
    pub queue_bound: Option<QueueBound>,
}

#[derive(Debug, thiserror::Error)]
pub enum AlarmProcessError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Journal(#[from] JournalError),
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AlarmSummary {
    pub estimates: u64,
    pub events: u64,
    pub restored: u64,
    pub commands: u64,
    /// Commands refused for an action code no action has (each logged).
    pub refused_commands: u64,
    /// Estimates refused for a phase code no phase has (each logged).
    pub refused_estimates: u64,
    /// Stream statuses refused for an unknown layout version.
    pub refused_statuses: u64,
    /// Journal appends that failed (each event was still published, and kept to be written).
    pub journal_failures: u64,
    /// Events never written to the journal by the end (the disk never allowed it).
    pub unjournalled: u64,
}

/// The default journal of a run (no root-only path): the user's state directory.
pub fn default_journal(prefix: &str, screen: &str) -> PathBuf {
    let base = std::env::var_os("XDG_STATE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))
        .unwrap_or_else(std::env::temp_dir);
    base.join("springwatch").join(format!("{prefix}-{screen}-alarms.jsonl"))
}

pub fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// The wire form of a transition: the enums become their codes here.
pub fn to_event(t: &Transition, out: &mut AlarmEvent) {
    out.version = ALARM_EVENT_VERSION;
    out.kind = t.kind.into();
    out.seq = t.seq;
    out.state = t.state.into();
    out.previous_state = t.previous_state.into();
    out.priority = t.priority.into();
    out.action = t.action.into();
    put_str(&mut out.source, &t.source);
    put_str(&mut out.operator, &t.operator);
    put_str(&mut out.message, &t.message);
    out.loss = t.loss;
    out.loss_sigma = t.loss_sigma;
    out.loss_bound = t.loss_bound;
    out.first_crossed_s = t.first_crossed_s;
    out.first_crossed_unix_ms = t.first_crossed_unix_ms;
    out.t_s = t.t_s;
    out.unix_ms = t.unix_ms;
    out.shelved_until_unix_ms = t.shelved_until_unix_ms;
    put_str(&mut out.opinion, &t.opinion);
    out.opinion_agrees = t.opinion_agrees as u32;
    out.flags =
        if t.active { alarm_flags::ACTIVE } else { 0 } | if t.acknowledged { alarm_flags::ACKNOWLEDGED } else { 0 };
    out.input_seq = t.input_seq;
}

/// A transition from its wire form (what a listener rebuilds the journal's record from); an
/// event of another version or with a code this build does not know is an error naming it.
pub fn from_event(e: &AlarmEvent) -> Result<Transition, EventError> {
    if e.version != ALARM_EVENT_VERSION {
        return Err(EventError::Version(e.version));
    }
    Ok(Transition {
        seq: e.seq,
        kind: e.kind.try_into()?,
        source: get_str(&e.source),
        state: e.state.try_into()?,
        previous_state: e.previous_state.try_into()?,
        priority: e.priority.try_into()?,
        action: e.action.try_into()?,
        operator: get_str(&e.operator),
        message: get_str(&e.message),
        loss: e.loss,
        loss_sigma: e.loss_sigma,
        loss_bound: e.loss_bound,
        first_crossed_s: e.first_crossed_s,
        first_crossed_unix_ms: e.first_crossed_unix_ms,
        t_s: e.t_s,
        unix_ms: e.unix_ms,
        shelved_until_unix_ms: e.shelved_until_unix_ms,
        opinion: get_str(&e.opinion),
        opinion_agrees: e.opinion_agrees != 0,
        active: e.flags & alarm_flags::ACTIVE != 0,
        acknowledged: e.flags & alarm_flags::ACKNOWLEDGED != 0,
        input_seq: e.input_seq,
    })
}

/// Why an alarm event could not be read.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum EventError {
    #[error("alarm event version {0} not understood")]
    Version(u32),
    #[error(transparent)]
    Code(#[from] UnknownCode),
}

/// The alarm process's services and ports. Fields are in the reverse order of opening, so they
/// drop (in declaration order) as the process's locals always did: ports before their services,
/// the node last.
struct Ports {
    server: CommandServer,
    _commands: CommandService,
    alarm_notifier: Notifier,
    _alarms_ready: EventService,
    alarm_pub: Publisher<AlarmEvent>,
    _alarms: PubSubService<AlarmEvent>,
    status: Subscriber<StreamStatus>,
    _status: PubSubService<StreamStatus>,
    listener: Listener,
    _estimates_ready: EventService,
    estimates: Subscriber<StiffnessEstimate>,
    _estimates: PubSubService<StiffnessEstimate>,
    node: IpcNode,
}

impl Ports {
    fn open(cfg: &AlarmProcessConfig) -> Result<Ports, IpcError> {
        let names = ServiceNames::new(&cfg.screen.name);
        let node = cfg
            .ipc
            .node(&ipc::node_names::of_screen(ipc::node_names::ALARM, &cfg.screen.name))?;
        let estimates_service = ipc::pubsub::<StiffnessEstimate>(&node, &names.estimates()?)?;
        let buffer = cfg.queue_bound.map_or(ipc::SUBSCRIBER_BUFFER, QueueBound::inputs);
        let estimates = ipc::subscriber_with_buffer(&estimates_service, "create estimate subscriber", buffer)?;
        let estimates_ready = ipc::event(&node, &names.estimates_ready()?)?;
        let listener = ipc::listener(&estimates_ready, "create listener")?;
        let status_service = ipc::pubsub::<StreamStatus>(&node, &names.status()?)?;
        let status = ipc::subscriber(&status_service, "create status subscriber")?;
        let alarms = ipc::pubsub::<AlarmEvent>(&node, &names.alarms()?)?;
        let alarm_pub = ipc::publisher(&alarms, Delivery::RealTime)?;
        let alarms_ready = ipc::event(&node, &names.alarms_ready()?)?;
        let alarm_notifier = ipc::notifier(&alarms_ready, "create notifier")?;
        let commands = ipc::command_service(&node, &names)?;
        let server = ipc::command_server(&commands)?;
        Ok(Ports {
            server,
            _commands: commands,
            alarm_notifier,
            _alarms_ready: alarms_ready,
            alarm_pub,
            _alarms: alarms,
            status,
            _status: status_service,
            listener,
            _estimates_ready: estimates_ready,
            estimates,
            _estimates: estimates_service,
            node,
        })
    }
}

/// The `--latency-json` file (read by `springwatch bench latency`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlarmLatencyFile {
    pub alarm_processing: springwatch_wire::latency::LatencySummary,
    pub end_to_end: springwatch_wire::latency::LatencySummary,
    pub estimates_received: u64,
    pub estimator_to_alarm: springwatch_wire::latency::LatencySummary,
    pub pipeline_processing: springwatch_wire::latency::LatencySummary,
    pub wake: WakeCounts,
    /// Estimates taken back to back per look.
    pub estimates_per_look: springwatch_wire::latency::InputsPerLook,
}

/// The latency histograms the process writes at exit.
struct Latencies {
    hop: LatencyHistogram,
    processing: LatencyHistogram,
    end_to_end: LatencyHistogram,
    /// Per decision: the estimator's processing of the frame that completed the estimate plus
    /// ours — the pipeline's own compute, without the estimator's averaging window or transport.
    pipeline_processing: LatencyHistogram,
    /// How the estimates were met.
    wake: WakeCounts,
    /// Estimates taken back to back per look (1: the alarm process kept up).
    queue: LatencyHistogram,
}

impl Latencies {
    fn new() -> Latencies {
        Latencies {
            hop: LatencyHistogram::new(),
            processing: LatencyHistogram::new(),
            end_to_end: LatencyHistogram::new(),
            pipeline_processing: LatencyHistogram::new(),
            wake: WakeCounts::default(),
            queue: LatencyHistogram::new(),
        }
    }

    /// The decision on `e` is made: its hop, our processing, and the way from the newest frame
    /// it used to here.
    fn record(&mut self, e: &StiffnessEstimate, received_ns: u64, decided_ns: u64) {
        self.hop.record(received_ns.saturating_sub(e.publish_ns));
        self.processing.record(decided_ns.saturating_sub(received_ns));
        self.end_to_end.record(decided_ns.saturating_sub(e.input_publish_ns));
        self.pipeline_processing
            .record(e.processing_ns.saturating_add(decided_ns.saturating_sub(received_ns)));
    }

    fn write(&self, path: &std::path::Path, estimates: u64) {
        let file = AlarmLatencyFile {
            alarm_processing: self.processing.summary(),
            end_to_end: self.end_to_end.summary(),
            estimates_received: estimates,
            estimator_to_alarm: self.hop.summary(),
            pipeline_processing: self.pipeline_processing.summary(),
            wake: self.wake,
            estimates_per_look: self.queue.inputs_per_look(),
        };
        // Through a `Value`, whose keys are sorted at every level: the same text as before.
        let written = serde_json::to_value(file)
            .map_err(std::io::Error::other)
            .and_then(|j| std::fs::write(path, j.to_string()));
        if let Err(e) = written {
            tracing::warn!(path = %path.display(), error = %e, "cannot write the latency summary");
        }
    }
}

/// The estimate a batch of transitions was decided on: its publish time, when we received it,
/// and when we started on it.
type Input = (u64, u64, Instant);

/// What the process loop works on besides its ports.
struct Shell {
    journal: Journal,
    core: AlarmCore,
    summary: AlarmSummary,
    latencies: Latencies,
    /// The event being published (boxed once, reused).
    event: Box<AlarmEvent>,
    mono0: Instant,
    /// Stream time of the newest estimate.
    stream_s: f64,
    /// Events published but not yet journalled (the journal failed), oldest first: written,
    /// in order, as soon as the journal takes them again.
    unjournalled: std::collections::VecDeque<Transition>,
    last_journal_retry: Instant,
    /// The replies to the most recent commands, by request: the operator CLI resends a command
    /// until it hears back, and a resend gets the first answer instead of being applied again.
    answered: std::collections::VecDeque<(RequestKey, CommandReply)>,
    /// The processes last seen running as the producer and the estimator (logged on change).
    peer_pids: (Vec<u32>, Vec<u32>),
    /// When the node list was last read.
    last_census: Option<Instant>,
}

/// What identifies one operator request: its sender's id, and who sent what (a second
/// sender that happened on the same id is not taken for a resend).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct RequestKey {
    request_id: u64,
    action: u32,
    source: [u8; 32],
    operator: [u8; 32],
}

impl RequestKey {
    fn of(c: &OperatorCommand) -> RequestKey {
        RequestKey {
            request_id: c.request_id,
            action: c.action,
            source: c.source,
            operator: c.operator,
        }
    }
}

/// Requests whose replies are remembered (resends come within the CLI's timeout).
const ANSWERED_REQUESTS: usize = 64;

/// The node list is read at least this often (a peer restarted under another pid, or one whose
/// node left before its process did); in between, the peers' processes are looked at only.
const CENSUS_EVERY: Duration = Duration::from_secs(1);

impl Shell {
    fn new(journal: Journal, core: AlarmCore, summary: AlarmSummary) -> Shell {
        Shell {
            journal,
            core,
            summary,
            latencies: Latencies::new(),
            event: Box::new(AlarmEvent::zeroed()),
            mono0: Instant::now(),
            stream_s: 0.0,
            unjournalled: std::collections::VecDeque::new(),
            last_journal_retry: Instant::now(),
            answered: std::collections::VecDeque::with_capacity(ANSWERED_REQUESTS),
            peer_pids: (Vec::new(), Vec::new()),
            last_census: None,
        }
    }

    fn now(&self) -> Now {
        Now {
            stream_s: self.stream_s,
            unix_ms: unix_ms(),
            mono_s: self.mono0.elapsed().as_secs_f64(),
        }
    }

    /// Decides on every estimate waiting; returns the last one's input times. The pacer learns
    /// their period from their arrivals; `spun`: the wait before was a busy-poll.
    fn receive_estimates(&mut self, ports: &Ports, pacer: &mut Pacer, spun: bool) -> Result<Option<Input>, IpcError> {
        let mut input = None;
        let mut taken = 0u64;
        while let Some(e) = ports.estimates.receive().iox("receive estimate")? {
            taken += 1;
            let received = monotonic_ns();
            pacer.on_arrival(e.publish_ns, received);
            if taken == 1 {
                self.latencies.wake.met(spun);
            }
            let t0 = Instant::now();
            // The stream clock follows only estimates the core can read (a refused one's time
            // may be anything).
            if e.version == springwatch_wire::estimate::STIFFNESS_ESTIMATE_VERSION && e.t_s.is_finite() {
                self.stream_s = e.t_s;
            }
            self.core.on_estimate(&e, self.now());
            self.summary.estimates += 1;
            let decided = monotonic_ns();
            if self.summary.estimates > 5 {
                self.latencies.record(&e, received, decided);
            }
            input = Some((e.publish_ns, received, t0));
        }
        if taken > 0 && self.summary.estimates > 5 {
            self.latencies.queue.record(taken);
        }
        self.summary.refused_estimates = self.core.refused_estimates();
        self.summary.refused_statuses = self.core.refused_statuses();
        Ok(input)
    }

    fn receive_status(&mut self, ports: &Ports) -> Result<(), IpcError> {
        while let Some(s) = ports.status.receive().iox("receive status")? {
            self.core.on_status(&s, self.now());
        }
        Ok(())
    }

    /// Looks which peers are alive. Between censuses ([`CENSUS_EVERY`]) only the pids the last
    /// one found are looked at in `/proc`: on a plant PC every screen's alarm process listing
    /// every node ten times a second would cost in the square of the screens. A census cleans
    /// up dead nodes first, so that a killed peer shows as gone at once.
    fn check_liveness(&mut self, ports: &Ports, settings: &IpcSettings, screen: &str) -> Result<(), IpcError> {
        // Between censuses the last one stands, unless a peer it found has gone since (a death
        // is news at once). A peer it did not find (an external publisher, a producer that
        // finished) is looked for again at the next census.
        let still = |pids: &[u32]| pids.iter().all(|&p| ipc::process_exists(p));
        let census_due = self.last_census.is_none_or(|t| t.elapsed() >= CENSUS_EVERY);
        if !census_due && still(&self.peer_pids.0) && still(&self.peer_pids.1) {
            let (producer, estimator) = (!self.peer_pids.0.is_empty(), !self.peer_pids.1.is_empty());
            self.core.on_liveness(producer, estimator, self.now());
            return Ok(());
        }
        self.last_census = Some(Instant::now());
        let _ = ports.node.try_cleanup_dead_nodes();
        let Ok((alive, _dead)) = ipc::node_census(settings) else {
            return Ok(());
        };
        // Only this screen's peers: other screens of the plant PC share the prefix.
        let pids = |role: &str| -> Vec<u32> {
            let name = ipc::node_names::of_screen(role, screen);
            let mut p: Vec<u32> = alive
                .iter()
                .filter(|n| n.name == name)
                .map(|n| n.pid.unwrap_or(0))
                .collect();
            p.sort_unstable();
            p.dedup();
            p
        };
        let (producer, estimator) = (pids(ipc::node_names::PRODUCER), pids(ipc::node_names::ESTIMATOR));
        for (role, now, before) in [
            ("producer", &producer, &mut self.peer_pids.0),
            ("estimator", &estimator, &mut self.peer_pids.1),
        ] {
            if now != before {
                if now.len() > 1 {
                    tracing::warn!(role, pids = ?now, "more than one process runs as the {role} on this prefix");
                } else {
                    tracing::info!(role, pids = ?now, "{role} process");
                }
                *before = now.clone();
            }
        }
        // A peer that ended its stream publishes the end before it leaves: what came since
        // this turn's look at the status is taken first, so an orderly end is not a death.
        self.receive_status(ports)?;
        self.core
            .on_liveness(!producer.is_empty(), !estimator.is_empty(), self.now());
        Ok(())
    }

    /// Answers every operator command waiting; each one's event is journalled and published
    /// before its reply is sent.
    fn serve_commands(&mut self, ports: &Ports) -> Result<(), AlarmProcessError> {
        while let Some(req) = ports.server.receive().iox("receive command")? {
            self.summary.commands += 1;
            let reply = self.answer(req.payload());
            self.publish(ports, None)?;
            let _ = req.send_copy(reply);
        }
        Ok(())
    }

    /// The reply to one command; one with an unknown action code is refused (logged and
    /// counted), never guessed.
    fn answer(&mut self, c: &OperatorCommand) -> CommandReply {
        let key = RequestKey::of(c);
        if let Some((_, reply)) = self.answered.iter().find(|(k, _)| *k == key) {
            // A resend of a request already answered: the same answer, applied once.
            return *reply;
        }
        let reply = self.answer_once(c);
        if self.answered.len() == ANSWERED_REQUESTS {
            self.answered.pop_front();
        }
        self.answered.push_back((key, reply));
        reply
    }

    fn answer_once(&mut self, c: &OperatorCommand) -> CommandReply {
        let mut reply = CommandReply {
            version: OPERATOR_COMMAND_VERSION,
            ok: 0,
            state: 0,
            _pad: 0,
            request_id: c.request_id,
            message: [0; TEXT_LEN],
        };
        let cmd = match command_from(c) {
            Ok(cmd) => cmd,
            Err(refusal) => {
                if !matches!(refusal, Refusal::Version(_)) {
                    self.summary.refused_commands += 1;
                    tracing::warn!(error = %refusal, source = ?get_str(&c.source), "operator command refused");
                }
                put_str(&mut reply.message, &refusal.to_string());
                return reply;
            }
        };
        match self.core.command(&cmd, self.now()) {
            Ok(state) => {
                reply.ok = 1;
                reply.state = state.into();
                put_str(&mut reply.message, state.as_str());
            }
            Err(msg) => put_str(&mut reply.message, &msg),
        }
        reply
    }

    /// Journals (fsync) each new transition, then publishes it.
    fn publish(&mut self, ports: &Ports, input: Option<Input>) -> Result<(), AlarmProcessError> {
        self.catch_up_journal();
        for t in self.core.take_transitions() {
            // Journalled (fsync) before it is published; if the journal fails, published all
            // the same and kept to be written later, in order.
            if !self.unjournalled.is_empty() {
                self.unjournalled.push_back(t.clone());
            } else if let Err(error) = self.journal.append(&t) {
                self.summary.journal_failures += 1;
                tracing::error!(%error, seq = t.seq, "alarm journal cannot be written: events are kept in memory and published");
                self.unjournalled.push_back(t.clone());
            }
            to_event(&t, &mut self.event);
            if let Some((pub_ns, recv_ns, t0)) = input {
                self.event.input_publish_ns = pub_ns;
                self.event.input_receive_ns = recv_ns;
                self.event.processing_ns = t0.elapsed().as_nanos() as u64;
            }
            self.event.publish_ns = monotonic_ns();
            let _ = ports.alarm_pub.send_copy(*self.event);
            let _ = ports.alarm_notifier.notify();
            self.summary.events += 1;
        }
        // The `journal` health alarm follows the backlog (its own event goes out next time).
        let failing = !self.unjournalled.is_empty();
        let now = self.now();
        self.core.journal_condition(failing, now);
        self.summary.unjournalled = self.unjournalled.len() as u64;
        Ok(())
    }

    /// Writes what the journal missed, in order, while it takes it (tried once a second).
    fn catch_up_journal(&mut self) {
        if self.unjournalled.is_empty() || self.last_journal_retry.elapsed() < Duration::from_secs(1) {
            return;
        }
        self.last_journal_retry = Instant::now();
        while let Some(t) = self.unjournalled.front() {
            match self.journal.append(t) {
                Ok(()) => {
                    self.unjournalled.pop_front();
                }
                Err(_) => {
                    self.summary.journal_failures += 1;
                    break;
                }
            }
        }
    }
}

/// Why a command request was not passed to the core (the reply's message).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
enum Refusal {
    #[error("command version {0} not understood")]
    Version(u32),
    /// Without an id a resend could not be told from a new request.
    #[error("command without a request id")]
    NoRequestId,
    /// The text the operator has always seen for a code no action has.
    #[error("unknown command code {}", .0.code)]
    Action(UnknownCode),
    /// Control characters would reach the journal and every terminal that lists it.
    #[error("{0} name holds control characters")]
    ControlCharacters(&'static str),
    /// A duration that is not a number of seconds up to a year.
    #[error("duration {0} s is not a number of seconds up to a year")]
    Duration(f64),
}

/// The core's command from a request: the action code is converted here, once.
fn command_from(c: &OperatorCommand) -> Result<Command, Refusal> {
    if c.version != OPERATOR_COMMAND_VERSION {
        return Err(Refusal::Version(c.version));
    }
    if c.request_id == 0 {
        return Err(Refusal::NoRequestId);
    }
    let action = OperatorAction::try_from(c.action).map_err(Refusal::Action)?;
    let (source, operator) = (get_str(&c.source), get_str(&c.operator));
    if source.chars().any(char::is_control) {
        return Err(Refusal::ControlCharacters("source"));
    }
    if operator.chars().any(char::is_control) {
        return Err(Refusal::ControlCharacters("operator"));
    }
    if !(c.duration_s.is_finite() && (0.0..=springwatch_wire::alarm::MAX_COMMAND_DURATION_S).contains(&c.duration_s)) {
        return Err(Refusal::Duration(c.duration_s));
    }
    Ok(Command {
        action,
        source,
        operator,
        duration_s: c.duration_s,
    })
}

pub fn run(cfg: AlarmProcessConfig, shutdown: &AtomicBool) -> Result<AlarmSummary, AlarmProcessError> {
    let ports = Ports::open(&cfg)?;
    let (journal, contents) = Journal::open(&cfg.journal)?;
    let mut core = AlarmCore::new(&cfg.screen, cfg.alarm);
    core.restore(&contents.entries);
    let summary = AlarmSummary {
        restored: contents.entries.len() as u64,
        ..Default::default()
    };
    tracing::info!(
        journal = %cfg.journal.display(),
        restored = summary.restored,
        next_seq = core.next_seq(),
        "alarm process started"
    );
    let mut shell = Shell::new(journal, core, summary);
    let mut last_liveness = Instant::now() - cfg.liveness_every;
    let waitset = ipc::waitset()?;
    let _guard = match cfg.wake.mode {
        WakeMode::Event | WakeMode::Predictive => {
            Some(waitset.attach_notification(&ports.listener).iox("attach listener")?)
        }
        WakeMode::BusyPoll => None,
    };
    let event_timeout = Duration::from_millis(50);
    let mut pacer = Pacer::new(&cfg.wake, event_timeout);
    let slack = cfg.wake.mode == WakeMode::Predictive && springwatch_wire::wake::tighten_timer_slack();
    tracing::info!(
        wake = cfg.wake.mode.as_str(),
        timer_slack_1us = slack,
        "waiting for estimates"
    );
    let mut watchdog = Watchdog::from_env();
    watchdog.ready();

    while !shutdown.load(Ordering::Relaxed) {
        watchdog.ping();
        let spun = wait_for_input(
            cfg.wake.mode,
            &pacer,
            event_timeout,
            // Interrupt (a signal) and timeouts both just return to the loop.
            |timeout| {
                let _ = waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout);
            },
            || ports.estimates.has_samples().unwrap_or(true),
            // No warm-up: its processing is ~15 µs at real time (docs/latency.md).
            || {},
            &mut shell.latencies.wake,
        );
        let _ = ports.listener.try_wait(|_| {});
        let input = shell.receive_estimates(&ports, &mut pacer, spun)?;
        shell.receive_status(&ports)?;
        if last_liveness.elapsed() >= cfg.liveness_every {
            last_liveness = Instant::now();
            shell.check_liveness(&ports, &cfg.ipc, &cfg.screen.name)?;
        }
        shell.core.tick(shell.now());
        shell.serve_commands(&ports)?;
        shell.publish(&ports, input)?;
    }
    watchdog.stopping();
    if let Some(path) = &cfg.latency_json {
        shell.latencies.write(path, shell.summary.estimates);
    }
    tracing::info!(
        events = shell.summary.events,
        estimates = shell.summary.estimates,
        refused_estimates = shell.summary.refused_estimates,
        refused_statuses = shell.summary.refused_statuses,
        refused_commands = shell.summary.refused_commands,
        "alarm process finished"
    );
    Ok(shell.summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(version: u32, action: u32) -> OperatorCommand {
        let mut c = OperatorCommand {
            version,
            action,
            source: [0; springwatch_wire::alarm::NAME_LEN],
            operator: [0; springwatch_wire::alarm::NAME_LEN],
            duration_s: 60.0,
            issued_unix_ms: 0,
            request_id: 7,
            reason: [0; 64],
        };
        put_str(&mut c.source, "k1y");
        put_str(&mut c.operator, "tester");
        c
    }

    /// The operator CLI resends a request until it hears back: the resends get the first
    /// answer, and the command is applied (and journalled) once (issue 14: one shelve was
    /// journalled four times, and an applied ack reported back as refused).
    #[test]
    fn a_resent_request_is_applied_once_and_answered_alike() {
        let dir = std::env::temp_dir().join(format!("sw-alarm-once-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (journal, _) = Journal::open(&dir.join("alarms.jsonl")).expect("journal");
        let core = AlarmCore::new(&springwatch_model::ScreenParams::slk3661w(), Default::default());
        let mut shell = Shell::new(journal, core, AlarmSummary::default());
        let mut shelve = request(OPERATOR_COMMAND_VERSION, springwatch_wire::alarm::action::SHELVE);
        shelve.request_id = 0x5eed;
        let first = shell.answer(&shelve);
        assert_eq!(first.ok, 1, "{}", get_str(&first.message));
        let applied = shell.core.take_transitions().count();
        for _ in 0..3 {
            let again = shell.answer(&shelve);
            assert_eq!(
                (again.ok, again.state, again.message),
                (first.ok, first.state, first.message)
            );
        }
        assert_eq!(
            shell.core.take_transitions().count(),
            0,
            "a resend is not applied again"
        );
        assert!(applied >= 1);
        // A new request (another id) is a new command, even the same one again.
        let mut unshelve = request(OPERATOR_COMMAND_VERSION, springwatch_wire::alarm::action::UNSHELVE);
        unshelve.request_id = shelve.request_id + 1;
        assert_eq!(shell.answer(&unshelve).ok, 1);
        assert!(shell.core.take_transitions().count() >= 1);
        drop(shell);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_event_reads_back_as_the_transition_it_was_made_from() {
        let t = Transition {
            seq: 12,
            kind: springwatch_wire::alarm::AlarmKind::Spring,
            source: "k1y".into(),
            state: springwatch_wire::alarm::AlarmState::Unacknowledged,
            previous_state: springwatch_wire::alarm::AlarmState::Normal,
            priority: springwatch_wire::alarm::Priority::Alarm,
            action: OperatorAction::Condition,
            operator: String::new(),
            message: "k1y lost 21 %".into(),
            loss: 0.21,
            loss_sigma: 0.01,
            loss_bound: 0.19,
            first_crossed_s: 30.5,
            first_crossed_unix_ms: 1_800_000_000_000,
            t_s: 32.0,
            unix_ms: 1_800_000_001_500,
            shelved_until_unix_ms: 0,
            opinion: "k1y".into(),
            opinion_agrees: true,
            active: true,
            acknowledged: false,
            input_seq: 99,
        };
        let mut e = AlarmEvent::zeroed();
        to_event(&t, &mut e);
        assert_eq!(from_event(&e), Ok(t.clone()));
        e.version = 1;
        assert_eq!(from_event(&e), Err(EventError::Version(1)));
        e.version = ALARM_EVENT_VERSION;
        e.state = 77;
        assert!(from_event(&e).is_err());
    }

    #[test]
    fn a_command_with_an_unknown_action_code_is_refused_naming_the_code() {
        let refusal = command_from(&request(OPERATOR_COMMAND_VERSION, 42)).expect_err("code 42");
        assert_eq!(
            refusal,
            Refusal::Action(UnknownCode {
                what: "action",
                code: 42
            })
        );
        assert_eq!(refusal.to_string(), "unknown command code 42");
        assert_eq!(
            command_from(&request(9, springwatch_wire::alarm::action::ACK)).map_err(|r| r.to_string()),
            Err("command version 9 not understood".to_string())
        );
        let mut c = request(OPERATOR_COMMAND_VERSION, springwatch_wire::alarm::action::ACK);
        c.request_id = 0;
        assert_eq!(command_from(&c), Err(Refusal::NoRequestId));
    }

    #[test]
    fn control_characters_and_unbounded_durations_are_refused() {
        let mut c = request(OPERATOR_COMMAND_VERSION, springwatch_wire::alarm::action::ACK);
        put_str(&mut c.source, "k1y\u{1b}[31m");
        assert_eq!(command_from(&c), Err(Refusal::ControlCharacters("source")));
        let mut c = request(OPERATOR_COMMAND_VERSION, springwatch_wire::alarm::action::ACK);
        put_str(&mut c.operator, "eve\r\n");
        assert_eq!(command_from(&c), Err(Refusal::ControlCharacters("operator")));
        for d in [f64::NAN, f64::INFINITY, -1.0, 1e300] {
            let mut c = request(OPERATOR_COMMAND_VERSION, springwatch_wire::alarm::action::SHELVE);
            c.duration_s = d;
            assert!(matches!(command_from(&c), Err(Refusal::Duration(_))), "{d}");
        }
    }

    #[test]
    fn a_known_command_reaches_the_core_as_its_enum() {
        let cmd = command_from(&request(
            OPERATOR_COMMAND_VERSION,
            springwatch_wire::alarm::action::SHELVE,
        ))
        .expect("shelve");
        assert_eq!(cmd.action, OperatorAction::Shelve);
        assert_eq!((cmd.source.as_str(), cmd.operator.as_str()), ("k1y", "tester"));
    }
}
