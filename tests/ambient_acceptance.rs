//! Issue 15's acceptance breaks at light damping, driven by the realistic ambient excitation
//! (material impacts of a 400 t/h feed, exciter orders 2× at 2 % and 3× at 1 %, no white
//! forcing). Each screen is an imperfect plant (its errors within the screen file's
//! `[uncertainty]`), commissioned on its run-up and 600 s of steady operation, then in steady
//! operation only, with no transient after commissioning:
//! - a 10 % break of a k_iy is alarmed alone and sized within 2 points within 120 s;
//! - a 3 % loss is sized within 1.5 points within 15 minutes;
//! - and where the steady data cannot see a spring change, the spring is published as not
//!   vouched for (`CHANGE_UNSEEN`), never as a confident wrong number.
//!
//! Also: healthy screen-hours with load steps raise no spring alarm, and a calibration error
//! does not walk the k_iy with them.
//!
//! Screens: the paper's screen at b = 0.002 (`slk3661w-light.toml`) with a random draw's plant
//! errors, and random screens (`springwatch_producer::random_screen`) with b drawn from 0.001 to
//! 0.005. The suite runs two cases; every screen, spring and size:
//!
//!     SPRINGWATCH_ALL_DRAWS=1 cargo test --release --test ambient_acceptance -- --nocapture
//!
//! The ambient level against detection (README "Suspension modes"):
//!
//!     SPRINGWATCH_AMBIENT_TABLE=1 cargo test --release --test ambient_acceptance -- --nocapture

mod common;

use springwatch::evaluate::{Commissioned, EvalOptions, Evaluation, Report, evaluate};
use springwatch::sources::SimSource;
use springwatch_estimator::baseline::Baseline;
use springwatch_estimator::commission::{CommissionConfig, commission};
use springwatch_estimator::layout::ParamLayout;
use springwatch_model::{ScreenModel, ScreenParams};
use springwatch_producer::Scenario;
use springwatch_producer::random_screen::{ScreenDraw, draw};

/// Commissioning: the run-up and 600 s of steady operation.
const COMMISSION_S: f64 = 608.0;
/// The break, in steady operation after commissioning.
const BREAK_S: f64 = 700.0;

/// The ambient excitation of a running screen (configs/README.md "Ambient forcing").
fn ambient(feed_t_per_h: f64) -> String {
    format!(
        "[ambient]\nforce_rms_n = 0.0\nmoment_rms_n_m = 0.0\n[impacts]\nfeed_t_per_h = {feed_t_per_h:?}\n\
         [[exciter_order]]\norder = 2\nfraction = 0.02\nphase_deg = 40.0\n\
         [[exciter_order]]\norder = 3\nfraction = 0.01\nphase_deg = -75.0\n"
    )
}

/// The screens: 0 is the paper's at light damping with draw 201's plant errors; others are
/// random draws with b from 0.001 to 0.005.
fn screen(n: u64) -> ScreenDraw {
    let mut d = draw(200 + n.max(1)).expect("draw");
    if n == 0 {
        d.screen = ScreenParams::load(&common::config("slk3661w-light.toml")).expect("screen");
    } else {
        // 0.001, 0.0023, 0.0037, 0.005 for screens 1–4, and so on round.
        d.screen.damping.beta = 0.001 + 0.004 * ((n - 1) % 4) as f64 / 3.0;
    }
    d
}

/// Commissioned on the first 608 s, then the whole run: steady until `BREAK_S + after_s`, the
/// spring losing `loss` at `BREAK_S`.
fn case(d: &ScreenDraw, spring: &str, loss: f64, after_s: f64, feed_t_per_h: f64, tolerance: f64) -> Report {
    let events = format!(
        "[[spring_change]]\nspring = \"{spring}\"\nat_s = {BREAK_S:?}\nfactor = {:?}\n",
        1.0 - loss
    );
    commissioned_run(d, spring, BREAK_S + after_s, &events, feed_t_per_h, tolerance)
}

/// A run-up, then steady operation until `end_s` with `events` (scenario TOML), commissioned on
/// the first 608 s.
fn commissioned_run(d: &ScreenDraw, name: &str, end_s: f64, events: &str, feed_t_per_h: f64, tolerance: f64) -> Report {
    let sc = steady_run(d, name, end_s, events, feed_t_per_h);
    evaluate_against(d, &sc, commissioned_baseline(d, &sc), tolerance).report
}

