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

use nalgebra::{DMatrix, DVector, Matrix3, SMatrix, Vector6};
use springwatch_model::{CHANNELS, ChannelId, DOF, SUPPORTS, ScreenModel, ScreenParams};
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::phase;

use crate::baseline::Calibration;
use crate::config::EstimatorConfig;
use crate::instrument::InstrumentModel;
use crate::layout::ParamLayout;
use crate::phase::PhaseDetector;
use crate::svf::{Decimated, FORCE_COS_LANE, FORCE_LANE, LANES, SvfBank, SvfCoefficients, fill_input};

/// Entries of the four 3×3 corrections.
const NE: usize = 9 * SUPPORTS;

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
    /// The data cannot determine the baseline; the message says what is missing.
    #[error("commissioning refused: {0}")]
    Refused(String),
    #[error(transparent)]
    Estimator(#[from] crate::core::EstimatorError),
    /// Reading the frames failed.
    #[error("{0}")]
    Source(String),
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
) -> Result<(crate::baseline::Baseline, Commissioning), CommissionError> {
    let mut col = Collector::new(screen, cfg, ccfg);
    source.replay(&mut |f| col.push(f))?;
    let com = match col.finish() {
        Err(CommissionError::Refused(why)) if why.starts_with(NO_CALIBRATION) => {
            return refuse(format!("{why}{}", suspects(screen, cfg, source)?));
        }
        other => other?,
    };
    let mut core = crate::core::EstimatorCore::with_calibration(screen, cfg, com.calibration.clone())?;
    let mut out = springwatch_wire::estimate::StiffnessEstimate::zeroed();
    let mut last: Option<springwatch_wire::estimate::StiffnessEstimate> = None;
    source.replay(&mut |f| {
        if core.step(f, &mut out)
            && out.phase == phase::STEADY
            && out.health & springwatch_wire::estimate::health::SETTLING == 0
        {
            last = Some(out);
        }
        Ok(())
    })?;
    let Some(est) = last else {
        return refuse("the commissioned estimator published no steady estimate over the data");
    };
    let model = ScreenModel::new(screen);
    let layout = ParamLayout::new(&model);
    Ok((com.baseline(&model, &layout, screen, &est, &source.describe()), com))
}

/// How a refusal for want of any consistent sensor calibration begins.
const NO_CALIBRATION: &str = "no sensor calibration fits the data";

/// When no calibration fits, the channels the online estimator's fault monitor flags on the
/// same data (uncommissioned: it tolerates the stated calibration uncertainty, and tells the
/// channels of one parity direction apart by the equation of motion, which the kinematics
/// alone cannot): ", the estimator flags …", or "".
fn suspects(
    screen: &ScreenParams,
    cfg: EstimatorConfig,
    source: &mut dyn FrameSource,
) -> Result<String, CommissionError> {
    let mut core = crate::core::EstimatorCore::new(screen, cfg)?;
    let mut out = springwatch_wire::estimate::StiffnessEstimate::zeroed();
    let mut first: [Option<f64>; CHANNELS] = [None; CHANNELS];
    source.replay(&mut |f| {
        if core.step(f, &mut out) {
            for (c, st) in out.channels.iter().enumerate() {
                if st.fault != springwatch_wire::estimate::channel_fault::NONE && first[c].is_none() {
                    first[c] = Some(st.since_s);
                }
            }
        }
        Ok(())
    })?;
    let flagged: Vec<String> = (0..CHANNELS)
        .filter_map(|c| first[c].map(|t| format!("{} (from {t:.1} s)", channel_name(c))))
        .collect();
    Ok(if flagged.is_empty() {
        String::new()
    } else {
        format!(
            "; the online estimator flags channel {} as faulty on these data",
            flagged.join(", ")
        )
    })
}

impl Commissioning {
    /// The baseline file from the fit and the reference run's final estimate.
    pub fn baseline(
        &self,
        model: &ScreenModel,
        layout: &ParamLayout,
        screen: &ScreenParams,
        est: &springwatch_wire::estimate::StiffnessEstimate,
        source: &str,
    ) -> crate::baseline::Baseline {
        use crate::baseline::*;
        let fit = &self.fit;
        let (f, fs, d, ds) = fit.force();
        let q = fit.quantities(model, layout);
        let find = |name: &str| q.iter().find(|x| x.name == name);
        let sensor = (0..SUPPORTS)
            .map(|s| {
                let e = fit.correction(s);
                SensorCalibration {
                    support: s as u32 + 1,
                    correction: std::array::from_fn(|r| std::array::from_fn(|c| e[(r, c)])),
                    gain: std::array::from_fn(|a| fit.gain(3 * s + a).0),
                    gain_sigma: std::array::from_fn(|a| fit.gain(3 * s + a).1),
                    misalignment_deg: std::array::from_fn(|a| fit.misalignment_deg(3 * s + a)),
                }
            })
            .collect();
        let group = layout
            .groups
            .iter()
            .enumerate()
            .map(|(gi, g)| {
                let d = find(&format!("damping beta {}", g.name));
                GroupDamping {
                    group: g.name.clone(),
                    beta_s: self.calibration.group_beta[gi],
                    beta_sigma_s: d.map(|d| d.sigma).unwrap_or(0.0),
                    determined: d.is_some_and(|d| d.determined()),
                }
            })
            .collect();
        let (al, als) = fit.alpha_rel();
        let reference = Reference {
            mass_kg: est.mass_kg.value,
            mass_sigma_kg: est.mass_kg.sigma,
            group: layout
                .groups
                .iter()
                .enumerate()
                .map(|(gi, g)| {
                    let (k, ks) = fit.stiffness_rel(gi);
                    GroupReference {
                        group: g.name.clone(),
                        stiffness_n_per_m: est.groups[gi].value,
                        sigma_n_per_m: est.groups[gi].sigma,
                        fit_stiffness_n_per_m: k * g.nominal_n_per_m,
                        fit_sigma_n_per_m: ks * g.nominal_n_per_m,
                    }
                })
                .collect(),
        };
        Baseline {
            format: BASELINE_FORMAT,
            screen: screen.name.clone(),
            created_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            data: DataSummary {
                source: source.to_string(),
                duration_s: self.summary.duration_s,
                steady_s: self.summary.steady_s,
                transient_s: self.summary.transient_s,
                transients: self.summary.transients,
                rigid_residual_rel_before: fit.residual_rel_before,
                rigid_residual_rel_after: fit.residual_rel_after,
                iterations: fit.iterations,
            },
            exciter: ExciterCalibration {
                force_factor: f,
                force_factor_sigma: fs,
                tach_phase_offset_deg: d,
                tach_phase_offset_sigma_deg: ds,
            },
            damping: DampingCalibration {
                alpha_per_s: self.calibration.rayleigh_alpha,
                alpha_sigma_per_s: als * model.rayleigh_alpha * al.signum().abs(),
                group,
            },
            inertia: InertiaCalibration {
                inertia_kg_m2: self.calibration.inertia_kg_m2,
                sigma_kg_m2: std::array::from_fn(|a| fit.inertia_rel(a).1 * model.inertia_kg_m2[a]),
                determined: std::array::from_fn(|a| find(["Jx", "Jy", "Jz"][a]).is_some_and(|d| d.determined())),
            },
            sensor,
            reference,
        }
    }
}

fn refuse<T>(msg: impl Into<String>) -> Result<T, CommissionError> {
    Err(CommissionError::Refused(msg.into()))
}

/// One regression sample: measured band-limited channel signals, the filtered force, and the
/// nominal model's response (the instruments).
#[derive(Debug, Clone, Copy)]
struct Sample {
    a: [f64; CHANNELS],
    v: [f64; CHANNELS],
    d: [f64; CHANNELS],
    fs: f64,
    fc: f64,
    zd: Vector6<f64>,
    zv: Vector6<f64>,
    za: Vector6<f64>,
    /// Taken during a run-up or coast-down (never thinned).
    transient: bool,
    /// Exciter phase at the sample (the block's centre), rad.
    psi: f64,
}

