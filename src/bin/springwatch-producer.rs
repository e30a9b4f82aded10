//! springwatch-producer: the plant stand-in process.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Parser;
use springwatch_producer::Scenario;
use springwatch_producer::process::{Pacing, ProducerConfig, Source, run};
use springwatch_wire::ipc::{DEFAULT_PREFIX, IpcSettings};

/// Simulates (or replays) the screen and publishes twelve accelerometers and a tachometer.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Screen file; the scenario's, else the paper's SLK3661W.
    #[arg(long)]
    screen: Option<PathBuf>,
    /// Scenario file; the embedded demo if neither this nor --replay is given.
    #[arg(long, conflicts_with = "replay")]
    scenario: Option<PathBuf>,
    /// Replay a recording (springwatch record) instead of simulating.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Publish at N × real time.
    #[arg(long, conflicts_with = "max_speed")]
    speed: Option<f64>,
    /// As fast as the subscribers take it (waits for them: no frame is lost).
    #[arg(long)]
    max_speed: bool,
    /// iceoryx2 prefix: processes with the same prefix talk to each other.
    #[arg(long, default_value = DEFAULT_PREFIX)]
    prefix: String,
    /// Wait up to this long for a first subscriber before starting, s.
    #[arg(long, default_value_t = 0.0)]
    wait_for_subscriber_s: f64,
    /// Log a summary this often, s.
    #[arg(long, default_value_t = 5.0)]
    summary_s: f64,
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init_tracing("info");
    let args = Args::parse();
    let shutdown = springwatch::proc::shutdown_flag()?;
    let (source, scenario_screen) = match (&args.scenario, &args.replay) {
        (_, Some(r)) => (Source::Replay(r.clone()), None),
        (Some(p), None) => {
            let sc = Scenario::load(p).with_context(|| format!("loading scenario {}", p.display()))?;
            let screen = sc.screen.clone();
            (Source::Simulate(Box::new(sc)), screen)
        }
        (None, None) => (Source::Simulate(Box::new(Scenario::demo()?)), None),
    };
    let screen = springwatch::commands::load_screen(args.screen.as_deref().or(scenario_screen.as_deref()))?;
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
    let summary = run(cfg, &shutdown)?;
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
