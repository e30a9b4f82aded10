//! Files the project creates are owner-only (issue 14): the journal and its directory, the
//! launcher's summary and pid file, and iceoryx2's global management segment of the prefix,
//! which iceoryx2 itself creates for every user.

mod common;

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::time::{Duration, Instant};

use common::Run;

fn mode(p: &Path) -> u32 {
    std::fs::metadata(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .permissions()
        .mode()
        & 0o777
}

/// The prefix's files in /dev/shm and their modes.
fn shm_modes(prefix: &str) -> Vec<(String, u32)> {
    let start = format!("sw-{prefix}.");
    std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&start))
        .map(|e| (e.file_name().to_string_lossy().into_owned(), mode(&e.path())))
        .collect()
}

#[test]
fn a_standalone_alarm_process_creates_owner_only_files() {
    let mut run = Run::new("modes");
    let journal = run.path("state/springwatch/alarms.jsonl");
    let alarm = run.spawn(
        "alarm",
        "springwatch-alarm",
        &["--journal", journal.to_str().expect("path")],
    );
    let start = Instant::now();
    while !(journal.exists() && shm_modes(&run.prefix).iter().any(|(n, _)| n.ends_with("global_mgmt"))) {
        assert!(start.elapsed() < Duration::from_secs(10), "{}", run.stderr("alarm"));
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(mode(&journal), 0o600, "the journal");
    assert_eq!(mode(journal.parent().expect("dir")), 0o700, "the journal's directory");
    let shm = shm_modes(&run.prefix);
    assert!(
        shm.iter().all(|(_, m)| m & 0o077 == 0),
        "shared memory of the prefix readable by others: {shm:?}"
    );
    run.signal(alarm, libc::SIGTERM);
    assert!(run.wait(alarm, Duration::from_secs(10)).success());
    run.finish();
}

#[test]
fn springwatch_run_writes_owner_only_summaries_and_pid_files() {
    let run = Run::new("runmodes");
    let scenario = run.path("short.toml");
    std::fs::write(
        &scenario,
        "seed = 7\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 4.0\n",
    )
    .expect("scenario");
    let (summary, pids) = (run.path("summary.json"), run.path("pids.json"));
    let out = run.output(
        "springwatch",
        &[
            "run",
            "--max-speed",
            "--prefix",
            &run.prefix,
            "--scenario",
            scenario.to_str().expect("path"),
            "--summary-json",
            summary.to_str().expect("path"),
            "--pid-file",
            pids.to_str().expect("path"),
        ],
        Duration::from_secs(60),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(mode(&summary), 0o600, "the summary");
    assert_eq!(mode(&pids), 0o600, "the pid file");
    run.finish_clean();
}
