//! A hostile publisher on the frame service (issue 14): frames of another layout version, a
//! length or sample rate out of range, a time that is not a number, sequence numbers that jump
//! back. The estimator process refuses, counts and logs them, and uses only the good ones (a
//! refused frame does not refresh the stream's last-frame time either: `process.rs`);
//! `springwatch record` refuses the same frames instead of writing them.

mod common;

use std::time::{Duration, Instant};

use common::Run;
use iceoryx2::service::port_factory::PortFactory;
use springwatch_wire::frame::{SENSOR_FRAME_VERSION, SensorFrame, frame_flags};
use springwatch_wire::ipc::{self, Delivery, IoxResultExt, ServiceNames};

const RATE_HZ: f64 = 10_240.0;
const LEN: u32 = 256;

/// How each frame is spoiled.
#[derive(Clone, Copy)]
enum Spoil {
    None,
    Version,
    Length,
    Rate,
    Time,
}

#[test]
fn refused_frames_are_counted_logged_and_not_used() {
    let mut run = Run::new("hostileframes");
    let est = run.spawn("estimator", "springwatch-estimator", &["--exit-on-end"]);
    // springwatch record taps the same stream: it must not write what the estimator refuses.
    let recording = run.path("tap.csv");
    let rec = run.spawn(
        "record",
        "springwatch",
        &["record", "--out", recording.to_str().expect("path")],
    );
    let node = run.settings.node("springwatch-hostile-test").expect("node");
    let names = ServiceNames::new("slk3661w");
    let svc = ipc::pubsub::<SensorFrame>(&node, &names.frames().expect("name")).expect("service");
    let publisher = ipc::publisher(&svc, Delivery::Backpressure(Duration::from_millis(500))).expect("publisher");
    let ready = ipc::event(&node, &names.frames_ready().expect("name")).expect("event");
    let notifier = springwatch_wire::ports::notifier(&ready, "notifier").expect("notifier");
    let start = Instant::now();
    while svc.dynamic_config().number_of_subscribers() < 2 {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the estimator never subscribed"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let dt = LEN as f64 / RATE_HZ;
    let mut plan: Vec<(u64, f64, Spoil, u32)> = Vec::new();
    let mut seq = 0u64;
    for k in 0..400u64 {
        let spoil = match k {
            100..=149 => Spoil::Version,
            150..=199 => Spoil::Length,
            200..=249 => Spoil::Rate,
            250..=299 => Spoil::Time,
            _ => Spoil::None,
        };
        plan.push((seq, k as f64 * dt, spoil, 0));
        seq += 1;
        // A replayed stream: the sequence number goes back once.
        if k == 350 {
            seq = 10;
        }
    }
    let last = plan.len() - 1;
    plan[last].3 = frame_flags::END_OF_STREAM;
    for (seq, t0, spoil, flags) in plan {
        let sample = publisher.loan_uninit().iox("loan").expect("loan");
        let mut sample = sample.write_payload(*zeroed());
        let f = sample.payload_mut();
        f.version = SENSOR_FRAME_VERSION;
        f.frame_len = LEN;
        f.sample_rate_hz = RATE_HZ;
        f.seq = seq;
        f.t0_s = t0;
        f.flags = flags;
        match spoil {
            Spoil::None => {}
            Spoil::Version => f.version = 99,
            Spoil::Length => f.frame_len = u32::MAX,
            Spoil::Rate => f.sample_rate_hz = 1e-300,
            Spoil::Time => f.t0_s = f64::NAN,
        }
        sample.send().iox("send").expect("send");
        let _ = notifier.notify();
        std::thread::sleep(Duration::from_micros(500));
    }
    // Our own ports go before the check that nothing is left behind.
    drop((notifier, ready, publisher, svc, node));
    let st = run.wait(est, Duration::from_secs(30));
    assert!(st.success(), "estimator failed: {}", run.stderr("estimator"));
    let j = run.json("estimator");
    assert_eq!(j["frames_invalid"], 200, "{j}");
    assert_eq!(j["frames"], 200, "{j}");
    assert_eq!(j["seq_backward"], 1, "{j}");
    let log = run.stderr("estimator");
    assert!(log.contains("frame refused"), "refused frames are logged: {log}");
    assert!(
        run.wait(rec, Duration::from_secs(30)).success(),
        "{}",
        run.stderr("record")
    );
    let r = run.json("record");
    assert_eq!(
        (r["frames"].as_u64(), r["refused"].as_u64()),
        (Some(200), Some(200)),
        "{r}"
    );
    assert!(run.stderr("record").contains("refused, not recorded"));
    run.finish();
}

fn zeroed() -> Box<SensorFrame> {
    SensorFrame::boxed_zeroed()
}