/// A run-up or coast-down seen in the data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transient {
    pub kind: u32,
    pub start_s: f64,
    pub end_s: f64,
    pub min_speed_rad_s: f64,
    pub max_speed_rad_s: f64,
}

/// Per-channel raw-data troubles.
#[derive(Debug, Clone, Copy, Default)]
struct ChannelTrouble {
    nan_samples: u64,
    first_nan_s: Option<f64>,
    stuck_frames: u64,
    first_stuck_s: Option<f64>,
}

/// Feeds frames; `finish` fits.
pub struct Collector {
    cfg: EstimatorConfig,
    ccfg: CommissionConfig,
    model: ScreenModel,
    layout: ParamLayout,
    uncertainty: springwatch_model::UncertaintyParams,
    svf: Option<SvfBank>,
    inst: Option<InstrumentModel>,
    sample_rate_hz: f64,
    settle_until_s: f64,
    expected_seq: Option<u64>,
    gaps: u64,
    bad_frames: u64,
    frames: u64,
    first_t_s: Option<f64>,
    last_t_s: f64,
    steady_s: f64,
    transient_s: f64,
    phase: PhaseDetector,
    current: Option<Transient>,
    transients: Vec<Transient>,
    trouble: [ChannelTrouble; CHANNELS],
    samples: Vec<Sample>,
    steady_kept: usize,
    steady_seen: u64,
    steady_stride: u64,
}

impl Collector {
    pub fn new(screen: &ScreenParams, cfg: EstimatorConfig, ccfg: CommissionConfig) -> Collector {
        let model = ScreenModel::new(screen);
        Collector {
            layout: ParamLayout::new(&model),
            phase: PhaseDetector::new(model.rated_speed_rad_s),
            uncertainty: screen.uncertainty,
            model,
            cfg,
            ccfg,
            svf: None,
            inst: None,
            sample_rate_hz: 0.0,
            settle_until_s: 0.0,
            expected_seq: None,
            gaps: 0,
            bad_frames: 0,
            frames: 0,
            first_t_s: None,
            last_t_s: 0.0,
            steady_s: 0.0,
            transient_s: 0.0,
            current: None,
            transients: Vec::new(),
            trouble: [ChannelTrouble::default(); CHANNELS],
            samples: Vec::new(),
            steady_kept: 0,
            steady_seen: 0,
            steady_stride: 1,
        }
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    fn restart(&mut self, sample_rate_hz: f64, t_s: f64) -> Result<(), CommissionError> {
        self.sample_rate_hz = sample_rate_hz;
        let d = ((sample_rate_hz / self.cfg.regression_rate_hz).round() as usize).max(1);
        let dt = 1.0 / sample_rate_hz;
        self.svf = Some(SvfBank::new(SvfCoefficients::new(self.cfg.highpass_hz, dt), d));
        self.inst = Some(InstrumentModel::new(&self.model, d as f64 * dt).map_err(crate::core::EstimatorError::from)?);
        self.settle_until_s = t_s + self.cfg.settle_s;
        Ok(())
    }

    /// One frame of the healthy period.
    pub fn push(&mut self, frame: &SensorFrame) -> Result<(), CommissionError> {
        if frame.validate().is_err() {
            self.bad_frames += 1;
            return Ok(());
        }
        let t0 = frame.t0_s;
        self.first_t_s.get_or_insert(t0);
        let gap = self.expected_seq.is_some_and(|e| e != frame.seq);
        if gap {
            self.gaps += 1;
        }
        if gap || self.svf.is_none() || frame.sample_rate_hz != self.sample_rate_hz {
            self.restart(frame.sample_rate_hz, t0)?;
        }
        self.expected_seq = Some(frame.seq + 1);
        self.frames += 1;
        let len = frame.len();
        let fs = frame.sample_rate_hz;
        let t_end = frame.t_end_s();
        self.last_t_s = t_end;
        // Operating phase from the mean speed, as the estimator does.
        let mean_speed = frame.tach_speed_rad_s[..len].iter().map(|&s| s as f64).sum::<f64>() / len.max(1) as f64;
        let old = self.phase.phase();
        self.phase.update(0.5 * (t0 + t_end), mean_speed);
        let ph = self.phase.phase();
        let frame_s = len as f64 / fs;
        if ph == phase::STEADY {
            self.steady_s += frame_s;
        }
        let ramping = ph == phase::RUN_UP || ph == phase::COAST_DOWN;
        if ramping {
            self.transient_s += frame_s;
            let cur = self.current.get_or_insert(Transient {
                kind: ph,
                start_s: t0,
                end_s: t_end,
                min_speed_rad_s: mean_speed,
                max_speed_rad_s: mean_speed,
            });
            cur.end_s = t_end;
            cur.min_speed_rad_s = cur.min_speed_rad_s.min(mean_speed);
            cur.max_speed_rad_s = cur.max_speed_rad_s.max(mean_speed);
        }
        if (old != ph || !ramping)
            && let Some(t) = self.current.take()
        {
            // The phase detector confirms a ramp after a few frames: count the speed swept
            // from the lowest to the highest seen, whatever the boundary frames.
            self.transients.push(t);
        }
        // Raw checks.
        for c in 0..CHANNELS {
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            let mut nan = 0u64;
            for s in &frame.accel_m_s2[..len] {
                let x = s[c];
                if x.is_nan() {
                    nan += 1;
                } else {
                    lo = lo.min(x);
                    hi = hi.max(x);
                }
            }
            let tr = &mut self.trouble[c];
            if nan > 0 {
                tr.nan_samples += nan;
                tr.first_nan_s.get_or_insert(t0);
            }
            if len >= 8 && lo == hi {
                tr.stuck_frames += 1;
                tr.first_stuck_s.get_or_insert(t0);
            }
        }
        let me = self.model.exciter_static_moment_kg_m;
        let force_shape = self.model.force_shape;
        let (Some(mut svf), Some(mut inst)) = (self.svf.take(), self.inst.take()) else {
            return Ok(());
        };
        let mut u = [0.0f64; LANES];
        let mut dec = Decimated::default();
        let steady = ph == phase::STEADY;
        // A decimated sample is the average of the last `d` inputs: centred (d − 1)/2 back.
        let back = (svf.factor() as f64 - 1.0) / 2.0;
        for i in 0..len {
            let (w, psi) = fill_input(frame, i, me, f64::sin_cos, &mut u);
            if !svf.push(&u, &mut dec) {
                continue;
            }
            let force = force_shape * dec.a[FORCE_LANE];
            let (zd, zv, za) = inst.step(&force);
            let t = t0 + i as f64 / fs;
            // Filters settling, or the exciter nearly at rest (no force to speak of).
            if t < self.settle_until_s || w < self.cfg.min_speed_frac * self.model.rated_speed_rad_s {
                continue;
            }
            let sample = Sample {
                a: std::array::from_fn(|c| dec.a[c]),
                v: std::array::from_fn(|c| dec.v[c]),
                d: std::array::from_fn(|c| dec.d[c]),
                fs: dec.a[FORCE_LANE],
                fc: dec.a[FORCE_COS_LANE],
                zd,
                zv,
                za,
                transient: ramping,
                psi: psi - w * back / fs,
            };
            if steady || !ramping {
                // Steady data repeat themselves: keep every stride-th, thinning evenly when
                // the store is full.
                self.steady_seen += 1;
                if !self.steady_seen.is_multiple_of(self.steady_stride) {
                    continue;
                }
                self.samples.push(sample);
                self.steady_kept += 1;
                if self.steady_kept >= self.ccfg.max_steady_samples {
                    self.thin_steady();
                }
            } else {
                self.samples.push(sample);
            }
        }
        self.svf = Some(svf);
        self.inst = Some(inst);
        Ok(())
    }

    /// Halves the steady samples kept (every other one) and doubles the stride for new ones;
    /// transient samples are all kept.
    fn thin_steady(&mut self) {
        let mut k = 0usize;
        self.samples.retain(|s| {
            if s.transient {
                return true;
            }
            k += 1;
            k % 2 == 1
        });
        self.steady_kept = self.samples.iter().filter(|s| !s.transient).count();
        self.steady_stride *= 2;
    }

    /// Checks the data and fits. The result's calibration is what the estimator needs; the
    /// reference estimates come from running the commissioned estimator over the same data
    /// (`springwatch commission` does both).
    pub fn finish(mut self) -> Result<Commissioning, CommissionError> {
        if let Some(t) = self.current.take() {
            self.transients.push(t);
        }
        let duration = self.last_t_s - self.first_t_s.unwrap_or(self.last_t_s);
        let mut problems: Vec<String> = Vec::new();
        for c in 0..CHANNELS {
            let tr = self.trouble[c];
            let name = channel_name(c);
            if tr.nan_samples > 0 {
                problems.push(format!(
                    "channel {name} dropped out ({} NaN samples, first at {:.1} s)",
                    tr.nan_samples,
                    tr.first_nan_s.unwrap_or(0.0)
                ));
            }
            if tr.stuck_frames > 0 {
                problems.push(format!(
                    "channel {name} is stuck or dead (flat in {} frames, first at {:.1} s)",
                    tr.stuck_frames,
                    tr.first_stuck_s.unwrap_or(0.0)
                ));
            }
        }
        if !problems.is_empty() {
            return refuse(format!(
                "{}; commissioning needs all twelve channels healthy (repair or replace the sensor, then record again)",
                problems.join("; ")
            ));
        }
        if self.frames == 0 {
            return refuse("no frames");
        }
        if self.bad_frames * 100 > self.frames {
            return refuse(format!(
                "{} of {} frames failed validation",
                self.bad_frames, self.frames
            ));
        }
        if duration < self.ccfg.min_duration_s {
            return refuse(format!(
                "too short: {duration:.1} s of data, at least {:.0} s are needed (a run-up or coast-down and {:.0} s of steady operation)",
                self.ccfg.min_duration_s, self.ccfg.min_steady_s
            ));
        }
        let rated = self.model.rated_speed_rad_s;
        let swept: Vec<&Transient> = self
            .transients
            .iter()
            .filter(|t| {
                t.min_speed_rad_s <= self.ccfg.transient_low_frac * rated
                    && t.max_speed_rad_s >= self.ccfg.transient_high_frac * rated
            })
            .collect();
        if swept.is_empty() {
            let (lo, hi) = self.transients.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), t| {
                (lo.min(t.min_speed_rad_s), hi.max(t.max_speed_rad_s))
            });
            let seen = if self.transients.is_empty() {
                "none".to_string()
            } else {
                format!(
                    "{} partial, {:.0}–{:.0} % of rated",
                    self.transients.len(),
                    100.0 * lo / rated,
                    100.0 * hi / rated
                )
            };
            return refuse(format!(
                "no run-up or coast-down in the data (seen: {seen}): a transient through {:.0}–{:.0} % of rated speed is needed to separate stiffness, damping and inertia, and to calibrate the sensors over many frequencies",
                100.0 * self.ccfg.transient_low_frac,
                100.0 * self.ccfg.transient_high_frac
            ));
        }
        if self.steady_s < self.ccfg.min_steady_s {
            return refuse(format!(
                "only {:.1} s of steady operation at rated speed, at least {:.0} s are needed",
                self.steady_s, self.ccfg.min_steady_s
            ));
        }
        let transients = swept.len() as u32;
        let fit = fit(
            &self.model,
            &self.layout,
            &self.uncertainty,
            &self.samples,
            self.ccfg.max_iterations,
        );
        let summary = FitSummary {
            duration_s: duration,
            steady_s: self.steady_s,
            transient_s: self.transient_s,
            transients,
            samples: self.samples.len(),
            gaps: self.gaps,
        };
        fit.judge(&self.model, &self.layout, &self.uncertainty)?;
        Ok(Commissioning {
            calibration: fit.calibration(&self.model, &self.layout),
            fit,
            summary,
        })
    }
}

