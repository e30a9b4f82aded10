//! The producer process: simulate (or replay) and publish frames over iceoryx2, paced in real
//! time, N× real time, or as fast as the subscribers take them.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use springwatch_model::ScreenParams;
use springwatch_wire::clock::monotonic_ns;
use springwatch_wire::frame::{SENSOR_FRAME_VERSION, SensorFrame};
use springwatch_wire::ipc::{self, Delivery, IoxResultExt, IpcError, IpcSettings, ServiceNames};
use springwatch_wire::truth::{GROUND_TRUTH_VERSION, GroundTruth};
use springwatch_wire::watchdog::Watchdog;

use crate::recording::{RecordingError, RecordingReader};
use crate::scenario::Scenario;
use crate::sim::{PlantSim, SimError};

/// Where the frames come from.
pub enum Source {
    Simulate(Box<Scenario>),
    Replay(PathBuf),
}

/// How fast to publish.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// `speed` × real time, absolute deadlines (no drift).
    Paced { speed: f64 },
    /// As fast as the subscribers take it (backpressure).
    MaxSpeed,
}

pub struct ProducerConfig {
    pub screen: ScreenParams,
    pub source: Source,
    pub pacing: Pacing,
    pub ipc: IpcSettings,
    /// Log a summary this often (wall time).
    pub summary_every: Duration,
    /// Wait this long for a first subscriber before starting (0: start at once).
    pub wait_for_subscriber: Duration,
}

/// What a run did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ProducerSummary {
    pub frames: u64,
    pub simulated_s: f64,
    pub wall_s: f64,
    /// Frames not delivered to some subscriber (a full buffer), counted per subscriber.
    pub dropped: u64,
    pub interrupted: bool,
}

