//! Alarm settings (`[alarm]` in the pipeline file; `configs/README.md`).

use serde::Deserialize;
use springwatch_model::config::Checker;
use springwatch_wire::alarm::Priority;

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlarmConfig {
    /// Loss limits (relative, on loss − 2σ) of the three priorities. The warning's default sits
    /// 2 points below the 10 % loss a plant wants to hear of, so that a 10 % loss estimated
    /// with σ up to 1.25 % is warned (configs/README.md).
    pub warning_loss: f64,
    pub alarm_loss: f64,
    pub critical_loss: f64,
    /// A bound within this of a limit counts as reaching it (relative): limits are set and read
    /// to half a point, and a loss estimated at the limit means the limit. 0: the strict rule.
    pub limit_tolerance: f64,
    /// A level clears only when loss − 2σ falls this far below its limit (relative).
    pub deadband: f64,
    /// A spring condition must hold this long before it is annunciated, s of stream time.
    pub on_delay_s: f64,
    /// … and be gone this long before it returns to normal, s of stream time.
    pub off_delay_s: f64,
    /// No stream status from the estimator for this long: the estimator is gone, s (wall).
    pub status_deadline_s: f64,
    /// A health condition must be gone this long before it returns to normal, s: wall time for
    /// the stream, processes, frames and floods; stream time for what the estimates say.
    pub health_off_delay_s: f64,
    /// Processes missing at start-up are not alarmed before this, s (wall).
    pub startup_grace_s: f64,
    /// Lost frames keep the `frames` alarm up this long after the last loss, s (wall).
    pub frames_lost_hold_s: f64,
}

impl Default for AlarmConfig {
    fn default() -> Self {
        AlarmConfig {
            warning_loss: 0.08,
            alarm_loss: 0.20,
            critical_loss: 0.30,
            limit_tolerance: 0.005,
            deadband: 0.02,
            on_delay_s: 2.0,
            off_delay_s: 10.0,
            status_deadline_s: 1.0,
            health_off_delay_s: 1.0,
            startup_grace_s: 5.0,
            frames_lost_hold_s: 10.0,
        }
    }
}

impl AlarmConfig {
    pub fn check(&self, prefix: &str, c: &mut Checker) {
        let k = |n: &str| format!("{prefix}.{n}");
        c.within(k("warning_loss"), self.warning_loss, 0.001, 1.0, "relative loss");
        c.within(k("alarm_loss"), self.alarm_loss, 0.001, 1.0, "relative loss");
        c.within(k("critical_loss"), self.critical_loss, 0.001, 1.0, "relative loss");
        if !(self.warning_loss < self.alarm_loss && self.alarm_loss < self.critical_loss) {
            c.fail(
                k("alarm_loss"),
                "warning_loss < alarm_loss < critical_loss",
                format!("{} / {} / {}", self.warning_loss, self.alarm_loss, self.critical_loss),
            );
        }
        c.within(k("limit_tolerance"), self.limit_tolerance, 0.0, 0.05, "relative loss");
        c.within(k("deadband"), self.deadband, 0.0, 0.5, "relative loss");
        if self.deadband >= self.warning_loss {
            c.fail(k("deadband"), "less than warning_loss", self.deadband);
        }
        c.within(k("on_delay_s"), self.on_delay_s, 0.0, 3600.0, "s");
        c.within(k("off_delay_s"), self.off_delay_s, 0.0, 3600.0, "s");
        c.within(k("status_deadline_s"), self.status_deadline_s, 0.05, 60.0, "s");
        c.within(k("health_off_delay_s"), self.health_off_delay_s, 0.0, 3600.0, "s");
        c.within(k("startup_grace_s"), self.startup_grace_s, 0.0, 3600.0, "s");
        c.within(k("frames_lost_hold_s"), self.frames_lost_hold_s, 0.0, 86400.0, "s");
    }

    /// Loss limit of a priority, as the bound is compared with it (less the tolerance).
    /// Priority none has no limit (no bound reaches it).
    pub fn limit(&self, priority: Priority) -> f64 {
        let l = match priority {
            Priority::None => return f64::INFINITY,
            Priority::Warning => self.warning_loss,
            Priority::Alarm => self.alarm_loss,
            Priority::Critical => self.critical_loss,
        };
        l - self.limit_tolerance
    }
}
