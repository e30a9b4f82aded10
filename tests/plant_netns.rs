//! Issue 18: a plant of three edge PCs, a broker and a plant view, each "host" in a network
//! namespace of its own, connected by veth pairs with addresses this test assigns. Each edge
//! host runs `springwatch run --plant` (two screens at real time) with its own iceoryx2 root
//! (TMPDIR) and its own `/dev/shm` (`unshare -m`, a tmpfs), so no shared memory crosses hosts.
//!
//! Checked: every screen appears in the plant view; a break on a screen of host 2 reaches the
//! view as an alarm within 5 s of its annunciation at the edge; with host 3's link down the view
//! marks host 3 stale within the keep-alive plus 2 s, while its screens still annunciate
//! locally; once the link is back, host 3's data resynchronise, the outage's transitions
//! delivered as historical and none missing; an acknowledge from the view lands in the right
//! edge journal.
//!
//! Needs root (namespaces, veths, mounts). Without it the test fails saying so; CI runs as root.

mod common;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use prost::Message;
use springwatch_mqtt::sparkplug_b::Payload;
use springwatch_mqtt::sparkplug_b::payload::metric;

const GROUP: &str = "plant-7";
/// The edges' MQTT keep-alive, s (the stale bound is this plus 2 s).
const KEEP_ALIVE_S: f64 = 2.0;

/// The namespaces and the processes in them; all removed on drop, whatever happened.
struct Plant {
    tag: String,
    namespaces: Vec<String>,
    children: Vec<(String, Child)>,
    dir: PathBuf,
}

impl Plant {
    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.tag)
    }

    fn ip(&self, args: &[&str]) {
        let out = Command::new("ip").args(args).output().expect("ip (iproute2)");
        assert!(
            out.status.success(),
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    fn add_namespace(&mut self, host: &str) {
        let ns = self.ns(host);
        self.ip(&["netns", "add", &ns]);
        self.namespaces.push(ns.clone());
        self.ip(&["-n", &ns, "link", "set", "lo", "up"]);
    }

    /// A veth pair from the broker's namespace to `host`'s, subnet 10.77.k.0/30: the broker
    /// side .1, the host side .2.
    fn link(&mut self, host: &str, k: u8) {
        let (b, h) = (format!("{}b{k}", self.tag), format!("{}h{k}", self.tag));
        self.ip(&["link", "add", &b, "type", "veth", "peer", "name", &h]);
        self.ip(&["link", "set", &b, "netns", &self.ns("broker")]);
        self.ip(&["link", "set", &h, "netns", &self.ns(host)]);
        self.ip(&[
            "-n",
            &self.ns("broker"),
            "addr",
            "add",
            &format!("10.77.{k}.1/30"),
            "dev",
            &b,
        ]);
        self.ip(&[
            "-n",
            &self.ns(host),
            "addr",
            "add",
            &format!("10.77.{k}.2/30"),
            "dev",
            &h,
        ]);
        self.ip(&["-n", &self.ns("broker"), "link", "set", &b, "up"]);
        self.ip(&["-n", &self.ns(host), "link", "set", &h, "up"]);
    }

    fn set_link(&self, k: u8, up: bool) {
        let b = format!("{}b{k}", self.tag);
        self.ip(&[
            "-n",
            &self.ns("broker"),
            "link",
            "set",
            &b,
            if up { "up" } else { "down" },
        ]);
    }

    /// Runs `cmd` in `host`'s namespace; stderr (and stdout unless `stdout` is given) to files.
    fn spawn(&mut self, host: &str, label: &str, cmd: &[&str], stdout: Option<&Path>) -> usize {
        let out = stdout
            .map(Path::to_path_buf)
            .unwrap_or_else(|| self.dir.join(format!("{label}.out")));
        let child = Command::new("ip")
            .args(["netns", "exec", &self.ns(host)])
            .args(cmd)
            .stdin(Stdio::null())
            .stdout(File::create(out).expect("stdout file"))
            .stderr(File::create(self.dir.join(format!("{label}.err"))).expect("stderr file"))
            .spawn()
            .unwrap_or_else(|e| panic!("ip netns exec {label}: {e}"));
        self.children.push((label.to_string(), child));
        self.children.len() - 1
    }

    fn log(&self, label: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{label}.err"))).unwrap_or_default()
    }

    /// `f` on a thread inside `host`'s network namespace (its sockets are made there).
    fn inside<T: Send + 'static>(&self, host: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
        let path = format!("/run/netns/{}", self.ns(host));
        std::thread::spawn(move || {
            let ns = File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
            use std::os::fd::AsRawFd;
            // SAFETY: setns(2) on this thread only, with a namespace file we hold open.
            let rc = unsafe { libc::setns(ns.as_raw_fd(), libc::CLONE_NEWNET) };
            assert_eq!(rc, 0, "setns {path}: {}", std::io::Error::last_os_error());
            f()
        })
        .join()
        .expect("the thread in the namespace")
    }
}

