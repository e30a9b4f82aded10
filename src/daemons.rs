//! The three processes' entry points, shared by their own binaries (`springwatch-producer`,
//! `springwatch-estimator`, `springwatch-alarm`) and by the launcher, which starts them from
//! itself (`springwatch producer|estimator|alarm`, hidden) when the binaries are not installed
//! beside it.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use serde::{Deserialize, Deserializer, Serialize};
use springwatch_alarm::process::{AlarmProcessConfig, AlarmSummary, default_journal};
use springwatch_estimator::process::{EstimatorProcessConfig, EstimatorSummary};
use springwatch_producer::Scenario;
use springwatch_producer::process::{Pacing, ProducerConfig, ProducerSummary, Source};
use springwatch_wire::frame::RefusedFrames;
use springwatch_wire::ipc::{DEFAULT_PREFIX, IpcSettings, QueueBound};
use springwatch_wire::wake::{WakeMode, WakeSettings};

use crate::args::{DaemonSettings, checked_speed, duration_option};
use crate::pipeline::PipelineConfig;

/// Simulates (or replays) the screen and publishes twelve accelerometers and a tachometer.
#[derive(Debug, Clone, clap::Args)]
pub struct ProducerArgs {
    /// Screen file; the scenario's, else the paper's SLK3661W.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// This screen's name on the plant (its services, journal and Sparkplug device), when one
    /// screen file serves several screens; default: the screen file's `name`.
    #[arg(long)]
    pub screen_name: Option<String>,
    /// Scenario file; the embedded demo if neither this nor --replay is given.
    #[arg(long, conflicts_with = "replay")]
    pub scenario: Option<PathBuf>,
    /// Replay a recording (springwatch record) instead of simulating.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Publish at N × real time.
    #[arg(long, conflicts_with = "max_speed")]
    pub speed: Option<f64>,
    /// As fast as the subscribers take it (waits for them: no frame is lost).
    #[arg(long)]
    pub max_speed: bool,
    /// iceoryx2 prefix: processes with the same prefix talk to each other.
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Wait up to this long for a first subscriber before starting, s.
    #[arg(long, default_value_t = 0.0)]
    pub wait_for_subscriber_s: f64,
    /// Log a summary this often, s.
    #[arg(long, default_value_t = 5.0)]
    pub summary_s: f64,
}

pub fn producer(args: &ProducerArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let (source, scenario_screen) = match (&args.scenario, &args.replay) {
        (_, Some(r)) => (Source::Replay(r.clone()), None),
        (Some(p), None) => {
            let sc = Scenario::load(p).with_context(|| format!("loading scenario {}", p.display()))?;
            let screen = sc.screen.clone();
            (Source::Simulate(Box::new(sc)), screen)
        }
        (None, None) => (Source::Simulate(Box::new(Scenario::demo()?)), None),
    };
    let screen = crate::commands::load_screen_as(
        args.screen.as_deref().or(scenario_screen.as_deref()),
        args.screen_name.as_deref(),
    )?;
    let pacing = match checked_speed(args.speed, args.max_speed, 1.0)? {
        Some(speed) => Pacing::Paced { speed },
        None => Pacing::MaxSpeed,
    };
    let wait_for_subscriber = duration_option("--wait-for-subscriber-s", args.wait_for_subscriber_s, 0.0)?;
    let summary_every = duration_option("--summary-s", args.summary_s, 1e-3)?;
    let cfg = ProducerConfig {
        screen,
        source,
        pacing,
        ipc: IpcSettings::new(&args.prefix)?,
        summary_every,
        wait_for_subscriber,
    };
    let summary = springwatch_producer::process::run(cfg, &shutdown)?;
    println!("{}", serde_json::to_string(&ProducerSummaryLine::from(&summary))?);
    Ok(())
}

/// The producer's last stdout line (one JSON object), read back by `springwatch run`.
/// Fields in alphabetical order, the order of the `json!` object this replaced.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProducerSummaryLine {
    pub dropped: u64,
    pub frames: u64,
    pub interrupted: bool,
    /// `null` in the JSON when not finite (serde_json's rule), read back as NaN.
    #[serde(deserialize_with = "f64_or_nan")]
    pub real_time_factor: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub simulated_s: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub wall_s: f64,
}

