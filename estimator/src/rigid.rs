//! The rigid-body fit: twelve channels observe six degrees of freedom (MODEL.md "Sensor faults
//! are not spring faults"). q̈ = P·a with P the least-squares inverse of the channel map over the
//! channels in use; the residual (I − G·P)·a of a healthy sensor set is noise only.

use nalgebra::{SMatrix, SVector};
use springwatch_model::{CHANNELS, DOF, ScreenModel};

pub type ChannelVector = SVector<f64, CHANNELS>;
pub type DofVector = SVector<f64, DOF>;

/// The fit for one set of channels in use.
#[derive(Debug, Clone)]
pub struct RigidFit {
    g: SMatrix<f64, CHANNELS, DOF>,
    /// 6×12 least-squares inverse; zero columns for channels not in use.
    p: SMatrix<f64, DOF, CHANNELS>,
    /// Diagonal of the residual projector I − G·P (0 for channels not in use).
    residual_gain: [f64; CHANNELS],
    /// (I − G·P) squared element by element: how an independent error on channel j shows in
    /// the residual of channel c (variance per variance).
    residual_sq: SMatrix<f64, CHANNELS, CHANNELS>,
    in_use: [bool; CHANNELS],
    ok: bool,
}

impl RigidFit {
    pub fn new(model: &ScreenModel) -> RigidFit {
        RigidFit::with_map(model.channel_map())
    }

    /// For sensors with a known calibration: measured channels = `g`·q̈ (crate::baseline).
    pub fn with_map(g: SMatrix<f64, CHANNELS, DOF>) -> RigidFit {
        let mut f = RigidFit {
            g,
            p: SMatrix::zeros(),
            residual_gain: [0.0; CHANNELS],
            residual_sq: SMatrix::zeros(),
            in_use: [true; CHANNELS],
            ok: false,
        };
        f.refit();
        f
    }

    /// Recomputes the inverse for the channels in use. Returns whether the six DOF are still
    /// determined (a rank-deficient set leaves the fit unusable).
    fn refit(&mut self) -> bool {
        let mut w = SMatrix::<f64, CHANNELS, CHANNELS>::zeros();
        for c in 0..CHANNELS {
            w[(c, c)] = if self.in_use[c] { 1.0 } else { 0.0 };
        }
        let gtwg = self.g.transpose() * w * self.g;
        // Condition check: the smallest eigenvalue relative to the largest.
        let eig = gtwg.symmetric_eigenvalues();
        let (lo, hi) = eig
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(lo, hi), &e| (lo.min(e), hi.max(e)));
        self.ok = hi > 0.0 && lo > 1e-9 * hi;
        match (self.ok, gtwg.try_inverse()) {
            (true, Some(inv)) => {
                self.p = inv * self.g.transpose() * w;
                let r = SMatrix::<f64, CHANNELS, CHANNELS>::identity() - self.g * self.p;
                for c in 0..CHANNELS {
                    self.residual_gain[c] = if self.in_use[c] { r[(c, c)].max(0.0) } else { 0.0 };
                }
                self.residual_sq = r.component_mul(&r);
            }
            _ => {
                self.ok = false;
                self.p = SMatrix::zeros();
                self.residual_gain = [0.0; CHANNELS];
                self.residual_sq = SMatrix::zeros();
            }
        }
        self.ok
    }

    /// Sets the channels in use; refits only if the set changed.
    pub fn set_in_use(&mut self, in_use: [bool; CHANNELS]) -> bool {
        if in_use != self.in_use {
            self.in_use = in_use;
            self.refit();
        }
        self.ok
    }

    pub fn in_use(&self) -> &[bool; CHANNELS] {
        &self.in_use
    }

    /// Whether the channels in use determine all six DOF.
    pub fn is_determined(&self) -> bool {
        self.ok
    }

    #[inline]
    pub fn dof(&self, channels: &ChannelVector) -> DofVector {
        self.p * channels
    }

    /// Residual of each channel against the rigid-body motion the channels in use imply
    /// (for a channel not in use: its deviation from the motion the others imply).
    #[inline]
    pub fn residual(&self, channels: &ChannelVector, dof: &DofVector) -> ChannelVector {
        channels - self.g * dof
    }

    /// Var(residual_c) / Var(noise) for a channel in use: the diagonal of I − G·P.
    pub fn residual_gain(&self, c: usize) -> f64 {
        self.residual_gain[c]
    }

    /// Variance of each channel's residual from independent per-channel errors of variance
    /// `error_var` (a calibration tolerance, not noise).
    #[inline]
    pub fn residual_var_from(&self, error_var: &ChannelVector) -> ChannelVector {
        self.residual_sq * error_var
    }

    /// Number of channels in use.
    pub fn channels_in_use(&self) -> usize {
        self.in_use.iter().filter(|&&u| u).count()
    }
}
