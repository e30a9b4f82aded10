//! The alarm core: estimates, stream status and operator commands in, alarm state changes out.
//! Time is data (`Now`); no clock, no IPC, no files (see `process.rs` and `journal.rs`).
//!
//! States follow ISA-18.2 / IEC 62682: normal, unacknowledged, acknowledged,
//! returned-to-normal-unacknowledged, shelved (with expiry), suppressed by design, out of
//! service. A spring alarm is judged on the confidence bound of its loss, loss − 2σ, with a
//! deadband and on/off delays against chatter (EEMUA 191).

use serde::{Deserialize, Serialize};
use springwatch_model::{CHANNELS, ChannelId, ScreenParams};
use springwatch_wire::alarm::{action, kind, priority, state};
use springwatch_wire::estimate::{StiffnessEstimate, health, phase};
use springwatch_wire::status::StreamStatus;

use crate::config::AlarmConfig;
use crate::opinion::SecondOpinion;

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

/// One state change: what is journalled and published.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    pub seq: u64,
    pub kind: String,
    pub source: String,
    pub state: String,
    pub previous_state: String,
    pub priority: String,
    pub action: String,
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

/// What an alarm watches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Watch {
    /// A spring group (index into the estimate's groups).
    Spring(usize),
    Sensor(usize),
    Stream,
    Producer,
    Estimator,
    Frames,
    NotCommissioned,
    ModelUnverified,
    Flood,
}

#[derive(Debug, Clone)]
struct Alarm {
    source: String,
    watch: Watch,
    kind: u32,
    active: bool,
    acked: bool,
    priority: u32,
    shelved: bool,
    shelved_until_unix_ms: u64,
    out_of_service: bool,
    suppressed: bool,
    first_crossed_s: f64,
    first_crossed_unix_ms: u64,
    /// Condition waiting out its on-delay: (target priority, since stream s / mono s, since unix ms).
    pending_up: Option<(u32, f64, u64)>,
    /// … and its off-delay: (target priority, since).
    pending_down: Option<(u32, f64)>,
    loss: f64,
    sigma: f64,
    bound: f64,
}

impl Alarm {
    fn new(source: String, watch: Watch, kind: u32) -> Alarm {
        Alarm {
            source,
            watch,
            kind,
            active: false,
            acked: true,
            priority: priority::NONE,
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
        }
    }

    /// The ISA-18.2 state shown to the crew.
    fn state(&self) -> u32 {
        if self.out_of_service {
            state::OUT_OF_SERVICE
        } else if self.shelved {
            state::SHELVED
        } else if self.suppressed {
            state::SUPPRESSED
        } else {
            match (self.active, self.acked) {
                (true, false) => state::UNACKNOWLEDGED,
                (true, true) => state::ACKNOWLEDGED,
                (false, false) => state::RETURNED_UNACKNOWLEDGED,
                (false, true) => state::NORMAL,
            }
        }
    }
}

/// A snapshot of one alarm (for listings).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AlarmView {
    pub source: String,
    pub kind: String,
    pub state: String,
    pub priority: String,
    pub active: bool,
    pub loss: f64,
    pub loss_sigma: f64,
    pub first_crossed_s: f64,
    pub first_crossed_unix_ms: u64,
    pub shelved_until_unix_ms: u64,
}

/// An operator command.
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    /// `action::ACK`, `SHELVE`, `UNSHELVE`, `OUT_OF_SERVICE`, `IN_SERVICE`.
    pub action: u32,
    pub source: String,
    pub operator: String,
    pub duration_s: f64,
}

/// Longest shelve, s (a shelf is temporary by definition).
pub const MAX_SHELVE_S: f64 = 7.0 * 86400.0;

fn kind_name(k: u32) -> &'static str {
    match k {
        kind::SPRING => "spring",
        kind::HEALTH => "health",
        _ => "notice",
    }
}

fn kind_code(s: &str) -> u32 {
    match s {
        "spring" => kind::SPRING,
        "health" => kind::HEALTH,
        _ => kind::NOTICE,
    }
}

pub fn state_code(s: &str) -> u32 {
    (0..=6).find(|&c| state::name(c) == s).unwrap_or(state::NORMAL)
}

