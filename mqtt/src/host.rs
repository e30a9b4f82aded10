//! The plant view's Sparkplug host application as a pure core (no socket, no clock: time comes
//! as data). It follows every edge node of a group: births (with their aliases), data, deaths;
//! per screen (device) its alarms' states, whether it is commissioned and when its data last
//! came. A node is stale from its NDEATH, or once nothing came from it for `stale_after_ms`;
//! data from a node whose birth it has not seen (the view started after it) get a rebirth
//! request. An operator's acknowledge becomes a DCMD to the right node and device.

use std::collections::{BTreeMap, HashMap};

use prost::Message;
use serde::Serialize;

use crate::metrics::names;
use crate::session::Outgoing;
use crate::session::Qos;
use crate::sparkplug_b::Payload;
use crate::sparkplug_b::payload::{Metric, metric};

/// One alarm of a screen as the view last heard it.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AlarmSeen {
    pub source: String,
    pub state: String,
    pub priority: String,
    pub active: bool,
    /// When its last transition happened, Unix ms (the metric's own time).
    pub unix_ms: u64,
}

#[derive(Debug, Clone, Default)]
struct DeviceState {
    aliases: HashMap<u64, String>,
    alarms: BTreeMap<String, AlarmSeen>,
    commissioned: Option<bool>,
    /// When data of it last arrived (wall clock, ms), and the newest metric time in them.
    last_data_ms: Option<u64>,
    born: bool,
    dead: bool,
}

#[derive(Debug, Clone, Default)]
struct NodeState {
    bd_seq: Option<u64>,
    born: bool,
    /// NDEATH (with the birth's bdSeq) received: stale from then.
    dead_since_ms: Option<u64>,
    last_heard_ms: u64,
    devices: BTreeMap<String, DeviceState>,
    /// A rebirth was asked for at this time (asked again after a while if none came).
    rebirth_asked_ms: Option<u64>,
}

/// What the host must send.
#[derive(Debug, Clone, PartialEq)]
pub enum HostAction {
    Publish(Outgoing),
}

/// One screen on the plant page.
#[derive(Debug, Clone, Serialize)]
pub struct ScreenView {
    pub name: String,
    /// The worst annunciated, active alarm priority ("none" if none).
    pub worst_priority: String,
    pub commissioned: Option<bool>,
    pub last_data_unix_ms: Option<u64>,
    pub alarms: Vec<AlarmSeen>,
    /// The device's DDEATH, or its node's death or silence.
    pub stale: bool,
}

/// One edge node (a plant PC).
#[derive(Debug, Clone, Serialize)]
pub struct NodeView {
    pub node: String,
    pub online: bool,
    pub stale: bool,
    /// Since when it is stale, Unix ms (its NDEATH, or the end of its data).
    pub stale_since_unix_ms: Option<u64>,
    pub last_heard_unix_ms: u64,
    pub screens: Vec<ScreenView>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PlantView {
    pub group: String,
    pub now_unix_ms: u64,
    pub nodes: Vec<NodeView>,
}

/// Priorities, lowest first (the alarm process's names).
const PRIORITIES: [&str; 4] = ["none", "warning", "alarm", "critical"];

fn rank(p: &str) -> usize {
    PRIORITIES.iter().position(|x| *x == p).unwrap_or(0)
}

pub struct PlantHost {
    group: String,
    stale_after_ms: u64,
    nodes: BTreeMap<String, NodeState>,
    /// Messages refused (not Sparkplug B, a topic outside the namespace).
    pub refused: u64,
}

/// How long a rebirth request waits for its birth before it is asked again.
const REBIRTH_RETRY_MS: u64 = 10_000;

impl PlantHost {
    pub fn new(group: &str, stale_after_ms: u64) -> PlantHost {
        PlantHost {
            group: group.to_string(),
            stale_after_ms,
            nodes: BTreeMap::new(),
            refused: 0,
        }
    }

    /// The topic filter the host subscribes to.
    pub fn filter(&self) -> String {
        format!("spBv1.0/{}/#", self.group)
    }

    /// A (new) connection to the broker: every node known from before may have moved on while
    /// the view was away, so each is asked for its births again (nodes not known yet are
    /// asked when their first data come).
    pub fn on_connected(&mut self, now_ms: u64) -> Vec<HostAction> {
        let group = self.group.clone();
        self.nodes
            .iter_mut()
            .map(|(name, n)| {
                n.born = false;
                n.rebirth_asked_ms = Some(now_ms);
                HostAction::Publish(rebirth(&group, name, now_ms))
            })
            .collect()
    }

