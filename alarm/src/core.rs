//! The alarm core: estimates, stream status and operator commands in, alarm state changes out.
//! Time is data (`Now`); no clock, no IPC, no files (see `process.rs` and `journal.rs`).
//!
//! States follow ISA-18.2 / IEC 62682: normal, unacknowledged, acknowledged,
//! returned-to-normal-unacknowledged, shelved (with expiry), suppressed by design, out of
//! service. A spring alarm is judged on the confidence bound of its loss, loss − 2σ, with a
//! deadband and on/off delays against chatter (EEMUA 191).
//!
//! The rooms: `record` (one alarm's record, the transition and view types), `spring` (the
//! spring judgement), `health_alarms` (health alarms, notices, floods), `operator` (operator actions
//! and shelving). This file holds the core's state, its inputs and its output.

mod health_alarms;
mod operator;
mod record;
mod spring;

use spring::Judgement;

use springwatch_model::{CHANNELS, ChannelId, SPRINGS, ScreenParams};
use springwatch_wire::alarm::{AlarmKind, AlarmState, OperatorAction, Priority};
use springwatch_wire::estimate::{OperatingPhase, STIFFNESS_ESTIMATE_VERSION, StiffnessEstimate, health};
use springwatch_wire::status::{STREAM_STATUS_VERSION, StreamStatus};

use crate::config::AlarmConfig;
use crate::opinion::SecondOpinion;
use health_alarms::FLOOD_RAISES;
pub use operator::{Command, MAX_SHELVE_S};
use record::{Alarm, Watch};
pub use record::{AlarmView, Transition};

/// The two clocks an alarm decision uses.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Now {
    /// Stream time of the data, s (spring delays run on it: an evaluation at 400× real time
    /// decides as the plant would).
    pub stream_s: f64,
    /// Wall clock for the record, Unix ms.
    pub unix_ms: u64,
    /// Monotonic wall time, s (health delays run on it).
    pub mono_s: f64,
}

/// The alarm core.
pub struct AlarmCore {
    cfg: AlarmConfig,
    alarms: Vec<Alarm>,
    seq: u64,
    out: Vec<Transition>,
    opinion: SecondOpinion,
    springs_known: bool,
    started_mono_s: Option<f64>,
    last_status_mono_s: Option<f64>,
    stream_stale: bool,
    stream_ended: bool,
    last_frames_lost: u64,
    last_frames_invalid: u64,
    /// Stream statuses refused for an unknown layout version.
    refused_statuses: u64,
    last_loss_mono_s: Option<f64>,
    producer_alive: bool,
    /// Since when the producer's node has been gone (mono s).
    producer_gone_since_mono_s: Option<f64>,
    estimator_alive: bool,
    producer_seen: bool,
    estimator_seen: bool,
    liveness_known: bool,
    input_seq: u64,
    /// Estimates refused for a phase code no phase has.
    refused_estimates: u64,
    /// Wall times (mono s) of the last raises, for EEMUA 191's flood limit.
    raises: [f64; FLOOD_RAISES],
    raise_count: usize,
}

