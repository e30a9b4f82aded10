//! Hot paths allocate nothing: the producer's per-frame path (simulate, loan, send, notify), the
//! estimator core's per-frame step, and the alarm core's per-estimate decision, after warm-up. A counting global allocator counts the
//! allocations made by the calling thread.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use springwatch_estimator::{EstimatorConfig, EstimatorCore};
use springwatch_model::ScreenParams;
use springwatch_producer::{PlantSim, Scenario};
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::StiffnessEstimate;
use springwatch_wire::ipc::{self, Delivery, IpcSettings, ServiceNames};

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(|c| c.get())
}

/// Breaks, load steps, a sensor fault, a run-up: every branch of the per-frame paths.
const BUSY: &str = r#"
seed = 9
frame_len = 256
[[phase]]
kind = "run-up"
duration_s = 8.0
[[phase]]
kind = "steady"
duration_s = 52.0
[[spring_change]]
spring = "k1y"
at_s = 20.0
factor = 0.85
[[spring_change]]
spring = "k3y"
at_s = 30.0
factor = 0.9
ramp_s = 10.0
[[load_change]]
at_s = 25.0
delta_kg = 800.0
[[sensors.fault]]
channel = "2y"
at_s = 45.0
kind = "gain"
value = 1.03
"#;

/// Per frame: our code (simulate into the loaned frame, send, notify, receive) allocates
/// nothing. iceoryx2 0.10's `loan_uninit` itself allocates one small reference-counted state per
/// loaned sample (port/details/chunk_mut_shared_state.rs, `ChunkMutSharedState::new`); that one
/// is counted separately and must stay exactly one.
#[test]
fn the_producer_frame_path_allocates_nothing_but_iceoryx2s_loan() {
    let screen = ScreenParams::slk3661w();
    let scenario = Scenario::from_toml_str(BUSY, "busy").expect("scenario");
    let mut sim = PlantSim::new(&screen, &scenario).expect("sim");
    let settings = IpcSettings::new(&format!("alloc{}", std::process::id())).expect("prefix");
    let names = ServiceNames::new(&screen.name);
    let node = settings.node("alloc-test").expect("node");
    let svc = ipc::pubsub::<SensorFrame>(&node, &names.frames().expect("name")).expect("service");
    let publisher = ipc::publisher(&svc, Delivery::RealTime).expect("publisher");
    let sub = svc.subscriber_builder().create().expect("subscriber");
    let ev = ipc::event(&node, &names.frames_ready().expect("name")).expect("event");
    let notifier = ev.notifier_builder().create().expect("notifier");
    // (more frames, allocations in iceoryx2's loan, allocations everywhere else)
    let mut step = || -> (bool, u64, u64) {
        let a0 = allocs();
        let mut s = publisher.loan_uninit().expect("loan");
        let a1 = allocs();
        let ptr: *mut SensorFrame = s.payload_mut().as_mut_ptr();
        // SAFETY: valid, aligned loan; all-plain-number payload.
        unsafe { SensorFrame::init_zeroed(ptr) };
        // SAFETY: just initialised.
        let mut s = unsafe { s.assume_init() };
        let more = sim.fill_frame(s.payload_mut()).expect("step").is_some();
        s.payload_mut().publish_ns = springwatch_wire::clock::monotonic_ns();
        s.send().expect("send");
        let _ = notifier.notify();
        while let Ok(Some(_)) = sub.receive() {}
        (more, a1 - a0, allocs() - a1)
    };
    for _ in 0..200 {
        step();
    }
    let (mut ours, mut loans, mut frames) = (0, 0, 0);
    loop {
        let (more, l, o) = step();
        loans += l;
        ours += o;
        frames += 1;
        if !more || frames > 2000 {
            break;
        }
    }
    assert!(frames > 1000);
    assert_eq!(ours, 0, "{ours} allocations in {frames} frames outside iceoryx2's loan");
    assert!(
        loans <= frames,
        "iceoryx2's loan allocated {loans} times in {frames} frames"
    );
    drop((sub, publisher, notifier, ev, svc, node));
    let _ = ipc::remove_run_resources(&settings);
}

