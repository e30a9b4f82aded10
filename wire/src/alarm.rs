//! `AlarmEvent` (every state change of an alarm) and the operator command service types.

use iceoryx2::prelude::ZeroCopySend;

pub const ALARM_EVENT_VERSION: u32 = 1;
pub const OPERATOR_COMMAND_VERSION: u32 = 1;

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

    pub fn name(code: u32) -> &'static str {
        match code {
            NORMAL => "normal",
            UNACKNOWLEDGED => "unacknowledged",
            ACKNOWLEDGED => "acknowledged",
            RETURNED_UNACKNOWLEDGED => "returned-to-normal-unacknowledged",
            SHELVED => "shelved",
            SUPPRESSED => "suppressed",
            OUT_OF_SERVICE => "out-of-service",
            _ => "unknown",
        }
    }
}

/// Alarm priorities.
pub mod priority {
    pub const NONE: u32 = 0;
    pub const WARNING: u32 = 1;
    pub const ALARM: u32 = 2;
    pub const CRITICAL: u32 = 3;

    pub fn name(code: u32) -> &'static str {
        match code {
            WARNING => "warning",
            ALARM => "alarm",
            CRITICAL => "critical",
            _ => "none",
        }
    }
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

    pub fn name(code: u32) -> &'static str {
        match code {
            CONDITION => "condition",
            ACK => "ack",
            SHELVE => "shelve",
            UNSHELVE => "unshelve",
            SHELVE_EXPIRED => "shelve-expired",
            SUPPRESS => "suppress",
            UNSUPPRESS => "unsuppress",
            OUT_OF_SERVICE => "out-of-service",
            IN_SERVICE => "in-service",
            _ => "unknown",
        }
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
    pub _pad: u32,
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
            _pad: 0,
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
    pub message: [u8; TEXT_LEN],
}
