//! The steady-state response at one exciter speed (MODEL.md "Equations and solvers"):
//! `(K − ω²M + iωC) Q = F̂`, q(t) = Im(Q e^{iωt}) for F = F̂ sin ωt. Amplitudes are |Q|
//! (single, zero-to-peak).

use nalgebra::{Complex, Matrix6, Vector3, Vector6};

use crate::matrices::{ScreenModel, StiffnessModel};
use crate::springs::{DOF, SPRINGS, SUPPORTS};

/// The complex dynamic stiffness was singular (undamped and exactly at a resonance).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("the dynamic stiffness K − ω²M + iωC is singular at ω = {speed_rad_s} rad/s")]
pub struct SingularAtSpeed {
    pub speed_rad_s: f64,
}

/// What the steady-state solver needs beyond the geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatingPoint {
    /// The twelve stiffnesses, N/m.
    pub stiffness_n_per_m: [f64; SPRINGS],
    /// Total mass (box + material on the deck), kg.
    pub mass_kg: f64,
    /// Exciter speed ω, rad/s.
    pub speed_rad_s: f64,
    /// Exciter force amplitude at that speed, N.
    pub force_n: f64,
    pub stiffness_model: StiffnessModel,
}

impl OperatingPoint {
    /// The nominal screen at its rated speed and force.
    pub fn rated(model: &ScreenModel) -> OperatingPoint {
        OperatingPoint {
            stiffness_n_per_m: model.nominal_stiffness_n_per_m,
            mass_kg: model.mass_kg,
            speed_rad_s: model.rated_speed_rad_s,
            force_n: model.force_amplitude_n(model.rated_speed_rad_s),
            stiffness_model: StiffnessModel::Consistent,
        }
    }
}

/// Displacement phasors of the six DOF.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteadyState {
    /// Q, m and rad; q(t) = Im(Q e^{iψ(t)}) with ψ the exciter phase.
    pub dof: Vector6<Complex<f64>>,
    pub speed_rad_s: f64,
}

/// Solves the steady state for one operating point.
pub fn steady_state(model: &ScreenModel, op: &OperatingPoint) -> Result<SteadyState, SingularAtSpeed> {
    let m = model.mass_matrix(op.mass_kg);
    let k = model.stiffness_matrix_of(op.stiffness_model, &op.stiffness_n_per_m);
    let c = model.damping_matrix(&m, &k);
    let w = op.speed_rad_s;
    let h: Matrix6<Complex<f64>> =
        (k - m * (w * w)).map(|x| Complex::new(x, 0.0)) + c.map(|x| Complex::new(0.0, w * x));
    let f = (model.force_shape * op.force_n).map(|x| Complex::new(x, 0.0));
    let q = h.lu().solve(&f).ok_or(SingularAtSpeed { speed_rad_s: w })?;
    if q.iter().any(|z| !z.re.is_finite() || !z.im.is_finite()) {
        return Err(SingularAtSpeed { speed_rad_s: w });
    }
    Ok(SteadyState { dof: q, speed_rad_s: w })
}

impl SteadyState {
    /// |Q| per DOF: x, y, z in m; γ, φ, θ in rad.
    pub fn dof_amplitudes(&self) -> [f64; DOF] {
        std::array::from_fn(|i| self.dof[i].norm())
    }

    /// Displacement phasors of each support point (x, y, z), m.
    pub fn support_phasors(&self, model: &ScreenModel) -> [Vector3<Complex<f64>>; SUPPORTS] {
        std::array::from_fn(|i| model.support_map(i).map(|x| Complex::new(x, 0.0)) * self.dof)
    }

    /// Single amplitudes of each support point (x, y, z), m.
    pub fn support_amplitudes(&self, model: &ScreenModel) -> [[f64; 3]; SUPPORTS] {
        self.support_phasors(model)
            .map(|p| [p[0].norm(), p[1].norm(), p[2].norm()])
    }

    /// Acceleration phasors of the DOF (−ω²Q).
    pub fn dof_acceleration(&self) -> Vector6<Complex<f64>> {
        self.dof * Complex::new(-self.speed_rad_s * self.speed_rad_s, 0.0)
    }

    /// Velocity phasors of the DOF (iωQ).
    pub fn dof_velocity(&self) -> Vector6<Complex<f64>> {
        self.dof * Complex::new(0.0, self.speed_rad_s)
    }

    /// The real state at exciter phase ψ: (q, q̇, q̈) = Im(· e^{iψ}).
    pub fn state_at_phase(&self, phase_rad: f64) -> (Vector6<f64>, Vector6<f64>, Vector6<f64>) {
        let e = Complex::from_polar(1.0, phase_rad);
        let im = |v: Vector6<Complex<f64>>| v.map(|z| (z * e).im);
        (im(self.dof), im(self.dof_velocity()), im(self.dof_acceleration()))
    }
}
