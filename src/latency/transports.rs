//! One-way latency of fixed-size messages, per transport.
//!
//! A sender writes `seq` and its CLOCK_MONOTONIC send time ([`monotonic_ns`]) into every message
//! (and touches every byte of it, so the copying transports pay for the bytes); the receiver
//! records `receive time − send time` into an HdrHistogram (1 ns .. 60 s, 3 significant digits)
//! and counts sequence gaps as lost messages. The sender is paced at a fixed rate with absolute
//! deadlines (a sleep, then a short spin), after a warm-up that is not recorded.
//!
//! The two-process transports run the sender in the calling process and the receiver in a child
//! process of the current executable. Child protocol (argv after the executable):
//!
//! ```text
//! bench-peer --transport <name> --payload <bytes> --prefix <p> --seconds <s> --warmup <n> [--address <a>]
//! ```
//!
//! * `--seconds` is the whole sending time including the warm-up; the child gives up (exit code
//!   1, no report) `seconds + 10` s after it started, or as soon as its parent process is gone.
//! * `--address`: `uds`: the socket path the child binds; `tcp`: the port on 127.0.0.1 it binds
//!   (`0`: any free port).
//! * The child prints `ready <address>` (`ready -` for iceoryx2) on stdout once it can receive
//!   (subscriber / listener / listening socket exist), then, at the end, ONE line of JSON:
//!   `{"transport", "payload", "count", "lost", "saw_end", "hist_v2_hex"}` where `hist_v2_hex` is
//!   the histogram in HdrHistogram's V2 format, hex encoded. Everything else goes to stderr.
//! * The sender ends the stream with a terminator message (`send_ns = u64::MAX`, `seq` = number of
//!   messages sent), so the receiver also counts lost messages at the tail.

use std::io::{BufRead, BufReader, ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use crossbeam::channel::{self, RecvTimeoutError, TryRecvError, TrySendError};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use springwatch_wire::clock::monotonic_ns;
use springwatch_wire::ipc::{IpcSettings, remove_run_resources};

/// The transports measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TransportKind {
    /// Two processes, iceoryx2 publish-subscribe; the receiver busy-polls `receive()`.
    Iceoryx2Poll,
    /// Two processes, iceoryx2 publish-subscribe plus an event service: the sender notifies after
    /// each send, the receiver sleeps in a WaitSet and drains the subscriber on wake-up.
    Iceoryx2Event,
    /// Two processes, Unix domain stream socket; the receiver spins on non-blocking reads.
    Uds,
    /// Two processes, TCP over 127.0.0.1 with TCP_NODELAY; the receiver spins on non-blocking reads.
    Tcp,
    /// Two threads of one process, crossbeam bounded channel of preallocated buffers (pointer
    /// passing, the in-process floor); the receiver spins on `try_recv`.
    Crossbeam,
}

impl TransportKind {
    pub const ALL: [TransportKind; 5] = [
        TransportKind::Iceoryx2Poll,
        TransportKind::Iceoryx2Event,
        TransportKind::Uds,
        TransportKind::Tcp,
        TransportKind::Crossbeam,
    ];

    pub fn name(self) -> &'static str {
        match self {
            TransportKind::Iceoryx2Poll => "iceoryx2-poll",
            TransportKind::Iceoryx2Event => "iceoryx2-event",
            TransportKind::Uds => "uds",
            TransportKind::Tcp => "tcp",
            TransportKind::Crossbeam => "crossbeam",
        }
    }

    pub fn parse(s: &str) -> Option<TransportKind> {
        TransportKind::ALL.into_iter().find(|k| k.name() == s)
    }

    fn is_iceoryx2(self) -> bool {
        matches!(self, TransportKind::Iceoryx2Poll | TransportKind::Iceoryx2Event)
    }
}

/// The result of one measurement.
#[derive(Debug, Clone)]
pub struct TransportRun {
    pub kind: TransportKind,
    pub payload_bytes: usize,
    /// Messages recorded (after the warm-up).
    pub count: u64,
    /// Messages sent after the warm-up that never arrived.
    pub lost: u64,
    /// One-way latency, ns.
    pub hist: Histogram<u64>,
}

/// How long and how fast to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunOptions {
    /// Measured sending time (after the warm-up), s.
    pub seconds: f64,
    /// Messages per second.
    pub rate_hz: f64,
    /// Messages sent first and not recorded.
    pub warmup: u64,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            seconds: 2.0,
            rate_hz: 5000.0,
            warmup: 200,
        }
    }
}

/// Arguments of the `bench-peer` subcommand (the receiving child of [`measure`]).
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    /// Transport name (`iceoryx2-poll`, `iceoryx2-event`, `uds`, `tcp`).
    #[arg(long)]
    pub transport: String,
    /// Message size, bytes.
    #[arg(long)]
    pub payload: usize,
    /// iceoryx2 prefix of this run.
    #[arg(long)]
    pub prefix: String,
    /// Whole sending time including the warm-up, s (the child gives up 10 s after it).
    #[arg(long)]
    pub seconds: f64,
    /// Messages at the start that are not recorded.
    #[arg(long, default_value_t = 200)]
    pub warmup: u64,
    /// `uds`: socket path; `tcp`: port on 127.0.0.1 (0: any free port).
    #[arg(long)]
    pub address: Option<String>,
}

