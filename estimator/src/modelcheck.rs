//! Does the screen file's model fit this plant? The uncommissioned estimator's test of its own
//! premise (estimator/README.md "Uncommissioned").
//!
//! Without a baseline the estimator's σ carries the screen file's stated uncertainty
//! (crate::sensitivity): one accelerometer 1 % off moves a steady-state estimate by hundreds of
//! points. But most model errors leave a mark in the data the estimator sees anyway, in steady
//! operation at the exciter harmonic:
//! - a gain or axis error of one sensor breaks rigid-body consistency: the residual of the twelve
//!   channels against the six-DOF fit has a component at the harmonic far above the noise;
//! - a wrong force, phase, damping or inertia leaves the equation of motion unsatisfiable at the
//!   harmonic by any stiffness and mass (six complex equations, fewer visible parameters): the
//!   best fit over a window still misses by far more than the noise.
//!
//! Over windows of steady operation both are tested against the noise (χ², p = 1e-6). A plant
//! whose data pass is one the nominal model describes as well as the data can tell: the stated
//! uncertainty is then not applied. One that fails keeps it, and says so (health
//! MODEL_UNVERIFIED). Allocation-free.

use nalgebra::Complex;
use springwatch_model::{CHANNELS, DOF};

use crate::layout::PMAX;
use crate::linalg::{Mat, Vecp, chi2_quantile, inverse, mul_vec};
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

/// Accumulates one window. `visible` parameters are the ones the harmonic determines.
#[derive(Debug, Clone)]
pub struct ModelCheck {
    n_params: usize,
    visible: [bool; PMAX],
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
    pub fn new(n_params: usize, visible: [bool; PMAX], regression_rate_hz: f64) -> ModelCheck {
        ModelCheck {
            n_params,
            visible,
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
    /// residual to test), and e^{−iψ}. Returns the new verdict when a window completes.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        phi: &[[f64; PMAX]; DOF],
        y: &nalgebra::Vector6<f64>,
        e: &[f64; DOF],
        residual: &ChannelVector,
        in_use: &[bool; CHANNELS],
        rot: Complex<f64>,
    ) -> Option<ModelFit> {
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
        if self.n < self.window_samples {
            return None;
        }
        let verdict = self.judge();
        self.interrupt();
        Some(verdict)
    }

    fn judge(&mut self) -> ModelFit {
        let m = self.n as f64;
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
        // The equation at the harmonic, best real θ over the visible parameters (weighted by
        // each row's noise), and what it misses.
        let n = self.n_params;
        let mut a = Mat::zeros();
        let mut b = Vecp::zeros();
        let mut w = [0.0; DOF];
        for r in 0..DOF {
            // Noise per sample of the row (equation error at the running estimate, a bound).
            let var = self.e2[r] / m;
            w[r] = if var > 0.0 { 1.0 / var } else { 0.0 };
        }
        for r in 0..DOF {
            for i in 0..n {
                if !self.visible[i] {
                    continue;
                }
                b[i] += w[r] * (self.phi[r][i].conj() * self.y[r]).re;
                for j in 0..n {
                    if self.visible[j] {
                        a[(i, j)] += w[r] * (self.phi[r][i].conj() * self.phi[r][j]).re;
                    }
                }
            }
        }
        for i in 0..n {
            if !self.visible[i] {
                a[(i, i)] = 1.0;
            }
        }
        let rank = (0..n).filter(|&i| self.visible[i]).count();
        let dof = (2 * DOF).saturating_sub(rank).max(1);
        let dynamic = match inverse(&a, n) {
            Some(inv) => {
                let theta = mul_vec(&inv, &b, n);
                let mut chi2 = 0.0;
                for r in 0..DOF {
                    let mut res = self.y[r];
                    for j in 0..n {
                        if self.visible[j] {
                            res -= self.phi[r][j] * theta[j];
                        }
                    }
                    // Each of re and im of Σ e e^{−iψ} has variance m·σ²/2.
                    chi2 += w[r] * res.norm_sqr() * 2.0 / m;
                }
                chi2 / chi2_quantile(dof, P_VALUE)
            }
            None => f64::INFINITY,
        };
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
}
