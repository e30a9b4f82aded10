//! The simulated stream: clock, physics, determinism, scenario validation.

use springwatch_model::{HarmonicFit, OperatingPoint, ScreenModel, ScreenParams, steady_state};
use springwatch_producer::sim::G0_M_S2;
use springwatch_producer::{PlantSim, Scenario};
use springwatch_wire::SensorFrame;
use springwatch_wire::frame::{frame_flags, quality};

fn scenario(text: &str) -> Scenario {
    Scenario::from_toml_str(text, "test").expect("valid scenario")
}

const STEADY: &str = r#"
seed = 7
frame_len = 256
[[phase]]
kind = "steady"
duration_s = 12.0
"#;

#[test]
fn frames_are_gap_free_and_the_sample_clock_exact() {
    let sc = scenario(&STEADY.replace("frame_len = 256", "frame_len = 300\nsample_rate_hz = 10240"));
    let mut sim = PlantSim::new(&ScreenParams::slk3661w(), &sc).expect("sim");
    let mut f = SensorFrame::boxed_zeroed();
    let mut next_seq = 0;
    let mut next_index = 0u64;
    let mut last_flags = 0;
    let mut total = 0usize;
    while sim.fill_frame(&mut f).expect("step").is_some() {
        assert_eq!(f.seq, next_seq);
        assert_eq!(f.first_sample_index, next_index);
        // The clock: sample index / rate, exactly.
        assert_eq!(f.t0_s, next_index as f64 / 10240.0);
        assert_eq!(f.sample_rate_hz, 10240.0);
        assert!(f.validate().is_ok());
        next_seq += 1;
        next_index += f.len() as u64;
        total += f.len();
        last_flags = f.flags;
    }
    assert_eq!(total, 12 * 10240);
    // 122880 = 409 × 300 + 180: the last frame is short and says the stream ends.
    assert_eq!(next_seq, 410);
    assert_ne!(last_flags & frame_flags::END_OF_STREAM, 0);
    assert_ne!(last_flags & frame_flags::SIMULATED, 0);
}

#[test]
fn steady_accelerations_match_the_model_phasors_within_the_noise() {
    let sc = scenario(STEADY);
    let screen = ScreenParams::slk3661w();
    let model = ScreenModel::new(&screen);
    let mut sim = PlantSim::new(&screen, &sc).expect("sim");
    let mut f = SensorFrame::boxed_zeroed();
    let mut fits = [HarmonicFit::new(); 12];
    while sim.fill_frame(&mut f).expect("step").is_some() {
        // After the start-up transient (heavy damping: gone in a few seconds).
        if f.t0_s < 6.0 {
            continue;
        }
        for i in 0..f.len() {
            for c in 0..12 {
                fits[c].add(f.tach_angle_rad[i], f.accel_m_s2[i][c] as f64);
            }
        }
    }
    let st = steady_state(&model, &OperatingPoint::rated(&model)).expect("steady");
    let acc = st.dof_acceleration();
    let g = model.channel_map();
    // Noise per sample and its effect on a phasor fitted over N samples, plus what ambient
    // forcing adds near the exciter frequency (2000 N on 19 t: ~0.1 m/s² broadband).
    let n = fits[0].samples() as f64;
    let noise_rms = 1e-4 * G0_M_S2 * (10240.0f64 / 2.0).sqrt();
    let tol = 6.0 * (noise_rms + 0.2) * (2.0 / n).sqrt();
    for c in 0..12 {
        let want: nalgebra::Complex<f64> = (0..6).map(|d| acc[d] * g[(c, d)]).sum();
        let got = fits[c].phasor().expect("fit");
        assert!(
            (got - want).norm() < tol.max(1e-9),
            "channel {c}: {got} vs {want} (tol {tol})"
        );
    }
}

fn bytes_of(text: &str) -> Vec<u8> {
    let sc = scenario(text);
    let mut sim = PlantSim::new(&ScreenParams::slk3661w(), &sc).expect("sim");
    let mut f = SensorFrame::boxed_zeroed();
    let mut out = Vec::new();
    while sim.fill_frame(&mut f).expect("step").is_some() {
        for i in 0..f.len() {
            for c in 0..12 {
                out.extend_from_slice(&f.accel_m_s2[i][c].to_le_bytes());
            }
            out.extend_from_slice(&f.tach_angle_rad[i].to_le_bytes());
            out.extend_from_slice(&f.tach_speed_rad_s[i].to_le_bytes());
        }
        out.extend_from_slice(&f.seq.to_le_bytes());
        out.extend_from_slice(&f.t0_s.to_le_bytes());
    }
    out
}

