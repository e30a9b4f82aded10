//! Every state transition of the alarm core, the health alarms, and the journal round trip.

use springwatch_alarm::core::Command;
use springwatch_alarm::{AlarmConfig, AlarmCore, Now, Transition};
use springwatch_model::ScreenParams;
use springwatch_wire::alarm::{AlarmKind, AlarmState, OperatorAction, state};
use springwatch_wire::estimate::{ParamEstimate, StiffnessEstimate, channel_fault, health, param_flags, phase};
use springwatch_wire::status::{STREAM_STATUS_VERSION, StreamStatus};

const K: [usize; 4] = [1, 4, 7, 10];

/// An estimate with the four k_iy groups at the given losses and σ (relative).
fn estimate(t: f64, losses: [f64; 4], sigma: f64) -> StiffnessEstimate {
    let mut e = StiffnessEstimate::zeroed();
    e.t_s = t;
    e.phase = phase::STEADY;
    e.n_groups = 4;
    for (g, &j) in K.iter().enumerate() {
        let nominal = 1.0e6;
        e.groups[g] = ParamEstimate {
            value: nominal * (1.0 - losses[g]),
            sigma: nominal * sigma,
            nominal,
            flags: param_flags::IDENTIFIABLE,
            group: g as u32,
            ..Default::default()
        };
        e.group_members[g] = 1 << j;
        e.springs[j] = e.groups[g];
    }
    e.mass_kg.value = 18900.0;
    e
}

fn now(t: f64) -> Now {
    Now {
        stream_s: t,
        unix_ms: 1_800_000_000_000 + (t * 1000.0) as u64,
        mono_s: t,
    }
}

fn core() -> AlarmCore {
    AlarmCore::new(&ScreenParams::slk3661w(), AlarmConfig::default())
}

/// Feeds k1y = `loss` from t0 to t1 every 0.5 s; returns the transitions.
fn feed(c: &mut AlarmCore, t0: f64, t1: f64, loss: f64, sigma: f64) -> Vec<Transition> {
    let mut t = t0;
    let mut out = Vec::new();
    while t <= t1 + 1e-9 {
        c.on_estimate(&estimate(t, [loss, 0.0, 0.0, 0.0], sigma), now(t));
        out.extend(c.take_transitions());
        t += 0.5;
    }
    out
}

fn view(c: &AlarmCore, source: &str) -> springwatch_alarm::AlarmView {
    c.snapshot().into_iter().find(|v| v.source == source).expect("source")
}

fn cmd(c: &mut AlarmCore, a: OperatorAction, source: &str, t: f64) -> Result<AlarmState, String> {
    c.command(
        &Command {
            action: a,
            source: source.into(),
            operator: "tester".into(),
            duration_s: 3600.0,
        },
        now(t),
    )
}

#[test]
fn normal_to_unacknowledged_after_the_on_delay_then_acknowledged_then_normal() {
    let mut c = core();
    feed(&mut c, 0.0, 10.0, 0.0, 0.001);
    // 15 % loss, σ 0.5 %: bound 14 % crosses the warning limit at 10.5 s.
    let tr = feed(&mut c, 10.5, 11.5, 0.15, 0.005);
    assert!(tr.is_empty(), "raised before the 2 s on-delay: {tr:?}");
    let tr = feed(&mut c, 12.0, 13.0, 0.15, 0.005);
    assert_eq!(tr.len(), 1);
    let t = &tr[0];
    assert_eq!(
        (t.source.as_str(), t.state.as_str(), t.priority.as_str()),
        ("k1y", "unacknowledged", "warning")
    );
    assert_eq!(t.previous_state, "normal");
    assert!((t.loss - 0.15).abs() < 1e-9 && (t.loss_sigma - 0.005).abs() < 1e-9 && (t.loss_bound - 0.14).abs() < 1e-9);
    assert_eq!(
        t.first_crossed_s, 10.5,
        "first crossing is when the bound crossed, not when annunciated"
    );
    assert_eq!(
        cmd(&mut c, OperatorAction::Ack, "k1y", 14.0),
        Ok(AlarmState::Acknowledged)
    );
    let ack = c.take_transitions().next().expect("ack event");
    assert_eq!((ack.action.as_str(), ack.operator.as_str()), ("ack", "tester"));
    // Back to healthy: normal only after the 10 s off-delay.
    let tr = feed(&mut c, 14.5, 24.0, 0.0, 0.001);
    assert!(tr.is_empty(), "cleared before the off-delay: {tr:?}");
    let tr = feed(&mut c, 24.5, 26.0, 0.0, 0.001);
    assert_eq!(tr.len(), 1);
    assert_eq!(
        (tr[0].state.as_str(), tr[0].previous_state.as_str()),
        ("normal", "acknowledged")
    );
}

