//! `springwatch bench latency`: one short run, its report's shape, and nothing left behind.
//! (The figures themselves are the machine's; they are reported in docs/latency.md, not asserted.)

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

const TRANSPORTS: [&str; 5] = ["iceoryx2-poll", "iceoryx2-event", "uds", "tcp", "crossbeam"];
const HOPS: [&str; 6] = [
    "producer_to_estimator",
    "estimator_to_alarm",
    "estimator_processing",
    "alarm_processing",
    "end_to_end",
    "pipeline_processing",
];

fn percentiles_ordered(v: &serde_json::Value, what: &str) {
    let keys = ["p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"];
    let p: Vec<u64> = keys
        .iter()
        .map(|k| v[*k].as_u64().unwrap_or_else(|| panic!("{what}: {k} missing in {v}")))
        .collect();
    assert!(
        p.windows(2).all(|w| w[0] <= w[1]),
        "{what}: percentiles out of order {p:?}"
    );
    assert!(p[0] > 0, "{what}: zero latency {p:?}");
}

#[test]
fn bench_latency_reports_every_transport_and_hop_and_cleans_up() {
    let dir = std::env::temp_dir().join(format!("springwatch-test-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let (json, csv, svg) = (dir.join("lat.json"), dir.join("lat.csv"), dir.join("lat.svg"));
    let started = Instant::now();
    let mut child = Command::new(common::bin("springwatch"))
        .args(["bench", "latency", "--seconds", "1", "--rounds", "2", "--json"])
        .arg(&json)
        .arg("--csv")
        .arg(&csv)
        .arg("--plot")
        .arg(&svg)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    let pid = child.id();
    while started.elapsed() < Duration::from_secs(120) {
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let out = child.wait_with_output().expect("output");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "bench failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json written")).expect("json");
    let rows = report["transports"].as_array().expect("transports array");
    for name in TRANSPORTS {
        for bytes in [12288u64, 49152] {
            let row = rows
                .iter()
                .find(|r| r["name"] == name && r["payload_bytes"] == bytes)
                .unwrap_or_else(|| panic!("no {name} {bytes} row in {rows:?}"));
            let count = row["count"].as_u64().expect("count");
            assert!(count > 100, "{name} {bytes}: {row}");
            // Counted, not required zero: a busy-polling receiver descheduled on a loaded 2-core
            // machine misses some of a fixed-rate sender's messages (measured: 5 of 3000 while
            // two other jobs ran, more under heavier load); the bench reports them, and how many
            // is a property of the machine, not of the code (docs/latency.md reports 0 here).
            let lost = row["lost"].as_u64().expect("lost counted");
            assert!(lost < count, "{name} {bytes}: {lost} lost of {count}: {row}");
            percentiles_ordered(row, name);
            let ratio = row["p50_ratio_to_iceoryx2"].as_f64().expect("ratio");
            assert!(ratio.is_finite() && ratio > 0.0, "{name}: ratio {ratio}");
        }
    }
    for part in ["pipeline", "pipeline_max_speed"] {
        for hop in HOPS {
            let h = &report[part][hop];
            assert!(h["count"].as_u64().unwrap_or(0) > 5, "{part}.{hop}: {h}");
            percentiles_ordered(h, hop);
        }
        assert_eq!(report[part]["frames_lost"].as_u64(), Some(0), "{part}");
        assert!(report[part]["estimates_lost"].is_u64(), "{part}: estimates_lost");
    }
    // At max speed the pipeline runs in lockstep: each hop's queue bounded, no estimate lost,
    // and how fast it went is reported.
    let max = &report["pipeline_max_speed"];
    assert_eq!(max["queue_bound"].as_u64(), Some(2), "{max}");
    assert_eq!(max["estimates_lost"].as_u64(), Some(0), "{max}");
    assert_eq!(
        report["pipeline"]["queue_bound"].as_u64(),
        Some(0),
        "real time is not bounded"
    );
    let x = max["plant_x_real_time"].as_f64().unwrap_or(0.0);
    assert!(x > 2.0, "max speed ran at {x}× real time");
    // Each pipeline says how it waited and what it cost; the real-time pipeline is measured in
    // every wake mode, and set against the transport's floor.
    for part in ["pipeline", "pipeline_max_speed"] {
        assert_eq!(report[part]["wake_mode"], "predictive", "{part}: the default wake mode");
        for process in ["producer", "estimator", "alarm"] {
            let cpu = report[part]["cpu_percent"][process].as_f64().unwrap_or(-1.0);
            assert!((0.0..=200.0).contains(&cpu), "{part}: {process} CPU {cpu}");
        }
    }
    // How far the estimator and the alarm fell behind (inputs per look) is reported beside the
    // latencies.
    for part in ["pipeline", "pipeline_max_speed"] {
        for queue in ["frames_per_look", "estimates_per_look"] {
            let q = &report[part][queue];
            assert!(
                q["count"].as_u64().unwrap_or(0) > 5 && q["max"].as_u64().unwrap_or(0) >= 1,
                "{part}.{queue}: {q}"
            );
        }
    }
    let modes: Vec<&str> = report["pipeline_wake_modes"]
        .as_array()
        .expect("pipeline_wake_modes")
        .iter()
        .map(|m| m["wake_mode"].as_str().expect("wake_mode"))
        .collect();
    assert_eq!(modes, ["event", "predictive", "busy-poll"]);
    for m in report["pipeline_wake_modes"].as_array().expect("modes") {
        let w = &m["estimator_wake"];
        let caught = w["caught_spinning"].as_u64().expect("caught_spinning")
            + w["caught_waking"].as_u64().expect("caught_waking");
        assert!(caught > 5, "{}: {w}", m["wake_mode"]);
        if m["wake_mode"] == "event" {
            assert_eq!(
                w["caught_spinning"].as_u64(),
                Some(0),
                "waking on events never spins: {w}"
            );
        }
        if m["wake_mode"] == "busy-poll" {
            assert_eq!(w["caught_waking"].as_u64(), Some(0), "busy-polling never sleeps: {w}");
            // Spinning costs a core: the figure must show it.
            assert!(m["cpu_percent"]["estimator"].as_f64().unwrap_or(0.0) > 20.0, "{m}");
        }
    }
    let ratio = report["real_time_p50_over_transport_p50"].as_f64().expect("ratio");
    assert!(
        ratio.is_finite() && ratio > 1.0,
        "ratio to the transport's floor {ratio}"
    );
    // At real time the alarm keeps up with every estimate.
    assert_eq!(report["pipeline"]["estimates_lost"].as_u64(), Some(0));
    let csv = std::fs::read_to_string(&csv).expect("csv");
    assert_eq!(csv.lines().count(), 1 + TRANSPORTS.len() * 2 + 2 * HOPS.len(), "{csv}");
    let svg = std::fs::read_to_string(&svg).expect("svg");
    assert!(
        svg.contains("<svg") && svg.contains("iceoryx2-poll"),
        "plot lacks the transports"
    );
    for t in TRANSPORTS {
        assert!(stdout.contains(t), "table lacks {t}: {stdout}");
    }
    // Neither the pipeline's nor the transports' iceoryx2 resources outlive the run.
    let leftovers: Vec<String> = std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&format!("sw-lat{pid}")) || n.starts_with(&format!("sw-latp{pid}")))
        .collect();
    assert!(leftovers.is_empty(), "left behind: {leftovers:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
