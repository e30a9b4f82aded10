//! The six suspension modes tracked online in steady operation (issue 15 item 3; estimator/README.md
//! "Suspension modes"): the exciter orders are removed tach-synchronously ([`crate::orders`]),
//! the residual is block-averaged to a few times the highest mode, and every `hop_s` the last
//! `window_s` of it go to covariance-driven SSI ([`crate::modal::ssi_cov`]) on a worker thread.
//! Each stable pole is assigned to one of the model's modes by its shape over the channels (the
//! modal assurance criterion) and its frequency.
//!
//! σ of a frequency is Au's floor for the window, √(ζ / (2π·f·T)) relative (MODEL.md "Suspension
//! modes and what ambient data can add"), times `sigma_factor`; σ of a damping ratio is Au's
//! √(1 / (2π·ζ·f·T)) relative, times the same factor. Each is widened (in quadrature) by how far
//! the pole strays over SSI's model orders ([`ModalPole::order_spread_hz`]): Au's floor is for a
//! well-separated mode high above the noise, and a pole a noise pole pulls moves with the order.
//! Both are measured against the truth in tests/modal_tracking.rs and the ambient acceptance.
//!
//! Determinism: a window's result is applied at a fixed stream time, one hop after the window
//! ended (waiting for the worker then if it is late, which at real time it never is). The same
//! frames therefore give the same published modes bit for bit, at any speed.
//!
//! Per sample and per frame: allocation-free (the window buffers are made once and handed to
//! the worker and back). The worker's SSI allocates, off the frame path.

use crossbeam::channel::{Receiver, Sender, bounded};
use nalgebra::SMatrix;
use serde::Deserialize;
use springwatch_model::config::Checker;
use springwatch_model::{CHANNELS, DOF, DOF_NAMES, ScreenModel, suspension_modes};
use springwatch_wire::estimate::{ModeEstimate, mode_flags};

use crate::modal::{ModalPole, SsiSettings, ssi_cov};
use crate::modal_check::ModesCheckConfig;
use crate::orders::{MAX_ORDERS, OrderRemover};

/// `[estimator.modal]`: the modal tracker's settings.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModalConfig {
    /// Track the modes at all.
    pub enabled: bool,
    /// Data per identification, s of steady operation.
    pub window_s: f64,
    /// After an interruption, identification starts once this much has come in, and the window
    /// grows to `window_s`: σ follows the window used. Default `window_s`: shorter windows
    /// scatter beyond the σ for the highest mode (estimator/README.md "Suspension modes").
    pub min_window_s: f64,
    /// A new identification every this many seconds.
    pub hop_s: f64,
    /// Rate the residual is block-averaged to for SSI, Hz (≥ 4× the highest mode).
    pub rate_hz: f64,
    /// Exciter orders removed: 1×, 2×, … up to this.
    pub orders: usize,
    /// −3 dB width of each order's notch, Hz.
    pub notch_width_hz: f64,
    /// After an interruption (a gap, a transient, a sensor change), the residual is not used for
    /// this long: the canceller and the modes' own response settle, s.
    pub settle_s: f64,
    /// Hankel block rows of SSI-cov.
    pub block_rows: usize,
    /// A pole is a mode's only if their shapes agree at least this well (MAC).
    pub min_mac: f64,
    /// … and its frequency is within this of the expected one, relative.
    pub max_freq_deviation: f64,
    /// Modes the screen file damps more than this are not tracked, nor poles damped more than
    /// 1.5× this: a heavily damped mode's correlation dies within the Hankel's lags and its σ
    /// is not Au's (at heavy damping the harmonic fit determines the springs anyway).
    pub max_damping: f64,
    /// The published σ in units of Au's floor for the window, before the widening by the
    /// pole's stray over the model orders.
    pub sigma_factor: f64,
    /// The modes against the spring estimate (crate::modal_check).
    pub check: ModesCheckConfig,
}

impl Default for ModalConfig {
    fn default() -> ModalConfig {
        ModalConfig {
            enabled: true,
            window_s: 120.0,
            min_window_s: 120.0,
            hop_s: 30.0,
            rate_hz: 20.0,
            orders: 3,
            notch_width_hz: 0.2,
            settle_s: 10.0,
            block_rows: 20,
            min_mac: 0.6,
            max_freq_deviation: 0.2,
            max_damping: 0.1,
            sigma_factor: 2.0,
            check: ModesCheckConfig::default(),
        }
    }
}

