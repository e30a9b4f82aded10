//! Port set-up in one place: subscribers, publishers, listeners, notifiers, the operator
//! command service and the WaitSet, each with springwatch's settings and its error mapped to
//! [`IpcError`] naming what failed. Re-exported from [`crate::ipc`]; use them as
//! `ipc::subscriber(...)`, `ipc::notifier(...)`.
//!
//! A typical process shell:
//! ```ignore
//! let names = ServiceNames::new(&screen.name);
//! let node = settings.node(ipc::node_names::ESTIMATOR)?;
//! let frames = ipc::subscriber(&ipc::pubsub::<SensorFrame>(&node, &names.frames()?)?, "create frame subscriber")?;
//! let ready = ipc::event(&node, &names.frames_ready()?)?;
//! let listener = ipc::listener(&ready, "create listener")?;
//! let waitset = ipc::waitset()?;
//! let _guard = waitset.attach_notification(&listener).iox("attach listener")?;
//! while let Some(frame) = frames.receive().iox("receive frame")? { /* … */ }
//! ```

use std::time::Duration;

use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe, request_response};

use crate::alarm::{CommandReply, OperatorCommand};
use crate::ipc::{Delivery, IpcError, MAX_NODES, SLOW_HOLD, SUBSCRIBER_BUFFER, ServiceNames};

/// A node of a springwatch process (from [`IpcSettings::node`](crate::ipc::IpcSettings::node)).
pub type IpcNode = Node<ipc::Service>;
/// A pub/sub service of payload `T` (from [`crate::ipc::pubsub`]).
pub type PubSubService<T> = publish_subscribe::PortFactory<ipc::Service, T, ()>;
/// An event service (from [`crate::ipc::event`]).
pub type EventService = event::PortFactory<ipc::Service>;
pub type Publisher<T> = iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>;
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>;
pub type Listener = iceoryx2::port::listener::Listener<ipc::Service>;
pub type Notifier = iceoryx2::port::notifier::Notifier<ipc::Service>;
/// The operator command service: [`OperatorCommand`] requests, [`CommandReply`] responses.
pub type CommandService = request_response::PortFactory<ipc::Service, OperatorCommand, (), CommandReply, ()>;
pub type CommandServer = iceoryx2::port::server::Server<ipc::Service, OperatorCommand, (), CommandReply, ()>;
pub type CommandClient = iceoryx2::port::client::Client<ipc::Service, OperatorCommand, (), CommandReply, ()>;
pub type WaitSet = iceoryx2::waitset::WaitSet<ipc::Service>;

/// Most operator clients of the command service at once.
const MAX_COMMAND_CLIENTS: usize = 8;
/// Most command servers (one live alarm process, one replacing it).
const MAX_COMMAND_SERVERS: usize = 2;

/// Maps any iceoryx2 error to an [`IpcError`] that names the operation, for the calls that have
/// no helper here (`receive`, `send`, `loan_uninit`, `attach_notification`, …):
/// `sub.receive().iox("receive estimate")?` instead of
/// `.map_err(|e| IpcError::iox("receive estimate", e))?`. Formats only on error.
pub trait IoxResultExt<T> {
    fn iox(self, what: &'static str) -> Result<T, IpcError>;
}

impl<T, E: std::fmt::Debug> IoxResultExt<T> for Result<T, E> {
    fn iox(self, what: &'static str) -> Result<T, IpcError> {
        self.map_err(|e| IpcError::iox(what, e))
    }
}

/// A subscriber with springwatch's buffer ([`SUBSCRIBER_BUFFER`] samples). `what` names it in
/// the error ("create estimate subscriber").
pub fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
    service: &PubSubService<T>,
    what: &'static str,
) -> Result<Subscriber<T>, IpcError> {
    subscriber_with_buffer(service, what, SUBSCRIBER_BUFFER)
}

/// A subscriber whose buffer holds `buffer` samples (1..=[`SUBSCRIBER_BUFFER`]): against a
/// publisher with [`Delivery::Backpressure`], at most that many wait for it
/// ([`crate::ipc::QueueBound`]).
pub fn subscriber_with_buffer<T: std::fmt::Debug + ZeroCopySend + 'static>(
    service: &PubSubService<T>,
    what: &'static str,
    buffer: usize,
) -> Result<Subscriber<T>, IpcError> {
    service
        .subscriber_builder()
        .buffer_size(buffer.clamp(1, SUBSCRIBER_BUFFER))
        .create()
        .iox(what)
}

/// A listener on an event service (attach it to a [`waitset`]). `what` names it in the error.
pub fn listener(service: &EventService, what: &'static str) -> Result<Listener, IpcError> {
    service.listener_builder().create().iox(what)
}

/// A notifier whose `notify()` sends [`events::SENT`](crate::ipc::events::SENT): "a sample
/// was sent" on a `*/ready` service. `what` names it in the error.
pub fn notifier(service: &EventService, what: &'static str) -> Result<Notifier, IpcError> {
    service
        .notifier_builder()
        .default_event_id(EventId::new(crate::ipc::events::SENT))
        .create()
        .iox(what)
}

/// Opens (or creates) the operator command service (request-response) with its QoS; the alarm
/// process serves it ([`command_server`]), `springwatch ack|shelve|…` are its clients
/// ([`command_client`]).
pub fn command_service(node: &Node<ipc::Service>, names: &ServiceNames) -> Result<CommandService, IpcError> {
    node.service_builder(&names.commands()?)
        .request_response::<OperatorCommand, CommandReply>()
        .max_clients(MAX_COMMAND_CLIENTS)
        .max_servers(MAX_COMMAND_SERVERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .iox("open command service")
}

/// The alarm process's end of the command service.
pub fn command_server(service: &CommandService) -> Result<CommandServer, IpcError> {
    service.server_builder().create().iox("create command server")
}

/// An operator's end of the command service.
pub fn command_client(service: &CommandService) -> Result<CommandClient, IpcError> {
    service.client_builder().create().iox("create client")
}

/// A WaitSet that leaves SIGINT/SIGTERM to the process (signal-hook flags), like the nodes.
pub fn waitset() -> Result<WaitSet, IpcError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .iox("create waitset")
}

