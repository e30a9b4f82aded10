//! The alarm process as a separate process: killed with SIGKILL between two events, restarted,
//! the journal holds every event once and the states are as before; operator commands over
//! iceoryx2 are journalled with who did them.

mod common;

use std::time::{Duration, Instant};

use common::Run;

const TWO_BREAKS: &str = "seed = 901\nname = \"two-breaks\"\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 52.0\n\
[[spring_change]]\nspring = \"k1y\"\nat_s = 20.0\nfactor = 0.75\n[[spring_change]]\nspring = \"k3y\"\nat_s = 45.0\nfactor = 0.85\n";

fn journal_lines(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn wait_for(limit: Duration, mut f: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

#[test]
fn a_killed_alarm_process_resumes_from_its_journal_without_losing_or_repeating_events() {
    let mut run = Run::new("alarm_kill");
    let scenario = run.path("two-breaks.toml");
    std::fs::write(&scenario, TWO_BREAKS).expect("scenario");
    let journal = run.path("alarms.jsonl");
    let j = journal.to_str().expect("path").to_string();
    run.spawn("estimator", "springwatch-estimator", &[]);
    let alarm = run.spawn("alarm1", "springwatch-alarm", &["--journal", &j]);
    std::thread::sleep(Duration::from_millis(500));
    let producer = run.spawn(
        "producer",
        "springwatch-producer",
        &["--scenario", scenario.to_str().expect("path"), "--speed", "5"],
    );
    // The k1y break is alarmed (about 5 s of wall time in).
    let raised = wait_for(Duration::from_secs(30), || {
        journal_lines(&journal)
            .iter()
            .any(|e| e["source"] == "k1y" && e["active"] == true)
    });
    assert!(raised, "k1y never alarmed; alarm stderr:\n{}", run.stderr("alarm1"));
    // Kill -9 between the two events, and start it again.
    run.signal(alarm, libc::SIGKILL);
    run.wait(alarm, Duration::from_secs(5));
    let before = journal_lines(&journal).len();
    run.spawn("alarm2", "springwatch-alarm", &["--journal", &j]);
    assert!(
        run.wait(producer, Duration::from_secs(60)).success(),
        "{}",
        run.stderr("producer")
    );
    let second = wait_for(Duration::from_secs(10), || {
        journal_lines(&journal)
            .iter()
            .any(|e| e["source"] == "k3y" && e["active"] == true)
    });
    assert!(
        second,
        "k3y never alarmed after the restart; stderr:\n{}",
        run.stderr("alarm2")
    );
    std::thread::sleep(Duration::from_millis(500));
    let events = journal_lines(&journal);
    assert!(events.len() > before);
    // Every event once: sequence numbers 0, 1, 2, … across the restart.
    for (i, e) in events.iter().enumerate() {
        assert_eq!(e["seq"].as_u64(), Some(i as u64), "{events:#?}");
    }
    // Each spring raised exactly once.
    for s in ["k1y", "k3y"] {
        let raises = events
            .iter()
            .filter(|e| {
                e["source"] == s
                    && e["action"] == "condition"
                    && e["active"] == true
                    && (e["previous_state"] == "normal")
            })
            .count();
        assert_eq!(raises, 1, "{s} raised {raises} times: {events:#?}");
    }
    assert!(
        run.stderr("alarm2").contains("restored"),
        "the restarted process did not read the journal"
    );
    // `springwatch alarms` shows the states.
    let out = run.output(
        "springwatch",
        &["alarms", "--journal", &j, "--json"],
        Duration::from_secs(10),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let current: Vec<&str> = v["current"]
        .as_array()
        .expect("current")
        .iter()
        .filter_map(|a| a["source"].as_str())
        .collect();
    assert!(current.contains(&"k1y") && current.contains(&"k3y"), "{current:?}");
    let text = run.output("springwatch", &["alarms", "--journal", &j], Duration::from_secs(10));
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(text.contains("k1y") && text.contains("unacknowledged"), "{text}");
    run.finish();
}

#[test]
fn operator_commands_reach_the_running_alarm_process_and_are_journalled() {
    let mut run = Run::new("alarm_cmds");
    let scenario = run.path("break.toml");
    std::fs::write(&scenario, TWO_BREAKS.replace("at_s = 45.0", "at_s = 500.0")).expect("scenario");
    let journal = run.path("alarms.jsonl");
    let j = journal.to_str().expect("path").to_string();
    run.spawn("estimator", "springwatch-estimator", &[]);
    run.spawn("alarm", "springwatch-alarm", &["--journal", &j]);
    std::thread::sleep(Duration::from_millis(500));
    let producer = run.spawn(
        "producer",
        "springwatch-producer",
        &["--scenario", scenario.to_str().expect("path"), "--speed", "5"],
    );
    assert!(wait_for(Duration::from_secs(30), || journal_lines(&journal)
        .iter()
        .any(|e| e["source"] == "k1y" && e["active"] == true)));
    let prefix = run.prefix.clone();
    let op = |args: &[&str]| {
        let mut a: Vec<&str> = args.to_vec();
        a.extend(["--prefix", &prefix, "--operator", "mara"]);
        run.output("springwatch", &a, Duration::from_secs(15))
    };
    let ack = op(&["ack", "k1y"]);
    assert!(ack.status.success(), "{}", String::from_utf8_lossy(&ack.stderr));
    assert!(String::from_utf8_lossy(&ack.stdout).contains("acknowledged"));
    let refused = op(&["ack", "k4y"]);
    assert!(!refused.status.success() && String::from_utf8_lossy(&refused.stderr).contains("nothing to acknowledge"));
    assert!(op(&["shelve", "k1y", "--for", "8h"]).status.success());
    assert!(op(&["unshelve", "k1y"]).status.success());
    assert!(run.wait(producer, Duration::from_secs(60)).success());
    let events = journal_lines(&journal);
    for act in ["ack", "shelve", "unshelve"] {
        let e = events
            .iter()
            .find(|e| e["action"] == act)
            .unwrap_or_else(|| panic!("no {act} in {events:#?}"));
        assert_eq!(e["operator"], "mara");
        assert_eq!(e["source"], "k1y");
    }
    let shelve = events.iter().find(|e| e["action"] == "shelve").expect("shelve");
    let until = shelve["shelved_until_unix_ms"].as_u64().expect("until");
    let at = shelve["unix_ms"].as_u64().expect("at");
    assert_eq!(until - at, 8 * 3600 * 1000);
    run.finish();
}
