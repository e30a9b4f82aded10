//! Operator actions sent to the running alarm process over iceoryx2 request-response:
//! `springwatch ack k1y`, `shelve k1y --for 8h`, `unshelve`, `out-of-service`, `in-service`.

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use springwatch_alarm::process::unix_ms;
use springwatch_wire::alarm::{
    AlarmState, OPERATOR_COMMAND_VERSION, OperatorAction, OperatorCommand, get_str, put_str,
};
use springwatch_wire::ipc::{self, IoxResultExt, IpcSettings, ServiceNames};

use crate::args::PipelineTarget;

#[derive(Debug, clap::Args)]
pub struct OperatorArgs {
    /// The alarm: k1y, k1x+k2x, sensor:2y, stream, process:estimator, …
    pub source: String,
    /// Who acts (journalled); default: $USER.
    #[arg(long)]
    pub operator: Option<String>,
    #[command(flatten)]
    pub target: PipelineTarget,
    /// How long to wait for the alarm process, s.
    #[arg(long, default_value_t = 3.0)]
    pub timeout_s: f64,
}

#[derive(Debug, clap::Args)]
pub struct ShelveArgs {
    #[command(flatten)]
    pub common: OperatorArgs,
    /// How long: 90s, 30m, 8h, 2d.
    #[arg(long = "for", value_parser = parse_duration)]
    pub duration: Duration,
}

/// Parses `90s`, `30m`, `8h`, `2d` (or plain seconds).
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let (num, unit) = s
        .find(|c: char| c.is_ascii_alphabetic())
        .map(|i| s.split_at(i))
        .unwrap_or((s, "s"));
    let n: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("`{s}`: expected a duration like 90s, 30m, 8h or 2d"))?;
    let scale = match unit {
        "s" => 1.0,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        "d" => 86400.0,
        _ => return Err(format!("`{s}`: unit must be s, m, h or d")),
    };
    let secs = n * scale;
    if !(secs.is_finite() && secs > 0.0 && secs <= crate::args::MAX_DURATION_S) {
        return Err(format!("`{s}`: must be longer than zero and at most a year"));
    }
    Ok(Duration::from_secs_f64(secs))
}

/// An id for one request, the same in all its resends: random (std's randomly keyed hasher
/// over the pid and the clock), never 0.
fn new_request_id() -> u64 {
    use std::hash::BuildHasher;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    std::collections::hash_map::RandomState::new()
        .hash_one((std::process::id(), nanos))
        .max(1)
}

/// Sends one command and waits for the reply.
pub fn send(args: &OperatorArgs, action: OperatorAction, duration_s: f64) -> anyhow::Result<()> {
    let timeout = crate::args::duration_option("--timeout-s", args.timeout_s, 0.1)?;
    let screen = super::load_screen_as(args.target.screen.as_deref(), args.target.screen_name.as_deref())?;
    let settings = IpcSettings::new(&args.target.prefix)?;
    let names = ServiceNames::new(&screen.name);
    let node = settings.node(ipc::node_names::OPERATOR)?;
    let service = ipc::command_service(&node, &names)?;
    let client = ipc::command_client(&service)?;
    let operator = args
        .operator
        .clone()
        .or_else(|| std::env::var("USER").ok())
        .unwrap_or_else(|| "operator".into());
    let mut cmd = OperatorCommand {
        version: OPERATOR_COMMAND_VERSION,
        action: action.into(),
        source: [0; 32],
        operator: [0; 32],
        duration_s,
        issued_unix_ms: unix_ms(),
        request_id: new_request_id(),
        reason: [0; 64],
    };
    put_str(&mut cmd.source, &args.source);
    put_str(&mut cmd.operator, &operator);
    let start = Instant::now();
    // The server may not be connected to a fresh client at once: retry until it answers.
    loop {
        let pending = client.send_copy(cmd).iox("send command")?;
        let attempt = Instant::now();
        while attempt.elapsed() < Duration::from_millis(500) {
            if let Some(reply) = pending.receive().iox("receive reply")? {
                if reply.version != OPERATOR_COMMAND_VERSION {
                    bail!(
                        "{action} {}: the alarm process answered in version {}, this build speaks {}",
                        args.source,
                        reply.version,
                        OPERATOR_COMMAND_VERSION
                    );
                }
                if reply.request_id != cmd.request_id {
                    // Not the answer to this request (an alarm process of another build).
                    tracing::warn!(id = reply.request_id, "a reply to another request: ignored");
                    continue;
                }
                let msg = get_str(&reply.message);
                if reply.ok == 1 {
                    // The reply's state code is read once, here; one this build does not know is
                    // named as such, not shown as a state.
                    let state = AlarmState::try_from(reply.state)
                        .map(|s| s.to_string())
                        .unwrap_or_else(|e| e.to_string());
                    println!("{action} {}: {state} (by {operator})", args.source);
                    return Ok(());
                }
                bail!("{action} {}: refused: {msg}", args.source);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        if start.elapsed() > timeout {
            bail!(
                "no alarm process answered on prefix `{}` within {:.1} s (is springwatch-alarm running?)",
                args.target.prefix,
                args.timeout_s
            );
        }
    }
}

pub fn ack(a: &OperatorArgs) -> anyhow::Result<()> {
    send(a, OperatorAction::Ack, 0.0)
}

pub fn shelve(a: &ShelveArgs) -> anyhow::Result<()> {
    send(&a.common, OperatorAction::Shelve, a.duration.as_secs_f64()).context("shelve")
}

pub fn unshelve(a: &OperatorArgs) -> anyhow::Result<()> {
    send(a, OperatorAction::Unshelve, 0.0)
}

pub fn out_of_service(a: &OperatorArgs) -> anyhow::Result<()> {
    send(a, OperatorAction::OutOfService, 0.0)
}

pub fn in_service(a: &OperatorArgs) -> anyhow::Result<()> {
    send(a, OperatorAction::InService, 0.0)
}
