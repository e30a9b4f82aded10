//! The six suspension modes of the rigid box on its springs (MODEL.md "Suspension modes and
//! what ambient data can add"): (K − ω²M)φ = 0, shapes mass-normalised (ΦᵀMΦ = I), and the
//! Rayleigh damping ratio of each, ζ = a/(2ω) + b·ω/2.

use nalgebra::{Matrix6, Vector6};

use crate::matrices::ScreenModel;
use crate::springs::{DOF, SPRINGS};

/// One suspension mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    /// Natural frequency, Hz.
    pub freq_hz: f64,
    /// Damping ratio (Rayleigh).
    pub damping_ratio: f64,
    /// Mass-normalised shape over the six DOF (sign: largest entry positive).
    pub shape: Vector6<f64>,
}

/// The modes of a screen of total mass `mass_kg` and these stiffnesses, lowest first. A
/// direction with no stiffness (a singular K) gives a mode at 0 Hz.
pub fn suspension_modes(model: &ScreenModel, mass_kg: f64, stiffness_n_per_m: &[f64; SPRINGS]) -> [Mode; DOF] {
    let m = model.mass_matrix(mass_kg);
    let k = model.stiffness_matrix(stiffness_n_per_m);
    // M is diagonal: M^{-1/2} K M^{-1/2} is symmetric, with the same eigenvalues ω².
    let m_inv_sqrt = Matrix6::from_diagonal(&m.diagonal().map(|v| 1.0 / v.sqrt()));
    let eig = (m_inv_sqrt * k * m_inv_sqrt).symmetric_eigen();
    let mut order: [usize; DOF] = std::array::from_fn(|i| i);
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    order.map(|i| {
        let omega = eig.eigenvalues[i].max(0.0).sqrt();
        let mut shape: Vector6<f64> = m_inv_sqrt * eig.eigenvectors.column(i);
        let biggest = shape
            .iter()
            .copied()
            .fold(0.0, |a: f64, v| if v.abs() > a.abs() { v } else { a });
        if biggest < 0.0 {
            shape = -shape;
        }
        let damping_ratio = if omega > 0.0 {
            model.rayleigh_alpha / (2.0 * omega) + model.rayleigh_beta * omega / 2.0
        } else {
            f64::INFINITY
        };
        Mode {
            freq_hz: omega / std::f64::consts::TAU,
            damping_ratio,
            shape,
        }
    })
}

/// For each mode of `reference`, the mode of `modes` with the same shape: the largest
/// mass-weighted overlap |φ_refᵀ M φ| (a plant whose errors reorder two close modes keeps each
/// shape under its name).
pub fn matching_modes(reference: &[Mode; DOF], modes: &[Mode; DOF], mass_matrix: &Matrix6<f64>) -> [Mode; DOF] {
    let overlap = |a: &Mode, b: &Mode| (a.shape.transpose() * mass_matrix * b.shape)[0].abs();
    std::array::from_fn(|i| {
        modes
            .iter()
            .copied()
            .max_by(|a, b| overlap(&reference[i], a).total_cmp(&overlap(&reference[i], b)))
            .unwrap_or(modes[i])
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ScreenParams;

    /// K = M Φ Λ Φᵀ M (MODEL.md), and the paper's screen has its bounce mode near 2.4 Hz with
    /// ζ ≈ 15 % at the paper's damping.
    #[test]
    fn modes_rebuild_k_and_the_paper_screen_bounces_near_2_4_hz() {
        let p = ScreenParams::slk3661w();
        let model = ScreenModel::new(&p);
        let k_n = model.nominal_stiffness_n_per_m;
        let modes = suspension_modes(&model, model.mass_kg, &k_n);
        let m = model.mass_matrix(model.mass_kg);
        let mut k = Matrix6::zeros();
        for mode in &modes {
            let w2 = (std::f64::consts::TAU * mode.freq_hz).powi(2);
            k += m * mode.shape * w2 * mode.shape.transpose() * m;
        }
        let k_true = model.stiffness_matrix(&k_n);
        assert!((k - k_true).norm() < 1e-6 * k_true.norm());
        assert!(modes.windows(2).all(|w| w[0].freq_hz <= w[1].freq_hz));
        // The vertical bounce: the mode with the largest y share.
        let bounce = modes
            .iter()
            .max_by(|a, b| (a.shape[1].powi(2) * model.mass_kg).total_cmp(&(b.shape[1].powi(2) * model.mass_kg)))
            .expect("six modes");
        assert!((2.0..3.0).contains(&bounce.freq_hz), "{bounce:?}");
        assert!((0.1..0.2).contains(&bounce.damping_ratio), "{bounce:?}");
        assert!(modes[0].freq_hz > 1.0 && modes[5].freq_hz < 6.0, "{modes:?}");
    }
}
