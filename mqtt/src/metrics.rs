//! The metrics an integrator maps (README "SCADA over MQTT" lists them): their names, types
//! and deadbands, fixed here and nowhere else, and how an estimate, an alarm event or a stream
//! status becomes their values.

use std::collections::HashMap;

use springwatch_alarm::Transition;
use springwatch_model::{spring_set_name, springs_in_mask};
use springwatch_wire::OperatingPhase;
use springwatch_wire::estimate::{MAX_GROUPS, ParamEstimate, StiffnessEstimate, health};

/// Sparkplug datatypes springwatch uses (Sparkplug 3.0, 6.4.16).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    Int64,
    UInt64,
    Double,
    Boolean,
    String,
}

impl DataType {
    pub fn code(self) -> u32 {
        match self {
            DataType::Int64 => 4,
            DataType::UInt64 => 8,
            DataType::Double => 10,
            DataType::Boolean => 11,
            DataType::String => 12,
        }
    }
}

/// One metric value; `Null` is sent as `is_null` (a σ the data cannot give, say).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Value {
    Double(f64),
    Bool(bool),
    Text(String),
    UInt64(u64),
    Int64(i64),
    Null,
}

impl Value {
    /// A double, or `Null` if it is not a finite number.
    pub fn finite(x: f64) -> Value {
        if x.is_finite() { Value::Double(x) } else { Value::Null }
    }
}

/// When a changed value is worth a data message (report by exception); every metric is sent
/// again at least every `max_interval` anyway.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Deadband {
    /// Any change.
    AnyChange,
    /// A change of more than this fraction of the last value sent.
    Relative(f64),
    /// A change of more than this, in the metric's unit.
    Absolute(f64),
    /// Only with the periodic refresh (a counter that moves on every estimate).
    Periodic,
    /// Only with its event (an alarm transition, sent whole), and in births: never refreshed,
    /// so that each transition reaches a host once.
    Event,
}

impl Deadband {
    /// Whether `now` differs enough from `sent` to be sent.
    pub fn exceeded(self, sent: &Value, now: &Value) -> bool {
        match (self, sent, now) {
            (Deadband::Periodic | Deadband::Event, _, _) => false,
            (Deadband::Relative(r), Value::Double(a), Value::Double(b)) => (b - a).abs() > r * a.abs(),
            (Deadband::Absolute(d), Value::Double(a), Value::Double(b)) => (b - a).abs() > d,
            _ => sent != now,
        }
    }
}

/// The deadbands of the published doubles (`[mqtt]` in the pipeline settings).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Deadbands {
    /// Stiffness and its σ: a change of this fraction of the value last sent.
    pub stiffness_rel: f64,
    /// Relative changes against the baseline and their σ: a change of this much (0.0005 is
    /// 0.05 percentage points).
    pub change_abs: f64,
    /// Load mass and its σ, kg.
    pub mass_kg: f64,
    /// Exciter speed, rad/s.
    pub speed_rad_s: f64,
}

impl Default for Deadbands {
    fn default() -> Deadbands {
        Deadbands {
            stiffness_rel: 0.001,
            change_abs: 0.0005,
            mass_kg: 5.0,
            speed_rad_s: 0.1,
        }
    }
}

/// One metric's definition.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricDef {
    pub name: String,
    pub datatype: DataType,
    pub deadband: Deadband,
    /// A host may write it (DCMD).
    pub writable: bool,
}

/// The metric set of a node or a device. Its alias is its index + 1, fixed for as long as the
/// set is; a new metric (an alarm source not known at birth) makes a new set and a new birth.
#[derive(Debug, Clone, Default)]
pub struct Catalogue {
    defs: Vec<MetricDef>,
    by_name: HashMap<String, usize>,
}

impl Catalogue {
    pub fn push(&mut self, name: impl Into<String>, datatype: DataType, deadband: Deadband) -> usize {
        self.push_def(MetricDef {
            name: name.into(),
            datatype,
            deadband,
            writable: false,
        })
    }

    pub fn push_def(&mut self, def: MetricDef) -> usize {
        if let Some(&i) = self.by_name.get(&def.name) {
            return i;
        }
        self.by_name.insert(def.name.clone(), self.defs.len());
        self.defs.push(def);
        self.defs.len() - 1
    }

    pub fn index(&self, name: &str) -> Option<usize> {
        self.by_name.get(name).copied()
    }

