//! Sensor-fault detection: bad data must never become a spring verdict (estimator/README.md
//! "Data quality").
//!
//! * Dropout: NaN samples (the acquisition flags them too).
//! * Stuck or dead: a frame in which the output does not move at all (a live accelerometer
//!   always shows noise).
//! * Inconsistent: twelve channels observe six rigid-body DOF; a spring change keeps the motion
//!   rigid, a faulty sensor does not. The residual r = (I − G·P)·a of the channels in use is
//!   tested per frame (energy) and per window (coherently at the exciter harmonic, for small
//!   gain errors). The channel whose single fault best explains the residual (the GLR
//!   r_j² / (I − G·P)_jj) is flagged. Where the geometry leaves that ambiguous (the four y
//!   channels share one parity direction on the paper's screen), the candidates are told apart
//!   by which exclusion keeps the equation of motion consistent with the current estimate.
//!
//! A flagged channel is excluded from the fit; it is used again after its residual against the
//! other channels stays clean for `readmit_s`.

use nalgebra::Complex;
use springwatch_model::CHANNELS;
use springwatch_wire::estimate::{ChannelStatus, channel_fault};

use crate::front_end::RawFrameCheck;
use crate::linalg::chi2_quantile;
use crate::rigid::{ChannelVector, RigidFit};

#[derive(Debug, Clone, Copy)]
struct Channel {
    status: ChannelStatus,
    /// Stream time since which a flagged channel has looked clean.
    clean_since_s: Option<f64>,
    /// The channel's filter lane restarted at this time (after NaN): usable after settling.
    restarted_at_s: Option<f64>,
}

/// Picks, among candidate channels (first argument), the one whose exclusion from the channels in
/// use (second) leaves the equation of motion most consistent.
pub type Resolver<'a> = dyn FnMut(&[bool; CHANNELS], &[bool; CHANNELS]) -> Option<usize> + 'a;

/// Thresholds and timing.
#[derive(Debug, Clone, Copy)]
pub struct MonitorConfig {
    pub fault_p_value: f64,
    pub window_s: f64,
    pub readmit_s: f64,
    pub settle_s: f64,
    /// How well the sensors' calibration is known (1σ): each channel's gain, relative, and its
    /// axes' misalignment, rad. The residual they can cause is allowed (×[`TOLERANCE_SIGMAS`])
    /// before a channel counts as faulty: an uncommissioned plant's sensors are only known to
    /// the screen file's `[uncertainty]`, a commissioned one's to what commissioning measured.
    pub gain_tolerance_rel: f64,
    pub misalignment_tolerance_rad: f64,
}

/// Multiple of the calibration tolerance a residual may reach before it counts.
pub const TOLERANCE_SIGMAS: f64 = 4.0;

/// The channel monitor. Allocation-free.
#[derive(Debug, Clone)]
pub struct ChannelMonitor {
    cfg: MonitorConfig,
    ch: [Channel; CHANNELS],
    /// Residual noise variance per regression sample per unit residual gain.
    noise_var: f64,
    noise_samples: u64,
    coherent: [Complex<f64>; CHANNELS],
    /// Σ over the coherent window of the residual variance the calibration tolerance allows.
    coherent_allow: [f64; CHANNELS],
    coherent_n: usize,
    coherent_t0_s: f64,
    changed: bool,
}

/// Regression samples used to learn the noise level before residual tests start (≈ 1 s).
const WARMUP_SAMPLES: u64 = 640;

impl ChannelMonitor {
    pub fn new(cfg: MonitorConfig) -> ChannelMonitor {
        ChannelMonitor {
            cfg,
            ch: [Channel {
                status: ChannelStatus::default(),
                clean_since_s: None,
                restarted_at_s: None,
            }; CHANNELS],
            noise_var: 0.0,
            noise_samples: 0,
            coherent: [Complex::new(0.0, 0.0); CHANNELS],
            coherent_allow: [0.0; CHANNELS],
            coherent_n: 0,
            coherent_t0_s: 0.0,
            changed: false,
        }
    }

    /// How well the sensors' calibration is known from now on (see [`MonitorConfig`]).
    pub fn set_tolerance(&mut self, gain_rel: f64, misalignment_rad: f64) {
        self.cfg.gain_tolerance_rel = gain_rel;
        self.cfg.misalignment_tolerance_rad = misalignment_rad;
    }

    /// Which channels the fit may use now.
    pub fn in_use(&self, t_s: f64) -> [bool; CHANNELS] {
        std::array::from_fn(|c| {
            let ch = &self.ch[c];
            ch.status.fault == channel_fault::NONE && ch.restarted_at_s.is_none_or(|t| t_s >= t + self.cfg.settle_s)
        })
    }

    pub fn status(&self) -> [ChannelStatus; CHANNELS] {
        self.ch.map(|c| c.status)
    }

    pub fn any_flagged(&self) -> bool {
        self.ch.iter().any(|c| c.status.fault != channel_fault::NONE)
    }

    /// True once after the set of flagged channels changed.
    pub fn take_changed(&mut self) -> bool {
        std::mem::take(&mut self.changed)
    }