/// 12 KiB message size.
pub const PAYLOAD_12K: usize = 12 * 1024;
/// 48 KiB message size.
pub const PAYLOAD_48K: usize = 48 * 1024;
/// `seq` and `send_ns`, both u64.
const HEADER_BYTES: usize = 16;
/// `send_ns` of the terminator message (its `seq` is the number of messages sent).
const END_MARK: u64 = u64::MAX;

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
trait IoxPayload: std::fmt::Debug + ZeroCopySend + 'static {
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

/// What the child reports (one JSON line on stdout).
#[derive(Debug, Serialize, Deserialize)]
struct PeerReport {
    transport: String,
    payload: usize,
    count: u64,
    lost: u64,
    saw_end: bool,
    hist_v2_hex: String,
}

/// Measures one transport at one message size. The two-process kinds spawn `bench-peer` (see the
/// module docs); `Crossbeam` runs two threads here.
pub fn measure(kind: TransportKind, payload_bytes: usize, opt: &RunOptions) -> anyhow::Result<TransportRun> {
    check_options(kind, payload_bytes, opt)?;
    if kind == TransportKind::Crossbeam {
        return measure_crossbeam(payload_bytes, opt);
    }
    let prefix = next_prefix();
    let settings = IpcSettings::new(&prefix)?;
    let address = match kind {
        TransportKind::Uds => Some(uds_path(&prefix).display().to_string()),
        TransportKind::Tcp => Some("0".to_string()),
        _ => None,
    };
    let args = PeerArgs {
        transport: kind.name().to_string(),
        payload: payload_bytes,
        prefix: prefix.clone(),
        seconds: sending_seconds(opt),
        warmup: opt.warmup,
        address: address.clone(),
    };
    let exe = std::env::current_exe().context("locating the current executable for bench-peer")?;
    let mut peer = Peer::spawn(&exe, &peer_argv(&args), kind)?;
    let outcome = drive(kind, payload_bytes, opt, &settings, &mut peer);
    let status = if outcome.is_ok() {
        peer.finish(Duration::from_secs(5))
    } else {
        peer.kill()
    };
    if kind.is_iceoryx2()
        && let Err(e) = remove_run_resources(&settings)
    {
        tracing::warn!(prefix = %prefix, error = %e, "could not remove the latency run's iceoryx2 resources");
    }
    if let (TransportKind::Uds, Some(path)) = (kind, &address) {
        let _ = std::fs::remove_file(path);
    }
    let (sent, report) =
        outcome.map_err(|e| anyhow!("{} latency run failed: {e:#}{}", kind.name(), peer.stderr_tail()))?;
    let status = status?;
    if !status.success() {
        bail!("{} bench-peer exited with {status}{}", kind.name(), peer.stderr_tail());
    }
    run_from_report(kind, payload_bytes, opt, sent, &report)
}

/// The receiving side: `springwatch bench-peer ...` (see the module docs).
pub fn peer_main(args: &PeerArgs) -> anyhow::Result<()> {
    let report = run_peer(args, &mut |line| {
        let mut out = std::io::stdout().lock();
        writeln!(out, "{line}")?;
        out.flush()?;
        Ok(())
    })?;
    let line = serde_json::to_string(&report)?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{line}")?;
    out.flush()?;
    Ok(())
}

fn check_options(kind: TransportKind, payload_bytes: usize, opt: &RunOptions) -> anyhow::Result<()> {
    if !(opt.seconds.is_finite() && opt.seconds > 0.0) {
        bail!("latency run: seconds must be > 0, got {}", opt.seconds);
    }
    if !(opt.rate_hz.is_finite() && opt.rate_hz > 0.0 && opt.rate_hz <= 1e7) {
        bail!("latency run: rate must be in (0, 1e7] Hz, got {}", opt.rate_hz);
    }
    if payload_bytes < HEADER_BYTES {
        bail!("latency run: payload must be at least {HEADER_BYTES} bytes, got {payload_bytes}");
    }
    if kind.is_iceoryx2() && payload_bytes != PAYLOAD_12K && payload_bytes != PAYLOAD_48K {
        bail!(
            "{}: payload must be {PAYLOAD_12K} or {PAYLOAD_48K} bytes, got {payload_bytes}",
            kind.name()
        );
    }
    Ok(())
}

/// The run's own iceoryx2 prefix (also names the Unix socket).
fn next_prefix() -> String {
    static RUN: AtomicU64 = AtomicU64::new(0);
    format!("lat{}-{}", std::process::id(), RUN.fetch_add(1, Ordering::Relaxed))
}

fn uds_path(prefix: &str) -> PathBuf {
    std::env::temp_dir().join(format!("springwatch-{prefix}.sock"))
}

fn sending_seconds(opt: &RunOptions) -> f64 {
    opt.seconds + opt.warmup as f64 / opt.rate_hz
}

fn measured_count(opt: &RunOptions) -> u64 {
    (opt.seconds * opt.rate_hz).round().max(1.0) as u64
}

fn peer_argv(a: &PeerArgs) -> Vec<String> {
    let mut v = vec![
        "bench-peer".to_string(),
        "--transport".into(),
        a.transport.clone(),
        "--payload".into(),
        a.payload.to_string(),
        "--prefix".into(),
        a.prefix.clone(),
        "--seconds".into(),
        a.seconds.to_string(),
        "--warmup".into(),
        a.warmup.to_string(),
    ];
    if let Some(addr) = &a.address {
        v.push("--address".into());
        v.push(addr.clone());
    }
    v
}

fn new_hist() -> anyhow::Result<Histogram<u64>> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).context("creating the latency histogram")
}

