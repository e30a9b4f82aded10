//! Issue 13's acceptance on random plausible screens (`springwatch_producer::random_screen`):
//! each draw is its own screen, plant errors and seed. The suite runs a fixed subset; all draws:
//!
//!     SPRINGWATCH_ALL_DRAWS=1 cargo test --release --test random_screens -- --nocapture
//!
//! prints one line per draw and case (README "Any screen" carries the results);
//! `SPRINGWATCH_DRAWS=116,130` runs those draws only.
//!
//! What is checked here, uncommissioned:
//! - nominal plant: `notice:model-unverified` clears within 60 s of steady operation;
//! - nominal plant: a 10 % break of a k_iy is alarmed alone, as a warning, within 10 s of the
//!   break, or within 10 s after the end of the next transient;
//! - nominal and imperfect plant with ±5 % load swings: no spring alarm; 3σ coverage ≥ 0.99 of the
//!   k_iy and of every class of identifiable published parameter.
//!
//! And commissioned, on the imperfect plant: commissioning on the run-up and 600 s of steady
//! operation succeeds; a 10 % break of a k_iy is then alarmed alone (never a wrong spring),
//! within 30 s of the break or within 10 s after the end of the next transient; a 20 % loss of
//! one member of a combination that commissioning determined (`k1x+k2x`, …) alarms that
//! combination alone, as timely; ±5 % load swings raise no spring alarm and σ covers per class.

use springwatch::evaluate::{Commissioned, EvalOptions, Report, evaluate};
use springwatch::sources::SimSource;
use springwatch_estimator::baseline::Baseline;
use springwatch_estimator::commission::{CommissionConfig, commission};
use springwatch_model::ScreenModel;
use springwatch_producer::Scenario;
use springwatch_producer::random_screen::{ScreenDraw, draw, nominal_plant, plant_toml};

/// Draws the suite runs (each takes a few seconds in all).
const SUITE_DRAWS: [u64; 4] = [101, 102, 103, 104];
/// Draws of the full run.
const ALL_DRAWS: std::ops::Range<u64> = 101..141;

/// The suite's draws; all of them with `SPRINGWATCH_ALL_DRAWS`, or those listed in
/// `SPRINGWATCH_DRAWS` (comma-separated seeds) to look at a few again.
fn draws() -> Vec<u64> {
    if let Ok(list) = std::env::var("SPRINGWATCH_DRAWS") {
        list.split(',')
            .map(|s| s.trim().parse().expect("SPRINGWATCH_DRAWS: seeds"))
            .collect()
    } else if std::env::var_os("SPRINGWATCH_ALL_DRAWS").is_some() {
        ALL_DRAWS.collect()
    } else {
        SUITE_DRAWS.to_vec()
    }
}

fn run(d: &ScreenDraw, scenario_toml: &str) -> Report {
    let sc = Scenario::from_toml_str(scenario_toml, &format!("random screen {}", d.seed)).expect("scenario");
    evaluate(&d.screen, &sc, &EvalOptions::default())
        .expect("evaluate")
        .report
}

/// Run-up, then steady operation until `steady_s`.
fn cycle(seed: u64, steady_s: f64, extra: &str, plant: &str) -> String {
    format!(
        "seed = {seed}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = {steady_s}\n{extra}\n{plant}"
    )
}

/// Every draw is run; the failures are listed together at the end.
#[derive(Default)]
struct Failures(Vec<String>);

impl Failures {
    fn check(&mut self, ok: bool, what: impl FnOnce() -> String) {
        if !ok {
            let line = what();
            println!("FAILED: {line}");
            self.0.push(line);
        }
    }

    fn assert_none(self) {
        assert!(self.0.is_empty(), "{} failure(s):\n{}", self.0.len(), self.0.join("\n"));
    }
}

fn spring_alarms(r: &Report) -> Vec<&springwatch::evaluate::AlarmEpisode> {
    r.alarms.iter().filter(|a| a.source.starts_with('k')).collect()
}

