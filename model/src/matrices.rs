//! M, K, C and the force vector of the 6-DOF screen (MODEL.md "Springs, stiffness, damping,
//! mass" and "Excitation").
//!
//! K is built as Σ k·g·gᵀ over the twelve springs, with `g = [d, p × d]` the spring's line of
//! action: K is symmetric positive semi-definite by construction and linear in the stiffnesses,
//! which is what makes the inverse problem a linear one.

use nalgebra::{Matrix3x6, Matrix6, SMatrix, Vector3, Vector6};

use crate::params::ScreenParams;
use crate::springs::{CHANNELS, DOF, SPRINGS, SUPPORTS};

/// Which stiffness matrix to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StiffnessModel {
    /// Σ k·g·gᵀ from the spring list: symmetric, the physics. The default everywhere.
    #[default]
    Consistent,
    /// The paper's eq 21 exactly as printed, misprints included (K22 has −k4y, K24 has +c4k4y,
    /// K26 has +s4k4y; not symmetric), in the paper's sign convention for the rotations.
    /// Only for reproducing the published figures (MODEL.md "Where the paper is wrong"); it
    /// reads the geometry as the paper's layout p = (∓s, 0, ±c).
    PaperEq21Printed,
}

/// The screen's geometry and inertia, precomputed for fast assembly.
#[derive(Debug, Clone, PartialEq)]
pub struct ScreenModel {
    /// Nominal (empty-deck) mass, kg.
    pub mass_kg: f64,
    /// Jx, Jy, Jz, kg·m².
    pub inertia_kg_m2: [f64; 3],
    /// Line of action `g = [d, p × d]` of each spring, spring order.
    pub spring_lines: [Vector6<f64>; SPRINGS],
    /// Support positions in the body frame, m.
    pub support_positions_m: [Vector3<f64>; SUPPORTS],
    /// Nominal stiffnesses, N/m, spring order.
    pub nominal_stiffness_n_per_m: [f64; SPRINGS],
    /// Generalised force per newton of exciter force: `[dir; r_f × dir]`.
    pub force_shape: Vector6<f64>,
    /// m_e·e, kg·m: force amplitude = m_e·e·Ω².
    pub exciter_static_moment_kg_m: f64,
    /// Rated exciter speed, rad/s.
    pub rated_speed_rad_s: f64,
    /// Rayleigh a (1/s) and b (s).
    pub rayleigh_alpha: f64,
    pub rayleigh_beta: f64,
}

impl ScreenModel {
    pub fn new(p: &ScreenParams) -> ScreenModel {
        let support_positions_m = p.supports.map(|s| Vector3::from(s.position_m));
        // Spring j sits at support j / 3 along axis j % 3 (springs.rs order).
        let spring_lines: [Vector6<f64>; SPRINGS] =
            std::array::from_fn(|j| spring_line(&support_positions_m[j / 3], j % 3));
        let dir = Vector3::from(p.force_direction());
        let r_f = Vector3::from(p.exciter.point_m);
        let moment = r_f.cross(&dir);
        ScreenModel {
            mass_kg: p.body.mass_kg,
            inertia_kg_m2: p.body.inertia_kg_m2,
            spring_lines,
            support_positions_m,
            nominal_stiffness_n_per_m: p.stiffness_n_per_m(),
            force_shape: Vector6::new(dir.x, dir.y, dir.z, moment.x, moment.y, moment.z),
            exciter_static_moment_kg_m: p.exciter_static_moment_kg_m(),
            rated_speed_rad_s: p.exciter.speed_rad_s,
            rayleigh_alpha: p.damping.alpha,
            rayleigh_beta: p.damping.beta,
        }
    }

    /// M = diag(m, m, m, Jx, Jy, Jz) for a total mass `mass_kg` (the deck's material is a
    /// point mass at the centre of mass: it changes m, not J).
    pub fn mass_matrix(&self, mass_kg: f64) -> Matrix6<f64> {
        let [jx, jy, jz] = self.inertia_kg_m2;
        Matrix6::from_diagonal(&Vector6::new(mass_kg, mass_kg, mass_kg, jx, jy, jz))
    }

    /// K = Σ k_j g_j g_jᵀ.
    pub fn stiffness_matrix(&self, stiffness_n_per_m: &[f64; SPRINGS]) -> Matrix6<f64> {
        let mut k = Matrix6::zeros();
        for (g, kj) in self.spring_lines.iter().zip(stiffness_n_per_m) {
            k.ger(*kj, g, g, 1.0);
        }
        k
    }

    /// The stiffness matrix of the chosen model.
    pub fn stiffness_matrix_of(&self, model: StiffnessModel, stiffness_n_per_m: &[f64; SPRINGS]) -> Matrix6<f64> {
        match model {
            StiffnessModel::Consistent => self.stiffness_matrix(stiffness_n_per_m),
            StiffnessModel::PaperEq21Printed => self.paper_eq21_printed(stiffness_n_per_m),
        }
    }

