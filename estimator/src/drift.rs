//! Commissioned: what the calibration's own uncertainty does to a change away from the
//! reference state (estimator/README.md "Away from the reference state"; issue 13).
//!
//! Commissioning knows each quantity of the calibrated model to its σ (the baseline's
//! `*_sigma`). Whatever a calibration error ε does to the estimate at the reference state is in
//! the reference too, so the change there is clean. At another load the same ε leaves another
//! error in the estimator's equations. A steady-state estimate's sensitivity to a sensor gain is
//! hundreds of points per per cent (MODEL.md "Model errors dominate noise"), so even a 5 % load
//! step leaves x and z groups a few points off with a statistical σ of tenths: a confident wrong
//! number.
//!
//! Per calibration error (its 1σ) the harmonic regression's equation error e is worked out at
//! the current load and at the reference load, with the springs at their reference. Their
//! difference, regressed as the estimator does (crate::sensitivity::shift_of_equation_error), is
//! D: what a fit of the new data alone would take in. The reference's own share of each error
//! is left out of D: at the reference the run-up, not the harmonic, set the directions the
//! harmonic barely sees, so the single-frequency inversion's share there would be an artefact
//! (it made σ of a well-sized k1y 1.3 % on a light-damping screen).
//!
//! The tracker's estimate takes D in as far as its own data carry it:
//! δθ = G·D·ε + (I − G)·δθ_prior, G = (ΣA + P)⁻¹ΣA (crate::tracker::Tracker::data_gain), the
//! prior's part being what the segment before had. This keeps δθ = T·ε, linear in ε, with T
//! carried from segment to segment; the published σ adds wᵀ·T·Tᵀ·w (the terms' correlations
//! across parameters are kept).

use nalgebra::Complex;
use springwatch_model::{CHANNELS, DOF, SUPPORTS, ScreenModel};

use crate::layout::{PMAX, ParamLayout};
use crate::linalg::{Mat, Vecp};
use crate::sensitivity::{CVec6, HarmonicRegression, axis_error, gain_error, harmonic_rows, through_sensors};

/// The six complex equation errors of the estimator's harmonic regression.
type EquationError = [Complex<f64>; DOF];

/// Calibration errors followed: force, tach phase, Rayleigh α, each group's β, Jx..Jz, each
/// channel's gain, each support's three axes.
pub const TERMS: usize = 3 + PMAX + 3 + CHANNELS + 3 * SUPPORTS;

/// The ridge of the regression: only what no single frequency sees at all stays put.
const UNSEEN_RIDGE: f64 = 1e-10;

/// The mass moved by more than this (relative to nominal) since D was worked out: work it out
/// again (D changes smoothly with the load).
const RESTATE_REL: f64 = 2e-3;

/// How well commissioning knows each quantity of the calibrated model (1σ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationSigma {
    pub force_rel: f64,
    pub tach_phase_rad: f64,
    pub alpha_per_s: f64,
    /// Per group (layout order), s.
    pub group_beta_s: [f64; PMAX],
    pub inertia_kg_m2: [f64; 3],
    /// Per channel, relative.
    pub gain_rel: [f64; CHANNELS],
    /// Per support, rad (each axis).
    pub misalignment_rad: [f64; SUPPORTS],
}

/// One calibration error moved by its σ in the plant the estimator does not know about.
#[derive(Debug, Clone, Copy)]
enum Error {
    Force,
    Tach,
    Alpha,
    Beta(usize),
    Inertia(usize),
    Gain(usize),
    Axis(usize, usize),
}

impl Error {
    fn of_term(k: usize) -> Error {
        const BETA: usize = 3;
        const INERTIA: usize = BETA + PMAX;
        const GAIN: usize = INERTIA + 3;
        const AXIS: usize = GAIN + CHANNELS;
        match k {
            0 => Error::Force,
            1 => Error::Tach,
            2 => Error::Alpha,
            k if k < INERTIA => Error::Beta(k - BETA),
            k if k < GAIN => Error::Inertia(k - INERTIA),
            k if k < AXIS => Error::Gain(k - GAIN),
            k => Error::Axis((k - AXIS) / 3, (k - AXIS) % 3),
        }
    }
}

/// The drift of a commissioned estimate: T (per calibration error, the estimate's shift) as the
/// tracker carries it, and the covariance it adds.
#[derive(Debug, Clone)]
pub struct CalibrationDrift {
    sigma: CalibrationSigma,
    /// Each calibration error's equation error at the reference state.
    at_reference: [EquationError; TERMS],
    reference: Vecp,
    /// D: shifts at `state` less those at the reference.
    d: [Vecp; TERMS],
    state: Vecp,
    /// T of the current segment, and of the segment before (the prior's).
    t: [Vecp; TERMS],
    t_prior: [Vecp; TERMS],
}

