//! springwatch-wire: everything two springwatch processes must agree on. Message types are
//! plain `#[repr(C)]` data with fixed-size fields, a layout version, `seq` and timestamps.
//! Their `u32` codes have Rust enums ([`codes`]: converted once where a message is read or
//! written); [`ipc`] and [`ports`] set up the node, the services and the ports.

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
pub mod wake;
pub mod watchdog;

pub use alarm::{AlarmKind, AlarmState, OperatorAction, Priority};
pub use codes::{UnknownCode, UnknownName};
pub use estimate::OperatingPhase;
pub use frame::{CHANNELS, FrameError, MAX_FRAME_LEN, SENSOR_FRAME_VERSION, SensorFrame};
