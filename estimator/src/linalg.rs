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

/// Inverse of the leading n×n block (Gauss–Jordan, partial pivoting); identity on the padding.
/// None if singular or not finite. O(n³) on n, not on PMAX.
pub fn inverse(m: &Mat, n: usize) -> Option<Mat> {
    let mut a = *m;
    let mut inv = Mat::identity();
    for col in 0..n {
        let mut piv = col;
        let mut best = a[(col, col)].abs();
        for r in col + 1..n {
            let v = a[(r, col)].abs();
            if v > best {
                best = v;
                piv = r;
            }
        }
        if !(best > 0.0 && best.is_finite()) {
            return None;
        }
        if piv != col {
            a.swap_rows(piv, col);
            inv.swap_rows(piv, col);
        }
        let d = 1.0 / a[(col, col)];
        for j in 0..n {
            a[(col, j)] *= d;
            inv[(col, j)] *= d;
        }
        for r in 0..n {
            if r == col {
                continue;
            }
            let f = a[(r, col)];
            if f == 0.0 {
                continue;
            }
            for j in 0..n {
                a[(r, j)] -= f * a[(col, j)];
                inv[(r, j)] -= f * inv[(col, j)];
            }
        }
    }
    pad_identity(&mut inv, n);
    inv.iter().all(|x| x.is_finite()).then_some(inv)
}

/// Inverse of a covariance that rounding may have left just short of positive definite: as
/// is, else with its diagonal raised by 1 ppb, then by 1 ppm of itself (a scaled ridge keeps
/// every variance within that of its value, however far apart their sizes). The case: an
/// instrumental-variables covariance of two blocks whose x and z springs the data barely see
/// (variances 1e5 beside the mass's 3e-4, in one matrix). None if it is further off.
pub fn spd_inverse_near(m: &Mat, n: usize) -> Option<Mat> {
    spd_inverse(m, n).or_else(|| {
        [1e-9, 1e-6].iter().find_map(|rel| {
            let mut r = *m;
            for i in 0..n {
                r[(i, i)] *= 1.0 + rel;
            }
            spd_inverse(&r, n)
        })
    })
}

/// Inverse of a symmetric positive-definite leading n×n block (Cholesky); None if not SPD.
pub fn spd_inverse(m: &Mat, n: usize) -> Option<Mat> {
    // L Lᵀ = A.
    let mut l = Mat::zeros();
    for i in 0..n {
        for j in 0..=i {
            let mut s = 0.5 * (m[(i, j)] + m[(j, i)]);
            for k in 0..j {
                s -= l[(i, k)] * l[(j, k)];
            }
            if i == j {
                if !(s > 0.0 && s.is_finite()) {
                    return None;
                }
                l[(i, i)] = s.sqrt();
            } else {
                l[(i, j)] = s / l[(j, j)];
            }
        }
    }
    // L⁻¹ (lower), then A⁻¹ = L⁻ᵀ L⁻¹.
    let mut li = Mat::zeros();
    for i in 0..n {
        li[(i, i)] = 1.0 / l[(i, i)];
        for j in 0..i {
            let mut s = 0.0;
            for k in j..i {
                s -= l[(i, k)] * li[(k, j)];
            }
            li[(i, j)] = s / l[(i, i)];
        }
    }
    let mut inv = Mat::zeros();
    for i in 0..n {
        for j in 0..=i {
            let mut s = 0.0;
            for k in i..n {
                s += li[(k, i)] * li[(k, j)];
            }
            inv[(i, j)] = s;
            inv[(j, i)] = s;
        }
    }
    pad_identity(&mut inv, n);
    inv.iter().all(|x| x.is_finite()).then_some(inv)
}

/// a·b on the leading n×n blocks (zero elsewhere).
pub fn mul(a: &Mat, b: &Mat, n: usize) -> Mat {
    let mut c = Mat::zeros();
    for i in 0..n {
        for k in 0..n {
            let aik = a[(i, k)];
            if aik == 0.0 {
                continue;
            }
            for j in 0..n {
                c[(i, j)] += aik * b[(k, j)];
            }
        }
    }
    c
}

/// a·m·aᵀ on the leading n×n blocks, symmetrised.
pub fn sandwich(a: &Mat, m: &Mat, n: usize) -> Mat {
    let am = mul(a, m, n);
    let mut c = Mat::zeros();
    for i in 0..n {
        for j in 0..=i {
            let mut s = 0.0;
            for k in 0..n {
                s += am[(i, k)] * a[(j, k)];
            }
            c[(i, j)] = s;
            c[(j, i)] = s;
        }
    }
    c
}

/// m·v on the leading n entries.
pub fn mul_vec(m: &Mat, v: &Vecp, n: usize) -> Vecp {
    let mut r = Vecp::zeros();
    for i in 0..n {
        let mut s = 0.0;
        for j in 0..n {
            s += m[(i, j)] * v[j];
        }
        r[i] = s;
    }
    r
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
#[allow(clippy::excessive_precision)] // the published coefficients, digit for digit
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
    fn inverses_agree_with_nalgebra() {
        let n = 9;
        let mut m = Mat::zeros();
        for i in 0..n {
            for j in 0..n {
                m[(i, j)] = ((i * 7 + j * 3) % 11) as f64 + if i == j { 20.0 } else { 0.0 };
            }
        }
        let inv = inverse(&m, n).expect("invertible");
        let id = mul(&m, &inv, n);
        for i in 0..n {
            for j in 0..n {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((id[(i, j)] - want).abs() < 1e-12, "{i},{j}: {}", id[(i, j)]);
            }
        }
        let spd = sandwich(&m, &Mat::identity(), n);
        let si = spd_inverse(&spd, n).expect("spd");
        let id = mul(&spd, &si, n);
        for i in 0..n {
            assert!((id[(i, i)] - 1.0).abs() < 1e-9);
        }
        assert!(inverse(&Mat::zeros(), n).is_none());
    }

    /// A covariance with a correlation of 1 + 1e-12 between two entries is not SPD; raised by a
    /// part per billion of its diagonal it is, and its inverse is that of the raised matrix.
    #[test]
    fn a_covariance_rounding_left_short_of_definite_is_inverted_near_it() {
        let n = 3;
        let mut m = Mat::zeros();
        let (a, b) = (1e5, 3e-4);
        m[(0, 0)] = a;
        m[(1, 1)] = a;
        m[(0, 1)] = a * (1.0 + 1e-12);
        m[(1, 0)] = m[(0, 1)];
        m[(2, 2)] = b;
        assert!(spd_inverse(&m, n).is_none());
        let inv = spd_inverse_near(&m, n).expect("near SPD");
        assert!((inv[(2, 2)] * b - 1.0).abs() < 1e-6, "{}", inv[(2, 2)]);
        // Far from definite stays refused.
        m[(0, 1)] = 2.0 * a;
        m[(1, 0)] = 2.0 * a;
        assert!(spd_inverse_near(&m, n).is_none());
    }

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
