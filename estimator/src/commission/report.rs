//! What the fit found: the fitted parameters with their σ, the quantities the report lists (and
//! whether the data determined them), and the judgement whether the estimator can rest on them.

use nalgebra::{DVector, Matrix3};
use springwatch_model::{Axis, CHANNELS, ScreenModel, UncertaintyParams};

use super::collect::HIGHER_ORDERS;
use super::parameters::{Parameter, ParameterIndex};
use super::refusal::{ChannelMisfit, NoCalibration, Refusal, Undetermined, channel_name};
use crate::layout::ParamLayout;

/// A value and its 1σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValueSigma {
    pub value: f64,
    pub sigma: f64,
}

/// The exciter as fitted: the force factor (relative to the screen file's force) and the tach
/// phase offset δ (the force is sin ψ·cos δ − cos ψ·sin δ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExciterFit {
    pub force_factor: ValueSigma,
    pub tach_phase_offset_deg: ValueSigma,
}

/// The joint fit's parameters and their uncertainty.
#[derive(Debug, Clone)]
pub struct Fit {
    /// The parameter vector (layout: `commission::parameters`).
    pub p: DVector<f64>,
    pub sigma: DVector<f64>,
    pub prior_sigma: DVector<f64>,
    pub(crate) index: ParameterIndex,
    pub iterations: u32,
    pub converged: bool,
    /// rms rigid-body residual relative to the rms acceleration, before and after.
    pub residual_rel_before: f64,
    pub residual_rel_after: f64,
    /// Per channel: residual variance after the fit over the median channel's (a dead or
    /// inconsistent channel stands out).
    pub channel_residual_ratio: [f64; CHANNELS],
    /// The same with the nominal sensors (before the fit).
    pub channel_residual_ratio_nominal: [f64; CHANNELS],
}

/// A quantity the report lists.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// Gain of a channel (measured / true along its axis).
    Gain {
        channel: usize,
    },
    ForceFactor,
    TachPhaseOffset,
    Stiffness {
        group: usize,
    },
    /// β of a spring group's damping.
    DampingBeta {
        group: usize,
    },
    /// Moment of inertia about body axis x, y or z.
    Inertia {
        axis: usize,
    },
    DampingAlpha,
    /// The amplitude of one of the exciter's higher orders (crate::commission::collect::HIGHER_ORDERS,
    /// by its position there), relative to the 1× force.
    ExciterOrder {
        index: usize,
    },
}

impl Quantity {
    /// The name people read (report and baseline file).
    pub fn name(&self, layout: &ParamLayout) -> String {
        match *self {
            Quantity::Gain { channel } => format!("gain {}", channel_name(channel)),
            Quantity::ForceFactor => "force factor".into(),
            Quantity::TachPhaseOffset => "tach phase offset".into(),
            Quantity::Stiffness { group } => format!("stiffness {}", layout.groups[group].name),
            Quantity::DampingBeta { group } => format!("damping beta {}", layout.groups[group].name),
            Quantity::Inertia { axis } => ["Jx", "Jy", "Jz"][axis].into(),
            Quantity::DampingAlpha => "damping alpha".into(),
            Quantity::ExciterOrder { index } => {
                format!("exciter order {}x", HIGHER_ORDERS.get(index).copied().unwrap_or(0))
            }
        }
    }
}

/// One fitted quantity for the report.
#[derive(Debug, Clone, PartialEq)]
pub struct Determined {
    pub quantity: Quantity,
    /// `quantity.name(layout)`.
    pub name: String,
    pub value: f64,
    pub sigma: f64,
    pub prior_sigma: f64,
    pub unit: &'static str,
}

impl Determined {
    /// The data, not the prior, set it.
    pub fn determined(&self) -> bool {
        self.sigma < 0.5 * self.prior_sigma
    }
}

impl Fit {
    /// A parameter's fitted value and σ.
    pub fn parameter(&self, p: Parameter) -> ValueSigma {
        let i = self.index.of(p);
        ValueSigma {
            value: self.p[i],
            sigma: self.sigma[i],
        }
    }

