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
use springwatch_wire::ipc::{
    self, Delivery, EventService, IoxResultExt, IpcError, IpcNode, IpcSettings, Listener, Notifier, PubSubService,
    Publisher, QueueBound, ServiceNames, Subscriber, WaitSet,
};
use springwatch_wire::latency::LatencyHistogram;
use springwatch_wire::status::{STREAM_STATUS_VERSION, StreamStatus};
use springwatch_wire::wake::{Pacer, WakeCounts, WakeMode, WakeSettings, wait_for_input};
use springwatch_wire::watchdog::Watchdog;

use crate::config::EstimatorConfig;
use crate::core::{EstimatorCore, EstimatorError};

#[derive(Debug, Clone)]
pub struct EstimatorProcessConfig {
    pub screen: ScreenParams,
    pub estimator: EstimatorConfig,
    pub ipc: IpcSettings,
    /// How the process waits for frames (`[wake]`).
    pub wake: WakeSettings,
    /// Lockstep with a producer at max speed: frames through a buffer this deep, estimates
    /// published with backpressure (none: real time, springwatch_wire::ipc::QueueBound).
    pub queue_bound: Option<QueueBound>,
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
    /// Frames refused by validation (not data, not a live stream), and by reason.
    pub frames_invalid: u64,
    pub refused_frames: springwatch_wire::frame::RefusedFrames,
    /// Times the frame sequence number went back.
    pub seq_backward: u64,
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

/// The estimator process's services and ports. Fields are in the reverse order of opening, so
/// they drop (in declaration order) as the process's locals always did: ports before their
/// services, the node last.
struct Ports {
    status_pub: Publisher<StreamStatus>,
    _status: PubSubService<StreamStatus>,
    estimate_notifier: Notifier,
    _estimates_ready: EventService,
    estimate_pub: Publisher<StiffnessEstimate>,
    estimates: PubSubService<StiffnessEstimate>,
    listener: Listener,
    _frames_ready: EventService,
    frames: Subscriber<SensorFrame>,
    frames_service: PubSubService<SensorFrame>,
    node: IpcNode,
}

impl Ports {
    fn open(cfg: &EstimatorProcessConfig) -> Result<Ports, IpcError> {
        let names = ServiceNames::new(&cfg.screen.name);
        let node = cfg.ipc.node(&ipc::node_names::of_screen(
            ipc::node_names::ESTIMATOR,
            &cfg.screen.name,
        ))?;
        let frames_service = ipc::pubsub::<SensorFrame>(&node, &names.frames()?)?;
        let buffer = cfg.queue_bound.map_or(ipc::SUBSCRIBER_BUFFER, QueueBound::inputs);
        let frames = ipc::subscriber_with_buffer(&frames_service, "create frame subscriber", buffer)?;
        let frames_ready = ipc::event(&node, &names.frames_ready()?)?;
        let listener = ipc::listener(&frames_ready, "create listener")?;
        let estimates = ipc::pubsub::<StiffnessEstimate>(&node, &names.estimates()?)?;
        let delivery = match cfg.queue_bound {
            Some(_) => Delivery::Backpressure(ipc::BOUNDED_WAIT),
            None => Delivery::RealTime,
        };
        let estimate_pub = ipc::publisher(&estimates, delivery)?;
        let estimates_ready = ipc::event(&node, &names.estimates_ready()?)?;
        let estimate_notifier = ipc::notifier(&estimates_ready, "create notifier")?;
        let status = ipc::pubsub::<StreamStatus>(&node, &names.status()?)?;
        let status_pub = ipc::publisher(&status, Delivery::RealTime)?;
        Ok(Ports {
            status_pub,
            _status: status,
            estimate_notifier,
            _estimates_ready: estimates_ready,
            estimate_pub,
            estimates,
            listener,
            _frames_ready: frames_ready,
            frames,
            frames_service,
            node,
        })
    }
}

/// What the heartbeats know of the producer's death: set by its dead-node event, reported
/// (stale) by the next heartbeat, forgotten at the first frame after that.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ProducerDeath {
    /// No death seen since the last frame (or the start).
    NotSeen,
    /// The producer died and no heartbeat has said so yet.
    Unreported,
    /// A heartbeat has reported it; the stream stays stale until a frame arrives.
    Reported,
}