pub fn priority_code(s: &str) -> u32 {
    (0..=3).find(|&c| priority::name(c) == s).unwrap_or(priority::NONE)
}

pub fn action_code(s: &str) -> u32 {
    (0..=8).find(|&c| action::name(c) == s).unwrap_or(action::CONDITION)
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
    last_loss_mono_s: Option<f64>,
    producer_alive: bool,
    estimator_alive: bool,
    producer_seen: bool,
    estimator_seen: bool,
    liveness_known: bool,
    input_seq: u64,
    /// Wall times (mono s) of the last raises, for EEMUA 191's flood limit.
    raises: [f64; FLOOD_RAISES],
    raise_count: usize,
}

/// EEMUA 191: more than 10 alarms in 10 minutes is a flood (an operator cannot keep up).
const FLOOD_RAISES: usize = 10;
const FLOOD_WINDOW_S: f64 = 600.0;

impl AlarmCore {
    pub fn new(screen: &ScreenParams, cfg: AlarmConfig) -> AlarmCore {
        let mut alarms = Vec::new();
        for c in ChannelId::all() {
            alarms.push(Alarm::new(
                format!("sensor:{c}"),
                Watch::Sensor(c.index()),
                kind::HEALTH,
            ));
        }
        alarms.push(Alarm::new("stream".into(), Watch::Stream, kind::HEALTH));
        alarms.push(Alarm::new("process:producer".into(), Watch::Producer, kind::HEALTH));
        alarms.push(Alarm::new("process:estimator".into(), Watch::Estimator, kind::HEALTH));
        alarms.push(Alarm::new("frames".into(), Watch::Frames, kind::HEALTH));
        alarms.push(Alarm::new(
            "notice:not-commissioned".into(),
            Watch::NotCommissioned,
            kind::NOTICE,
        ));
        // Uncommissioned and the data do not show the screen file's model fits: spring
        // verdicts rest on its stated uncertainty (commission the screen).
        alarms.push(Alarm::new(
            "notice:model-unverified".into(),
            Watch::ModelUnverified,
            kind::NOTICE,
        ));
        alarms.push(Alarm::new("notice:alarm-flood".into(), Watch::Flood, kind::NOTICE));
        // One alarm per identifiable spring group of this screen, named by its springs; the
        // first estimate maps them to its groups.
        for members in springwatch_model::ScreenModel::new(screen).spring_groups() {
            let name = members.iter().map(|s| s.to_string()).collect::<Vec<_>>().join("+");
            alarms.push(Alarm::new(name, Watch::Spring(usize::MAX), kind::SPRING));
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
            last_loss_mono_s: None,
            producer_alive: false,
            estimator_alive: false,
            producer_seen: false,
            estimator_seen: false,
            liveness_known: false,
            input_seq: 0,
            raises: [f64::NEG_INFINITY; FLOOD_RAISES],
            raise_count: 0,
        }
    }

    /// Records a raise; a notice goes up while more than FLOOD_RAISES fall in the window.
    fn note_raise(&mut self, now: Now) {
        self.raises[self.raise_count % FLOOD_RAISES] = now.mono_s;
        self.raise_count += 1;
        self.flood_check(now);
    }

