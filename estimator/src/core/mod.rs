//! The estimator core: frames in, estimates out. No IPC, no clock; the same frames give the same
//! estimates bit for bit. See estimator/README.md for the method.

mod publish;

use nalgebra::{Complex, SMatrix, Vector6};
use springwatch_model::{CHANNELS, DOF, ScreenModel, ScreenParams};
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::{MAX_GROUPS, OperatingPhase, StiffnessEstimate, reason};
use springwatch_wire::frame::{MAX_FRAME_LEN, RefusedFrames};

use crate::baseline::{Baseline, BaselineError, Calibration, MIN_COMMISSIONED_TOLERANCE};
use crate::combination::Combination;
use crate::config::EstimatorConfig;
use crate::faults::{ChannelMonitor, MonitorConfig};
use crate::front_end::{self, Centring, PhaseRotor, RawFrameCheck};
use crate::instrument::InstrumentModel;
use crate::layout::{PMAX, ParamLayout, Rows};
use crate::modal_check::ModalCheck;
use crate::modal_track::ModalTracker;
use crate::modelcheck::{ModelCheck, ModelFit};
use crate::phase::PhaseDetector;
use crate::rigid::{ChannelVector, RigidFit};
use crate::svf::{Decimated, FORCE_COS_LANE, FORCE_LANE, SvfBank};
use crate::tracker::{BlockStats, ChangeEvent, Tracker};

/// Why an estimator could not be built.
#[derive(Debug, thiserror::Error)]
pub enum EstimatorError {
    #[error("the screen model cannot be integrated: {0}")]
    Model(#[from] springwatch_model::NewmarkError),
    #[error("the screen has {0} spring groups; at most {max} are supported", max = PMAX - 1)]
    TooManyParameters(usize),
    #[error("the accelerometer geometry does not determine the six rigid-body DOF")]
    Geometry,
    #[error(transparent)]
    Baseline(#[from] BaselineError),
}

/// Most regression samples one frame can yield.
const MAX_LR: usize = MAX_FRAME_LEN + 1;

/// One regression sample of a frame, kept for the second pass.
#[derive(Debug, Clone, Copy, Default)]
struct LowRate {
    dec: Decimated,
    t_s: f64,
    psi: f64,
    speed: f64,
}

/// Normal equations being summed for the current block.
#[derive(Debug, Clone)]
struct BlockAcc {
    a: [f64; PMAX * PMAX],
    c: [f64; PMAX],
    m: [f64; PMAX * PMAX],
    n: usize,
    t0_s: f64,
    t1_s: f64,
    speed_sum: f64,
    /// Σ e² per equation row, for the weights.
    e2: [f64; DOF],
}

impl BlockAcc {
    fn new() -> BlockAcc {
        BlockAcc {
            a: [0.0; PMAX * PMAX],
            c: [0.0; PMAX],
            m: [0.0; PMAX * PMAX],
            n: 0,
            t0_s: 0.0,
            t1_s: 0.0,
            speed_sum: 0.0,
            e2: [0.0; DOF],
        }
    }
}

/// The core. Build once per stream; `step` every frame.
pub struct EstimatorCore {
    cfg: EstimatorConfig,
    model: ScreenModel,
    layout: ParamLayout,
    /// What is published: sums of the layout's groups (crate::combination).
    combinations: Vec<Combination>,
    /// The plant as commissioned (or the screen file's, sensors taken as perfect).
    cal: Calibration,
    /// Measured channels = channel_map · q̈ for the calibrated sensors.
    channel_map: SMatrix<f64, CHANNELS, DOF>,
    /// Per parameter: the commissioned reference value and σ, relative to nominal.
    reference: Option<[ReferenceValue; PMAX]>,
    /// Uncommissioned (`Plant::Nominal` only): per parameter, the σ the screen file's stated
    /// uncertainty adds (crate::sensitivity). None with a calibration: commissioning determined
    /// what the stated uncertainty is about, and its reference run must not carry the widening
    /// into the baseline (issue 13).
    model_sigma: Option<[f64; PMAX]>,
    /// Commissioned: what the calibration's uncertainty does away from the reference state.
    drift: Option<crate::drift::CalibrationDrift>,
    /// Commissioned: the covariance (relative θ) the calibration's uncertainty adds away from
    /// the reference state, as of the last publication.
    drift_cov: crate::linalg::Mat,
    /// The tracker's segment count the drift last followed (a new segment: its prior's drift).
    drift_segments: u64,
    /// Per published group: sized (identifiable) at some publication (crate::core::publish,
    /// SIZE_PENDING).
    sized_before: [bool; MAX_GROUPS],
    /// Uncommissioned: whether the data show the nominal model fits (then `model_sigma` is not
    /// applied).
    check: ModelCheck,
    fit: RigidFit,
    svf: Option<SvfBank>,
    instrument: Option<InstrumentModel>,
    tracker: Tracker,
    /// The suspension modes from the ambient response (None: tracking off, or no stream yet).
    modal: Option<ModalTracker>,
    /// The tracked modes against the estimate's (with `modal`).
    modal_check: Option<ModalCheck>,
    modal_windows_checked: u64,
    /// The screen file's suspension-mode frequencies, Hz (published beside the tracked ones).
    nominal_modes_hz: [f64; DOF],
    monitor: ChannelMonitor,
    phase: PhaseDetector,
    sample_rate_hz: f64,
    block_len: usize,
    expected_seq: Option<u64>,
    /// Frames refused by `SensorFrame::validate`, and sequence numbers that went back.
    frames_invalid: u64,
    refused_frames: RefusedFrames,
    seq_backward: u64,
    /// Stream time the next frame should start at (the last frame's end).
    expected_t0_s: Option<f64>,
    frames: u64,
    lost: u64,
    gap_since_publish: bool,
    bad_frame_since_publish: bool,
    settle_until_s: f64,
    acc: BlockAcc,
    /// Per-row weights 1/σ² of the equation error, and whether they have been learned.
    weight: [f64; DOF],
    weight_known: bool,
    theta: [f64; PMAX],
    lr: Vec<LowRate>,
    raw_scratch: Vec<ChannelVector>,
    psi_scratch: Vec<f64>,
    facts: RawFrameCheck,
    next_publish_s: f64,
    out_seq: u64,
    /// Harmonic of each raw channel over the publish interval (steady only).
    harmonic: [Complex<f64>; CHANNELS],
    harmonic_n: usize,
    harmonic_speed: f64,
    last_change: Option<ChangeEvent>,
    t_s: f64,
    blocks_ended: u64,
}

/// What the core knows of the plant beyond the screen file: the one choice `build` makes.
#[derive(Debug, Clone)]
pub enum Plant<'a> {
    /// Uncommissioned: the screen file's model, sensors taken as perfect.
    Nominal,
    /// A calibration without a reference yet (commissioning's reference run). Boxed: it is
    /// ten times the size of the other variants.
    Calibrated(Box<Calibration>),
    /// Commissioned: the baseline's calibration, and changes published against its reference;
    /// `origin` names the baseline in messages.
    Baseline { baseline: &'a Baseline, origin: &'a str },
}

/// A commissioned reference value of one parameter and its σ, relative to nominal.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ReferenceValue {
    value_rel: f64,
    sigma_rel: f64,
}

