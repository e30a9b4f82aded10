//! What `springwatch run` shows while the pipeline runs: it listens to the estimates and the
//! alarm events itself, and draws a progress bar on a terminal, else a plain line every 2 s.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use springwatch_alarm::Transition;
use springwatch_alarm::process::from_event;
use springwatch_model::SpringId;
use springwatch_wire::alarm::{AlarmEvent, AlarmKind, AlarmState, Priority, get_str};
use springwatch_wire::estimate::{STIFFNESS_ESTIMATE_VERSION, StiffnessEstimate};
use springwatch_wire::ipc::{self, IpcError, IpcNode, IpcSettings, PubSubService, ServiceNames, Subscriber};

/// Alarm events the launcher keeps (a few hundred bytes each): a chattering alarm over a long
/// run cannot grow its memory without bound.
pub const MAX_SEEN_EVENTS: usize = 100_000;

/// The launcher's own subscriptions to the estimates and the alarm events.
pub struct PipelineTap {
    // Dropped in this order (ports, services, node) before the run's resources are removed.
    estimates: Subscriber<StiffnessEstimate>,
    alarm_events: Subscriber<AlarmEvent>,
    _estimates_service: PubSubService<StiffnessEstimate>,
    _alarms_service: PubSubService<AlarmEvent>,
    _node: IpcNode,
    /// The newest estimate received.
    pub last_estimate: Option<StiffnessEstimate>,
    /// Active alarms (not notices) by source: (priority, state).
    active: BTreeMap<String, (Priority, AlarmState)>,
    /// The alarm events received, in order, the newest [`MAX_SEEN_EVENTS`]: the record when
    /// the journal is incomplete.
    pub seen: std::collections::VecDeque<Transition>,
    /// Older events let go of to stay within that bound.
    pub seen_dropped: u64,
    /// Estimates of another version (or a non-finite time) not shown.
    ignored_estimates: u64,
}

impl PipelineTap {
    pub fn subscribe(settings: &IpcSettings, screen: &str) -> Result<PipelineTap, IpcError> {
        let names = ServiceNames::new(screen);
        let node = settings.node(ipc::node_names::RUN)?;
        let estimates_service = ipc::pubsub::<StiffnessEstimate>(&node, &names.estimates()?)?;
        let estimates = ipc::subscriber(&estimates_service, "subscribe to estimates")?;
        let alarms_service = ipc::pubsub::<AlarmEvent>(&node, &names.alarms()?)?;
        let alarm_events = ipc::subscriber(&alarms_service, "subscribe to alarms")?;
        Ok(PipelineTap {
            estimates,
            alarm_events,
            _estimates_service: estimates_service,
            _alarms_service: alarms_service,
            _node: node,
            last_estimate: None,
            active: BTreeMap::new(),
            seen: std::collections::VecDeque::new(),
            seen_dropped: 0,
            ignored_estimates: 0,
        })
    }

    /// Takes every estimate waiting (keeping the newest).
    pub fn drain_estimates(&mut self) {
        while let Ok(Some(e)) = self.estimates.receive() {
            // One of another layout is not shown or summarised as if it were this one.
            if e.version == STIFFNESS_ESTIMATE_VERSION && e.t_s.is_finite() {
                self.last_estimate = Some(*e);
            } else {
                self.ignored_estimates += 1;
                // Logged at 1, 2, 4, 8, … so that a flood of them cannot flood the log.
                if self.ignored_estimates.is_power_of_two() {
                    tracing::warn!(
                        version = e.version,
                        ignored = self.ignored_estimates,
                        "estimates this build does not understand: ignored"
                    );
                }
            }
        }
    }

    /// Takes every alarm event waiting into the set of active alarms and the record of
    /// transitions seen on the wire.
    pub fn drain_alarm_events(&mut self) {
        while let Ok(Some(a)) = self.alarm_events.receive() {
            // An event this build cannot read is shown as nothing rather than guessed (the
            // alarm process and its journal have it).
            let t = match from_event(&a) {
                Ok(t) => t,
                Err(error) => {
                    tracing::warn!(source = %get_str(&a.source), %error, "alarm event not understood");
                    continue;
                }
            };
            // Shown while it stands annunciated (a shelved alarm is not on the line).
            let annunciated = matches!(t.state, AlarmState::Unacknowledged | AlarmState::Acknowledged);
            if annunciated && t.kind != AlarmKind::Notice {
                self.active.insert(t.source.clone(), (t.priority, t.state));
            } else {
                self.active.remove(&t.source);
            }
            if self.seen.len() == MAX_SEEN_EVENTS {
                self.seen.pop_front();
                self.seen_dropped += 1;
            }
            self.seen.push_back(t);
        }
    }
}