fn channel_name(c: usize) -> String {
    ChannelId::from_index(c)
        .map(|c| c.to_string())
        .unwrap_or_else(|| format!("#{c}"))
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

/// One fitted quantity for the report.
#[derive(Debug, Clone, PartialEq)]
pub struct Determined {
    pub name: String,
    pub value: f64,
    pub sigma: f64,
    pub prior_sigma: f64,
    pub unit: &'static str,
}

impl Determined {
    /// The data, not the prior, set it.
    pub fn determined(&self) -> bool {
        self.sigma < 0.5 * self.prior_sigma
    }
}

/// The joint fit's parameters and their uncertainty.
#[derive(Debug, Clone)]
pub struct Fit {
    /// [E entries (36) | k_g / nominal | c_g / nominal | J / nominal (3) | alpha / nominal |
    ///  force sin | force cos].
    pub p: DVector<f64>,
    pub sigma: DVector<f64>,
    pub prior_sigma: DVector<f64>,
    ng: usize,
    pub iterations: u32,
    pub converged: bool,
    /// rms rigid-body residual relative to the rms acceleration, before and after.
    pub residual_rel_before: f64,
    pub residual_rel_after: f64,
    /// Per channel: residual variance after the fit over the median channel's (a dead or
    /// inconsistent channel stands out).
    pub channel_residual_ratio: [f64; CHANNELS],
    /// The same with the nominal sensors (before the fit).
    pub channel_residual_ratio_nominal: [f64; CHANNELS],
}

struct Index {
    ng: usize,
}

impl Index {
    fn e(s: usize, r: usize, c: usize) -> usize {
        9 * s + 3 * r + c
    }
    fn k(&self, g: usize) -> usize {
        NE + g
    }
    fn c(&self, g: usize) -> usize {
        NE + self.ng + g
    }
    fn j(&self, a: usize) -> usize {
        NE + 2 * self.ng + a
    }
    fn alpha(&self) -> usize {
        NE + 2 * self.ng + 3
    }
    fn fa(&self) -> usize {
        NE + 2 * self.ng + 4
    }
    fn fb(&self) -> usize {
        NE + 2 * self.ng + 5
    }
    fn n(&self) -> usize {
        NE + 2 * self.ng + 6
    }
}

/// The accumulated normal equations of one pass, per dynamic row (weights applied after).
struct Pass {
    /// Per equation row: Σ z·Jᵀ (instruments against the Jacobian), Σ z·r, and (final pass
    /// only; empty otherwise) Σ z·zᵀ for the IV covariance.
    n: Vec<f64>,
    g: Vec<f64>,
    zz: Vec<f64>,
    r2: [f64; DOF],
    /// Σ over batches of (Σ_batch r)², for the residuals' correlation.
    batch2: [f64; DOF],
    batch_sum: [f64; DOF],
    batch_len: usize,
    kin_batch2: f64,
    kin_batch_sum: [f64; CHANNELS],
    samples: usize,
    /// Σ over samples of the squared kinematic residual per channel.
    kin_r2: [f64; CHANNELS],
    s_aa: SMatrix<f64, CHANNELS, CHANNELS>,
    /// Steady samples: the kinematic residual's harmonic (Σ r·e^{−iψ}), Σ r², and their count;
    /// what is left after the harmonic is the sensors' noise, whatever the calibration.
    harm: [nalgebra::Complex<f64>; CHANNELS],
    steady_r2: [f64; CHANNELS],
    steady_n: usize,
}

const BATCH: usize = 32;

/// Largest step of one Gauss–Newton iteration, in prior σ of the parameter.
const MAX_STEP: f64 = 5.0;
/// Converged: no parameter moved more than this fraction of its prior σ.
const CONVERGED: f64 = 1e-4;

/// A channel whose signal power is below this multiple of its noise power keeps its nominal gain.
const MIN_SNR: f64 = 1000.0;

/// A parameter whose prior σ is at most this is held exactly at its prior value.
const HELD_SIGMA: f64 = 1e-6;

impl Pass {
    fn new(np: usize, with_zz: bool) -> Pass {
        Pass {
            n: vec![0.0; DOF * np * np],
            g: vec![0.0; DOF * np],
            zz: if with_zz { vec![0.0; DOF * np * np] } else { Vec::new() },
            r2: [0.0; DOF],
            batch2: [0.0; DOF],
            batch_sum: [0.0; DOF],
            batch_len: 0,
            kin_batch2: 0.0,
            kin_batch_sum: [0.0; CHANNELS],
            samples: 0,
            kin_r2: [0.0; CHANNELS],
            s_aa: SMatrix::zeros(),
            harm: [nalgebra::Complex::new(0.0, 0.0); CHANNELS],
            steady_r2: [0.0; CHANNELS],
            steady_n: 0,
        }
    }

    fn add(&mut self, o: &Pass) {
        for (a, b) in self.n.iter_mut().zip(&o.n) {
            *a += b;
        }
        for (a, b) in self.zz.iter_mut().zip(&o.zz) {
            *a += b;
        }
        for (a, b) in self.g.iter_mut().zip(&o.g) {
            *a += b;
        }
        for r in 0..DOF {
            self.r2[r] += o.r2[r];
            self.batch2[r] += o.batch2[r];
        }
        for c in 0..CHANNELS {
            self.kin_r2[c] += o.kin_r2[c];
            self.harm[c] += o.harm[c];
            self.steady_r2[c] += o.steady_r2[c];
        }
        self.steady_n += o.steady_n;
        self.kin_batch2 += o.kin_batch2;
        self.samples += o.samples;
        self.s_aa += o.s_aa;
    }
}

/// The model at the current parameters.
struct State {
    e: SMatrix<f64, CHANNELS, CHANNELS>,
    k: nalgebra::Matrix6<f64>,
    c: nalgebra::Matrix6<f64>,
    mv: Vector6<f64>,
    alpha: f64,
    kp: SMatrix<f64, DOF, CHANNELS>,
    cp: SMatrix<f64, DOF, CHANNELS>,
    mp: SMatrix<f64, DOF, CHANNELS>,
    fa: f64,
    fb: f64,
}

struct Setup<'a> {
    model: &'a ScreenModel,
    layout: &'a ParamLayout,
    g: SMatrix<f64, CHANNELS, DOF>,
    pinv: SMatrix<f64, DOF, CHANNELS>,
    q: SMatrix<f64, CHANNELS, CHANNELS>,
    ix: Index,
}