    pub fn defs(&self) -> &[MetricDef] {
        &self.defs
    }

    pub fn len(&self) -> usize {
        self.defs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.defs.is_empty()
    }

    pub fn alias(index: usize) -> u64 {
        index as u64 + 1
    }

    /// The metric an alias names.
    pub fn by_alias(&self, alias: u64) -> Option<usize> {
        let i = usize::try_from(alias).ok()?.checked_sub(1)?;
        (i < self.defs.len()).then_some(i)
    }
}

/// Metric names (README "SCADA over MQTT").
pub mod names {
    pub const BD_SEQ: &str = "bdSeq";
    pub const REBIRTH: &str = "Node Control/Rebirth";
    pub const NODE_SOFTWARE: &str = "Properties/Software";
    pub const NODE_VERSION: &str = "Properties/Version";
    pub const LOAD_MASS: &str = "Load/Mass";
    pub const LOAD_MASS_SIGMA: &str = "Load/MassSigma";
    pub const PHASE: &str = "Operating/Phase";
    pub const SPEED: &str = "Operating/Speed";
    pub const COMMISSIONED: &str = "Health/Commissioned";
    pub const MODEL_VERIFIED: &str = "Health/ModelVerified";
    pub const STREAM_STALE: &str = "Health/StreamStale";
    pub const FRAMES_RECEIVED: &str = "Health/FramesReceived";
    pub const FRAMES_LOST: &str = "Health/FramesLost";
    /// The tracked suspension modes against the spring estimates (estimator/README.md
    /// "Suspension modes"): whether they disagree, and the spring their departure points to.
    pub const MODES_DISAGREE: &str = "Modes/Disagree";
    /// The ambient response is too weak to track the modes: they check nothing.
    pub const MODES_UNTRACKED: &str = "Modes/Untracked";
    pub const MODES_SUSPECT: &str = "Modes/Suspect";
    pub const MODES_SUSPECT_CHANGE: &str = "Modes/SuspectChange";
    pub const MODES_SUSPECT_CHANGE_SIGMA: &str = "Modes/SuspectChangeSigma";
    pub const MODES_ALTERNATIVES: &str = "Modes/Alternatives";
    /// Restarts of a pipeline process seen by the bridge: `Health/Restarts/<process>`.
    pub fn restarts(process: &str) -> String {
        format!("Health/Restarts/{process}")
    }
    pub fn spring(group: &str, leaf: &str) -> String {
        format!("Springs/{group}/{leaf}")
    }
    pub fn alarm(source: &str, leaf: &str) -> String {
        format!("Alarms/{source}/{leaf}")
    }
    /// Written true by a host (DCMD): acknowledges the alarm.
    pub const ACKNOWLEDGE: &str = "Acknowledge";
    /// Written by a host with a duration, s (Int64): shelves the alarm for it.
    pub const SHELVE: &str = "Shelve";
    /// Written true by a host: unshelves the alarm.
    pub const UNSHELVE: &str = "Unshelve";
    /// The operator's name, written in the same DCMD as the action (device level).
    pub const OPERATOR: &str = "Operator";
}

/// The processes whose restarts `Health/Restarts/<process>` counts.
pub const PROCESSES: [&str; 3] = ["producer", "estimator", "alarm"];

/// The node's own metrics (NBIRTH): `bdSeq` first.
pub fn node_catalogue() -> Catalogue {
    let mut c = Catalogue::default();
    c.push(names::BD_SEQ, DataType::Int64, Deadband::AnyChange);
    c.push_def(MetricDef {
        name: names::REBIRTH.into(),
        datatype: DataType::Boolean,
        deadband: Deadband::AnyChange,
        writable: true,
    });
    c.push(names::NODE_SOFTWARE, DataType::String, Deadband::AnyChange);
    c.push(names::NODE_VERSION, DataType::String, Deadband::AnyChange);
    c
}

