//! Latency measurement (`springwatch bench latency`): [`bench`] runs the pipeline and the
//! transports and reports; [`transports`] measures one transport, by way of the child
//! [`protocol`], the sender's [`pacing`], the [`peer`] process handling and one module per
//! transport ([`iceoryx`], [`socket`], [`threads`]). [`scaling`] (`springwatch bench plant`) runs
//! N screens at real time and reports what they cost.

pub mod bench;
pub mod iceoryx;
pub mod pacing;
pub mod peer;
pub mod protocol;
pub mod scaling;
pub mod socket;
pub mod threads;
pub mod transports;