#[test]
fn returned_to_normal_unacknowledged_then_ack_or_reactivation() {
    let mut c = core();
    feed(&mut c, 0.0, 5.0, 0.15, 0.005);
    assert_eq!(view(&c, "k1y").state, "unacknowledged");
    let tr = feed(&mut c, 5.5, 16.0, 0.0, 0.001);
    assert_eq!(tr.last().expect("clear").state, "returned-to-normal-unacknowledged");
    // It comes back before anybody acknowledged: unacknowledged again.
    let tr = feed(&mut c, 16.5, 19.0, 0.15, 0.005);
    assert_eq!(tr.last().expect("raise").state, "unacknowledged");
    feed(&mut c, 19.5, 31.0, 0.0, 0.001);
    assert_eq!(view(&c, "k1y").state, "returned-to-normal-unacknowledged");
    assert_eq!(cmd(&mut c, OperatorAction::Ack, "k1y", 31.5), Ok(AlarmState::Normal));
}

#[test]
fn priorities_follow_the_bound_and_an_escalation_needs_a_new_acknowledgement() {
    let mut c = core();
    feed(&mut c, 0.0, 3.0, 0.15, 0.005);
    cmd(&mut c, OperatorAction::Ack, "k1y", 3.2).expect("ack");
    let tr = feed(&mut c, 3.5, 6.0, 0.25, 0.005);
    let last = tr.last().expect("escalation");
    assert_eq!(
        (last.priority.as_str(), last.state.as_str()),
        ("alarm", "unacknowledged")
    );
    let tr = feed(&mut c, 6.5, 9.0, 0.40, 0.005);
    assert_eq!(tr.last().expect("critical").priority, "critical");
    cmd(&mut c, OperatorAction::Ack, "k1y", 9.2).expect("ack");
    // Down a level (after the off-delay): still active, still acknowledged.
    let tr = feed(&mut c, 9.5, 21.0, 0.25, 0.005);
    let last = tr.last().expect("de-escalation");
    assert_eq!((last.priority.as_str(), last.state.as_str()), ("alarm", "acknowledged"));
}

#[test]
fn the_confidence_bound_not_the_point_estimate_decides() {
    let mut c = core();
    let warning = AlarmConfig::default().warning_loss;
    // 2 points above the warning limit with σ 2 %: bound 2 points below it: no alarm.
    assert!(feed(&mut c, 0.0, 30.0, warning + 0.02, 0.02).is_empty());
    // The same loss with σ 0.5 %: bound 1 point above it: warning.
    let tr = feed(&mut c, 30.5, 33.0, warning + 0.02, 0.005);
    assert_eq!(tr.last().expect("raise").priority, "warning");
}

#[test]
fn a_deadband_holds_a_level_against_small_dips() {
    let mut c = core();
    let AlarmConfig {
        warning_loss, deadband, ..
    } = AlarmConfig::default();
    feed(&mut c, 0.0, 3.0, warning_loss + 0.01, 0.0);
    assert!(view(&c, "k1y").active);
    // The bound dips 1.5 points below the limit, inside the 2-point deadband: stays up however long.
    assert!(feed(&mut c, 3.5, 60.0, warning_loss - 0.015, 0.0).is_empty());
    // Below the deadband for the off-delay: clears.
    assert!(!feed(&mut c, 60.5, 75.0, warning_loss - deadband - 0.01, 0.0).is_empty());
    assert!(!view(&c, "k1y").active);
}

