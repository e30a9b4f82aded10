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
use springwatch_wire::alarm::{
    ALARM_EVENT_VERSION, AlarmEvent, CommandReply, OPERATOR_COMMAND_VERSION, OperatorCommand, get_str, put_str,
};
use springwatch_wire::clock::monotonic_ns;
use springwatch_wire::estimate::StiffnessEstimate;
use springwatch_wire::ipc::{self, Delivery, IpcError, IpcSettings, ServiceNames};
use springwatch_wire::status::StreamStatus;

use crate::config::AlarmConfig;
use crate::core::{AlarmCore, Command, Now, Transition, action_code, priority_code, state_code};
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

/// The wire form of a transition.
pub fn to_event(t: &Transition, out: &mut AlarmEvent) {
    out.version = ALARM_EVENT_VERSION;
    out.kind = match t.kind.as_str() {
        "spring" => springwatch_wire::alarm::kind::SPRING,
        "health" => springwatch_wire::alarm::kind::HEALTH,
        _ => springwatch_wire::alarm::kind::NOTICE,
    };
    out.seq = t.seq;
    out.state = state_code(&t.state);
    out.previous_state = state_code(&t.previous_state);
    out.priority = priority_code(&t.priority);
    out.action = action_code(&t.action);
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
    out.input_seq = t.input_seq;
}

