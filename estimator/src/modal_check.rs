//! The tracked suspension modes against the modes the spring estimate predicts (issue 15 item 5;
//! estimator/README.md "Suspension modes").
//!
//! A mode's frequency needs only the clock (MODEL.md "Suspension modes and what ambient data can
//! add"): no sensor gain, force or damping calibration. So it checks the instrumental-variable
//! estimate from the outside. The frequencies the estimate predicts (the calibrated model's
//! modes at the estimated stiffnesses and mass) are compared with the tracked ones:
//! - per mode, the ratio tracked / predicted is first learnt over `learn_windows` windows (the
//!   model's own offset: an inertia error of 1.5 % moves a rotational mode by 0.75 %);
//! - then the departure of the ratio from that offset is averaged over the recent windows
//!   (exponential memory of `memory_windows`; one window counts for at most 4 of its σ), and χ²
//!   over the modes is tested against the threshold of `p_value`;
//! - its variance is the tracked frequency's (the overlap of windows counted), the
//!   prediction's (the estimate's covariance through the frequencies' sensitivity: a mode that
//!   rests on a spring the data leave open says nothing), and the offset's.
//!
//! A departure means the modes moved and the estimate did not follow: a change that the
//! harmonic has not sized (a spring the steady data cannot see), or an estimate that the data
//! do not determine. A detected change of the estimate starts the average again: the windows
//! before it describe the old state.

use serde::Deserialize;
use springwatch_model::{DOF, Mode, SPRINGS, ScreenModel, config::Checker, matching_modes, suspension_modes};
use springwatch_wire::estimate::{ModeEstimate, ModesCheck, modes_check};

use crate::layout::{PMAX, ParamLayout};
use crate::linalg::{Mat, chi2_quantile};

/// `[estimator.modal.check]`: the modes against the spring estimate.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModesCheckConfig {
    /// Windows over which each mode's offset against the model is learnt.
    pub learn_windows: u32,
    /// Memory of the running average of the departure, windows (exponential).
    pub memory_windows: f64,
    /// False-departure probability per test (one test per window).
    pub p_value: f64,
}

impl Default for ModesCheckConfig {
    fn default() -> ModesCheckConfig {
        ModesCheckConfig {
            learn_windows: 12,
            memory_windows: 20.0,
            p_value: 1e-6,
        }
    }
}

impl ModesCheckConfig {
    pub fn check(&self, prefix: &str, c: &mut Checker) {
        let k = |n: &str| format!("{prefix}.{n}");
        c.within(k("learn_windows"), self.learn_windows as f64, 1.0, 1000.0, "windows");
        c.within(k("memory_windows"), self.memory_windows, 1.0, 10_000.0, "windows");
        c.within(k("p_value"), self.p_value, 1e-15, 0.1, "probability");
    }
}

/// A window's departure counts for at most this many of its σ.
const CLIP: f64 = 4.0;
/// Relative step of a parameter for the frequencies' sensitivity.
const STEP_REL: f64 = 1e-3;

/// Per-mode running sums (all of relative frequency).
#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    /// Learning: Σ w·ratio and Σ w, w = 1/σ².
    learn_wr: f64,
    learn_w: f64,
    learn_n: u32,
    /// Checking: exponentially weighted Σ w·r, Σ w and Σ w² σ² (= Σ w).
    wr: f64,
    w1: f64,
    w2: f64,
}

/// The check, fed one window at a time. Allocation-free.
#[derive(Debug, Clone)]
pub struct ModalCheck {
    cfg: ModesCheckConfig,
    /// The calibrated model (commissioned inertia) whose modes are predicted.
    model: ScreenModel,
    reference: [Mode; DOF],
    /// Windows overlap: each counts for hop/window of an independent one.
    overlap_factor: f64,
    sums: [Sums; DOF],
    /// The offset per mode once learnt (ratio, and its variance).
    offset: [Option<(f64, f64)>; DOF],
    predicted_hz: [f64; DOF],
    out: ModesCheck,
}

