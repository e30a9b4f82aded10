//! Commissioning: learns, from a healthy period with at least one run-up or coast-down, what the
//! nominal model misses on this plant (estimator/README.md "Commissioning").
//!
//! The unknowns, all at once, in one joint fit:
//! - per support, the 3×3 correction E of the accelerometer triad (36 numbers: gains and
//!   misalignment), from rigid-body consistency: twelve channels must show one rigid motion,
//!   (I − G·G⁺)·E·a = 0 at every instant (MODEL.md "Sensor faults are not spring faults"). This
//!   is linear in E and, over a run-up's many frequencies, determines everything except the
//!   corrections that map rigid motions onto rigid motions (on the paper's screen: a common gain
//!   of the four y channels, and one of the eight x and z channels);
//! - the exciter force factor and the tach phase offset, Rayleigh alpha, the damping of each spring
//!   group, Jx, Jy, Jz and the stiffness of each group, from the equation of motion
//!   M·q̈ + C·q̇ + K·q = F on the band-limited signals, with q = G⁺·E·a. The corrections rigid
//!   consistency leaves open are fixed here: the y and the x equations share the mass.
//!
//! The mass is held at the screen file's value: the data cannot tell a heavier screen from a
//! weaker force and softer springs (everything scales together), and the estimator judges
//! changes relative to the baseline anyway.
//!
//! The fit is Gauss–Newton on the sum of the kinematic residual (weighted by its noise level)
//! and the dynamic one (instrumental variables from the nominal model's response to the measured
//! tach, as the estimator does online: the ambient forcing is in both the regressors and the
//! equation error), with every parameter given its stated prior (the screen file's
//! `[uncertainty]`). What the data leave open stays at the prior and is reported as not
//! determined; when what the estimator needs is not determined, commissioning refuses.

mod baseline_file;
mod collect;
mod equations;
mod parameters;
mod refusal;
mod report;
mod solve;

use springwatch_model::{CHANNELS, ScreenModel, ScreenParams};
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::{OperatingPhase, ParamEstimate, StiffnessEstimate, channel_fault, health};

pub use collect::{Collector, Transient};
pub use parameters::{Parameter, ParameterIndex};
pub use refusal::{
    ChannelMisfit, ChannelTrouble, FlaggedChannel, NoCalibration, PartialTransients, Refusal, Undetermined,
};
pub use report::{Determined, ExciterFit, Fit, Quantity, ValueSigma};

use crate::baseline::{Baseline, Calibration};
use crate::config::EstimatorConfig;
use crate::core::EstimatorCore;
use crate::layout::ParamLayout;

/// Limits of what commissioning accepts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommissionConfig {
    /// Least data, s.
    pub min_duration_s: f64,
    /// Least steady operation at rated speed, s.
    pub min_steady_s: f64,
    /// A transient must sweep the speed from at most this fraction of rated …
    pub transient_low_frac: f64,
    /// … to at least this one.
    pub transient_high_frac: f64,
    /// Steady regression samples kept (transient ones are all kept); more are thinned evenly.
    pub max_steady_samples: usize,
    pub max_iterations: usize,
}

impl Default for CommissionConfig {
    fn default() -> Self {
        CommissionConfig {
            min_duration_s: 60.0,
            min_steady_s: 30.0,
            transient_low_frac: 0.4,
            transient_high_frac: 0.9,
            max_steady_samples: 50_000,
            max_iterations: 20,
        }
    }
}

