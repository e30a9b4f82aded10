//! iceoryx2 publish-subscribe between two processes, with safe overflow off and `DiscardData`
//! (the project's real-time QoS: a full buffer drops the new message, which the receiver sees
//! as a seq gap). Two ways to receive: busy-polling `receive()`, or sleeping in a WaitSet on an
//! event service the sender notifies after each send, draining the subscriber on wake-up.

use std::time::{Duration, Instant};

use anyhow::bail;
use iceoryx2::prelude::*;
use springwatch_wire::clock::monotonic_ns;
use springwatch_wire::ipc::{
    self as wire_ipc, Delivery, EventService, IoxResultExt, IpcError, IpcNode, IpcSettings, Listener, PubSubService,
    Publisher, Subscriber,
};

use super::pacing::paced;
use super::peer::Watchdog;
use super::protocol::{END_MARK, HEADER_BYTES, Recorder};
use super::transports::{PAYLOAD_12K, PAYLOAD_48K, RunOptions};

/// The service's subscriber buffer: the one [`wire_ipc::subscriber`] gives its subscriber.
const IOX_BUFFER: usize = wire_ipc::SUBSCRIBER_BUFFER;
const EVENT_SENDER_DROPPED: usize = wire_ipc::events::SENDER_DROPPED;

/// The messages' service.
const MESSAGES_SERVICE: &str = "springwatch/latency/messages";
/// The wake-up events' service (event mode only).
const READY_SERVICE: &str = "springwatch/latency/ready";

/// iceoryx2 payload of 12 KiB in total.
#[derive(Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("springwatch::latency::Payload12k")]
pub struct Payload12k {
    pub seq: u64,
    pub send_ns: u64,
    pub data: [u8; PAYLOAD_12K - HEADER_BYTES],
}

/// iceoryx2 payload of 48 KiB in total.
#[derive(Debug, ZeroCopySend)]
#[repr(C)]
#[type_name("springwatch::latency::Payload48k")]
pub struct Payload48k {
    pub seq: u64,
    pub send_ns: u64,
    pub data: [u8; PAYLOAD_48K - HEADER_BYTES],
}

const _: () = assert!(size_of::<Payload12k>() == PAYLOAD_12K);
const _: () = assert!(size_of::<Payload48k>() == PAYLOAD_48K);

/// A fixed-size iceoryx2 payload written in place (never built on the stack).
pub trait IoxPayload: std::fmt::Debug + ZeroCopySend + 'static {
    /// Writes every byte of `*p`.
    ///
    /// # Safety
    /// `p` must be valid for writes of one `Self` (e.g. a loaned, uninitialised sample).
    unsafe fn write(p: *mut Self, seq: u64, send_ns_at: impl FnOnce() -> u64);
    fn header(&self) -> (u64, u64);
}

macro_rules! impl_iox_payload {
    ($t:ty) => {
        impl IoxPayload for $t {
            unsafe fn write(p: *mut Self, seq: u64, send_ns_at: impl FnOnce() -> u64) {
                // SAFETY: the caller guarantees `p` is valid for writes of one Self; every field
                // is written exactly once through raw pointers, without references to uninit memory.
                unsafe {
                    let data = &raw mut (*p).data;
                    data.cast::<u8>()
                        .write_bytes(seq as u8, size_of_val_raw_len(data));
                    (&raw mut (*p).seq).write(seq);
                    (&raw mut (*p).send_ns).write(send_ns_at());
                }
            }
            fn header(&self) -> (u64, u64) {
                (self.seq, self.send_ns)
            }
        }
    };
}

/// Length of a `[u8; N]` behind a raw pointer.
fn size_of_val_raw_len<const N: usize>(_: *mut [u8; N]) -> usize {
    N
}

impl_iox_payload!(Payload12k);
impl_iox_payload!(Payload48k);

/// A side's node and the messages' service, opened alike by the receiver and the sender.
struct Messages<T: IoxPayload> {
    // Field order is drop order: the service before its node.
    service: PubSubService<T>,
    node: IpcNode,
}

