//! `StiffnessEstimate`: what the estimator knows about the springs, the load and the sensors.

use iceoryx2::prelude::ZeroCopySend;

use crate::codes::wire_enum;
use crate::frame::CHANNELS;

/// Layout version of [`StiffnessEstimate`]. 2: `groups` hold the published combinations
/// (springs the data determine only as a sum) with their members. 3: `modes`, the tracked
/// suspension modes. 4: each mode's predicted frequency, `modes_check` and
/// `detections_set_aside`. 5: `speed_rad_s`. 6: `support_phase_rad`, for the support orbits.
/// 7: `modes_check` names the spring a departure points to (`suspect_*`, `alternative_springs`).
/// 8: the modes check's state `TOO_WEAK` and the health bit `MODES_UNTRACKED`.
pub const STIFFNESS_ESTIMATE_VERSION: u32 = 8;
/// Suspension modes an estimate carries: the six rigid-body modes.
pub const MODES: usize = 6;
/// Springs, order k1x k1y k1z k2x … k4z.
pub const SPRINGS: usize = 12;
/// Most parameter groups an estimate carries.
pub const MAX_GROUPS: usize = 16;

/// Operating phase of the screen as the estimator reads it from the tachometer.
pub mod phase {
    pub const STOPPED: u32 = 0;
    pub const RUN_UP: u32 = 1;
    pub const STEADY: u32 = 2;
    pub const COAST_DOWN: u32 = 3;
    /// Speed neither steady nor clearly ramping (or not enough data yet).
    pub const UNKNOWN: u32 = 4;
}

wire_enum! {
    /// Operating phase of the screen (codes: [`phase`]).
    pub enum OperatingPhase ("operating phase") {
        Stopped = phase::STOPPED => "stopped",
        RunUp = phase::RUN_UP => "run-up",
        Steady = phase::STEADY => "steady",
        CoastDown = phase::COAST_DOWN => "coast-down",
        /// Speed neither steady nor clearly ramping (or not enough data yet).
        Unknown = phase::UNKNOWN => "unknown",
    }
}

/// Why an estimate was published.
pub mod reason {
    pub const PERIODIC: u32 = 0;
    /// A run-up or coast-down just ended.
    pub const END_OF_TRANSIENT: u32 = 1;
    /// The stream ended.
    pub const END_OF_STREAM: u32 = 2;
}

/// Flags of one parameter estimate.
pub mod param_flags {
    /// σ is small enough that the data determine this value.
    pub const IDENTIFIABLE: u32 = 1 << 0;
    /// The spring shares its line of action with others: only the group's sum is identifiable;
    /// `value` is this spring's nominal share of it.
    pub const GROUPED: u32 = 1 << 1;
    /// The value restarted at the last detected change.
    pub const CHANGED: u32 = 1 << 2;
    /// The baseline comparison (`change_vs_baseline`) is valid.
    pub const BASELINE: u32 = 1 << 3;
    /// The current data could not show a change of `estimator.detectable_change_rel` in this
    /// value: it is not IDENTIFIABLE, whatever its σ (the σ says what was known; the data since
    /// cannot tell whether it still holds).
    pub const CHANGE_UNSEEN: u32 = 1 << 4;
    /// The tracked suspension modes contradict the estimates (health::MODES_DISAGREE): not
    /// IDENTIFIABLE, whatever its σ, until the estimates follow the modes again.
    pub const MODES_DISAGREE: u32 = 1 << 5;
    /// A detected change freed this value and the data since do not size it (its σ without
    /// the uncommissioned model term exceeds `estimator.identifiable_sigma_rel`): change
    /// detected, size pending the next run-up or coast-down. Not IDENTIFIABLE.
    pub const SIZE_PENDING: u32 = 1 << 6;
    /// CHANGE_UNSEEN, but the value is sized: σ would make it IDENTIFIABLE, and neither the
    /// modes nor a missing reference stand against it. Its loss then bounds the spring's loss
    /// now from below: a change since would have gone unseen, but a steel spring loses
    /// stiffness and does not regain it. The alarm may raise on its bound, never clear on it.
    pub const LOSS_AT_LEAST: u32 = 1 << 7;
    /// The value is the tracked suspension modes' (CHANGE_UNSEEN: the estimate's data would not
    /// see this value change; the modes disagree with the estimate and their departure points
    /// to this value alone): the estimate moved by the change that explains the departure, σ
    /// that change's with the estimate's. The alarm may raise on its bound, never clear on it (the modes' size fades
    /// as their memory does, the spring's loss does not).
    pub const SIZED_BY_MODES: u32 = 1 << 8;
}