impl Setup<'_> {
    fn state(&self, p: &DVector<f64>) -> State {
        let ix = &self.ix;
        let mut e = SMatrix::<f64, CHANNELS, CHANNELS>::zeros();
        for s in 0..SUPPORTS {
            for r in 0..3 {
                for c in 0..3 {
                    e[(3 * s + r, 3 * s + c)] = if r == c { 1.0 } else { 0.0 } + p[Index::e(s, r, c)];
                }
            }
        }
        let mut k = nalgebra::Matrix6::zeros();
        let mut cm = nalgebra::Matrix6::zeros();
        let beta0 = self.model.rayleigh_beta;
        for (gi, g) in self.layout.groups.iter().enumerate() {
            k.ger(g.nominal_n_per_m * p[ix.k(gi)], &g.line, &g.line, 1.0);
            cm.ger(g.nominal_n_per_m * beta0 * p[ix.c(gi)], &g.line, &g.line, 1.0);
        }
        let j0 = self.model.inertia_kg_m2;
        let m0 = self.model.mass_kg;
        let mv = Vector6::new(m0, m0, m0, j0[0] * p[ix.j(0)], j0[1] * p[ix.j(1)], j0[2] * p[ix.j(2)]);
        let alpha = self.model.rayleigh_alpha * p[ix.alpha()];
        let c_all = cm + nalgebra::Matrix6::from_diagonal(&(mv * alpha));
        let mdiag = nalgebra::Matrix6::from_diagonal(&mv);
        State {
            e,
            kp: k * self.pinv,
            cp: c_all * self.pinv,
            mp: mdiag * self.pinv,
            k,
            c: c_all,
            mv,
            alpha,
            fa: p[ix.fa()],
            fb: p[ix.fb()],
        }
    }

    /// Accumulates one pass over `samples`.
    fn pass(&self, st: &State, samples: &[Sample], with_zz: bool) -> Pass {
        let np = self.ix.n();
        let ng = self.ix.ng;
        let mut out = Pass::new(np, with_zz);
        let mut jr = vec![[0.0f64; DOF]; np];
        let mut zr = vec![[0.0f64; DOF]; np];
        let lines: Vec<(Vector6<f64>, f64)> = self.layout.groups.iter().map(|g| (g.line, g.nominal_n_per_m)).collect();
        let beta0 = self.model.rayleigh_beta;
        let alpha0 = self.model.rayleigh_alpha;
        let j0 = self.model.inertia_kg_m2;
        let fshape = self.model.force_shape;
        for s in samples {
            let a = SMatrix::<f64, CHANNELS, 1>::from_column_slice(&s.a);
            let v = SMatrix::<f64, CHANNELS, 1>::from_column_slice(&s.v);
            let d = SMatrix::<f64, CHANNELS, 1>::from_column_slice(&s.d);
            out.s_aa += a * a.transpose();
            let ua = st.e * a;
            let kin = self.q * ua;
            for c in 0..CHANNELS {
                out.kin_r2[c] += kin[c] * kin[c];
                out.kin_batch_sum[c] += kin[c];
            }
            if !s.transient {
                let rot = nalgebra::Complex::from_polar(1.0, -s.psi);
                for c in 0..CHANNELS {
                    out.harm[c] += rot * kin[c];
                    out.steady_r2[c] += kin[c] * kin[c];
                }
                out.steady_n += 1;
            }
            let qa = self.pinv * ua;
            let qv = self.pinv * (st.e * v);
            let qd = self.pinv * (st.e * d);
            let force = fshape * (st.fa * s.fs + st.fb * s.fc);
            let r = st.k * qd + st.c * qv + st.mv.component_mul(&qa) - force;
            // Simulated (instrument) channel signals: perfect sensors on the nominal model.
            let as_ = self.g * s.za;
            let vs = self.g * s.zv;
            let ds = self.g * s.zd;
            for sup in 0..SUPPORTS {
                for rr in 0..3 {
                    let j = 3 * sup + rr;
                    for cc in 0..3 {
                        let col = 3 * sup + cc;
                        let idx = Index::e(sup, rr, cc);
                        for row in 0..DOF {
                            jr[idx][row] =
                                st.kp[(row, j)] * d[col] + st.cp[(row, j)] * v[col] + st.mp[(row, j)] * a[col];
                            zr[idx][row] =
                                st.kp[(row, j)] * ds[col] + st.cp[(row, j)] * vs[col] + st.mp[(row, j)] * as_[col];
                        }
                    }
                }
            }
            for (gi, (l, kn)) in lines.iter().enumerate() {
                let (ld, lv) = (l.dot(&qd), l.dot(&qv));
                let (zd, zv) = (l.dot(&s.zd), l.dot(&s.zv));
                for row in 0..DOF {
                    jr[self.ix.k(gi)][row] = l[row] * kn * ld;
                    zr[self.ix.k(gi)][row] = l[row] * kn * zd;
                    jr[self.ix.c(gi)][row] = l[row] * kn * beta0 * lv;
                    zr[self.ix.c(gi)][row] = l[row] * kn * beta0 * zv;
                }
            }
            for ax in 0..3 {
                let row = 3 + ax;
                let ci = self.ix.j(ax);
                jr[ci] = [0.0; DOF];
                zr[ci] = [0.0; DOF];
                jr[ci][row] = j0[ax] * (qa[row] + st.alpha * qv[row]);
                zr[ci][row] = j0[ax] * (s.za[row] + st.alpha * s.zv[row]);
            }
            for row in 0..DOF {
                jr[self.ix.alpha()][row] = alpha0 * st.mv[row] * qv[row];
                zr[self.ix.alpha()][row] = alpha0 * st.mv[row] * s.zv[row];
                jr[self.ix.fa()][row] = -fshape[row] * s.fs;
                zr[self.ix.fa()][row] = -fshape[row] * s.fs;
                jr[self.ix.fb()][row] = -fshape[row] * s.fc;
                zr[self.ix.fb()][row] = -fshape[row] * s.fc;
            }
            let _ = ng;
            for row in 0..DOF {
                let base = row * np * np;
                let rr = r[row];
                out.r2[row] += rr * rr;
                out.batch_sum[row] += rr;
                for i in 0..np {
                    let zi = zr[i][row];
                    if zi == 0.0 {
                        continue;
                    }
                    out.g[row * np + i] += zi * rr;
                    let dst = &mut out.n[base + i * np..base + (i + 1) * np];
                    for (j, x) in dst.iter_mut().enumerate() {
                        *x += zi * jr[j][row];
                    }
                    if with_zz {
                        let dst = &mut out.zz[base + i * np..base + (i + 1) * np];
                        for (j, x) in dst.iter_mut().enumerate() {
                            *x += zi * zr[j][row];
                        }
                    }
                }
            }
            out.samples += 1;
            out.batch_len += 1;
            if out.batch_len == BATCH {
                for row in 0..DOF {
                    out.batch2[row] += out.batch_sum[row] * out.batch_sum[row];
                    out.batch_sum[row] = 0.0;
                }
                out.kin_batch2 += out.kin_batch_sum.iter().map(|x| x * x).sum::<f64>();
                out.kin_batch_sum = [0.0; CHANNELS];
                out.batch_len = 0;
            }
        }
        out
    }

    /// Both cores: two halves of the samples in parallel.
    fn pass_parallel(&self, st: &State, samples: &[Sample], with_zz: bool) -> Pass {
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .clamp(1, 4);
        let chunk = samples.len().div_ceil(threads).max(1);
        let parts: Vec<Pass> = std::thread::scope(|sc| {
            let handles: Vec<_> = samples
                .chunks(chunk)
                .map(|ch| sc.spawn(move || self.pass(st, ch, with_zz)))
                .collect();
            handles.into_iter().filter_map(|h| h.join().ok()).collect()
        });
        let mut total = Pass::new(self.ix.n(), with_zz);
        for p in &parts {
            total.add(p);
        }
        total
    }
}

