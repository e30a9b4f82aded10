//! `springwatch bench latency`: per hop and end to end in the real pipeline, and the same frame
//! sizes over iceoryx2 (busy-poll and event wake-up), a Unix socket, TCP on loopback and
//! crossbeam between threads, side by side in one run, in alternation, medians of the
//! percentiles of the repeats.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde::Serialize;
use springwatch_alarm::process::AlarmLatencyFile;
use springwatch_estimator::process::EstimatorLatencyFile;
use springwatch_wire::ipc::QueueBound;
use springwatch_wire::latency::{InputsPerLook, LatencySummary};
use springwatch_wire::wake::{WakeCounts, WakeMode, WakeSettings};

use super::transports::{PAYLOAD_12K, PAYLOAD_48K, RunOptions, TransportKind, TransportRun, measure};

#[derive(Debug, clap::Args)]
pub struct LatencyArgs {
    /// Measurement time of each part (the pipeline runs this long at real time), s.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Repeats of every transport measurement, in alternation.
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Messages per second of the transport measurements.
    #[arg(long, default_value_t = 5000.0)]
    pub rate_hz: f64,
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Percentile plot (SVG).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Skip the pipeline (transports only).
    #[arg(long)]
    pub no_pipeline: bool,
    /// How the pipeline's estimator and alarm process wait for their input: event, predictive
    /// or busy-poll (the default: the pipeline's own, `[wake] mode`). The real-time pipeline is
    /// measured in the other two modes as well, for the trade-off.
    #[arg(long, value_parser = |s: &str| WakeMode::parse(s).ok_or_else(|| format!("{s:?}: one of event, predictive, busy-poll")))]
    pub wake: Option<WakeMode>,
    /// Pin the pipeline's processes: the producer to the first CPU, the estimator and the alarm
    /// process (which take turns: the alarm works on what the estimator just finished) to the
    /// last. On a plant PC: `CPUAffinity=` in the systemd units.
    #[arg(long)]
    pub pin: bool,
    /// At max speed, leave the queues as at real time (64-deep buffers, estimates dropped when
    /// the alarm's is full) instead of the lockstep bound, to compare.
    #[arg(long)]
    pub unbounded: bool,
    /// Run the estimator without its warm-up before each frame (`[wake] warm_up = false`), to
    /// compare.
    #[arg(long)]
    pub no_warm_up: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct TransportRow {
    pub name: String,
    pub payload_bytes: usize,
    /// Messages recorded, summed over the rounds.
    pub count: u64,
    pub lost: u64,
    /// Medians over the rounds.
    pub p50_ns: u64,
    pub p90_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
    /// p50 of this transport over p50 of iceoryx2 busy-poll at the same size, same run.
    pub p50_ratio_to_iceoryx2: f64,
    pub rounds: usize,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct PipelineLatency {
    pub producer_to_estimator: LatencySummary,
    pub estimator_to_alarm: LatencySummary,
    pub estimator_processing: LatencySummary,
    pub alarm_processing: LatencySummary,
    pub end_to_end: LatencySummary,
    /// Per alarm decision: the estimator's processing of the frame that completed the estimate
    /// plus the alarm's processing of it (no averaging window, no transport).
    pub pipeline_processing: LatencySummary,
    /// Frames the estimator saw missing from the sequence.
    pub frames_lost: u64,
    /// Estimates the estimator published that the alarm never received.
    pub estimates_lost: u64,
    /// How the estimator and the alarm process waited (`event`, `predictive`, `busy-poll`).
    pub wake_mode: String,
    /// CPU time of each process over the measurement (from `/proc`, all its threads), % of one
    /// core.
    pub cpu_percent: CpuPercent,
    /// How the inputs were met: caught while busy-polling, after a wait, spins that found none.
    pub estimator_wake: WakeCounts,
    pub alarm_wake: WakeCounts,
    /// Inputs taken back to back per look: frames by the estimator, estimates by the alarm
    /// (1: it kept up; see `InputsPerLook`).
    pub frames_per_look: InputsPerLook,
    pub estimates_per_look: InputsPerLook,
    /// At max speed, each hop's queue bound (`--queue-bound`; 0: the real-time buffers).
    pub queue_bound: usize,
    /// Plant time simulated over the producer's wall time, from its start to its exit (its
    /// set-up included).
    pub plant_x_real_time: f64,
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct CpuPercent {
    pub producer: f64,
    pub estimator: f64,
    pub alarm: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LatencyReport {
    pub transports: Vec<TransportRow>,
    /// At real-time rate.
    pub pipeline: PipelineLatency,
    /// At max speed (the producer waits for the estimator).
    pub pipeline_max_speed: PipelineLatency,
    /// At real time in each wake mode (the default's row is `pipeline` itself), in alternation
    /// with nothing else running.
    pub pipeline_wake_modes: Vec<PipelineLatency>,
    /// The real-time pipeline's frame-to-decision p50 over iceoryx2 busy-poll's p50 at 48 KiB,
    /// same run: how far the pipeline is from the transport's floor.
    pub real_time_p50_over_transport_p50: f64,
    pub seconds: f64,
    pub rounds: usize,
    pub rate_hz: f64,
    /// Cores the machine reports (the tails are the machine's).
    pub cores: usize,
    /// `--pin`: the producer on the first CPU, the estimator and the alarm on the last.
    pub pinned: bool,
}

fn median(mut v: Vec<u64>) -> u64 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    v[v.len() / 2]
}

fn summary_of(run: &TransportRun) -> [u64; 5] {
    let h = &run.hist;
    if h.is_empty() {
        return [0; 5];
    }
    [
        h.value_at_quantile(0.5),
        h.value_at_quantile(0.9),
        h.value_at_quantile(0.99),
        h.value_at_quantile(0.999),
        h.max(),
    ]
}

/// The transports, in alternation: round 1 of every (size, kind), then round 2, …
pub fn transports(seconds_each: f64, rounds: usize, rate_hz: f64) -> anyhow::Result<Vec<TransportRow>> {
    let opt = RunOptions {
        seconds: seconds_each,
        rate_hz,
        warmup: 200,
    };
    let mut runs: BTreeMap<(usize, usize), Vec<TransportRun>> = BTreeMap::new();
    for _ in 0..rounds {
        for size in [PAYLOAD_12K, PAYLOAD_48K] {
            for (k, kind) in TransportKind::ALL.iter().enumerate() {
                let r = measure(*kind, size, &opt).with_context(|| format!("{} at {size} bytes", kind.name()))?;
                runs.entry((size, k)).or_default().push(r);
            }
        }
    }
    let mut rows = Vec::new();
    for ((size, k), rs) in &runs {
        let pct: Vec<[u64; 5]> = rs.iter().map(summary_of).collect();
        let col = |i: usize| median(pct.iter().map(|p| p[i]).collect());
        rows.push(TransportRow {
            name: TransportKind::ALL[*k].name().to_string(),
            payload_bytes: *size,
            count: rs.iter().map(|r| r.count).sum(),
            lost: rs.iter().map(|r| r.lost).sum(),
            p50_ns: col(0),
            p90_ns: col(1),
            p99_ns: col(2),
            p999_ns: col(3),
            max_ns: col(4),
            p50_ratio_to_iceoryx2: 0.0,
            rounds: rs.len(),
        });
    }
    for size in [PAYLOAD_12K, PAYLOAD_48K] {
        let base = rows
            .iter()
            .find(|r| r.payload_bytes == size && r.name == TransportKind::Iceoryx2Poll.name())
            .map(|r| r.p50_ns.max(1))
            .unwrap_or(1);
        for r in rows.iter_mut().filter(|r| r.payload_bytes == size) {
            r.p50_ratio_to_iceoryx2 = r.p50_ns as f64 / base as f64;
        }
    }
    Ok(rows)
}

/// Starts a pipeline process, on CPU `cpu` only if given.
fn spawn(args: &[String], log: &Path, cpu: Option<usize>) -> anyhow::Result<std::process::Child> {
    use std::os::unix::process::CommandExt;
    let me = std::env::current_exe().context("locating springwatch")?;
    let err = std::fs::File::create(log)?;
    let mut command = Command::new(me);
    command
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err);
    if let Some(cpu) = cpu {
        // SAFETY: between fork and exec only sched_setaffinity(2) runs, on a set built on the
        // stack: no allocation, no lock.
        unsafe {
            command.pre_exec(move || {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
    }
    command.spawn().context("starting a pipeline process")
}

/// Where each pipeline process runs: none, or (producer, estimator and alarm).
#[derive(Debug, Clone, Copy)]
pub struct Pinning {
    pub producer: usize,
    pub estimator_and_alarm: usize,
}

/// The real pipeline, three processes over iceoryx2, each measuring its own hop.
pub fn pipeline(
    plant_s: f64,
    speed: Option<f64>,
    queue_bound: Option<QueueBound>,
    (wake, warm_up): (WakeMode, bool),
    pin: Option<Pinning>,
    dir: &Path,
    tag: &str,
) -> anyhow::Result<PipelineLatency> {
    let (pin_producer, pin_rest) = (pin.map(|p| p.producer), pin.map(|p| p.estimator_and_alarm));
    let prefix = format!("latp{}{tag}", std::process::id());
    let settings = springwatch_wire::ipc::IpcSettings::new(&prefix)?;
    let scenario = dir.join(format!("{tag}.toml"));
    std::fs::write(
        &scenario,
        format!("seed = 5\n[[phase]]\nkind = \"steady\"\nduration_s = {plant_s}\n"),
    )?;
    // The fastest estimate rate the estimator allows (every other 25 ms frame), so that the
    // estimator → alarm hop and the alarm's processing have many samples.
    let config = dir.join(format!("{tag}-pipeline.toml"));
    std::fs::write(
        &config,
        format!("[estimator]\npublish_interval_s = 0.05\n[wake]\nwarm_up = {warm_up}\n"),
    )?;
    let est_json = dir.join(format!("{tag}-estimator.json"));
    let alarm_json = dir.join(format!("{tag}-alarm.json"));
    let s = |x: &str| x.to_string();
    let eargs = vec![
        s("estimator"),
        s("--prefix"),
        prefix.clone(),
        s("--config"),
        config.display().to_string(),
        s("--exit-on-end"),
        s("--latency-json"),
        est_json.display().to_string(),
        s("--wake"),
        s(wake.as_str()),
    ];
    // At max speed the pipeline runs in lockstep: bounded queues, no estimate dropped.
    let bounded = |mut a: Vec<String>| {
        if let Some(b) = queue_bound {
            a.extend([s("--queue-bound"), b.inputs().to_string()]);
        }
        a
    };
    let mut est = spawn(&bounded(eargs), &dir.join(format!("{tag}-estimator.log")), pin_rest)?;
    let mut alarm = spawn(
        &bounded(vec![
            s("alarm"),
            s("--prefix"),
            prefix.clone(),
            s("--journal"),
            dir.join(format!("{tag}-alarms.jsonl")).display().to_string(),
            s("--latency-json"),
            alarm_json.display().to_string(),
            s("--wake"),
            s(wake.as_str()),
        ]),
        &dir.join(format!("{tag}-alarm.log")),
        pin_rest,
    )?;
    std::thread::sleep(Duration::from_millis(300));
    let mut pargs = vec![
        s("producer"),
        s("--prefix"),
        prefix.clone(),
        s("--scenario"),
        scenario.display().to_string(),
        s("--wait-for-subscriber-s"),
        s("10"),
    ];
    match speed {
        Some(v) => pargs.extend([s("--speed"), v.to_string()]),
        None => pargs.push(s("--max-speed")),
    }
    let started = Instant::now();
    let mut prod = spawn(&pargs, &dir.join(format!("{tag}-producer.log")), pin_producer)?;
    let deadline = Instant::now() + Duration::from_secs_f64(plant_s / speed.unwrap_or(50.0) + 60.0);
    let (finished, cpu_percent, producer_s) = wait_then_stop(&mut prod, &mut est, &mut alarm, deadline);
    let producer_s = producer_s.map(|t| t.duration_since(started).as_secs_f64());
    let _ = springwatch_wire::ipc::remove_run_resources(&settings);
    if !finished {
        return Err(pipeline_failed(dir, tag));
    }
    let e: EstimatorLatencyFile = read_latency_file(&est_json)?;
    let a: AlarmLatencyFile = read_latency_file(&alarm_json)?;
    Ok(PipelineLatency {
        producer_to_estimator: e.producer_to_estimator,
        estimator_processing: e.estimator_processing,
        estimator_to_alarm: a.estimator_to_alarm,
        alarm_processing: a.alarm_processing,
        end_to_end: a.end_to_end,
        pipeline_processing: a.pipeline_processing,
        frames_lost: e.frames_lost,
        estimates_lost: e.estimates_published.saturating_sub(a.estimates_received),
        wake_mode: wake.as_str().to_string(),
        cpu_percent,
        estimator_wake: e.wake,
        alarm_wake: a.wake,
        frames_per_look: e.frames_per_look,
        estimates_per_look: a.estimates_per_look,
        queue_bound: queue_bound.map_or(0, QueueBound::inputs),
        plant_x_real_time: producer_s.map_or(0.0, |t| plant_s / t.max(1e-9)),
    })
}

/// CPU time of a process so far, ns: the sum over its threads of the time on a CPU
/// (`/proc/<pid>/task/*/schedstat`, first field; utime + stime in `stat` count only in clock
/// ticks, 10 ms, too coarse for a process using 1 % of a core over a few seconds). None once
/// it is gone.
pub(crate) fn cpu_ns(pid: u32) -> Option<u64> {
    let mut total = 0u64;
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).ok()? {
        let path = task.ok()?.path().join("schedstat");
        // A thread that ended between the listing and the read counts nothing.
        if let Ok(text) = std::fs::read_to_string(path) {
            total += text
                .split_whitespace()
                .next()
                .and_then(|f| f.parse::<u64>().ok())
                .unwrap_or(0);
        }
    }
    Some(total)
}

/// CPU use of the three processes over the measurement: from the first look after their first
/// second to the last look while all three ran.
struct CpuWatch {
    pids: [u32; 3],
    first: Option<(Instant, [u64; 3])>,
    last: Option<(Instant, [u64; 3])>,
    started: Instant,
}

impl CpuWatch {
    fn new(pids: [u32; 3]) -> CpuWatch {
        CpuWatch {
            pids,
            first: None,
            last: None,
            started: Instant::now(),
        }
    }

    fn look(&mut self) {
        if self.started.elapsed() < Duration::from_secs(1) {
            return;
        }
        let used = self.pids.map(cpu_ns);
        if let [Some(a), Some(b), Some(c)] = used {
            let now = (Instant::now(), [a, b, c]);
            if self.first.is_none() {
                self.first = Some(now);
            }
            self.last = Some(now);
        }
    }

    fn percent(&self) -> CpuPercent {
        let (Some((t0, a)), Some((t1, b))) = (self.first, self.last) else {
            return CpuPercent::default();
        };
        let wall = (t1 - t0).as_secs_f64();
        if wall <= 0.0 {
            return CpuPercent::default();
        }
        let pct = |i: usize| 100.0 * b[i].saturating_sub(a[i]) as f64 / 1e9 / wall;
        CpuPercent {
            producer: pct(0),
            estimator: pct(1),
            alarm: pct(2),
        }
    }
}

/// Waits for the producer (until `deadline`) and then the estimator (20 s) to finish, stops the
/// alarm process (it writes its figures at exit), then kills what is left; true if the producer
/// and the estimator finished, the estimator with success. The CPU use of the three is watched
/// meanwhile (a look every 100 ms).
fn wait_then_stop(
    prod: &mut std::process::Child,
    est: &mut std::process::Child,
    alarm: &mut std::process::Child,
    deadline: Instant,
) -> (bool, CpuPercent, Option<Instant>) {
    let mut cpu = CpuWatch::new([prod.id(), est.id(), alarm.id()]);
    let mut last_look = Instant::now();
    let mut wait = |c: &mut std::process::Child, until: Instant| -> bool {
        while Instant::now() < until {
            if let Ok(Some(_)) = c.try_wait() {
                return true;
            }
            if last_look.elapsed() >= Duration::from_millis(100) {
                last_look = Instant::now();
                cpu.look();
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        false
    };
    let produced = wait(prod, deadline);
    let producer_exit = produced.then(Instant::now);
    let ok = produced && wait(est, Instant::now() + Duration::from_secs(20));
    let est_failed = matches!(est.try_wait(), Ok(Some(st)) if !st.success());
    // Let the alarm process decide on the last estimate, then stop it (it writes its figures).
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(alarm.id() as libc::pid_t, libc::SIGTERM);
    }
    let _ = wait(alarm, Instant::now() + Duration::from_secs(10));
    for c in [prod, est, alarm] {
        let _ = c.kill();
        let _ = c.wait();
    }
    (ok && !est_failed, cpu.percent(), producer_exit)
}

/// The error of a pipeline that did not finish, with the start of the estimator's log.
fn pipeline_failed(dir: &Path, tag: &str) -> anyhow::Error {
    let log = dir.join(format!("{tag}-estimator.log"));
    let first = std::fs::read_to_string(&log)
        .unwrap_or_default()
        .lines()
        .take(3)
        .collect::<Vec<_>>()
        .join("\n");
    anyhow::anyhow!(
        "the pipeline did not finish (estimator log {}):\n{first}",
        log.display()
    )
}

/// A process's `--latency-json` file; an error names the file and serde's message.
fn read_latency_file<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a {}", path.display(), std::any::type_name::<T>()))
}

fn us(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1000.0)
}

pub fn run(args: &LatencyArgs) -> anyhow::Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 3600.0) {
        bail!("--seconds must be in (0, 3600]");
    }
    if args.rounds == 0 || args.rounds > 100 {
        bail!("--rounds must be in 1..=100");
    }
    let dir = std::env::temp_dir().join(format!("springwatch-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let wake = args.wake.unwrap_or(WakeSettings::default().mode);
    let pin = args.pin.then_some(Pinning {
        producer: 0,
        estimator_and_alarm: cores.saturating_sub(1),
    });
    let (pipeline_rt, pipeline_max) = if args.no_pipeline {
        (PipelineLatency::default(), PipelineLatency::default())
    } else {
        eprintln!("pipeline at real time for {} s …", args.seconds);
        // Plus the processes' first second (40 frames, 5 estimates), which they leave out of
        // their histograms: start-up is not what the figures are about.
        let rt = pipeline(
            args.seconds + 1.0,
            Some(1.0),
            None,
            (wake, !args.no_warm_up),
            pin,
            &dir,
            "rt",
        )?;
        eprintln!("pipeline at max speed …");
        let bound = (!args.unbounded).then_some(QueueBound::LOCKSTEP);
        let max = pipeline(
            (args.seconds * 60.0).min(3600.0),
            None,
            bound,
            (wake, !args.no_warm_up),
            pin,
            &dir,
            "max",
        )?;
        (rt, max)
    };
    let mut modes = Vec::new();
    if !args.no_pipeline {
        for other in [WakeMode::Event, WakeMode::Predictive, WakeMode::BusyPoll] {
            if other == wake {
                modes.push(pipeline_rt.clone());
                continue;
            }
            eprintln!("pipeline at real time, wake {} …", other.as_str());
            modes.push(pipeline(
                args.seconds + 1.0,
                Some(1.0),
                None,
                (other, !args.no_warm_up),
                pin,
                &dir,
                &format!("rt-{}", other.as_str()),
            )?);
        }
    }
    // Ten configurations × rounds share the remaining budget (half of --seconds per config).
    let each = (args.seconds / 2.0 / args.rounds as f64).max(0.3);
    eprintln!("transports: {} rounds of {each:.2} s each …", args.rounds);
    let rows = transports(each, args.rounds, args.rate_hz)?;
    let real_time_p50_over_transport_p50 = rows
        .iter()
        .find(|t| t.name == TransportKind::Iceoryx2Poll.name() && t.payload_bytes == PAYLOAD_48K)
        .map_or(0.0, |t| pipeline_rt.end_to_end.p50_ns as f64 / t.p50_ns.max(1) as f64);
    let report = LatencyReport {
        transports: rows,
        pipeline: pipeline_rt,
        pipeline_max_speed: pipeline_max,
        real_time_p50_over_transport_p50,
        pipeline_wake_modes: modes,
        seconds: args.seconds,
        rounds: args.rounds,
        rate_hz: args.rate_hz,
        cores,
        pinned: pin.is_some(),
    };
    print_report(&report);
    print_wake_modes(&report);
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &args.csv {
        std::fs::write(p, csv(&report)).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &args.plot {
        plot(&report, p)?;
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn print_report(r: &LatencyReport) {
    println!(
        "one-way latency, µs (medians of {} rounds; {} cores)",
        r.rounds, r.cores
    );
    println!(
        "{:<16} {:>7} {:>9} {:>6} {:>9} {:>9} {:>9} {:>9} {:>10} {:>8}",
        "transport", "bytes", "count", "lost", "p50", "p90", "p99", "p99.9", "max", "×iox2"
    );
    for t in &r.transports {
        println!(
            "{:<16} {:>7} {:>9} {:>6} {:>9} {:>9} {:>9} {:>9} {:>10} {:>8.1}",
            t.name,
            t.payload_bytes,
            t.count,
            t.lost,
            us(t.p50_ns),
            us(t.p90_ns),
            us(t.p99_ns),
            us(t.p999_ns),
            us(t.max_ns),
            t.p50_ratio_to_iceoryx2
        );
    }
    for (title, p) in [
        ("pipeline at real time", &r.pipeline),
        ("pipeline at max speed", &r.pipeline_max_speed),
    ] {
        println!(
            "\n{title}, wake {}, µs ({:.0}× real time, queue bound {}; {} frames lost, {} estimates lost; CPU % of a core: producer {:.1}, estimator {:.1}, alarm {:.1})",
            p.wake_mode,
            p.plant_x_real_time,
            p.queue_bound,
            p.frames_lost,
            p.estimates_lost,
            p.cpu_percent.producer,
            p.cpu_percent.estimator,
            p.cpu_percent.alarm
        );
        println!(
            "inputs taken back to back per look (1: kept up) p50/p99/max: frames {}/{}/{}, estimates {}/{}/{}",
            p.frames_per_look.p50,
            p.frames_per_look.p99,
            p.frames_per_look.max,
            p.estimates_per_look.p50,
            p.estimates_per_look.p99,
            p.estimates_per_look.max
        );
        println!(
            "{:<24} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10}",
            "hop", "count", "p50", "p90", "p99", "p99.9", "max"
        );
        for (name, s) in pipeline_rows(p) {
            println!(
                "{:<24} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10}",
                name,
                s.count,
                us(s.p50_ns),
                us(s.p90_ns),
                us(s.p99_ns),
                us(s.p999_ns),
                us(s.max_ns)
            );
        }
    }
}

/// The real-time pipeline per wake mode: the trade-off between latency and CPU.
fn print_wake_modes(r: &LatencyReport) {
    if r.pipeline_wake_modes.is_empty() {
        return;
    }
    println!("\npipeline at real time by wake mode, µs (CPU % of one core)");
    println!(
        "{:<11} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "wake", "hop p50", "hop p99", "e2e p50", "e2e p99", "proc p99", "est CPU", "alarm CPU", "spun/all"
    );
    for p in &r.pipeline_wake_modes {
        let w = p.estimator_wake;
        println!(
            "{:<11} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9.2} {:>9.2} {:>4}/{:<4}",
            p.wake_mode,
            us(p.producer_to_estimator.p50_ns),
            us(p.producer_to_estimator.p99_ns),
            us(p.end_to_end.p50_ns),
            us(p.end_to_end.p99_ns),
            us(p.pipeline_processing.p99_ns),
            p.cpu_percent.estimator,
            p.cpu_percent.alarm,
            w.caught_spinning,
            w.caught_spinning + w.caught_waking
        );
    }
    println!(
        "real-time frame-to-decision p50 over iceoryx2 busy-poll p50 (48 KiB): {:.0}×",
        r.real_time_p50_over_transport_p50
    );
}

fn pipeline_rows(p: &PipelineLatency) -> [(&'static str, LatencySummary); 6] {
    [
        ("producer_to_estimator", p.producer_to_estimator),
        ("estimator_processing", p.estimator_processing),
        ("estimator_to_alarm", p.estimator_to_alarm),
        ("alarm_processing", p.alarm_processing),
        ("end_to_end", p.end_to_end),
        ("pipeline_processing", p.pipeline_processing),
    ]
}

fn csv(r: &LatencyReport) -> String {
    let mut out =
        String::from("kind,name,payload_bytes,count,lost,p50_ns,p90_ns,p99_ns,p999_ns,max_ns,p50_ratio_to_iceoryx2\n");
    for t in &r.transports {
        out += &format!(
            "transport,{},{},{},{},{},{},{},{},{},{:.3}\n",
            t.name,
            t.payload_bytes,
            t.count,
            t.lost,
            t.p50_ns,
            t.p90_ns,
            t.p99_ns,
            t.p999_ns,
            t.max_ns,
            t.p50_ratio_to_iceoryx2
        );
    }
    for (tag, p) in [
        ("pipeline_real_time", &r.pipeline),
        ("pipeline_max_speed", &r.pipeline_max_speed),
    ] {
        for (name, s) in pipeline_rows(p) {
            let lost = match name {
                "producer_to_estimator" => p.frames_lost,
                "estimator_to_alarm" => p.estimates_lost,
                _ => 0,
            };
            out += &format!(
                "{tag},{name},,{},{lost},{},{},{},{},{},\n",
                s.count, s.p50_ns, s.p90_ns, s.p99_ns, s.p999_ns, s.max_ns
            );
        }
    }
    out
}

/// Percentiles per transport and size on a log scale.
fn plot(r: &LatencyReport, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let root = SVGBackend::new(path, (960, 540)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    let rows: Vec<&TransportRow> = r.transports.iter().collect();
    let ymax = rows
        .iter()
        .map(|t| t.p999_ns.max(1) as f64 / 1000.0)
        .fold(1.0, f64::max)
        * 2.0;
    let ymin = rows
        .iter()
        .map(|t| t.p50_ns.max(1) as f64 / 1000.0)
        .fold(f64::INFINITY, f64::min)
        .min(1.0)
        / 2.0;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "one-way latency by transport (µs, log scale): p50, p90, p99, p99.9",
            ("sans-serif", 20),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(60)
        .build_cartesian_2d(0..rows.len(), (ymin..ymax).log_scale())
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    let labels: Vec<String> = rows
        .iter()
        .map(|t| format!("{} {}K", t.name, t.payload_bytes / 1024))
        .collect();
    chart
        .configure_mesh()
        .x_labels(rows.len())
        .x_label_formatter(&|i| labels.get(*i).cloned().unwrap_or_default())
        .x_label_style(("sans-serif", 11))
        .y_desc("µs")
        .draw()
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    type Percentile = fn(&TransportRow) -> u64;
    let series: [(&str, Percentile, RGBColor); 4] = [
        ("p50", |t| t.p50_ns, BLUE),
        ("p90", |t| t.p90_ns, GREEN),
        ("p99", |t| t.p99_ns, RGBColor(230, 140, 0)),
        ("p99.9", |t| t.p999_ns, RED),
    ];
    for (name, f, color) in series {
        chart
            .draw_series(LineSeries::new(
                rows.iter().enumerate().map(|(i, t)| (i, (f(t).max(1) as f64) / 1000.0)),
                color.stroke_width(2),
            ))
            .map_err(|e| anyhow::anyhow!("plot: {e}"))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    root.present().map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    Ok(())
}