impl EstimatorCore {
    /// Uncommissioned: the screen file's model, sensors taken as perfect.
    pub fn new(screen: &ScreenParams, cfg: EstimatorConfig) -> Result<EstimatorCore, EstimatorError> {
        EstimatorCore::build(screen, cfg, Plant::Nominal)
    }

    /// Commissioned: the baseline's calibration, and changes published against its reference.
    pub fn with_baseline(
        screen: &ScreenParams,
        cfg: EstimatorConfig,
        baseline: &Baseline,
        origin: &str,
    ) -> Result<EstimatorCore, EstimatorError> {
        EstimatorCore::build(screen, cfg, Plant::Baseline { baseline, origin })
    }

    /// A calibration without a reference yet (commissioning's reference run).
    pub fn with_calibration(
        screen: &ScreenParams,
        cfg: EstimatorConfig,
        cal: Calibration,
    ) -> Result<EstimatorCore, EstimatorError> {
        EstimatorCore::build(screen, cfg, Plant::Calibrated(Box::new(cal)))
    }

    pub fn build(
        screen: &ScreenParams,
        cfg: EstimatorConfig,
        plant: Plant<'_>,
    ) -> Result<EstimatorCore, EstimatorError> {
        let model = ScreenModel::new(screen);
        let mut layout = ParamLayout::new(&model);
        if layout.n > PMAX || layout.groups.len() > MAX_GROUPS {
            return Err(EstimatorError::TooManyParameters(layout.groups.len()));
        }
        let uncommissioned = matches!(plant, Plant::Nominal);
        let mut drift_sigma = None;
        let (cal, reference) = match plant {
            Plant::Baseline { baseline, origin } => {
                if baseline.screen != screen.name {
                    return Err(BaselineError::Mismatch {
                        origin: origin.to_string(),
                        message: format!("made for screen `{}`, not `{}`", baseline.screen, screen.name),
                    }
                    .into());
                }
                let reference = reference_of(baseline, &layout);
                drift_sigma = Some(baseline.calibration_sigma(&layout, &model));
                (baseline.calibration(&layout, origin)?, Some(reference))
            }
            Plant::Calibrated(c) => (*c, None),
            Plant::Nominal => (Calibration::nominal(&model, &layout, &screen.uncertainty), None),
        };
        layout.apply(&cal);
        let drift = match (drift_sigma, &reference) {
            (Some(sigma), Some(r)) => {
                let mut at = crate::linalg::Vecp::zeros();
                for i in 0..layout.n {
                    at[i] = r[i].value_rel;
                }
                crate::drift::CalibrationDrift::new(&model, &layout, sigma, &at)
            }
            _ => None,
        };
        let model_sigma = uncommissioned.then(|| crate::sensitivity::model_sigma(&model, &layout, &screen.uncertainty));
        let check = ModelCheck::new(layout.n, cfg.regression_rate_hz);
        let channel_map = cal.channel_map(&model).ok_or(EstimatorError::Geometry)?;
        let fit = RigidFit::with_map(channel_map);
        if !fit.is_determined() {
            return Err(EstimatorError::Geometry);
        }
        let blocks_per_s = 1.0 / cfg.block_s;
        let mut tracker = Tracker::new(
            layout.n,
            cfg.prior_sigma_rel,
            (cfg.confirm_s * blocks_per_s).round() as u64,
            (cfg.max_window_s * blocks_per_s).round() as u64,
            cfg.change_p_value,
        );
        tracker.set_stiffness_params(std::array::from_fn(|i| i < layout.groups.len()));
        let monitor = ChannelMonitor::new(MonitorConfig {
            fault_p_value: cfg.fault_p_value,
            window_s: cfg.fault_window_s,
            readmit_s: cfg.readmit_s,
            settle_s: cfg.settle_s,
            gain_tolerance_rel: cal.gain_tolerance_rel,
            misalignment_tolerance_rad: cal.misalignment_tolerance_rad,
        });
        let mut theta = [0.0; PMAX];
        for t in theta.iter_mut().take(layout.n) {
            *t = 1.0;
        }
        let nominal_modes_hz =
            springwatch_model::suspension_modes(&model, model.mass_kg, &model.nominal_stiffness_n_per_m)
                .map(|m| m.freq_hz);
        Ok(EstimatorCore {
            phase: PhaseDetector::new(model.rated_speed_rad_s),
            combinations: crate::combination::combinations(&model, &layout),
            cfg,
            model,
            layout,
            cal,
            channel_map,
            reference,
            drift,
            drift_cov: crate::linalg::Mat::zeros(),
            drift_segments: 0,
            sized_before: [false; MAX_GROUPS],
            model_sigma,
            check,
            fit,
            svf: None,
            instrument: None,
            tracker,
            modal: None,
            modal_check: None,
            modal_windows_checked: 0,
            nominal_modes_hz,
            monitor,
            sample_rate_hz: 0.0,
            block_len: 1,
            expected_seq: None,
            frames_invalid: 0,
            refused_frames: RefusedFrames::default(),
            seq_backward: 0,
            expected_t0_s: None,
            frames: 0,
            lost: 0,
            gap_since_publish: false,
            bad_frame_since_publish: false,
            settle_until_s: 0.0,
            acc: BlockAcc::new(),
            weight: [1.0; DOF],
            weight_known: false,
            theta,
            lr: vec![LowRate::default(); MAX_LR],
            raw_scratch: vec![ChannelVector::zeros(); MAX_LR],
            psi_scratch: vec![0.0; MAX_LR],
            facts: RawFrameCheck::default(),
            next_publish_s: 0.0,
            out_seq: 0,
            harmonic: [Complex::new(0.0, 0.0); CHANNELS],
            harmonic_n: 0,
            harmonic_speed: 0.0,
            last_change: None,
            t_s: 0.0,
            blocks_ended: 0,
        })
    }

    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    pub fn frames_lost(&self) -> u64 {
        self.lost
    }

