//! The plant view's shell: one MQTT connection to the plant's broker as a Sparkplug host
//! application ([`crate::host::PlantHost`]), optionally the primary host (`STATE`, retained,
//! with its offline will). It publishes the host's view for the web page and sends the
//! operators' acknowledges as DCMDs.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, Sender};

use crate::host::{HostAction, PlantHost, PlantView};
use crate::link::{Link, LinkEvent, LinkSettings};
use crate::process::wall_ms;
use crate::session::{Outgoing, Qos};
use crate::topic::host_state_topic;

#[derive(Debug, Clone)]
pub struct PlantViewConfig {
    pub link: LinkSettings,
    pub group: String,
    /// The Sparkplug primary host id this view announces (`spBv1.0/STATE/<id>`); none: not
    /// a primary host (edges configured with `primary_host` then wait for another).
    pub host_id: Option<String>,
    /// A node silent this long is stale (the edges send every metric at least every
    /// `max_interval_s`, 10 s by default).
    pub stale_after: Duration,
}

/// An operator's acknowledge from the page.
#[derive(Debug)]
pub struct AckRequest {
    pub node: String,
    pub screen: String,
    pub source: String,
    pub operator: String,
    /// Sent (the result comes back as the alarm's state), or why not.
    pub reply: Sender<Result<(), String>>,
}

/// Reconnection backoff: from 0.5 s, doubling to 30 s (as the edges).
const BACKOFF_MIN: Duration = Duration::from_millis(500);
const BACKOFF_MAX: Duration = Duration::from_secs(30);

/// `{"online": b, "timestamp": ms}` on `spBv1.0/STATE/<id>`, retained (Sparkplug 3.0).
fn state_message(host_id: &str, online: bool, ms: u64) -> Outgoing {
    Outgoing {
        topic: host_state_topic(host_id),
        payload: serde_json::json!({ "online": online, "timestamp": ms })
            .to_string()
            .into_bytes(),
        qos: Qos::AtLeastOnce,
        retain: true,
    }
}

/// Runs until `shutdown`: the view goes into `view` every 250 ms.
pub fn run(cfg: &PlantViewConfig, view: &Mutex<Option<PlantView>>, acks: &Receiver<AckRequest>, shutdown: &AtomicBool) {
    let mut host = PlantHost::new(&cfg.group, cfg.stale_after.as_millis() as u64);
    let mut link: Option<Link> = None;
    let mut retry_at = Instant::now();
    let mut backoff = BACKOFF_MIN;
    let mut last_view = Instant::now() - Duration::from_secs(1);
    // The birth time of this connection's STATE: its will carries the same (Sparkplug 3.0).
    let mut state_ms = 0;
    while !shutdown.load(Ordering::Relaxed) {
        if link.is_none() && Instant::now() >= retry_at {
            state_ms = wall_ms();
            let will = cfg.host_id.as_ref().map(|h| state_message(h, false, state_ms));
            link = Some(Link::open(&cfg.link, will.as_ref()));
        }
        if let Some(l) = &link {
            let mut down = false;
            while let Ok(event) = l.events().recv_timeout(Duration::from_millis(20)) {
                match event {
                    LinkEvent::Connected => {
                        tracing::info!(group = %cfg.group, "plant view connected to the broker");
                        backoff = BACKOFF_MIN;
                        l.subscribe(&host.filter());
                        for HostAction::Publish(m) in host.on_connected(wall_ms()) {
                            l.publish(m);
                        }
                        if let Some(h) = &cfg.host_id {
                            l.publish(state_message(h, true, state_ms));
                        }
                    }
                    LinkEvent::Message { topic, payload } => {
                        for HostAction::Publish(m) in host.on_message(&topic, &payload, wall_ms()) {
                            tracing::info!(topic = %m.topic, "rebirth requested (data from a node whose birth this view has not seen)");
                            l.publish(m);
                        }
                    }
                    LinkEvent::Down { reason, .. } => {
                        tracing::warn!(%reason, retry_in_s = backoff.as_secs_f64(), "plant view lost the broker");
                        down = true;
                        break;
                    }
                    LinkEvent::Sent(_) | LinkEvent::Acked(_) => {}
                }
                if last_view.elapsed() >= Duration::from_millis(250) {
                    break;
                }
            }
            if down {
                link = None;
                retry_at = Instant::now() + backoff;
                backoff = (backoff * 2).min(BACKOFF_MAX);
            }
        } else {
            std::thread::sleep(Duration::from_millis(20));
        }
        while let Ok(a) = acks.try_recv() {
            let sent = host
                .acknowledge(&a.node, &a.screen, &a.source, &a.operator, wall_ms())
                .and_then(|m| match &link {
                    Some(l) if l.publish(m) => Ok(()),
                    _ => Err("the plant view is not connected to the broker".to_string()),
                });
            if sent.is_ok() {
                tracing::info!(node = %a.node, screen = %a.screen, source = %a.source, operator = %a.operator, "acknowledge sent");
            }
            let _ = a.reply.send(sent);
        }
        if last_view.elapsed() >= Duration::from_millis(250) {
            last_view = Instant::now();
            if let Ok(mut v) = view.lock() {
                *v = Some(host.view(wall_ms()));
            }
        }
    }
    if let (Some(l), Some(h)) = (&link, &cfg.host_id) {
        // A clean stop says so itself (the will is for an unclean one).
        l.publish(state_message(h, false, state_ms));
        std::thread::sleep(Duration::from_millis(100));
    }
    if let Some(l) = &link {
        l.disconnect();
    }
}

/// The view shared with the web page, and the channel its acknowledges go in.
pub fn shared() -> (Arc<Mutex<Option<PlantView>>>, Sender<AckRequest>, Receiver<AckRequest>) {
    let (tx, rx) = crossbeam::channel::bounded(64);
    (Arc::new(Mutex::new(None)), tx, rx)
}
