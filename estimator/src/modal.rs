//! Suspension modes from the ambient response (issue 15 item 3): covariance-driven stochastic
//! subspace identification (SSI-cov; Peeters & De Roeck, MSSP 13, 1999) over a window of the
//! order-free residual ([`crate::orders`]), decimated to a few times the highest mode.
//!
//! Output covariances R_i = E[y_{k+i} y_kᵀ] fill a block Hankel matrix H = O·Γ (observability
//! times controllability); its leading singular vectors give O, the shift structure of O gives
//! the discrete state matrix A, and A's eigenvalues λ the poles s = ln λ / Δt: frequency |s|/2π,
//! damping −Re s/|s|. A pole is kept when it is stable across model orders (the stabilisation
//! diagram), which separates the structural poles from the noise's.
//!
//! Each stable pole carries its shape over the channels, C·v, for telling the modes apart by
//! their shapes (the modal assurance criterion, [`ModalPole::mac`]).
//!
//! Runs per window (seconds of data), not per sample: it allocates.

use nalgebra::{Complex, DMatrix, DVector};
use springwatch_model::CHANNELS;

/// One identified mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModalPole {
    pub freq_hz: f64,
    pub damping_ratio: f64,
    /// The mode's shape over the twelve channels (complex; unit norm), where the method gives
    /// one (SSI-cov does, FDD does not: zeros).
    pub shape: [Complex<f64>; CHANNELS],
    /// How far the pole's frequency and damping ratio stray over the model orders it is stable
    /// across, from the values above (their medians over the orders); zero where the method has
    /// no orders (FDD).
    pub order_spread_hz: f64,
    pub order_spread_damping: f64,
}

impl ModalPole {
    fn without_shape(freq_hz: f64, damping_ratio: f64) -> ModalPole {
        ModalPole {
            freq_hz,
            damping_ratio,
            shape: [Complex::new(0.0, 0.0); CHANNELS],
            order_spread_hz: 0.0,
            order_spread_damping: 0.0,
        }
    }

    /// Modal assurance criterion against a real shape over the channels: 1 for the same shape,
    /// 0 for an orthogonal one.
    pub fn mac(&self, other: &[f64; CHANNELS]) -> f64 {
        let dot: Complex<f64> = self.shape.iter().zip(other).map(|(a, b)| a * *b).sum();
        let na: f64 = self.shape.iter().map(|a| a.norm_sqr()).sum();
        let nb: f64 = other.iter().map(|b| b * b).sum();
        if na > 0.0 && nb > 0.0 {
            dot.norm_sqr() / (na * nb)
        } else {
            0.0
        }
    }
}

/// SSI-cov settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SsiSettings {
    /// Block rows (and columns) of the Hankel matrix: lags 1..2·rows are used.
    pub block_rows: usize,
    /// Model orders tried (state dimension, even: two per mode), lowest first.
    pub orders: [usize; 4],
    /// Band the modes are looked for in, Hz.
    pub band_hz: (f64, f64),
    /// Largest damping ratio taken for a structural mode.
    pub max_damping: f64,
    /// Stability between consecutive orders: relative frequency and damping change.
    pub stable_freq_rel: f64,
    pub stable_damping_rel: f64,
}

impl Default for SsiSettings {
    fn default() -> SsiSettings {
        SsiSettings {
            block_rows: 20,
            orders: [20, 24, 28, 32],
            band_hz: (0.5, 10.0),
            max_damping: 0.2,
            stable_freq_rel: 0.02,
            stable_damping_rel: 0.5,
        }
    }
}