/// Most decimated samples one window may hold (30 min at 50 Hz).
const MAX_WINDOW_SAMPLES: usize = 90_000;

impl ModalConfig {
    pub fn check(&self, prefix: &str, c: &mut Checker) {
        let k = |n: &str| format!("{prefix}.{n}");
        c.within(k("window_s"), self.window_s, 10.0, 1800.0, "s");
        c.within(
            k("min_window_s"),
            self.min_window_s,
            10.0,
            self.window_s.max(10.0),
            "s (at most window_s)",
        );
        c.within(k("hop_s"), self.hop_s, 1.0, 1800.0, "s");
        c.within(k("rate_hz"), self.rate_hz, 5.0, 50.0, "Hz");
        c.within(k("orders"), self.orders as f64, 1.0, MAX_ORDERS as f64, "orders");
        c.within(k("notch_width_hz"), self.notch_width_hz, 0.01, 2.0, "Hz");
        c.within(k("settle_s"), self.settle_s, 0.0, 600.0, "s");
        c.within(k("block_rows"), self.block_rows as f64, 4.0, 60.0, "block rows");
        c.within(k("min_mac"), self.min_mac, 0.0, 1.0, "");
        c.within(k("max_freq_deviation"), self.max_freq_deviation, 0.01, 1.0, "relative");
        c.within(k("max_damping"), self.max_damping, 0.001, 0.5, "damping ratio");
        c.within(k("sigma_factor"), self.sigma_factor, 0.1, 100.0, "× Au's floor");
        self.check.check(&k("check"), c);
        if self.window_s.is_finite() && self.rate_hz.is_finite() && self.min_window_s.is_finite() {
            if self.window_s * self.rate_hz > MAX_WINDOW_SAMPLES as f64 {
                c.fail(
                    k("window_s"),
                    format!("at most {MAX_WINDOW_SAMPLES} samples (window_s × rate_hz)"),
                    self.window_s,
                );
            } else if self.min_window_s * self.rate_hz < (20 * self.block_rows) as f64 {
                c.fail(
                    k("min_window_s"),
                    format!(
                        "at least 20 × block_rows samples (min_window_s × rate_hz ≥ {})",
                        20 * self.block_rows
                    ),
                    self.min_window_s,
                );
            }
        }
    }
}

/// A model mode the identified poles are assigned to.
#[derive(Debug, Clone, Copy)]
struct Reference {
    /// Where the mode is looked for (where it was last found, else the screen file's).
    freq_hz: f64,
    /// The screen file's frequency: the search never strays further than `max_freq_deviation`
    /// from it, so one wrongly captured pole cannot walk the search away.
    nominal_hz: f64,
    /// Light enough damping to be tracked (`max_damping`), and low enough for the rate.
    trackable: bool,
    /// Its shape over the channels (the calibrated channel map times the DOF shape).
    shape: [f64; CHANNELS],
}

struct Job {
    samples: Vec<[f64; CHANNELS]>,
    /// The window: the first `len` samples.
    len: usize,
    dt_s: f64,
    ssi: SsiSettings,
    reference: [Reference; DOF],
    min_mac: f64,
    max_freq_deviation: f64,
}

struct Outcome {
    samples: Vec<[f64; CHANNELS]>,
    found: [Option<ModalPole>; DOF],
    /// The worker's time on this window, ns.
    busy_ns: u64,
}

/// The worker thread, started with the stream.
struct Worker {
    jobs: Sender<Job>,
    outcomes: Receiver<Outcome>,
}

