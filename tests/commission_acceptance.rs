//! Issue "Real plants" acceptance, on short runs: a plant the screen file describes only to
//! within its stated uncertainty (force ±3 %, damping ±30 %, inertia ±2 %, every accelerometer's
//! gain 2 % (1σ) off and its axes turned by 1°, tach phase ±0.5°: the limits, signs varied by
//! seed), commissioned from its first healthy seconds (a run-up and a minute of steady
//! operation), then judged against that baseline; and the same plant uncommissioned.

use springwatch::evaluate::{AlarmEpisode, Commissioned, EvalOptions, Evaluation, evaluate};
use springwatch::sources::SimSource;
use springwatch_estimator::baseline::Baseline;
use springwatch_estimator::commission::{CommissionConfig, CommissionError, commission};
use springwatch_model::ScreenParams;
use springwatch_producer::Scenario;
use springwatch_wire::estimate::phase;

/// Healthy seconds commissioning uses: the 8 s run-up and 60 s of steady operation.
const COMMISSION_S: f64 = 68.0;

/// Model errors at the acceptance limits; each sign from one bit of `variant`.
fn plant(variant: u64) -> String {
    let s = |bit: u32| if variant >> bit & 1 == 1 { 1.0 } else { -1.0 };
    format!(
        "[plant]\nforce_factor = {}\ndamping_factor = {}\ninertia_factor = [{}, {}, {}]\ntach_phase_deg = {}\nsensor_gain_sigma = 0.02\nsensor_misalignment_deg = 1.0\n",
        1.0 + 0.03 * s(0),
        1.0 + 0.3 * s(1),
        1.0 + 0.02 * s(2),
        1.0 + 0.02 * s(3),
        1.0 + 0.02 * s(4),
        0.5 * s(5),
    )
}

fn scenario(seed: u64, steady_s: f64, extra: &str) -> Scenario {
    let text = format!(
        "name = \"plant-{seed}\"\nseed = {seed}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = {steady_s}\n{extra}\n{}",
        plant(seed)
    );
    Scenario::from_toml_str(&text, "commission acceptance").expect("scenario")
}

fn commission_first(screen: &ScreenParams, sc: &Scenario, first_s: f64) -> Result<Baseline, CommissionError> {
    let mut source = SimSource {
        screen,
        scenario: sc,
        until_s: first_s,
    };
    commission(screen, Default::default(), CommissionConfig::default(), &mut source).map(|(b, _)| b)
}

/// Commissioned on the first COMMISSION_S, then the whole scenario against that baseline.
fn commissioned(sc: &Scenario) -> Evaluation {
    commissioned_on(&ScreenParams::slk3661w(), sc, COMMISSION_S)
}

/// Commissioned on the first `first_s` of `sc`, then the whole scenario against that baseline.
fn commissioned_on(screen: &ScreenParams, sc: &Scenario, first_s: f64) -> Evaluation {
    let b = commission_first(screen, sc, first_s).unwrap_or_else(|e| panic!("{}: {e}", sc.name));
    let opt = EvalOptions {
        baseline: Some((
            b,
            Commissioned {
                source: "test".into(),
                reference_s: first_s,
            },
        )),
        ..EvalOptions::default()
    };
    evaluate(screen, sc, &opt).expect("evaluate")
}

fn spring_alarms(ev: &Evaluation) -> Vec<&AlarmEpisode> {
    ev.report.alarms.iter().filter(|a| a.source.starts_with('k')).collect()
}

const VERTICAL: [(usize, &str); 4] = [(1, "k1y"), (4, "k2y"), (7, "k3y"), (10, "k4y")];

/// The paper's six failure types: the springs that lose 20 %.
const FAILURE_TYPES: [&[&str]; 6] = [
    &["k1y"],
    &["k2y"],
    &["k1y", "k2y"],
    &["k1y", "k3y"],
    &["k1y", "k4y"],
    &["k2y", "k4y"],
];

