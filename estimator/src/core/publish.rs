//! Assembling the published `StiffnessEstimate` from the tracker's posterior (estimator/README.md
//! "Uncertainty", "Output"), and the instruments following the estimate (refined IV).

use nalgebra::Complex;
use springwatch_model::CHANNELS;
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::{
    MAX_GROUPS, ParamEstimate, STIFFNESS_ESTIMATE_VERSION, StiffnessEstimate, health, param_flags,
};

use super::{EstimatorCore, ReferenceValue};
use crate::layout::PMAX;
use crate::tracker::Posterior;

impl EstimatorCore {
    pub(super) fn publish(&mut self, why: u32, frame: &SensorFrame, out: &mut StiffnessEstimate) {
        let post = self.tracker.posterior();
        self.follow_estimate(&post);
        out.version = STIFFNESS_ESTIMATE_VERSION;
        out.reason = why;
        out.seq = self.out_seq;
        self.out_seq += 1;
        out.t_s = self.t_s;
        out.window_end_s = post.end_s;
        out.phase = self.phase.phase().into();
        self.fill_parameters(&post, out);
        out.channels = self.monitor.status();
        self.fill_support_amplitudes(out);
        out.health = self.health_bits(frame);
        self.gap_since_publish = false;
        self.bad_frame_since_publish = false;
        out.frames_received = self.frames;
        out.frames_lost = self.lost;
        out.changes = self.tracker.changes();
        out.last_frame_seq = frame.seq;
        out.input_publish_ns = frame.publish_ns;
    }

    /// The instruments follow the estimate (refined IV), kept physical.
    fn follow_estimate(&mut self, post: &Posterior) {
        let n = self.layout.n;
        let mut theta = [0.0; PMAX];
        theta[..n].copy_from_slice(&post.theta.as_slice()[..n]);
        if theta.iter().take(n).all(|t| t.is_finite()) {
            let moved = (0..n).any(|i| (theta[i] - self.theta[i]).abs() > 1e-3);
            self.theta = theta;
            if moved && let Some(inst) = self.instrument.as_mut() {
                let _ = inst.set_parameters(&self.layout, &theta);
            }
        }
    }

    /// Groups, springs (a member of a group gets its nominal share), mass and load.
    fn fill_parameters(&self, post: &Posterior, out: &mut StiffnessEstimate) {
        let changed = self.last_change.map(|c| c.changed).unwrap_or([false; PMAX]);
        let groups = self.layout.groups.len();
        out.n_groups = groups as u32;
        for g in 0..MAX_GROUPS {
            if g < groups {
                out.groups[g] = self.param_estimate(g, post, &changed);
                out.group_members[g] = self.layout.groups[g].members.iter().map(|s| 1u32 << s.index()).sum();
            } else {
                out.groups[g] = ParamEstimate::default();
                out.group_members[g] = 0;
            }
        }
        for j in 0..CHANNELS {
            out.springs[j] = match self.layout.spring_group[j] {
                Some(g) => {
                    let grp = &self.layout.groups[g];
                    let gp = out.groups[g];
                    if grp.members.len() == 1 {
                        gp
                    } else {
                        let share = self.model.nominal_stiffness_n_per_m[j] / grp.nominal_n_per_m;
                        ParamEstimate {
                            value: gp.value * share,
                            sigma: gp.sigma * share,
                            nominal: gp.nominal * share,
                            flags: (gp.flags & !param_flags::IDENTIFIABLE) | param_flags::GROUPED,
                            ..gp
                        }
                    }
                }
                None => ParamEstimate::default(),
            };
        }
        let mass = self.param_estimate(self.layout.mass_index, post, &changed);
        out.mass_kg = mass;
        out.load_mass_kg = ParamEstimate {
            value: mass.value - mass.nominal,
            nominal: 0.0,
            ..mass
        };
    }

