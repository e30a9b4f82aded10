//! Does the screen file's model fit this plant? The uncommissioned estimator's test of its own
//! premise (estimator/README.md "Uncommissioned").
//!
//! Without a baseline the estimator's σ carries the screen file's stated uncertainty
//! (crate::sensitivity): one accelerometer 1 % off moves a steady-state estimate by hundreds of
//! points. But most model errors leave a mark in the data the estimator sees anyway, in steady
//! operation at the exciter harmonic:
//! - a gain or axis error of one sensor breaks rigid-body consistency: the residual of the twelve
//!   channels against the six-DOF fit has a component at the harmonic far above the noise;
//! - a wrong force, phase, damping or inertia leaves the equation of motion at the harmonic
//!   unsatisfied by the running estimate of the stiffnesses and the mass, by more than the noise
//!   and the estimate's own uncertainty explain.
//!
//! The second test is predictive: the harmonic's residual at the running estimate θ̂ has, for a
//! plant the model describes, the covariance of the noise plus J·Σθ·Jᵀ (J the harmonic's
//! regressors, Σθ the estimate's covariance), and χ² = rᵀS⁻¹r has 12 degrees of freedom. It is
//! the same as refitting the harmonic with the estimate as prior: directions the estimate
//! leaves open are refitted freely, determined ones are held. It therefore works on any
//! geometry, also where the springs the geometry leaves apart outnumber the harmonic's twelve
//! real equations and a free refit would fit anything (issue 13).
//!
//! Over windows of steady operation both are tested against the noise (χ², p = 1e-6). A plant
//! whose data pass is one the nominal model describes as well as the data can tell: the stated
//! uncertainty is then not applied. One that fails keeps it, and says so (health
//! MODEL_UNVERIFIED). Allocation-free.

use nalgebra::Complex;
use springwatch_model::{CHANNELS, DOF};

use crate::layout::PMAX;
use crate::linalg::{Mat, Vecp, chi2_quantile, inverse};
use crate::rigid::ChannelVector;

/// Steady operation one verdict rests on, s.
pub const WINDOW_S: f64 = 10.0;
/// Probability that a window of a well-described plant fails a test.
const P_VALUE: f64 = 1e-6;
/// Consecutive failing windows before a verified model is doubted again (a spring change in
/// the middle of a window makes that one window fail).
const FAILS_TO_DOUBT: u32 = 3;

/// The verdict so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelFit {
    /// No full window of steady operation yet.
    Unverified,
    /// The data are consistent with the nominal model.
    Consistent,
    /// The last windows were not: `channel` names a sensor that broke rigid-body consistency
    /// (or `None`: the equation of motion did not fit).
    Inconsistent { channel: Option<usize> },
}

/// How far, relative, a parameter may have moved since the estimate it is checked against (a
/// slow degradation is tracked with a lag): added to the estimate's variance. A model error an
/// adjustment this small absorbs is one no verdict (10 % limits) can rest on either.
const DRIFT_REL: f64 = 0.01;

/// Real equations of the harmonic: re and im of each of the six DOF rows.
const HARMONIC_EQUATIONS: usize = 2 * DOF;

/// Accumulates one window.
#[derive(Debug, Clone)]
pub struct ModelCheck {
    n_params: usize,
    window_samples: usize,
    n: usize,
    phi: [[Complex<f64>; PMAX]; DOF],
    y: [Complex<f64>; DOF],
    e2: [f64; DOF],
    kin: [Complex<f64>; CHANNELS],
    kin2: [f64; CHANNELS],
    in_use: [bool; CHANNELS],
    state: ModelFit,
    fails: u32,
    /// The last window's statistics (for logs): worst channel's, and the dynamic misfit over
    /// its threshold.
    pub last_kinematic: f64,
    pub last_dynamic: f64,
}

impl ModelCheck {
    pub fn new(n_params: usize, regression_rate_hz: f64) -> ModelCheck {
        ModelCheck {
            n_params,
            window_samples: (WINDOW_S * regression_rate_hz).round().max(16.0) as usize,
            n: 0,
            phi: [[Complex::new(0.0, 0.0); PMAX]; DOF],
            y: [Complex::new(0.0, 0.0); DOF],
            e2: [0.0; DOF],
            kin: [Complex::new(0.0, 0.0); CHANNELS],
            kin2: [0.0; CHANNELS],
            in_use: [true; CHANNELS],
            state: ModelFit::Unverified,
            fails: 0,
            last_kinematic: 0.0,
            last_dynamic: 0.0,
        }
    }

    pub fn state(&self) -> ModelFit {
        self.state
    }

    pub fn consistent(&self) -> bool {
        self.state == ModelFit::Consistent
    }

    /// Drops the window being summed (the operating phase or the channels in use changed).
    pub fn interrupt(&mut self) {
        self.n = 0;
        self.phi = [[Complex::new(0.0, 0.0); PMAX]; DOF];
        self.y = [Complex::new(0.0, 0.0); DOF];
        self.e2 = [0.0; DOF];
        self.kin = [Complex::new(0.0, 0.0); CHANNELS];
        self.kin2 = [0.0; CHANNELS];
    }

