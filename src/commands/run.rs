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
use crate::plant::{Plant, ScreenSource};
use crate::supervisor::{Child, Role, Supervisor};

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// A plant file (configs/plant.toml): every screen of this PC, each with its own producer,
    /// estimator and alarm process, and one HMI for them all.
    #[arg(long, conflicts_with_all = ["screen", "scenario", "baseline", "journal"])]
    pub plant: Option<PathBuf>,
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
    /// Each estimator and alarm process writes its latency histograms here at exit
    /// (`estimator.<screen>.json`, `alarm.<screen>.json`): for `bench plant`.
    #[arg(long, hide = true)]
    pub latency_dir: Option<PathBuf>,
}

/// The children ping four times per timeout; 5 s leaves a loaded 2-core machine room.
pub const DEFAULT_WATCHDOG_S: f64 = 5.0;

impl RunArgs {
    /// No options: the embedded demo.
    pub fn demo() -> RunArgs {
        RunArgs {
            plant: None,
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
            latency_dir: None,
        }
    }
}

/// What one run is: its screens (one, or a plant PC's), where it keeps its files, and each
/// child's command line.
struct RunPlan {
    /// `--plant`: the plant file.
    plant: Option<Plant>,
    screens: Vec<ScreenPlan>,
    prefix: String,
    settings: IpcSettings,
    run_dir: PathBuf,
    log_dir: PathBuf,
    /// N × real time; `None`: max speed.
    speed: Option<f64>,
    /// The bridge's, when there is a broker (`--mqtt` or `[mqtt] url`).
    mqtt_args: Option<Vec<String>>,
    /// The HMI's, with `--hmi`.
    hmi_args: Option<Vec<String>>,
    /// `--hmi`: where the live view is served.
    hmi_bind: Option<String>,
    /// `--stay`.
    stay: bool,
}

/// One screen of a run and its three children's command lines.
struct ScreenPlan {
    /// On a plant PC the screen's name, which labels its children; none for a single screen.
    label: Option<String>,
    screen: ScreenParams,
    /// What feeds the screen, by name (the scenario's, a recording's, or "external").
    source_name: String,
    /// Plant time the source runs, s (none: a recording or an external publisher).
    duration_s: Option<f64>,
    journal_path: PathBuf,
    /// None: an external publisher feeds the screen.
    producer_args: Option<Vec<String>>,
    estimator_args: Vec<String>,
    alarm_args: Vec<String>,
}

/// What one screen's children are given, before their command lines are made.
struct ScreenInput<'a> {
    label: Option<&'a str>,
    screen_path: Option<PathBuf>,
    screen: ScreenParams,
    source: ScreenSource,
    /// The simulated source's scenario (the embedded demo when `source` names no file).
    scenario: Option<&'a Scenario>,
    baseline: Option<&'a std::path::Path>,
    journal_path: PathBuf,
    /// `--latency-dir`.
    latency_dir: Option<&'a std::path::Path>,
}

impl ScreenPlan {
    fn new(
        i: ScreenInput,
        prefix: &str,
        config: Option<&std::path::Path>,
        speed: Option<f64>,
    ) -> anyhow::Result<ScreenPlan> {
        let mut common = vec!["--prefix".to_string(), prefix.to_string()];
        if let Some(s) = &i.screen_path {
            common.extend(["--screen".into(), s.display().to_string()]);
        }
        if let Some(l) = i.label {
            common.extend(["--screen-name".into(), l.to_string()]);
        }
        let producer_args = match &i.source {
            ScreenSource::External => None,
            source => {
                let mut a = common.clone();
                match source {
                    ScreenSource::Scenario(p) if !p.as_os_str().is_empty() => {
                        a.extend(["--scenario".into(), p.display().to_string()]);
                    }
                    ScreenSource::Replay(r) => a.extend(["--replay".into(), r.display().to_string()]),
                    _ => {}
                }
                match speed {
                    Some(s) => a.extend(["--speed".into(), s.to_string()]),
                    None => a.push("--max-speed".into()),
                }
                a.extend(["--wait-for-subscriber-s".into(), "10".into()]);
                Some(a)
            }
        };
        let mut estimator_args = common.clone();
        // An external publisher's stream may end and start again: the estimator stays.
        if i.source != ScreenSource::External {
            estimator_args.push("--exit-on-end".into());
        }
        let mut alarm_args = common;
        alarm_args.extend(["--journal".into(), i.journal_path.display().to_string()]);
        if let Some(c) = config {
            estimator_args.extend(["--config".into(), c.display().to_string()]);
            alarm_args.extend(["--config".into(), c.display().to_string()]);
        }
        if let Some(b) = i.baseline {
            check_baseline(b, &i.screen)?;
            estimator_args.extend(["--baseline".into(), b.display().to_string()]);
        }
        if let Some(d) = i.latency_dir {
            let file = |role: &str| d.join(format!("{role}.{}.json", i.screen.name)).display().to_string();
            estimator_args.extend(["--latency-json".into(), file("estimator")]);
            alarm_args.extend(["--latency-json".into(), file("alarm")]);
        }
        let (source_name, duration_s) = match (&i.source, i.scenario) {
            (ScreenSource::External, _) => ("external".to_string(), None),
            (ScreenSource::Replay(r), _) => (format!("replay of {}", r.display()), None),
            (ScreenSource::Scenario(_), Some(sc)) => (sc.name.clone(), Some(sc.duration_s())),
            (ScreenSource::Scenario(p), None) => (p.display().to_string(), None),
        };
        Ok(ScreenPlan {
            label: i.label.map(str::to_string),
            screen: i.screen,
            source_name,
            duration_s,
            journal_path: i.journal_path,
            producer_args,
            estimator_args,
            alarm_args,
        })
    }