impl ProducerDeath {
    fn died(self) -> bool {
        self != ProducerDeath::NotSeen
    }

    fn on_dead_event(&mut self) {
        if *self == ProducerDeath::NotSeen {
            *self = ProducerDeath::Unreported;
        }
    }

    fn on_frame(&mut self) {
        if *self == ProducerDeath::Reported {
            *self = ProducerDeath::NotSeen;
        }
    }
}

/// The latency histograms the process writes at exit.
struct Latencies {
    /// Producer to us, per frame.
    hop: LatencyHistogram,
    /// Our processing, per frame.
    processing: LatencyHistogram,
    /// How the frames were met.
    wake: WakeCounts,
    /// Frames taken back to back per look (1: the estimator kept up).
    queue: LatencyHistogram,
}

/// Inputs further apart than this leave the caches cold: the shadow keeps a copy of each frame
/// to warm up on (at max speed it would copy every frame for nothing).
const WARM_UP_MIN_PERIOD: Duration = Duration::from_millis(2);

/// A second core, stepped on a copy of the last frame just before the next is due, so that the
/// real step finds the code and its caches warm (`[wake] warm_up`; docs/latency.md "Processing
/// at real time"). Its estimates go nowhere and its logs are silenced; it runs without the modal
/// tracker (no second worker thread).
struct Shadow {
    core: EstimatorCore,
    frame: Box<SensorFrame>,
    out: Box<StiffnessEstimate>,
    /// A frame is kept that the shadow has not stepped on yet.
    fresh: bool,
    quiet: tracing::Dispatch,
}

impl Shadow {
    fn new(cfg: &EstimatorProcessConfig) -> Result<Shadow, EstimatorError> {
        let mut estimator = cfg.estimator;
        estimator.modal.enabled = false;
        let quiet = tracing::Dispatch::none();
        let core = tracing::dispatcher::with_default(&quiet, || match &cfg.baseline {
            Some((b, origin)) => EstimatorCore::with_baseline(&cfg.screen, estimator, b, origin),
            None => EstimatorCore::new(&cfg.screen, estimator),
        })?;
        Ok(Shadow {
            core,
            frame: SensorFrame::boxed_zeroed(),
            out: Box::new(StiffnessEstimate::zeroed()),
            fresh: false,
            quiet,
        })
    }

    /// Keeps a copy of `frame` to warm up on.
    fn keep(&mut self, frame: &SensorFrame) {
        *self.frame = *frame;
        self.fresh = true;
    }

    /// Steps the shadow on the kept frame, once per frame.
    fn warm_up(&mut self) {
        if !std::mem::take(&mut self.fresh) {
            return;
        }
        let (core, frame, out) = (&mut self.core, &self.frame, &mut self.out);
        tracing::dispatcher::with_default(&self.quiet, || {
            std::hint::black_box(core.step(frame, out));
        });
    }
}

/// What the process loop works on besides its ports.
struct Shell {
    core: EstimatorCore,
    /// The estimate being published (boxed once, reused).
    out: Box<StiffnessEstimate>,
    latencies: Latencies,
    summary: EstimatorSummary,
    started: Instant,
    last_frame_at: Option<Instant>,
    last_status: Instant,
    last_cleanup: Instant,
    last_listen: Instant,
    status_seq: u64,
    /// Health of the newest published estimate.
    last_health: u32,
    /// A frame flagged END_OF_STREAM has been processed.
    ended: bool,
    stream_time_s: f64,
    last_seq: u64,
    producer: ProducerDeath,
    /// Predictive waking with `warm_up`: the warm-up core.
    shadow: Option<Shadow>,
}

