//! Collection: frames in, regression samples out (through the shared signal front end), with the
//! raw-data checks and the operating phases seen; `Collector::finish` checks the data and fits.

use nalgebra::Vector6;
use springwatch_model::{CHANNELS, ScreenModel, ScreenParams, UncertaintyParams};
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::OperatingPhase;

use super::refusal::{ChannelTrouble, PartialTransients, Refusal};
use super::{CommissionConfig, CommissionError, Commissioning, FitSummary};
use crate::config::EstimatorConfig;
use crate::front_end::{self, Centring, FrameSample, RawFrameCheck};
use crate::instrument::InstrumentModel;
use crate::layout::ParamLayout;
use crate::phase::PhaseDetector;
use crate::svf::{Decimated, FORCE_COS_LANE, FORCE_LANE, SvfBank};

/// One regression sample: measured band-limited channel signals, the filtered force, and the
/// nominal model's response (the instruments).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sample {
    pub a: [f64; CHANNELS],
    pub v: [f64; CHANNELS],
    pub d: [f64; CHANNELS],
    /// Filtered exciter force lanes (sin ψ and cos ψ parts).
    pub fs: f64,
    pub fc: f64,
    /// The same of the exciter's higher orders: sin kψ and cos kψ for each k of
    /// [`HIGHER_ORDERS`], at the 1× force's amplitude m_e·e·Ω².
    pub orders: [f64; ORDER_LANES],
    pub zd: Vector6<f64>,
    pub zv: Vector6<f64>,
    pub za: Vector6<f64>,
    /// Taken during a run-up or coast-down (never thinned).
    pub transient: bool,
    /// Exciter phase at the sample (the block's centre), rad.
    pub psi: f64,
}

/// The exciter's orders the fit knows besides the running speed's (issue 13). A real drive
/// shakes at 2× and 3× by a few per cent (configs/README.md "Ambient forcing"); in a run-up
/// these lines sweep through the suspension modes at a half and a third of the speed, and a fit
/// that knows the 1× force only takes their resonances for damping (it came out 4–6 % high
/// in every y group at once on the paper's screen at b = 0.005, against 0.2–0.6 % without the
/// orders). Each order is a force along the exciter's own line (a speed ripple of the
/// unbalances), of unknown size and phase: two parameters each.
pub const HIGHER_ORDERS: [u32; 2] = [2, 3];
/// Filter lanes of the higher orders (sin and cos of each).
pub const ORDER_LANES: usize = 2 * HIGHER_ORDERS.len();

/// A run-up or coast-down seen in the data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transient {
    pub kind: OperatingPhase,
    pub start_s: f64,
    pub end_s: f64,
    pub min_speed_rad_s: f64,
    pub max_speed_rad_s: f64,
}

