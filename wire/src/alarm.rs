//! `AlarmEvent` (every state change of an alarm) and the operator command service types.
//!
//! The messages carry `u32` codes (the modules [`state`], [`priority`], [`kind`], [`action`]);
//! Rust code works with the enums [`AlarmState`], [`Priority`], [`AlarmKind`] and
//! [`OperatorAction`], converted once where a message is read (`TryFrom<u32>`, an unknown code
//! is an error) or written (`u32::from`).

use iceoryx2::prelude::ZeroCopySend;

use crate::codes::wire_enum;

/// 2: `flags` (active, acknowledged) where 1 had padding.
pub const ALARM_EVENT_VERSION: u32 = 2;
/// 2: a request id in the command, echoed in the reply.
pub const OPERATOR_COMMAND_VERSION: u32 = 2;

/// [`AlarmEvent::flags`] bits: the condition is active after this event, and acknowledged.
pub mod flags {
    pub const ACTIVE: u32 = 1;
    pub const ACKNOWLEDGED: u32 = 2;
}

/// Bytes of a fixed-size text field (UTF-8, NUL-padded).
pub const NAME_LEN: usize = 32;
pub const TEXT_LEN: usize = 160;

/// ISA-18.2 alarm states.
pub mod state {
    /// Inactive and acknowledged.
    pub const NORMAL: u32 = 0;
    /// Active, not yet acknowledged.
    pub const UNACKNOWLEDGED: u32 = 1;
    /// Active and acknowledged.
    pub const ACKNOWLEDGED: u32 = 2;
    /// Returned to normal before it was acknowledged.
    pub const RETURNED_UNACKNOWLEDGED: u32 = 3;
    /// Hidden by an operator until an expiry.
    pub const SHELVED: u32 = 4;
    /// Suppressed by design (run-up, coast-down, stopped, or the data it depends on are bad).
    pub const SUPPRESSED: u32 = 5;
    /// Taken out of service by an operator.
    pub const OUT_OF_SERVICE: u32 = 6;
}

/// Alarm priorities.
pub mod priority {
    pub const NONE: u32 = 0;
    pub const WARNING: u32 = 1;
    pub const ALARM: u32 = 2;
    pub const CRITICAL: u32 = 3;
}

/// What an alarm is about.
pub mod kind {
    /// A spring's stiffness loss.
    pub const SPRING: u32 = 0;
    /// Stream, process or sensor health.
    pub const HEALTH: u32 = 1;
    /// Information for the crew (not commissioned, …), no action required.
    pub const NOTICE: u32 = 2;
}

/// Operator actions (command codes, and the cause of an event).
pub mod action {
    /// The condition changed (no operator).
    pub const CONDITION: u32 = 0;
    pub const ACK: u32 = 1;
    pub const SHELVE: u32 = 2;
    pub const UNSHELVE: u32 = 3;
    /// A shelve ran out.
    pub const SHELVE_EXPIRED: u32 = 4;
    pub const SUPPRESS: u32 = 5;
    pub const UNSUPPRESS: u32 = 6;
    pub const OUT_OF_SERVICE: u32 = 7;
    pub const IN_SERVICE: u32 = 8;
}

wire_enum! {
    /// ISA-18.2 alarm state (codes: [`state`]).
    pub enum AlarmState ("alarm state") {
        /// Inactive and acknowledged.
        Normal = state::NORMAL => "normal",
        /// Active, not yet acknowledged.
        Unacknowledged = state::UNACKNOWLEDGED => "unacknowledged",
        /// Active and acknowledged.
        Acknowledged = state::ACKNOWLEDGED => "acknowledged",
        /// Returned to normal before it was acknowledged.
        ReturnedUnacknowledged = state::RETURNED_UNACKNOWLEDGED => "returned-to-normal-unacknowledged",
        /// Hidden by an operator until an expiry.
        Shelved = state::SHELVED => "shelved",
        /// Suppressed by design (run-up, coast-down, stopped, or the data it depends on are bad).
        Suppressed = state::SUPPRESSED => "suppressed",
        /// Taken out of service by an operator.
        OutOfService = state::OUT_OF_SERVICE => "out-of-service",
    }
}

wire_enum! {
    /// Alarm priority, lowest first (codes: [`priority`]); `None` is an inactive alarm or a
    /// notice.
    pub enum Priority ("priority") {
        None = priority::NONE => "none",
        Warning = priority::WARNING => "warning",
        Alarm = priority::ALARM => "alarm",
        Critical = priority::CRITICAL => "critical",
    }
}