impl Shell {
    fn new(cfg: &EstimatorProcessConfig) -> Result<Shell, EstimatorError> {
        let core = match &cfg.baseline {
            Some((b, origin)) => EstimatorCore::with_baseline(&cfg.screen, cfg.estimator, b, origin)?,
            None => EstimatorCore::new(&cfg.screen, cfg.estimator)?,
        };
        Ok(Shell {
            core,
            out: Box::new(StiffnessEstimate::zeroed()),
            latencies: Latencies {
                hop: LatencyHistogram::new(),
                processing: LatencyHistogram::new(),
                wake: WakeCounts::default(),
                queue: LatencyHistogram::new(),
            },
            summary: EstimatorSummary::default(),
            started: Instant::now(),
            last_frame_at: None,
            last_status: Instant::now() - cfg.status_every,
            last_cleanup: Instant::now(),
            last_listen: Instant::now(),
            status_seq: 0,
            last_health: 0,
            ended: false,
            stream_time_s: 0.0,
            last_seq: 0,
            producer: ProducerDeath::NotSeen,
            shadow: match cfg.wake.mode == WakeMode::Predictive && cfg.wake.warm_up {
                true => Some(Shadow::new(cfg)?),
                false => None,
            },
        })
    }

    /// The producer's lifecycle events: a dead producer (its node cleaned up by anyone) is a
    /// stale stream at once, whatever the frame timing says. Busy-polling looks every 1 ms.
    fn listen(&mut self, ports: &Ports, wake: WakeMode) {
        // Waking on events, the listener is drained every time (else the next wait returns at
        // once).
        if wake != WakeMode::BusyPoll || self.last_listen.elapsed() >= Duration::from_millis(1) {
            self.last_listen = Instant::now();
            let producer = &mut self.producer;
            let _ = ports.listener.try_wait(|ev| {
                if ev.id.as_value() == ipc::events::SENDER_DEAD {
                    producer.on_dead_event();
                }
            });
        }
    }

    /// Steps the core on every frame waiting, publishing each estimate it completes; the pacer
    /// learns the frames' period from their arrivals. `spun`: the wait before was a busy-poll.
    fn receive_frames(&mut self, ports: &Ports, pacer: &mut Pacer, spun: bool) -> Result<(), IpcError> {
        let mut taken = 0u64;
        while let Some(sample) = ports.frames.receive().iox("receive frame")? {
            taken += 1;
            let receive_ns = monotonic_ns();
            pacer.on_arrival(sample.publish_ns, receive_ns);
            if taken == 1 {
                self.latencies.wake.met(spun);
            }
            let t = Instant::now();
            let published = self.step(&sample, t, receive_ns);
            self.producer.on_frame();
            if published {
                self.publish_estimate(ports, t, receive_ns)?;
            }
            // After the estimate is out: the copy is not on the decision's path.
            if let Some(shadow) = self.shadow.as_mut()
                && pacer.period().is_some_and(|p| p >= WARM_UP_MIN_PERIOD)
            {
                shadow.keep(&sample);
            }
            drop(sample);
        }
        // The queue: frames taken in this look, those that came while it worked included
        // (after the first second, as the latencies).
        if taken > 0 && self.core.frames() > 40 {
            self.latencies.queue.record(taken);
        }
        Ok(())
    }

    /// One frame through the core, received at `t` (`receive_ns`); true if an estimate is out.
    fn step(&mut self, frame: &SensorFrame, t: Instant, receive_ns: u64) -> bool {
        let refused_before = self.core.frames_invalid();
        let published = self.core.step(frame, &mut self.out);
        if self.core.frames_invalid() > refused_before {
            // A refused frame is not a sign of life of the stream.
            return false;
        }
        // After a second's worth of frames: start-up (first allocations, cold caches) is not
        // what the latency figures are about.
        if self.core.frames() > 40 {
            self.latencies.hop.record(receive_ns.saturating_sub(frame.publish_ns));
            self.latencies.processing.record(t.elapsed().as_nanos() as u64);
        }
        self.last_frame_at = Some(t);
        self.last_seq = frame.seq;
        self.stream_time_s = frame.t_end_s();
        if frame.flags & frame_flags::END_OF_STREAM != 0 {
            self.ended = true;
        }
        published
    }