impl From<&ProducerSummary> for ProducerSummaryLine {
    fn from(s: &ProducerSummary) -> ProducerSummaryLine {
        ProducerSummaryLine {
            dropped: s.dropped,
            frames: s.frames,
            interrupted: s.interrupted,
            real_time_factor: s.real_time_factor(),
            simulated_s: s.simulated_s,
            wall_s: s.wall_s,
        }
    }
}

/// serde_json writes a non-finite f64 as `null`; this reads it back as NaN.
fn f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Subscribes to sensor frames and publishes stiffness estimates with uncertainty.
#[derive(Debug, Clone, clap::Args)]
pub struct EstimatorArgs {
    /// Screen file (nominal geometry, mass, inertia, damping, exciter); the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// This screen's name on the plant (its services, journal and Sparkplug device), when one
    /// screen file serves several screens; default: the screen file's `name`.
    #[arg(long)]
    pub screen_name: Option<String>,
    #[command(flatten)]
    pub settings: DaemonSettings,
    /// Spin on the frame subscriber instead of sleeping until the producer's event (the same as
    /// `--wake busy-poll`).
    #[arg(long)]
    pub busy_poll: bool,
    /// How to wait for frames: event, predictive or busy-poll (overrides `[wake] mode`).
    #[arg(long, value_parser = parse_wake_mode)]
    pub wake: Option<WakeMode>,
    /// Exit after the last frame of a scenario or recording.
    #[arg(long)]
    pub exit_on_end: bool,
    /// Frames stopped for this long: the stream is stale, s.
    #[arg(long, default_value_t = 0.5)]
    pub stale_after_s: f64,
    /// At exit, write the frame hop and processing latency percentiles here (JSON).
    #[arg(long)]
    pub latency_json: Option<PathBuf>,
    /// The plant's commissioning baseline (`springwatch commission`): sensors, force, damping and
    /// inertia as commissioned, and every spring's change against it. Without it the estimator
    /// runs uncommissioned.
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// Lockstep with a producer at `--max-speed`: at most N frames (1–64) wait for the estimator
    /// and estimates wait for room at their subscribers instead of being dropped. Default: real
    /// time, 64-deep buffers, a full one drops (counted).
    #[arg(long, value_parser = parse_queue_bound)]
    pub queue_bound: Option<QueueBound>,
}

pub fn estimator(args: &EstimatorArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let screen = crate::commands::load_screen_as(args.screen.as_deref(), args.screen_name.as_deref())?;
    let pipeline = PipelineConfig::load_or_default(args.settings.config.as_deref())?;
    let stale_after = duration_option("--stale-after-s", args.stale_after_s, 1e-3)?;
    let cfg = EstimatorProcessConfig {
        screen,
        estimator: pipeline.estimator,
        ipc: IpcSettings::new(&args.settings.prefix)?,
        wake: wake_settings(
            pipeline.wake,
            if args.busy_poll {
                Some(WakeMode::BusyPoll)
            } else {
                args.wake
            },
        ),
        status_every: Duration::from_millis(100),
        stale_after,
        startup_grace: Duration::from_secs(5),
        exit_on_end: args.exit_on_end,
        latency_json: args.latency_json.clone(),
        queue_bound: args.queue_bound,
        baseline: match &args.baseline {
            Some(p) => Some((
                springwatch_estimator::baseline::Baseline::load(p)?,
                p.display().to_string(),
            )),
            None => None,
        },
    };
    let summary = springwatch_estimator::process::run(cfg, &shutdown)?;
    println!("{}", serde_json::to_string(&EstimatorSummaryLine::from(&summary))?);
    Ok(())
}