impl AlarmCore {
    pub fn new(screen: &ScreenParams, cfg: AlarmConfig) -> AlarmCore {
        let mut alarms = Vec::new();
        for c in ChannelId::all() {
            alarms.push(Alarm::new(
                format!("sensor:{c}"),
                Watch::Sensor(c.index()),
                AlarmKind::Health,
            ));
        }
        alarms.push(Alarm::new("stream".into(), Watch::Stream, AlarmKind::Health));
        alarms.push(Alarm::new(
            "process:producer".into(),
            Watch::Producer,
            AlarmKind::Health,
        ));
        alarms.push(Alarm::new(
            "process:estimator".into(),
            Watch::Estimator,
            AlarmKind::Health,
        ));
        alarms.push(Alarm::new("frames".into(), Watch::Frames, AlarmKind::Health));
        // The journal cannot be written (a full disk, a read-only file system): the states run
        // on in memory and are published, but they would not survive a restart.
        alarms.push(Alarm::new("journal".into(), Watch::Journal, AlarmKind::Health));
        alarms.push(Alarm::new(
            "notice:not-commissioned".into(),
            Watch::NotCommissioned,
            AlarmKind::Notice,
        ));
        // Uncommissioned and the data do not show the screen file's model fits: spring
        // verdicts rest on its stated uncertainty (commission the screen).
        alarms.push(Alarm::new(
            "notice:model-unverified".into(),
            Watch::ModelUnverified,
            AlarmKind::Notice,
        ));
        // The suspension modes moved and the spring estimates did not follow: a change the
        // exciter harmonic has not sized, or estimates the data do not determine. The springs'
        // verdicts are in doubt until a run-up or coast-down sizes them (or an inspection).
        alarms.push(Alarm::new("modes".into(), Watch::ModesDisagree, AlarmKind::Health));
        // A change was detected that steady operation does not size: its spring's verdict
        // waits for the next run-up or coast-down (the estimator's SIZE_PENDING).
        alarms.push(Alarm::new(
            "notice:size-pending".into(),
            Watch::SizePending,
            AlarmKind::Notice,
        ));
        // In steady operation the ambient response is too weak to track the suspension modes
        // (no feed on the deck, or too little): the modes do not check the spring estimates, so
        // a change the exciter harmonic does not see would go unseen (the estimator's
        // MODES_UNTRACKED).
        alarms.push(Alarm::new(
            "notice:modes-untracked".into(),
            Watch::ModesUntracked,
            AlarmKind::Notice,
        ));
        alarms.push(Alarm::new("notice:alarm-flood".into(), Watch::Flood, AlarmKind::Notice));
        // One alarm per published spring combination of this screen (a spring, or springs the
        // data determine only as a sum), named by its springs; the first estimate maps them to
        // its groups.
        for members in springwatch_model::ScreenModel::new(screen).spring_combinations() {
            let name = springwatch_model::spring_set_name(&members);
            alarms.push(Alarm::new(name, Watch::Spring(None), AlarmKind::Spring));
        }
        AlarmCore {
            cfg,
            alarms,
            seq: 0,
            out: Vec::with_capacity(64),
            opinion: SecondOpinion::new(screen),
            springs_known: false,
            started_mono_s: None,
            last_status_mono_s: None,
            stream_stale: false,
            stream_ended: false,
            last_frames_lost: 0,
            last_frames_invalid: 0,
            refused_statuses: 0,
            last_loss_mono_s: None,
            producer_gone_since_mono_s: None,
            producer_alive: false,
            estimator_alive: false,
            producer_seen: false,
            estimator_seen: false,
            liveness_known: false,
            input_seq: 0,
            refused_estimates: 0,
            raises: [f64::NEG_INFINITY; FLOOD_RAISES],
            raise_count: 0,
        }
    }

    pub fn config(&self) -> &AlarmConfig {
        &self.cfg
    }