    pub fn correction(&self, s: usize) -> Matrix3<f64> {
        Matrix3::from_fn(|r, c| if r == c { 1.0 } else { 0.0 } + self.p[ParameterIndex::correction(s, r, c)])
    }

    /// Each channel's gain (measured/true along its axis) with σ: 1 / E_cc to first order.
    pub fn gain(&self, c: usize) -> ValueSigma {
        let i = ParameterIndex::channel_gain(c);
        let e = 1.0 + self.p[i];
        ValueSigma {
            value: 1.0 / e,
            sigma: self.sigma[i] / (e * e),
        }
    }

    /// Angle of each channel's measuring axis to the body axis, degrees.
    pub fn misalignment_deg(&self, c: usize) -> f64 {
        let (s, ax) = (c / 3, c % 3);
        let d = self.correction(s).try_inverse().unwrap_or_else(Matrix3::identity);
        let row = d.row(ax);
        let cosang = (row[ax] / row.norm().max(1e-300)).clamp(-1.0, 1.0);
        cosang.acos().to_degrees()
    }

    pub fn exciter(&self) -> ExciterFit {
        let (a, b) = (self.p[self.index.force_sin()], self.p[self.index.force_cos()]);
        let f = a.hypot(b);
        let delta = (-b).atan2(a);
        let (sa, sb) = (self.sigma[self.index.force_sin()], self.sigma[self.index.force_cos()]);
        ExciterFit {
            force_factor: ValueSigma {
                value: f,
                sigma: sa.hypot(sb * b / f.max(1e-12)),
            },
            tach_phase_offset_deg: ValueSigma {
                value: delta.to_degrees(),
                sigma: (sb / f.max(1e-12)).to_degrees(),
            },
        }
    }

