//! `SensorFrame`: what the twelve accelerometers and the tachometer measured over N samples.

use iceoryx2::prelude::ZeroCopySend;

/// Accelerometer channels (support 1..4 × x, y, z; index 3·(support − 1) + axis).
pub const CHANNELS: usize = 12;
/// Most samples one frame holds; a stream's `frame_len` is 1..=this (default 256).
pub const MAX_FRAME_LEN: usize = 1024;
/// Layout version of [`SensorFrame`]; a reader refuses others.
pub const SENSOR_FRAME_VERSION: u32 = 1;

/// Per-channel quality flags (what the acquisition hardware itself can tell).
pub mod quality {
    /// At least one sample in the frame is missing (NaN): the sensor or its cable dropped out.
    pub const DROPOUT: u32 = 1 << 0;
    /// At least one sample hit the sensor's range limit.
    pub const OVERRANGE: u32 = 1 << 1;
}

/// Frame-level flags.
pub mod frame_flags {
    /// Replayed from a recording, not live or simulated now.
    pub const REPLAY: u32 = 1 << 0;
    /// The last frame of a scenario or recording: the stream ends after it.
    pub const END_OF_STREAM: u32 = 1 << 1;
    /// Simulated (the producer's plant model), not a real plant.
    pub const SIMULATED: u32 = 1 << 2;
}

/// One block of N consecutive samples of the twelve accelerations and the tachometer.
///
/// Samples are sample-major (`accel_m_s2[n][channel]`). Accelerations are AC-coupled (no
/// gravity), in m/s². The tachometer gives the exciter's phase angle ψ (wrapped to [0, 2π)) and
/// speed Ω per sample; the exciter force is along its line with phase ψ: F ∝ Ω² sin ψ.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("springwatch::SensorFrame")]
pub struct SensorFrame {
    /// [`SENSOR_FRAME_VERSION`].
    pub version: u32,
    /// Valid samples in this frame, 1..=[`MAX_FRAME_LEN`].
    pub frame_len: u32,
    /// Frame sequence number, 0, 1, 2, … without gaps at the source.
    pub seq: u64,
    /// Index of the first sample since the stream began.
    pub first_sample_index: u64,
    /// Time of the first sample since the stream began, s (first_sample_index / sample_rate_hz).
    pub t0_s: f64,
    pub sample_rate_hz: f64,
    /// CLOCK_MONOTONIC when the frame was sent, ns.
    pub publish_ns: u64,
    /// [`frame_flags`] bits.
    pub flags: u32,
    /// [`quality`] bits per channel, over this frame.
    pub channel_quality: [u32; CHANNELS],
    pub accel_m_s2: [[f32; CHANNELS]; MAX_FRAME_LEN],
    pub tach_angle_rad: [f64; MAX_FRAME_LEN],
    pub tach_speed_rad_s: [f32; MAX_FRAME_LEN],
}

impl SensorFrame {
    /// Number of valid samples, clamped to the capacity (a corrupt length cannot index out).
    pub fn len(&self) -> usize {
        (self.frame_len as usize).min(MAX_FRAME_LEN)
    }

    pub fn is_empty(&self) -> bool {
        self.frame_len == 0
    }

    /// Simulated time just after the last sample, s.
    pub fn t_end_s(&self) -> f64 {
        self.t0_s + self.len() as f64 / self.sample_rate_hz
    }

    /// Checks what a reader relies on; `Err` names the first broken field.
    pub fn validate(&self) -> Result<(), FrameError> {
        if self.version != SENSOR_FRAME_VERSION {
            return Err(FrameError::Version(self.version));
        }
        if self.frame_len == 0 || self.frame_len as usize > MAX_FRAME_LEN {
            return Err(FrameError::Length(self.frame_len));
        }
        if !(MIN_SAMPLE_RATE_HZ..=MAX_SAMPLE_RATE_HZ).contains(&self.sample_rate_hz) {
            return Err(FrameError::SampleRate(self.sample_rate_hz));
        }
        if !self.t0_s.is_finite() {
            return Err(FrameError::Time(self.t0_s));
        }
        Ok(())
    }

    /// Writes an all-zero, valid-version frame in place (no 60 KB stack temporary).
    ///
    /// # Safety
    /// `ptr` must be valid for writes of one `SensorFrame` and suitably aligned.
    pub unsafe fn init_zeroed(ptr: *mut SensorFrame) {
        // SAFETY: every field is a plain number or array of them, for which all-zero bytes are
        // a valid value; the caller guarantees ptr is valid and aligned.
        unsafe {
            std::ptr::write_bytes(ptr, 0, 1);
            (*ptr).version = SENSOR_FRAME_VERSION;
        }
    }

    /// A zeroed frame on the heap (tests, recorders, replay buffers).
    pub fn boxed_zeroed() -> Box<SensorFrame> {
        let layout = std::alloc::Layout::new::<SensorFrame>();
        // SAFETY: the layout is non-zero-sized; the pointer is checked for null, then fully
        // initialised by init_zeroed before Box takes ownership with the same layout.
        unsafe {
            let ptr = std::alloc::alloc(layout) as *mut SensorFrame;
            if ptr.is_null() {
                std::alloc::handle_alloc_error(layout);
            }
            SensorFrame::init_zeroed(ptr);
            Box::from_raw(ptr)
        }
    }
}

/// The sample rates a frame may carry, Hz (the scenario's and the recording's limits): below,
/// the estimator's filters cannot run; a tiny rate would make one frame span years.
pub const MIN_SAMPLE_RATE_HZ: f64 = 100.0;
pub const MAX_SAMPLE_RATE_HZ: f64 = 1.0e6;

/// Frames refused, by reason ([`FrameError`]'s variants).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RefusedFrames {
    pub length: u64,
    pub sample_rate: u64,
    pub time: u64,
    pub version: u64,
}

impl RefusedFrames {
    pub fn count(&mut self, error: &FrameError) {
        match error {
            FrameError::Version(_) => self.version += 1,
            FrameError::Length(_) => self.length += 1,
            FrameError::SampleRate(_) => self.sample_rate += 1,
            FrameError::Time(_) => self.time += 1,
        }
    }

    pub fn total(&self) -> u64 {
        self.version + self.length + self.sample_rate + self.time
    }

    pub fn add(&mut self, other: &RefusedFrames) {
        self.version += other.version;
        self.length += other.length;
        self.sample_rate += other.sample_rate;
        self.time += other.time;
    }
}

/// A frame a reader cannot use.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("frame layout version {0}, this build reads {SENSOR_FRAME_VERSION}")]
    Version(u32),
    #[error("frame_len {0} outside 1..={MAX_FRAME_LEN}")]
    Length(u32),
    #[error("sample_rate_hz {0} outside {MIN_SAMPLE_RATE_HZ}..={MAX_SAMPLE_RATE_HZ} Hz")]
    SampleRate(f64),
    #[error("t0_s {0} is not finite")]
    Time(f64),
}
