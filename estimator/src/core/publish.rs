//! Assembling the published `StiffnessEstimate` from the tracker's posterior (estimator/README.md
//! "Uncertainty", "Output"), and the instruments following the estimate (refined IV).

use nalgebra::Complex;
use springwatch_model::CHANNELS;
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::{
    MAX_GROUPS, ModeEstimate, ModesCheck, OperatingPhase, ParamEstimate, STIFFNESS_ESTIMATE_VERSION, StiffnessEstimate,
    health, mode_flags, modes_check, param_flags, phase,
};

use super::{EstimatorCore, ReferenceValue};
use crate::layout::PMAX;
use crate::tracker::Posterior;

/// The flags a verdict may rest on.
const JUDGED: u32 = param_flags::IDENTIFIABLE | param_flags::LOSS_AT_LEAST | param_flags::SIZED_BY_MODES;

/// The published groups of an estimate (its `n_groups`, bounded).
fn published_groups(e: &StiffnessEstimate) -> usize {
    (e.n_groups as usize).min(MAX_GROUPS)
}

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
        out.speed_rad_s = crate::front_end::mean_tach_speed_rad_s(frame);
        self.update_drift(&post);
        self.fill_parameters(&post, out);
        self.mark_size_pending(out);
        out.channels = self.monitor.status();
        self.fill_support_amplitudes(out);
        out.health = self.health_bits(frame);
        if out.groups[..published_groups(out)]
            .iter()
            .any(|g| g.flags & param_flags::SIZE_PENDING != 0)
        {
            out.health |= health::SIZE_PENDING;
        }
        self.fill_modes(out);
        self.gap_since_publish = false;
        self.bad_frame_since_publish = false;
        out.frames_received = self.frames;
        out.frames_lost = self.lost;
        out.changes = self.tracker.changes();
        out.detections_set_aside = self.tracker.transients();
        out.last_frame_seq = frame.seq;
        out.input_publish_ns = frame.publish_ns;
    }

    /// The tracked suspension modes (crate::modal_track); with tracking off, the screen file's
    /// frequencies, not tracked.
    fn fill_modes(&self, out: &mut StiffnessEstimate) {
        out.modes = match self.modal.as_ref() {
            Some(m) => m.published(),
            None => self.nominal_modes_hz.map(|f| ModeEstimate {
                nominal_freq_hz: f,
                flags: mode_flags::NOT_TRACKED,
                ..ModeEstimate::default()
            }),
        };
        out.modes_check = ModesCheck::default();
        if let Some(c) = self.modal_check.as_ref() {
            for (m, (e, f)) in out.modes.iter_mut().zip(c.predicted_hz()).enumerate() {
                e.predicted_freq_hz = f;
                if e.identified() {
                    c.window_states(m, e.window_end_s - e.window_s, e.window_end_s).apply(e);
                }
            }
            out.modes_check = c.published();
            // Too weak to track: the few windows that identify a mode may hold a pole of the
            // noise, so none is published as identified (estimator/README.md "Too weak to track").
            if c.too_weak() {
                for e in out.modes.iter_mut() {
                    e.flags &= !mode_flags::IDENTIFIED;
                }
            }
            if out.modes_check.state == modes_check::DISAGREES {
                out.health |= health::MODES_DISAGREE;
            }
            // A notice about steady operation, where the modes would check the estimates.
            if c.too_weak() && out.phase == phase::STEADY {
                out.health |= health::MODES_UNTRACKED;
            }
        }
    }

    /// A value is size-pending only if it was sized before the change that freed it: a value
    /// the data never determined (a z group at βz = 90°) waits for no transient. Its springs
    /// carry the flag with it.
    fn mark_size_pending(&mut self, out: &mut StiffnessEstimate) {
        for g in 0..published_groups(out) {
            let p = &mut out.groups[g];
            if p.flags & JUDGED != 0 {
                self.sized_before[g] = true;
            } else if !self.sized_before[g] {
                p.flags &= !param_flags::SIZE_PENDING;
            }
            let pending = p.flags & param_flags::SIZE_PENDING;
            for (j, s) in out.springs.iter_mut().enumerate() {
                if out.group_members[g] & (1 << j) != 0 {
                    s.flags = (s.flags & !param_flags::SIZE_PENDING) | pending;
                }
            }
        }
        out.mass_kg.flags &= !param_flags::SIZE_PENDING;
        out.load_mass_kg.flags &= !param_flags::SIZE_PENDING;
    }

    /// Commissioned: the covariance the calibration's uncertainty adds at the current state
    /// (crate::drift).
    fn update_drift(&mut self, post: &Posterior) {
        if let (Some(drift), Some((steady_gain, gain))) = (self.drift.as_mut(), self.tracker.data_gain()) {
            if self.tracker.segments() != self.drift_segments {
                self.drift_segments = self.tracker.segments();
                drift.segment_restarted();
            }
            let d = drift.update(&self.model, &self.layout, &post.theta, (&steady_gain, &gain));
            self.drift_cov = d.estimate;
            self.tracker.set_systematic(d.against_new_data);
            self.tracker.set_steady_systematic(d.steady_against_prior);
        }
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

    /// Each of the layout's spring groups as the tracker estimates it now, whether or not it is
    /// published alone (commissioning's reference is per group: crate::commission).
    pub fn group_estimates(&self) -> Vec<ParamEstimate> {
        let post = self.tracker.posterior();
        let changed = self.last_change.map(|c| c.changed).unwrap_or([false; PMAX]);
        (0..self.layout.groups.len())
            .map(|i| ParamEstimate {
                group: i as u32,
                // Commissioning's reference is the estimate's own, never the modes'.
                ..self.combined_estimate(&[(i, 1.0)], self.layout.nominal(i), &post, &changed, false)
            })
            .collect()
    }

    /// Combinations, springs (a member of a combination gets its nominal share), mass and load.
    fn fill_parameters(&self, post: &Posterior, out: &mut StiffnessEstimate) {
        let changed = self.last_change.map(|c| c.changed).unwrap_or([false; PMAX]);
        let published = self.combinations.len();
        out.n_groups = published as u32;
        for g in 0..MAX_GROUPS {
            if let Some(c) = self.combinations.get(g) {
                out.groups[g] = ParamEstimate {
                    group: g as u32,
                    ..self.combined_estimate(&c.params, c.nominal_n_per_m, post, &changed, true)
                };
                out.group_members[g] = c.members.iter().map(|s| 1u32 << s.index()).sum();
            } else {
                out.groups[g] = ParamEstimate::default();
                out.group_members[g] = 0;
            }
        }
        out.springs = [ParamEstimate::default(); CHANNELS];
        for (g, c) in self.combinations.iter().enumerate() {
            let gp = out.groups[g];
            for s in &c.members {
                let j = s.index();
                out.springs[j] = if c.members.len() == 1 {
                    gp
                } else {
                    let share = self.model.nominal_stiffness_n_per_m[j] / c.nominal_n_per_m;
                    ParamEstimate {
                        value: gp.value * share,
                        sigma: gp.sigma * share,
                        nominal: gp.nominal * share,
                        flags: (gp.flags
                            & !(param_flags::IDENTIFIABLE | param_flags::LOSS_AT_LEAST | param_flags::SIZED_BY_MODES))
                            | param_flags::GROUPED,
                        ..gp
                    }
                };
            }
        }
        let m = self.layout.mass_index;
        let mut mass = ParamEstimate {
            group: published as u32,
            ..self.combined_estimate(&[(m, 1.0)], self.layout.nominal(m), post, &changed, true)
        };
        // A load comes and goes: no bound from below on it.
        mass.flags &= !param_flags::LOSS_AT_LEAST;
        out.mass_kg = mass;
        out.load_mass_kg = ParamEstimate {
            value: mass.value - mass.nominal,
            nominal: 0.0,
            ..mass
        };
    }

    /// The smallest change of this sum of parameters that the change detector's longest
    /// window would see is beyond `detectable_change_rel` (or not known): such a change would
    /// go unseen (CHANGE_UNSEEN).
    pub(super) fn change_unseen(&self, params: &[(usize, f64)]) -> bool {
        self.tracker
            .detectable_change(params)
            .is_some_and(|d| d.is_nan() || d > self.cfg.detectable_change_rel)
    }

    /// A sum of parameters as published (`params`: index and weight, relative θ = Σ w·θ_i;
    /// `nominal` in N/m or kg): value, σ from the joint covariance (with the floor;
    /// uncommissioned, the model's stated uncertainty; commissioned, the calibration's drift
    /// away from the reference load), flags, and the change against the commissioned reference.
    fn combined_estimate(
        &self,
        params: &[(usize, f64)],
        nominal: f64,
        post: &Posterior,
        changed: &[bool; PMAX],
        modes_lead: bool,
    ) -> ParamEstimate {
        let (cov, th) = (&post.cov, &post.theta);
        let floor = self.cfg.sigma_floor_rel;
        let ident = self.cfg.identifiable_sigma_rel;
        let theta: f64 = params.iter().map(|&(i, w)| w * th[i]).sum();
        let mut var = 0.0;
        for &(i, wi) in params {
            for &(j, wj) in params {
                var += wi * wj * cov[(i, j)];
            }
        }
        // Uncommissioned and the data not shown to fit the model: the effect of the screen
        // file's stated uncertainty on this parameter, propagated through the estimator's own
        // regression (crate::sensitivity; MODEL.md "Model errors dominate noise"); summed over
        // a combination's groups (their correlation is not known: the bound).
        let model = match &self.model_sigma {
            Some(model_sigma) if !self.check.consistent() => {
                model_error_sigma(params.iter().map(|&(i, w)| w * model_sigma[i]).sum(), theta)
            }
            _ => 0.0,
        };
        for &(i, wi) in params {
            for &(j, wj) in params {
                var += wi * wj * self.drift_cov[(i, j)];
            }
        }
        let data_sigma = (var.max(0.0) + floor * floor).sqrt();
        let rel_sigma = data_sigma.hypot(model);
        // The newest data any of its parameters rests on (0: none was freed by a change).
        let window_start_s = params
            .iter()
            .map(|&(i, _)| post.param_start_s[i])
            .fold(f64::NEG_INFINITY, f64::max);
        let mut flags = 0;
        if rel_sigma <= ident {
            flags |= param_flags::IDENTIFIABLE;
        } else if window_start_s > 0.0 && data_sigma > ident && self.phase.phase() == OperatingPhase::Steady {
            // Freed by a detected change, and what steady data since carry does not size it
            // (the stated model uncertainty, uncommissioned, is no matter of more data). Kept
            // only where the value was sized before (`mark_size_pending`).
            flags |= param_flags::SIZE_PENDING;
        }
        if self.change_unseen(params) {
            // Sized all the same: its loss still bounds the loss now from below (a spring
            // does not regain stiffness unseen), which is what a raise needs.
            if flags & param_flags::IDENTIFIABLE != 0 {
                flags |= param_flags::LOSS_AT_LEAST;
            }
            flags = (flags & !param_flags::IDENTIFIABLE) | param_flags::CHANGE_UNSEEN;
        }
        // Against the commissioned reference: (θ − θ_ref)/θ_ref, σ from both. Only where
        // commissioning determined the reference (the z groups at βz = 90° it does not: a
        // ratio to an undetermined, even negative, reference would be no change at all).
        let reference = self.reference.map(|r| {
            let all_positive = params.iter().all(|&(i, _)| r[i].value_rel > 0.0);
            let value_rel: f64 = params.iter().map(|&(i, w)| w * r[i].value_rel).sum();
            let sigma_rel: f64 = params.iter().map(|&(i, w)| w * r[i].sigma_rel).sum();
            (all_positive && sigma_rel <= ident * value_rel).then_some(ReferenceValue { value_rel, sigma_rel })
        });
        let verdict_possible = !matches!(reference, Some(None));
        let (theta, rel_sigma, mut flags) =
            self.against_modes(params, (theta, rel_sigma, flags), modes_lead && verdict_possible);
        if params.iter().any(|&(i, _)| changed[i]) {
            flags |= param_flags::CHANGED;
        }
        let (change, change_sigma) = match reference {
            Some(Some(ReferenceValue {
                value_rel: tr,
                sigma_rel: sr,
            })) => {
                flags |= param_flags::BASELINE;
                (theta / tr - 1.0, (rel_sigma / tr).hypot(theta * sr / (tr * tr)))
            }
            Some(None) => {
                // Commissioned, but no reference to judge a change against: no verdict.
                flags &= !JUDGED;
                (0.0, 0.0)
            }
            None => (0.0, 0.0),
        };
        ParamEstimate {
            value: theta * nominal,
            sigma: rel_sigma * nominal,
            nominal,
            window_start_s,
            change_vs_baseline: change,
            change_sigma,
            flags,
            group: 0,
        }
    }

    /// The tracked modes against a value (crate::modal_check; estimator/README.md "Suspension
    /// modes"), given as (θ, σ, flags), relative to nominal. Where the estimate's data would
    /// not see it change and the modes' departure points to it alone, the modes lead (issue 15
    /// item 4): the change that explains their departure, its σ with the estimate's, flagged
    /// SIZED_BY_MODES, if `may_lead`. Else, where the modes contradict it, not vouched for.
    fn against_modes(&self, params: &[(usize, f64)], value: (f64, f64, u32), may_lead: bool) -> (f64, f64, u32) {
        let (theta, sigma, flags) = value;
        let Some(check) = self.modal_check.as_ref() else {
            return value;
        };
        let unseen = flags & param_flags::CHANGE_UNSEEN != 0;
        match check.sized(params) {
            Some((change, change_sigma)) if may_lead && unseen => (
                theta + change,
                change_sigma.hypot(sigma),
                (flags & !(JUDGED | param_flags::SIZE_PENDING)) | param_flags::SIZED_BY_MODES,
            ),
            _ if check.contradicts(params) => (theta, sigma, (flags & !JUDGED) | param_flags::MODES_DISAGREE),
            _ => value,
        }
    }

    /// Support displacement phasors from the steady harmonic; the harmonic sums restart.
    /// `harmonic` = Σ a·e^{−iψ} = n·A/2 for a(t) = Re(A e^{iψ}); in MODEL.md's convention
    /// a(t) = Im(iA e^{iψ}), and the displacement phasor is D = −iA/ω².
    fn fill_support_amplitudes(&mut self, out: &mut StiffnessEstimate) {
        if self.harmonic_n > 0 {
            let w = self.harmonic_speed / self.harmonic_n as f64;
            let scale = 2.0 / self.harmonic_n as f64 / (w * w).max(1e-9);
            for c in 0..CHANNELS {
                let d = self.harmonic[c] * Complex::new(0.0, -scale);
                out.support_amplitude_m[c] = d.norm();
                out.support_phase_rad[c] = d.arg();
            }
        } else {
            out.support_amplitude_m = [0.0; CHANNELS];
            out.support_phase_rad = [0.0; CHANNELS];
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

/// The model-error σ (relative) of an uncommissioned estimate `theta_rel` whose linearised
/// propagation of the stated uncertainty is `linear_rel`. An estimate more than 3 of those from
/// nominal is outside the range where the linearisation holds (one sensor 2 % off moves k_iy by
/// hundreds of points, and nonlinearly): there the stated uncertainty cannot bound the error, and
/// the whole departure from nominal is counted as possible model error (measured: without this
/// the shipped plant-paper-4-k1y-k3y scenario's uncommissioned k_iy were 17× nominal with 3σ
/// coverage 0.91).
fn model_error_sigma(linear_rel: f64, theta_rel: f64) -> f64 {
    let departure = (theta_rel - 1.0).abs();
    if departure > 3.0 * linear_rel {
        departure
    } else {
        linear_rel
    }
}

#[cfg(test)]
mod tests {
    use super::model_error_sigma;

    #[test]
    fn model_error_is_the_propagation_inside_its_range_and_the_departure_outside() {
        assert_eq!(model_error_sigma(0.05, 1.02), 0.05);
        assert_eq!(model_error_sigma(0.05, 0.9), 0.05);
        assert!((model_error_sigma(0.05, 0.8) - 0.2).abs() < 1e-12);
        assert!((model_error_sigma(2.0, -17.0) - 18.0).abs() < 1e-12);
    }
}