#[test]
fn nominal_plant_the_model_check_clears_within_60_s_of_steady_operation() {
    let mut failures = Failures::default();
    for seed in draws() {
        let d = draw(seed).expect("draw");
        let r = run(&d, &cycle(seed, 80.0, "", &plant_toml(&nominal_plant())));
        let unverified: Vec<_> = r
            .notices
            .iter()
            .filter(|n| n.source == "notice:model-unverified")
            .collect();
        let cleared = unverified.last().and_then(|n| n.cleared_at_s);
        println!(
            "draw {seed} (b = {:.4}): model-unverified cleared at {cleared:?} s",
            d.screen.damping.beta
        );
        failures.check(
            unverified
                .iter()
                .all(|n| n.cleared_at_s.is_some_and(|t| t <= 8.0 + 60.0)),
            || format!("draw {seed}: model-unverified {unverified:?}"),
        );
        failures.check(spring_alarms(&r).is_empty(), || format!("draw {seed}: {:?}", r.alarms));
    }
    failures.assert_none();
}

#[test]
fn nominal_plant_a_10_percent_break_of_a_k_iy_is_alarmed_alone() {
    let mut failures = Failures::default();
    for seed in draws() {
        let d = draw(seed).expect("draw");
        let spring = ["k1y", "k2y", "k3y", "k4y"][(seed % 4) as usize];
        let break_at_s = 70.0;
        // Steady until 100 s, then a coast-down and a new run-up: a break the steady data cannot
        // size yet must be sized at that transient.
        let text = format!(
            "seed = {seed}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 92.0\n\
             [[phase]]\nkind = \"coast-down\"\nduration_s = 8.0\n[[phase]]\nkind = \"stopped\"\nduration_s = 2.0\n\
             [[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 30.0\n\
             [[spring_change]]\nspring = \"{spring}\"\nat_s = {break_at_s}\nfactor = 0.9\n"
        );
        let r = run(&d, &text);
        let alarms = spring_alarms(&r);
        // Sized: every estimate from then on within 2 points of the truth (README "Any screen":
        // before the coast-down at 100 s, steady operation alone sized it).
        let sized_at_s = r.detections.first().and_then(|x| x.detected_at_s);
        println!(
            "draw {seed} (b = {:.4}): {spring} −10 % at {break_at_s} s: {:?}, sized from {sized_at_s:?} s",
            d.screen.damping.beta,
            alarms
                .iter()
                .map(|a| (&a.source, a.priority.as_str(), a.raised_at_s))
                .collect::<Vec<_>>()
        );
        // Alone, as a warning, within 10 s of the break or of the end of the next run-up (118 s).
        let timely = |t: f64| t <= break_at_s + 10.0 || (108.0..=118.0 + 10.0).contains(&t);
        failures.check(
            alarms.len() == 1
                && alarms[0].source == spring
                && alarms[0].priority.as_str() == "warning"
                && timely(alarms[0].raised_at_s),
            || format!("draw {seed}: {spring} −10 %: spring alarms {alarms:?}"),
        );
    }
    failures.assert_none();
}

