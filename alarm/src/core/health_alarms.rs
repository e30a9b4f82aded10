//! Health alarms and notices: sensors, the stream, the producer and estimator processes, lost
//! frames, the commissioning notices, and EEMUA 191's alarm-flood notice. Raised at once,
//! cleared after the health off-delay.

use springwatch_wire::alarm::{AlarmKind, OperatorAction, Priority};

use super::record::Watch;
use super::{AlarmCore, Now};

/// EEMUA 191: more than 10 alarms in 10 minutes is a flood (an operator cannot keep up).
pub(super) const FLOOD_RAISES: usize = 10;
const FLOOD_WINDOW_S: f64 = 600.0;

impl AlarmCore {
    /// Records a raise; a notice goes up while more than FLOOD_RAISES fall in the window.
    pub(super) fn note_raise(&mut self, now: Now) {
        self.raises[self.raise_count % FLOOD_RAISES] = now.mono_s;
        self.raise_count += 1;
        self.flood_check(now);
    }

    pub(super) fn flood_check(&mut self, now: Now) {
        let oldest = self.raises[self.raise_count % FLOOD_RAISES];
        let flood = self.raise_count >= FLOOD_RAISES && now.mono_s - oldest <= FLOOD_WINDOW_S;
        if let Some(i) = self.alarms.iter().position(|a| a.watch == Watch::Flood) {
            self.health_condition(i, flood, Priority::None, now, None, now.mono_s);
        }
    }

    /// The `frames` alarm: up while frames were lost within the hold time.
    pub(super) fn frames_lost(&mut self, lost: u64, now: Now) {
        if counter_rose(&mut self.last_frames_lost, lost) {
            self.last_loss_mono_s = Some(now.mono_s);
        }
        let on = self
            .last_loss_mono_s
            .is_some_and(|t| now.mono_s - t < self.cfg.frames_lost_hold_s);
        if let Some(i) = self.alarms.iter().position(|a| a.watch == Watch::Frames) {
            self.health_condition(i, on, Priority::Warning, now, None, now.mono_s);
        }
    }

    /// No stream status from the estimator within its deadline.
    pub(super) fn estimator_missing(&self, now: Now) -> bool {
        match self.last_status_mono_s {
            Some(t) => now.mono_s - t > self.cfg.status_deadline_s,
            None => false,
        }
    }

    /// The stream and process alarms from what is known of the peers; while the stream or the
    /// estimator is gone, the spring alarms are suppressed.
    pub(super) fn health_checks(&mut self, now: Now) {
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
        // A producer leaves after its last frame, while the estimator may still be working
        // through the frames before it (the last modal window at the end takes tens of ms): the
        // stream's end is known only from the estimator's status. So a producer counts as dead
        // once it has been gone for the status deadline without the stream having ended.
        let producer_gone = self.liveness_known && gone(self.producer_alive, self.producer_seen);
        if !producer_gone {
            self.producer_gone_since_mono_s = None;
        } else if self.producer_gone_since_mono_s.is_none() {
            self.producer_gone_since_mono_s = Some(now.mono_s);
        }
        let producer = !self.stream_ended
            && self
                .producer_gone_since_mono_s
                .is_some_and(|t| now.mono_s - t >= self.cfg.status_deadline_s);
        for i in 0..self.alarms.len() {
            match self.alarms[i].watch {
                Watch::Stream => self.health_condition(i, stream, Priority::Alarm, now, None, now.mono_s),
                Watch::Producer => self.health_condition(i, producer, Priority::Alarm, now, None, now.mono_s),
                Watch::Estimator => self.health_condition(i, est_missing, Priority::Alarm, now, None, now.mono_s),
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

    /// A boolean health condition (or notice) of fixed priority: raised at once, cleared after
    /// the health off-delay. Notices (priority none) need no acknowledgement. `clock_s` is the
    /// clock its off-delay runs on: wall (monotonic) time for the stream and the processes,
    /// stream time for what the estimates say (a sensor flag, a notice), so that a stream
    /// replayed at any speed clears the same.
    pub(super) fn health_condition(
        &mut self,
        i: usize,
        on: bool,
        prio: Priority,
        now: Now,
        crossed_s: Option<f64>,
        clock_s: f64,
    ) {
        let off_delay = self.cfg.health_off_delay_s;
        let a = &mut self.alarms[i];
        let (before, bp) = (a.state(), a.priority);
        if on {
            a.pending_down = None;
            if a.active {
                return;
            }
            a.active = true;
            a.acked = prio == Priority::None;
            a.priority = prio;
            a.first_crossed_s = crossed_s.unwrap_or(now.stream_s);
            a.first_crossed_unix_ms = now.unix_ms;
            let notice = a.kind == AlarmKind::Notice;
            let msg = if a.detail.is_empty() {
                format!("{} raised", a.source)
            } else {
                format!("{} raised: {}", a.source, a.detail)
            };
            self.emit(i, (before, bp), OperatorAction::Condition, "", msg, now);
            if !notice {
                self.note_raise(now);
            }
        } else if a.active {
            let since = a.pending_down.get_or_insert(clock_s);
            if clock_s < *since {
                // The stream restarted (its time went back): the wait starts again.
                *since = clock_s;
            }
            let since = *since;
            if clock_s - since >= off_delay {
                a.active = false;
                a.priority = Priority::None;
                a.pending_down = None;
                let msg = format!("{} returned to normal", a.source);
                self.emit(i, (before, bp), OperatorAction::Condition, "", msg, now);
            }
        } else {
            a.pending_down = None;
        }
    }
}

/// Whether an estimator's running count went up since `last` (which follows it). A count that
/// went down is a restarted estimator counting from zero again: anything in it is new.
pub(super) fn counter_rose(last: &mut u64, now: u64) -> bool {
    let rose = now > *last || (now < *last && now > 0);
    *last = now;
    rose
}
