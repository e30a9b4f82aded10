//! One MQTT connection (rumqttc): the client, and a thread that drives it and turns what
//! happens into [`LinkEvent`]s. A connection that drops is not retried here: the bridge makes
//! a new one, so that each carries its own will (the NDEATH with the next bdSeq).

use std::sync::Arc;
use std::time::Duration;

use crossbeam::channel::{Receiver, Sender, unbounded};
use rumqttc::{
    Client, ConnectReturnCode, ConnectionError, Event, LastWill, MqttOptions, Outgoing, Packet, QoS, TlsConfiguration,
    Transport,
};

use crate::config::Broker;
use crate::session::{Outgoing as Message, Qos};

/// What the connection thread reports, in the order it happened.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkEvent {
    /// CONNACK accepted.
    Connected,
    /// A PUBLISH went out with this packet id (0 for QoS 0), in the order published.
    Sent(u16),
    /// The broker acknowledged this QoS-1 packet id.
    Acked(u16),
    /// A message on a subscribed topic.
    Message { topic: String, payload: Vec<u8> },
    /// The connection is gone (or never came): why, in words for the log.
    Down { reason: String, refused: bool },
}

/// How to reach and log in to the broker.
#[derive(Debug, Clone)]
pub struct LinkSettings {
    pub broker: Broker,
    pub client_id: String,
    pub credentials: Option<(String, String)>,
    /// The TLS client configuration (mqtts://).
    pub tls: Option<Arc<rustls::ClientConfig>>,
    pub keep_alive: Duration,
}

/// A live (or connecting) MQTT connection.
pub struct Link {
    client: Client,
    events: Receiver<LinkEvent>,
}

impl Link {
    /// Starts connecting, with `will` as the MQTT last will (an edge node's NDEATH, a primary
    /// host's STATE offline; none for a host that is not primary).
    pub fn open(s: &LinkSettings, will: Option<&Message>) -> Link {
        let mut opts = MqttOptions::new(s.client_id.clone(), s.broker.host.clone(), s.broker.port);
        opts.set_keep_alive(s.keep_alive);
        // Sparkplug 3.0 with MQTT 3.1.1: clean session.
        opts.set_clean_session(true);
        opts.set_max_packet_size(1 << 20, 1 << 20);
        if let Some(will) = will {
            opts.set_last_will(LastWill::new(
                will.topic.clone(),
                will.payload.clone(),
                qos(will.qos),
                will.retain,
            ));
        }
        if let Some((user, password)) = &s.credentials {
            opts.set_credentials(user.clone(), password.clone());
        }
        if let Some(tls) = &s.tls {
            opts.set_transport(Transport::tls_with_config(TlsConfiguration::Rustls(Arc::clone(tls))));
        }
        let (client, connection) = Client::new(opts, 1024);
        let (tx, events) = unbounded();
        let spawned = std::thread::Builder::new()
            .name("mqtt-link".into())
            .spawn(move || drive(connection, tx));
        if let Err(e) = spawned {
            tracing::error!(error = %e, "cannot start the MQTT connection thread");
        }
        Link { client, events }
    }

    pub fn events(&self) -> &Receiver<LinkEvent> {
        &self.events
    }

    /// Hands a message to the connection without blocking; false if its queue is full (the
    /// caller keeps what must not be lost).
    pub fn publish(&self, m: Message) -> bool {
        self.client
            .try_publish(m.topic, qos(m.qos), m.retain, m.payload)
            .is_ok()
    }

    pub fn subscribe(&self, filter: &str) -> bool {
        self.client.try_subscribe(filter, QoS::AtLeastOnce).is_ok()
    }

    /// A clean MQTT DISCONNECT (the broker then does not publish the will).
    pub fn disconnect(&self) {
        let _ = self.client.try_disconnect();
    }
}

fn qos(q: Qos) -> QoS {
    match q {
        Qos::AtMostOnce => QoS::AtMostOnce,
        Qos::AtLeastOnce => QoS::AtLeastOnce,
    }
}

/// The connection thread: until the connection drops or the client is gone.
fn drive(mut connection: rumqttc::Connection, tx: Sender<LinkEvent>) {
    for event in connection.iter() {
        let out = match event {
            Ok(Event::Incoming(Packet::ConnAck(_))) => LinkEvent::Connected,
            Ok(Event::Incoming(Packet::PubAck(ack))) => LinkEvent::Acked(ack.pkid),
            Ok(Event::Incoming(Packet::Publish(p))) => LinkEvent::Message {
                topic: p.topic,
                payload: p.payload.to_vec(),
            },
            Ok(Event::Outgoing(Outgoing::Publish(pkid))) => LinkEvent::Sent(pkid),
            Ok(_) => continue,
            Err(e) => {
                let _ = tx.send(down(&e));
                return;
            }
        };
        if tx.send(out).is_err() {
            return;
        }
    }
}

fn down(e: &ConnectionError) -> LinkEvent {
    match e {
        ConnectionError::ConnectionRefused(code) => LinkEvent::Down {
            reason: match code {
                ConnectReturnCode::BadUserNamePassword => {
                    "the broker refused the connection: bad user name or password (check the MQTT user and its password file)".into()
                }
                ConnectReturnCode::NotAuthorized => {
                    // mosquitto answers a wrong password with this code too (MQTT 3.1.1).
                    "the broker refused the connection: not authorised, a wrong user name or password or a user the broker does not allow (check the MQTT user, its password file and the broker's ACL)".into()
                }
                ConnectReturnCode::BadClientId => {
                    "the broker refused the connection: client id rejected".into()
                }
                other => format!("the broker refused the connection: {other:?}"),
            },
            refused: true,
        },
        ConnectionError::Tls(e) => LinkEvent::Down {
            reason: format!(
                "TLS with the broker failed: {e} (is the CA file the one that signed the broker's certificate, and does the certificate name this host?)"
            ),
            refused: true,
        },
        other => LinkEvent::Down {
            reason: other.to_string(),
            refused: false,
        },
    }
}

/// The TLS client configuration: the CA file's certificates, else the system's roots.
pub fn tls_config(ca_file: Option<&std::path::Path>) -> Result<Arc<rustls::ClientConfig>, String> {
    let mut roots = rustls::RootCertStore::empty();
    let path = ca_file.unwrap_or(std::path::Path::new("/etc/ssl/certs/ca-certificates.crt"));
    let pem = std::fs::read(path).map_err(|e| format!("CA file {}: {e}", path.display()))?;
    let mut added = 0;
    for cert in rustls_pemfile::certs(&mut pem.as_slice()) {
        let cert = cert.map_err(|e| format!("CA file {}: {e}", path.display()))?;
        roots
            .add(cert)
            .map_err(|e| format!("CA file {}: {e}", path.display()))?;
        added += 1;
    }
    if added == 0 {
        return Err(format!("CA file {}: no PEM certificate in it", path.display()));
    }
    // ring, not aws-lc: it builds with cc alone. rustls 0.23.48 deprecates it for lacking
    // post-quantum key exchange, which brokers on plant networks do not offer yet either.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| format!("TLS: {e}"))?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(Arc::new(config))
}
