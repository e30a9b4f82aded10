//! The edge node's Sparkplug logic as a pure core (no socket, no clock: time comes as data):
//! births and deaths with `bdSeq`, `seq` 0–255 over every node and device message, aliases
//! after the birth, report by exception, historical data, and the commands a host sends.

use prost::Message;

use crate::metrics::{Catalogue, DataType, Deadband, MetricDef, Value, names, node_catalogue, push_alarm};
use crate::sparkplug_b::Payload;
use crate::sparkplug_b::payload::{Metric, metric};
use crate::topic::{DeviceMessage, EdgeNodeId, NodeMessage};

/// MQTT quality of service of one message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    AtMostOnce,
    AtLeastOnce,
}

/// One message to publish.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub topic: String,
    pub payload: Vec<u8>,
    pub qos: Qos,
    pub retain: bool,
}

/// One metric value at one time, by name: what the spool keeps.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sample {
    pub name: String,
    pub unix_ms: u64,
    pub value: Value,
}

/// What a host asked for (NCMD, DCMD).
#[derive(Debug, Clone, PartialEq)]
pub enum HostCommand {
    /// `Node Control/Rebirth`: send the births again.
    Rebirth,
    /// `Alarms/<source>/Acknowledge` (true), `…/Shelve` (seconds) or `…/Unshelve` (true),
    /// with the operator's name from the `Operator` metric of the same DCMD.
    Alarm {
        /// The device (screen) it is for: its index in the session.
        device: usize,
        action: springwatch_wire::OperatorAction,
        source: String,
        operator: String,
        duration_s: f64,
    },
    /// Not understood: why (logged, never acted on).
    Refused(String),
}

/// The edge node's settings the core needs.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    pub node: EdgeNodeId,
    /// Every metric is sent at least this often, ms.
    pub max_interval_ms: u64,
    /// Software version (a node property).
    pub version: String,
}

/// The last value of each device metric, and what was last sent of it.
#[derive(Debug, Clone)]
struct MetricState {
    value: Value,
    unix_ms: u64,
    /// The value last sent and when it was sent (stream time mapped to wall clock, ms).
    sent: Option<(Value, u64)>,
}

/// One device of the node: a screen, its metrics and their state.
#[derive(Debug, Clone)]
struct Device {
    /// The device id: the screen's name.
    name: String,
    metrics: Catalogue,
    state: Vec<MetricState>,
    /// The catalogue grew since the last birth: the births must be sent again.
    stale_birth: bool,
}

/// One edge node (a plant PC) with a device per screen.
#[derive(Debug, Clone)]
pub struct EdgeSession {
    cfg: SessionConfig,
    node_metrics: Catalogue,
    devices: Vec<Device>,
    bd_seq: u64,
    /// The next message's seq (over the node's and every device's messages).
    seq: u8,
}

const UNSET: MetricState = MetricState {
    value: Value::Null,
    unix_ms: 0,
    sent: None,
};

impl EdgeSession {
    /// `devices`: each screen's name and metric catalogue, in the node's order.
    pub fn new(cfg: SessionConfig, devices: Vec<(String, Catalogue)>, bd_seq: u64) -> EdgeSession {
        let devices = devices
            .into_iter()
            .map(|(name, metrics)| Device {
                name,
                state: vec![UNSET; metrics.len()],
                metrics,
                stale_birth: false,
            })
            .collect();
        EdgeSession {
            cfg,
            node_metrics: node_catalogue(),
            devices,
            bd_seq: bd_seq % 256,
            seq: 0,
        }
    }

    /// The index of the device with this id.
    pub fn device_index(&self, name: &str) -> Option<usize> {
        self.devices.iter().position(|d| d.name == name)
    }

    pub fn device_name(&self, device: usize) -> &str {
        &self.devices[device].name
    }

    pub fn device_count(&self) -> usize {
        self.devices.len()
    }

    pub fn bd_seq(&self) -> u64 {
        self.bd_seq
    }

    /// A new MQTT connection: the next bdSeq (its NDEATH is the new will).
    pub fn next_connection(&mut self) {
        self.bd_seq = (self.bd_seq + 1) % 256;
    }