    /// The state changes since the last call, in order.
    pub fn take_transitions(&mut self) -> std::vec::Drain<'_, Transition> {
        self.out.drain(..)
    }

    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    /// Stream statuses refused so far for an unknown layout version (each logged).
    pub fn refused_statuses(&self) -> u64 {
        self.refused_statuses
    }

    /// Estimates refused so far because their phase code is unknown (each logged).
    pub fn refused_estimates(&self) -> u64 {
        self.refused_estimates
    }

    pub fn opinion(&self) -> &SecondOpinion {
        &self.opinion
    }

    pub fn opinion_mut(&mut self) -> &mut SecondOpinion {
        &mut self.opinion
    }

    /// Records alarm `i`'s change from `(state, priority)` before, caused by `act`. A condition
    /// that changed neither is no event.
    fn emit(
        &mut self,
        i: usize,
        (before, before_priority): (AlarmState, Priority),
        act: OperatorAction,
        operator: &str,
        message: String,
        now: Now,
    ) {
        let a = &self.alarms[i];
        let after = a.state();
        if after == before && a.priority == before_priority && act == OperatorAction::Condition {
            return;
        }
        let verdict = self.verdict_springs();
        let mut t = Transition {
            seq: self.seq,
            kind: a.kind,
            source: a.source.clone(),
            state: after,
            previous_state: before,
            priority: a.priority,
            action: act,
            operator: operator.into(),
            message,
            loss: a.loss,
            loss_sigma: a.sigma,
            loss_bound: a.bound,
            first_crossed_s: a.first_crossed_s,
            first_crossed_unix_ms: a.first_crossed_unix_ms,
            t_s: now.stream_s,
            unix_ms: now.unix_ms,
            shelved_until_unix_ms: a.shelved_until(),
            opinion: self.opinion.current().name.to_string(),
            opinion_agrees: self.opinion.agrees(verdict),
            active: a.active,
            acknowledged: a.acked,
            input_seq: self.input_seq,
        };
        self.seq += 1;
        // The last line of defence: an event is persistent state, and JSON has no NaN (it
        // would be written as null and the journal could not be read back).
        for (name, x) in [
            ("loss", &mut t.loss),
            ("loss_sigma", &mut t.loss_sigma),
            ("loss_bound", &mut t.loss_bound),
            ("first_crossed_s", &mut t.first_crossed_s),
            ("t_s", &mut t.t_s),
        ] {
            if !x.is_finite() {
                tracing::error!(source = %t.source, field = name, value = *x, "non-finite value in an alarm event: written as 0");
                *x = 0.0;
            }
        }
        tracing::info!(
            source = %t.source,
            state = %t.state,
            priority = %t.priority,
            action = %t.action,
            loss = t.loss,
            loss_sigma = t.loss_sigma,
            opinion = %t.opinion,
            "alarm state change"
        );
        self.out.push(t);
    }

    /// A new estimate. One whose phase code is unknown is refused (logged and counted, no
    /// state changes): a verdict is never guessed from a code this build does not know.
    pub fn on_estimate(&mut self, e: &StiffnessEstimate, now: Now) {
        // An estimate of another layout version, or one whose times are not numbers, is not
        // read at all: its fields may mean something else (issue 14: a forged estimate of an
        // unknown version raised a critical).
        if e.version != STIFFNESS_ESTIMATE_VERSION || !(e.t_s.is_finite() && now.stream_s.is_finite()) {
            self.refused_estimates += 1;
            // Logged at the 1st, 2nd, 4th, … refusal: a flood cannot flood the log.
            if !self.refused_estimates.is_power_of_two() {
                return;
            }
            tracing::warn!(
                refused = self.refused_estimates,
                seq = e.seq,
                version = e.version,
                t_s = e.t_s,
                "estimate refused: layout version {} expected, stream time must be finite",
                STIFFNESS_ESTIMATE_VERSION
            );
            return;
        }
        let phase = match OperatingPhase::try_from(e.phase) {
            Ok(phase) => phase,
            Err(error) => {
                self.refused_estimates += 1;
                tracing::warn!(seq = e.seq, %error, "estimate refused");
                return;
            }
        };
        self.input_seq = e.seq;
        self.spring_alarms_from(e);
        self.started_mono_s.get_or_insert(now.mono_s);
        // Spring verdicts only in steady operation and on good data (suppressed by design
        // otherwise: a run-up's estimate is not a verdict, and bad data never becomes one).
        let steady = phase == OperatingPhase::Steady;
        let bad_data = e.health & (health::INSUFFICIENT_CHANNELS | health::SETTLING) != 0;
        let stream_bad = self.stream_stale || self.estimator_missing(now);
        let suppress = !steady || bad_data || stream_bad;
        if steady && !bad_data {
            let learn = self.verdict_springs() == 0;
            self.opinion.update(&e.support_amplitude_m, e.mass_kg.value, learn);
        }
        for i in 0..self.alarms.len() {
            match self.alarms[i].watch {
                Watch::Spring(Some(g)) if g < e.groups.len() => {
                    let p = e.groups[g];
                    self.set_suppressed(i, suppress, now);
                    // A verdict needs a value the data determine (commissioned: a change against
                    // a reference commissioning determined, which the estimator folds into the
                    // flag); otherwise the condition keeps its state (no evidence either way).
                    // A loss that is only a lower bound (LOSS_AT_LEAST: a later change would go
                    // unseen), or the tracked modes' size (SIZED_BY_MODES), may raise, never
                    // clear. A loss that is not a number is no
                    // evidence: the condition keeps its state, and nothing non-finite reaches
                    // an event or the journal.
                    let finite = p.loss().is_finite() && p.loss_sigma().is_finite() && p.loss_sigma() >= 0.0;
                    if !finite && p.judged() {
                        tracing::warn!(source = %self.alarms[i].source, loss = p.loss(), sigma = p.loss_sigma(), "non-finite loss ignored");
                    }
                    if !suppress && p.judged() && finite {
                        let scale = one_spring_scale(e, g);
                        self.alarms[i].one_spring_scale = scale;
                        let judgement = if p.identifiable() {
                            Judgement::BothWays
                        } else if p.sized_by_modes() {
                            Judgement::ByModes
                        } else {
                            Judgement::RaiseOnly
                        };
                        self.spring_condition(i, p.loss() * scale, p.loss_sigma() * scale, judgement, now);
                    }
                }
                Watch::Sensor(c) if c < CHANNELS => {
                    let flagged = e.channels[c].fault != 0;
                    let c_since = e.channels[c].since_s;
                    self.health_condition(i, flagged, Priority::Warning, now, Some(c_since), now.stream_s);
                }
                Watch::NotCommissioned => {
                    let on = e.health & health::NOT_COMMISSIONED != 0;
                    self.health_condition(i, on, Priority::None, now, None, now.stream_s);
                }
                Watch::ModelUnverified => {
                    let on = e.health & health::MODEL_UNVERIFIED != 0;
                    self.health_condition(i, on, Priority::None, now, None, now.stream_s);
                }
                Watch::ModesDisagree => {
                    let on = e.health & health::MODES_DISAGREE != 0;
                    // Worked out at the raise only (a message per transition, nothing per estimate).
                    if on && !self.alarms[i].active {
                        self.alarms[i].detail = match crate::modes::suspect_text(&e.modes_check) {
                            Some(s) => format!("the modes point to {s}"),
                            None => String::new(),
                        };
                    }
                    self.health_condition(i, on, Priority::Warning, now, None, now.stream_s);
                }
                Watch::SizePending => {
                    let on = e.health & health::SIZE_PENDING != 0;
                    self.health_condition(i, on, Priority::None, now, None, now.stream_s);
                }
                Watch::ModesUntracked => {
                    let on = e.health & health::MODES_UNTRACKED != 0;
                    self.health_condition(i, on, Priority::None, now, None, now.stream_s);
                }
                _ => {}
            }
        }
        self.frames_lost(e.frames_lost, now);
    }

    /// Whether the journal is failing (the alarm process's shell says), raised at once.
    pub fn journal_condition(&mut self, failing: bool, now: Now) {
        if let Some(i) = self.alarms.iter().position(|a| a.watch == Watch::Journal) {
            self.health_condition(i, failing, Priority::Alarm, now, None, now.mono_s);
        }
    }

    /// The estimator's heartbeat about the stream.
    pub fn on_status(&mut self, s: &StreamStatus, now: Now) {
        if s.version != STREAM_STATUS_VERSION {
            self.refused_statuses += 1;
            // Statuses come every 100 ms: logged at the 1st, 2nd, 4th, … only.
            if !self.refused_statuses.is_power_of_two() {
                return;
            }
            tracing::warn!(
                version = s.version,
                refused = self.refused_statuses,
                "stream status refused: layout version {} expected",
                STREAM_STATUS_VERSION
            );
            return;
        }
        // Frames the estimator refused are frames the plant's data did not arrive in: the
        // `frames` alarm, as for lost ones.
        if health_alarms::counter_rose(&mut self.last_frames_invalid, s.frames_invalid) {
            self.last_loss_mono_s = Some(now.mono_s);
        }
        self.started_mono_s.get_or_insert(now.mono_s);
        self.last_status_mono_s = Some(now.mono_s);
        self.stream_ended = s.ended != 0;
        self.stream_stale = s.health & health::STREAM_STALE != 0;
        self.frames_lost(s.frames_lost, now);
        self.health_checks(now);
    }

    /// Which springwatch processes are alive (from the node list; the shell looks).
    pub fn on_liveness(&mut self, producer_alive: bool, estimator_alive: bool, now: Now) {
        self.started_mono_s.get_or_insert(now.mono_s);
        self.producer_alive = producer_alive;
        self.estimator_alive = estimator_alive;
        self.producer_seen |= producer_alive;
        self.estimator_seen |= estimator_alive;
        self.liveness_known = true;
        self.health_checks(now);
    }

    /// Time passes: shelves expire, deadlines pass.
    pub fn tick(&mut self, now: Now) {
        self.expire_shelves(now);
        self.health_checks(now);
        self.flood_check(now);
    }

    /// Current alarms (every source), for listings.
    pub fn snapshot(&self) -> Vec<AlarmView> {
        self.alarms.iter().map(Alarm::view).collect()
    }

    /// Resumes from a journal: each source's last event gives its state.
    pub fn restore(&mut self, entries: &[Transition]) {
        for t in entries {
            self.seq = self.seq.max(t.seq + 1);
            let i = match self.alarms.iter().position(|a| a.source == t.source) {
                Some(i) => i,
                None => {
                    // A spring alarm's group index is set again by the first estimate.
                    self.alarms
                        .push(Alarm::new(t.source.clone(), Watch::Spring(None), t.kind));
                    self.alarms.len() - 1
                }
            };
            self.alarms[i].restore_from(t);
        }
        // Spring alarms restored before their groups are known wait for the first estimate.
        self.springs_known = false;
    }
}