    /// Sends the estimate completed by the frame received at `t`, counting the subscribers it
    /// missed, and notifies.
    fn publish_estimate(&mut self, ports: &Ports, t: Instant, receive_ns: u64) -> Result<(), IpcError> {
        self.out.input_receive_ns = receive_ns;
        self.out.processing_ns = t.elapsed().as_nanos() as u64;
        self.last_health = self.out.health;
        let subscribers = ports.estimates.dynamic_config().number_of_subscribers();
        let s = ports.estimate_pub.loan_uninit().iox("loan estimate")?;
        self.out.publish_ns = monotonic_ns();
        let s = s.write_payload(*self.out);
        let delivered = s.send().iox("send estimate")?;
        self.summary.estimates_dropped += subscribers.saturating_sub(delivered) as u64;
        self.summary.estimates += 1;
        let _ = ports.estimate_notifier.notify();
        // The alarm may be busy-polling for this estimate on our core (predictive wake; on 2
        // cores the scheduler often puts the two spinners together): let it decide now rather
        // than after the rest of this look (docs/latency.md "The decision before the rest").
        std::thread::yield_now();
        Ok(())
    }

    /// A killed producer leaves its node behind until someone cleans it up: every 500 ms, we do.
    fn clean_up_dead_nodes(&mut self, ports: &Ports, now: Instant) {
        if now.duration_since(self.last_cleanup) >= Duration::from_millis(500) {
            let _ = ports.node.try_cleanup_dead_nodes();
            self.last_cleanup = now;
        }
    }

    /// Sends a heartbeat if one is due: every `status_every`, at once when the producer's death
    /// is news, and as the last word before exiting at the end (silence is then expected).
    fn heartbeat(&mut self, ports: &Ports, cfg: &EstimatorProcessConfig, now: Instant, exiting: bool) {
        let due = exiting
            || self.producer == ProducerDeath::Unreported
            || now.duration_since(self.last_status) >= cfg.status_every;
        if !due {
            return;
        }
        self.last_status = now;
        if self.producer.died() {
            self.producer = ProducerDeath::Reported;
            tracing::warn!("producer died: stream stale");
        }
        let status = self.stream_status(ports, cfg, now);
        self.status_seq += 1;
        let _ = ports.status_pub.send_copy(status);
    }

    /// The stream's health now: the newest estimate's, stale if the producer died or frames
    /// stopped (before the end) for longer than allowed.
    fn stream_status(&self, ports: &Ports, cfg: &EstimatorProcessConfig, now: Instant) -> StreamStatus {
        let age = self.last_frame_at.map(|t| now.duration_since(t));
        let stale = self.producer.died()
            || (!self.ended
                && match age {
                    Some(a) => a > cfg.stale_after,
                    None => now.duration_since(self.started) > cfg.startup_grace,
                });
        let mut h = self.last_health;
        if stale {
            h |= health::STREAM_STALE;
        }
        StreamStatus {
            version: STREAM_STATUS_VERSION,
            health: h,
            seq: self.status_seq,
            publish_ns: monotonic_ns(),
            frames_received: self.core.frames(),
            frames_lost: self.core.frames_lost(),
            last_frame_seq: self.last_seq,
            last_frame_age_ns: age.map(|a| a.as_nanos() as u64).unwrap_or(u64::MAX),
            stream_time_s: self.stream_time_s,
            channel_fault: self.out.channels.map(|c| c.fault),
            producer_connected: (ports.frames_service.dynamic_config().number_of_publishers() > 0) as u32,
            phase: self.out.phase,
            ended: self.ended as u32,
            _pad: 0,
            frames_invalid: self.core.frames_invalid(),
        }
    }