    pub fn device_catalogue(&self, device: usize) -> &Catalogue {
        &self.devices[device].metrics
    }

    /// Whether a new metric was declared since the births (they must be sent again).
    pub fn birth_is_stale(&self) -> bool {
        self.devices.iter().any(|d| d.stale_birth)
    }

    /// The NDEATH payload registered as the will: `bdSeq` only (no seq, Sparkplug 3.0 6.4.18).
    pub fn death(&self, now_ms: u64) -> Outgoing {
        let payload = Payload {
            timestamp: Some(now_ms),
            metrics: vec![Metric {
                name: Some(names::BD_SEQ.into()),
                timestamp: Some(now_ms),
                datatype: Some(DataType::Int64.code()),
                value: Some(metric::Value::LongValue(self.bd_seq)),
                ..Default::default()
            }],
            ..Default::default()
        };
        Outgoing {
            topic: self.cfg.node.node_topic(NodeMessage::Death),
            payload: payload.encode_to_vec(),
            qos: Qos::AtLeastOnce,
            retain: false,
        }
    }

    /// The current values (as of their own time); a name not declared yet is declared (an
    /// alarm source seen after the birth: its whole block), which makes the births stale.
    pub fn update(&mut self, device: usize, samples: &[Sample]) {
        let d = &mut self.devices[device];
        for s in samples {
            let i = match d.metrics.index(&s.name) {
                Some(i) => i,
                None => match d.declare(&s.name) {
                    Some(i) => i,
                    None => continue,
                },
            };
            d.state[i].value = s.value.clone();
            d.state[i].unix_ms = s.unix_ms;
        }
    }

    /// NBIRTH (seq 0) and a DBIRTH per device (every device metric with its name, alias, type
    /// and current value): after a connection, and on a host's rebirth request.
    pub fn births(&mut self, now_ms: u64) -> Vec<Outgoing> {
        self.seq = 0;
        let node_values = [
            Value::Int64(self.bd_seq as i64),
            Value::Bool(false),
            Value::Text("springwatch".into()),
            Value::Text(self.cfg.version.clone()),
        ];
        let node_metrics = self
            .node_metrics
            .defs()
            .iter()
            .zip(node_values)
            .enumerate()
            .map(|(i, (def, v))| birth_metric(def, Catalogue::alias(i), now_ms, &v))
            .collect();
        let nbirth = self.payload(now_ms, node_metrics);
        let mut out = vec![self.outgoing(self.cfg.node.node_topic(NodeMessage::Birth), nbirth, Qos::AtMostOnce)];
        for d in 0..self.devices.len() {
            let dev = &mut self.devices[d];
            dev.stale_birth = false;
            let mut device_metrics = Vec::with_capacity(dev.state.len());
            for (i, (def, st)) in dev.metrics.defs().iter().zip(&mut dev.state).enumerate() {
                let ts = if st.unix_ms > 0 { st.unix_ms } else { now_ms };
                device_metrics.push(birth_metric(def, Catalogue::alias(i), ts, &st.value));
                st.sent = Some((st.value.clone(), now_ms));
            }
            let topic = self.cfg.node.device_topic(DeviceMessage::Birth, &self.devices[d].name);
            let dbirth = self.payload(now_ms, device_metrics);
            out.push(self.outgoing(topic, dbirth, Qos::AtMostOnce));
        }
        out
    }

    /// The device metrics due by exception (moved beyond their deadband since last sent, or not
    /// sent for `max_interval_ms`), marked sent: what the next DDATA carries, or, while the
    /// broker is away, what the spool keeps.
    pub fn due(&mut self, device: usize, now_ms: u64) -> Vec<Sample> {
        let mut out = Vec::new();
        let max_interval_ms = self.cfg.max_interval_ms;
        let d = &mut self.devices[device];
        for (def, st) in d.metrics.defs().iter().zip(&mut d.state) {
            // A command metric is the host's to write; an alarm's go with its transitions; a
            // value never set is not news (the birth declared it null).
            if def.writable || def.deadband == Deadband::Event || st.unix_ms == 0 {
                continue;
            }
            let due = match &st.sent {
                None => true,
                Some((v, at)) => def.deadband.exceeded(v, &st.value) || now_ms.saturating_sub(*at) >= max_interval_ms,
            };
            if due {
                out.push(Sample {
                    name: def.name.clone(),
                    unix_ms: st.unix_ms,
                    value: st.value.clone(),
                });
                st.sent = Some((st.value.clone(), now_ms));
            }
        }
        out
    }