    fn flood_check(&mut self, now: Now) {
        let oldest = self.raises[self.raise_count % FLOOD_RAISES];
        let flood = self.raise_count >= FLOOD_RAISES && now.mono_s - oldest <= FLOOD_WINDOW_S;
        if let Some(i) = self.alarms.iter().position(|a| a.watch == Watch::Flood) {
            self.health_condition(i, flood, priority::NONE, now, None, now.mono_s);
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

    pub fn opinion(&self) -> &SecondOpinion {
        &self.opinion
    }

    pub fn opinion_mut(&mut self) -> &mut SecondOpinion {
        &mut self.opinion
    }

    fn emit(
        &mut self,
        i: usize,
        (before, before_priority): (u32, u32),
        act: u32,
        operator: &str,
        message: String,
        now: Now,
    ) {
        let a = &self.alarms[i];
        let after = a.state();
        if after == before && a.priority == before_priority && act == action::CONDITION {
            return;
        }
        let verdict = self.verdict_springs();
        let t = Transition {
            seq: self.seq,
            kind: kind_name(a.kind).into(),
            source: a.source.clone(),
            state: state::name(after).into(),
            previous_state: state::name(before).into(),
            priority: priority::name(a.priority).into(),
            action: action::name(act).into(),
            operator: operator.into(),
            message,
            loss: a.loss,
            loss_sigma: a.sigma,
            loss_bound: a.bound,
            first_crossed_s: a.first_crossed_s,
            first_crossed_unix_ms: a.first_crossed_unix_ms,
            t_s: now.stream_s,
            unix_ms: now.unix_ms,
            shelved_until_unix_ms: if a.shelved { a.shelved_until_unix_ms } else { 0 },
            opinion: self.opinion.current().name.to_string(),
            opinion_agrees: self.opinion.agrees(verdict),
            active: a.active,
            acknowledged: a.acked,
            input_seq: self.input_seq,
        };
        self.seq += 1;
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

    /// Springs (bitmask) whose alarm is active: the model-based verdict.
    fn verdict_springs(&self) -> u32 {
        self.alarms
            .iter()
            .filter(|a| matches!(a.watch, Watch::Spring(_)) && a.active)
            .map(|a| spring_mask(&a.source))
            .fold(0, |x, y| x | y)
    }

    fn spring_alarms_from(&mut self, e: &StiffnessEstimate) {
        if self.springs_known {
            return;
        }
        for g in 0..(e.n_groups as usize).min(e.groups.len()) {
            let members = e.group_members[g];
            let name = (0..12)
                .filter(|j| members & (1 << j) != 0)
                .filter_map(|j| springwatch_model::SpringId::from_index(j).map(|s| s.to_string()))
                .collect::<Vec<_>>()
                .join("+");
            if name.is_empty() {
                continue;
            }
            match self.alarms.iter_mut().find(|a| a.source == name) {
                Some(a) => a.watch = Watch::Spring(g),
                None => self.alarms.push(Alarm::new(name, Watch::Spring(g), kind::SPRING)),
            }
        }
        self.springs_known = true;
    }

    /// A new estimate.
    pub fn on_estimate(&mut self, e: &StiffnessEstimate, now: Now) {
        self.input_seq = e.seq;
        self.spring_alarms_from(e);
        self.started_mono_s.get_or_insert(now.mono_s);
        // Spring verdicts only in steady operation and on good data (suppressed by design
        // otherwise: a run-up's estimate is not a verdict, and bad data never becomes one).
        let bad_data = e.health & (health::INSUFFICIENT_CHANNELS | health::SETTLING) != 0;
        let stream_bad = self.stream_stale || self.estimator_missing(now);
        let suppress = e.phase != phase::STEADY || bad_data || stream_bad;
        if e.phase == phase::STEADY && !bad_data {
            let learn = self.verdict_springs() == 0;
            self.opinion.update(&e.support_amplitude_m, e.mass_kg.value, learn);
        }
        for i in 0..self.alarms.len() {
            match self.alarms[i].watch {
                Watch::Spring(g) if g < e.groups.len() => {
                    let p = e.groups[g];
                    let loss = p.loss();
                    let sigma = p.loss_sigma();
                    self.set_suppressed(i, suppress, now);
                    // A verdict needs a value the data determine (commissioned: a change against
                    // a reference commissioning determined, which the estimator folds into the
                    // flag); otherwise the condition keeps its state (no evidence either way).
                    if !suppress && p.identifiable() {
                        self.spring_condition(i, loss, sigma, now);
                    }
                }
                Watch::Sensor(c) if c < CHANNELS => {
                    let flagged = e.channels[c].fault != 0;
                    let c_since = e.channels[c].since_s;
                    self.health_condition(i, flagged, priority::WARNING, now, Some(c_since), now.stream_s);
                }
                Watch::NotCommissioned => {
                    let on = e.health & health::NOT_COMMISSIONED != 0;
                    self.health_condition(i, on, priority::NONE, now, None, now.stream_s);
                }
                Watch::ModelUnverified => {
                    let on = e.health & health::MODEL_UNVERIFIED != 0;
                    self.health_condition(i, on, priority::NONE, now, None, now.stream_s);
                }
                _ => {}
            }
        }
        self.frames_lost(e.frames_lost, now);
    }

    fn frames_lost(&mut self, lost: u64, now: Now) {
        if lost > self.last_frames_lost {
            self.last_loss_mono_s = Some(now.mono_s);
            self.last_frames_lost = lost;
        }
        let on = self
            .last_loss_mono_s
            .is_some_and(|t| now.mono_s - t < self.cfg.frames_lost_hold_s);
        if let Some(i) = self.alarms.iter().position(|a| a.watch == Watch::Frames) {
            self.health_condition(i, on, priority::WARNING, now, None, now.mono_s);
        }
    }

    fn estimator_missing(&self, now: Now) -> bool {
        match self.last_status_mono_s {
            Some(t) => now.mono_s - t > self.cfg.status_deadline_s,
            None => false,
        }
    }

    /// The estimator's heartbeat about the stream.
    pub fn on_status(&mut self, s: &StreamStatus, now: Now) {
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
        for i in 0..self.alarms.len() {
            let a = &self.alarms[i];
            if a.shelved && now.unix_ms >= a.shelved_until_unix_ms {
                let (before, bp) = (a.state(), a.priority);
                self.alarms[i].shelved = false;
                let msg = "shelve expired".to_string();
                self.emit(i, (before, bp), action::SHELVE_EXPIRED, "", msg, now);
            }
        }
        self.health_checks(now);
        self.flood_check(now);
    }

    fn health_checks(&mut self, now: Now) {
        let Some(started) = self.started_mono_s else { return };
        let grace = now.mono_s - started < self.cfg.startup_grace_s;
        // After the stream's normal end, processes leaving is expected.
        // A process seen alive and now gone is alarmed at once; one never seen only after the
        // start-up grace.
        let gone = |alive: bool, seen: bool| !alive && (seen || !grace);
        let est_missing = !self.stream_ended
            && (self.estimator_missing(now)
                || (self.liveness_known && gone(self.estimator_alive, self.estimator_seen)));
        let stream = (self.stream_stale || self.estimator_missing(now)) && !self.stream_ended;
        let producer = self.liveness_known && !self.stream_ended && gone(self.producer_alive, self.producer_seen);
        for i in 0..self.alarms.len() {
            match self.alarms[i].watch {
                Watch::Stream => self.health_condition(i, stream, priority::ALARM, now, None, now.mono_s),
                Watch::Producer => self.health_condition(i, producer, priority::ALARM, now, None, now.mono_s),
                Watch::Estimator => self.health_condition(i, est_missing, priority::ALARM, now, None, now.mono_s),
                _ => {}
            }
        }
        if stream || est_missing {
            for i in 0..self.alarms.len() {
                if matches!(self.alarms[i].watch, Watch::Spring(_)) {
                    self.set_suppressed(i, true, now);
                }
            }
        }
    }

    fn set_suppressed(&mut self, i: usize, on: bool, now: Now) {
        let a = &mut self.alarms[i];
        if a.suppressed == on {
            return;
        }
        let (before, bp) = (a.state(), a.priority);
        a.suppressed = on;
        a.pending_up = None;
        a.pending_down = None;
        // Alarms at normal change silently: every spring is suppressed at every run-up, and
        // the crew needs to hear about the ones that matter.
        let quiet = !a.active && a.acked;
        if !quiet {
            let act = if on { action::SUPPRESS } else { action::UNSUPPRESS };
            self.emit(i, (before, bp), act, "", String::new(), now);
        }
    }

    fn level(&self, bound: f64) -> u32 {
        (1..=3).rev().find(|&p| bound >= self.cfg.limit(p)).unwrap_or(0)
    }

    /// A spring's condition on its loss bound, with deadband and on/off delays.
    fn spring_condition(&mut self, i: usize, loss: f64, sigma: f64, now: Now) {
        let bound = if loss.is_finite() && sigma.is_finite() {
            loss - 2.0 * sigma
        } else {
            f64::NEG_INFINITY
        };
        let raw = self.level(bound);
        let hold = self.level(bound + self.cfg.deadband);
        let (on_delay, off_delay) = (self.cfg.on_delay_s, self.cfg.off_delay_s);
        let a = &mut self.alarms[i];
        a.loss = loss;
        a.sigma = sigma;
        a.bound = bound;
        let cur = if a.active { a.priority } else { 0 };
        let t = now.stream_s;
        let mut change: Option<u32> = None;
        if raw > cur {
            a.pending_down = None;
            let (_, since, _) = *a.pending_up.get_or_insert((raw, t, now.unix_ms));
            if t - since >= on_delay {
                change = Some(raw);
            }
        } else if hold < cur {
            a.pending_up = None;
            let (_, since) = *a.pending_down.get_or_insert((hold, t));
            if t - since >= off_delay {
                change = Some(hold);
            }
        } else {
            a.pending_up = None;
            a.pending_down = None;
        }
        if let Some(p) = change {
            self.set_level(i, p, now);
        }
    }

    /// A boolean health condition of fixed priority: raised at once, cleared after the health
    /// off-delay (wall time). Notices (priority none) need no acknowledgement.
    /// A health condition (or notice). `clock_s` is the clock its off-delay runs on: wall
    /// (monotonic) time for the stream and the processes, stream time for what the estimates
    /// say (a sensor flag, a notice), so that a stream replayed at any speed clears the same.
    fn health_condition(&mut self, i: usize, on: bool, prio: u32, now: Now, crossed_s: Option<f64>, clock_s: f64) {
        let off_delay = self.cfg.health_off_delay_s;
        let a = &mut self.alarms[i];
        let (before, bp) = (a.state(), a.priority);
        if on {
            a.pending_down = None;
            if a.active {
                return;
            }
            a.active = true;
            a.acked = prio == priority::NONE;
            a.priority = prio;
            a.first_crossed_s = crossed_s.unwrap_or(now.stream_s);
            a.first_crossed_unix_ms = now.unix_ms;
            let notice = a.kind == kind::NOTICE;
            let msg = format!("{} raised", a.source);
            self.emit(i, (before, bp), action::CONDITION, "", msg, now);
            if !notice {
                self.note_raise(now);
            }
        } else if a.active {
            let pending = a.pending_down.get_or_insert((0, clock_s));
            if clock_s < pending.1 {
                // The stream restarted (its time went back): the wait starts again.
                pending.1 = clock_s;
            }
            let since = pending.1;
            if clock_s - since >= off_delay {
                a.active = false;
                a.priority = priority::NONE;
                a.pending_down = None;
                let msg = format!("{} returned to normal", a.source);
                self.emit(i, (before, bp), action::CONDITION, "", msg, now);
            }
        } else {
            a.pending_down = None;
        }
    }

    /// Moves a spring alarm to priority `p` (0: inactive), emitting the change.
    fn set_level(&mut self, i: usize, p: u32, now: Now) {
        let a = &mut self.alarms[i];
        let (before, bp) = (a.state(), a.priority);
        let was_active = a.active;
        let message;
        if p == 0 {
            a.active = false;
            a.pending_down = None;
            message = "returned to normal".to_string();
        } else {
            let up = !was_active || p > a.priority;
            if !was_active {
                let (since_s, since_ms) = a
                    .pending_up
                    .map(|(_, s, m)| (s, m))
                    .unwrap_or((now.stream_s, now.unix_ms));
                a.first_crossed_s = since_s;
                a.first_crossed_unix_ms = since_ms;
            }
            a.active = true;
            if up {
                // A new or higher annunciation needs a new acknowledgement.
                a.acked = false;
            }
            a.priority = p;
            a.pending_up = None;
            message = if a.kind == kind::SPRING {
                format!(
                    "{}: loss {:.1} % ± {:.1} % (bound {:.1} %)",
                    a.source,
                    100.0 * a.loss,
                    100.0 * a.sigma,
                    100.0 * a.bound
                )
            } else {
                a.source.clone()
            };
        }
        if p == 0 {
            a.priority = priority::NONE;
        }
        let raised = p > 0 && !was_active;
        self.emit(i, (before, bp), action::CONDITION, "", message, now);
        if raised {
            self.note_raise(now);
        }
    }

    /// An operator command. Returns the alarm's state afterwards, or why it was refused.
    pub fn command(&mut self, cmd: &Command, now: Now) -> Result<u32, String> {
        let Some(i) = self.alarms.iter().position(|a| a.source == cmd.source) else {
            let known: Vec<&str> = self.alarms.iter().map(|a| a.source.as_str()).collect();
            return Err(format!("no alarm `{}` (known: {})", cmd.source, known.join(", ")));
        };
        let a = &mut self.alarms[i];
        let (before, bp) = (a.state(), a.priority);
        let msg;
        match cmd.action {
            action::ACK => {
                if a.acked {
                    return Err(format!(
                        "{} is {}: nothing to acknowledge",
                        a.source,
                        state::name(before)
                    ));
                }
                a.acked = true;
                msg = "acknowledged".to_string();
            }
            action::SHELVE => {
                if !(cmd.duration_s.is_finite() && cmd.duration_s > 0.0 && cmd.duration_s <= MAX_SHELVE_S) {
                    return Err(format!(
                        "shelve duration {} s: must be in (0, {MAX_SHELVE_S}] s",
                        cmd.duration_s
                    ));
                }
                a.shelved = true;
                a.shelved_until_unix_ms = now.unix_ms + (cmd.duration_s * 1000.0) as u64;
                msg = format!("shelved for {} s", cmd.duration_s);
            }
            action::UNSHELVE => {
                if !a.shelved {
                    return Err(format!("{} is not shelved", a.source));
                }
                a.shelved = false;
                msg = "unshelved".to_string();
            }
            action::OUT_OF_SERVICE => {
                a.out_of_service = true;
                msg = "taken out of service".to_string();
            }
            action::IN_SERVICE => {
                if !a.out_of_service {
                    return Err(format!("{} is in service", a.source));
                }
                a.out_of_service = false;
                msg = "returned to service".to_string();
            }
            other => return Err(format!("unknown command code {other}")),
        }
        let after = self.alarms[i].state();
        self.emit(i, (before, bp), cmd.action, &cmd.operator, msg, now);
        Ok(after)
    }

    /// Current alarms (every source), for listings.
    pub fn snapshot(&self) -> Vec<AlarmView> {
        self.alarms
            .iter()
            .map(|a| AlarmView {
                source: a.source.clone(),
                kind: kind_name(a.kind).into(),
                state: state::name(a.state()).into(),
                priority: priority::name(a.priority).into(),
                active: a.active,
                loss: a.loss,
                loss_sigma: a.sigma,
                first_crossed_s: a.first_crossed_s,
                first_crossed_unix_ms: a.first_crossed_unix_ms,
                shelved_until_unix_ms: if a.shelved { a.shelved_until_unix_ms } else { 0 },
            })
            .collect()
    }

    /// Resumes from a journal: each source's last event gives its state.
    pub fn restore(&mut self, entries: &[Transition]) {
        for t in entries {
            self.seq = self.seq.max(t.seq + 1);
            let i = match self.alarms.iter().position(|a| a.source == t.source) {
                Some(i) => i,
                None => {
                    let k = kind_code(&t.kind);
                    // A spring alarm's group index is set again by the first estimate.
                    self.alarms
                        .push(Alarm::new(t.source.clone(), Watch::Spring(usize::MAX), k));
                    self.alarms.len() - 1
                }
            };
            let a = &mut self.alarms[i];
            let st = state_code(&t.state);
            a.active = t.active;
            a.acked = t.acknowledged;
            a.priority = priority_code(&t.priority);
            a.shelved = st == state::SHELVED;
            a.shelved_until_unix_ms = t.shelved_until_unix_ms;
            a.out_of_service = st == state::OUT_OF_SERVICE;
            a.suppressed = st == state::SUPPRESSED;
            a.first_crossed_s = t.first_crossed_s;
            a.first_crossed_unix_ms = t.first_crossed_unix_ms;
            a.loss = t.loss;
            a.sigma = t.loss_sigma;
            a.bound = t.loss_bound;
        }
        // Spring alarms restored before their groups are known wait for the first estimate.
        self.springs_known = false;
    }
}

/// Bitmask of the springs named in a source ("k1y", "k1x+k2x").
fn spring_mask(source: &str) -> u32 {
    source
        .split('+')
        .filter_map(|s| s.parse::<springwatch_model::SpringId>().ok())
        .map(|s| 1u32 << s.index())
        .fold(0, |x, y| x | y)
}