impl ModalCheck {
    /// `window_s`, `hop_s`: the tracker's windows.
    pub fn new(
        cfg: ModesCheckConfig,
        model: &ScreenModel,
        layout: &ParamLayout,
        window_s: f64,
        hop_s: f64,
    ) -> ModalCheck {
        let mut model = model.clone();
        model.inertia_kg_m2 = layout.inertia_kg_m2;
        let reference = suspension_modes(&model, model.mass_kg, &model.nominal_stiffness_n_per_m);
        ModalCheck {
            cfg,
            reference,
            overlap_factor: (window_s / hop_s).max(1.0),
            sums: [Sums::default(); DOF],
            offset: [None; DOF],
            predicted_hz: [0.0; DOF],
            out: ModesCheck {
                state: modes_check::LEARNING,
                ..ModesCheck::default()
            },
            model,
        }
    }

    /// The modes of the model at θ (relative to nominal; kept physical), in the reference order.
    fn modes_at(&self, layout: &ParamLayout, theta: &[f64; PMAX]) -> [f64; DOF] {
        let mut th = *theta;
        for t in th.iter_mut().take(layout.n) {
            *t = t.clamp(0.2, 2.0);
        }
        let k: [f64; SPRINGS] = layout.spring_stiffness(&th, &self.model.nominal_stiffness_n_per_m);
        let mass = self.model.mass_kg * th[layout.mass_index];
        let modes = suspension_modes(&self.model, mass, &k);
        matching_modes(&self.reference, &modes, &self.model.mass_matrix(mass)).map(|m| m.freq_hz)
    }

    /// The estimate changed (a detected change): the windows so far describe the old state.
    pub fn state_changed(&mut self) {
        for s in self.sums.iter_mut() {
            s.wr = 0.0;
            s.w1 = 0.0;
            s.w2 = 0.0;
        }
        self.out.statistic = 0.0;
        self.out.windows = 0.0;
        if self.out.state == modes_check::DISAGREES {
            self.out.state = modes_check::AGREES;
        }
    }

    /// One applied window of tracked modes, with the estimate (θ and its covariance) it is to be
    /// checked against. `usable`: the window lies wholly after the last detected change.
    pub fn on_window(
        &mut self,
        modes: &[ModeEstimate; DOF],
        layout: &ParamLayout,
        theta: &[f64; PMAX],
        cov: &Mat,
        usable: bool,
    ) {
        let n = layout.n;
        let predicted = self.modes_at(layout, theta);
        self.predicted_hz = predicted;
        if !usable {
            return;
        }
        // The prediction's variance per mode: Σ over parameters of the sensitivity through cov.
        let mut sens = [[0.0; PMAX]; DOF];
        for i in 0..n {
            let mut th = *theta;
            let h = STEP_REL * theta[i].abs().max(0.2);
            th[i] += h;
            let moved = self.modes_at(layout, &th);
            for m in 0..DOF {
                sens[m][i] = (moved[m] / predicted[m] - 1.0) / h;
            }
        }
        let decay = 1.0 - 1.0 / self.cfg.memory_windows;
        let mut chi2 = 0.0;
        let mut dof = 0;
        let mut learning = false;
        for m in 0..DOF {
            let e = &modes[m];
            if !(e.identified() && predicted[m] > 0.0 && e.freq_hz.is_finite() && e.sigma_freq_hz > 0.0) {
                continue;
            }
            let ratio = e.freq_hz / predicted[m];
            let var_meas = (e.sigma_freq_hz / e.freq_hz).powi(2);
            let mut var_pred = 0.0;
            for i in 0..n {
                for j in 0..n {
                    var_pred += sens[m][i] * sens[m][j] * cov[(i, j)];
                }
            }
            let s = &mut self.sums[m];
            // Huber: one window's departure counts for at most CLIP σ. A pole that SSI gave
            // the wrong mode (an 18 % outlier was seen, within the tracker's 20 % search) then
            // moves the mean by a few σ once and fades, while a real shift still adds up.
            let clip = CLIP * var_meas.sqrt();
            let Some((offset, var_offset)) = self.offset[m] else {
                let w = 1.0 / (var_meas + var_pred.max(0.0));
                let ratio = if s.learn_n >= 3 {
                    let mean = s.learn_wr / s.learn_w;
                    mean + (ratio - mean).clamp(-clip, clip)
                } else {
                    ratio
                };
                s.learn_wr += w * ratio;
                s.learn_w += w;
                s.learn_n += 1;
                if s.learn_n >= self.cfg.learn_windows {
                    self.offset[m] = Some((s.learn_wr / s.learn_w, self.overlap_factor / s.learn_w));
                } else {
                    learning = true;
                }
                continue;
            };
            let w = 1.0 / var_meas;
            s.wr = decay * s.wr + w * (ratio - offset).clamp(-clip, clip);
            s.w1 = decay * s.w1 + w;
            s.w2 = decay * decay * s.w2 + w;
            let mean = s.wr / s.w1;
            let var = self.overlap_factor * s.w2 / (s.w1 * s.w1) + var_pred.max(0.0) + var_offset;
            chi2 += mean * mean / var;
            dof += 1;
        }
        if dof == 0 {
            if learning || self.offset.iter().all(|o| o.is_none()) {
                self.out.state = modes_check::LEARNING;
            }
            return;
        }
        self.out.windows += 1.0;
        self.out.statistic = chi2;
        self.out.threshold = chi2_quantile(dof, self.cfg.p_value);
        self.out.modes = dof as u32;
        self.out.state = if chi2 > self.out.threshold {
            modes_check::DISAGREES
        } else {
            modes_check::AGREES
        };
    }

