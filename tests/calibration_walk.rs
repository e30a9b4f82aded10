//! A calibration error away from the reference state must not walk the estimate: the paper's
//! screen at b = 0.002 (`slk3661w-light.toml`, screen 0 of `tests/ambient_acceptance.rs`),
//! commissioned on its run-up and 600 s, then ±5 % load steps every 4 minutes. The same frames
//! are evaluated twice: with the baseline commissioning gave, and with that baseline's support-4
//! y correction (its largest term) set 1σ high, a calibration error the estimator is told of only
//! by its σ. The difference of the two k_iy estimates is what that error does to them.
//!
//! Before the tracker weighed steady data by their bias it walked k2y 0.31 points in an hour
//! (estimator/README.md "Away from the reference state"). The suite runs half an hour; longer:
//!
//!     SPRINGWATCH_WALK_HOURS=2 cargo test --release --test calibration_walk -- --nocapture

mod common;

use springwatch::evaluate::{Commissioned, EvalOptions, evaluate};
use springwatch::sources::SimSource;
use springwatch_estimator::baseline::Baseline;
use springwatch_estimator::commission::{CommissionConfig, commission};
use springwatch_estimator::layout::ParamLayout;
use springwatch_model::{ScreenModel, ScreenParams};
use springwatch_producer::Scenario;
use springwatch_producer::random_screen::draw;

const COMMISSION_S: f64 = 608.0;
const STEP_S: f64 = 240.0;
/// The walk allowed per hour of load steps, points (before the weighing: 0.31 in the first).
const WALK_POINTS_PER_HOUR: f64 = 0.2;

#[test]
fn a_calibration_error_does_not_walk_the_k_iy_with_load_steps() {
    let hours: f64 = std::env::var("SPRINGWATCH_WALK_HOURS")
        .map_or(0.5, |h| h.parse().expect("SPRINGWATCH_WALK_HOURS: hours of load steps"));
    // Screen 0's plant errors (seed 201), on the paper's screen at light damping.
    let mut d = draw(201).expect("draw");
    d.screen = ScreenParams::load(&common::config("slk3661w-light.toml")).expect("screen");
    let load_kg = 0.05 * d.screen.body.mass_kg;
    let end_s = COMMISSION_S + hours * 3600.0;
    let steps = ((end_s - COMMISSION_S) / STEP_S) as usize;
    // +5 %, −5 %, −5 %, +5 %, …: the load swings about the commissioned one.
    let events: String = (1..steps)
        .map(|k| {
            let delta = if k % 4 == 1 || k % 4 == 0 { load_kg } else { -load_kg };
            format!(
                "[[load_change]]\nat_s = {:?}\ndelta_kg = {delta:?}\n",
                COMMISSION_S + k as f64 * STEP_S
            )
        })
        .collect();
    let ambient = "[ambient]\nforce_rms_n = 0.0\nmoment_rms_n_m = 0.0\n[impacts]\nfeed_t_per_h = 400.0\n\
         [[exciter_order]]\norder = 2\nfraction = 0.02\nphase_deg = 40.0\n\
         [[exciter_order]]\norder = 3\nfraction = 0.01\nphase_deg = -75.0\n";
    let text = format!(
        "name = \"calibration-walk\"\nseed = {}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n\
         [[phase]]\nkind = \"steady\"\nduration_s = {:?}\n{events}\n{ambient}\n{}",
        d.seed,
        end_s - 8.0,
        d.plant_toml()
    );
    let scenario = Scenario::from_toml_str(&text, "calibration-walk").expect("scenario");
    let mut source = SimSource {
        screen: &d.screen,
        scenario: &scenario,
        until_s: COMMISSION_S,
    };
    let (baseline, _) =
        commission(&d.screen, Default::default(), CommissionConfig::default(), &mut source).expect("commissioning");
    let mut miscalibrated = baseline.clone();
    let mut found = false;
    for s in miscalibrated.sensor.iter_mut().filter(|s| s.support == 4) {
        s.correction[1][1] *= 1.0 + s.gain_sigma[1];
        found = true;
    }
    assert!(found, "no support-4 sensor in the baseline");
    let run = |b: Baseline| {
        let opt = EvalOptions {
            baseline: Some((
                b,
                Commissioned {
                    source: "test".into(),
                    reference_s: COMMISSION_S,
                },
            )),
            ..EvalOptions::default()
        };
        evaluate(&d.screen, &scenario, &opt).expect("evaluate")
    };
    let (told, wrong) = (run(baseline), run(miscalibrated));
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