impl Worker {
    fn start() -> Option<Worker> {
        let (jobs, job_rx) = bounded::<Job>(1);
        let (out_tx, outcomes) = bounded::<Outcome>(1);
        std::thread::Builder::new()
            .name("modal-ssi".into())
            .spawn(move || {
                while let Ok(job) = job_rx.recv() {
                    let started = std::time::Instant::now();
                    let window = &job.samples[..job.len.min(job.samples.len())];
                    // nalgebra's SVD and eigenvalue iterations run until they converge, which a
                    // NaN never does: a non-finite window is not identified at all.
                    let finite = window.iter().all(|s| s.iter().all(|v| v.is_finite()));
                    let poles = if finite {
                        ssi_cov(window, job.dt_s, &job.ssi)
                    } else {
                        Vec::new()
                    };
                    let found = assign(&job.reference, &poles, job.min_mac, job.max_freq_deviation);
                    let busy_ns = started.elapsed().as_nanos() as u64;
                    if out_tx
                        .send(Outcome {
                            samples: job.samples,
                            found,
                            busy_ns,
                        })
                        .is_err()
                    {
                        break;
                    }
                }
            })
            .ok()?;
        // One real wait (nothing can arrive yet) sets up the channel's per-thread waiting state
        // here, at the stream's start, so that a later wait for a late window allocates nothing.
        // 20 ms, not less: under load crossbeam's spin before the real wait can outlast a short
        // timeout, and the state would then be set up on a later frame (tests/alloc_free).
        let _ = outcomes.recv_timeout(std::time::Duration::from_millis(20));
        Some(Worker { jobs, outcomes })
    }
}

/// A window handed to the worker, and when its result is due.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    window_end_s: f64,
    window_s: f64,
    apply_at_s: f64,
}

/// The online tracker of one stream.
pub struct ModalTracker {
    cfg: ModalConfig,
    remover: OrderRemover,
    /// Regression samples per decimated sample.
    factor: usize,
    dt_s: f64,
    acc: [f64; CHANNELS],
    acc_n: usize,
    /// Identification starts at this many samples (`min_window_s`).
    min_len: usize,
    /// Decimated residual, circular; `filled` contiguous samples since the last interruption.
    ring: Vec<[f64; CHANNELS]>,
    head: usize,
    filled: usize,
    /// Samples before this stream time are not used (settling after an interruption).
    use_from_s: f64,
    next_submit_s: f64,
    spare: Option<Vec<[f64; CHANNELS]>>,
    worker: Option<Worker>,
    in_flight: Option<InFlight>,
    reference: [Reference; DOF],
    /// As of the latest applied window (flags: IDENTIFIED only; NOT_TRACKED is added on
    /// publication, [`ModalTracker::published`]).
    modes: [ModeEstimate; DOF],
    windows: u64,
    worker_busy_ns: u64,
}

impl ModalTracker {
    /// For a stream whose regression samples come `regression_dt_s` apart. `channel_map` maps the
    /// six DOF to the (calibrated) channels; the model's modes (its nominal mass and stiffness)
    /// are the references.
    pub fn new(
        cfg: ModalConfig,
        regression_dt_s: f64,
        model: &ScreenModel,
        channel_map: &SMatrix<f64, CHANNELS, DOF>,
    ) -> ModalTracker {
        let factor = ((1.0 / (cfg.rate_hz * regression_dt_s)).round() as usize).max(1);
        let dt_s = factor as f64 * regression_dt_s;
        let len = ((cfg.window_s / dt_s).round() as usize).clamp(1, MAX_WINDOW_SAMPLES);
        // A mode is tracked only below 0.35× the rate: SSI looks up to 0.45× (Nyquist is 0.5×).
        let max_freq_hz = 0.35 / dt_s;
        let worker = if cfg.enabled { Worker::start() } else { None };
        if cfg.enabled && worker.is_none() {
            tracing::warn!("modal tracker: no worker thread could be started; modes are not tracked");
        }
        let min_len = ((cfg.min_window_s / dt_s).round() as usize).clamp(1, len);
        ModalTracker {
            min_len,
            worker,
            remover: OrderRemover::new(cfg.orders, cfg.notch_width_hz, 1.0 / regression_dt_s),
            factor,
            dt_s,
            acc: [0.0; CHANNELS],
            acc_n: 0,
            ring: vec![[0.0; CHANNELS]; len],
            head: 0,
            filled: 0,
            use_from_s: cfg.settle_s,
            next_submit_s: f64::NEG_INFINITY,
            spare: Some(vec![[0.0; CHANNELS]; len]),
            in_flight: None,
            reference: references(model, channel_map, cfg.max_damping, max_freq_hz),
            modes: [ModeEstimate::default(); DOF],
            windows: 0,
            worker_busy_ns: 0,
            cfg,
        }
    }

