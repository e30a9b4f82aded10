//! For the MQTT tests: a real mosquitto broker of the test's own (a free loopback port, a
//! generated configuration, killed on drop), and a Sparkplug host application in Rust that
//! decodes with the bridge's generated types and records everything it receives.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use prost::Message;
use rumqttc::{Client, Event, MqttOptions, Packet, QoS};
use springwatch_mqtt::sparkplug_b::Payload;
use springwatch_mqtt::sparkplug_b::payload::{Metric, metric};

/// A mosquitto of the test's own.
pub struct Mosquitto {
    pub port: u16,
    conf: PathBuf,
    log: PathBuf,
    child: Option<Child>,
}

impl Mosquitto {
    /// Starts one on a free loopback port; `extra` is added to its configuration.
    pub fn start(dir: &Path, extra: &str) -> Mosquitto {
        let port = free_port();
        let conf = dir.join("mosquitto.conf");
        // Started as root, mosquitto would become the `mosquitto` user, who cannot read the test's
        // files (keys, persistence); as any other user this line has no effect.
        std::fs::write(&conf, format!("user root\nlistener {port} 127.0.0.1\n{extra}\n")).expect("mosquitto.conf");
        let mut m = Mosquitto {
            port,
            conf,
            log: dir.join("mosquitto.log"),
            child: None,
        };
        m.restart();
        m
    }

    /// (Re)starts it on the same port and configuration; returns when it accepts connections.
    pub fn restart(&mut self) {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
            .expect("mosquitto log");
        // Debian puts it in /usr/sbin, which a user's PATH may lack.
        let binary = if Path::new("/usr/sbin/mosquitto").exists() {
            "/usr/sbin/mosquitto"
        } else {
            "mosquitto"
        };
        let child = Command::new(binary)
            .arg("-c")
            .arg(&self.conf)
            .stdin(Stdio::null())
            .stdout(log.try_clone().expect("log"))
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| {
                panic!(
                    "cannot start mosquitto ({e}): `.ci/run` installs it (apt-get install mosquitto mosquitto-clients)"
                )
            });
        self.child = Some(child);
        let start = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "mosquitto did not listen on {}: {}",
                self.port,
                std::fs::read_to_string(&self.log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL: the broker is gone at once, as in a crash.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    pub fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.port)
    }
}

impl Drop for Mosquitto {
    fn drop(&mut self) {
        self.kill();
    }
}

pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    l.local_addr().expect("addr").port()
}

/// One message the host received.
#[derive(Debug, Clone)]
pub struct Received {
    pub topic: String,
    pub payload: Payload,
    pub raw: Vec<u8>,
    pub at: Instant,
    /// Which of the host's own connections (1, 2, …) it came on.
    pub host_connection: u32,
}

impl Received {
    pub fn kind(&self) -> &str {
        self.topic.split('/').nth(2).unwrap_or("")
    }
}

/// A Sparkplug host application: subscribes to `spBv1.0/#` and keeps every message.
pub struct Host {
    client: Client,
    pub received: Arc<Mutex<Vec<Received>>>,
    /// Connections made (1 + reconnections).
    pub connections: Arc<Mutex<u32>>,
}