    /// One message from the broker; what to send in answer (a rebirth request).
    pub fn on_message(&mut self, topic: &str, payload: &[u8], now_ms: u64) -> Vec<HostAction> {
        let parts: Vec<&str> = topic.split('/').collect();
        let (kind, node, device) = match parts.as_slice() {
            ["spBv1.0", g, kind, node] if *g == self.group => (*kind, *node, None),
            ["spBv1.0", g, kind, node, device] if *g == self.group => (*kind, *node, Some(*device)),
            _ => return Vec::new(),
        };
        if matches!(kind, "NCMD" | "DCMD") {
            return Vec::new();
        }
        let Ok(p) = Payload::decode(payload) else {
            self.refused += 1;
            return Vec::new();
        };
        let n = self.nodes.entry(node.to_string()).or_default();
        match (kind, device) {
            ("NBIRTH", None) => {
                n.born = true;
                n.dead_since_ms = None;
                n.rebirth_asked_ms = None;
                n.bd_seq = bd_seq(&p);
                n.last_heard_ms = now_ms;
                // A new birth: the devices' births follow; until then they are not born.
                for d in n.devices.values_mut() {
                    d.born = false;
                }
            }
            // A death of an older connection (another bdSeq) is not this session's.
            ("NDEATH", None) if n.bd_seq.is_none() || bd_seq(&p) == n.bd_seq => {
                n.dead_since_ms = Some(now_ms);
                n.born = false;
            }
            ("DBIRTH", Some(d)) => {
                n.last_heard_ms = now_ms;
                let dev = n.devices.entry(d.to_string()).or_default();
                dev.aliases.clear();
                for m in &p.metrics {
                    if let (Some(name), Some(a)) = (&m.name, m.alias) {
                        dev.aliases.insert(a, name.clone());
                    }
                }
                dev.born = true;
                dev.dead = false;
                take_metrics(dev, &p.metrics, now_ms);
            }
            ("DDATA", Some(d)) => {
                n.last_heard_ms = now_ms;
                let dev = n.devices.entry(d.to_string()).or_default();
                take_metrics(dev, &p.metrics, now_ms);
            }
            ("DDEATH", Some(d)) => {
                n.devices.entry(d.to_string()).or_default().dead = true;
            }
            ("NDATA", None) => n.last_heard_ms = now_ms,
            _ => {}
        }
        // Data from a node (or device) whose birth this host has not seen: ask for one.
        let unborn = !n.born || device.is_some_and(|d| n.devices.get(d).is_some_and(|x| !x.born));
        let data = matches!(kind, "DDATA" | "NDATA");
        if data
            && unborn
            && n.rebirth_asked_ms
                .is_none_or(|t| now_ms.saturating_sub(t) >= REBIRTH_RETRY_MS)
        {
            n.rebirth_asked_ms = Some(now_ms);
            return vec![HostAction::Publish(rebirth(&self.group, node, now_ms))];
        }
        Vec::new()
    }

    /// The plant as the host knows it now.
    pub fn view(&self, now_ms: u64) -> PlantView {
        let nodes = self
            .nodes
            .iter()
            .map(|(name, n)| {
                let silent_since = n.last_heard_ms;
                let silent = now_ms.saturating_sub(silent_since) > self.stale_after_ms;
                let stale_since = n.dead_since_ms.or(silent.then_some(silent_since));
                let screens = n
                    .devices
                    .iter()
                    .map(|(d, dev)| ScreenView {
                        name: d.clone(),
                        worst_priority: dev
                            .alarms
                            .values()
                            .filter(|a| calls_for_operator(a))
                            .map(|a| a.priority.as_str())
                            .max_by_key(|p| rank(p))
                            .unwrap_or("none")
                            .to_string(),
                        commissioned: dev.commissioned,
                        last_data_unix_ms: dev.last_data_ms,
                        alarms: dev.alarms.values().cloned().collect(),
                        stale: dev.dead || stale_since.is_some(),
                    })
                    .collect();
                NodeView {
                    node: name.clone(),
                    online: n.born && n.dead_since_ms.is_none(),
                    stale: stale_since.is_some(),
                    stale_since_unix_ms: stale_since,
                    last_heard_unix_ms: n.last_heard_ms,
                    screens,
                }
            })
            .collect();
        PlantView {
            group: self.group.clone(),
            now_unix_ms: now_ms,
            nodes,
        }
    }