impl ProducerSummary {
    pub fn real_time_factor(&self) -> f64 {
        if self.wall_s > 0.0 {
            self.simulated_s / self.wall_s
        } else {
            0.0
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ProducerError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("simulation step failed: {0}")]
    Step(#[from] springwatch_model::NewmarkError),
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error("frame {seq} at t0_s = {t0_s} cannot be paced: its time is too far from the first frame's")]
    Pacing { seq: u64, t0_s: f64 },
}

/// Longest a publisher waits for a full subscriber in backpressure mode before dropping the
/// frame for it (a dead subscriber must not stall the producer).
pub const BACKPRESSURE_TIMEOUT: Duration = ipc::BOUNDED_WAIT;

/// Runs until the scenario or recording ends, or `shutdown` is set.
pub fn run(cfg: ProducerConfig, shutdown: &AtomicBool) -> Result<ProducerSummary, ProducerError> {
    let names = ServiceNames::new(&cfg.screen.name);
    let node = cfg
        .ipc
        .node(&ipc::node_names::of_screen(ipc::node_names::PRODUCER, &cfg.screen.name))?;
    let frames_svc = ipc::pubsub::<SensorFrame>(&node, &names.frames()?)?;
    let delivery = match cfg.pacing {
        Pacing::MaxSpeed => Delivery::Backpressure(BACKPRESSURE_TIMEOUT),
        Pacing::Paced { .. } => Delivery::RealTime,
    };
    let publisher = ipc::publisher(&frames_svc, delivery)?;
    let ready = ipc::event(&node, &names.frames_ready()?)?;
    let notifier = ipc::notifier(&ready, "create notifier")?;
    let truth_svc = ipc::truth_pubsub(&node, &names)?;
    let truth_pub = truth_svc.publisher_builder().create().iox("create truth publisher")?;

    let mut sim = match &cfg.source {
        Source::Simulate(sc) => Some(PlantSim::new(&cfg.screen, sc)?),
        Source::Replay(_) => None,
    };
    let mut replay = match &cfg.source {
        Source::Replay(p) => Some(RecordingReader::open(p)?),
        Source::Simulate(_) => None,
    };

    let mut watchdog = Watchdog::from_env();
    watchdog.ready();
    // Optionally wait for the first subscriber, so that nothing is published into the void.
    let wait_start = Instant::now();
    while frames_svc.dynamic_config().number_of_subscribers() == 0
        && wait_start.elapsed() < cfg.wait_for_subscriber
        && !shutdown.load(Ordering::Relaxed)
    {
        watchdog.ping();
        std::thread::sleep(Duration::from_millis(5));
    }

    let start = Instant::now();
    let mut last_summary = Instant::now();
    let mut last_cleanup = Instant::now();
    let mut summary = ProducerSummary::default();
    let mut first_t0: Option<f64> = None;
    // Paced: when to begin the next frame's work (see `next_work_at`).
    let mut work_at: Option<Instant> = None;
    tracing::info!(screen = %cfg.screen.name, prefix = %cfg.ipc.prefix, pacing = ?cfg.pacing, "producer started");
    loop {
        if shutdown.load(Ordering::Relaxed) {
            summary.interrupted = true;
            break;
        }
        watchdog.ping();
        if let Some(at) = work_at {
            sleep_until(at, Precision::Rough, shutdown, &mut watchdog);
        }
        let mut sample = publisher.loan_uninit().iox("loan frame")?;
        let ptr: *mut SensorFrame = sample.payload_mut().as_mut_ptr();
        // SAFETY: the loaned payload is valid for writes and aligned for SensorFrame; only the
        // header is written here, the frame's fields are all plain numbers.
        unsafe {
            std::ptr::addr_of_mut!((*ptr).version).write(SENSOR_FRAME_VERSION);
            std::ptr::addr_of_mut!((*ptr).frame_len).write(0);
        }
        // SAFETY: every field of SensorFrame is a plain number; whatever bytes the shared memory
        // held are a valid (if meaningless) value, and fill_frame/read overwrite what is used.
        let mut sample = unsafe { sample.assume_init() };
        let frame = sample.payload_mut();
        let work_began = Instant::now();
        let truth = match (&mut sim, &mut replay) {
            (Some(sim), _) => sim.fill_frame(frame)?.map(Some),
            (_, Some(rep)) => {
                // Straight into shared memory.
                if rep.read_frame(frame)? { Some(None) } else { None }
            }
            _ => None,
        };
        let Some(truth) = truth else {
            break;
        };
        let work = work_began.elapsed();
        // Pacing: frame k is due at start + (t0_k − t0_first) / speed.
        let t0 = frame.t0_s;
        let t_first = *first_t0.get_or_insert(t0);
        if let Pacing::Paced { speed } = cfg.pacing {
            // A recording's times are data: one that cannot be paced (decades ahead of the
            // first) is an error naming the frame, not a panic in the clock arithmetic.
            let due = Duration::try_from_secs_f64(((t0 - t_first) / speed).max(0.0))
                .ok()
                .and_then(|d| start.checked_add(d))
                .ok_or(ProducerError::Pacing {
                    seq: frame.seq,
                    t0_s: t0,
                })?;
            sleep_until(due, Precision::Spin, shutdown, &mut watchdog);
        }
        let seq = frame.seq;
        let t_end = frame.t_end_s();
        if let Pacing::Paced { speed } = cfg.pacing {
            work_at = next_work_at(Instant::now(), (t_end - t0) / speed, work);
        }
        frame.publish_ns = monotonic_ns();
        let subscribers = frames_svc.dynamic_config().number_of_subscribers();
        let delivered = sample.send().iox("send frame")?;
        summary.dropped += subscribers.saturating_sub(delivered) as u64;
        // A missed deadline is reported but the notification is still delivered.
        let _ = notifier.notify();
        if let Some(t) = truth {
            let g = GroundTruth {
                version: GROUND_TRUTH_VERSION,
                phase: t.phase.code(),
                seq,
                t_end_s: t.t_end_s,
                publish_ns: monotonic_ns(),
                stiffness_n_per_m: t.stiffness_n_per_m,
                load_mass_kg: t.load_mass_kg,
                speed_rad_s: t.speed_rad_s,
                phase_rad: t.phase_rad,
                displacement: t.displacement,
                velocity: t.velocity,
                acceleration: t.acceleration,
            };
            let _ = truth_pub.send_copy(g);
        }
        summary.frames += 1;
        summary.simulated_s = t_end - t_first;
        if last_cleanup.elapsed() >= Duration::from_secs(1) {
            // Dead subscribers would otherwise hold buffer space (and block backpressure).
            let _ = node.try_cleanup_dead_nodes();
            last_cleanup = Instant::now();
        }
        if last_summary.elapsed() >= cfg.summary_every {
            let wall = start.elapsed().as_secs_f64();
            tracing::info!(
                frames = summary.frames,
                simulated_s = summary.simulated_s,
                real_time_factor = summary.simulated_s / wall.max(1e-9),
                dropped = summary.dropped,
                subscribers,
                "producer running"
            );
            last_summary = Instant::now();
        }
    }
    watchdog.stopping();
    summary.wall_s = start.elapsed().as_secs_f64();
    tracing::info!(
        frames = summary.frames,
        simulated_s = summary.simulated_s,
        wall_s = summary.wall_s,
        real_time_factor = summary.real_time_factor(),
        dropped = summary.dropped,
        interrupted = summary.interrupted,
        "producer finished"
    );
    Ok(summary)
}

/// Paced: the next frame's work (simulating it, or reading it from a recording) begins half a
/// period after this one is published, not at once. A plant's acquisition fills its frames by
/// DMA and takes no CPU when a frame lands; a simulator that began the next frame at once took
/// ~150 µs of CPU exactly when the estimator and the alarm work on this one (on 2 cores it held
/// the estimator off for that long: docs/latency.md "Wake modes"). None when the work would not
/// fit in the other half with a fourfold margin: it then begins at once, as before.
fn next_work_at(published: Instant, period_s: f64, work: Duration) -> Option<Instant> {
    let half = Duration::try_from_secs_f64(period_s / 2.0).ok()?;
    (work.saturating_mul(4) < half).then(|| published + half)
}

/// How closely [`sleep_until`] meets its time.
#[derive(Clone, Copy, PartialEq)]
enum Precision {
    /// The last 200 µs spun: a frame's publication.
    Spin,
    /// The kernel's wake-up, no spin: the next frame's work (no CPU spent waiting).
    Rough,
}

/// Sleeps until `due` (absolute), waking for shutdown and the watchdog.
fn sleep_until(due: Instant, precision: Precision, shutdown: &AtomicBool, watchdog: &mut Watchdog) {
    loop {
        watchdog.ping();
        let now = Instant::now();
        if now >= due || shutdown.load(Ordering::Relaxed) {
            return;
        }
        let left = due - now;
        if precision == Precision::Rough {
            std::thread::sleep(left.min(Duration::from_millis(50)));
        } else if left > Duration::from_micros(300) {
            std::thread::sleep((left - Duration::from_micros(200)).min(Duration::from_millis(50)));
        } else {
            std::hint::spin_loop();
        }
    }
}