/// The progress bar (on a terminal) or the plain lines.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    last_line: Instant,
    total_s: f64,
    /// On a plant PC: the screen, before each plain line (no bar: one per screen would clash).
    label: Option<String>,
}

impl Progress {
    /// One screen's lines, labelled with its name, every 5 s.
    pub fn of_screen(total_s: f64, screen: &str) -> Progress {
        Progress {
            bar: None,
            last_line: Instant::now(),
            total_s,
            label: Some(screen.to_string()),
        }
    }

    pub fn new(total_s: f64) -> Progress {
        let bar = std::io::stdout().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new((total_s * 10.0).round() as u64);
            let style = indicatif::ProgressStyle::with_template("{bar:24.cyan/blue} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
            b.set_style(style);
            b
        });
        Progress {
            bar,
            last_line: Instant::now(),
            total_s,
            label: None,
        }
    }

    /// Reads what the tap has waiting and shows it.
    pub fn update(&mut self, tap: &mut PipelineTap, wall_s: f64) {
        tap.drain_estimates();
        tap.drain_alarm_events();
        let last = tap.last_estimate.as_ref();
        let line = progress_line(last, &tap.active, wall_s, self.total_s);
        if let Some(b) = &self.bar {
            b.set_position(last.map(|e| (e.t_s * 10.0) as u64).unwrap_or(0));
            b.set_message(line);
        } else if let Some(label) = &self.label {
            if self.last_line.elapsed() >= Duration::from_secs(5) {
                println!("{label}: {line}");
                self.last_line = Instant::now();
            }
        } else if self.last_line.elapsed() >= Duration::from_secs(2) {
            println!("{line}");
            self.last_line = Instant::now();
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

fn progress_line(
    estimate: Option<&StiffnessEstimate>,
    active: &BTreeMap<String, (Priority, AlarmState)>,
    wall_s: f64,
    total_s: f64,
) -> String {
    let Some(e) = estimate else {
        return format!("{wall_s:5.1} s: waiting for the first estimate…");
    };
    let springs: Vec<String> = SpringId::vertical()
        .map(|s| {
            let p = e.springs[s.index()];
            format!("{s} {:5.1}%", 100.0 * p.value / p.nominal.max(1.0))
        })
        .collect();
    let alarms = if active.is_empty() {
        "no alarms".to_string()
    } else {
        active
            .iter()
            .map(|(s, (p, _))| format!("{s}({p})"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "sim {:6.1}/{:.0} s  {:5.1}× rt  {}  | modes {}  | {}",
        e.t_s,
        total_s,
        e.t_s / wall_s.max(1e-9),
        springs.join(" "),
        modes_text(e),
        alarms
    )
}

/// The tracked modal frequencies, Hz ("–" for a mode the last window did not identify, "n/t"
/// for one damped too heavily to track), or "pending" before the first window; while they
/// disagree with the spring estimates, that, and the spring their departure points to; while
/// the ambient response is too weak to track them, that.
fn modes_text(e: &StiffnessEstimate) -> String {
    if e.modes.iter().all(|m| m.window_s == 0.0) {
        return "pending".to_string();
    }
    let frequencies = e
        .modes
        .iter()
        .map(|m| {
            if !m.tracked() {
                "n/t".to_string()
            } else if m.identified() {
                format!("{:.3}", m.freq_hz)
            } else {
                "–".to_string()
            }
        })
        .collect::<Vec<_>>()
        .join(" ");
    match springwatch_alarm::modes::suspect_text(&e.modes_check) {
        Some(suspect) => format!("{frequencies}, disagree: point to {suspect}"),
        None if e.modes_check.state == springwatch_wire::estimate::modes_check::DISAGREES => {
            format!("{frequencies}, disagree with the spring estimates")
        }
        None if e.health & springwatch_wire::estimate::health::MODES_UNTRACKED != 0 => {
            format!("{frequencies}, too weak to track")
        }
        None => frequencies,
    }
}
