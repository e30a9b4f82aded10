//! The estimator's acceptance table (issue "The estimator process"), each row on `evaluate`'s
//! core: the simulation and the estimator in one process. Sensor noise 100 µg/√Hz and ambient
//! forcing on unless a row says otherwise. Seeds differ from the shipped scenarios.

use springwatch::evaluate::{EvalOptions, Evaluation, evaluate};
use springwatch_model::ScreenParams;
use springwatch_producer::Scenario;
use springwatch_wire::estimate::phase;

const VERTICAL: [usize; 4] = [1, 4, 7, 10];

fn run(screen: &ScreenParams, text: &str) -> Evaluation {
    let sc = Scenario::from_toml_str(text, "acceptance").expect("scenario");
    evaluate(screen, &sc, &EvalOptions::default()).expect("evaluate")
}

fn paper() -> ScreenParams {
    ScreenParams::slk3661w()
}

fn light() -> ScreenParams {
    ScreenParams::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/slk3661w-light.toml"))
        .expect("light screen")
}

fn steady(seed: u64, steady_s: f64, extra: &str) -> String {
    format!(
        "seed = {seed}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = {steady_s}\n{extra}\n[ambient]\nforce_rms_n = 2000.0\nmoment_rms_n_m = 500.0\n[sensors]\nnoise_density_g_per_sqrt_hz = 1.0e-4\n"
    )
}

fn assert_coverage(ev: &Evaluation, what: &str) {
    assert!(
        ev.report.coverage_3sigma >= 0.99,
        "{what}: coverage_3sigma {}",
        ev.report.coverage_3sigma
    );
}

/// Estimated loss of spring j (relative) in every published estimate with time ≥ t.
fn losses_after(ev: &Evaluation, j: usize, t: f64) -> Vec<(f64, f64)> {
    ev.published
        .iter()
        .filter(|e| e.t_s >= t)
        .map(|e| (e.t_s, e.springs[j].loss()))
        .collect()
}

#[test]
fn healthy_steady_with_load_steps_shows_no_loss_over_3_percent() {
    // Steps of ±5 % of the mass (945 kg), every 40 s, for six minutes.
    let mut extra = String::new();
    let mut load = 0.0;
    for (i, t) in (0..8).map(|i| (i, 20.0 + 40.0 * i as f64)) {
        let d = if i % 2 == 0 { 945.0 } else { -945.0 };
        load += d;
        assert!(load >= 0.0);
        extra += &format!("[[load_change]]\nat_s = {t}\ndelta_kg = {d}\n");
    }
    let ev = run(&paper(), &steady(101, 352.0, &extra));
    for e in ev.published.iter().filter(|e| e.phase == phase::STEADY) {
        for &j in &VERTICAL {
            let l = e.springs[j].loss();
            assert!(l <= 0.03, "false loss {l:.4} on spring {j} at {:.1} s", e.t_s);
        }
    }
    assert!(ev.report.max_false_loss <= 0.03);
    assert!((ev.report.load_mass_kg.estimate - ev.report.load_mass_kg.truth).abs() < 0.01 * 18900.0);
    assert_coverage(&ev, "healthy with load steps");
}

#[test]
fn a_10_percent_break_is_sized_within_10_s_and_the_others_stay_within_2_points() {
    for (k, &j) in VERTICAL.iter().enumerate() {
        let name = format!("k{}y", k + 1);
        let at = 27.3 + 2.1 * k as f64;
        let ev = run(
            &paper(),
            &steady(
                200 + k as u64,
                52.0,
                &format!("[[spring_change]]\nspring = \"{name}\"\nat_s = {at}\nfactor = 0.9\n"),
            ),
        );
        let d = &ev.report.detections[0];
        let detected = d.detected_at_s.unwrap_or_else(|| panic!("{name} never sized"));
        assert!(
            detected - at <= 10.0,
            "{name} sized {:.1} s after the break",
            detected - at
        );
        for (t, l) in losses_after(&ev, j, at + 10.0) {
            assert!((l - 0.10).abs() <= 0.02, "{name} loss {l:.4} at {t:.1} s");
        }
        for &o in VERTICAL.iter().filter(|&&o| o != j) {
            for (t, l) in losses_after(&ev, o, 10.0) {
                assert!(l.abs() <= 0.02, "spring {o} loss {l:.4} at {t:.1} s with {name} broken");
            }
        }
        assert_coverage(&ev, &name);
    }
}