    /// Frames refused by `SensorFrame::validate` (counted, not used).
    pub fn frames_invalid(&self) -> u64 {
        self.frames_invalid
    }

    /// … by reason.
    pub fn refused_frames(&self) -> RefusedFrames {
        self.refused_frames
    }

    /// Times the sequence number went back (a restarted or replayed stream).
    pub fn seq_backward(&self) -> u64 {
        self.seq_backward
    }

    pub fn last_change(&self) -> Option<ChangeEvent> {
        self.last_change
    }

    /// The modal tracker's worker time so far, ns, and its windows (for benchmarks).
    pub fn modal_worker(&self) -> (u64, u64) {
        self.modal
            .as_ref()
            .map(|m| (m.worker_busy_ns(), m.windows()))
            .unwrap_or((0, 0))
    }

    /// Sets up the signal chain for the stream's sample rate (first frame, or a rate change).
    fn start_stream(&mut self, sample_rate_hz: f64) -> Result<(), EstimatorError> {
        self.sample_rate_hz = sample_rate_hz;
        let svf = front_end::filter_bank(&self.cfg, sample_rate_hz);
        let decimation = svf.factor();
        self.svf = Some(svf);
        let dt_low = front_end::regression_dt_s(sample_rate_hz, decimation);
        self.block_len = ((self.cfg.block_s / dt_low).round() as usize).max(1);
        let mut inst = front_end::instrument_model(&self.model, sample_rate_hz, decimation)?;
        inst.set_parameters(&self.layout, &self.theta)?;
        self.instrument = Some(inst);
        self.acc = BlockAcc::new();
        self.modal = self
            .cfg
            .modal
            .enabled
            .then(|| ModalTracker::new(self.cfg.modal, dt_low, &self.model, &self.channel_map));
        let mc = self.cfg.modal;
        self.modal_check = mc
            .enabled
            .then(|| ModalCheck::new(mc.check, &self.model, &self.layout, mc.window_s, mc.hop_s));
        self.modal_windows_checked = 0;
        Ok(())
    }

