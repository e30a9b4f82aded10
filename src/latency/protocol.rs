//! What the sender and the receiver of a latency measurement agree on: the message layout, the
//! receiving child's command line and report, and the receiving side's accounting.
//!
//! Every message starts with `seq` and its CLOCK_MONOTONIC send time ([`monotonic_ns`]), both
//! u64 little-endian; the rest is filled with `seq as u8` (every byte touched, so the copying
//! transports pay for the bytes). The receiver records `receive time − send time` into an
//! HdrHistogram (1 ns .. 60 s, 3 significant digits) and counts sequence gaps as lost messages.
//!
//! Child protocol (argv after the executable):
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
//!
//! [`monotonic_ns`]: springwatch_wire::clock::monotonic_ns

use anyhow::{Context, anyhow};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use serde::{Deserialize, Serialize};

use super::transports::TransportKind;

/// `seq` and `send_ns`, both u64.
pub const HEADER_BYTES: usize = 16;
/// `send_ns` of the terminator message (its `seq` is the number of messages sent).
pub const END_MARK: u64 = u64::MAX;

/// Arguments of the `bench-peer` subcommand (the receiving child of
/// [`measure`](super::transports::measure)).
#[derive(Debug, Clone, clap::Args)]
pub struct PeerArgs {
    /// Transport name (`iceoryx2-poll`, `iceoryx2-event`, `uds`, `tcp`).
    #[arg(long, value_enum, hide_possible_values = true)]
    pub transport: TransportKind,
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

impl PeerArgs {
    /// The child's argv (after the executable) that parses back into `self`.
    pub fn to_argv(&self) -> Vec<String> {
        let mut v = vec![
            "bench-peer".to_string(),
            "--transport".into(),
            self.transport.name().into(),
            "--payload".into(),
            self.payload.to_string(),
            "--prefix".into(),
            self.prefix.clone(),
            "--seconds".into(),
            self.seconds.to_string(),
            "--warmup".into(),
            self.warmup.to_string(),
        ];
        if let Some(addr) = &self.address {
            v.push("--address".into());
            v.push(addr.clone());
        }
        v
    }
}

/// What the child reports (one JSON line on stdout).
#[derive(Debug, Serialize, Deserialize)]
pub struct PeerReport {
    pub transport: TransportKind,
    pub payload: usize,
    pub count: u64,
    pub lost: u64,
    pub saw_end: bool,
    /// The histogram in HdrHistogram's V2 format, hex encoded.
    pub hist_v2_hex: String,
}

pub fn new_hist() -> anyhow::Result<Histogram<u64>> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).context("creating the latency histogram")
}

pub fn hist_to_hex(h: &Histogram<u64>) -> anyhow::Result<String> {
    let mut bytes = Vec::new();
    V2Serializer::new()
        .serialize(h, &mut bytes)
        .map_err(|e| anyhow!("serializing the histogram: {e}"))?;
    Ok(hex::encode(bytes))
}

pub fn hist_from_hex(s: &str) -> anyhow::Result<Histogram<u64>> {
    let bytes = hex::decode(s).context("decoding the histogram's hex")?;
    Deserializer::new()
        .deserialize(&mut bytes.as_slice())
        .map_err(|e| anyhow!("deserializing the histogram: {e}"))
}

/// `(seq, send_ns)` of a message.
pub fn read_header(buf: &[u8]) -> (u64, u64) {
    let mut seq = [0u8; 8];
    let mut ns = [0u8; 8];
    seq.copy_from_slice(&buf[0..8]);
    ns.copy_from_slice(&buf[8..16]);
    (u64::from_le_bytes(seq), u64::from_le_bytes(ns))
}

/// Fills the whole message (touching every byte), then stamps the header.
pub fn write_message(buf: &mut [u8], seq: u64, send_ns_at: impl FnOnce() -> u64) {
    buf[HEADER_BYTES..].fill(seq as u8);
    buf[0..8].copy_from_slice(&seq.to_le_bytes());
    buf[8..16].copy_from_slice(&send_ns_at().to_le_bytes());
}

/// The receiving side's accounting: latencies after the warm-up, gaps, the terminator.
pub struct Recorder {
    pub hist: Histogram<u64>,
    warmup: u64,
    /// Next expected seq.
    next: u64,
    pub count: u64,
    pub lost: u64,
    pub saw_end: bool,
}

impl Recorder {
    pub fn new(warmup: u64) -> anyhow::Result<Recorder> {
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
    pub fn on_message(&mut self, seq: u64, send_ns: u64, recv_ns: u64) -> bool {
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

    pub fn report(&self, transport: TransportKind, payload: usize) -> anyhow::Result<PeerReport> {
        Ok(PeerReport {
            transport,
            payload,
            count: self.count,
            lost: self.lost,
            saw_end: self.saw_end,
            hist_v2_hex: hist_to_hex(&self.hist)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::super::transports::PAYLOAD_48K;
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

    #[test]
    fn peer_argv_parses_back() {
        let a = PeerArgs {
            transport: TransportKind::Uds,
            payload: PAYLOAD_48K,
            prefix: "lat1-2".into(),
            seconds: 2.04,
            warmup: 200,
            address: Some("/tmp/x.sock".into()),
        };
        let mut argv = vec!["springwatch".to_string()];
        argv.extend(a.to_argv());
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
    fn report_names_the_transport_as_before() {
        let r = Recorder::new(0)
            .expect("rec")
            .report(TransportKind::Iceoryx2Event, 16)
            .expect("report");
        let json = serde_json::to_string(&r).expect("json");
        assert!(
            json.starts_with(r#"{"transport":"iceoryx2-event","payload":16,"#),
            "{json}"
        );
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
}
