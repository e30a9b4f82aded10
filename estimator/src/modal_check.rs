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
//!
//! Where the ambient response is too weak to track the modes (no feed on the deck, or too
//! little), most windows identify none, and the few that do may hold a pole of the noise. The
//! check then says so (`TOO_WEAK`) and neither learns nor checks until the modes come back.

use serde::Deserialize;
use springwatch_model::{DOF, Mode, SPRINGS, ScreenModel, config::Checker, matching_modes, suspension_modes};
use springwatch_wire::estimate::{ModeEstimate, ModesCheck, mode_flags, modes_check};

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
/// Two explanations of a departure that differ by less than this in χ² are not told apart
/// (the 95 % point of χ² with one degree of freedom).
const ALIKE_CHI2: f64 = 3.84;
/// Relative step of a parameter for the frequencies' sensitivity.
const STEP_REL: f64 = 1e-3;
/// Too weak to track: fewer than this share of the recent windows identified any mode…
const WEAK_SHARE: f64 = 0.5;
/// … over a memory of this many windows' lengths of data (so a few minutes without feed, at
/// the default 120 s windows every 30 s, do not yet count: ~2.6 min to fall from all to half).
const WEAK_MEMORY_LENGTHS: f64 = 2.0;
/// Detected changes remembered for the windows that straddle them (a 120 s window holds few;
/// one that held more than these is published as unknown).
const RECENT_CHANGES: usize = 128;

/// A detected change as the modes see it.
#[derive(Debug, Clone, Copy)]
struct RecentChange {
    /// It took effect between these, s (crate::tracker::ChangeEvent `from_s`, `at_s`).
    from_s: f64,
    to_s: f64,
    /// The frequencies predicted at the estimate before it.
    before_hz: [f64; DOF],
}

/// What a window of tracked modes mixes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WindowStates {
    /// No detected change inside it.
    One,
    /// Across a detected change: how far apart the estimate puts the mode in the states the
    /// window mixes, Hz.
    Mixed { spread_hz: f64 },
    /// Across a detected change, and a state's frequency is not known: the change came after
    /// the latest prediction, or more changes than are remembered fell inside the window.
    Unknown,
}

impl WindowStates {
    /// A published mode of such a window: flagged, its frequency's σ widened by half the
    /// spread (3σ then spans 1.5 times it); not identified where the spread is unknown.
    pub fn apply(self, e: &mut ModeEstimate) {
        match self {
            WindowStates::One => {}
            WindowStates::Mixed { spread_hz } => {
                e.flags |= mode_flags::MIXED_STATES;
                e.sigma_freq_hz = e.sigma_freq_hz.hypot(0.5 * spread_hz);
            }
            WindowStates::Unknown => e.flags = (e.flags | mode_flags::MIXED_STATES) & !mode_flags::IDENTIFIED,
        }
    }
}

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
    /// The same over the last window's length of data only (memory: the windows' overlap) and
    /// unclipped, for sizing a departure: the long mean still holds windows from before it.
    recent_wr: f64,
    recent_w1: f64,
    recent_w2: f64,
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
    /// The springs of each layout group (bit = spring index), for the suspect.
    group_springs: [u32; PMAX],
    /// The parameter the departure points to alone (no alternatives), while it does, with the
    /// change of θ that explains it and that change's σ.
    sole_suspect: Option<(usize, (f64, f64))>,
    /// Exponentially weighted count of the windows that identified any mode, and of all
    /// windows, and the windows seen: the ambient level as the tracker meets it.
    identified_windows: f64,
    all_windows: f64,
    windows_seen: u32,
    /// The latest detected changes, oldest first.
    recent_changes: [Option<RecentChange>; RECENT_CHANGES],
    /// The latest time a change no longer remembered may have taken effect, s.
    forgotten_to_s: f64,
    /// A change was detected after the latest window's prediction: that prediction is of the
    /// state before it.
    prediction_before_change: bool,
    out: ModesCheck,
}

