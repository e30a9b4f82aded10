//! The three processes' entry points, shared by their own binaries (`springwatch-producer`,
//! `springwatch-estimator`, `springwatch-alarm`) and by the launcher, which starts them from
//! itself (`springwatch producer|estimator|alarm`, hidden) when the binaries are not installed
//! beside it.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use springwatch_alarm::process::{AlarmProcessConfig, default_journal};
use springwatch_estimator::process::{EstimatorProcessConfig, WaitMode};
use springwatch_producer::Scenario;
use springwatch_producer::process::{Pacing, ProducerConfig, Source};
use springwatch_wire::ipc::{DEFAULT_PREFIX, IpcSettings};

use crate::pipeline::PipelineConfig;

/// Simulates (or replays) the screen and publishes twelve accelerometers and a tachometer.
#[derive(Debug, Clone, clap::Args)]
pub struct ProducerArgs {
    /// Screen file; the scenario's, else the paper's SLK3661W.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// Scenario file; the embedded demo if neither this nor --replay is given.
    #[arg(long, conflicts_with = "replay")]
    pub scenario: Option<PathBuf>,
    /// Replay a recording (springwatch record) instead of simulating.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Publish at N × real time.
    #[arg(long, conflicts_with = "max_speed")]
    pub speed: Option<f64>,
    /// As fast as the subscribers take it (waits for them: no frame is lost).
    #[arg(long)]
    pub max_speed: bool,
    /// iceoryx2 prefix: processes with the same prefix talk to each other.
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Wait up to this long for a first subscriber before starting, s.
    #[arg(long, default_value_t = 0.0)]
    pub wait_for_subscriber_s: f64,
    /// Log a summary this often, s.
    #[arg(long, default_value_t = 5.0)]
    pub summary_s: f64,
}

pub fn producer(args: &ProducerArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let (source, scenario_screen) = match (&args.scenario, &args.replay) {
        (_, Some(r)) => (Source::Replay(r.clone()), None),
        (Some(p), None) => {
            let sc = Scenario::load(p).with_context(|| format!("loading scenario {}", p.display()))?;
            let screen = sc.screen.clone();
            (Source::Simulate(Box::new(sc)), screen)
        }
        (None, None) => (Source::Simulate(Box::new(Scenario::demo()?)), None),
    };
    let screen = crate::commands::load_screen(args.screen.as_deref().or(scenario_screen.as_deref()))?;
    let pacing = match (args.speed, args.max_speed) {
        (_, true) => Pacing::MaxSpeed,
        (Some(s), false) if s.is_finite() && s > 0.0 => Pacing::Paced { speed: s },
        (Some(s), false) => bail!("--speed {s}: must be a number > 0"),
        (None, false) => Pacing::Paced { speed: 1.0 },
    };
    if !(args.wait_for_subscriber_s.is_finite() && args.wait_for_subscriber_s >= 0.0) {
        bail!("--wait-for-subscriber-s must be >= 0");
    }
    if !(args.summary_s.is_finite() && args.summary_s > 0.0) {
        bail!("--summary-s must be > 0");
    }
    let cfg = ProducerConfig {
        screen,
        source,
        pacing,
        ipc: IpcSettings::new(&args.prefix)?,
        summary_every: Duration::from_secs_f64(args.summary_s),
        wait_for_subscriber: Duration::from_secs_f64(args.wait_for_subscriber_s),
    };
    let summary = springwatch_producer::process::run(cfg, &shutdown)?;
    println!(
        "{}",
        serde_json::json!({
            "frames": summary.frames,
            "simulated_s": summary.simulated_s,
            "wall_s": summary.wall_s,
            "real_time_factor": summary.real_time_factor(),
            "dropped": summary.dropped,
            "interrupted": summary.interrupted,
        })
    );
    Ok(())
}

/// Subscribes to sensor frames and publishes stiffness estimates with uncertainty.
#[derive(Debug, Clone, clap::Args)]
pub struct EstimatorArgs {
    /// Screen file (nominal geometry, mass, inertia, damping, exciter); the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// Pipeline settings (configs/pipeline.toml); defaults if omitted.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Spin on the frame subscriber instead of sleeping until the producer's event.
    #[arg(long)]
    pub busy_poll: bool,
    /// Exit after the last frame of a scenario or recording.
    #[arg(long)]
    pub exit_on_end: bool,
    /// Frames stopped for this long: the stream is stale, s.
    #[arg(long, default_value_t = 0.5)]
    pub stale_after_s: f64,
    /// At exit, write the frame hop and processing latency percentiles here (JSON).
    #[arg(long)]
    pub latency_json: Option<PathBuf>,
    /// The plant's commissioning baseline (`springwatch commission`): sensors, force, damping and
    /// inertia as commissioned, and every spring's change against it. Without it the estimator
    /// runs uncommissioned.
    #[arg(long)]
    pub baseline: Option<PathBuf>,
}

pub fn estimator(args: &EstimatorArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let screen = crate::commands::load_screen(args.screen.as_deref())?;
    let pipeline = PipelineConfig::load_or_default(args.config.as_deref())?;
    if !(args.stale_after_s.is_finite() && args.stale_after_s > 0.0) {
        bail!("--stale-after-s must be > 0");
    }
    let cfg = EstimatorProcessConfig {
        screen,
        estimator: pipeline.estimator,
        ipc: IpcSettings::new(&args.prefix)?,
        wait: if args.busy_poll {
            WaitMode::BusyPoll
        } else {
            WaitMode::Event
        },
        status_every: Duration::from_millis(100),
        stale_after: Duration::from_secs_f64(args.stale_after_s),
        startup_grace: Duration::from_secs(5),
        exit_on_end: args.exit_on_end,
        latency_json: args.latency_json.clone(),
        baseline: match &args.baseline {
            Some(p) => Some((
                springwatch_estimator::baseline::Baseline::load(p)?,
                p.display().to_string(),
            )),
            None => None,
        },
    };
    let s = springwatch_estimator::process::run(cfg, &shutdown)?;
    println!(
        "{}",
        serde_json::json!({"frames": s.frames, "frames_lost": s.frames_lost, "estimates": s.estimates, "estimates_dropped": s.estimates_dropped})
    );
    Ok(())
}

/// Turns stiffness estimates and stream health into ISA-18.2 alarms, journalled before they
/// are published.
#[derive(Debug, Clone, clap::Args)]
pub struct AlarmArgs {
    /// Screen file; the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// Pipeline settings (configs/pipeline.toml); defaults if omitted.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// The journal (JSON Lines); default: the user's state directory, per prefix and screen.
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// At exit, write the estimate hop, processing and frame-to-decision latency percentiles here.
    #[arg(long)]
    pub latency_json: Option<PathBuf>,
}

pub fn alarm(args: &AlarmArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let screen = crate::commands::load_screen(args.screen.as_deref())?;
    let pipeline = PipelineConfig::load_or_default(args.config.as_deref())?;
    let journal = args
        .journal
        .clone()
        .unwrap_or_else(|| default_journal(&args.prefix, &screen.name));
    let cfg = AlarmProcessConfig {
        screen,
        alarm: pipeline.alarm,
        ipc: IpcSettings::new(&args.prefix)?,
        journal,
        liveness_every: Duration::from_millis(100),
        latency_json: args.latency_json.clone(),
    };
    let s = springwatch_alarm::process::run(cfg, &shutdown)?;
    println!(
        "{}",
        serde_json::json!({"estimates": s.estimates, "events": s.events, "restored": s.restored, "commands": s.commands})
    );
    Ok(())
}
