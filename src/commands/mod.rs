//! One module per subcommand.

pub mod alarms;
pub mod commission;
pub mod evaluate;
pub mod hmi_user;
pub mod iox2_config;
pub mod operator;
pub mod plant_view;
pub mod record;
pub mod reproduce;
pub mod run;
pub mod steady;

use std::path::Path;

use anyhow::Context;
use springwatch_model::ScreenParams;

/// The screen file given, or the embedded paper screen.
pub fn load_screen(path: Option<&Path>) -> anyhow::Result<ScreenParams> {
    match path {
        Some(p) => ScreenParams::load(p).with_context(|| format!("loading screen file {}", p.display())),
        None => Ok(ScreenParams::slk3661w()),
    }
}

/// The screen file given (or the paper's), under `name` if one is given (`--screen-name`).
pub fn load_screen_as(path: Option<&Path>, name: Option<&str>) -> anyhow::Result<ScreenParams> {
    let screen = load_screen(path)?;
    match name {
        Some(n) => Ok(screen.renamed(n, "--screen-name")?),
        None => Ok(screen),
    }
}