#[test]
fn shelving_hides_an_alarm_until_it_expires_or_is_unshelved() {
    let mut c = core();
    feed(&mut c, 0.0, 3.0, 0.15, 0.005);
    assert_eq!(cmd(&mut c, OperatorAction::Shelve, "k1y", 3.5), Ok(AlarmState::Shelved));
    let t = c.take_transitions().next().expect("shelve event");
    assert_eq!(t.shelved_until_unix_ms, now(3.5).unix_ms + 3_600_000);
    // While shelved it clears and comes back: no annunciation.
    let tr = feed(&mut c, 4.0, 40.0, 0.15, 0.005);
    assert!(tr.iter().all(|t| t.state == "shelved"), "{tr:?}");
    // The shelf runs out: the still-active alarm is annunciated again.
    let mut late = now(40.0);
    late.unix_ms += 3_600_000;
    c.tick(late);
    let t = c.take_transitions().next().expect("expiry");
    assert_eq!(
        (t.action.as_str(), t.state.as_str()),
        ("shelve-expired", "unacknowledged")
    );
    assert_eq!(
        cmd(&mut c, OperatorAction::Shelve, "k1y", 41.0),
        Ok(AlarmState::Shelved)
    );
    assert_eq!(
        cmd(&mut c, OperatorAction::Unshelve, "k1y", 42.0),
        Ok(AlarmState::Unacknowledged)
    );
    assert!(cmd(&mut c, OperatorAction::Unshelve, "k1y", 43.0).is_err());
}

#[test]
fn spring_alarms_are_suppressed_by_design_outside_steady_operation() {
    let mut c = core();
    feed(&mut c, 0.0, 3.0, 0.15, 0.005);
    let mut e = estimate(3.5, [0.15, 0.0, 0.0, 0.0], 0.005);
    e.phase = phase::COAST_DOWN;
    c.on_estimate(&e, now(3.5));
    let tr: Vec<Transition> = c.take_transitions().collect();
    assert_eq!(tr.len(), 1, "{tr:?}");
    assert_eq!(
        (tr[0].source.as_str(), tr[0].state.as_str(), tr[0].action.as_str()),
        ("k1y", "suppressed", "suppress")
    );
    // A big loss during a run-up raises nothing.
    for t in [4.0, 5.0, 6.0, 7.0, 8.0] {
        let mut e = estimate(t, [0.15, 0.5, 0.0, 0.0], 0.005);
        e.phase = phase::RUN_UP;
        c.on_estimate(&e, now(t));
    }
    assert!(c.take_transitions().next().is_none());
    feed(&mut c, 9.0, 9.0, 0.15, 0.005);
    let back: Vec<Transition> = c.take_transitions().collect();
    assert!(back.is_empty() || back[0].state == "unacknowledged");
    assert_eq!(view(&c, "k1y").state, "unacknowledged");
}

#[test]
fn out_of_service_and_back() {
    let mut c = core();
    assert_eq!(
        cmd(&mut c, OperatorAction::OutOfService, "k3y", 0.0),
        Ok(AlarmState::OutOfService)
    );
    assert_eq!(c.take_transitions().next().expect("event").state, "out-of-service");
    assert_eq!(
        cmd(&mut c, OperatorAction::InService, "k3y", 1.0),
        Ok(AlarmState::Normal)
    );
    assert!(cmd(&mut c, OperatorAction::InService, "k3y", 2.0).is_err());
}

#[test]
fn operator_mistakes_are_refused_with_a_reason() {
    let mut c = core();
    feed(&mut c, 0.0, 0.0, 0.0, 0.001);
    let e = cmd(&mut c, OperatorAction::Ack, "k9y", 1.0).expect_err("unknown");
    assert!(e.contains("k9y") && e.contains("k1y"), "{e}");
    assert!(
        cmd(&mut c, OperatorAction::Ack, "k1y", 1.0)
            .expect_err("normal")
            .contains("nothing to acknowledge")
    );
    let bad = Command {
        action: OperatorAction::Shelve,
        source: "k1y".into(),
        operator: "x".into(),
        duration_s: -1.0,
    };
    assert!(c.command(&bad, now(1.0)).is_err());
}

#[test]
fn a_flagged_sensor_is_a_health_alarm_not_a_spring_one() {
    let mut c = core();
    let mut e = estimate(10.0, [0.0; 4], 0.001);
    e.channels[4].fault = channel_fault::INCONSISTENT;
    e.channels[4].since_s = 9.2;
    c.on_estimate(&e, now(10.0));
    let tr: Vec<Transition> = c.take_transitions().collect();
    assert_eq!(tr.len(), 1);
    assert_eq!(
        (tr[0].source.as_str(), tr[0].kind.as_str(), tr[0].priority.as_str()),
        ("sensor:2y", "health", "warning")
    );
    assert_eq!(tr[0].first_crossed_s, 9.2);
}