/// Priors: centre and σ of every parameter.
fn priors(layout: &ParamLayout, u: &springwatch_model::UncertaintyParams, ix: &Index) -> (DVector<f64>, DVector<f64>) {
    let np = ix.n();
    let mut p0 = DVector::zeros(np);
    let mut sd = DVector::zeros(np);
    let gain = u.sensor_gain_rel.max(1e-4);
    let mis = u.sensor_misalignment_deg.to_radians().max(1e-4);
    for s in 0..SUPPORTS {
        for r in 0..3 {
            for c in 0..3 {
                sd[Index::e(s, r, c)] = if r == c { gain } else { mis };
            }
        }
    }
    for g in 0..layout.groups.len() {
        p0[ix.k(g)] = 1.0;
        sd[ix.k(g)] = 0.5;
        p0[ix.c(g)] = 1.0;
        sd[ix.c(g)] = u.damping_rel.max(1e-3);
    }
    for a in 0..3 {
        p0[ix.j(a)] = 1.0;
        sd[ix.j(a)] = u.inertia_rel.max(1e-4);
    }
    p0[ix.alpha()] = 1.0;
    sd[ix.alpha()] = u.damping_rel.max(1e-3);
    // A common gain of all twelve channels is the same as a force factor: the gains' prior
    // carries it, so the force factor's own σ adds to it.
    p0[ix.fa()] = 1.0;
    sd[ix.fa()] = u.force_rel.max(1e-4);
    p0[ix.fb()] = 0.0;
    sd[ix.fb()] = u.tach_phase_deg.to_radians().max(1e-5);
    (p0, sd)
}

/// Each channel's kinematic residual variance over its share of the projector (Q's diagonal),
/// against the median channel's.
fn residual_ratio(kin_r2: &[f64; CHANNELS], q: &SMatrix<f64, CHANNELS, CHANNELS>) -> [f64; CHANNELS] {
    let per: [f64; CHANNELS] = std::array::from_fn(|c| kin_r2[c] / q[(c, c)].max(1e-9));
    let mut sorted = per;
    sorted.sort_by(f64::total_cmp);
    let med = sorted[CHANNELS / 2].max(1e-300);
    per.map(|x| x / med)
}