    /// The modes as published: the latest applied window, in the model's order (lowest
    /// nominal frequency first), with the screen file's frequencies, and NOT_TRACKED for a mode
    /// that is not tracked at all (too damped, too high, or no worker thread).
    pub fn published(&self) -> [ModeEstimate; DOF] {
        let working = self.worker.is_some();
        std::array::from_fn(|m| {
            let mut e = self.modes[m];
            e.nominal_freq_hz = self.reference[m].nominal_hz;
            if !(self.reference[m].trackable && working) {
                e.flags |= mode_flags::NOT_TRACKED;
            }
            e
        })
    }

    /// The worker's time on all windows so far, ns (for benchmarks: it runs beside the core).
    pub fn worker_busy_ns(&self) -> u64 {
        self.worker_busy_ns
    }

    /// Windows identified so far.
    pub fn windows(&self) -> u64 {
        self.windows
    }

    /// The data stop being one steady, continuous record (a gap, a transient, a sensor change):
    /// the window starts again once `settle_s` have passed.
    pub fn interrupt(&mut self, t_s: f64) {
        self.filled = 0;
        self.next_submit_s = f64::NEG_INFINITY;
        self.acc_n = 0;
        self.acc = [0.0; CHANNELS];
        self.use_from_s = self.use_from_s.max(t_s + self.cfg.settle_s);
    }

    /// A new stream, or one whose clock jumped (a replay, a restarted producer): the window in
    /// flight belongs to the old time and is dropped, and the record starts again at `t_s`.
    pub fn restart(&mut self, t_s: f64) {
        if self.in_flight.take().is_some()
            && let Some(w) = self.worker.as_ref()
            && let Ok(out) = w.outcomes.recv()
        {
            self.spare = Some(out.samples);
        }
        self.interrupt(t_s);
        self.use_from_s = t_s + self.cfg.settle_s;
    }

    /// One regression sample: raw channel accelerations (block averages) at tach angle `psi_rad`.
    /// Allocation-free.
    #[inline]
    pub fn push(&mut self, t_s: f64, psi_rad: f64, raw: &[f64; CHANNELS]) {
        if !(t_s.is_finite() && psi_rad.is_finite() && raw.iter().all(|v| v.is_finite())) {
            // A non-finite value would poison the canceller's weights and SSI for good.
            self.remover.reset();
            self.interrupt(if t_s.is_finite() { t_s } else { self.use_from_s });
            return;
        }
        let mut a = *raw;
        // The canceller runs on every steady sample so that its weights follow the orders.
        self.remover.remove(psi_rad, &mut a);
        if t_s < self.use_from_s {
            return;
        }
        for (s, v) in self.acc.iter_mut().zip(&a) {
            *s += v;
        }
        self.acc_n += 1;
        if self.acc_n < self.factor {
            return;
        }
        let scale = 1.0 / self.factor as f64;
        self.ring[self.head] = self.acc.map(|v| v * scale);
        self.head = (self.head + 1) % self.ring.len();
        self.filled += 1;
        self.acc = [0.0; CHANNELS];
        self.acc_n = 0;
        if self.filled >= self.min_len {
            if self.next_submit_s == f64::NEG_INFINITY {
                self.next_submit_s = t_s;
            }
            if t_s >= self.next_submit_s {
                self.submit(t_s);
            }
        }
    }

    /// Applies a window's result once it is due (`t_s` is the stream time now; `force`: at the
    /// end of the stream). Blocks for the worker only if it is late.
    pub fn poll(&mut self, t_s: f64, force: bool) {
        if let Some(f) = self.in_flight
            && (force || t_s >= f.apply_at_s)
        {
            self.collect(f);
        }
    }

    fn collect(&mut self, f: InFlight) {
        self.in_flight = None;
        let Some(w) = self.worker.as_ref() else { return };
        match w.outcomes.recv() {
            Ok(out) => {
                self.spare = Some(out.samples);
                self.worker_busy_ns += out.busy_ns;
                self.apply(&out.found, f.window_end_s, f.window_s);
            }
            Err(_) => {
                tracing::warn!("modal tracker: the worker thread ended; modes are no longer tracked");
                self.worker = None;
                self.modes = [ModeEstimate::default(); DOF];
            }
        }
    }

