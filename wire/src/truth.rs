//! `GroundTruth`: the producer's true plant state per frame, on its own service. For tests and
//! benchmarks only; the estimator and alarm never see it (feature `ground-truth`).

use iceoryx2::prelude::ZeroCopySend;

/// Layout version of [`GroundTruth`].
pub const GROUND_TRUTH_VERSION: u32 = 1;

/// What the plant really was at the end of frame `seq`.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("springwatch::GroundTruth")]
pub struct GroundTruth {
    pub version: u32,
    /// Operating phase (see `OperatingPhase` codes in `estimate`): 0 stopped, 1 run-up,
    /// 2 steady, 3 coast-down.
    pub phase: u32,
    /// The frame this belongs to.
    pub seq: u64,
    /// Simulated time at the end of the frame, s.
    pub t_end_s: f64,
    pub publish_ns: u64,
    /// True stiffnesses, spring order k1x..k4z, N/m.
    pub stiffness_n_per_m: [f64; 12],
    /// Material on the deck, kg (total mass = nominal + this).
    pub load_mass_kg: f64,
    /// True exciter speed and phase at the frame end.
    pub speed_rad_s: f64,
    pub phase_rad: f64,
    /// DOF state at the frame end: q, q̇, q̈.
    pub displacement: [f64; 6],
    pub velocity: [f64; 6],
    pub acceleration: [f64; 6],
}