/// A run-up, then steady operation until `end_s` with `events` (scenario TOML).
fn steady_run(d: &ScreenDraw, name: &str, end_s: f64, events: &str, feed_t_per_h: f64) -> Scenario {
    let text = format!(
        "name = \"ambient-{}-{name}\"\nseed = {}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = {:?}\n\
         {events}\n{}\n{}",
        d.seed,
        d.seed,
        end_s - 8.0,
        ambient(feed_t_per_h),
        d.plant_toml()
    );
    Scenario::from_toml_str(&text, "ambient acceptance").expect("scenario")
}

/// What commissioning on the first 608 s of `sc` finds.
fn commissioned_baseline(d: &ScreenDraw, sc: &Scenario) -> Baseline {
    let mut source = SimSource {
        screen: &d.screen,
        scenario: sc,
        until_s: COMMISSION_S,
    };
    commission(&d.screen, Default::default(), CommissionConfig::default(), &mut source)
        .unwrap_or_else(|e| panic!("screen {}: commissioning: {e}", d.seed))
        .0
}

/// The whole of `sc` against `baseline`.
fn evaluate_against(d: &ScreenDraw, sc: &Scenario, baseline: Baseline, tolerance: f64) -> Evaluation {
    let opt = EvalOptions {
        baseline: Some((
            baseline,
            Commissioned {
                source: "test".into(),
                reference_s: COMMISSION_S,
            },
        )),
        detect_tolerance: tolerance,
        ..EvalOptions::default()
    };
    evaluate(&d.screen, sc, &opt).expect("evaluate")
}

/// The load stepping by `load_kg` every 4 minutes after commissioning until `end_s`: 0, +, 0, −, …
fn load_steps(load_kg: f64, end_s: f64) -> String {
    const STEP_S: f64 = 240.0;
    let steps = ((end_s - COMMISSION_S) / STEP_S) as usize;
    (1..steps)
        .map(|k| {
            let delta = if k % 4 == 1 || k % 4 == 0 { load_kg } else { -load_kg };
            format!(
                "[[load_change]]\nat_s = {:?}\ndelta_kg = {delta:?}\n",
                COMMISSION_S + k as f64 * STEP_S
            )
        })
        .collect()
}

/// Spring alarms (source, raised at).
fn spring_alarms(r: &Report) -> Vec<(String, f64)> {
    r.alarms
        .iter()
        .filter(|a| a.source.starts_with('k'))
        .map(|a| (a.source.clone(), a.raised_at_s))
        .collect()
}

/// What one case shows: (alarms, sized from, final change and σ of the spring, modes identified
/// in the last window).
fn line(r: &Report, spring: &str) -> String {
    let f = &r.final_[spring];
    format!(
        "alarms {:?}, sized from {:?} s, change {:+.2} ± {:.2} % (true {:+.2} %){}, modes identified {}/6{}",
        spring_alarms(r),
        r.detections.first().and_then(|d| d.detected_at_s),
        100.0 * f.change.unwrap_or(f64::NAN),
        100.0 * f.change_sigma.unwrap_or(f64::NAN),
        100.0 * f.true_change.unwrap_or(f64::NAN),
        match (f.identifiable, f.change_unseen) {
            (true, _) => "",
            (false, _) if f.sized_by_modes => " sized by the modes",
            (false, true) if f.loss_at_least => " a loss at least (a later change would go unseen)",
            (false, true) => " not vouched for (change unseen)",
            (false, false) => " not identifiable",
        },
        r.modes.iter().filter(|m| m.identified).count(),
        match &r.modes_check.last_suspect {
            Some(s) => format!(
                ", modes disagree and point to {} {:+.2} ± {:.2} % (alike: {:?})",
                s.springs,
                100.0 * s.change,
                100.0 * s.sigma,
                s.alternatives
            ),
            None => format!(", modes check {}", r.modes_check.state),
        }
    )
}

