//! State-variable filters and block-average decimation (estimator/README.md "Signals").
//!
//! The equation of motion needs displacement and velocity, but the sensors give acceleration.
//! Filtering every term of `M q̈ + C q̇ + K q = F` with the same operator Λ(s) = s²·B(s),
//! B(s) = 1/(s + ω_h)², keeps it exact: Λq = B·q̈, Λq̇ = s·B·q̈, Λq̈ = s²·B·q̈ = q̈ − 2ω_h·Λq̇ −
//! ω_h²·Λq, all states of one filter driven by the measured acceleration. The high-pass at ω_h
//! removes offsets and the drift of double integration.
//!
//! The filter integrates with the trapezoidal rule (Tustin), the rule Newmark's average
//! acceleration scheme uses, and the decimation is a plain block average: every signal passes
//! through exactly the same linear operations, so the filtered equation holds sample for sample.

/// Lanes of the filter bank: twelve accelerometer channels and the exciter force (its sine and
/// cosine parts).
pub const LANES: usize = 14;
/// Lane of the scalar exciter force f(t) = m_e·e·Ω²·sin ψ.
pub const FORCE_LANE: usize = 12;
/// Lane of m_e·e·Ω²·cos ψ: a tach phase offset δ turns the force into sin ψ·cos δ − cos ψ·sin δ.
pub const FORCE_COS_LANE: usize = 13;

/// Sample `i`'s tachometer: speed (rad/s) and angle (rad); an unreadable one (NaN or ∞ in
/// either) as a standing exciter, (0, 0), so that it puts no force into the filters.
pub fn tach_reading(frame: &springwatch_wire::SensorFrame, i: usize) -> (f64, f64) {
    let w = frame.tach_speed_rad_s[i] as f64;
    let psi = frame.tach_angle_rad[i];
    if w.is_finite() && psi.is_finite() {
        (w, psi)
    } else {
        (0.0, 0.0)
    }
}

/// The bank's input for sample `i` of `frame`: the twelve accelerations (a dropout as 0; the
/// fault monitor deals with the channel) and the exciter force lanes m_e·e·Ω²·(sin ψ, cos ψ),
/// an unreadable tachometer as no force. `sin_cos` turns ψ into (sin ψ, cos ψ). Returns (Ω, ψ)
/// as used. Allocation-free (per sample).
#[inline]
pub fn fill_input(
    frame: &springwatch_wire::SensorFrame,
    i: usize,
    static_moment_kg_m: f64,
    sin_cos: impl FnOnce(f64) -> (f64, f64),
    u: &mut [f64; LANES],
) -> (f64, f64) {
    for (lane, &x) in u.iter_mut().zip(&frame.accel_m_s2[i]) {
        *lane = if x.is_finite() { x as f64 } else { 0.0 };
    }
    let (w, psi) = tach_reading(frame, i);
    let (sin, cos) = sin_cos(psi);
    u[FORCE_LANE] = static_moment_kg_m * w * w * sin;
    u[FORCE_COS_LANE] = static_moment_kg_m * w * w * cos;
    (w, psi)
}

/// Trapezoidal discretisation of x1' = x2, x2' = −ω_h²·x1 − 2ω_h·x2 + u.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SvfCoefficients {
    /// x_{n+1} = phi·x_n + gamma·(u_n + u_{n+1}).
    phi: [[f64; 2]; 2],
    gamma: [f64; 2],
    pub omega_h: f64,
}

impl SvfCoefficients {
    pub fn new(highpass_hz: f64, dt_s: f64) -> SvfCoefficients {
        let w = std::f64::consts::TAU * highpass_hz;
        // A = [[0, 1], [−w², −2w]], (I − A dt/2) x_{n+1} = (I + A dt/2) x_n + dt/2 B (u_n + u_{n+1}).
        let h = dt_s / 2.0;
        let l = [[1.0, -h], [w * w * h, 1.0 + 2.0 * w * h]];
        let r = [[1.0, h], [-w * w * h, 1.0 - 2.0 * w * h]];
        let det = l[0][0] * l[1][1] - l[0][1] * l[1][0];
        let inv = [[l[1][1] / det, -l[0][1] / det], [-l[1][0] / det, l[0][0] / det]];
        let mut phi = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                phi[i][j] = inv[i][0] * r[0][j] + inv[i][1] * r[1][j];
            }
        }
        // B = [0, 1]ᵀ.
        let gamma = [inv[0][1] * h, inv[1][1] * h];
        SvfCoefficients { phi, gamma, omega_h: w }
    }
}

/// The filter bank plus the block-average decimator, over `L` lanes (the estimator's
/// [`LANES`]; commissioning filters the exciter's orders through a second bank of the same
/// filter, crate::commission). Allocation-free.
#[derive(Debug, Clone)]
pub struct SvfBank<const L: usize = LANES> {
    coef: SvfCoefficients,
    x1: [f64; L],
    x2: [f64; L],
    u_prev: [f64; L],
    /// Sums over the current decimation block of u, x1, x2.
    sum_u: [f64; L],
    sum_x1: [f64; L],
    sum_x2: [f64; L],
    count: usize,
    factor: usize,
}