/// The joint Gauss–Newton IV fit.
fn fit(
    model: &ScreenModel,
    layout: &ParamLayout,
    u: &springwatch_model::UncertaintyParams,
    samples: &[Sample],
    max_iterations: usize,
) -> Fit {
    let ix = Index {
        ng: layout.groups.len(),
    };
    let np = ix.n();
    let g = model.channel_map();
    let gtg = g.transpose() * g;
    let pinv = gtg.try_inverse().unwrap_or_else(SMatrix::zeros) * g.transpose();
    let q = SMatrix::<f64, CHANNELS, CHANNELS>::identity() - g * pinv;
    let setup = Setup {
        model,
        layout,
        g,
        pinv,
        q,
        ix: Index { ng: ix.ng },
    };
    let (p0, prior_sd) = priors(layout, u, &ix);
    let mut p = p0.clone();
    let mut iterations = 0;
    let mut converged = false;
    let mut residual_before = f64::NAN;
    let mut ratio_nominal = [1.0; CHANNELS];
    let mut cov = DMatrix::<f64>::from_diagonal(&prior_sd.map(|s| s * s));
    type Fixed = (
        SMatrix<f64, CHANNELS, CHANNELS>,
        DVector<f64>,
        DMatrix<f64>,
        DMatrix<f64>,
    );
    let mut fixed: Option<Fixed> = None;
    let mut last_weights: Option<([f64; DOF], f64)> = None;
    for it in 0..max_iterations {
        iterations = it as u32 + 1;
        let st = setup.state(&p);
        let pass = setup.pass_parallel(&st, samples, false);
        let n = pass.samples.max(1) as f64;
        let kin_total: f64 = pass.kin_r2.iter().sum();
        let acc_total = pass.s_aa.trace().max(1e-300);
        if it == 0 {
            residual_before = (kin_total / acc_total).sqrt();
            ratio_nominal = residual_ratio(&pass.kin_r2, &setup.q);
        }
        // Weights: 1/σ² per dynamic row and for the kinematic residual, inflated by how
        // correlated the residuals are (batch means).
        let mut w_row = [0.0; DOF];
        for r in 0..DOF {
            let var = pass.r2[r] / n;
            let batches = (pass.samples / BATCH).max(1) as f64;
            let kappa = ((pass.batch2[r] / batches / BATCH as f64) / var.max(1e-300)).max(1.0);
            w_row[r] = if var > 0.0 { 1.0 / (var * kappa) } else { 0.0 };
        }
        let kin_var = kin_total / (n * 6.0);
        let batches = (pass.samples / BATCH).max(1) as f64;
        let kin_kappa = ((pass.kin_batch2 / batches / BATCH as f64) / (kin_total / n).max(1e-300)).max(1.0);
        let w_kin = if kin_var > 0.0 {
            1.0 / (kin_var * kin_kappa)
        } else {
            0.0
        };
        last_weights = Some((w_row, w_kin));
        let mut nm = DMatrix::<f64>::zeros(np, np);
        let mut gv = DVector::<f64>::zeros(np);
        for r in 0..DOF {
            let base = r * np * np;
            for i in 0..np {
                gv[i] += w_row[r] * pass.g[r * np + i];
                for j in 0..np {
                    nm[(i, j)] += w_row[r] * pass.n[base + i * np + j];
                }
            }
        }
        // Kinematic part from the acceleration moments: column (s,r,c) of its Jacobian is
        // Q[:, 3s+r]·a[3s+c].
        // The sensors' own noise is in the acceleration moments too: left in, least squares
        // would shrink the gain of every channel whose signal is not far above its noise
        // (errors in variables). Subtract it (one noise level for all: the median channel's
        // residual), and hold at nominal the gain of a channel with too little signal to say.
        // Fixed from the first pass on (they depend on the data only, and deciding them again
        // every iteration would let a borderline channel flip between held and fitted).
        let (s_aa, psd, hk0, free_basis) = fixed.get_or_insert_with(|| {
            let noise_var = {
                // Steady residual less its harmonic (where the calibration errors are).
                let ns = pass.steady_n.max(1) as f64;
                let mut per: Vec<f64> = (0..CHANNELS)
                    .filter(|&c| setup.q[(c, c)] > 0.1)
                    .map(|c| {
                        let harmonic = 2.0 * pass.harm[c].norm_sqr() / ns;
                        (pass.steady_r2[c] - harmonic).max(0.0) / (ns * setup.q[(c, c)])
                    })
                    .collect();
                per.sort_by(f64::total_cmp);
                per.get(per.len() / 2).copied().unwrap_or(0.0)
            };
            let mut s_aa = pass.s_aa;
            for c in 0..CHANNELS {
                s_aa[(c, c)] -= n * noise_var;
            }
            // Subtracting an estimated noise can leave a moment matrix that is not positive
            // semi-definite (the kinematic information would have negative curvature): clamp.
            let eig = s_aa.symmetric_eigen();
            let lam = eig.eigenvalues.map(|x| x.max(0.0));
            s_aa = eig.eigenvectors
                * SMatrix::<f64, CHANNELS, CHANNELS>::from_diagonal(&lam)
                * eig.eigenvectors.transpose();
            let mut psd = prior_sd.clone();
            let mut weak = [false; CHANNELS];
            for c in 0..CHANNELS {
                weak[c] = pass.s_aa[(c, c)] / n < MIN_SNR * noise_var;
                if weak[c] {
                    // Its gain, and its share in correcting the other axes of its support (a
                    // regressor that is mostly noise): both stay nominal.
                    for r in 0..3 {
                        psd[Index::e(c / 3, r, c % 3)] = 1e-7;
                    }
                }
            }
            // The kinematic information per unit weight: column (s,r,c) of its Jacobian is
            // Q[:, 3s+r]·a[3s+c].
            let mut hk0 = DMatrix::<f64>::zeros(NE, NE);
            for s1 in 0..SUPPORTS {
                for r1 in 0..3 {
                    for c1 in 0..3 {
                        for s2 in 0..SUPPORTS {
                            for r2 in 0..3 {
                                for c2 in 0..3 {
                                    hk0[(Index::e(s1, r1, c1), Index::e(s2, r2, c2))] =
                                        setup.q[(3 * s1 + r1, 3 * s2 + r2)] * s_aa[(3 * s1 + c1, 3 * s2 + c2)];
                                }
                            }
                        }
                    }
                }
            }
            // A correction rigid-body consistency alone pins to less than a twentieth of its prior
            // is fitted; one it leaves looser (an axis barely moving: z at βz = 90°) would only be
            // pushed about by the equation of motion's noise, and is held at nominal.
            if noise_var > 0.0 {
                for i in 0..NE {
                    let kin_sigma = (noise_var / hk0[(i, i)].max(1e-300)).sqrt();
                    if kin_sigma > 0.05 * prior_sd[i] {
                        psd[i] = psd[i].min(1e-7);
                    }
                }
            }
            // Held exactly (constraints, not penalty weights): corrections that rigid-body
            // consistency cannot see (they map rigid motions onto rigid motions: a gain that
            // grows along x, say) are left to the equation of motion and the prior, which
            // together pin them (held at nominal they would leave errors that make a load change
            // look like a spring change). A common gain of all twelve channels cannot be told from the force factor (nor,
            // with the weights learned from the residuals, from zero): the mean gain stays
            // nominal and the force factor carries it. And every entry held by its prior above.
            let mut held: Vec<DVector<f64>> = Vec::new();
            let mut mean = DVector::zeros(np);
            for c in (0..CHANNELS).filter(|&c| !weak[c]) {
                mean[Index::e(c / 3, c % 3, c % 3)] = 1.0;
            }
            held.push(mean);
            for i in (0..np).filter(|&i| psd[i] <= HELD_SIGMA) {
                held.push(DVector::from_fn(np, |j, _| if j == i { 1.0 } else { 0.0 }));
            }
            let mut span = DMatrix::<f64>::zeros(np, np);
            for b in &held {
                span += b * b.transpose() / b.norm_squared().max(1e-300);
            }
            let eig = span.symmetric_eigen();
            let top = eig.eigenvalues.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-300);
            let cols: Vec<DVector<f64>> = (0..np)
                .filter(|&k| eig.eigenvalues[k].abs() < 1e-9 * top)
                .map(|k| eig.eigenvectors.column(k).into_owned())
                .collect();
            let free = DMatrix::from_columns(&cols);
            (s_aa, psd, hk0, free)
        });
        let (s_aa, psd, hk0, free) = (*s_aa, psd.clone(), &*hk0, &*free_basis);
        let qes = setup.q * st.e * s_aa;
        for s1 in 0..SUPPORTS {
            for r1 in 0..3 {
                for c1 in 0..3 {
                    gv[Index::e(s1, r1, c1)] += w_kin * qes[(3 * s1 + r1, 3 * s1 + c1)];
                }
            }
        }
        for i in 0..NE {
            for j in 0..NE {
                nm[(i, j)] += w_kin * hk0[(i, j)];
            }
        }
        for i in 0..np {
            if psd[i] > HELD_SIGMA {
                let w = 1.0 / (psd[i] * psd[i]);
                nm[(i, i)] += w;
                gv[i] += w * (p[i] - p0[i]);
            }
        }
        // Solve on the constraint surface (a basis of the free directions, Jacobi-scaled): the
        // held directions enter exactly, not as huge penalty weights that would drown the
        // prior-level information of a weakly seen parameter in round-off.
        let z = free;
        let mut a = z.transpose() * &nm * z;
        let rhs = -(z.transpose() * &gv);
        let scale = DVector::from_fn(a.nrows(), |i, _| 1.0 / a[(i, i)].abs().max(1e-300).sqrt());
        for i in 0..a.nrows() {
            for j in 0..a.ncols() {
                a[(i, j)] *= scale[i] * scale[j];
            }
        }
        let Some(y) = a.clone().lu().solve(&rhs.component_mul(&scale)) else {
            break;
        };
        let mut step = z * y.component_mul(&scale);
        if step.iter().any(|x| !x.is_finite()) {
            break;
        }
        // Far from the solution the products of sensor corrections with stiffness, damping and
        // inertia make a full step overshoot: no sensor correction moves more than MAX_STEP of
        // its prior σ at once (the rest enter linearly once the sensors are set).
        let worst = (0..NE).map(|i| (step[i] / prior_sd[i]).abs()).fold(0.0, f64::max);
        if worst > MAX_STEP {
            step *= MAX_STEP / worst;
        }
        p += &step;
        let rel = (0..np).map(|i| (step[i] / prior_sd[i]).abs()).fold(0.0, f64::max);
        tracing::debug!(
            iteration = it,
            kinematic_residual_rel = (kin_total / acc_total).sqrt(),
            max_step_over_prior_sigma = rel,
            "commissioning fit"
        );
        if rel < CONVERGED {
            converged = true;
            break;
        }
    }
    // The residuals at the final parameters.
    let st = setup.state(&p);
    let fin = setup.pass_parallel(&st, samples, true);
    // The IV covariance A⁻¹·M·A⁻ᵀ on the free directions (A = Σ w·Z·Jᵀ, M = Σ w·Z·Zᵀ; the
    // kinematic least squares and the priors are their own M), at the final parameters: the
    // symmetric part of A alone is not a covariance (it can be indefinite).
    if let (Some((w_row, w_kin)), Some((_, psd, hk0, free))) = (last_weights, fixed.as_ref()) {
        let mut a = DMatrix::<f64>::zeros(np, np);
        let mut m = DMatrix::<f64>::zeros(np, np);
        for r in 0..DOF {
            let base = r * np * np;
            for i in 0..np {
                for j in 0..np {
                    a[(i, j)] += w_row[r] * fin.n[base + i * np + j];
                    m[(i, j)] += w_row[r] * fin.zz[base + i * np + j];
                }
            }
        }
        for i in 0..NE {
            for j in 0..NE {
                a[(i, j)] += w_kin * hk0[(i, j)];
                m[(i, j)] += w_kin * hk0[(i, j)];
            }
        }
        for i in (0..np).filter(|&i| psd[i] > HELD_SIGMA) {
            let w = 1.0 / (psd[i] * psd[i]);
            a[(i, i)] += w;
            m[(i, i)] += w;
        }
        let mut za = free.transpose() * &a * free;
        let mut zm = free.transpose() * &m * free;
        let k = za.nrows();
        let scale = DVector::from_fn(k, |i, _| 1.0 / za[(i, i)].abs().max(1e-300).sqrt());
        for i in 0..k {
            for j in 0..k {
                za[(i, j)] *= scale[i] * scale[j];
                zm[(i, j)] *= scale[i] * scale[j];
            }
        }
        if let Some(inv) = za.try_inverse() {
            let zs = free * DMatrix::from_diagonal(&scale);
            cov = &zs * (&inv * zm * inv.transpose()) * zs.transpose();
        }
    }
    let kin_total: f64 = fin.kin_r2.iter().sum();
    let acc_total = fin.s_aa.trace().max(1e-300);
    let ratio = residual_ratio(&fin.kin_r2, &setup.q);
    // A non-positive variance (the IV normal matrix is not symmetric, and a direction it barely
    // sees can come out indefinite) is no determination, nor is a parameter held at its prior
    // (a weak channel's gain): the prior σ stands.
    let held = |i: usize| fixed.as_ref().is_some_and(|(_, psd, _, _)| psd[i] <= HELD_SIGMA);
    let sigma = DVector::from_fn(np, |i, _| {
        let v = cov[(i, i)];
        if v > 0.0 && v.is_finite() && !held(i) {
            v.sqrt()
        } else {
            prior_sd[i]
        }
    });
    Fit {
        p,
        sigma,
        prior_sigma: prior_sd,
        ng: ix.ng,
        iterations,
        converged,
        residual_rel_before: residual_before,
        residual_rel_after: (kin_total / acc_total).sqrt(),
        channel_residual_ratio: ratio,
        channel_residual_ratio_nominal: ratio_nominal,
    }
}