#[test]
fn commissioned_healthy_with_load_steps_no_alarm_and_no_change_beyond_3_points() {
    for seed in [9101u64, 9142, 9163] {
        // ±5 % of the box mass on and off every 30 s after commissioning.
        let loads: String = (0..10)
            .map(|i| {
                // Odd seeds take material off first (a deck lighter than the screen file's).
                let first = if seed % 2 == 0 { 945.0 } else { -945.0 };
                let d = if i % 2 == 0 { first } else { -first };
                format!("[[load_change]]\nat_s = {}\ndelta_kg = {d}\n", 80.0 + 30.0 * i as f64)
            })
            .collect();
        let sc = scenario(seed, 372.0, &loads);
        let ev = commissioned(&sc);
        assert!(ev.report.commissioned.is_some());
        assert_eq!(ev.report.alarms, vec![], "seed {seed}: {:?}", ev.report.alarms);
        let mut worst = f64::NEG_INFINITY;
        for e in ev.published.iter().filter(|e| e.phase == phase::STEADY) {
            for (j, name) in VERTICAL {
                let p = &e.springs[j];
                assert!(p.has_baseline(), "{name}: no change against the baseline published");
                if p.identifiable() {
                    worst = worst.max(p.change_vs_baseline.abs() - 2.0 * p.change_sigma);
                }
            }
        }
        assert!(
            worst.is_finite() && worst <= 0.03,
            "seed {seed}: |change| − 2σ up to {worst}"
        );
        let load = &ev.report.load_mass_kg;
        assert!((load.estimate - load.truth).abs() < 100.0, "seed {seed}: load {load:?}");
    }
}

#[test]
fn commissioned_a_10_percent_break_is_sized_within_30_s_and_the_others_stay_within_2_points() {
    for (n, (j, name)) in VERTICAL.iter().enumerate() {
        let seed = 9200 + n as u64;
        let sc = scenario(
            seed,
            160.0,
            &format!("[[spring_change]]\nspring = \"{name}\"\nat_s = 100.0\nfactor = 0.9\n"),
        );
        let ev = commissioned(&sc);
        let d = &ev.report.detections[0];
        let at = d
            .detected_at_s
            .unwrap_or_else(|| panic!("{name}: never sized 10 ± 2: {:?}", ev.report));
        assert!(at - 100.0 <= 30.0, "{name}: sized only at {at} s");
        let names: Vec<&str> = spring_alarms(&ev).iter().map(|a| a.source.as_str()).collect();
        assert_eq!(names, vec![*name], "seed {seed}");
        for e in ev
            .published
            .iter()
            .filter(|e| e.phase == phase::STEADY && e.t_s >= 130.0)
        {
            let p = &e.springs[*j];
            assert!(
                (p.change_vs_baseline + 0.10).abs() <= 0.02,
                "{name} at {} s: change {}",
                e.t_s,
                p.change_vs_baseline
            );
            for (k, other) in VERTICAL.iter().filter(|(k, _)| k != j) {
                let p = &e.springs[*k];
                assert!(
                    p.change_vs_baseline.abs() <= 0.02,
                    "{name} broke; {other} at {} s: change {}",
                    e.t_s,
                    p.change_vs_baseline
                );
            }
        }
    }
}

#[test]
fn commissioned_each_of_the_papers_six_failure_types_at_20_percent_alarms_exactly_those_springs() {
    for (n, springs) in FAILURE_TYPES.iter().enumerate() {
        let seed = 9300 + n as u64;
        let extra: String = springs
            .iter()
            .map(|s| format!("[[spring_change]]\nspring = \"{s}\"\nat_s = 90.0\nfactor = 0.8\n"))
            .collect();
        let ev = commissioned(&scenario(seed, 122.0, &extra));
        let mut names: Vec<&str> = spring_alarms(&ev).iter().map(|a| a.source.as_str()).collect();
        names.sort();
        assert_eq!(names, springs.to_vec(), "case {n}: {:?}", ev.report.alarms);
        for a in spring_alarms(&ev) {
            assert!(a.raised_at_s > 90.0 && a.cleared_at_s.is_none(), "case {n}: {a:?}");
        }
    }
}

#[test]
fn uncommissioned_healthy_no_spring_alarm_and_a_not_commissioned_notice() {
    for seed in [9401u64, 9446] {
        let loads =
            "[[load_change]]\nat_s = 100.0\ndelta_kg = 945.0\n[[load_change]]\nat_s = 200.0\ndelta_kg = -945.0\n";
        let sc = scenario(seed, 292.0, loads);
        let ev = evaluate(&ScreenParams::slk3661w(), &sc, &EvalOptions::default()).expect("evaluate");
        assert!(ev.report.commissioned.is_none());
        assert_eq!(spring_alarms(&ev), Vec::<&AlarmEpisode>::new(), "seed {seed}");
        let notices: Vec<&str> = ev.report.notices.iter().map(|n| n.source.as_str()).collect();
        assert!(notices.contains(&"notice:not-commissioned"), "seed {seed}: {notices:?}");
        // A plant off its screen file by this much fails the model check: said so too.
        assert!(notices.contains(&"notice:model-unverified"), "seed {seed}: {notices:?}");
    }
}

