//! Latency measurement (`springwatch bench latency`).

pub mod bench;
pub mod transports;