/// Stream-health bits.
pub mod health {
    /// Frames were missing since the last estimate (sequence gap).
    pub const FRAME_GAP: u32 = 1 << 0;
    /// At least one channel is flagged and excluded.
    pub const CHANNEL_FLAGGED: u32 = 1 << 1;
    /// The channels in use no longer determine the six DOF: no spring estimate.
    pub const INSUFFICIENT_CHANNELS: u32 = 1 << 2;
    /// The exciter is off or too slow to carry information.
    pub const NO_EXCITATION: u32 = 1 << 3;
    /// Filters are settling after a gap or restart.
    pub const SETTLING: u32 = 1 << 4;
    /// No baseline loaded: judged against the nominal model only.
    pub const NOT_COMMISSIONED: u32 = 1 << 5;
    /// Frames stopped arriving (set in heartbeats).
    pub const STREAM_STALE: u32 = 1 << 6;
    /// A frame failed validation and was dropped.
    pub const BAD_FRAME: u32 = 1 << 7;
    /// Uncommissioned, and the data have not shown that the screen file's model fits this
    /// plant: σ include the screen file's stated uncertainty.
    pub const MODEL_UNVERIFIED: u32 = 1 << 8;
    /// The tracked modes have moved away from the modes the spring estimate predicts
    /// ([`ModesCheck`]): a change the harmonic has not sized, or an estimate the data do not
    /// determine.
    pub const MODES_DISAGREE: u32 = 1 << 9;
    /// At least one published value is SIZE_PENDING (param_flags): a change was detected that
    /// steady operation does not size; the next run-up or coast-down will.
    pub const SIZE_PENDING: u32 = 1 << 10;
    /// In steady operation the ambient response is too weak to track the suspension modes
    /// (most recent windows identified none, [`modes_check::TOO_WEAK`]): the modes do not
    /// check the spring estimates, so a change the harmonic does not see goes unseen.
    pub const MODES_UNTRACKED: u32 = 1 << 11;
}

/// Fault kinds of a channel.
pub mod channel_fault {
    pub const NONE: u32 = 0;
    /// NaN samples: the sensor or its cable dropped out.
    pub const DROPOUT: u32 = 1;
    /// The output does not move (stuck or dead).
    pub const STUCK: u32 = 2;
    /// Its response leaves the rigid-body motion the other channels imply (gain, bias, drift).
    pub const INCONSISTENT: u32 = 3;

    pub fn name(code: u32) -> &'static str {
        match code {
            NONE => "none",
            DROPOUT => "dropout",
            STUCK => "stuck",
            INCONSISTENT => "inconsistent",
            _ => "unknown",
        }
    }
}

/// One estimated quantity with its 1σ uncertainty.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ParamEstimate {
    pub value: f64,
    pub sigma: f64,
    pub nominal: f64,
    /// Start of the data this value rests on, s of stream time (its end is the estimate's
    /// `window_end_s`).
    pub window_start_s: f64,
    /// Change against the commissioning baseline, relative ((value − baseline) / baseline),
    /// valid when `flags` has BASELINE.
    pub change_vs_baseline: f64,
    pub change_sigma: f64,
    pub flags: u32,
    /// Index into `groups` of the parameter this value comes from.
    pub group: u32,
}

impl ParamEstimate {
    pub fn identifiable(&self) -> bool {
        self.flags & param_flags::IDENTIFIABLE != 0
    }

    /// Whether the loss is only a lower bound of the loss now (param_flags::LOSS_AT_LEAST).
    pub fn loss_at_least(&self) -> bool {
        self.flags & param_flags::LOSS_AT_LEAST != 0
    }

    /// Whether the value is the tracked modes' (param_flags::SIZED_BY_MODES).
    pub fn sized_by_modes(&self) -> bool {
        self.flags & param_flags::SIZED_BY_MODES != 0
    }

    /// Whether a verdict may rest on the value: IDENTIFIABLE both ways, LOSS_AT_LEAST and
    /// SIZED_BY_MODES upward.
    pub fn judged(&self) -> bool {
        self.identifiable() || self.loss_at_least() || self.sized_by_modes()
    }

    /// Whether `change_vs_baseline` is valid (the estimator runs commissioned).
    pub fn has_baseline(&self) -> bool {
        self.flags & param_flags::BASELINE != 0
    }