wire_enum! {
    /// What an alarm is about (codes: [`kind`]).
    pub enum AlarmKind ("alarm kind") {
        /// A spring's stiffness loss.
        Spring = kind::SPRING => "spring",
        /// Stream, process or sensor health.
        Health = kind::HEALTH => "health",
        /// Information for the crew (not commissioned, …), no action required.
        Notice = kind::NOTICE => "notice",
    }
}

wire_enum! {
    /// What caused an alarm event: the condition, or an operator's (or a shelf's) action
    /// (codes: [`action`]). An operator command carries one of `Ack`, `Shelve`, `Unshelve`,
    /// `OutOfService`, `InService`.
    pub enum OperatorAction ("action") {
        /// The condition changed (no operator).
        Condition = action::CONDITION => "condition",
        Ack = action::ACK => "ack",
        Shelve = action::SHELVE => "shelve",
        Unshelve = action::UNSHELVE => "unshelve",
        /// A shelve ran out.
        ShelveExpired = action::SHELVE_EXPIRED => "shelve-expired",
        Suppress = action::SUPPRESS => "suppress",
        Unsuppress = action::UNSUPPRESS => "unsuppress",
        OutOfService = action::OUT_OF_SERVICE => "out-of-service",
        InService = action::IN_SERVICE => "in-service",
    }
}

/// Writes `s` into a fixed NUL-padded field (cut at a character boundary if too long).
pub fn put_str<const N: usize>(field: &mut [u8; N], s: &str) {
    *field = [0; N];
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    field[..end].copy_from_slice(&s.as_bytes()[..end]);
}

/// Longest duration an operator command may carry (a shelve), s: a year. The CLI refuses more,
/// and so does the alarm process (a command is wire input).
pub const MAX_COMMAND_DURATION_S: f64 = 366.0 * 86_400.0;

/// Reads a fixed NUL-padded field (invalid UTF-8 is replaced, never a panic).
pub fn get_str<const N: usize>(field: &[u8; N]) -> String {
    let end = field.iter().position(|&b| b == 0).unwrap_or(N);
    String::from_utf8_lossy(&field[..end]).into_owned()
}

/// One change of one alarm.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("springwatch::AlarmEvent")]
pub struct AlarmEvent {
    pub version: u32,
    /// [`kind`] code.
    pub kind: u32,
    /// Journal sequence number: every event once, across restarts.
    pub seq: u64,
    /// [`state`] codes.
    pub state: u32,
    pub previous_state: u32,
    /// [`priority`] code (for a spring: the band its loss − 2σ is in).
    pub priority: u32,
    /// [`action`] that caused it.
    pub action: u32,
    /// "k1y", "k1x+k2x", "sensor:2y", "stream", "process:estimator", …
    pub source: [u8; NAME_LEN],
    /// Who acted (operator actions).
    pub operator: [u8; NAME_LEN],
    pub message: [u8; TEXT_LEN],
    /// Estimated stiffness loss (k0 − k)/k0, its σ, and loss − 2σ (springs).
    pub loss: f64,
    pub loss_sigma: f64,
    pub loss_bound: f64,
    /// When the condition first crossed its limit: stream time, s, and wall clock, Unix ms.
    pub first_crossed_s: f64,
    pub first_crossed_unix_ms: u64,
    /// When this event happened: stream time, s, and wall clock, Unix ms.
    pub t_s: f64,
    pub unix_ms: u64,
    /// Shelved until (Unix ms), while shelved.
    pub shelved_until_unix_ms: u64,
    /// The model-free opinion (support amplitude pattern) at the time, and whether it agrees.
    pub opinion: [u8; NAME_LEN],
    pub opinion_agrees: u32,
    /// [`flags`] bits.
    pub flags: u32,
    /// The estimate this decision used: its seq and publish time, and when it was received.
    pub input_seq: u64,
    pub input_publish_ns: u64,
    pub input_receive_ns: u64,
    /// Time the alarm process spent on that input, ns.
    pub processing_ns: u64,
    /// CLOCK_MONOTONIC at send, ns.
    pub publish_ns: u64,
}

impl AlarmEvent {
    pub fn zeroed() -> AlarmEvent {
        AlarmEvent {
            version: ALARM_EVENT_VERSION,
            kind: 0,
            seq: 0,
            state: 0,
            previous_state: 0,
            priority: 0,
            action: 0,
            source: [0; NAME_LEN],
            operator: [0; NAME_LEN],
            message: [0; TEXT_LEN],
            loss: 0.0,
            loss_sigma: 0.0,
            loss_bound: 0.0,
            first_crossed_s: 0.0,
            first_crossed_unix_ms: 0,
            t_s: 0.0,
            unix_ms: 0,
            shelved_until_unix_ms: 0,
            opinion: [0; NAME_LEN],
            opinion_agrees: 0,
            flags: 0,
            input_seq: 0,
            input_publish_ns: 0,
            input_receive_ns: 0,
            processing_ns: 0,
            publish_ns: 0,
        }
    }
}