#[test]
fn bad_data_suppresses_spring_verdicts_instead_of_producing_them() {
    let mut c = core();
    for t in 0..20 {
        let mut e = estimate(t as f64, [0.4, 0.0, 0.0, 0.0], 0.001);
        e.health = health::INSUFFICIENT_CHANNELS;
        c.on_estimate(&e, now(t as f64));
    }
    assert!(c.take_transitions().all(|t| t.kind != "spring"));
}

fn status(stale: bool, lost: u64) -> StreamStatus {
    StreamStatus {
        version: STREAM_STATUS_VERSION,
        health: if stale { health::STREAM_STALE } else { 0 },
        frames_lost: lost,
        producer_connected: 1,
        ..Default::default()
    }
}

/// Healthy statuses and live peers for 6 s (past the start-up grace); returns the time.
fn healthy_start(c: &mut AlarmCore) -> f64 {
    let mut t = 0.0;
    while t < 6.0 {
        c.on_status(&status(false, 0), now(t));
        c.on_liveness(true, true, now(t));
        t += 0.1;
    }
    t
}

#[test]
fn stream_and_process_health_alarms() {
    let mut c = core();
    // Everything fine for 6 s (past the start-up grace).
    healthy_start(&mut c);
    assert!(c.take_transitions().all(|t| t.kind == "notice"));
    // Frames stop: the estimator reports the stream stale; the alarm is immediate.
    c.on_status(&status(true, 0), now(6.1));
    let tr: Vec<Transition> = c.take_transitions().collect();
    assert!(
        tr.iter().any(|t| t.source == "stream" && t.state == "unacknowledged"),
        "{tr:?}"
    );
    // The producer's node is gone: dead once gone for the status deadline (1 s) without the
    // stream having ended.
    c.on_liveness(false, true, now(6.2));
    c.tick(now(6.9));
    assert!(!c.take_transitions().any(|t| t.source == "process:producer"), "not yet");
    c.tick(now(7.25));
    assert!(c.take_transitions().any(|t| t.source == "process:producer"));
    // It comes back: the alarms return to normal after the health off-delay.
    for k in 0..20 {
        let tt = 7.3 + 0.1 * k as f64;
        c.on_status(&status(false, 0), now(tt));
        c.on_liveness(true, true, now(tt));
    }
    let tr: Vec<Transition> = c.take_transitions().collect();
    assert!(
        tr.iter()
            .any(|t| t.source == "stream" && t.state == "returned-to-normal-unacknowledged"),
        "{tr:?}"
    );
    // The estimator falls silent: no status for longer than its deadline.
    c.tick(now(10.5));
    let tr: Vec<Transition> = c.take_transitions().collect();
    assert!(tr.iter().any(|t| t.source == "process:estimator"), "{tr:?}");
    // Lost frames.
    c.on_status(&status(false, 3), now(10.6));
    assert!(c.take_transitions().any(|t| t.source == "frames"));
}

#[test]
fn a_restored_core_resumes_the_exact_states() {
    let mut a = core();
    let mut log = Vec::new();
    log.extend(feed(&mut a, 0.0, 5.0, 0.25, 0.005));
    cmd(&mut a, OperatorAction::Ack, "k1y", 5.2).expect("ack");
    cmd(&mut a, OperatorAction::Shelve, "k3y", 5.3).expect("shelve");
    log.extend(a.take_transitions());
    let mut e = estimate(5.5, [0.25, 0.0, 0.0, 0.0], 0.005);
    e.channels[0].fault = channel_fault::STUCK;
    a.on_estimate(&e, now(5.5));
    log.extend(a.take_transitions());
    let mut b = core();
    b.restore(&log);
    assert_eq!(b.next_seq(), a.next_seq());
    // Before any new data the listing matches; after the next estimate nothing is re-raised.
    let mut va = a.snapshot();
    let mut vb = b.snapshot();
    va.retain(|v| v.state != "normal");
    vb.retain(|v| v.state != "normal");
    va.sort_by(|x, y| x.source.cmp(&y.source));
    vb.sort_by(|x, y| x.source.cmp(&y.source));
    assert_eq!(va, vb);
    b.on_estimate(&e, now(6.0));
    assert!(b.take_transitions().next().is_none(), "restarted core raised again");
    assert_eq!("shelved".parse::<AlarmState>().map(u32::from), Ok(state::SHELVED));
}

