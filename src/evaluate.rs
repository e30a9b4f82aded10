//! Evaluation: the producer's simulation and the estimator core in one process, as fast as the
//! CPU allows, scored against the ground truth (only here, never inside the estimator).

use serde::Serialize;
use springwatch_alarm::{AlarmConfig, AlarmCore, Now, Transition};
use springwatch_estimator::baseline::Baseline;
use springwatch_estimator::{EstimatorConfig, EstimatorCore};
use springwatch_model::{
    ChannelId, DOF, Mode, SPRINGS, ScreenModel, ScreenParams, SpringId, matching_modes, suspension_modes,
};
use springwatch_producer::{PlantSim, Scenario};
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::{ParamEstimate, StiffnessEstimate, param_flags};

/// Truth at one frame end.
#[derive(Debug, Clone, Copy)]
struct TruthPoint {
    t_s: f64,
    stiffness: [f64; 12],
    load_kg: f64,
    /// Sums over this and every earlier point: a window's mean in O(1), so that scoring hours
    /// of estimates, each over its own window, stays linear.
    sum_stiffness: [f64; 12],
    sum_load_kg: f64,
}

/// One published estimate, kept for scoring.
#[derive(Debug, Clone)]
pub struct Published {
    pub estimate: StiffnessEstimate,
}

#[derive(Debug, Clone, Serialize)]
pub struct FinalSpring {
    pub estimate: f64,
    pub sigma: f64,
    pub truth: f64,
    pub identifiable: bool,
    /// A member of a group: only the group's sum is estimated, and this is its nominal share.
    pub grouped: bool,
    /// The current data could not show a change of it (`estimator.detectable_change_rel`):
    /// not identifiable, whatever its σ.
    pub change_unseen: bool,
    /// … but sized: the loss bounds the loss now from below, and the alarm raises on it
    /// (param_flags::LOSS_AT_LEAST).
    pub loss_at_least: bool,
    /// … or sized by the tracked suspension modes instead, which point to it alone
    /// (param_flags::SIZED_BY_MODES): the alarm raises on it.
    pub sized_by_modes: bool,
    /// The tracked suspension modes contradict this estimate (the modes check disagrees, and
    /// points to it or to no one spring): not identifiable, whatever its σ.
    pub modes_disagree: bool,
    /// A detected change freed it and the data since do not size it: size pending the next
    /// run-up or coast-down.
    pub size_pending: bool,
    /// Commissioned: the change against the baseline and its σ (relative), and the true change
    /// against the plant as it was when the baseline was taken.
    pub change: Option<f64>,
    pub change_sigma: Option<f64>,
    pub true_change: Option<f64>,
}

/// How the evaluation was commissioned.
#[derive(Debug, Clone, Serialize)]
pub struct Commissioned {
    /// Where the baseline came from ("scenario … (first 600 s, simulated)" or a file).
    pub source: String,
    /// Stream time the baseline describes the plant at (the end of its data), s; changes are
    /// scored against the truth then.
    pub reference_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LoadMass {
    pub estimate: f64,
    pub sigma: f64,
    pub truth: f64,
}

/// One alarm episode: raised, perhaps escalated, perhaps cleared.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AlarmEpisode {
    pub source: String,
    /// The highest priority reached.
    pub priority: springwatch_wire::alarm::Priority,
    pub raised_at_s: f64,
    pub cleared_at_s: Option<f64>,
}

/// One suspension mode as tracked (issue 15): the last published value beside the plant's own
/// mode of the same shape, and the 3σ coverage over every window published.
#[derive(Debug, Clone, Serialize)]
pub struct ModeReport {
    /// The DOF that dominates the mode (estimator::modal_track::mode_names).
    pub name: String,
    /// False: the screen file damps the mode too heavily to track it (or tracking is off).
    pub tracked: bool,
    pub identified: bool,
    pub freq_hz: f64,
    pub sigma_hz: f64,
    pub damping: f64,
    pub sigma_damping: f64,
    pub nominal_freq_hz: f64,
    /// What the last spring estimate predicts for this mode (estimator::modal_check).
    pub predicted_freq_hz: f64,
    /// The simulated plant's mode over the last window (window-mean stiffness and load).
    pub truth_freq_hz: f64,
    pub truth_damping: f64,
    /// Distinct windows in which the mode was identified, and the fraction of them within 3σ of
    /// the truth (frequency and damping); none without a window.
    pub windows: usize,
    pub coverage_3sigma: Option<f64>,
    pub damping_coverage_3sigma: Option<f64>,
    /// Against Au's floor for each window in one plant state (the plant's own f·√(ζ / (2π f T)),
    /// T the window; the floor is for stationary data): the rms frequency error, and the rms
    /// published σ (issue 15's "σ within a factor of 2").
    pub rms_error_over_au_floor: Option<f64>,
    pub rms_sigma_over_au_floor: Option<f64>,
    /// The windows that straddle a change of the plant (a load step or a spring's change inside
    /// them: their truth is a mean of two states), and the 3σ coverage of those alone.
    pub windows_straddling_change: usize,
    pub coverage_3sigma_straddling: Option<f64>,
}