/// The poles of `y` (samples × twelve channels, Δt apart) stable over all of `cfg.orders`,
/// lowest frequency first: frequency and damping the medians over the orders ([`over_orders`]),
/// shape the highest order's. Empty if the data are too short.
pub fn ssi_cov(y: &[[f64; CHANNELS]], dt_s: f64, cfg: &SsiSettings) -> Vec<ModalPole> {
    let p = cfg.block_rows;
    let l = CHANNELS;
    if p < 2 || y.len() < 10 * 2 * p {
        return Vec::new();
    }
    let r = covariances(y, 2 * p);
    // H: block (a, b) = R_{a+b+1}.
    let mut h = DMatrix::<f64>::zeros(p * l, p * l);
    for a in 0..p {
        for b in 0..p {
            h.view_mut((a * l, b * l), (l, l)).copy_from(&r[a + b + 1]);
        }
    }
    let svd = h.svd(true, false);
    let Some(u) = svd.u else { return Vec::new() };
    let mut idx: Vec<usize> = (0..svd.singular_values.len()).collect();
    idx.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));

    let mut per_order: Vec<Vec<ModalPole>> = Vec::new();
    let highest = cfg.orders.len() - 1;
    for (k, &n) in cfg.orders.iter().enumerate() {
        let n = n.min(idx.len());
        let mut o = DMatrix::<f64>::zeros(p * l, n);
        for (c, &i) in idx.iter().take(n).enumerate() {
            let s = svd.singular_values[i].sqrt();
            o.set_column(c, &(u.column(i) * s));
        }
        let up = o.rows(0, (p - 1) * l).into_owned();
        let down = o.rows(l, (p - 1) * l).into_owned();
        let Ok(up_pinv) = up.pseudo_inverse(1e-12) else {
            continue;
        };
        let a = up_pinv * down;
        // Shapes only where they are reported: the highest order's poles.
        let c = (k == highest).then(|| o.rows(0, l).into_owned());
        per_order.push(poles(&a, c.as_ref(), dt_s, cfg));
    }
    let Some(last) = per_order.last() else {
        return Vec::new();
    };
    // Stable: a pole with a match in every lower order.
    let mut stable: Vec<ModalPole> = last
        .iter()
        .filter_map(|q| over_orders(q, &per_order[..per_order.len() - 1], cfg))
        .collect();
    stable.sort_by(|a, b| a.freq_hz.total_cmp(&b.freq_hz));
    stable
}

/// The highest order's pole `q` as it is across all the orders: `None` unless each lower one
/// has a match (within `stable_*_rel`), else the median frequency and damping of the chain of
/// nearest matches, and how far the chain strays from them. A pole that moves with the model
/// order is no better known than that move (estimator/README.md "Suspension modes"), and the
/// median resists one order's pole pulled by a noise pole beside it.
fn over_orders(q: &ModalPole, lower: &[Vec<ModalPole>], cfg: &SsiSettings) -> Option<ModalPole> {
    let matches = |m: &&ModalPole| {
        (m.freq_hz / q.freq_hz - 1.0).abs() < cfg.stable_freq_rel
            && (m.damping_ratio / q.damping_ratio - 1.0).abs() < cfg.stable_damping_rel
    };
    let mut chain: Vec<(f64, f64)> = vec![(q.freq_hz, q.damping_ratio)];
    for poles in lower {
        let nearest = poles
            .iter()
            .filter(matches)
            .min_by(|a, b| (a.freq_hz - q.freq_hz).abs().total_cmp(&(b.freq_hz - q.freq_hz).abs()))?;
        chain.push((nearest.freq_hz, nearest.damping_ratio));
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        0.5 * (v[(v.len() - 1) / 2] + v[v.len() / 2])
    };
    let freq_hz = median(chain.iter().map(|c| c.0).collect());
    let damping_ratio = median(chain.iter().map(|c| c.1).collect());
    let stray =
        |f: fn(&(f64, f64)) -> f64, centre: f64| chain.iter().map(|c| (f(c) - centre).abs()).fold(0.0, f64::max);
    Some(ModalPole {
        freq_hz,
        damping_ratio,
        order_spread_hz: stray(|c| c.0, freq_hz),
        order_spread_damping: stray(|c| c.1, damping_ratio),
        ..*q
    })
}

/// R_i for i = 0..=max_lag of the mean-removed data. Flat row-major accumulators: this is the
/// part of a window's cost that grows with its length (lags × samples × 144).
fn covariances(y: &[[f64; CHANNELS]], max_lag: usize) -> Vec<DMatrix<f64>> {
    let n = y.len();
    let mut mean = [0.0; CHANNELS];
    for s in y {
        for (m, v) in mean.iter_mut().zip(s) {
            *m += v / n as f64;
        }
    }
    let centred: Vec<[f64; CHANNELS]> = y.iter().map(|s| std::array::from_fn(|c| s[c] - mean[c])).collect();
    (0..=max_lag)
        .map(|lag| {
            let mut acc = [0.0f64; CHANNELS * CHANNELS];
            for (a, b) in centred[lag..].iter().zip(&centred[..n - lag]) {
                for (i, ai) in a.iter().enumerate() {
                    let row = &mut acc[i * CHANNELS..(i + 1) * CHANNELS];
                    for (r, bj) in row.iter_mut().zip(b) {
                        *r += ai * bj;
                    }
                }
            }
            let scale = 1.0 / (n - lag) as f64;
            DMatrix::from_row_slice(CHANNELS, CHANNELS, &acc).map(|v| v * scale)
        })
        .collect()
}