fn run_from_report(
    kind: TransportKind,
    payload_bytes: usize,
    opt: &RunOptions,
    sent: u64,
    report: &PeerReport,
) -> anyhow::Result<TransportRun> {
    if report.transport != kind.name() || report.payload != payload_bytes {
        bail!(
            "bench-peer reported {} / {} bytes, expected {} / {payload_bytes}",
            report.transport,
            report.payload,
            kind.name()
        );
    }
    let hist = hist_from_hex(&report.hist_v2_hex).context("bench-peer's histogram")?;
    let measured = sent.saturating_sub(opt.warmup);
    Ok(TransportRun {
        kind,
        payload_bytes,
        count: report.count,
        // Gaps seen by the receiver; if the terminator was lost, the sender's own count.
        lost: report.lost.max(measured.saturating_sub(report.count)),
        hist,
    })
}

// ---------------------------------------------------------------------------------------------
// Histogram <-> hex

fn hist_to_hex(h: &Histogram<u64>) -> anyhow::Result<String> {
    let mut bytes = Vec::new();
    V2Serializer::new()
        .serialize(h, &mut bytes)
        .map_err(|e| anyhow!("serializing the histogram: {e}"))?;
    const HEX: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(HEX[usize::from(b >> 4)] as char);
        s.push(HEX[usize::from(b & 15)] as char);
    }
    Ok(s)
}

fn hist_from_hex(s: &str) -> anyhow::Result<Histogram<u64>> {
    fn nibble(c: u8) -> anyhow::Result<u8> {
        match c {
            b'0'..=b'9' => Ok(c - b'0'),
            b'a'..=b'f' => Ok(c - b'a' + 10),
            b'A'..=b'F' => Ok(c - b'A' + 10),
            _ => bail!("bad hex digit {:?}", c as char),
        }
    }
    let s = s.as_bytes();
    if !s.len().is_multiple_of(2) {
        bail!("odd hex length {}", s.len());
    }
    let bytes = s
        .chunks_exact(2)
        .map(|p| Ok((nibble(p[0])? << 4) | nibble(p[1])?))
        .collect::<anyhow::Result<Vec<u8>>>()?;
    Deserializer::new()
        .deserialize(&mut bytes.as_slice())
        .map_err(|e| anyhow!("deserializing the histogram: {e}"))
}

// ---------------------------------------------------------------------------------------------
// Receiving: recording and loss accounting

struct Recorder {
    hist: Histogram<u64>,
    warmup: u64,
    /// Next expected seq.
    next: u64,
    count: u64,
    lost: u64,
    saw_end: bool,
}

impl Recorder {
    fn new(warmup: u64) -> anyhow::Result<Recorder> {
        Ok(Recorder {
            hist: new_hist()?,
            warmup,
            next: 0,
            count: 0,
            lost: 0,
            saw_end: false,
        })
    }

    /// Missing recorded seqs in `[self.next, upto)`.
    fn gap(&self, upto: u64) -> u64 {
        upto.saturating_sub(self.next.max(self.warmup))
    }

    /// One message; true at the terminator.
    fn on_message(&mut self, seq: u64, send_ns: u64, recv_ns: u64) -> bool {
        if send_ns == END_MARK {
            self.lost += self.gap(seq);
            self.next = self.next.max(seq);
            self.saw_end = true;
            return true;
        }
        if seq >= self.next {
            self.lost += self.gap(seq);
            self.next = seq + 1;
        }
        if seq >= self.warmup {
            self.hist.saturating_record(recv_ns.saturating_sub(send_ns).max(1));
            self.count += 1;
        }
        false
    }

    fn report(&self, kind: TransportKind, payload: usize) -> anyhow::Result<PeerReport> {
        Ok(PeerReport {
            transport: kind.name().to_string(),
            payload,
            count: self.count,
            lost: self.lost,
            saw_end: self.saw_end,
            hist_v2_hex: hist_to_hex(&self.hist)?,
        })
    }
}

/// The child's hard limits: a deadline and its parent's liveness.
struct Watchdog {
    deadline: Instant,
    limit_s: f64,
    ppid: libc::pid_t,
}

impl Watchdog {
    fn new(limit_s: f64) -> Watchdog {
        let limit = Duration::try_from_secs_f64(limit_s).unwrap_or(Duration::from_secs(3600));
        Watchdog {
            deadline: Instant::now() + limit,
            limit_s,
            ppid: parent_pid(),
        }
    }

    fn check(&self) -> anyhow::Result<()> {
        if Instant::now() > self.deadline {
            bail!("bench-peer: gave up after {:.1} s", self.limit_s);
        }
        if parent_pid() != self.ppid {
            bail!("bench-peer: the parent process is gone");
        }
        Ok(())
    }
}

fn parent_pid() -> libc::pid_t {
    // SAFETY: getppid has no preconditions and cannot fail.
    unsafe { libc::getppid() }
}