    /// Relative loss: against the commissioning baseline when there is one, −change; else
    /// (k0 − k)/k0 against nominal.
    pub fn loss(&self) -> f64 {
        if self.has_baseline() {
            -self.change_vs_baseline
        } else if self.nominal > 0.0 {
            (self.nominal - self.value) / self.nominal
        } else {
            0.0
        }
    }

    /// σ of the relative loss.
    pub fn loss_sigma(&self) -> f64 {
        if self.has_baseline() {
            self.change_sigma
        } else if self.nominal > 0.0 {
            self.sigma / self.nominal
        } else {
            f64::INFINITY
        }
    }
}

/// Flags of one tracked mode.
pub mod mode_flags {
    /// Found in the latest window: the values are valid.
    pub const IDENTIFIED: u32 = 1 << 0;
    /// Not tracked at all: the screen file damps this mode too heavily for its ambient response
    /// to carry a frequency (`estimator.modal.max_damping`), puts it above 0.35× the modal
    /// rate (`estimator.modal.rate_hz`), or tracking is off.
    pub const NOT_TRACKED: u32 = 1 << 1;
    /// The window straddles a detected change (a load step, a break): its values mix two
    /// states, and the frequency's σ counts how far apart the estimate puts them.
    pub const MIXED_STATES: u32 = 1 << 2;
}

/// One suspension mode tracked from the ambient response in steady operation, with 1σ.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ModeEstimate {
    pub freq_hz: f64,
    pub sigma_freq_hz: f64,
    pub damping_ratio: f64,
    pub sigma_damping: f64,
    /// How well the identified shape agrees with the model's mode (MAC, 0–1).
    pub mac: f64,
    /// The window the values rest on: its end and its length, s.
    pub window_end_s: f64,
    pub window_s: f64,
    /// The screen file's frequency of this mode (nominal stiffness and mass), Hz.
    pub nominal_freq_hz: f64,
    /// The frequency the current spring estimate predicts (the calibrated model at the estimated
    /// stiffnesses and mass), Hz; 0 before the first window.
    pub predicted_freq_hz: f64,
    pub flags: u32,
    pub _pad: u32,
}

/// [`ModesCheck`] states.
pub mod modes_check {
    /// Modes not tracked, or no window yet.
    pub const OFF: u32 = 0;
    /// Learning each mode's offset against the model.
    pub const LEARNING: u32 = 1;
    /// The tracked modes agree with those the estimate predicts.
    pub const AGREES: u32 = 2;
    /// They do not: the statistic is above its threshold.
    pub const DISAGREES: u32 = 3;
    /// The ambient response is too weak to track the modes: fewer than half of the recent
    /// windows identified any (no feed on the deck, or too little). The check neither learns
    /// nor checks. A standing disagreement is not overridden: nothing has answered it.
    pub const TOO_WEAK: u32 = 4;
}

/// The tracked modes against the modes the spring estimate predicts (estimator/README.md
/// "Suspension modes").
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ModesCheck {
    /// χ² of the recent mean departure of the modes from the prediction, over `modes` modes.
    pub statistic: f64,
    pub threshold: f64,
    /// Windows in the mean since the estimate last changed.
    pub windows: f64,
    /// A [`modes_check`] state.
    pub state: u32,
    pub modes: u32,
    /// While the check disagrees: the one spring group whose change alone explains the
    /// departure best (bitmask of its springs, bit = spring index; 0: none does, or the check
    /// agrees), …
    pub suspect_springs: u32,
    /// … and the springs of every other group that explains it about as well (the modes cannot
    /// tell them from the suspect: on a screen symmetric left to right, its mirror).
    pub alternative_springs: u32,
    /// The suspect group's change that explains the departure, relative (−0.1: 10 % softer),
    /// and its σ: the modes' word, not the estimate's.
    pub suspect_change: f64,
    pub suspect_sigma: f64,
}

impl ModeEstimate {
    pub fn identified(&self) -> bool {
        self.flags & mode_flags::IDENTIFIED != 0
    }

    pub fn tracked(&self) -> bool {
        self.flags & mode_flags::NOT_TRACKED == 0
    }
}

/// One accelerometer channel as the estimator sees it.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ChannelStatus {
    /// A [`channel_fault`] code; NONE = in use.
    pub fault: u32,
    pub _pad: u32,
    /// When the current fault was first seen, s of stream time.
    pub since_s: f64,
    /// The detection statistic when flagged (σ units).
    pub statistic: f64,
}

