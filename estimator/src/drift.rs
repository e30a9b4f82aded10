//! Commissioned: what the calibration's own uncertainty does to a change away from the
//! reference state (estimator/README.md "Away from the reference state"; issue 13).
//!
//! Commissioning knows each quantity of the calibrated model to its σ (the baseline's
//! `*_sigma`). Whatever a calibration error ε does to the estimate at the reference state is in
//! the reference too, so the change there is clean. At another state (a load step, a spring's
//! own change) the same ε leaves another error in the estimator's equations. A steady-state
//! estimate's sensitivity to a sensor gain is hundreds of points per per cent (MODEL.md "Model
//! errors dominate noise"), so even a 5 % load step leaves x and z groups a few points off with
//! a statistical σ of tenths: a confident wrong number.
//!
//! Per calibrated quantity (at its 1σ; the errors taken as independent) the harmonic
//! regression's equation error e is worked out at the current state and at the reference. Their
//! difference, regressed as the estimator does (crate::sensitivity::HarmonicRegression), is D:
//! what a fit of the new data alone would take in. The reference's own share of each error is
//! left out of D: at the reference the run-up, not the harmonic, set the directions the harmonic
//! barely sees, so the single-frequency inversion's share there would be an artefact (it made σ
//! of a well-sized k1y 1.3 % on a light-damping screen).
//!
//! The tracker's estimate takes D in as far as its own steady data carry it:
//! δθ = G_s·D·ε + (I − G)·δθ_prior, G = (ΣA + P)⁻¹ΣA and G_s the same of the steady blocks
//! alone (crate::tracker::Tracker::data_gain; a run-up or coast-down does not carry the
//! harmonic's error, MODEL.md "Transients are robust"), the prior's part being what the
//! segment before had. This keeps δθ = T·ε, linear in ε, with T
//! carried from segment to segment; the published σ adds wᵀ·T·Tᵀ·w (the terms' correlations
//! across parameters are kept).

use nalgebra::Complex;
use springwatch_model::{DOF, SUPPORTS, ScreenModel};

use crate::layout::{PMAX, ParamLayout};
use crate::linalg::{Mat, Vecp};
use crate::sensitivity::{CVec6, HarmonicRegression, entry_error, harmonic_rows, through_sensors};

/// The six complex equation errors of the estimator's harmonic regression.
type EquationError = [Complex<f64>; DOF];

/// Calibration quantities followed, in the commissioning fit's order without the stiffnesses
/// (crate::commission::parameters): the 36 entries of the four sensor corrections, each group's
/// damping, Jx..Jz, Rayleigh α, the exciter force's sin and cos factors.
pub const TERMS: usize = 9 * SUPPORTS + PMAX + 3 + 3;

/// The ridge of the regression: only what no single frequency sees at all stays put.
const UNSEEN_RIDGE: f64 = 1e-10;

/// A parameter moved by more than this (relative to nominal) since D was worked out: work it
/// out again (D changes smoothly with the state).
const RESTATE_REL: f64 = 2e-3;

/// One calibrated quantity, in the commissioning fit's units: each relative to the screen
/// file's value (a correction entry is E − I; the force's factors of sin ψ and cos ψ).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Term {
    /// Entry (row, col) of support `support`'s sensor correction (body = E · measured).
    Correction {
        support: usize,
        row: usize,
        col: usize,
    },
    /// Damping of spring group `g`, relative to the screen file's β·k.
    Damping(usize),
    Inertia(usize),
    Alpha,
    ForceSin,
    ForceCos,
}

const DAMPING: usize = 9 * SUPPORTS;
const INERTIA: usize = DAMPING + PMAX;
const AXES: [char; 3] = ['x', 'y', 'z'];

impl Term {
    pub fn of(k: usize) -> Term {
        match k {
            k if k < DAMPING => Term::Correction {
                support: k / 9,
                row: (k % 9) / 3,
                col: k % 3,
            },
            k if k < INERTIA => Term::Damping(k - DAMPING),
            k if k < INERTIA + 3 => Term::Inertia(k - INERTIA),
            k if k == INERTIA + 3 => Term::Alpha,
            k if k == INERTIA + 4 => Term::ForceSin,
            _ => Term::ForceCos,
        }
    }

    /// Whether the term exists on this layout (a damping term per group only).
    pub fn exists(self, layout: &ParamLayout) -> bool {
        !matches!(self, Term::Damping(g) if g >= layout.groups.len())
    }