#[test]
fn healthy_load_swings_raise_no_spring_alarm_and_sigma_covers() {
    let swings = "[[load_change]]\nat_s = 40.0\ndelta_kg = LOAD\n[[load_change]]\nat_s = 80.0\ndelta_kg = -LOAD2\n[[load_change]]\nat_s = 120.0\ndelta_kg = LOAD\n";
    let mut failures = Failures::default();
    for seed in draws() {
        let d = draw(seed).expect("draw");
        let load = 0.05 * d.screen.body.mass_kg;
        let extra = swings
            .replace("LOAD2", &format!("{:?}", 2.0 * load))
            .replace("LOAD", &format!("{load:?}"));
        for (what, plant) in [("nominal", plant_toml(&nominal_plant())), ("imperfect", d.plant_toml())] {
            let r = run(&d, &cycle(seed, 150.0, &extra, &plant));
            println!(
                "draw {seed} (b = {:.4}), {what} plant, ±5 % load: spring alarms {:?}, coverage {:.3}, by class {:?}",
                d.screen.damping.beta,
                spring_alarms(&r),
                r.coverage_3sigma,
                r.coverage_3sigma_by_class
            );
            failures.check(spring_alarms(&r).is_empty(), || {
                format!("draw {seed}, {what}: {:?}", r.alarms)
            });
            failures.check(r.coverage_3sigma >= 0.99, || {
                format!("draw {seed}, {what}: k_iy coverage {:.4}", r.coverage_3sigma)
            });
            for (class, c) in &r.coverage_3sigma_by_class {
                failures.check(c.fraction >= 0.99, || {
                    format!(
                        "draw {seed}, {what}: {class} coverage {:.4} of {} estimates",
                        c.fraction, c.estimates
                    )
                });
            }
        }
    }
    failures.assert_none();
}

/// Healthy seconds commissioning uses: the 8 s run-up and 600 s of steady operation.
const COMMISSION_S: f64 = 608.0;

/// The imperfect plant's run: run-up, steady until 680 s, a coast-down and a new run-up (ends at
/// 706 s), 30 s steady; `events` from 630 s on.
fn commissioned_run(d: &ScreenDraw, events: &str) -> String {
    format!(
        "seed = {}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 672.0\n\
         [[phase]]\nkind = \"coast-down\"\nduration_s = 8.0\n[[phase]]\nkind = \"stopped\"\nduration_s = 2.0\n\
         [[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 30.0\n{events}\n{}",
        d.seed,
        d.plant_toml()
    )
}

/// An alarm raised within 30 s of an event at 640 s, or within 10 s after the end of the next
/// run-up (706 s).
fn timely_commissioned(t: f64) -> bool {
    (640.0..=640.0 + 30.0).contains(&t) || (698.0..=706.0 + 10.0).contains(&t)
}

/// Commissions draw `d` on the first 608 s of its imperfect plant (the same plant and seed as
/// every run of [`commissioned_run`], which all agree up to 630 s).
fn commissioned_options(d: &ScreenDraw) -> Result<(EvalOptions, Baseline), String> {
    let sc = Scenario::from_toml_str(&commissioned_run(d, ""), "commissioning").map_err(|e| e.to_string())?;
    let mut source = SimSource {
        screen: &d.screen,
        scenario: &sc,
        until_s: COMMISSION_S,
    };
    let (baseline, _) = commission(&d.screen, Default::default(), CommissionConfig::default(), &mut source)
        .map_err(|e| format!("commissioning refused: {e}"))?;
    let opt = EvalOptions {
        baseline: Some((
            baseline.clone(),
            Commissioned {
                source: "test".into(),
                reference_s: COMMISSION_S,
            },
        )),
        ..EvalOptions::default()
    };
    Ok((opt, baseline))
}

fn alarm_list(r: &Report) -> Vec<(String, &'static str, f64)> {
    spring_alarms(r)
        .iter()
        .map(|a| (a.source.clone(), a.priority.as_str(), a.raised_at_s))
        .collect()
}

