//! Why commissioning refuses data: one variant per reason, with the data it names. `Display`
//! gives the message the operator reads (the CLI prints it after "commissioning refused: ").

use std::fmt;

use springwatch_model::ChannelId;

/// The data cannot determine the baseline.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// A channel dropped out or is stuck: commissioning needs all twelve healthy.
    UnhealthyChannels(Vec<ChannelTrouble>),
    NoFrames,
    BadFrames {
        bad: u64,
        total: u64,
    },
    TooShort {
        duration_s: f64,
        min_duration_s: f64,
        min_steady_s: f64,
    },
    /// No run-up or coast-down through the needed speed range.
    NoTransient {
        /// The transients seen, none of which swept far enough.
        seen: Option<PartialTransients>,
        /// The range a transient must sweep, % of rated speed.
        needed_low_pct: f64,
        needed_high_pct: f64,
    },
    TooLittleSteady {
        steady_s: f64,
        min_steady_s: f64,
    },
    /// No sensor calibration fits: most likely a channel changed during the recording.
    NoCalibration {
        cause: NoCalibration,
        /// Channels the online estimator's fault monitor flags on the same data, and from when.
        flagged_online: Vec<FlaggedChannel>,
    },
    /// Channels that do not follow the rigid-body motion of the others, or whose gain is out of
    /// bounds (one channel; several out of bounds is [`Refusal::NoCalibration`]).
    InconsistentChannels(Vec<ChannelMisfit>),
    /// What the estimator needs was not determined by the data.
    Undetermined(Vec<Undetermined>),
    NoSteadyEstimate,
}

/// A raw-data trouble of one channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ChannelTrouble {
    DroppedOut {
        channel: usize,
        nan_samples: u64,
        first_s: f64,
    },
    Stuck {
        channel: usize,
        frames: u64,
        first_s: f64,
    },
}

/// Transients seen that did not sweep the needed range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PartialTransients {
    pub count: usize,
    pub lowest_pct: f64,
    pub highest_pct: f64,
}

/// Why no calibration fits.
#[derive(Debug, Clone, PartialEq)]
pub enum NoCalibration {
    /// Several channels' gains beyond their bounds; `suspects` depart most from the others with
    /// the nominal calibration (`residual_ratio` × the median channel's residual).
    GainsOutOfBounds {
        channels: usize,
        suspects: Vec<usize>,
        residual_ratio: f64,
    },
    NotConverged {
        iterations: u32,
    },
}

/// A channel the online estimator flagged, from `from_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlaggedChannel {
    pub channel: usize,
    pub from_s: f64,
}

/// A channel that does not fit the calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ChannelMisfit {
    NotRigid {
        channel: usize,
        residual_ratio: f64,
    },
    GainOutOfBounds {
        channel: usize,
        gain: f64,
        tolerance_pct: f64,
    },
}

/// A needed quantity the data did not determine (its name as the report prints it).
#[derive(Debug, Clone, PartialEq)]
pub struct Undetermined {
    pub name: String,
    pub sigma: f64,
    pub prior_sigma: f64,
}

/// "1y", or "#12" for an index no channel has.
pub(crate) fn channel_name(c: usize) -> String {
    ChannelId::from_index(c)
        .map(|c| c.to_string())
        .unwrap_or_else(|| format!("#{c}"))
}

fn join<T>(items: &[T], sep: &str, f: impl Fn(&T) -> String) -> String {
    items.iter().map(f).collect::<Vec<_>>().join(sep)
}

impl fmt::Display for ChannelTrouble {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ChannelTrouble::DroppedOut {
                channel,
                nan_samples,
                first_s,
            } => write!(
                f,
                "channel {} dropped out ({nan_samples} NaN samples, first at {first_s:.1} s)",
                channel_name(channel)
            ),
            ChannelTrouble::Stuck {
                channel,
                frames,
                first_s,
            } => write!(
                f,
                "channel {} is stuck or dead (flat in {frames} frames, first at {first_s:.1} s)",
                channel_name(channel)
            ),
        }
    }
}

impl fmt::Display for ChannelMisfit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ChannelMisfit::NotRigid {
                channel,
                residual_ratio,
            } => write!(
                f,
                "channel {} does not follow the rigid-body motion of the others (residual {residual_ratio:.1}× the median channel's): dead, loose or wrongly wired?",
                channel_name(channel)
            ),
            ChannelMisfit::GainOutOfBounds {
                channel,
                gain,
                tolerance_pct,
            } => write!(
                f,
                "channel {}'s gain came out {gain:.3} against the rigid-body motion of the others, outside ±{tolerance_pct:.0} %: check the sensor",
                channel_name(channel)
            ),
        }
    }
}

/// How a refusal for want of any consistent sensor calibration begins.
const NO_CALIBRATION: &str = "no sensor calibration fits the data";