    fn flag(&mut self, c: usize, fault: u32, t_s: f64, statistic: f64) {
        let ch = &mut self.ch[c];
        if ch.status.fault == channel_fault::NONE {
            ch.status.since_s = t_s;
            self.changed = true;
            tracing::warn!(
                channel = c,
                fault = channel_fault::name(fault),
                t_s,
                statistic,
                "sensor channel flagged"
            );
        }
        ch.status.fault = fault;
        ch.status.statistic = statistic;
        ch.clean_since_s = None;
    }

    /// Direct checks from the raw samples: NaN and flat lines. Returns lanes whose filter state
    /// must restart (their input had NaN replaced by zeros).
    pub fn check_raw(&mut self, facts: &RawFrameCheck, t_s: f64) -> [bool; CHANNELS] {
        let mut restart = [false; CHANNELS];
        for c in 0..CHANNELS {
            if facts.dropped_out(c) {
                self.flag(c, channel_fault::DROPOUT, t_s, f64::INFINITY);
                restart[c] = true;
                self.ch[c].restarted_at_s = Some(t_s);
            } else if facts.flat(c) {
                self.flag(c, channel_fault::STUCK, t_s, f64::INFINITY);
            }
        }
        restart
    }

    /// Residual tests over one frame's regression samples (`raw[i]` channel values, `psi[i]`
    /// exciter phase). `resolve(candidates)` returns, among channels marked in `candidates`,
    /// the one whose exclusion leaves the equation of motion most consistent. Returns true if
    /// the set of channels in use changed.
    pub fn check_residuals(
        &mut self,
        fit: &mut RigidFit,
        raw: &[ChannelVector],
        psi: &[f64],
        t_s: f64,
        resolve: &mut Resolver<'_>,
    ) -> bool {
        let n = raw.len();
        if n == 0 {
            return false;
        }
        let mut any_change = false;
        // Up to two faults per frame: flag, refit, test again.
        for _ in 0..2 {
            if !fit.set_in_use(self.in_use(t_s)) {
                return any_change;
            }
            let mut energy = [0.0f64; CHANNELS];
            for x in raw {
                let r = fit.residual(x, &fit.dof(x));
                for c in 0..CHANNELS {
                    energy[c] += r[c] * r[c];
                }
            }
            let allow = self.allowance(fit, raw);
            let warm = self.noise_samples >= WARMUP_SAMPLES && self.noise_var > 0.0;
            let stat: [f64; CHANNELS] = std::array::from_fn(|c| {
                let g = fit.residual_gain(c);
                if fit.in_use()[c] && g > 1e-6 && warm {
                    (energy[c] - allow[c]).max(0.0) / (g * self.noise_var)
                } else {
                    0.0
                }
            });
            let nf = n as f64;
            // Σ r² / (g σ²) of a healthy channel is χ² with n degrees of freedom.
            let limit = chi2_quantile(n, self.cfg.fault_p_value);
            let (jmax, tmax) = argmax(&stat);
            if warm && tmax > limit {
                let candidates: [bool; CHANNELS] = std::array::from_fn(|c| stat[c] >= 0.8 * tmax);
                let pick = if candidates.iter().filter(|&&b| b).count() == 1 {
                    Some(jmax)
                } else {
                    resolve(&candidates, fit.in_use()).or(Some(jmax))
                };
                if let Some(c) = pick {
                    // In standard deviations of χ²_n, for the report.
                    let sigmas = (tmax - nf) / (2.0 * nf).sqrt();
                    self.flag(c, channel_fault::INCONSISTENT, t_s, sigmas);
                    self.reset_coherent(t_s);
                    any_change = true;
                    continue;
                }
            }
            // No gross fault: learn the noise level (median over channels: robust to one bad one).
            let mut per: [f64; CHANNELS] = [f64::NAN; CHANNELS];
            let mut k = 0;
            for c in 0..CHANNELS {
                let g = fit.residual_gain(c);
                if fit.in_use()[c] && g > 0.1 {
                    per[k] = energy[c] / (g * nf);
                    k += 1;
                }
            }
            if k >= 3 {
                let slice = &mut per[..k];
                slice.sort_by(f64::total_cmp);
                // Median of χ²_n/n is below its mean 1 by about 2/(3n): correct for it.
                let med = slice[k / 2] / (1.0 - 2.0 / (9.0 * nf)).powi(3);
                // Running mean while warming up, then a slow exponential average.
                let rate = if self.noise_samples < WARMUP_SAMPLES {
                    nf / (self.noise_samples as f64 + nf)
                } else {
                    0.01
                };
                self.noise_var += rate * (med - self.noise_var);
                self.noise_samples += n as u64;
            }
            // Coherent test at the exciter harmonic, over a window.
            for (x, &p) in raw.iter().zip(psi) {
                let r = fit.residual(x, &fit.dof(x));
                let e = Complex::from_polar(1.0, -p);
                for c in 0..CHANNELS {
                    self.coherent[c] += e * r[c];
                }
            }
            for c in 0..CHANNELS {
                self.coherent_allow[c] += allow[c];
            }
            self.coherent_n += n;
            if t_s - self.coherent_t0_s >= self.cfg.window_s && warm {
                let m = self.coherent_n as f64;
                let hstat: [f64; CHANNELS] = std::array::from_fn(|c| {
                    let g = fit.residual_gain(c);
                    if fit.in_use()[c] && g > 1e-6 {
                        // |Σ r e^{-iψ}|² has mean g σ² m under no fault (two real dof). A
                        // harmonic residual of energy Σ r² within the tolerance contributes at
                        // most (m/2)·Σ r² to it.
                        let allowed = 0.5 * m * self.coherent_allow[c];
                        (self.coherent[c].norm_sqr() - allowed).max(0.0) / (g * self.noise_var * m)
                    } else {
                        0.0
                    }
                });
                let (hj, hmax) = argmax(&hstat);
                // Of a healthy channel this is χ²₂/2, exponential: P(> x) = e^{−x}.
                if hmax > -self.cfg.fault_p_value.ln() {
                    let candidates: [bool; CHANNELS] = std::array::from_fn(|c| hstat[c] >= 0.8 * hmax);
                    let pick = if candidates.iter().filter(|&&b| b).count() == 1 {
                        Some(hj)
                    } else {
                        resolve(&candidates, fit.in_use()).or(Some(hj))
                    };
                    if let Some(c) = pick {
                        self.flag(c, channel_fault::INCONSISTENT, t_s, hmax);
                        any_change = true;
                    }
                }
                self.reset_coherent(t_s);
                if any_change {
                    continue;
                }
            }
            break;
        }
        self.check_readmission(fit, raw, t_s);
        any_change
    }

