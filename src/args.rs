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
    /// This screen's name on the plant (its services, journal and Sparkplug device), when one
    /// screen file serves several screens; default: the screen file's `name`.
    #[arg(long)]
    pub screen_name: Option<String>,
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

/// Slowest and fastest `--speed` (× real time): slower, one second of plant time would take
/// hours; any faster is `--max-speed`.
pub const MIN_SPEED: f64 = 1e-3;
pub const MAX_SPEED: f64 = 1e6;

/// `--speed N` / `--max-speed` checked: `None` is as fast as possible, `default` applies when
/// neither is given.
pub fn checked_speed(speed: Option<f64>, max_speed: bool, default: f64) -> anyhow::Result<Option<f64>> {
    match (speed, max_speed) {
        (_, true) => Ok(None),
        (Some(s), false) if (MIN_SPEED..=MAX_SPEED).contains(&s) => Ok(Some(s)),
        (Some(s), false) => bail!("--speed {s}: must be a number from {MIN_SPEED} to {MAX_SPEED}"),
        (None, false) => Ok(Some(default)),
    }
}

/// Longest duration any option or file gives, s: a year. Beyond it nothing useful waits, and
/// clock arithmetic (`Instant` + `Duration`) could overflow.
pub const MAX_DURATION_S: f64 = springwatch_wire::alarm::MAX_COMMAND_DURATION_S;

/// A duration option checked: a finite number of seconds from `min_s` to [`MAX_DURATION_S`],
/// the option named in the error.
pub fn duration_option(option: &str, seconds: f64, min_s: f64) -> anyhow::Result<std::time::Duration> {
    if !(seconds.is_finite() && seconds >= min_s && seconds <= MAX_DURATION_S) {
        bail!("{option} {seconds}: must be a number of seconds from {min_s} to {MAX_DURATION_S}");
    }
    Ok(std::time::Duration::from_secs_f64(seconds))
}