    fn submit(&mut self, t_s: f64) {
        if let Some(f) = self.in_flight {
            self.collect(f);
        }
        self.next_submit_s = t_s + self.cfg.hop_s;
        let (Some(w), Some(mut buf)) = (self.worker.as_ref(), self.spare.take()) else {
            return;
        };
        // The last `len` samples, oldest first: the ring before `head` holds the newest.
        let len = self.filled.min(self.ring.len());
        let (newer, older) = self.ring.split_at(self.head);
        let from_older = len.saturating_sub(newer.len());
        buf[..from_older].copy_from_slice(&older[older.len() - from_older..]);
        buf[from_older..len].copy_from_slice(&newer[newer.len() - (len - from_older)..]);
        let references = self.expected();
        let job = Job {
            samples: buf,
            len,
            dt_s: self.dt_s,
            ssi: SsiSettings {
                block_rows: self.cfg.block_rows,
                band_hz: (0.2, 0.45 / self.dt_s),
                max_damping: 1.5 * self.cfg.max_damping,
                ..SsiSettings::default()
            },
            reference: references,
            min_mac: self.cfg.min_mac,
            max_freq_deviation: self.cfg.max_freq_deviation,
        };
        match w.jobs.try_send(job) {
            Ok(()) => {
                self.in_flight = Some(InFlight {
                    window_end_s: t_s,
                    window_s: len as f64 * self.dt_s,
                    apply_at_s: t_s + self.cfg.hop_s,
                });
            }
            Err(e) => {
                // Only if the worker has gone: its buffer comes back, the window is skipped.
                self.spare = Some(e.into_inner().samples);
            }
        }
    }

    /// Where each mode is expected: where it was last found, else where the model puts it.
    fn expected(&self) -> [Reference; DOF] {
        std::array::from_fn(|m| {
            let mut r = self.reference[m];
            if self.modes[m].identified() {
                r.freq_hz = self.modes[m].freq_hz;
            }
            r
        })
    }

    fn apply(&mut self, found: &[Option<ModalPole>; DOF], window_end_s: f64, window_s: f64) {
        self.windows += 1;
        for (m, pole) in found.iter().enumerate() {
            self.modes[m] = match pole {
                Some(p) => {
                    let (f, z) = (p.freq_hz, p.damping_ratio);
                    let cycles = std::f64::consts::TAU * f * window_s;
                    // Au's floor, and beyond it how far the pole strays over the model orders.
                    let floor_rel = (z / cycles).sqrt();
                    ModeEstimate {
                        flags: mode_flags::IDENTIFIED,
                        freq_hz: f,
                        sigma_freq_hz: (self.cfg.sigma_factor * f * floor_rel).hypot(p.order_spread_hz),
                        damping_ratio: z,
                        // ζ·√(1 / (ζ·cycles)), written so that a tiny ζ cannot overflow.
                        sigma_damping: (self.cfg.sigma_factor * floor_rel).hypot(p.order_spread_damping),
                        mac: p.mac(&self.reference[m].shape),
                        window_end_s,
                        window_s,
                        ..ModeEstimate::default()
                    }
                }
                None => ModeEstimate {
                    window_end_s,
                    window_s,
                    ..ModeEstimate::default()
                },
            };
        }
    }
}

/// The model's modes as references: frequency and shape over the channels.
fn references(
    model: &ScreenModel,
    channel_map: &SMatrix<f64, CHANNELS, DOF>,
    max_damping: f64,
    max_freq_hz: f64,
) -> [Reference; DOF] {
    let modes = suspension_modes(model, model.mass_kg, &model.nominal_stiffness_n_per_m);
    modes.map(|m| {
        let s = channel_map * m.shape;
        Reference {
            freq_hz: m.freq_hz,
            nominal_hz: m.freq_hz,
            trackable: m.damping_ratio <= max_damping && m.freq_hz <= max_freq_hz,
            shape: std::array::from_fn(|c| s[c]),
        }
    })
}