impl Fit {
    fn ix(&self) -> Index {
        Index { ng: self.ng }
    }

    pub fn correction(&self, s: usize) -> Matrix3<f64> {
        Matrix3::from_fn(|r, c| if r == c { 1.0 } else { 0.0 } + self.p[Index::e(s, r, c)])
    }

    /// Each channel's gain (measured/true along its axis) with σ: 1 / E_cc to first order.
    pub fn gain(&self, c: usize) -> (f64, f64) {
        let (s, ax) = (c / 3, c % 3);
        let i = Index::e(s, ax, ax);
        let e = 1.0 + self.p[i];
        (1.0 / e, self.sigma[i] / (e * e))
    }

    /// Angle of each channel's measuring axis to the body axis, degrees.
    pub fn misalignment_deg(&self, c: usize) -> f64 {
        let (s, ax) = (c / 3, c % 3);
        let d = self.correction(s).try_inverse().unwrap_or_else(Matrix3::identity);
        let row = d.row(ax);
        let cosang = (row[ax] / row.norm().max(1e-300)).clamp(-1.0, 1.0);
        cosang.acos().to_degrees()
    }

    pub fn force(&self) -> (f64, f64, f64, f64) {
        let ix = self.ix();
        let (a, b) = (self.p[ix.fa()], self.p[ix.fb()]);
        let f = a.hypot(b);
        let delta = (-b).atan2(a);
        let (sa, sb) = (self.sigma[ix.fa()], self.sigma[ix.fb()]);
        (
            f,
            sa.hypot(sb * b / f.max(1e-12)),
            delta.to_degrees(),
            (sb / f.max(1e-12)).to_degrees(),
        )
    }

    pub fn stiffness_rel(&self, g: usize) -> (f64, f64) {
        let i = self.ix().k(g);
        (self.p[i], self.sigma[i])
    }

    pub fn damping_rel(&self, g: usize) -> (f64, f64) {
        let i = self.ix().c(g);
        (self.p[i], self.sigma[i])
    }

    pub fn inertia_rel(&self, a: usize) -> (f64, f64) {
        let i = self.ix().j(a);
        (self.p[i], self.sigma[i])
    }

    pub fn alpha_rel(&self) -> (f64, f64) {
        let i = self.ix().alpha();
        (self.p[i], self.sigma[i])
    }

    /// Everything, for the report.
    pub fn quantities(&self, model: &ScreenModel, layout: &ParamLayout) -> Vec<Determined> {
        let mut out = Vec::new();
        for c in 0..CHANNELS {
            let (g, s) = self.gain(c);
            let i = Index::e(c / 3, c % 3, c % 3);
            out.push(Determined {
                name: format!("gain {}", channel_name(c)),
                value: g,
                sigma: s,
                prior_sigma: self.prior_sigma[i],
                unit: "",
            });
        }
        let (f, fs, d, ds) = self.force();
        let ix = self.ix();
        out.push(Determined {
            name: "force factor".into(),
            value: f,
            sigma: fs,
            prior_sigma: self.prior_sigma[ix.fa()],
            unit: "",
        });
        out.push(Determined {
            name: "tach phase offset".into(),
            value: d,
            sigma: ds,
            prior_sigma: self.prior_sigma[ix.fb()].to_degrees(),
            unit: "°",
        });
        for (gi, g) in layout.groups.iter().enumerate() {
            let (k, ks) = self.stiffness_rel(gi);
            out.push(Determined {
                name: format!("stiffness {}", g.name),
                value: k * g.nominal_n_per_m,
                sigma: ks * g.nominal_n_per_m,
                prior_sigma: self.prior_sigma[ix.k(gi)] * g.nominal_n_per_m,
                unit: "N/m",
            });
        }
        for (gi, g) in layout.groups.iter().enumerate() {
            let (c, cs) = self.damping_rel(gi);
            let (k, _) = self.stiffness_rel(gi);
            let b0 = model.rayleigh_beta;
            out.push(Determined {
                name: format!("damping beta {}", g.name),
                value: b0 * c / k.max(1e-6),
                sigma: b0 * cs / k.max(1e-6),
                prior_sigma: b0 * self.prior_sigma[ix.c(gi)],
                unit: "s",
            });
        }
        for (a, name) in ["Jx", "Jy", "Jz"].iter().enumerate() {
            let (j, js) = self.inertia_rel(a);
            out.push(Determined {
                name: (*name).into(),
                value: j * model.inertia_kg_m2[a],
                sigma: js * model.inertia_kg_m2[a],
                prior_sigma: self.prior_sigma[ix.j(a)] * model.inertia_kg_m2[a],
                unit: "kg·m²",
            });
        }
        let (al, als) = self.alpha_rel();
        out.push(Determined {
            name: "damping alpha".into(),
            value: al * model.rayleigh_alpha,
            sigma: als * model.rayleigh_alpha,
            prior_sigma: self.prior_sigma[ix.alpha()] * model.rayleigh_alpha,
            unit: "1/s",
        });
        out
    }

