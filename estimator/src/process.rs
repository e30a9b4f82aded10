//! The estimator process: a thin shell that moves frames from iceoryx2 into the pure core and its
//! estimates back out, and tells the alarm about the stream's health on wall-clock time.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use springwatch_model::ScreenParams;
use springwatch_wire::SensorFrame;
use springwatch_wire::clock::monotonic_ns;
use springwatch_wire::estimate::{StiffnessEstimate, health};
use springwatch_wire::frame::frame_flags;
use springwatch_wire::ipc::{self, Delivery, IpcError, IpcSettings, ServiceNames};
use springwatch_wire::status::{STREAM_STATUS_VERSION, StreamStatus};

use crate::config::EstimatorConfig;
use crate::core::{EstimatorCore, EstimatorError};

/// How the process waits for frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitMode {
    /// Sleep in a WaitSet, woken by the producer's event (a few µs of wake-up latency).
    Event,
    /// Spin on the subscriber (lowest latency, one core busy).
    BusyPoll,
}

#[derive(Debug, Clone)]
pub struct EstimatorProcessConfig {
    pub screen: ScreenParams,
    pub estimator: EstimatorConfig,
    pub ipc: IpcSettings,
    pub wait: WaitMode,
    /// Heartbeat period, wall time.
    pub status_every: Duration,
    /// After frames stop for this long, the stream is stale.
    pub stale_after: Duration,
    /// Before the first frame, the stream counts as stale after this long.
    pub startup_grace: Duration,
    /// Exit once a frame flagged END_OF_STREAM has been processed.
    pub exit_on_end: bool,
    /// Write the latency histograms (frame hop, processing per frame) here at exit.
    pub latency_json: Option<std::path::PathBuf>,
    /// Commissioned: the baseline and where it came from (for messages).
    pub baseline: Option<(crate::baseline::Baseline, String)>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EstimatorSummary {
    pub frames: u64,
    pub frames_lost: u64,
    pub estimates: u64,
    /// Estimates a subscriber could not take (full buffer).
    pub estimates_dropped: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum EstimatorProcessError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Core(#[from] EstimatorError),
}

pub fn run(cfg: EstimatorProcessConfig, shutdown: &AtomicBool) -> Result<EstimatorSummary, EstimatorProcessError> {
    let names = ServiceNames::new(&cfg.screen.name);
    let node = cfg.ipc.node("springwatch-estimator")?;
    let frames_svc = ipc::pubsub::<SensorFrame>(&node, &names.frames()?)?;
    let frames = frames_svc
        .subscriber_builder()
        .buffer_size(ipc::SUBSCRIBER_BUFFER)
        .create()
        .map_err(|e| IpcError::iox("create frame subscriber", e))?;
    let frames_ready = ipc::event(&node, &names.frames_ready()?)?;
    let listener = frames_ready
        .listener_builder()
        .create()
        .map_err(|e| IpcError::iox("create listener", e))?;
    let est_svc = ipc::pubsub::<StiffnessEstimate>(&node, &names.estimates()?)?;
    let est_pub = ipc::publisher(&est_svc, Delivery::RealTime)?;
    let est_ready = ipc::event(&node, &names.estimates_ready()?)?;
    let est_notifier = est_ready
        .notifier_builder()
        .default_event_id(EventId::new(ipc::events::SENT))
        .create()
        .map_err(|e| IpcError::iox("create notifier", e))?;
    let status_svc = ipc::pubsub::<StreamStatus>(&node, &names.status()?)?;
    let status_pub = ipc::publisher(&status_svc, Delivery::RealTime)?;

    let mut core = match &cfg.baseline {
        Some((b, origin)) => EstimatorCore::with_baseline(&cfg.screen, cfg.estimator, b, origin)?,
        None => EstimatorCore::new(&cfg.screen, cfg.estimator)?,
    };
    let mut out = Box::new(StiffnessEstimate::zeroed());
    let mut hop = springwatch_wire::latency::LatencyHistogram::new();
    let mut processing = springwatch_wire::latency::LatencyHistogram::new();
    let mut summary = EstimatorSummary::default();
    let started = Instant::now();
    let mut last_frame_at: Option<Instant> = None;
    let mut last_status = Instant::now() - cfg.status_every;
    let mut last_cleanup = Instant::now();
    let mut status_seq = 0u64;
    let mut last_health = 0u32;
    let mut ended = false;
    let mut stream_time_s = 0.0;
    let mut last_seq = 0u64;
    let mut last_listen = Instant::now();
    // Set by the producer's death; cleared by the first frame after a heartbeat reported it.
    let mut producer_died = false;
    let mut died_reported = false;

    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<iceoryx2::service::ipc::Service>()
        .map_err(|e| IpcError::iox("create waitset", e))?;
    let _guard = match cfg.wait {
        WaitMode::Event => Some(
            waitset
                .attach_notification(&listener)
                .map_err(|e| IpcError::iox("attach listener", e))?,
        ),
        WaitMode::BusyPoll => None,
    };
    tracing::info!(screen = %cfg.screen.name, prefix = %cfg.ipc.prefix, wait = ?cfg.wait, "estimator started");

    while !shutdown.load(Ordering::Relaxed) {
        match cfg.wait {
            WaitMode::Event => {
                let timeout = cfg.status_every.min(Duration::from_millis(50));
                // Interrupt (a signal) and timeouts both just return to the loop.
                let _ = waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout);
            }
            WaitMode::BusyPoll => std::hint::spin_loop(),
        }
        // The producer's lifecycle events: a dead producer (its node cleaned up by anyone) is a
        // stale stream at once, whatever the frame timing says.
        if cfg.wait == WaitMode::Event || last_listen.elapsed() >= Duration::from_millis(1) {
            last_listen = Instant::now();
            let _ = listener.try_wait(|ev| {
                if ev.id.as_value() == ipc::events::SENDER_DEAD {
                    producer_died = true;
                }
            });
        }
        while let Some(sample) = frames.receive().map_err(|e| IpcError::iox("receive frame", e))? {
            let receive_ns = monotonic_ns();
            let t = Instant::now();
            let published = core.step(&sample, &mut out);
            // After a second's worth of frames: start-up (first allocations, cold caches) is not
            // what the latency figures are about.
            if core.frames() > 40 {
                hop.record(receive_ns.saturating_sub(sample.publish_ns));
                processing.record(t.elapsed().as_nanos() as u64);
            }
            last_frame_at = Some(t);
            last_seq = sample.seq;
            stream_time_s = sample.t_end_s();
            if sample.flags & frame_flags::END_OF_STREAM != 0 {
                ended = true;
            }
            drop(sample);
            if producer_died && died_reported {
                producer_died = false;
                died_reported = false;
            }
            if published {
                out.input_receive_ns = receive_ns;
                out.processing_ns = t.elapsed().as_nanos() as u64;
                last_health = out.health;
                let subscribers = est_svc.dynamic_config().number_of_subscribers();
                let s = est_pub.loan_uninit().map_err(|e| IpcError::iox("loan estimate", e))?;
                out.publish_ns = monotonic_ns();
                let s = s.write_payload(*out);
                let delivered = s.send().map_err(|e| IpcError::iox("send estimate", e))?;
                summary.estimates_dropped += subscribers.saturating_sub(delivered) as u64;
                summary.estimates += 1;
                let _ = est_notifier.notify();
            }
        }
        let now = Instant::now();
        if now.duration_since(last_cleanup) >= Duration::from_millis(500) {
            // A killed producer leaves its node behind until someone cleans it up.
            let _ = node.try_cleanup_dead_nodes();
            last_cleanup = now;
        }
        // The last heartbeat before exiting at the end says so (silence is then expected).
        let exiting = ended && cfg.exit_on_end;
        if exiting || (producer_died && !died_reported) || now.duration_since(last_status) >= cfg.status_every {
            last_status = now;
            let age = last_frame_at.map(|t| now.duration_since(t));
            let stale = producer_died
                || (!ended
                    && match age {
                        Some(a) => a > cfg.stale_after,
                        None => now.duration_since(started) > cfg.startup_grace,
                    });
            if producer_died {
                died_reported = true;
                tracing::warn!("producer died: stream stale");
            }
            let mut h = last_health;
            if stale {
                h |= health::STREAM_STALE;
            }
            let st = StreamStatus {
                version: STREAM_STATUS_VERSION,
                health: h,
                seq: status_seq,
                publish_ns: monotonic_ns(),
                frames_received: core.frames(),
                frames_lost: core.frames_lost(),
                last_frame_seq: last_seq,
                last_frame_age_ns: age.map(|a| a.as_nanos() as u64).unwrap_or(u64::MAX),
                stream_time_s,
                channel_fault: out.channels.map(|c| c.fault),
                producer_connected: (frames_svc.dynamic_config().number_of_publishers() > 0) as u32,
                phase: out.phase,
                ended: ended as u32,
                _pad: 0,
            };
            status_seq += 1;
            let _ = status_pub.send_copy(st);
        }
        if exiting {
            break;
        }
    }
    summary.frames = core.frames();
    summary.frames_lost = core.frames_lost();
    if let Some(path) = &cfg.latency_json {
        let file = EstimatorLatencyFile {
            estimates_published: summary.estimates,
            estimator_processing: processing.summary(),
            frames_lost: core.frames_lost(),
            producer_to_estimator: hop.summary(),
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
        frames = summary.frames,
        frames_lost = summary.frames_lost,
        estimates = summary.estimates,
        estimates_dropped = summary.estimates_dropped,
        "estimator finished"
    );
    Ok(summary)
}

/// The `--latency-json` file (read by `springwatch bench latency`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorLatencyFile {
    pub estimates_published: u64,
    pub estimator_processing: springwatch_wire::latency::LatencySummary,
    pub frames_lost: u64,
    pub producer_to_estimator: springwatch_wire::latency::LatencySummary,
}