impl fmt::Display for NoCalibration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NoCalibration::GainsOutOfBounds {
                channels,
                suspects,
                residual_ratio,
            } => write!(
                f,
                "{NO_CALIBRATION} ({channels} channels' gains came out beyond their bounds); with the nominal calibration channel {} depart(s) most from the rigid-body motion of the others (residual {residual_ratio:.1}× the median channel's): check them, and whether one changed during the recording",
                join(suspects, ", ", |&c| channel_name(c))
            ),
            NoCalibration::NotConverged { iterations } => write!(
                f,
                "{NO_CALIBRATION}: the joint fit did not converge in {iterations} iterations (the data do not fit a rigid body on springs with these sensors)"
            ),
        }
    }
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refusal::UnhealthyChannels(troubles) => write!(
                f,
                "{}; commissioning needs all twelve channels healthy (repair or replace the sensor, then record again)",
                join(troubles, "; ", |t| t.to_string())
            ),
            Refusal::NoFrames => write!(f, "no frames"),
            Refusal::BadFrames { bad, total } => write!(f, "{bad} of {total} frames failed validation"),
            Refusal::TooShort {
                duration_s,
                min_duration_s,
                min_steady_s,
            } => write!(
                f,
                "too short: {duration_s:.1} s of data, at least {min_duration_s:.0} s are needed (a run-up or coast-down and {min_steady_s:.0} s of steady operation)"
            ),
            Refusal::NoTransient {
                seen,
                needed_low_pct,
                needed_high_pct,
            } => {
                let seen = match seen {
                    None => "none".to_string(),
                    Some(p) => format!(
                        "{} partial, {:.0}–{:.0} % of rated",
                        p.count, p.lowest_pct, p.highest_pct
                    ),
                };
                write!(
                    f,
                    "no run-up or coast-down in the data (seen: {seen}): a transient through {needed_low_pct:.0}–{needed_high_pct:.0} % of rated speed is needed to separate stiffness, damping and inertia, and to calibrate the sensors over many frequencies"
                )
            }
            Refusal::TooLittleSteady { steady_s, min_steady_s } => write!(
                f,
                "only {steady_s:.1} s of steady operation at rated speed, at least {min_steady_s:.0} s are needed"
            ),
            Refusal::NoCalibration { cause, flagged_online } => {
                write!(f, "{cause}")?;
                if !flagged_online.is_empty() {
                    write!(
                        f,
                        "; the online estimator flags channel {} as faulty on these data",
                        join(flagged_online, ", ", |c| format!(
                            "{} (from {:.1} s)",
                            channel_name(c.channel),
                            c.from_s
                        ))
                    )?;
                }
                Ok(())
            }
            Refusal::InconsistentChannels(misfits) => write!(f, "{}", join(misfits, "; ", |m| m.to_string())),
            Refusal::Undetermined(quantities) => write!(
                f,
                "the data did not determine {}: record a longer healthy period with a full run-up or coast-down",
                join(quantities, ", ", |d| format!(
                    "{} (σ {:.3} of prior {:.3})",
                    d.name, d.sigma, d.prior_sigma
                ))
            ),
            Refusal::NoSteadyEstimate => {
                write!(
                    f,
                    "the commissioned estimator published no steady estimate over the data"
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The messages read exactly as commissioning's refusals always have (the CLI prints them,
    /// operators and tests read them).
    #[test]
    fn refusal_messages_keep_their_text() {
        let cases = [
            (
                Refusal::UnhealthyChannels(vec![
                    ChannelTrouble::DroppedOut {
                        channel: 0,
                        nan_samples: 12,
                        first_s: 3.26,
                    },
                    ChannelTrouble::Stuck {
                        channel: 4,
                        frames: 7,
                        first_s: 0.0,
                    },
                ]),
                "channel 1x dropped out (12 NaN samples, first at 3.3 s); channel 2y is stuck or dead (flat in 7 frames, first at 0.0 s); commissioning needs all twelve channels healthy (repair or replace the sensor, then record again)",
            ),
            (
                Refusal::TooShort {
                    duration_s: 20.04,
                    min_duration_s: 60.0,
                    min_steady_s: 30.0,
                },
                "too short: 20.0 s of data, at least 60 s are needed (a run-up or coast-down and 30 s of steady operation)",
            ),
            (
                Refusal::NoTransient {
                    seen: Some(PartialTransients {
                        count: 2,
                        lowest_pct: 55.4,
                        highest_pct: 100.2,
                    }),
                    needed_low_pct: 40.0,
                    needed_high_pct: 90.0,
                },
                "no run-up or coast-down in the data (seen: 2 partial, 55–100 % of rated): a transient through 40–90 % of rated speed is needed to separate stiffness, damping and inertia, and to calibrate the sensors over many frequencies",
            ),
            (
                Refusal::NoCalibration {
                    cause: NoCalibration::GainsOutOfBounds {
                        channels: 3,
                        suspects: vec![0, 9],
                        residual_ratio: 2.345,
                    },
                    flagged_online: vec![FlaggedChannel {
                        channel: 9,
                        from_s: 20.56,
                    }],
                },
                "no sensor calibration fits the data (3 channels' gains came out beyond their bounds); with the nominal calibration channel 1x, 4x depart(s) most from the rigid-body motion of the others (residual 2.3× the median channel's): check them, and whether one changed during the recording; the online estimator flags channel 4x (from 20.6 s) as faulty on these data",
            ),
            (
                Refusal::NoCalibration {
                    cause: NoCalibration::NotConverged { iterations: 20 },
                    flagged_online: Vec::new(),
                },
                "no sensor calibration fits the data: the joint fit did not converge in 20 iterations (the data do not fit a rigid body on springs with these sensors)",
            ),
            (
                Refusal::Undetermined(vec![Undetermined {
                    name: "force factor".into(),
                    sigma: 0.01234,
                    prior_sigma: 0.02,
                }]),
                "the data did not determine force factor (σ 0.012 of prior 0.020): record a longer healthy period with a full run-up or coast-down",
            ),
        ];
        for (refusal, text) in cases {
            assert_eq!(refusal.to_string(), text);
        }
    }
}