    /// After a gap: the filters restart, and their first second is not used.
    fn restart_signals(&mut self, t_s: f64) {
        self.check.interrupt();
        if let Some(s) = self.svf.as_mut() {
            s.reset();
        }
        if let Some(i) = self.instrument.as_mut() {
            let _ = i.reset();
        }
        self.acc = BlockAcc::new();
        self.settle_until_s = t_s + self.cfg.settle_s;
        self.phase.reset();
        if let Some(m) = self.modal.as_mut() {
            m.restart(t_s);
        }
    }

    /// Processes one frame. Returns true when `out` holds a new estimate to publish.
    /// Allocation-free.
    pub fn step(&mut self, frame: &SensorFrame, out: &mut StiffnessEstimate) -> bool {
        if let Err(error) = frame.validate() {
            self.bad_frame_since_publish = true;
            self.frames_invalid += 1;
            self.refused_frames.count(&error);
            // Logged at the 1st, 2nd, 4th, 8th, … (a flood of forged frames cannot flood the
            // log; the count is in the summary and the stream status).
            if self.frames_invalid.is_power_of_two() {
                tracing::warn!(seq = frame.seq, %error, refused = self.frames_invalid, "frame refused");
            }
            return false;
        }
        let t0 = frame.t0_s;
        if self.sample_rate_hz != frame.sample_rate_hz || self.svf.is_none() {
            if self.start_stream(frame.sample_rate_hz).is_err() {
                self.bad_frame_since_publish = true;
                return false;
            }
            self.settle_until_s = t0 + self.cfg.settle_s;
            self.next_publish_s = t0 + self.cfg.publish_interval_s;
            if let Some(m) = self.modal.as_mut() {
                m.restart(t0);
            }
        }
        match self.expected_seq {
            Some(e) if frame.seq != e => {
                if frame.seq > e {
                    self.lost = self.lost.saturating_add(frame.seq - e);
                } else {
                    // A restarted or replayed stream: nothing is known lost, but it is counted.
                    self.seq_backward += 1;
                }
                self.gap_since_publish = true;
                self.restart_signals(t0);
                tracing::warn!(expected = e, got = frame.seq, "frame sequence gap: filters restart");
            }
            _ => {}
        }
        self.expected_seq = Some(frame.seq.wrapping_add(1));
        let t_end = frame.t_end_s();
        if let Some(expected) = self.expected_t0_s
            && (t0 - expected).abs() > TIME_JUMP_S
        {
            // The clock jumped (a forged or restarted stream): resynchronise as after a gap,
            // so that nothing catches up over the jump.
            self.gap_since_publish = true;
            self.restart_signals(t0);
            self.next_publish_s = t0 + self.cfg.publish_interval_s;
            tracing::warn!(expected_s = expected, got_s = t0, "stream time jumped: filters restart");
        }
        self.expected_t0_s = Some(t_end);
        self.frames += 1;
        let n_lr = self.full_rate_pass(frame);
        self.t_s = t_end;
        // Channel decisions for this frame, before its data are used.
        let restart = self.monitor.check_raw(&self.facts, t0);
        if let Some(svf) = self.svf.as_mut() {
            for (c, r) in restart.iter().enumerate() {
                if *r {
                    svf.reset_lane(c);
                }
            }
        }
        self.residual_checks(n_lr, t0);
        if self.monitor.take_changed() {
            // Data since the fault began may be in the blocks still waiting to join the
            // estimate, and in the current block: drop them.
            self.tracker.discard_pending();
            self.acc = BlockAcc::new();
            if let Some(m) = self.modal.as_mut() {
                m.interrupt(t0);
            }
        }
        self.fit.set_in_use(self.monitor.in_use(t0));
        // Operating phase.
        let mean_speed = front_end::mean_tach_speed_rad_s(frame);
        let transition = self.phase.update(0.5 * (t0 + t_end), mean_speed);
        let blocks_before = self.blocks_ended;
        self.regression_pass(n_lr);
        let end_of_stream = frame.flags & springwatch_wire::frame::frame_flags::END_OF_STREAM != 0;
        if let Some(m) = self.modal.as_mut() {
            m.poll(t_end, end_of_stream);
            // Windows are applied here and when the next one is handed over (in the
            // regression pass): each is checked once.
            if m.windows() > self.modal_windows_checked {
                self.modal_windows_checked = m.windows();
                self.check_modes();
            }
        }
        let ended_transient = matches!(transition, Some(OperatingPhase::RunUp | OperatingPhase::CoastDown));
        let publish_now = t_end + 1e-9 >= self.next_publish_s || ended_transient || end_of_stream;
        // One queued detector test per frame, in a frame that neither ended a block nor
        // publishes: each frame's cost stays bounded (p99 per frame matters, not the mean).
        if ((self.blocks_ended == blocks_before && !publish_now) || end_of_stream)
            && let Some(ch) = self.tracker.work()
        {
            self.on_change(ch);
        }
        if publish_now {
            self.next_publish_s = next_publish_after(self.next_publish_s, t_end, self.cfg.publish_interval_s);
            let why = if end_of_stream {
                reason::END_OF_STREAM
            } else if ended_transient {
                reason::END_OF_TRANSIENT
            } else {
                reason::PERIODIC
            };
            self.publish(why, frame, out);
            return true;
        }
        false
    }