impl Host {
    /// `persistent`: a session the broker keeps (and queues for) while the host is away.
    pub fn connect(port: u16, id: &str, persistent: bool, login: Option<(&str, &str)>) -> Host {
        let mut opts = MqttOptions::new(id, "127.0.0.1", port);
        if let Some((user, password)) = login {
            opts.set_credentials(user, password);
        }
        opts.set_keep_alive(Duration::from_secs(5));
        opts.set_clean_session(!persistent);
        opts.set_max_packet_size(1 << 20, 1 << 20);
        let (client, mut connection) = Client::new(opts, 1024);
        let received = Arc::new(Mutex::new(Vec::new()));
        let connections = Arc::new(Mutex::new(0));
        let (r, c, sub) = (Arc::clone(&received), Arc::clone(&connections), client.clone());
        std::thread::spawn(move || {
            let mut connection_number = 0;
            loop {
                match connection.recv() {
                    Ok(Ok(Event::Incoming(Packet::ConnAck(_)))) => {
                        *c.lock().expect("lock") += 1;
                        connection_number += 1;
                        let _ = sub.try_subscribe("spBv1.0/#", QoS::AtLeastOnce);
                    }
                    Ok(Ok(Event::Incoming(Packet::Publish(p)))) => {
                        let raw = p.payload.to_vec();
                        let payload = if p.topic.contains("/STATE/") {
                            Payload::default()
                        } else {
                            Payload::decode(raw.as_slice()).expect("a Sparkplug B payload")
                        };
                        r.lock().expect("lock").push(Received {
                            topic: p.topic,
                            payload,
                            raw,
                            at: Instant::now(),
                            host_connection: connection_number,
                        });
                    }
                    Ok(Ok(_)) => {}
                    // The broker is away: rumqttc reconnects on the next poll.
                    Ok(Err(_)) => std::thread::sleep(Duration::from_millis(50)),
                    Err(_) => return,
                }
            }
        });
        let host = Host {
            client,
            received,
            connections,
        };
        let start = Instant::now();
        while *host.connections.lock().expect("lock") == 0 {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "the host could not connect to port {port}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        // The SUBACK is not awaited: a moment for it.
        std::thread::sleep(Duration::from_millis(200));
        host
    }

    pub fn snapshot(&self) -> Vec<Received> {
        self.received.lock().expect("lock").clone()
    }

    /// Waits until the messages received satisfy `pred`.
    pub fn wait_for(&self, what: &str, limit: Duration, pred: impl Fn(&[Received]) -> bool) {
        let start = Instant::now();
        loop {
            if pred(&self.received.lock().expect("lock")) {
                return;
            }
            assert!(
                start.elapsed() < limit,
                "timed out after {limit:?} waiting for {what}; received {} messages: {:?}",
                self.received.lock().expect("lock").len(),
                self.received
                    .lock()
                    .expect("lock")
                    .iter()
                    .map(|r| r.topic.clone())
                    .collect::<std::collections::BTreeSet<_>>()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// A retained message (a host application's STATE).
    pub fn publish_retained(&self, topic: &str, payload: Vec<u8>) {
        self.client
            .try_publish(topic, QoS::AtLeastOnce, true, payload)
            .expect("publish");
    }

    pub fn publish(&self, topic: &str, payload: Vec<u8>) {
        self.client
            .try_publish(topic, QoS::AtLeastOnce, false, payload)
            .expect("publish");
    }
}

/// A value as the tests compare it.
#[derive(Debug, Clone, PartialEq)]
pub enum V {
    D(f64),
    B(bool),
    S(String),
    L(u64),
    Null,
}

pub fn value(m: &Metric) -> V {
    if m.is_null == Some(true) {
        return V::Null;
    }
    match &m.value {
        Some(metric::Value::DoubleValue(x)) => V::D(*x),
        Some(metric::Value::BooleanValue(b)) => V::B(*b),
        Some(metric::Value::StringValue(s)) => V::S(s.clone()),
        Some(metric::Value::LongValue(n)) => V::L(*n),
        _ => V::Null,
    }
}

/// One metric value in a device's stream, its name resolved through the births' aliases.
#[derive(Debug, Clone)]
pub struct Point {
    pub name: String,
    pub value: V,
    pub unix_ms: u64,
    pub historical: bool,
    /// Index of the message in the received list.
    pub message: usize,
}

/// Every device metric value received (DBIRTH and DDATA), in order, with names resolved by the
/// last DBIRTH's aliases.
pub fn device_points(received: &[Received]) -> Vec<Point> {
    let mut aliases: HashMap<u64, String> = HashMap::new();
    let mut out = Vec::new();
    for (i, r) in received.iter().enumerate() {
        let kind = r.kind();
        if kind == "DBIRTH" {
            aliases.clear();
            for m in &r.payload.metrics {
                if let (Some(n), Some(a)) = (&m.name, m.alias) {
                    aliases.insert(a, n.clone());
                }
            }
        }
        if kind != "DBIRTH" && kind != "DDATA" {
            continue;
        }
        for m in &r.payload.metrics {
            let name = m
                .name
                .clone()
                .or_else(|| m.alias.and_then(|a| aliases.get(&a).cloned()))
                .unwrap_or_else(|| panic!("a metric with neither a name nor a known alias in {}", r.topic));
            out.push(Point {
                name,
                value: value(m),
                unix_ms: m.timestamp.unwrap_or(0),
                historical: m.is_historical == Some(true),
                message: i,
            });
        }
    }
    out
}

/// The bdSeq a birth or death carries.
pub fn bd_seq(r: &Received) -> Option<u64> {
    r.payload
        .metrics
        .iter()
        .find(|m| m.name.as_deref() == Some("bdSeq"))
        .and_then(|m| match m.value {
            Some(metric::Value::LongValue(n)) => Some(n),
            _ => None,
        })
}

/// A command payload writing one metric by name.
pub fn write_metric(name: &str, v: metric::Value) -> Vec<u8> {
    write_metrics(vec![(name, v)])
}

/// A command payload writing these metrics by name.
pub fn write_metrics(metrics: Vec<(&str, metric::Value)>) -> Vec<u8> {
    Payload {
        timestamp: Some(0),
        metrics: metrics
            .into_iter()
            .map(|(name, v)| Metric {
                name: Some(name.into()),
                value: Some(v),
                ..Default::default()
            })
            .collect(),
        seq: None,
        ..Default::default()
    }
    .encode_to_vec()
}

/// The node's messages from each NBIRTH on carry seq 0, 1, 2, … (mod 256) without a gap,
/// up to the message index `until` (exclusive) or the next birth. Across a reconnection of the
/// host itself the count starts afresh: what was in its socket then is the host's loss (QoS 0),
/// not a gap the node made.
pub fn assert_seq_continuous(received: &[Received], node: &str, from: usize, until: usize) {
    let mut expect: Option<u64> = None;
    let mut host_connection = received.get(from).map(|r| r.host_connection);
    for (i, r) in received[from..until].iter().enumerate() {
        let ours = r.topic.split('/').nth(3) == Some(node);
        // Deaths carry no seq; commands are the host's.
        if !ours || matches!(r.kind(), "NDEATH" | "NCMD" | "DCMD" | "STATE") {
            continue;
        }
        if r.kind() == "NBIRTH" {
            assert_eq!(r.payload.seq, Some(0), "NBIRTH seq");
            expect = Some(1);
            host_connection = Some(r.host_connection);
            continue;
        }
        if host_connection != Some(r.host_connection) {
            host_connection = Some(r.host_connection);
            expect = expect.and(r.payload.seq);
        }
        if let Some(e) = expect {
            assert_eq!(
                r.payload.seq,
                Some(e),
                "seq after {} in {} (message {} of {}, on the host's connection {})",
                e.wrapping_sub(1),
                r.topic,
                from + i,
                received.len(),
                r.host_connection
            );
            expect = Some((e + 1) % 256);
        }
    }
}
