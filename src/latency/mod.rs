//! Latency measurement (`springwatch bench latency`).

pub mod transports;
