//! The signal front end shared by the online core (`crate::core`) and commissioning
//! (`crate::commission`): sample rate → decimation factor, the filter bank and the instrument
//! model for that rate, the raw per-channel data checks, the mean tach speed of a frame, and the
//! centred time and phase of a decimated sample (estimator/README.md "Signals").
//!
//! Both callers must see exactly the same signals, bit for bit, so the numerics live here once.
//! Where the two differ on purpose (the core turns ψ into sin ψ, cos ψ with the cheap
//! [`PhaseRotor`], commissioning with libm's `sin_cos`), the caller passes its own closure.

use springwatch_model::{CHANNELS, NewmarkError, ScreenModel};
use springwatch_wire::SensorFrame;

use crate::config::EstimatorConfig;
use crate::instrument::InstrumentModel;
use crate::svf::{Decimated, LANES, SvfBank, SvfCoefficients, fill_input};

/// Block-average decimation factor from the stream's sample rate to the regression rate.
pub fn decimation_factor(sample_rate_hz: f64, regression_rate_hz: f64) -> usize {
    ((sample_rate_hz / regression_rate_hz).round() as usize).max(1)
}

/// The state-variable filter bank with block-average decimation for `sample_rate_hz` (its
/// `factor()` is the decimation factor).
pub fn filter_bank(cfg: &EstimatorConfig, sample_rate_hz: f64) -> SvfBank {
    let decimation = decimation_factor(sample_rate_hz, cfg.regression_rate_hz);
    let dt = 1.0 / sample_rate_hz;
    SvfBank::new(SvfCoefficients::new(cfg.highpass_hz, dt), decimation)
}

/// Time step of the decimated (regression) samples, s.
pub fn regression_dt_s(sample_rate_hz: f64, decimation: usize) -> f64 {
    let dt = 1.0 / sample_rate_hz;
    decimation as f64 * dt
}

/// The instruments' model (the nominal screen's response to the filtered force), stepped at the
/// regression rate.
pub fn instrument_model(
    model: &ScreenModel,
    sample_rate_hz: f64,
    decimation: usize,
) -> Result<InstrumentModel, NewmarkError> {
    InstrumentModel::new(model, regression_dt_s(sample_rate_hz, decimation))
}

/// Mean tachometer speed over a (validated, non-empty) frame, rad/s: what the operating-phase
/// detector reads.
pub fn mean_tach_speed_rad_s(frame: &SensorFrame) -> f64 {
    let len = frame.len();
    frame.tach_speed_rad_s[..len].iter().map(|&s| s as f64).sum::<f64>() / len as f64
}

/// Where a decimated sample sits: the block average of the last `factor` inputs is centred
/// (factor − 1)/2 samples before the input that completed it.
#[derive(Debug, Clone, Copy)]
pub struct Centring {
    samples_back: f64,
}

impl Centring {
    pub fn new(decimation: usize) -> Centring {
        Centring {
            samples_back: (decimation as f64 - 1.0) / 2.0,
        }
    }

    /// Stream time of the block centre for the sample completed at input `index` of a frame
    /// starting at `t0_s`.
    #[inline]
    pub fn time_s(&self, t0_s: f64, index: usize, sample_rate_hz: f64) -> f64 {
        t0_s + (index as f64 - self.samples_back) / sample_rate_hz
    }

    /// Exciter phase at the block centre, from the phase `phase_rad` and speed at the input that
    /// completed it.
    #[inline]
    pub fn phase_rad(&self, phase_rad: f64, speed_rad_s: f64, sample_rate_hz: f64) -> f64 {
        phase_rad - speed_rad_s * self.samples_back / sample_rate_hz
    }
}

/// Per-channel raw-data facts of one frame, before any of its data are used: NaN samples
/// (dropouts) and the range (a flat output is stuck or dead).
#[derive(Debug, Clone, Copy)]
pub struct RawFrameCheck {
    pub nan_samples: [u32; CHANNELS],
    pub min: [f32; CHANNELS],
    pub max: [f32; CHANNELS],
    pub samples: usize,
}

impl Default for RawFrameCheck {
    fn default() -> Self {
        RawFrameCheck {
            nan_samples: [0; CHANNELS],
            min: [f32::INFINITY; CHANNELS],
            max: [f32::NEG_INFINITY; CHANNELS],
            samples: 0,
        }
    }
}