/// The physical poles of the discrete state matrix: upper half plane, in band, damped. With
/// the output matrix `c` (the first block row of O), each pole's shape over the channels is
/// C·v for its eigenvector v.
fn poles(a: &DMatrix<f64>, c: Option<&DMatrix<f64>>, dt_s: f64, cfg: &SsiSettings) -> Vec<ModalPole> {
    let cc = c.map(|c| c.map(|x| Complex::new(x, 0.0)));
    a.complex_eigenvalues()
        .iter()
        .filter(|lam| lam.im > 0.0)
        .filter_map(|lam: &Complex<f64>| {
            let s = lam.ln() / dt_s;
            let w = s.norm();
            let mut pole = ModalPole::without_shape(w / std::f64::consts::TAU, -s.re / w);
            let in_band = (cfg.band_hz.0..=cfg.band_hz.1).contains(&pole.freq_hz);
            if !(in_band && pole.damping_ratio > 0.0 && pole.damping_ratio < cfg.max_damping) {
                return None;
            }
            if let Some(cc) = cc.as_ref()
                && let Some(v) = eigenvector(a, *lam)
            {
                let phi = cc * v;
                let norm = phi.norm();
                if norm > 0.0 {
                    for (dst, src) in pole.shape.iter_mut().zip(phi.iter()) {
                        *dst = src / norm;
                    }
                }
            }
            Some(pole)
        })
        .collect()
}

/// The eigenvector of `a` for its eigenvalue `lam`, by inverse iteration (nalgebra has no
/// general eigenvectors): a few solves with A − λI, λ nudged off the exact eigenvalue.
fn eigenvector(a: &DMatrix<f64>, lam: Complex<f64>) -> Option<DVector<Complex<f64>>> {
    let n = a.nrows();
    let shift = lam + Complex::new(1e-10, 1e-10) * lam.norm().max(1e-300);
    let m = DMatrix::from_fn(n, n, |i, j| {
        Complex::new(a[(i, j)], 0.0) - if i == j { shift } else { Complex::new(0.0, 0.0) }
    });
    let lu = m.lu();
    let mut v = DVector::from_element(n, Complex::new(1.0, 0.0));
    for _ in 0..3 {
        v = lu.solve(&v)?;
        let norm = v.norm();
        if !(norm.is_finite() && norm > 0.0) {
            return None;
        }
        v /= Complex::new(norm, 0.0);
    }
    Some(v)
}