    /// An operator's acknowledge of an alarm of a screen: the DCMD to its node, with the name.
    pub fn acknowledge(
        &self,
        node: &str,
        screen: &str,
        source: &str,
        operator: &str,
        now_ms: u64,
    ) -> Result<Outgoing, String> {
        let n = self
            .nodes
            .get(node)
            .ok_or_else(|| format!("no edge node `{node}` in group `{}`", self.group))?;
        let dev = n
            .devices
            .get(screen)
            .ok_or_else(|| format!("no screen `{screen}` on `{node}`"))?;
        if !dev.alarms.contains_key(source) {
            return Err(format!("no alarm `{source}` on `{node}/{screen}`"));
        }
        if operator.trim().is_empty() || operator.len() > 32 {
            return Err("the operator's name (1–32 bytes) is needed".into());
        }
        let payload = Payload {
            timestamp: Some(now_ms),
            metrics: vec![
                written(
                    &names::alarm(source, names::ACKNOWLEDGE),
                    now_ms,
                    metric::Value::BooleanValue(true),
                ),
                written(
                    names::OPERATOR,
                    now_ms,
                    metric::Value::StringValue(operator.trim().to_string()),
                ),
            ],
            ..Default::default()
        };
        Ok(Outgoing {
            topic: format!("spBv1.0/{}/DCMD/{node}/{screen}", self.group),
            payload: payload.encode_to_vec(),
            qos: Qos::AtLeastOnce,
            retain: false,
        })
    }
}

/// Active and annunciated, or returned to normal but not yet acknowledged.
fn calls_for_operator(a: &AlarmSeen) -> bool {
    match a.state.as_str() {
        "unacknowledged" | "acknowledged" => a.active,
        "returned-to-normal-unacknowledged" => true,
        _ => false,
    }
}

fn bd_seq(p: &Payload) -> Option<u64> {
    p.metrics
        .iter()
        .find(|m| m.name.as_deref() == Some(names::BD_SEQ))
        .and_then(|m| match m.value {
            Some(metric::Value::LongValue(v)) => Some(v),
            _ => None,
        })
}

fn written(name: &str, now_ms: u64, value: metric::Value) -> Metric {
    Metric {
        name: Some(name.to_string()),
        timestamp: Some(now_ms),
        value: Some(value),
        ..Default::default()
    }
}

/// `Node Control/Rebirth` to a node (NCMD).
fn rebirth(group: &str, node: &str, now_ms: u64) -> Outgoing {
    let payload = Payload {
        timestamp: Some(now_ms),
        metrics: vec![written(names::REBIRTH, now_ms, metric::Value::BooleanValue(true))],
        ..Default::default()
    };
    Outgoing {
        topic: format!("spBv1.0/{group}/NCMD/{node}"),
        payload: payload.encode_to_vec(),
        qos: Qos::AtLeastOnce,
        retain: false,
    }
}

/// A device's metrics (by name, or by its birth's alias) into what the view shows. Historical
/// values count as much as live ones for the alarms' states (they are the outage's
/// transitions, in order); the newest by time wins.
fn take_metrics(dev: &mut DeviceState, metrics: &[Metric], now_ms: u64) {
    dev.last_data_ms = Some(now_ms);
    for m in metrics {
        let Some(name) = m
            .name
            .clone()
            .or_else(|| m.alias.and_then(|a| dev.aliases.get(&a).cloned()))
        else {
            continue;
        };
        let ts = m.timestamp.unwrap_or(now_ms);
        if name == names::COMMISSIONED {
            if let Some(metric::Value::BooleanValue(b)) = m.value {
                dev.commissioned = Some(b);
            }
            continue;
        }
        let Some((source, leaf)) = name.strip_prefix("Alarms/").and_then(|r| r.rsplit_once('/')) else {
            continue;
        };
        let a = dev.alarms.entry(source.to_string()).or_insert_with(|| AlarmSeen {
            source: source.to_string(),
            state: "normal".into(),
            priority: "none".into(),
            ..Default::default()
        });
        // An older value (a historical one after a newer live one) does not undo the newer.
        if ts < a.unix_ms {
            continue;
        }
        match (leaf, &m.value) {
            ("State", Some(metric::Value::StringValue(s))) => {
                a.state = s.clone();
                a.unix_ms = ts;
            }
            ("Priority", Some(metric::Value::StringValue(s))) => a.priority = s.clone(),
            ("Active", Some(metric::Value::BooleanValue(b))) => a.active = *b,
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::{Deadbands, Value, device_catalogue};
    use crate::session::{EdgeSession, Sample, SessionConfig};
    use crate::topic::EdgeNodeId;

    fn edge(node: &str) -> EdgeSession {
        let catalogue = || device_catalogue(&["k1y".into()], &["k1y".into()], &Deadbands::default());
        EdgeSession::new(
            SessionConfig {
                node: EdgeNodeId::new("g", node).expect("ids"),
                max_interval_ms: 10_000,
                version: "0".into(),
            },
            vec![("deck-a".into(), catalogue()), ("deck-b".into(), catalogue())],
            3,
        )
    }

    fn feed(host: &mut PlantHost, messages: Vec<Outgoing>, now: u64) -> Vec<HostAction> {
        messages
            .into_iter()
            .flat_map(|m| host.on_message(&m.topic, &m.payload, now))
            .collect()
    }

    fn raised(ms: u64) -> Vec<Sample> {
        [
            ("State", Value::Text("unacknowledged".into())),
            ("Priority", Value::Text("warning".into())),
            ("Active", Value::Bool(true)),
        ]
        .into_iter()
        .map(|(leaf, value)| Sample {
            name: names::alarm("k1y", leaf),
            unix_ms: ms,
            value,
        })
        .collect()
    }

    #[test]
    fn births_data_and_deaths_of_an_edge_node_make_the_plant_view() {
        let mut edge = edge("pc-1");
        let mut host = PlantHost::new("g", 5_000);
        assert!(
            feed(&mut host, edge.births(1_000), 1_000).is_empty(),
            "born: nothing to ask"
        );
        let d = edge.device_data(1, &raised(1_500), false, 1_500, Qos::AtLeastOnce);
        assert!(feed(&mut host, vec![d], 1_500).is_empty());
        let v = host.view(2_000);
        assert_eq!(v.nodes.len(), 1);
        let n = &v.nodes[0];
        assert!(n.online && !n.stale);
        let worst: Vec<(&str, &str)> = n
            .screens
            .iter()
            .map(|s| (s.name.as_str(), s.worst_priority.as_str()))
            .collect();
        assert_eq!(
            worst,
            [("deck-a", "none"), ("deck-b", "warning")],
            "by alias, on the right screen"
        );
        // Silence past the limit: stale since the last message; a death: stale since then.
        let v = host.view(1_500 + 5_001);
        assert_eq!(v.nodes[0].stale_since_unix_ms, Some(1_500));
        feed(&mut host, vec![edge.death(7_000)], 7_000);
        let v = host.view(7_100);
        assert!(!v.nodes[0].online && v.nodes[0].stale);
        assert_eq!(v.nodes[0].stale_since_unix_ms, Some(7_000));
        assert!(v.nodes[0].screens.iter().all(|s| s.stale));
        // Back: a new birth (next bdSeq) clears it.
        edge.next_connection();
        feed(&mut host, edge.births(8_000), 8_000);
        assert!(!host.view(8_100).nodes[0].stale);
    }

    #[test]
    fn data_without_a_birth_ask_for_one_and_the_acknowledge_is_a_dcmd_with_the_operator() {
        let mut edge = edge("pc-2");
        let _ = edge.births(0);
        let mut host = PlantHost::new("g", 5_000);
        let d = edge.device_data(0, &raised(100), false, 100, Qos::AtLeastOnce);
        let asked = feed(&mut host, vec![d.clone()], 100);
        let [HostAction::Publish(m)] = asked.as_slice() else {
            panic!("one rebirth request: {asked:?}")
        };
        assert_eq!(m.topic, "spBv1.0/g/NCMD/pc-2");
        assert_eq!(
            edge.command(None, &m.payload),
            vec![crate::session::HostCommand::Rebirth]
        );
        assert!(feed(&mut host, vec![d], 200).is_empty(), "asked once, not per message");
        feed(&mut host, edge.births(300), 300);
        feed(
            &mut host,
            vec![edge.device_data(0, &raised(400), false, 400, Qos::AtLeastOnce)],
            400,
        );
        // The view reconnects: the node it knows is asked for its births again.
        let again = host.on_connected(450);
        assert!(
            matches!(&again[..], [HostAction::Publish(m)] if m.topic == "spBv1.0/g/NCMD/pc-2"),
            "{again:?}"
        );
        feed(&mut host, edge.births(460), 460);
        let cmd = host.acknowledge("pc-2", "deck-a", "k1y", "olga", 500).expect("dcmd");
        assert_eq!(cmd.topic, "spBv1.0/g/DCMD/pc-2/deck-a");
        let parsed = edge.command(Some("deck-a"), &cmd.payload);
        assert!(
            matches!(&parsed[..], [crate::session::HostCommand::Alarm { device: 0, operator, source, .. }] if operator == "olga" && source == "k1y"),
            "{parsed:?}"
        );
        assert!(host.acknowledge("pc-2", "deck-z", "k1y", "olga", 500).is_err());
        assert!(host.acknowledge("pc-9", "deck-a", "k1y", "olga", 500).is_err());
        assert!(host.acknowledge("pc-2", "deck-a", "k1y", " ", 500).is_err());
        assert!(
            host.on_message("spBv1.0/g/DDATA/pc-2/deck-a", b"\xff\xff", 600)
                .is_empty()
        );
        assert_eq!(host.refused, 1);
    }
}
