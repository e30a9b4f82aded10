//! `springwatch run`: the whole pipeline with one command. Starts the producer, the estimator
//! and the alarm process as separate children on a private iceoryx2 prefix, supervises them (a
//! child that dies is restarted with backoff after its stale resources are cleaned up), forwards
//! SIGINT/SIGTERM, shows progress, and ends with a summary.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde::Serialize;
use springwatch_alarm::journal;
use springwatch_producer::Scenario;
use springwatch_wire::alarm::{AlarmEvent, get_str, priority, state};
use springwatch_wire::estimate::StiffnessEstimate;
use springwatch_wire::ipc::{self, IpcError, IpcSettings, ServiceNames};

use crate::evaluate::{AlarmEpisode, episodes};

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
}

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
        }
    }
}

/// The three children.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Role {
    Producer,
    Estimator,
    Alarm,
}

impl Role {
    fn name(self) -> &'static str {
        match self {
            Role::Producer => "producer",
            Role::Estimator => "estimator",
            Role::Alarm => "alarm",
        }
    }
}

struct Supervised {
    role: Role,
    args: Vec<String>,
    child: Option<Child>,
    restarts: u32,
    /// When to start again after a failure (backoff).
    restart_at: Option<Instant>,
    /// Finished for good (the producer's scenario ended; the estimator saw the end).
    done: bool,
    /// Summary lines the finished runs printed (one JSON object each).
    outputs: Vec<serde_json::Value>,
    log_dir: PathBuf,
    runs: u32,
}

/// The command that starts a child: the dedicated binary beside this one if it is from the same
/// build, else this executable with the hidden subcommand (`cargo run` builds only `springwatch`).
fn child_command(role: Role) -> anyhow::Result<Command> {
    let me = std::env::current_exe().context("locating the springwatch executable")?;
    let sibling = me.with_file_name(format!("springwatch-{}", role.name()));
    let fresh = |p: &Path| -> bool {
        let (Ok(a), Ok(b)) = (
            std::fs::metadata(p).and_then(|m| m.modified()),
            std::fs::metadata(&me).and_then(|m| m.modified()),
        ) else {
            return false;
        };
        // Built together: within a minute of the launcher (or newer).
        a + Duration::from_secs(60) >= b
    };
    if sibling.is_file() && fresh(&sibling) {
        Ok(Command::new(sibling))
    } else {
        let mut c = Command::new(me);
        c.arg(role.name());
        Ok(c)
    }
}

