//! How far the screen file's stated uncertainty can move a steady-state estimate (MODEL.md
//! "Model errors dominate noise"): the σ an uncommissioned estimator adds to its statistical
//! one, so that no spring alarm rests on model error.
//!
//! Each uncertain quantity of the screen file's `[uncertainty]` (exciter force, tach phase,
//! Rayleigh damping, Jx, Jy, Jz, each accelerometer's gain, each triad's axes) is moved by its
//! 1σ in a plant the estimator does not know about; the steady-state response of that plant at
//! rated speed, measured through the nominal sensors and inverted with the nominal model exactly
//! as the estimator's regression does (the same rows, at one frequency), gives the estimate's
//! shift. Their root sum square is the model σ of each parameter.

use nalgebra::{Complex, Matrix3, SMatrix, Vector6};
use springwatch_model::{CHANNELS, DOF, OperatingPoint, SUPPORTS, ScreenModel, UncertaintyParams, steady_state};

use crate::layout::{PMAX, ParamLayout};
use crate::linalg::{Mat, Vecp, inverse, mul_vec};

pub(crate) type CVec6 = Vector6<Complex<f64>>;

/// One frequency's six complex equations of the estimator's regression for the DOF phasor `q`
/// (force phasor: the model's, real): Φ (θ relative to nominal) and the known side y.
pub(crate) type HarmonicRows = ([[Complex<f64>; PMAX]; DOF], [Complex<f64>; DOF]);

pub(crate) fn harmonic_rows(model: &ScreenModel, layout: &ParamLayout, q: &CVec6, w: f64) -> HarmonicRows {
    let iw = Complex::new(0.0, w);
    let f = model.force_shape * model.force_amplitude_n(w);
    let mut phi = [[Complex::new(0.0, 0.0); PMAX]; DOF];
    let mut y = [Complex::new(0.0, 0.0); DOF];
    for (j, g) in layout.groups.iter().enumerate() {
        let lq: Complex<f64> = (0..DOF).map(|r| q[r] * g.line[r]).sum();
        let s = lq * (Complex::new(1.0, 0.0) + iw * layout.group_beta[j]) * g.nominal_n_per_m;
        for r in 0..DOF {
            phi[r][j] = s * g.line[r];
        }
    }
    let inertia = Complex::new(-w * w, 0.0) + iw * layout.rayleigh_alpha;
    for r in 0..DOF {
        if r < 3 {
            phi[r][layout.mass_index] = q[r] * inertia * layout.nominal_mass_kg;
            y[r] = Complex::new(f[r], 0.0);
        } else {
            y[r] = Complex::new(f[r], 0.0) - q[r] * inertia * layout.inertia_kg_m2[r - 3];
        }
    }
    (phi, y)
}

/// The instrumental-variable normal equations of `rows` with instruments `zrows`, rotations
/// weighed against translations by a support distance (N·m against N): A (with a ridge of
/// `regularisation` times the best-seen parameter's information, so that directions no single
/// frequency sees stay put) and b; each parameter's visibility (its information against the
/// best-seen one's).
fn normal_equations(
    model: &ScreenModel,
    layout: &ParamLayout,
    (phi, y): &HarmonicRows,
    zrows: &HarmonicRows,
    regularisation: f64,
) -> (Mat, Vecp, [f64; PMAX]) {
    let n = layout.n;
    let zphi = &zrows.0;
    let wr = row_weights(model);
    let mut a = Mat::zeros();
    for r in 0..DOF {
        for i in 0..n {
            for j in 0..n {
                a[(i, j)] += wr[r] * (zphi[r][i].conj() * phi[r][j]).re;
            }
        }
    }
    let b = instrumented(model, layout, zrows, y);
    let scale = (0..n).map(|i| a[(i, i)].abs()).fold(0.0, f64::max).max(1e-300);
    let mut visibility = [0.0; PMAX];
    for i in 0..n {
        visibility[i] = a[(i, i)].abs() / scale;
        a[(i, i)] += regularisation * scale;
    }
    (a, b, visibility)
}

/// Rotations weighed against translations by a support distance (N·m against N).
fn row_weights(model: &ScreenModel) -> [f64; DOF] {
    let arm2 = model.support_positions_m.iter().map(|p| p.norm_squared()).sum::<f64>() / SUPPORTS as f64;
    std::array::from_fn(|r| if r < 3 { 1.0 } else { 1.0 / arm2 })
}