/// 3σ coverage of one class of published parameters.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct ClassCoverage {
    pub fraction: f64,
    pub estimates: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct Detection {
    pub spring: String,
    pub injected_at_s: f64,
    pub true_loss: f64,
    pub detected_at_s: Option<f64>,
}

/// What `springwatch evaluate --json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub scenario: String,
    pub simulated_s: f64,
    pub wall_s: f64,
    pub real_time_factor: f64,
    /// Springs k1x..k4z (a grouped spring: its nominal share of the identified group sum).
    #[serde(rename = "final")]
    pub final_: std::collections::BTreeMap<String, FinalSpring>,
    pub load_mass_kg: LoadMass,
    pub detections: Vec<Detection>,
    /// Largest estimated loss of a vertical spring that did not change, relative, over the
    /// estimates published in steady operation that a verdict may rest on (identifiable, a
    /// loss at least, or sized by the modes).
    pub max_false_loss: f64,
    /// Fraction of published k_iy estimates within 3σ of the truth averaged over the data window
    /// that estimate used.
    pub coverage_3sigma: f64,
    /// Per class of published parameter (`y`, `x`, `z` spring groups by their axis, `mixed`
    /// for a group across axes, `load_mass`): the fraction of the *identifiable* estimates
    /// within 3σ of the truth averaged over their window, and how many there were; a loss at
    /// least (LOSS_AT_LEAST) counts too, as covered when the spring at the window's end is no
    /// stiffer than the value + 3σ. Commissioned, a group with a baseline is scored on its
    /// change.
    pub coverage_3sigma_by_class: std::collections::BTreeMap<String, ClassCoverage>,
    /// Published group values that were a loss at least (LOSS_AT_LEAST), over all estimates.
    pub loss_at_least_estimates: usize,
    /// … and that the modes sized (SIZED_BY_MODES).
    pub sized_by_modes_estimates: usize,
    pub estimates: usize,
    pub flagged_channels: Vec<String>,
    pub frames: u64,
    pub frames_lost: u64,
    pub changes_detected: u64,
    /// Detections that did not persist (impulses), set aside.
    pub detections_set_aside: u64,
    /// Spring and health alarms the alarm core raised on these estimates (notices apart).
    pub alarms: Vec<AlarmEpisode>,
    /// Notices (information, no action): "notice:not-commissioned", …
    pub notices: Vec<AlarmEpisode>,
    /// Set when the estimator ran with a baseline: losses and detections are then changes
    /// against it.
    pub commissioned: Option<Commissioned>,
    /// The suspension modes tracked from the ambient response, lowest nominal frequency first.
    pub modes: Vec<ModeReport>,
    /// The tracked modes against the modes the spring estimates predict.
    pub modes_check: ModesCheckReport,
    /// The directions of the springs that K leaves open on this screen: it carries little or
    /// nothing on them (`ScreenModel::spring_information`). Each lies within one published
    /// combination.
    pub open_directions: Vec<OpenDirection>,
}

/// A direction of the springs the screen's K leaves open.
#[derive(Debug, Clone, Serialize)]
pub struct OpenDirection {
    /// "k1x − 0.89·k2x − k3x + 0.89·k4x", in θ = k / k_nominal.
    pub direction: String,
    /// Information K carries on it, relative to a spring group alone (< 0.1).
    pub relative_information: f64,
}

/// The modes check over the run (estimator::modal_check).
#[derive(Debug, Clone, Default, Serialize)]
pub struct ModesCheckReport {
    /// At the end: `off`, `learning`, `agrees` or `disagrees`.
    pub state: String,
    pub statistic: f64,
    pub threshold: f64,
    /// Stream time of the first estimate that said the modes disagree.
    pub first_disagreed_s: Option<f64>,
    /// Estimates that said so.
    pub disagreeing_estimates: usize,
    /// The spring the departure pointed to at the first and the last estimate that named one.
    pub first_suspect: Option<ModesSuspect>,
    pub last_suspect: Option<ModesSuspect>,
}

