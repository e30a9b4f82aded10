//! The joint fit's parameter vector: where each parameter sits, and its prior.
//!
//! Layout: [E entries (36) | k_g / nominal | c_g / nominal | J / nominal (3) | alpha / nominal |
//! force sin | force cos | higher orders' sin and cos (crate::commission::collect::HIGHER_ORDERS)].

use nalgebra::DVector;
use springwatch_model::{SUPPORTS, UncertaintyParams};

use super::collect::ORDER_LANES;
use crate::layout::ParamLayout;

/// Prior σ of each higher order's sin and cos factor, relative to the 1× force.
const ORDER_PRIOR_SIGMA: f64 = 0.1;

/// Entries of the four 3×3 sensor corrections.
pub(crate) const CORRECTION_ENTRIES: usize = 9 * SUPPORTS;

/// One parameter of the joint fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Parameter {
    /// Entry (row, col) of support `support`'s sensor correction E (minus the identity).
    Correction {
        support: usize,
        row: usize,
        col: usize,
    },
    /// Stiffness of spring group `g`, relative to nominal.
    Stiffness(usize),
    /// Damping of spring group `g`, relative to its nominal β·k.
    Damping(usize),
    /// Moment of inertia about body axis `a` (x, y, z), relative to nominal.
    Inertia(usize),
    /// Rayleigh alpha, relative to nominal.
    Alpha,
    /// The exciter force's sin ψ and cos ψ factors (force factor and tach phase offset).
    ForceSin,
    ForceCos,
    /// Lane `lane` of the exciter's higher orders (sin kψ, cos kψ of each order k in turn),
    /// relative to the 1× force's amplitude: nuisance parameters the calibration does not keep.
    Order(usize),
}

/// Where each parameter sits in the vector, for a screen with `groups` spring groups.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParameterIndex {
    pub groups: usize,
}

impl ParameterIndex {
    pub fn new(layout: &ParamLayout) -> ParameterIndex {
        ParameterIndex {
            groups: layout.groups.len(),
        }
    }

    /// Position of `p` in the vector.
    pub fn of(&self, p: Parameter) -> usize {
        match p {
            Parameter::Correction { support, row, col } => ParameterIndex::correction(support, row, col),
            Parameter::Stiffness(g) => self.stiffness(g),
            Parameter::Damping(g) => self.damping(g),
            Parameter::Inertia(a) => self.inertia(a),
            Parameter::Alpha => self.alpha(),
            Parameter::ForceSin => self.force_sin(),
            Parameter::ForceCos => self.force_cos(),
            Parameter::Order(lane) => self.order(lane),
        }
    }

    pub fn correction(support: usize, row: usize, col: usize) -> usize {
        9 * support + 3 * row + col
    }
    /// The diagonal correction entry (the gain) of channel `c`.
    pub fn channel_gain(c: usize) -> usize {
        ParameterIndex::correction(c / 3, c % 3, c % 3)
    }
    pub fn stiffness(&self, g: usize) -> usize {
        CORRECTION_ENTRIES + g
    }
    pub fn damping(&self, g: usize) -> usize {
        CORRECTION_ENTRIES + self.groups + g
    }
    pub fn inertia(&self, a: usize) -> usize {
        CORRECTION_ENTRIES + 2 * self.groups + a
    }
    pub fn alpha(&self) -> usize {
        CORRECTION_ENTRIES + 2 * self.groups + 3
    }
    pub fn force_sin(&self) -> usize {
        CORRECTION_ENTRIES + 2 * self.groups + 4
    }
    pub fn force_cos(&self) -> usize {
        CORRECTION_ENTRIES + 2 * self.groups + 5
    }
    pub fn order(&self, lane: usize) -> usize {
        CORRECTION_ENTRIES + 2 * self.groups + 6 + lane
    }
    /// Length of the parameter vector.
    pub fn count(&self) -> usize {
        CORRECTION_ENTRIES + 2 * self.groups + 6 + ORDER_LANES
    }
}

/// Centre and σ of every parameter's prior (the screen file's `[uncertainty]`).
pub(crate) struct Priors {
    pub centre: DVector<f64>,
    pub sigma: DVector<f64>,
}

pub(crate) fn priors(u: &UncertaintyParams, index: &ParameterIndex) -> Priors {
    let len = index.count();
    let mut centre = DVector::zeros(len);
    let mut sigma = DVector::zeros(len);
    let gain = u.sensor_gain_rel.max(1e-4);
    let misalignment = u.sensor_misalignment_deg.to_radians().max(1e-4);
    for s in 0..SUPPORTS {
        for r in 0..3 {
            for c in 0..3 {
                sigma[ParameterIndex::correction(s, r, c)] = if r == c { gain } else { misalignment };
            }
        }
    }
    for g in 0..index.groups {
        centre[index.stiffness(g)] = 1.0;
        sigma[index.stiffness(g)] = 0.5;
        centre[index.damping(g)] = 1.0;
        sigma[index.damping(g)] = u.damping_rel.max(1e-3);
    }
    for a in 0..3 {
        centre[index.inertia(a)] = 1.0;
        sigma[index.inertia(a)] = u.inertia_rel.max(1e-4);
    }
    centre[index.alpha()] = 1.0;
    sigma[index.alpha()] = u.damping_rel.max(1e-3);
    // A common gain of all twelve channels is the same as a force factor: the gains' prior
    // carries it, so the force factor's own σ adds to it.
    centre[index.force_sin()] = 1.0;
    sigma[index.force_sin()] = u.force_rel.max(1e-4);
    centre[index.force_cos()] = 0.0;
    sigma[index.force_cos()] = u.tach_phase_deg.to_radians().max(1e-5);
    // The orders are a few per cent of the 1× force; the prior only keeps a fit without a
    // transient from wandering.
    for lane in 0..ORDER_LANES {
        sigma[index.order(lane)] = ORDER_PRIOR_SIGMA;
    }
    Priors { centre, sigma }
}
