//! Bridge settings (`[mqtt]` in the pipeline file; configs/README.md "MQTT"), and the broker
//! address.

use std::path::PathBuf;

use serde::Deserialize;
use springwatch_model::config::Checker;

use crate::metrics::Deadbands;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MqttConfig {
    /// The broker, `mqtt://HOST:PORT` or `mqtts://HOST:PORT` (TLS); none: no bridge.
    pub url: Option<String>,
    /// Sparkplug group id.
    pub group: String,
    /// Sparkplug edge node id; empty: this machine's host name.
    pub node: String,
    /// MQTT client id; empty: `springwatch-<node>`.
    pub client_id: String,
    /// User name, and the file holding the password (never the password itself).
    pub user: Option<String>,
    pub password_file: Option<PathBuf>,
    /// CA certificate (PEM) that signed the broker's certificate (`mqtts://`); none: the
    /// system's roots.
    pub ca_file: Option<PathBuf>,
    /// Wait for this primary host application's `STATE` to be online before publishing.
    pub primary_host: Option<String>,
    /// Every metric is sent at least this often, s.
    pub max_interval_s: f64,
    /// MQTT keep-alive, s: the broker publishes the NDEATH will after 1.5× this of silence.
    pub keep_alive_s: f64,
    /// Reconnection backoff: first wait and longest wait, s.
    pub reconnect_min_s: f64,
    pub reconnect_max_s: f64,
    /// The spool of data waiting for the broker; none: beside the alarm journal's directory.
    pub spool: Option<PathBuf>,
    /// Most spool size, MiB: past it the oldest estimates go (alarm transitions never).
    pub spool_max_mib: f64,
    /// 1: alarm transitions and historical data at QoS 1, so that the bridge knows the broker
    /// has them before letting them go. 0: strict Sparkplug (data at QoS 0); a transition
    /// written to a connection in the moment it drops can then be lost.
    pub alarm_qos: u8,
    pub deadband: Deadbands,
}

impl Default for MqttConfig {
    fn default() -> MqttConfig {
        MqttConfig {
            url: None,
            group: "springwatch".into(),
            node: String::new(),
            client_id: String::new(),
            user: None,
            password_file: None,
            ca_file: None,
            primary_host: None,
            max_interval_s: 10.0,
            keep_alive_s: 5.0,
            reconnect_min_s: 0.5,
            reconnect_max_s: 30.0,
            spool: None,
            spool_max_mib: 64.0,
            alarm_qos: 1,
            deadband: Deadbands::default(),
        }
    }
}

impl MqttConfig {
    pub fn check(&self, prefix: &str, c: &mut Checker) {
        let k = |n: &str| format!("{prefix}.{n}");
        if let Some(url) = &self.url
            && let Err(e) = Broker::parse(url)
        {
            c.fail(k("url"), "mqtt://HOST:PORT or mqtts://HOST:PORT", e);
        }
        for (key, id) in [("group", &self.group), ("node", &self.node)] {
            if !(key == "node" && id.is_empty())
                && let Err(e) = crate::topic::check_id(if key == "group" { "group" } else { "edge node" }, id)
            {
                c.fail(k(key), "a Sparkplug id: no / + #, 1–64 bytes", e);
            }
        }
        if let Some(h) = &self.primary_host
            && let Err(e) = crate::topic::check_id("host", h)
        {
            c.fail(k("primary_host"), "a Sparkplug id: no / + #, 1–64 bytes", e);
        }
        if self.user.is_some() != self.password_file.is_some() {
            c.fail(k("password_file"), "given together with user", "only one of them");
        }
        c.within(k("max_interval_s"), self.max_interval_s, 0.1, 3600.0, "s");
        c.within(k("keep_alive_s"), self.keep_alive_s, 1.0, 600.0, "s");
        c.within(k("reconnect_min_s"), self.reconnect_min_s, 0.01, 60.0, "s");
        c.within(
            k("reconnect_max_s"),
            self.reconnect_max_s,
            self.reconnect_min_s,
            3600.0,
            "s",
        );
        c.within(k("spool_max_mib"), self.spool_max_mib, 0.01, 1_000_000.0, "MiB");
        if self.alarm_qos > 1 {
            c.fail(k("alarm_qos"), "0 or 1", self.alarm_qos);
        }
        let d = &self.deadband;
        c.within(k("deadband.stiffness_rel"), d.stiffness_rel, 0.0, 0.5, "relative");
        c.within(k("deadband.change_abs"), d.change_abs, 0.0, 0.5, "relative");
        c.within(k("deadband.mass_kg"), d.mass_kg, 0.0, 1.0e5, "kg");
        c.within(k("deadband.speed_rad_s"), d.speed_rad_s, 0.0, 1.0e3, "rad/s");
    }

