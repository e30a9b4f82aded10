//! An alarm journal that cannot be written (issue 14): here a file-size limit the journal has
//! already reached (RLIMIT_FSIZE needs no privileges; a read-only directory does not stop root,
//! and the limit is above iceoryx2's own segments of the alarm process). The alarm process keeps
//! its states in memory, still publishes every event, raises the `journal` health alarm and
//! reports the failures in its summary.

mod common;

use std::io::Read;
use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{Run, bin};

/// The file-size limit, bytes (64 MiB).
const LIMIT_BYTES: u64 = 64 << 20;

/// A journal already at the limit: one line of blanks (read as no event).
fn full_journal(path: &std::path::Path) {
    let mut full = vec![b' '; LIMIT_BYTES as usize - 1];
    full.push(b'\n');
    std::fs::write(path, full).expect("journal");
}

/// `cmd` runs under the file-size limit.
fn limit_file_size(cmd: &mut Command) {
    // SAFETY: setrlimit is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: LIMIT_BYTES,
                rlim_max: LIMIT_BYTES,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
}

/// Healthy run-up, then k1y loses 25 % at 20 s.
const BREAK_SCENARIO: &str = "seed = 902\nname = \"break\"\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 32.0\n\
     [[spring_change]]\nspring = \"k1y\"\nat_s = 20.0\nfactor = 0.75\n";

#[test]
fn an_unwritable_journal_is_a_health_alarm_and_the_break_is_still_published() {
    let mut run = Run::new("journalfull");
    let journal = run.path("alarms.jsonl");
    full_journal(&journal);
    let mut alarm = Command::new(bin("springwatch-alarm"));
    alarm
        .args(["--journal", journal.to_str().expect("path"), "--prefix", &run.prefix])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    limit_file_size(&mut alarm);
    let mut alarm = alarm.spawn().expect("spawn alarm");
    // Its output goes through pipes (the limit would stop files too), drained as it runs.
    let mut err_pipe = alarm.stderr.take().expect("stderr");
    let stderr = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err_pipe.read_to_string(&mut s);
        s
    });
    let mut out_pipe = alarm.stdout.take().expect("stdout");
    let stdout = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out_pipe.read_to_string(&mut s);
        s
    });
    let scenario = run.path("break.toml");
    std::fs::write(&scenario, BREAK_SCENARIO).expect("scenario");
    run.spawn("estimator", "springwatch-estimator", &["--exit-on-end"]);
    std::thread::sleep(Duration::from_millis(500));
    let producer = run.spawn(
        "producer",
        "springwatch-producer",
        &["--scenario", scenario.to_str().expect("path"), "--speed", "5"],
    );
    assert!(
        run.wait(producer, Duration::from_secs(60)).success(),
        "{}",
        run.stderr("producer")
    );
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: sending SIGTERM to our own child.
    unsafe {
        libc::kill(alarm.id() as libc::pid_t, libc::SIGTERM);
    }
    let status = alarm.wait().expect("alarm exit");
    let (stdout, stderr) = (stdout.join().expect("stdout"), stderr.join().expect("stderr"));
    assert!(
        status.success(),
        "the alarm process keeps running and exits cleanly: {stderr}"
    );
    assert_eq!(
        std::fs::metadata(&journal).map(|m| m.len()).unwrap_or(0),
        LIMIT_BYTES,
        "nothing could be written"
    );
    assert!(stderr.contains("alarm journal cannot be written"), "{stderr}");
    // The states ran on in memory: the break and the journal alarm were raised and published.
    let raised = |source: &str| {
        stderr.lines().any(|l| {
            l.contains("alarm state change") && l.contains(&format!("source={source}")) && l.contains("unacknowledged")
        })
    };
    assert!(raised("k1y"), "k1y raised: {stderr}");
    assert!(raised("journal"), "the journal alarm raised: {stderr}");
    let summary: serde_json::Value = stdout
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .expect("summary line");
    assert!(summary["journal_failures"].as_u64().unwrap_or(0) > 0, "{summary}");
    assert!(summary["unjournalled"].as_u64().unwrap_or(0) > 0, "{summary}");
    assert!(summary["events"].as_u64().unwrap_or(0) > 0, "{summary}");
    run.finish();
}

/// The same under `springwatch run` (issue 14's acceptance): the break is still annunciated on
/// the wire (the launcher's summary has it from there), the `journal` health alarm is raised,
/// and the run exits non-zero with the reason.
#[test]
fn springwatch_run_with_an_unwritable_journal_annunciates_the_break_and_fails() {
    let run = Run::new("runjournalfull");
    let journal = run.path("alarms.jsonl");
    full_journal(&journal);
    let scenario = run.path("break.toml");
    std::fs::write(&scenario, BREAK_SCENARIO).expect("scenario");
    let summary_path = run.path("summary.json");
    let mut cmd = Command::new(bin("springwatch"));
    cmd.args(["run", "--max-speed", "--prefix", &run.prefix, "--journal"])
        .arg(&journal)
        .arg("--scenario")
        .arg(&scenario)
        .arg("--summary-json")
        .arg(&summary_path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    limit_file_size(&mut cmd);
    let child = cmd.spawn().expect("spawn springwatch run");
    let out = child.wait_with_output().expect("run");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(!out.status.success(), "the run must fail: {stdout}\n{stderr}");
    assert!(
        stderr.contains("alarm journal") && stderr.contains("incomplete"),
        "the reason: {stderr}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary_path).expect("summary written")).expect("json");
    assert!(summary["journal_failures"].as_u64().unwrap_or(0) > 0, "{summary}");
    assert!(summary["events_only_on_wire"].as_u64().unwrap_or(0) > 0, "{summary}");
    let sources: Vec<&str> = summary["alarms"]
        .as_array()
        .expect("alarms")
        .iter()
        .filter_map(|a| a["source"].as_str())
        .collect();
    assert!(sources.contains(&"k1y"), "the break, from the wire: {summary}");
    assert!(sources.contains(&"journal"), "the journal alarm: {summary}");
    assert!(stdout.contains("k1y"), "{stdout}");
    run.finish_clean();
}
