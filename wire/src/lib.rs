//! springwatch-wire: everything two springwatch processes must agree on. Message types are
//! plain `#[repr(C)]` data with fixed-size fields, a layout version, `seq` and timestamps.

pub mod alarm;
pub mod clock;
pub mod codes;
pub mod estimate;
pub mod frame;
pub mod ipc;
pub mod latency;
pub mod ports;
pub mod status;
#[cfg(feature = "ground-truth")]
pub mod truth;

pub use alarm::{AlarmKind, AlarmState, OperatorAction, Priority};
pub use codes::{UnknownCode, UnknownName};
pub use estimate::OperatingPhase;
pub use frame::{CHANNELS, FrameError, MAX_FRAME_LEN, SENSOR_FRAME_VERSION, SensorFrame};