/// One decimated sample: block averages of the filtered signals of every lane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decimated<const L: usize = LANES> {
    /// Raw input (the plain block average), per lane.
    pub raw: [f64; L],
    /// Λ applied to the displacement, velocity and acceleration whose acceleration is the lane's
    /// input. For the force lane, `a` is Λ applied to the force itself.
    pub d: [f64; L],
    pub v: [f64; L],
    pub a: [f64; L],
}

impl<const L: usize> Default for Decimated<L> {
    fn default() -> Self {
        Decimated {
            raw: [0.0; L],
            d: [0.0; L],
            v: [0.0; L],
            a: [0.0; L],
        }
    }
}

impl<const L: usize> SvfBank<L> {
    pub fn new(coef: SvfCoefficients, factor: usize) -> SvfBank<L> {
        SvfBank {
            coef,
            x1: [0.0; L],
            x2: [0.0; L],
            u_prev: [0.0; L],
            sum_u: [0.0; L],
            sum_x1: [0.0; L],
            sum_x2: [0.0; L],
            count: 0,
            factor: factor.max(1),
        }
    }

    /// A bank of the same filter and decimation over another number of lanes, from the start.
    pub fn alike<const M: usize>(&self) -> SvfBank<M> {
        SvfBank::new(self.coef, self.factor)
    }

    /// Forgets all state (after a gap in the stream).
    pub fn reset(&mut self) {
        *self = SvfBank::new(self.coef, self.factor);
    }

    /// Resets one lane (a channel coming back after a dropout).
    pub fn reset_lane(&mut self, lane: usize) {
        self.x1[lane] = 0.0;
        self.x2[lane] = 0.0;
        self.u_prev[lane] = 0.0;
        self.sum_u[lane] = 0.0;
        self.sum_x1[lane] = 0.0;
        self.sum_x2[lane] = 0.0;
    }

    pub fn factor(&self) -> usize {
        self.factor
    }

    /// Feeds one sample of every lane; returns a decimated sample every `factor` inputs.
    #[inline]
    pub fn push(&mut self, u: &[f64; L], out: &mut Decimated<L>) -> bool {
        let SvfCoefficients { phi, gamma, .. } = self.coef;
        for l in 0..L {
            let s = self.u_prev[l] + u[l];
            let x1 = phi[0][0] * self.x1[l] + phi[0][1] * self.x2[l] + gamma[0] * s;
            let x2 = phi[1][0] * self.x1[l] + phi[1][1] * self.x2[l] + gamma[1] * s;
            self.x1[l] = x1;
            self.x2[l] = x2;
            self.u_prev[l] = u[l];
            self.sum_u[l] += u[l];
            self.sum_x1[l] += x1;
            self.sum_x2[l] += x2;
        }
        self.count += 1;
        if self.count < self.factor {
            return false;
        }
        let inv = 1.0 / self.count as f64;
        let w = self.coef.omega_h;
        for l in 0..L {
            let u = self.sum_u[l] * inv;
            let d = self.sum_x1[l] * inv;
            let v = self.sum_x2[l] * inv;
            out.raw[l] = u;
            out.d[l] = d;
            out.v[l] = v;
            out.a[l] = u - 2.0 * w * v - w * w * d;
        }
        self.sum_u = [0.0; L];
        self.sum_x1 = [0.0; L];
        self.sum_x2 = [0.0; L];
        self.count = 0;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sinusoidal acceleration: the filtered displacement and velocity must be Λ applied to
    /// the true displacement and velocity (in steady state, the complex gains of B and s·B).
    #[test]
    fn filter_states_are_lambda_of_displacement_and_velocity() {
        let fs = 10240.0;
        let f = 14.8;
        let w = std::f64::consts::TAU * f;
        let coef = SvfCoefficients::new(1.5, 1.0 / fs);
        let mut bank = SvfBank::new(coef, 1);
        let mut out = Decimated::default();
        let n = (20.0 * fs) as usize;
        let (mut max_err_d, mut max_err_v) = (0.0f64, 0.0f64);
        let wh = coef.omega_h;
        for i in 0..n {
            let t = i as f64 / fs;
            let acc = -(w * w) * (w * t).sin();
            let mut u = [0.0; LANES];
            u[0] = acc;
            bank.push(&u, &mut out);
            if t > 10.0 {
                // Λ = s²/(s+wh)²: steady gain on sin(wt) displacement.
                let l = nalgebra::Complex::new(-(w * w), 0.0) / (nalgebra::Complex::new(wh, w).powi(2));
                let d_ref = (l * nalgebra::Complex::from_polar(1.0, w * t - std::f64::consts::FRAC_PI_2)).re;
                let v_ref = (l
                    * nalgebra::Complex::new(0.0, w)
                    * nalgebra::Complex::from_polar(1.0, w * t - std::f64::consts::FRAC_PI_2))
                .re;
                max_err_d = max_err_d.max((out.d[0] - d_ref).abs());
                max_err_v = max_err_v.max((out.v[0] - v_ref).abs());
            }
        }
        // Trapezoidal integration at ω·dt ≈ 0.009: relative errors ~ (ω dt)²/12.
        assert!(max_err_d < 1e-4, "displacement error {max_err_d}");
        assert!(max_err_v < 1e-4 * w, "velocity error {max_err_v}");
    }
}