#[test]
fn uncommissioned_on_an_exact_model_the_check_verifies_it_and_a_break_is_alarmed() {
    let text = "seed = 9450\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 80\n[[spring_change]]\nspring = \"k3y\"\nat_s = 60.0\nfactor = 0.8\n";
    let sc = Scenario::from_toml_str(text, "exact").expect("scenario");
    let ev = evaluate(&ScreenParams::slk3661w(), &sc, &EvalOptions::default()).expect("evaluate");
    let names: Vec<&str> = spring_alarms(&ev).iter().map(|a| a.source.as_str()).collect();
    assert_eq!(names, vec!["k3y"]);
    let unverified = ev
        .report
        .notices
        .iter()
        .find(|n| n.source == "notice:model-unverified")
        .expect("raised until the first verdict");
    assert!(unverified.cleared_at_s.is_some_and(|t| t < 60.0), "{unverified:?}");
}

#[test]
fn commissioning_refuses_data_without_a_transient_and_names_a_dead_channel() {
    let screen = ScreenParams::slk3661w();
    let steady = Scenario::from_toml_str(
        &format!(
            "seed = 9501\n[[phase]]\nkind = \"steady\"\nduration_s = 90\n{}",
            plant(1)
        ),
        "no transient",
    )
    .expect("scenario");
    let e = commission_first(&screen, &steady, 90.0).expect_err("no run-up: must refuse");
    assert!(e.to_string().contains("no run-up or coast-down"), "{e}");

    for ch in ["3y", "1x"] {
        let dead = scenario(
            9502,
            60.0,
            &format!("[[sensors.fault]]\nchannel = \"{ch}\"\nat_s = 0.0\nkind = \"stuck\"\n"),
        );
        let e = commission_first(&screen, &dead, COMMISSION_S).expect_err("dead channel: must refuse");
        assert!(e.to_string().contains(&format!("channel {ch}")), "{e}");
    }

    // A channel whose gain steps by 30 % during the recording: no calibration fits, and the
    // refusal names the channels to check (4y among the y channels that share its parity).
    let step = scenario(
        9504,
        80.0,
        "[[sensors.fault]]\nchannel = \"4y\"\nat_s = 20.0\nkind = \"gain\"\nvalue = 1.3\n",
    );
    let e = commission_first(&screen, &step, 88.0).expect_err("a gain step: must refuse");
    assert!(e.to_string().contains("4y"), "{e}");

    let short = scenario(9503, 20.0, "");
    let e = commission_first(&screen, &short, 28.0).expect_err("too short: must refuse");
    assert!(
        e.to_string().contains("too short") || e.to_string().contains("s of"),
        "{e}"
    );
}

