//! springwatch-alarm: plant-grade alarm states, health alarms, a durable journal, operator actions.

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use springwatch::pipeline::PipelineConfig;
use springwatch_alarm::process::{AlarmProcessConfig, default_journal, run};
use springwatch_wire::ipc::{DEFAULT_PREFIX, IpcSettings};

/// Turns stiffness estimates and stream health into ISA-18.2 alarms, journalled before they
/// are published.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Screen file; the paper's SLK3661W if omitted.
    #[arg(long)]
    screen: Option<PathBuf>,
    /// Pipeline settings (configs/pipeline.toml); defaults if omitted.
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, default_value = DEFAULT_PREFIX)]
    prefix: String,
    /// The journal (JSON Lines); default: the user's state directory, per prefix and screen.
    #[arg(long)]
    journal: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init_tracing("info");
    let args = Args::parse();
    let shutdown = springwatch::proc::shutdown_flag()?;
    let screen = springwatch::commands::load_screen(args.screen.as_deref())?;
    let pipeline = PipelineConfig::load_or_default(args.config.as_deref())?;
    let journal = args
        .journal
        .unwrap_or_else(|| default_journal(&args.prefix, &screen.name));
    let cfg = AlarmProcessConfig {
        screen,
        alarm: pipeline.alarm,
        ipc: IpcSettings::new(&args.prefix)?,
        journal,
        liveness_every: Duration::from_millis(100),
    };
    let s = run(cfg, &shutdown)?;
    println!(
        "{}",
        serde_json::json!({"estimates": s.estimates, "events": s.events, "restored": s.restored, "commands": s.commands})
    );
    Ok(())
}