/// Per mode, the recent mean departure from the prediction (relative frequency) and its
/// variance; None for a mode not in the test.
type Departures = [Option<(f64, f64)>; DOF];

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
        let mut group_springs = [0; PMAX];
        for (g, group) in layout.groups.iter().enumerate() {
            group_springs[g] = group.members.iter().map(|s| 1u32 << s.index()).fold(0, |a, b| a | b);
        }
        ModalCheck {
            group_springs,
            sole_suspect: None,
            cfg,
            reference,
            overlap_factor: (window_s / hop_s).max(1.0),
            sums: [Sums::default(); DOF],
            offset: [None; DOF],
            predicted_hz: [0.0; DOF],
            identified_windows: 0.0,
            all_windows: 0.0,
            windows_seen: 0,
            recent_changes: [None; RECENT_CHANGES],
            forgotten_to_s: f64::NEG_INFINITY,
            prediction_before_change: false,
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

    /// The estimate changed (a detected change that took effect between `from_s` and `to_s`;
    /// `theta_before` the estimate before it): the windows so far describe the old state.
    pub fn state_changed(&mut self, from_s: f64, to_s: f64, layout: &ParamLayout, theta_before: &[f64; PMAX]) {
        if let Some(oldest) = self.recent_changes[0] {
            self.forgotten_to_s = oldest.to_s;
        }
        self.recent_changes.rotate_left(1);
        self.recent_changes[RECENT_CHANGES - 1] = Some(RecentChange {
            from_s,
            to_s,
            before_hz: self.modes_at(layout, theta_before),
        });
        self.prediction_before_change = true;
        for s in self.sums.iter_mut() {
            *s = Sums {
                learn_wr: s.learn_wr,
                learn_w: s.learn_w,
                learn_n: s.learn_n,
                ..Sums::default()
            };
        }
        self.out.statistic = 0.0;
        self.out.windows = 0.0;
        if self.out.state == modes_check::DISAGREES {
            self.out.state = modes_check::AGREES;
        }
        self.clear_suspect();
    }

    fn clear_suspect(&mut self) {
        self.sole_suspect = None;
        let out = &mut self.out;
        (out.suspect_springs, out.alternative_springs) = (0, 0);
        (out.suspect_change, out.suspect_sigma) = (0.0, 0.0);
    }

    /// One applied window of tracked modes, with the estimate (θ and its covariance) it is to be
    /// checked against. `usable`: the window lies wholly after the last detected change.
    /// `unseen`: the parameters whose change the estimate's data would not see (CHANGE_UNSEEN).
    pub fn on_window(
        &mut self,
        modes: &[ModeEstimate; DOF],
        layout: &ParamLayout,
        theta: &[f64; PMAX],
        cov: &Mat,
        usable: bool,
        unseen: &[bool; PMAX],
    ) {
        let n = layout.n;
        let predicted = self.modes_at(layout, theta);
        self.predicted_hz = predicted;
        self.prediction_before_change = false;
        self.count_window(modes);
        if !usable || self.too_weak() {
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
        let mut departures: Departures = [None; DOF];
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
            let recent_decay = 1.0 - 1.0 / self.overlap_factor;
            // Not clipped: the clip that keeps one stray pole from raising the check would
            // take a real departure of more than 4σ for less than it is.
            s.recent_wr = recent_decay * s.recent_wr + w * (ratio - offset);
            s.recent_w1 = recent_decay * s.recent_w1 + w;
            s.recent_w2 = recent_decay * recent_decay * s.recent_w2 + w;
            let recent = s.recent_wr / s.recent_w1;
            let recent_var =
                self.overlap_factor * s.recent_w2 / (s.recent_w1 * s.recent_w1) + var_pred.max(0.0) + var_offset;
            departures[m] = Some((recent, recent_var));
        }
        if dof == 0 {
            if learning || self.offset.iter().all(|o| o.is_none()) {
                self.out.state = modes_check::LEARNING;
                self.clear_suspect();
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
        self.explain(layout, theta, &sens, &departures, unseen);
    }

    /// While the check disagrees, which one parameter's change explains the departure
    /// (issue 15 item 4, in part: the modes' own word on which spring moved). Per parameter p
    /// (each spring group, and the mass): the weighted least-squares size of a change of p
    /// alone, δ_p = Σ s_mp·r_m/v_m / Σ s_mp²/v_m, its σ_p = (Σ s_mp²/v_m)^−½, and the χ² it
    /// leaves (s: the relative frequencies' sensitivity, r: the modes' departures over the last
    /// window's length, v: their variances). A change that would take the parameter to zero or
    /// below explains nothing. The best is the suspect if what it explains is significant, what
    /// it leaves is within the noise of the other modes, and it is a spring group, the mass not
    /// explaining about as well. Groups within [`ALIKE_CHI2`] of it are its alternatives: the
    /// modes cannot tell them apart. The modes' errors are taken as independent, the
    /// prediction's too (its share is correlated across modes: σ may be understated where the
    /// estimate's own covariance leads).
    ///
    /// The estimate's own information then tells apart what the modes cannot: the departure is
    /// what the estimate did not follow, and it follows a change of a value its data see. So
    /// where some of the explanations about as good as the best are of values whose change the
    /// estimate would not see (`unseen`), only those stand (issue 15 item 4: the modes and
    /// the instrumental-variable estimate combined by what each knows).
    fn explain(
        &mut self,
        layout: &ParamLayout,
        theta: &[f64; PMAX],
        sens: &[[f64; PMAX]; DOF],
        r: &Departures,
        unseen: &[bool; PMAX],
    ) {
        self.clear_suspect();
        let out = &mut self.out;
        let dof = r.iter().flatten().count();
        if out.state != modes_check::DISAGREES || dof < 2 {
            return;
        }
        let chi2: f64 = r.iter().flatten().map(|(mean, var)| mean * mean / var).sum();
        // χ² left after each parameter's best change, and that change with its σ (in θ, and
        // relative to the parameter's current value).
        let mut left = [f64::INFINITY; PMAX];
        let mut size_abs = [(0.0, 0.0); PMAX];
        let mut size = [(0.0, 0.0); PMAX];
        for p in 0..layout.n {
            let (mut info, mut score) = (0.0, 0.0);
            for (m, d) in r.iter().enumerate() {
                if let Some((mean, var)) = d {
                    info += sens[m][p] * sens[m][p] / var;
                    score += sens[m][p] * mean / var;
                }
            }
            let now = theta[p].abs().max(1e-9);
            let change = score / info / now;
            if info > 0.0 && info.is_finite() && change.is_finite() && change > -1.0 {
                left[p] = chi2 - score * score / info;
                size_abs[p] = (score / info, info.sqrt().recip());
                size[p] = (change, info.sqrt().recip() / now);
            }
        }
        let by_left = |a: &usize, b: &usize| left[*a].total_cmp(&left[*b]);
        let Some(best_of_all) = (0..layout.n).min_by(by_left) else {
            return;
        };
        let alike = |p: usize| left[p] - left[best_of_all] <= ALIKE_CHI2;
        let unseen_alike = (0..layout.n).any(|p| alike(p) && unseen[p]);
        let stands = |p: usize| alike(p) && (unseen[p] || !unseen_alike);
        let Some(best) = (0..layout.n).filter(|&p| stands(p)).min_by(by_left) else {
            return;
        };
        // The change must explain a significant part of the recent departure (the long mean
        // that raised the check can stand while the recent one is noise), leave only noise,
        // and be a spring's: where the mass explains it about as well, no spring is named
        // (seen or not: a load the estimate has wrong is likelier than a spring it missed).
        let explained = chi2 - left[best];
        let mass_alike = alike(layout.mass_index);
        if best == layout.mass_index
            || mass_alike
            || !left[best].is_finite()
            || explained < chi2_quantile(1, self.cfg.p_value)
            || left[best] > chi2_quantile(dof - 1, self.cfg.p_value)
        {
            return;
        }
        out.suspect_springs = self.group_springs[best];
        (out.suspect_change, out.suspect_sigma) = size[best];
        for g in 0..layout.groups.len() {
            if g != best && stands(g) {
                out.alternative_springs |= self.group_springs[g];
            }
        }
        if out.alternative_springs == 0 {
            self.sole_suspect = Some((best, size_abs[best]));
        }
    }

    /// Counts a window towards the ambient level the tracker meets (any tracked mode identified).
    fn count_window(&mut self, modes: &[ModeEstimate; DOF]) {
        if !modes.iter().any(|e| e.tracked()) {
            return; // nothing to track (every mode too damped): not a question of the level
        }
        let decay = 1.0 - 1.0 / (WEAK_MEMORY_LENGTHS * self.overlap_factor);
        let any = modes.iter().any(|e| e.tracked() && e.identified());
        self.identified_windows = decay * self.identified_windows + if any { 1.0 } else { 0.0 };
        self.all_windows = decay * self.all_windows + 1.0;
        self.windows_seen = self.windows_seen.saturating_add(1);
    }

    /// The ambient response is too weak to track the modes: over the recent windows (at least a
    /// window's length of data), fewer than half identified any.
    pub fn too_weak(&self) -> bool {
        self.windows_seen as f64 >= self.overlap_factor && self.identified_windows < WEAK_SHARE * self.all_windows
    }

    /// The check as published: too weak to track, unless a disagreement stands (nothing has
    /// answered it since).
    pub fn published(&self) -> ModesCheck {
        let mut out = self.out;
        if self.too_weak() && out.state != modes_check::DISAGREES {
            out.state = modes_check::TOO_WEAK;
        }
        out
    }

    /// Whether the modes contradict a value resting on the groups of `params`: while the check
    /// disagrees, every value if no one spring explains the departure; else only those of the
    /// suspect and of the groups the modes cannot tell from it (the others, and the mass, fit
    /// the modes once the suspect is changed).
    pub fn contradicts(&self, params: &[(usize, f64)]) -> bool {
        let c = &self.out;
        if c.state != modes_check::DISAGREES {
            return false;
        }
        if c.suspect_springs == 0 {
            return true;
        }
        let pointed = c.suspect_springs | c.alternative_springs;
        params
            .iter()
            .any(|&(i, _)| self.group_springs.get(i).is_some_and(|m| m & pointed != 0))
    }

    /// The modes' size of the value of `params`: the change of θ (relative to nominal) that
    /// explains their departure from the estimate, and its σ. Only while the check disagrees
    /// and its departure points to that one parameter alone.
    pub fn sized(&self, params: &[(usize, f64)]) -> Option<(f64, f64)> {
        match (self.sole_suspect, params) {
            (Some((p, size)), &[(i, w)]) if p == i && w == 1.0 && self.out.state == modes_check::DISAGREES => {
                Some(size)
            }
            _ => None,
        }
    }

    /// What a window of data from `start_s` to `end_s` mixes, for mode `m`: the states before
    /// each detected change inside it, and the state at its end (the one before the first
    /// change after it, else the latest window's prediction).
    ///
    /// A window that straddles a load step or a break holds two sets of modes (a 5 % load
    /// step moves them by 2.5 %, eight times Au's floor), so its one frequency is a mixture
    /// whose σ the stationary floor does not give (before: 4 of the bounce pair's 8 windows
    /// across a step outside 3σ, on the paper's screen under load steps).
    pub fn window_states(&self, m: usize, start_s: f64, end_s: f64) -> WindowStates {
        if self.forgotten_to_s > start_s {
            return WindowStates::Unknown;
        }
        let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
        let mut valid = true;
        let mut include = |f: f64| {
            valid &= f.is_finite() && f > 0.0;
            lo = lo.min(f);
            hi = hi.max(f);
        };
        let mut straddles = false;
        let mut at_end = None;
        for c in self.recent_changes.iter().flatten() {
            if c.from_s >= end_s {
                at_end = Some(c.before_hz[m]);
                break;
            }
            if c.to_s > start_s {
                straddles = true;
                include(c.before_hz[m]);
            }
        }
        if !straddles {
            return WindowStates::One;
        }
        match at_end {
            Some(f) => include(f),
            None if self.prediction_before_change => return WindowStates::Unknown,
            None => include(self.predicted_hz[m]),
        }
        if valid {
            WindowStates::Mixed { spread_hz: hi - lo }
        } else {
            WindowStates::Unknown
        }
    }

    /// The frequencies the estimate predicts at the latest window, in the model's mode order.
    pub fn predicted_hz(&self) -> [f64; DOF] {
        self.predicted_hz
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use springwatch_model::{ScreenParams, SpringId};

    /// The paper's screen, its estimate at nominal with a tight covariance.
    fn papers_screen_at_nominal() -> (ScreenModel, ParamLayout, [f64; PMAX], Mat) {
        let model = ScreenModel::new(&ScreenParams::slk3661w());
        let layout = ParamLayout::new(&model);
        let mut theta = [0.0; PMAX];
        theta[..layout.n].fill(1.0);
        let mut cov = Mat::zeros();
        for i in 0..layout.n {
            cov[(i, i)] = 1e-6;
        }
        (model, layout, theta, cov)
    }

    /// Windows of modes at the model's own frequencies times an offset (an imperfect model),
    /// scattered by their σ; then two modes move, by 3 % and 2 % (7.5σ and 5σ of one window),
    /// with the estimate unchanged, as a spring the harmonic does not see would move them. The
    /// offsets rest on twelve overlapping windows (σ 0.58 of a window's) and a window counts for
    /// at most 4σ, so a departure needs some twenty windows to show.
    #[test]
    fn a_mode_that_moves_while_the_estimate_stands_still_disagrees() {
        let (model, layout, theta, cov) = papers_screen_at_nominal();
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
            check.on_window(&window(k, 0.0), &layout, &theta, &cov, true, &[false; PMAX]);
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
            check.on_window(&window(k, 0.03), &layout, &theta, &cov, true, &[false; PMAX]);
            if check.published().state == modes_check::DISAGREES {
                disagreed_after = Some(k - 40 + 1);
                break;
            }
        }
        let after = disagreed_after.expect("the moved modes never disagreed");
        assert!((2..=40).contains(&after), "disagreed after {after} windows");
        // The estimate follows (a detected change): the old windows are forgotten.
        check.state_changed(0.0, 0.0, &layout, &theta);
        assert_eq!(check.published().state, modes_check::AGREES);
        // A window that straddles the change is not used.
        check.on_window(&window(80, 0.0), &layout, &theta, &cov, false, &[false; PMAX]);
        assert_eq!(check.published().windows, 0.0);
    }

    /// The modes move as a 10 % loss of k2y moves them, the estimate standing still: once the
    /// check disagrees, the departure points to k2y (or to a spring the modes cannot tell from
    /// it), sized within its σ; a load error points to no spring.
    #[test]
    fn a_departure_points_to_the_spring_that_moved_the_modes() {
        let (model, layout, theta, cov) = papers_screen_at_nominal();
        let k2y = layout.groups.iter().position(|g| g.name == "k2y").expect("k2y");
        let k2y_bit = 1u32 << "k2y".parse::<SpringId>().expect("k2y").index();
        let scatter = |k: usize, m: usize| (((k * 7 + m * 3) % 11) as f64 - 5.0) / 5.0;
        let run_unseen = |moved: &[f64; PMAX], unseen: &[bool; PMAX]| {
            let mut check = ModalCheck::new(ModesCheckConfig::default(), &model, &layout, 120.0, 30.0);
            let at = |th: &[f64; PMAX]| check.modes_at(&layout, th);
            let (before, after) = (at(&theta), at(moved));
            let window = |k: usize, f: &[f64; DOF]| -> [ModeEstimate; DOF] {
                std::array::from_fn(|m| ModeEstimate {
                    freq_hz: f[m] * (1.0 + 0.002 * scatter(k, m)),
                    sigma_freq_hz: 0.002 * f[m],
                    flags: mode_flags::IDENTIFIED,
                    ..ModeEstimate::default()
                })
            };
            for k in 0..20 {
                check.on_window(&window(k, &before), &layout, &theta, &cov, true, unseen);
            }
            for k in 20..80 {
                check.on_window(&window(k, &after), &layout, &theta, &cov, true, unseen);
                if check.published().state == modes_check::DISAGREES {
                    // Twenty windows more of the moved modes fill the long mean; then the
                    // modes return: what the check publishes over the next windows.
                    let at_disagreement = check.clone();
                    for j in k + 1..k + 21 {
                        check.on_window(&window(j, &after), &layout, &theta, &cov, true, unseen);
                    }
                    let back: Vec<ModesCheck> = (k + 21..k + 60)
                        .map(|j| {
                            check.on_window(&window(j, &before), &layout, &theta, &cov, true, unseen);
                            check.published()
                        })
                        .collect();
                    return Some((at_disagreement, back));
                }
            }
            None
        };
        let run = |moved: &[f64; PMAX]| run_unseen(moved, &[false; PMAX]);
        let mut broken = theta;
        broken[k2y] = 0.9;
        let (check, _) = run(&broken).expect("the moved modes never disagreed");
        let c = check.published();
        println!("k2y −10 %: {c:?}");
        // Only what the departure points to is contradicted; the other springs and the mass
        // fit the modes once k2y is changed.
        let group = |name: &str| layout.groups.iter().position(|g| g.name == name).expect("group");
        assert!(check.contradicts(&[(k2y, 1.0)]));
        let k1y = group("k1y");
        assert_eq!(
            check.contradicts(&[(k1y, 1.0)]),
            c.alternative_springs & (1 << "k1y".parse::<SpringId>().expect("k1y").index()) != 0
        );
        assert!(!check.contradicts(&[(layout.mass_index, 1.0)]));
        assert!(
            (c.suspect_springs | c.alternative_springs) & k2y_bit != 0,
            "k2y neither the suspect nor an alternative: {c:?}"
        );
        assert!(
            (c.suspect_change + 0.10).abs() <= 3.0 * c.suspect_sigma.max(0.005),
            "sized {c:?}"
        );
        let mut heavier = theta;
        heavier[layout.mass_index] = 1.03;
        // The modes return after the loss: the long mean keeps the check disagreeing for some
        // windows while the recent departure fades, and a spring is named only while what it
        // explains of the recent departure is significant ((δ/σ)² is that part of χ²).
        let (_, back) = run(&broken).expect("the moved modes never disagreed");
        let named: Vec<&ModesCheck> = back.iter().filter(|c| c.suspect_springs != 0).collect();
        assert!(named.len() < back.iter().filter(|c| c.state == modes_check::DISAGREES).count());
        let significant = chi2_quantile(1, ModesCheckConfig::default().p_value);
        for c in named {
            assert!(
                (c.suspect_change / c.suspect_sigma).powi(2) >= significant,
                "named on noise: {c:?}"
            );
        }
        let (check, _) = run(&heavier).expect("a 3 % mass error never disagreed");
        let c = check.published();
        println!("mass +3 %: {c:?}");
        assert_eq!(c.suspect_springs, 0, "a mass error named a spring: {c:?}");
        // No one spring explains it: every value is contradicted.
        assert!(check.contradicts(&[(group("k1y"), 1.0)]) && check.contradicts(&[(layout.mass_index, 1.0)]));

        // What the modes cannot tell apart, the estimate can: of the springs that explain the
        // departure about as well, one whose change the estimate would not see is the one
        // that moved unfollowed (random screen 1's k2y beside k4y, in the ambient acceptance).
        let (check, _) = run(&broken).expect("the moved modes never disagreed");
        let alike = check.published().suspect_springs | check.published().alternative_springs;
        let alike_groups: Vec<usize> = (0..layout.groups.len())
            .filter(|&g| check.group_springs[g] & alike != 0)
            .collect();
        assert!(
            alike_groups.len() >= 2,
            "the modes tell k2y apart alone here: {alike_groups:?}"
        );
        for &g in &alike_groups {
            let mut unseen = [false; PMAX];
            unseen[g] = true;
            // A spring beyond the alike ones, unseen too, explains worse: it does not stand.
            let far = (0..layout.groups.len())
                .find(|p| !alike_groups.contains(p))
                .expect("a far group");
            unseen[far] = true;
            let (check, _) = run_unseen(&broken, &unseen).expect("the moved modes never disagreed");
            let c = check.published();
            assert_eq!(
                c.suspect_springs, check.group_springs[g],
                "unseen {}: {c:?}",
                layout.groups[g].name
            );
            assert_eq!(c.alternative_springs, 0, "unseen {}: {c:?}", layout.groups[g].name);
            // The others it was alike with fit the modes once it is changed: vouched for.
            for &o in alike_groups.iter().filter(|&&o| o != g) {
                assert!(!check.contradicts(&[(o, 1.0)]), "{}", layout.groups[o].name);
            }
        }
        // A load the estimate has wrong still names no spring, however unseen the springs.
        let mut springs_unseen = [false; PMAX];
        springs_unseen[..layout.groups.len()].fill(true);
        let (check, _) = run_unseen(&heavier, &springs_unseen).expect("a 3 % mass error never disagreed");
        assert_eq!(check.published().suspect_springs, 0, "{:?}", check.published());
        assert_eq!(check.sized(&[(group("k1y"), 1.0)]), None);
        // The modes size the sole suspect: θ's change, in θ (at nominal θ = 1, the relative one).
        let mut unseen_k2y = [false; PMAX];
        unseen_k2y[k2y] = true;
        let (check, _) = run_unseen(&broken, &unseen_k2y).expect("the moved modes never disagreed");
        let (change, sigma) = check.sized(&[(k2y, 1.0)]).expect("k2y sized");
        assert!((change + 0.10).abs() <= 3.0 * sigma, "{change} ± {sigma}");
        assert_eq!(check.sized(&[(k2y, 0.5)]), None, "a share of k2y is not k2y");
        // A spring seen stays as it was: nothing alike is unseen.
        let mut unseen_far = [false; PMAX];
        unseen_far[(0..layout.groups.len())
            .find(|p| !alike_groups.contains(p))
            .expect("far")] = true;
        let (check, _) = run_unseen(&broken, &unseen_far).expect("the moved modes never disagreed");
        assert_eq!(
            check.published().suspect_springs | check.published().alternative_springs,
            alike
        );
    }

    /// A window across a load step mixes the modes before it and after it: its spread is how
    /// far apart the estimate put them, whatever came after the window; a window wholly on
    /// one side mixes nothing; a state not yet predicted, or a change no longer remembered,
    /// leaves it unknown.
    #[test]
    fn a_window_across_a_change_spreads_over_the_states_it_mixes() {
        let (model, layout, nominal, _) = papers_screen_at_nominal();
        let mut check = ModalCheck::new(ModesCheckConfig::default(), &model, &layout, 120.0, 30.0);
        let loaded = |factor: f64| {
            let mut th = nominal;
            th[layout.mass_index] = factor;
            th
        };
        let bounce = |th: &[f64; PMAX]| check.modes_at(&layout, th)[2];
        let (f0, f1, f2) = (bounce(&nominal), bounce(&loaded(1.05)), bounce(&loaded(1.10)));
        // A 5 % load lowers the bounce mode by about 2.4 %.
        assert!((f1 / f0 - 1.0 + 0.024).abs() < 0.002, "{f0} {f1}");
        let spread = |c: &ModalCheck, start: f64, end: f64| match c.window_states(2, start, end) {
            WindowStates::Mixed { spread_hz } => spread_hz,
            other => panic!("{other:?}"),
        };
        // As a window's check does.
        let predict = |c: &mut ModalCheck, th: &[f64; PMAX]| {
            c.predicted_hz = c.modes_at(&layout, th);
            c.prediction_before_change = false;
        };
        // Took effect between 499 and 501 s.
        check.state_changed(499.0, 501.0, &layout, &nominal);
        assert_eq!(check.window_states(2, 400.0, 520.0), WindowStates::Unknown);
        predict(&mut check, &loaded(1.05));
        assert_eq!(check.window_states(2, 200.0, 320.0), WindowStates::One);
        assert!((spread(&check, 400.0, 520.0) - (f0 - f1)).abs() < 1e-12);
        assert_eq!(check.window_states(2, 510.0, 630.0), WindowStates::One);
        // Data that end before the change is known to have taken effect, and begin after.
        assert!((spread(&check, 379.5, 499.5) - (f0 - f1)).abs() < 1e-12);
        assert!((spread(&check, 500.5, 620.5) - (f0 - f1)).abs() < 1e-12);
        // A later change: the window's end state is the one before it, not the current one.
        check.state_changed(700.0, 701.0, &layout, &loaded(1.05));
        predict(&mut check, &loaded(1.10));
        assert!((spread(&check, 400.0, 520.0) - (f0 - f1)).abs() < 1e-12);
        assert!((spread(&check, 650.0, 770.0) - (f1 - f2)).abs() < 1e-12);
        assert!((spread(&check, 450.0, 750.0) - (f0 - f2)).abs() < 1e-12);
        // More changes inside a window than are remembered.
        for k in 0..RECENT_CHANGES {
            check.state_changed(800.0 + k as f64, 801.0 + k as f64, &layout, &loaded(1.10));
        }
        predict(&mut check, &loaded(1.10));
        assert_eq!(check.window_states(2, 690.0, 810.0), WindowStates::Unknown);
        assert_eq!(spread(&check, 795.0, 915.0), 0.0);
    }

    /// The feed stops: the windows identify no mode. After a few minutes the check says the
    /// ambient response is too weak to track, learns and checks nothing (a stray pole among the
    /// empty windows moves nothing), and returns once the modes do. Modes that are not tracked
    /// at all (every mode too damped) are not a weak response.
    #[test]
    fn windows_without_modes_are_too_weak_to_track() {
        let (model, layout, theta, cov) = papers_screen_at_nominal();
        let mut check = ModalCheck::new(ModesCheckConfig::default(), &model, &layout, 120.0, 30.0);
        let predicted = check.modes_at(&layout, &theta);
        let identified: [ModeEstimate; DOF] = std::array::from_fn(|m| ModeEstimate {
            freq_hz: predicted[m],
            sigma_freq_hz: 0.002 * predicted[m],
            flags: mode_flags::IDENTIFIED,
            ..ModeEstimate::default()
        });
        let empty = [ModeEstimate::default(); DOF];
        // A pole of the noise: every mode 10 % off.
        let stray = identified.map(|e| ModeEstimate {
            freq_hz: 1.1 * e.freq_hz,
            ..e
        });
        for _ in 0..20 {
            check.on_window(&identified, &layout, &theta, &cov, true, &[false; PMAX]);
        }
        let agreeing = check.published();
        assert_eq!(agreeing.state, modes_check::AGREES);
        let mut weak_after = None;
        for k in 1..=20 {
            let window = if k == 10 || k == 17 { &stray } else { &empty };
            check.on_window(window, &layout, &theta, &cov, true, &[false; PMAX]);
            if weak_after.is_none() && check.published().state == modes_check::TOO_WEAK {
                weak_after = Some(k);
            }
        }
        let after = weak_after.expect("never too weak");
        // Half a memory of 8 windows: more than a window's length (4), at most 2 lengths.
        assert!((5..=8).contains(&after), "too weak after {after} windows");
        let weak = check.published();
        assert!(check.too_weak(), "{weak:?}");
        assert_eq!(
            (weak.statistic, weak.windows),
            (agreeing.statistic, agreeing.windows),
            "the stray pole counted"
        );
        let mut back_after = None;
        for k in 1..=20 {
            check.on_window(&identified, &layout, &theta, &cov, true, &[false; PMAX]);
            if back_after.is_none() && check.published().state == modes_check::AGREES {
                back_after = Some(k);
            }
        }
        assert!(back_after.is_some_and(|k| k <= 8), "back after {back_after:?} windows");
        let mut untracked = ModalCheck::new(ModesCheckConfig::default(), &model, &layout, 120.0, 30.0);
        let not_tracked = empty.map(|e| ModeEstimate {
            flags: mode_flags::NOT_TRACKED,
            ..e
        });
        for _ in 0..20 {
            untracked.on_window(&not_tracked, &layout, &theta, &cov, true, &[false; PMAX]);
        }
        assert!(!untracked.too_weak());
        assert_eq!(untracked.published().state, modes_check::LEARNING);
    }
}
