//! The repository keeps its promises: README's two commands, .ci/run running the README's test
//! command, the deployment units naming the real binaries.

fn read(rel: &str) -> String {
    std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(rel))
        .unwrap_or_else(|e| panic!("{rel}: {e}"))
}

#[test]
fn ci_runs_exactly_the_readme_test_command() {
    let readme = read("README.md");
    let ci = read(".ci/run");
    let test_cmd = "cargo test --workspace --release";
    assert!(
        readme.contains(&format!("    {test_cmd}\n")),
        "README does not give the test command"
    );
    assert!(
        readme.contains("    cargo run --release\n"),
        "README does not give the run command"
    );
    let last = ci
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .expect("ci");
    assert_eq!(last.trim(), test_cmd);
    assert!(
        ci.contains("cargo fmt --all -- --check")
            && ci.contains("cargo clippy --workspace --all-targets -- -D warnings")
    );
}

#[test]
fn systemd_units_start_the_real_binaries() {
    for (unit, bin) in [
        ("springwatch-producer.service", "springwatch-producer"),
        ("springwatch-estimator.service", "springwatch-estimator"),
        ("springwatch-alarm.service", "springwatch-alarm"),
        ("springwatch-mqtt.service", "springwatch-mqtt"),
        ("springwatch-hmi.service", "springwatch-hmi"),
    ] {
        let text = read(&format!("configs/systemd/{unit}"));
        assert!(text.contains(&format!("/opt/springwatch/bin/{bin} --prefix")), "{unit}");
        assert!(text.contains("Restart=always"), "{unit}");
        // The processes send READY=1 and watchdog pings (wire::watchdog).
        assert!(text.contains("Type=notify") && text.contains("WatchdogSec="), "{unit}");
        assert!(
            !text.contains("PrivateTmp=true"),
            "{unit}: iceoryx2 needs the shared /tmp"
        );
    }
    assert!(read("configs/systemd/springwatch.target").contains("springwatch-alarm.service"));
}
