//! The joint Gauss–Newton IV fit: weights from the residuals, the constraints (what is held
//! exactly), the step on the constraint surface, and the IV covariance at the end
//! (estimator/README.md "Commissioning").

use nalgebra::{DMatrix, DVector};
use springwatch_model::{CHANNELS, DOF, SUPPORTS, ScreenModel, UncertaintyParams};

use super::collect::Sample;
use super::equations::{BATCH, ChannelMatrix, Equations, Pass};
use super::parameters::{CORRECTION_ENTRIES, ParameterIndex, Priors, priors};
use super::report::Fit;
use crate::layout::ParamLayout;

/// Largest step of one Gauss–Newton iteration, in prior σ of the parameter.
const MAX_STEP: f64 = 5.0;
/// Converged: no parameter moved more than this fraction of its prior σ.
const CONVERGED: f64 = 1e-4;

/// A channel whose signal power is below this multiple of its noise power keeps its nominal gain.
const MIN_SNR: f64 = 1000.0;

/// A parameter whose prior σ is at most this is held exactly at its prior value.
pub(crate) const HELD_SIGMA: f64 = 1e-6;

/// Weights 1/σ² per dynamic row and for the kinematic residual.
#[derive(Debug, Clone, Copy)]
struct Weights {
    row: [f64; DOF],
    kinematic: f64,
}

/// What the first pass fixes for the whole fit (it depends on the data only, and deciding it
/// again every iteration would let a borderline channel flip between held and fitted).
struct Constraints {
    /// Acceleration moments Σ a·aᵀ less the sensors' noise, clamped positive semi-definite.
    s_aa: ChannelMatrix,
    /// Prior σ as the fit uses it: the stated prior, with the held parameters at or below
    /// [`HELD_SIGMA`].
    prior_sigma: DVector<f64>,
    /// The kinematic information per unit weight over the correction entries.
    kinematic_information: DMatrix<f64>,
    /// A basis of the free directions (the held ones are exact constraints).
    free_basis: DMatrix<f64>,
}

/// Each channel's kinematic residual variance over its share of the projector (Q's diagonal),
/// against the median channel's.
fn residual_ratio(kin_r2: &[f64; CHANNELS], q: &ChannelMatrix) -> [f64; CHANNELS] {
    let per: [f64; CHANNELS] = std::array::from_fn(|c| kin_r2[c] / q[(c, c)].max(1e-9));
    let mut sorted = per;
    sorted.sort_by(f64::total_cmp);
    let med = sorted[CHANNELS / 2].max(1e-300);
    per.map(|x| x / med)
}

/// Weights: 1/σ² per dynamic row and for the kinematic residual, inflated by how correlated the
/// residuals are (batch means).
fn weights(pass: &Pass) -> Weights {
    let n = pass.samples.max(1) as f64;
    let kin_total: f64 = pass.kin_r2.iter().sum();
    let mut w_row = [0.0; DOF];
    for r in 0..DOF {
        let var = pass.r2[r] / n;
        let batches = (pass.samples / BATCH).max(1) as f64;
        let kappa = ((pass.batch2[r] / batches / BATCH as f64) / var.max(1e-300)).max(1.0);
        w_row[r] = if var > 0.0 { 1.0 / (var * kappa) } else { 0.0 };
    }
    let kin_var = kin_total / (n * 6.0);
    let batches = (pass.samples / BATCH).max(1) as f64;
    let kin_kappa = ((pass.kin_batch2 / batches / BATCH as f64) / (kin_total / n).max(1e-300)).max(1.0);
    let w_kin = if kin_var > 0.0 {
        1.0 / (kin_var * kin_kappa)
    } else {
        0.0
    };
    Weights {
        row: w_row,
        kinematic: w_kin,
    }
}

/// The sensors' noise level: the steady kinematic residual less its harmonic (where the
/// calibration errors are), the median channel's.
fn noise_variance(pass: &Pass, q: &ChannelMatrix) -> f64 {
    let ns = pass.steady_n.max(1) as f64;
    let mut per: Vec<f64> = (0..CHANNELS)
        .filter(|&c| q[(c, c)] > 0.1)
        .map(|c| {
            let harmonic = 2.0 * pass.harm[c].norm_sqr() / ns;
            (pass.steady_r2[c] - harmonic).max(0.0) / (ns * q[(c, c)])
        })
        .collect();
    per.sort_by(f64::total_cmp);
    per.get(per.len() / 2).copied().unwrap_or(0.0)
}