/// One device's (screen's) metrics: its spring groups, the load, the operating state, the
/// health and an alarm block per alarm source.
pub fn device_catalogue(groups: &[String], alarm_sources: &[String], d: &Deadbands) -> Catalogue {
    let mut c = Catalogue::default();
    for g in groups {
        c.push(
            names::spring(g, "Stiffness"),
            DataType::Double,
            Deadband::Relative(d.stiffness_rel),
        );
        c.push(
            names::spring(g, "Sigma"),
            DataType::Double,
            Deadband::Relative(d.stiffness_rel),
        );
        c.push(
            names::spring(g, "Change"),
            DataType::Double,
            Deadband::Absolute(d.change_abs),
        );
        c.push(
            names::spring(g, "ChangeSigma"),
            DataType::Double,
            Deadband::Absolute(d.change_abs),
        );
        c.push(names::spring(g, "Identifiable"), DataType::Boolean, Deadband::AnyChange);
        c.push(names::spring(g, "LossAtLeast"), DataType::Boolean, Deadband::AnyChange);
        c.push(names::spring(g, "SizedByModes"), DataType::Boolean, Deadband::AnyChange);
    }
    c.push(names::LOAD_MASS, DataType::Double, Deadband::Absolute(d.mass_kg));
    c.push(names::LOAD_MASS_SIGMA, DataType::Double, Deadband::Absolute(d.mass_kg));
    c.push(names::PHASE, DataType::String, Deadband::AnyChange);
    c.push(names::SPEED, DataType::Double, Deadband::Absolute(d.speed_rad_s));
    c.push(names::COMMISSIONED, DataType::Boolean, Deadband::AnyChange);
    c.push(names::MODEL_VERIFIED, DataType::Boolean, Deadband::AnyChange);
    c.push(names::STREAM_STALE, DataType::Boolean, Deadband::AnyChange);
    c.push(names::FRAMES_RECEIVED, DataType::UInt64, Deadband::Periodic);
    c.push(names::FRAMES_LOST, DataType::UInt64, Deadband::AnyChange);
    c.push(names::MODES_DISAGREE, DataType::Boolean, Deadband::AnyChange);
    c.push(names::MODES_UNTRACKED, DataType::Boolean, Deadband::AnyChange);
    c.push(names::MODES_SUSPECT, DataType::String, Deadband::AnyChange);
    c.push(
        names::MODES_SUSPECT_CHANGE,
        DataType::Double,
        Deadband::Absolute(d.change_abs),
    );
    c.push(
        names::MODES_SUSPECT_CHANGE_SIGMA,
        DataType::Double,
        Deadband::Absolute(d.change_abs),
    );
    c.push(names::MODES_ALTERNATIVES, DataType::String, Deadband::AnyChange);
    for p in PROCESSES {
        c.push(names::restarts(p), DataType::UInt64, Deadband::AnyChange);
    }
    // The operator's name of a command (DCMD): written with each alarm action.
    c.push_def(MetricDef {
        name: names::OPERATOR.into(),
        datatype: DataType::String,
        deadband: Deadband::Event,
        writable: true,
    });
    for s in alarm_sources {
        push_alarm(&mut c, s);
    }
    c
}

/// An alarm source's block; a source first seen after the birth is added this way.
pub fn push_alarm(c: &mut Catalogue, source: &str) {
    c.push(names::alarm(source, "State"), DataType::String, Deadband::Event);
    c.push(names::alarm(source, "Priority"), DataType::String, Deadband::Event);
    c.push(names::alarm(source, "Active"), DataType::Boolean, Deadband::Event);
    c.push(names::alarm(source, "Acknowledged"), DataType::Boolean, Deadband::Event);
    c.push(names::alarm(source, "Message"), DataType::String, Deadband::Event);
    // The journal's sequence number of the transition: a host can tell a historical
    // transition it already has from one it has not.
    c.push(names::alarm(source, "JournalSeq"), DataType::UInt64, Deadband::Event);
    for (leaf, datatype) in [
        (names::ACKNOWLEDGE, DataType::Boolean),
        (names::SHELVE, DataType::Int64),
        (names::UNSHELVE, DataType::Boolean),
    ] {
        c.push_def(MetricDef {
            name: names::alarm(source, leaf),
            datatype,
            deadband: Deadband::Event,
            writable: true,
        });
    }
}

/// The name of an estimate's group `g` (its springs, as the alarm names it).
pub fn group_name(e: &StiffnessEstimate, g: usize) -> String {
    spring_set_name(&springs_in_mask(e.group_members[g]))
}

