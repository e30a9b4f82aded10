//! Transport latency benchmarks (being written).
