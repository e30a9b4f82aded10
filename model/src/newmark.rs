//! Newmark-β time integration, average acceleration (β = 1/4, γ = 1/2): unconditionally stable
//! and, for an undamped linear system, energy-conserving (MODEL.md "Equations and solvers").
//!
//! The effective stiffness `K̂ = K + 4/dt²·M + 2/dt·C` is inverted once per system (at start and
//! at each stiffness or mass change, never per step), and folded into one 6×18 update matrix so
//! that a step is two small mat-vecs and allocates nothing.

use nalgebra::{Matrix6, SMatrix, Vector6};

/// Why an integrator could not be built.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum NewmarkError {
    #[error("time step dt = {0} s: must be a finite number > 0 s")]
    BadTimeStep(f64),
    #[error("the effective stiffness K + 4/dt²·M + 2/dt·C is singular (is M positive?)")]
    Singular,
    #[error("the mass matrix is singular: every mass and inertia must be > 0")]
    SingularMass,
}

/// The system matrices of `M q̈ + C q̇ + K q = F`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct System {
    pub mass: Matrix6<f64>,
    pub damping: Matrix6<f64>,
    pub stiffness: Matrix6<f64>,
}

/// State and factorisation of one Newmark run.
#[derive(Debug, Clone)]
pub struct Newmark {
    dt_s: f64,
    system: System,
    mass_inv: Matrix6<f64>,
    k_eff_inv: Matrix6<f64>,
    /// q_{n+1} = update · [q; v; a] + K̂⁻¹ F_{n+1}.
    update: SMatrix<f64, 6, 18>,
    q: Vector6<f64>,
    v: Vector6<f64>,
    a: Vector6<f64>,
    steps: u64,
}

const BETA: f64 = 0.25;
const GAMMA: f64 = 0.5;

impl Newmark {
    /// An integrator at rest (q = q̇ = 0) under the force `force_now`.
    pub fn new(system: System, dt_s: f64, force_now: &Vector6<f64>) -> Result<Newmark, NewmarkError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(NewmarkError::BadTimeStep(dt_s));
        }
        let mut n = Newmark {
            dt_s,
            system,
            mass_inv: Matrix6::zeros(),
            k_eff_inv: Matrix6::zeros(),
            update: SMatrix::zeros(),
            q: Vector6::zeros(),
            v: Vector6::zeros(),
            a: Vector6::zeros(),
            steps: 0,
        };
        n.factor()?;
        n.a = n.mass_inv * force_now;
        Ok(n)
    }

    fn factor(&mut self) -> Result<(), NewmarkError> {
        let dt = self.dt_s;
        let a0 = 1.0 / (BETA * dt * dt);
        let a1 = GAMMA / (BETA * dt);
        let a2 = 1.0 / (BETA * dt);
        let a3 = 1.0 / (2.0 * BETA) - 1.0;
        let a4 = GAMMA / BETA - 1.0;
        let a5 = dt / 2.0 * (GAMMA / BETA - 2.0);
        let System {
            mass: m,
            damping: c,
            stiffness: k,
        } = self.system;
        self.mass_inv = m.try_inverse().ok_or(NewmarkError::SingularMass)?;
        let k_eff = k + m * a0 + c * a1;
        let inv = k_eff.try_inverse().ok_or(NewmarkError::Singular)?;
        if inv.iter().any(|x| !x.is_finite()) {
            return Err(NewmarkError::Singular);
        }
        self.k_eff_inv = inv;
        let p = inv * m;
        let qc = inv * c;
        self.update.fixed_view_mut::<6, 6>(0, 0).copy_from(&(p * a0 + qc * a1));
        self.update.fixed_view_mut::<6, 6>(0, 6).copy_from(&(p * a2 + qc * a4));
        self.update.fixed_view_mut::<6, 6>(0, 12).copy_from(&(p * a3 + qc * a5));
        Ok(())
    }

    /// Replaces the system (a spring failure, a load change) at the current instant. q and q̇
    /// are continuous; q̈ jumps to satisfy the new equation of motion under `force_now`.
    pub fn set_system(&mut self, system: System, force_now: &Vector6<f64>) -> Result<(), NewmarkError> {
        let old = self.system;
        self.system = system;
        if let Err(e) = self.factor() {
            self.system = old;
            // The old factorisation is still valid for the old system.
            let _ = self.factor();
            return Err(e);
        }
        self.a = self.mass_inv * (force_now - system.damping * self.v - system.stiffness * self.q);
        Ok(())
    }

    /// Sets the state (q, q̇) and makes q̈ consistent with the equation of motion.
    pub fn set_state(&mut self, q: Vector6<f64>, v: Vector6<f64>, force_now: &Vector6<f64>) {
        self.q = q;
        self.v = v;
        self.a = self.mass_inv * (force_now - self.system.damping * v - self.system.stiffness * q);
    }

    /// Advances one step to the force `force_next` at t + dt. Allocation-free.
    #[inline]
    pub fn step(&mut self, force_next: &Vector6<f64>) {
        let dt = self.dt_s;
        let mut s = SMatrix::<f64, 18, 1>::zeros();
        s.fixed_rows_mut::<6>(0).copy_from(&self.q);
        s.fixed_rows_mut::<6>(6).copy_from(&self.v);
        s.fixed_rows_mut::<6>(12).copy_from(&self.a);
        let q_next = self.update * s + self.k_eff_inv * force_next;
        // a_{n+1} = a0 (q_{n+1} − q_n) − a2 v_n − a3 a_n, with a3 = 1 for average acceleration.
        let a_next = (q_next - self.q) * (4.0 / (dt * dt)) - self.v * (4.0 / dt) - self.a;
        self.v += (self.a + a_next) * (0.5 * dt);
        self.q = q_next;
        self.a = a_next;
        self.steps += 1;
    }

    pub fn displacement(&self) -> &Vector6<f64> {
        &self.q
    }

    pub fn velocity(&self) -> &Vector6<f64> {
        &self.v
    }

    pub fn acceleration(&self) -> &Vector6<f64> {
        &self.a
    }

    pub fn system(&self) -> &System {
        &self.system
    }

    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// ½ q̇ᵀ M q̇ + ½ qᵀ K q (the symmetric part of K), J.
    pub fn energy_j(&self) -> f64 {
        let k_sym = (self.system.stiffness + self.system.stiffness.transpose()) * 0.5;
        0.5 * self.v.dot(&(self.system.mass * self.v)) + 0.5 * self.q.dot(&(k_sym * self.q))
    }
}