/// b = Σ Re(Zᴴ·y) of the known side (or an equation error) `y`, instruments `zrows`.
fn instrumented(model: &ScreenModel, layout: &ParamLayout, zrows: &HarmonicRows, y: &[Complex<f64>; DOF]) -> Vecp {
    let wr = row_weights(model);
    let mut b = Vecp::zeros();
    for r in 0..DOF {
        for i in 0..layout.n {
            b[i] += wr[r] * (zrows.0[r][i].conj() * y[r]).re;
        }
    }
    b
}

/// The estimator's steady-state regression at one frequency: θ (relative to nominal) from the
/// measured DOF phasor `q`, instruments from `z`; and each parameter's visibility.
fn invert(
    model: &ScreenModel,
    layout: &ParamLayout,
    q: &CVec6,
    z: &CVec6,
    w: f64,
    regularisation: f64,
) -> Option<(Vecp, [f64; PMAX])> {
    let rows = harmonic_rows(model, layout, q, w);
    let zrows = harmonic_rows(model, layout, z, w);
    let (a, b, visibility) = normal_equations(model, layout, &rows, &zrows, regularisation);
    let inv = inverse(&a, layout.n)?;
    Some((mul_vec(&inv, &b, layout.n), visibility))
}

/// The harmonic regression linearised at the instruments' phasor `z`: the shift of θ that an
/// equation error e (the six complex equations) causes, A⁻¹·Σ Zᴴe. Fixed-size: it runs on the
/// estimator's frame path (crate::drift).
pub(crate) struct HarmonicRegression {
    zrows: HarmonicRows,
    inverse: Mat,
}

impl HarmonicRegression {
    pub(crate) fn at(
        model: &ScreenModel,
        layout: &ParamLayout,
        z: &CVec6,
        w: f64,
        regularisation: f64,
    ) -> Option<HarmonicRegression> {
        let zrows = harmonic_rows(model, layout, z, w);
        let (a, _, _) = normal_equations(model, layout, &zrows, &zrows, regularisation);
        Some(HarmonicRegression {
            inverse: inverse(&a, layout.n)?,
            zrows,
        })
    }

    pub(crate) fn shift(&self, model: &ScreenModel, layout: &ParamLayout, e: &[Complex<f64>; DOF]) -> Vecp {
        mul_vec(&self.inverse, &instrumented(model, layout, &self.zrows, e), layout.n)
    }
}

/// The ridge of the uncommissioned propagation: only what no single frequency sees at all.
const UNSEEN_RIDGE: f64 = 1e-10;

/// Below this share of the best-seen parameter's information, a parameter is invisible in
/// steady operation (z springs at βz = 90°): whatever the estimator says of it uncommissioned
/// comes from model error or transients, and it gets [`INVISIBLE_SIGMA`].
const MIN_VISIBILITY: f64 = 1e-7;
/// Model σ of a parameter steady operation does not see (relative): no verdict.
pub const INVISIBLE_SIGMA: f64 = 10.0;

/// Sensors with channel `c`'s gain off by `rel` (per support: measured = d · true).
pub(crate) fn gain_error(c: usize, rel: f64) -> [Matrix3<f64>; SUPPORTS] {
    let mut d = [Matrix3::identity(); SUPPORTS];
    d[c / 3][(c % 3, c % 3)] += rel;
    d
}

/// Sensors with entry (row, col) of support `s`'s triad off by `rel` (measured = d · true).
pub(crate) fn entry_error(s: usize, row: usize, col: usize, rel: f64) -> [Matrix3<f64>; SUPPORTS] {
    let mut d = [Matrix3::identity(); SUPPORTS];
    d[s][(row, col)] += rel;
    d
}

/// Sensors with support `s`'s triad turned by `rad` about `axis`: a small rotation, I + [v]×.
pub(crate) fn axis_error(s: usize, axis: usize, rad: f64) -> [Matrix3<f64>; SUPPORTS] {
    let mut v = nalgebra::Vector3::zeros();
    v[axis] = rad;
    let mut d = [Matrix3::identity(); SUPPORTS];
    d[s] = Matrix3::identity() + v.cross_matrix();
    d
}

/// Measures a DOF phasor through sensors `d` (per support: measured = d · true) and fits the
/// rigid body with the nominal map, as the estimator does.
pub(crate) fn through_sensors(model: &ScreenModel, q: &CVec6, d: &[Matrix3<f64>; SUPPORTS]) -> CVec6 {
    let g = model.channel_map();
    let p: SMatrix<f64, DOF, CHANNELS> =
        (g.transpose() * g).try_inverse().unwrap_or_else(SMatrix::zeros) * g.transpose();
    let true_ch: SMatrix<Complex<f64>, CHANNELS, 1> = g.map(|x| Complex::new(x, 0.0)) * q;
    let mut meas = SMatrix::<Complex<f64>, CHANNELS, 1>::zeros();
    for s in 0..SUPPORTS {
        for r in 0..3 {
            meas[3 * s + r] = (0..3).map(|c| true_ch[3 * s + c] * d[s][(r, c)]).sum();
        }
    }
    p.map(|x| Complex::new(x, 0.0)) * meas
}