/// How a combination's relative loss is judged: as the loss of its smallest member had that
/// spring alone lost it (combination nominal / smallest member's nominal; 1 for a single spring).
/// Springs fail one at a time, and the data do not say which member lost it: judged on the sum,
/// a 20 % loss of one spring of an equal pair would sit at the warning limit (10 % of the sum)
/// and one of a lighter member below it. Judged so, any one spring's loss reaches at least its
/// own size; a loss of a larger member, or one spread over the members, is overstated by up to
/// the ratio of the members' stiffnesses (the message gives the sum's loss as well).
fn one_spring_scale(e: &StiffnessEstimate, g: usize) -> f64 {
    let members = e.group_members[g];
    let smallest = (0..SPRINGS)
        .filter(|j| members & (1 << j) != 0)
        .map(|j| e.springs[j].nominal)
        .fold(f64::INFINITY, f64::min);
    let sum = e.groups[g].nominal;
    if smallest > 0.0 && smallest.is_finite() && sum.is_finite() && sum >= smallest {
        sum / smallest
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_combination_is_judged_as_its_smallest_spring_alone() {
        let mut e = StiffnessEstimate::zeroed();
        // k1x (300 kN/m) + k2x (600 kN/m): 10 % of the sum is 30 % of k1x.
        e.group_members[0] = 1 << 0 | 1 << 3;
        e.springs[0].nominal = 300e3;
        e.springs[3].nominal = 600e3;
        e.groups[0].nominal = 900e3;
        assert!((one_spring_scale(&e, 0) - 3.0).abs() < 1e-12);
        // A single spring is judged as itself.
        e.group_members[1] = 1 << 1;
        e.springs[1].nominal = 900e3;
        e.groups[1].nominal = 900e3;
        assert_eq!(one_spring_scale(&e, 1), 1.0);
        // No nominal known: no scaling.
        e.group_members[2] = 1 << 2;
        assert_eq!(one_spring_scale(&e, 2), 1.0);
    }
}