impl Supervised {
    fn start(&mut self) -> anyhow::Result<()> {
        self.runs += 1;
        let log = |ext: &str| self.log_dir.join(format!("{}-{}.{ext}", self.role.name(), self.runs));
        let out = std::fs::File::create(log("out")).context("creating a child log")?;
        let err = std::fs::File::create(log("log")).context("creating a child log")?;
        let child = child_command(self.role)?
            .args(&self.args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .with_context(|| format!("starting the {}", self.role.name()))?;
        tracing::info!(child = self.role.name(), pid = child.id(), run = self.runs, "started");
        self.child = Some(child);
        self.restart_at = None;
        Ok(())
    }

    fn last_output(&self) -> Option<serde_json::Value> {
        let path = self.log_dir.join(format!("{}-{}.out", self.role.name(), self.runs));
        let text = std::fs::read_to_string(path).ok()?;
        let line = text.lines().rev().find(|l| l.trim_start().starts_with('{'))?;
        serde_json::from_str(line).ok()
    }

    fn signal(&self, sig: libc::c_int) {
        if let Some(c) = &self.child {
            // SAFETY: kill(2) on our own, not yet reaped child.
            unsafe {
                libc::kill(c.id() as libc::pid_t, sig);
            }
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
    pub frames: FrameCounts,
    pub final_estimates: BTreeMap<String, FinalEstimate>,
    pub alarms: Vec<AlarmEpisode>,
    pub notices: Vec<AlarmEpisode>,
    pub interrupted: bool,
}

#[derive(Debug, Serialize)]
pub struct FrameCounts {
    pub published: u64,
    pub received_by_estimator: u64,
    /// Frames a subscriber's full buffer could not take (counted by the producer), plus frames
    /// the estimator found missing by sequence number.
    pub dropped: u64,
}

#[derive(Debug, Serialize)]
pub struct FinalEstimate {
    pub estimate: f64,
    pub sigma: f64,
    pub nominal: f64,
}

pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let demo = args.scenario.is_none();
    let scenario = match &args.scenario {
        Some(p) => Scenario::load(p).with_context(|| format!("loading scenario {}", p.display()))?,
        None => Scenario::demo()?,
    };
    let screen_path = args.screen.clone().or(scenario.screen.clone());
    let screen = super::load_screen(screen_path.as_deref())?;
    crate::pipeline::PipelineConfig::load_or_default(args.config.as_deref())?;
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| format!("run{}", std::process::id()));
    let settings = IpcSettings::new(&prefix)?;
    let run_dir = std::env::temp_dir().join(format!("springwatch-run-{prefix}"));
    std::fs::create_dir_all(&run_dir).context("creating the run directory")?;
    let log_dir = args.log_dir.clone().unwrap_or_else(|| run_dir.join("logs"));
    std::fs::create_dir_all(&log_dir).context("creating the log directory")?;
    let journal_path = args.journal.clone().unwrap_or_else(|| run_dir.join("alarms.jsonl"));
    if args.journal.is_none() {
        let _ = std::fs::remove_file(&journal_path);
    }
    let speed = match (args.speed, args.max_speed) {
        (_, true) => None,
        (Some(s), false) if s.is_finite() && s > 0.0 => Some(s),
        (Some(s), false) => bail!("--speed {s}: must be a number > 0"),
        (None, false) => Some(if demo { 4.0 } else { 1.0 }),
    };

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
        // Checked here, once, with the reason: a baseline the estimator refuses would only
        // show as an estimator restarting with backoff.
        let baseline = springwatch_estimator::baseline::Baseline::load(b)?;
        if baseline.screen != screen.name {
            anyhow::bail!(
                "{}: made for screen `{}`, not `{}`",
                b.display(),
                baseline.screen,
                screen.name
            );
        }
        estimator_args.extend(["--baseline".into(), b.display().to_string()]);
    }
    let mk = |role, args| Supervised {
        role,
        args,
        child: None,
        restarts: 0,
        restart_at: None,
        done: false,
        outputs: Vec::new(),
        log_dir: log_dir.clone(),
        runs: 0,
    };
    let mut kids = [
        mk(Role::Alarm, alarm_args),
        mk(Role::Estimator, estimator_args),
        mk(Role::Producer, producer_args),
    ];
    // Consumers first, so that the producer's first frame has somebody to go to.
    kids[0].start()?;
    kids[1].start()?;
    std::thread::sleep(Duration::from_millis(300));
    kids[2].start()?;
    write_pids(args.pid_file.as_deref(), &kids);

    // The launcher listens too, for the progress display and the final estimates.
    let names = ServiceNames::new(&screen.name);
    let node = settings.node("springwatch-run")?;
    let est_svc = ipc::pubsub::<StiffnessEstimate>(&node, &names.estimates()?)?;
    let estimates = est_svc
        .subscriber_builder()
        .buffer_size(ipc::SUBSCRIBER_BUFFER)
        .create()
        .map_err(|e| IpcError::iox("subscribe to estimates", e))?;
    let alarm_svc = ipc::pubsub::<AlarmEvent>(&node, &names.alarms()?)?;
    let alarm_events = alarm_svc
        .subscriber_builder()
        .buffer_size(ipc::SUBSCRIBER_BUFFER)
        .create()
        .map_err(|e| IpcError::iox("subscribe to alarms", e))?;

