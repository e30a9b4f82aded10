//! `springwatch run`: the whole pipeline with one command. Starts the producer, the estimator
//! and the alarm process as separate children on a private iceoryx2 prefix, supervises them (a
//! child that dies is restarted with backoff after its stale resources are cleaned up), forwards
//! SIGINT/SIGTERM, shows progress, and ends with a summary.
//!
//! [`run`] reads as: arguments → `RunPlan` → [`Supervisor`] → [`RunSummary`].

mod progress;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::Serialize;
use springwatch_alarm::{Transition, journal};
use springwatch_model::{ScreenParams, SpringId};
use springwatch_producer::Scenario;
use springwatch_wire::estimate::StiffnessEstimate;
use springwatch_wire::frame::RefusedFrames;
use springwatch_wire::ipc::{self, IpcSettings};

use self::progress::{PipelineTap, Progress};
use crate::args::checked_speed;
use crate::daemons::{AlarmSummaryLine, EstimatorSummaryLine, ProducerSummaryLine};
use crate::evaluate::{AlarmEpisode, episodes};
use crate::supervisor::{Child, Role, Supervisor};

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Screen file; else the one the scenario names; else the paper's SLK3661W.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// Scenario file; the embedded demo (healthy, then k1y breaks) if omitted.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Run at N × real time (the demo defaults to 4×, a scenario to real time).
    #[arg(long, conflicts_with = "max_speed")]
    pub speed: Option<f64>,
    /// As fast as the pipeline takes it.
    #[arg(long)]
    pub max_speed: bool,
    /// Write a summary of the run as JSON.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
    /// Pipeline settings (configs/pipeline.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// iceoryx2 prefix (default: a private one for this run).
    #[arg(long)]
    pub prefix: Option<String>,
    /// The alarm journal (default: a fresh one in this run's directory).
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// Keep the children's logs here (default: this run's directory, removed at the end).
    #[arg(long)]
    pub log_dir: Option<PathBuf>,
    /// Write the children's process ids here as JSON (updated on every restart).
    #[arg(long)]
    pub pid_file: Option<PathBuf>,
    /// The estimator runs commissioned with this baseline (`springwatch commission`).
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// A child that sends no watchdog ping for this long is killed and restarted, s.
    #[arg(long, default_value_t = DEFAULT_WATCHDOG_S)]
    pub watchdog_s: f64,
    /// Publish to the plant's MQTT broker (Sparkplug B): starts and supervises springwatch-mqtt.
    #[command(flatten)]
    pub mqtt: crate::daemons::MqttOptions,
    /// Serve the live view (a web page) on ADDR:PORT: starts and supervises springwatch-hmi.
    #[arg(long, value_name = "ADDR:PORT")]
    pub hmi: Option<String>,
    /// The HMI's users (who may acknowledge and shelve), a users file (`springwatch hmi-user`).
    #[arg(long, requires = "hmi")]
    pub hmi_users: Option<PathBuf>,
    /// When the stream has ended, keep the alarm process, the MQTT bridge and the live view up
    /// until Ctrl-C: to look at the result in the browser, and acknowledge it.
    #[arg(long)]
    pub stay: bool,
}

/// The children ping four times per timeout; 5 s leaves a loaded 2-core machine room.
pub const DEFAULT_WATCHDOG_S: f64 = 5.0;

impl RunArgs {
    /// No options: the embedded demo.
    pub fn demo() -> RunArgs {
        RunArgs {
            screen: None,
            scenario: None,
            speed: None,
            max_speed: false,
            summary_json: None,
            config: None,
            prefix: None,
            journal: None,
            log_dir: None,
            pid_file: None,
            baseline: None,
            watchdog_s: DEFAULT_WATCHDOG_S,
            mqtt: crate::daemons::MqttOptions::default(),
            hmi: None,
            hmi_users: None,
            stay: false,
        }
    }
}

/// What one run is: the scenario and screen, where it keeps its files, and each child's
/// command line.
struct RunPlan {
    scenario: Scenario,
    screen: ScreenParams,
    prefix: String,
    settings: IpcSettings,
    run_dir: PathBuf,
    log_dir: PathBuf,
    journal_path: PathBuf,
    /// N × real time; `None`: max speed.
    speed: Option<f64>,
    producer_args: Vec<String>,
    estimator_args: Vec<String>,
    alarm_args: Vec<String>,
    /// The bridge's, when there is a broker (`--mqtt` or `[mqtt] url`).
    mqtt_args: Option<Vec<String>>,
    /// The HMI's, with `--hmi`.
    hmi_args: Option<Vec<String>>,
    /// `--hmi`: where the live view is served.
    hmi_bind: Option<String>,
    /// `--stay`.
    stay: bool,
}