    /// Marks these samples as sent now (an alarm transition, sent whole and at once).
    pub fn mark_sent(&mut self, device: usize, samples: &[Sample], now_ms: u64) {
        let d = &mut self.devices[device];
        for s in samples {
            if let Some(i) = d.metrics.index(&s.name) {
                d.state[i].sent = Some((s.value.clone(), now_ms));
            }
        }
    }

    /// A DDATA of these samples by alias (a name the births did not declare is sent with its
    /// name), flagged historical if they are late (store and forward).
    pub fn device_data(
        &mut self,
        device: usize,
        samples: &[Sample],
        historical: bool,
        now_ms: u64,
        qos: Qos,
    ) -> Outgoing {
        let d = &self.devices[device];
        let metrics = samples
            .iter()
            .map(|s| {
                let (alias, name) = match d.metrics.index(&s.name) {
                    Some(i) if !d.stale_birth => (Some(Catalogue::alias(i)), None),
                    _ => (None, Some(s.name.clone())),
                };
                let datatype = d.metrics.index(&s.name).map(|i| d.metrics.defs()[i].datatype);
                let mut m = value_metric(datatype, s.unix_ms, &s.value);
                m.alias = alias;
                m.name = name;
                if historical {
                    m.is_historical = Some(true);
                }
                m
            })
            .collect();
        let topic = self.cfg.node.device_topic(DeviceMessage::Data, &d.name);
        let payload = self.payload(now_ms, metrics);
        self.outgoing(topic, payload, qos)
    }

    /// The last message made was not handed to the connection: its seq is used again, so that
    /// a host sees no gap (it would take one for a lost message and ask for a rebirth).
    pub fn unsent(&mut self) {
        self.seq = self.seq.wrapping_sub(1);
    }

    fn payload(&mut self, now_ms: u64, metrics: Vec<Metric>) -> Vec<u8> {
        let p = Payload {
            timestamp: Some(now_ms),
            metrics,
            seq: Some(u64::from(self.seq)),
            ..Default::default()
        };
        self.seq = self.seq.wrapping_add(1);
        p.encode_to_vec()
    }

    fn outgoing(&self, topic: String, payload: Vec<u8>, qos: Qos) -> Outgoing {
        Outgoing {
            topic,
            payload,
            qos,
            retain: false,
        }
    }

    /// Reads an NCMD (`device` None) or a DCMD addressed to this node.
    pub fn command(&self, device: Option<&str>, payload: &[u8]) -> Vec<HostCommand> {
        let p = match Payload::decode(payload) {
            Ok(p) => p,
            Err(e) => return vec![HostCommand::Refused(format!("not a Sparkplug B payload: {e}"))],
        };
        let (index, catalogue) = match device {
            None => (0, &self.node_metrics),
            Some(d) => match self.device_index(d) {
                Some(i) => (i, &self.devices[i].metrics),
                None => return vec![HostCommand::Refused(format!("no device `{d}` on this node"))],
            },
        };
        // The operator's name rides in the same command (`Operator`); actions without it are
        // refused, since the journal must say who acted.
        let operator = p
            .metrics
            .iter()
            .find(|m| resolve(catalogue, m).is_some_and(|d| d.name == names::OPERATOR))
            .and_then(|m| match &m.value {
                Some(metric::Value::StringValue(s)) => Some(s.trim().to_string()),
                _ => None,
            });
        p.metrics
            .iter()
            .filter(|m| resolve(catalogue, m).is_none_or(|d| d.name != names::OPERATOR))
            .map(|m| read_command(catalogue, m, operator.as_deref(), index))
            .collect()
    }
}