#[test]
fn a_flood_of_alarms_raises_a_notice() {
    let mut c = core();
    let mut t = 0.0;
    // Eleven sensor alarms within a minute.
    for k in 0..11 {
        let mut e = estimate(t, [0.0; 4], 0.001);
        e.channels[k % 12].fault = channel_fault::STUCK;
        c.on_estimate(&e, now(t));
        t += 0.5;
        let e = estimate(t, [0.0; 4], 0.001);
        c.on_estimate(&e, now(t));
        t += 2.0;
        c.on_estimate(&estimate(t, [0.0; 4], 0.001), now(t));
    }
    let tr: Vec<Transition> = c.take_transitions().collect();
    assert!(
        tr.iter().any(|t| t.source == "notice:alarm-flood" && t.active),
        "no flood notice: {:?}",
        tr.iter().map(|t| (&t.source, t.active)).collect::<Vec<_>>()
    );
}

#[test]
fn a_group_the_data_do_not_determine_is_not_judged() {
    // k2y's estimate says 50 % lost, but it is not identifiable (commissioned: no reference to
    // judge a change against): no alarm; once identifiable, the same loss is alarmed.
    let mut c = core();
    let mut out = Vec::new();
    for k in 0..40 {
        let t = k as f64 * 0.5;
        let mut e = estimate(t, [0.0, 0.5, 0.0, 0.0], 0.005);
        e.groups[1].flags &= !param_flags::IDENTIFIABLE;
        c.on_estimate(&e, now(t));
        out.extend(c.take_transitions());
    }
    assert!(out.iter().all(|t| t.source != "k2y"), "{out:?}");
    for k in 40..60 {
        let t = k as f64 * 0.5;
        c.on_estimate(&estimate(t, [0.0, 0.5, 0.0, 0.0], 0.005), now(t));
        out.extend(c.take_transitions());
    }
    assert!(out.iter().any(|t| t.source == "k2y" && t.active), "{out:?}");
}

#[test]
fn a_loss_that_is_a_lower_bound_raises_but_never_clears() {
    // k2y sized at a 15 % loss, σ 0.5 %, but a later change of it would go unseen
    // (LOSS_AT_LEAST, not IDENTIFIABLE): raised all the same, and named as a lower bound.
    let at_least = |t: f64, loss: f64| {
        let mut e = estimate(t, [0.0, loss, 0.0, 0.0], 0.005);
        e.groups[1].flags =
            (e.groups[1].flags & !param_flags::IDENTIFIABLE) | param_flags::CHANGE_UNSEEN | param_flags::LOSS_AT_LEAST;
        e
    };
    let mut c = core();
    let mut out = Vec::new();
    let mut t = 0.0;
    while t <= 20.0 {
        c.on_estimate(&at_least(t, 0.15), now(t));
        out.extend(c.take_transitions());
        t += 0.5;
    }
    let raised: Vec<_> = out.iter().filter(|x| x.source == "k2y" && x.active).collect();
    assert_eq!(raised.len(), 1, "{out:?}");
    assert!(raised[0].message.contains("at least"), "{}", raised[0].message);
    // The same bound escalates: 35 % lost reaches the alarm limit.
    while t <= 40.0 {
        c.on_estimate(&at_least(t, 0.35), now(t));
        out.extend(c.take_transitions());
        t += 0.5;
    }
    assert_eq!(view(&c, "k2y").priority, springwatch_wire::alarm::Priority::Critical);
    // A lower bound that falls back to nothing is no evidence of a spring restored: the
    // alarm stays active however long it lasts.
    out.clear();
    while t <= 200.0 {
        c.on_estimate(&at_least(t, 0.0), now(t));
        out.extend(c.take_transitions());
        t += 0.5;
    }
    assert!(view(&c, "k2y").active, "{out:?}");
    assert!(out.iter().all(|x| x.source != "k2y"), "{out:?}");
    // A vouched-for value at no loss clears it (after the off-delay).
    while t <= 260.0 {
        c.on_estimate(&estimate(t, [0.0; 4], 0.005), now(t));
        out.extend(c.take_transitions());
        t += 0.5;
    }
    assert!(!view(&c, "k2y").active, "{out:?}");
}