#[test]
fn each_paper_failure_type_at_20_percent_is_located_and_sized_within_30_s() {
    let types: [&[usize]; 6] = [&[1], &[2], &[1, 2], &[1, 3], &[1, 4], &[2, 4]];
    for (n, springs) in types.iter().enumerate() {
        let at = 25.0 + n as f64;
        let extra: String = springs
            .iter()
            .map(|s| format!("[[spring_change]]\nspring = \"k{s}y\"\nat_s = {at}\nfactor = 0.8\n"))
            .collect();
        let ev = run(&paper(), &steady(300 + n as u64, 60.0, &extra));
        for (k, &j) in VERTICAL.iter().enumerate() {
            let failed = springs.contains(&(k + 1));
            for (t, l) in losses_after(&ev, j, at + 30.0) {
                if failed {
                    assert!(
                        (l - 0.20).abs() <= 0.03,
                        "type {n}: k{}y loss {l:.4} at {t:.1} s",
                        k + 1
                    );
                } else {
                    assert!(l <= 0.03, "type {n}: k{}y (healthy) loss {l:.4} at {t:.1} s", k + 1);
                }
            }
        }
        assert_coverage(&ev, &format!("type {n}"));
    }
}

#[test]
fn one_run_up_then_30_s_steady_gives_every_k_iy_to_1_percent_and_the_load() {
    for (seed, load) in [(401u64, 0.0), (402, 750.0)] {
        let ev = run(
            &paper(),
            &steady(seed, 30.0, &format!("[[load_change]]\nat_s = 0.0\ndelta_kg = {load}\n")),
        );
        let last = ev.published.last().expect("estimates");
        for &j in &VERTICAL {
            let l = last.springs[j].loss();
            assert!(l.abs() <= 0.01, "spring {j}: {l:.4} after the run-up");
        }
        let m = &ev.report.load_mass_kg;
        assert!(
            (m.estimate - m.truth).abs() <= 0.01 * (18900.0 + m.truth),
            "load {} vs {}",
            m.estimate,
            m.truth
        );
        assert_coverage(&ev, "run-up");
    }
}

#[test]
fn a_faulty_channel_is_flagged_within_5_s_and_the_estimates_stay_within_2_points() {
    let cases = [
        ("2y", "gain", "value = 1.03"),
        ("3x", "stuck", ""),
        ("1z", "dropout", ""),
        ("4y", "gain", "value = 0.97"),
        ("1y", "stuck", ""),
    ];
    for (n, (ch, kind, value)) in cases.iter().enumerate() {
        let at = 30.0 + n as f64;
        let ev = run(
            &paper(),
            &steady(
                500 + n as u64,
                52.0,
                &format!("[[sensors.fault]]\nchannel = \"{ch}\"\nat_s = {at}\nkind = \"{kind}\"\n{value}\n"),
            ),
        );
        let c: usize = ch.parse::<springwatch_model::ChannelId>().expect("channel").index();
        let flagged_at = ev
            .published
            .iter()
            .find(|e| e.channels[c].fault != 0)
            .map(|e| e.channels[c].since_s)
            .unwrap_or_else(|| panic!("{ch} {kind} never flagged"));
        assert!(
            flagged_at - at <= 5.0 && flagged_at >= at - 0.05,
            "{ch} {kind} flagged at {flagged_at:.2} s"
        );
        assert_eq!(ev.report.flagged_channels, vec![ch.to_string()], "{ch} {kind}");
        for &j in &VERTICAL {
            for (t, l) in losses_after(&ev, j, 10.0) {
                assert!(l.abs() <= 0.02, "{ch} {kind}: spring {j} loss {l:.4} at {t:.1} s");
            }
        }
        assert_coverage(&ev, &format!("{ch} {kind}"));
    }
}