impl RawFrameCheck {
    pub fn reset(&mut self) {
        *self = RawFrameCheck::default();
    }

    #[inline]
    pub fn add(&mut self, c: usize, x: f32) {
        // Branch-free (the per-sample loop vectorises): f32::min/max ignore a NaN operand.
        self.nan_samples[c] += x.is_nan() as u32;
        self.min[c] = self.min[c].min(x);
        self.max[c] = self.max[c].max(x);
    }

    /// The channel dropped out (NaN) somewhere in the frame.
    pub fn dropped_out(&self, c: usize) -> bool {
        self.nan_samples[c] > 0
    }

    /// The channel's output did not move at all over a frame long enough to tell.
    pub fn flat(&self, c: usize) -> bool {
        self.samples >= 8 && self.max[c] == self.min[c]
    }
}

/// One decimated sample as it leaves the filter bank.
#[derive(Debug, Clone, Copy)]
pub struct FrameSample {
    /// Input sample of the frame that completed the block.
    pub index: usize,
    /// Tach speed Ω and angle ψ at that input, as used for the force (an unreadable tach as 0).
    pub speed_rad_s: f64,
    pub phase_rad: f64,
    pub dec: Decimated,
}

/// Runs one frame through the raw checks and the filter bank: `raw` is reset and filled,
/// `sin_cos` turns ψ into (sin ψ, cos ψ) for the force lanes, and `on_sample` receives every
/// decimated sample. Allocation-free.
#[inline]
pub fn filter_frame(
    svf: &mut SvfBank,
    frame: &SensorFrame,
    static_moment_kg_m: f64,
    raw: &mut RawFrameCheck,
    mut sin_cos: impl FnMut(f64) -> (f64, f64),
    mut on_sample: impl FnMut(&FrameSample),
) {
    raw.reset();
    let len = frame.len();
    raw.samples = len;
    let mut u = [0.0f64; LANES];
    let mut dec = Decimated::default();
    for i in 0..len {
        for (c, &x) in frame.accel_m_s2[i].iter().enumerate() {
            raw.add(c, x);
        }
        let (w, psi) = fill_input(frame, i, static_moment_kg_m, &mut sin_cos, &mut u);
        if svf.push(&u, &mut dec) {
            on_sample(&FrameSample {
                index: i,
                speed_rad_s: w,
                phase_rad: psi,
                dec,
            });
        }
    }
}

/// sin ψ and cos ψ of the tach angle, sample after sample: the angle advances by Ω/fs ≈ 0.01 rad,
/// so each sample rotates the previous pair by a short series instead of a libm `sin_cos` (a
/// quarter of the per-frame cost). Exact `sin_cos` at the first sample of a frame and whenever
/// the step is not small (angle wrap, tach glitch); the series' error is below 1e-16 per step.
#[derive(Debug, Default, Clone, Copy)]
pub struct PhaseRotor {
    last: Option<(f64, f64, f64)>,
}

impl PhaseRotor {
    #[inline]
    pub fn advance(&mut self, psi: f64) -> (f64, f64) {
        let (s, c) = match self.last {
            Some((p, s0, c0)) if (psi - p).abs() < 0.05 => {
                let d = psi - p;
                let d2 = d * d;
                let sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)));
                let cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)));
                (s0 * cd + c0 * sd, c0 * cd - s0 * sd)
            }
            _ => psi.sin_cos(),
        };
        self.last = Some((psi, s, c));
        (s, c)
    }
}

#[cfg(test)]
mod tests {
    use super::PhaseRotor;

    /// The rotor tracks libm within 1e-13 over a frame, through a 2π wrap and a tach jump.
    #[test]
    fn phase_rotor_matches_sin_cos() {
        let mut rot = PhaseRotor::default();
        let mut psi: f64 = 6.0;
        let mut worst = 0.0f64;
        for i in 0..4096 {
            psi += 93.12 / 10240.0;
            if psi > std::f64::consts::TAU {
                psi -= std::f64::consts::TAU;
            }
            if i == 2000 {
                psi += 1.0;
            }
            let (s, c) = rot.advance(psi);
            let (s0, c0) = psi.sin_cos();
            worst = worst.max((s - s0).abs()).max((c - c0).abs());
        }
        assert!(worst < 1e-13, "worst error {worst:e}");
    }
}