/// Per-channel raw-data troubles over the whole recording.
#[derive(Debug, Clone, Copy, Default)]
struct ChannelRecord {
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
    uncertainty: UncertaintyParams,
    svf: Option<SvfBank>,
    /// The higher orders' force lanes, through the same filter and decimation as `svf`.
    order_svf: Option<SvfBank<ORDER_LANES>>,
    /// This frame's decimated order lanes, one per decimated sample of `svf`.
    order_samples: Vec<[f64; ORDER_LANES]>,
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
    channel_records: [ChannelRecord; CHANNELS],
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
            order_svf: None,
            order_samples: Vec::new(),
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
            channel_records: [ChannelRecord::default(); CHANNELS],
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
        let svf = front_end::filter_bank(&self.cfg, sample_rate_hz);
        let decimation = svf.factor();
        self.order_svf = Some(svf.alike());
        self.svf = Some(svf);
        self.inst = Some(
            front_end::instrument_model(&self.model, sample_rate_hz, decimation)
                .map_err(crate::core::EstimatorError::from)?,
        );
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
        let operating = self.track_phase(frame);
        let (Some(mut svf), Some(mut inst)) = (self.svf.take(), self.inst.take()) else {
            return Ok(());
        };
        let me = self.model.exciter_static_moment_kg_m;
        let mut orders = std::mem::take(&mut self.order_samples);
        if let Some(bank) = self.order_svf.as_mut() {
            filter_orders(bank, frame, me, &mut orders);
        }
        let mut raw = RawFrameCheck::default();
        let centring = Centring::new(svf.factor());
        let mut next_order = orders.iter();
        front_end::filter_frame(&mut svf, frame, me, &mut raw, f64::sin_cos, |s| {
            let o = next_order.next().copied().unwrap_or([0.0; ORDER_LANES]);
            self.take_sample(frame, s, o, &centring, &mut inst, operating);
        });
        self.order_samples = orders;
        self.record_raw_checks(&raw, t0);
        self.svf = Some(svf);
        self.inst = Some(inst);
        Ok(())
    }

    /// Operating phase from the frame's mean speed, as the estimator reads it; counts steady and
    /// transient time and the transients' speed range.
    fn track_phase(&mut self, frame: &SensorFrame) -> Operating {
        let t0 = frame.t0_s;
        let t_end = frame.t_end_s();
        self.last_t_s = t_end;
        let mean_speed = front_end::mean_tach_speed_rad_s(frame);
        let old = self.phase.phase();
        self.phase.update(0.5 * (t0 + t_end), mean_speed);
        let ph = self.phase.phase();
        let frame_s = frame.len() as f64 / frame.sample_rate_hz;
        if ph == OperatingPhase::Steady {
            self.steady_s += frame_s;
        }
        let ramping = matches!(ph, OperatingPhase::RunUp | OperatingPhase::CoastDown);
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
        Operating {
            steady: ph == OperatingPhase::Steady,
            ramping,
        }
    }

    fn record_raw_checks(&mut self, raw: &RawFrameCheck, t0_s: f64) {
        for (c, record) in self.channel_records.iter_mut().enumerate() {
            if raw.dropped_out(c) {
                record.nan_samples += u64::from(raw.nan_samples[c]);
                record.first_nan_s.get_or_insert(t0_s);
            }
            if raw.flat(c) {
                record.stuck_frames += 1;
                record.first_stuck_s.get_or_insert(t0_s);
            }
        }
    }

    /// One decimated sample: the instruments step; kept unless the filters are settling or the
    /// exciter is nearly at rest (no force to speak of).
    fn take_sample(
        &mut self,
        frame: &SensorFrame,
        s: &FrameSample,
        orders: [f64; ORDER_LANES],
        centring: &Centring,
        inst: &mut InstrumentModel,
        operating: Operating,
    ) {
        let fs = frame.sample_rate_hz;
        let dec = &s.dec;
        let w = s.speed_rad_s;
        let force = self.model.force_shape * dec.a[FORCE_LANE];
        let (zd, zv, za) = inst.step(&force);
        let t = frame.t0_s + s.index as f64 / fs;
        if t < self.settle_until_s || w < self.cfg.min_speed_frac * self.model.rated_speed_rad_s {
            return;
        }
        let sample = Sample {
            a: std::array::from_fn(|c| dec.a[c]),
            v: std::array::from_fn(|c| dec.v[c]),
            d: std::array::from_fn(|c| dec.d[c]),
            fs: dec.a[FORCE_LANE],
            fc: dec.a[FORCE_COS_LANE],
            orders,
            zd,
            zv,
            za,
            transient: operating.ramping,
            psi: centring.phase_rad(s.phase_rad, w, fs),
        };
        if operating.steady || !operating.ramping {
            // Steady data repeat themselves: keep every stride-th, thinning evenly when
            // the store is full.
            self.steady_seen += 1;
            if !self.steady_seen.is_multiple_of(self.steady_stride) {
                return;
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
        let transients = self.check_data(duration)?;
        let fit = super::solve::fit(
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

    /// Refuses data that cannot determine the baseline; returns how many transients swept the
    /// needed speed range.
    fn check_data(&self, duration_s: f64) -> Result<u32, Refusal> {
        let mut troubles = Vec::new();
        for (channel, record) in self.channel_records.iter().enumerate() {
            if record.nan_samples > 0 {
                troubles.push(ChannelTrouble::DroppedOut {
                    channel,
                    nan_samples: record.nan_samples,
                    first_s: record.first_nan_s.unwrap_or(0.0),
                });
            }
            if record.stuck_frames > 0 {
                troubles.push(ChannelTrouble::Stuck {
                    channel,
                    frames: record.stuck_frames,
                    first_s: record.first_stuck_s.unwrap_or(0.0),
                });
            }
        }
        if !troubles.is_empty() {
            return Err(Refusal::UnhealthyChannels(troubles));
        }
        if self.frames == 0 {
            return Err(Refusal::NoFrames);
        }
        if self.bad_frames * 100 > self.frames {
            return Err(Refusal::BadFrames {
                bad: self.bad_frames,
                total: self.frames,
            });
        }
        if duration_s < self.ccfg.min_duration_s {
            return Err(Refusal::TooShort {
                duration_s,
                min_duration_s: self.ccfg.min_duration_s,
                min_steady_s: self.ccfg.min_steady_s,
            });
        }
        let rated = self.model.rated_speed_rad_s;
        let swept = self
            .transients
            .iter()
            .filter(|t| {
                t.min_speed_rad_s <= self.ccfg.transient_low_frac * rated
                    && t.max_speed_rad_s >= self.ccfg.transient_high_frac * rated
            })
            .count();
        if swept == 0 {
            let (lo, hi) = self.transients.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), t| {
                (lo.min(t.min_speed_rad_s), hi.max(t.max_speed_rad_s))
            });
            let seen = (!self.transients.is_empty()).then(|| PartialTransients {
                count: self.transients.len(),
                lowest_pct: 100.0 * lo / rated,
                highest_pct: 100.0 * hi / rated,
            });
            return Err(Refusal::NoTransient {
                seen,
                needed_low_pct: 100.0 * self.ccfg.transient_low_frac,
                needed_high_pct: 100.0 * self.ccfg.transient_high_frac,
            });
        }
        if self.steady_s < self.ccfg.min_steady_s {
            return Err(Refusal::TooLittleSteady {
                steady_s: self.steady_s,
                min_steady_s: self.ccfg.min_steady_s,
            });
        }
        Ok(swept as u32)
    }
}

/// The higher orders' force lanes of `frame` through `bank`: m_e·e·Ω²·(sin kψ, cos kψ) per
/// order k of [`HIGHER_ORDERS`] (an unreadable tachometer as no force:
/// crate::svf::tach_reading), one decimated sample into `out` each time the bank gives one.
fn filter_orders(
    bank: &mut SvfBank<ORDER_LANES>,
    frame: &SensorFrame,
    static_moment_kg_m: f64,
    out: &mut Vec<[f64; ORDER_LANES]>,
) {
    out.clear();
    let mut dec = Decimated::<ORDER_LANES>::default();
    for i in 0..frame.len() {
        let (w, psi) = crate::svf::tach_reading(frame, i);
        let amplitude = static_moment_kg_m * w * w;
        let mut u = [0.0; ORDER_LANES];
        for (j, k) in HIGHER_ORDERS.iter().enumerate() {
            let (sin, cos) = (f64::from(*k) * psi).sin_cos();
            u[2 * j] = amplitude * sin;
            u[2 * j + 1] = amplitude * cos;
        }
        if bank.push(&u, &mut dec) {
            out.push(dec.a);
        }
    }
}

/// The operating phase of the frame a sample comes from.
#[derive(Debug, Clone, Copy)]
struct Operating {
    steady: bool,
    ramping: bool,
}