#[test]
fn light_damping_10_min_healthy_after_a_run_up_never_claims_a_loss() {
    let ev = run(&light(), &steady(601, 600.0, ""));
    for e in &ev.published {
        for &j in &VERTICAL {
            let p = &e.springs[j];
            let bound = p.loss() - 2.0 * p.loss_sigma();
            assert!(bound <= 0.03, "spring {j}: loss − 2σ = {bound:.4} at {:.1} s", e.t_s);
        }
    }
    assert_coverage(&ev, "light healthy");
}

#[test]
fn light_damping_a_15_percent_break_is_sized_by_the_end_of_the_next_transient() {
    let text = "seed = 602\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 80.0\n\
        [[phase]]\nkind = \"coast-down\"\nduration_s = 12.0\n[[phase]]\nkind = \"stopped\"\nduration_s = 4.0\n\
        [[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 10.0\n\
        [[spring_change]]\nspring = \"k3y\"\nat_s = 47.0\nfactor = 0.85\n";
    let ev = run(&light(), text);
    // The next transient after the break is the coast-down (88–100 s); then the run-up ends at 112 s.
    let after = ev.published.iter().filter(|e| e.t_s >= 112.0);
    let mut n = 0;
    for e in after {
        let l = e.springs[7].loss();
        assert!((l - 0.15).abs() <= 0.02, "k3y loss {l:.4} at {:.1} s", e.t_s);
        n += 1;
    }
    assert!(n > 10);
    assert_coverage(&ev, "light break");
}

#[test]
fn the_core_is_replayable_bit_for_bit() {
    let text = steady(
        701,
        30.0,
        "[[spring_change]]\nspring = \"k2y\"\nat_s = 20.0\nfactor = 0.85\n[[sensors.fault]]\nchannel = \"4x\"\nat_s = 25.0\nkind = \"stuck\"\n",
    );
    let a = run(&paper(), &text);
    let b = run(&paper(), &text);
    assert_eq!(a.published.len(), b.published.len());
    for (x, y) in a.published.iter().zip(&b.published) {
        for j in 0..12 {
            assert_eq!(x.springs[j].value.to_bits(), y.springs[j].value.to_bits());
            assert_eq!(x.springs[j].sigma.to_bits(), y.springs[j].sigma.to_bits());
        }
        assert_eq!(x.mass_kg.value.to_bits(), y.mass_kg.value.to_bits());
        assert_eq!(x.channels, y.channels);
        assert_eq!(
            (x.t_s.to_bits(), x.health, x.phase, x.changes),
            (y.t_s.to_bits(), y.health, y.phase, y.changes)
        );
    }
}

#[test]
fn the_shipped_pipeline_file_holds_the_defaults() {
    let p = springwatch::pipeline::PipelineConfig::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/pipeline.toml"),
    )
    .expect("pipeline.toml");
    assert_eq!(p.estimator, springwatch_estimator::EstimatorConfig::default());
    assert_eq!(p.alarm, springwatch_alarm::AlarmConfig::default());
    assert_eq!(p.mqtt, springwatch_mqtt::config::MqttConfig::default());
    assert_eq!(p.hmi, springwatch_hmi::config::HmiSettings::default());
}

