//! springwatch-estimator: online stiffness identification from the measured response alone.
//!
//! The pure [`EstimatorCore`] turns [`SensorFrame`](springwatch_wire::SensorFrame)s into
//! [`StiffnessEstimate`](springwatch_wire::estimate::StiffnessEstimate)s; the process shell
//! (`process`) only moves them over iceoryx2. The method and its identifiability argument are in
//! `estimator/README.md`.

pub mod baseline;
pub mod combination;
pub mod commission;
pub mod config;
pub mod core;
pub mod drift;
pub mod faults;
pub mod front_end;
pub mod instrument;
pub mod layout;
pub mod linalg;
pub mod modal;
pub mod modal_check;
pub mod modal_track;
pub mod modelcheck;
pub mod orders;
pub mod phase;
pub mod process;
pub mod rigid;
pub mod sensitivity;
pub mod svf;
pub mod tracker;

pub use config::EstimatorConfig;
pub use core::{EstimatorCore, EstimatorError};
pub use layout::ParamLayout;