impl Drop for Plant {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            // SAFETY: kill(2) on our own children (the processes `ip netns exec` became).
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        }
        let deadline = Instant::now() + Duration::from_secs(10);
        for (_, c) in &mut self.children {
            while Instant::now() < deadline && c.try_wait().ok().flatten().is_none() {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
        // Deleting a namespace deletes the veth ends in it, and so their peers.
        for ns in &self.namespaces {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// The journal seqs of the transitions journalled from `since_ms` on.
fn journal_seqs(path: &Path, since_ms: u64) -> BTreeSet<u64> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["unix_ms"].as_u64().is_some_and(|t| t >= since_ms))
        .filter_map(|v| v["seq"].as_u64())
        .collect()
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// The first journalled raise of `source` (state unacknowledged): its Unix ms.
fn raised_at(path: &Path, source: &str) -> Option<u64> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["source"] == source && v["state"] == "unacknowledged")
        .and_then(|v| v["unix_ms"].as_u64())
}

/// What the capture (mosquitto_sub in the view's namespace) saw of one device: the journal seqs
/// of its alarm transitions, and which came flagged historical.
fn captured_seqs(capture: &Path, node: &str, device: &str) -> (BTreeSet<u64>, BTreeSet<u64>) {
    let file = File::open(capture).expect("capture");
    let (mut all, mut historical) = (BTreeSet::new(), BTreeSet::new());
    let mut aliases: HashMap<u64, String> = HashMap::new();
    for line in BufReader::new(file).lines().map_while(Result::ok) {
        let Some((topic, hex)) = line.split_once(' ') else {
            continue;
        };
        let parts: Vec<&str> = topic.split('/').collect();
        if parts.len() != 5 || parts[3] != node || parts[4] != device {
            continue;
        }
        let bytes: Vec<u8> = (0..hex.len() / 2)
            .filter_map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).ok())
            .collect();
        let Ok(p) = Payload::decode(bytes.as_slice()) else {
            continue;
        };
        if parts[2] == "DBIRTH" {
            aliases = p
                .metrics
                .iter()
                .filter_map(|m| Some((m.alias?, m.name.clone()?)))
                .collect();
        }
        if parts[2] != "DDATA" && parts[2] != "DBIRTH" {
            continue;
        }
        for m in &p.metrics {
            let name = m
                .name
                .clone()
                .or_else(|| m.alias.and_then(|a| aliases.get(&a).cloned()));
            if name.is_some_and(|n| n.ends_with("/JournalSeq"))
                && let Some(metric::Value::LongValue(seq)) = m.value
            {
                all.insert(seq);
                if m.is_historical == Some(true) {
                    historical.insert(seq);
                }
            }
        }
    }
    (all, historical)
}

