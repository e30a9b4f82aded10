//! springwatch-producer: the plant stand-in. Simulates the screen through a scenario (or replays
//! a recording) and publishes what twelve accelerometers and a tachometer measure.

pub mod impacts;
pub mod process;
pub mod random_screen;
pub mod recording;
pub mod scenario;
pub mod sim;

pub use scenario::{PhaseKind, Scenario};
pub use sim::{PlantSim, SimError, TruthSnapshot};