    /// The name in the baseline file: `correction 2 xz`, `damping k1x+k2x`, `inertia y`,
    /// `alpha`, `force sin`, `force cos`.
    pub fn name(self, layout: &ParamLayout) -> String {
        match self {
            Term::Correction { support, row, col } => format!("correction {} {}{}", support + 1, AXES[row], AXES[col]),
            Term::Damping(g) => format!(
                "damping {}",
                layout.groups.get(g).map(|g| g.name.as_str()).unwrap_or("?")
            ),
            Term::Inertia(a) => format!("inertia {}", AXES[a]),
            Term::Alpha => "alpha".into(),
            Term::ForceSin => "force sin".into(),
            Term::ForceCos => "force cos".into(),
        }
    }

    /// The term of this layout called `name`.
    pub fn named(name: &str, layout: &ParamLayout) -> Option<usize> {
        (0..TERMS).find(|&k| Term::of(k).exists(layout) && Term::of(k).name(layout) == name)
    }
}

/// What the calibration's uncertainty adds (relative θ): to the estimate's covariance (T·Tᵀ),
/// and to that of the difference between a free fit of new data at this state and the estimate
/// ((D − T)·(D − T)ᵀ: the change test's, crate::tracker::Tracker::set_systematic), and to that
/// of a free fit of steady data here against the segment's prior ((D − T_prior)·(D − T_prior)ᵀ:
/// crate::tracker::Tracker::set_steady_systematic).
#[derive(Debug, Clone, Copy)]
pub struct DriftCovariance {
    pub estimate: Mat,
    pub against_new_data: Mat,
    pub steady_against_prior: Mat,
}

/// The drift of a commissioned estimate: T (per independent calibration error, the
/// estimate's shift) as the tracker carries it, and the covariance it adds.
#[derive(Debug, Clone)]
pub struct CalibrationDrift {
    /// 1σ of each term (fit units).
    sigma: [f64; TERMS],
    /// Each term's equation error (at its 1σ) at the reference state.
    at_reference: [EquationError; TERMS],
    /// D: each term's shift at `state` less that at the reference, at its 1σ.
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
        sigma: [f64; TERMS],
        reference: &Vecp,
    ) -> Option<CalibrationDrift> {
        let mut at_reference = [[Complex::new(0.0, 0.0); DOF]; TERMS];
        equation_errors(model, layout, &sigma, reference, &mut at_reference)?;
        Some(CalibrationDrift {
            sigma,
            at_reference,
            d: [Vecp::zeros(); TERMS],
            state: *reference,
            t: [Vecp::zeros(); TERMS],
            t_prior: [Vecp::zeros(); TERMS],
        })
    }

    /// Follows the estimate `theta` with the tracker's data gain G; returns the covariances
    /// the calibration's uncertainty adds. Allocates nothing.
    ///
    /// The state followed is the whole estimate: the load, which moves by several per cent in
    /// normal operation, and the springs, whose change takes the plant away from the reference
    /// as much (estimator/README.md "Away from the reference state").
    pub fn update(
        &mut self,
        model: &ScreenModel,
        layout: &ParamLayout,
        theta: &Vecp,
        (steady_gain, gain): (&Mat, &Mat),
    ) -> DriftCovariance {
        let n = layout.n;
        if (0..n).any(|i| (theta[i] - self.state[i]).abs() > RESTATE_REL) {
            self.restate(model, layout, theta);
        }
        let mut out = DriftCovariance {
            estimate: Mat::zeros(),
            against_new_data: Mat::zeros(),
            steady_against_prior: Mat::zeros(),
        };
        for k in 0..TERMS {
            // T = G_steady·D + (I − G)·T_prior.
            let mut t = self.t_prior[k];
            for i in 0..n {
                t[i] += (0..n)
                    .map(|j| steady_gain[(i, j)] * self.d[k][j] - gain[(i, j)] * self.t_prior[k][j])
                    .sum::<f64>();
            }
            self.t[k] = t;
            let fresh = self.d[k] - t;
            let steady = self.d[k] - self.t_prior[k];
            for i in 0..n {
                for j in 0..n {
                    out.estimate[(i, j)] += t[i] * t[j];
                    out.against_new_data[(i, j)] += fresh[i] * fresh[j];
                    out.steady_against_prior[(i, j)] += steady[i] * steady[j];
                }
            }
        }
        out
    }

    /// D at the state `theta`.
    fn restate(&mut self, model: &ScreenModel, layout: &ParamLayout, theta: &Vecp) {
        let mut now = [[Complex::new(0.0, 0.0); DOF]; TERMS];
        let Some(q0) = equation_errors(model, layout, &self.sigma, theta, &mut now) else {
            return;
        };
        let Some(regression) = HarmonicRegression::at(model, layout, &q0, model.rated_speed_rad_s, UNSEEN_RIDGE) else {
            return;
        };
        for (k, d) in self.d.iter_mut().enumerate() {
            let mut e = now[k];
            for (x, r) in e.iter_mut().zip(&self.at_reference[k]) {
                *x -= r;
            }
            *d = regression.shift(model, layout, &e);
        }
        self.state = *theta;
    }

    /// A new segment began (a change, or the window folded into the prior): what the old one
    /// carried becomes its prior's drift.
    pub fn segment_restarted(&mut self) {
        self.t_prior = self.t;
    }
}

