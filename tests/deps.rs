//! The estimator, the alarm, the MQTT bridge and the HMI never see the producer's ground truth: none
//! depends on the producer crate, none enables the wire crate's `ground-truth` feature, and no
//! source tree of theirs names the truth types.

use std::process::Command;

/// The workspace's own manifests as cargo reads them (`--no-deps`: the declared dependencies with
/// their features, without resolving the lock file, so nothing has to be in cargo's cache and
/// nothing is fetched — a full `cargo metadata` needs every locked crate, other platforms'
/// included).
fn metadata() -> serde_json::Value {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("json")
}

#[test]
fn estimator_and_alarm_cannot_reach_the_ground_truth() {
    let m = metadata();
    let packages = m["packages"].as_array().expect("packages");
    for name in [
        "springwatch-estimator",
        "springwatch-alarm",
        "springwatch-mqtt",
        "springwatch-hmi",
    ] {
        let p = packages
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("{name} not in the workspace"));
        for d in p["dependencies"].as_array().expect("deps") {
            let dep = d["name"].as_str().expect("name");
            assert_ne!(
                dep, "springwatch-producer",
                "{name} depends on the producer (which holds the truth)"
            );
            if dep == "springwatch-wire" {
                let features: Vec<&str> = d["features"]
                    .as_array()
                    .expect("features")
                    .iter()
                    .filter_map(|f| f.as_str())
                    .collect();
                assert!(
                    !features.contains(&"ground-truth"),
                    "{name} enables wire's ground-truth feature"
                );
            }
        }
    }
    // And the source trees do not name the truth.
    for dir in ["estimator/src", "alarm/src", "mqtt/src", "hmi/src"] {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
        let mut stack = vec![root];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).expect("dir") {
                let p = e.expect("entry").path();
                if p.is_dir() {
                    stack.push(p);
                } else if p.extension().is_some_and(|x| x == "rs") {
                    let text = std::fs::read_to_string(&p).expect("read");
                    for banned in ["GroundTruth", "wire::truth", "TruthSnapshot", "springwatch_producer"] {
                        assert!(!text.contains(banned), "{} names {banned}", p.display());
                    }
                }
            }
        }
    }
}