#[test]
fn a_baseline_round_trips_through_its_file_and_bad_files_are_refused_by_key() {
    let screen = ScreenParams::slk3661w();
    let sc = scenario(9601, 60.0, "");
    let b = commission_first(&screen, &sc, COMMISSION_S).expect("commission");
    let text = b.to_toml();
    let back = Baseline::from_toml_str(&text, "round trip").expect("its own file loads");
    assert_eq!(back.to_toml(), text);

    // Each edit breaks one key; the error names it.
    let edits: [(&str, &str, &str); 7] = [
        ("format = 1", "format = 7", "format"),
        // A zero reference stiffness (issue 14: accepted before, a group never judged).
        (
            "[[reference.group]]\ngroup = \"k1x+k2x\"\nstiffness_n_per_m = ",
            "[[reference.group]]\ngroup = \"k1x+k2x\"\nstiffness_n_per_m = 0.0 #",
            "reference.group[0].stiffness_n_per_m",
        ),
        // Fixed-length arrays: an extra element, or an extra entry in a row (issue 14).
        ("gain = [", "gain = [1.0, ", "sensor[0].gain"),
        ("correction = [[", "correction = [[1.0, ", "sensor[0].correction"),
        ("force_factor = ", "force_factor = -", "force_factor"),
        (
            "force_factor_sigma = ",
            "force_factor_sigma = nan #",
            "force_factor_sigma",
        ),
        ("[exciter]", "[exciter]\nnot_a_key = 1", "not_a_key"),
    ];
    for (from, to, key) in edits {
        assert!(text.contains(from), "baseline file lacks {from:?}:\n{text}");
        let bad = text.replacen(from, to, 1);
        let e = Baseline::from_toml_str(&bad, "edited").expect_err(key);
        assert!(e.to_string().contains(key), "{key}: {e}");
    }
    // Torn file.
    let torn = &text[..text.len() / 2];
    assert!(Baseline::from_toml_str(torn, "torn").is_err());
    // Another screen's baseline.
    let other = Baseline::from_toml_str(
        &text.replacen("screen = \"slk3661w\"", "screen = \"other\"", 1),
        "other",
    )
    .expect("valid in itself");
    let e = springwatch_estimator::EstimatorCore::with_baseline(&screen, Default::default(), &other, "other")
        .err()
        .expect("another screen's baseline must be refused");
    assert!(e.to_string().contains("made for screen `other`"), "{e}");
}

/// Cases a sweep over all 64 sign combinations of the plant errors found (z-group pairs alarmed
/// falsely: their commissioned reference was undetermined, even negative): exactly the failed
/// spring is alarmed.
#[test]
fn undetermined_z_groups_never_raise_an_alarm() {
    let cases = [
        (
            3115u64,
            "k2y",
            "force_factor = 0.97\ndamping_factor = 0.7\ninertia_factor = [1.02, 1.02, 1.02]",
        ),
        (
            3029,
            "k1y",
            "force_factor = 0.97\ndamping_factor = 1.3\ninertia_factor = [1.02, 1.02, 0.98]",
        ),
    ];
    for (seed, spring, errors) in cases {
        let text = format!(
            "name = \"sweep-{seed}\"\nseed = {seed}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 160\n[[spring_change]]\nspring = \"{spring}\"\nat_s = 100.0\nfactor = 0.8\n[plant]\n{errors}\ntach_phase_deg = 0.5\nsensor_gain_sigma = 0.02\nsensor_misalignment_deg = 1.0\n"
        );
        let sc = Scenario::from_toml_str(&text, "sweep case").expect("scenario");
        let ev = commissioned(&sc);
        let names: Vec<&str> = spring_alarms(&ev).iter().map(|a| a.source.as_str()).collect();
        assert_eq!(names, vec![spring], "seed {seed}: {:?}", ev.report.alarms);
    }
}

/// Issue 13's light-damping case (`configs/scenarios/plant-light-break-k2y.toml`): the paper's
/// screen at b = 0.002 with plant errors inside the stated limits, commissioned on its run-up and
/// 600 s, then k2y −15 % in steady operation, a coast-down, a stop, a run-up and steady operation
/// again. Once sized, the break stays sized through the transient and after (a later steady-state
/// estimate does not replace it by a worse one), only k2y is alarmed, and σ covers every class.
#[test]
fn light_damping_real_plant_a_break_stays_sized_through_a_stop_and_a_run_up() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let screen = ScreenParams::load(&root.join("configs/slk3661w-light.toml")).expect("screen");
    let text = std::fs::read_to_string(root.join("configs/scenarios/plant-light-break-k2y.toml")).expect("scenario");
    for seed in [77u64, 78] {
        let sc =
            Scenario::from_toml_str(&text.replace("seed = 77", &format!("seed = {seed}")), "light").expect("scenario");
        let ev = commissioned_on(&screen, &sc, 608.0);
        let r = &ev.report;
        let alarms: Vec<(&str, f64)> = spring_alarms(&ev)
            .iter()
            .map(|a| (a.source.as_str(), a.raised_at_s))
            .collect();
        assert!(
            alarms.len() == 1 && alarms[0].0 == "k2y" && alarms[0].1 <= 640.0 + 30.0,
            "seed {seed}: {alarms:?}"
        );
        let sized = r.detections[0].detected_at_s;
        assert!(
            sized.is_some_and(|t| t <= 640.0 + 30.0),
            "seed {seed}: k2y sized from {sized:?}"
        );
        assert!(r.coverage_3sigma >= 0.99, "seed {seed}: coverage {}", r.coverage_3sigma);
        for (class, c) in &r.coverage_3sigma_by_class {
            assert!(c.fraction >= 0.99, "seed {seed}: {class} coverage {c:?}");
        }
    }
}