    /// A new window of tracked modes: against the modes the current estimate predicts. A
    /// window that began before the last detected change mixes the old state and the new.
    fn check_modes(&mut self) {
        let unseen: [bool; PMAX] = std::array::from_fn(|i| i < self.layout.n && self.change_unseen(&[(i, 1.0)]));
        let (Some(m), Some(check)) = (self.modal.as_ref(), self.modal_check.as_mut()) else {
            return;
        };
        let modes = m.published();
        let post = self.tracker.posterior();
        let mut theta = [0.0; PMAX];
        theta[..self.layout.n].copy_from_slice(&post.theta.as_slice()[..self.layout.n]);
        let window_start_s = modes
            .iter()
            .find(|e| e.identified())
            .map(|e| e.window_end_s - e.window_s);
        let usable = match (self.last_change, window_start_s) {
            (Some(ch), Some(start)) => start >= ch.at_s,
            _ => true,
        };
        check.on_window(&modes, &self.layout, &theta, &post.cov, usable, &unseen);
    }

    fn on_change(&mut self, ch: ChangeEvent) {
        if let Some(c) = self.modal_check.as_mut() {
            c.state_changed(ch.from_s, ch.at_s, &self.layout, &ch.theta_before);
        }
        for i in 0..self.layout.n {
            if ch.changed[i] {
                let name = if i == self.layout.mass_index {
                    "mass"
                } else {
                    self.layout.groups[i].name.as_str()
                };
                tracing::info!(
                    at_s = ch.at_s,
                    param = name,
                    statistic = ch.statistic,
                    window_blocks = ch.window_blocks,
                    "parameter change detected"
                );
            }
        }
        self.last_change = Some(ch);
    }

