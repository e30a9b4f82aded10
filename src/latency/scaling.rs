//! `springwatch bench plant`: N screens on this PC at real time (`springwatch run --plant`),
//! N = 1, 2, 4, 8, 16 by default. Per run: each process's CPU and memory from `/proc`, the
//! per-decision processing p99 of every screen (the processes' own histograms), whether the
//! producers kept real time, and whether every screen's break was alarmed on that screen alone.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde::Serialize;
use springwatch_alarm::process::AlarmLatencyFile;

#[derive(Debug, clap::Args)]
pub struct PlantBenchArgs {
    /// The screen counts measured, one run each, in turn.
    #[arg(long, value_delimiter = ',', default_values_t = [1, 2, 4, 8, 16])]
    pub screens: Vec<usize>,
    /// Plant time of each run, s (at real time: as long on the clock). At least 30: an 8 s
    /// run-up, then steady operation with a break halfway.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One run of N screens.
#[derive(Debug, Clone, Serialize)]
pub struct ScalingRow {
    pub screens: usize,
    /// CPU of all the run's processes (the launcher included) over the measurement, % of one
    /// core; this machine has `cpus` of them.
    pub total_cpu_percent: f64,
    /// Of all the CPUs: 100 × total / (100 × cpus).
    pub cpu_used_fraction: f64,
    /// Per role, the mean over the screens, % of one core.
    pub cpu_percent_per_process: BTreeMap<String, f64>,
    /// Peak resident memory, all processes, MiB; and per role, the mean.
    pub total_rss_mib: f64,
    pub rss_mib_per_process: BTreeMap<String, f64>,
    /// The worst screen's per-decision processing (estimator + alarm), µs.
    pub processing_p99_us: f64,
    pub decisions: u64,
    /// The slowest producer's pace (1: real time).
    pub min_real_time_factor: f64,
    pub frames_dropped: u64,
    /// Every screen's break alarmed on that screen, and nothing else alarmed anywhere.
    pub alarms_right: bool,
    /// Where it was not: per screen, the spring broken and the sources alarmed.
    pub alarms_wrong: Vec<String>,
    /// Real time held: every producer at ≥ 0.99 of real time and no frame dropped.
    pub real_time: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct ScalingReport {
    pub cpus: usize,
    pub seconds: f64,
    pub rows: Vec<ScalingRow>,
    /// The largest N that held real time with at least half the CPU left.
    pub largest_n_with_half_the_cpu_left: Option<usize>,
}

pub fn run(args: &PlantBenchArgs) -> anyhow::Result<()> {
    if !(args.seconds.is_finite() && (30.0..=3600.0).contains(&args.seconds)) {
        bail!("--seconds {}: from 30 to 3600", args.seconds);
    }
    if args.screens.is_empty() || args.screens.iter().any(|&n| n == 0 || n > crate::plant::MAX_SCREENS) {
        bail!("--screens: counts from 1 to {}", crate::plant::MAX_SCREENS);
    }
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let mut rows = Vec::new();
    for &n in &args.screens {
        eprintln!("bench plant: {n} screen(s) at real time for {} s …", args.seconds);
        let row = measure(n, args.seconds, cpus)?;
        eprintln!(
            "  CPU {:.1} % of one core ({:.0} % of the machine), processing p99 {:.0} µs, real time {}, alarms right {}",
            row.total_cpu_percent,
            100.0 * row.cpu_used_fraction,
            row.processing_p99_us,
            row.real_time,
            row.alarms_right
        );
        rows.push(row);
    }
    let largest = rows
        .iter()
        .filter(|r| r.real_time && r.alarms_right && r.cpu_used_fraction <= 0.5)
        .map(|r| r.screens)
        .max();
    let report = ScalingReport {
        cpus,
        seconds: args.seconds,
        rows,
        largest_n_with_half_the_cpu_left: largest,
    };
    print_table(&report);
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

fn print_table(r: &ScalingReport) {
    println!(
        "| screens | CPU, % of one core (of {} cores) | per producer / estimator / alarm | memory MiB (per estimator) | processing p99 µs | slowest producer × rt | dropped | alarms right |",
        r.cpus
    );
    println!("|---|---|---|---|---|---|---|---|");
    for row in &r.rows {
        let role = |m: &BTreeMap<String, f64>, k: &str| m.get(k).copied().unwrap_or(f64::NAN);
        println!(
            "| {} | {:.1} ({:.0} %) | {:.2} / {:.2} / {:.2} | {:.0} ({:.1}) | {:.0} | {:.3} | {} | {} |",
            row.screens,
            row.total_cpu_percent,
            100.0 * row.cpu_used_fraction,
            role(&row.cpu_percent_per_process, "producer"),
            role(&row.cpu_percent_per_process, "estimator"),
            role(&row.cpu_percent_per_process, "alarm"),
            row.total_rss_mib,
            role(&row.rss_mib_per_process, "estimator"),
            row.processing_p99_us,
            row.min_real_time_factor,
            row.frames_dropped,
            if row.alarms_right { "yes" } else { "NO" }
        );
    }
    match r.largest_n_with_half_the_cpu_left {
        Some(n) => println!("largest N holding real time with at least half the CPU left: {n}"),
        None => println!("no N measured held real time with at least half the CPU left"),
    }
}

/// The spring each screen breaks (in turn: one per support).
fn broken_spring(i: usize) -> String {
    format!("k{}y", 1 + i % 4)
}

/// Writes the plant file of `n` screens: the paper's screen under its own name each, a run-up,
/// then steady operation with a 15 % break halfway.
fn write_plant(dir: &Path, n: usize, seconds: f64) -> anyhow::Result<PathBuf> {
    let mut plant = format!(
        "name = \"bench-pc\"\njournal_dir = \"{}\"\n",
        dir.join("journals").display()
    );
    let break_at = 8.0 + (seconds - 8.0) / 2.0;
    for i in 0..n {
        let scenario = dir.join(format!("screen-{i}.toml"));
        std::fs::write(
            &scenario,
            format!(
                "seed = {}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = {}\n[[spring_change]]\nspring = \"{}\"\nat_s = {break_at}\nfactor = 0.85\n",
                100 + i,
                seconds - 8.0,
                broken_spring(i)
            ),
        )?;
        plant.push_str(&format!(
            "[[screen]]\nname = \"screen-{i}\"\nscenario = \"{}\"\n",
            scenario.display()
        ));
    }
    let path = dir.join("plant.toml");
    std::fs::write(&path, plant)?;
    Ok(path)
}

/// CPU time so far (all threads, ns) and peak resident memory (KiB) of a process.
fn usage(pid: u32) -> Option<(u64, u64)> {
    let cpu = super::bench::cpu_ns(pid)?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let hwm = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    Some((cpu, hwm))
}

fn measure(n: usize, seconds: f64, cpus: usize) -> anyhow::Result<ScalingRow> {
    let dir = std::env::temp_dir().join(format!("springwatch-bench-plant-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("latency"))?;
    let plant = write_plant(&dir, n, seconds)?;
    let (pids, summary) = (dir.join("pids.json"), dir.join("summary.json"));
    let me = std::env::current_exe().context("locating springwatch")?;
    let mut child = Command::new(me)
        .args(["run", "--plant"])
        .arg(&plant)
        .args(["--speed", "1", "--pid-file"])
        .arg(&pids)
        .arg("--summary-json")
        .arg(&summary)
        .arg("--log-dir")
        .arg(dir.join("logs"))
        .arg("--latency-dir")
        .arg(dir.join("latency"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("starting springwatch run --plant")?;
    let launcher = child.id();
    // From 10 s in (start-up and the run-up's first seconds aside) to the last look while all
    // ran: per pid, the first and the last reading.
    let started = Instant::now();
    let mut first: BTreeMap<String, (u32, Instant, u64)> = BTreeMap::new();
    let mut last: BTreeMap<String, (Instant, u64, u64)> = BTreeMap::new();
    let deadline = started + Duration::from_secs_f64(seconds + 90.0);
    let status = loop {
        if let Some(st) = child.try_wait()? {
            break st;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            bail!(
                "springwatch run --plant with {n} screens did not end in time (logs in {})",
                dir.display()
            );
        }
        let t = started.elapsed().as_secs_f64();
        if t >= 10.0 && t <= seconds - 2.0 {
            let mut all: Vec<(String, u32)> = read_pids(&pids);
            all.push(("launcher".into(), launcher));
            let now = Instant::now();
            for (name, pid) in all {
                let Some((cpu, hwm)) = usage(pid) else { continue };
                // A restarted child (another pid) starts its count again.
                if first.get(&name).is_none_or(|f| f.0 != pid) {
                    first.insert(name.clone(), (pid, now, cpu));
                }
                last.insert(name, (now, cpu, hwm));
            }
        }
        std::thread::sleep(Duration::from_millis(500));
    };
    if !status.success() {
        bail!(
            "springwatch run --plant with {n} screens failed ({status}; logs in {})",
            dir.display()
        );
    }
    let mut cpu_by_role: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut rss_by_role: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let (mut total_cpu, mut total_rss) = (0.0, 0.0);
    for (name, (_, t0, c0)) in &first {
        let Some((t1, c1, hwm)) = last.get(name) else { continue };
        let wall = (*t1 - *t0).as_secs_f64();
        let pct = if wall > 0.0 {
            100.0 * c1.saturating_sub(*c0) as f64 / 1e9 / wall
        } else {
            0.0
        };
        let role = name.split('.').next().unwrap_or(name).to_string();
        total_cpu += pct;
        total_rss += *hwm as f64 / 1024.0;
        cpu_by_role.entry(role.clone()).or_default().push(pct);
        rss_by_role.entry(role).or_default().push(*hwm as f64 / 1024.0);
    }
    let mean = |m: BTreeMap<String, Vec<f64>>| -> BTreeMap<String, f64> {
        m.into_iter()
            .map(|(k, v)| (k, v.iter().sum::<f64>() / v.len().max(1) as f64))
            .collect()
    };
    let text = std::fs::read_to_string(&summary).with_context(|| format!("reading {}", summary.display()))?;
    let summary: SummaryRead =
        serde_json::from_str(&text).with_context(|| format!("{}: not a plant run's summary", summary.display()))?;
    if summary.screens.len() != n {
        bail!("the summary lists {} screens, not {n}", summary.screens.len());
    }
    let mut alarms_wrong = Vec::new();
    let (mut min_rtf, mut dropped) = (f64::INFINITY, 0u64);
    for (i, s) in summary.screens.iter().enumerate() {
        // One source, the broken spring: a chattering alarm raised twice counts once.
        let mut alarmed: Vec<&str> = s.alarms.iter().map(|a| a.source.as_str()).collect();
        alarmed.dedup();
        if alarmed != [broken_spring(i).as_str()] {
            alarms_wrong.push(format!("screen-{i}: {} broken, alarmed {alarmed:?}", broken_spring(i)));
        }
        // A producer that reported no pace did not keep it.
        min_rtf = min_rtf.min(s.real_time_factor.unwrap_or(0.0));
        dropped += s.frames.dropped + s.frames.not_received;
    }
    let (mut p99_ns, mut decisions) = (0u64, 0u64);
    for i in 0..n {
        let path = dir.join("latency").join(format!("alarm.screen-{i}.json"));
        let a: AlarmLatencyFile = serde_json::from_str(
            &std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?,
        )
        .with_context(|| format!("{}", path.display()))?;
        p99_ns = p99_ns.max(a.pipeline_processing.p99_ns);
        decisions += a.pipeline_processing.count;
    }
    let min_real_time = min_rtf >= 0.99 && dropped == 0;
    if alarms_wrong.is_empty() && min_real_time {
        let _ = std::fs::remove_dir_all(&dir);
    } else {
        eprintln!("  kept for a look: {} ({alarms_wrong:?})", dir.display());
    }
    Ok(ScalingRow {
        screens: n,
        total_cpu_percent: total_cpu,
        cpu_used_fraction: total_cpu / (100.0 * cpus as f64),
        cpu_percent_per_process: mean(cpu_by_role),
        total_rss_mib: total_rss,
        rss_mib_per_process: mean(rss_by_role),
        processing_p99_us: p99_ns as f64 / 1000.0,
        decisions,
        min_real_time_factor: min_rtf,
        frames_dropped: dropped,
        alarms_right: alarms_wrong.is_empty(),
        alarms_wrong,
        real_time: min_real_time,
    })
}

/// What the bench reads of `springwatch run --plant`'s summary (`commands::run::PlantSummary`).
#[derive(Debug, serde::Deserialize)]
struct SummaryRead {
    screens: Vec<ScreenRead>,
}

#[derive(Debug, serde::Deserialize)]
struct ScreenRead {
    real_time_factor: Option<f64>,
    frames: FramesRead,
    alarms: Vec<AlarmRead>,
}

#[derive(Debug, serde::Deserialize)]
struct FramesRead {
    dropped: u64,
    not_received: u64,
}

#[derive(Debug, serde::Deserialize)]
struct AlarmRead {
    source: String,
}

/// The run's pid file (`{"estimator.screen-0": pid, …}`; a child that is down is null).
fn read_pids(path: &Path) -> Vec<(String, u32)> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    let map: BTreeMap<String, Option<u32>> = serde_json::from_str(&text).unwrap_or_default();
    map.into_iter().filter_map(|(k, v)| v.map(|p| (k, p))).collect()
}