/// Issue 13 item 4, on the paper's screen at b = 0.014 with its model exact: a 20 % break takes
/// the plant far from the commissioned state, where commissioning's own small errors bias the
/// steady data along the k_iy's twist. That bias is no change of another spring: the break stays
/// sized and alarmed alone, and every published σ covers. (With the drift following the load
/// only, a second change 130 s after the break freed all four k_iy, which steady data then left
/// 1.6–2.2 points off at σ 0.2 %: `y` coverage 0.916.)
#[test]
fn a_20_percent_break_far_from_the_reference_stays_sized_and_the_others_are_not_reattributed() {
    let mut screen = ScreenParams::slk3661w();
    screen.damping.beta = 0.014;
    let text = "name = \"far-from-reference\"\nseed = 11\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n\
                [[phase]]\nkind = \"steady\"\nduration_s = 900.0\n\
                [[spring_change]]\nspring = \"k1y\"\nat_s = 640.0\nfactor = 0.8\n";
    let sc = Scenario::from_toml_str(text, "far from the reference").expect("scenario");
    let ev = commissioned_on(&screen, &sc, 608.0);
    let r = &ev.report;
    let alarms: Vec<(&str, f64)> = spring_alarms(&ev)
        .iter()
        .map(|a| (a.source.as_str(), a.raised_at_s))
        .collect();
    assert!(
        alarms.len() == 1 && alarms[0].0 == "k1y" && alarms[0].1 <= 650.0,
        "{alarms:?}"
    );
    let k1y = &r.final_["k1y"];
    let change = k1y.change.expect("k1y judged against the baseline");
    assert!(
        k1y.identifiable && (change + 0.20).abs() <= 0.01,
        "k1y at the end: {change:+.4}"
    );
    for (class, c) in &r.coverage_3sigma_by_class {
        assert!(c.fraction >= 0.99, "{class} coverage {c:?}");
    }
}

/// Issue 13 item 4: two k_iy break at once on the paper's light-damping screen under a 400 t/h
/// feed, commissioned. The first attribution frees one; a later detection frees the other, and
/// until steady data size them the values are published as "change detected, size pending"
/// (SIZE_PENDING, `notice:size-pending`), not judged. Then both are sized and no other spring
/// is alarmed.
#[test]
fn two_breaks_at_once_wait_as_size_pending_until_the_data_size_them() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let screen = ScreenParams::load(&root.join("configs/slk3661w-light.toml")).expect("screen");
    let text = "name = \"two-at-once\"\nseed = 201\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n\
                [[phase]]\nkind = \"steady\"\nduration_s = 992.0\n\
                [[spring_change]]\nspring = \"k2y\"\nat_s = 700.0\nfactor = 0.9\n\
                [[spring_change]]\nspring = \"k3y\"\nat_s = 700.0\nfactor = 0.9\n\
                [ambient]\nforce_rms_n = 0.0\nmoment_rms_n_m = 0.0\n[impacts]\nfeed_t_per_h = 400.0\n\
                [[exciter_order]]\norder = 2\nfraction = 0.02\nphase_deg = 40.0\n\
                [[exciter_order]]\norder = 3\nfraction = 0.01\nphase_deg = -75.0\n";
    let sc = Scenario::from_toml_str(text, "two at once").expect("scenario");
    let ev = commissioned_on(&screen, &sc, 608.0);
    let r = &ev.report;
    let pending: Vec<(f64, Option<f64>)> = r
        .notices
        .iter()
        .filter(|n| n.source == "notice:size-pending")
        .map(|n| (n.raised_at_s, n.cleared_at_s))
        .collect();
    assert!(
        !pending.is_empty()
            && pending
                .iter()
                .all(|&(on, off)| on > 700.0 && off.is_some_and(|t| t < 1000.0)),
        "size-pending episodes {pending:?}"
    );
    for spring in ["k2y", "k3y"] {
        let f = &r.final_[spring];
        let change = f.change.expect("judged against the baseline");
        assert!(
            f.identifiable && (change + 0.10).abs() <= 0.02,
            "{spring} at the end: {change:+.4}"
        );
    }
    let others: Vec<&str> = spring_alarms(&ev)
        .iter()
        .map(|a| a.source.as_str())
        .filter(|s| *s != "k2y" && *s != "k3y")
        .collect();
    assert!(others.is_empty(), "other springs alarmed: {others:?}");
}