/// The receiving side; `ready` gets the ready line.
fn run_peer(args: &PeerArgs, ready: &mut dyn FnMut(&str) -> anyhow::Result<()>) -> anyhow::Result<PeerReport> {
    let kind = TransportKind::parse(&args.transport)
        .ok_or_else(|| anyhow!("bench-peer: unknown transport `{}`", args.transport))?;
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        bail!("bench-peer: seconds must be > 0, got {}", args.seconds);
    }
    check_options(
        kind,
        args.payload,
        &RunOptions {
            seconds: args.seconds,
            rate_hz: 1.0,
            warmup: args.warmup,
        },
    )?;
    let wd = Watchdog::new(args.seconds + 10.0);
    let mut rec = Recorder::new(args.warmup)?;
    match kind {
        TransportKind::Iceoryx2Poll | TransportKind::Iceoryx2Event => {
            let event = kind == TransportKind::Iceoryx2Event;
            let settings = IpcSettings::new(&args.prefix)?;
            match args.payload {
                PAYLOAD_12K => iox_receive::<Payload12k>(&settings, event, &wd, &mut rec, ready)?,
                _ => iox_receive::<Payload48k>(&settings, event, &wd, &mut rec, ready)?,
            }
        }
        TransportKind::Uds => {
            let path = args
                .address
                .as_deref()
                .ok_or_else(|| anyhow!("bench-peer uds: --address missing"))?;
            let _ = std::fs::remove_file(path);
            let listener = UnixListener::bind(path).with_context(|| format!("binding the Unix socket {path}"))?;
            listener.set_nonblocking(true)?;
            ready(&format!("ready {path}"))?;
            let mut stream = accept(&wd, || listener.accept().map(|(s, _)| s))?;
            let _ = std::fs::remove_file(path);
            stream.set_nonblocking(true)?;
            stream_receive(&mut stream, args.payload, &wd, &mut rec)?;
        }
        TransportKind::Tcp => {
            let port: u16 = match args.address.as_deref() {
                None => 0,
                Some(p) => p.parse().with_context(|| format!("bench-peer tcp: bad port `{p}`"))?,
            };
            let listener = TcpListener::bind(("127.0.0.1", port)).context("binding the TCP socket")?;
            listener.set_nonblocking(true)?;
            ready(&format!("ready {}", listener.local_addr()?))?;
            let mut stream = accept(&wd, || listener.accept().map(|(s, _)| s))?;
            stream.set_nonblocking(true)?;
            stream.set_nodelay(true)?;
            stream_receive(&mut stream, args.payload, &wd, &mut rec)?;
        }
        TransportKind::Crossbeam => bail!("bench-peer: crossbeam runs in one process, no peer"),
    }
    rec.report(kind, args.payload)
}

fn accept<S>(wd: &Watchdog, mut try_accept: impl FnMut() -> std::io::Result<S>) -> anyhow::Result<S> {
    loop {
        match try_accept() {
            Ok(s) => return Ok(s),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {
                wd.check()?;
                std::thread::sleep(Duration::from_micros(200));
            }
            Err(e) => return Err(anyhow!(e).context("accepting the sender's connection")),
        }
    }
}

