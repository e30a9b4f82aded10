//! springwatch-mqtt: the Sparkplug B edge node. It subscribes to each screen's estimates, alarm
//! events and stream status over iceoryx2 and publishes them to the plant's MQTT broker
//! (Eclipse Sparkplug 3.0): one edge node per PC, one device per screen.
//!
//! - [`sparkplug_b`]: the payload types, generated from `proto/sparkplug_b.proto`.
//! - [`topic`]: Sparkplug topics and ids.
//! - [`metrics`]: the metric names an integrator maps (README "SCADA over MQTT").
//! - [`session`]: the pure edge-node core: births, seq and bdSeq, aliases, report by exception.
//! - [`spool`]: what waits on disk while the broker is away; [`follow`]: what the journal
//!   holds that the wire did not bring.
//! - [`process`]: the shell: iceoryx2 in, the MQTT client out, commands back.
//! - [`host`]: the plant view's pure Sparkplug host core (every edge node and screen of a
//!   group, stale nodes, rebirth requests, acknowledges as DCMD); [`plant_view`]: its shell.

pub mod command;
pub mod config;
pub mod follow;
pub mod host;
pub mod link;
pub mod metrics;
pub mod plant_view;
pub mod process;
pub mod session;
#[rustfmt::skip]
#[allow(clippy::all, clippy::pedantic, missing_docs)]
pub mod sparkplug_b;
pub mod spool;
pub mod topic;