impl CalibrationDrift {
    /// None if the model has no steady response at rated speed.
    pub fn new(
        model: &ScreenModel,
        layout: &ParamLayout,
        sigma: CalibrationSigma,
        reference: &Vecp,
    ) -> Option<CalibrationDrift> {
        let mut at_reference = [[Complex::new(0.0, 0.0); DOF]; TERMS];
        equation_errors(model, layout, &sigma, reference, &mut at_reference)?;
        Some(CalibrationDrift {
            sigma,
            at_reference,
            reference: *reference,
            d: [Vecp::zeros(); TERMS],
            state: *reference,
            t: [Vecp::zeros(); TERMS],
            t_prior: [Vecp::zeros(); TERMS],
        })
    }

    /// Follows the estimate `theta` with the tracker's data gain G; returns the covariance
    /// (relative θ) the calibration's uncertainty adds to it. Allocates nothing.
    ///
    /// The state followed is the load (the mass), which moves by several per cent in normal
    /// operation; the springs are taken at their reference (estimator/README.md says what
    /// following them too did).
    pub fn update(&mut self, model: &ScreenModel, layout: &ParamLayout, theta: &Vecp, gain: &Mat) -> Mat {
        let n = layout.n;
        let m = layout.mass_index;
        if (theta[m] - self.state[m]).abs() > RESTATE_REL {
            let mut state = self.reference;
            state[m] = theta[m];
            let mut now = [[Complex::new(0.0, 0.0); DOF]; TERMS];
            if let Some(q0) = equation_errors(model, layout, &self.sigma, &state, &mut now)
                && let Some(regression) =
                    HarmonicRegression::at(model, layout, &q0, model.rated_speed_rad_s, UNSEEN_RIDGE)
            {
                for k in 0..TERMS {
                    let mut e = now[k];
                    for (x, r) in e.iter_mut().zip(&self.at_reference[k]) {
                        *x -= r;
                    }
                    self.d[k] = regression.shift(model, layout, &e);
                }
                self.state = state;
            }
        }
        let mut cov = Mat::zeros();
        for k in 0..TERMS {
            // T = G·D + (I − G)·T_prior.
            let mut t = self.t_prior[k];
            for i in 0..n {
                t[i] += (0..n)
                    .map(|j| gain[(i, j)] * (self.d[k][j] - self.t_prior[k][j]))
                    .sum::<f64>();
            }
            self.t[k] = t;
            for i in 0..n {
                for j in 0..n {
                    cov[(i, j)] += t[i] * t[j];
                }
            }
        }
        cov
    }

    /// A change started a new segment: what the old one carried becomes its prior's drift.
    pub fn segment_restarted(&mut self) {
        self.t_prior = self.t;
    }
}

/// Steady response of the estimator's own model at θ with one calibration error in the plant
/// (none: `None`), measured through the sensors: H(θ)·q = f in the rows `invert` inverts, so
/// that `invert` gives θ back wherever the harmonic determines it.
fn response(
    model: &ScreenModel,
    layout: &ParamLayout,
    s: &CalibrationSigma,
    theta: &Vecp,
    error: Option<Error>,
    w: f64,
) -> Option<CVec6> {
    let iw = Complex::new(0.0, w);
    let (mut alpha, mut inertia_kg_m2) = (layout.rayleigh_alpha, layout.inertia_kg_m2);
    match error {
        Some(Error::Alpha) => alpha += s.alpha_per_s,
        Some(Error::Inertia(a)) => inertia_kg_m2[a] += s.inertia_kg_m2[a],
        _ => {}
    }
    let mut h = nalgebra::Matrix6::<Complex<f64>>::zeros();
    for (j, g) in layout.groups.iter().enumerate() {
        let beta = layout.group_beta[j]
            + if matches!(error, Some(Error::Beta(b)) if b == j) {
                s.group_beta_s[j]
            } else {
                0.0
            };
        let k = (Complex::new(1.0, 0.0) + iw * beta) * (theta[j] * g.nominal_n_per_m);
        h += (g.line * g.line.transpose()).map(|x| k * x);
    }
    let inertia = Complex::new(-w * w, 0.0) + iw * alpha;
    for r in 0..3 {
        h[(r, r)] += inertia * (layout.nominal_mass_kg * theta[layout.mass_index]);
    }
    for r in 3..DOF {
        h[(r, r)] += inertia * inertia_kg_m2[r - 3];
    }
    let f = (model.force_shape * model.force_amplitude_n(w)).map(|x| Complex::new(x, 0.0));
    let q = h.lu().solve(&f)?;
    Some(match error {
        Some(Error::Force) => q * Complex::new(1.0 + s.force_rel, 0.0),
        // The tach reads the phase plus δ: the response is seen δ late.
        Some(Error::Tach) => q * Complex::from_polar(1.0, -s.tach_phase_rad),
        Some(Error::Gain(c)) => through_sensors(model, &q, &gain_error(c, s.gain_rel[c])),
        Some(Error::Axis(sup, axis)) => through_sensors(model, &q, &axis_error(sup, axis, s.misalignment_rad[sup])),
        _ => q,
    })
}