    /// Refuses when the data did not determine what the estimator needs, or a channel does not
    /// follow the rigid-body motion of the others.
    fn judge(
        &self,
        model: &ScreenModel,
        layout: &ParamLayout,
        u: &springwatch_model::UncertaintyParams,
    ) -> Result<(), CommissionError> {
        let mut problems = Vec::new();
        for c in 0..CHANNELS {
            if self.channel_residual_ratio[c] > 4.0 {
                problems.push(format!(
                    "channel {} does not follow the rigid-body motion of the others (residual {:.1}× the median channel's): dead, loose or wrongly wired?",
                    channel_name(c),
                    self.channel_residual_ratio[c].sqrt()
                ));
            }
            let (g, _) = self.gain(c);
            let tol = (5.0 * u.sensor_gain_rel).max(0.1);
            if !(g.is_finite() && (g - 1.0).abs() <= tol) {
                problems.push(format!(
                    "channel {}'s gain came out {g:.3} against the rigid-body motion of the others, outside ±{:.0} %: check the sensor",
                    channel_name(c),
                    100.0 * tol
                ));
            }
        }
        let out_of_bounds = (0..CHANNELS)
            .filter(|&c| {
                let (g, _) = self.gain(c);
                !(g.is_finite() && (g - 1.0).abs() <= (5.0 * u.sensor_gain_rel).max(0.1))
            })
            .count();
        if out_of_bounds > 1 {
            // No calibration fits: most likely one channel changed during the recording (a
            // constant error would have been calibrated). The channels that depart most from
            // the others with the nominal calibration are the ones to check (on the paper's
            // screen the four y channels share one parity direction: the kinematics alone
            // cannot say which of them).
            let ratio = &self.channel_residual_ratio_nominal;
            let top = ratio.iter().fold(0.0f64, |m, &x| m.max(x));
            let suspects: Vec<String> = (0..CHANNELS)
                .filter(|&c| ratio[c] >= 0.8 * top)
                .map(channel_name)
                .collect();
            return refuse(format!(
                "{NO_CALIBRATION} ({out_of_bounds} channels' gains came out beyond their bounds); with the nominal calibration channel {} depart(s) most from the rigid-body motion of the others (residual {:.1}× the median channel's): check them, and whether one changed during the recording",
                suspects.join(", "),
                top.sqrt()
            ));
        }
        if !problems.is_empty() {
            return refuse(problems.join("; "));
        }
        if !self.converged {
            return refuse(format!(
                "{NO_CALIBRATION}: the joint fit did not converge in {} iterations (the data do not fit a rigid body on springs with these sensors)",
                self.iterations
            ));
        }
        let q = self.quantities(model, layout);
        let needed: Vec<&Determined> = q
            .iter()
            .filter(|d| {
                d.name == "force factor"
                    || d.name == "tach phase offset"
                    || layout.groups.iter().any(|g| {
                        d.name == format!("stiffness {}", g.name)
                            && g.members.iter().any(|s| s.axis() == springwatch_model::Axis::Y)
                    })
            })
            .filter(|d| !d.determined())
            .collect();
        if !needed.is_empty() {
            let names: Vec<String> = needed
                .iter()
                .map(|d| format!("{} (σ {:.3} of prior {:.3})", d.name, d.sigma, d.prior_sigma))
                .collect();
            return refuse(format!(
                "the data did not determine {}: record a longer healthy period with a full run-up or coast-down",
                names.join(", ")
            ));
        }
        Ok(())
    }

    /// The calibration the estimator applies.
    pub fn calibration(&self, model: &ScreenModel, layout: &ParamLayout) -> Calibration {
        let ix = self.ix();
        Calibration {
            correction: std::array::from_fn(|s| self.correction(s)),
            force_sin: self.p[ix.fa()],
            force_cos: self.p[ix.fb()],
            rayleigh_alpha: model.rayleigh_alpha * self.p[ix.alpha()],
            group_beta: (0..layout.groups.len())
                .map(|g| model.rayleigh_beta * self.p[ix.c(g)] / self.p[ix.k(g)].max(1e-6))
                .collect(),
            inertia_kg_m2: std::array::from_fn(|a| model.inertia_kg_m2[a] * self.p[ix.j(a)]),
            gain_tolerance_rel: self.sensor_tolerance(),
            misalignment_tolerance_rad: self.sensor_tolerance(),
        }
    }

    /// 3σ of the worst determined channel gain (as `Baseline::calibration` derives it).
    fn sensor_tolerance(&self) -> f64 {
        let worst = (0..CHANNELS)
            .map(|c| self.gain(c).1)
            .filter(|g| g.is_finite() && *g > 1e-6 && *g < 0.005)
            .fold(0.0f64, f64::max);
        (3.0 * worst).max(crate::baseline::MIN_COMMISSIONED_TOLERANCE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The analytic Jacobian of the dynamic residual matches finite differences.
    #[test]
    fn dynamic_jacobian_matches_finite_differences() {
        let screen = ScreenParams::slk3661w();
        let model = ScreenModel::new(&screen);
        let layout = ParamLayout::new(&model);
        let ix = Index {
            ng: layout.groups.len(),
        };
        let g = model.channel_map();
        let pinv = (g.transpose() * g).try_inverse().expect("G") * g.transpose();
        let setup = Setup {
            model: &model,
            layout: &layout,
            g,
            pinv,
            q: SMatrix::<f64, CHANNELS, CHANNELS>::identity() - g * pinv,
            ix: Index { ng: ix.ng },
        };
        let np = ix.n();
        let mut p = DVector::from_fn(np, |i, _| 0.01 * ((i * 7919 % 13) as f64 - 6.0) / 6.0);
        for gi in 0..ix.ng {
            p[ix.k(gi)] += 1.0;
            p[ix.c(gi)] += 1.0;
        }
        for a in 0..3 {
            p[ix.j(a)] += 1.0;
        }
        p[ix.alpha()] += 1.0;
        p[ix.fa()] += 1.0;
        let s = Sample {
            a: std::array::from_fn(|c| 3.0 + (c as f64 * 1.3).sin()),
            v: std::array::from_fn(|c| 0.05 * (c as f64 * 0.7).cos()),
            d: std::array::from_fn(|c| 0.001 * (c as f64 * 0.3).sin()),
            fs: 1.2e6,
            fc: -0.4e6,
            zd: Vector6::repeat(0.001),
            zv: Vector6::repeat(0.01),
            za: Vector6::repeat(1.0),
            transient: false,
            psi: 0.3,
        };
        let resid = |p: &DVector<f64>| -> Vector6<f64> {
            let st = setup.state(p);
            let a = SMatrix::<f64, CHANNELS, 1>::from_column_slice(&s.a);
            let v = SMatrix::<f64, CHANNELS, 1>::from_column_slice(&s.v);
            let d = SMatrix::<f64, CHANNELS, 1>::from_column_slice(&s.d);
            let qa = setup.pinv * (st.e * a);
            let qv = setup.pinv * (st.e * v);
            let qd = setup.pinv * (st.e * d);
            st.k * qd + st.c * qv + st.mv.component_mul(&qa) - model.force_shape * (st.fa * s.fs + st.fb * s.fc)
        };
        // The pass's per-row normal equations with unit instruments recover J: use the
        // gradient g = Σ zᵀ r with z = J itself by a pass over one sample is not exposed, so
        // compare r(p + h) − r(p − h) against a pass of the single sample: N = JᵀJ-like is not
        // needed; recompute J as the pass does.
        let st = setup.state(&p);
        let pass = setup.pass(&st, std::slice::from_ref(&s), false);
        let r0 = resid(&p);
        for i in 0..np {
            let h = 1e-6;
            let mut pp = p.clone();
            pp[i] += h;
            let mut pm = p.clone();
            pm[i] -= h;
            let fd = (resid(&pp) - resid(&pm)) / (2.0 * h);
            // From the pass: g[row·np + i] = z_i·r (instrument), n[row][i][j] = z_i·J_j. Use
            // the k-column's instrument? Simplest: J_j[row] = n[row][i][j] / z_i for a nonzero z_i.
            for row in 0..DOF {
                let base = row * np * np;
                // find an instrument column with a nonzero entry in this row
                if let Some(k) = (0..np).find(|&k| pass.g[row * np + k] != 0.0 && r0[row] != 0.0) {
                    let zk = pass.g[row * np + k] / r0[row];
                    let j_an = pass.n[base + k * np + i] / zk;
                    let tol = 1e-5 * (fd[row].abs() + j_an.abs()) + 1e-3;
                    assert!(
                        (j_an - fd[row]).abs() <= tol,
                        "param {i} row {row}: analytic {j_an} vs fd {}",
                        fd[row]
                    );
                }
            }
        }
    }
}
