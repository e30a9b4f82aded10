//! Frames no honest producer sends (issue 14): a clock that jumps, a rate that would make one
//! frame span years, a sequence number at its limit. Each is answered in bounded time, and the
//! estimator goes on publishing afterwards.

use std::sync::mpsc;
use std::time::Duration;

use springwatch_estimator::{EstimatorConfig, EstimatorCore};
use springwatch_model::ScreenParams;
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::{StiffnessEstimate, health};

const RATE_HZ: f64 = 10_240.0;
const LEN: u32 = 256;

fn frame(seq: u64, t0_s: f64) -> Box<SensorFrame> {
    let mut f = SensorFrame::boxed_zeroed();
    f.frame_len = LEN;
    f.sample_rate_hz = RATE_HZ;
    f.seq = seq;
    f.t0_s = t0_s;
    f
}

/// Runs `frames` through a fresh core on another thread; the health bits of every estimate
/// published, or None if it did not finish within a minute (a hang).
fn run(frames: Vec<Box<SensorFrame>>) -> Option<Vec<(f64, u32)>> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut core = EstimatorCore::new(&ScreenParams::slk3661w(), EstimatorConfig::default()).expect("core");
        let mut out = StiffnessEstimate::zeroed();
        let mut published = Vec::new();
        for f in &frames {
            if core.step(f, &mut out) {
                published.push((out.t_s, out.health));
            }
        }
        let _ = tx.send(published);
    });
    rx.recv_timeout(Duration::from_secs(60)).ok()
}

fn stream(from_seq: u64, from_s: f64, n: u64) -> Vec<Box<SensorFrame>> {
    let dt = LEN as f64 / RATE_HZ;
    (0..n).map(|k| frame(from_seq + k, from_s + k as f64 * dt)).collect()
}

#[test]
fn a_clock_jump_far_ahead_resynchronises_instead_of_catching_up() {
    let mut frames = stream(0, 0.0, 200);
    frames.extend(stream(200, 1e12, 200));
    let published = run(frames).expect("the estimator hung on a time jump");
    let after: Vec<_> = published.iter().filter(|(t, _)| *t >= 1e12).collect();
    assert!(after.len() >= 5, "publishing resumed after the jump: {after:?}");
    assert!(after[0].1 & health::FRAME_GAP != 0, "the jump is reported as a gap");
    assert!(after.len() < 50, "no catch-up burst: {}", after.len());
}

#[test]
fn a_clock_jump_backwards_resynchronises() {
    let mut frames = stream(0, 100.0, 200);
    frames.extend(stream(200, 0.0, 200));
    let published = run(frames).expect("hang");
    let after: Vec<_> = published.iter().filter(|(t, _)| *t < 50.0).collect();
    assert!(after.len() >= 5, "publishing resumed after the jump back: {after:?}");
    assert!(after[0].1 & health::FRAME_GAP != 0);
}

#[test]
fn a_tiny_sample_rate_is_refused_without_stalling() {
    let mut frames = stream(0, 0.0, 100);
    let mut bad = frame(100, 100.0 * LEN as f64 / RATE_HZ);
    bad.sample_rate_hz = 1e-300;
    frames.push(bad);
    frames.extend(stream(101, 101.0 * LEN as f64 / RATE_HZ, 100));
    let published = run(frames).expect("hang");
    assert!(
        published.iter().any(|(_, h)| h & health::BAD_FRAME != 0),
        "the bad frame is reported: {published:?}"
    );
}

#[test]
fn a_sequence_number_at_its_limit_wraps_without_a_panic() {
    let mut frames = stream(u64::MAX - 50, 0.0, 51);
    frames.extend(stream(0, 51.0 * LEN as f64 / RATE_HZ, 100));
    assert!(run(frames).is_some_and(|p| !p.is_empty()));
}