/// The comparison method (estimator/README.md "Suspension modes"): frequency domain
/// decomposition (Brincker et al., Smart Mater. Struct. 10, 2001). The 12 × 12 cross-spectral
/// matrix G(f) by Welch (Hann, half overlap, `segment` samples) on a grid `step_hz` apart; its
/// first singular value peaks at the modes (the second at a close mode's partner). Frequencies
/// are the peaks, refined by a parabola through the log of three grid points; damping is the
/// half-power width of the first singular value, which the segment's resolution bounds from
/// below (f_s / segment).
pub fn fdd_peaks(
    y: &[[f64; CHANNELS]],
    dt_s: f64,
    segment: usize,
    band_hz: (f64, f64),
    step_hz: f64,
) -> Vec<ModalPole> {
    let fs = 1.0 / dt_s;
    let freqs: Vec<f64> = (0..)
        .map(|i| band_hz.0 + i as f64 * step_hz)
        .take_while(|f| *f <= band_hz.1)
        .collect();
    if y.len() < 2 * segment || freqs.len() < 3 {
        return Vec::new();
    }
    let window: Vec<f64> = (0..segment)
        .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / segment as f64).cos())
        .collect();
    let starts: Vec<usize> = (0..)
        .map(|k| k * segment / 2)
        .take_while(|s| s + segment <= y.len())
        .collect();
    let mut s1 = Vec::with_capacity(freqs.len());
    let mut s2 = Vec::with_capacity(freqs.len());
    for &f in &freqs {
        let mut g = DMatrix::<Complex<f64>>::zeros(CHANNELS, CHANNELS);
        for &st in &starts {
            let mut x = [Complex::new(0.0, 0.0); CHANNELS];
            for (i, w) in window.iter().enumerate() {
                let ph = Complex::from_polar(*w, -std::f64::consts::TAU * f * i as f64 / fs);
                for (xc, v) in x.iter_mut().zip(&y[st + i]) {
                    *xc += ph * *v;
                }
            }
            for a in 0..CHANNELS {
                for b in 0..CHANNELS {
                    g[(a, b)] += x[a] * x[b].conj();
                }
            }
        }
        let sv = g.singular_values();
        let mut v: Vec<f64> = sv.iter().copied().collect();
        v.sort_by(|a, b| b.total_cmp(a));
        s1.push(v[0]);
        s2.push(v[1]);
    }
    let mut out = Vec::new();
    let median = {
        let mut m = s1.clone();
        m.sort_by(|a, b| a.total_cmp(b));
        m[m.len() / 2]
    };
    for curve in [&s1, &s2] {
        for i in 1..freqs.len() - 1 {
            let (a, b, c) = (curve[i - 1].ln(), curve[i].ln(), curve[i + 1].ln());
            // A peak of its own curve, standing 10 dB above the typical first singular value.
            if !(b > a && b >= c && curve[i] > 10.0 * median) {
                continue;
            }
            let shift = 0.5 * (a - c) / (a - 2.0 * b + c);
            let freq_hz = freqs[i] + shift * step_hz;
            // Half-power points of this curve around the peak.
            let half = curve[i] / 2.0;
            let lo = (0..i).rev().find(|&j| curve[j] < half).map(|j| freqs[j]);
            let hi = (i + 1..freqs.len()).find(|&j| curve[j] < half).map(|j| freqs[j]);
            let (Some(lo), Some(hi)) = (lo, hi) else { continue };
            let pole = ModalPole::without_shape(freq_hz, (hi - lo) / (2.0 * freq_hz));
            // The second curve's peaks count only where the first has none (a close pair).
            if out
                .iter()
                .any(|q: &ModalPole| (q.freq_hz / freq_hz - 1.0).abs() < 0.005)
            {
                continue;
            }
            out.push(pole);
        }
    }
    out.sort_by(|a, b| a.freq_hz.total_cmp(&b.freq_hz));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pole_over_the_orders_is_their_median_and_as_uncertain_as_it_strays() {
        let cfg = SsiSettings::default();
        let q = ModalPole::without_shape(4.40, 0.020);
        // Lower orders, each with a noise pole beside the mode and one far off.
        let lower: Vec<Vec<ModalPole>> = [(4.36, 0.021), (4.41, 0.019), (4.39, 0.022)]
            .iter()
            .map(|&(f, z)| vec![ModalPole::without_shape(9.0, z), ModalPole::without_shape(f, z)])
            .collect();
        let p = over_orders(&q, &lower, &cfg).expect("stable over the orders");
        // Chain 4.36, 4.39, 4.40, 4.41: median 4.395, the farthest 0.035 away.
        assert!((p.freq_hz - 4.395).abs() < 1e-12, "{p:?}");
        assert!((p.order_spread_hz - 0.035).abs() < 1e-12, "{p:?}");
        // Chain 0.019, 0.020, 0.021, 0.022: median 0.0205, the farthest 0.0015 away.
        assert!((p.damping_ratio - 0.0205).abs() < 1e-12, "{p:?}");
        assert!((p.order_spread_damping - 0.0015).abs() < 1e-12, "{p:?}");

        // An order without the pole (4 % off is beyond `stable_freq_rel`): not stable.
        let mut missing = lower.clone();
        missing[1] = vec![ModalPole::without_shape(4.58, 0.02)];
        assert_eq!(over_orders(&q, &missing, &cfg), None);
        // The highest order alone is its own median, with nothing to stray over.
        let alone = over_orders(&q, &[], &cfg).expect("one order");
        assert_eq!((alone.freq_hz, alone.order_spread_hz), (4.40, 0.0));
    }
}