/// The definition a written metric names, by its name or its alias.
fn resolve<'a>(catalogue: &'a Catalogue, m: &Metric) -> Option<&'a MetricDef> {
    let index = match (&m.name, m.alias) {
        (Some(n), _) => catalogue.index(n),
        (None, Some(a)) => catalogue.by_alias(a),
        (None, None) => None,
    };
    index.map(|i| &catalogue.defs()[i])
}

/// One written metric of a command.
fn read_command(catalogue: &Catalogue, m: &Metric, operator: Option<&str>, device: usize) -> HostCommand {
    use springwatch_wire::OperatorAction;
    let Some(def) = resolve(catalogue, m) else {
        return HostCommand::Refused(format!("unknown metric {:?} (alias {:?})", m.name, m.alias));
    };
    if !def.writable {
        return HostCommand::Refused(format!("`{}` is not writable", def.name));
    }
    let name = def.name.as_str();
    if name == names::REBIRTH {
        return match m.value {
            Some(metric::Value::BooleanValue(true)) => HostCommand::Rebirth,
            ref v => HostCommand::Refused(format!("`{name}`: expected true, got {v:?}")),
        };
    }
    let Some((source, leaf)) = name.strip_prefix("Alarms/").and_then(|r| r.rsplit_once('/')) else {
        return HostCommand::Refused(format!("`{name}`: not a command"));
    };
    let max_s = springwatch_wire::alarm::MAX_COMMAND_DURATION_S;
    let (action, duration_s) = match (leaf, &m.value) {
        (names::ACKNOWLEDGE, Some(metric::Value::BooleanValue(true))) => (OperatorAction::Ack, 0.0),
        (names::UNSHELVE, Some(metric::Value::BooleanValue(true))) => (OperatorAction::Unshelve, 0.0),
        // Int64 travels as long_value (two's complement in a uint64).
        (names::SHELVE, Some(metric::Value::LongValue(n))) if (1..=max_s as u64).contains(n) => {
            (OperatorAction::Shelve, *n as f64)
        }
        (_, v) => {
            return HostCommand::Refused(format!(
                "`{name}`: {v:?} is not a command value (Acknowledge and Unshelve take true, Shelve a duration of 1 s to a year)"
            ));
        }
    };
    match operator {
        Some(op) if !op.is_empty() && op.len() <= 32 && !op.chars().any(char::is_control) => HostCommand::Alarm {
            device,
            action,
            source: source.to_string(),
            operator: op.to_string(),
            duration_s,
        },
        _ => HostCommand::Refused(format!(
            "`{name}`: the command needs the operator's name (1–32 bytes) in `Operator`"
        )),
    }
}

impl Device {
    /// A metric first seen after the birth: an alarm source's whole block is declared.
    fn declare(&mut self, name: &str) -> Option<usize> {
        let source = name.strip_prefix("Alarms/")?.rsplit_once('/')?.0;
        push_alarm(&mut self.metrics, source);
        self.state.resize(self.metrics.len(), UNSET);
        self.stale_birth = true;
        self.metrics.index(name)
    }
}

fn birth_metric(def: &MetricDef, alias: u64, unix_ms: u64, v: &Value) -> Metric {
    let mut m = value_metric(Some(def.datatype), unix_ms, v);
    m.name = Some(def.name.clone());
    m.alias = Some(alias);
    m
}