const RICH: &str = r#"
seed = 11
frame_len = 128
[[phase]]
kind = "run-up"
duration_s = 2.0
[[phase]]
kind = "steady"
duration_s = 2.0
[[spring_change]]
spring = "k2y"
at_s = 2.5
factor = 0.8
ramp_s = 1.0
[[load_change]]
at_s = 3.0
delta_kg = 500.0
[[sensors.fault]]
channel = "2y"
at_s = 3.5
kind = "gain"
value = 1.03
[plant]
sensor_gain_sigma = 0.01
sensor_misalignment_deg = 0.5
"#;

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let a = bytes_of(RICH);
    let b = bytes_of(RICH);
    assert_eq!(a.len(), b.len());
    assert!(a == b, "two runs of one seed differ");
    let c = bytes_of(&RICH.replace("seed = 11", "seed = 12"));
    assert!(a != c, "another seed gives the same stream");
}

#[test]
fn breaks_load_steps_and_faults_land_when_scheduled() {
    let sc = scenario(
        r#"
seed = 1
frame_len = 256
[[phase]]
kind = "steady"
duration_s = 3.0
[[spring_change]]
spring = "k1y"
at_s = 1.0
factor = 0.7
[[spring_change]]
spring = "k3y"
at_s = 1.0
factor = 0.5
ramp_s = 1.0
[[load_change]]
at_s = 2.0
delta_kg = 400.0
[[sensors.fault]]
channel = "3x"
at_s = 2.5
kind = "dropout"
"#,
    );
    let screen = ScreenParams::slk3661w();
    let k0 = screen.stiffness_n_per_m();
    let mut sim = PlantSim::new(&screen, &sc).expect("sim");
    let mut f = SensorFrame::boxed_zeroed();
    let mut saw_dropout_at = None;
    while let Some(t) = sim.fill_frame(&mut f).expect("step") {
        let tl = t.t_end_s;
        if tl < 1.0 {
            assert_eq!(t.stiffness_n_per_m[1], k0[1]);
        } else {
            assert!((t.stiffness_n_per_m[1] - 0.7 * k0[1]).abs() < 1e-6);
        }
        if tl >= 2.0 + 1e-3 {
            assert!((t.stiffness_n_per_m[7] - 0.5 * k0[7]).abs() < 1e-6, "ramp done by 2 s");
            assert_eq!(t.load_mass_kg, 400.0);
        } else if tl > 1.0 && tl < 2.0 {
            // The ramp advances once per frame (it lags by at most one frame).
            let k = t.stiffness_n_per_m[7];
            assert!(k <= k0[7] && k > 0.5 * k0[7], "ramping: {k}");
            if tl > 1.1 {
                assert!(k < k0[7], "ramp started: {k}");
            }
        }
        if f.channel_quality[6] & quality::DROPOUT != 0 && saw_dropout_at.is_none() {
            saw_dropout_at = Some(f.t0_s);
            assert!(f.accel_m_s2[f.len() - 1][6].is_nan());
        }
    }
    let at = saw_dropout_at.expect("dropout flagged");
    assert!(
        (2.5 - 256.0 / 10240.0..=2.5).contains(&at),
        "dropout frame starts at {at}"
    );
}

fn assert_rejected(text: &str, key: &str) {
    match Scenario::from_toml_str(text, "bad.toml") {
        Ok(_) => panic!("accepted a scenario that should fail at {key}"),
        Err(e) => {
            let msg = e.to_string();
            assert!(
                e.keys().iter().any(|k| k == key) && msg.contains(key),
                "error does not name {key}: {msg}"
            );
        }
    }
}

