//! Fixed-size linear algebra for the parameter vector (≤ PMAX entries): stack-only, so the
//! per-frame path never allocates. Unused entries are padded so that every matrix stays
//! invertible (identity on the padding).

use nalgebra::{SMatrix, SVector};

use crate::layout::PMAX;

pub type Mat = SMatrix<f64, PMAX, PMAX>;
pub type Vecp = SVector<f64, PMAX>;

/// Sets the padding (indices ≥ n) of a square matrix to the identity.
pub fn pad_identity(m: &mut Mat, n: usize) {
    for i in 0..PMAX {
        for j in 0..PMAX {
            if i >= n || j >= n {
                m[(i, j)] = if i == j { 1.0 } else { 0.0 };
            }
        }
    }
}

/// Inverse of a padded matrix, None if singular or not finite.
pub fn inverse(m: &Mat, n: usize) -> Option<Mat> {
    let mut a = *m;
    pad_identity(&mut a, n);
    let inv = a.try_inverse()?;
    inv.iter().all(|x| x.is_finite()).then_some(inv)
}

/// Inverse of a symmetric positive-definite padded matrix via Cholesky, None if not SPD.
pub fn spd_inverse(m: &Mat, n: usize) -> Option<Mat> {
    let mut a = (*m + m.transpose()) * 0.5;
    pad_identity(&mut a, n);
    let inv = a.cholesky()?.inverse();
    inv.iter().all(|x| x.is_finite()).then_some(inv)
}

/// Upper quantile of χ² with k degrees of freedom at tail probability p (Wilson–Hilferty; good
/// to a few per cent for k ≥ 1, plenty for a detection threshold).
pub fn chi2_quantile(k: usize, p: f64) -> f64 {
    let k = k.max(1) as f64;
    let z = normal_upper_quantile(p);
    let h = 2.0 / (9.0 * k);
    k * (1.0 - h + z * h.sqrt()).powi(3).max(0.0)
}

/// z with P(Z > z) = p for a standard normal (Acklam's rational approximation, |ε| < 1e-8).
pub fn normal_upper_quantile(p: f64) -> f64 {
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    // Lower-tail quantile of q = 1 − p.
    let q = 1.0 - p;
    const A: [f64; 6] = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.383577518672690e+02,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-03,
        3.224671290700398e-01,
        2.445134137142996e+00,
        3.754408661907416e+00,
    ];
    let tail = |r: f64| {
        let s = (-2.0 * r.ln()).sqrt();
        (((((C[0] * s + C[1]) * s + C[2]) * s + C[3]) * s + C[4]) * s + C[5])
            / ((((D[0] * s + D[1]) * s + D[2]) * s + D[3]) * s + 1.0)
    };
    if q < 0.02425 {
        tail(q)
    } else if q > 1.0 - 0.02425 {
        // Upper tail: use p directly for accuracy at tiny p.
        -tail(p)
    } else {
        let r = q - 0.5;
        let t = r * r;
        (((((A[0] * t + A[1]) * t + A[2]) * t + A[3]) * t + A[4]) * t + A[5]) * r
            / (((((B[0] * t + B[1]) * t + B[2]) * t + B[3]) * t + B[4]) * t + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_quantiles() {
        assert!((normal_upper_quantile(0.025) - 1.959964).abs() < 1e-5);
        assert!((normal_upper_quantile(1e-7) - 5.199338).abs() < 1e-4);
        assert!((normal_upper_quantile(0.5)).abs() < 1e-9);
    }

    #[test]
    fn chi2_quantiles_close_to_tables() {
        // χ²(9) upper 1e-3: 27.877; χ²(1) upper 0.05: 3.841.
        assert!((chi2_quantile(9, 1e-3) - 27.877).abs() / 27.877 < 0.02);
        assert!((chi2_quantile(1, 0.05) - 3.841).abs() / 3.841 < 0.05);
    }
}