/// The kinematic information per unit weight: column (s,r,c) of its Jacobian is
/// Q[:, 3s+r]·a[3s+c].
fn kinematic_information(q: &ChannelMatrix, s_aa: &ChannelMatrix) -> DMatrix<f64> {
    let mut info = DMatrix::<f64>::zeros(CORRECTION_ENTRIES, CORRECTION_ENTRIES);
    for s1 in 0..SUPPORTS {
        for r1 in 0..3 {
            for c1 in 0..3 {
                for s2 in 0..SUPPORTS {
                    for r2 in 0..3 {
                        for c2 in 0..3 {
                            info[(
                                ParameterIndex::correction(s1, r1, c1),
                                ParameterIndex::correction(s2, r2, c2),
                            )] = q[(3 * s1 + r1, 3 * s2 + r2)] * s_aa[(3 * s1 + c1, 3 * s2 + c2)];
                        }
                    }
                }
            }
        }
    }
    info
}

/// Fixed from the first pass on: the noise-corrected moments, the held parameters and the free
/// basis.
fn constraints(pass: &Pass, q: &ChannelMatrix, stated_sigma: &DVector<f64>, n_params: usize) -> Constraints {
    let n = pass.samples.max(1) as f64;
    // The sensors' own noise is in the acceleration moments too: left in, least squares would
    // shrink the gain of every channel whose signal is not far above its noise (errors in
    // variables). Subtract it (one noise level for all: the median channel's residual), and
    // hold at nominal the gain of a channel with too little signal to say.
    let noise_var = noise_variance(pass, q);
    let mut s_aa = pass.s_aa;
    for c in 0..CHANNELS {
        s_aa[(c, c)] -= n * noise_var;
    }
    // Subtracting an estimated noise can leave a moment matrix that is not positive
    // semi-definite (the kinematic information would have negative curvature): clamp.
    let eig = s_aa.symmetric_eigen();
    let lam = eig.eigenvalues.map(|x| x.max(0.0));
    s_aa = eig.eigenvectors * ChannelMatrix::from_diagonal(&lam) * eig.eigenvectors.transpose();
    let mut constrained_sigma = stated_sigma.clone();
    let mut weak = [false; CHANNELS];
    for c in 0..CHANNELS {
        weak[c] = pass.s_aa[(c, c)] / n < MIN_SNR * noise_var;
        if weak[c] {
            // Its gain, and its share in correcting the other axes of its support (a
            // regressor that is mostly noise): both stay nominal.
            for r in 0..3 {
                constrained_sigma[ParameterIndex::correction(c / 3, r, c % 3)] = 1e-7;
            }
        }
    }
    let kinematic_info = kinematic_information(q, &s_aa);
    // A correction rigid-body consistency alone pins to less than a twentieth of its prior
    // is fitted; one it leaves looser (an axis barely moving: z at βz = 90°) would only be
    // pushed about by the equation of motion's noise, and is held at nominal.
    if noise_var > 0.0 {
        for i in 0..CORRECTION_ENTRIES {
            let kin_sigma = (noise_var / kinematic_info[(i, i)].max(1e-300)).sqrt();
            if kin_sigma > 0.05 * stated_sigma[i] {
                constrained_sigma[i] = constrained_sigma[i].min(1e-7);
            }
        }
    }
    let free = free_basis(&constrained_sigma, &weak, n_params);
    Constraints {
        s_aa,
        prior_sigma: constrained_sigma,
        kinematic_information: kinematic_info,
        free_basis: free,
    }
}

/// Held exactly (constraints, not penalty weights): corrections that rigid-body consistency
/// cannot see (they map rigid motions onto rigid motions: a gain that grows along x, say) are
/// left to the equation of motion and the prior, which together pin them (held at nominal they
/// would leave errors that make a load change look like a spring change). A common gain of all
/// twelve channels cannot be told from the force factor (nor, with the weights learned from the
/// residuals, from zero): the mean gain stays nominal and the force factor carries it. And every
/// entry held by its prior. Returns a basis of the directions left free.
fn free_basis(constrained_sigma: &DVector<f64>, weak: &[bool; CHANNELS], n_params: usize) -> DMatrix<f64> {
    let mut held: Vec<DVector<f64>> = Vec::new();
    let mut mean = DVector::zeros(n_params);
    for c in (0..CHANNELS).filter(|&c| !weak[c]) {
        mean[ParameterIndex::channel_gain(c)] = 1.0;
    }
    held.push(mean);
    for i in (0..n_params).filter(|&i| constrained_sigma[i] <= HELD_SIGMA) {
        held.push(DVector::from_fn(n_params, |j, _| if j == i { 1.0 } else { 0.0 }));
    }
    let mut span = DMatrix::<f64>::zeros(n_params, n_params);
    for b in &held {
        span += b * b.transpose() / b.norm_squared().max(1e-300);
    }
    let eig = span.symmetric_eigen();
    let top = eig.eigenvalues.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(1e-300);
    let cols: Vec<DVector<f64>> = (0..n_params)
        .filter(|&k| eig.eigenvalues[k].abs() < 1e-9 * top)
        .map(|k| eig.eigenvectors.column(k).into_owned())
        .collect();
    DMatrix::from_columns(&cols)
}