/// How one break came out.
#[derive(Debug, PartialEq)]
enum Outcome {
    /// The acceptance: alarmed alone (10 %) and sized in time.
    Located,
    /// Sized within the tolerance and in time, its σ covering the truth, but not alarmed: the
    /// bound (loss − 2σ) stays below the warning limit, or the value is published as not
    /// vouched for (its next change would go unseen) with a σ too wide to be a bound either.
    SizedNotAlarmed,
    /// Not located, but the spring is published as not vouched for (its change unseen) or not
    /// determined: the monitor says the data cannot tell.
    CannotTell,
    /// Anything else: silent or wrong while claiming to know.
    Wrong,
}

/// One break of `loss` (10 %: alarmed alone and sized within 2 points, both within 120 s;
/// 3 %: sized within 1.5 points within 15 minutes, no other spring alarmed).
fn outcome(n: u64, spring: &str, loss: f64, modes: &mut ModeTally) -> (Outcome, String) {
    let d = screen(n);
    let (after_s, tolerance, within_s) = if loss >= 0.1 {
        (150.0, 0.02, 120.0)
    } else {
        (900.0, 0.015, 900.0)
    };
    let r = case(&d, spring, loss, after_s, 400.0, tolerance);
    let text = format!(
        "screen {n} (b = {:.4}), {spring} −{:.0} %: {}",
        d.screen.damping.beta,
        100.0 * loss,
        line(&r, spring)
    );
    let alarms = spring_alarms(&r);
    let sized = r
        .detections
        .first()
        .and_then(|d| d.detected_at_s)
        .is_some_and(|t| t <= BREAK_S + within_s);
    let alarmed = if loss >= 0.1 {
        alarms.len() == 1 && alarms[0].0 == spring && alarms[0].1 <= BREAK_S + within_s
    } else {
        alarms.iter().all(|(s, _)| s == spring)
    };
    let f = &r.final_[spring];
    // A lower bound of the loss (LOSS_AT_LEAST) is wrong only if the spring is stiffer.
    let claims_wrongly = match (f.change, f.change_sigma, f.true_change) {
        (Some(c), Some(s), Some(t)) if f.identifiable || f.sized_by_modes => (c - t).abs() > 3.0 * s,
        (Some(c), Some(s), Some(t)) if f.loss_at_least => t - c > 3.0 * s,
        _ => false,
    };
    let wrong_alarm = alarms.iter().any(|(s, _)| s != spring);
    let o = if sized && alarmed {
        Outcome::Located
    } else if sized && !claims_wrongly && !wrong_alarm && alarms.is_empty() {
        Outcome::SizedNotAlarmed
    } else if !f.identifiable && !claims_wrongly && !wrong_alarm {
        Outcome::CannotTell
    } else {
        Outcome::Wrong
    };
    println!("{text}: {o:?}; modes {}", modes.add(&r.modes));
    (o, text)
}

