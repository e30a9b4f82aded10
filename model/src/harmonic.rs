//! Least-squares fit of `x(t) ≈ c + A·sin ψ + B·cos ψ` over samples, for amplitudes measured from
//! a time series at a known phase ψ. An exact fit, so it needs no integer number of cycles.

use nalgebra::{Complex, Matrix3, Vector3};

/// Accumulates the normal equations of the fit; allocation-free.
#[derive(Debug, Clone, Copy, Default)]
pub struct HarmonicFit {
    ata: Matrix3<f64>,
    atx: Vector3<f64>,
    n: u64,
}

impl HarmonicFit {
    pub fn new() -> HarmonicFit {
        HarmonicFit::default()
    }

    #[inline]
    pub fn add(&mut self, phase_rad: f64, x: f64) {
        let (s, c) = phase_rad.sin_cos();
        let r = Vector3::new(1.0, s, c);
        self.ata.ger(1.0, &r, &r, 1.0);
        self.atx.axpy(x, &r, 1.0);
        self.n += 1;
    }

    pub fn samples(&self) -> u64 {
        self.n
    }

    /// The phasor P with x(t) ≈ c + Im(P e^{iψ}), i.e. P = A + iB; None before 3 samples or for
    /// a degenerate phase set.
    pub fn phasor(&self) -> Option<Complex<f64>> {
        let sol = self.ata.lu().solve(&self.atx)?;
        Some(Complex::new(sol[1], sol[2]))
    }

    /// |P|, the single amplitude.
    pub fn amplitude(&self) -> Option<f64> {
        self.phasor().map(|p| p.norm())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_phasor_over_a_fraction_of_a_cycle() {
        let mut f = HarmonicFit::new();
        let p = Complex::new(0.3, -1.2);
        for i in 0..200 {
            let psi = 0.01 * i as f64 + 0.4;
            let x = 2.0 + (p * Complex::from_polar(1.0, psi)).im;
            f.add(psi, x);
        }
        let got = f.phasor().expect("fit");
        assert!((got - p).norm() < 1e-9, "{got} vs {p}");
    }
}
