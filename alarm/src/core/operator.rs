//! Operator actions: acknowledge, shelve (with expiry), unshelve, out of service, in service.

use springwatch_wire::alarm::{AlarmState, OperatorAction};

use super::{AlarmCore, Now};

/// An operator command.
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    /// `Ack`, `Shelve`, `Unshelve`, `OutOfService` or `InService`; any other action is refused.
    pub action: OperatorAction,
    pub source: String,
    pub operator: String,
    pub duration_s: f64,
}

/// Longest shelve, s (a shelf is temporary by definition).
pub const MAX_SHELVE_S: f64 = 7.0 * 86400.0;

impl AlarmCore {
    /// An operator command. Returns the alarm's state afterwards, or why it was refused.
    pub fn command(&mut self, cmd: &Command, now: Now) -> Result<AlarmState, String> {
        let Some(i) = self.alarms.iter().position(|a| a.source == cmd.source) else {
            let known: Vec<&str> = self.alarms.iter().map(|a| a.source.as_str()).collect();
            return Err(format!("no alarm `{}` (known: {})", cmd.source, known.join(", ")));
        };
        let a = &mut self.alarms[i];
        let (before, bp) = (a.state(), a.priority);
        let msg;
        match cmd.action {
            OperatorAction::Ack => {
                if a.acked {
                    return Err(format!("{} is {before}: nothing to acknowledge", a.source));
                }
                a.acked = true;
                msg = "acknowledged".to_string();
            }
            OperatorAction::Shelve => {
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
            OperatorAction::Unshelve => {
                if !a.shelved {
                    return Err(format!("{} is not shelved", a.source));
                }
                a.shelved = false;
                msg = "unshelved".to_string();
            }
            OperatorAction::OutOfService => {
                a.out_of_service = true;
                msg = "taken out of service".to_string();
            }
            OperatorAction::InService => {
                if !a.out_of_service {
                    return Err(format!("{} is in service", a.source));
                }
                a.out_of_service = false;
                msg = "returned to service".to_string();
            }
            // The condition's own causes are no commands (the text as for a code no action has).
            other @ (OperatorAction::Condition
            | OperatorAction::ShelveExpired
            | OperatorAction::Suppress
            | OperatorAction::Unsuppress) => return Err(format!("unknown command code {}", other.code())),
        }
        let after = self.alarms[i].state();
        self.emit(i, (before, bp), cmd.action, &cmd.operator, msg, now);
        Ok(after)
    }

    /// Shelves whose time ran out return.
    pub(super) fn expire_shelves(&mut self, now: Now) {
        for i in 0..self.alarms.len() {
            let a = &self.alarms[i];
            if a.shelved && now.unix_ms >= a.shelved_until_unix_ms {
                let (before, bp) = (a.state(), a.priority);
                self.alarms[i].shelved = false;
                let msg = "shelve expired".to_string();
                self.emit(i, (before, bp), OperatorAction::ShelveExpired, "", msg, now);
            }
        }
    }
}
