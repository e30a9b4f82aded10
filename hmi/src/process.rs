//! The HMI process: an ingest thread (iceoryx2 in, the HMI state, the operator actions out to
//! the alarm process) and the HTTP server on a small tokio runtime. Off every hot path: one
//! more subscriber of services that publish in real-time mode, taking the newest estimate.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use iceoryx2::pending_response::PendingResponse;
use iceoryx2::prelude::ipc as iox;
use springwatch_alarm::journal;
use springwatch_alarm::process::{from_event, unix_ms};
use springwatch_model::ScreenParams;
use springwatch_wire::alarm::{
    AlarmEvent, AlarmState, CommandReply, OPERATOR_COMMAND_VERSION, OperatorCommand, get_str, put_str,
};
use springwatch_wire::estimate::{STIFFNESS_ESTIMATE_VERSION, StiffnessEstimate};
use springwatch_wire::ipc::{
    self, CommandClient, CommandService, EventService, IpcError, IpcNode, IpcSettings, Listener, PubSubService,
    ServiceNames, Subscriber,
};
use springwatch_wire::watchdog::Watchdog;
use tokio::sync::broadcast;

use crate::auth::{Auth, UsersError};
use crate::history::{self, HistoryFile};
use crate::view::HmiState;
use crate::web::{ActionRequest, ScreenSlot, Shared, router};

/// One screen the HMI shows: a plant PC's HMI shows each of its screens.
#[derive(Debug, Clone)]
pub struct HmiScreen {
    pub screen: ScreenParams,
    /// The alarm journal: the alarms' states at start.
    pub journal: Option<PathBuf>,
    /// The trends' minutes, kept across restarts (none: in memory only).
    pub history_file: Option<PathBuf>,
}