    /// Parameter `i` as published: value, σ (with the floor and, uncommissioned, the model's
    /// stated uncertainty), flags, and the change against the commissioned reference.
    fn param_estimate(&self, i: usize, post: &Posterior, changed: &[bool; PMAX]) -> ParamEstimate {
        let (cov, th) = (&post.cov, &post.theta);
        let floor = self.cfg.sigma_floor_rel;
        let ident = self.cfg.identifiable_sigma_rel;
        let nominal = self.layout.nominal(i);
        // Uncommissioned and the data not shown to fit the model: the stated uncertainty,
        // and never less than the estimate's whole departure from nominal (with a model that
        // does not fit, all of it may be model error; MODEL.md: one sensor 1 % off is
        // hundreds of points).
        let model = match &self.model_sigma {
            Some(model_sigma) if !self.check.consistent() => model_sigma[i].max((th[i] - 1.0).abs()),
            _ => 0.0,
        };
        let rel_sigma = (cov[(i, i)].max(0.0) + floor * floor + model * model).sqrt();
        let mut flags = 0;
        if rel_sigma <= ident {
            flags |= param_flags::IDENTIFIABLE;
        }
        if changed[i] {
            flags |= param_flags::CHANGED;
        }
        // Against the commissioned reference: (θ − θ_ref)/θ_ref, σ from both. Only where
        // commissioning determined the reference (the z groups at βz = 90° it does not: a
        // ratio to an undetermined, even negative, reference would be no change at all).
        let (change, change_sigma) = match self.reference {
            Some(r) if r[i].value_rel > 0.0 && r[i].sigma_rel <= ident * r[i].value_rel => {
                flags |= param_flags::BASELINE;
                let ReferenceValue {
                    value_rel: tr,
                    sigma_rel: sr,
                } = r[i];
                (th[i] / tr - 1.0, (rel_sigma / tr).hypot(th[i] * sr / (tr * tr)))
            }
            Some(_) => {
                // Commissioned, but no reference to judge a change against: no verdict.
                flags &= !param_flags::IDENTIFIABLE;
                (0.0, 0.0)
            }
            None => (0.0, 0.0),
        };
        ParamEstimate {
            value: th[i] * nominal,
            sigma: rel_sigma * nominal,
            nominal,
            window_start_s: post.param_start_s[i],
            change_vs_baseline: change,
            change_sigma,
            flags,
            group: i as u32,
        }
    }

    /// Support amplitudes from the steady harmonic (acceleration phasor / ω²); the harmonic
    /// sums restart.
    fn fill_support_amplitudes(&mut self, out: &mut StiffnessEstimate) {
        if self.harmonic_n > 0 {
            let w = self.harmonic_speed / self.harmonic_n as f64;
            let scale = 2.0 / self.harmonic_n as f64 / (w * w).max(1e-9);
            for c in 0..CHANNELS {
                out.support_amplitude_m[c] = self.harmonic[c].norm() * scale;
            }
        } else {
            out.support_amplitude_m = [0.0; CHANNELS];
        }
        self.harmonic = [Complex::new(0.0, 0.0); CHANNELS];
        self.harmonic_n = 0;
        self.harmonic_speed = 0.0;
    }

    fn health_bits(&self, frame: &SensorFrame) -> u32 {
        let mut h = 0;
        if self.gap_since_publish {
            h |= health::FRAME_GAP;
        }
        if self.bad_frame_since_publish {
            h |= health::BAD_FRAME;
        }
        if self.monitor.any_flagged() {
            h |= health::CHANNEL_FLAGGED;
        }
        if !self.fit.is_determined() {
            h |= health::INSUFFICIENT_CHANNELS;
        }
        if frame.tach_speed_rad_s[frame.len().saturating_sub(1)]
            < (self.cfg.min_speed_frac * self.model.rated_speed_rad_s) as f32
        {
            h |= health::NO_EXCITATION;
        }
        if self.t_s < self.settle_until_s || !self.weight_known {
            h |= health::SETTLING;
        }
        if self.reference.is_none() {
            h |= health::NOT_COMMISSIONED;
            if !self.check.consistent() {
                h |= health::MODEL_UNVERIFIED;
            }
        }
        h
    }
}