/// The values an estimate gives, by metric name.
pub fn estimate_values(e: &StiffnessEstimate) -> Vec<(String, Value)> {
    let mut out = Vec::with_capacity(64);
    for g in 0..(e.n_groups as usize).min(MAX_GROUPS) {
        let name = group_name(e, g);
        let p: &ParamEstimate = &e.groups[g];
        out.push((names::spring(&name, "Stiffness"), Value::finite(p.value)));
        out.push((names::spring(&name, "Sigma"), Value::finite(p.sigma)));
        // Against the baseline when commissioned, else against nominal (what the alarm judges).
        out.push((names::spring(&name, "Change"), Value::finite(-p.loss())));
        out.push((names::spring(&name, "ChangeSigma"), Value::finite(p.loss_sigma())));
        out.push((names::spring(&name, "Identifiable"), Value::Bool(p.identifiable())));
        // Sized, but a later change would go unseen: Change bounds the loss from below.
        out.push((names::spring(&name, "LossAtLeast"), Value::Bool(p.loss_at_least())));
        // Sized by the tracked modes instead (the estimate's data would not see it change).
        out.push((names::spring(&name, "SizedByModes"), Value::Bool(p.sized_by_modes())));
    }
    out.push((names::LOAD_MASS.into(), Value::finite(e.load_mass_kg.value)));
    out.push((names::LOAD_MASS_SIGMA.into(), Value::finite(e.load_mass_kg.sigma)));
    let phase = OperatingPhase::try_from(e.phase)
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|_| "unknown".into());
    out.push((names::PHASE.into(), Value::Text(phase)));
    out.push((names::SPEED.into(), Value::finite(e.speed_rad_s)));
    out.push((
        names::COMMISSIONED.into(),
        Value::Bool(e.health & health::NOT_COMMISSIONED == 0),
    ));
    out.push((
        names::MODEL_VERIFIED.into(),
        Value::Bool(e.health & health::MODEL_UNVERIFIED == 0),
    ));
    out.push((names::FRAMES_RECEIVED.into(), Value::UInt64(e.frames_received)));
    out.push((names::FRAMES_LOST.into(), Value::UInt64(e.frames_lost)));
    modes_values(e, &mut out);
    out
}

/// The modes check's metrics: the suspect while the modes disagree and one spring explains it
/// (springwatch_alarm::modes::Suspect::of), else an empty name and null figures.
fn modes_values(e: &StiffnessEstimate, out: &mut Vec<(String, Value)>) {
    let c = &e.modes_check;
    // As the alarm reads it: the health bit.
    out.push((
        names::MODES_DISAGREE.into(),
        Value::Bool(e.health & health::MODES_DISAGREE != 0),
    ));
    out.push((
        names::MODES_UNTRACKED.into(),
        Value::Bool(e.health & health::MODES_UNTRACKED != 0),
    ));
    let (suspect, alike, change, sigma) = match springwatch_alarm::modes::Suspect::of(c) {
        Some(s) => (
            s.springs,
            s.alternatives.join(","),
            Value::finite(s.change),
            Value::finite(s.sigma),
        ),
        None => (String::new(), String::new(), Value::Null, Value::Null),
    };
    out.push((names::MODES_SUSPECT.into(), Value::Text(suspect)));
    out.push((names::MODES_SUSPECT_CHANGE.into(), change));
    out.push((names::MODES_SUSPECT_CHANGE_SIGMA.into(), sigma));
    out.push((names::MODES_ALTERNATIVES.into(), Value::Text(alike)));
}

/// The values an alarm transition gives, by metric name.
pub fn alarm_values(t: &Transition) -> Vec<(String, Value)> {
    let s = &t.source;
    vec![
        (names::alarm(s, "State"), Value::Text(t.state.as_str().into())),
        (names::alarm(s, "Priority"), Value::Text(t.priority.as_str().into())),
        (names::alarm(s, "Active"), Value::Bool(t.active)),
        (names::alarm(s, "Acknowledged"), Value::Bool(t.acknowledged)),
        (names::alarm(s, "Message"), Value::Text(t.message.clone())),
        (names::alarm(s, "JournalSeq"), Value::UInt64(t.seq)),
    ]
}

/// The values a stream status gives.
pub fn status_values(stale: bool) -> Vec<(String, Value)> {
    vec![(names::STREAM_STALE.into(), Value::Bool(stale))]
}