#[test]
fn a_loss_the_modes_sized_raises_names_them_and_never_clears() {
    // k2y's change unseen by the estimate's data, sized by the tracked modes at a 12 % loss,
    // σ 1.5 % (SIZED_BY_MODES): raised on its bound (9 %, beyond the 8 % warning limit), said
    // to be the modes', and not cleared when the modes' size fades.
    let by_modes = |t: f64, loss: f64| {
        let mut e = estimate(t, [0.0, loss, 0.0, 0.0], 0.015);
        e.groups[1].flags =
            (e.groups[1].flags & !param_flags::IDENTIFIABLE) | param_flags::CHANGE_UNSEEN | param_flags::SIZED_BY_MODES;
        e
    };
    let mut c = core();
    let mut out = Vec::new();
    let mut t = 0.0;
    while t <= 20.0 {
        c.on_estimate(&by_modes(t, 0.12), now(t));
        out.extend(c.take_transitions());
        t += 0.5;
    }
    let raised: Vec<_> = out.iter().filter(|x| x.source == "k2y" && x.active).collect();
    assert_eq!(raised.len(), 1, "{out:?}");
    assert!(
        raised[0].message.contains("sized by the tracked modes"),
        "{}",
        raised[0].message
    );
    out.clear();
    while t <= 200.0 {
        c.on_estimate(&by_modes(t, 0.0), now(t));
        out.extend(c.take_transitions());
        t += 0.5;
    }
    assert!(view(&c, "k2y").active, "{out:?}");
    assert!(out.iter().all(|x| x.source != "k2y"), "{out:?}");
}

/// Support amplitudes at the rated point with the given k_iy factors (the model-free input).
fn amplitudes(factors: [f64; 4]) -> [f64; 12] {
    use springwatch_model::{OperatingPoint, ScreenModel, steady_state};
    let model = ScreenModel::new(&ScreenParams::slk3661w());
    let mut op = OperatingPoint::rated(&model);
    for (g, &j) in K.iter().enumerate() {
        op.stiffness_n_per_m[j] *= factors[g];
    }
    let a = steady_state(&model, &op).expect("solve").support_amplitudes(&model);
    std::array::from_fn(|c| a[c / 3][c % 3])
}

/// k1y's raise when the model says it lost 25 % and the amplitudes show `factors`.
fn k1y_raise_with_amplitudes(factors: [f64; 4]) -> Transition {
    let mut c = core();
    let healthy = amplitudes([1.0; 4]);
    let seen = amplitudes(factors);
    let mut out = Vec::new();
    for k in 0..200 {
        let t = k as f64 * 0.5;
        let loss = if t < 60.0 { 0.0 } else { 0.25 };
        let mut e = estimate(t, [loss, 0.0, 0.0, 0.0], 0.005);
        e.support_amplitude_m = if t < 60.0 { healthy } else { seen };
        c.on_estimate(&e, now(t));
        out.extend(c.take_transitions());
    }
    out.into_iter()
        .find(|t| t.source == "k1y" && t.active)
        .expect("k1y raised")
}

#[test]
fn the_model_free_opinion_rides_with_every_spring_event_and_disagreement_is_reported() {
    // The amplitudes show k1y's pattern: the two opinions agree.
    let agree = k1y_raise_with_amplitudes([0.75, 1.0, 1.0, 1.0]);
    assert_eq!(agree.opinion, "k1y", "{agree:?}");
    assert!(agree.opinion_agrees, "{agree:?}");
    // The amplitudes have not changed at all: the model-based verdict stands alone, and the
    // event says the model-free opinion disagrees.
    let alone = k1y_raise_with_amplitudes([1.0; 4]);
    assert_eq!(alone.opinion, "none", "{alone:?}");
    assert!(!alone.opinion_agrees, "{alone:?}");
    // The amplitudes point at another spring: reported, not hidden.
    let other = k1y_raise_with_amplitudes([1.0, 1.0, 0.75, 1.0]);
    assert_eq!(other.opinion, "k3y", "{other:?}");
    assert!(!other.opinion_agrees, "{other:?}");
}