fn plant_file(dir: &Path, host: &str, breaks: &[(&str, &str, f64)]) -> PathBuf {
    let screen_file = common::config("slk3661w.toml");
    let mut text = format!(
        "name = \"{host}\"\njournal_dir = \"{}\"\n",
        dir.join(host).join("journals").display()
    );
    for (i, (screen, spring, at_s)) in breaks.iter().enumerate() {
        let scenario = dir.join(format!("{host}-{screen}.toml"));
        std::fs::write(
            &scenario,
            format!(
                "seed = {}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 400.0\n[[spring_change]]\nspring = \"{spring}\"\nat_s = {at_s}\nfactor = 0.8\n",
                11 + i
            ),
        )
        .expect("scenario");
        text.push_str(&format!(
            "[[screen]]\nname = \"{screen}\"\nscreen = \"{}\"\nscenario = \"{}\"\n",
            screen_file.display(),
            scenario.display()
        ));
    }
    let path = dir.join(format!("{host}.plant.toml"));
    std::fs::write(&path, text).expect("plant file");
    path
}

#[test]
fn three_edge_pcs_a_broker_and_the_plant_view_in_network_namespaces() {
    // SAFETY: geteuid(2) has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        panic!(
            "this test builds network namespaces, veth pairs and mounts: it needs root (CI runs as root); it does not pass without them"
        );
    }
    let tag = format!("sw{}", std::process::id() % 100_000);
    let dir = std::env::temp_dir().join(format!("springwatch-test-{tag}-netns"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let mut plant = Plant {
        tag,
        namespaces: Vec::new(),
        children: Vec::new(),
        dir: dir.clone(),
    };
    for host in ["broker", "h1", "h2", "h3", "view"] {
        plant.add_namespace(host);
    }
    for (host, k) in [("h1", 1), ("h2", 2), ("h3", 3), ("view", 4)] {
        plant.link(host, k);
    }

    // The broker.
    let conf = dir.join("mosquitto.conf");
    std::fs::write(&conf, "listener 1883 0.0.0.0\nallow_anonymous true\n").expect("conf");
    let mosquitto = ["/usr/sbin/mosquitto", "mosquitto"]
        .into_iter()
        .find(|m| Path::new(m).exists() || which(m))
        .expect("mosquitto (.ci/run installs it)");
    plant.spawn(
        "broker",
        "mosquitto",
        &[mosquitto, "-c", conf.to_str().expect("path")],
        None,
    );
    let listening = || std::net::TcpStream::connect(("127.0.0.1", 1883)).is_ok();
    let start = Instant::now();
    while !plant.inside("broker", listening) {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "mosquitto did not listen: {}",
            plant.log("mosquitto")
        );
        std::thread::sleep(Duration::from_millis(50));
    }

    // The capture and the plant view, in the view's namespace.
    let capture = dir.join("capture.txt");
    plant.spawn(
        "view",
        "capture",
        &[
            "mosquitto_sub",
            "-h",
            "10.77.4.1",
            "-t",
            &format!("spBv1.0/{GROUP}/#"),
            "-F",
            "%t %x",
            "-q",
            "1",
        ],
        Some(&capture),
    );
    let run = common::Run::new("netns-users");
    let users = common::web::users_file(&run, "inga", "three-hosts-3");
    let me = common::bin("springwatch");
    let me = me.to_str().expect("path");
    plant.spawn(
        "view",
        "plant-view",
        &[
            me,
            "plant-view",
            "--mqtt",
            "mqtt://10.77.4.1:1883",
            "--mqtt-group",
            GROUP,
            "--hmi",
            "127.0.0.1:8090",
            "--users",
            users.to_str().expect("path"),
            "--stale-after-s",
            "2",
        ],
        None,
    );

    // The edges: their own TMPDIR (iceoryx2 root) and /dev/shm.
    let config = dir.join("pipeline.toml");
    std::fs::write(
        &config,
        format!("[mqtt]\nkeep_alive_s = {KEEP_ALIVE_S}\nmax_interval_s = 1.0\nreconnect_max_s = 2.0\n"),
    )
    .expect("config");
    let edges = [
        ("h1", 1u8, vec![("h1-a", "k1y", 300.0), ("h1-b", "k4y", 300.0)]),
        ("h2", 2, vec![("h2-a", "k2y", 20.0), ("h2-b", "k4y", 300.0)]),
        ("h3", 3, vec![("h3-a", "k3y", 34.0), ("h3-b", "k1y", 300.0)]),
    ];
    for (host, k, breaks) in &edges {
        let plant_path = plant_file(&dir, host, breaks);
        let tmp = dir.join(host).join("tmp");
        std::fs::create_dir_all(&tmp).expect("tmp");
        let script = format!(
            "mount -t tmpfs tmpfs /dev/shm && exec env TMPDIR={} {me} run --plant {} --speed 1 --stay --config {} --mqtt mqtt://10.77.{k}.1:1883 --mqtt-group {GROUP} --prefix {host}",
            tmp.display(),
            plant_path.display(),
            config.display()
        );
        plant.spawn(host, host, &["unshare", "-m", "sh", "-c", &script], None);
    }

    let view_get = |plant: &Plant| -> serde_json::Value {
        plant.inside("view", || {
            if std::net::TcpStream::connect(("127.0.0.1", 8090)).is_err() {
                return serde_json::Value::Null;
            }
            let (code, v) = common::web::get_json(8090, "/api/plant");
            if code == 200 { v } else { serde_json::Value::Null }
        })
    };
    // The view's state once `pred` holds, and when (Unix ms and Instant).
    let until = |plant: &Plant,
                 what: &str,
                 limit: Duration,
                 pred: &dyn Fn(&serde_json::Value) -> bool|
     -> (serde_json::Value, u64, Instant) {
        let start = Instant::now();
        loop {
            let v = view_get(plant);
            if pred(&v) {
                return (v, unix_ms(), Instant::now());
            }
            assert!(
                start.elapsed() < limit,
                "no {what} after {limit:?}: {v}\nplant view: {}\nh3: {}",
                plant.log("plant-view"),
                plant.log("h3")
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let screen = |v: &serde_json::Value, node: &str, name: &str| -> serde_json::Value {
        v["nodes"]
            .as_array()
            .and_then(|n| n.iter().find(|x| x["node"] == node))
            .and_then(|n| n["screens"].as_array())
            .and_then(|s| s.iter().find(|x| x["name"] == name))
            .cloned()
            .unwrap_or(serde_json::Value::Null)
    };
    let node = |v: &serde_json::Value, node: &str| -> serde_json::Value {
        v["nodes"]
            .as_array()
            .and_then(|n| n.iter().find(|x| x["node"] == node))
            .cloned()
            .unwrap_or(serde_json::Value::Null)
    };

    // Every screen appears.
    let all = [
        ("h1", "h1-a"),
        ("h1", "h1-b"),
        ("h2", "h2-a"),
        ("h2", "h2-b"),
        ("h3", "h3-a"),
        ("h3", "h3-b"),
    ];
    let (_, all_seen_ms, _) = until(&plant, "all six screens", Duration::from_secs(60), &|v| {
        all.iter().all(|(n, s)| !screen(v, n, s).is_null())
    });

    // Host 2's break: at the view within 5 s of its annunciation at the edge.
    let h2_journal = dir.join("h2/journals/h2-a.alarms.jsonl");
    let (_, seen_ms, _) = until(&plant, "h2-a's k2y alarm", Duration::from_secs(60), &|v| {
        alarm_raised(&screen(v, "h2", "h2-a"), "k2y")
    });
    let annunciated = raised_at(&h2_journal, "k2y").expect("k2y raised at the edge");
    let delay_ms = seen_ms.saturating_sub(annunciated);
    println!("h2-a k2y: at the plant view {delay_ms} ms after the edge annunciated it");
    assert!(delay_ms <= 5_000, "{delay_ms} ms");

    // Host 3's link down: stale within the keep-alive plus 2 s; its screens annunciate locally.
    plant.set_link(3, false);
    let down = Instant::now();
    let (v, _, stale_at) = until(&plant, "h3 stale", Duration::from_secs(30), &|v| {
        node(v, "h3")["stale"] == true
    });
    let stale_after = stale_at - down;
    println!("h3 stale {:.1} s after its link went down", stale_after.as_secs_f64());
    assert!(stale_after.as_secs_f64() <= KEEP_ALIVE_S + 2.0, "{stale_after:?}");
    assert!(node(&v, "h3")["stale_since_unix_ms"].as_u64().is_some(), "{v}");
    assert_eq!(node(&v, "h1")["stale"], false, "the other hosts stay live: {v}");
    let h3_journal = dir.join("h3/journals/h3-a.alarms.jsonl");
    let start = Instant::now();
    while raised_at(&h3_journal, "k3y").is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "h3-a's k3y not annunciated at the edge during the outage"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    assert_eq!(
        node(&view_get(&plant), "h3")["stale"],
        true,
        "the outage lasts past the break"
    );
    std::thread::sleep(Duration::from_secs(3));

    // Back: resynchronised, the outage's transitions historical, none missing.
    plant.set_link(3, true);
    until(&plant, "h3 live with its alarm", Duration::from_secs(60), &|v| {
        node(v, "h3")["stale"] == false && alarm_raised(&screen(v, "h3", "h3-a"), "k3y")
    });
    std::thread::sleep(Duration::from_secs(2));
    // Every transition since the bridges' first births (earlier ones the births carry as
    // states).
    let journalled = journal_seqs(&h3_journal, all_seen_ms);
    let (captured, historical) = captured_seqs(&capture, "h3", "h3-a");
    let missing: Vec<&u64> = journalled.difference(&captured).collect();
    assert!(
        missing.is_empty(),
        "h3-a transitions never delivered: {missing:?} (journal {journalled:?})"
    );
    let k3y_seq: BTreeMap<u64, ()> = std::fs::read_to_string(&h3_journal)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|t| t["source"] == "k3y")
        .filter_map(|t| t["seq"].as_u64().map(|s| (s, ())))
        .collect();
    assert!(
        k3y_seq.keys().any(|s| historical.contains(s)),
        "the outage's k3y transition came flagged historical: k3y {k3y_seq:?}, historical {historical:?}"
    );

    // An acknowledge from the plant view lands in h2-a's journal.
    let (code, body) = plant.inside("view", || {
        let common::web::Login { cookie, csrf, .. } = common::web::login(8090, "inga", "three-hosts-3");
        let (code, _, body) = common::web::post(
            8090,
            "/api/plant/h2/h2-a/alarms/k2y/ack",
            &format!("Cookie: {cookie}\r\nX-CSRF-Token: {csrf}\r\n"),
            "{}",
        );
        (code, body)
    });
    assert_eq!(code, 200, "{body}");
    let start = Instant::now();
    while !common::journalled(&h2_journal, "k2y", "ack", "inga") {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the acknowledge did not reach h2-a's journal"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    // Not on the other screen of the same PC, nor on another PC's screen.
    for other in ["h2/journals/h2-b.alarms.jsonl", "h3/journals/h3-a.alarms.jsonl"] {
        assert!(!common::journalled(&dir.join(other), "k2y", "ack", "inga"), "{other}");
    }
    drop(plant);
    let _ = std::fs::remove_dir_all(&dir);
    run.finish();
}

/// The screen (as the plant view shows it) has `source` raised: active, not acknowledged.
fn alarm_raised(screen: &serde_json::Value, source: &str) -> bool {
    screen["alarms"].as_array().is_some_and(|a| {
        a.iter()
            .any(|x| x["source"] == source && x["active"] == true && x["state"] == "unacknowledged")
    })
}

fn which(cmd: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {cmd}")])
        .output()
        .is_ok_and(|o| o.status.success())
}