/// The estimator's last stdout line (one JSON object), read back by `springwatch run`.
/// Fields in alphabetical order, the order of the `json!` object this replaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorSummaryLine {
    pub estimates: u64,
    pub estimates_dropped: u64,
    pub frames: u64,
    /// Refused by validation, in all and by reason.
    #[serde(default)]
    pub frames_invalid: u64,
    #[serde(default)]
    pub frames_invalid_by_reason: RefusedFrames,
    pub frames_lost: u64,
    /// Times the sequence number went back (a restarted or replayed stream).
    #[serde(default)]
    pub seq_backward: u64,
}

impl From<&EstimatorSummary> for EstimatorSummaryLine {
    fn from(s: &EstimatorSummary) -> EstimatorSummaryLine {
        EstimatorSummaryLine {
            estimates: s.estimates,
            estimates_dropped: s.estimates_dropped,
            frames: s.frames,
            frames_invalid: s.frames_invalid,
            frames_invalid_by_reason: s.refused_frames,
            frames_lost: s.frames_lost,
            seq_backward: s.seq_backward,
        }
    }
}

/// Turns stiffness estimates and stream health into ISA-18.2 alarms, journalled before they
/// are published.
#[derive(Debug, Clone, clap::Args)]
pub struct AlarmArgs {
    /// Screen file; the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// This screen's name on the plant (its services, journal and Sparkplug device), when one
    /// screen file serves several screens; default: the screen file's `name`.
    #[arg(long)]
    pub screen_name: Option<String>,
    #[command(flatten)]
    pub settings: DaemonSettings,
    /// The journal (JSON Lines); default: the user's state directory, per prefix and screen.
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// At exit, write the estimate hop, processing and frame-to-decision latency percentiles here.
    #[arg(long)]
    pub latency_json: Option<PathBuf>,
    /// How to wait for estimates: event, predictive or busy-poll (overrides `[wake] mode`).
    #[arg(long, value_parser = parse_wake_mode)]
    pub wake: Option<WakeMode>,
    /// Lockstep with a producer at `--max-speed`: at most N estimates (1–64) wait for the alarm
    /// process (the estimator's `--queue-bound` makes them wait for room). Default: real time.
    #[arg(long, value_parser = parse_queue_bound)]
    pub queue_bound: Option<QueueBound>,
}

fn parse_queue_bound(s: &str) -> Result<QueueBound, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("queue bound `{s}` is not a whole number of inputs"))?;
    QueueBound::new(n)
}

fn parse_wake_mode(s: &str) -> Result<WakeMode, String> {
    WakeMode::parse(s).ok_or_else(|| format!("{s:?}: one of event, predictive, busy-poll"))
}

/// The `[wake]` settings with the command line's mode, if it gives one.
fn wake_settings(settings: WakeSettings, mode: Option<WakeMode>) -> WakeSettings {
    WakeSettings {
        mode: mode.unwrap_or(settings.mode),
        ..settings
    }
}

pub fn alarm(args: &AlarmArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let screen = crate::commands::load_screen_as(args.screen.as_deref(), args.screen_name.as_deref())?;
    let pipeline = PipelineConfig::load_or_default(args.settings.config.as_deref())?;
    let journal = args
        .journal
        .clone()
        .unwrap_or_else(|| default_journal(&args.settings.prefix, &screen.name));
    let cfg = AlarmProcessConfig {
        screen,
        alarm: pipeline.alarm,
        ipc: IpcSettings::new(&args.settings.prefix)?,
        journal,
        liveness_every: Duration::from_millis(100),
        latency_json: args.latency_json.clone(),
        wake: wake_settings(pipeline.wake, args.wake),
        queue_bound: args.queue_bound,
    };
    let summary = springwatch_alarm::process::run(cfg, &shutdown)?;
    println!("{}", serde_json::to_string(&AlarmSummaryLine::from(&summary))?);
    Ok(())
}