#[test]
fn a_journal_line_written_before_the_enums_reads_back_and_is_written_again_byte_for_byte() {
    // As the string-typed `Transition` wrote it.
    let line = r#"{"seq":7,"kind":"spring","source":"k1y","state":"returned-to-normal-unacknowledged","previous_state":"unacknowledged","priority":"none","action":"condition","operator":"","message":"returned to normal","loss":0.001,"loss_sigma":0.005,"loss_bound":-0.009,"first_crossed_s":10.5,"first_crossed_unix_ms":1800000010500,"t_s":26.0,"unix_ms":1800000026000,"shelved_until_unix_ms":0,"opinion":"none","opinion_agrees":true,"active":false,"acknowledged":false,"input_seq":52}"#;
    let t: Transition = serde_json::from_str(line).expect("old line");
    assert_eq!(
        (t.state, t.previous_state),
        (AlarmState::ReturnedUnacknowledged, AlarmState::Unacknowledged)
    );
    assert_eq!((t.kind, t.action), (AlarmKind::Spring, OperatorAction::Condition));
    assert_eq!(serde_json::to_string(&t).expect("write"), line);
    // A name no state has is not read as "normal".
    let bad = line.replace(
        "\"state\":\"returned-to-normal-unacknowledged\"",
        "\"state\":\"dozing\"",
    );
    assert!(serde_json::from_str::<Transition>(&bad).is_err());
}

#[test]
fn an_estimate_with_an_unknown_phase_code_is_refused_not_guessed() {
    let mut c = core();
    feed(&mut c, 0.0, 5.0, 0.15, 0.005);
    assert_eq!(view(&c, "k1y").state, "unacknowledged");
    let before = c.snapshot();
    let mut e = estimate(5.5, [0.0; 4], 0.005);
    e.phase = 9;
    e.channels[4].fault = channel_fault::STUCK;
    c.on_estimate(&e, now(5.5));
    assert!(
        c.take_transitions().next().is_none(),
        "an estimate with phase 9 changed a state"
    );
    assert_eq!(c.snapshot(), before);
    assert_eq!(c.refused_estimates(), 1);
}