/// Steady response of the estimator's own model at θ with the calibrated quantity `term` off
/// by `delta` (fit units) in the plant the estimator does not know about (none: `None`),
/// measured through the sensors: H(θ)·q = f in the rows the regression inverts.
fn response(
    model: &ScreenModel,
    layout: &ParamLayout,
    theta: &Vecp,
    error: Option<(Term, f64)>,
    w: f64,
) -> Option<CVec6> {
    let iw = Complex::new(0.0, w);
    let (mut alpha, mut inertia_kg_m2) = (layout.rayleigh_alpha, layout.inertia_kg_m2);
    match error {
        Some((Term::Alpha, delta)) => alpha += delta * model.rayleigh_alpha,
        Some((Term::Inertia(a), delta)) => inertia_kg_m2[a] += delta * model.inertia_kg_m2[a],
        _ => {}
    }
    let mut h = nalgebra::Matrix6::<Complex<f64>>::zeros();
    for (j, g) in layout.groups.iter().enumerate() {
        let stiffness = theta[j] * g.nominal_n_per_m;
        // The fit's damping is c relative to the screen file's β·k (nominal k).
        let extra_damping = match error {
            Some((Term::Damping(d), delta)) if d == j => delta * model.rayleigh_beta * g.nominal_n_per_m,
            _ => 0.0,
        };
        let k = (Complex::new(1.0, 0.0) + iw * layout.group_beta[j]) * stiffness + iw * extra_damping;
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
        // The force's sin ψ part is the phasor's real part, its cos ψ part the imaginary.
        Some((Term::ForceSin, delta)) => q * Complex::new(1.0 + delta, 0.0),
        Some((Term::ForceCos, delta)) => q * Complex::new(1.0, delta),
        // body = E·measured: the plant's E larger by δ in (row, col) reads (I − δ·e_r·e_cᵀ)·true.
        Some((Term::Correction { support, row, col }, delta)) => {
            through_sensors(model, &q, &entry_error(support, row, col, -delta))
        }
        _ => q,
    })
}

/// Each calibrated quantity's equation error in the harmonic regression at θ (rated speed),
/// that quantity off by its σ: the plant with that error, measured and regressed as the
/// estimator does, at the true θ. Returns the response without error (the instruments' phasor).
fn equation_errors(
    model: &ScreenModel,
    layout: &ParamLayout,
    sigma: &[f64; TERMS],
    theta: &Vecp,
    out: &mut [EquationError; TERMS],
) -> Option<CVec6> {
    let w = model.rated_speed_rad_s;
    let q0 = response(model, layout, theta, None, w)?;
    for (k, o) in out.iter_mut().enumerate() {
        let term = Term::of(k);
        if !term.exists(layout) || sigma[k] == 0.0 {
            *o = [Complex::new(0.0, 0.0); DOF];
            continue;
        }
        let q = response(model, layout, theta, Some((term, sigma[k])), w)?;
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

    fn sigma() -> [f64; TERMS] {
        std::array::from_fn(|k| match Term::of(k) {
            Term::Correction { .. } => 1e-3,
            Term::Damping(_) => 1e-2,
            Term::Inertia(_) => 3e-4,
            Term::Alpha => 5e-2,
            Term::ForceSin => 1e-3,
            Term::ForceCos => 1e-4,
        })
    }

    /// At the reference state the calibration's errors are in the reference: no drift. A load
    /// step or a break moves the state, and the drift grows with it; a fully data-borne
    /// estimate (G = I) takes all of it, one resting on its prior (G = 0) keeps the prior's.
    #[test]
    fn the_drift_is_zero_at_the_reference_and_grows_away_from_it() {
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
        let at_ref = drift
            .update(&model, &layout, &reference, (&all_data, &all_data))
            .estimate;
        assert!(
            (0..n).all(|i| at_ref[(i, i)] == 0.0),
            "drift at the reference: {at_ref:?}"
        );
        let spread = |load: f64, drift: &mut CalibrationDrift, gain: &Mat| {
            let mut theta = reference;
            theta[layout.mass_index] *= 1.0 + load;
            let cov = drift.update(&model, &layout, &theta, (gain, gain)).estimate;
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
        // A spring's own change moves the state as a load step does.
        let mut broken = reference;
        broken[0] *= 0.8;
        let cov = drift.update(&model, &layout, &broken, (&all_data, &all_data)).estimate;
        assert!(cov[(0, 0)] > 0.0, "no drift after a 20 % break: {cov:?}");
    }
}