impl RunPlan {
    fn new(args: &RunArgs) -> anyhow::Result<RunPlan> {
        let demo = args.scenario.is_none();
        let scenario = match &args.scenario {
            Some(p) => Scenario::load(p).with_context(|| format!("loading scenario {}", p.display()))?,
            None => Scenario::demo()?,
        };
        let screen_path = args.screen.clone().or(scenario.screen.clone());
        let screen = super::load_screen(screen_path.as_deref())?;
        let pipeline = crate::pipeline::PipelineConfig::load_or_default(args.config.as_deref())?;
        let prefix = args
            .prefix
            .clone()
            .unwrap_or_else(|| format!("run{}", std::process::id()));
        let settings = IpcSettings::new(&prefix)?;
        // What a killed earlier run on this prefix left is removed; a prefix in use is refused
        // before any of its files is touched.
        ipc::claim_prefix(&settings)?;
        let run_dir = std::env::temp_dir().join(format!("springwatch-run-{prefix}"));
        std::fs::create_dir_all(&run_dir).context("creating the run directory")?;
        let log_dir = args.log_dir.clone().unwrap_or_else(|| run_dir.join("logs"));
        std::fs::create_dir_all(&log_dir).context("creating the log directory")?;
        let journal_path = args.journal.clone().unwrap_or_else(|| run_dir.join("alarms.jsonl"));
        if args.journal.is_none() {
            let _ = std::fs::remove_file(&journal_path);
        }
        let speed = checked_speed(args.speed, args.max_speed, if demo { 4.0 } else { 1.0 })?;

        let mut common = vec!["--prefix".to_string(), prefix.clone()];
        if let Some(s) = &screen_path {
            common.extend(["--screen".into(), s.display().to_string()]);
        }
        let mut producer_args = common.clone();
        if let Some(sc) = &args.scenario {
            producer_args.extend(["--scenario".into(), sc.display().to_string()]);
        }
        match speed {
            Some(s) => producer_args.extend(["--speed".into(), s.to_string()]),
            None => producer_args.push("--max-speed".into()),
        }
        producer_args.extend(["--wait-for-subscriber-s".into(), "10".into()]);
        let mut estimator_args = common.clone();
        estimator_args.push("--exit-on-end".into());
        let mut alarm_args = common.clone();
        alarm_args.extend(["--journal".into(), journal_path.display().to_string()]);
        if let Some(c) = &args.config {
            estimator_args.extend(["--config".into(), c.display().to_string()]);
            alarm_args.extend(["--config".into(), c.display().to_string()]);
        }
        if let Some(b) = &args.baseline {
            check_baseline(b, &screen)?;
            estimator_args.extend(["--baseline".into(), b.display().to_string()]);
        }
        let mqtt_args = (args.mqtt.url.is_some() || pipeline.mqtt.url.is_some()).then(|| {
            let mut a = common.clone();
            a.extend(["--journal".into(), journal_path.display().to_string()]);
            a.extend(args.mqtt.to_args());
            if let Some(c) = &args.config {
                a.extend(["--config".into(), c.display().to_string()]);
            }
            a
        });
        let hmi_args = args.hmi.as_ref().map(|bind| {
            let mut a = common.clone();
            a.extend([
                "--journal".into(),
                journal_path.display().to_string(),
                "--bind".into(),
                bind.clone(),
            ]);
            if let Some(u) = &args.hmi_users {
                a.extend(["--users".into(), u.display().to_string()]);
            }
            if let Some(c) = &args.config {
                a.extend(["--config".into(), c.display().to_string()]);
            }
            a
        });
        Ok(RunPlan {
            scenario,
            screen,
            prefix,
            settings,
            run_dir,
            log_dir,
            journal_path,
            speed,
            producer_args,
            estimator_args,
            alarm_args,
            mqtt_args,
            hmi_args,
            hmi_bind: args.hmi.clone(),
            stay: args.stay,
        })
    }

