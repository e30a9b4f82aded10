//! The record of one alarm ([`Alarm`]: what it watches and where it stands) and the two forms
//! the core gives out: [`Transition`] (journalled and published) and [`AlarmView`] (listings).

use serde::{Deserialize, Serialize};
use springwatch_wire::alarm::{AlarmKind, AlarmState, OperatorAction, Priority};

/// One state change: what is journalled and published. The enums serialize as the names the
/// journal has always used ("unacknowledged", "warning", …), so old journals read back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    pub seq: u64,
    pub kind: AlarmKind,
    pub source: String,
    pub state: AlarmState,
    pub previous_state: AlarmState,
    pub priority: Priority,
    pub action: OperatorAction,
    #[serde(default)]
    pub operator: String,
    #[serde(default)]
    pub message: String,
    pub loss: f64,
    pub loss_sigma: f64,
    pub loss_bound: f64,
    pub first_crossed_s: f64,
    pub first_crossed_unix_ms: u64,
    pub t_s: f64,
    pub unix_ms: u64,
    #[serde(default)]
    pub shelved_until_unix_ms: u64,
    #[serde(default)]
    pub opinion: String,
    #[serde(default)]
    pub opinion_agrees: bool,
    /// Whether the condition is active after this event (restored on restart).
    pub active: bool,
    #[serde(default)]
    pub acknowledged: bool,
    #[serde(default)]
    pub input_seq: u64,
}

/// A snapshot of one alarm (for listings).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AlarmView {
    pub source: String,
    pub kind: AlarmKind,
    pub state: AlarmState,
    pub priority: Priority,
    pub active: bool,
    pub loss: f64,
    pub loss_sigma: f64,
    pub first_crossed_s: f64,
    pub first_crossed_unix_ms: u64,
    pub shelved_until_unix_ms: u64,
}

/// What an alarm watches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Watch {
    /// A spring group: its index into the estimate's groups, `None` until an estimate mapped
    /// it (a screen's groups before the first estimate, or a source restored from a journal).
    Spring(Option<usize>),
    Sensor(usize),
    Stream,
    Producer,
    Estimator,
    Frames,
    Journal,
    NotCommissioned,
    ModelUnverified,
    /// The tracked modes disagree with the spring estimates (health::MODES_DISAGREE).
    ModesDisagree,
    /// A detected change waits for a transient to be sized (health::SIZE_PENDING).
    SizePending,
    /// Too weak an ambient response to track the modes (health::MODES_UNTRACKED).
    ModesUntracked,
    Flood,
}

/// When a condition that waits out its on-delay first crossed: stream (or monotonic) s and
/// wall clock, Unix ms (the record's first crossing once it is annunciated).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Crossing {
    pub(super) since_s: f64,
    pub(super) since_unix_ms: u64,
}

/// One alarm and where it stands; the ISA-18.2 state is derived from the flags ([`Alarm::state`]).
#[derive(Debug, Clone)]
pub(super) struct Alarm {
    pub(super) source: String,
    pub(super) watch: Watch,
    pub(super) kind: AlarmKind,
    pub(super) active: bool,
    pub(super) acked: bool,
    pub(super) priority: Priority,
    pub(super) shelved: bool,
    pub(super) shelved_until_unix_ms: u64,
    pub(super) out_of_service: bool,
    pub(super) suppressed: bool,
    pub(super) first_crossed_s: f64,
    pub(super) first_crossed_unix_ms: u64,
    /// A condition waiting out its on-delay, since when.
    pub(super) pending_up: Option<Crossing>,
    /// … and its off-delay: since when, s on the condition's clock.
    pub(super) pending_down: Option<f64>,
    pub(super) loss: f64,
    pub(super) sigma: f64,
    pub(super) bound: f64,
    /// A combination's loss is judged as one spring's: this times the sum's (core::one_spring_scale).
    pub(super) one_spring_scale: f64,
    /// The last loss judged was a lower bound only (param_flags::LOSS_AT_LEAST).
    pub(super) at_least: bool,
    /// … or the tracked modes' size (param_flags::SIZED_BY_MODES).
    pub(super) by_modes: bool,
    /// What a health condition says beside its name when it is raised (empty: nothing more).
    pub(super) detail: String,
}

impl Alarm {
    pub(super) fn new(source: String, watch: Watch, kind: AlarmKind) -> Alarm {
        Alarm {
            source,
            watch,
            kind,
            active: false,
            acked: true,
            priority: Priority::None,
            shelved: false,
            shelved_until_unix_ms: 0,
            out_of_service: false,
            suppressed: false,
            first_crossed_s: 0.0,
            first_crossed_unix_ms: 0,
            pending_up: None,
            pending_down: None,
            loss: 0.0,
            sigma: 0.0,
            bound: 0.0,
            one_spring_scale: 1.0,
            at_least: false,
            by_modes: false,
            detail: String::new(),
        }
    }

    /// The ISA-18.2 state shown to the crew.
    pub(super) fn state(&self) -> AlarmState {
        if self.out_of_service {
            AlarmState::OutOfService
        } else if self.shelved {
            AlarmState::Shelved
        } else if self.suppressed {
            AlarmState::Suppressed
        } else {
            match (self.active, self.acked) {
                (true, false) => AlarmState::Unacknowledged,
                (true, true) => AlarmState::Acknowledged,
                (false, false) => AlarmState::ReturnedUnacknowledged,
                (false, true) => AlarmState::Normal,
            }
        }
    }

    /// Shelved until (Unix ms) while shelved, else 0 (as published).
    pub(super) fn shelved_until(&self) -> u64 {
        if self.shelved { self.shelved_until_unix_ms } else { 0 }
    }

    pub(super) fn view(&self) -> AlarmView {
        AlarmView {
            source: self.source.clone(),
            kind: self.kind,
            state: self.state(),
            priority: self.priority,
            active: self.active,
            loss: self.loss,
            loss_sigma: self.sigma,
            first_crossed_s: self.first_crossed_s,
            first_crossed_unix_ms: self.first_crossed_unix_ms,
            shelved_until_unix_ms: self.shelved_until(),
        }
    }

    /// Takes the state a journal entry of this source left.
    pub(super) fn restore_from(&mut self, t: &Transition) {
        self.active = t.active;
        self.acked = t.acknowledged;
        self.priority = t.priority;
        self.shelved = t.state == AlarmState::Shelved;
        self.shelved_until_unix_ms = t.shelved_until_unix_ms;
        self.out_of_service = t.state == AlarmState::OutOfService;
        self.suppressed = t.state == AlarmState::Suppressed;
        self.first_crossed_s = t.first_crossed_s;
        self.first_crossed_unix_ms = t.first_crossed_unix_ms;
        self.loss = t.loss;
        self.sigma = t.loss_sigma;
        self.bound = t.loss_bound;
    }
}
