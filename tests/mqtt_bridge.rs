//! The Sparkplug B bridge against a real mosquitto broker, with a Sparkplug host in Rust and an
//! independent decoder (mosquitto_sub capturing the raw payloads, protoc decoding them).

mod common;
mod sparkplug;

use std::collections::{BTreeMap, HashMap};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::Run;
use sparkplug::{
    Host, Mosquitto, Received, V, assert_seq_continuous, bd_seq, device_points, write_metric, write_metrics,
};
use springwatch_mqtt::sparkplug_b::payload::metric;

const GROUP: &str = "plant1";
const NODE: &str = "edge-test";
const DEVICE: &str = "slk3661w";

/// `mosquitto_sub` printing every payload in hex: the independent capture.
struct Capture {
    child: std::process::Child,
    path: std::path::PathBuf,
}

impl Capture {
    fn start(port: u16, path: std::path::PathBuf) -> Capture {
        let out = std::fs::File::create(&path).expect("capture file");
        let child = Command::new("mosquitto_sub")
            .args([
                "-h",
                "127.0.0.1",
                "-p",
                &port.to_string(),
                "-t",
                "spBv1.0/#",
                "-F",
                "%t %x",
                "-q",
                "1",
            ])
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(Stdio::null())
            .spawn()
            .expect("mosquitto_sub (.ci/run installs mosquitto-clients)");
        std::thread::sleep(Duration::from_millis(300));
        Capture { child, path }
    }