/// The one spring group whose change alone explains a departure of the modes
/// (estimator::modal_check: the modes' own word, not the spring estimate's).
#[derive(Debug, Clone, Serialize)]
pub struct ModesSuspect {
    pub at_s: f64,
    /// "k2y", or "k1x+k2x" for a group the estimator sums.
    pub springs: String,
    /// Springs of the groups that explain it about as well.
    pub alternatives: Vec<String>,
    /// Relative change of the suspect that explains the departure, and its σ.
    pub change: f64,
    pub sigma: f64,
}

impl ModesSuspect {
    fn of(e: &StiffnessEstimate) -> Option<ModesSuspect> {
        // Decoded as the alarm and the view show it.
        let s = springwatch_alarm::modes::Suspect::of(&e.modes_check)?;
        Some(ModesSuspect {
            at_s: e.t_s,
            springs: s.springs,
            alternatives: s.alternatives,
            change: s.change,
            sigma: s.sigma,
        })
    }
}

/// Options of one evaluation.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub estimator: EstimatorConfig,
    pub alarm: AlarmConfig,
    /// Loss tolerance for "detected", points (0.02 = 2 percentage points).
    pub detect_tolerance: f64,
    /// Run commissioned with this baseline; `Commissioned::reference_s` is when it describes
    /// the plant.
    pub baseline: Option<(Baseline, Commissioned)>,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            estimator: EstimatorConfig::default(),
            alarm: AlarmConfig::default(),
            detect_tolerance: 0.02,
            baseline: None,
        }
    }
}