fn value_metric(datatype: Option<DataType>, unix_ms: u64, v: &Value) -> Metric {
    let value = match v {
        Value::Double(x) => Some(metric::Value::DoubleValue(*x)),
        Value::Bool(b) => Some(metric::Value::BooleanValue(*b)),
        Value::Text(s) => Some(metric::Value::StringValue(s.clone())),
        Value::UInt64(n) => Some(metric::Value::LongValue(*n)),
        Value::Int64(n) => Some(metric::Value::LongValue(*n as u64)),
        Value::Null => None,
    };
    Metric {
        timestamp: Some(unix_ms),
        datatype: datatype.map(DataType::code),
        is_null: value.is_none().then_some(true),
        value,
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::{Deadbands, device_catalogue};

    fn session() -> EdgeSession {
        let cfg = SessionConfig {
            node: EdgeNodeId::new("g", "n").expect("ids"),
            max_interval_ms: 10_000,
            version: "0".into(),
        };
        let catalogue = || device_catalogue(&["k1y".into()], &["k1y".into()], &Deadbands::default());
        EdgeSession::new(cfg, vec![("s".into(), catalogue()), ("t".into(), catalogue())], 255)
    }

    fn sample(name: &str, ms: u64, v: Value) -> Sample {
        Sample {
            name: name.into(),
            unix_ms: ms,
            value: v,
        }
    }

    #[test]
    fn births_start_seq_at_zero_and_carry_bd_seq_which_the_death_repeats() {
        let mut s = session();
        s.next_connection();
        assert_eq!(s.bd_seq(), 0, "bdSeq wraps at 256");
        let births = s.births(1000);
        let topics: Vec<&str> = births.iter().map(|b| b.topic.as_str()).collect();
        assert_eq!(
            topics,
            ["spBv1.0/g/NBIRTH/n", "spBv1.0/g/DBIRTH/n/s", "spBv1.0/g/DBIRTH/n/t"],
            "a DBIRTH per device after the NBIRTH"
        );
        let nb = Payload::decode(births[0].payload.as_slice()).expect("NBIRTH");
        assert_eq!(nb.seq, Some(0));
        assert_eq!(nb.metrics[0].name.as_deref(), Some("bdSeq"));
        assert_eq!(nb.metrics[0].value, Some(metric::Value::LongValue(0)));
        for (i, b) in births[1..].iter().enumerate() {
            let db = Payload::decode(b.payload.as_slice()).expect("DBIRTH");
            assert_eq!(db.seq, Some(1 + i as u64));
            assert!(db.metrics.iter().all(|m| m.name.is_some() && m.alias.is_some()));
        }
        let death = Payload::decode(s.death(2000).payload.as_slice()).expect("NDEATH");
        assert_eq!(death.seq, None, "NDEATH has no seq");
        assert_eq!(death.metrics[0].value, Some(metric::Value::LongValue(0)));
        // seq runs on over data messages and wraps at 255.
        for expect in 3..=300u64 {
            let d = s.device_data(1, &[], false, 3000, Qos::AtMostOnce);
            assert_eq!(d.topic, "spBv1.0/g/DDATA/n/t");
            assert_eq!(
                Payload::decode(d.payload.as_slice()).expect("DDATA").seq,
                Some(expect % 256)
            );
        }
    }

    #[test]
    fn data_go_by_exception_and_at_least_every_interval() {
        let mut s = session();
        s.update(0, &[sample("Springs/k1y/Stiffness", 100, Value::Double(1.0e6))]);
        let _ = s.births(100);
        assert!(s.due(0, 200).is_empty(), "sent in the birth");
        s.update(0, &[sample("Springs/k1y/Stiffness", 300, Value::Double(1.0005e6))]);
        assert!(s.due(0, 300).is_empty(), "inside the 0.1 % deadband");
        s.update(0, &[sample("Springs/k1y/Stiffness", 400, Value::Double(0.99e6))]);
        let due = s.due(0, 400);
        assert!(s.due(1, 400).is_empty(), "the other device has nothing of it");
        assert_eq!(due.len(), 1);
        assert_eq!(due[0].unix_ms, 400, "the value's own time");
        assert!(s.due(0, 5000).is_empty());
        assert_eq!(s.due(0, 10_400).len(), 1, "refreshed after 10 s");
        let d = s.device_data(0, &due, true, 500, Qos::AtLeastOnce);
        let p = Payload::decode(d.payload.as_slice()).expect("DDATA");
        assert_eq!(p.metrics[0].name, None, "alias only after the birth");
        assert_eq!(p.metrics[0].is_historical, Some(true));
    }

    #[test]
    fn a_new_alarm_source_is_declared_and_stales_the_birth() {
        let mut s = session();
        let _ = s.births(0);
        s.update(
            0,
            &[sample(
                "Alarms/sensor:2y/State",
                10,
                Value::Text("unacknowledged".into()),
            )],
        );
        assert!(s.birth_is_stale());
        let d = s.device_data(
            0,
            &[sample("Alarms/sensor:2y/State", 10, Value::Text("x".into()))],
            false,
            10,
            Qos::AtLeastOnce,
        );
        let p = Payload::decode(d.payload.as_slice()).expect("DDATA");
        assert_eq!(p.metrics[0].name.as_deref(), Some("Alarms/sensor:2y/State"));
        let births = s.births(20);
        let db = Payload::decode(births[1].payload.as_slice()).expect("DBIRTH");
        assert!(
            db.metrics
                .iter()
                .any(|m| m.name.as_deref() == Some("Alarms/sensor:2y/Acknowledge"))
        );
    }

    #[test]
    fn commands_by_name_or_alias_with_the_operator_and_refusals_that_say_why() {
        use springwatch_wire::OperatorAction;
        let s = session();
        let ack_alias = Catalogue::alias(s.device_catalogue(0).index("Alarms/k1y/Acknowledge").expect("declared"));
        let cmd = |ms: Vec<Metric>| {
            Payload {
                metrics: ms,
                ..Default::default()
            }
            .encode_to_vec()
        };
        let operator = |name: &str| Metric {
            name: Some("Operator".into()),
            value: Some(metric::Value::StringValue(name.into())),
            ..Default::default()
        };
        let ack_by_alias = Metric {
            alias: Some(ack_alias),
            value: Some(metric::Value::BooleanValue(true)),
            ..Default::default()
        };
        assert_eq!(
            s.command(Some("s"), &cmd(vec![ack_by_alias.clone(), operator("maria")])),
            vec![HostCommand::Alarm {
                device: 0,
                action: OperatorAction::Ack,
                source: "k1y".into(),
                operator: "maria".into(),
                duration_s: 0.0
            }]
        );
        let shelve = Metric {
            name: Some("Alarms/k1y/Shelve".into()),
            value: Some(metric::Value::LongValue(3600)),
            ..Default::default()
        };
        assert!(matches!(
            &s.command(Some("t"), &cmd(vec![operator("olga"), shelve]))[0],
            HostCommand::Alarm { device: 1, action: OperatorAction::Shelve, duration_s, .. } if *duration_s == 3600.0
        ));
        // Without the operator's name, or with a value no command has: refused, saying why.
        assert!(
            matches!(&s.command(Some("s"), &cmd(vec![ack_by_alias]))[0], HostCommand::Refused(w) if w.contains("Operator"))
        );
        let negative = Metric {
            name: Some("Alarms/k1y/Shelve".into()),
            value: Some(metric::Value::LongValue(-5i64 as u64)),
            ..Default::default()
        };
        assert!(
            matches!(&s.command(Some("s"), &cmd(vec![operator("olga"), negative]))[0], HostCommand::Refused(w) if w.contains("duration"))
        );
        let rebirth = cmd(vec![Metric {
            name: Some("Node Control/Rebirth".into()),
            value: Some(metric::Value::BooleanValue(true)),
            ..Default::default()
        }]);
        assert_eq!(s.command(None, &rebirth), vec![HostCommand::Rebirth]);
        let not_writable = cmd(vec![Metric {
            name: Some("Springs/k1y/Stiffness".into()),
            value: Some(metric::Value::DoubleValue(0.0)),
            ..Default::default()
        }]);
        assert!(
            matches!(&s.command(Some("s"), &not_writable)[0], HostCommand::Refused(w) if w.contains("not writable"))
        );
        assert!(matches!(&s.command(Some("other"), &rebirth)[0], HostCommand::Refused(w) if w.contains("no device")));
        assert!(matches!(&s.command(None, b"\xff\xff")[0], HostCommand::Refused(w) if w.contains("not a Sparkplug")));
    }
}
