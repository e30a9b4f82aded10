//! The spring judgement: a spring group's loss bound (loss − 2σ) against the priority limits,
//! with a deadband and on/off delays on stream time against chatter (EEMUA 191), and the
//! suppression by design while the data cannot give a verdict.

use springwatch_model::{SpringId, spring_set_name, springs_in_mask};
use springwatch_wire::alarm::{AlarmKind, OperatorAction, Priority};
use springwatch_wire::estimate::StiffnessEstimate;

use super::record::{Alarm, Crossing, Watch};
use super::{AlarmCore, Now};

/// Priorities a loss bound can reach, highest first.
const LEVELS: [Priority; 3] = [Priority::Critical, Priority::Alarm, Priority::Warning];

/// Which way a loss may move a spring's condition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Judgement {
    /// The value is vouched for (IDENTIFIABLE): raise and clear.
    BothWays,
    /// The loss bounds the loss now from below (LOSS_AT_LEAST: a later change would go
    /// unseen, and a spring does not regain stiffness): raise, never clear.
    RaiseOnly,
    /// The tracked modes sized it (SIZED_BY_MODES, where the estimate's data would not see it
    /// change): raise, never clear (their size fades with their memory, the loss does not).
    ByModes,
}

impl AlarmCore {
    /// Springs (bitmask) whose alarm is active: the model-based verdict.
    pub(super) fn verdict_springs(&self) -> u32 {
        self.alarms
            .iter()
            .filter(|a| matches!(a.watch, Watch::Spring(_)) && a.active)
            .map(|a| spring_mask(&a.source))
            .fold(0, |x, y| x | y)
    }

    /// Maps the spring alarms to the estimate's groups (once; again after a restore).
    pub(super) fn spring_alarms_from(&mut self, e: &StiffnessEstimate) {
        if self.springs_known {
            return;
        }
        for g in 0..(e.n_groups as usize).min(e.groups.len()) {
            let name = spring_set_name(&springs_in_mask(e.group_members[g]));
            if name.is_empty() {
                continue;
            }
            match self.alarms.iter_mut().find(|a| a.source == name) {
                Some(a) => a.watch = Watch::Spring(Some(g)),
                None => self
                    .alarms
                    .push(Alarm::new(name, Watch::Spring(Some(g)), AlarmKind::Spring)),
            }
        }
        self.springs_known = true;
    }

    /// Suppresses (or releases) alarm `i` by design.
    pub(super) fn set_suppressed(&mut self, i: usize, on: bool, now: Now) {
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
            let act = if on {
                OperatorAction::Suppress
            } else {
                OperatorAction::Unsuppress
            };
            self.emit(i, (before, bp), act, "", String::new(), now);
        }
    }

    /// The highest priority whose limit the bound reaches (`None`: below the warning limit).
    fn level(&self, bound: f64) -> Priority {
        LEVELS
            .into_iter()
            .find(|&p| bound >= self.cfg.limit(p))
            .unwrap_or(Priority::None)
    }

    /// A spring's condition on its loss bound, with deadband and on/off delays.
    pub(super) fn spring_condition(&mut self, i: usize, loss: f64, sigma: f64, judgement: Judgement, now: Now) {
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
        a.at_least = judgement == Judgement::RaiseOnly;
        a.by_modes = judgement == Judgement::ByModes;
        let cur = if a.active { a.priority } else { Priority::None };
        let t = now.stream_s;
        let mut change: Option<Priority> = None;
        if raw > cur {
            a.pending_down = None;
            let crossing = *a.pending_up.get_or_insert(Crossing {
                since_s: t,
                since_unix_ms: now.unix_ms,
            });
            if t - crossing.since_s >= on_delay {
                change = Some(raw);
            }
        } else if hold < cur && judgement == Judgement::BothWays {
            a.pending_up = None;
            let since = *a.pending_down.get_or_insert(t);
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

    /// Moves a spring alarm to priority `p` (`None`: inactive), emitting the change.
    fn set_level(&mut self, i: usize, p: Priority, now: Now) {
        let a = &mut self.alarms[i];
        let (before, bp) = (a.state(), a.priority);
        let was_active = a.active;
        let message;
        if p == Priority::None {
            a.active = false;
            a.pending_down = None;
            message = "returned to normal".to_string();
        } else {
            let up = !was_active || p > a.priority;
            if !was_active {
                let crossing = a.pending_up.unwrap_or(Crossing {
                    since_s: now.stream_s,
                    since_unix_ms: now.unix_ms,
                });
                a.first_crossed_s = crossing.since_s;
                a.first_crossed_unix_ms = crossing.since_unix_ms;
            }
            a.active = true;
            if up {
                // A new or higher annunciation needs a new acknowledgement.
                a.acked = false;
            }
            a.pending_up = None;
            message = if a.kind == AlarmKind::Spring {
                // A combination is judged as its smallest spring, had it alone lost the sum's loss.
                let of = if a.one_spring_scale > 1.0 {
                    format!(
                        " as its smallest spring alone; {:.1} % of the sum",
                        100.0 * a.loss / a.one_spring_scale
                    )
                } else {
                    String::new()
                };
                let at_least = if a.at_least {
                    "; at least: a later change of it would go unseen"
                } else if a.by_modes {
                    "; sized by the tracked modes: the estimate's data would not see it change"
                } else {
                    ""
                };
                format!(
                    "{}: loss {:.1} % ± {:.1} % (bound {:.1} %){of}{at_least}",
                    a.source,
                    100.0 * a.loss,
                    100.0 * a.sigma,
                    100.0 * a.bound
                )
            } else {
                a.source.clone()
            };
        }
        a.priority = p;
        let raised = p != Priority::None && !was_active;
        self.emit(i, (before, bp), OperatorAction::Condition, "", message, now);
        if raised {
            self.note_raise(now);
        }
    }
}

/// Bitmask of the springs named in a source ("k1y", "k1x+k2x").
fn spring_mask(source: &str) -> u32 {
    source
        .split('+')
        .filter_map(|s| s.parse::<SpringId>().ok())
        .map(|s| 1u32 << s.index())
        .fold(0, |x, y| x | y)
}