/// Reads whole messages, spinning on a non-blocking socket (lower latency than a blocking read,
/// which adds a kernel wake-up); the receive time is taken when a message's last byte is read.
fn stream_receive<S: Read>(s: &mut S, payload: usize, wd: &Watchdog, rec: &mut Recorder) -> anyhow::Result<()> {
    let mut buf = vec![0u8; payload];
    let mut filled = 0usize;
    let mut idle = 0u32;
    loop {
        match s.read(&mut buf[filled..]) {
            Ok(0) => return Ok(()),
            Ok(n) => {
                filled += n;
                if filled == payload {
                    let now = monotonic_ns();
                    filled = 0;
                    let (seq, send_ns) = read_header(&buf);
                    if rec.on_message(seq, send_ns, now) {
                        return Ok(());
                    }
                }
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                idle = idle.wrapping_add(1);
                if idle.is_multiple_of(4096) {
                    wd.check()?;
                }
                std::hint::spin_loop();
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(anyhow!(e).context("reading from the socket")),
        }
    }
}

fn read_header(buf: &[u8]) -> (u64, u64) {
    let mut seq = [0u8; 8];
    let mut ns = [0u8; 8];
    seq.copy_from_slice(&buf[0..8]);
    ns.copy_from_slice(&buf[8..16]);
    (u64::from_le_bytes(seq), u64::from_le_bytes(ns))
}

/// Fills the whole message (touching every byte), then stamps the header.
fn write_message(buf: &mut [u8], seq: u64, send_ns_at: impl FnOnce() -> u64) {
    buf[HEADER_BYTES..].fill(seq as u8);
    buf[0..8].copy_from_slice(&seq.to_le_bytes());
    buf[8..16].copy_from_slice(&send_ns_at().to_le_bytes());
}

// ---------------------------------------------------------------------------------------------
// iceoryx2

const IOX_BUFFER: usize = 64;
const EVENT_SENT: usize = springwatch_wire::ipc::events::SENT;
const EVENT_SENDER_DROPPED: usize = springwatch_wire::ipc::events::SENDER_DROPPED;

fn iox<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> anyhow::Error {
    move |e| anyhow!("iceoryx2: {what}: {e:?}")
}

fn service_name(event: bool) -> anyhow::Result<ServiceName> {
    let s = if event {
        "springwatch/latency/ready"
    } else {
        "springwatch/latency/messages"
    };
    ServiceName::new(s).map_err(iox("service name"))
}

/// Safe overflow off and `DiscardData` (the project's real-time QoS): a full buffer drops the new
/// message, which the receiver sees as a seq gap.
fn iox_pubsub<T: IoxPayload>(
    node: &Node<ipc::Service>,
) -> anyhow::Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>> {
    node.service_builder(&service_name(false)?)
        .publish_subscribe::<T>()
        .max_publishers(1)
        .max_subscribers(1)
        .max_nodes(2)
        .subscriber_max_buffer_size(IOX_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .enable_safe_overflow(false)
        .open_or_create()
        .map_err(iox("open pub/sub service"))
}

fn iox_event(
    node: &Node<ipc::Service>,
) -> anyhow::Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    node.service_builder(&service_name(true)?)
        .event()
        .max_notifiers(1)
        .max_listeners(1)
        .max_nodes(2)
        .notifier_dropped_event(EventId::new(EVENT_SENDER_DROPPED))
        .open_or_create()
        .map_err(iox("open event service"))
}

fn iox_receive<T: IoxPayload>(
    settings: &IpcSettings,
    event: bool,
    wd: &Watchdog,
    rec: &mut Recorder,
    ready: &mut dyn FnMut(&str) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let node = settings.node("lat-receiver")?;
    let svc = iox_pubsub::<T>(&node)?;
    let sub = svc
        .subscriber_builder()
        .buffer_size(IOX_BUFFER)
        .create()
        .map_err(iox("create subscriber"))?;
    // Takes one sample; Some(true) at the terminator.
    let take = |rec: &mut Recorder| -> anyhow::Result<Option<bool>> {
        let Some(sample) = sub.receive().map_err(iox("receive"))? else {
            return Ok(None);
        };
        let now = monotonic_ns();
        let (seq, send_ns) = sample.payload().header();
        drop(sample);
        Ok(Some(rec.on_message(seq, send_ns, now)))
    };
    if !event {
        ready("ready -")?;
        let mut idle = 0u32;
        let mut had_publisher = false;
        loop {
            match take(rec)? {
                Some(true) => return Ok(()),
                Some(false) => idle = 0,
                None => {
                    idle = idle.wrapping_add(1);
                    if idle.is_multiple_of(4096) {
                        wd.check()?;
                        // A publisher that went away cleanly: take what is left, then stop.
                        if svc.dynamic_config().number_of_publishers() > 0 {
                            had_publisher = true;
                        } else if had_publisher {
                            while take(rec)?.is_some_and(|end| !end) {}
                            return Ok(());
                        }
                    }
                    std::hint::spin_loop();
                }
            }
        }
    }
    let ev = iox_event(&node)?;
    let listener = ev.listener_builder().create().map_err(iox("create listener"))?;
    let ws = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(iox("create waitset"))?;
    let guard = ws.attach_notification(&listener).map_err(iox("attach listener"))?;
    ready("ready -")?;
    let mut ended = false;
    let mut sender_gone = false;
    let mut failure: Option<anyhow::Error> = None;
    loop {
        let r = ws
            .wait_and_process_once_with_timeout(
                |id| {
                    if !id.has_event_from(&guard) {
                        return CallbackProgression::Continue;
                    }
                    // The listener first, then the subscriber: a sample that arrives in between
                    // comes with a notification of its own.
                    let drained = listener.try_wait(|a| {
                        if a.id == EventId::new(EVENT_SENDER_DROPPED) {
                            sender_gone = true;
                        }
                    });
                    if let Err(e) = drained {
                        failure = Some(iox("drain listener")(e));
                        return CallbackProgression::Stop;
                    }
                    loop {
                        match take(rec) {
                            Ok(Some(true)) => {
                                ended = true;
                                return CallbackProgression::Stop;
                            }
                            Ok(Some(false)) => {}
                            Ok(None) => return CallbackProgression::Continue,
                            Err(e) => {
                                failure = Some(e);
                                return CallbackProgression::Stop;
                            }
                        }
                    }
                },
                Duration::from_millis(50),
            )
            .map_err(iox("wait"))?;
        if let Some(e) = failure.take() {
            return Err(e);
        }
        if ended {
            return Ok(());
        }
        if sender_gone {
            while take(rec)?.is_some_and(|end| !end) {}
            return Ok(());
        }
        if matches!(r, iceoryx2::waitset::WaitSetRunResult::TerminationRequest) {
            bail!("bench-peer: termination requested");
        }
        wd.check()?;
    }
}

fn iox_send<T: IoxPayload>(settings: &IpcSettings, event: bool, opt: &RunOptions) -> anyhow::Result<u64> {
    let node = settings.node("lat-sender")?;
    let svc = iox_pubsub::<T>(&node)?;
    let publisher = svc
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .max_loaned_samples(2)
        .create()
        .map_err(iox("create publisher"))?;
    let ev = if event { Some(iox_event(&node)?) } else { None };
    let notifier = match &ev {
        Some(ev) => Some(
            ev.notifier_builder()
                .default_event_id(EventId::new(EVENT_SENT))
                .create()
                .map_err(iox("create notifier"))?,
        ),
        None => None,
    };
    let t0 = Instant::now();
    while svc.dynamic_config().number_of_subscribers() == 0
        || ev
            .as_ref()
            .is_some_and(|e| e.dynamic_config().number_of_listeners() == 0)
    {
        if t0.elapsed() > Duration::from_secs(10) {
            bail!("iceoryx2: the receiver did not connect within 10 s");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let send_one = |seq: u64, send_ns_at: &dyn Fn() -> u64| -> anyhow::Result<usize> {
        let mut s = publisher.loan_uninit().map_err(iox("loan"))?;
        // SAFETY: a loaned sample is valid for writes of one T; `write` initialises every byte.
        let s = unsafe {
            T::write(s.payload_mut().as_mut_ptr(), seq, send_ns_at);
            s.assume_init()
        };
        let delivered = s.send().map_err(iox("send"))?;
        if let Some(n) = &notifier {
            n.notify().map_err(iox("notify"))?;
        }
        Ok(delivered)
    };
    let sent = paced(opt, |seq| send_one(seq, &monotonic_ns).map(|_| ()))?;
    // The terminator: retried while the receiver's buffer is full.
    let t0 = Instant::now();
    while send_one(sent, &|| END_MARK)? == 0 && t0.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_micros(200));
    }
    Ok(sent)
}

// ---------------------------------------------------------------------------------------------
// Sending: pacing and the parent's side of each transport

/// Restores the thread's timer slack on drop (set to 1 ns while pacing, for precise sleeps).
struct TimerSlack(libc::c_int);

impl TimerSlack {
    fn tight() -> TimerSlack {
        // SAFETY: PR_GET/SET_TIMERSLACK only read/set a per-thread scheduling attribute.
        unsafe {
            let old = libc::prctl(
                libc::PR_GET_TIMERSLACK,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
            );
            libc::prctl(
                libc::PR_SET_TIMERSLACK,
                1 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
            );
            TimerSlack(old)
        }
    }
}

impl Drop for TimerSlack {
    fn drop(&mut self) {
        if self.0 > 0 {
            // SAFETY: as in `tight`.
            unsafe {
                libc::prctl(
                    libc::PR_SET_TIMERSLACK,
                    self.0 as libc::c_ulong,
                    0 as libc::c_ulong,
                    0 as libc::c_ulong,
                    0 as libc::c_ulong,
                );
            }
        }
    }
}

/// Sleeps until shortly before `deadline_ns`, then spins.
fn wait_until(deadline_ns: u64) {
    const SPIN_NS: u64 = 50_000;
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return;
        }
        let left = deadline_ns - now;
        if left > SPIN_NS + 20_000 {
            std::thread::sleep(Duration::from_nanos(left - SPIN_NS));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Sends warm-up + measured messages at absolute deadlines; returns how many were sent.
fn paced(opt: &RunOptions, mut send_one: impl FnMut(u64) -> anyhow::Result<()>) -> anyhow::Result<u64> {
    let _slack = TimerSlack::tight();
    let total = opt.warmup + measured_count(opt);
    let period = 1e9 / opt.rate_hz;
    let start = monotonic_ns() + 1_000_000;
    for seq in 0..total {
        wait_until(start + (seq as f64 * period) as u64);
        send_one(seq)?;
    }
    Ok(total)
}

fn stream_send<W: Write>(w: &mut W, payload: usize, opt: &RunOptions) -> anyhow::Result<u64> {
    let mut buf = vec![0u8; payload];
    let sent = paced(opt, |seq| {
        write_message(&mut buf, seq, monotonic_ns);
        w.write_all(&buf).context("writing to the socket")
    })?;
    write_message(&mut buf, sent, || END_MARK);
    w.write_all(&buf).context("writing the terminator")?;
    w.flush()?;
    Ok(sent)
}

/// Where the parent reads the peer's stdout lines.
trait PeerLink {
    /// The next stdout line of the peer that `accept` takes.
    fn line(&mut self, what: &str, timeout: Duration, accept: &dyn Fn(&str) -> bool) -> anyhow::Result<String>;
}

/// Waits for `ready`, sends, and collects the report.
fn drive(
    kind: TransportKind,
    payload: usize,
    opt: &RunOptions,
    settings: &IpcSettings,
    link: &mut dyn PeerLink,
) -> anyhow::Result<(u64, PeerReport)> {
    let ready = link.line("ready line", Duration::from_secs(30), &|l| l.starts_with("ready"))?;
    let address = ready.trim_start_matches("ready").trim().to_string();
    let sent = match kind {
        TransportKind::Iceoryx2Poll | TransportKind::Iceoryx2Event => {
            let event = kind == TransportKind::Iceoryx2Event;
            match payload {
                PAYLOAD_12K => iox_send::<Payload12k>(settings, event, opt)?,
                _ => iox_send::<Payload48k>(settings, event, opt)?,
            }
        }
        TransportKind::Uds => {
            let mut s = UnixStream::connect(&address).with_context(|| format!("connecting to {address}"))?;
            stream_send(&mut s, payload, opt)?
        }
        TransportKind::Tcp => {
            let addr: SocketAddr = address
                .parse()
                .with_context(|| format!("bad TCP address `{address}`"))?;
            let mut s = TcpStream::connect(addr).with_context(|| format!("connecting to {addr}"))?;
            s.set_nodelay(true)?;
            stream_send(&mut s, payload, opt)?
        }
        TransportKind::Crossbeam => bail!("crossbeam has no peer"),
    };
    let line = link.line("JSON report", Duration::from_secs(15), &|l| l.starts_with('{'))?;
    let report: PeerReport = serde_json::from_str(&line).context("parsing bench-peer's JSON report")?;
    Ok((sent, report))
}

/// The child process running `bench-peer`.
struct Peer {
    child: Child,
    stdout: channel::Receiver<String>,
    stderr: Arc<Mutex<Vec<String>>>,
    reaped: bool,
}

impl Peer {
    fn spawn(exe: &std::path::Path, argv: &[String], kind: TransportKind) -> anyhow::Result<Peer> {
        let mut child = Command::new(exe)
            .args(argv)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("spawning {} {}", exe.display(), argv.join(" ")))?;
        let (tx, rx) = channel::unbounded();
        let stderr = Arc::new(Mutex::new(Vec::new()));
        if let Some(out) = child.stdout.take() {
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines() {
                    let Ok(line) = line else { break };
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
        }
        if let Some(err) = child.stderr.take() {
            let keep = Arc::clone(&stderr);
            let name = kind.name();
            std::thread::spawn(move || {
                for line in BufReader::new(err).lines() {
                    let Ok(line) = line else { break };
                    tracing::debug!(transport = name, "bench-peer: {line}");
                    if let Ok(mut v) = keep.lock() {
                        if v.len() >= 40 {
                            v.remove(0);
                        }
                        v.push(line);
                    }
                }
            });
        }
        Ok(Peer {
            child,
            stdout: rx,
            stderr,
            reaped: false,
        })
    }

    fn stderr_tail(&self) -> String {
        match self.stderr.lock() {
            Ok(v) if !v.is_empty() => format!("; its stderr:\n{}", v.join("\n")),
            _ => String::new(),
        }
    }

    fn kill(&mut self) -> anyhow::Result<ExitStatus> {
        let _ = self.child.kill();
        self.reaped = true;
        let status = self.child.wait().context("waiting for bench-peer")?;
        std::thread::sleep(Duration::from_millis(20));
        Ok(status)
    }

    /// Waits for the exit (killing it after `timeout`).
    fn finish(&mut self, timeout: Duration) -> anyhow::Result<ExitStatus> {
        let t0 = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().context("waiting for bench-peer")? {
                self.reaped = true;
                // Let the stderr reader take the last lines.
                std::thread::sleep(Duration::from_millis(20));
                return Ok(status);
            }
            if t0.elapsed() > timeout {
                let _ = self.child.kill();
                let status = self.child.wait();
                self.reaped = true;
                bail!("bench-peer did not exit within {timeout:?} and was killed ({status:?})");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl PeerLink for Peer {
    fn line(&mut self, what: &str, timeout: Duration, accept: &dyn Fn(&str) -> bool) -> anyhow::Result<String> {
        let until = Instant::now() + timeout;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            match self.stdout.recv_timeout(left) {
                Ok(l) if accept(&l) => return Ok(l),
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => bail!("no {what} within {timeout:?}"),
                Err(RecvTimeoutError::Disconnected) => {
                    // Its stdout closed: it is exiting (give it a moment to be reaped).
                    let mut status = None;
                    for _ in 0..100 {
                        status = self.child.try_wait().ok().flatten();
                        if status.is_some() {
                            break;
                        }
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    let status = status.map_or_else(|| "still running".to_string(), |s| s.to_string());
                    bail!("bench-peer ended before its {what} ({status})");
                }
            }
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if !self.reaped {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Crossbeam (two threads)

fn measure_crossbeam(payload: usize, opt: &RunOptions) -> anyhow::Result<TransportRun> {
    const CAPACITY: usize = 64;
    const POOL: usize = CAPACITY + 8;
    let (tx, rx) = channel::bounded::<Box<[u8]>>(CAPACITY);
    let (back_tx, back_rx) = channel::bounded::<Box<[u8]>>(POOL);
    let mut spare: Vec<Box<[u8]>> = (0..POOL).map(|_| vec![0u8; payload].into_boxed_slice()).collect();
    let mut rec = Recorder::new(opt.warmup)?;
    let receiver = std::thread::Builder::new()
        .name("lat-crossbeam-rx".into())
        .spawn(move || {
            loop {
                match rx.try_recv() {
                    Ok(buf) => {
                        let now = monotonic_ns();
                        let (seq, send_ns) = read_header(&buf);
                        let _ = back_tx.try_send(buf);
                        if rec.on_message(seq, send_ns, now) {
                            break;
                        }
                    }
                    Err(TryRecvError::Empty) => std::hint::spin_loop(),
                    Err(TryRecvError::Disconnected) => break,
                }
            }
            rec
        })
        .context("spawning the crossbeam receiver thread")?;
    let mut send = |seq: u64, send_ns_at: &dyn Fn() -> u64| -> anyhow::Result<()> {
        let mut buf = match spare.pop() {
            Some(b) => b,
            None => back_rx
                .recv_timeout(Duration::from_secs(5))
                .map_err(|_| anyhow!("crossbeam: no free buffer within 5 s (receiver stuck?)"))?,
        };
        write_message(&mut buf, seq, send_ns_at);
        match tx.try_send(buf) {
            Ok(()) => {}
            // Dropped (the receiver sees the gap).
            Err(TrySendError::Full(b)) => spare.push(b),
            Err(TrySendError::Disconnected(_)) => bail!("crossbeam: the receiver thread is gone"),
        }
        while let Ok(b) = back_rx.try_recv() {
            spare.push(b);
        }
        Ok(())
    };
    let outcome = paced(opt, |seq| send(seq, &monotonic_ns)).and_then(|sent| {
        // The terminator: must not be dropped.
        let t0 = Instant::now();
        while tx.is_full() && t0.elapsed() < Duration::from_secs(1) {
            std::thread::yield_now();
        }
        send(sent, &|| END_MARK)?;
        Ok(sent)
    });
    drop(tx);
    let rec = receiver
        .join()
        .map_err(|_| anyhow!("crossbeam: the receiver thread panicked"))?;
    let sent = outcome?;
    let measured = sent.saturating_sub(opt.warmup);
    Ok(TransportRun {
        kind: TransportKind::Crossbeam,
        payload_bytes: payload,
        count: rec.count,
        lost: rec.lost.max(measured.saturating_sub(rec.count)),
        hist: rec.hist,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(subcommand)]
        cmd: Cmd,
    }

    #[derive(Debug, clap::Subcommand)]
    enum Cmd {
        BenchPeer(PeerArgs),
    }

    fn quick() -> RunOptions {
        RunOptions {
            seconds: 0.3,
            rate_hz: 5000.0,
            warmup: 50,
        }
    }

    #[test]
    fn names_round_trip() {
        for k in TransportKind::ALL {
            assert_eq!(TransportKind::parse(k.name()), Some(k));
        }
        assert_eq!(TransportKind::parse("carrier-pigeon"), None);
    }

    #[test]
    fn payload_sizes() {
        assert_eq!(size_of::<Payload12k>(), 12288);
        assert_eq!(size_of::<Payload48k>(), 49152);
    }

    #[test]
    fn peer_argv_parses_back() {
        let a = PeerArgs {
            transport: "uds".into(),
            payload: PAYLOAD_48K,
            prefix: "lat1-2".into(),
            seconds: 2.04,
            warmup: 200,
            address: Some("/tmp/x.sock".into()),
        };
        let mut argv = vec!["springwatch".to_string()];
        argv.extend(peer_argv(&a));
        let Cmd::BenchPeer(b) = Cli::try_parse_from(argv).expect("parses").cmd;
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }

    #[test]
    fn histogram_hex_round_trip() {
        let mut h = new_hist().expect("hist");
        for v in [1u64, 530, 7_600, 54_000, 441_000, 59_000_000_000] {
            h.record(v).expect("record");
        }
        let back = hist_from_hex(&hist_to_hex(&h).expect("hex")).expect("parse");
        assert_eq!(back, h);
        assert!(hist_from_hex("abc").is_err());
        assert!(hist_from_hex("zz").is_err());
    }

    #[test]
    fn recorder_counts_gaps_and_tail() {
        let mut r = Recorder::new(2).expect("rec");
        for seq in [0u64, 2, 3, 5, 6] {
            assert!(!r.on_message(seq, 100, 150));
        }
        // Lost: 4 (1 is warm-up); tail: 7, 8 of 9 sent.
        assert!(r.on_message(9, END_MARK, 0));
        assert_eq!((r.count, r.lost, r.saw_end), (4, 3, true));
        assert_eq!(r.hist.value_at_quantile(0.5), 50);
    }

    #[test]
    fn options_are_checked() {
        let o = quick();
        assert!(measure(TransportKind::Iceoryx2Poll, 1000, &o).is_err());
        assert!(measure(TransportKind::Crossbeam, 8, &o).is_err());
        let bad = RunOptions { rate_hz: 0.0, ..o };
        assert!(measure(TransportKind::Crossbeam, 1000, &bad).is_err());
    }

    #[test]
    fn crossbeam_measures() {
        let o = quick();
        for payload in [PAYLOAD_12K, PAYLOAD_48K, 100] {
            let r = measure(TransportKind::Crossbeam, payload, &o).expect("crossbeam");
            assert_eq!(r.count + r.lost, measured_count(&o));
            assert_eq!(r.hist.len(), r.count);
            assert!(r.count > 0 && r.hist.value_at_quantile(0.5) < 1_000_000);
        }
    }

    /// The peer in a thread of this process, its lines through a channel.
    struct ThreadPeer(channel::Receiver<String>);

    impl PeerLink for ThreadPeer {
        fn line(&mut self, what: &str, timeout: Duration, accept: &dyn Fn(&str) -> bool) -> anyhow::Result<String> {
            loop {
                let l = self.0.recv_timeout(timeout).map_err(|e| anyhow!("{what}: {e}"))?;
                if accept(&l) {
                    return Ok(l);
                }
            }
        }
    }

    fn in_process(kind: TransportKind, payload: usize) -> anyhow::Result<TransportRun> {
        let opt = quick();
        check_options(kind, payload, &opt)?;
        let prefix = next_prefix();
        let settings = IpcSettings::new(&prefix)?;
        let address = match kind {
            TransportKind::Uds => Some(uds_path(&prefix).display().to_string()),
            TransportKind::Tcp => Some("0".to_string()),
            _ => None,
        };
        let args = PeerArgs {
            transport: kind.name().into(),
            payload,
            prefix: prefix.clone(),
            seconds: sending_seconds(&opt),
            warmup: opt.warmup,
            address,
        };
        let (tx, rx) = channel::unbounded();
        let peer = std::thread::spawn(move || -> anyhow::Result<()> {
            let report = run_peer(&args, &mut |l| Ok(tx.send(l.to_string())?))?;
            tx.send(serde_json::to_string(&report)?)?;
            Ok(())
        });
        let outcome = drive(kind, payload, &opt, &settings, &mut ThreadPeer(rx));
        let joined = peer.join().map_err(|_| anyhow!("peer thread panicked"));
        if kind.is_iceoryx2() {
            remove_run_resources(&settings)?;
            assert!(springwatch_wire::ipc::shm_files(&settings).is_empty());
        }
        joined??;
        let (sent, report) = outcome?;
        assert!(report.saw_end);
        run_from_report(kind, payload, &opt, sent, &report)
    }

    #[test]
    fn peer_and_sender_in_one_process() {
        let o = quick();
        for kind in [
            TransportKind::Iceoryx2Poll,
            TransportKind::Iceoryx2Event,
            TransportKind::Uds,
            TransportKind::Tcp,
        ] {
            for payload in [PAYLOAD_12K, PAYLOAD_48K] {
                let r = in_process(kind, payload).unwrap_or_else(|e| panic!("{}: {e:#}", kind.name()));
                assert_eq!(r.count + r.lost, measured_count(&o), "{}", kind.name());
                assert!(r.count > measured_count(&o) / 2, "{}: {}", kind.name(), r.count);
            }
        }
    }
}
