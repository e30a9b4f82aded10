//! Sparkplug B topics (Sparkplug 3.0, 4.1): `spBv1.0/<group>/<type>/<node>[/<device>]`, and
//! the host application's `spBv1.0/STATE/<host>`.

/// The namespace of every Sparkplug B topic.
pub const NAMESPACE: &str = "spBv1.0";

/// Why an id cannot be a Sparkplug group, node, device or host id.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdError {
    #[error("Sparkplug {what} id is empty")]
    Empty { what: &'static str },
    #[error("Sparkplug {what} id `{id}` contains `{ch}`: MQTT topic characters / + # are not allowed")]
    Reserved { what: &'static str, id: String, ch: char },
    #[error("Sparkplug {what} id `{id}` is longer than 64 bytes")]
    TooLong { what: &'static str, id: String },
}

/// Checks one id (a topic level of its own: no `/`, `+` or `#`, not empty).
pub fn check_id(what: &'static str, id: &str) -> Result<(), IdError> {
    if id.is_empty() {
        return Err(IdError::Empty { what });
    }
    if let Some(ch) = id.chars().find(|c| matches!(c, '/' | '+' | '#') || c.is_control()) {
        return Err(IdError::Reserved {
            what,
            id: id.to_string(),
            ch,
        });
    }
    if id.len() > 64 {
        return Err(IdError::TooLong {
            what,
            id: id.to_string(),
        });
    }
    Ok(())
}

/// Node-level message types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeMessage {
    Birth,
    Death,
    Data,
    Command,
}

/// Device-level message types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceMessage {
    Birth,
    Death,
    Data,
    Command,
}

impl NodeMessage {
    fn as_str(self) -> &'static str {
        match self {
            NodeMessage::Birth => "NBIRTH",
            NodeMessage::Death => "NDEATH",
            NodeMessage::Data => "NDATA",
            NodeMessage::Command => "NCMD",
        }
    }
}

impl DeviceMessage {
    fn as_str(self) -> &'static str {
        match self {
            DeviceMessage::Birth => "DBIRTH",
            DeviceMessage::Death => "DDEATH",
            DeviceMessage::Data => "DDATA",
            DeviceMessage::Command => "DCMD",
        }
    }
}

/// The ids of one edge node (checked once, at start).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EdgeNodeId {
    pub group: String,
    pub node: String,
}

impl EdgeNodeId {
    pub fn new(group: &str, node: &str) -> Result<EdgeNodeId, IdError> {
        check_id("group", group)?;
        check_id("edge node", node)?;
        Ok(EdgeNodeId {
            group: group.to_string(),
            node: node.to_string(),
        })
    }

    pub fn node_topic(&self, m: NodeMessage) -> String {
        format!("{NAMESPACE}/{}/{}/{}", self.group, m.as_str(), self.node)
    }

    pub fn device_topic(&self, m: DeviceMessage, device: &str) -> String {
        format!("{NAMESPACE}/{}/{}/{}/{device}", self.group, m.as_str(), self.node)
    }

    /// What the node subscribes to: its own NCMD and the DCMD of its devices.
    pub fn command_filters(&self) -> [String; 2] {
        [
            self.node_topic(NodeMessage::Command),
            format!("{NAMESPACE}/{}/DCMD/{}/+", self.group, self.node),
        ]
    }

    /// Reads a command topic addressed to this node: `None` for the node itself (NCMD),
    /// `Some(device)` for a DCMD; an error for anything else.
    pub fn parse_command<'a>(&self, topic: &'a str) -> Option<Option<&'a str>> {
        let mut levels = topic.split('/');
        let (ns, group, kind, node) = (levels.next()?, levels.next()?, levels.next()?, levels.next()?);
        if ns != NAMESPACE || group != self.group || node != self.node {
            return None;
        }
        match (kind, levels.next(), levels.next()) {
            ("NCMD", None, _) => Some(None),
            ("DCMD", Some(device), None) => Some(Some(device)),
            _ => None,
        }
    }
}

/// The topic of a primary host application's state (Sparkplug 3.0, 5.2): retained JSON
/// `{"online": bool, "timestamp": ms}`.
pub fn host_state_topic(host: &str) -> String {
    format!("{NAMESPACE}/STATE/{host}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_are_as_the_specification_spells_them() {
        let id = EdgeNodeId::new("springwatch", "edge-1").expect("ids");
        assert_eq!(id.node_topic(NodeMessage::Birth), "spBv1.0/springwatch/NBIRTH/edge-1");
        assert_eq!(
            id.device_topic(DeviceMessage::Data, "SLK3661W"),
            "spBv1.0/springwatch/DDATA/edge-1/SLK3661W"
        );
        assert_eq!(id.parse_command("spBv1.0/springwatch/NCMD/edge-1"), Some(None));
        assert_eq!(id.parse_command("spBv1.0/springwatch/DCMD/edge-1/s2"), Some(Some("s2")));
        assert_eq!(id.parse_command("spBv1.0/springwatch/DCMD/edge-2/s2"), None);
        assert_eq!(id.parse_command("spBv1.0/springwatch/DDATA/edge-1/s2"), None);
        assert_eq!(id.parse_command("spBv1.0/other/NCMD/edge-1"), None);
        assert_eq!(host_state_topic("scada"), "spBv1.0/STATE/scada");
    }

    #[test]
    fn an_id_with_a_topic_character_is_refused_by_name() {
        let e = EdgeNodeId::new("plant/a", "n").expect_err("slash");
        assert_eq!(
            e.to_string(),
            "Sparkplug group id `plant/a` contains `/`: MQTT topic characters / + # are not allowed"
        );
        assert!(EdgeNodeId::new("g", "").is_err());
        assert!(EdgeNodeId::new("g", "n#").is_err());
        assert!(check_id("device", &"x".repeat(65)).is_err());
    }
}
