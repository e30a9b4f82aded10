//! springwatch-estimator: online stiffness identification process.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::bail;
use clap::Parser;
use springwatch::pipeline::PipelineConfig;
use springwatch_estimator::process::{EstimatorProcessConfig, WaitMode, run};
use springwatch_wire::ipc::{DEFAULT_PREFIX, IpcSettings};

/// Subscribes to sensor frames and publishes stiffness estimates with uncertainty.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Screen file (nominal geometry, mass, inertia, damping, exciter); the paper's SLK3661W if omitted.
    #[arg(long)]
    screen: Option<PathBuf>,
    /// Pipeline settings (configs/pipeline.toml); defaults if omitted.
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value = DEFAULT_PREFIX)]
    prefix: String,
    /// Spin on the frame subscriber instead of sleeping until the producer's event.
    #[arg(long)]
    busy_poll: bool,
    /// Exit after the last frame of a scenario or recording.
    #[arg(long)]
    exit_on_end: bool,
    /// Frames stopped for this long: the stream is stale, s.
    #[arg(long, default_value_t = 0.5)]
    stale_after_s: f64,
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init_tracing("info");
    let args = Args::parse();
    let shutdown = springwatch::proc::shutdown_flag()?;
    let screen = springwatch::commands::load_screen(args.screen.as_deref())?;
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
    };
    let s = run(cfg, &shutdown)?;
    println!(
        "{}",
        serde_json::json!({"frames": s.frames, "frames_lost": s.frames_lost, "estimates": s.estimates, "estimates_dropped": s.estimates_dropped})
    );
    Ok(())
}