    fn speed_text(&self) -> String {
        match self.speed {
            Some(s) => format!("{s}× real time"),
            None => "max speed".into(),
        }
    }
}

/// Checked here, once, with the reason: a baseline the estimator refuses would only show as an
/// estimator restarting with backoff.
fn check_baseline(path: &std::path::Path, screen: &ScreenParams) -> anyhow::Result<()> {
    let baseline = springwatch_estimator::baseline::Baseline::load(path)?;
    if baseline.screen != screen.name {
        anyhow::bail!(
            "{}: made for screen `{}`, not `{}`",
            path.display(),
            baseline.screen,
            screen.name
        );
    }
    Ok(())
}

pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let watchdog = crate::args::duration_option("--watchdog-s", args.watchdog_s, 0.1)?;
    let plan = RunPlan::new(args)?;
    let child = |role: Role, args: &[String]| {
        Child::new(role, args.to_vec(), &plan.log_dir).with_watchdog(&plan.run_dir, watchdog)
    };
    let mut supervisor = Supervisor::start(
        child(Role::Alarm, &plan.alarm_args)?,
        child(Role::Estimator, &plan.estimator_args)?,
        child(Role::Producer, &plan.producer_args)?,
        plan.settings.clone(),
        args.pid_file.clone(),
    )?;
    if let Some(a) = &plan.mqtt_args {
        supervisor.add(child(Role::Mqtt, a)?)?;
    }
    if let Some(a) = &plan.hmi_args {
        supervisor.add(child(Role::Hmi, a)?)?;
    }
    // The launcher listens too, for the progress display and the final estimates.
    let mut tap = PipelineTap::subscribe(&plan.settings, &plan.screen.name)?;
    let started = Instant::now();
    println!(
        "springwatch run: {} on {} (prefix {}), {}",
        plan.scenario.name,
        plan.screen.name,
        plan.prefix,
        plan.speed_text()
    );
    let interrupted = supervise(&plan, &mut supervisor, &mut tap, &shutdown, started)?;
    supervisor.stop();
    tap.drain_estimates();
    tap.drain_alarm_events();
    let last = tap.last_estimate;
    let seen = std::mem::take(&mut tap.seen);
    let seen_dropped = tap.seen_dropped;
    drop(tap);
    let _ = ipc::remove_run_resources(&plan.settings);

    let record = AlarmRecord::of(&plan.journal_path, seen.into(), seen_dropped);
    let summary = RunSummary::collect(&plan, &supervisor, last.as_ref(), &record, started, interrupted)?;
    print_summary(&summary, last.as_ref());
    if let Some(p) = &args.summary_json {
        std::fs::write(p, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if args.log_dir.is_none() && args.journal.is_none() {
        let _ = std::fs::remove_dir_all(&plan.run_dir);
    }
    if summary.journal_failures > 0 || summary.journal_error.is_some() {
        anyhow::bail!(
            "the alarm journal {} is incomplete ({} failed appends, {} events never written{}): \
             the alarms above include {} events seen only on the wire{}",
            plan.journal_path.display(),
            summary.journal_failures,
            summary.unjournalled,
            summary
                .journal_error
                .as_deref()
                .map(|e| format!("; {e}"))
                .unwrap_or_default(),
            summary.events_only_on_wire,
            if record.wire_dropped > 0 {
                format!(" (the oldest {} events on the wire were not kept)", record.wire_dropped)
            } else {
                String::new()
            }
        );
    }
    Ok(())
}

/// Supervises and shows progress until the end of the run; true if a signal ended it.
///
/// The end: the producer finished and the estimator processed the last frame (or 20 s went by
/// without it); the alarm process then gets a moment to decide on the last estimates.
fn supervise(
    plan: &RunPlan,
    supervisor: &mut Supervisor,
    tap: &mut PipelineTap,
    shutdown: &AtomicBool,
    started: Instant,
) -> anyhow::Result<bool> {
    let mut progress = Progress::new(plan.scenario.duration_s());
    let mut producer_done_at: Option<Instant> = None;
    let interrupted = loop {
        if shutdown.load(Ordering::Relaxed) {
            break true;
        }
        supervisor.supervise()?;
        if supervisor.is_finished(Role::Producer) && producer_done_at.is_none() {
            producer_done_at = Some(Instant::now());
        }
        if let Some(t) = producer_done_at
            && (supervisor.is_finished(Role::Estimator) || t.elapsed() > Duration::from_secs(20))
        {
            std::thread::sleep(Duration::from_millis(700));
            if plan.stay {
                progress.finish();
                return stay(plan, supervisor, shutdown);
            }
            break false;
        }
        progress.update(tap, started.elapsed().as_secs_f64());
        std::thread::sleep(Duration::from_millis(50));
    };
    progress.finish();
    Ok(interrupted)
}

/// `--stay`: the stream has ended; the alarm process, the bridge and the live view run on
/// (supervised as before) until a signal. The stream was not cut short: false.
fn stay(plan: &RunPlan, supervisor: &mut Supervisor, shutdown: &AtomicBool) -> anyhow::Result<bool> {
    let view = plan
        .hmi_bind
        .as_ref()
        .map(|bind| format!(", the live view at http://{bind}/"))
        .unwrap_or_default();
    println!("The stream has ended. The alarm process{view} stay up: Ctrl-C to end.");
    while !shutdown.load(Ordering::Relaxed) {
        supervisor.supervise()?;
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(false)
}

/// The run's alarm events: the journal's, completed by those the launcher saw published that
/// the journal lacks (it could not be written, or could not be read back).
struct AlarmRecord {
    transitions: Vec<Transition>,
    only_on_wire: u64,
    journal_error: Option<String>,
    /// Wire events the launcher let go of (its bound): the record may miss them.
    wire_dropped: u64,
}

impl AlarmRecord {
    fn of(journal_path: &std::path::Path, seen: Vec<Transition>, wire_dropped: u64) -> AlarmRecord {
        let (mut transitions, journal_error) = match journal::read(journal_path) {
            Ok(contents) => (contents.entries, None),
            Err(e) => (Vec::new(), Some(format!("reading it back: {e}"))),
        };
        let journalled: std::collections::BTreeSet<u64> = transitions.iter().map(|t| t.seq).collect();
        let missing: Vec<Transition> = seen.into_iter().filter(|t| !journalled.contains(&t.seq)).collect();
        let only_on_wire = missing.len() as u64;
        transitions.extend(missing);
        transitions.sort_by_key(|t| t.seq);
        AlarmRecord {
            transitions,
            only_on_wire,
            journal_error,
            wire_dropped,
        }
    }
}

/// The `--summary-json` object.
#[derive(Debug, Serialize)]
pub struct RunSummary {
    pub scenario: String,
    pub simulated_s: f64,
    pub wall_s: f64,
    pub restarts: BTreeMap<String, u32>,
    /// Of those restarts, the runs killed for sending no watchdog ping (hung or stopped).
    pub hangs: BTreeMap<String, u32>,
    pub frames: FrameCounts,
    pub final_estimates: BTreeMap<String, FinalEstimate>,
    pub alarms: Vec<AlarmEpisode>,
    pub notices: Vec<AlarmEpisode>,
    pub interrupted: bool,
    /// Alarm journal appends that failed, and events never journalled (from the alarm
    /// process's summaries): non-zero makes the run fail.
    pub journal_failures: u64,
    pub unjournalled: u64,
    /// Why the journal could not be read back at the end, if it could not.
    pub journal_error: Option<String>,
    /// Alarm events in `alarms`/`notices` known only from the wire (missing from the journal).
    pub events_only_on_wire: u64,
}

#[derive(Debug, Serialize)]
pub struct FrameCounts {
    pub published: u64,
    pub received_by_estimator: u64,
    /// Frames a subscriber's full buffer could not take (counted by the producer), plus frames
    /// the estimator found missing by sequence number.
    pub dropped: u64,
    /// Published but never received by any run of the estimator (dropped, or sent while it
    /// was restarting).
    pub not_received: u64,
    /// Received but refused by validation, in all and by reason.
    pub refused: u64,
    pub refused_by_reason: RefusedFrames,
    /// Times the sequence number went back.
    pub seq_backward: u64,
}

#[derive(Debug, Serialize)]
pub struct FinalEstimate {
    pub estimate: f64,
    pub sigma: f64,
    pub nominal: f64,
}

impl RunSummary {
    /// The children's summary lines (every run of each), the journal's episodes and the last
    /// estimate, after the children have stopped.
    fn collect(
        plan: &RunPlan,
        supervisor: &Supervisor,
        last: Option<&StiffnessEstimate>,
        record: &AlarmRecord,
        started: Instant,
        interrupted: bool,
    ) -> anyhow::Result<RunSummary> {
        let (alarms, notices) = episodes(&record.transitions);
        let producer: Vec<ProducerSummaryLine> = summaries_of(supervisor, Role::Producer)?;
        let estimator: Vec<EstimatorSummaryLine> = summaries_of(supervisor, Role::Estimator)?;
        let alarm: Vec<AlarmSummaryLine> = summaries_of(supervisor, Role::Alarm)?;
        let published = producer.iter().map(|s| s.frames).sum::<u64>();
        let received = estimator
            .iter()
            .map(|s| s.frames)
            .sum::<u64>()
            .max(last.map(|e| e.frames_received).unwrap_or(0));
        let dropped =
            producer.iter().map(|s| s.dropped).sum::<u64>() + estimator.iter().map(|s| s.frames_lost).sum::<u64>();
        let mut final_estimates = BTreeMap::new();
        if let Some(e) = last {
            for s in SpringId::all() {
                let p = e.springs[s.index()];
                final_estimates.insert(
                    s.to_string(),
                    FinalEstimate {
                        estimate: p.value,
                        sigma: p.sigma,
                        nominal: p.nominal,
                    },
                );
            }
        }
        Ok(RunSummary {
            scenario: plan.scenario.name.clone(),
            simulated_s: last.map(|e| e.t_s).unwrap_or(0.0),
            wall_s: started.elapsed().as_secs_f64(),
            restarts: supervisor.restarts(),
            hangs: supervisor.hangs(),
            frames: FrameCounts {
                published,
                received_by_estimator: received,
                dropped,
                not_received: published.saturating_sub(received),
                refused: estimator.iter().map(|s| s.frames_invalid).sum(),
                refused_by_reason: estimator.iter().fold(RefusedFrames::default(), |mut all, s| {
                    all.add(&s.frames_invalid_by_reason);
                    all
                }),
                seq_backward: estimator.iter().map(|s| s.seq_backward).sum(),
            },
            final_estimates,
            alarms,
            notices,
            interrupted,
            journal_failures: alarm.iter().map(|s| s.journal_failures).sum(),
            unjournalled: alarm.last().map(|s| s.unjournalled).unwrap_or(0),
            journal_error: record.journal_error.clone(),
            events_only_on_wire: record.only_on_wire,
        })
    }
}

fn summaries_of<T: serde::de::DeserializeOwned>(supervisor: &Supervisor, role: Role) -> anyhow::Result<Vec<T>> {
    match supervisor.child(role) {
        Some(child) => child.summaries(),
        None => Ok(Vec::new()),
    }
}

fn print_summary(s: &RunSummary, last: Option<&StiffnessEstimate>) {
    println!();
    println!(
        "{}: {:.1} s of plant time in {:.1} s{}",
        s.scenario,
        s.simulated_s,
        s.wall_s,
        if s.interrupted { " (interrupted)" } else { "" }
    );
    println!(
        "frames: {} published, {} received by the estimator, {} dropped, {} never received, {} refused, {} sequence resets; restarts: {}",
        s.frames.published,
        s.frames.received_by_estimator,
        s.frames.dropped,
        s.frames.not_received,
        s.frames.refused,
        s.frames.seq_backward,
        s.restarts
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if let Some(e) = last {
        println!("final estimates (vertical springs):");
        for spring in SpringId::vertical() {
            let p = e.springs[spring.index()];
            println!(
                "  {spring}  {:>10.0} N/m ± {:>6.0}  ({:+.1} % of nominal)",
                p.value,
                p.sigma,
                -100.0 * p.loss()
            );
        }
    }
    if s.alarms.is_empty() {
        println!("alarms: none");
    } else {
        println!("alarms:");
        for a in &s.alarms {
            println!(
                "  {:<18} {:<8} raised at {:.1} s{}",
                a.source,
                a.priority,
                a.raised_at_s,
                a.cleared_at_s
                    .map(|c| format!(", cleared at {c:.1} s"))
                    .unwrap_or_else(|| ", still active".into())
            );
        }
    }
}
