//! `StreamStatus`: the estimator's heartbeat about the stream it receives, sent on wall-clock
//! time whether frames arrive or not, so that a silent producer becomes a health alarm.

use iceoryx2::prelude::ZeroCopySend;

use crate::frame::CHANNELS;

/// 2: `frames_invalid` (frames refused by `SensorFrame::validate`).
pub const STREAM_STATUS_VERSION: u32 = 2;

#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("springwatch::StreamStatus")]
pub struct StreamStatus {
    pub version: u32,
    /// `estimate::health` bits as of now (STREAM_STALE when frames stopped).
    pub health: u32,
    pub seq: u64,
    /// CLOCK_MONOTONIC at send, ns.
    pub publish_ns: u64,
    pub frames_received: u64,
    /// Frames missing by sequence number since the start.
    pub frames_lost: u64,
    pub last_frame_seq: u64,
    /// Wall time since the last frame arrived, ns (u64::MAX: none yet).
    pub last_frame_age_ns: u64,
    /// Stream time of the newest data, s.
    pub stream_time_s: f64,
    /// Channel fault codes (`estimate::channel_fault`).
    pub channel_fault: [u32; CHANNELS],
    /// 1 while a producer is connected to the frame service.
    pub producer_connected: u32,
    /// The estimator's operating-phase reading (`estimate::phase`).
    pub phase: u32,
    /// 1 once the producer's last frame (END_OF_STREAM) was seen: silence is then expected.
    pub ended: u32,
    pub _pad: u32,
    /// Frames refused since the start (another layout version, a length or sample rate out of
    /// range, a time that is not a number): not data, and not a live stream either.
    pub frames_invalid: u64,
}
