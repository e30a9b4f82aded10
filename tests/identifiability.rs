//! What is published comes from what the stiffness matrix carries about the springs
//! (springwatch_model::identifiability), not from pairs of nearly coincident lines: end to end on
//! a screen where the two differ.
//!
//! The paper's screen with the feed end narrower (supports 1 and 3 at z' = ±1.6 m, 2 and 4 at
//! ±1.8 m, all in y' = 0): the four x springs are parallel and in one plane, no two on one line.
//! K holds Σk, Σk·z' and Σk·z'² of them, three numbers for four springs, so neither side's pair
//! (k1x+k2x, whose lines are 0.05 apart) is determined, and their sum of four is.

use springwatch::evaluate::{EvalOptions, Report, evaluate};
use springwatch_model::{ScreenModel, ScreenParams};
use springwatch_producer::Scenario;

fn trapezoid() -> ScreenParams {
    let text = springwatch_model::params::SLK3661W_TOML
        .replace("position_m = [-2.4, 0.0, 1.8]", "position_m = [-2.4, 0.0, 1.6]")
        .replace("position_m = [-2.4, 0.0, -1.8]", "position_m = [-2.4, 0.0, -1.6]");
    ScreenParams::from_toml_str(&text, "trapezoid").expect("screen")
}

fn run(screen: &ScreenParams, events: &str) -> Report {
    let text = format!(
        "seed = 5\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 200.0\n{events}"
    );
    let sc = Scenario::from_toml_str(&text, "trapezoid scenario").expect("scenario");
    evaluate(screen, &sc, &EvalOptions::default()).expect("evaluate").report
}

fn spring_alarms(r: &Report) -> Vec<(String, f64)> {
    r.alarms
        .iter()
        .filter(|a| a.source.starts_with('k'))
        .map(|a| (a.source.clone(), a.raised_at_s))
        .collect()
}

#[test]
fn four_coplanar_parallel_springs_are_published_and_judged_as_their_sum() {
    let screen = trapezoid();
    let names: Vec<String> = ScreenModel::new(&screen)
        .spring_combinations()
        .iter()
        .map(|c| springwatch_model::spring_set_name(c))
        .collect();
    assert!(names.iter().any(|n| n == "k1x+k2x+k3x+k4x"), "{names:?}");
    assert!(!names.iter().any(|n| n == "k1x+k2x"), "{names:?}");

    // Healthy: the sum is determined (identifiable estimates of the x class) and σ covers it.
    let healthy = run(&screen, "");
    let x = &healthy.coverage_3sigma_by_class["x"];
    println!(
        "healthy: x class 3σ coverage {:.3} over {} estimates",
        x.fraction, x.estimates
    );
    assert!(x.estimates > 100 && x.fraction >= 0.99, "{x:?}");
    assert!(spring_alarms(&healthy).is_empty(), "{:?}", healthy.alarms);

    // A 20 % loss of one of the four alarms their sum, alone, within 10 s (judged as its smallest
    // spring alone would be, README.md "Alarms").
    let broken = run(
        &screen,
        "[[spring_change]]\nspring = \"k1x\"\nat_s = 120.0\nfactor = 0.8\n",
    );
    let alarms = spring_alarms(&broken);
    println!("k1x −20 % at 120 s: {alarms:?}");
    assert_eq!(alarms.len(), 1, "{alarms:?}");
    assert_eq!(alarms[0].0, "k1x+k2x+k3x+k4x");
    assert!(alarms[0].1 > 120.0 && alarms[0].1 <= 130.0, "{alarms:?}");
}