    /// Everything, for the report.
    pub fn quantities(&self, model: &ScreenModel, layout: &ParamLayout) -> Vec<Determined> {
        let index = self.index;
        let mut out = Vec::new();
        let mut push = |quantity: Quantity, value: f64, sigma: f64, prior_sigma: f64, unit: &'static str| {
            out.push(Determined {
                quantity,
                name: quantity.name(layout),
                value,
                sigma,
                prior_sigma,
                unit,
            });
        };
        for c in 0..CHANNELS {
            let g = self.gain(c);
            let prior = self.prior_sigma[ParameterIndex::channel_gain(c)];
            push(Quantity::Gain { channel: c }, g.value, g.sigma, prior, "");
        }
        let ExciterFit {
            force_factor: f,
            tach_phase_offset_deg: d,
        } = self.exciter();
        push(
            Quantity::ForceFactor,
            f.value,
            f.sigma,
            self.prior_sigma[index.force_sin()],
            "",
        );
        let prior = self.prior_sigma[index.force_cos()].to_degrees();
        push(Quantity::TachPhaseOffset, d.value, d.sigma, prior, "°");
        for (gi, g) in layout.groups.iter().enumerate() {
            let k = self.parameter(Parameter::Stiffness(gi));
            let kn = g.nominal_n_per_m;
            let prior = self.prior_sigma[index.stiffness(gi)] * kn;
            push(
                Quantity::Stiffness { group: gi },
                k.value * kn,
                k.sigma * kn,
                prior,
                "N/m",
            );
        }
        for gi in 0..layout.groups.len() {
            let c = self.parameter(Parameter::Damping(gi));
            let k = self.parameter(Parameter::Stiffness(gi)).value;
            let b0 = model.rayleigh_beta;
            push(
                Quantity::DampingBeta { group: gi },
                b0 * c.value / k.max(1e-6),
                b0 * c.sigma / k.max(1e-6),
                b0 * self.prior_sigma[index.damping(gi)],
                "s",
            );
        }
        for a in 0..3 {
            let j = self.parameter(Parameter::Inertia(a));
            let j0 = model.inertia_kg_m2[a];
            let prior = self.prior_sigma[index.inertia(a)] * j0;
            push(
                Quantity::Inertia { axis: a },
                j.value * j0,
                j.sigma * j0,
                prior,
                "kg·m²",
            );
        }
        let al = self.parameter(Parameter::Alpha);
        let a0 = model.rayleigh_alpha;
        let prior = self.prior_sigma[index.alpha()] * a0;
        push(Quantity::DampingAlpha, al.value * a0, al.sigma * a0, prior, "1/s");
        for index in 0..HIGHER_ORDERS.len() {
            let o = self.exciter_order(index);
            let prior = self.prior_sigma[self.index.order(2 * index)];
            push(Quantity::ExciterOrder { index }, o.value, o.sigma, prior, "");
        }
        out
    }

    /// The amplitude of higher order `index` (its position in HIGHER_ORDERS) relative to the 1×
    /// force, with σ to first order.
    pub fn exciter_order(&self, index: usize) -> ValueSigma {
        let (i, j) = (self.index.order(2 * index), self.index.order(2 * index + 1));
        let (a, b) = (self.p[i], self.p[j]);
        let amplitude = a.hypot(b);
        let (sa, sb) = (self.sigma[i], self.sigma[j]);
        ValueSigma {
            value: amplitude,
            // Along the phasor; at zero amplitude the larger of the two.
            sigma: if amplitude > 0.0 {
                (a * sa).hypot(b * sb) / amplitude
            } else {
                sa.max(sb)
            },
        }
    }

    /// Refuses when the data did not determine what the estimator needs, or a channel does not
    /// follow the rigid-body motion of the others.
    pub(crate) fn judge(
        &self,
        model: &ScreenModel,
        layout: &ParamLayout,
        u: &UncertaintyParams,
    ) -> Result<(), Refusal> {
        let tolerance = (5.0 * u.sensor_gain_rel).max(0.1);
        let in_bounds = |g: f64| g.is_finite() && (g - 1.0).abs() <= tolerance;
        let mut misfits = Vec::new();
        for channel in 0..CHANNELS {
            if self.channel_residual_ratio[channel] > 4.0 {
                misfits.push(ChannelMisfit::NotRigid {
                    channel,
                    residual_ratio: self.channel_residual_ratio[channel].sqrt(),
                });
            }
            let gain = self.gain(channel).value;
            if !in_bounds(gain) {
                misfits.push(ChannelMisfit::GainOutOfBounds {
                    channel,
                    gain,
                    tolerance_pct: 100.0 * tolerance,
                });
            }
        }
        let out_of_bounds = (0..CHANNELS).filter(|&c| !in_bounds(self.gain(c).value)).count();
        if out_of_bounds > 1 {
            // No calibration fits: most likely one channel changed during the recording (a
            // constant error would have been calibrated). The channels that depart most from
            // the others with the nominal calibration are the ones to check (on the paper's
            // screen the four y channels share one parity direction: the kinematics alone
            // cannot say which of them).
            let ratio = &self.channel_residual_ratio_nominal;
            let top = ratio.iter().fold(0.0f64, |m, &x| m.max(x));
            return Err(Refusal::NoCalibration {
                cause: NoCalibration::GainsOutOfBounds {
                    channels: out_of_bounds,
                    suspects: (0..CHANNELS).filter(|&c| ratio[c] >= 0.8 * top).collect(),
                    residual_ratio: top.sqrt(),
                },
                flagged_online: Vec::new(),
            });
        }
        if !misfits.is_empty() {
            return Err(Refusal::InconsistentChannels(misfits));
        }
        if !self.converged {
            return Err(Refusal::NoCalibration {
                cause: NoCalibration::NotConverged {
                    iterations: self.iterations,
                },
                flagged_online: Vec::new(),
            });
        }
        // What the estimator needs: the force factor, the tach offset and every group with a
        // vertical (y) spring.
        let needed = |q: Quantity| match q {
            Quantity::ForceFactor | Quantity::TachPhaseOffset => true,
            Quantity::Stiffness { group } => layout.groups[group].members.iter().any(|s| s.axis() == Axis::Y),
            _ => false,
        };
        let undetermined: Vec<Undetermined> = self
            .quantities(model, layout)
            .into_iter()
            .filter(|d| needed(d.quantity) && !d.determined())
            .map(|d| Undetermined {
                name: d.name,
                sigma: d.sigma,
                prior_sigma: d.prior_sigma,
            })
            .collect();
        if !undetermined.is_empty() {
            return Err(Refusal::Undetermined(undetermined));
        }
        Ok(())
    }
}