impl<T: IoxPayload> Messages<T> {
    // The bench's services keep their own QoS (one publisher, one subscriber, two nodes, two
    // borrowed samples; on the event service no lifecycle event but the sender's drop), not the
    // pipeline's `wire_ipc::pubsub`/`event`.
    fn open(settings: &IpcSettings, node_name: &str) -> Result<Messages<T>, IpcError> {
        let node = settings.node(node_name)?;
        let service = node
            .service_builder(&ServiceName::new(MESSAGES_SERVICE).iox("service name")?)
            .publish_subscribe::<T>()
            .max_publishers(1)
            .max_subscribers(1)
            .max_nodes(2)
            .subscriber_max_buffer_size(IOX_BUFFER)
            .subscriber_max_borrowed_samples(2)
            .history_size(0)
            .enable_safe_overflow(false)
            .open_or_create()
            .iox("open pub/sub service")?;
        Ok(Messages { service, node })
    }
}

fn event_service(node: &IpcNode) -> Result<EventService, IpcError> {
    node.service_builder(&ServiceName::new(READY_SERVICE).iox("service name")?)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .max_nodes(2)
        .notifier_dropped_event(EventId::new(EVENT_SENDER_DROPPED))
        .open_or_create()
        .iox("open event service")
}

// ---------------------------------------------------------------------------------------------
// Receiving (the child)

/// The child's subscriber.
struct Receiver<T: IoxPayload> {
    // Field order is drop order: the port before its service and node.
    subscriber: Subscriber<T>,
    messages: Messages<T>,
}

impl<T: IoxPayload> Receiver<T> {
    fn open(settings: &IpcSettings) -> anyhow::Result<Receiver<T>> {
        let messages = Messages::<T>::open(settings, "lat-receiver")?;
        let subscriber = wire_ipc::subscriber(&messages.service, "create subscriber")?;
        Ok(Receiver { subscriber, messages })
    }

    /// Takes one sample; `Some(true)` at the terminator.
    fn take(&self, rec: &mut Recorder) -> anyhow::Result<Option<bool>> {
        let Some(sample) = self.subscriber.receive().iox("receive")? else {
            return Ok(None);
        };
        let now = monotonic_ns();
        let (seq, send_ns) = sample.payload().header();
        drop(sample);
        Ok(Some(rec.on_message(seq, send_ns, now)))
    }

    /// Takes what is left, up to the terminator.
    fn drain(&self, rec: &mut Recorder) -> anyhow::Result<()> {
        while self.take(rec)?.is_some_and(|end| !end) {}
        Ok(())
    }
}

/// The child's side, spinning on `receive()`.
pub fn receive_polling<T: IoxPayload>(
    settings: &IpcSettings,
    wd: &Watchdog,
    rec: &mut Recorder,
    ready: &mut dyn FnMut(&str) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let receiver = Receiver::<T>::open(settings)?;
    ready("ready -")?;
    let mut idle = 0u32;
    let mut had_publisher = false;
    loop {
        match receiver.take(rec)? {
            Some(true) => return Ok(()),
            Some(false) => idle = 0,
            None => {
                idle = idle.wrapping_add(1);
                if idle.is_multiple_of(4096) {
                    wd.check()?;
                    // A publisher that went away cleanly: take what is left, then stop.
                    if receiver.messages.service.dynamic_config().number_of_publishers() > 0 {
                        had_publisher = true;
                    } else if had_publisher {
                        return receiver.drain(rec);
                    }
                }
                std::hint::spin_loop();
            }
        }
    }
}

/// What one wake-up of the event receiver found.
#[derive(Default)]
struct WakeUp {
    ended: bool,
    sender_gone: bool,
    failure: Option<anyhow::Error>,
}

/// The child's side, sleeping in a WaitSet until the sender's event.
pub fn receive_on_event<T: IoxPayload>(
    settings: &IpcSettings,
    wd: &Watchdog,
    rec: &mut Recorder,
    ready: &mut dyn FnMut(&str) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let receiver = Receiver::<T>::open(settings)?;
    let events = event_service(&receiver.messages.node)?;
    let listener = wire_ipc::listener(&events, "create listener")?;
    let ws = wire_ipc::waitset()?;
    let guard = ws.attach_notification(&listener).iox("attach listener")?;
    ready("ready -")?;
    let mut wake = WakeUp::default();
    loop {
        let r = ws
            .wait_and_process_once_with_timeout(
                |id| {
                    if !id.has_event_from(&guard) {
                        return CallbackProgression::Continue;
                    }
                    on_wake_up(&receiver, &listener, rec, &mut wake)
                },
                Duration::from_millis(50),
            )
            .iox("wait")?;
        if let Some(e) = wake.failure.take() {
            return Err(e);
        }
        if wake.ended {
            return Ok(());
        }
        if wake.sender_gone {
            return receiver.drain(rec);
        }
        if matches!(r, iceoryx2::waitset::WaitSetRunResult::TerminationRequest) {
            bail!("bench-peer: termination requested");
        }
        wd.check()?;
    }
}

