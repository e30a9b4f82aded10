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
        // … and once forward: 1000 frames that never came.
        if k == 380 {
            seq += 1000;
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
    assert_eq!(
        j["frames_invalid_by_reason"],
        serde_json::json!({"version": 50, "length": 50, "sample_rate": 50, "time": 50}),
        "{j}"
    );
    assert_eq!(j["frames"], 200, "{j}");
    assert_eq!(j["seq_backward"], 1, "{j}");
    assert!(
        j["frames_lost"].as_u64().is_some_and(|n| n >= 1000),
        "a jump forward is lost frames: {j}"
    );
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

/// A hostile publisher on the estimate service: estimates of another version claiming a 50 %
/// loss, estimates whose time is not a number, and estimates of this version whose values are
/// not numbers. The alarm process refuses the first two kinds (counted in its summary), takes
/// the third as no evidence, and raises no spring alarm on any of them.
#[test]
fn forged_estimates_raise_no_spring_alarm_and_are_counted() {
    use springwatch_wire::estimate::{STIFFNESS_ESTIMATE_VERSION, StiffnessEstimate, phase};
    use springwatch_wire::status::{STREAM_STATUS_VERSION, StreamStatus};
    let mut run = Run::new("hostileestimates");
    let journal = run.path("alarms.jsonl");
    let alarm = run.spawn(
        "alarm",
        "springwatch-alarm",
        &["--journal", journal.to_str().expect("path")],
    );
    // The forger poses as the estimator: its node has the estimator's name, and it sends a
    // healthy heartbeat, so that only the estimates themselves can give it away.
    let node = run
        .settings
        .node(&ipc::node_names::of_screen(ipc::node_names::ESTIMATOR, "slk3661w"))
        .expect("node");
    let names = ServiceNames::new("slk3661w");
    let status_svc = ipc::pubsub::<StreamStatus>(&node, &names.status().expect("name")).expect("service");
    let status_pub = ipc::publisher(&status_svc, Delivery::RealTime).expect("publisher");
    let svc = ipc::pubsub::<StiffnessEstimate>(&node, &names.estimates().expect("name")).expect("service");
    let publisher = ipc::publisher(&svc, Delivery::Backpressure(Duration::from_millis(500))).expect("publisher");
    let start = Instant::now();
    while svc.dynamic_config().number_of_subscribers() == 0 {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the alarm process never subscribed"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut e = StiffnessEstimate::zeroed();
    e.phase = phase::STEADY;
    e.n_groups = 8;
    for (i, s) in e.springs.iter_mut().enumerate() {
        s.nominal = 1.0e6;
        s.value = 0.5e6;
        s.sigma = 1.0e3;
        s.flags = springwatch_wire::estimate::param_flags::IDENTIFIABLE;
        s.group = (i % 8) as u32;
    }
    for (k, g) in e.groups.iter_mut().enumerate().take(8) {
        g.nominal = 2.0e6;
        g.value = 1.0e6;
        g.sigma = 1.0e3;
        g.flags = springwatch_wire::estimate::param_flags::IDENTIFIABLE;
        e.group_members[k] = 0b1 << k;
    }
    for k in 0..90u64 {
        let mut forged = e;
        forged.seq = k;
        forged.t_s = 20.0 + k as f64 * 0.1;
        match k / 30 {
            0 => forged.version = 99,
            1 => forged.t_s = f64::NAN,
            _ => {
                forged.version = STIFFNESS_ESTIMATE_VERSION;
                for s in forged.springs.iter_mut().chain(forged.groups.iter_mut()) {
                    s.value = f64::NAN;
                    s.sigma = f64::INFINITY;
                }
            }
        }
        let status = StreamStatus {
            version: STREAM_STATUS_VERSION,
            seq: k,
            frames_received: 100 + k,
            last_frame_seq: 100 + k,
            last_frame_age_ns: 1_000_000,
            stream_time_s: 20.0 + k as f64 * 0.1,
            producer_connected: 1,
            phase: phase::STEADY,
            ..Default::default()
        };
        status_pub.send_copy(status).iox("send").expect("send");
        publisher.send_copy(forged).iox("send").expect("send");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    drop((publisher, svc, status_pub, status_svc, node));
    run.signal(alarm, libc::SIGTERM);
    assert!(
        run.wait(alarm, Duration::from_secs(10)).success(),
        "{}",
        run.stderr("alarm")
    );
    let summary = run.json("alarm");
    assert_eq!(summary["estimates"], 90, "{summary}");
    assert_eq!(summary["refused_estimates"], 60, "{summary}");
    let text = std::fs::read_to_string(&journal).expect("journal");
    let spring_events: Vec<&str> = text.lines().filter(|l| l.contains("\"kind\":\"spring\"")).collect();
    assert!(spring_events.is_empty(), "{spring_events:#?}");
    run.finish();
}