#[test]
fn the_estimator_core_step_allocates_nothing() {
    let screen = ScreenParams::slk3661w();
    let scenario = Scenario::from_toml_str(BUSY, "busy").expect("scenario");
    let mut sim = PlantSim::new(&screen, &scenario).expect("sim");
    // Short modal windows, so that windows go to the modal worker and come back (and wait for
    // it: at this speed it is late) inside the counted frames.
    let mut cfg = EstimatorConfig::default();
    cfg.modal.window_s = 20.0;
    cfg.modal.hop_s = 4.0;
    cfg.modal.settle_s = 2.0;
    let mut core = EstimatorCore::new(&screen, cfg).expect("core");
    let mut frame = SensorFrame::boxed_zeroed();
    let mut out = StiffnessEstimate::zeroed();
    let mut frames = 0u64;
    let mut published = 0u64;
    let mut total = 0u64;
    while sim.fill_frame(&mut frame).expect("step").is_some() {
        let before = allocs();
        published += core.step(&frame, &mut out) as u64;
        if frames >= 100 {
            total += allocs() - before;
        }
        frames += 1;
    }
    assert!(
        published > 100 && core.last_change().is_some(),
        "the busy scenario exercised publishing and changes"
    );
    assert!(
        out.modes.iter().any(|m| m.identified()),
        "modal windows were identified and published: {:?}",
        out.modes
    );
    assert_eq!(total, 0, "{total} allocations in {frames} frames");
}

/// Per estimate, the alarm decision allocates nothing unless it changes an alarm's state (a
/// transition is a journalled record with its strings: rare, and fsynced anyway).
#[test]
fn the_alarm_decision_per_estimate_allocates_nothing() {
    use springwatch_alarm::{AlarmConfig, AlarmCore, Now};
    let screen = ScreenParams::slk3661w();
    let scenario = Scenario::from_toml_str(BUSY, "busy").expect("scenario");
    let mut sim = PlantSim::new(&screen, &scenario).expect("sim");
    let mut core = EstimatorCore::new(&screen, EstimatorConfig::default()).expect("core");
    let mut alarm = AlarmCore::new(&screen, AlarmConfig::default());
    let mut frame = SensorFrame::boxed_zeroed();
    let mut out = StiffnessEstimate::zeroed();
    let (mut decisions, mut quiet, mut total) = (0u64, 0u64, 0u64);
    while sim.fill_frame(&mut frame).expect("step").is_some() {
        if !core.step(&frame, &mut out) {
            continue;
        }
        let now = Now {
            stream_s: out.t_s,
            unix_ms: 1_800_000_000_000 + (out.t_s * 1000.0) as u64,
            mono_s: out.t_s,
        };
        let before = allocs();
        alarm.on_estimate(&out, now);
        alarm.tick(now);
        let used = allocs() - before;
        let changed = alarm.take_transitions().count() > 0;
        decisions += 1;
        if decisions > 5 && !changed {
            quiet += 1;
            total += used;
        }
    }
    assert!(quiet > 50, "only {quiet} decisions without a transition");
    assert_eq!(
        total, 0,
        "{total} allocations in {quiet} decisions without a state change"
    );
}

#[test]
fn a_newmark_step_allocates_nothing() {
    use springwatch_model::{Newmark, ScreenModel, StiffnessModel, system_of};
    let model = ScreenModel::new(&ScreenParams::slk3661w());
    let system = system_of(
        &model,
        StiffnessModel::default(),
        &model.nominal_stiffness_n_per_m,
        model.mass_kg,
    );
    let force = |k: u64| model.force_shape * (1.8e6 * (k as f64 * 93.12 / 10240.0).sin());
    let mut nm = Newmark::new(system, 1.0 / 10240.0, &force(0)).expect("newmark");
    for k in 1..100 {
        nm.step(&force(k));
    }
    let before = allocs();
    for k in 100..100_000 {
        nm.step(&force(k));
    }
    assert_eq!(allocs() - before, 0, "allocations in 99 900 Newmark steps");
}