    /// Full rate: NaN and flat checks, the exciter force, the filter bank. Stores the frame's
    /// regression samples; returns how many.
    fn full_rate_pass(&mut self, frame: &SensorFrame) -> usize {
        self.facts.reset();
        let Some(svf) = self.svf.as_mut() else { return 0 };
        let centring = Centring::new(svf.factor());
        let fs = frame.sample_rate_hz;
        let lr = &mut self.lr;
        let mut n_lr = 0;
        let mut rot = PhaseRotor::default();
        let me = self.model.exciter_static_moment_kg_m;
        front_end::filter_frame(
            svf,
            frame,
            me,
            &mut self.facts,
            |p| rot.advance(p),
            |s| {
                if n_lr < MAX_LR {
                    lr[n_lr] = LowRate {
                        dec: s.dec,
                        t_s: centring.time_s(frame.t0_s, s.index, fs),
                        psi: centring.phase_rad(s.phase_rad, s.speed_rad_s, fs),
                        speed: s.speed_rad_s,
                    };
                    n_lr += 1;
                }
            },
        );
        n_lr
    }

    fn residual_checks(&mut self, n_lr: usize, t_s: f64) -> bool {
        for i in 0..n_lr {
            self.raw_scratch[i] = ChannelVector::from_column_slice(&self.lr[i].dec.raw[..CHANNELS]);
            self.psi_scratch[i] = self.lr[i].psi;
        }
        let lr = &self.lr;
        let layout = &self.layout;
        let theta = self.theta;
        let model = &self.model;
        let map = self.channel_map;
        let (fsin, fcos) = (self.cal.force_sin, self.cal.force_cos);
        let weight = self.weight;
        let mut resolve = |candidates: &[bool; CHANNELS], in_use: &[bool; CHANNELS]| -> Option<usize> {
            // Which exclusion keeps M q̈ + C q̇ + K q = F consistent with the current estimate?
            let mut best: Option<(usize, f64)> = None;
            for c in 0..CHANNELS {
                if !candidates[c] {
                    continue;
                }
                let mut use_c = *in_use;
                use_c[c] = false;
                let mut f = RigidFit::with_map(map);
                if !f.set_in_use(use_c) {
                    continue;
                }
                let mut err = 0.0;
                let mut rows: Rows = [[0.0; PMAX]; DOF];
                for s in &lr[..n_lr] {
                    let (qd, qv, qa) = dof_signals(&f, &s.dec);
                    layout.rows(&qd, &qv, &qa, &mut rows);
                    let force = model.force_shape * (fsin * s.dec.a[FORCE_LANE] + fcos * s.dec.a[FORCE_COS_LANE]);
                    let y = layout.rhs(&force, &qv, &qa);
                    for r in 0..DOF {
                        let pred: f64 = (0..layout.n).map(|j| rows[r][j] * theta[j]).sum();
                        let e = y[r] - pred;
                        err += weight[r] * e * e;
                    }
                }
                if best.is_none_or(|(_, b)| err < b) {
                    best = Some((c, err));
                }
            }
            best.map(|(c, _)| c)
        };
        self.monitor.check_residuals(
            &mut self.fit,
            &self.raw_scratch[..n_lr],
            &self.psi_scratch[..n_lr],
            t_s,
            &mut resolve,
        )
    }

