//! What the estimator identifies, and the regressors of the equation of motion in those
//! parameters (estimator/README.md "Identifiability").
//!
//! K = Σ k_j g_j g_jᵀ is linear in the stiffnesses. Springs whose lines of action coincide
//! (g_j ∥ g_l: x-springs sharing z', z-springs sharing x' on the paper's screen) contribute the
//! same g·gᵀ and cannot be told apart by any data (MODEL.md "What can be identified"): they form
//! one group and only the group's sum is a parameter. Found from the geometry, so it holds for any
//! screen. The last parameter is the total mass m (material on the deck is a point mass at the
//! centre of mass: it changes m, not J).

use nalgebra::Vector6;
use springwatch_model::{DOF, SPRINGS, ScreenModel, SpringId};

/// Most parameters the fixed-size solver handles.
pub const PMAX: usize = 16;

/// Springs that no data can tell apart: their sum is one parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct SpringGroup {
    pub members: Vec<SpringId>,
    /// The common line of action g = [d, p × d].
    pub line: Vector6<f64>,
    /// Σ nominal stiffness of the members, N/m.
    pub nominal_n_per_m: f64,
    /// "k1y", or "k1x+k2x" for a sum.
    pub name: String,
}

/// The parameter vector θ: one entry per spring group (stiffness / nominal), then the mass
/// (m / m_nominal).
#[derive(Debug, Clone, PartialEq)]
pub struct ParamLayout {
    pub groups: Vec<SpringGroup>,
    /// Group of each spring (None for a spring with zero nominal stiffness: not estimated).
    pub spring_group: [Option<usize>; SPRINGS],
    pub mass_index: usize,
    pub n: usize,
    pub nominal_mass_kg: f64,
    pub inertia_kg_m2: [f64; 3],
    pub rayleigh_alpha: f64,
    /// Stiffness-proportional damping of each group, s (c = beta·k: a spring that loses
    /// stiffness loses its damping with it). The screen file's beta until commissioned.
    pub group_beta: [f64; PMAX],
}

/// One sample's 6 equations: Φ (6 × n, row-major in fixed arrays) and the known right side y.
pub type Rows = [[f64; PMAX]; DOF];

impl ParamLayout {
    pub fn new(model: &ScreenModel) -> ParamLayout {
        let mut spring_group = [None; SPRINGS];
        let groups: Vec<SpringGroup> = model
            .spring_groups()
            .into_iter()
            .enumerate()
            .map(|(i, members)| {
                for s in &members {
                    spring_group[s.index()] = Some(i);
                }
                SpringGroup {
                    line: model.spring_lines[members[0].index()],
                    nominal_n_per_m: members.iter().map(|s| model.nominal_stiffness_n_per_m[s.index()]).sum(),
                    name: springwatch_model::spring_set_name(&members),
                    members,
                }
            })
            .collect();
        let n = groups.len() + 1;
        ParamLayout {
            mass_index: groups.len(),
            groups,
            spring_group,
            n,
            nominal_mass_kg: model.mass_kg,
            inertia_kg_m2: model.inertia_kg_m2,
            rayleigh_alpha: model.rayleigh_alpha,
            group_beta: [model.rayleigh_beta; PMAX],
        }
    }

    /// Uses a commissioned plant's inertia and damping (crate::baseline).
    pub fn apply(&mut self, cal: &crate::baseline::Calibration) {
        self.inertia_kg_m2 = cal.inertia_kg_m2;
        self.rayleigh_alpha = cal.rayleigh_alpha;
        for (g, b) in cal.group_beta.iter().enumerate().take(self.groups.len()) {
            self.group_beta[g] = *b;
        }
    }

    /// Nominal value of each parameter in its unit (N/m for groups, kg for the mass).
    pub fn nominal(&self, i: usize) -> f64 {
        if i == self.mass_index {
            self.nominal_mass_kg
        } else {
            self.groups[i].nominal_n_per_m
        }
    }

    /// Fills the regressors of `M(m)·Λq̈ + C·Λq̇ + K(k)·Λq = ΛF` for filtered displacement `d`,
    /// velocity `v` and acceleration `a`: Φ·θ = y with C = a_R·M + Σ b_g·k_g·g·gᵀ (Rayleigh,
    /// one b per group once commissioned).
    #[inline]
    pub fn rows(&self, d: &Vector6<f64>, v: &Vector6<f64>, a: &Vector6<f64>, phi: &mut Rows) {
        // m (a + a_R v) on the translations.
        let w2 = a + v * self.rayleigh_alpha;
        for (j, g) in self.groups.iter().enumerate() {
            // k_g·g·gᵀ(d + b_g v): the stiffness and its proportional damping.
            let s = g.nominal_n_per_m * (g.line.dot(d) + self.group_beta[j] * g.line.dot(v));
            for r in 0..DOF {
                phi[r][j] = s * g.line[r];
            }
        }
        let m = self.mass_index;
        for r in 0..DOF {
            phi[r][m] = if r < 3 { self.nominal_mass_kg * w2[r] } else { 0.0 };
        }
    }

    /// The known right side: ΛF minus the rotational inertia terms J (Λα + a_R Λω).
    #[inline]
    pub fn rhs(&self, force: &Vector6<f64>, v: &Vector6<f64>, a: &Vector6<f64>) -> Vector6<f64> {
        let mut y = *force;
        for r in 3..DOF {
            y[r] -= self.inertia_kg_m2[r - 3] * (a[r] + self.rayleigh_alpha * v[r]);
        }
        y
    }

    /// Stiffnesses implied by group values (N/m): each group's sum split over its members in
    /// proportion to their nominal stiffness.
    pub fn spring_stiffness(&self, theta: &[f64; PMAX], nominal: &[f64; SPRINGS]) -> [f64; SPRINGS] {
        std::array::from_fn(|j| match self.spring_group[j] {
            Some(g) => nominal[j] * theta[g],
            None => 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use springwatch_model::ScreenParams;

    #[test]
    fn paper_screen_has_eight_identifiable_stiffness_groups() {
        let m = ScreenModel::new(&ScreenParams::slk3661w());
        let l = ParamLayout::new(&m);
        let names: Vec<&str> = l.groups.iter().map(|g| g.name.as_str()).collect();
        assert_eq!(
            names,
            ["k1x+k2x", "k1y", "k1z+k3z", "k2y", "k2z+k4z", "k3x+k4x", "k3y", "k4y"]
        );
        assert_eq!(l.n, 9);
    }

    #[test]
    fn supports_off_the_body_plane_split_the_x_groups() {
        let mut p = ScreenParams::slk3661w();
        p.supports[1].position_m[1] = -0.5;
        let l = ParamLayout::new(&ScreenModel::new(&p));
        assert!(
            l.groups
                .iter()
                .all(|g| !g.members.iter().any(|s| s.to_string() == "k2x") || g.members.len() == 1)
        );
    }
}