pub fn run(cfg: AlarmProcessConfig, shutdown: &AtomicBool) -> Result<AlarmSummary, AlarmProcessError> {
    let names = ServiceNames::new(&cfg.screen.name);
    let node = cfg.ipc.node("springwatch-alarm")?;
    let est_svc = ipc::pubsub::<StiffnessEstimate>(&node, &names.estimates()?)?;
    let estimates = est_svc
        .subscriber_builder()
        .buffer_size(ipc::SUBSCRIBER_BUFFER)
        .create()
        .map_err(|e| IpcError::iox("create estimate subscriber", e))?;
    let est_ready = ipc::event(&node, &names.estimates_ready()?)?;
    let listener = est_ready
        .listener_builder()
        .create()
        .map_err(|e| IpcError::iox("create listener", e))?;
    let status_svc = ipc::pubsub::<StreamStatus>(&node, &names.status()?)?;
    let status = status_svc
        .subscriber_builder()
        .buffer_size(ipc::SUBSCRIBER_BUFFER)
        .create()
        .map_err(|e| IpcError::iox("create status subscriber", e))?;
    let alarm_svc = ipc::pubsub::<AlarmEvent>(&node, &names.alarms()?)?;
    let alarm_pub = ipc::publisher(&alarm_svc, Delivery::RealTime)?;
    let alarm_ready = ipc::event(&node, &names.alarms_ready()?)?;
    let alarm_notifier = alarm_ready
        .notifier_builder()
        .default_event_id(EventId::new(ipc::events::SENT))
        .create()
        .map_err(|e| IpcError::iox("create notifier", e))?;
    let cmd_svc = node
        .service_builder(&names.commands()?)
        .request_response::<OperatorCommand, CommandReply>()
        .max_clients(8)
        .max_servers(2)
        .max_nodes(ipc::MAX_NODES)
        .open_or_create()
        .map_err(|e| IpcError::iox("open command service", e))?;
    let server = cmd_svc
        .server_builder()
        .create()
        .map_err(|e| IpcError::iox("create command server", e))?;

    let (mut journal, contents) = Journal::open(&cfg.journal)?;
    let mut core = AlarmCore::new(&cfg.screen, cfg.alarm);
    core.restore(&contents.entries);
    let mut summary = AlarmSummary {
        restored: contents.entries.len() as u64,
        ..Default::default()
    };
    tracing::info!(
        journal = %cfg.journal.display(),
        restored = summary.restored,
        next_seq = core.next_seq(),
        "alarm process started"
    );
    let mono0 = Instant::now();
    let now = |stream_s: f64| Now {
        stream_s,
        unix_ms: unix_ms(),
        mono_s: mono0.elapsed().as_secs_f64(),
    };
    let mut stream_s = 0.0;
    let mut last_liveness = Instant::now() - cfg.liveness_every;
    let mut event = Box::new(AlarmEvent::zeroed());
    let mut hop = springwatch_wire::latency::LatencyHistogram::new();
    let mut processing = springwatch_wire::latency::LatencyHistogram::new();
    let mut end_to_end = springwatch_wire::latency::LatencyHistogram::new();
    // Per decision: the estimator's processing of the frame that completed the estimate plus
    // ours — the pipeline's own compute, without the estimator's averaging window or transport.
    let mut pipeline_processing = springwatch_wire::latency::LatencyHistogram::new();
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<iceoryx2::service::ipc::Service>()
        .map_err(|e| IpcError::iox("create waitset", e))?;
    let _guard = waitset
        .attach_notification(&listener)
        .map_err(|e| IpcError::iox("attach listener", e))?;

    while !shutdown.load(Ordering::Relaxed) {
        let _ =
            waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, Duration::from_millis(50));
        let _ = listener.try_wait(|_| {});
        let mut input: Option<(u64, u64, Instant)> = None;
        while let Some(e) = estimates.receive().map_err(|e| IpcError::iox("receive estimate", e))? {
            let received = monotonic_ns();
            let t0 = Instant::now();
            stream_s = e.t_s;
            core.on_estimate(&e, now(stream_s));
            summary.estimates += 1;
            // The decision on this estimate is made: its hop, our processing, and the way from
            // the newest frame it used to here.
            let decided = monotonic_ns();
            if summary.estimates > 5 {
                hop.record(received.saturating_sub(e.publish_ns));
                processing.record(decided.saturating_sub(received));
                end_to_end.record(decided.saturating_sub(e.input_publish_ns));
                pipeline_processing.record(e.processing_ns.saturating_add(decided.saturating_sub(received)));
            }
            input = Some((e.publish_ns, received, t0));
        }
        while let Some(s) = status.receive().map_err(|e| IpcError::iox("receive status", e))? {
            core.on_status(&s, now(stream_s));
        }
        if last_liveness.elapsed() >= cfg.liveness_every {
            last_liveness = Instant::now();
            // Clean up dead nodes first, so that a killed peer shows as gone at once.
            let _ = node.try_cleanup_dead_nodes();
            if let Ok((alive, _dead)) = ipc::node_census(&cfg.ipc) {
                let producer = alive.iter().any(|n| n == "springwatch-producer");
                let estimator = alive.iter().any(|n| n == "springwatch-estimator");
                core.on_liveness(producer, estimator, now(stream_s));
            }
        }
        core.tick(now(stream_s));
        while let Some(req) = server.receive().map_err(|e| IpcError::iox("receive command", e))? {
            let c: &OperatorCommand = req.payload();
            summary.commands += 1;
            let mut reply = CommandReply {
                version: OPERATOR_COMMAND_VERSION,
                ok: 0,
                state: 0,
                _pad: 0,
                message: [0; springwatch_wire::alarm::TEXT_LEN],
            };
            if c.version != OPERATOR_COMMAND_VERSION {
                put_str(
                    &mut reply.message,
                    &format!("command version {} not understood", c.version),
                );
            } else {
                let cmd = Command {
                    action: c.action,
                    source: get_str(&c.source),
                    operator: get_str(&c.operator),
                    duration_s: c.duration_s,
                };
                match core.command(&cmd, now(stream_s)) {
                    Ok(st) => {
                        reply.ok = 1;
                        reply.state = st;
                        put_str(&mut reply.message, springwatch_wire::alarm::state::name(st));
                    }
                    Err(msg) => put_str(&mut reply.message, &msg),
                }
            }
            // The event (if any) is journalled below, before this reply is sent.
            let transitions: Vec<Transition> = core.take_transitions().collect();
            publish_all(
                &mut journal,
                &transitions,
                &alarm_pub,
                &alarm_notifier,
                &mut event,
                None,
                &mut summary,
            )?;
            let _ = req.send_copy(reply);
        }
        let transitions: Vec<Transition> = core.take_transitions().collect();
        if !transitions.is_empty() {
            publish_all(
                &mut journal,
                &transitions,
                &alarm_pub,
                &alarm_notifier,
                &mut event,
                input,
                &mut summary,
            )?;
        }
    }
    if let Some(path) = &cfg.latency_json {
        let file = AlarmLatencyFile {
            alarm_processing: processing.summary(),
            end_to_end: end_to_end.summary(),
            estimates_received: summary.estimates,
            estimator_to_alarm: hop.summary(),
            pipeline_processing: pipeline_processing.summary(),
        };
        // Through a `Value`, whose keys are sorted at every level: the same text as before.
        let written = serde_json::to_value(file)
            .map_err(std::io::Error::other)
            .and_then(|j| std::fs::write(path, j.to_string()));
        if let Err(e) = written {
            tracing::warn!(path = %path.display(), error = %e, "cannot write the latency summary");
        }
    }
    tracing::info!(
        events = summary.events,
        estimates = summary.estimates,
        "alarm process finished"
    );
    Ok(summary)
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
}

/// Journal (fsync) each transition, then publish it.
fn publish_all(
    journal: &mut Journal,
    transitions: &[Transition],
    publisher: &iceoryx2::port::publisher::Publisher<iceoryx2::service::ipc::Service, AlarmEvent, ()>,
    notifier: &iceoryx2::port::notifier::Notifier<iceoryx2::service::ipc::Service>,
    event: &mut AlarmEvent,
    input: Option<(u64, u64, Instant)>,
    summary: &mut AlarmSummary,
) -> Result<(), AlarmProcessError> {
    for t in transitions {
        journal.append(t)?;
        to_event(t, event);
        if let Some((pub_ns, recv_ns, t0)) = input {
            event.input_publish_ns = pub_ns;
            event.input_receive_ns = recv_ns;
            event.processing_ns = t0.elapsed().as_nanos() as u64;
        }
        event.publish_ns = monotonic_ns();
        let _ = publisher.send_copy(*event);
        let _ = notifier.notify();
        summary.events += 1;
    }
    Ok(())
}