    /// Per channel: Σ over the samples of the residual variance the calibration tolerance
    /// allows (×TOLERANCE_SIGMAS²). A gain error shows as that channel's own value, a
    /// misalignment as the other two axes of its support; both spread through the fit.
    fn allowance(&self, fit: &RigidFit, raw: &[ChannelVector]) -> [f64; CHANNELS] {
        let (g2, m2) = (
            self.cfg.gain_tolerance_rel * self.cfg.gain_tolerance_rel,
            self.cfg.misalignment_tolerance_rad * self.cfg.misalignment_tolerance_rad,
        );
        let mut out = [0.0; CHANNELS];
        if g2 == 0.0 && m2 == 0.0 {
            return out;
        }
        let k2 = TOLERANCE_SIGMAS * TOLERANCE_SIGMAS;
        for x in raw {
            let mut ev = ChannelVector::zeros();
            for s in 0..CHANNELS / 3 {
                let sq = [
                    x[3 * s] * x[3 * s],
                    x[3 * s + 1] * x[3 * s + 1],
                    x[3 * s + 2] * x[3 * s + 2],
                ];
                let all = sq[0] + sq[1] + sq[2];
                for a in 0..3 {
                    ev[3 * s + a] = g2 * sq[a] + m2 * (all - sq[a]);
                }
            }
            let rv = fit.residual_var_from(&ev);
            for c in 0..CHANNELS {
                out[c] += k2 * rv[c];
            }
        }
        out
    }

    fn reset_coherent(&mut self, t_s: f64) {
        self.coherent = [Complex::new(0.0, 0.0); CHANNELS];
        self.coherent_allow = [0.0; CHANNELS];
        self.coherent_n = 0;
        self.coherent_t0_s = t_s;
    }

    /// A flagged channel whose deviation from the others' rigid-body motion has stayed at the
    /// noise level for `readmit_s` is used again.
    fn check_readmission(&mut self, fit: &RigidFit, raw: &[ChannelVector], t_s: f64) {
        if !fit.is_determined() || self.noise_var <= 0.0 {
            return;
        }
        for c in 0..CHANNELS {
            let fault = self.ch[c].status.fault;
            if fault == channel_fault::NONE || fit.in_use()[c] {
                continue;
            }
            let mut e = 0.0;
            for x in raw {
                let r = fit.residual(x, &fit.dof(x));
                e += r[c] * r[c];
            }
            let allow = self.allowance(fit, raw)[c];
            // Prediction error of an unused channel: noise of its own plus that of the fit.
            let clean = (e - allow).max(0.0) / (2.0 * self.noise_var) < chi2_quantile(raw.len(), 1e-3);
            let ch = &mut self.ch[c];
            if !clean {
                ch.clean_since_s = None;
                continue;
            }
            let since = *ch.clean_since_s.get_or_insert(t_s);
            if t_s - since >= self.cfg.readmit_s {
                tracing::info!(channel = c, t_s, "sensor channel consistent again: back in use");
                ch.status = ChannelStatus::default();
                ch.clean_since_s = None;
                self.changed = true;
            }
        }
    }
}

fn argmax(x: &[f64; CHANNELS]) -> (usize, f64) {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, &v) in x.iter().enumerate() {
        if v > best.1 {
            best = (i, v);
        }
    }
    best
}