    /// The edge node id: the setting, else the host name.
    pub fn node_id(&self) -> String {
        if !self.node.is_empty() {
            return self.node.clone();
        }
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_default();
        // A host name with a character Sparkplug forbids would be refused: replace it.
        let host: String = host
            .chars()
            .map(|c| {
                if matches!(c, '/' | '+' | '#') || c.is_control() {
                    '_'
                } else {
                    c
                }
            })
            .take(64)
            .collect();
        if host.is_empty() {
            "springwatch-edge".into()
        } else {
            host
        }
    }
}

/// Where the broker is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Broker {
    pub host: String,
    pub port: u16,
    pub tls: bool,
}

impl Broker {
    /// `mqtt://HOST[:PORT]` (1883) or `mqtts://HOST[:PORT]` (8883).
    pub fn parse(url: &str) -> Result<Broker, String> {
        let (tls, rest) = if let Some(r) = url.strip_prefix("mqtts://") {
            (true, r)
        } else if let Some(r) = url.strip_prefix("mqtt://") {
            (false, r)
        } else {
            return Err(format!("`{url}`: expected mqtt://HOST:PORT or mqtts://HOST:PORT"));
        };
        let rest = rest.trim_end_matches('/');
        let (host, port) = match rest.rsplit_once(':') {
            Some((h, p)) if !h.ends_with(']') || h.starts_with('[') => {
                let port = p
                    .parse::<u16>()
                    .ok()
                    .filter(|&p| p > 0)
                    .ok_or_else(|| format!("`{url}`: port `{p}` is not 1–65535"))?;
                (h, port)
            }
            _ => (rest, if tls { 8883 } else { 1883 }),
        };
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() || host.contains('/') || host.contains('@') {
            return Err(format!(
                "`{url}`: no host name (credentials go in user and password_file)"
            ));
        }
        Ok(Broker {
            host: host.to_string(),
            port,
            tls,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn broker_urls_parse_and_bad_ones_say_why() {
        assert_eq!(
            Broker::parse("mqtt://127.0.0.1:1884"),
            Ok(Broker {
                host: "127.0.0.1".into(),
                port: 1884,
                tls: false
            })
        );
        assert_eq!(
            Broker::parse("mqtts://broker.plant").map(|b| (b.port, b.tls)),
            Ok((8883, true))
        );
        assert_eq!(Broker::parse("mqtt://[::1]:1883").map(|b| b.host), Ok("::1".into()));
        assert!(Broker::parse("http://x").is_err());
        assert!(Broker::parse("mqtt://x:0").unwrap_err().contains("port"));
        assert!(Broker::parse("mqtt://user:pw@x:1883").is_err());
    }

    #[test]
    fn every_bad_key_is_named() {
        let cfg = MqttConfig {
            url: Some("tcp://x".into()),
            group: "a/b".into(),
            user: Some("u".into()),
            alarm_qos: 2,
            keep_alive_s: 0.0,
            ..MqttConfig::default()
        };
        let mut c = Checker::new();
        cfg.check("mqtt", &mut c);
        let e = c.finish("test").expect_err("bad").to_string();
        for key in [
            "mqtt.url",
            "mqtt.group",
            "mqtt.password_file",
            "mqtt.alarm_qos",
            "mqtt.keep_alive_s",
        ] {
            assert!(e.contains(key), "{key} not named in {e}");
        }
        let mut c = Checker::new();
        MqttConfig::default().check("mqtt", &mut c);
        assert!(c.is_empty());
    }
}