/// Commissioned on the imperfect plant: a 10 % break of a k_iy alarmed alone; ±5 % load swings
/// raise no spring alarm and σ covers per class; a 20 % loss of one member of a combination that
/// commissioning determined alarms that combination alone.
#[test]
fn imperfect_plant_commissioned_breaks_are_alarmed_alone_and_load_swings_are_not() {
    let ident = springwatch_estimator::EstimatorConfig::default().identifiable_sigma_rel;
    let mut failures = Failures::default();
    for seed in draws() {
        let d = draw(seed).expect("draw");
        let b = d.screen.damping.beta;
        let (opt, baseline) = match commissioned_options(&d) {
            Ok(o) => o,
            Err(e) => {
                failures.check(false, || format!("draw {seed}: {e}"));
                continue;
            }
        };
        let eval = |events: &str| -> Report {
            let sc = Scenario::from_toml_str(&commissioned_run(&d, events), "commissioned").expect("scenario");
            evaluate(&d.screen, &sc, &opt).expect("evaluate").report
        };

        // A 10 % break of one k_iy.
        let spring = ["k1y", "k2y", "k3y", "k4y"][(seed % 4) as usize];
        let r = eval(&format!(
            "[[spring_change]]\nspring = \"{spring}\"\nat_s = 640.0\nfactor = 0.9\n"
        ));
        let alarms = alarm_list(&r);
        let sized_at_s = r.detections.first().and_then(|x| x.detected_at_s);
        println!(
            "draw {seed} (b = {b:.4}), commissioned: {spring} −10 % at 640 s: {alarms:?}, sized from {sized_at_s:?} s"
        );
        failures.check(
            alarms.len() == 1 && alarms[0].0 == spring && timely_commissioned(alarms[0].2),
            || format!("draw {seed}, commissioned: {spring} −10 %: spring alarms {alarms:?}"),
        );

        // ±5 % load swings in steady operation.
        let load = 0.05 * d.screen.body.mass_kg;
        let r = eval(&format!(
            "[[load_change]]\nat_s = 630.0\ndelta_kg = {load:?}\n[[load_change]]\nat_s = 650.0\ndelta_kg = {:?}\n\
             [[load_change]]\nat_s = 670.0\ndelta_kg = {load:?}\n",
            -2.0 * load
        ));
        println!(
            "draw {seed} (b = {b:.4}), commissioned, ±5 % load: spring alarms {:?}, by class {:?}",
            alarm_list(&r),
            r.coverage_3sigma_by_class
        );
        failures.check(spring_alarms(&r).is_empty(), || {
            format!("draw {seed}, commissioned ±5 % load: {:?}", alarm_list(&r))
        });
        for (class, c) in &r.coverage_3sigma_by_class {
            failures.check(c.fraction >= 0.99, || {
                format!(
                    "draw {seed}, commissioned: {class} coverage {:.4} of {} estimates",
                    c.fraction, c.estimates
                )
            });
        }

        // A 20 % loss of one member of a published combination whose every group commissioning
        // determined (in turn).
        let determined_spring = |spring: &str| {
            baseline
                .reference
                .group
                .iter()
                .any(|g| g.group.split('+').any(|m| m == spring) && g.sigma_n_per_m <= ident * g.stiffness_n_per_m)
        };
        let combinations: Vec<String> = ScreenModel::new(&d.screen)
            .spring_combinations()
            .into_iter()
            .filter(|c| c.len() > 1 && c.iter().all(|s| determined_spring(&s.to_string())))
            .map(|c| springwatch_model::spring_set_name(&c))
            .collect();
        let determined: Vec<&str> = combinations.iter().map(String::as_str).collect();
        println!("draw {seed}: combinations commissioning determined: {determined:?}");
        if determined.is_empty() {
            continue;
        }
        let group = determined[(seed as usize / 4) % determined.len()];
        let members: Vec<&str> = group.split('+').collect();
        let member = members[(seed as usize / 2) % members.len()];
        let r = eval(&format!(
            "[[spring_change]]\nspring = \"{member}\"\nat_s = 640.0\nfactor = 0.8\n"
        ));
        let alarms = alarm_list(&r);
        println!("draw {seed} (b = {b:.4}), commissioned: {member} of {group} −20 % at 640 s: {alarms:?}");
        failures.check(
            alarms.len() == 1 && alarms[0].0 == group && timely_commissioned(alarms[0].2),
            || format!("draw {seed}, commissioned: {member} of {group} −20 %: spring alarms {alarms:?}"),
        );
    }
    failures.assert_none();
}