/// Each calibration error's equation error in the harmonic regression at θ (rated speed): the
/// plant with that error, measured and regressed as the estimator does, at the true θ. Returns
/// the response without error (the instruments' phasor).
fn equation_errors(
    model: &ScreenModel,
    layout: &ParamLayout,
    s: &CalibrationSigma,
    theta: &Vecp,
    out: &mut [EquationError; TERMS],
) -> Option<CVec6> {
    let w = model.rated_speed_rad_s;
    let q0 = response(model, layout, s, theta, None, w)?;
    for (k, o) in out.iter_mut().enumerate() {
        let e = Error::of_term(k);
        if let Error::Beta(j) = e
            && j >= layout.groups.len()
        {
            *o = [Complex::new(0.0, 0.0); DOF];
            continue;
        }
        let q = response(model, layout, s, theta, Some(e), w)?;
        let (phi, y) = harmonic_rows(model, layout, &q, w);
        for r in 0..DOF {
            o[r] = y[r] - (0..layout.n).map(|i| phi[r][i] * theta[i]).sum::<Complex<f64>>();
        }
    }
    Some(q0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use springwatch_model::ScreenParams;

    fn sigma() -> CalibrationSigma {
        CalibrationSigma {
            force_rel: 1e-3,
            tach_phase_rad: 1e-4,
            alpha_per_s: 1e-3,
            group_beta_s: [1e-4; PMAX],
            inertia_kg_m2: [10.0; 3],
            gain_rel: [1e-3; CHANNELS],
            misalignment_rad: [1e-3; SUPPORTS],
        }
    }

    /// At the reference state the calibration's errors are in the reference: no drift. A load
    /// step moves the state, and the drift grows with it; a fully data-borne estimate (G = I)
    /// takes all of it, one resting on its prior (G = 0) keeps the prior's.
    #[test]
    fn the_drift_is_zero_at_the_reference_and_grows_with_the_load() {
        let screen = ScreenParams::slk3661w();
        let model = ScreenModel::new(&screen);
        let layout = ParamLayout::new(&model);
        let n = layout.n;
        let mut reference = Vecp::zeros();
        for i in 0..n {
            reference[i] = 1.0;
        }
        let mut drift = CalibrationDrift::new(&model, &layout, sigma(), &reference).expect("drift");
        let mut all_data = Mat::identity();
        crate::linalg::pad_identity(&mut all_data, n);
        let at_ref = drift.update(&model, &layout, &reference, &all_data);
        assert!(
            (0..n).all(|i| at_ref[(i, i)] == 0.0),
            "drift at the reference: {at_ref:?}"
        );
        let spread = |load: f64, drift: &mut CalibrationDrift, gain: &Mat| {
            let mut theta = reference;
            theta[layout.mass_index] *= 1.0 + load;
            let cov = drift.update(&model, &layout, &theta, gain);
            (0..layout.groups.len()).map(|i| cov[(i, i)].sqrt()).fold(0.0, f64::max)
        };
        let small = spread(0.01, &mut drift, &all_data);
        let large = spread(0.05, &mut drift, &all_data);
        assert!(small > 0.0 && large > 3.0 * small, "1 % load: {small}, 5 %: {large}");
        // All from the prior (G = 0): the prior's drift, zero here.
        let none = spread(0.05, &mut drift, &Mat::zeros());
        assert_eq!(none, 0.0);
        // The segment before had it all; a new segment resting on that prior keeps it.
        spread(0.05, &mut drift, &all_data);
        drift.segment_restarted();
        let kept = spread(0.05, &mut drift, &Mat::zeros());
        assert!((kept - large).abs() <= 1e-12 * large, "{kept} against {large}");
    }
}
