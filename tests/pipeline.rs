//! The whole pipeline as separate processes (`springwatch run`), broken on purpose.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::Run;

fn scenario(run: &Run, name: &str, text: &str) -> PathBuf {
    let p = run.path(&format!("{name}.toml"));
    std::fs::write(&p, text).expect("scenario");
    p
}

fn steady(seed: u64, steady_s: f64, extra: &str) -> String {
    format!(
        "seed = {seed}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = {steady_s}\n{extra}"
    )
}

/// Starts `springwatch run` on the test's prefix with its files in the test dir.
fn start(run: &mut Run, label: &str, scenario: &Path, pace: &[&str]) -> usize {
    let summary = run.path(&format!("{label}-summary.json"));
    let pids = run.path(&format!("{label}-pids.json"));
    let journal = run.path(&format!("{label}-alarms.jsonl"));
    let logs = run.path(&format!("{label}-logs"));
    let mut args: Vec<String> = vec![
        "run".into(),
        "--scenario".into(),
        scenario.display().to_string(),
        "--summary-json".into(),
        summary.display().to_string(),
        "--pid-file".into(),
        pids.display().to_string(),
        "--journal".into(),
        journal.display().to_string(),
        "--log-dir".into(),
        logs.display().to_string(),
    ];
    args.extend(pace.iter().map(|s| s.to_string()));
    let refs: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    run.spawn(label, "springwatch", &refs)
}

fn summary(run: &Run, label: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(run.path(&format!("{label}-summary.json"))).unwrap_or_else(|e| {
        panic!(
            "{label}: no summary ({e}); stdout:\n{}\nstderr:\n{}",
            run.stdout(label),
            run.stderr(label)
        )
    });
    serde_json::from_str(&text).expect("summary json")
}

