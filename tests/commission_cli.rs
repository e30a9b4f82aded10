//! `springwatch commission --recording`, its baseline file, and the pipeline run commissioned
//! with it (`springwatch run --baseline`); refusals and bad files as the operator sees them.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::{Run, bin};
use springwatch_estimator::baseline::Baseline;
use springwatch_model::ScreenParams;
use springwatch_producer::recording::RecordingWriter;
use springwatch_producer::{PlantSim, Scenario};
use springwatch_wire::SensorFrame;

/// A plant off its screen file by the acceptance limits.
const PLANT: &str = "[plant]\nforce_factor = 0.97\ndamping_factor = 1.3\ninertia_factor = [0.98, 1.02, 0.98]\ntach_phase_deg = 0.5\nsensor_gain_sigma = 0.02\nsensor_misalignment_deg = 1.0\n";

fn scenario_text(seed: u64, run_up: bool, steady_s: f64, extra: &str) -> String {
    let run_up = if run_up {
        "[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n"
    } else {
        ""
    };
    format!("seed = {seed}\n{run_up}[[phase]]\nkind = \"steady\"\nduration_s = {steady_s}\n{extra}\n{PLANT}")
}

/// What a plant's accelerometers and tachometer recorded, as `springwatch record` writes it.
fn record(path: &Path, text: &str) {
    let screen = ScreenParams::slk3661w();
    let sc = Scenario::from_toml_str(text, "recording").expect("scenario");
    let mut sim = PlantSim::new(&screen, &sc).expect("sim");
    let mut w = RecordingWriter::create(path, &screen.name).expect("recording");
    let mut frame = SensorFrame::boxed_zeroed();
    while sim.fill_frame(&mut frame).expect("frame").is_some() {
        w.write_frame(&frame).expect("write");
    }
    w.finish().expect("finish");
}

fn springwatch(args: &[&str]) -> std::process::Output {
    Command::new(bin("springwatch"))
        .args(args)
        .output()
        .expect("springwatch runs")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn commissioned_from_a_recording_the_pipeline_alarms_only_the_broken_spring() {
    let mut run = Run::new("commission_cli");
    let rec = run.path("healthy.csv");
    record(&rec, &scenario_text(7701, true, 60.0, ""));
    let baseline = run.path("baseline.toml");
    let out = springwatch(&[
        "commission",
        "--recording",
        path_str(&rec),
        "--out",
        path_str(&baseline),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let report = text(&out.stdout);
    for line in [
        "commissioned slk3661w from recording",
        "gain 2y",
        "force factor",
        "tach phase offset",
    ] {
        assert!(report.contains(line), "report lacks {line:?}:\n{report}");
    }
    let b = Baseline::load(&baseline).expect("the written baseline loads");
    assert!(
        (b.exciter.force_factor - 0.97).abs() < 0.05,
        "{}",
        b.exciter.force_factor
    );
    assert!((b.exciter.tach_phase_offset_deg - 0.5).abs() < 0.05);

    // The same plant later (same seed: the same sensors), k4y loses 20 %.
    let sc: PathBuf = run.path("break.toml");
    std::fs::write(
        &sc,
        scenario_text(
            7701,
            true,
            60.0,
            "[[spring_change]]\nspring = \"k4y\"\nat_s = 40.0\nfactor = 0.8\n",
        ),
    )
    .expect("scenario");
    let summary = run.path("summary.json");
    let journal = run.path("alarms.jsonl");
    let logs = run.path("logs");
    let r = run.spawn(
        "r",
        "springwatch",
        &[
            "run",
            "--scenario",
            path_str(&sc),
            "--baseline",
            path_str(&baseline),
            "--max-speed",
            "--summary-json",
            path_str(&summary),
            "--journal",
            path_str(&journal),
            "--log-dir",
            path_str(&logs),
        ],
    );
    assert!(run.wait(r, Duration::from_secs(120)).success(), "{}", run.stderr("r"));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary")).expect("json");
    let mut springs: Vec<&str> = s["alarms"]
        .as_array()
        .expect("alarms")
        .iter()
        .filter_map(|a| a["source"].as_str())
        .filter(|n| n.starts_with('k'))
        .collect();
    springs.sort();
    assert_eq!(springs, vec!["k4y"], "{s:#}");
    let notices = s["notices"].to_string();
    assert!(!notices.contains("not-commissioned"), "commissioned, yet: {notices}");
    run.finish_clean();
}

#[test]
fn commission_refuses_what_cannot_be_learned_from_and_bad_files_name_the_problem() {
    let run = Run::new("commission_refuse");
    // Steady operation only: no transient to separate stiffness, damping and inertia.
    let rec = run.path("steady.csv");
    record(&rec, &scenario_text(7702, false, 70.0, ""));
    let out_path = run.path("b.toml");
    let out = springwatch(&[
        "commission",
        "--recording",
        path_str(&rec),
        "--out",
        path_str(&out_path),
    ]);
    assert!(!out.status.success());
    assert!(
        text(&out.stderr).contains("no run-up or coast-down"),
        "{}",
        text(&out.stderr)
    );
    assert!(!out_path.exists(), "a refused commissioning must not leave a baseline");

    let missing = run.path("missing.csv");
    let out = springwatch(&[
        "commission",
        "--recording",
        path_str(&missing),
        "--out",
        path_str(&out_path),
    ]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("missing.csv"), "{}", text(&out.stderr));

    // A baseline with a value out of range: the estimator refuses to start, naming the key.
    let bad = run.path("bad.toml");
    std::fs::write(
        &bad,
        "format = 1\nscreen = \"slk3661w\"\n[exciter]\nforce_factor = 7.0\n",
    )
    .expect("write");
    let out = Command::new(bin("springwatch-estimator"))
        .args(["--baseline", path_str(&bad), "--prefix", &run.prefix])
        .output()
        .expect("estimator runs");
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains("bad.toml"), "{err}");
    // `springwatch run` refuses it up front, instead of an estimator restarting with backoff.
    let out = springwatch(&["run", "--baseline", path_str(&bad), "--prefix", &run.prefix]);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("bad.toml"), "{}", text(&out.stderr));
    run.finish();
}

#[test]
fn commission_live_records_the_running_stream_and_keeps_the_recording() {
    let mut run = Run::new("commission_live");
    let sc = run.path("healthy.toml");
    std::fs::write(&sc, scenario_text(7703, true, 62.0, "")).expect("scenario");
    let p = run.spawn(
        "producer",
        "springwatch-producer",
        &[
            "--scenario",
            path_str(&sc),
            "--max-speed",
            "--wait-for-subscriber-s",
            "30",
        ],
    );
    let baseline = run.path("live.toml");
    let out = Command::new(bin("springwatch"))
        .args([
            "commission",
            "--live",
            "--prefix",
            &run.prefix,
            "--seconds",
            "68",
            "--out",
            path_str(&baseline),
        ])
        .output()
        .expect("springwatch runs");
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        run.wait(p, Duration::from_secs(60)).success(),
        "{}",
        run.stderr("producer")
    );
    let b = Baseline::load(&baseline).expect("baseline");
    assert!(b.data.transients >= 1 && b.data.duration_s >= 67.0, "{:?}", b.data);
    let kept = springwatch::sources::live_recording_path(&baseline);
    assert!(
        kept.exists(),
        "the recording commissioning used is kept: {}",
        kept.display()
    );
    run.finish();
}
