//! springwatch-alarm: estimates and stream health in, plant-grade alarms out.
//!
//! * [`AlarmCore`]: the pure state machine (ISA-18.2 states, loss − 2σ against configurable
//!   limits, deadband and delays; health alarms; operator actions). Time is data. It works
//!   with the wire crate's enums (`AlarmState`, `Priority`, `AlarmKind`, `OperatorAction`,
//!   `OperatingPhase`); codes are converted where a message is read or written.
//! * [`opinion`]: the model-free second opinion from the support amplitudes.
//! * [`journal`]: the durable JSON Lines journal (fsync before publish, torn-line recovery).
//! * `process`: the iceoryx2 shell.

pub mod config;
pub mod core;
pub mod journal;
pub mod modes;
pub mod opinion;
pub mod process;

pub use config::AlarmConfig;
pub use core::{AlarmCore, AlarmView, Command, Now, Transition};