/// Opens (or creates) the ground-truth service (tests and benchmarks only): a deep buffer with
/// safe overflow on, since a truth reader must never slow the producer and may lose the
/// oldest.
#[cfg(feature = "ground-truth")]
pub fn truth_pubsub(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
) -> Result<PubSubService<crate::truth::GroundTruth>, IpcError> {
    node.service_builder(&names.truth()?)
        .publish_subscribe::<crate::truth::GroundTruth>()
        .max_publishers(crate::ipc::MAX_PUBLISHERS)
        .max_subscribers(crate::ipc::MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(1024)
        .enable_safe_overflow(true)
        .open_or_create()
        .iox("open truth service")
}

/// A publisher with the delivery mode applied.
///
/// ```ignore
/// let frames = ipc::pubsub::<SensorFrame>(&node, &names.frames()?)?;
/// let publisher = ipc::publisher(&frames, Delivery::RealTime)?;
/// ```
pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
    service: &PubSubService<T>,
    delivery: Delivery,
) -> Result<Publisher<T>, IpcError> {
    let builder = service.publisher_builder().max_loaned_samples(2);
    let builder = match delivery {
        Delivery::RealTime => builder.backpressure_strategy(BackpressureStrategy::DiscardData),
        Delivery::Backpressure(timeout) => {
            // A subscriber that made us wait the whole timeout is slow or stalled: for the
            // next SLOW_HOLD it gets no more waiting (its samples are dropped and counted), so
            // one stuck consumer cannot throttle the stream for the others. Reached when a
            // buffer is full: at max speed in lockstep, often, so no lock (the handler is
            // called only from this publisher's own send, never re-entered).
            let slow: std::cell::RefCell<Vec<(u128, std::time::Instant)>> = std::cell::RefCell::new(Vec::new());
            builder.set_backpressure_handler(move |info: &BackpressureInfo| {
                let now = std::time::Instant::now();
                let Ok(mut slow) = slow.try_borrow_mut() else {
                    return BackpressureAction::DiscardData;
                };
                slow.retain(|(_, until)| *until > now);
                if slow.iter().any(|(id, _)| *id == info.receiver_port_id) {
                    return BackpressureAction::DiscardData;
                }
                if info.elapsed_time >= timeout {
                    slow.push((info.receiver_port_id, now + SLOW_HOLD));
                    tracing::warn!(
                        waited_ms = info.elapsed_time.as_millis() as u64,
                        "subscriber not taking samples: dropping for it"
                    );
                    return BackpressureAction::DiscardData;
                }
                drop(slow);
                // Yield the core to the consumer we wait for (2-core machines): first by a
                // yield, then by a short sleep once the wait is long.
                if info.elapsed_time < Duration::from_micros(200) {
                    std::thread::yield_now();
                } else {
                    std::thread::sleep(Duration::from_micros(20));
                }
                BackpressureAction::Retry
            })
        }
    };
    builder.create().iox("create publisher")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ipc::{IpcSettings, QueueBound, pubsub, remove_run_resources};

    /// A queue bound is what waits at a hop: against a subscriber whose buffer is the bound, a
    /// backpressure publisher sends that many at once and then waits for room; given up on, the
    /// sample is dropped for that subscriber, and what it holds is the bound, oldest first.
    #[test]
    fn a_bounded_subscriber_holds_the_bound_and_the_publisher_waits_for_room() {
        let settings = IpcSettings::new(&format!("qbound{}", std::process::id())).expect("prefix");
        let node = settings.node("springwatch-test/queue").expect("node");
        let name = ServiceName::new("springwatch/test/queue").expect("service name");
        let service = pubsub::<u64>(&node, &name).expect("service");
        let bound = QueueBound::LOCKSTEP;
        let sub = subscriber_with_buffer(&service, "create subscriber", bound.inputs()).expect("subscriber");
        let wait = Duration::from_millis(100);
        let publisher = publisher(&service, Delivery::Backpressure(wait)).expect("publisher");
        let send = |x: u64| {
            let started = std::time::Instant::now();
            publisher
                .loan_uninit()
                .expect("loan")
                .write_payload(x)
                .send()
                .expect("send");
            started.elapsed()
        };
        // The first send connects the publisher, the first receive the subscriber (a subscriber
        // that never looked is not waited for: iceoryx2 sees no receiver).
        let first = send(0);
        assert!(sub.receive().expect("receive").is_some_and(|s| *s.payload() == 0));
        assert!(first < wait / 2, "the first sample waited");
        for x in 0..bound.inputs() as u64 {
            assert!(send(x) < wait / 2, "sample {x} waited with room in the buffer");
        }
        let waited = send(99);
        assert!(waited >= wait, "a full bounded buffer made no one wait ({waited:?})");
        let held: Vec<u64> = std::iter::from_fn(|| sub.receive().expect("receive").map(|s| *s.payload())).collect();
        assert_eq!(held, (0..bound.inputs() as u64).collect::<Vec<_>>());
        assert!(QueueBound::new(0).is_err() && QueueBound::new(SUBSCRIBER_BUFFER + 1).is_err());
        drop((sub, publisher, service, node));
        remove_run_resources(&settings).expect("clean up");
    }
}
