//! springwatch-model: the vibrating-screen physics of `../shared/MODEL.md`.
//!
//! A 6-DOF rigid body `q = [x, y, z, γ, φ, θ]` on four supports of three springs each, driven by
//! a linear exciter force. Pure: no I/O beyond reading a config file, no IPC, no clock.
//!
//! * [`ScreenParams`]: the validated screen file (`configs/slk3661w.toml`).
//! * [`ScreenModel`]: M, K (Σ k·g·gᵀ), C (Rayleigh), the force vector, support maps.
//! * [`steady_state`]: the complex steady-state solution at one speed.
//! * [`Newmark`]: average-acceleration time integration, allocation-free per step.
//! * [`paper`]: the paper's published figures and the amplitude-change sign table.

pub mod config;
pub mod harmonic;
pub mod identifiability;
pub mod matrices;
pub mod modes;
pub mod newmark;
pub mod paper;
pub mod params;
pub mod springs;
pub mod steady;

pub use config::{ConfigError, Problem};
pub use harmonic::HarmonicFit;
pub use identifiability::{MIN_RELATIVE_INFORMATION, SpringInformation};
pub use matrices::{ScreenModel, StiffnessModel, spring_line, support_map};
pub use modes::{Mode, matching_modes, suspension_modes};
pub use newmark::{Newmark, NewmarkError, System};
pub use params::{ScreenParams, UncertaintyParams};
pub use springs::{
    Axis, CHANNELS, ChannelId, DOF, DOF_NAMES, SPRINGS, SUPPORTS, SpringId, spring_set_name, springs_in_mask,
};
pub use steady::{OperatingPoint, SingularAtSpeed, SteadyState, steady_state};

use nalgebra::Vector6;

/// The exciter's generalised force at speed Ω and phase ψ: `m_e·e·Ω²·sin ψ · [dir; r_f × dir]`
/// (MODEL.md "Excitation"; during a run-up ψ = ∫Ω dt).
#[inline]
pub fn exciter_force(model: &ScreenModel, speed_rad_s: f64, phase_rad: f64) -> Vector6<f64> {
    model.force_shape * (model.force_amplitude_n(speed_rad_s) * phase_rad.sin())
}

/// The Newmark system (M, C, K) of a screen with given stiffnesses and total mass.
pub fn system_of(
    model: &ScreenModel,
    stiffness_model: StiffnessModel,
    stiffness_n_per_m: &[f64; SPRINGS],
    mass_kg: f64,
) -> System {
    let mass = model.mass_matrix(mass_kg);
    let stiffness = model.stiffness_matrix_of(stiffness_model, stiffness_n_per_m);
    System {
        mass,
        damping: model.damping_matrix(&mass, &stiffness),
        stiffness,
    }
}