/// The listener first, then the subscriber: a sample that arrives in between comes with a
/// notification of its own.
fn on_wake_up<T: IoxPayload>(
    receiver: &Receiver<T>,
    listener: &Listener,
    rec: &mut Recorder,
    wake: &mut WakeUp,
) -> CallbackProgression {
    let drained = listener.try_wait(|a| {
        if a.id == EventId::new(EVENT_SENDER_DROPPED) {
            wake.sender_gone = true;
        }
    });
    if let Err(e) = drained.iox("drain listener") {
        wake.failure = Some(e.into());
        return CallbackProgression::Stop;
    }
    loop {
        match receiver.take(rec) {
            Ok(Some(true)) => {
                wake.ended = true;
                return CallbackProgression::Stop;
            }
            Ok(Some(false)) => {}
            Ok(None) => return CallbackProgression::Continue,
            Err(e) => {
                wake.failure = Some(e);
                return CallbackProgression::Stop;
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Sending (the parent)

/// The parent's publisher.
struct Sender<T: IoxPayload> {
    // Field order is drop order: the port before its service and node.
    publisher: Publisher<T>,
    messages: Messages<T>,
}

impl<T: IoxPayload> Sender<T> {
    fn open(settings: &IpcSettings) -> anyhow::Result<Sender<T>> {
        let messages = Messages::<T>::open(settings, "lat-sender")?;
        // DiscardData, two loans: the pipeline's real-time publisher.
        let publisher = wire_ipc::publisher(&messages.service, Delivery::RealTime)?;
        Ok(Sender { publisher, messages })
    }

    /// Waits (10 s at most) until the receiver's subscriber and whatever `more_connected` checks
    /// are there.
    fn wait_for_receiver(&self, more_connected: impl Fn() -> bool) -> anyhow::Result<()> {
        let t0 = Instant::now();
        while self.messages.service.dynamic_config().number_of_subscribers() == 0 || !more_connected() {
            if t0.elapsed() > Duration::from_secs(10) {
                bail!("iceoryx2: the receiver did not connect within 10 s");
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }

    /// Writes one message in place and sends it; returns to how many subscribers it went.
    fn send_one(&self, seq: u64, send_ns_at: &dyn Fn() -> u64) -> anyhow::Result<usize> {
        let mut s = self.publisher.loan_uninit().iox("loan")?;
        // SAFETY: a loaned sample is valid for writes of one T; `write` initialises every byte.
        let s = unsafe {
            T::write(s.payload_mut().as_mut_ptr(), seq, send_ns_at);
            s.assume_init()
        };
        Ok(s.send().iox("send")?)
    }
}

/// The parent's side for a busy-polling receiver; returns messages sent.
pub fn send_polled<T: IoxPayload>(settings: &IpcSettings, opt: &RunOptions) -> anyhow::Result<u64> {
    let sender = Sender::<T>::open(settings)?;
    sender.wait_for_receiver(|| true)?;
    send_stream(opt, |seq, send_ns_at| sender.send_one(seq, send_ns_at))
}

/// The parent's side for a receiver that sleeps on events: notifies after each send.
pub fn send_notifying<T: IoxPayload>(settings: &IpcSettings, opt: &RunOptions) -> anyhow::Result<u64> {
    let sender = Sender::<T>::open(settings)?;
    let events = event_service(&sender.messages.node)?;
    let notifier = wire_ipc::notifier(&events, "create notifier")?;
    sender.wait_for_receiver(|| events.dynamic_config().number_of_listeners() > 0)?;
    send_stream(opt, |seq, send_ns_at| {
        let delivered = sender.send_one(seq, send_ns_at)?;
        notifier.notify().iox("notify")?;
        Ok(delivered)
    })
}

/// The paced messages, then the terminator (retried for 1 s while the receiver's buffer is
/// full); returns messages sent.
fn send_stream(
    opt: &RunOptions,
    send_one: impl Fn(u64, &dyn Fn() -> u64) -> anyhow::Result<usize>,
) -> anyhow::Result<u64> {
    let sent = paced(opt, |seq| send_one(seq, &monotonic_ns).map(|_| ()))?;
    let t0 = Instant::now();
    while send_one(sent, &|| END_MARK)? == 0 && t0.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_micros(200));
    }
    Ok(sent)
}