/// Everything an evaluation produced, for tests that look deeper than the report.
pub struct Evaluation {
    pub report: Report,
    pub published: Vec<StiffnessEstimate>,
    pub transitions: Vec<Transition>,
    truth: Vec<TruthPoint>,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Sim(#[from] springwatch_producer::SimError),
    #[error(transparent)]
    Estimator(#[from] springwatch_estimator::EstimatorError),
    #[error("simulation step failed: {0}")]
    Newmark(#[from] springwatch_model::NewmarkError),
}

/// The vertical springs k1y..k4y, by index: what the scores are about.
fn vertical() -> impl Iterator<Item = usize> {
    SpringId::vertical().map(SpringId::index)
}

/// Runs a scenario through the simulation and the estimator core.
pub fn evaluate(screen: &ScreenParams, scenario: &Scenario, opt: &EvalOptions) -> Result<Evaluation, EvalError> {
    let wall = std::time::Instant::now();
    let mut sim = PlantSim::new(screen, scenario)?;
    let mut core = match &opt.baseline {
        Some((b, c)) => EstimatorCore::with_baseline(screen, opt.estimator, b, &c.source)?,
        None => EstimatorCore::new(screen, opt.estimator)?,
    };
    let mut frame = SensorFrame::boxed_zeroed();
    let mut est = StiffnessEstimate::zeroed();
    let mut truth: Vec<TruthPoint> = Vec::with_capacity(sim.total_frames() as usize);
    let mut published: Vec<StiffnessEstimate> = Vec::new();
    while let Some(t) = sim.fill_frame(&mut frame)? {
        let (sum_stiffness, sum_load_kg) = truth
            .last()
            .map(|p| (p.sum_stiffness, p.sum_load_kg))
            .unwrap_or(([0.0; 12], 0.0));
        truth.push(TruthPoint {
            t_s: t.t_end_s,
            stiffness: t.stiffness_n_per_m,
            load_kg: t.load_mass_kg,
            sum_stiffness: std::array::from_fn(|j| sum_stiffness[j] + t.stiffness_n_per_m[j]),
            sum_load_kg: sum_load_kg + t.load_mass_kg,
        });
        if core.step(&frame, &mut est) {
            published.push(est);
        }
    }
    // The alarm core on the same estimates, stream time as its clock.
    let mut alarms = AlarmCore::new(screen, opt.alarm);
    let mut transitions = Vec::new();
    for e in &published {
        let now = Now {
            stream_s: e.t_s,
            unix_ms: (e.t_s * 1000.0) as u64,
            mono_s: e.t_s,
        };
        alarms.on_estimate(e, now);
        alarms.tick(now);
        transitions.extend(alarms.take_transitions());
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let mut report = score(
        screen,
        scenario,
        &truth,
        &published,
        (core.frames(), core.frames_lost()),
        wall_s,
        opt.baseline.as_ref().map(|(_, c)| c),
    );
    report.modes = score_modes(screen, sim.truth_model(), &truth, &published);
    report.open_directions = springwatch_model::ScreenModel::new(screen)
        .spring_information()
        .open_named()
        .into_iter()
        .map(|(relative_information, direction)| OpenDirection {
            direction,
            relative_information,
        })
        .collect();
    let (a, n) = episodes(&transitions);
    report.alarms = a;
    report.notices = n;
    Ok(Evaluation {
        report,
        published,
        transitions,
        truth,
    })
}

/// Per published estimate and vertical spring: value, σ, window, window-mean truth, z.
pub fn estimates_csv(ev: &Evaluation) -> String {
    let mut out = String::from(
        "t_s,window_end_s,spring,value_n_per_m,sigma_n_per_m,window_start_s,truth_window_mean_n_per_m,truth_now_n_per_m,z,identifiable,phase,health\n",
    );
    for e in &ev.published {
        for spring in SpringId::vertical() {
            let j = spring.index();
            let p = &e.springs[j];
            let tm = truth_mean(&ev.truth, p.window_start_s, e.window_end_s, j);
            let now = truth_at(&ev.truth, e.t_s).stiffness[j];
            let name = spring.to_string();
            out += &format!(
                "{:.3},{:.3},{},{:.1},{:.1},{:.3},{:.1},{:.1},{:.3},{},{},{:#x}\n",
                e.t_s,
                e.window_end_s,
                name,
                p.value,
                p.sigma,
                p.window_start_s,
                tm,
                now,
                (p.value - tm) / p.sigma,
                p.identifiable(),
                e.phase,
                e.health
            );
        }
    }
    out
}

/// Alarm episodes from the transitions: raised when a source goes active, cleared when it goes
/// inactive; the highest priority in between.
pub fn episodes(ts: &[Transition]) -> (Vec<AlarmEpisode>, Vec<AlarmEpisode>) {
    let mut open: std::collections::BTreeMap<String, usize> = std::collections::BTreeMap::new();
    let mut all: Vec<(bool, AlarmEpisode)> = Vec::new();
    for t in ts {
        match (open.get(&t.source).copied(), t.active) {
            (None, true) => {
                open.insert(t.source.clone(), all.len());
                all.push((
                    t.kind == "notice",
                    AlarmEpisode {
                        source: t.source.clone(),
                        priority: t.priority,
                        raised_at_s: t.t_s,
                        cleared_at_s: None,
                    },
                ));
            }
            (Some(i), true) => {
                // Priorities are ordered by rank.
                all[i].1.priority = all[i].1.priority.max(t.priority);
            }
            (Some(i), false) => {
                all[i].1.cleared_at_s = Some(t.t_s);
                open.remove(&t.source);
            }
            (None, false) => {}
        }
    }
    let (notices, alarms): (Vec<_>, Vec<_>) = all.into_iter().partition(|(n, _)| *n);
    (
        alarms.into_iter().map(|(_, e)| e).collect(),
        notices.into_iter().map(|(_, e)| e).collect(),
    )
}

fn truth_at(truth: &[TruthPoint], t: f64) -> &TruthPoint {
    let i = truth.partition_point(|p| p.t_s < t).min(truth.len().saturating_sub(1));
    &truth[i]
}

/// Mean truth over [a, b] (frame ends inside it; the nearest frame if none).
fn truth_mean(truth: &[TruthPoint], a: f64, b: f64, spring: usize) -> f64 {
    let lo = truth.partition_point(|p| p.t_s < a);
    let hi = truth.partition_point(|p| p.t_s <= b);
    if hi > lo {
        let before = if lo > 0 {
            truth[lo - 1].sum_stiffness[spring]
        } else {
            0.0
        };
        (truth[hi - 1].sum_stiffness[spring] - before) / (hi - lo) as f64
    } else {
        truth_at(truth, b).stiffness[spring]
    }
}

fn score(
    screen: &ScreenParams,
    scenario: &Scenario,
    truth: &[TruthPoint],
    published: &[StiffnessEstimate],
    (frames, frames_lost): (u64, u64),
    wall_s: f64,
    commissioned: Option<&Commissioned>,
) -> Report {
    // Losses are against nominal, or (commissioned) against the plant when the baseline was
    // taken: that is what the estimator's `loss()` then means.
    let nominal = match commissioned {
        Some(c) if !truth.is_empty() => truth_at(truth, c.reference_s).stiffness,
        _ => screen.stiffness_n_per_m(),
    };
    let simulated_s = truth.last().map(|p| p.t_s).unwrap_or(0.0);
    let last = published.last();
    let end_truth = truth.last();
    let final_ = final_springs(last, end_truth, &nominal, commissioned);
    let load_mass_kg = LoadMass {
        estimate: last.map(|e| e.load_mass_kg.value).unwrap_or(f64::NAN),
        sigma: last.map(|e| e.load_mass_kg.sigma).unwrap_or(f64::NAN),
        truth: end_truth.map(|p| p.load_kg).unwrap_or(0.0),
    };
    // Which vertical springs ever change.
    let changed: Vec<usize> = vertical()
        .filter(|&j| {
            truth
                .iter()
                .any(|p| (p.stiffness[j] - nominal[j]).abs() > 1e-9 * nominal[j])
        })
        .collect();
    let detections = detections(scenario, truth, published, &nominal);
    let max_false_loss = max_false_loss(published, &changed);
    let (inside, total) = inside_3sigma(truth, published, &nominal, commissioned);
    let flagged = flagged_channels(published);
    Report {
        scenario: scenario.name.clone(),
        simulated_s,
        wall_s,
        real_time_factor: if wall_s > 0.0 {
            simulated_s / wall_s
        } else {
            f64::INFINITY
        },
        final_,
        load_mass_kg,
        detections,
        max_false_loss: if max_false_loss.is_finite() {
            max_false_loss
        } else {
            0.0
        },
        coverage_3sigma: if total > 0 { inside as f64 / total as f64 } else { 1.0 },
        coverage_3sigma_by_class: coverage_by_class(truth, published, &nominal, commissioned),
        loss_at_least_estimates: count_groups(published, ParamEstimate::loss_at_least),
        sized_by_modes_estimates: count_groups(published, ParamEstimate::sized_by_modes),
        estimates: published.len(),
        flagged_channels: flagged
            .iter()
            .filter_map(|&c| ChannelId::from_index(c).map(|c| c.to_string()))
            .collect(),
        frames,
        frames_lost,
        changes_detected: published.last().map(|e| e.changes).unwrap_or(0),
        detections_set_aside: published.last().map(|e| e.detections_set_aside).unwrap_or(0),
        alarms: Vec::new(),
        notices: Vec::new(),
        commissioned: commissioned.cloned(),
        modes: Vec::new(),
        modes_check: modes_check_report(published),
        open_directions: Vec::new(),
    }
}

fn modes_check_report(published: &[StiffnessEstimate]) -> ModesCheckReport {
    use springwatch_wire::estimate::modes_check;
    let disagreeing: Vec<&StiffnessEstimate> = published
        .iter()
        .filter(|e| e.modes_check.state == modes_check::DISAGREES)
        .collect();
    let last = published.last().map(|e| e.modes_check).unwrap_or_default();
    ModesCheckReport {
        state: match last.state {
            modes_check::LEARNING => "learning",
            modes_check::AGREES => "agrees",
            modes_check::DISAGREES => "disagrees",
            modes_check::TOO_WEAK => "too weak to track",
            _ => "off",
        }
        .into(),
        statistic: last.statistic,
        threshold: last.threshold,
        first_disagreed_s: disagreeing.first().map(|e| e.t_s),
        disagreeing_estimates: disagreeing.len(),
        first_suspect: disagreeing.iter().find_map(|e| ModesSuspect::of(e)),
        last_suspect: disagreeing.iter().rev().find_map(|e| ModesSuspect::of(e)),
    }
}

/// The plant's modes over a window, in the order of the screen file's (`nominal`): the
/// window-mean stiffness and load of the simulated plant.
fn truth_modes(
    truth_model: &ScreenModel,
    nominal: &[Mode; DOF],
    truth: &[TruthPoint],
    from_s: f64,
    to_s: f64,
) -> [Mode; DOF] {
    let k: [f64; SPRINGS] = std::array::from_fn(|j| truth_mean(truth, from_s, to_s, j));
    let mass = truth_model.mass_kg + truth_mean_load(truth, from_s, to_s);
    let modes = suspension_modes(truth_model, mass, &k);
    matching_modes(nominal, &modes, &truth_model.mass_matrix(mass))
}

/// Whether the plant stayed in one state over [a, b]: the same stiffness and load at both ends
/// and, on the mean, between them (a load that steps and comes back inside moves the mean).
fn one_state(truth: &[TruthPoint], a: f64, b: f64) -> bool {
    let (from, to) = (truth_at(truth, a), truth_at(truth, b));
    let same = |x: f64, y: f64| (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0);
    same(from.load_kg, to.load_kg)
        && same(from.load_kg, truth_mean_load(truth, a, b))
        && (0..SPRINGS)
            .all(|j| same(from.stiffness[j], to.stiffness[j]) && same(from.stiffness[j], truth_mean(truth, a, b, j)))
}

/// Au's floor on a modal frequency identified from `window_s` of ambient data (MSSP 48, 2014;
/// issue 15): σ_f ≈ f·√(ζ / (2π f T)), no method beats it.
fn au_floor_hz(freq_hz: f64, damping_ratio: f64, window_s: f64) -> f64 {
    freq_hz * (damping_ratio / (std::f64::consts::TAU * freq_hz * window_s)).sqrt()
}

/// Every tracked mode: the last value, and the 3σ coverage over the distinct windows published.
fn score_modes(
    screen: &ScreenParams,
    truth_model: &ScreenModel,
    truth: &[TruthPoint],
    published: &[StiffnessEstimate],
) -> Vec<ModeReport> {
    let model = ScreenModel::new(screen);
    let nominal = suspension_modes(&model, model.mass_kg, &model.nominal_stiffness_n_per_m);
    let names = springwatch_estimator::modal_track::mode_names(&model);
    let mut inside = [(0usize, 0usize, 0usize); DOF];
    // Σ (error / floor)² and Σ (σ / floor)².
    let mut over_floor = [(0.0f64, 0.0f64); DOF];
    let mut straddling = [(0usize, 0usize); DOF];
    let mut last_window = [f64::NEG_INFINITY; DOF];
    for e in published {
        for (m, p) in e.modes.iter().enumerate() {
            if !p.identified() || p.window_end_s <= last_window[m] {
                continue;
            }
            last_window[m] = p.window_end_s;
            let t = truth_modes(
                truth_model,
                &nominal,
                truth,
                p.window_end_s - p.window_s,
                p.window_end_s,
            )[m];
            inside[m].0 += 1;
            inside[m].1 += usize::from((p.freq_hz - t.freq_hz).abs() <= 3.0 * p.sigma_freq_hz);
            inside[m].2 += usize::from((p.damping_ratio - t.damping_ratio).abs() <= 3.0 * p.sigma_damping);
            if !one_state(truth, p.window_end_s - p.window_s, p.window_end_s) {
                straddling[m].0 += 1;
                straddling[m].1 += usize::from((p.freq_hz - t.freq_hz).abs() <= 3.0 * p.sigma_freq_hz);
            } else {
                let floor_hz = au_floor_hz(t.freq_hz, t.damping_ratio, p.window_s);
                over_floor[m].0 += ((p.freq_hz - t.freq_hz) / floor_hz).powi(2);
                over_floor[m].1 += (p.sigma_freq_hz / floor_hz).powi(2);
            }
        }
    }
    let last = published.last();
    (0..DOF)
        .map(|m| {
            let p = last.map(|e| e.modes[m]).unwrap_or_default();
            let t = if p.window_s > 0.0 {
                truth_modes(
                    truth_model,
                    &nominal,
                    truth,
                    p.window_end_s - p.window_s,
                    p.window_end_s,
                )[m]
            } else {
                let end = truth.last().map(|t| t.t_s).unwrap_or(0.0);
                truth_modes(truth_model, &nominal, truth, end, end)[m]
            };
            let (n, f_in, z_in) = inside[m];
            let fraction = |k: usize| (n > 0).then(|| k as f64 / n as f64);
            let one_state = n - straddling[m].0;
            let rms = |sum: f64| (one_state > 0).then(|| (sum / one_state as f64).sqrt());
            ModeReport {
                name: names[m].clone(),
                tracked: p.tracked(),
                identified: p.identified(),
                freq_hz: p.freq_hz,
                sigma_hz: p.sigma_freq_hz,
                damping: p.damping_ratio,
                sigma_damping: p.sigma_damping,
                nominal_freq_hz: nominal[m].freq_hz,
                predicted_freq_hz: p.predicted_freq_hz,
                truth_freq_hz: t.freq_hz,
                truth_damping: t.damping_ratio,
                windows: n,
                coverage_3sigma: fraction(f_in),
                damping_coverage_3sigma: fraction(z_in),
                rms_error_over_au_floor: rms(over_floor[m].0),
                rms_sigma_over_au_floor: rms(over_floor[m].1),
                windows_straddling_change: straddling[m].0,
                coverage_3sigma_straddling: (straddling[m].0 > 0)
                    .then(|| straddling[m].1 as f64 / straddling[m].0 as f64),
            }
        })
        .collect()
}

/// Every spring's last estimate beside the truth at the end (and, commissioned, the change
/// against the baseline beside the true change).
fn final_springs(
    last: Option<&StiffnessEstimate>,
    end_truth: Option<&TruthPoint>,
    nominal: &[f64; SPRINGS],
    commissioned: Option<&Commissioned>,
) -> std::collections::BTreeMap<String, FinalSpring> {
    let mut final_ = std::collections::BTreeMap::new();
    for s in SpringId::all() {
        let j = s.index();
        let p = last.map(|e| e.springs[j]);
        let flag = |f: u32| p.is_some_and(|p| p.flags & f != 0);
        let truth_end = end_truth.map(|p| p.stiffness[j]).unwrap_or(nominal[j]);
        let commissioned_last = last.filter(|e| commissioned.is_some() && e.springs[j].has_baseline());
        final_.insert(
            s.to_string(),
            FinalSpring {
                estimate: p.map_or(f64::NAN, |p| p.value),
                sigma: p.map_or(f64::NAN, |p| p.sigma),
                truth: truth_end,
                identifiable: flag(param_flags::IDENTIFIABLE),
                grouped: flag(param_flags::GROUPED),
                change_unseen: flag(param_flags::CHANGE_UNSEEN),
                loss_at_least: flag(param_flags::LOSS_AT_LEAST),
                sized_by_modes: flag(param_flags::SIZED_BY_MODES),
                modes_disagree: flag(param_flags::MODES_DISAGREE),
                size_pending: flag(param_flags::SIZE_PENDING),
                change: commissioned_last.map(|e| e.springs[j].change_vs_baseline),
                change_sigma: commissioned_last.map(|e| e.springs[j].change_sigma),
                true_change: commissioned_last.map(|_| truth_end / nominal[j] - 1.0),
            },
        );
    }
    final_
}

/// Per injected change: the first estimate after it from which every estimate (until this
/// spring's next change) is within 2 points of the true loss at its time.
fn detections(
    scenario: &Scenario,
    truth: &[TruthPoint],
    published: &[StiffnessEstimate],
    nominal: &[f64; SPRINGS],
) -> Vec<Detection> {
    let mut detections = Vec::new();
    for ch in &scenario.spring_changes {
        let j = ch.spring.index();
        let next_change = scenario
            .spring_changes
            .iter()
            .filter(|c| c.spring == ch.spring && c.at_s > ch.at_s)
            .map(|c| c.at_s)
            .fold(f64::INFINITY, f64::min);
        // First estimate after the injection from which every estimate (until this spring's
        // next change) is within the tolerance of the true loss at its time.
        let window: Vec<&StiffnessEstimate> = published
            .iter()
            .filter(|e| e.t_s >= ch.at_s && e.t_s < next_change)
            .collect();
        let ok: Vec<bool> = window
            .iter()
            .map(|e| {
                let t = truth_at(truth, e.t_s);
                let true_loss = 1.0 - t.stiffness[j] / nominal[j];
                let est_loss = e.springs[j].loss();
                (est_loss - true_loss).abs() <= 0.02
            })
            .collect();
        let mut detected_at_s = None;
        for i in (0..ok.len()).rev() {
            if ok[i] {
                detected_at_s = Some(window[i].t_s);
            } else {
                break;
            }
        }
        detections.push(Detection {
            spring: ch.spring.to_string(),
            injected_at_s: ch.at_s,
            true_loss: 1.0 - ch.factor,
            detected_at_s,
        });
    }
    detections
}

/// The largest loss estimated in steady operation for a vertical spring that never changes
/// (NEG_INFINITY if none was).
fn max_false_loss(published: &[StiffnessEstimate], changed: &[usize]) -> f64 {
    let mut max_false_loss = f64::NEG_INFINITY;
    // Verdicts are given in steady operation only (the alarm suppresses them by design in
    // transients), so that is where a false loss counts.
    for e in published
        .iter()
        .filter(|e| e.phase == u32::from(springwatch_wire::estimate::OperatingPhase::Steady))
    {
        for j in vertical() {
            let p = &e.springs[j];
            if !changed.contains(&j) && p.judged() {
                max_false_loss = max_false_loss.max(p.loss());
            }
        }
    }
    max_false_loss
}

/// (Estimates within 3σ of the truth, all estimates), vertical springs.
fn inside_3sigma(
    truth: &[TruthPoint],
    published: &[StiffnessEstimate],
    nominal: &[f64; SPRINGS],
    commissioned: Option<&Commissioned>,
) -> (usize, usize) {
    let mut inside = 0usize;
    let mut total = 0usize;
    for e in published {
        for j in vertical() {
            let p = &e.springs[j];
            let t = truth_mean(truth, p.window_start_s, e.window_end_s, j);
            total += 1;
            // Commissioned: the change against the true change; else the value.
            let inside_now = if commissioned.is_some() && p.has_baseline() {
                (p.change_vs_baseline - (t / nominal[j] - 1.0)).abs() <= 3.0 * p.change_sigma
            } else {
                (p.value - t).abs() <= 3.0 * p.sigma
            };
            if inside_now {
                inside += 1;
            }
        }
    }
    (inside, total)
}

/// The class a spring group is scored in: the axis its members share, else "mixed".
fn group_class(members_mask: u32) -> &'static str {
    let mut axes = SpringId::all()
        .filter(|s| members_mask & (1 << s.index()) != 0)
        .map(SpringId::axis);
    let first = axes.next();
    match first {
        Some(axis) if axes.all(|a| a == axis) => match axis {
            springwatch_model::Axis::X => "x",
            springwatch_model::Axis::Y => "y",
            springwatch_model::Axis::Z => "z",
        },
        _ => "mixed",
    }
}

/// Mean true load over [a, b], kg (as `truth_mean`).
fn truth_mean_load(truth: &[TruthPoint], a: f64, b: f64) -> f64 {
    let lo = truth.partition_point(|p| p.t_s < a);
    let hi = truth.partition_point(|p| p.t_s <= b);
    if hi > lo {
        let before = if lo > 0 { truth[lo - 1].sum_load_kg } else { 0.0 };
        (truth[hi - 1].sum_load_kg - before) / (hi - lo) as f64
    } else {
        truth_at(truth, b).load_kg
    }
}

/// Published group values, over all estimates, of which `which` holds.
fn count_groups(published: &[StiffnessEstimate], which: fn(&ParamEstimate) -> bool) -> usize {
    published
        .iter()
        .map(|e| {
            e.groups[..(e.n_groups as usize).min(e.groups.len())]
                .iter()
                .filter(|p| which(p))
                .count()
        })
        .sum()
}

/// Coverage of every published group a verdict may rest on (IDENTIFIABLE, LOSS_AT_LEAST or
/// SIZED_BY_MODES) and of the load mass, by class.
fn coverage_by_class(
    truth: &[TruthPoint],
    published: &[StiffnessEstimate],
    nominal: &[f64; SPRINGS],
    commissioned: Option<&Commissioned>,
) -> std::collections::BTreeMap<String, ClassCoverage> {
    let mut counts: std::collections::BTreeMap<String, (usize, usize)> = std::collections::BTreeMap::new();
    let mut count = |class: &str, inside: bool| {
        let c = counts.entry(class.to_string()).or_default();
        c.0 += usize::from(inside);
        c.1 += 1;
    };
    for e in published {
        for g in 0..(e.n_groups as usize).min(e.groups.len()) {
            let p = &e.groups[g];
            if !p.judged() {
                continue;
            }
            let members = e.group_members[g];
            let in_group = |j: usize| members & (1 << j) != 0;
            // Vouched for: the value against the truth's mean over its window, both ways. A
            // lower bound of the loss (LOSS_AT_LEAST) promises one thing: the spring now is no
            // stiffer than the value + 3σ. The modes' size (SIZED_BY_MODES) is of the spring
            // now (their last window's length), both ways.
            let t: f64 = if p.identifiable() {
                (0..SPRINGS)
                    .filter(|&j| in_group(j))
                    .map(|j| truth_mean(truth, p.window_start_s, e.window_end_s, j))
                    .sum()
            } else {
                let now = truth_at(truth, e.window_end_s);
                (0..SPRINGS).filter(|&j| in_group(j)).map(|j| now.stiffness[j]).sum()
            };
            let within = |estimate: f64, truth: f64, sigma: f64| {
                if p.identifiable() || p.sized_by_modes() {
                    (estimate - truth).abs() <= 3.0 * sigma
                } else {
                    truth - estimate <= 3.0 * sigma
                }
            };
            let inside = if commissioned.is_some() && p.has_baseline() {
                let t0: f64 = (0..SPRINGS).filter(|&j| in_group(j)).map(|j| nominal[j]).sum();
                within(p.change_vs_baseline, t / t0 - 1.0, p.change_sigma)
            } else {
                within(p.value, t, p.sigma)
            };
            count(group_class(members), inside);
        }
        let m = &e.load_mass_kg;
        if m.identifiable() {
            let t = truth_mean_load(truth, m.window_start_s, e.window_end_s);
            count("load_mass", (m.value - t).abs() <= 3.0 * m.sigma);
        }
    }
    counts
        .into_iter()
        .map(|(class, (inside, total))| {
            let fraction = if total > 0 { inside as f64 / total as f64 } else { 1.0 };
            (
                class,
                ClassCoverage {
                    fraction,
                    estimates: total,
                },
            )
        })
        .collect()
}

/// Channels any estimate flagged faulty.
fn flagged_channels(published: &[StiffnessEstimate]) -> std::collections::BTreeSet<usize> {
    let mut flagged = std::collections::BTreeSet::new();
    for e in published {
        for (c, st) in e.channels.iter().enumerate() {
            if st.fault != 0 {
                flagged.insert(c);
            }
        }
    }
    flagged
}