    /// Regression rate: rigid-body fit, regressors, instruments, block sums.
    fn regression_pass(&mut self, n_lr: usize) {
        let n = self.layout.n;
        let mut phi: Rows = [[0.0; PMAX]; DOF];
        let mut z: Rows = [[0.0; PMAX]; DOF];
        let steady = self.phase.phase() == OperatingPhase::Steady;
        if !steady {
            self.check.interrupt();
        }
        for k in 0..n_lr {
            let s = self.lr[k];
            let (qd, qv, qa) = dof_signals(&self.fit, &s.dec);
            let force: Vector6<f64> = self.model.force_shape
                * (self.cal.force_sin * s.dec.a[FORCE_LANE] + self.cal.force_cos * s.dec.a[FORCE_COS_LANE]);
            let Some(inst) = self.instrument.as_mut() else { return };
            let (zd, zv, za) = inst.step(&force);
            // e^(−iψ), the exciter's phase: the harmonic and the model check use it, both in
            // steady operation only.
            let rot = if steady {
                Complex::from_polar(1.0, -s.psi)
            } else {
                Complex::new(1.0, 0.0)
            };
            if steady {
                for c in 0..CHANNELS {
                    self.harmonic[c] += rot * s.dec.raw[c];
                }
                self.harmonic_n += 1;
                self.harmonic_speed += s.speed;
            }
            if let Some(m) = self.modal.as_mut() {
                // One steady record with every channel: a sensor out breaks the window.
                if steady && self.fit.in_use().iter().all(|&u| u) {
                    let raw: [f64; CHANNELS] = std::array::from_fn(|c| s.dec.raw[c]);
                    m.push(s.t_s, s.psi, &raw);
                } else {
                    m.interrupt(s.t_s);
                }
            }
            self.layout.rows(&qd, &qv, &qa, &mut phi);
            self.layout.rows(&zd, &zv, &za, &mut z);
            let y = self.layout.rhs(&force, &qv, &qa);
            let mut eq_err = [0.0; DOF];
            for r in 0..DOF {
                let pred: f64 = (0..n).map(|j| phi[r][j] * self.theta[j]).sum();
                eq_err[r] = y[r] - pred;
            }
            if steady && self.reference.is_none() {
                // Does the nominal model fit this plant at all (crate::modelcheck)?
                let raw = ChannelVector::from_column_slice(&s.dec.raw[..CHANNELS]);
                let resid = self.fit.residual(&raw, &self.fit.dof(&raw));
                let before = self.check.state();
                // Channels with a residual to test: in use, and not the last of their kind
                // (with 2y out, 1y 3y 4y determine y, θ, γ exactly and leave no residual).
                let fit = &self.fit;
                let testable: [bool; CHANNELS] =
                    std::array::from_fn(|c| fit.in_use()[c] && fit.residual_gain(c) > 1e-3);
                let window_complete = self.check.push(&phi, &y, &eq_err, &resid, &testable, rot);
                // Once per window: the verdict against the running estimate and its covariance.
                let verdict = window_complete.then(|| {
                    let post = self.tracker.posterior();
                    self.check.judge(&post.theta, &post.cov)
                });
                if let Some(v) = verdict
                    && (v == ModelFit::Consistent) != (before == ModelFit::Consistent)
                {
                    log_model_fit(v, &self.check, s.t_s);
                    // Rigid-body consistent to the noise: the sensors are as good as
                    // commissioned ones, and a fault of one shows against that.
                    if v == ModelFit::Consistent {
                        self.monitor
                            .set_tolerance(MIN_COMMISSIONED_TOLERANCE, MIN_COMMISSIONED_TOLERANCE);
                    } else {
                        self.monitor
                            .set_tolerance(self.cal.gain_tolerance_rel, self.cal.misalignment_tolerance_rad);
                    }
                }
            }
            let acc = &mut self.acc;
            if acc.n == 0 {
                acc.t0_s = s.t_s;
            }
            acc.t1_s = s.t_s;
            acc.n += 1;
            acc.speed_sum += s.speed;
            for r in 0..DOF {
                let w = self.weight[r];
                let e = eq_err[r];
                acc.e2[r] += e * e;
                for i in 0..n {
                    let zi = w * z[r][i];
                    if zi == 0.0 {
                        continue;
                    }
                    acc.c[i] += zi * y[r];
                    let row = &mut acc.a[i * PMAX..i * PMAX + n];
                    for j in 0..n {
                        row[j] += zi * phi[r][j];
                    }
                    let mrow = &mut acc.m[i * PMAX..i * PMAX + n];
                    for j in 0..n {
                        mrow[j] += zi * z[r][j];
                    }
                }
            }
            if acc.n >= self.block_len {
                self.end_block();
            }
        }
    }