/// A forged estimate: another layout version, or losses that are not numbers (issue 14). The
/// first is refused and counted; the second is no evidence. Nothing non-finite reaches an event,
/// and the journal of the run reads back.
#[test]
fn forged_estimates_are_refused_and_nothing_non_finite_reaches_the_journal() {
    let mut c = core();
    // Another version with a 90 % loss: refused, no alarm.
    for k in 0..20 {
        let t = 0.5 * k as f64;
        let mut e = estimate(t, [0.9, 0.0, 0.0, 0.0], 0.001);
        e.version = 77;
        c.on_estimate(&e, now(t));
    }
    assert!(c.take_transitions().all(|t| !t.source.starts_with('k')));
    assert_eq!(c.refused_estimates(), 20);
    // NaN and infinite losses and σ: no state change.
    let mut events = Vec::new();
    for (k, (v, s)) in [
        (f64::NAN, 0.001),
        (f64::INFINITY, 0.001),
        (0.5, f64::NAN),
        (f64::NEG_INFINITY, f64::INFINITY),
    ]
    .into_iter()
    .cycle()
    .take(40)
    .enumerate()
    {
        let t = 10.0 + 0.5 * k as f64;
        let mut e = estimate(t, [0.0; 4], 0.001);
        e.groups[0].value = v * 1e6;
        e.groups[0].sigma = s * 1e6;
        c.on_estimate(&e, now(t));
        events.extend(c.take_transitions());
    }
    assert!(events.iter().all(|t| !t.source.starts_with('k')), "{events:?}");
    // A real loss afterwards still raises, and every event is finite and reads back from a journal.
    events.extend(feed(&mut c, 30.0, 40.0, 0.25, 0.005));
    assert!(events.iter().any(|t| t.source == "k1y" && t.active));
    let dir = std::env::temp_dir().join(format!("springwatch-forged-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("journal.jsonl");
    let _ = std::fs::remove_file(&path);
    {
        let (mut j, _) = springwatch_alarm::journal::Journal::open(&path).expect("journal");
        for t in &events {
            assert!(
                [t.loss, t.loss_sigma, t.loss_bound, t.first_crossed_s, t.t_s]
                    .iter()
                    .all(|x| x.is_finite())
            );
            j.append(t).expect("append");
        }
    }
    let back = springwatch_alarm::journal::read(&path).expect("the journal reads back");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!format!("{back:?}").is_empty());
}

/// Frames the estimator refused raise `frames` as lost ones do; a status of another layout
/// version is refused and counted, not read (issue 14).
#[test]
fn refused_frames_raise_the_frames_alarm_and_foreign_statuses_are_refused() {
    let mut c = core();
    let t = healthy_start(&mut c);
    assert!(!view(&c, "frames").active);
    let mut refused = status(false, 0);
    refused.frames_invalid = 5;
    c.on_status(&refused, now(t));
    assert!(view(&c, "frames").active, "refused frames raise `frames`");
    // A forged status of another version saying the stream is stale: not believed.
    let mut forged = status(true, 0);
    forged.version = 99;
    for k in 0..20 {
        c.on_status(&forged, now(t + 0.1 * k as f64));
    }
    assert!(!view(&c, "stream").active);
    assert_eq!(c.refused_statuses(), 20);
    // The estimator restarts and counts from zero: once `frames` has cleared, a new refusal
    // (fewer than before the restart) raises it again.
    let mut t2 = t + 2.0;
    while t2 < t + 40.0 {
        c.on_status(&status(false, 0), now(t2));
        c.on_liveness(true, true, now(t2));
        t2 += 0.1;
    }
    assert!(!view(&c, "frames").active, "cleared after the hold");
    let mut again = status(false, 0);
    again.frames_invalid = 2;
    c.on_status(&again, now(t2));
    assert!(view(&c, "frames").active, "a restarted estimator's refusals count");
}

/// A producer that leaves after its last frame, before the estimator's status says the stream
/// ended (it is still working through the frames before the end), is no dead producer.
#[test]
fn a_producer_leaving_at_the_end_of_the_stream_is_not_alarmed() {
    let mut c = core();
    let t = healthy_start(&mut c);
    let _ = c.take_transitions().count();
    c.on_liveness(false, true, now(t + 0.1));
    c.on_status(&status(false, 0), now(t + 0.2));
    c.tick(now(t + 0.6));
    let mut ended = status(false, 0);
    ended.ended = 1;
    c.on_status(&ended, now(t + 0.7));
    c.on_liveness(false, false, now(t + 0.8));
    for k in 0..30 {
        c.tick(now(t + 1.0 + 0.1 * k as f64));
    }
    let tr: Vec<Transition> = c.take_transitions().collect();
    assert!(!tr.iter().any(|t| t.source.starts_with("process:")), "{tr:?}");
}

/// The `modes` health alarm says which spring the modes' departure points to when it is raised,
/// and nothing more where no one spring explains it.
#[test]
fn the_modes_alarm_names_the_spring_the_departure_points_to() {
    use springwatch_wire::estimate::modes_check;
    let raise = |suspect: u32| {
        let mut c = core();
        let mut e = estimate(10.0, [0.0; 4], 0.001);
        e.health = health::MODES_DISAGREE;
        e.modes_check.state = modes_check::DISAGREES;
        e.modes_check.suspect_springs = suspect;
        e.modes_check.alternative_springs = 1 << 10;
        e.modes_check.suspect_change = -0.12;
        e.modes_check.suspect_sigma = 0.017;
        c.on_estimate(&e, now(10.0));
        let tr: Vec<Transition> = c.take_transitions().filter(|t| t.source == "modes").collect();
        assert_eq!(tr.len(), 1, "{tr:?}");
        tr[0].message.clone()
    };
    assert_eq!(
        raise(1 << 4),
        "modes raised: the modes point to k2y -12.0 ± 1.7 % (the modes cannot tell it from k4y)"
    );
    assert_eq!(raise(0), "modes raised");
}

/// Too weak an ambient response to track the modes is a notice, not an alarm: it needs no
/// action, and it clears when the modes are tracked again.
#[test]
fn too_weak_an_ambient_response_is_a_notice_that_clears() {
    let mut c = core();
    let mut e = estimate(10.0, [0.0; 4], 0.001);
    e.health = health::MODES_UNTRACKED;
    c.on_estimate(&e, now(10.0));
    let raised: Vec<Transition> = c
        .take_transitions()
        .filter(|t| t.source == "notice:modes-untracked")
        .collect();
    assert_eq!(raised.len(), 1, "{raised:?}");
    assert!(raised[0].active, "{raised:?}");
    assert_eq!(raised[0].priority.as_str(), "none", "{raised:?}");
    let mut t = 10.0;
    e.health = 0;
    for _ in 0..40 {
        t += 0.5;
        e.t_s = t;
        c.on_estimate(&e, now(t));
    }
    let cleared: Vec<Transition> = c
        .take_transitions()
        .filter(|t| t.source == "notice:modes-untracked")
        .collect();
    assert!(cleared.last().is_some_and(|t| !t.active), "{cleared:?}");
}