    let total_s = scenario.duration_s();
    let tty = std::io::stdout().is_terminal();
    let bar = if tty {
        let b = indicatif::ProgressBar::new((total_s * 10.0).round() as u64);
        let style = indicatif::ProgressStyle::with_template("{bar:24.cyan/blue} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        b.set_style(style);
        Some(b)
    } else {
        None
    };
    let started = Instant::now();
    let mut last: Option<StiffnessEstimate> = None;
    let mut active: BTreeMap<String, (u32, u32)> = BTreeMap::new();
    let mut last_line = Instant::now();
    let mut producer_done_at: Option<Instant> = None;
    let mut interrupted = false;
    println!(
        "springwatch run: {} on {} (prefix {prefix}), {}",
        scenario.name,
        screen.name,
        match speed {
            Some(s) => format!("{s}× real time"),
            None => "max speed".into(),
        }
    );
    loop {
        if shutdown.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        // Supervise.
        for k in kids.iter_mut() {
            if k.done {
                continue;
            }
            if let Some(c) = k.child.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                k.child = None;
                if let Some(o) = k.last_output() {
                    k.outputs.push(o);
                }
                // The producer exits cleanly at the end of its scenario, the estimator after the
                // last frame; the alarm process only when told to.
                let finished = status.success() && k.role != Role::Alarm;
                if finished {
                    k.done = true;
                    tracing::info!(child = k.role.name(), "finished");
                    continue;
                }
                // Died: clean up what it left in shared memory, restart with backoff.
                let _ = ipc::cleanup_dead_nodes(&settings);
                let backoff = Duration::from_millis((250u64 << k.restarts.min(5)).min(8000));
                k.restarts += 1;
                k.restart_at = Some(Instant::now() + backoff);
                tracing::warn!(child = k.role.name(), status = %status, restart_in_ms = backoff.as_millis() as u64, "child died: restarting");
            }
            if k.child.is_none() && !k.done && k.restart_at.is_some_and(|t| Instant::now() >= t) {
                k.start()?;
            }
        }
        write_pids(args.pid_file.as_deref(), &kids);
        if kids.iter().any(|k| k.role == Role::Producer && k.done) && producer_done_at.is_none() {
            producer_done_at = Some(Instant::now());
        }
        // The end: the producer finished and the estimator processed the last frame (or gave
        // up waiting); the alarm process gets a moment to decide on the last estimates.
        let estimator_done = kids.iter().any(|k| k.role == Role::Estimator && k.done);
        if let Some(t) = producer_done_at
            && (estimator_done || t.elapsed() > Duration::from_secs(20))
        {
            std::thread::sleep(Duration::from_millis(700));
            break;
        }
        // Progress.
        while let Ok(Some(e)) = estimates.receive() {
            last = Some(*e);
        }
        while let Ok(Some(a)) = alarm_events.receive() {
            let src = get_str(&a.source);
            let is_active = matches!(a.state, state::UNACKNOWLEDGED | state::ACKNOWLEDGED);
            if is_active && a.kind != springwatch_wire::alarm::kind::NOTICE {
                active.insert(src, (a.priority, a.state));
            } else {
                active.remove(&src);
            }
        }
        let line = progress_line(last.as_ref(), &active, started.elapsed().as_secs_f64(), total_s);
        if let Some(b) = &bar {
            b.set_position(last.map(|e| (e.t_s * 10.0) as u64).unwrap_or(0));
            b.set_message(line);
        } else if last_line.elapsed() >= Duration::from_secs(2) {
            println!("{line}");
            last_line = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    // Stop what is still running (SIGTERM, then SIGKILL after 5 s), one after the other in
    // start order: the alarm goes first, so an orderly stop of the estimator and the producer
    // is not journalled as dead processes.
    let deadline = Instant::now() + Duration::from_secs(5);
    for k in kids.iter_mut() {
        k.signal(libc::SIGTERM);
        if let Some(c) = k.child.as_mut() {
            while Instant::now() < deadline {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
            k.child = None;
            if let Some(o) = k.last_output() {
                k.outputs.push(o);
            }
        }
    }
    while let Ok(Some(e)) = estimates.receive() {
        last = Some(*e);
    }
    drop((estimates, alarm_events, est_svc, alarm_svc, node));
    let _ = ipc::remove_run_resources(&settings);

    let contents = journal::read(&journal_path)?;
    let (alarms, notices) = episodes(&contents.entries);
    let sum = |k: &Supervised, key: &str| k.outputs.iter().filter_map(|o| o[key].as_u64()).sum::<u64>();
    let published = sum(&kids[2], "frames");
    let received = sum(&kids[1], "frames").max(last.map(|e| e.frames_received).unwrap_or(0));
    let dropped = sum(&kids[2], "dropped") + sum(&kids[1], "frames_lost");
    let mut final_estimates = BTreeMap::new();
    if let Some(e) = &last {
        for s in springwatch_model::SpringId::all() {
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
    let summary = RunSummary {
        scenario: scenario.name.clone(),
        simulated_s: last.map(|e| e.t_s).unwrap_or(0.0),
        wall_s: started.elapsed().as_secs_f64(),
        restarts: kids.iter().map(|k| (k.role.name().to_string(), k.restarts)).collect(),
        frames: FrameCounts {
            published,
            received_by_estimator: received,
            dropped,
        },
        final_estimates,
        alarms,
        notices,
        interrupted,
    };
    print_summary(&summary, last.as_ref());
    if let Some(p) = &args.summary_json {
        std::fs::write(p, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if args.log_dir.is_none() && args.journal.is_none() {
        let _ = std::fs::remove_dir_all(&run_dir);
    }
    Ok(())
}

fn write_pids(path: Option<&Path>, kids: &[Supervised]) {
    let Some(path) = path else { return };
    if kids.is_empty() {
        return;
    }
    let map: BTreeMap<&str, Option<u32>> = kids
        .iter()
        .map(|k| (k.role.name(), k.child.as_ref().map(|c| c.id())))
        .collect();
    if let Ok(text) = serde_json::to_string(&map) {
        let tmp = path.with_extension("tmp");
        if std::fs::write(&tmp, text).is_ok() {
            let _ = std::fs::rename(&tmp, path);
        }
    }
}

fn progress_line(
    e: Option<&StiffnessEstimate>,
    active: &BTreeMap<String, (u32, u32)>,
    wall_s: f64,
    total_s: f64,
) -> String {
    let Some(e) = e else {
        return format!("{wall_s:5.1} s: waiting for the first estimate…");
    };
    let ks: Vec<String> = [1usize, 4, 7, 10]
        .iter()
        .map(|&j| {
            let p = e.springs[j];
            format!("k{}y {:5.1}%", j / 3 + 1, 100.0 * p.value / p.nominal.max(1.0))
        })
        .collect();
    let alarms = if active.is_empty() {
        "no alarms".to_string()
    } else {
        active
            .iter()
            .map(|(s, (p, _))| format!("{s}({})", priority::name(*p)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "sim {:6.1}/{:.0} s  {:5.1}× rt  {}  | {}",
        e.t_s,
        total_s,
        e.t_s / wall_s.max(1e-9),
        ks.join(" "),
        alarms
    )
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
        "frames: {} published, {} received by the estimator, {} dropped; restarts: {}",
        s.frames.published,
        s.frames.received_by_estimator,
        s.frames.dropped,
        s.restarts
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    if let Some(e) = last {
        println!("final estimates (vertical springs):");
        for j in [1usize, 4, 7, 10] {
            let p = e.springs[j];
            println!(
                "  k{}y  {:>10.0} N/m ± {:>6.0}  ({:+.1} % of nominal)",
                j / 3 + 1,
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