/// The alarm process's last stdout line (one JSON object), read back by `springwatch run`.
/// Fields in alphabetical order, the order of the `json!` object this replaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlarmSummaryLine {
    pub commands: u64,
    pub estimates: u64,
    pub events: u64,
    /// Journal appends that failed, and events never journalled by the end.
    #[serde(default)]
    pub journal_failures: u64,
    /// Operator commands, estimates and stream statuses refused (another version, a bad code
    /// or value; each kind logged).
    #[serde(default)]
    pub refused_commands: u64,
    #[serde(default)]
    pub refused_estimates: u64,
    #[serde(default)]
    pub refused_statuses: u64,
    pub restored: u64,
    #[serde(default)]
    pub unjournalled: u64,
}

impl From<&AlarmSummary> for AlarmSummaryLine {
    fn from(s: &AlarmSummary) -> AlarmSummaryLine {
        AlarmSummaryLine {
            commands: s.commands,
            estimates: s.estimates,
            events: s.events,
            journal_failures: s.journal_failures,
            refused_commands: s.refused_commands,
            refused_estimates: s.refused_estimates,
            refused_statuses: s.refused_statuses,
            restored: s.restored,
            unjournalled: s.unjournalled,
        }
    }
}

/// The last line of `text` that holds a JSON object, deserialized: `Ok(None)` if there is none
/// (a process that was killed prints no summary); an error naming `path` and serde's message if
/// the line is not a `T`.
pub fn read_summary_line<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> anyhow::Result<Option<T>> {
    let Some(line) = text.lines().rev().find(|l| l.trim_start().starts_with('{')) else {
        return Ok(None);
    };
    serde_json::from_str(line).map(Some).with_context(|| {
        format!(
            "{}: the summary line is not a {}",
            path.display(),
            std::any::type_name::<T>()
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The structs print the very text the `json!` objects they replaced printed.
    #[test]
    fn summary_lines_print_the_same_text_as_before() {
        let producer = ProducerSummary {
            frames: 4000,
            simulated_s: 100.0,
            wall_s: 25.5,
            dropped: 3,
            interrupted: false,
        };
        let before = serde_json::json!({
            "frames": producer.frames,
            "simulated_s": producer.simulated_s,
            "wall_s": producer.wall_s,
            "real_time_factor": producer.real_time_factor(),
            "dropped": producer.dropped,
            "interrupted": producer.interrupted,
        })
        .to_string();
        let line = ProducerSummaryLine::from(&producer);
        assert_eq!(serde_json::to_string(&line).expect("json"), before);
        let back: ProducerSummaryLine = read_summary_line(&before, Path::new("p.out"))
            .expect("reads")
            .expect("a line");
        // serde_json parses floats to within an ulp, not always exactly.
        assert_eq!((back.frames, back.dropped, back.interrupted), (4000, 3, false));
        assert!((back.real_time_factor - line.real_time_factor).abs() < 1e-12);

        let estimator = EstimatorSummary {
            frames: 10,
            frames_lost: 1,
            frames_invalid: 3,
            refused_frames: RefusedFrames {
                version: 1,
                length: 2,
                ..Default::default()
            },
            seq_backward: 1,
            estimates: 2,
            estimates_dropped: 0,
        };
        let before = serde_json::json!({"frames": estimator.frames, "frames_invalid": 3, "frames_invalid_by_reason": {"length": 2, "sample_rate": 0, "time": 0, "version": 1}, "frames_lost": estimator.frames_lost, "seq_backward": 1, "estimates": estimator.estimates, "estimates_dropped": estimator.estimates_dropped}).to_string();
        assert_eq!(
            serde_json::to_string(&EstimatorSummaryLine::from(&estimator)).expect("json"),
            before
        );

        let alarm = AlarmSummary {
            estimates: 7,
            events: 2,
            restored: 1,
            commands: 0,
            refused_commands: 3,
            refused_estimates: 4,
            refused_statuses: 0,
            journal_failures: 0,
            unjournalled: 0,
        };
        let before = serde_json::json!({"estimates": alarm.estimates, "events": alarm.events, "journal_failures": 0, "refused_commands": 3, "refused_estimates": 4, "refused_statuses": 0, "restored": alarm.restored, "commands": alarm.commands, "unjournalled": 0}).to_string();
        assert_eq!(
            serde_json::to_string(&AlarmSummaryLine::from(&alarm)).expect("json"),
            before
        );
    }

    #[test]
    fn a_non_finite_float_reads_back_as_nan() {
        let text =
            r#"{"dropped":0,"frames":0,"interrupted":true,"real_time_factor":null,"simulated_s":0.0,"wall_s":0.0}"#;
        let line: Option<ProducerSummaryLine> = read_summary_line(text, Path::new("p.out")).expect("reads");
        assert!(line.is_some_and(|l| l.real_time_factor.is_nan()));
    }

    #[test]
    fn a_renamed_key_fails_loudly() {
        let text = "log line\n{\"frames_seen\":1,\"frames_lost\":0,\"estimates\":0,\"estimates_dropped\":0}\n";
        let err =
            read_summary_line::<EstimatorSummaryLine>(text, Path::new("/tmp/estimator-1.out")).expect_err("must fail");
        let msg = format!("{err:#}");
        assert!(
            msg.contains("/tmp/estimator-1.out") && msg.contains("frames_seen"),
            "{msg}"
        );
        assert_eq!(
            read_summary_line::<EstimatorSummaryLine>("no json", Path::new("x")).expect("ok"),
            None
        );
    }
}

/// `--mqtt …` options, shared by `springwatch-mqtt` and `springwatch run`; each overrides the
/// `[mqtt]` setting of the same name.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct MqttOptions {
    /// The broker: mqtt://HOST:PORT, or mqtts://HOST:PORT for TLS.
    #[arg(long = "mqtt")]
    pub url: Option<String>,
    /// Sparkplug group id (default springwatch).
    #[arg(long = "mqtt-group")]
    pub group: Option<String>,
    /// Sparkplug edge node id (default: the host name).
    #[arg(long = "mqtt-node")]
    pub node: Option<String>,
    /// MQTT user name.
    #[arg(long = "mqtt-user", requires = "password_file")]
    pub user: Option<String>,
    /// File holding the MQTT password (never the password on the command line).
    #[arg(long = "mqtt-password-file", requires = "user")]
    pub password_file: Option<PathBuf>,
    /// CA certificate (PEM) of the broker's TLS certificate.
    #[arg(long = "mqtt-ca")]
    pub ca_file: Option<PathBuf>,
}

impl MqttOptions {
    /// The settings with these options over them.
    pub fn apply(&self, mut cfg: springwatch_mqtt::config::MqttConfig) -> springwatch_mqtt::config::MqttConfig {
        if let Some(u) = &self.url {
            cfg.url = Some(u.clone());
        }
        if let Some(g) = &self.group {
            cfg.group = g.clone();
        }
        if let Some(n) = &self.node {
            cfg.node = n.clone();
        }
        if let Some(u) = &self.user {
            cfg.user = Some(u.clone());
            cfg.password_file = self.password_file.clone();
        }
        if let Some(c) = &self.ca_file {
            cfg.ca_file = Some(c.clone());
        }
        cfg
    }

    /// As command-line arguments again (for a child).
    pub fn to_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        let mut push = |flag: &str, v: Option<String>| {
            if let Some(v) = v {
                a.extend([flag.to_string(), v]);
            }
        };
        push("--mqtt", self.url.clone());
        push("--mqtt-group", self.group.clone());
        push("--mqtt-node", self.node.clone());
        push("--mqtt-user", self.user.clone());
        push(
            "--mqtt-password-file",
            self.password_file.as_ref().map(|p| p.display().to_string()),
        );
        push("--mqtt-ca", self.ca_file.as_ref().map(|p| p.display().to_string()));
        a
    }
}

/// Publishes one screen's estimates, alarms and health to the plant's MQTT broker as a
/// Sparkplug B edge node, and relays a host's acknowledgements to the alarm process.
#[derive(Debug, Clone, clap::Args)]
pub struct MqttArgs {
    /// Screen file; the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// This screen's name on the plant (its services, journal and Sparkplug device), when one
    /// screen file serves several screens; default: the screen file's `name`.
    #[arg(long)]
    pub screen_name: Option<String>,
    /// Every screen of this PC's plant file (configs/plant.toml), each a Sparkplug device of
    /// the node (named for the PC unless `[mqtt] node` says otherwise).
    #[arg(long, conflicts_with_all = ["screen", "screen_name", "journal"])]
    pub plant: Option<PathBuf>,
    /// With `--plant`: the screens' journals are `DIR/<screen>.alarms.jsonl` (default: the
    /// plant file's `journal_dir`, else the alarm process's default).
    #[arg(long, requires = "plant")]
    pub journal_dir: Option<PathBuf>,
    #[command(flatten)]
    pub settings: DaemonSettings,
    #[command(flatten)]
    pub mqtt: MqttOptions,
    /// The alarm journal, read at start for the alarms' states (default: the alarm process's).
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// The spool of data waiting for the broker (default: beside the journal).
    #[arg(long)]
    pub spool: Option<PathBuf>,
}

pub fn mqtt(args: &MqttArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let pipeline = PipelineConfig::load_or_default(args.settings.config.as_deref())?;
    let mut mqtt = args.mqtt.apply(pipeline.mqtt);
    // The options are checked as the file's keys are.
    let mut checker = springwatch_model::config::Checker::new();
    mqtt.check("mqtt", &mut checker);
    checker.finish("the --mqtt options and [mqtt] settings")?;
    let (broker, password) = broker_login(&mqtt)?;
    let prefix = &args.settings.prefix;
    let (screens, default_spool) = match &args.plant {
        Some(p) => {
            let plant = crate::plant::Plant::load(p)?;
            if mqtt.node.is_empty() {
                mqtt.node = plant.name.clone();
            }
            let screens: Vec<springwatch_mqtt::process::BridgeScreen> = plant
                .screens
                .iter()
                .map(|s| springwatch_mqtt::process::BridgeScreen {
                    screen: s.params.clone(),
                    journal: Some(plant.journal_of(s.name(), args.journal_dir.as_deref(), prefix)),
                })
                .collect();
            // The node's one spool, beside the first screen's journal.
            let first = plant.journal_of(plant.screens[0].name(), args.journal_dir.as_deref(), prefix);
            (
                screens,
                first.with_file_name(format!("{}.mqtt-spool.jsonl", plant.name)),
            )
        }
        None => {
            let screen = crate::commands::load_screen_as(args.screen.as_deref(), args.screen_name.as_deref())?;
            let journal = args
                .journal
                .clone()
                .unwrap_or_else(|| default_journal(prefix, &screen.name));
            let spool = journal.with_extension("mqtt-spool.jsonl");
            (
                vec![springwatch_mqtt::process::BridgeScreen {
                    screen,
                    journal: Some(journal),
                }],
                spool,
            )
        }
    };
    let spool = args
        .spool
        .clone()
        .or_else(|| mqtt.spool.clone())
        .unwrap_or(default_spool);
    let cfg = springwatch_mqtt::process::BridgeConfig {
        node_id: mqtt.node_id(),
        screens,
        ipc: IpcSettings::new(prefix)?,
        mqtt,
        broker,
        password,
        spool,
    };
    let summary = springwatch_mqtt::process::run(cfg, &shutdown)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}

/// The broker of checked `[mqtt]` settings, and the password from its file: what the bridge and
/// the plant view connect with.
pub fn broker_login(
    mqtt: &springwatch_mqtt::config::MqttConfig,
) -> anyhow::Result<(springwatch_mqtt::config::Broker, Option<String>)> {
    let Some(url) = mqtt.url.as_deref() else {
        anyhow::bail!("no broker: give --mqtt mqtt://HOST:PORT or set url in [mqtt]");
    };
    let broker = springwatch_mqtt::config::Broker::parse(url).map_err(anyhow::Error::msg)?;
    let password = match &mqtt.password_file {
        Some(p) => Some(
            std::fs::read_to_string(p)
                .with_context(|| format!("reading the MQTT password file {}", p.display()))?
                .trim_end_matches(['\r', '\n'])
                .to_string(),
        ),
        None => None,
    };
    Ok((broker, password))
}

/// Serves the live view (a web page, its JSON API and server-sent events) of one screen, or
/// of every screen of a plant PC (`--plant`, with a screen picker).
#[derive(Debug, Clone, clap::Args)]
pub struct HmiArgs {
    /// Screen file; the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// This screen's name on the plant (its services, journal and Sparkplug device), when one
    /// screen file serves several screens; default: the screen file's `name`.
    #[arg(long)]
    pub screen_name: Option<String>,
    /// Every screen of this PC's plant file (configs/plant.toml), each with its journal and its
    /// history beside it.
    #[arg(long, conflicts_with_all = ["screen", "screen_name", "journal", "history"])]
    pub plant: Option<PathBuf>,
    /// With `--plant`: the screens' journals are `DIR/<screen>.alarms.jsonl` (default: the
    /// plant file's `journal_dir`, else the alarm process's default).
    #[arg(long, requires = "plant")]
    pub journal_dir: Option<PathBuf>,
    #[command(flatten)]
    pub settings: DaemonSettings,
    /// Where to serve (overrides `[hmi] bind`; an address other than loopback needs
    /// `allow_remote = true` in `[hmi]`).
    #[arg(long)]
    pub bind: Option<String>,
    /// The users who may act (overrides `[hmi] users_file`).
    #[arg(long)]
    pub users: Option<PathBuf>,
    /// The alarm journal, read at start for the alarms' states (default: the alarm process's).
    #[arg(long)]
    pub journal: Option<PathBuf>,
    /// The trends' minute-by-minute history, kept across restarts (overrides `[hmi]
    /// history_file`; default: beside the journal).
    #[arg(long)]
    pub history: Option<PathBuf>,
}

pub fn hmi(args: &HmiArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let pipeline = PipelineConfig::load_or_default(args.settings.config.as_deref())?;
    let mut settings = pipeline.hmi;
    if let Some(b) = &args.bind {
        settings.bind = b.clone();
    }
    if let Some(u) = &args.users {
        settings.users_file = Some(u.clone());
    }
    let mut checker = springwatch_model::config::Checker::new();
    settings.check("hmi", &mut checker);
    checker.finish("the --bind option and [hmi] settings")?;
    let bind: std::net::SocketAddr = settings.bind.parse().context("bind address")?;
    let prefix = &args.settings.prefix;
    let beside = |journal: &std::path::Path| journal.with_extension("hmi-history.jsonl");
    let screens = match &args.plant {
        Some(p) => {
            let plant = crate::plant::Plant::load(p)?;
            if settings.history_file.is_some() {
                anyhow::bail!(
                    "[hmi] history_file names one file; with --plant each screen keeps its history beside its journal: remove the key"
                );
            }
            plant
                .screens
                .iter()
                .map(|s| {
                    let journal = plant.journal_of(s.name(), args.journal_dir.as_deref(), prefix);
                    springwatch_hmi::process::HmiScreen {
                        screen: s.params.clone(),
                        history_file: Some(beside(&journal)),
                        journal: Some(journal),
                    }
                })
                .collect()
        }
        None => {
            let screen = crate::commands::load_screen_as(args.screen.as_deref(), args.screen_name.as_deref())?;
            let journal = args
                .journal
                .clone()
                .unwrap_or_else(|| default_journal(prefix, &screen.name));
            vec![springwatch_hmi::process::HmiScreen {
                screen,
                history_file: Some(
                    args.history
                        .clone()
                        .or_else(|| settings.history_file.clone())
                        .unwrap_or_else(|| beside(&journal)),
                ),
                journal: Some(journal),
            }]
        }
    };
    let cfg = springwatch_hmi::process::HmiConfig {
        screens,
        ipc: IpcSettings::new(prefix)?,
        bind,
        users: settings.users_file.clone(),
        read_requires_login: settings.read_requires_login,
        session_ttl: Duration::from_secs_f64(settings.session_ttl_s),
        history_days: settings.history_days,
    };
    springwatch_hmi::process::run(cfg, shutdown)?;
    Ok(())
}
