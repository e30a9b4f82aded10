//! Command-line arguments that several commands share, flattened into each with
//! `#[command(flatten)]` (same flag names, defaults and help texts in every command).

use std::path::PathBuf;

use anyhow::bail;
use springwatch_wire::ipc::DEFAULT_PREFIX;

/// `--prefix`: the iceoryx2 prefix (processes with the same prefix talk to each other).
#[derive(Debug, Clone, clap::Args)]
pub struct PrefixArg {
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
}

/// `--prefix` and `--screen`: which running pipeline an operator tool talks to (the screen's
/// name selects the services).
#[derive(Debug, Clone, clap::Args)]
pub struct PipelineTarget {
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    #[arg(long)]
    pub screen: Option<PathBuf>,
}

/// `--config` and `--prefix` of the estimator and the alarm process.
#[derive(Debug, Clone, clap::Args)]
pub struct DaemonSettings {
    /// Pipeline settings (configs/pipeline.toml); defaults if omitted.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
}

/// `--speed N` / `--max-speed` checked: `None` is as fast as possible, `default` applies when
/// neither is given.
pub fn checked_speed(speed: Option<f64>, max_speed: bool, default: f64) -> anyhow::Result<Option<f64>> {
    match (speed, max_speed) {
        (_, true) => Ok(None),
        (Some(s), false) if s.is_finite() && s > 0.0 => Ok(Some(s)),
        (Some(s), false) => bail!("--speed {s}: must be a number > 0"),
        (None, false) => Ok(Some(default)),
    }
}