/// One Gauss–Newton step on the constraint surface, or None when the system cannot be solved.
fn step(
    pass: &Pass,
    weights: &Weights,
    constraints: &Constraints,
    kinematic_gradient: &ChannelMatrix,
    p: &DVector<f64>,
    priors: &Priors,
    n_params: usize,
) -> Option<DVector<f64>> {
    let mut normal = DMatrix::<f64>::zeros(n_params, n_params);
    let mut gradient = DVector::<f64>::zeros(n_params);
    for r in 0..DOF {
        let base = r * n_params * n_params;
        for i in 0..n_params {
            gradient[i] += weights.row[r] * pass.sum_zr[r * n_params + i];
            for j in 0..n_params {
                normal[(i, j)] += weights.row[r] * pass.sum_zj[base + i * n_params + j];
            }
        }
    }
    // Kinematic part from the acceleration moments: column (s,r,c) of its Jacobian is
    // Q[:, 3s+r]·a[3s+c].
    for s1 in 0..SUPPORTS {
        for r1 in 0..3 {
            for c1 in 0..3 {
                gradient[ParameterIndex::correction(s1, r1, c1)] +=
                    weights.kinematic * kinematic_gradient[(3 * s1 + r1, 3 * s1 + c1)];
            }
        }
    }
    let kinematic_info = &constraints.kinematic_information;
    for i in 0..CORRECTION_ENTRIES {
        for j in 0..CORRECTION_ENTRIES {
            normal[(i, j)] += weights.kinematic * kinematic_info[(i, j)];
        }
    }
    let constrained_sigma = &constraints.prior_sigma;
    for i in 0..n_params {
        if constrained_sigma[i] > HELD_SIGMA {
            let w = 1.0 / (constrained_sigma[i] * constrained_sigma[i]);
            normal[(i, i)] += w;
            gradient[i] += w * (p[i] - priors.centre[i]);
        }
    }
    // Solve on the constraint surface (a basis of the free directions, Jacobi-scaled): the
    // held directions enter exactly, not as huge penalty weights that would drown the
    // prior-level information of a weakly seen parameter in round-off.
    let z = &constraints.free_basis;
    let mut a = z.transpose() * &normal * z;
    let rhs = -(z.transpose() * &gradient);
    let scale = DVector::from_fn(a.nrows(), |i, _| 1.0 / a[(i, i)].abs().max(1e-300).sqrt());
    for i in 0..a.nrows() {
        for j in 0..a.ncols() {
            a[(i, j)] *= scale[i] * scale[j];
        }
    }
    let y = a.clone().lu().solve(&rhs.component_mul(&scale))?;
    let mut step = z * y.component_mul(&scale);
    if step.iter().any(|x| !x.is_finite()) {
        return None;
    }
    // Far from the solution the products of sensor corrections with stiffness, damping and
    // inertia make a full step overshoot: no sensor correction moves more than MAX_STEP of
    // its prior σ at once (the rest enter linearly once the sensors are set).
    let worst = (0..CORRECTION_ENTRIES)
        .map(|i| (step[i] / priors.sigma[i]).abs())
        .fold(0.0, f64::max);
    if worst > MAX_STEP {
        step *= MAX_STEP / worst;
    }
    Some(step)
}

/// The IV covariance A⁻¹·M·A⁻ᵀ on the free directions (A = Σ w·Z·Jᵀ, M = Σ w·Z·Zᵀ; the
/// kinematic least squares and the priors are their own M), at the final parameters: the
/// symmetric part of A alone is not a covariance (it can be indefinite). None when A is singular.
fn iv_covariance(fin: &Pass, weights: &Weights, constraints: &Constraints, n_params: usize) -> Option<DMatrix<f64>> {
    let Constraints {
        prior_sigma: constrained_sigma,
        kinematic_information: kinematic_info,
        free_basis: free,
        ..
    } = constraints;
    let mut a = DMatrix::<f64>::zeros(n_params, n_params);
    let mut m = DMatrix::<f64>::zeros(n_params, n_params);
    for r in 0..DOF {
        let base = r * n_params * n_params;
        for i in 0..n_params {
            for j in 0..n_params {
                a[(i, j)] += weights.row[r] * fin.sum_zj[base + i * n_params + j];
                m[(i, j)] += weights.row[r] * fin.sum_zz[base + i * n_params + j];
            }
        }
    }
    for i in 0..CORRECTION_ENTRIES {
        for j in 0..CORRECTION_ENTRIES {
            a[(i, j)] += weights.kinematic * kinematic_info[(i, j)];
            m[(i, j)] += weights.kinematic * kinematic_info[(i, j)];
        }
    }
    for i in (0..n_params).filter(|&i| constrained_sigma[i] > HELD_SIGMA) {
        let w = 1.0 / (constrained_sigma[i] * constrained_sigma[i]);
        a[(i, i)] += w;
        m[(i, i)] += w;
    }
    let mut za = free.transpose() * &a * free;
    let mut zm = free.transpose() * &m * free;
    let k = za.nrows();
    let scale = DVector::from_fn(k, |i, _| 1.0 / za[(i, i)].abs().max(1e-300).sqrt());
    for i in 0..k {
        for j in 0..k {
            za[(i, j)] *= scale[i] * scale[j];
            zm[(i, j)] *= scale[i] * scale[j];
        }
    }
    let inv = za.try_inverse()?;
    let zs = free * DMatrix::from_diagonal(&scale);
    Some(&zs * (&inv * zm * inv.transpose()) * zs.transpose())
}