#[test]
fn bad_scenario_files_give_errors_that_name_the_key() {
    let base = STEADY;
    assert_rejected(&base.replace("frame_len = 256", "frame_len = 0"), "frame_len");
    assert_rejected(&base.replace("frame_len = 256", "frame_len = 100000"), "frame_len");
    assert_rejected(
        &base.replace("seed = 7", "seed = 7\nsample_rate_hz = -5.0"),
        "sample_rate_hz",
    );
    assert_rejected(
        &base.replace("duration_s = 12.0", "duration_s = -1.0"),
        "phase[0].duration_s",
    );
    assert_rejected(&base.replace("kind = \"steady\"", "kind = \"sprint\""), "phase[0].kind");
    assert_rejected(
        &format!("{base}[[spring_change]]\nspring = \"k9y\"\nat_s = 1.0\nfactor = 0.9\n"),
        "spring_change[0].spring",
    );
    assert_rejected(
        &format!("{base}[[spring_change]]\nspring = \"k1y\"\nat_s = 1.0\nfactor = -0.9\n"),
        "spring_change[0].factor",
    );
    assert_rejected(
        &format!("{base}[[spring_change]]\nspring = \"k1y\"\nat_s = nan\nfactor = 0.9\n"),
        "spring_change[0].at_s",
    );
    assert_rejected(
        &format!("{base}[[load_change]]\nat_s = 1.0\ndelta_kg = nan\n"),
        "load_change[0].delta_kg",
    );
    assert_rejected(&format!("{base}[ambient]\nforce_rms_n = -1.0\n"), "ambient.force_rms_n");
    assert_rejected(
        &format!("{base}[sensors]\nnoise_density_g_per_sqrt_hz = -1.0\n"),
        "sensors.noise_density_g_per_sqrt_hz",
    );
    assert_rejected(
        &format!("{base}[[sensors.fault]]\nchannel = \"5y\"\nat_s = 1.0\nkind = \"stuck\"\n"),
        "sensors.fault[0].channel",
    );
    assert_rejected(
        &format!("{base}[[sensors.fault]]\nchannel = \"2y\"\nat_s = 1.0\nkind = \"gain\"\n"),
        "sensors.fault[0].value",
    );
    assert_rejected(
        &format!("{base}[[sensors.fault]]\nchannel = \"2y\"\nat_s = 1.0\nkind = \"melted\"\n"),
        "sensors.fault[0].kind",
    );
    assert_rejected(&format!("{base}[plant]\nforce_factor = 3.0\n"), "plant.force_factor");
    assert_rejected(
        &format!("{base}[plant]\nsensor_gain = [1.0, 1.0]\n"),
        "plant.sensor_gain",
    );
    assert_rejected(&base.replace("seed = 7", "seed = 7\nbogus = 1"), "bogus");
    assert_rejected(&base.replace("seed = 7", "seed = \"seven\""), "seed");
}

#[test]
fn a_deck_lighter_than_nominal_is_a_negative_load_but_the_box_keeps_half_its_mass() {
    let base = "seed = 3\n[[phase]]\nkind = \"steady\"\nduration_s = 2.0\n";
    let screen = ScreenParams::slk3661w();
    // −5 % of the box mass first (the screen file's mass may include a nominal bed).
    let sc = scenario(&format!("{base}[[load_change]]\nat_s = 1.0\ndelta_kg = -945.0\n"));
    let mut sim = PlantSim::new(&screen, &sc).expect("a lighter deck simulates");
    let mut frame = SensorFrame::boxed_zeroed();
    while sim.fill_frame(&mut frame).expect("frame").is_some() {}
    let sc = scenario(&format!("{base}[[load_change]]\nat_s = 1.0\ndelta_kg = -15000.0\n"));
    let e = PlantSim::new(&screen, &sc).err().expect("a box of 3900 kg is refused");
    assert!(e.to_string().contains("load_change"), "{e}");
}

#[test]
fn the_demo_and_every_shipped_scenario_load() {
    Scenario::demo().expect("demo");
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/scenarios");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).expect("configs/scenarios") {
        let p = e.expect("entry").path();
        if p.extension().is_some_and(|x| x == "toml") {
            let sc = Scenario::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            if let Some(s) = &sc.screen {
                ScreenParams::load(s).unwrap_or_else(|e| panic!("{}: screen {}: {e}", p.display(), s.display()));
            }
            n += 1;
        }
    }
    assert!(n >= 15, "only {n} scenarios shipped");
}
