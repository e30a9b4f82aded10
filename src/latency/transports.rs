//! One-way latency of fixed-size messages, per transport: which transports there are, and one
//! measurement of one of them ([`measure`]).
//!
//! The two-process transports run the sender in the calling process and the receiver in a child
//! process of the current executable (`bench-peer`, [`peer_main`]; the protocol is in
//! [`protocol`](super::protocol)). The transports themselves: [`iceoryx`](super::iceoryx),
//! [`socket`](super::socket) (Unix socket, TCP), [`threads`](super::threads) (crossbeam); the
//! sender's pacing: [`pacing`](super::pacing).

use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use springwatch_wire::ipc::{IpcSettings, remove_run_resources};

use super::iceoryx::{self, Payload12k, Payload48k};
use super::pacing::sending_seconds;
use super::peer::{Peer, PeerLink, Watchdog};
use super::protocol::{HEADER_BYTES, PeerArgs, PeerReport, Recorder, hist_from_hex};
use super::{socket, threads};

/// The transports measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum, Serialize, Deserialize)]
pub enum TransportKind {
    /// Two processes, iceoryx2 publish-subscribe; the receiver busy-polls `receive()`.
    #[value(name = "iceoryx2-poll")]
    #[serde(rename = "iceoryx2-poll")]
    Iceoryx2Poll,
    /// Two processes, iceoryx2 publish-subscribe plus an event service: the sender notifies after
    /// each send, the receiver sleeps in a WaitSet and drains the subscriber on wake-up.
    #[value(name = "iceoryx2-event")]
    #[serde(rename = "iceoryx2-event")]
    Iceoryx2Event,
    /// Two processes, Unix domain stream socket; the receiver spins on non-blocking reads.
    #[value(name = "uds")]
    #[serde(rename = "uds")]
    Uds,
    /// Two processes, TCP over 127.0.0.1 with TCP_NODELAY; the receiver spins on non-blocking reads.
    #[value(name = "tcp")]
    #[serde(rename = "tcp")]
    Tcp,
    /// Two threads of one process, crossbeam bounded channel of preallocated buffers (pointer
    /// passing, the in-process floor); the receiver spins on `try_recv`.
    #[value(name = "crossbeam")]
    #[serde(rename = "crossbeam")]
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
        <TransportKind as clap::ValueEnum>::from_str(s, false).ok()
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

/// 12 KiB message size.
pub const PAYLOAD_12K: usize = 12 * 1024;
/// 48 KiB message size.
pub const PAYLOAD_48K: usize = 48 * 1024;

/// Measures one transport at one message size. The two-process kinds spawn `bench-peer` (see
/// [`protocol`](super::protocol)); `Crossbeam` runs two threads here.
pub fn measure(kind: TransportKind, payload_bytes: usize, opt: &RunOptions) -> anyhow::Result<TransportRun> {
    check_options(kind, payload_bytes, opt)?;
    if kind == TransportKind::Crossbeam {
        return threads::measure_crossbeam(payload_bytes, opt);
    }
    let prefix = next_prefix();
    let settings = IpcSettings::new(&prefix)?;
    let address = peer_address(kind, &prefix);
    let args = PeerArgs {
        transport: kind,
        payload: payload_bytes,
        prefix: prefix.clone(),
        seconds: sending_seconds(opt),
        warmup: opt.warmup,
        address: address.clone(),
    };
    let exe = std::env::current_exe().context("locating the current executable for bench-peer")?;
    let mut peer = Peer::spawn(&exe, &args.to_argv(), kind)?;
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

/// The receiving side: `springwatch bench-peer ...` (see [`protocol`](super::protocol)).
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

/// The child's `--address`: the socket path (uds), any free port (tcp), none (iceoryx2).
fn peer_address(kind: TransportKind, prefix: &str) -> Option<String> {
    match kind {
        TransportKind::Uds => Some(uds_path(prefix).display().to_string()),
        TransportKind::Tcp => Some("0".to_string()),
        _ => None,
    }
}

fn run_from_report(
    kind: TransportKind,
    payload_bytes: usize,
    opt: &RunOptions,
    sent: u64,
    report: &PeerReport,
) -> anyhow::Result<TransportRun> {
    if report.transport != kind || report.payload != payload_bytes {
        bail!(
            "bench-peer reported {} / {} bytes, expected {} / {payload_bytes}",
            report.transport.name(),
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

/// The receiving side; `ready` gets the ready line.
fn run_peer(args: &PeerArgs, ready: &mut dyn FnMut(&str) -> anyhow::Result<()>) -> anyhow::Result<PeerReport> {
    let kind = args.transport;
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
    let payload = args.payload;
    match kind {
        TransportKind::Iceoryx2Poll => {
            let settings = IpcSettings::new(&args.prefix)?;
            match payload {
                PAYLOAD_12K => iceoryx::receive_polling::<Payload12k>(&settings, &wd, &mut rec, ready)?,
                _ => iceoryx::receive_polling::<Payload48k>(&settings, &wd, &mut rec, ready)?,
            }
        }
        TransportKind::Iceoryx2Event => {
            let settings = IpcSettings::new(&args.prefix)?;
            match payload {
                PAYLOAD_12K => iceoryx::receive_on_event::<Payload12k>(&settings, &wd, &mut rec, ready)?,
                _ => iceoryx::receive_on_event::<Payload48k>(&settings, &wd, &mut rec, ready)?,
            }
        }
        TransportKind::Uds => {
            let path = args
                .address
                .as_deref()
                .ok_or_else(|| anyhow!("bench-peer uds: --address missing"))?;
            socket::receive_uds(path, payload, &wd, &mut rec, ready)?;
        }
        TransportKind::Tcp => {
            let port: u16 = match args.address.as_deref() {
                None => 0,
                Some(p) => p.parse().with_context(|| format!("bench-peer tcp: bad port `{p}`"))?,
            };
            socket::receive_tcp(port, payload, &wd, &mut rec, ready)?;
        }
        TransportKind::Crossbeam => bail!("bench-peer: crossbeam runs in one process, no peer"),
    }
    rec.report(kind, payload)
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
    let sent = match (kind, payload) {
        (TransportKind::Iceoryx2Poll, PAYLOAD_12K) => iceoryx::send_polled::<Payload12k>(settings, opt)?,
        (TransportKind::Iceoryx2Poll, _) => iceoryx::send_polled::<Payload48k>(settings, opt)?,
        (TransportKind::Iceoryx2Event, PAYLOAD_12K) => iceoryx::send_notifying::<Payload12k>(settings, opt)?,
        (TransportKind::Iceoryx2Event, _) => iceoryx::send_notifying::<Payload48k>(settings, opt)?,
        (TransportKind::Uds, _) => socket::send_uds(&address, payload, opt)?,
        (TransportKind::Tcp, _) => socket::send_tcp(&address, payload, opt)?,
        (TransportKind::Crossbeam, _) => bail!("crossbeam has no peer"),
    };
    let line = link.line("JSON report", Duration::from_secs(15), &|l| l.starts_with('{'))?;
    let report: PeerReport = serde_json::from_str(&line).context("parsing bench-peer's JSON report")?;
    Ok((sent, report))
}

#[cfg(test)]
mod tests {
    use super::super::pacing::measured_count;
    use super::*;
    use crossbeam::channel;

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
            // A sanity bound (units, a receiver that never woke), not a speed target: speed
            // lives in the benchmark, and a loaded machine deschedules a thread for ms.
            assert!(r.count > 0 && r.hist.value_at_quantile(0.5) < 50_000_000);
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
        let address = peer_address(kind, &prefix);
        let args = PeerArgs {
            transport: kind,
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