/// An operator command to the alarm process (request).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("springwatch::OperatorCommand")]
pub struct OperatorCommand {
    pub version: u32,
    /// [`action`] code: ACK, SHELVE, UNSHELVE, OUT_OF_SERVICE, IN_SERVICE.
    pub action: u32,
    pub source: [u8; NAME_LEN],
    pub operator: [u8; NAME_LEN],
    /// Shelve duration, s.
    pub duration_s: f64,
    pub issued_unix_ms: u64,
    /// Chosen by the sender, the same in every resend of one request and never 0: the alarm
    /// process applies a request once and answers its resends alike.
    pub request_id: u64,
    pub reason: [u8; 64],
}

/// The alarm process's answer.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("springwatch::CommandReply")]
pub struct CommandReply {
    pub version: u32,
    /// 1 if done.
    pub ok: u32,
    /// The alarm's state afterwards.
    pub state: u32,
    pub _pad: u32,
    /// The request's id.
    pub request_id: u64,
    pub message: [u8; TEXT_LEN],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_code_round_trips_and_keeps_its_old_name() {
        for &s in AlarmState::ALL {
            assert_eq!(AlarmState::try_from(u32::from(s)), Ok(s));
            assert_eq!(s.to_string().parse::<AlarmState>(), Ok(s));
        }
        for &p in Priority::ALL {
            assert_eq!(Priority::try_from(u32::from(p)), Ok(p));
        }
        for &a in OperatorAction::ALL {
            assert_eq!(OperatorAction::try_from(u32::from(a)), Ok(a));
        }
        for &k in AlarmKind::ALL {
            assert_eq!(AlarmKind::try_from(u32::from(k)), Ok(k));
        }
        assert_eq!(AlarmKind::Notice.as_str(), "notice");
        // The names the journal and the CLI have always used.
        let names = |all: &[&str]| all.join(" ");
        assert_eq!(
            names(&AlarmState::ALL.iter().map(|s| s.as_str()).collect::<Vec<_>>()),
            "normal unacknowledged acknowledged returned-to-normal-unacknowledged shelved suppressed out-of-service"
        );
        assert_eq!(
            names(&Priority::ALL.iter().map(|p| p.as_str()).collect::<Vec<_>>()),
            "none warning alarm critical"
        );
        assert_eq!(
            names(&OperatorAction::ALL.iter().map(|a| a.as_str()).collect::<Vec<_>>()),
            "condition ack shelve unshelve shelve-expired suppress unsuppress out-of-service in-service"
        );
        assert!(Priority::None < Priority::Warning && Priority::Alarm < Priority::Critical);
    }

    #[test]
    fn an_unknown_code_is_an_error_naming_it() {
        let e = AlarmState::try_from(7).expect_err("7 is no state");
        assert_eq!(
            e,
            crate::codes::UnknownCode {
                what: "alarm state",
                code: 7
            }
        );
        assert_eq!(e.to_string(), "unknown alarm state code 7");
        assert_eq!(
            Priority::try_from(4).map_err(|e| e.to_string()),
            Err("unknown priority code 4".to_string())
        );
        assert_eq!(
            OperatorAction::try_from(99).map_err(|e| e.to_string()),
            Err("unknown action code 99".to_string())
        );
        assert_eq!(
            AlarmKind::try_from(3).map_err(|e| e.to_string()),
            Err("unknown alarm kind code 3".to_string())
        );
        let e = "sleeping".parse::<AlarmState>().expect_err("no such state");
        assert!(
            e.to_string().contains("`sleeping`") && e.to_string().contains("shelved"),
            "{e}"
        );
    }

    #[test]
    fn names_are_padded_like_strings_and_serde_uses_them() {
        assert_eq!(format!("[{:<9}]", Priority::Warning), "[warning  ]");
        assert_eq!(
            serde_json::to_string(&AlarmState::ReturnedUnacknowledged)
                .ok()
                .as_deref(),
            Some("\"returned-to-normal-unacknowledged\"")
        );
        assert_eq!(
            serde_json::from_str::<OperatorAction>("\"shelve-expired\"").ok(),
            Some(OperatorAction::ShelveExpired)
        );
        assert!(serde_json::from_str::<AlarmKind>("\"gossip\"").is_err());
        assert!(AlarmState::Normal == "normal" && AlarmState::Shelved != "normal");
    }
}