    /// The run's summary; the latency file written if asked for.
    fn finish(mut self, cfg: &EstimatorProcessConfig) -> EstimatorSummary {
        self.summary.frames = self.core.frames();
        self.summary.frames_lost = self.core.frames_lost();
        self.summary.frames_invalid = self.core.frames_invalid();
        self.summary.refused_frames = self.core.refused_frames();
        self.summary.seq_backward = self.core.seq_backward();
        if let Some(path) = &cfg.latency_json {
            self.write_latencies(path);
        }
        let summary = self.summary;
        tracing::info!(
            frames = summary.frames,
            frames_lost = summary.frames_lost,
            estimates = summary.estimates,
            estimates_dropped = summary.estimates_dropped,
            "estimator finished"
        );
        summary
    }

    fn write_latencies(&self, path: &std::path::Path) {
        let file = EstimatorLatencyFile {
            estimates_published: self.summary.estimates,
            estimator_processing: self.latencies.processing.summary(),
            frames_lost: self.core.frames_lost(),
            producer_to_estimator: self.latencies.hop.summary(),
            wake: self.latencies.wake,
            frames_per_look: self.latencies.queue.inputs_per_look(),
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

/// Waits for the next wake-up: in the WaitSet (a frame's event, a signal, or the timeout), or
/// spinning on the subscriber; true if it spun.
fn wait(
    waitset: &WaitSet,
    ports: &Ports,
    cfg: &EstimatorProcessConfig,
    pacer: &Pacer,
    wake: &mut WakeCounts,
    shadow: &mut Option<Shadow>,
) -> bool {
    wait_for_input(
        cfg.wake.mode,
        pacer,
        cfg.status_every.min(Duration::from_millis(50)),
        // Interrupt (a signal) and timeouts both just return to the loop.
        |timeout| {
            let _ = waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout);
        },
        || ports.frames.has_samples().unwrap_or(true),
        || {
            if let Some(s) = shadow.as_mut() {
                s.warm_up();
            }
        },
        wake,
    )
}

pub fn run(cfg: EstimatorProcessConfig, shutdown: &AtomicBool) -> Result<EstimatorSummary, EstimatorProcessError> {
    let ports = Ports::open(&cfg)?;
    let mut shell = Shell::new(&cfg)?;
    let waitset = ipc::waitset()?;
    let _guard = match cfg.wake.mode {
        WakeMode::Event | WakeMode::Predictive => {
            Some(waitset.attach_notification(&ports.listener).iox("attach listener")?)
        }
        WakeMode::BusyPoll => None,
    };
    let mut pacer = Pacer::new(&cfg.wake, cfg.status_every.min(Duration::from_millis(50)));
    let slack = cfg.wake.mode == WakeMode::Predictive && springwatch_wire::wake::tighten_timer_slack();
    tracing::info!(screen = %cfg.screen.name, prefix = %cfg.ipc.prefix, wake = cfg.wake.mode.as_str(), timer_slack_1us = slack, "estimator started");
    let mut watchdog = Watchdog::from_env();
    watchdog.ready();

    while !shutdown.load(Ordering::Relaxed) {
        watchdog.ping();
        let spun = wait(
            &waitset,
            &ports,
            &cfg,
            &pacer,
            &mut shell.latencies.wake,
            &mut shell.shadow,
        );
        shell.listen(&ports, cfg.wake.mode);
        shell.receive_frames(&ports, &mut pacer, spun)?;
        let now = Instant::now();
        shell.clean_up_dead_nodes(&ports, now);
        let exiting = shell.ended && cfg.exit_on_end;
        shell.heartbeat(&ports, &cfg, now, exiting);
        if exiting {
            break;
        }
    }
    watchdog.stopping();
    Ok(shell.finish(&cfg))
}

/// The `--latency-json` file (read by `springwatch bench latency`).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorLatencyFile {
    pub estimates_published: u64,
    pub estimator_processing: springwatch_wire::latency::LatencySummary,
    pub frames_lost: u64,
    pub producer_to_estimator: springwatch_wire::latency::LatencySummary,
    pub wake: WakeCounts,
    /// Frames taken back to back per look.
    pub frames_per_look: springwatch_wire::latency::InputsPerLook,
}