    pub fn published(&self) -> ModesCheck {
        self.out
    }

    /// The frequencies the estimate predicts at the latest window, in the model's mode order.
    pub fn predicted_hz(&self) -> [f64; DOF] {
        self.predicted_hz
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use springwatch_model::ScreenParams;
    use springwatch_wire::estimate::mode_flags;

    /// Windows of modes at the model's own frequencies times an offset (an imperfect model),
    /// scattered by their σ; then two modes move, by 3 % and 2 % (7.5σ and 5σ of one window),
    /// with the estimate unchanged, as a spring the harmonic does not see would move them. The
    /// offsets rest on twelve overlapping windows (σ 0.58 of a window's) and a window counts for
    /// at most 4σ, so a departure needs some twenty windows to show.
    #[test]
    fn a_mode_that_moves_while_the_estimate_stands_still_disagrees() {
        let screen = ScreenParams::slk3661w();
        let model = ScreenModel::new(&screen);
        let layout = ParamLayout::new(&model);
        let mut theta = [0.0; PMAX];
        theta[..layout.n].fill(1.0);
        let mut cov = Mat::zeros();
        for i in 0..layout.n {
            cov[(i, i)] = 1e-6;
        }
        let mut check = ModalCheck::new(ModesCheckConfig::default(), &model, &layout, 120.0, 30.0);
        let predicted = check.modes_at(&layout, &theta);
        let offset = [1.004, 0.995, 1.0, 1.008, 0.99, 1.002];
        // Deterministic scatter within ±1σ.
        let scatter = |k: usize, m: usize| (((k * 7 + m * 3) % 11) as f64 - 5.0) / 5.0;
        let window = |k: usize, moved: f64| -> [ModeEstimate; DOF] {
            std::array::from_fn(|m| {
                let sigma = 0.004 * predicted[m];
                let shift = match m {
                    2 => 1.0 - moved,
                    3 => 1.0 - moved * 2.0 / 3.0,
                    _ => 1.0,
                };
                ModeEstimate {
                    freq_hz: predicted[m] * offset[m] * shift + sigma * scatter(k, m),
                    sigma_freq_hz: sigma,
                    window_end_s: 120.0 + 30.0 * k as f64,
                    window_s: 120.0,
                    flags: mode_flags::IDENTIFIED,
                    ..ModeEstimate::default()
                }
            })
        };
        for k in 0..40 {
            check.on_window(&window(k, 0.0), &layout, &theta, &cov, true);
            // Twelve windows learn the offsets; the check begins with the next.
            let want = if k < 12 {
                modes_check::LEARNING
            } else {
                modes_check::AGREES
            };
            assert_eq!(check.published().state, want, "window {k}: {:?}", check.published());
        }
        let mut disagreed_after = None;
        for k in 40..100 {
            check.on_window(&window(k, 0.03), &layout, &theta, &cov, true);
            if check.published().state == modes_check::DISAGREES {
                disagreed_after = Some(k - 40 + 1);
                break;
            }
        }
        let after = disagreed_after.expect("the moved modes never disagreed");
        assert!((2..=40).contains(&after), "disagreed after {after} windows");
        // The estimate follows (a detected change): the old windows are forgotten.
        check.state_changed();
        assert_eq!(check.published().state, modes_check::AGREES);
        // A window that straddles the change is not used.
        check.on_window(&window(80, 0.0), &layout, &theta, &cov, false);
        assert_eq!(check.published().windows, 0.0);
    }
}