/// What the estimator publishes.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("springwatch::StiffnessEstimate")]
pub struct StiffnessEstimate {
    pub version: u32,
    /// A [`reason`] code.
    pub reason: u32,
    pub seq: u64,
    /// Stream time of the newest data seen, s.
    pub t_s: f64,
    /// End of the data window the values rest on, s.
    pub window_end_s: f64,
    /// A [`phase`] code.
    pub phase: u32,
    /// [`health`] bits.
    pub health: u32,
    /// Per spring; a grouped spring carries its nominal share of the group.
    pub springs: [ParamEstimate; SPRINGS],
    /// The identified parameters: one per group of springs that share a line of action.
    pub groups: [ParamEstimate; MAX_GROUPS],
    /// Bitmask of the springs (bit = spring index) in each group.
    pub group_members: [u32; MAX_GROUPS],
    pub n_groups: u32,
    pub _pad: u32,
    /// Total mass (box + material), kg.
    pub mass_kg: ParamEstimate,
    /// Material on the deck, kg (total − nominal box mass; nominal 0).
    pub load_mass_kg: ParamEstimate,
    /// Exciter speed from the tachometer over the newest frame, rad/s.
    pub speed_rad_s: f64,
    pub channels: [ChannelStatus; CHANNELS],
    /// Displacement amplitude at the exciter harmonic of each channel, m (steady only; 0 else).
    pub support_amplitude_m: [f64; CHANNELS],
    /// Phase of each channel's displacement at the exciter harmonic, rad, in MODEL.md's
    /// convention d(t) = amplitude · sin(ψ + phase), ψ the exciter phase from the tachometer
    /// (steady only; 0 else). Only the differences between channels are physical: the
    /// tachometer's own phase offset shifts every channel alike. With the amplitudes, the
    /// support orbits (x–y, z–y) follow.
    pub support_phase_rad: [f64; CHANNELS],
    /// The suspension modes, lowest nominal frequency first (all unidentified while modes are
    /// not tracked: before a full window of steady operation, or with tracking off).
    pub modes: [ModeEstimate; MODES],
    pub modes_check: ModesCheck,
    pub frames_received: u64,
    /// Frames missing by sequence number since the start.
    pub frames_lost: u64,
    /// Detected parameter changes since the start.
    pub changes: u64,
    /// Detections since the start that did not persist (an impulse such as a large lump landing
    /// on the deck): their data were set aside, and nothing was reset.
    pub detections_set_aside: u64,
    /// The newest frame that went into this estimate: its seq, publish and receive times.
    pub last_frame_seq: u64,
    pub input_publish_ns: u64,
    pub input_receive_ns: u64,
    /// CPU time the estimator spent on that frame, ns.
    pub processing_ns: u64,
    /// CLOCK_MONOTONIC at send, ns.
    pub publish_ns: u64,
}

impl StiffnessEstimate {
    pub fn zeroed() -> StiffnessEstimate {
        StiffnessEstimate {
            version: STIFFNESS_ESTIMATE_VERSION,
            reason: 0,
            seq: 0,
            t_s: 0.0,
            window_end_s: 0.0,
            phase: phase::UNKNOWN,
            health: 0,
            springs: [ParamEstimate::default(); SPRINGS],
            groups: [ParamEstimate::default(); MAX_GROUPS],
            group_members: [0; MAX_GROUPS],
            n_groups: 0,
            _pad: 0,
            mass_kg: ParamEstimate::default(),
            load_mass_kg: ParamEstimate::default(),
            speed_rad_s: 0.0,
            channels: [ChannelStatus::default(); CHANNELS],
            support_amplitude_m: [0.0; CHANNELS],
            support_phase_rad: [0.0; CHANNELS],
            modes: [ModeEstimate::default(); MODES],
            modes_check: ModesCheck::default(),
            frames_received: 0,
            frames_lost: 0,
            changes: 0,
            detections_set_aside: 0,
            last_frame_seq: 0,
            input_publish_ns: 0,
            input_receive_ns: 0,
            processing_ns: 0,
            publish_ns: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_round_trip_and_an_unknown_code_is_an_error() {
        for &p in OperatingPhase::ALL {
            assert_eq!(OperatingPhase::try_from(u32::from(p)), Ok(p));
        }
        let e = OperatingPhase::try_from(5).expect_err("5 is no phase");
        assert_eq!(e.to_string(), "unknown operating phase code 5");
        let names: Vec<&str> = OperatingPhase::ALL.iter().map(|p| p.as_str()).collect();
        assert_eq!(names, ["stopped", "run-up", "steady", "coast-down", "unknown"]);
    }
}