    /// One steady regression sample: the equation's rows `phi`·θ = `y` with `e` its error at the
    /// current estimate, the rigid-body residual of the channels (`in_use`: those with a
    /// residual to test), and e^{−iψ}. Returns true when the window is complete: then
    /// [`ModelCheck::judge`] gives the verdict.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        phi: &[[f64; PMAX]; DOF],
        y: &nalgebra::Vector6<f64>,
        e: &[f64; DOF],
        residual: &ChannelVector,
        in_use: &[bool; CHANNELS],
        rot: Complex<f64>,
    ) -> bool {
        if *in_use != self.in_use {
            self.in_use = *in_use;
            self.interrupt();
        }
        let n = self.n_params;
        for r in 0..DOF {
            for j in 0..n {
                self.phi[r][j] += rot * phi[r][j];
            }
            self.y[r] += rot * y[r];
            self.e2[r] += e[r] * e[r];
        }
        for c in 0..CHANNELS {
            self.kin[c] += rot * residual[c];
            self.kin2[c] += residual[c] * residual[c];
        }
        self.n += 1;
        self.n >= self.window_samples
    }

    /// The verdict on the completed window, given the running estimate (relative to nominal)
    /// and its covariance; the next window starts.
    pub fn judge(&mut self, theta: &Vecp, cov: &Mat) -> ModelFit {
        let verdict = self.verdict(theta, cov);
        self.interrupt();
        verdict
    }

    fn verdict(&mut self, theta: &Vecp, cov: &Mat) -> ModelFit {
        let limit1 = -P_VALUE.ln();
        // Rigid-body consistency: |Σ r e^{−iψ}|² / Σ r² is χ²₂/2 for noise.
        let mut worst = (None, 0.0f64);
        for c in 0..CHANNELS {
            if !self.in_use[c] || self.kin2[c] <= 0.0 {
                continue;
            }
            let stat = self.kin[c].norm_sqr() / self.kin2[c];
            if stat > worst.1 {
                worst = (Some(c), stat);
            }
        }
        self.last_kinematic = worst.1 / limit1;
        let dynamic = self.dynamic_statistic(theta, cov);
        self.last_dynamic = dynamic;
        let kinematic_bad = worst.1 > limit1;
        let dynamic_bad = dynamic.is_nan() || dynamic > 1.0;
        if !kinematic_bad && !dynamic_bad {
            self.fails = 0;
            self.state = ModelFit::Consistent;
        } else {
            self.fails += 1;
            let bad = ModelFit::Inconsistent {
                channel: if kinematic_bad { worst.0 } else { None },
            };
            if self.state != ModelFit::Consistent || self.fails >= FAILS_TO_DOUBT {
                self.state = bad;
            }
        }
        self.state
    }

    /// χ² of the harmonic's residual at `theta` against noise plus the estimate's uncertainty,
    /// over its threshold (> 1: inconsistent). Rows without a noise estimate are left out.
    fn dynamic_statistic(&self, theta: &Vecp, cov: &Mat) -> f64 {
        let n = self.n_params;
        // Residual r, regressors J and noise variance of each real equation used.
        let mut residual = [0.0; HARMONIC_EQUATIONS];
        let mut regressors = [[0.0; PMAX]; HARMONIC_EQUATIONS];
        let mut noise_var = [0.0; HARMONIC_EQUATIONS];
        let mut k = 0;
        for r in 0..DOF {
            if self.e2[r].is_nan() || self.e2[r] <= 0.0 {
                continue;
            }
            let mut res = self.y[r];
            for j in 0..n {
                res -= self.phi[r][j] * theta[j];
            }
            // Each of re and im of Σ e·e^{−iψ} has variance Σ e²/2.
            for (part, value) in [(0usize, res.re), (1, res.im)] {
                residual[k] = value;
                noise_var[k] = self.e2[r] / 2.0;
                for j in 0..n {
                    let p = self.phi[r][j];
                    regressors[k][j] = if part == 0 { p.re } else { p.im };
                }
                k += 1;
            }
        }
        if k == 0 {
            return f64::INFINITY;
        }
        // S = N + J Σ Jᵀ, scaled to unit diagonal so rows in N and in N·m weigh alike.
        let mut s = Mat::zeros();
        for a in 0..k {
            for b in 0..k {
                let mut v = if a == b { noise_var[a] } else { 0.0 };
                for i in 0..n {
                    let ji = regressors[a][i];
                    if ji == 0.0 {
                        continue;
                    }
                    for j in 0..n {
                        let drift = if i == j { (DRIFT_REL * theta[i]).powi(2) } else { 0.0 };
                        v += ji * (cov[(i, j)] + drift) * regressors[b][j];
                    }
                }
                s[(a, b)] = v;
            }
        }
        let scale: [f64; HARMONIC_EQUATIONS] =
            std::array::from_fn(|a| if a < k { 1.0 / s[(a, a)].sqrt() } else { 0.0 });
        let mut scaled_residual = Vecp::zeros();
        for a in 0..k {
            scaled_residual[a] = residual[a] * scale[a];
            for b in 0..k {
                s[(a, b)] *= scale[a] * scale[b];
            }
        }
        let Some(s_inv) = inverse(&s, k) else {
            return f64::INFINITY;
        };
        let mut chi2 = 0.0;
        for a in 0..k {
            for b in 0..k {
                chi2 += scaled_residual[a] * s_inv[(a, b)] * scaled_residual[b];
            }
        }
        chi2 / chi2_quantile(k, P_VALUE)
    }
}