/// A source's value before any event: normal, inactive (what a fresh journal means).
pub fn alarm_defaults(source: &str) -> Vec<(String, Value)> {
    vec![
        (names::alarm(source, "State"), Value::Text("normal".into())),
        (names::alarm(source, "Priority"), Value::Text("none".into())),
        (names::alarm(source, "Active"), Value::Bool(false)),
        (names::alarm(source, "Acknowledged"), Value::Bool(true)),
        (names::alarm(source, "Message"), Value::Text(String::new())),
        (names::alarm(source, "JournalSeq"), Value::Null),
        (names::alarm(source, names::ACKNOWLEDGE), Value::Bool(false)),
        (names::alarm(source, names::SHELVE), Value::Int64(0)),
        (names::alarm(source, names::UNSHELVE), Value::Bool(false)),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadbands_send_what_moved_enough_and_nothing_else() {
        let rel = Deadband::Relative(0.001);
        assert!(!rel.exceeded(&Value::Double(1000.0), &Value::Double(1000.9)));
        assert!(rel.exceeded(&Value::Double(1000.0), &Value::Double(1001.1)));
        let abs = Deadband::Absolute(0.0005);
        assert!(!abs.exceeded(&Value::Double(-0.1), &Value::Double(-0.1004)));
        assert!(abs.exceeded(&Value::Double(-0.1), &Value::Double(-0.1006)));
        assert!(
            abs.exceeded(&Value::Double(-0.1), &Value::Null),
            "a value becoming null is news"
        );
        assert!(Deadband::AnyChange.exceeded(&Value::Bool(true), &Value::Bool(false)));
        assert!(!Deadband::Periodic.exceeded(&Value::UInt64(1), &Value::UInt64(2)));
    }

    #[test]
    fn aliases_are_indices_from_one_and_a_name_is_declared_once() {
        let mut c = device_catalogue(&["k1y".into()], &["k1y".into()], &Deadbands::default());
        let n = c.len();
        push_alarm(&mut c, "k1y");
        assert_eq!(c.len(), n, "the same source twice adds nothing");
        let i = c.index("Springs/k1y/Stiffness").expect("declared");
        assert_eq!(c.by_alias(Catalogue::alias(i)), Some(i));
        assert_eq!(c.by_alias(0), None);
        assert_eq!(c.by_alias(n as u64 + 1), None);
        assert!(c.defs()[c.index("Alarms/k1y/Acknowledge").expect("declared")].writable);
    }

    /// While the modes disagree and point to a spring, SCADA gets its name, size, σ and the
    /// springs the modes cannot tell from it; otherwise an empty name and nulls. Every value is
    /// a declared metric.
    #[test]
    fn the_modes_suspect_is_a_metric_and_null_when_there_is_none() {
        use springwatch_wire::estimate::modes_check;
        let mut e = StiffnessEstimate::zeroed();
        let c = device_catalogue(&[], &[], &Deadbands::default());
        let value = |e: &StiffnessEstimate, name: &str| {
            let v = estimate_values(e);
            assert!(v.iter().all(|(n, _)| c.index(n).is_some()), "undeclared: {v:?}");
            v.into_iter().find(|(n, _)| n == name).map(|(_, v)| v).expect(name)
        };
        assert_eq!(value(&e, names::MODES_DISAGREE), Value::Bool(false));
        assert_eq!(value(&e, names::MODES_UNTRACKED), Value::Bool(false));
        assert_eq!(value(&e, names::MODES_SUSPECT), Value::Text(String::new()));
        assert_eq!(value(&e, names::MODES_SUSPECT_CHANGE), Value::Null);
        e.modes_check.state = modes_check::DISAGREES;
        e.health = health::MODES_DISAGREE;
        e.modes_check.suspect_springs = 1 << 4;
        e.modes_check.alternative_springs = 1 << 10;
        e.modes_check.suspect_change = -0.1;
        e.modes_check.suspect_sigma = 0.014;
        assert_eq!(value(&e, names::MODES_DISAGREE), Value::Bool(true));
        e.health |= health::MODES_UNTRACKED;
        assert_eq!(value(&e, names::MODES_UNTRACKED), Value::Bool(true));
        assert_eq!(value(&e, names::MODES_SUSPECT), Value::Text("k2y".into()));
        assert_eq!(value(&e, names::MODES_SUSPECT_CHANGE), Value::Double(-0.1));
        assert_eq!(value(&e, names::MODES_SUSPECT_CHANGE_SIGMA), Value::Double(0.014));
        assert_eq!(value(&e, names::MODES_ALTERNATIVES), Value::Text("k4y".into()));
        e.modes_check.suspect_sigma = f64::NAN;
        assert_eq!(
            value(&e, names::MODES_SUSPECT),
            Value::Text(String::new()),
            "a forged NaN"
        );
    }
}