#[derive(Debug, Clone)]
pub struct HmiConfig {
    /// The screens, in the picker's order (the first is shown when none is chosen).
    pub screens: Vec<HmiScreen>,
    pub ipc: IpcSettings,
    pub bind: SocketAddr,
    pub users: Option<PathBuf>,
    pub read_requires_login: bool,
    pub session_ttl: Duration,
    /// How long the minutes are kept, days.
    pub history_days: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum HmiError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Users(#[from] UsersError),
    #[error("alarm journal: {0}")]
    Journal(#[from] springwatch_alarm::journal::JournalError),
    #[error("cannot serve on {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
    #[error("HTTP server: {0}")]
    Server(std::io::Error),
}

/// Pushed to the pages at least this often (their staleness check needs a pulse).
const PUSH_EVERY: Duration = Duration::from_millis(500);
/// … and at most this often.
const PUSH_AT_MOST: Duration = Duration::from_millis(200);

pub fn run(cfg: HmiConfig, shutdown: Arc<AtomicBool>) -> Result<(), HmiError> {
    let auth = Auth::new(cfg.users.as_deref(), cfg.read_requires_login, cfg.session_ttl)?;
    let mut slots = Vec::new();
    let mut history_files = Vec::new();
    for s in &cfg.screens {
        let mut hmi = HmiState::new(&s.screen, cfg.history_days);
        history_files.push(open_history(s.history_file.as_deref(), &mut hmi));
        if let Some(path) = s.journal.as_ref().filter(|p| p.exists()) {
            for t in journal::last_per_source(&journal::read(path)?.entries) {
                hmi.on_transition(t.clone());
            }
        }
        let (updates, _) = broadcast::channel(16);
        slots.push(ScreenSlot {
            name: s.screen.name.clone(),
            hmi: Mutex::new(hmi),
            updates,
        });
    }
    let (actions, requests) = crossbeam::channel::bounded(64);
    let shared = Arc::new(Shared {
        screens: slots,
        auth,
        actions,
    });
    let server = crate::web::Server::bind(cfg.bind)?;
    tracing::info!(addr = %cfg.bind, "HMI serving");
    let ingest = {
        let (shared, shutdown, cfg) = (Arc::clone(&shared), Arc::clone(&shutdown), cfg.clone());
        std::thread::Builder::new()
            .name("hmi-ingest".into())
            .spawn(move || ingest(&cfg, &shared, &requests, history_files, &shutdown))
            .map_err(HmiError::Server)?
    };
    let served = server.serve_until(router(shared), &shutdown);
    shutdown.store(true, Ordering::Relaxed);
    let ingested = ingest
        .join()
        .map_err(|_| HmiError::Server(std::io::Error::other("the ingest thread panicked")))?;
    served?;
    ingested
}

/// An operator action sent, waiting for its answer.
struct Pending {
    command: OperatorCommand,
    response: Option<PendingResponse<iox::Service, OperatorCommand, (), CommandReply, ()>>,
    reply: tokio::sync::oneshot::Sender<Result<String, String>>,
    since: Instant,
    sent: Instant,
}

/// Reads the trends' minutes back and rewrites the file with those still kept. A file that
/// cannot be read or written is logged and shown on the page; the HMI runs on, its history in
/// memory only.
fn open_history(path: Option<&std::path::Path>, hmi: &mut HmiState) -> Option<HistoryFile> {
    let path = path?;
    match history::load(path) {
        Ok(loaded) => {
            if loaded.skipped_lines > 0 {
                tracing::warn!(path = %path.display(), skipped = loaded.skipped_lines,
                    "history file: lines that are not a trend point skipped (a torn last line after a power cut, or damage)");
            }
            hmi.restore_minutes(loaded.points);
        }
        Err(e) => {
            tracing::warn!(error = %e, "history file not read: the trends start empty");
            hmi.set_problem(Some(e.to_string()));
        }
    }
    match HistoryFile::rewrite(path, hmi.minutes()) {
        Ok(f) => Some(f),
        Err(e) => {
            tracing::warn!(error = %e, "history file not writable: the trends beyond the hour are kept in memory only");
            hmi.set_problem(Some(e.to_string()));
            None
        }
    }
}

/// One screen's ports. Fields drop in declaration order: ports, then services.
struct ScreenPorts {
    estimates: Subscriber<StiffnessEstimate>,
    alarms: Subscriber<AlarmEvent>,
    listener: Listener,
    client: CommandClient,
    _commands: CommandService,
    _ready: EventService,
    _alarms: PubSubService<AlarmEvent>,
    _estimates: PubSubService<StiffnessEstimate>,
}

impl ScreenPorts {
    fn open(node: &IpcNode, screen: &str) -> Result<ScreenPorts, HmiError> {
        let names = ServiceNames::new(screen);
        let estimates_service = ipc::pubsub::<StiffnessEstimate>(node, &names.estimates()?)?;
        let alarms_service = ipc::pubsub::<AlarmEvent>(node, &names.alarms()?)?;
        let ready = ipc::event(node, &names.estimates_ready()?)?;
        let commands = ipc::command_service(node, &names)?;
        Ok(ScreenPorts {
            estimates: ipc::subscriber(&estimates_service, "create estimate subscriber")?,
            alarms: ipc::subscriber(&alarms_service, "create alarm subscriber")?,
            listener: ipc::listener(&ready, "create listener")?,
            client: ipc::command_client(&commands)?,
            _commands: commands,
            _ready: ready,
            _alarms: alarms_service,
            _estimates: estimates_service,
        })
    }
}

/// What one screen's ingest keeps between turns.
struct ScreenIngest {
    ports: ScreenPorts,
    history_file: Option<HistoryFile>,
    pending: Vec<Pending>,
    last_push: Instant,
    changed: bool,
    pushed_stale: bool,
}

fn ingest(
    cfg: &HmiConfig,
    shared: &Shared,
    requests: &crossbeam::channel::Receiver<ActionRequest>,
    history_files: Vec<Option<HistoryFile>>,
    shutdown: &AtomicBool,
) -> Result<(), HmiError> {
    let node = cfg.ipc.node(ipc::node_names::HMI)?;
    let mut screens = Vec::new();
    for (s, history_file) in cfg.screens.iter().zip(history_files) {
        screens.push(ScreenIngest {
            ports: ScreenPorts::open(&node, &s.screen.name)?,
            history_file,
            pending: Vec::new(),
            last_push: Instant::now() - PUSH_EVERY,
            changed: true,
            pushed_stale: true,
        });
    }
    let mut next_id = unix_ms() << 16;
    let mut watchdog = Watchdog::from_env();
    watchdog.ready();
    while !shutdown.load(Ordering::Relaxed) {
        // One screen: woken by its estimates. Several: each turn looks at all of them (the
        // estimates come at 2 Hz, the page needs no more than 5).
        match screens.as_slice() {
            [one] => {
                let _ = one.ports.listener.timed_wait(|_| {}, Duration::from_millis(50));
            }
            _ => std::thread::sleep(Duration::from_millis(25)),
        }
        for (i, screen) in screens.iter_mut().enumerate() {
            // The events only wake; what counts is in the subscribers.
            let _ = screen.ports.listener.try_wait(|_| {});
            take_inputs(screen, &shared.screens[i]);
        }
        while let Ok(r) = requests.try_recv() {
            next_id += 1;
            match screens.get_mut(r.screen) {
                Some(s) => send_action(&s.ports.client, r, next_id, &mut s.pending),
                None => {
                    let _ = r.reply.send(Err("no such screen on this HMI".into()));
                }
            }
        }
        for (i, screen) in screens.iter_mut().enumerate() {
            answer_actions(&screen.ports.client, &mut screen.pending);
            push_if_due(screen, &shared.screens[i]);
        }
        watchdog.ping();
    }
    watchdog.stopping();
    Ok(())
}

/// The newest estimate and every alarm event into the screen's state; a closed minute to its
/// history file.
fn take_inputs(screen: &mut ScreenIngest, slot: &ScreenSlot) {
    let mut newest = None;
    while let Ok(Some(e)) = screen.ports.estimates.receive() {
        if e.version == STIFFNESS_ESTIMATE_VERSION && e.t_s.is_finite() {
            newest = Some(*e);
        }
    }
    let mut transitions = Vec::new();
    while let Ok(Some(a)) = screen.ports.alarms.receive() {
        match from_event(&a) {
            Ok(t) => transitions.push(t),
            Err(e) => tracing::warn!(screen = %slot.name, error = %e, "alarm event not understood: not shown"),
        }
    }
    if newest.is_none() && transitions.is_empty() {
        return;
    }
    let mut closed_minute = None;
    if let Ok(mut hmi) = slot.hmi.lock() {
        if let Some(e) = &newest {
            closed_minute = hmi.on_estimate(e, unix_ms());
        }
        for t in transitions {
            hmi.on_transition(t);
        }
    }
    if let (Some(m), Some(f)) = (closed_minute, screen.history_file.as_mut()) {
        // The file is written outside the lock: a slow disk never holds up a page.
        let problem = f.append(&m).err().map(|e| e.to_string());
        if let Some(p) = &problem {
            tracing::warn!(screen = %slot.name, error = %p, "history minute not written: kept in memory");
        }
        if let Ok(mut hmi) = slot.hmi.lock() {
            hmi.set_problem(problem);
        }
    }
    screen.changed = true;
}

fn push_if_due(screen: &mut ScreenIngest, slot: &ScreenSlot) {
    // Data going stale is news at once, not at the next pulse.
    let stale = slot.hmi.lock().map(|h| h.is_stale(unix_ms())).unwrap_or(true);
    let due = (screen.changed && screen.last_push.elapsed() >= PUSH_AT_MOST)
        || screen.last_push.elapsed() >= PUSH_EVERY
        || stale != screen.pushed_stale;
    screen.pushed_stale = stale;
    if due {
        push(slot);
        screen.last_push = Instant::now();
        screen.changed = false;
    }
}

/// The state to every page (a page with no update for 2 s shows itself stale).
fn push(shared: &ScreenSlot) {
    let view = match shared.hmi.lock() {
        Ok(mut hmi) => hmi.view(unix_ms(), true),
        Err(_) => return,
    };
    if let Ok(json) = serde_json::to_string(&view) {
        // No page listening is no error.
        let _ = shared.updates.send(json);
    }
}

fn send_action(client: &CommandClient, r: ActionRequest, request_id: u64, pending: &mut Vec<Pending>) {
    let mut cmd = OperatorCommand {
        version: OPERATOR_COMMAND_VERSION,
        action: r.action.into(),
        source: [0; 32],
        operator: [0; 32],
        duration_s: r.duration_s,
        issued_unix_ms: unix_ms(),
        request_id,
        reason: [0; 64],
    };
    put_str(&mut cmd.source, &r.source);
    put_str(&mut cmd.operator, &r.operator);
    put_str(&mut cmd.reason, &r.reason);
    let now = Instant::now();
    pending.push(Pending {
        command: cmd,
        response: client.send_copy(cmd).ok(),
        reply: r.reply,
        since: now,
        sent: now,
    });
}

/// Takes the answers; a request unanswered for 500 ms is sent again (the same id: the alarm
/// process applies it once), and given up after 4 s.
fn answer_actions(client: &CommandClient, pending: &mut Vec<Pending>) {
    let mut i = 0;
    while i < pending.len() {
        let p = &mut pending[i];
        let mut answer = None;
        while let Some(Ok(Some(reply))) = p.response.as_ref().map(|r| r.receive()) {
            if reply.version == OPERATOR_COMMAND_VERSION && reply.request_id == p.command.request_id {
                answer = Some(if reply.ok == 1 {
                    Ok(AlarmState::try_from(reply.state)
                        .map(|s| s.to_string())
                        .unwrap_or_else(|e| e.to_string()))
                } else {
                    Err(get_str(&reply.message))
                });
                break;
            }
        }
        if answer.is_none() && p.since.elapsed() > Duration::from_secs(4) {
            answer = Some(Err("the alarm process did not answer".into()));
        } else if answer.is_none() && p.sent.elapsed() > Duration::from_millis(500) {
            p.response = client.send_copy(p.command).ok();
            p.sent = Instant::now();
        }
        match answer {
            Some(a) => {
                let p = pending.swap_remove(i);
                let _ = p.reply.send(a);
            }
            None => i += 1,
        }
    }
}