/// Each reference's pole: pairs whose shapes agree (MAC ≥ `min_mac`) and whose frequencies are
/// within `max_dev` of where the mode is expected and of the screen file's, best first (MAC less the relative frequency distance), each pole and mode
/// used once.
fn assign(reference: &[Reference; DOF], poles: &[ModalPole], min_mac: f64, max_dev: f64) -> [Option<ModalPole>; DOF] {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (m, r) in reference.iter().enumerate().filter(|(_, r)| r.trackable) {
        for (p, q) in poles.iter().enumerate() {
            let dev = (q.freq_hz / r.freq_hz - 1.0).abs();
            let from_nominal = (q.freq_hz / r.nominal_hz - 1.0).abs();
            let mac = q.mac(&r.shape);
            if mac >= min_mac && dev <= max_dev && from_nominal <= max_dev {
                pairs.push((mac - dev, m, p));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut out = [None; DOF];
    let mut taken = vec![false; poles.len()];
    for (_, m, p) in pairs {
        if out[m].is_none() && !taken[p] {
            out[m] = Some(poles[p]);
            taken[p] = true;
        }
    }
    out
}

/// Names of the model's modes for people: the DOF that holds most of each mode's kinetic
/// energy (x, y, z, gamma, phi, theta as in MODEL.md), numbered where two share one.
pub fn mode_names(model: &ScreenModel) -> [String; DOF] {
    let modes = suspension_modes(model, model.mass_kg, &model.nominal_stiffness_n_per_m);
    let m = model.mass_matrix(model.mass_kg);
    let dominant: [usize; DOF] = modes.map(|mode| {
        (0..DOF)
            .max_by(|&a, &b| (m[(a, a)] * mode.shape[a].powi(2)).total_cmp(&(m[(b, b)] * mode.shape[b].powi(2))))
            .unwrap_or(0)
    });
    std::array::from_fn(|i| {
        let d = dominant[i];
        let same = dominant.iter().filter(|&&o| o == d).count();
        if same > 1 {
            let nth = dominant[..=i].iter().filter(|&&o| o == d).count();
            format!("{}{nth}", DOF_NAMES[d])
        } else {
            DOF_NAMES[d].to_string()
        }
    })
}

#[cfg(test)]
mod tests {
    use springwatch_model::ScreenParams;

    use super::*;

    /// NaN samples neither reach the canceller's weights nor SSI (whose iterations would never
    /// converge): the window starts again after them, and identification goes on.
    #[test]
    fn non_finite_samples_restart_the_window_and_never_reach_ssi() {
        let model = ScreenModel::new(&ScreenParams::slk3661w());
        let cfg = ModalConfig {
            window_s: 20.0,
            min_window_s: 20.0,
            hop_s: 5.0,
            settle_s: 1.0,
            ..ModalConfig::default()
        };
        let dt = 1.0 / 640.0;
        let mut tracker = ModalTracker::new(cfg, dt, &model, &model.channel_map());
        let mut seed: u64 = 7;
        let mut noise = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut windows_before_nan = 0;
        for i in 0..(90.0 / dt) as usize {
            let t = i as f64 * dt;
            let mut raw: [f64; CHANNELS] = std::array::from_fn(|c| (c as f64 + 1.0) * (t * 15.0).sin() + noise());
            if (40.0..40.5).contains(&t) {
                raw[3] = f64::NAN;
            }
            tracker.push(t, (t * 93.0).rem_euclid(std::f64::consts::TAU), &raw);
            tracker.poll(t, false);
            if (t - 40.0).abs() < dt / 2.0 {
                windows_before_nan = tracker.windows();
            }
        }
        tracker.poll(90.0, true);
        assert!(windows_before_nan >= 2, "{windows_before_nan} windows before the NaN");
        // After the NaN: 1 s settling and 20 s to fill, then a window every 5 s until 90 s (six).
        assert!(
            tracker.windows() >= windows_before_nan + 6,
            "{} windows in all",
            tracker.windows()
        );
        for m in &tracker.published() {
            assert!(m.freq_hz.is_finite() && m.sigma_freq_hz.is_finite() && m.sigma_damping.is_finite());
        }
    }
}