    /// C = a·M + b·K (Rayleigh).
    pub fn damping_matrix(&self, mass: &Matrix6<f64>, stiffness: &Matrix6<f64>) -> Matrix6<f64> {
        mass * self.rayleigh_alpha + stiffness * self.rayleigh_beta
    }

    /// Exciter force amplitude at speed Ω: f = m_e·e·Ω², N.
    pub fn force_amplitude_n(&self, speed_rad_s: f64) -> f64 {
        self.exciter_static_moment_kg_m * speed_rad_s * speed_rad_s
    }

    /// Map from q to the displacement of support `i` (0-based): `u = t + ω × p = [I, −[p]×] q`.
    pub fn support_map(&self, i: usize) -> Matrix3x6<f64> {
        support_map(&self.support_positions_m[i])
    }

    /// The twelve accelerometer channels as one 12×6 map (channel order 1x 1y 1z 2x … 4z).
    pub fn channel_map(&self) -> SMatrix<f64, CHANNELS, DOF> {
        let mut g = SMatrix::<f64, CHANNELS, DOF>::zeros();
        for i in 0..SUPPORTS {
            g.fixed_view_mut::<3, 6>(3 * i, 0).copy_from(&self.support_map(i));
        }
        g
    }

    /// The printed eq 21 of the paper, entry by entry (with s_i = |x'_i|, c_i = |z'_i|).
    fn paper_eq21_printed(&self, k: &[f64; SPRINGS]) -> Matrix6<f64> {
        let s: [f64; 4] = std::array::from_fn(|i| self.support_positions_m[i].x.abs());
        let c: [f64; 4] = std::array::from_fn(|i| self.support_positions_m[i].z.abs());
        let kx: [f64; 4] = std::array::from_fn(|i| k[3 * i]);
        let ky: [f64; 4] = std::array::from_fn(|i| k[3 * i + 1]);
        let kz: [f64; 4] = std::array::from_fn(|i| k[3 * i + 2]);
        let mut m = Matrix6::zeros();
        m[(0, 0)] = kx[0] + kx[1] + kx[2] + kx[3];
        m[(0, 4)] = -c[0] * kx[0] - c[1] * kx[1] + c[2] * kx[2] + c[3] * kx[3];
        m[(1, 1)] = ky[0] + ky[1] + ky[2] - ky[3]; // misprint: −k4y
        m[(1, 3)] = c[0] * ky[0] + c[1] * ky[1] - c[2] * ky[2] + c[3] * ky[3]; // misprint: +c4k4y
        m[(1, 5)] = s[0] * ky[0] - s[1] * ky[1] + s[2] * ky[2] + s[3] * ky[3]; // misprint: +s4k4y
        m[(2, 2)] = kz[0] + kz[1] + kz[2] + kz[3];
        m[(2, 4)] = -s[0] * kz[0] + s[1] * kz[1] - s[2] * kz[2] + s[3] * kz[3];
        m[(3, 1)] = c[0] * ky[0] + c[1] * ky[1] - c[2] * ky[2] - c[3] * ky[3];
        m[(3, 3)] = (0..4).map(|i| c[i] * c[i] * ky[i]).sum();
        m[(3, 5)] = c[0] * s[0] * ky[0] - c[1] * s[1] * ky[1] - c[2] * s[2] * ky[2] + c[3] * s[3] * ky[3];
        m[(4, 0)] = -c[0] * kx[0] - c[1] * kx[1] + c[2] * kx[2] + c[3] * kx[3];
        m[(4, 2)] = -s[0] * kz[0] + s[1] * kz[1] - s[2] * kz[2] + s[3] * kz[3];
        m[(4, 4)] = (0..4).map(|i| c[i] * c[i] * kx[i] + s[i] * s[i] * kz[i]).sum();
        m[(5, 1)] = s[0] * ky[0] - s[1] * ky[1] + s[2] * ky[2] - s[3] * ky[3];
        m[(5, 3)] = c[0] * s[0] * ky[0] - c[1] * s[1] * ky[1] - c[2] * s[2] * ky[2] + c[3] * s[3] * ky[3];
        m[(5, 5)] = (0..4).map(|i| s[i] * s[i] * ky[i]).sum();
        m
    }
}

/// `g = [d, p × d]` for a spring along body axis `axis` (0, 1, 2) at point `p`.
pub fn spring_line(p: &Vector3<f64>, axis: usize) -> Vector6<f64> {
    let mut d = Vector3::zeros();
    d[axis] = 1.0;
    let m = p.cross(&d);
    Vector6::new(d.x, d.y, d.z, m.x, m.y, m.z)
}

/// `[I, −[p]×]`: small-rotation displacement of body point p (MODEL.md "Body, frames").
pub fn support_map(p: &Vector3<f64>) -> Matrix3x6<f64> {
    #[rustfmt::skip]
    let g = Matrix3x6::new(
        1.0, 0.0, 0.0, 0.0, p.z, -p.y,
        0.0, 1.0, 0.0, -p.z, 0.0, p.x,
        0.0, 0.0, 1.0, p.y, -p.x, 0.0,
    );
    g
}
