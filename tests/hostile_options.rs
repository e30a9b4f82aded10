//! Every float that becomes a duration is checked, with the option named (issue 14): before, a
//! large value panicked in `Duration::from_secs_f64` or in `Instant` arithmetic.

use std::process::Command;

fn run(bin: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(bin)
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .expect("run");
    (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn huge_or_bad_durations_are_refused_naming_the_option() {
    let sw = env!("CARGO_BIN_EXE_springwatch");
    let producer = env!("CARGO_BIN_EXE_springwatch-producer");
    let estimator = env!("CARGO_BIN_EXE_springwatch-estimator");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/scenarios/healthy.toml");
    let prefix = format!("hostile_opts_{}_", std::process::id());
    let cases: Vec<(&str, Vec<String>, &str)> = vec![
        (
            producer,
            vec![
                "--scenario".into(),
                scenario.into(),
                "--summary-s".into(),
                "1e300".into(),
            ],
            "--summary-s",
        ),
        (
            producer,
            vec![
                "--scenario".into(),
                scenario.into(),
                "--wait-for-subscriber-s".into(),
                "1e300".into(),
            ],
            "--wait-for-subscriber-s",
        ),
        (
            producer,
            vec!["--scenario".into(), scenario.into(), "--speed".into(), "1e-300".into()],
            "--speed",
        ),
        (
            producer,
            vec!["--scenario".into(), scenario.into(), "--summary-s".into(), "NaN".into()],
            "--summary-s",
        ),
        (
            estimator,
            vec!["--stale-after-s".into(), "1e300".into()],
            "--stale-after-s",
        ),
        (
            sw,
            vec![
                "record".into(),
                "--out".into(),
                "/dev/null".into(),
                "--idle-timeout-s".into(),
                "1e300".into(),
            ],
            "--idle-timeout-s",
        ),
        (
            sw,
            vec!["ack".into(), "k1y".into(), "--timeout-s".into(), "1e300".into()],
            "--timeout-s",
        ),
        (
            sw,
            vec!["shelve".into(), "k1y".into(), "--for".into(), "1e300d".into()],
            "--for",
        ),
    ];
    for (bin, args, option) in cases {
        let mut args = args;
        args.extend(["--prefix".to_string(), prefix.clone()]);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let (ok, stderr) = run(bin, &refs);
        assert!(!ok, "{bin} {args:?} was accepted");
        assert!(!stderr.contains("panicked"), "{bin} {args:?} panicked: {stderr}");
        assert!(
            stderr.contains(option),
            "{bin} {args:?}: the error names {option}: {stderr}"
        );
    }
}
