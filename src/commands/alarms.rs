//! `springwatch alarms`: current alarms and their history, from the journal.

use std::path::PathBuf;

use springwatch_alarm::journal;
use springwatch_alarm::process::default_journal;
use springwatch_alarm::{AlarmConfig, AlarmCore};

use crate::args::PipelineTarget;

#[derive(Debug, clap::Args)]
pub struct AlarmsArgs {
    /// The journal; default: the one of --prefix and --screen.
    #[arg(long)]
    pub journal: Option<PathBuf>,
    #[command(flatten)]
    pub target: PipelineTarget,
    /// How many history events to show (most recent).
    #[arg(long, default_value_t = 20)]
    pub history: usize,
    /// Print one JSON object: {"current": [...], "history": [...]}.
    #[arg(long)]
    pub json: bool,
}

fn when(unix_ms: u64) -> String {
    if unix_ms == 0 {
        return "-".into();
    }
    let secs = (unix_ms / 1000) as i64;
    let days = secs.div_euclid(86400);
    let rem = secs.rem_euclid(86400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm), UTC.
    let z = days + 719468;
    let era = z.div_euclid(146097);
    let doe = z.rem_euclid(146097);
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if m <= 2 { y + 1 } else { y };
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02} UTC",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

pub fn run(args: &AlarmsArgs) -> anyhow::Result<()> {
    let screen = super::load_screen_as(args.target.screen.as_deref(), args.target.screen_name.as_deref())?;
    let path = args
        .journal
        .clone()
        .unwrap_or_else(|| default_journal(&args.target.prefix, &screen.name));
    let contents = journal::read(&path)?;
    if let Some(journal::TornTail { line, offset, bytes }) = contents.torn {
        eprintln!(
            "warning: {}: damaged tail from line {line} (byte {offset}, {bytes} bytes) skipped",
            path.display()
        );
    }
    let mut core = AlarmCore::new(&screen, AlarmConfig::default());
    core.restore(&contents.entries);
    let current: Vec<_> = core.snapshot().into_iter().filter(|v| v.state != "normal").collect();
    let history: Vec<_> = contents
        .entries
        .iter()
        .rev()
        .take(args.history)
        .rev()
        .cloned()
        .collect();
    if args.json {
        println!(
            "{}",
            serde_json::json!({"journal": path.display().to_string(), "current": current, "history": history})
        );
        return Ok(());
    }
    println!("journal {} ({} events)", path.display(), contents.entries.len());
    if current.is_empty() {
        println!("no alarms: everything normal");
    } else {
        println!(
            "{:<22} {:<34} {:<9} {:>16}  since",
            "source", "state", "priority", "loss ± σ"
        );
        for v in &current {
            let loss = if v.kind == "spring" {
                format!("{:.1} % ± {:.1} %", 100.0 * v.loss, 100.0 * v.loss_sigma)
            } else {
                String::new()
            };
            println!(
                "{:<22} {:<34} {:<9} {:>16}  {}",
                v.source,
                v.state,
                v.priority,
                loss,
                when(v.first_crossed_unix_ms)
            );
        }
    }
    if !history.is_empty() {
        println!("\nhistory (last {}):", history.len());
        for t in &history {
            let who = if t.operator.is_empty() {
                String::new()
            } else {
                format!(" by {}", t.operator)
            };
            println!(
                "  #{:<5} {}  {:<20} {:>14} → {:<34} {:<8} {}{}{}",
                t.seq,
                when(t.unix_ms),
                t.source,
                t.previous_state,
                t.state,
                t.priority,
                t.action,
                who,
                if t.kind == "spring" && !t.opinion.is_empty() {
                    format!(
                        "  [amplitudes: {}{}]",
                        t.opinion,
                        if t.opinion_agrees { ", agrees" } else { ", DISAGREES" }
                    )
                } else {
                    String::new()
                }
            );
        }
    }
    Ok(())
}
