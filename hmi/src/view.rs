//! What the page shows, as JSON (`GET /api/state`, the `state` events): the newest estimate,
//! every alarm's current state, the health, the support orbits and the history. Names as in
//! the journal and the MQTT metrics. A pure core: inputs in, views out, time as data.

use std::collections::BTreeMap;

use serde::Serialize;
use springwatch_alarm::{AlarmConfig, AlarmCore, Transition};
use springwatch_model::{ScreenModel, ScreenParams, spring_set_name, springs_in_mask};
use springwatch_wire::OperatingPhase;
use springwatch_wire::estimate::{MAX_GROUPS, MODES, StiffnessEstimate, health};

pub use crate::history::{History, HistoryPoint, LoadPoint};
/// No estimate for this long: the data are stale, s.
pub const STALE_AFTER_S: f64 = 1.5;

#[derive(Debug, Clone, Serialize)]
pub struct GroupView {
    pub name: String,
    pub value: f64,
    pub sigma: f64,
    pub nominal: f64,
    /// Relative change against the baseline (nominal while uncommissioned).
    pub change: f64,
    pub change_sigma: f64,
    pub identifiable: bool,
    /// Sized, but a later change of it would go unseen: the loss is a lower bound
    /// (param_flags::LOSS_AT_LEAST).
    pub loss_at_least: bool,
    /// Sized by the tracked suspension modes, where the estimate's data would not see it change
    /// (param_flags::SIZED_BY_MODES).
    pub sized_by_modes: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct ModeView {
    pub freq_hz: f64,
    pub sigma_freq_hz: f64,
    pub nominal_freq_hz: f64,
    pub identified: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct EstimateView {
    pub t_s: f64,
    pub phase: String,
    pub speed_rad_s: f64,
    pub commissioned: bool,
    pub model_verified: bool,
    /// Health conditions by name (`channel-flagged`, `frame-gap`, …).
    pub health: Vec<&'static str>,
    pub frames_received: u64,
    pub frames_lost: u64,
    pub load_mass_kg: f64,
    pub load_mass_sigma_kg: f64,
    pub groups: Vec<GroupView>,
    pub modes: Vec<ModeView>,
    /// While the modes disagree with the spring estimates: the spring their departure points to
    /// (springwatch_alarm::modes::suspect_text).
    pub modes_suspect: Option<String>,
    /// The support orbits at the exciter harmonic, support 1 to 4 (empty outside steady
    /// operation, where the estimator publishes no phasors).
    pub orbits: Vec<OrbitView>,
}

/// One support's motion at the exciter harmonic: d(t) = amplitude · sin(ψ + phase) per axis
/// (MODEL.md's convention), so x–y and z–y trace ellipses. Phases are relative to the
/// tachometer; only their differences shape the orbit.
#[derive(Debug, Clone, Serialize)]
pub struct OrbitView {
    /// 1–4.
    pub support: usize,
    /// Single (zero-to-peak) amplitudes x, y, z, m.
    pub amplitude_m: [f64; 3],
    /// Phases x, y, z, rad.
    pub phase_rad: [f64; 3],
}

#[derive(Debug, Clone, Serialize)]
pub struct SupportView {
    /// 1–4, as the screen file numbers them.
    pub index: usize,
    pub x_m: f64,
    pub z_m: f64,
    /// The spring groups this support's springs belong to.
    pub groups: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct StateView {
    pub screen: String,
    pub now_unix_ms: u64,
    /// Wall time since the newest estimate arrived, s (infinite before the first).
    pub data_age_s: f64,
    pub stale: bool,
    pub stream_ended: bool,
    pub estimate: Option<EstimateView>,
    pub supports: Vec<SupportView>,
    pub alarms: Vec<Transition>,
    /// What is wrong with the HMI itself (its history file), for the health list.
    pub hmi_problem: Option<String>,
    /// The newest history point, in live updates.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub point: Option<HistoryPoint>,
}

#[derive(Debug, Clone, Serialize)]
pub struct HistoryView {
    pub springs: Vec<HistoryPoint>,
    pub load: Vec<LoadPoint>,
}

impl HistoryView {
    /// One series as `[unix_ms, value, sigma]` points: `k1y` … `k4y` as fractions of nominal
    /// (a point before the spring is known is left out), `load` in kg.
    pub fn series(&self, source: &str) -> Option<Vec<[f64; 3]>> {
        if source == "load" {
            return Some(self.load.iter().map(|p| [p.unix_ms as f64, p.value, p.sigma]).collect());
        }
        let i = ["k1y", "k2y", "k3y", "k4y"].iter().position(|s| *s == source)?;
        Some(
            self.springs
                .iter()
                .filter_map(|p| p.springs[i].map(|[v, s]| [p.unix_ms as f64, v, s]))
                .collect(),
        )
    }
}

/// The HMI's picture of one screen.
pub struct HmiState {
    screen: String,
    supports: Vec<SupportView>,
    estimate: Option<EstimateView>,
    last_estimate_ms: Option<u64>,
    stream_ended: bool,
    alarms: BTreeMap<String, Transition>,
    history: History,
    newest_point: Option<HistoryPoint>,
    problem: Option<String>,
}

impl HmiState {
    /// `history_days`: how long the minute-by-minute trend history is kept.
    pub fn new(screen: &ScreenParams, history_days: f64) -> HmiState {
        let combinations = ScreenModel::new(screen).spring_combinations();
        let supports = (0..screen.supports.len())
            .map(|i| SupportView {
                index: i + 1,
                x_m: screen.supports[i].position_m[0],
                z_m: screen.supports[i].position_m[2],
                groups: combinations
                    .iter()
                    .filter(|members| members.iter().any(|s| s.index() / 3 == i))
                    .map(|m| spring_set_name(m))
                    .collect(),
            })
            .collect();
        // Every alarm source starts normal (a fresh journal), until the journal or the wire says.
        let mut alarms = BTreeMap::new();
        for a in AlarmCore::new(screen, AlarmConfig::default()).snapshot() {
            alarms.insert(a.source.clone(), normal(&a.source, a.kind));
        }
        HmiState {
            screen: screen.name.clone(),
            supports,
            estimate: None,
            last_estimate_ms: None,
            stream_ended: false,
            alarms,
            history: History::new(history_days),
            newest_point: None,
            problem: None,
        }
    }

    /// Takes an estimate; returns the trend minute it closed, if any, for the history file.
    pub fn on_estimate(&mut self, e: &StiffnessEstimate, now_ms: u64) -> Option<HistoryPoint> {
        let view = estimate_view(e);
        let springs = ["k1y", "k2y", "k3y", "k4y"].map(|name| {
            view.groups
                .iter()
                .find(|g| g.name == name && g.nominal > 0.0)
                .map(|g| [g.value / g.nominal, g.sigma / g.nominal])
                .filter(|v| v.iter().all(|x| x.is_finite()))
        });
        let point = HistoryPoint {
            unix_ms: now_ms,
            springs,
            load: LoadPoint {
                unix_ms: now_ms,
                value: view.load_mass_kg,
                sigma: view.load_mass_sigma_kg,
            },
        };
        let (taken, closed_minute) = self.history.push(point.clone());
        if taken {
            self.newest_point = Some(point);
        }
        self.stream_ended = e.reason == springwatch_wire::estimate::reason::END_OF_STREAM;
        self.estimate = Some(view);
        self.last_estimate_ms = Some(now_ms);
        closed_minute
    }

    /// What is wrong with the HMI itself, if anything (None: mended).
    pub fn set_problem(&mut self, problem: Option<String>) {
        self.problem = problem;
    }

    /// Minutes of trend read back from the history file at start (oldest first).
    pub fn restore_minutes(&mut self, minutes: impl IntoIterator<Item = HistoryPoint>) {
        for m in minutes {
            self.history.add_coarse(m);
        }
    }

    /// The minutes kept, for rewriting the history file.
    pub fn minutes(&self) -> impl Iterator<Item = &HistoryPoint> {
        self.history.minutes()
    }

    pub fn on_transition(&mut self, t: Transition) {
        self.alarms.insert(t.source.clone(), t);
    }

    /// Whether the data are stale now (no estimate for [`STALE_AFTER_S`]).
    pub fn is_stale(&self, now_ms: u64) -> bool {
        self.last_estimate_ms
            .is_none_or(|t| now_ms.saturating_sub(t) as f64 / 1000.0 > STALE_AFTER_S)
    }

    /// The worst priority among the alarms that call for the operator (notices aside): active
    /// and annunciated, or returned to normal but not yet acknowledged. What the plant's screen
    /// picker shows beside the screen's name.
    pub fn worst_priority(&self) -> &'static str {
        use springwatch_wire::alarm::{AlarmKind, AlarmState};
        self.alarms
            .values()
            .filter(|t| {
                t.kind != AlarmKind::Notice
                    && match t.state {
                        AlarmState::Unacknowledged | AlarmState::Acknowledged => t.active,
                        AlarmState::ReturnedUnacknowledged => true,
                        _ => false,
                    }
            })
            .map(|t| t.priority)
            .max()
            .unwrap_or(springwatch_wire::alarm::Priority::None)
            .as_str()
    }

    /// The view now; `with_point` adds the history point taken since the last call.
    pub fn view(&mut self, now_ms: u64, with_point: bool) -> StateView {
        let data_age_s = self
            .last_estimate_ms
            .map(|t| now_ms.saturating_sub(t) as f64 / 1000.0)
            .unwrap_or(f64::INFINITY);
        StateView {
            screen: self.screen.clone(),
            now_unix_ms: now_ms,
            data_age_s: if data_age_s.is_finite() { data_age_s } else { 1e9 },
            stale: data_age_s > STALE_AFTER_S,
            stream_ended: self.stream_ended,
            estimate: self.estimate.clone(),
            supports: self.supports.clone(),
            alarms: self.alarms.values().cloned().collect(),
            hmi_problem: self.problem.clone(),
            point: if with_point { self.newest_point.take() } else { None },
        }
    }

    /// The trends since `since_ms`: a point a second over the last hour, a point a minute
    /// before it.
    pub fn history(&self, since_ms: u64) -> HistoryView {
        let springs: Vec<HistoryPoint> = self.history.since(since_ms);
        let load = springs.iter().map(|p| p.load.clone()).collect();
        HistoryView { springs, load }
    }
}

fn normal(source: &str, kind: springwatch_wire::AlarmKind) -> Transition {
    use springwatch_wire::{AlarmState, OperatorAction, Priority};
    Transition {
        seq: 0,
        kind,
        source: source.to_string(),
        state: AlarmState::Normal,
        previous_state: AlarmState::Normal,
        priority: Priority::None,
        action: OperatorAction::Condition,
        operator: String::new(),
        message: String::new(),
        loss: 0.0,
        loss_sigma: 0.0,
        loss_bound: 0.0,
        first_crossed_s: 0.0,
        first_crossed_unix_ms: 0,
        t_s: 0.0,
        unix_ms: 0,
        shelved_until_unix_ms: 0,
        opinion: String::new(),
        opinion_agrees: false,
        active: false,
        acknowledged: true,
        input_seq: 0,
    }
}

/// Health bits by name.
const HEALTH_NAMES: [(u32, &str); 10] = [
    (health::FRAME_GAP, "frame-gap"),
    (health::CHANNEL_FLAGGED, "channel-flagged"),
    (health::INSUFFICIENT_CHANNELS, "insufficient-channels"),
    (health::NO_EXCITATION, "no-excitation"),
    (health::SETTLING, "settling"),
    (health::STREAM_STALE, "stream-stale"),
    (health::BAD_FRAME, "bad-frame"),
    (health::MODES_DISAGREE, "modes-disagree"),
    (health::SIZE_PENDING, "size-pending"),
    (health::MODES_UNTRACKED, "modes-untracked"),
];

fn estimate_view(e: &StiffnessEstimate) -> EstimateView {
    let groups = (0..(e.n_groups as usize).min(MAX_GROUPS))
        .map(|g| {
            let p = &e.groups[g];
            GroupView {
                name: spring_set_name(&springs_in_mask(e.group_members[g])),
                value: p.value,
                sigma: p.sigma,
                nominal: p.nominal,
                change: -p.loss(),
                change_sigma: p.loss_sigma(),
                identifiable: p.identifiable(),
                loss_at_least: p.loss_at_least(),
                sized_by_modes: p.sized_by_modes(),
            }
        })
        .collect();
    EstimateView {
        t_s: e.t_s,
        phase: OperatingPhase::try_from(e.phase)
            .map(|p| p.as_str().to_string())
            .unwrap_or_else(|_| "unknown".into()),
        speed_rad_s: e.speed_rad_s,
        commissioned: e.health & health::NOT_COMMISSIONED == 0,
        model_verified: e.health & health::MODEL_UNVERIFIED == 0,
        health: HEALTH_NAMES
            .iter()
            .filter(|(bit, _)| e.health & bit != 0)
            .map(|(_, n)| *n)
            .collect(),
        frames_received: e.frames_received,
        frames_lost: e.frames_lost,
        load_mass_kg: e.load_mass_kg.value,
        load_mass_sigma_kg: e.load_mass_kg.sigma,
        groups,
        modes: e.modes[..MODES]
            .iter()
            .filter(|m| m.tracked())
            .map(|m| ModeView {
                freq_hz: m.freq_hz,
                sigma_freq_hz: m.sigma_freq_hz,
                nominal_freq_hz: m.nominal_freq_hz,
                identified: m.identified(),
            })
            .collect(),
        modes_suspect: springwatch_alarm::modes::suspect_text(&e.modes_check),
        orbits: orbits(e),
    }
}

/// The support orbits from the published phasors (none outside steady operation, or if any
/// phasor is not a finite number).
fn orbits(e: &StiffnessEstimate) -> Vec<OrbitView> {
    let (a, p) = (&e.support_amplitude_m, &e.support_phase_rad);
    let usable = a.iter().any(|&x| x > 0.0) && a.iter().chain(p.iter()).all(|x| x.is_finite());
    if !usable {
        return Vec::new();
    }
    (0..a.len() / 3)
        .map(|i| OrbitView {
            support: i + 1,
            amplitude_m: [a[3 * i], a[3 * i + 1], a[3 * i + 2]],
            phase_rad: [p[3 * i], p[3 * i + 1], p[3 * i + 2]],
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `e` received at `t_ms`, and the estimate the view then shows.
    fn shown(hmi: &mut HmiState, e: &StiffnessEstimate, t_ms: u64) -> EstimateView {
        hmi.on_estimate(e, t_ms);
        hmi.view(t_ms, false).estimate.expect("estimate")
    }

    #[test]
    fn orbits_come_from_the_phasors_and_only_in_steady_operation() {
        let mut hmi = HmiState::new(&ScreenParams::slk3661w(), 7.0);
        let mut e = StiffnessEstimate::zeroed();
        e.t_s = 1.0;
        assert!(shown(&mut hmi, &e, 1_000).orbits.is_empty(), "no phasors, no orbit");
        for c in 0..12 {
            e.support_amplitude_m[c] = 1e-3 * (1.0 + c as f64);
            e.support_phase_rad[c] = 0.1 * c as f64;
        }
        let orbits = shown(&mut hmi, &e, 2_000).orbits;
        assert_eq!(orbits.len(), 4);
        assert_eq!(orbits[2].support, 3);
        assert_eq!(orbits[2].amplitude_m, [7.0, 8.0, 9.0].map(|k| 1e-3 * k));
        assert_eq!(orbits[2].phase_rad, [0.1 * 6.0, 0.1 * 7.0, 0.1 * 8.0]);
        e.support_phase_rad[4] = f64::NAN;
        assert!(
            shown(&mut hmi, &e, 3_000).orbits.is_empty(),
            "a NaN phasor is not drawn"
        );
    }

    #[test]
    fn the_view_says_which_spring_the_modes_point_to_while_they_disagree() {
        use springwatch_wire::estimate::modes_check;
        let mut hmi = HmiState::new(&ScreenParams::slk3661w(), 7.0);
        let mut e = StiffnessEstimate::zeroed();
        e.t_s = 1.0;
        e.modes_check.suspect_springs = 1 << 4;
        e.modes_check.suspect_change = -0.1;
        e.modes_check.suspect_sigma = 0.014;
        e.modes_check.state = modes_check::AGREES;
        assert_eq!(shown(&mut hmi, &e, 1_000).modes_suspect, None);
        e.modes_check.state = modes_check::DISAGREES;
        assert_eq!(
            shown(&mut hmi, &e, 2_000).modes_suspect.as_deref(),
            Some("k2y -10.0 ± 1.4 %")
        );
    }

    /// Too weak an ambient response to track the modes is in the view's health by name (the
    /// page then says the modes check nothing).
    #[test]
    fn the_view_says_when_the_modes_are_too_weak_to_track() {
        let mut hmi = HmiState::new(&ScreenParams::slk3661w(), 7.0);
        let mut e = StiffnessEstimate::zeroed();
        e.t_s = 1.0;
        assert!(!shown(&mut hmi, &e, 1_000).health.contains(&"modes-untracked"));
        e.health = health::MODES_UNTRACKED;
        assert!(shown(&mut hmi, &e, 2_000).health.contains(&"modes-untracked"));
    }

    /// A loss that is only a lower bound is shown as one: not identifiable, not undetermined
    /// (the page writes "≤ −9.8 %").
    #[test]
    fn a_loss_at_least_reaches_the_page_as_a_bound() {
        use springwatch_wire::estimate::param_flags;
        let mut hmi = HmiState::new(&ScreenParams::slk3661w(), 7.0);
        let mut e = StiffnessEstimate::zeroed();
        e.t_s = 1.0;
        e.n_groups = 1;
        e.group_members[0] = 1 << 4;
        e.groups[0].nominal = 1.0e6;
        e.groups[0].value = 0.902e6;
        e.groups[0].flags = param_flags::CHANGE_UNSEEN | param_flags::LOSS_AT_LEAST;
        let g = &shown(&mut hmi, &e, 1_000).groups[0];
        assert_eq!((g.name.as_str(), g.identifiable, g.loss_at_least), ("k2y", false, true));
        e.groups[0].flags = param_flags::CHANGE_UNSEEN;
        assert!(!shown(&mut hmi, &e, 2_000).groups[0].loss_at_least);
        // Sized by the modes instead: said so (the page writes "≈ −9.8 %").
        e.groups[0].flags = param_flags::CHANGE_UNSEEN | param_flags::SIZED_BY_MODES;
        let g = &shown(&mut hmi, &e, 3_000).groups[0];
        assert_eq!(
            (g.identifiable, g.loss_at_least, g.sized_by_modes),
            (false, false, true)
        );
    }
}