/// The limit-error sweep of README.md "Commissioned": every sign combination of the limit errors
/// (`plant`, 64 of them, each with its own seed and its own gains and misalignments drawn),
/// commissioned on the run-up and 600 s, then each of the paper's six failure types at 20 % at
/// 660 s, 60 s to the end. Per run: exactly the failed springs alarmed, every k_iy within 2
/// points of the truth at the end, `y` coverage ≥ 0.99. The suite runs the two extreme
/// combinations (all low, all high); all 64 (384 runs, 818 s on 2 cores):
///
///     SPRINGWATCH_LIMIT_SWEEP=1 cargo test --release --test commission_acceptance limit_sweep -- --nocapture
///
/// prints a line per run and fails listing the runs that miss (README gives them).
#[test]
fn limit_sweep_the_six_failure_types_alarm_exactly_those_springs_and_stay_sized() {
    let variants: Vec<u64> = if std::env::var_os("SPRINGWATCH_LIMIT_SWEEP").is_some() {
        (0..64).collect()
    } else {
        vec![0, 63]
    };
    let screen = ScreenParams::slk3661w();
    let nominal = springwatch_model::ScreenModel::new(&screen).nominal_stiffness_n_per_m;
    let text = |variant: u64, events: &str| {
        let text = format!(
            "name = \"limit-{variant}\"\nseed = {}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 712.0\n{events}\n{}",
            2000 + variant,
            plant(variant)
        );
        Scenario::from_toml_str(&text, "limit sweep").expect("scenario")
    };
    // One variant: its commissioning, then the six runs; the lines that miss.
    let run_variant = |variant: u64| -> Vec<String> {
        let baseline = match commission_first(&screen, &text(variant, ""), 608.0) {
            Ok(b) => b,
            Err(e) => return vec![format!("variant {variant}: commissioning refused: {e}")],
        };
        let opt = EvalOptions {
            baseline: Some((
                baseline,
                Commissioned {
                    source: "test".into(),
                    reference_s: 608.0,
                },
            )),
            ..EvalOptions::default()
        };
        let mut misses = Vec::new();
        for (t, failed) in FAILURE_TYPES.iter().enumerate() {
            let events: String = failed
                .iter()
                .map(|s| format!("[[spring_change]]\nspring = \"{s}\"\nat_s = 660.0\nfactor = 0.8\n"))
                .collect();
            let ev = evaluate(&screen, &text(variant, &events), &opt).expect("evaluate");
            let mut alarmed: Vec<&str> = spring_alarms(&ev).iter().map(|a| a.source.as_str()).collect();
            alarmed.sort();
            alarmed.dedup();
            // Points of nominal off the truth at the end, per k_iy.
            let off: Vec<f64> = VERTICAL
                .iter()
                .map(|&(j, name)| {
                    let f = &ev.report.final_[name];
                    100.0 * (f.estimate - f.truth) / nominal[j]
                })
                .collect();
            let worst = off.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let y = ev.report.coverage_3sigma_by_class.get("y").map_or(0.0, |c| c.fraction);
            let line = format!(
                "variant {variant:2} type {} {failed:?}: alarmed {alarmed:?}, k_iy off by {off:.2?} points, y coverage {y:.3}",
                t + 1
            );
            println!("{line}");
            if alarmed != failed.to_vec() || worst > 2.0 || y < 0.99 {
                misses.push(line);
            }
        }
        misses
    };
    let misses: Vec<String> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|k| {
                let variants = &variants;
                let run_variant = &run_variant;
                s.spawn(move || {
                    variants
                        .iter()
                        .skip(k)
                        .step_by(2)
                        .flat_map(|&v| run_variant(v))
                        .collect::<Vec<String>>()
                })
            })
            .collect();
        workers.into_iter().flat_map(|w| w.join().expect("worker")).collect()
    });
    assert!(
        misses.is_empty(),
        "{} run(s) missed:\n{}",
        misses.len(),
        misses.join("\n")
    );
}