    fn lines(&self) -> Vec<(String, Vec<u8>)> {
        std::fs::read_to_string(&self.path)
            .unwrap_or_default()
            .lines()
            .filter_map(|l| l.split_once(' '))
            .map(|(t, h)| (t.to_string(), hex::decode(h.trim()).expect("hex payload")))
            .collect()
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One metric as `protoc --decode` prints it.
#[derive(Debug, Default, Clone)]
struct Decoded {
    name: Option<String>,
    alias: Option<u64>,
    double: Option<f64>,
    string: Option<String>,
}

/// Decodes a payload with protoc (C++ protobuf, not prost) against the schema file.
fn protoc_decode(payload: &[u8]) -> Vec<Decoded> {
    let proto_dir = common::repo().join("mqtt/proto");
    let mut child = Command::new("protoc")
        .arg("--decode=org.eclipse.tahu.protobuf.Payload")
        .arg("-I")
        .arg(&proto_dir)
        .arg("sparkplug_b.proto")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("protoc (.ci/run installs protobuf-compiler)");
    {
        use std::io::Write;
        let mut stdin = child.stdin.take().expect("stdin");
        stdin.write_all(payload).expect("write payload");
    }
    let out = child.wait_with_output().expect("protoc");
    assert!(out.status.success(), "protoc: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).expect("utf-8");
    let mut metrics = Vec::new();
    for block in text.split("metrics {").skip(1) {
        let mut d = Decoded::default();
        for line in block.lines().map(str::trim) {
            if let Some(v) = line.strip_prefix("name: ") {
                d.name = Some(v.trim_matches('"').to_string());
            } else if let Some(v) = line.strip_prefix("alias: ") {
                d.alias = v.parse().ok();
            } else if let Some(v) = line.strip_prefix("double_value: ") {
                d.double = v.parse().ok();
            } else if let Some(v) = line.strip_prefix("string_value: ") {
                d.string = Some(v.trim_matches('"').to_string());
            }
        }
        metrics.push(d);
    }
    metrics
}

/// The metric names README's tables document, with the placeholders filled in for this screen.
fn documented_metrics() -> (Vec<String>, Vec<String>) {
    let readme = std::fs::read_to_string(common::repo().join("README.md")).expect("README.md");
    let section = readme
        .split("## SCADA over MQTT (Sparkplug B)")
        .nth(1)
        .and_then(|s| s.split("\n## ").next())
        .expect("README section SCADA over MQTT");
    let (device, node) = section
        .split_once("The node metrics (NBIRTH):")
        .expect("the node metrics table");
    let names = |table: &str| -> Vec<String> {
        table
            .lines()
            .filter_map(|l| l.strip_prefix("| `"))
            .filter_map(|l| l.split_once('`'))
            .map(|(name, _)| name.to_string())
            .collect()
    };
    let expand = |name: &str| -> Vec<String> {
        let mut out = vec![name.to_string()];
        for (placeholder, values) in [
            ("<group>", &["k1y", "k2y", "k3y", "k4y"][..]),
            (
                "<source>",
                &["k1y", "stream", "sensor:2y", "process:estimator", "modes"][..],
            ),
            ("<process>", &["producer", "estimator", "alarm"][..]),
        ] {
            out = out
                .iter()
                .flat_map(|n| {
                    if n.contains(placeholder) {
                        values.iter().map(|v| n.replace(placeholder, v)).collect()
                    } else {
                        vec![n.clone()]
                    }
                })
                .collect();
        }
        out
    };
    let device: Vec<String> = names(device).iter().flat_map(|n| expand(n)).collect();
    let node: Vec<String> = names(node).iter().flat_map(|n| expand(n)).collect();
    assert!(
        device.len() > 30 && node.len() == 4,
        "README tables: {device:?} {node:?}"
    );
    (device, node)
}

fn first(received: &[Received], kind: &str) -> usize {
    received
        .iter()
        .position(|r| r.kind() == kind)
        .unwrap_or_else(|| panic!("no {kind}"))
}

fn state_seen(received: &[Received], source: &str, state: &str) -> bool {
    device_points(received)
        .iter()
        .any(|p| p.name == format!("Alarms/{source}/State") && p.value == V::S(state.into()))
}

/// `springwatch run --mqtt` on the demo: births with every documented metric, k1y's stiffness
/// falling and its alarm raised, a host's DCMD acknowledge journalled with the operator's
/// name, seq continuous, the clean stop's NDEATH; and the same bytes decoded by protoc.
#[test]
fn run_with_mqtt_publishes_the_documented_metrics_the_break_and_takes_an_acknowledge() {
    let mut run = Run::new("mqtt-run");
    let mosquitto = Mosquitto::start(&run.dir, "allow_anonymous true");
    let host = Host::connect(mosquitto.port, "test-host", false, None);
    let capture = Capture::start(mosquitto.port, run.path("raw.txt"));
    let journal = run.path("alarms.jsonl");
    let logs = run.path("logs");
    let url = mosquitto.url();
    let pipeline = run.spawn(
        "run",
        "springwatch",
        &[
            "run",
            "--speed",
            "3",
            "--mqtt",
            &url,
            "--mqtt-group",
            GROUP,
            "--mqtt-node",
            NODE,
            "--journal",
            journal.to_str().expect("path"),
            "--log-dir",
            logs.to_str().expect("path"),
        ],
    );
    host.wait_for("the births", Duration::from_secs(30), |r| {
        r.iter().any(|m| m.kind() == "DBIRTH")
    });
    host.wait_for("k1y unacknowledged", Duration::from_secs(60), |r| {
        state_seen(r, "k1y", "unacknowledged")
    });
    let dcmd = format!("spBv1.0/{GROUP}/DCMD/{NODE}/{DEVICE}");
    host.publish(
        &dcmd,
        write_metrics(vec![
            ("Alarms/k1y/Acknowledge", metric::Value::BooleanValue(true)),
            ("Operator", metric::Value::StringValue("maria".into())),
        ]),
    );
    host.wait_for("k1y acknowledged", Duration::from_secs(20), |r| {
        state_seen(r, "k1y", "acknowledged")
    });
    // Shelved for an hour, then unshelved, by the same means.
    host.publish(
        &dcmd,
        write_metrics(vec![
            ("Operator", metric::Value::StringValue("maria".into())),
            ("Alarms/k1y/Shelve", metric::Value::LongValue(3600)),
        ]),
    );
    host.wait_for("k1y shelved", Duration::from_secs(10), |r| {
        state_seen(r, "k1y", "shelved")
    });
    host.publish(
        &dcmd,
        write_metrics(vec![
            ("Alarms/k1y/Unshelve", metric::Value::BooleanValue(true)),
            ("Operator", metric::Value::StringValue("maria".into())),
        ]),
    );
    host.wait_for("k1y unshelved", Duration::from_secs(10), |r| {
        let states: Vec<V> = device_points(r)
            .into_iter()
            .filter(|p| p.name == "Alarms/k1y/State" && r[p.message].kind() == "DDATA")
            .map(|p| p.value)
            .collect();
        states.last().is_some_and(|s| *s != V::S("shelved".into())) && states.contains(&V::S("shelved".into()))
    });
    // An action without the operator's name is refused and never applied.
    host.publish(&dcmd, write_metric("Alarms/k1y/Shelve", metric::Value::LongValue(60)));
    let status = run.wait(pipeline, Duration::from_secs(90));
    assert!(status.success(), "springwatch run: {}", run.stdout("run"));
    host.wait_for("the NDEATH of the clean stop", Duration::from_secs(10), |r| {
        r.iter().any(|m| m.kind() == "NDEATH")
    });
    let received = host.snapshot();

    // The births: every documented metric, declared with an alias.
    let nbirth = &received[first(&received, "NBIRTH")];
    let dbirth = &received[first(&received, "DBIRTH")];
    let (device_names, node_names) = documented_metrics();
    let declared = |r: &Received| -> HashMap<String, u64> {
        r.payload
            .metrics
            .iter()
            .map(|m| (m.name.clone().expect("named in a birth"), m.alias.expect("alias")))
            .collect()
    };
    let (node_declared, device_declared) = (declared(nbirth), declared(dbirth));
    for n in &node_names {
        assert!(node_declared.contains_key(n), "NBIRTH lacks {n}");
    }
    for n in &device_names {
        assert!(device_declared.contains_key(n), "DBIRTH lacks the documented {n}");
    }
    assert_eq!(
        bd_seq(nbirth),
        bd_seq(&received[first(&received, "NDEATH")]),
        "NDEATH's bdSeq"
    );
    assert_seq_continuous(&received, NODE, 0, received.len());

    // The break: k1y falls 20 %, and every data metric goes by alias only.
    let points = device_points(&received);
    let k1y: Vec<f64> = points
        .iter()
        .filter(|p| p.name == "Springs/k1y/Stiffness")
        .filter_map(|p| if let V::D(x) = p.value { Some(x) } else { None })
        .collect();
    let (before, after) = (k1y[0], *k1y.last().expect("values"));
    assert!(after < 0.85 * before, "k1y {before} → {after}");
    assert!(
        received
            .iter()
            .filter(|r| r.kind() == "DDATA")
            .flat_map(|r| &r.payload.metrics)
            .all(|m| m.name.is_none() && m.alias.is_some() && m.timestamp.is_some()),
        "DDATA by alias, each metric with its timestamp"
    );
    let mass = points.iter().filter(|p| p.name == "Load/Mass").count();
    assert!(mass >= 2, "the load mass is published ({mass} values)");

    // The acknowledge is journalled with the operator's name.
    let journalled = std::fs::read_to_string(&journal).expect("journal");
    for action in ["ack", "shelve", "unshelve"] {
        assert!(
            common::journalled(&journal, "k1y", action, "maria"),
            "no {action} by maria in the journal:\n{journalled}"
        );
    }
    let shelves = journalled
        .lines()
        .filter(|l| l.contains("\"action\":\"shelve\""))
        .count();
    assert_eq!(shelves, 1, "the shelve without an operator was not applied");
    let bridge_log = std::fs::read_to_string(logs.join("mqtt-1.log")).expect("bridge log");
    assert!(bridge_log.contains("`Operator`"), "the refusal names what is missing");

    // The independent decoder sees the same: births by name, k1y falling, its state raised.
    let raw = capture.lines();
    let mut aliases: HashMap<u64, String> = HashMap::new();
    let mut k1y_raw = Vec::new();
    let mut states = Vec::new();
    for (topic, bytes) in &raw {
        let kind = topic.split('/').nth(2).unwrap_or("");
        let decoded = protoc_decode(bytes);
        if kind == "DBIRTH" {
            for d in &decoded {
                aliases.insert(d.alias.expect("alias"), d.name.clone().expect("name"));
            }
        }
        if kind == "DDATA" {
            for d in decoded {
                let name = d.alias.and_then(|a| aliases.get(&a)).cloned().unwrap_or_default();
                if name == "Springs/k1y/Stiffness" {
                    k1y_raw.extend(d.double);
                }
                if name == "Alarms/k1y/State" {
                    states.extend(d.string);
                }
            }
        }
    }
    for n in &device_names {
        assert!(aliases.values().any(|a| a == n), "protoc: DBIRTH lacks {n}");
    }
    assert!(
        k1y_raw.len() >= 2 && *k1y_raw.last().expect("k1y") < 0.85 * k1y_raw[0],
        "protoc: k1y {k1y_raw:?}"
    );
    assert!(
        states.iter().any(|s| s == "unacknowledged") && states.iter().any(|s| s == "acknowledged"),
        "protoc: k1y states {states:?}"
    );
    drop(capture);
    drop(mosquitto);
    run.finish();
}

/// A scenario with two breaks 20 s apart, long enough for an outage in between.
const TWO_BREAKS: &str = r#"
name = "two-breaks"
seed = 7
sample_rate_hz = 10240
frame_len = 256
[[phase]]
kind = "run-up"
duration_s = 8.0
[[phase]]
kind = "steady"
duration_s = 112.0
[[spring_change]]
spring = "k1y"
at_s = 30.0
factor = 0.8
[[spring_change]]
spring = "k3y"
at_s = 50.0
factor = 0.8
"#;

/// The broker is SIGKILLed during the breaks and comes back after `SPRINGWATCH_OUTAGE_S` (20 s
/// by default) of wall time; an operator acknowledges k1y meanwhile, and the bridge itself is
/// SIGKILLed (the launcher restarts it). The host, on a
/// persistent session, sees a new birth with the next bdSeq, and every alarm transition of the
/// journal exactly once, those of the outage as historical and in order; seq is continuous
/// after each birth.
#[test]
fn a_broker_outage_during_the_breaks_loses_no_alarm_transition() {
    let outage = Duration::from_secs_f64(
        std::env::var("SPRINGWATCH_OUTAGE_S")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(20.0),
    );
    let mut run = Run::new("mqtt-outage");
    let persist = run.path("broker");
    std::fs::create_dir_all(&persist).expect("broker dir");
    let mut mosquitto = Mosquitto::start(
        &run.dir,
        &format!(
            "allow_anonymous true\npersistence true\npersistence_location {}/\nautosave_interval 1\n\
             queue_qos0_messages true\nmax_queued_messages 0\n",
            persist.display()
        ),
    );
    let host = Host::connect(mosquitto.port, "outage-host", true, None);
    let scenario = run.path("two-breaks.toml");
    std::fs::write(&scenario, TWO_BREAKS).expect("scenario");
    let settings = run.path("pipeline.toml");
    std::fs::write(&settings, "[mqtt]\nreconnect_max_s = 1.0\nkeep_alive_s = 2.0\n").expect("settings");
    let journal = run.path("alarms.jsonl");
    let logs = run.path("logs");
    let pid_file = run.path("pids.json");
    let url = mosquitto.url();
    let speed = 120.0 / (outage.as_secs_f64() + 40.0);
    let pipeline = run.spawn(
        "run",
        "springwatch",
        &[
            "run",
            "--scenario",
            scenario.to_str().expect("path"),
            "--speed",
            &format!("{speed:.3}"),
            "--config",
            settings.to_str().expect("path"),
            "--mqtt",
            &url,
            "--mqtt-group",
            GROUP,
            "--mqtt-node",
            NODE,
            "--journal",
            journal.to_str().expect("path"),
            "--log-dir",
            logs.to_str().expect("path"),
            "--pid-file",
            pid_file.to_str().expect("path"),
        ],
    );
    host.wait_for("the births", Duration::from_secs(30), |r| {
        r.iter().any(|m| m.kind() == "DBIRTH")
    });
    // The outage begins 5 s of plant time before the first break, and lasts past the second.
    let first_birth = Instant::now();
    let kill_at = first_birth + Duration::from_secs_f64(20.0 / speed);
    std::thread::sleep(kill_at.saturating_duration_since(Instant::now()));
    mosquitto.kill();
    let killed = Instant::now();
    let killed_unix_ms = springwatch_mqtt::process::wall_ms();
    // The operator acknowledges k1y while the broker is away (once it is raised).
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let out = run.output(
            "springwatch",
            &["ack", "k1y", "--operator", "olga", "--prefix", &run.prefix],
            Duration::from_secs(10),
        );
        if out.status.success() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "ack: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    // The bridge itself is killed during the outage: what it spooled must survive its restart
    // (the launcher restarts it), and what it missed meanwhile comes from the journal.
    let pids: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&pid_file).expect("pid file")).expect("pids");
    let bridge_pid = pids["mqtt"].as_i64().expect("the bridge's pid") as libc::pid_t;
    // SAFETY: kill(2) on a process of this test's pipeline.
    unsafe {
        libc::kill(bridge_pid, libc::SIGKILL);
    }
    std::thread::sleep((killed + outage).saturating_duration_since(Instant::now()));
    let restored_unix_ms = springwatch_mqtt::process::wall_ms();
    mosquitto.restart();
    let status = run.wait(pipeline, Duration::from_secs(240));
    assert!(status.success(), "springwatch run: {}", run.stdout("run"));
    host.wait_for("the NDEATH of the clean stop", Duration::from_secs(15), |r| {
        r.iter().filter(|m| m.kind() == "NBIRTH").count() >= 2 && r.last().is_some_and(|m| m.kind() == "NDEATH")
    });
    let received = host.snapshot();
    // Two births, the second with a later bdSeq (it goes up with every CONNECT, and the bridge
    // tried several during the outage).
    let births: Vec<usize> = (0..received.len())
        .filter(|&i| received[i].kind() == "NBIRTH")
        .collect();
    assert_eq!(births.len(), 2, "one birth per connection");
    let (b0, b1) = (
        bd_seq(&received[births[0]]).expect("bdSeq"),
        bd_seq(&received[births[1]]).expect("bdSeq"),
    );
    assert!(b1 != b0, "bdSeq of the reconnection: {b0} then {b1}");
    let before_kill = received.iter().position(|r| r.at >= killed).unwrap_or(received.len());
    assert_seq_continuous(&received, NODE, births[0], before_kill.min(births[1]));
    assert_seq_continuous(&received, NODE, births[1], received.len());

    // Every journalled transition exactly once in the data messages.
    let journalled: Vec<serde_json::Value> = std::fs::read_to_string(&journal)
        .expect("journal")
        .lines()
        .map(|l| serde_json::from_str(l).expect("journal line"))
        .collect();
    let journal_seqs: Vec<u64> = journalled.iter().map(|t| t["seq"].as_u64().expect("seq")).collect();
    let points = device_points(&received);
    let mut seen: BTreeMap<u64, (usize, bool)> = BTreeMap::new();
    let mut historical_order = Vec::new();
    for p in points.iter().filter(|p| p.name.ends_with("/JournalSeq")) {
        if received[p.message].kind() != "DDATA" {
            continue;
        }
        let V::L(seq) = p.value else { continue };
        let e = seen.entry(seq).or_insert((0, p.historical));
        e.0 += 1;
        if p.historical {
            historical_order.push(seq);
        }
    }
    let duplicated: Vec<u64> = seen.iter().filter(|(_, (n, _))| *n > 1).map(|(s, _)| *s).collect();
    let missing: Vec<u64> = journal_seqs.iter().filter(|s| !seen.contains_key(s)).copied().collect();
    let detail = |seqs: &[u64]| -> Vec<String> {
        journalled
            .iter()
            .filter(|t| seqs.contains(&t["seq"].as_u64().unwrap_or(u64::MAX)))
            .map(|t| format!("{} {} {} at {} ms", t["seq"], t["source"], t["state"], t["unix_ms"]))
            .collect()
    };
    assert!(
        missing.is_empty() && duplicated.is_empty(),
        "missing {:?}, duplicated {:?}; outage {killed_unix_ms}–{restored_unix_ms} ms",
        detail(&missing),
        detail(&duplicated)
    );
    assert!(
        historical_order.windows(2).all(|w| w[0] < w[1]),
        "historical order {historical_order:?}"
    );
    // Those of the outage came as historical, among them both breaks and olga's acknowledge.
    let in_outage: Vec<&serde_json::Value> = journalled
        .iter()
        .filter(|t| {
            let ms = t["unix_ms"].as_u64().expect("unix_ms");
            ms > killed_unix_ms + 500 && ms < restored_unix_ms
        })
        .collect();
    for t in &in_outage {
        let seq = t["seq"].as_u64().expect("seq");
        assert!(
            seen[&seq].1,
            "transition {seq} of the outage not flagged historical: {t}"
        );
    }
    let sources: Vec<(&str, &str)> = in_outage
        .iter()
        .map(|t| (t["source"].as_str().unwrap_or(""), t["action"].as_str().unwrap_or("")))
        .collect();
    for expected in [("k1y", "condition"), ("k1y", "ack"), ("k3y", "condition")] {
        assert!(
            sources.contains(&expected),
            "{expected:?} not in the outage: {sources:?}"
        );
    }
    assert!(
        journalled.iter().any(|t| t["operator"] == "olga"),
        "olga's acknowledge journalled"
    );
    // The restarted bridge (its second run) sent the spool of the first as historical data.
    let bridge: serde_json::Value = serde_json::from_str(
        std::fs::read_to_string(logs.join("mqtt-2.out"))
            .expect("the restarted bridge's output")
            .lines()
            .last()
            .expect("summary"),
    )
    .expect("bridge summary");
    assert_eq!(bridge["spool_pending"], 0, "the spool is empty at the end: {bridge}");
    assert!(bridge["historical_messages"].as_u64() > Some(0), "{bridge}");
    drop(mosquitto);
    run.finish();
}

/// The will announces a killed bridge with its bdSeq; a restart births with the next one; a
/// host's rebirth request is honoured; a wrong password is refused by name.
#[test]
fn the_will_announces_a_killed_bridge_and_a_wrong_password_is_refused_by_name() {
    let mut run = Run::new("mqtt-will");
    let passwd = run.path("passwd");
    let made = Command::new("mosquitto_passwd")
        .args(["-b", "-c", passwd.to_str().expect("path"), "edge", "s3cret"])
        .status()
        .expect("mosquitto_passwd (.ci/run installs mosquitto)");
    assert!(made.success());
    let mosquitto = Mosquitto::start(
        &run.dir,
        &format!("allow_anonymous false\npassword_file {}\n", passwd.display()),
    );
    let host = Host::connect(mosquitto.port, "will-host", false, Some(("edge", "s3cret")));
    let (good, bad) = (run.path("good.pw"), run.path("bad.pw"));
    std::fs::write(&good, "s3cret\n").expect("password file");
    std::fs::write(&bad, "guess\n").expect("password file");
    let url = mosquitto.url();
    let spool = run.path("spool.jsonl");
    let journal = run.path("alarms.jsonl");
    let bridge = |run: &mut Run, label: &str, pw: &std::path::Path| {
        run.spawn(
            label,
            "springwatch-mqtt",
            &[
                "--mqtt",
                &url,
                "--mqtt-group",
                GROUP,
                "--mqtt-node",
                NODE,
                "--mqtt-user",
                "edge",
                "--mqtt-password-file",
                pw.to_str().expect("path"),
                "--spool",
                spool.to_str().expect("path"),
                "--journal",
                journal.to_str().expect("path"),
            ],
        )
    };
    // A wrong password: refused, and the log says why.
    let refused = bridge(&mut run, "refused", &bad);
    let start = Instant::now();
    while !run.stderr("refused").contains("refused the connection") {
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "no refusal logged: {}",
            run.stderr("refused")
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let log = run.stderr("refused");
    assert!(log.contains("user name or password"), "{log}");
    run.signal(refused, libc::SIGTERM);
    run.wait(refused, Duration::from_secs(10));
    assert!(
        host.snapshot().iter().all(|r| r.kind() != "NBIRTH"),
        "no birth without a login"
    );

    // The right one: births.
    let first = bridge(&mut run, "bridge-1", &good);
    host.wait_for("the births", Duration::from_secs(15), |r| {
        r.iter().any(|m| m.kind() == "DBIRTH")
    });
    let b0 = bd_seq(&host.snapshot()[first_of(&host, "NBIRTH")]).expect("bdSeq");
    // A rebirth request: the births again, same bdSeq, seq from 0.
    host.publish(
        &format!("spBv1.0/{GROUP}/NCMD/{NODE}"),
        write_metric("Node Control/Rebirth", metric::Value::BooleanValue(true)),
    );
    host.wait_for("the rebirth", Duration::from_secs(10), |r| {
        r.iter().filter(|m| m.kind() == "DBIRTH").count() == 2
    });
    let births: Vec<Received> = host.snapshot().into_iter().filter(|r| r.kind() == "NBIRTH").collect();
    assert_eq!(bd_seq(&births[1]), Some(b0));
    assert_eq!(births[1].payload.seq, Some(0));
    // SIGKILL: the broker publishes the will, the NDEATH with the same bdSeq.
    run.signal(first, libc::SIGKILL);
    run.wait(first, Duration::from_secs(10));
    host.wait_for("the will", Duration::from_secs(10), |r| {
        r.iter().any(|m| m.kind() == "NDEATH")
    });
    let death = host.snapshot()[first_of(&host, "NDEATH")].clone();
    assert_eq!(bd_seq(&death), Some(b0), "the will's bdSeq");
    assert_eq!(death.payload.seq, None, "an NDEATH carries no seq");
    // Restarted: the next bdSeq.
    let second = bridge(&mut run, "bridge-2", &good);
    host.wait_for("the births after the restart", Duration::from_secs(15), |r| {
        r.iter().filter(|m| m.kind() == "NBIRTH").count() == 3
    });
    let last_birth = host
        .snapshot()
        .into_iter()
        .rfind(|r| r.kind() == "NBIRTH")
        .expect("birth");
    assert_eq!(bd_seq(&last_birth), Some((b0 + 1) % 256));
    run.signal(second, libc::SIGTERM);
    assert!(
        run.wait(second, Duration::from_secs(10)).success(),
        "{}",
        run.stderr("bridge-2")
    );
    drop(mosquitto);
    run.finish();
}

fn first_of(host: &Host, kind: &str) -> usize {
    first(&host.snapshot(), kind)
}

/// Runs openssl with these arguments in `dir`.
fn openssl(dir: &std::path::Path, args: &[&str]) {
    let out = Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .expect("openssl (.ci/run installs it)");
    assert!(
        out.status.success(),
        "openssl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A CA and a broker certificate for 127.0.0.1 signed by it, in `dir`.
fn make_certificates(dir: &std::path::Path) {
    let days = ["-days", "2"];
    openssl(
        dir,
        &[
            &[
                "req",
                "-x509",
                "-newkey",
                "rsa:2048",
                "-nodes",
                "-keyout",
                "ca.key",
                "-out",
                "ca.crt",
                "-subj",
                "/CN=springwatch test CA",
            ][..],
            &days,
        ]
        .concat(),
    );
    openssl(
        dir,
        &[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "broker.key",
            "-out",
            "broker.csr",
            "-subj",
            "/CN=127.0.0.1",
        ],
    );
    std::fs::write(dir.join("ext.cnf"), "subjectAltName=IP:127.0.0.1,DNS:localhost\n").expect("ext.cnf");
    openssl(
        dir,
        &[
            &[
                "x509",
                "-req",
                "-in",
                "broker.csr",
                "-CA",
                "ca.crt",
                "-CAkey",
                "ca.key",
                "-CAcreateserial",
                "-out",
                "broker.crt",
                "-extfile",
                "ext.cnf",
            ][..],
            &days,
        ]
        .concat(),
    );
    // Another CA, which did not sign the broker's certificate.
    openssl(
        dir,
        &[
            &[
                "req",
                "-x509",
                "-newkey",
                "rsa:2048",
                "-nodes",
                "-keyout",
                "other.key",
                "-out",
                "other.crt",
                "-subj",
                "/CN=another CA",
            ][..],
            &days,
        ]
        .concat(),
    );
}

/// TLS through rustls with the broker's CA file: births arrive; with another CA the bridge says
/// the certificate is not trusted. With a primary host configured, nothing is published until
/// that host's STATE is online.
#[test]
fn tls_with_a_ca_file_and_a_primary_host_gate() {
    let mut run = Run::new("mqtt-tls");
    make_certificates(&run.dir);
    let tls_port = sparkplug::free_port();
    let d = run.dir.display().to_string();
    let mosquitto = Mosquitto::start(
        &run.dir,
        &format!(
            "allow_anonymous true\nlistener {tls_port} 127.0.0.1\ncafile {d}/ca.crt\ncertfile {d}/broker.crt\nkeyfile {d}/broker.key\n"
        ),
    );
    let host = Host::connect(mosquitto.port, "tls-host", false, None);
    let tls_url = format!("mqtts://127.0.0.1:{tls_port}");
    let ca = run.path("ca.crt");
    let other = run.path("other.crt");
    let journal = run.path("alarms.jsonl");
    let bridge = |run: &mut Run, label: &str, ca: &std::path::Path, node: &str, extra: &[&str]| {
        let spool = run.path(&format!("{label}.spool.jsonl"));
        let mut args = vec![
            "--mqtt".to_string(),
            tls_url.clone(),
            "--mqtt-group".into(),
            GROUP.into(),
            "--mqtt-node".into(),
            node.into(),
            "--mqtt-ca".into(),
            ca.display().to_string(),
            "--spool".into(),
            spool.display().to_string(),
            "--journal".into(),
            journal.display().to_string(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        run.spawn(label, "springwatch-mqtt", &args)
    };
    // The right CA: births over TLS.
    let trusted = bridge(&mut run, "trusted", &ca, "edge-tls", &[]);
    host.wait_for("births over TLS", Duration::from_secs(15), |r| {
        r.iter().any(|m| m.kind() == "DBIRTH" && m.topic.contains("/edge-tls/"))
    });
    run.signal(trusted, libc::SIGTERM);
    assert!(
        run.wait(trusted, Duration::from_secs(10)).success(),
        "{}",
        run.stderr("trusted")
    );
    // Another CA: refused, and the log says why.
    let untrusted = bridge(&mut run, "untrusted", &other, "edge-untrusted", &[]);
    let start = Instant::now();
    while !run.stderr("untrusted").to_lowercase().contains("certificate") {
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "no certificate error logged: {}",
            run.stderr("untrusted")
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    run.signal(untrusted, libc::SIGTERM);
    run.wait(untrusted, Duration::from_secs(10));
    assert!(host.snapshot().iter().all(|r| !r.topic.contains("/edge-untrusted")));
    // A primary host: silence until its STATE is online.
    let settings = run.path("pipeline.toml");
    std::fs::write(&settings, "[mqtt]\nprimary_host = \"scada\"\n").expect("settings");
    let gated = bridge(
        &mut run,
        "gated",
        &ca,
        "edge-gated",
        &["--config", settings.to_str().expect("path")],
    );
    let start = Instant::now();
    while !run.stderr("gated").contains("connected to the broker") {
        assert!(start.elapsed() < Duration::from_secs(15), "{}", run.stderr("gated"));
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(1));
    assert!(
        host.snapshot().iter().all(|r| !r.topic.contains("/edge-gated")),
        "published before the primary host was online"
    );
    host.publish_retained("spBv1.0/STATE/scada", br#"{"online":true,"timestamp":1}"#.to_vec());
    host.wait_for("births once the primary host is online", Duration::from_secs(10), |r| {
        r.iter()
            .any(|m| m.kind() == "NBIRTH" && m.topic.contains("/edge-gated"))
    });
    run.signal(gated, libc::SIGTERM);
    assert!(
        run.wait(gated, Duration::from_secs(10)).success(),
        "{}",
        run.stderr("gated")
    );
    drop(mosquitto);
    run.finish();
}

/// One journal line: `source` going to `state` as transition `seq`.
fn journal_line(seq: u64, source: &str, state: &str, unix_ms: u64) -> String {
    format!(
        "{{\"seq\":{seq},\"kind\":\"spring\",\"source\":\"{source}\",\"state\":\"{state}\",\"previous_state\":\"normal\",\
         \"priority\":\"warning\",\"action\":\"condition\",\"operator\":\"\",\"message\":\"{source} {state}\",\"loss\":0.1,\
         \"loss_sigma\":0.01,\"loss_bound\":0.08,\"first_crossed_s\":1.0,\"first_crossed_unix_ms\":{unix_ms},\"t_s\":{seq}.0,\
         \"unix_ms\":{unix_ms},\"shelved_until_unix_ms\":0,\"opinion\":\"none\",\"opinion_agrees\":true,\"active\":true,\
         \"acknowledged\":false,\"input_seq\":0}}\n"
    )
}

/// Transitions journalled while the bridge was down (after the mark it keeps beside its spool)
/// reach the host once, in order, as historical data; a restart does not send them again.
#[test]
fn transitions_journalled_while_the_bridge_was_down_reach_the_host_as_historical() {
    let mut run = Run::new("mqtt-catch-up");
    let mosquitto = Mosquitto::start(&run.dir, "allow_anonymous true");
    let host = Host::connect(mosquitto.port, "catch-up-host", false, None);
    let journal = run.path("alarms.jsonl");
    let spool = run.path("spool.jsonl");
    let states = [
        "unacknowledged",
        "acknowledged",
        "returned-to-normal-unacknowledged",
        "unacknowledged",
        "acknowledged",
    ];
    let text: String = states
        .iter()
        .enumerate()
        .map(|(i, s)| journal_line(i as u64, "k2y", s, 1_800_000_000_000 + i as u64))
        .collect();
    std::fs::write(&journal, text).expect("journal");
    // The bridge had taken transitions 0 and 1 before it went down.
    std::fs::write(spool.with_extension("journal-seq"), "1\n").expect("mark");
    let url = mosquitto.url();
    let args = [
        "--mqtt",
        url.as_str(),
        "--mqtt-group",
        GROUP,
        "--mqtt-node",
        NODE,
        "--spool",
        spool.to_str().expect("path"),
        "--journal",
        journal.to_str().expect("path"),
    ];
    let bridge = run.spawn("bridge-1", "springwatch-mqtt", &args);
    let journal_seqs = |r: &[Received]| -> Vec<(u64, bool)> {
        device_points(r)
            .iter()
            .filter(|p| p.name == "Alarms/k2y/JournalSeq" && r[p.message].kind() == "DDATA")
            .filter_map(|p| {
                if let V::L(s) = p.value {
                    Some((s, p.historical))
                } else {
                    None
                }
            })
            .collect()
    };
    host.wait_for("the missed transitions", Duration::from_secs(15), |r| {
        journal_seqs(r).len() >= 3
    });
    std::thread::sleep(Duration::from_millis(500));
    let received = host.snapshot();
    assert_eq!(journal_seqs(&received), vec![(2, true), (3, true), (4, true)]);
    let birth_state = device_points(&received)
        .into_iter()
        .find(|p| p.name == "Alarms/k2y/State" && received[p.message].kind() == "DBIRTH")
        .expect("k2y in the birth");
    assert_eq!(
        birth_state.value,
        V::S("acknowledged".into()),
        "the birth carries the journal's last state"
    );
    run.signal(bridge, libc::SIGTERM);
    assert!(
        run.wait(bridge, Duration::from_secs(10)).success(),
        "{}",
        run.stderr("bridge-1")
    );
    // Restarted: nothing new to send.
    let again = run.spawn("bridge-2", "springwatch-mqtt", &args);
    host.wait_for("the second birth", Duration::from_secs(15), |r| {
        r.iter().filter(|m| m.kind() == "DBIRTH").count() == 2
    });
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(journal_seqs(&host.snapshot()).len(), 3, "sent once");
    run.signal(again, libc::SIGTERM);
    assert!(
        run.wait(again, Duration::from_secs(10)).success(),
        "{}",
        run.stderr("bridge-2")
    );
    drop(mosquitto);
    run.finish();
}

/// Issue 18: a plant PC's screens as devices of one edge node (`run --plant --mqtt`), and the
/// plant view on the broker. One NBIRTH for the PC, a DBIRTH per screen; each screen's break
/// under its own device and not the other's. The plant view, started after the edge, asks for a
/// rebirth and then shows both screens with their worst alarm; its acknowledge (a DCMD) lands in
/// that screen's journal only. A frozen bridge (SIGSTOP) makes the node stale, with the time,
/// once the broker gives up on it; thawed, it is born again and no longer stale.
#[test]
fn a_plant_pc_is_one_edge_node_with_a_device_per_screen_and_the_plant_view_sees_it() {
    let mut run = Run::new("mqtt-plant");
    let mosquitto = Mosquitto::start(&run.dir, "allow_anonymous true");
    let host = Host::connect(mosquitto.port, "plant-host", false, None);
    let journals = run.path("journals");
    let plant = common::plant_file(
        &run,
        "area-7",
        &journals,
        &[("deck-a", "break-k1y"), ("deck-b", "break-k3y")],
    );
    let url = mosquitto.url();
    let pids = run.path("pids.json");
    let pipeline = run.spawn(
        "run",
        "springwatch",
        &[
            "run",
            "--plant",
            plant.to_str().expect("path"),
            "--max-speed",
            "--mqtt",
            &url,
            "--mqtt-group",
            GROUP,
            "--stay",
            "--pid-file",
            pids.to_str().expect("path"),
            // The bridge is frozen on purpose below: the launcher's watchdog waits longer.
            "--watchdog-s",
            "120",
        ],
    );
    let of_device = |r: &[Received], device: &str| -> Vec<Received> {
        r.iter()
            .filter(|m| m.topic.ends_with(&format!("/area-7/{device}")))
            .cloned()
            .collect()
    };
    host.wait_for("both breaks under their devices", Duration::from_secs(90), |r| {
        state_seen(&of_device(r, "deck-a"), "k1y", "unacknowledged")
            && state_seen(&of_device(r, "deck-b"), "k3y", "unacknowledged")
    });
    let received = host.snapshot();
    let births: Vec<&str> = received
        .iter()
        .filter(|m| m.kind().ends_with("BIRTH"))
        .map(|m| m.topic.as_str())
        .collect();
    let (nbirth, dbirth_a, dbirth_b) = (
        format!("spBv1.0/{GROUP}/NBIRTH/area-7"),
        format!("spBv1.0/{GROUP}/DBIRTH/area-7/deck-a"),
        format!("spBv1.0/{GROUP}/DBIRTH/area-7/deck-b"),
    );
    assert_eq!(
        births,
        [nbirth.as_str(), dbirth_a.as_str(), dbirth_b.as_str()],
        "one node, two devices"
    );
    assert!(!state_seen(&of_device(&received, "deck-a"), "k3y", "unacknowledged"));
    assert!(!state_seen(&of_device(&received, "deck-b"), "k1y", "unacknowledged"));
    assert_seq_continuous(&received, "area-7", 0, received.len());

    // The plant view, late: the edge's births are past, so it asks for new ones.
    let users = common::web::users_file(&run, "olga", "plant-wide-1");
    let view_port = sparkplug::free_port();
    let view_bind = format!("127.0.0.1:{view_port}");
    // Not a pipeline process (no iceoryx2 prefix): started here, stopped below.
    let mut view = KillOnDrop(
        Command::new(common::bin("springwatch"))
            .args([
                "plant-view",
                "--mqtt",
                &url,
                "--mqtt-group",
                GROUP,
                "--hmi",
                &view_bind,
                "--users",
            ])
            .arg(&users)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(run.path("plant-view.err")).expect("log"))
            .spawn()
            .expect("springwatch plant-view"),
    );
    let view_log = || std::fs::read_to_string(run.path("plant-view.err")).unwrap_or_default();
    let plant = |what: &str, limit: Duration, pred: &dyn Fn(&serde_json::Value) -> bool| -> serde_json::Value {
        let start = Instant::now();
        loop {
            if std::net::TcpStream::connect(("127.0.0.1", view_port)).is_ok() {
                let (code, v) = common::web::get_json(view_port, "/api/plant");
                if code == 200 && pred(&v) {
                    return v;
                }
            }
            assert!(
                start.elapsed() < limit,
                "plant view: no {what} after {limit:?}; {}",
                view_log()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let worst = |v: &serde_json::Value, screen: &str| -> String {
        v["nodes"][0]["screens"]
            .as_array()
            .and_then(|s| s.iter().find(|x| x["name"] == screen))
            .and_then(|x| x["worst_priority"].as_str())
            .unwrap_or("")
            .to_string()
    };
    let v = plant("both screens with their alarms", Duration::from_secs(30), &|v| {
        v["nodes"].as_array().is_some_and(|n| n.len() == 1)
            && worst(v, "deck-a") == "warning"
            && worst(v, "deck-b") == "warning"
    });
    assert_eq!(v["nodes"][0]["node"], "area-7", "{v}");
    assert_eq!(v["nodes"][0]["stale"], false, "{v}");
    assert!(
        host.snapshot()
            .iter()
            .any(|m| m.topic == format!("spBv1.0/{GROUP}/NCMD/area-7")),
        "the plant view asked for a rebirth"
    );
    let common::web::Login { cookie, csrf, .. } = common::web::login(view_port, "olga", "plant-wide-1");
    let auth = format!("Cookie: {cookie}\r\nX-CSRF-Token: {csrf}\r\n");
    let (code, _, body) = common::web::post(view_port, "/api/plant/area-7/deck-b/alarms/k3y/ack", "", "{}");
    assert_eq!(code, 401, "no acknowledge without a login: {body}");
    let (code, _, body) = common::web::post(view_port, "/api/plant/area-7/deck-z/alarms/k3y/ack", &auth, "{}");
    assert_eq!(code, 409, "an unknown screen: {body}");
    let (code, _, body) = common::web::post(view_port, "/api/plant/area-7/deck-b/alarms/k3y/ack", &auth, "{}");
    assert_eq!(code, 200, "{body}");
    host.wait_for("k3y acknowledged on deck-b", Duration::from_secs(20), |r| {
        state_seen(&of_device(r, "deck-b"), "k3y", "acknowledged")
    });

    // The bridge frozen: its link dies at the broker's keep-alive (1.5 × 5 s), the NDEATH
    // follows, and the view marks the node stale from then; thawed, it is born again.
    let bridge_pid = serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(&pids).expect("pids"))
        .expect("pid json")["mqtt"]
        .as_u64()
        .expect("the bridge's pid") as i32;
    // SAFETY: signals to our own grandchild.
    unsafe { libc::kill(bridge_pid, libc::SIGSTOP) };
    let frozen = Instant::now();
    let v = plant("the node stale", Duration::from_secs(20), &|v| {
        v["nodes"][0]["stale"] == true
    });
    let stale_after = frozen.elapsed();
    assert!(v["nodes"][0]["stale_since_unix_ms"].as_u64().is_some(), "{v}");
    assert!(
        v["nodes"][0]["screens"]
            .as_array()
            .expect("screens")
            .iter()
            .all(|s| s["stale"] == true),
        "{v}"
    );
    // The broker declares the link dead at 1.5 × its keep-alive (7.5 s) after the last packet,
    // checked on its own loop (7–12 s seen here); the view shows it at once.
    println!("node stale {:.1} s after the bridge froze", stale_after.as_secs_f64());
    assert!(stale_after <= Duration::from_secs(16), "stale after {stale_after:?}");
    unsafe { libc::kill(bridge_pid, libc::SIGCONT) };
    plant("the node back", Duration::from_secs(40), &|v| {
        v["nodes"][0]["stale"] == false
    });
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(view.0.id() as i32, libc::SIGINT) };
    let stopping = Instant::now();
    let status = loop {
        if let Some(st) = view.0.try_wait().expect("wait") {
            break st;
        }
        assert!(
            stopping.elapsed() < Duration::from_secs(10),
            "the plant view did not stop"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{}", view_log());
    run.signal(pipeline, libc::SIGINT);
    let status = run.wait(pipeline, Duration::from_secs(30));
    assert!(status.success(), "{}{}", run.stdout("run"), run.stderr("run"));
    let journal = |s: &str| journals.join(format!("{s}.alarms.jsonl"));
    assert!(common::journalled(&journal("deck-b"), "k3y", "ack", "olga"));
    assert!(!common::journalled(&journal("deck-a"), "k3y", "ack", "olga"));
    drop(mosquitto);
    run.finish();
}

/// A child killed when the test ends, however it ends (a failed assertion included).
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}
