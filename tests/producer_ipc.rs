//! The producer over iceoryx2, as separate processes: slow and dead subscribers, record/replay.

mod common;

use std::time::{Duration, Instant};

use common::{Run, config};

const SCENARIO: &str = "scenarios/break-k1y.toml";

#[test]
fn a_stalled_or_dead_subscriber_does_not_stall_a_real_time_producer() {
    let mut run = Run::new("stall_rt");
    // Two recorders: one is frozen (SIGSTOP), the other killed (SIGKILL) early on.
    let frozen = run.spawn(
        "frozen",
        "springwatch",
        &["record", "--out", run.path("frozen.csv").to_str().expect("path")],
    );
    let killed = run.spawn(
        "killed",
        "springwatch",
        &["record", "--out", run.path("killed.csv").to_str().expect("path")],
    );
    std::thread::sleep(Duration::from_millis(500));
    run.signal(frozen, libc::SIGSTOP);
    // 68 s of plant time at 20× real time: 3.4 s of wall time when nothing holds it up.
    let start = Instant::now();
    let producer = run.spawn(
        "producer",
        "springwatch-producer",
        &["--scenario", config(SCENARIO).to_str().expect("path"), "--speed", "20"],
    );
    std::thread::sleep(Duration::from_millis(800));
    run.signal(killed, libc::SIGKILL);
    let st = run.wait(producer, Duration::from_secs(30));
    let wall = start.elapsed();
    assert!(st.success(), "producer failed: {}", run.stderr("producer"));
    let j = run.json("producer");
    assert_eq!(j["frames"], 2720);
    // Paced to 20×: it took about 3.4 s (not held up by the frozen buffer or the dead node).
    assert!(wall < Duration::from_secs(10), "producer took {wall:?}");
    // The frozen subscriber's buffer filled: those frames were dropped for it, and counted.
    assert!(j["dropped"].as_u64().expect("dropped") > 0, "drops not counted: {j}");
    run.signal(frozen, libc::SIGCONT);
    run.finish();
}

#[test]
fn a_stalled_subscriber_does_not_stall_a_max_speed_producer() {
    let mut run = Run::new("stall_max");
    let frozen = run.spawn(
        "frozen",
        "springwatch",
        &["record", "--out", run.path("frozen.csv").to_str().expect("path")],
    );
    std::thread::sleep(Duration::from_millis(500));
    run.signal(frozen, libc::SIGSTOP);
    let start = Instant::now();
    let producer = run.spawn(
        "producer",
        "springwatch-producer",
        &["--scenario", config(SCENARIO).to_str().expect("path"), "--max-speed"],
    );
    let st = run.wait(producer, Duration::from_secs(60));
    assert!(st.success(), "producer failed: {}", run.stderr("producer"));
    let j = run.json("producer");
    assert_eq!(j["frames"], 2720);
    assert!(j["dropped"].as_u64().expect("dropped") > 0, "drops not counted: {j}");
    assert!(start.elapsed() < Duration::from_secs(30), "took {:?}", start.elapsed());
    run.signal(frozen, libc::SIGCONT);
    run.finish();
}

#[test]
fn replayed_frames_are_identical_to_the_recorded_ones() {
    let mut run = Run::new("replay");
    let first = run.path("first.csv");
    let second = run.path("second.csv");
    let rec = run.spawn(
        "rec1",
        "springwatch",
        &["record", "--out", first.to_str().expect("path")],
    );
    let producer = run.spawn(
        "producer",
        "springwatch-producer",
        &[
            "--scenario",
            config("scenarios/sensor-dropout-1z.toml").to_str().expect("path"),
            "--max-speed",
            "--wait-for-subscriber-s",
            "10",
        ],
    );
    assert!(run.wait(producer, Duration::from_secs(60)).success());
    assert!(
        run.wait(rec, Duration::from_secs(30)).success(),
        "{}",
        run.stderr("rec1")
    );
    assert_eq!(run.json("rec1")["lost"], 0);
    let rec2 = run.spawn(
        "rec2",
        "springwatch",
        &["record", "--out", second.to_str().expect("path")],
    );
    let replay = run.spawn(
        "replay",
        "springwatch-producer",
        &[
            "--replay",
            first.to_str().expect("path"),
            "--max-speed",
            "--wait-for-subscriber-s",
            "10",
        ],
    );
    assert!(
        run.wait(replay, Duration::from_secs(60)).success(),
        "{}",
        run.stderr("replay")
    );
    assert!(run.wait(rec2, Duration::from_secs(30)).success());
    let a = std::fs::read(&first).expect("first");
    let b = std::fs::read(&second).expect("second");
    assert!(a.len() > 1_000_000);
    assert!(a == b, "the replayed stream differs from the recorded one");
    run.finish();
}

#[test]
fn sigterm_stops_a_producer_cleanly_with_its_summary() {
    let mut run = Run::new("prod_term");
    let producer = run.spawn(
        "producer",
        "springwatch-producer",
        &[
            "--scenario",
            config("scenarios/healthy.toml").to_str().expect("path"),
            "--speed",
            "1",
        ],
    );
    std::thread::sleep(Duration::from_secs(2));
    let asked = Instant::now();
    run.signal(producer, libc::SIGTERM);
    let st = run.wait(producer, Duration::from_secs(10));
    assert!(st.success(), "producer on SIGTERM: {st:?}: {}", run.stderr("producer"));
    assert!(asked.elapsed() < Duration::from_secs(2), "took {:?}", asked.elapsed());
    // Its summary: the frames it published before it was asked to stop (about 2 s of them).
    let j = run.json("producer");
    let frames = j["frames"].as_u64().expect("frames");
    assert!((40..=160).contains(&frames), "{j}");
    run.finish();
}
