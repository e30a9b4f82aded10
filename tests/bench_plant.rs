//! `springwatch bench plant`: one short run, its report's shape, and nothing left behind. Its
//! own test binary: it asserts real time, so nothing else may run beside it.
//! (The figures themselves are the machine's; README "What N screens cost" reports them.)

mod common;

use std::process::Command;

/// `springwatch bench plant`: one short run of two screens, its report's shape (every screen's
/// break alarmed on that screen, real time held, the costs measured), and nothing left behind.
#[test]
fn bench_plant_runs_screens_at_real_time_and_reports_their_cost() {
    let dir = std::env::temp_dir().join(format!("springwatch-test-bench-plant-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let json = dir.join("plant.json");
    let child = Command::new(common::bin("springwatch"))
        .args(["bench", "plant", "--screens", "2", "--seconds", "30", "--json"])
        .arg(&json)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("springwatch bench plant");
    let bench_pid = child.id();
    let out = child.wait_with_output().expect("bench plant");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("| 2 |"), "the table's row: {text}");
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    let row = &r["rows"][0];
    assert_eq!(row["screens"], 2);
    assert_eq!(row["alarms_right"], true, "{row}");
    assert_eq!(row["real_time"], true, "{row}");
    assert_eq!(row["frames_dropped"], 0, "{row}");
    assert!(row["decisions"].as_u64().unwrap_or(0) > 50, "{row}");
    for role in ["producer", "estimator", "alarm", "launcher"] {
        let cpu = row["cpu_percent_per_process"][role].as_f64().unwrap_or(-1.0);
        assert!(cpu > 0.0 && cpu < 100.0, "{role} CPU {cpu}: {row}");
        assert!(
            row["rss_mib_per_process"][role].as_f64().unwrap_or(0.0) > 1.0,
            "{role} memory: {row}"
        );
    }
    assert!(row["processing_p99_us"].as_f64().unwrap_or(0.0) > 1.0, "{row}");
    // Out of range: refused, saying so.
    let bad = Command::new(common::bin("springwatch"))
        .args(["bench", "plant", "--seconds", "5"])
        .output()
        .expect("springwatch bench plant");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--seconds 5"));
    let leftovers: Vec<String> = std::fs::read_dir(std::env::temp_dir())
        .expect("tmp")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with("springwatch-bench-plant-"))
        .collect();
    let ours = format!("springwatch-bench-plant-{bench_pid}-");
    assert!(leftovers.iter().all(|n| !n.starts_with(&ours)), "{leftovers:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