/// Model σ of each parameter (relative to nominal), zero where nothing could be computed.
pub fn model_sigma(model: &ScreenModel, layout: &ParamLayout, u: &UncertaintyParams) -> [f64; PMAX] {
    let mut out = [0.0; PMAX];
    let op = OperatingPoint::rated(model);
    let w = op.speed_rad_s;
    let Ok(q0) = steady_state(model, &op).map(|s| s.dof) else {
        return out;
    };
    let Some((theta0, visibility)) = invert(model, layout, &q0, &q0, w, UNSEEN_RIDGE) else {
        return out;
    };
    let mut shifted: Vec<CVec6> = Vec::new();
    // The plant's force is not the screen file's: the response scales with it.
    shifted.push(q0 * Complex::new(1.0 + u.force_rel, 0.0));
    // The tach reads the phase plus δ: the response is seen δ late.
    shifted.push(q0 * Complex::from_polar(1.0, -u.tach_phase_deg.to_radians()));
    let with = |f: &dyn Fn(&mut ScreenModel)| -> Option<CVec6> {
        let mut m = model.clone();
        f(&mut m);
        steady_state(&m, &op).ok().map(|s| s.dof)
    };
    if let Some(q) = with(&|m| {
        m.rayleigh_alpha *= 1.0 + u.damping_rel;
        m.rayleigh_beta *= 1.0 + u.damping_rel;
    }) {
        shifted.push(q);
    }
    for a in 0..3 {
        if let Some(q) = with(&|m| m.inertia_kg_m2[a] *= 1.0 + u.inertia_rel) {
            shifted.push(q);
        }
    }
    for c in 0..CHANNELS {
        shifted.push(through_sensors(model, &q0, &gain_error(c, u.sensor_gain_rel)));
    }
    let mis = u.sensor_misalignment_deg.to_radians();
    for s in 0..SUPPORTS {
        for axis in 0..3 {
            shifted.push(through_sensors(model, &q0, &axis_error(s, axis, mis)));
        }
    }
    let mut sum2 = [0.0; PMAX];
    for q in &shifted {
        if let Some((th, _)) = invert(model, layout, q, &q0, w, UNSEEN_RIDGE) {
            for i in 0..layout.n {
                let dth = th[i] - theta0[i];
                if dth.is_finite() {
                    sum2[i] += dth * dth;
                }
            }
        }
    }
    for i in 0..layout.n {
        out[i] = if visibility[i] < MIN_VISIBILITY {
            INVISIBLE_SIGMA
        } else {
            sum2[i].sqrt()
        };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use springwatch_model::ScreenParams;

    /// MODEL.md: one accelerometer's gain +1 % moves a steady-state estimate by 200–300
    /// points; with the default 2 % gain tolerance on twelve channels the k_iy's model σ is
    /// several hundred per cent, and the force's 3 % alone is a few points.
    #[test]
    fn stated_uncertainty_dwarfs_the_statistics() {
        let screen = ScreenParams::slk3661w();
        let model = ScreenModel::new(&screen);
        let layout = ParamLayout::new(&model);
        let s = model_sigma(&model, &layout, &screen.uncertainty);
        for (i, g) in layout.groups.iter().enumerate() {
            if g.name.ends_with('y') && g.members.len() == 1 {
                assert!(s[i] > 2.0, "{}: model σ {}", g.name, s[i]);
            }
            // βz = 90°: the z springs are invisible in steady operation.
            if g.name.contains('z') {
                assert_eq!(s[i], INVISIBLE_SIGMA, "{}", g.name);
            }
        }
        let force_only = UncertaintyParams {
            force_rel: 0.01,
            damping_rel: 0.0,
            inertia_rel: 0.0,
            sensor_gain_rel: 0.0,
            tach_phase_deg: 0.0,
            sensor_misalignment_deg: 0.0,
        };
        let f = model_sigma(&model, &layout, &force_only);
        for (i, g) in layout.groups.iter().enumerate() {
            if g.name.ends_with('y') && g.members.len() == 1 {
                assert!(f[i] > 0.001 && f[i] < 0.05, "{}: force 1 % gives {}", g.name, f[i]);
            }
        }
    }
}