    fn label(&self) -> Option<&str> {
        self.label.as_deref()
    }
}

impl RunPlan {
    fn new(args: &RunArgs) -> anyhow::Result<RunPlan> {
        let plant = match &args.plant {
            Some(p) => Some(Plant::load(p)?),
            None => None,
        };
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
        let demo = args.scenario.is_none() && plant.is_none();
        let speed = checked_speed(args.speed, args.max_speed, if demo { 4.0 } else { 1.0 })?;
        let config = args.config.as_deref();
        let fresh_journal = |path: PathBuf, given: bool| {
            if !given {
                let _ = std::fs::remove_file(&path);
            }
            path
        };

        let mut screens = Vec::new();
        // The bridge and the HMI are told the screens as the children are: the screen file and
        // journal of one screen, or the plant file and the journals' directory.
        let pc_args: Vec<String>;
        match &plant {
            Some(plant) => {
                let journal_dir = plant.journal_dir.clone().unwrap_or_else(|| run_dir.join("journals"));
                std::fs::create_dir_all(&journal_dir)
                    .with_context(|| format!("creating the journal directory {}", journal_dir.display()))?;
                for s in &plant.screens {
                    let journal = fresh_journal(
                        plant.journal_of(s.name(), Some(&journal_dir), &prefix),
                        plant.journal_dir.is_some(),
                    );
                    screens.push(ScreenPlan::new(
                        ScreenInput {
                            label: Some(s.name()),
                            screen_path: s.screen_file.clone(),
                            screen: s.params.clone(),
                            source: s.source.clone(),
                            scenario: s.scenario.as_ref(),
                            baseline: s.baseline.as_deref(),
                            journal_path: journal,
                            latency_dir: args.latency_dir.as_deref(),
                        },
                        &prefix,
                        config,
                        speed,
                    )?);
                }
                pc_args = vec![
                    "--prefix".into(),
                    prefix.clone(),
                    "--plant".into(),
                    plant.path.display().to_string(),
                    "--journal-dir".into(),
                    journal_dir.display().to_string(),
                ];
            }
            None => {
                let scenario = match &args.scenario {
                    Some(p) => Scenario::load(p).with_context(|| format!("loading scenario {}", p.display()))?,
                    None => Scenario::demo()?,
                };
                let screen_path = args.screen.clone().or(scenario.screen.clone());
                let screen = super::load_screen(screen_path.as_deref())?;
                let journal = fresh_journal(
                    args.journal.clone().unwrap_or_else(|| run_dir.join("alarms.jsonl")),
                    args.journal.is_some(),
                );
                let mut a = vec!["--prefix".to_string(), prefix.clone()];
                if let Some(s) = &screen_path {
                    a.extend(["--screen".into(), s.display().to_string()]);
                }
                a.extend(["--journal".into(), journal.display().to_string()]);
                pc_args = a;
                screens.push(ScreenPlan::new(
                    ScreenInput {
                        label: None,
                        screen_path,
                        screen,
                        // An empty path: the embedded demo (the producer's default).
                        source: ScreenSource::Scenario(args.scenario.clone().unwrap_or_default()),
                        scenario: Some(&scenario),
                        baseline: args.baseline.as_deref(),
                        journal_path: journal,
                        latency_dir: args.latency_dir.as_deref(),
                    },
                    &prefix,
                    config,
                    speed,
                )?);
            }
        }
        let mqtt_args = (args.mqtt.url.is_some() || pipeline.mqtt.url.is_some()).then(|| {
            let mut a = pc_args.clone();
            a.extend(args.mqtt.to_args());
            if let Some(c) = config {
                a.extend(["--config".into(), c.display().to_string()]);
            }
            a
        });
        let hmi_args = args.hmi.as_ref().map(|bind| {
            let mut a = pc_args.clone();
            a.extend(["--bind".into(), bind.clone()]);
            if let Some(u) = &args.hmi_users {
                a.extend(["--users".into(), u.display().to_string()]);
            }
            if let Some(c) = config {
                a.extend(["--config".into(), c.display().to_string()]);
            }
            a
        });
        Ok(RunPlan {
            plant,
            screens,
            prefix,
            settings,
            run_dir,
            log_dir,
            speed,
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
    let child = |role: Role, args: &[String], screen: Option<&str>| {
        let c = Child::new(role, args.to_vec(), &plan.log_dir);
        let c = match screen {
            Some(s) => c.of_screen(s),
            None => c,
        };
        c.with_watchdog(&plan.run_dir, watchdog)
    };
    let mut supervisor = Supervisor::new(plan.settings.clone(), args.pid_file.clone());
    // The launcher listens too, for the progress display and the final estimates: subscribed
    // before any frame flows, and drained from then on (estimates beyond a full buffer are
    // discarded, not queued).
    let mut taps = Vec::new();
    let mut children = Vec::new();
    for s in &plan.screens {
        taps.push(PipelineTap::subscribe(&plan.settings, &s.screen.name)?);
        let producer = match &s.producer_args {
            Some(a) => Some(child(Role::Producer, a, s.label())?),
            None => None,
        };
        children.push((
            child(Role::Alarm, &s.alarm_args, s.label())?,
            child(Role::Estimator, &s.estimator_args, s.label())?,
            producer,
        ));
    }
    supervisor.start_screens(children)?;
    if let Some(a) = &plan.mqtt_args {
        supervisor.add(child(Role::Mqtt, a, None)?)?;
    }
    if let Some(a) = &plan.hmi_args {
        supervisor.add(child(Role::Hmi, a, None)?)?;
    }
    let started = Instant::now();
    match &plan.plant {
        Some(p) => println!(
            "springwatch run: plant PC {} with {} screens (prefix {}), {}",
            p.name,
            plan.screens.len(),
            plan.prefix,
            plan.speed_text()
        ),
        None => println!(
            "springwatch run: {} on {} (prefix {}), {}",
            plan.screens[0].source_name,
            plan.screens[0].screen.name,
            plan.prefix,
            plan.speed_text()
        ),
    }
    let interrupted = supervise(&plan, &mut supervisor, &mut taps, &shutdown, started)?;
    supervisor.stop();
    let mut summaries = Vec::new();
    for (s, mut tap) in plan.screens.iter().zip(taps) {
        tap.drain_estimates();
        tap.drain_alarm_events();
        let last = tap.last_estimate;
        let seen = std::mem::take(&mut tap.seen);
        let record = AlarmRecord::of(&s.journal_path, seen.into(), tap.seen_dropped);
        drop(tap);
        let summary = RunSummary::collect(s, &supervisor, last.as_ref(), &record, started, interrupted)?;
        if let Some(label) = s.label() {
            println!();
            println!("== {label}");
        }
        print_summary(&summary, last.as_ref());
        summaries.push((s, summary, record.wire_dropped));
    }
    let _ = ipc::remove_run_resources(&plan.settings);
    if let Some(p) = &args.summary_json {
        let json = match &plan.plant {
            Some(plant) => serde_json::to_string_pretty(&PlantSummary {
                plant: plant.name.clone(),
                wall_s: started.elapsed().as_secs_f64(),
                interrupted,
                restarts: supervisor.restarts(),
                hangs: supervisor.hangs(),
                screens: summaries.iter().map(|(_, s, _)| s).collect(),
            })?,
            None => serde_json::to_string_pretty(&summaries[0].1)?,
        };
        std::fs::write(p, json).with_context(|| format!("writing {}", p.display()))?;
    }
    if args.log_dir.is_none() && args.journal.is_none() && plan.plant.as_ref().is_none_or(|p| p.journal_dir.is_none()) {
        let _ = std::fs::remove_dir_all(&plan.run_dir);
    }
    for (s, summary, wire_dropped) in &summaries {
        journal_complete(s, summary, *wire_dropped)?;
    }
    Ok(())
}

/// A run whose alarm journal misses events fails, naming what is missing.
fn journal_complete(s: &ScreenPlan, summary: &RunSummary, wire_dropped: u64) -> anyhow::Result<()> {
    if summary.journal_failures == 0 && summary.journal_error.is_none() {
        return Ok(());
    }
    anyhow::bail!(
        "the alarm journal {} is incomplete ({} failed appends, {} events never written{}): \
         the alarms above include {} events seen only on the wire{}",
        s.journal_path.display(),
        summary.journal_failures,
        summary.unjournalled,
        summary
            .journal_error
            .as_deref()
            .map(|e| format!("; {e}"))
            .unwrap_or_default(),
        summary.events_only_on_wire,
        if wire_dropped > 0 {
            format!(" (the oldest {wire_dropped} events on the wire were not kept)")
        } else {
            String::new()
        }
    )
}

/// Supervises and shows progress until the end of the run; true if a signal ended it.
///
/// The end: every screen's producer finished and its estimator processed the last frame (or
/// 20 s went by without it); the alarm processes then get a moment to decide on the last
/// estimates. A screen fed by an external publisher has no end: such a run ends on a signal.
fn supervise(
    plan: &RunPlan,
    supervisor: &mut Supervisor,
    taps: &mut [PipelineTap],
    shutdown: &AtomicBool,
    started: Instant,
) -> anyhow::Result<bool> {
    let mut progress: Vec<Progress> = plan
        .screens
        .iter()
        .map(|s| {
            let total_s = s.duration_s.unwrap_or(0.0);
            match s.label() {
                Some(l) => Progress::of_screen(total_s, l),
                None => Progress::new(total_s),
            }
        })
        .collect();
    let mut producer_done_at: Vec<Option<Instant>> = vec![None; plan.screens.len()];
    let interrupted = loop {
        if shutdown.load(Ordering::Relaxed) {
            break true;
        }
        supervisor.supervise()?;
        let mut all_ended = true;
        for (s, done_at) in plan.screens.iter().zip(producer_done_at.iter_mut()) {
            if s.producer_args.is_none() {
                all_ended = false;
                continue;
            }
            if supervisor.is_finished(Role::Producer, s.label()) && done_at.is_none() {
                *done_at = Some(Instant::now());
            }
            let ended = done_at.is_some_and(|t| {
                supervisor.is_finished(Role::Estimator, s.label()) || t.elapsed() > Duration::from_secs(20)
            });
            all_ended &= ended;
        }
        if all_ended {
            std::thread::sleep(Duration::from_millis(700));
            if plan.stay {
                progress.iter().for_each(Progress::finish);
                return stay(plan, supervisor, shutdown);
            }
            break false;
        }
        for (p, tap) in progress.iter_mut().zip(taps.iter_mut()) {
            p.update(tap, started.elapsed().as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    progress.iter().for_each(Progress::finish);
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
    /// The screen's name (on a plant PC, the plant file's name for it).
    pub screen: String,
    pub scenario: String,
    pub simulated_s: f64,
    pub wall_s: f64,
    /// The producer's pace against the plant's clock, last run (null: none ran, or at max
    /// speed the plant time per second it reached).
    pub real_time_factor: Option<f64>,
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

/// The `--summary-json` object of `run --plant`: one entry per screen, each as a single
/// screen's run summary.
#[derive(Debug, Serialize)]
pub struct PlantSummary<'a> {
    pub plant: String,
    pub wall_s: f64,
    pub interrupted: bool,
    /// Every child's, by name (`estimator.screen-2`, `hmi`).
    pub restarts: BTreeMap<String, u32>,
    pub hangs: BTreeMap<String, u32>,
    pub screens: Vec<&'a RunSummary>,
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
        plan: &ScreenPlan,
        supervisor: &Supervisor,
        last: Option<&StiffnessEstimate>,
        record: &AlarmRecord,
        started: Instant,
        interrupted: bool,
    ) -> anyhow::Result<RunSummary> {
        let (alarms, notices) = episodes(&record.transitions);
        let label = plan.label();
        let producer: Vec<ProducerSummaryLine> = summaries_of(supervisor, Role::Producer, label)?;
        let estimator: Vec<EstimatorSummaryLine> = summaries_of(supervisor, Role::Estimator, label)?;
        let alarm: Vec<AlarmSummaryLine> = summaries_of(supervisor, Role::Alarm, label)?;
        // On a plant PC a screen's restarts are its own children's; the PC's own children
        // (bridge, HMI) are in the plant summary.
        let own = |all: BTreeMap<String, u32>| -> BTreeMap<String, u32> {
            match label {
                Some(l) => all
                    .into_iter()
                    .filter_map(|(k, v)| k.strip_suffix(&format!(".{l}")).map(|role| (role.to_string(), v)))
                    .collect(),
                None => all,
            }
        };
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
            screen: plan.screen.name.clone(),
            scenario: plan.source_name.clone(),
            simulated_s: last.map(|e| e.t_s).unwrap_or(0.0),
            wall_s: started.elapsed().as_secs_f64(),
            real_time_factor: producer.last().map(|p| p.real_time_factor).filter(|f| f.is_finite()),
            restarts: own(supervisor.restarts()),
            hangs: own(supervisor.hangs()),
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

fn summaries_of<T: serde::de::DeserializeOwned>(
    supervisor: &Supervisor,
    role: Role,
    screen: Option<&str>,
) -> anyhow::Result<Vec<T>> {
    match supervisor.child(role, screen) {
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