    fn end_block(&mut self) {
        self.blocks_ended += 1;
        let acc = std::mem::replace(&mut self.acc, BlockAcc::new());
        let n = self.layout.n;
        let rated = self.model.rated_speed_rad_s;
        let mean_speed = acc.speed_sum / acc.n.max(1) as f64;
        let valid = self.weight_known
            && acc.n == self.block_len
            && acc.t0_s >= self.settle_until_s
            && mean_speed >= self.cfg.min_speed_frac * rated
            && self.fit.is_determined();
        let mut b = BlockStats::empty(acc.t0_s);
        b.t1_s = acc.t1_s;
        b.valid = valid;
        b.steady = self.phase.phase() == OperatingPhase::Steady;
        if valid {
            for i in 0..n {
                b.c[i] = acc.c[i];
                for j in 0..n {
                    b.a[(i, j)] = acc.a[i * PMAX + j];
                    b.m[(i, j)] = acc.m[i * PMAX + j];
                }
            }
        }
        self.tracker.push_block(b);
        // Equation-error weights: an exponential average of the rows' mean square error at the
        // current estimate, robust to a block with a transient mismatch.
        if acc.n > 0 && mean_speed >= self.cfg.min_speed_frac * rated {
            for r in 0..DOF {
                let ms = acc.e2[r] / acc.n as f64;
                if !(ms.is_finite() && ms > 0.0) {
                    continue;
                }
                let var = 1.0 / self.weight[r];
                let new = if self.weight_known {
                    var + 0.1 * (ms.min(25.0 * var) - var)
                } else {
                    ms
                };
                self.weight[r] = 1.0 / new;
            }
            self.weight_known = true;
        }
    }
}

/// A frame starting further than this from where the last one ended is a time jump, s (a
/// sequence gap moves the time too, by the frames lost; a jump of more than this without one is
/// a clock that cannot be followed).
const TIME_JUMP_S: f64 = 1.0;

/// The first publish time after `t_end_s` on the grid `next_s + k·interval_s`, in bounded work:
/// a stream time far ahead (a forged frame) starts the grid again at `t_end_s`.
fn next_publish_after(next_s: f64, t_end_s: f64, interval_s: f64) -> f64 {
    let behind = t_end_s + 1e-9 - next_s;
    if behind < 0.0 {
        return next_s;
    }
    let steps = (behind / interval_s).floor() + 1.0;
    let next = next_s + steps * interval_s;
    // Far from zero (or with a huge step count) the sum may not move past t_end.
    if next > t_end_s + 1e-9 && steps < 1e6 {
        next
    } else {
        t_end_s + interval_s
    }
}

/// The baseline's reference per parameter, relative to nominal (a group the file does not name:
/// 1 ± 0).
fn reference_of(b: &Baseline, layout: &ParamLayout) -> [ReferenceValue; PMAX] {
    let mut r = [ReferenceValue {
        value_rel: 1.0,
        sigma_rel: 0.0,
    }; PMAX];
    for (i, g) in layout.groups.iter().enumerate() {
        if let Some((k, sd)) = b.reference_of(&g.name) {
            r[i] = ReferenceValue {
                value_rel: k / g.nominal_n_per_m,
                sigma_rel: sd / g.nominal_n_per_m,
            };
        }
    }
    r[layout.mass_index] = ReferenceValue {
        value_rel: b.reference.mass_kg / layout.nominal_mass_kg,
        sigma_rel: b.reference.mass_sigma_kg / layout.nominal_mass_kg,
    };
    r
}

fn log_model_fit(v: ModelFit, check: &ModelCheck, t_s: f64) {
    match v {
        ModelFit::Consistent => tracing::info!(
            t_s,
            kinematic = check.last_kinematic,
            dynamic = check.last_dynamic,
            "uncommissioned: the data fit the screen file's model; its stated uncertainty is not applied"
        ),
        ModelFit::Inconsistent { channel } => tracing::warn!(
            t_s,
            channel = channel
                .and_then(springwatch_model::ChannelId::from_index)
                .map(|c| c.to_string()),
            kinematic = check.last_kinematic,
            dynamic = check.last_dynamic,
            "uncommissioned: the data do not fit the screen file's model; σ include its stated uncertainty (commission the screen)"
        ),
        ModelFit::Unverified => {}
    }
}

/// Rigid-body DOF signals (Λq, Λq̇, Λq̈) of one regression sample.
#[inline]
fn dof_signals(fit: &RigidFit, dec: &Decimated) -> (Vector6<f64>, Vector6<f64>, Vector6<f64>) {
    let d = ChannelVector::from_column_slice(&dec.d[..CHANNELS]);
    let v = ChannelVector::from_column_slice(&dec.v[..CHANNELS]);
    let a = ChannelVector::from_column_slice(&dec.a[..CHANNELS]);
    (fit.dof(&d), fit.dof(&v), fit.dof(&a))
}
