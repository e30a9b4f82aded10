//! Tach-synchronous removal of the exciter orders (issue 15 item 2): what is left of the
//! accelerations is the ambient response, the suspension modes (MODEL.md "Suspension modes and
//! what ambient data can add").
//!
//! Per channel and per order k the line at k·Ω, a_k cos kψ + b_k sin kψ, is tracked by a
//! synchronous LMS canceller with the tachometer angle ψ as its reference (Widrow's adaptive
//! notch): the residual e = y − Σ_k (a_k cos kψ + b_k sin kψ) updates
//! (a_k, b_k) ← (a_k, b_k) + 2μ e (cos kψ, sin kψ). The notch sits exactly on k·Ω whatever the
//! speed does, because its reference is the measured angle: no frequency is guessed or
//! estimated. Its −3 dB width is μ·f_s/π Hz, and a line's amplitude settles with the time
//! constant 1/(μ f_s) s (1.6 s for a 0.2 Hz notch).
//!
//! Per sample: one sin/cos of ψ (the cheap [`PhaseRotor`]), the higher orders by complex
//! multiplication, and 12 × orders multiply-adds. Allocation-free.

use springwatch_model::CHANNELS;

use crate::front_end::PhaseRotor;

/// Orders removed at most (1×, 2×, … of the running speed).
pub const MAX_ORDERS: usize = 8;

/// The canceller of one stream.
#[derive(Debug, Clone)]
pub struct OrderRemover {
    orders: usize,
    /// 2μ of the LMS update.
    gain: f64,
    /// (cos, sin) weights per channel and order.
    weights: [[(f64, f64); MAX_ORDERS]; CHANNELS],
    rotor: PhaseRotor,
}

impl OrderRemover {
    /// Removes orders 1..=`orders` with notches `notch_width_hz` wide (−3 dB) at `sample_rate_hz`.
    pub fn new(orders: usize, notch_width_hz: f64, sample_rate_hz: f64) -> OrderRemover {
        let mu = std::f64::consts::PI * notch_width_hz / sample_rate_hz;
        OrderRemover {
            orders: orders.min(MAX_ORDERS),
            gain: 2.0 * mu,
            weights: [[(0.0, 0.0); MAX_ORDERS]; CHANNELS],
            rotor: PhaseRotor::default(),
        }
    }

    /// Forgets the tracked lines (after non-finite data reached the weights).
    pub fn reset(&mut self) {
        self.weights = [[(0.0, 0.0); MAX_ORDERS]; CHANNELS];
        self.rotor = PhaseRotor::default();
    }

    /// One sample of the twelve channels, at tach angle `psi_rad`: `accel` becomes the residual.
    #[inline]
    pub fn remove(&mut self, psi_rad: f64, accel: &mut [f64; CHANNELS]) {
        let (s1, c1) = self.rotor.advance(psi_rad);
        let mut refs = [(0.0, 0.0); MAX_ORDERS];
        let (mut c, mut s) = (c1, s1);
        for r in refs.iter_mut().take(self.orders) {
            *r = (c, s);
            // cos (k+1)ψ, sin (k+1)ψ from kψ and ψ.
            (c, s) = (c * c1 - s * s1, s * c1 + c * s1);
        }
        for (y, w) in accel.iter_mut().zip(self.weights.iter_mut()) {
            let mut e = *y;
            for (wk, rk) in w.iter().zip(&refs).take(self.orders) {
                e -= wk.0 * rk.0 + wk.1 * rk.1;
            }
            for (wk, rk) in w.iter_mut().zip(&refs).take(self.orders) {
                wk.0 += self.gain * e * rk.0;
                wk.1 += self.gain * e * rk.1;
            }
            *y = e;
        }
    }

