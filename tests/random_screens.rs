//! Issue 13's acceptance on random plausible screens (`springwatch_producer::random_screen`):
//! each draw is its own screen, plant errors and seed. The suite runs a fixed subset; all draws:
//!
//!     SPRINGWATCH_ALL_DRAWS=1 cargo test --release --test random_screens -- --nocapture
//!
//! prints one line per draw and case (README "Any screen" carries the results).
//!
//! What is checked here, uncommissioned:
//! - nominal plant: `notice:model-unverified` clears within 60 s of steady operation;
//! - nominal plant: a 10 % break of a k_iy is alarmed alone, as a warning, within 10 s of the
//!   break, or within 10 s after the end of the next transient;
//! - nominal and imperfect plant with ±5 % load swings: no spring alarm; 3σ coverage ≥ 0.99 of the
//!   k_iy and of every class of identifiable published parameter.
//!
//! And commissioned, on the imperfect plant: commissioning on the run-up and 600 s of steady
//! operation succeeds, and a 10 % break of a k_iy is then alarmed alone (never a wrong spring),
//! within 30 s of the break or within 10 s after the end of the next transient.

use springwatch::evaluate::{Commissioned, EvalOptions, Report, evaluate};
use springwatch::sources::SimSource;
use springwatch_estimator::commission::{CommissionConfig, commission};
use springwatch_producer::Scenario;
use springwatch_producer::random_screen::{ScreenDraw, draw, nominal_plant, plant_toml};

/// Draws the suite runs (each takes a few seconds in all).
const SUITE_DRAWS: [u64; 4] = [101, 102, 103, 104];
/// Draws of the full run.
const ALL_DRAWS: std::ops::Range<u64> = 101..141;

fn draws() -> Vec<u64> {
    if std::env::var_os("SPRINGWATCH_ALL_DRAWS").is_some() {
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
        println!(
            "draw {seed} (b = {:.4}): {spring} −10 % at {break_at_s} s: {:?}",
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

#[test]
fn imperfect_plant_commissioned_a_10_percent_break_of_a_k_iy_is_alarmed_alone() {
    let mut failures = Failures::default();
    for seed in draws() {
        let d = draw(seed).expect("draw");
        let spring = ["k1y", "k2y", "k3y", "k4y"][(seed % 4) as usize];
        let break_at_s = 640.0;
        // Steady until 680 s, then a coast-down and a new run-up (ends at 706 s).
        let text = format!(
            "seed = {seed}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 672.0\n\
             [[phase]]\nkind = \"coast-down\"\nduration_s = 8.0\n[[phase]]\nkind = \"stopped\"\nduration_s = 2.0\n\
             [[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 30.0\n\
             [[spring_change]]\nspring = \"{spring}\"\nat_s = {break_at_s}\nfactor = 0.9\n{}",
            d.plant_toml()
        );
        let sc = Scenario::from_toml_str(&text, &format!("random screen {seed}")).expect("scenario");
        let mut source = SimSource {
            screen: &d.screen,
            scenario: &sc,
            until_s: COMMISSION_S,
        };
        let baseline = match commission(&d.screen, Default::default(), CommissionConfig::default(), &mut source) {
            Ok((b, _)) => b,
            Err(e) => {
                failures.check(false, || format!("draw {seed}: commissioning refused: {e}"));
                continue;
            }
        };
        let opt = EvalOptions {
            baseline: Some((
                baseline,
                Commissioned {
                    source: "test".into(),
                    reference_s: COMMISSION_S,
                },
            )),
            ..EvalOptions::default()
        };
        let r = evaluate(&d.screen, &sc, &opt).expect("evaluate").report;
        let alarms = spring_alarms(&r);
        println!(
            "draw {seed} (b = {:.4}), commissioned: {spring} −10 % at {break_at_s} s: {:?}",
            d.screen.damping.beta,
            alarms
                .iter()
                .map(|a| (&a.source, a.priority.as_str(), a.raised_at_s))
                .collect::<Vec<_>>()
        );
        let timely = |t: f64| t <= break_at_s + 30.0 || (698.0..=706.0 + 10.0).contains(&t);
        failures.check(
            alarms.len() == 1 && alarms[0].source == spring && timely(alarms[0].raised_at_s),
            || format!("draw {seed}, commissioned: {spring} −10 %: spring alarms {alarms:?}"),
        );
    }
    failures.assert_none();
}