#[test]
fn light_damping_breaks_in_steady_operation_are_located_and_sized() {
    let cases: Vec<(u64, &str, f64)> = if std::env::var_os("SPRINGWATCH_ALL_DRAWS").is_some() {
        (0..5)
            .flat_map(|n| ["k1y", "k2y", "k3y", "k4y"].map(|s| (n, s)))
            .flat_map(|(n, s)| [(n, s, 0.10), (n, s, 0.03)])
            .collect()
    } else {
        // Screen 3's k2y: the steady data would not see a later change of it, but it is
        // sized, so its loss is alarmed as a lower bound (param_flags::LOSS_AT_LEAST).
        vec![(0, "k1y", 0.10), (1, "k4y", 0.03), (3, "k2y", 0.10)]
    };
    let mut failures = Vec::new();
    let mut counts = [0usize; 4];
    let mut modes = ModeTally::default();
    for (n, spring, loss) in cases {
        let (o, text) = outcome(n, spring, loss, &mut modes);
        counts[match o {
            Outcome::Located => 0,
            Outcome::SizedNotAlarmed => 1,
            Outcome::CannotTell => 2,
            Outcome::Wrong => 3,
        }] += 1;
        if o != Outcome::Located {
            failures.push(format!("{text}: {o:?}"));
        }
    }
    println!(
        "located {}, sized but not alarmed {}, cannot tell {}, wrong {}",
        counts[0], counts[1], counts[2], counts[3]
    );
    println!("modes over all runs: {}", modes.summary());
    assert!(
        failures.is_empty(),
        "{} failure(s):\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// Where the steady data cannot see a spring change (random screen 1 at b = 0.001: its k2y),
/// the monitor says so (CHANGE_UNSEEN, not identifiable) rather than publish the old value as
/// known: before, it printed k2y −0.04 ± 0.16 % changed for a true −10 %, and stayed silent.
#[test]
fn a_change_the_steady_data_cannot_see_is_published_as_cannot_tell() {
    let (o, text) = outcome(1, "k2y", 0.10, &mut ModeTally::default());
    assert!(o != Outcome::Wrong, "{text}");
}

/// The same unseen change, followed for 15 minutes: the suspension modes move (the bounce mode
/// by −1.7 %) and the spring estimates do not, so the modes check disagrees and raises the
/// health alarm `modes`. The departure points to k2y alone: the frequencies alone explain it by
/// k4y about as well, but the estimate sees k4y's changes and would have followed one. So the
/// modes lead for k2y: its value is theirs (SIZED_BY_MODES), and its alarm is raised on it;
/// no other spring is alarmed or loses its vouching.
#[test]
fn a_change_the_harmonic_cannot_see_moves_the_modes_and_raises_the_modes_alarm() {
    let d = screen(1);
    let r = case(&d, "k2y", 0.10, 900.0, 400.0, 0.02);
    let raised = r.alarms.iter().find(|a| a.source == "modes").map(|a| a.raised_at_s);
    println!(
        "screen 1 k2y −10 %: modes check {:?}, `modes` raised at {raised:?}, spring alarms {:?}",
        r.modes_check,
        spring_alarms(&r)
    );
    let first = r
        .modes_check
        .first_disagreed_s
        .expect("the modes check never disagreed");
    assert!(
        first > BREAK_S && first <= BREAK_S + 900.0,
        "first disagreed at {first} s"
    );
    assert!(raised.is_some_and(|t| t >= first), "alarm `modes` raised at {raised:?}");
    let alarms = spring_alarms(&r);
    assert!(
        alarms.len() == 1 && alarms[0].0 == "k2y" && alarms[0].1 >= first,
        "{alarms:?}"
    );
    // The modes' own word: the departure points to k2y alone, and k2y as published (the
    // estimate moved by the change the modes size) is within 3σ of the plant's.
    let s = r
        .modes_check
        .last_suspect
        .as_ref()
        .expect("the departure named no spring");
    assert!(s.springs == "k2y" && s.alternatives.is_empty(), "pointed to {s:?}");
    println!("the departure points to {s:?}");
    // The modes size k2y; the other springs keep their vouching.
    for spring in ["k1y", "k2y", "k3y", "k4y"] {
        let f = &r.final_[spring];
        println!(
            "{spring}: identifiable {}, sized by the modes {}, modes disagree {}",
            f.identifiable, f.sized_by_modes, f.modes_disagree
        );
        assert_eq!(f.sized_by_modes, spring == "k2y", "{spring}");
        assert!(!f.modes_disagree, "{spring}");
    }
    let f = &r.final_["k2y"];
    let (change, sigma, truth) = (
        f.change.expect("change"),
        f.change_sigma.expect("σ"),
        f.true_change.expect("truth"),
    );
    println!(
        "k2y as published: {:+.2} ± {:.2} % (true {:+.2} %)",
        100.0 * change,
        100.0 * sigma,
        100.0 * truth
    );
    assert!(
        (change - truth).abs() <= 3.0 * sigma,
        "k2y {change} ± {sigma}, true {truth}"
    );
}

/// No feed on the deck: nothing excites the suspension modes, so the modes cannot check the
/// estimates, and random screen 1's k2y −10 % (which the steady harmonic does not see) is
/// seen by nothing. The monitor says both: k2y not vouched for (its change unseen), and
/// `notice:modes-untracked`, the modes check "too weak to track"; no spring alarm and no false
/// `modes` alarm.
#[test]
fn without_feed_the_modes_are_too_weak_to_track_and_the_monitor_says_so() {
    let d = screen(1);
    let r = case(&d, "k2y", 0.10, 900.0, 0.0, 0.02);
    let line = line(&r, "k2y");
    println!("screen 1 k2y −10 %, no feed: {line}");
    let notice = r.notices.iter().find(|n| n.source == "notice:modes-untracked");
    println!("notice: {notice:?}");
    assert_eq!(r.modes_check.state, "too weak to track", "{line}");
    assert!(
        notice.is_some_and(|n| n.raised_at_s < BREAK_S && n.cleared_at_s.is_none()),
        "{notice:?}"
    );
    assert!(spring_alarms(&r).is_empty(), "{line}");
    assert!(!r.alarms.iter().any(|a| a.source == "modes"), "{:?}", r.alarms);
    let f = &r.final_["k2y"];
    assert!(!f.identifiable && f.change_unseen, "{line}");
    // While too weak, no mode is published as identified: a stray pole is no frequency.
    assert!(r.modes.iter().all(|m| !m.identified), "{:?}", r.modes);
}

/// Healthy screens in steady operation after commissioning, the load stepping by 5 % of the box
/// mass every 4 minutes (0, +5, 0, −5 %, …): no spring alarm, and σ covers. The suite runs a
/// quarter of an hour of screen 0; README's figure (200 screen-hours: 10 on each of screens 0–19):
///
///     SPRINGWATCH_HEALTHY_HOURS=10 SPRINGWATCH_HEALTHY_SCREENS=20 cargo test --release --test ambient_acceptance healthy -- --nocapture
///
/// (`SPRINGWATCH_HEALTHY_SCREENS=A..B` runs screens A to B − 1, to split the run over cores.)
#[test]
fn healthy_screen_hours_with_load_steps_raise_no_spring_alarm() {
    let hours = std::env::var("SPRINGWATCH_HEALTHY_HOURS").map_or(0.25, |h| {
        h.parse::<f64>().expect("SPRINGWATCH_HEALTHY_HOURS: hours per screen")
    });
    // `N` (screens 0..N) or `A..B`, to split a long run over processes.
    let screens = std::env::var("SPRINGWATCH_HEALTHY_SCREENS").map_or(0..1, |n| {
        let bad = "SPRINGWATCH_HEALTHY_SCREENS: N or A..B";
        match n.split_once("..") {
            Some((a, b)) => a.parse::<u64>().expect(bad)..b.parse::<u64>().expect(bad),
            None => 0..n.parse::<u64>().expect(bad),
        }
    });
    let mut failures = Vec::new();
    let mut screen_hours = 0.0;
    let mut modes = ModeTally::default();
    for n in screens {
        let d = screen(n);
        let end_s = COMMISSION_S + hours * 3600.0;
        let events = load_steps(0.05 * d.screen.body.mass_kg, end_s);
        let r = commissioned_run(&d, "healthy", end_s, &events, 400.0, 0.02);
        screen_hours += hours;
        let alarms = spring_alarms(&r);
        // Under the default feed the modes are tracked: a notice that they are not is false.
        let untracked: Vec<f64> = r
            .notices
            .iter()
            .filter(|n| n.source == "notice:modes-untracked")
            .map(|n| n.raised_at_s)
            .collect();
        let text = format!(
            "screen {n} (b = {:.4}), {hours} h, {} load steps, {:.0}× real time: spring alarms {alarms:?}, modes-untracked notices at {untracked:?} s, changes detected {}, losses at least {}, modes check {} ({} estimates disagreeing, first at {:?} s), coverage {:.4}, by class {:?}",
            d.screen.damping.beta,
            events.matches("[[load_change]]").count(),
            r.real_time_factor,
            r.changes_detected,
            r.loss_at_least_estimates,
            r.modes_check.state,
            r.modes_check.disagreeing_estimates,
            r.modes_check.first_disagreed_s,
            r.coverage_3sigma,
            r.coverage_3sigma_by_class
                .iter()
                .map(|(k, c)| format!("{k} {:.4} of {}", c.fraction, c.estimates))
                .collect::<Vec<_>>()
        );
        println!("{text}");
        println!("screen {n} modes: {}", modes.add(&r.modes));
        let covered = r
            .coverage_3sigma_by_class
            .values()
            .all(|c| c.estimates == 0 || c.fraction >= 0.99);
        if !alarms.is_empty() || !covered || r.modes_check.disagreeing_estimates > 0 || !untracked.is_empty() {
            failures.push(text);
        }
    }
    println!(
        "{screen_hours} screen-hours, {} with a spring alarm or coverage below 0.99",
        failures.len()
    );
    println!("modes over all screens: {}", modes.summary());
    // Issue 15: the modal frequencies within 3σ of the plant's in at least 99 % of the
    // published values (those of windows across a load step included).
    let coverage = modes.coverage();
    if coverage < 0.99 {
        failures.push(format!(
            "modal frequencies within 3σ in {coverage:.4} of the published values"
        ));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// The tracked modes' frequencies over many runs, per mode in the model's order (issue 15's
/// first acceptance figure: coverage, and σ against Au's floor).
#[derive(Default)]
struct ModeTally([ModeSums; 6]);

#[derive(Default, Clone, Copy)]
struct ModeSums {
    windows: f64,
    inside: f64,
    /// Windows that straddle a change of the plant, and those of them within 3σ.
    straddling: f64,
    straddling_inside: f64,
    /// Over the windows in one state: Σ (error / floor)², Σ (σ / floor)².
    error2: f64,
    sigma2: f64,
}

impl ModeSums {
    fn of(m: &springwatch::evaluate::ModeReport) -> ModeSums {
        let n = m.windows as f64;
        let k = m.windows_straddling_change as f64;
        let sq = |r: Option<f64>| r.unwrap_or(0.0).powi(2) * (n - k);
        ModeSums {
            windows: n,
            inside: (m.coverage_3sigma.unwrap_or(0.0) * n).round(),
            straddling: k,
            straddling_inside: (m.coverage_3sigma_straddling.unwrap_or(0.0) * k).round(),
            error2: sq(m.rms_error_over_au_floor),
            sigma2: sq(m.rms_sigma_over_au_floor),
        }
    }

    fn plus(self, o: ModeSums) -> ModeSums {
        ModeSums {
            windows: self.windows + o.windows,
            inside: self.inside + o.inside,
            straddling: self.straddling + o.straddling,
            straddling_inside: self.straddling_inside + o.straddling_inside,
            error2: self.error2 + o.error2,
            sigma2: self.sigma2 + o.sigma2,
        }
    }

    fn line(&self) -> String {
        let one_state = (self.windows - self.straddling).max(1.0);
        format!(
            "{}/{} {:.3} (straddling a change {}/{}), error {:.2}, σ {:.2} × floor",
            self.inside,
            self.windows,
            self.inside / self.windows.max(1.0),
            self.straddling_inside,
            self.straddling,
            (self.error2 / one_state).sqrt(),
            (self.sigma2 / one_state).sqrt()
        )
    }
}

impl ModeTally {
    /// Adds one run's modes; returns them as a line.
    fn add(&mut self, modes: &[springwatch::evaluate::ModeReport]) -> String {
        let run: Vec<ModeSums> = modes.iter().map(ModeSums::of).collect();
        for (t, r) in self.0.iter_mut().zip(&run) {
            *t = t.plus(*r);
        }
        Self::lines(&run)
    }

    /// The share of all published frequencies within 3σ.
    fn coverage(&self) -> f64 {
        let all = self.0.iter().fold(ModeSums::default(), |a, m| a.plus(*m));
        all.inside / all.windows.max(1.0)
    }

    fn summary(&self) -> String {
        let all = self.0.iter().fold(ModeSums::default(), |a, m| a.plus(*m));
        format!("all modes {}; per mode {}", all.line(), Self::lines(&self.0))
    }

    fn lines(modes: &[ModeSums]) -> String {
        modes
            .iter()
            .enumerate()
            .map(|(m, s)| format!("{}: {}", m + 1, s.line()))
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// README's table: a 10 % break of k2y on the paper's screen against damping and ambient level
/// (the feed rate sets the impacts' rate and so the ambient level).
#[test]
fn detection_against_damping_and_ambient_level() {
    if std::env::var_os("SPRINGWATCH_AMBIENT_TABLE").is_none() {
        return;
    }
    println!("| b | feed, t/h | result |");
    println!("|---|---|---|");
    for beta in [0.001, 0.002, 0.005] {
        for feed in [400.0, 40.0, 4.0, 0.0] {
            let mut d = screen(0);
            d.screen.damping.beta = beta;
            // 15 minutes after the break: the modes check needs minutes to speak.
            let r = case(&d, "k2y", 0.10, 900.0, feed, 0.02);
            let untracked = r.notices.iter().find(|n| n.source == "notice:modes-untracked");
            println!(
                "| {beta} | {feed} | {} (first disagreed at {:?} s), notice:modes-untracked from {:?} s |",
                line(&r, "k2y"),
                r.modes_check.first_disagreed_s,
                untracked.map(|n| n.raised_at_s)
            );
        }
    }
}

/// A calibration error away from the reference state must not walk the estimate. Screen 0
/// commissioned, then the load steps of the healthy run; the same frames evaluated twice: with
/// the baseline commissioning gave, and with that baseline's support-4 y correction (its largest
/// term) set 1σ high, an error the estimator is told of only by its σ. The difference of the two
/// k_iy estimates is what that error does to them. Before the tracker weighed steady data by
/// their bias it walked k2y 0.31 points in an hour (estimator/README.md "Away from the reference
/// state"). The suite runs half an hour; longer:
///
///     SPRINGWATCH_WALK_HOURS=2 cargo test --release --test ambient_acceptance calibration_error -- --nocapture
#[test]
fn a_calibration_error_does_not_walk_the_k_iy_with_load_steps() {
    // The walk allowed per hour of load steps, points (before the weighing: 0.31 in the first).
    const WALK_POINTS_PER_HOUR: f64 = 0.2;
    let hours: f64 = std::env::var("SPRINGWATCH_WALK_HOURS")
        .map_or(0.5, |h| h.parse().expect("SPRINGWATCH_WALK_HOURS: hours of load steps"));
    let d = screen(0);
    let end_s = COMMISSION_S + hours * 3600.0;
    let sc = steady_run(
        &d,
        "calibration-walk",
        end_s,
        &load_steps(0.05 * d.screen.body.mass_kg, end_s),
        400.0,
    );
    let baseline = commissioned_baseline(&d, &sc);
    let mut miscalibrated = baseline.clone();
    let mut found = false;
    for s in miscalibrated.sensor.iter_mut().filter(|s| s.support == 4) {
        s.correction[1][1] *= 1.0 + s.gain_sigma[1];
        found = true;
    }
    assert!(found, "no support-4 sensor in the baseline");
    let told = evaluate_against(&d, &sc, baseline, 0.02);
    let wrong = evaluate_against(&d, &sc, miscalibrated, 0.02);
    // The published groups are the layout's, in its order.
    let layout = ParamLayout::new(&ScreenModel::new(&d.screen));
    let k_iy: Vec<usize> = ["k1y", "k2y", "k3y", "k4y"]
        .iter()
        .filter_map(|name| layout.groups.iter().position(|g| g.name == *name))
        .collect();
    assert_eq!(k_iy.len(), 4, "the paper's screen publishes each k_iy alone");
    // Points of nominal, against the same difference at the end of commissioning.
    let difference = |t: usize| -> Vec<f64> {
        k_iy.iter()
            .map(|&i| {
                let (a, b) = (&told.published[t].groups[i], &wrong.published[t].groups[i]);
                100.0 * (b.value - a.value) / a.nominal
            })
            .collect()
    };
    assert_eq!(told.published.len(), wrong.published.len());
    let first = told
        .published
        .iter()
        .position(|e| e.t_s >= COMMISSION_S)
        .expect("estimates");
    let at_reference = difference(first);
    let mut worst = 0.0_f64;
    for t in first..told.published.len() {
        let walk: Vec<f64> = difference(t).iter().zip(&at_reference).map(|(a, b)| a - b).collect();
        worst = walk.iter().fold(worst, |w, x| w.max(x.abs()));
        if t % 240 == 0 {
            println!("t {:7.0} s: k1y..k4y walk {walk:+.3?} points", told.published[t].t_s);
        }
    }
    let limit = WALK_POINTS_PER_HOUR * hours;
    println!("worst walk over {hours} h: {worst:.3} points (limit {limit:.2})");
    assert!(
        worst <= limit,
        "a 1σ sensor-gain error walked a k_iy {worst:.3} points in {hours} h (limit {limit:.2})"
    );
}