/// The joint Gauss–Newton IV fit.
pub(crate) fn fit(
    model: &ScreenModel,
    layout: &ParamLayout,
    u: &UncertaintyParams,
    samples: &[Sample],
    max_iterations: usize,
) -> Fit {
    let equations = Equations::new(model, layout);
    let index = equations.index;
    let n_params = index.count();
    let priors = priors(u, &index);
    let stated_sigma = &priors.sigma;
    let mut p = priors.centre.clone();
    let mut iterations = 0;
    let mut converged = false;
    let mut residual_before = f64::NAN;
    let mut ratio_nominal = [1.0; CHANNELS];
    let mut cov = DMatrix::<f64>::from_diagonal(&stated_sigma.map(|s| s * s));
    let mut fixed: Option<Constraints> = None;
    let mut last_weights: Option<Weights> = None;
    for it in 0..max_iterations {
        iterations = it as u32 + 1;
        let state = equations.state(&p);
        let pass = equations.pass_parallel(&state, samples, false);
        let kin_total: f64 = pass.kin_r2.iter().sum();
        let acc_total = pass.s_aa.trace().max(1e-300);
        if it == 0 {
            residual_before = (kin_total / acc_total).sqrt();
            ratio_nominal = residual_ratio(&pass.kin_r2, &equations.q);
        }
        let w = weights(&pass);
        last_weights = Some(w);
        let constraints = fixed.get_or_insert_with(|| constraints(&pass, &equations.q, stated_sigma, n_params));
        let kinematic_gradient = equations.q * state.e * constraints.s_aa;
        let Some(step) = step(&pass, &w, constraints, &kinematic_gradient, &p, &priors, n_params) else {
            break;
        };
        p += &step;
        let rel = (0..n_params)
            .map(|i| (step[i] / stated_sigma[i]).abs())
            .fold(0.0, f64::max);
        tracing::debug!(
            iteration = it,
            kinematic_residual_rel = (kin_total / acc_total).sqrt(),
            max_step_over_prior_sigma = rel,
            "commissioning fit"
        );
        if rel < CONVERGED {
            converged = true;
            break;
        }
    }
    // The residuals at the final parameters.
    let state = equations.state(&p);
    let fin = equations.pass_parallel(&state, samples, true);
    if let (Some(w), Some(constraints)) = (last_weights, fixed.as_ref())
        && let Some(c) = iv_covariance(&fin, &w, constraints, n_params)
    {
        cov = c;
    }
    let kin_total: f64 = fin.kin_r2.iter().sum();
    let acc_total = fin.s_aa.trace().max(1e-300);
    let ratio = residual_ratio(&fin.kin_r2, &equations.q);
    // A non-positive variance (the IV normal matrix is not symmetric, and a direction it barely
    // sees can come out indefinite) is no determination, nor is a parameter held at its prior
    // (a weak channel's gain): the prior σ stands.
    let held = |i: usize| fixed.as_ref().is_some_and(|c| c.prior_sigma[i] <= HELD_SIGMA);
    let sigma = DVector::from_fn(n_params, |i, _| {
        let v = cov[(i, i)];
        if v > 0.0 && v.is_finite() && !held(i) {
            v.sqrt()
        } else {
            stated_sigma[i]
        }
    });
    Fit {
        p,
        sigma,
        prior_sigma: stated_sigma.clone(),
        index,
        iterations,
        converged,
        residual_rel_before: residual_before,
        residual_rel_after: (kin_total / acc_total).sqrt(),
        channel_residual_ratio: ratio,
        channel_residual_ratio_nominal: ratio_nominal,
    }
}