/// Why commissioning did not produce a baseline.
#[derive(Debug, thiserror::Error)]
pub enum CommissionError {
    /// The data cannot determine the baseline; the refusal says what is missing.
    #[error("commissioning refused: {0}")]
    Refused(Refusal),
    #[error(transparent)]
    Estimator(#[from] crate::core::EstimatorError),
    /// Reading the frames failed.
    #[error("{0}")]
    Source(String),
}

// By hand, not `#[from]`: that would make the refusal the error's source too, and a report of
// the error chain would print its message twice.
impl From<Refusal> for CommissionError {
    fn from(refusal: Refusal) -> CommissionError {
        CommissionError::Refused(refusal)
    }
}

/// Frames that can be gone through twice (the fit, then the reference run).
pub trait FrameSource {
    /// Calls `f` on every frame from the start, in order.
    fn replay(&mut self, f: &mut dyn FnMut(&SensorFrame) -> Result<(), CommissionError>)
    -> Result<(), CommissionError>;
    /// "recording FILE", for the baseline file.
    fn describe(&self) -> String;
}

/// Frames held in memory.
impl FrameSource for Vec<Box<SensorFrame>> {
    fn replay(
        &mut self,
        f: &mut dyn FnMut(&SensorFrame) -> Result<(), CommissionError>,
    ) -> Result<(), CommissionError> {
        for fr in self.iter() {
            f(fr)?;
        }
        Ok(())
    }
    fn describe(&self) -> String {
        format!("{} frames in memory", self.len())
    }
}

/// The whole of commissioning: collect and fit, then run the commissioned estimator over the
/// same data for the reference it will be judged against, and assemble the baseline file.
pub fn commission(
    screen: &ScreenParams,
    cfg: EstimatorConfig,
    ccfg: CommissionConfig,
    source: &mut dyn FrameSource,
) -> Result<(Baseline, Commissioning), CommissionError> {
    let mut collector = Collector::new(screen, cfg, ccfg);
    source.replay(&mut |f| collector.push(f))?;
    let com = match collector.finish() {
        Err(CommissionError::Refused(Refusal::NoCalibration { cause, .. })) => {
            let flagged_online = flagged_online(screen, cfg, source)?;
            return Err(Refusal::NoCalibration { cause, flagged_online }.into());
        }
        other => other?,
    };
    let mut core = EstimatorCore::with_calibration(screen, cfg, com.calibration.clone())?;
    let mut out = StiffnessEstimate::zeroed();
    let mut last: Option<(StiffnessEstimate, Vec<ParamEstimate>)> = None;
    source.replay(&mut |f| {
        if core.step(f, &mut out)
            && out.phase == u32::from(OperatingPhase::Steady)
            && out.health & health::SETTLING == 0
        {
            last = Some((out, core.group_estimates()));
        }
        Ok(())
    })?;
    let Some((est, groups)) = last else {
        return Err(Refusal::NoSteadyEstimate.into());
    };
    let model = ScreenModel::new(screen);
    let layout = ParamLayout::new(&model);
    Ok((
        com.baseline(&model, &layout, screen, &est, &groups, &source.describe()),
        com,
    ))
}

/// When no calibration fits, the channels the online estimator's fault monitor flags on the
/// same data (uncommissioned: it tolerates the stated calibration uncertainty, and tells the
/// channels of one parity direction apart by the equation of motion, which the kinematics
/// alone cannot), with the time each was first flagged.
fn flagged_online(
    screen: &ScreenParams,
    cfg: EstimatorConfig,
    source: &mut dyn FrameSource,
) -> Result<Vec<FlaggedChannel>, CommissionError> {
    let mut core = EstimatorCore::new(screen, cfg)?;
    let mut out = StiffnessEstimate::zeroed();
    let mut first: [Option<f64>; CHANNELS] = [None; CHANNELS];
    source.replay(&mut |f| {
        if core.step(f, &mut out) {
            for (c, status) in out.channels.iter().enumerate() {
                if status.fault != channel_fault::NONE && first[c].is_none() {
                    first[c] = Some(status.since_s);
                }
            }
        }
        Ok(())
    })?;
    Ok((0..CHANNELS)
        .filter_map(|channel| first[channel].map(|from_s| FlaggedChannel { channel, from_s }))
        .collect())
}

/// What the data were.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitSummary {
    pub duration_s: f64,
    pub steady_s: f64,
    pub transient_s: f64,
    pub transients: u32,
    pub samples: usize,
    pub gaps: u64,
}

/// A commissioning result.
#[derive(Debug, Clone)]
pub struct Commissioning {
    pub calibration: Calibration,
    pub fit: Fit,
    pub summary: FitSummary,
}