#[test]
fn frame_sequence_gaps_are_counted_flagged_and_survived() {
    use springwatch_estimator::{EstimatorConfig, EstimatorCore};
    use springwatch_producer::PlantSim;
    use springwatch_wire::SensorFrame;
    use springwatch_wire::estimate::{StiffnessEstimate, health};
    let screen = paper();
    let text = steady(
        1901,
        50.0,
        "[[spring_change]]\nspring = \"k3y\"\nat_s = 40.0\nfactor = 0.8\n",
    );
    let sc = Scenario::from_toml_str(&text, "gaps").expect("scenario");
    let mut sim = PlantSim::new(&screen, &sc).expect("sim");
    let mut core = EstimatorCore::new(&screen, EstimatorConfig::default()).expect("core");
    let mut frame = SensorFrame::boxed_zeroed();
    let mut out = StiffnessEstimate::zeroed();
    let mut published = Vec::new();
    let mut n = 0u64;
    while sim.fill_frame(&mut frame).expect("frame").is_some() {
        n += 1;
        // Three frames lost at 20 s, one more at 30 s (the network, the acquisition).
        if (800..803).contains(&n) || n == 1200 {
            continue;
        }
        if core.step(&frame, &mut out) {
            published.push(out);
        }
    }
    let last = published.last().expect("estimates");
    assert_eq!(last.frames_lost, 4, "lost frames counted");
    let gap_flags = published.iter().filter(|e| e.health & health::FRAME_GAP != 0).count();
    assert!(
        gap_flags >= 2,
        "both gaps flagged in the estimates after them: {gap_flags}"
    );
    // Estimation carries on: the break after the gaps is still sized (k3y −20 % ± 2 points).
    let k3y = &last.springs[7];
    let loss = 1.0 - k3y.value / k3y.nominal;
    assert!((loss - 0.2).abs() < 0.02, "k3y loss {loss}");
}

/// The published support phasors (what the HMI draws the orbits from) are the plant's steady
/// response, against MODEL.md's steady-state solution at the published speed: each channel's
/// phasor within 1 % of the largest support amplitude, after one common phase shift (the
/// tachometer's offset is not physical).
#[test]
fn the_published_support_phasors_are_the_plants_steady_response() {
    use nalgebra::Complex;
    use springwatch_model::{OperatingPoint, ScreenModel, steady_state};
    for (name, screen) in [("paper", paper()), ("light", light())] {
        let ev = run(&screen, &steady(311, 40.0, ""));
        let e = ev
            .published
            .iter()
            .rev()
            .find(|e| e.phase == phase::STEADY && e.support_amplitude_m.iter().any(|&a| a > 0.0))
            .expect("a steady estimate with phasors");
        let model = ScreenModel::new(&screen);
        let op = OperatingPoint {
            speed_rad_s: e.speed_rad_s,
            force_n: model.force_amplitude_n(e.speed_rad_s),
            ..OperatingPoint::rated(&model)
        };
        let truth = steady_state(&model, &op).expect("solve").support_phasors(&model);
        let want: Vec<Complex<f64>> = (0..12).map(|c| truth[c / 3][c % 3]).collect();
        let seen: Vec<Complex<f64>> = (0..12)
            .map(|c| Complex::from_polar(e.support_amplitude_m[c], e.support_phase_rad[c]))
            .collect();
        // The common shift that best maps seen onto want (least squares).
        let cross: Complex<f64> = (0..12).map(|c| want[c] * seen[c].conj()).sum();
        let shift = cross / cross.norm();
        let largest = want.iter().map(|w| w.norm()).fold(0.0, f64::max);
        for c in 0..12 {
            let err = (seen[c] * shift - want[c]).norm() / largest;
            assert!(
                err < 0.01,
                "{name}: channel {c}: published {:.3e} m at {:.1}°, model {:.3e} m at {:.1}° (shifted), off by {:.2} % of the largest",
                e.support_amplitude_m[c],
                (seen[c] * shift).arg().to_degrees(),
                want[c].norm(),
                want[c].arg().to_degrees(),
                100.0 * err
            );
        }
        let shift_deg = shift.arg().to_degrees();
        assert!(shift_deg.abs() < 10.0, "{name}: common phase shift {shift_deg:.1}°");
    }
}