fn journal(run: &Run, label: &str) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.path(&format!("{label}-alarms.jsonl")))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn pid_of(run: &Run, label: &str, role: &str, limit: Duration) -> u32 {
    let start = Instant::now();
    loop {
        if let Ok(t) = std::fs::read_to_string(run.path(&format!("{label}-pids.json")))
            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&t)
            && let Some(p) = v[role].as_u64()
        {
            return p as u32;
        }
        assert!(start.elapsed() < limit, "no pid for {role}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn kill9(pid: u32) {
    // SAFETY: kill(2) on a grandchild of this test, by pid.
    unsafe {
        libc::kill(pid as libc::pid_t, libc::SIGKILL);
    }
}

/// Spring alarm sources of a summary, sorted.
fn spring_alarms(s: &serde_json::Value) -> Vec<String> {
    let mut v: Vec<String> = s["alarms"]
        .as_array()
        .expect("alarms")
        .iter()
        .filter_map(|a| a["source"].as_str())
        .filter(|s| s.starts_with('k'))
        .map(String::from)
        .collect();
    v.sort();
    v
}

#[test]
fn healthy_at_max_speed_no_alarm_and_no_unreported_frame_loss() {
    let mut run = Run::new("pipe_healthy");
    let sc = scenario(&run, "healthy", &steady(1001, 40.0, ""));
    let r = start(&mut run, "r", &sc, &["--max-speed"]);
    assert!(run.wait(r, Duration::from_secs(120)).success(), "{}", run.stderr("r"));
    let s = summary(&run, "r");
    assert_eq!(s["alarms"].as_array().map(|a| a.len()), Some(0), "{s:#}");
    let f = &s["frames"];
    let published = f["published"].as_u64().expect("published");
    assert_eq!(published, 1920);
    assert_eq!(f["dropped"].as_u64(), Some(0), "{s:#}");
    assert_eq!(f["received_by_estimator"].as_u64(), Some(published), "{s:#}");
    // The exact model is verified in stream time whatever the pace: the notice clears.
    let unverified = s["notices"]
        .as_array()
        .expect("notices")
        .iter()
        .find(|n| n["source"] == "notice:model-unverified")
        .unwrap_or_else(|| panic!("{s:#}"));
    assert!(unverified["cleared_at_s"].as_f64().is_some_and(|t| t < 30.0), "{s:#}");
    run.finish_clean();
}

#[test]
fn every_single_break_and_paper_failure_type_alarms_exactly_the_failed_springs() {
    let mut run = Run::new("pipe_breaks");
    let cases: [(&[usize], f64); 10] = [
        (&[1], 0.85),
        (&[2], 0.85),
        (&[3], 0.85),
        (&[4], 0.85),
        (&[1], 0.8),
        (&[2], 0.8),
        (&[1, 2], 0.8),
        (&[1, 3], 0.8),
        (&[1, 4], 0.8),
        (&[2, 4], 0.8),
    ];
    for (n, (springs, factor)) in cases.iter().enumerate() {
        let extra: String = springs
            .iter()
            .map(|s| format!("[[spring_change]]\nspring = \"k{s}y\"\nat_s = 20.0\nfactor = {factor}\n"))
            .collect();
        let label = format!("c{n}");
        let sc = scenario(&run, &label, &steady(1100 + n as u64, 30.0, &extra));
        let r = start(&mut run, &label, &sc, &["--max-speed"]);
        assert!(
            run.wait(r, Duration::from_secs(120)).success(),
            "{}",
            run.stderr(&label)
        );
        let s = summary(&run, &label);
        let want: Vec<String> = springs.iter().map(|s| format!("k{s}y")).collect();
        assert_eq!(spring_alarms(&s), want, "case {n}: {s:#}");
        assert_eq!(s["frames"]["dropped"].as_u64(), Some(0));
        let other: Vec<&serde_json::Value> = s["alarms"]
            .as_array()
            .expect("alarms")
            .iter()
            .filter(|a| !a["source"].as_str().unwrap_or("").starts_with('k'))
            .collect();
        assert!(other.is_empty(), "case {n}: health alarms {other:?}");
    }
    run.finish_clean();
}

#[test]
fn a_killed_estimator_is_restarted_and_a_later_failure_is_still_alarmed() {
    let mut run = Run::new("pipe_est");
    let sc = scenario(
        &run,
        "late",
        &steady(
            1201,
            52.0,
            "[[spring_change]]\nspring = \"k2y\"\nat_s = 42.0\nfactor = 0.8\n",
        ),
    );
    let r = start(&mut run, "r", &sc, &["--speed", "5"]);
    let est = pid_of(&run, "r", "estimator", Duration::from_secs(10));
    // About 20 s of plant time in, well before the break at 42 s.
    std::thread::sleep(Duration::from_secs(4));
    kill9(est);
    assert!(run.wait(r, Duration::from_secs(120)).success(), "{}", run.stderr("r"));
    let s = summary(&run, "r");
    assert!(s["restarts"]["estimator"].as_u64().expect("restarts") >= 1, "{s:#}");
    // Frames published while no estimator ran are counted, not lost silently (issue 14).
    assert!(s["frames"]["not_received"].as_u64().is_some_and(|n| n > 0), "{s:#}");
    assert_eq!(spring_alarms(&s), vec!["k2y".to_string()], "{s:#}");
    // Estimates resumed: the final k2y is the broken one.
    let k2y = &s["final_estimates"]["k2y"];
    let loss = 1.0 - k2y["estimate"].as_f64().expect("est") / k2y["nominal"].as_f64().expect("nom");
    assert!((loss - 0.2).abs() < 0.03, "{s:#}");
    run.finish_clean();
}

#[test]
fn a_killed_alarm_process_is_restarted_with_its_journal_intact() {
    let mut run = Run::new("pipe_alarm");
    let sc = scenario(
        &run,
        "two",
        &steady(
            1301,
            52.0,
            "[[spring_change]]\nspring = \"k1y\"\nat_s = 15.0\nfactor = 0.8\n[[spring_change]]\nspring = \"k4y\"\nat_s = 45.0\nfactor = 0.75\n",
        ),
    );
    let r = start(&mut run, "r", &sc, &["--speed", "5"]);
    let start_t = Instant::now();
    // Wait for the first alarm, then kill the alarm process.
    while !journal(&run, "r").iter().any(|e| e["source"] == "k1y") {
        assert!(start_t.elapsed() < Duration::from_secs(30), "k1y never alarmed");
        std::thread::sleep(Duration::from_millis(20));
    }
    kill9(pid_of(&run, "r", "alarm", Duration::from_secs(1)));
    assert!(run.wait(r, Duration::from_secs(120)).success(), "{}", run.stderr("r"));
    let s = summary(&run, "r");
    assert!(s["restarts"]["alarm"].as_u64().expect("restarts") >= 1, "{s:#}");
    let events = journal(&run, "r");
    for (i, e) in events.iter().enumerate() {
        assert_eq!(
            e["seq"].as_u64(),
            Some(i as u64),
            "gap or duplicate at {i}: {events:#?}"
        );
    }
    for src in ["k1y", "k4y"] {
        let raises = events
            .iter()
            .filter(|e| e["source"] == src && e["active"] == true && e["previous_state"] == "normal")
            .count();
        assert_eq!(raises, 1, "{src}: {events:#?}");
    }
    assert_eq!(spring_alarms(&s), vec!["k1y".to_string(), "k4y".to_string()]);
    run.finish_clean();
}

#[test]
fn a_killed_producer_raises_a_stream_alarm_within_a_second_which_clears_when_it_returns() {
    let mut run = Run::new("pipe_prod");
    let sc = scenario(&run, "short", &steady(1401, 22.0, ""));
    let r = start(&mut run, "r", &sc, &["--speed", "5"]);
    let prod = pid_of(&run, "r", "producer", Duration::from_secs(10));
    std::thread::sleep(Duration::from_secs(3));
    let killed_ms = springwatch_alarm::process::unix_ms();
    kill9(prod);
    assert!(run.wait(r, Duration::from_secs(120)).success(), "{}", run.stderr("r"));
    let events = journal(&run, "r");
    let raised = events
        .iter()
        .find(|e| e["source"] == "stream" && e["active"] == true)
        .unwrap_or_else(|| panic!("no stream alarm: {events:#?}"));
    let after = raised["unix_ms"].as_u64().expect("ms").saturating_sub(killed_ms);
    assert!(after <= 1000, "stream alarm {after} ms after the kill");
    let cleared = events
        .iter()
        .any(|e| e["source"] == "stream" && e["active"] == false && e["seq"].as_u64() > raised["seq"].as_u64());
    assert!(
        cleared,
        "the stream alarm did not clear after the producer came back: {events:#?}"
    );
    let s = summary(&run, "r");
    assert!(s["restarts"]["producer"].as_u64().expect("restarts") >= 1);
    run.finish_clean();
}

#[test]
fn a_sensor_fault_gives_a_sensor_alarm_and_no_spring_alarm() {
    let mut run = Run::new("pipe_sensor");
    let sc = scenario(
        &run,
        "fault",
        &steady(
            1501,
            30.0,
            "[[sensors.fault]]\nchannel = \"3y\"\nat_s = 20.0\nkind = \"gain\"\nvalue = 1.03\n",
        ),
    );
    let r = start(&mut run, "r", &sc, &["--max-speed"]);
    assert!(run.wait(r, Duration::from_secs(120)).success(), "{}", run.stderr("r"));
    let s = summary(&run, "r");
    let sources: Vec<&str> = s["alarms"]
        .as_array()
        .expect("alarms")
        .iter()
        .filter_map(|a| a["source"].as_str())
        .collect();
    assert_eq!(sources, vec!["sensor:3y"], "{s:#}");
    run.finish_clean();
}

#[test]
fn sigterm_stops_the_pipeline_in_order_with_a_summary_and_no_false_process_alarm() {
    let mut run = Run::new("pipe_term");
    let sc = scenario(&run, "long", &steady(1501, 600.0, ""));
    let r = start(&mut run, "r", &sc, &["--speed", "4"]);
    // Running: the estimator has published (its pid is known and estimates flow).
    let _ = pid_of(&run, "r", "estimator", Duration::from_secs(10));
    std::thread::sleep(Duration::from_secs(4));
    run.signal(r, libc::SIGTERM);
    assert!(run.wait(r, Duration::from_secs(30)).success(), "{}", run.stderr("r"));
    let s = summary(&run, "r");
    assert_eq!(s["interrupted"].as_bool(), Some(true), "{s:#}");
    // The alarm process stops first: the orderly stop of the others is not a dead process.
    assert_eq!(s["alarms"].as_array().map(|a| a.len()), Some(0), "{s:#}");
    assert!(s["simulated_s"].as_f64().is_some_and(|t| t > 5.0 && t < 600.0), "{s:#}");
    run.finish_clean();
}

/// SIGKILL of the launcher (issue 14): no child survives it by more than a second, a second
/// run on a prefix in use is refused naming the processes, and the next run on the same prefix
/// starts clean.
#[test]
fn a_sigkilled_launcher_takes_its_children_along_and_the_next_run_starts_clean() {
    let mut run = Run::new("pipe_kill");
    let sc = scenario(&run, "long", &steady(1502, 600.0, ""));
    let r = start(&mut run, "r", &sc, &["--speed", "4"]);
    let pids = ["alarm", "estimator", "producer"].map(|role| pid_of(&run, "r", role, Duration::from_secs(10)));
    std::thread::sleep(Duration::from_secs(2));

    let busy = run.output(
        "springwatch",
        &["run", "--scenario", sc.to_str().expect("path"), "--prefix", &run.prefix],
        Duration::from_secs(30),
    );
    let err = String::from_utf8_lossy(&busy.stderr);
    assert!(!busy.status.success(), "a second run on a live prefix is refused");
    // Named by role and screen, with the pid.
    assert!(
        err.contains("in use") && err.contains("springwatch-alarm/slk3661w (pid"),
        "{err}"
    );
    assert!(
        pids.iter().all(|&p| springwatch_wire::ipc::process_exists(p)),
        "and leaves the first alone"
    );

    run.signal(r, libc::SIGKILL);
    let _ = run.wait(r, Duration::from_secs(5));
    let killed = Instant::now();
    while pids.iter().any(|&p| springwatch_wire::ipc::process_exists(p)) {
        assert!(
            killed.elapsed() < Duration::from_secs(1),
            "children outlived the launcher by a second: {:?}",
            pids.iter()
                .filter(|&&p| springwatch_wire::ipc::process_exists(p))
                .collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(10));
    }

    let short = scenario(&run, "short", &steady(1503, 10.0, ""));
    let r2 = start(&mut run, "r2", &short, &["--max-speed"]);
    assert!(run.wait(r2, Duration::from_secs(60)).success(), "{}", run.stderr("r2"));
    let s = summary(&run, "r2");
    assert_eq!(s["alarms"].as_array().map(|a| a.len()), Some(0), "{s:#}");
    assert!(
        s["restarts"].as_object().expect("restarts").values().all(|v| v == 0),
        "{s:#}"
    );
    run.finish_clean();
}

/// A child that stops making progress (SIGSTOP here: no exit, no ping) is killed and restarted
/// by the launcher's watchdog, each of the three in turn (issue 14).
#[test]
fn a_stopped_child_is_killed_and_restarted_by_the_watchdog() {
    let mut run = Run::new("pipe_stop");
    let sc = scenario(&run, "long", &steady(1504, 600.0, ""));
    let r = start(&mut run, "r", &sc, &["--speed", "4", "--watchdog-s", "1"]);
    for role in ["estimator", "alarm", "producer"] {
        let before = pid_of(&run, "r", role, Duration::from_secs(10));
        std::thread::sleep(Duration::from_millis(500));
        // SAFETY: kill(2) on a grandchild of this test, by pid.
        unsafe {
            libc::kill(before as libc::pid_t, libc::SIGSTOP);
        }
        let stopped = Instant::now();
        loop {
            let now = pid_of(&run, "r", role, Duration::from_secs(10));
            if now != before {
                break;
            }
            assert!(
                stopped.elapsed() < Duration::from_secs(10),
                "the stopped {role} was not replaced: {}",
                run.stderr("r")
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        assert!(
            !springwatch_wire::ipc::process_exists(before),
            "the stopped {role} is gone"
        );
    }
    std::thread::sleep(Duration::from_secs(1));
    run.signal(r, libc::SIGTERM);
    assert!(run.wait(r, Duration::from_secs(30)).success(), "{}", run.stderr("r"));
    let s = summary(&run, "r");
    for role in ["estimator", "alarm", "producer"] {
        assert_eq!(s["hangs"][role].as_u64(), Some(1), "{role}: {s:#}");
        assert!(s["restarts"][role].as_u64().is_some_and(|n| n >= 1), "{role}: {s:#}");
    }
    run.finish_clean();
}