    /// The amplitude of order `k` (1-based) on `channel` as tracked now, m/s²; `None` for an
    /// order or channel not tracked.
    pub fn amplitude(&self, channel: usize, k: usize) -> Option<f64> {
        if k == 0 || k > self.orders {
            return None;
        }
        let (a, b) = self.weights.get(channel)?[k - 1];
        Some(a.hypot(b))
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    use super::*;

    /// Power of `x` in a band around `f_hz` (a Goertzel-style DFT bin sum), for the checks.
    fn band_power(x: &[f64], fs: f64, f_lo: f64, f_hi: f64) -> f64 {
        let n = x.len();
        let df = fs / n as f64;
        let (k0, k1) = ((f_lo / df).floor() as usize, (f_hi / df).ceil() as usize);
        (k0..=k1)
            .map(|k| {
                let w = std::f64::consts::TAU * k as f64 / n as f64;
                let (mut re, mut im) = (0.0, 0.0);
                for (i, v) in x.iter().enumerate() {
                    let (s, c) = (w * i as f64).sin_cos();
                    re += v * c;
                    im -= v * s;
                }
                (re * re + im * im) / (n * n) as f64
            })
            .sum()
    }

    /// Three order lines that follow a drifting speed, on top of a lightly damped 2.4 Hz mode
    /// driven by noise (rms ≈ a tenth of the first order, as the ambient response of a running
    /// screen is well below its harmonic): the lines go (≥ 40 dB; 69–75 dB measured), the mode
    /// stays (its band power within 5 %).
    #[test]
    fn order_lines_go_and_the_suspension_mode_stays() {
        let fs = 1024.0;
        let n = (fs * 64.0) as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // The mode: a 2.4 Hz, ζ = 1.5 % resonator on white noise (bilinear-free, a simple
        // discrete second-order recursion).
        let (fm, zeta) = (2.4, 0.015);
        let r = (-zeta * std::f64::consts::TAU * fm / fs).exp();
        let th = std::f64::consts::TAU * fm / fs;
        let (a1, a2) = (2.0 * r * th.cos(), -r * r);
        let (mut m1, mut m2) = (0.0, 0.0);
        let mut mode = vec![0.0; n];
        for v in mode.iter_mut() {
            let w: f64 = StandardNormal.sample(&mut rng);
            let m = a1 * m1 + a2 * m2 + 1e-4 * w;
            (m2, m1) = (m1, m);
            *v = m;
        }
        let mut psi: f64 = 0.0;
        let mut remover = OrderRemover::new(3, 0.2, fs);
        let (mut before, mut after) = (vec![0.0; n], vec![0.0; n]);
        let settle = (fs * 16.0) as usize;
        for i in 0..n {
            // 93.12 rad/s ± 0.3 % drifting over a minute.
            let omega = 93.12 * (1.0 + 0.003 * (std::f64::consts::TAU * i as f64 / n as f64).sin());
            psi = (psi + omega / fs).rem_euclid(std::f64::consts::TAU);
            let lines = 3.0 * psi.sin() + 0.4 * (2.0 * psi + 0.5).sin() + 0.2 * (3.0 * psi + 1.0).cos();
            let mut accel = [0.0; CHANNELS];
            for (ch, a) in accel.iter_mut().enumerate() {
                *a = (1.0 + ch as f64 / 12.0) * lines + mode[i];
            }
            before[i] = accel[5];
            remover.remove(psi, &mut accel);
            after[i] = accel[5];
        }
        let (b, a) = (&before[settle..], &after[settle..]);
        for k in 1..=3 {
            let f = k as f64 * 93.12 / std::f64::consts::TAU;
            let (pb, pa) = (band_power(b, fs, f - 0.5, f + 0.5), band_power(a, fs, f - 0.5, f + 0.5));
            let db = 10.0 * (pb / pa).log10();
            assert!(db >= 40.0, "order {k}: only {db:.1} dB removed");
        }
        // The tracked amplitudes are the lines' (channel 5: 1 + 5/12 times the base line).
        let scale = 1.0 + 5.0 / 12.0;
        for (k, truth) in [(1, 3.0), (2, 0.4), (3, 0.2)] {
            let got = remover.amplitude(5, k).expect("tracked");
            assert!((got / (truth * scale) - 1.0).abs() < 0.01, "order {k}: {got}");
        }
        let (mb, ma) = (band_power(b, fs, 2.0, 2.8), band_power(a, fs, 2.0, 2.8));
        assert!(
            (ma / mb - 1.0).abs() < 0.05,
            "the mode band changed by {:.1} %",
            100.0 * (ma / mb - 1.0)
        );
    }
}
