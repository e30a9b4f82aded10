//! Per-hop latency and processing-time recording: each process measures its own hop (receive −
//! the sender's publish time, both CLOCK_MONOTONIC) and its processing, into HdrHistograms that
//! record without allocating, and writes a summary at exit. No extra traffic.

use hdrhistogram::Histogram;
use serde::Serialize;

/// Percentiles of one histogram, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct LatencySummary {
    pub count: u64,
    pub p50_ns: u64,
    pub p90_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
}

/// How many inputs a process took back to back in one look, without waiting in between: 1
/// means it kept up (each input found it idle); more means inputs were waiting, or kept coming
/// while it worked. Not the queue's depth itself (iceoryx2 does not tell it without taking the
/// inputs): at max speed one look lasts as long as the sender keeps the process busy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct InputsPerLook {
    /// Looks that found at least one input.
    pub count: u64,
    pub p50: u64,
    pub p99: u64,
    pub max: u64,
}

impl LatencyHistogram {
    /// The histogram read as inputs per look (each value recorded is a count, not ns).
    pub fn inputs_per_look(&self) -> InputsPerLook {
        let s = self.summary();
        InputsPerLook {
            count: s.count,
            p50: s.p50_ns,
            p99: s.p99_ns,
            max: s.max_ns,
        }
    }
}

/// A latency histogram: 1 ns to 60 s at 3 significant digits, allocated once.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: Histogram<u64>,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    pub fn new() -> LatencyHistogram {
        // Fixed bounds: recording never resizes (never allocates).
        let hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)
            .unwrap_or_else(|_| Histogram::new(3).unwrap_or_else(|_| unreachable!("3 significant digits are valid")));
        LatencyHistogram { hist }
    }

    /// Records one value, ns (clamped into the histogram's range).
    #[inline]
    pub fn record(&mut self, ns: u64) {
        let _ = self.hist.record(ns.clamp(1, 60_000_000_000));
    }

    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }

    pub fn summary(&self) -> LatencySummary {
        let h = &self.hist;
        if h.is_empty() {
            return LatencySummary::default();
        }
        LatencySummary {
            count: h.len(),
            p50_ns: h.value_at_quantile(0.5),
            p90_ns: h.value_at_quantile(0.9),
            p99_ns: h.value_at_quantile(0.99),
            p999_ns: h.value_at_quantile(0.999),
            max_ns: h.max(),
        }
    }
}
